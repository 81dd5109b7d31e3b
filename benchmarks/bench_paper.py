"""Benchmark: simulate the paper's two scenarios, varipole RK4 beside scipy DOP853.

Run from the repository root (not part of the test suite)::

    python benchmarks/bench_paper.py [--repeats 7]

For each scenario it prints, measured in this one run, the median wall time
of the integration (after one warm-up run, so numba's compile or cache load
is excluded; the first-run cost is printed apart) and the largest error
against the analytic solution of the designed error equation, for

* varipole ``rk4`` (dt = 1 ms, compiled backend),
* varipole ``rk4`` (dt = 1 ms, pure numpy backend),
* scipy ``solve_ivp`` DOP853 with ``rtol = 1e-9`` on the same closed loop
  (the same right-hand side, evaluated by scipy),

and the ratio of each time to varipole's compiled one.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _machine import describe, median_time

from varipole.scenarios import builtin


def analytic_error(scenario, t: np.ndarray) -> np.ndarray:
    """Solution of the designed error equation for the paper's poles, shape (T, 2).

    Fundamental solutions: ``exp(-s) cos s``, ``exp(-s) sin s`` with
    ``s = t + t^2/8`` and, for the dynamic model, ``exp(-2t - t^2/8)``.
    The coefficients are fitted to the initial errors and their derivatives.
    """
    i = scenario.initial
    flag0 = scenario.trajectory.flag(0.0, 3)  # (3, 2)
    c, s = np.cos(i["theta"]), np.sin(i["theta"])
    z = np.array([[i["x"], i["y"]], [i["v"] * c, i["v"] * s]])
    if scenario.model == "dynamic":
        a, v, w = i["a"], i["v"], i["omega"]
        z = np.vstack([z, [a * c - v * w * s, a * s + v * w * c]])
    e0 = z - flag0[: len(z)]  # rows: e, e', (e'')
    sv = t + t**2 / 8  # s' = 1 + t/4, s'' = 1/4
    modes = [np.exp(-sv) * np.cos(sv), np.exp(-sv) * np.sin(sv)]
    # value, first and second derivative of each mode at t = 0:
    # (e^-s cos s)'' = -s''(cos s + sin s)e^-s + 2 s'^2 sin s e^-s -> -1/4
    # (e^-s sin s)'' =  s''(cos s - sin s)e^-s - 2 s'^2 cos s e^-s -> 1/4 - 2
    m0 = [[1.0, -1.0, -0.25], [0.0, 1.0, 0.25 - 2.0]]
    if scenario.model == "dynamic":
        modes.append(np.exp(-2 * t - t**2 / 8))  # g' = -2 - t/4, g'' = -1/4
        m0.append([1.0, -2.0, -0.25 + 4.0])
    n = len(modes)
    W = np.array(m0)[:, :n].T  # W[j, k] = d^j mode_k (0)
    coef = np.linalg.solve(W, e0)  # (n, 2)
    return np.stack(modes, axis=-1) @ coef


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    print(describe())
    print(f"{'scenario':<16} {'method':<28} {'median s':>10} {'ratio':>8} {'max |e - e_ode| (m)':>20}")
    for name in ("paper-kinematic", "paper-dynamic"):
        sc = builtin(name)
        start = time.perf_counter()
        sc.simulate(backend="numba")
        first = time.perf_counter() - start
        runs = {
            "varipole rk4 dt=1ms numba": lambda: sc.simulate(backend="numba"),
            "varipole rk4 dt=1ms numpy": lambda: sc.simulate(backend="numpy"),
            "scipy DOP853 rtol=1e-9": lambda: sc.simulate(method="dop853", rtol=1e-9, atol=1e-12),
        }
        base = None
        for label, fn in runs.items():
            reps = args.repeats if "numpy" not in label else max(3, args.repeats // 2)
            med, res = median_time(fn, reps)
            base = base or med
            err = np.abs(res.position_error - analytic_error(sc, res.t)).max()
            print(f"{name:<16} {label:<28} {med:>10.4f} {med / base:>8.1f} {err:>20.2e}")
        print(f"{name:<16} {'(first numba run, this process)':<28} {first:>10.4f}")


if __name__ == "__main__":
    main()
