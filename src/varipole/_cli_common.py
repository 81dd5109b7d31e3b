"""What every ``varipole`` sub-command shares: exit codes, bad input, the ``--out`` folder, the summary table."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import Iterator, Sequence

from ._errors import OutputError, VaripoleError
from ._outdir import OutputFolder

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
_IMPORTED = time.perf_counter()


class _BadInput(Exception):
    pass


def _load(spec: str, option: str = ""):
    """The scenario ``spec`` (a built-in name or a path); errors as bad input, prefixed with ``option``."""
    from .scenarios import load

    try:
        return load(spec)
    except VaripoleError as exc:
        raise _BadInput(f"{option} {spec!r}: {exc}" if option else str(exc)) from None


def _out_folder(args: argparse.Namespace, default: Path, inputs: Sequence[str]) -> OutputFolder:
    """The checked ``--out`` folder (not locked yet); ``inputs`` are files it may not hold."""
    out = args.out if args.out is not None else default
    return OutputFolder(out, overwrite=args.overwrite, protect=[f for f in inputs if Path(f).is_file()],
                        field="--out", overwrite_option="--overwrite", command=args.command_line)  # fmt: skip


@contextlib.contextmanager
def _writing(out: OutputFolder) -> Iterator[None]:
    """A failure to write the output (disk full...) is a failed run, in one line."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise VaripoleError(f"could not write {out.shown!r}: {exc.strerror or exc}.") from None


def _print_rows(rows: list[tuple[str, str]]) -> None:
    """A two-column summary table."""
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


def _warn(text: str) -> None:
    print(f"varipole: warning: {text}", file=sys.stderr)


def command_seconds(started: float | None) -> float:
    """Wall time of the command so far, s.

    ``started`` (a ``time.perf_counter()``) when :func:`varipole.cli.main`
    was called from Python with its arguments: since then. ``None`` for the
    process's own command (``varipole ...``, ``python -m varipole``): since
    the process started (on Linux from /proc: interpreter start and imports
    included; elsewhere since this module was imported).
    """
    import os

    if started is not None:
        return time.perf_counter() - started
    try:
        with open("/proc/self/stat", encoding="ascii") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])  # field 22, starttime, after the name
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return time.perf_counter() - _IMPORTED


def _num(value: object, spec: str, *, scale: float = 1.0) -> str:
    """A summary number (times ``scale``); ``nan`` for a metric the JSON holds as null (non-finite), never an error."""
    import math

    x = math.nan if value is None else scale * float(value)  # type: ignore[arg-type]
    return format(x, spec) if math.isfinite(x) else str(x)


def _whole(value: str, option: str, minimum: int) -> int:
    try:
        n = int(value)
    except ValueError:
        n = minimum - 1
    if n < minimum:
        raise _BadInput(f"`{option}`: must be a whole number >= {minimum}; got {value!r}.")
    return n


_OUT_HELP = ("output folder (default ./varipole-out/{}); replaced whole if varipole wrote it, "
             "a non-empty folder it did not write is refused")  # fmt: skip
_OVERWRITE_HELP = ("replace the --out folder even if varipole did not write it or it was changed since "
                   "(never the current folder, its parents, or the scenario's folder)")  # fmt: skip
