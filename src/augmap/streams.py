"""Streamed text input: plain, gzip or bzip2 files line by line, with damage located.

Every line-oriented reader (CARMEN logs, relations, TUM trajectories, pose lists) reads through
:func:`iter_lines`: it decompresses by the file's magic bytes (not its name), in chunks, so a
corrupt or truncated stream is reported as ``corrupt or truncated .bz2 at byte N`` with the
number of complete lines before the damage, and a reader that tolerates bad input can keep what
it read. A line longer than the ``max_line_bytes`` limit is never held in memory, and the
decompressed size is bounded by ``max_log_bytes`` (see :mod:`augmap.limits`).
"""

from __future__ import annotations

import bz2
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from augmap import limits
from augmap.errors import InputError

COMPRESSED_CHUNK = 1 << 16  # compressed bytes fed to the decompressor at a time


class CorruptStreamError(InputError):
    """A compressed (or plain) log that cannot be read to its end.

    Attributes:
        path: the file.
        offset: byte offset in the file where the damage was found (the end of the data read
            when the decompressor failed; the file size for a truncated stream).
        line: the number of complete lines read before it.
        reason: what is wrong, as a sentence fragment.
    """

    def __init__(self, path: Path, kind: str, offset: int, line: int, reason: str) -> None:
        self.path = path
        self.kind = kind
        self.offset = offset
        self.line = line
        self.reason = reason
        what = f"corrupt or truncated {kind}" if kind else "unreadable file"
        where = f"after {line:,} complete lines" if line else "before the first complete line"
        super().__init__(f"{path}: {what} at byte {offset:,}: {reason} ({where})")


def compression_of(path: Path) -> str:
    """``.gz``, ``.bz2`` or ``""`` (plain) from the file's first bytes."""
    try:
        with open(path, "rb") as f:
            magic = f.read(3)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    if magic[:2] == b"\x1f\x8b":
        return ".gz"
    if magic == b"BZh":
        return ".bz2"
    return ""


def _raw_chunks(path: Path, kind: str) -> Iterator[tuple[bytes, int]]:
    """Decompressed chunks of a plain, gzip or bzip2 file with the file offset reached.

    Concatenated gzip members and bzip2 streams are read one after the other, as ``gzip`` and
    ``bz2`` do. Raises ``_StreamBreakError`` at the offset where decompression failed.
    """
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed in the finally below
    except OSError as e:
        raise _StreamBreakError(0, f"cannot read the file ({e.strerror})") from None
    try:
        offset = 0
        if not kind:
            while True:
                try:
                    data = f.read(COMPRESSED_CHUNK)
                except OSError as e:
                    raise _StreamBreakError(offset, f"read error: {e.strerror}") from None
                if not data:
                    return
                offset += len(data)
                yield data, offset
        dec: Any = _decompressor(kind)
        started = False  # the current member/stream has consumed input
        while True:
            try:
                data = f.read(COMPRESSED_CHUNK)
            except OSError as e:
                raise _StreamBreakError(offset, f"read error: {e.strerror}") from None
            if not data:
                if started and not dec.eof:
                    raise _StreamBreakError(offset, "the file ends before the end-of-stream marker")
                return
            offset += len(data)
            while data:
                try:
                    out = dec.decompress(data)
                except (OSError, EOFError, ValueError, zlib.error) as e:
                    raise _StreamBreakError(offset, _why(e)) from None
                started = True
                if out:
                    yield out, offset
                if not dec.eof:
                    break
                rest = dec.unused_data
                if not rest:
                    started = False
                    dec = _decompressor(kind)
                    break
                if kind == ".gz" and not rest.strip(b"\x00"):
                    return  # zero padding after the last member, as gzip allows
                if not rest.startswith(b"\x1f\x8b" if kind == ".gz" else b"BZh"):
                    raise _StreamBreakError(
                        offset - len(rest), "data after the end of the compressed stream"
                    )
                dec = _decompressor(kind)
                data = rest
    finally:
        f.close()


class _StreamBreakError(Exception):
    def __init__(self, offset: int, reason: str) -> None:
        super().__init__(offset, reason)
        self.offset = offset
        self.reason = reason


def _decompressor(kind: str) -> Any:
    if kind == ".gz":
        return zlib.decompressobj(wbits=31)  # gzip header and trailer (CRC32, size) checked
    return bz2.BZ2Decompressor()


def _why(e: BaseException) -> str:
    text = str(e)
    if isinstance(e, zlib.error):
        # "Error -3 while decompressing data: invalid code lengths set" -> the cause
        text = text.split(":", 1)[-1].strip() or "invalid compressed data"
        if "incorrect data check" in text:
            return "the data does not match its CRC checksum"
        if "incorrect length check" in text:
            return "the data does not match its recorded length"
        if "incorrect header check" in text or "unknown compression method" in text:
            return f"not a valid gzip header: {text}"
        return f"invalid compressed data: {text}"
    if text == "Invalid data stream":
        return "invalid compressed data"
    return text or type(e).__name__


