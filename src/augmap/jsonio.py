"""Bounded JSON decoding for everything augmap reads from users: files and request bodies.

``loads_bounded(data, where)`` accepts bytes or text and either returns the decoded value or
raises :class:`~augmap.errors.InputError` with one sentence naming ``where`` and the cause:

- size: more than ``max_bytes`` (default :data:`MAX_JSON_BYTES`) is refused before decoding;
- encoding: bytes must be UTF-8 (a leading BOM is allowed); the error names the byte offset;
- syntax: the line and column of the first error;
- numbers: ``NaN``/``Infinity`` and numbers that overflow a float (``1e400``, named by their
  field) are refused, as are integers longer than :data:`MAX_INT_DIGITS` digits;
- nesting: arrays and objects deeper than ``max_depth`` (default :data:`MAX_JSON_DEPTH`) are
  refused (never a ``RecursionError``);
- strings: lone UTF-16 surrogates (``"\\ud800"``), which no UTF-8 file or database can hold, are
  refused with the path of the offending value.
"""

from __future__ import annotations

import json
import math
import re
import reprlib
from typing import Any

from augmap.errors import InputError

#: Largest JSON document accepted by default (bytes); request bodies use the server's limit.
MAX_JSON_BYTES = 64 * 1024 * 1024
#: Deepest nesting of arrays/objects accepted by default (an edit needs 4 levels).
MAX_JSON_DEPTH = 64
#: Longest integer literal accepted (digits); larger ones are no coordinate or count.
MAX_INT_DIGITS = 40


class JsonSyntaxError(InputError):
    """The bytes are not a JSON document (encoding, syntax, size)."""


class JsonValueError(InputError):
    """A JSON document with a value augmap refuses (non-finite number, surrogate, nesting)."""


class _NumberError(ValueError):
    pass


def _reject_constant(name: str) -> Any:
    raise _NumberError(f"{name} is not a number JSON allows")


def _int(text: str) -> int:
    digits = text.lstrip("-")
    if len(digits) > MAX_INT_DIGITS:
        raise _NumberError(
            f"an integer of {len(digits)} digits is too long (at most {MAX_INT_DIGITS})"
        )
    return int(text)


_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")
_SURROGATE_CHAR = re.compile(r"[\ud800-\udfff]")


def _field(parts: list[str | int]) -> str:
    return ".".join(str(p) for p in parts) or "(document)"


def _has_surrogate(s: str) -> bool:
    return _SURROGATE_CHAR.search(s) is not None


def check_tree(
    value: Any,
    where: str,
    max_depth: int = MAX_JSON_DEPTH,
    depth: bool = True,
    strings: bool = True,
    floats: bool = True,
) -> None:
    """Walk a decoded JSON value without recursion: nesting depth, lone surrogates in strings
    and keys, non-finite floats (each check can be turned off); JsonValueError names the field.
    """
    stack: list[tuple[Any, int, list[str | int]]] = [(value, 1, [])]
    while stack:
        v, d, path = stack.pop()
        if isinstance(v, str):
            if strings and _has_surrogate(v):
                raise JsonValueError(
                    f"{where}: field '{_field(path)}' holds a lone UTF-16 surrogate "
                    "(not valid Unicode text)"
                )
            continue
        if isinstance(v, float):
            if floats and not math.isfinite(v):
                raise JsonValueError(
                    f"{where}: field '{_field(path)}': the number is too large for a float "
                    "(not finite)"
                )
            continue
        if depth and d > max_depth:
            raise JsonValueError(
                f"{where}: nested deeper than {max_depth} levels of arrays/objects "
                f"(at field '{_field(path[:6])}...')"
            )
        if isinstance(v, dict):
            for k, item in v.items():
                if strings and _has_surrogate(k):
                    raise JsonValueError(
                        f"{where}: a key in field '{_field(path)}' holds a lone UTF-16 "
                        "surrogate (not valid Unicode text)"
                    )
                if isinstance(item, dict | list) or (
                    (strings and isinstance(item, str)) or (floats and isinstance(item, float))
                ):
                    stack.append((item, d + 1, [*path, k]))
        elif isinstance(v, list):
            for i, item in enumerate(v):
                if isinstance(item, dict | list) or (
                    (strings and isinstance(item, str)) or (floats and isinstance(item, float))
                ):
                    stack.append((item, d + 1, [*path, i]))


def loads_bounded(
    data: bytes | str,
    where: str,
    max_bytes: int = MAX_JSON_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    allow_overflow: bool = False,
    allow_constants: bool = False,
) -> Any:
    """Decode one JSON document within the limits above.

    ``allow_overflow=True`` decodes numbers beyond a float as ``inf`` (as :func:`json.loads`
    does), and ``allow_constants=True`` decodes ``NaN``/``Infinity``, for callers whose own
    validation refuses non-finite values naming the field.

    Raises:
        JsonSyntaxError: too large, not UTF-8, not JSON (naming the offset or line/column).
        JsonValueError: NaN/Infinity, a number beyond a float, an integer literal longer than
            MAX_INT_DIGITS, nesting deeper than ``max_depth``, a lone surrogate (naming the
            field).
    """
    if len(data) > max_bytes:
        raise JsonSyntaxError(
            f"{where}: {len(data)} bytes exceed the limit of {max_bytes} bytes for JSON"
        )
    if isinstance(data, bytes | bytearray | memoryview):
        raw = bytes(data)
        if raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            line = raw.count(b"\n", 0, e.start) + 1
            raise JsonSyntaxError(
                f"{where}: byte {e.start:,} (0x{raw[e.start]:02x}, on line {line}) is not UTF-8 "
                "text; JSON must be UTF-8 text"
            ) from None
    else:
        text = data
    overflow = False

    def _float(t: str) -> float:
        nonlocal overflow
        v = float(t)
        if not math.isfinite(v):
            overflow = True
        return v

    try:
        value = json.loads(
            text,
            parse_constant=float if allow_constants else _reject_constant,
            parse_float=_float,
            parse_int=_int,
        )
    except json.JSONDecodeError as e:
        raise JsonSyntaxError(
            f"{where}: not valid JSON: line {e.lineno} column {e.colno}: {e.msg}"
        ) from None
    except _NumberError as e:
        raise JsonValueError(f"{where}: {e}") from None
    except RecursionError:
        raise JsonValueError(
            f"{where}: nested deeper than {max_depth} levels of arrays/objects"
        ) from None
    except ValueError as e:  # e.g. an integer literal beyond Python's digit limit
        raise JsonValueError(f"{where}: not valid JSON: {str(e)[:120]}") from None
    deep = text.count("[") + text.count("{") > max_depth
    strings = _SURROGATE_ESCAPE.search(text) is not None or _has_surrogate(text)
    overflow = overflow and not allow_overflow
    if deep or strings or overflow:
        check_tree(value, where, max_depth, depth=deep, strings=strings, floats=overflow)
    return value


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 4
_REPR.maxstring = _REPR.maxother = 40
_REPR.maxlong = 24


def short_repr(v: Any, limit: int = 60) -> str:
    """A short ``repr`` of a value (error messages quote what they refuse, never all of it)."""
    r = _REPR.repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."
