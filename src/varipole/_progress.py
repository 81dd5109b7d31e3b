"""What a long job shows while it runs: one progress bar on stderr, and the ``--quiet`` switch.

One implementation for every long command (``varipole compare``,
``varipole sweep``): a bar that redraws one line in place, with the jobs done,
their rate and the time left. It is drawn only on a terminal (a log file or a
pipe gets nothing) and never under ``varipole --quiet``, which
:func:`set_quiet` records for the process; :func:`note` lines (a long run, a
one-time compile) follow the same switch.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from typing import TextIO

__all__ = ["Progress", "set_quiet", "quiet", "showing", "note"]

_QUIET = False

#: Width of the bar, characters.
BAR_WIDTH = 24
#: Shortest time between two redraws, s (the last one is always drawn).
REDRAW = 0.1


def set_quiet(flag: bool) -> None:
    """Silence progress bars and notes for the rest of the process (``varipole --quiet``)."""
    global _QUIET
    _QUIET = bool(flag)


def quiet() -> bool:
    """Whether :func:`set_quiet` silenced progress and notes."""
    return _QUIET


def showing(stream: TextIO | None = None) -> bool:
    """Whether a progress display goes to ``stream`` (default stderr): a terminal, and not quiet."""
    stream = sys.stderr if stream is None else stream
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):  # a closed or foreign stream
        tty = False
    return tty and not _QUIET


def note(text: str, stream: TextIO | None = None) -> None:
    """One line ``varipole: note: text`` on stderr, unless quiet (shown in logs too: it is one line)."""
    if not _QUIET:
        print(f"varipole: note: {text}", file=sys.stderr if stream is None else stream, flush=True)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--"
    seconds = int(round(seconds))
    return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


class Progress:
    """A progress bar on stderr: ``label [#####-----] done/total unit, rate/s, time left, what``.

    Drawn only when :func:`showing` (a terminal, not ``--quiet``); otherwise
    every method does nothing. Use as a context manager, or call
    :meth:`close` to end the line.

    Parameters
    ----------
    total : int
        Jobs in all.
    label : str
        What runs (``"compare"``, ``"sweep"``).
    unit : str
        What a job is, plural (``"runs"``).
    done : int
        Jobs already done before this start (a resumed sweep); not counted in the rate.
    stream : text stream, optional
        Default stderr.
    """

    def __init__(self, total: int, *, label: str, unit: str = "runs", done: int = 0, stream: TextIO | None = None) -> None:
        self.total, self.done, self.start_done = int(total), int(done), int(done)
        self.label, self.unit = label, unit
        self.stream = sys.stderr if stream is None else stream
        self.enabled = showing(self.stream)
        self.start = time.perf_counter()
        self._drawn = -math.inf
        self._open = False

    def update(self, n: int = 1, what: str = "") -> None:
        """``n`` more jobs done; ``what`` names the last one."""
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._drawn < REDRAW and self.done < self.total:
            return
        self._drawn = now
        width = shutil.get_terminal_size().columns - 1  # a wrapped line could not be redrawn in place
        self.stream.write("\r" + self.line(now - self.start, what)[:width] + "\x1b[K")  # erase a longer line's rest
        self.stream.flush()
        self._open = True
        if self.done >= self.total:
            self.close()

    def line(self, elapsed: float, what: str = "") -> str:
        """The text of the bar after ``elapsed`` seconds."""
        frac = min(max(self.done / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        fill = int(round(frac * BAR_WIDTH))
        rate = (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        text = (f"{self.label} [{'#' * fill}{'-' * (BAR_WIDTH - fill)}] {self.done}/{self.total} {self.unit}, "
                f"{rate:.3g}/s, {_duration(left)} left")  # fmt: skip
        return f"{text}, {what}" if what else text

    def close(self) -> None:
        """End the bar's line (once)."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