def iter_lines(
    path: str | Path, max_line_bytes: int | None = None
) -> Iterator[tuple[int, str | None]]:
    """``(line number, text)`` of a plain, .gz or .bz2 text file, streamed.

    Text is UTF-8 with undecodable bytes replaced; ``\\n``, ``\\r\\n`` and ``\\r`` end lines. A line
    longer than ``max_line_bytes`` (default: the ``max_line_bytes`` limit) is yielded as
    ``None`` without its text, so a reader can count it as malformed instead of holding it.

    Raises:
        CorruptStreamError: the file cannot be read or decompressed to its end; the lines before
            the damage have been yielded (a line cut by the damage is not).
        LimitError: the decompressed text exceeds the ``max_log_bytes`` limit.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    lim = limits.current()
    max_line = lim.max_line_bytes if max_line_bytes is None else max_line_bytes
    kind = compression_of(p)
    lineno = 0
    pending: list[bytes] = []
    pending_len = 0
    overlong = False
    carry_cr = False
    total = 0
    try:
        for chunk, _offset in _raw_chunks(p, kind):
            total += len(chunk)
            if total > lim.max_log_bytes:
                raise limits.refuse(
                    f"{p}: decompressed text", total, "max_log_bytes", "bytes"
                ) from None
            if carry_cr:
                chunk = b"\r" + chunk
                carry_cr = False
            if b"\r" in chunk:
                if chunk.endswith(b"\r"):
                    chunk = chunk[:-1]
                    carry_cr = True
                chunk = chunk.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
            parts = chunk.split(b"\n")
            for part in parts[:-1]:
                lineno += 1
                if overlong or pending_len + len(part) > max_line:
                    yield lineno, None
                elif pending:
                    pending.append(part)
                    yield lineno, b"".join(pending).decode("utf-8", errors="replace")
                else:
                    yield lineno, part.decode("utf-8", errors="replace")
                pending, pending_len, overlong = [], 0, False
            last = parts[-1]
            if last and not overlong:
                pending_len += len(last)
                if pending_len > max_line:
                    pending, overlong = [], True
                else:
                    pending.append(last)
    except _StreamBreakError as e:
        raise CorruptStreamError(p, kind, e.offset, lineno, e.reason) from None
    if pending or overlong or carry_cr:
        lineno += 1
        yield lineno, None if overlong else b"".join(pending).decode("utf-8", errors="replace")


#: Leading bytes of binary formats someone may pass where a text file is expected.
BINARY_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF8", "a GIF image"),
    (b"BM", "a BMP image"),
    (b"II*\x00", "a TIFF image"),
    (b"MM\x00*", "a TIFF image"),
    (b"PK\x03\x04", "a zip archive"),
    (b"PK\x05\x06", "an empty zip archive"),
    (b"glTF", "a GLB mesh"),
    (b"SQLite format 3\x00", "an SQLite database"),
    (b"#ROSBAG", "a ROS 1 bag"),
    (b"\x89MCAP", "an MCAP file"),
    (b"\x1f\x8b", "a gzip file"),
    (b"BZh", "a bzip2 file"),
    (b"\x93NUMPY", "a NumPy array file"),
)


def sniff_binary(head: bytes) -> str | None:
    """What a binary file is by its first bytes ("a PNG image"), or None for text-like bytes.

    Files holding NUL bytes in their first kilobyte are "binary data" even when unknown.
    """
    for magic, what in BINARY_MAGIC:
        if head.startswith(magic):
            return what
    if b"\x00" in head[:1024]:
        return "binary data"
    return None


def check_text_head(path: Path, head: bytes, what: str) -> None:
    """Refuse a binary file where the text ``what`` is expected, saying what it is."""
    kind = sniff_binary(head)
    if kind is not None:
        raise InputError(f"{path}: this is {kind}, not {what}")


def check_text_file(path: Path, what: str) -> None:
    """Refuse a binary file (a known format or NUL bytes) where the text ``what`` is expected.

    A gzip or bzip2 file passes: line readers decompress it (see :func:`iter_lines`).
    """
    try:
        with open(path, "rb") as f:
            head = f.read(1024)
    except OSError:
        return  # the reader reports it with its own wording
    if compression_of(path):
        return
    check_text_head(path, head, what)


def shown_bytes(data: bytes, limit: int = 12) -> str:
    """Bytes for a message: quoted text when printable ASCII, else hex ("the bytes a9 7f (hex)")."""
    part = data[:limit]
    more = "..." if len(data) > limit else ""
    if part and all(32 <= b < 127 for b in part):
        return f"'{part.decode('ascii')}{more}'"
    if not part:
        return "nothing"
    return f"the bytes {part.hex(' ')}{more} (hex)"


def exception_text(e: BaseException, limit: int = 160) -> str:
    """A third-party exception's message as plain text: bytes decoded, whitespace folded."""
    arg = e.args[0] if len(e.args) == 1 else None
    if isinstance(arg, bytes | bytearray):
        text = bytes(arg).decode("ascii", errors="replace")
        text = "".join(c if c.isprintable() and c != "\ufffd" else "?" for c in text)
    else:
        text = str(e)
    text = " ".join(text.split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text or type(e).__name__


def decode_text(path: Path, raw: bytes, what: str) -> str:
    """The UTF-8 text of a file that must be text (``what``, e.g. "a SLAM config (YAML)").

    A leading byte-order mark is dropped. A known binary format is named ("this is a PNG
    image, not a SLAM config (YAML)"); other undecodable bytes are located by offset and line.

    Raises:
        InputError: the file is binary or not UTF-8.
    """
    check_text_head(path, raw[:1024], what)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        start = e.start + (3 if raw.startswith(b"\xef\xbb\xbf") else 0)
        line = raw.count(b"\n", 0, start) + 1
        raise InputError(
            f"{path}: byte {start:,} (0x{raw[start]:02x}, on line {line}) is not UTF-8 text; "
            f"{what} must be UTF-8 text"
        ) from None


def yaml_problem(e: BaseException) -> str:
    """A YAML parser error as one short sentence with its line and column."""
    problem = getattr(e, "problem", None) or getattr(e, "context", None)
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    text = str(problem) if problem else " ".join(str(e).split())
    return f"{where}{' '.join(text.split())}"
