# augmap: make demo | make test | make install | make bench
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test demo bench lint clean measured

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

lint: install
	$(BIN)/ruff format --check src tests bench
	$(BIN)/ruff check src tests bench
	$(BIN)/mypy src

test: install lint
	@rc=0; $(BIN)/python -m pytest -q || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo 'pytest: no tests collected'; exit 0; fi; exit $$rc

demo: install
	$(BIN)/augmap demo --out demo-out

bench: install
	@set -e; for f in bench/*.py; do echo "== $$f" >&2; $(BIN)/python $$f; done

# re-measure the README's table: every figure from bench/ and the demo (seeds 0-4) on this machine
MEASURE_BENCH := slam hmd merge astar semantic viewer link
measured: install
	@mkdir -p bench-out
	@set -e; for f in $(MEASURE_BENCH); do echo "== bench/$$f.py" >&2; \
		$(BIN)/python bench/$$f.py > bench-out/$$f.jsonl; done
	@set -e; for s in 0 1 2 3 4; do $(BIN)/augmap demo --seed $$s --out bench-out/demo-$$s; done
	$(BIN)/python scripts/measured.py collect --bench-out bench-out \
		$(foreach s,0 1 2 3 4,--demo bench-out/demo-$(s))
	$(BIN)/python scripts/measured.py render --write

clean:
	rm -rf $(VENV) demo-out bench-out .pytest_cache .mypy_cache .ruff_cache
