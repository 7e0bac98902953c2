"""The import direction of docs/architecture.md, and no import cycles between modules.

Every import counts: at module level, inside functions and under ``TYPE_CHECKING`` (a cycle hidden
by a function-level import is still a cycle). The allowed directions are read from the package
table in docs/architecture.md, so the document and the code cannot drift apart.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
DOC = ROOT / "docs" / "architecture.md"

# Imports that go against the table today, each being removed by a change in progress. Empty
# when the code matches the design; an entry that no longer occurs fails the test (remove it).
KNOWN_VIOLATIONS: set[tuple[str, str]] = set()
KNOWN_CYCLES: list[set[str]] = []


@dataclass(frozen=True)
class Import:
    importer: str
    target: str
    line: int


def modules(src: Path = SRC) -> dict[str, Path]:
    """Dotted module name -> file, for every module under ``src``."""
    out = {}
    for p in sorted(src.rglob("*.py")):
        parts = list(p.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def imports(mods: dict[str, Path]) -> list[Import]:
    """Every import of one augmap module by another (the most specific module named)."""
    out = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(name, path.name == "__init__.py", node)
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in mods else base)
            for t in targets:
                while t and t not in mods:  # `import augmap.grid.spec.x` -> the module part
                    t = t.rpartition(".")[0]
                if t and t != name and t.split(".")[0] == "augmap":
                    out.append(Import(name, t, node.lineno))
    return out


def package_of(module: str) -> str:
    """``augmap.grid.spec`` -> ``grid``; ``augmap.session`` -> ``session``; ``augmap`` itself."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "augmap"


def is_cli(module: str) -> bool:
    return module.rsplit(".", maxsplit=1)[-1] == "cli"


def allowed_table(doc: Path = DOC) -> dict[str, set[str]]:
    """package -> the packages it may import, from the table in docs/architecture.md."""
    text = doc.read_text()
    start = text.index("<!-- packages:")
    table: dict[str, set[str]] = {}
    for line in text[start:].splitlines()[1:]:
        if not line.startswith("|"):
            if table:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        m = re.fullmatch(r"`([a-z_]+)`", cells[0])
        if m is None:
            continue  # the header and the rule
        may = cells[-1]
        table[m.group(1)] = set() if may in ("—", "-", "") else {p.strip() for p in may.split(",")}
    return table


def violations(mods: dict[str, Path], table: dict[str, set[str]]) -> list[str]:
    bad = []
    for imp in imports(mods):
        a, b = package_of(imp.importer), package_of(imp.target)
        path = mods[imp.importer]
        where = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{imp.line}"
        if is_cli(imp.target) and not is_cli(imp.importer):
            bad.append(f"{where}: {imp.importer} imports the entry point {imp.target}")
        elif a == b or is_cli(imp.importer):
            continue
        elif a not in table:
            bad.append(f"{where}: package '{a}' is not in docs/architecture.md's package table")
        elif b not in table[a] and (imp.importer, imp.target) not in KNOWN_VIOLATIONS:
            bad.append(
                f"{where}: {imp.importer} imports {imp.target}, but '{a}' may import only "
                f"{', '.join(sorted(table[a])) or 'nothing'} (docs/architecture.md)"
            )
    return bad


def cycles(mods: dict[str, Path]) -> list[set[str]]:
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    g.add_edges_from((i.importer, i.target) for i in imports(mods))
    return [c for c in nx.strongly_connected_components(g) if len(c) > 1]


def test_every_package_is_in_the_table() -> None:
    table = allowed_table()
    packages = {package_of(m) for m in modules() if m != "augmap.cli"}
    assert packages - set(table) == set(), "add these packages to docs/architecture.md"
    assert set(table) - packages == set(), "docs/architecture.md names packages that are gone"
    for pkg, may in table.items():
        assert may <= set(table), f"{pkg}: may import unknown packages {may - set(table)}"
        assert pkg not in may, f"{pkg} lists itself"


def test_imports_follow_the_architecture() -> None:
    mods = modules()
    assert violations(mods, allowed_table()) == []
    still = {(i.importer, i.target) for i in imports(mods)} & KNOWN_VIOLATIONS
    assert still == KNOWN_VIOLATIONS, (
        f"fixed, remove from KNOWN_VIOLATIONS: {KNOWN_VIOLATIONS - still}"
    )


def test_no_import_cycles() -> None:
    found = cycles(modules())
    assert [c for c in found if c not in KNOWN_CYCLES] == []
    gone = [c for c in KNOWN_CYCLES if c not in found]
    assert gone == [], f"fixed, remove from KNOWN_CYCLES: {gone}"


def test_the_allowed_graph_is_layered() -> None:
    """The table itself has no cycle: the packages can be ordered bottom to top."""
    g = nx.DiGraph()
    for pkg, may in allowed_table().items():
        g.add_node(pkg)
        g.add_edges_from((pkg, m) for m in may)
    assert nx.is_directed_acyclic_graph(g), list(nx.simple_cycles(g))


def _write(root: Path, files: dict[str, str]) -> dict[str, Path]:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return modules(root)


def test_the_check_finds_upward_function_level_and_cli_imports(tmp_path: Path) -> None:
    mods = _write(
        tmp_path,
        {
            "augmap/__init__.py": "",
            "augmap/grid/__init__.py": "",
            "augmap/grid/spec.py": "def f():\n    from augmap.session import Session\n",
            "augmap/grid/mapio.py": "from . import spec\nfrom .spec import f\n",
            "augmap/session.py": "import augmap.grid.spec\nfrom augmap.merge.cli import x\n",
            "augmap/merge/__init__.py": "",
            "augmap/merge/cli.py": "from augmap.session import Session\n",
        },
    )
    table = {"grid": set(), "session": {"grid"}, "merge": {"grid"}, "augmap": set()}
    found = {(i.importer, i.target) for i in imports(mods)}
    assert ("augmap.grid.mapio", "augmap.grid.spec") in found  # relative imports resolve
    bad = violations(mods, table)
    assert any("augmap.grid.spec imports augmap.session" in b for b in bad)  # in a function
    assert any("imports the entry point augmap.merge.cli" in b for b in bad)
    assert not any(b.startswith("augmap/merge/cli.py") for b in bad)  # a cli may import anything
    assert any({"augmap.grid.spec", "augmap.session"} <= c for c in cycles(mods))


@pytest.mark.parametrize("row", ["| `grid` | job | errors, typing |", "| `errors` | job | — |"])
def test_the_table_parser_reads_a_row(tmp_path: Path, row: str) -> None:
    doc = tmp_path / "a.md"
    doc.write_text(
        f"<!-- packages: -->\n| package | job | may import |\n|---|---|---|\n{row}\n\nx\n"
    )
    name = row.split("`")[1]
    want = {"errors", "typing"} if name == "grid" else set()
    assert allowed_table(doc) == {name: want}


def test_long_modules_say_why_at_their_top() -> None:
    """No module in src/ is over 800 lines without a reason written at its top."""
    long = []
    for path in sorted(SRC.rglob("*.py")):
        lines = path.read_text(encoding="utf-8").splitlines()
        if len(lines) > 800 and "on purpose" not in "\n".join(lines[:8]):
            long.append(f"{path.relative_to(SRC)} ({len(lines)} lines)")
    assert not long, "long modules without a reason at the top: " + ", ".join(long)
