"""Benchmark of the PD-spectral synthesis: numpy path against compiled path, in one run.

Run from the repository root (not part of the test suite; needs numba)::

    python benchmarks/bench_synthesis.py [--repeats 21]

1. ``gains_from_spectrum`` and ``gains`` (which adds the poles' derivatives)
   for the paper's poles, ``paper_poles(2)`` (``paper-kinematic``) and
   ``paper_poles(3)`` (``paper-dynamic``), over 4097 stage times (one
   simulation chunk) and 40 001 (a 20 s run at 1 ms): medians of repeats on
   both paths, their ratio, and whether the gains are bitwise identical.
2. The crossover: the same for a few points, from which
   ``varipole.spectral.COMPILED_FROM`` is chosen.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _machine import describe, median_time

from varipole import _jit, spectral  # noqa: F401  (_jit loaded: the compiled path may run)
from varipole.poles import paper_poles


def on_path(compiled: bool, fn):
    """``fn`` run on the compiled path or on the numpy one."""

    def run():
        spectral.COMPILED_FROM = 1 if compiled else sys.maxsize
        return fn()

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    print(describe())
    threshold = spectral.COMPILED_FROM
    print(f"{'order':>5} {'points':>7} {'call':<20} {'numpy ms':>9} {'compiled ms':>11} {'ratio':>6}  bitwise")
    for order in (2, 3):
        schedule = paper_poles(order)
        for count in (4097, 40001):
            t = np.linspace(0.0, 20.0, count)
            rho = schedule.derivatives(t, order)
            calls = {"gains_from_spectrum": lambda rho=rho, t=t: spectral.gains_from_spectrum(rho, t=t),
                     "gains": lambda schedule=schedule, t=t: spectral.gains(schedule, t)}  # fmt: skip
            for name, fn in calls.items():
                numpy_ms = 1e3 * median_time(on_path(False, fn), args.repeats, warm_up=True)[0]
                compiled_ms = 1e3 * median_time(on_path(True, fn), args.repeats, warm_up=True)[0]
                same = np.array_equal(on_path(False, fn)(), on_path(True, fn)())
                print(f"{order:>5} {count:>7} {name:<20} {numpy_ms:>9.3f} {compiled_ms:>11.3f} "
                      f"{numpy_ms / compiled_ms:>5.1f}x  {'yes' if same else 'NO'}")  # fmt: skip
    print(f"\ncrossover (gains_from_spectrum); COMPILED_FROM = {threshold}")
    for order in (2, 3):
        for count in (1, 2, 4, 16, 64, 256):
            t = np.linspace(0.0, 20.0, count)
            rho = paper_poles(order).derivatives(t, order)

            def fn(rho=rho, t=t):
                return spectral.gains_from_spectrum(rho, t=t)

            numpy_ms = 1e3 * median_time(on_path(False, fn), args.repeats, warm_up=True)[0]
            compiled_ms = 1e3 * median_time(on_path(True, fn), args.repeats, warm_up=True)[0]
            print(f"{order:>5} {count:>7} {'':<20} {numpy_ms:>9.3f} {compiled_ms:>11.3f} {numpy_ms / compiled_ms:>5.1f}x")


if __name__ == "__main__":
    main()
