"""A run's figures drawn in forked processes that import matplotlib while the run is simulated.

Importing matplotlib takes about as long as simulating a paper scenario, and
drawing and saving the figures (PNG and SVG) longer still; done one after
the other they would be most of ``varipole run``'s time. :func:`early_figures`
forks a drawing process at once (where ``os.fork`` exists): it imports
:mod:`varipole.plots` while the caller simulates, receives the result
through a pipe, and draws the figures in two processes (itself and one more
fork), one format file after the other. Forking costs CPU of its own
(pages the children touch are copied, each process loads its fonts), and on
the shared 2-core machine it was measured saving no wall time, so it is
opt-in: ``VARIPOLE_DRAW=fork``; by default (and without ``os.fork``) the
figures are drawn in the calling process. The same files either way.

A drawing process never outlives the command: if the caller never asks for
the figures (the run failed) the pipe closes and the process exits; it
ignores SIGINT (the command reports an interrupt) and dies with SIGTERM.
"""

from __future__ import annotations

import functools
import gc
import os
import pickle
import select
import signal
import sys
import weakref
from pathlib import Path
from typing import Any, Callable

__all__ = ["early_figures"]


def early_figures(scenario: Any, *, formats: tuple[str, ...] | None = None) -> Callable[..., list[Path]]:
    """A function like :func:`varipole.plots.save_run_figures` for ``scenario``, whose matplotlib is loading already.

    Call the returned function at most once, as
    ``save(folder, scenario, result, ideal=None)``; it returns the files
    written (the same as :func:`~varipole.plots.save_run_figures`) and raises
    :class:`RuntimeError` with the drawing process's error if it failed.
    ``formats`` are the files' formats (default :data:`varipole._style.FORMATS`).
    """
    if not _fork_pays():
        from .plots import save_run_figures

        return save_run_figures if formats is None else functools.partial(save_run_figures, formats=formats)
    return _Worker(scenario, formats)


def _fork_pays() -> bool:
    """Whether to draw in forks: only when ``VARIPOLE_DRAW=fork`` asks (and ``os.fork`` exists).

    Measured on the shared 2-core machine (benchmarks/bench_figures.py) the
    forks cost CPU of their own and saved no wall time, so drawing in the
    process is the default.
    """
    return os.environ.get("VARIPOLE_DRAW", "") == "fork" and hasattr(os, "fork")


class _Worker:
    """The parent's end of a forked drawing process (see the module docstring)."""

    def __init__(self, scenario: Any, formats: tuple[str, ...] | None = None) -> None:
        self._scenario = scenario
        self._formats = formats
        request_r, self._request = os.pipe()
        self._reply, reply_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        gc.freeze()  # the collector would otherwise touch every object in the child: a copy of each page
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child (coverage does not follow forks)
            os.close(self._request)
            os.close(self._reply)
            _child(scenario, request_r, reply_w)
        gc.unfreeze()
        os.close(request_r)
        os.close(reply_w)
        self.pid = pid
        self._fds = [self._request, self._reply]  # those still open; _reap closes them
        self._done = weakref.finalize(self, _reap, self._fds, pid)

    def __call__(self, folder: Path, scenario: Any, result: Any, *, ideal: Any = None) -> list[Path]:
        if scenario is not self._scenario:  # not the scenario the child has: draw here
            from .plots import FORMATS, save_run_figures

            self._done()
            return save_run_figures(folder, scenario, result, ideal=ideal, formats=self._formats or FORMATS)
        self._fds.remove(self._request)
        with os.fdopen(self._request, "wb") as pipe:  # closed after: the child reads to the end
            pickle.dump((str(folder), result, ideal, self._formats), pipe, protocol=pickle.HIGHEST_PROTOCOL)
        self._fds.remove(self._reply)
        with os.fdopen(self._reply, "rb") as pipe:
            reply = pipe.read()
        self._done()
        status, payload = pickle.loads(reply) if reply else ("error", "the drawing process ended without a word")
        if status != "ok":
            raise RuntimeError(f"drawing the figures failed: {payload}")
        return [Path(p) for p in payload]


def _reap(fds: list[int], pid: int) -> None:
    """Close the pipes still open (a child still waiting then exits) and collect the child."""
    while fds:
        try:
            os.close(fds.pop())
        except OSError:
            pass
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


def _child(scenario: Any, request: int, reply: int) -> None:  # pragma: no cover - runs in the fork
    """The drawing process: import matplotlib, wait for the result, draw half the files, a grandchild the rest."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    status = 1
    try:
        from . import _style, plots

        if not select.select([request], [], [], 0)[0]:  # the run is still simulating: warm up meanwhile
            _warm_up(scenario)
        with os.fdopen(request, "rb") as pipe:
            data = pipe.read()
        if not data:  # the caller never asked: the run failed
            os._exit(0)
        folder, result, ideal, formats = pickle.loads(data)
        try:
            figs = plots.run_figures(scenario, result, ideal=ideal)
            jobs = [(name, fmt) for fmt in formats or _style.FORMATS for name in figs]
            jobs.sort(key=lambda job: job[0] != "signals")  # the costliest first, then alternate
            helper = os.fork()
            if helper == 0:  # the grandchild: the other half, its failure said by its exit status
                code = 0
                try:
                    for name, fmt in jobs[1::2]:
                        _style.save({name: figs[name]}, Path(folder), [fmt])
                except BaseException:
                    import traceback

                    traceback.print_exc()
                    code = 1
                os._exit(code)
            written = [p for name, fmt in jobs[0::2] for p in _style.save({name: figs[name]}, Path(folder), [fmt])]
            _, code = os.waitpid(helper, 0)
            if code != 0:
                raise RuntimeError(f"the second drawing process failed (status {code})")
            written += [Path(folder) / f"{name}.{fmt}" for name, fmt in jobs[1::2]]
            answer: tuple[str, Any] = ("ok", [str(p) for p in written])
        except Exception as exc:  # a bug in a figure: the parent reports it
            answer = ("error", f"{type(exc).__name__}: {exc}")
        with os.fdopen(reply, "wb") as pipe:
            pickle.dump(answer, pipe)
        status = 0
    finally:
        os._exit(status)


def _warm_up(scenario: Any) -> None:  # pragma: no cover - runs in the fork
    """Draw the labels the run's figures use, once per format, into memory.

    A fresh process's first figure pays for loading the fonts, building the
    mathtext parser and parsing each typeset label (at each format's
    resolution); done here, while the caller simulates, the real figures
    find them cached, and so does the second drawing process forked later.
    """
    import io

    import matplotlib
    from matplotlib.figure import Figure

    from . import _style, plots

    keys = ["t", "x", "y", "errors", "distance", *plots._CONTROLS.get(scenario.model, ())]
    texts = [_style.label(k) for k in keys] + [_style.NAME["e1"], _style.NAME["e2"], "0.1 −0.05 10⁻¹³ (a)"]
    with matplotlib.rc_context(_style.RC):
        fig = Figure(figsize=(3, 3))
        ax = fig.add_subplot()
        for i, text in enumerate(texts):
            ax.text(0.0, i / len(texts), text)
        ax.set_xlabel(_style.label("t"))
        ax.set_ylabel(_style.label("y"))
        for fmt in _style.FORMATS:
            fig.savefig(io.BytesIO(), format=fmt, dpi=_style.RC["savefig.dpi"] if fmt == "png" else "figure")
