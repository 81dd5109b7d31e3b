"""Benchmark: what the figures cost ``varipole run``, and what ``varipole animate`` costs.

Run from the repository root (not part of the test suite)::

    python benchmarks/bench_figures.py [--repeats 5]

Prints, median of the repeats, each in fresh processes where it says so:

* importing matplotlib's Figure and Agg canvas (fresh process, minus the
  interpreter's start-up alone);
* building and saving the ``paper-kinematic`` figures in process, per
  figure and format (``path``, ``signals``; PNG and SVG);
* ``varipole run paper-kinematic`` whole-process wall time: without figures,
  with figures drawn in the forked processes (``VARIPOLE_DRAW=fork``) and in
  the process (``VARIPOLE_DRAW=inline``); the ratios to the run without
  figures;
* ``varipole animate`` of that run at 20 fps (401 frames, 720x540 GIF).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import describe


def _wall(cmd: list[str], env: dict[str, str] | None = None) -> float:
    return _timed(cmd, env)[0]


def _timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the process and every descendant it waited for), s."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _median_pair(cmd: list[str], n: int, env: dict[str, str] | None = None) -> tuple[float, float]:
    pairs = [_timed(cmd, env) for _ in range(n)]
    return statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    n = p.parse_args().repeats
    print(describe())
    py = sys.executable
    bare = statistics.median(_wall([py, "-c", "pass"]) for _ in range(n))
    mpl = statistics.median(_wall([py, "-c", "import matplotlib.figure, matplotlib.backends.backend_agg"])
                            for _ in range(n)) - bare  # fmt: skip
    _wall([py, "-m", "varipole", "scenarios"])  # warm the bytecode caches
    print(f"import matplotlib (Figure + Agg), fresh process: {mpl:.3f} s")

    from varipole import _style, plots
    from varipole.scenarios import builtin

    sc = builtin("paper-kinematic")
    res = sc.simulate()
    with tempfile.TemporaryDirectory() as tmp:
        for name, build in (("path", lambda: plots.path_figure(res)), ("signals", lambda: plots.signals_figure(res, sc.model))):
            times: dict[str, list[float]] = {"build": [], "png": [], "svg": []}
            for _ in range(n):
                t = time.perf_counter()
                fig = build()
                times["build"].append(time.perf_counter() - t)
                for fmt in ("png", "svg"):
                    t = time.perf_counter()
                    _style.save({name: fig}, Path(tmp), [fmt])
                    times[fmt].append(time.perf_counter() - t)
            print(f"{name:>8}: " + ", ".join(f"{k} {statistics.median(v):.3f} s" for k, v in times.items()))

        out = str(Path(tmp) / "run")
        run = [py, "-m", "varipole", "run", "paper-kinematic", "--out", out]
        _wall(run)  # warm: numba's cache, the font cache
        bare_run, bare_cpu = _median_pair(run + ["--no-plots"], n)
        forked, forked_cpu = _median_pair(run, n, {"VARIPOLE_DRAW": "fork"})
        inline, inline_cpu = _median_pair(run, n, {"VARIPOLE_DRAW": "inline"})
        print("whole process, wall (CPU of the process tree):")
        print(f"  varipole run paper-kinematic --no-plots: {bare_run:.3f} s ({bare_cpu:.3f} s)")
        print(f"  varipole run paper-kinematic (VARIPOLE_DRAW=fork): {forked:.3f} s ({forked_cpu:.3f} s); "
              f"{forked / bare_run:.2f}x the run without figures")  # fmt: skip
        print(f"  varipole run paper-kinematic (VARIPOLE_DRAW=inline): {inline:.3f} s ({inline_cpu:.3f} s); "
              f"{inline / bare_run:.2f}x; the forks save {inline - forked:.3f} s of wall time")  # fmt: skip
        anim = [py, "-m", "varipole", "animate", out, "--out", str(Path(tmp) / "anim"), "--overwrite"]
        wall, cpu = _median_pair(anim, max(1, n // 2))
        print(f"varipole animate (20 s run, 20 fps: 401 frames, 720x540 GIF): {wall:.2f} s ({cpu:.2f} s CPU)")


if __name__ == "__main__":
    main()
