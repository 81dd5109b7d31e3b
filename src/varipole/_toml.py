"""TOML input read safely, and its tables checked key by key: shared by every file varipole reads.

A file is read only if it is a regular file of at most :data:`MAX_FILE_SIZE`
bytes of UTF-8 (checked on the open descriptor, opened without blocking), and
parsed with :mod:`tomllib` with its nesting bounded; the helpers then read
one key at a time and name it, dotted, in every message
(``"`robot.mass`: must be positive and finite; got -1.0."``).
"""

from __future__ import annotations

import os
import re
import stat
import sys
from typing import Any, Mapping

from ._errors import ScenarioError
from ._numbers import describe, quoted, real
from .expressions import MAX_LENGTH

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MAX_FILE_SIZE", "MAX_NESTING", "REQUIRED", "read_file", "decode", "parse", "check_nesting", "key_text",
           "check_keys", "table", "number", "number_rows", "string"]  # fmt: skip

#: Largest file read, bytes (a scenario is a few kilobytes).
MAX_FILE_SIZE = 1_000_000
#: Deepest nesting of tables and arrays read from a file (the scenario format needs 4).
MAX_NESTING = 16
#: Marks a key without a default: it must be given.
REQUIRED = object()
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]{1,60}")
_NOT_FILES = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
              (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
              (stat.S_ISSOCK, "a socket"))  # fmt: skip


def read_file(path: str, what: str = "scenario") -> bytes:
    """The bytes of a regular file of at most :data:`MAX_FILE_SIZE` bytes; ``what`` names it in messages.

    Opened without blocking (a FIFO with no writer would wait forever) and
    checked on the open descriptor, so the file checked is the file read.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except OSError as exc:
        raise ScenarioError(what, f"cannot read {path!r}: {exc.strerror or exc}.") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = next((k for test, k in _NOT_FILES if test(info.st_mode)), "not a regular file")
            raise ScenarioError(what, f"{path!r} is {kind}; a {what} must be a regular .toml file.")
        if info.st_size > MAX_FILE_SIZE:
            raise ScenarioError(what, f"{path!r} is {info.st_size} bytes; a {what} file may be at "
                                f"most {MAX_FILE_SIZE} bytes (1 MB).")  # fmt: skip
        chunks: list[bytes] = []
        size = 0
        while size <= MAX_FILE_SIZE and (chunk := os.read(fd, MAX_FILE_SIZE + 1 - size)):
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise ScenarioError(what, f"cannot read {path!r}: {exc.strerror or exc}.") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > MAX_FILE_SIZE:  # it grew while being read
        raise ScenarioError(what, f"{path!r} is more than {MAX_FILE_SIZE} bytes (1 MB); "
                            f"a {what} file may be at most that.")  # fmt: skip
    return data


def decode(data: bytes, origin: str, what: str = "scenario") -> str:
    """UTF-8 text (a leading byte-order mark dropped), or a :class:`ScenarioError` naming ``what``."""
    try:
        return data.decode("utf-8-sig")  # a byte-order mark is not part of the text
    except UnicodeDecodeError as exc:
        raise ScenarioError(what, f"{origin} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                            f"{exc.start}).") from None  # fmt: skip


def parse(text: str, origin: str, what: str = "scenario") -> dict[str, Any]:
    """The TOML document ``text`` (from ``origin``), nesting and integers checked."""
    try:
        data = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ScenarioError(what, f"{origin} is not valid TOML: {exc}.") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays and inline tables
        raise ScenarioError(what, f"{origin} nests arrays or tables too deeply (more than {MAX_NESTING} "
                            "levels are refused).") from None  # fmt: skip
    check_nesting(data, origin)
    return data


def check_nesting(data: dict[str, Any], origin: str) -> None:
    """At most :data:`MAX_NESTING` levels of tables and arrays; integers within TOML's 64 bits."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:  # iterative: this is the check that keeps later code from recursing deeply
        value, key, depth = stack.pop()
        if depth > MAX_NESTING:
            raise ScenarioError(key, f"nests arrays or tables more than {MAX_NESTING} levels deep (in {origin}).")
        if isinstance(value, dict):
            stack.extend((v, f"{key}.{key_text(k)}" if key else key_text(k), depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{key}[{i}]", depth + 1) for i, v in enumerate(value))
        elif isinstance(value, int) and not isinstance(value, bool) and not -(2**63) <= value < 2**63:
            raise ScenarioError(key, f"must be a 64-bit integer (TOML's range); got one of {value.bit_length()} bits.")


def key_text(key: str) -> str:
    """A key as written in a dotted name: bare if it is a plain key, else quoted and shortened."""
    return key if _BARE_KEY.fullmatch(key) else quoted(key)


# --- validation -----------------------------------------------------------------


def check_keys(table: Mapping[str, Any], allowed: set[str] | tuple[str, ...], where: str) -> None:
    """Refuse the first key of ``table`` (at ``where``) that is not ``allowed``."""
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        key = f"{where}.{key_text(unknown[0])}" if where else key_text(unknown[0])
        raise ScenarioError(key, f"unknown key; allowed here: {', '.join(sorted(allowed))}.")


def table(data: Mapping[str, Any], key: str, *, required: bool = True) -> Mapping[str, Any]:
    """The sub-table ``data[key]`` (empty when absent and not ``required``)."""
    if key not in data:
        if required:
            raise ScenarioError(key, "is missing (a table is required).")
        return {}
    value = data[key]
    if not isinstance(value, dict):
        raise ScenarioError(key, f"must be a table; got {describe(value)}.")
    return value


def number(data: Mapping[str, Any], key: str, where: str, default: Any = REQUIRED, *, positive: bool = False) -> float:
    """``data[key]`` as a finite real (positive if asked), or ``default``; named ``where.key`` in messages."""
    name = f"{where}.{key}" if where else key
    if key not in data:
        if default is REQUIRED:
            raise ScenarioError(name, "is missing (a number is required).")
        return float(default)
    return real(data[key], name, positive=positive)


def number_rows(table: Mapping[str, Any], key: str, where: str, width: int, rows: str, row: str) -> list[list[float]]:
    """``table[key]`` as a non-empty list of rows of ``width`` finite reals, named ``where.key[i]`` in messages.

    ``rows`` and ``row`` describe the list and one row in the messages
    ("a list of {rows}", "must be {row}"), e.g. ``"[t, x, y] waypoints"`` and
    ``"[t, x, y]"``.
    """
    field = f"{where}.{key}" if where else key
    value = table.get(key)
    if not isinstance(value, list) or not value:
        raise ScenarioError(field, f"must be a list of {rows}; got {describe(value)}.")
    out = []
    for i, item in enumerate(value):
        name = f"{field}[{i}]"
        if not isinstance(item, list) or len(item) != width:
            raise ScenarioError(name, f"must be {row}; got {describe(item)}.")
        out.append([number({name: v}, name, "") for v in item])
    return out


def string(data: Mapping[str, Any], key: str, where: str = "", default: Any = REQUIRED, *,
            max_length: int = MAX_LENGTH) -> str:
    """``data[key]`` as a string of at most ``max_length`` characters, or ``default``."""
    name = f"{where}.{key}" if where else key
    if key not in data:
        if default is REQUIRED:
            raise ScenarioError(name, "is missing (a string is required).")
        return default
    value = data[key]
    if not isinstance(value, str):
        raise ScenarioError(name, f"must be a string; got {describe(value)}.")
    if len(value) > max_length:
        raise ScenarioError(name, f"must be at most {max_length} characters; got {len(value)}.")
    return value
