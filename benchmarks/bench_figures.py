"""Benchmark: what the figures cost ``varipole run``, and what ``varipole animate`` costs.

Run from the repository root (not part of the test suite)::

    python benchmarks/bench_figures.py [--repeats 5]

Prints, median of the repeats, each in fresh processes where it says so:

* importing matplotlib's Figure and Agg canvas (fresh process, minus the
  interpreter's start-up alone);
* building and saving the ``paper-kinematic`` figures in process, per
  figure and format (``path``, ``signals``; PNG and SVG);
* ``varipole run paper-kinematic`` whole-process wall time: without figures,
  with figures drawn in the forked processes (the default), and with them
  drawn in the process (``VARIPOLE_DRAW_INLINE=1``); the ratios to the run
  without figures;
* ``varipole animate`` of that run at 20 fps (401 frames, 720x540 GIF).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import describe


def _wall(cmd: list[str], env: dict[str, str] | None = None) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, **(env or {})})
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    n = p.parse_args().repeats
    print(describe())
    py = sys.executable
    bare = statistics.median(_wall([py, "-c", "pass"]) for _ in range(n))
    mpl = statistics.median(_wall([py, "-c", "import matplotlib.figure, matplotlib.backends.backend_agg"])
                            for _ in range(n)) - bare  # fmt: skip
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
        bare_run = statistics.median(_wall(run + ["--no-plots"]) for _ in range(n))
        forked = statistics.median(_wall(run) for _ in range(n))
        inline = statistics.median(_wall(run, {"VARIPOLE_DRAW_INLINE": "1"}) for _ in range(n))
        print(f"varipole run paper-kinematic --no-plots: {bare_run:.3f} s")
        print(f"varipole run paper-kinematic (figures drawn in forks, default): {forked:.3f} s "
              f"({forked / bare_run:.2f}x the run without figures)")  # fmt: skip
        print(f"varipole run paper-kinematic (VARIPOLE_DRAW_INLINE=1): {inline:.3f} s ({inline / bare_run:.2f}x); "
              f"forks save {inline - forked:.3f} s")  # fmt: skip
        anim = [py, "-m", "varipole", "animate", out, "--out", str(Path(tmp) / "anim"), "--overwrite"]
        walls = [_wall(anim) for _ in range(max(1, n // 2))]
        print(f"varipole animate (20 s run, 20 fps: 401 frames, 720x540 GIF): {statistics.median(walls):.2f} s")


if __name__ == "__main__":
    main()
