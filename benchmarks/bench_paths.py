"""Benchmark of the limit-aware timing: duration against toppra's optimum, timing cost, tracking of the result.

Run from the repository root (not part of the test suite; needs toppra and numba)::

    python benchmarks/bench_paths.py [--repeats 5]

1. Routes (a figure-eight, a noisy recorded loop, an S with a cusp) under
   four sets of limits: varipole's duration, toppra's time-optimal one for
   the same path, limits and margin (constraints from the flatness maps,
   tests/paths_support.py), their ratio (target <= 1.15) and the largest
   demand/limit ratio on the dense check grid (target <= margin).
2. The wall time of timing a 1000-point route (median of repeats; target < 1 s).
3. The timed figure-eight tracked by the dynamic law (paper's poles, exact
   model, 50 Hz, the route's limits): commands cut after the first 2 s,
   largest error after settling (duration / 2) and over the cruise.
4. Time scaling under saturation: every path and model of the comparison
   suite under its ``limits`` condition, the variable-poles law without and
   with ``[control] time_scaling`` (targets: the dynamic figure-eight ends
   within 1 cm with an RMS error over the last half below 1 mm; every run
   settles within 1 cm).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _machine import describe

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from paths_support import toppra_duration  # noqa: E402

from varipole import scenarios  # noqa: E402
from varipole.hardware import Limits  # noqa: E402
from varipole.models import RobotParams  # noqa: E402
from varipole.paths import path_from_points, time_path  # noqa: E402

MARGIN = 0.8
LIMITS = {
    "all": Limits(wheel_torque=0.5, wheel_speed=10.0, linear_acceleration=1.0, angular_acceleration=4.0),
    "torque": Limits(wheel_torque=0.3),
    "kinematic": Limits(wheel_speed=8.0, linear_acceleration=0.5, angular_acceleration=1.0),
    "tight-turn": Limits(wheel_speed=10.0, linear_acceleration=1.0, angular_acceleration=0.5),
}


def routes() -> dict[str, tuple[np.ndarray, float | None]]:
    a = np.linspace(0.0, 2 * np.pi, 41)
    eight = np.column_stack([2 * np.sin(a), np.sin(2 * a)])
    rng = np.random.default_rng(0)
    b = np.linspace(0.0, 1.8 * np.pi, 300)
    loop = np.column_stack([1.5 * np.cos(b), np.sin(b)]) + rng.normal(0.0, 0.003, (b.size, 2))
    c = np.linspace(0.0, 1.0, 15)
    s_fwd = np.column_stack([2 * c, 0.5 * np.sin(np.pi * c)])
    s_back = np.column_stack([2 - 1.2 * c[1:], 0.4 * np.sin(np.pi * c[1:])])  # reverses at (2, 0)
    return {"figure-eight": (eight, None), "noisy-loop": (loop, 0.003), "s-cusp": (np.vstack([s_fwd, s_back]), None)}


def median_s(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(describe())
    robot = RobotParams()
    print(f"{'route':<13} {'limits':<11} {'segments':>8} {'varipole s':>10} {'toppra s':>9} {'ratio':>6} "
          f"{'peak/limit':>10}  binding")  # fmt: skip
    for name, (points, smoothing) in routes().items():
        path = path_from_points(points, smoothing=smoothing)
        for key, limits in LIMITS.items():
            timed = time_path(path, limits, robot, margin=MARGIN)
            optimum = sum(toppra_duration(seg, limits, robot, MARGIN) for seg in path.segments)
            print(f"{name:<13} {key:<11} {len(path.segments):>8} {timed.end_time:>10.3f} {optimum:>9.3f} "
                  f"{timed.end_time / optimum:>6.3f} {timed.info['peak_ratio']:>10.4f}  {timed.info['binding']}")
    a = np.linspace(0.0, 2 * np.pi, 1000)
    big = np.column_stack([2 * np.sin(a), np.sin(2 * a)])
    wall = median_s(lambda: time_path(big, LIMITS["all"], robot, margin=MARGIN), args.repeats)
    print(f"timing a 1000-point route: {wall:.3f} s (median of {args.repeats}; target < 1 s)")

    sc = scenarios.load(ROOT / "docs" / "examples" / "route-figure-eight.toml")
    result = sc.simulate()
    err = np.hypot(*result.position_error.T)
    t = result.t
    ratio = result.signals.get("limit_ratio")
    cut = float(np.mean(ratio[result.t >= 2.0] > 1.0 + 1e-12)) if ratio is not None else float("nan")
    end = sc.trajectory.end_time
    print(f"tracking {sc.name}: duration {end:.3f} s, commands cut after 2 s {cut:.4f} (fraction of samples), "
          f"max error after {sc.settle_time:g} s {err[t >= sc.settle_time].max():.2e} m, "
          f"over [5, {end - 2:.0f}] s {err[(t >= 5) & (t <= end - 2)].max():.2e} m, final {err[-1]:.2e} m")
    relaxed = replace(sc, trajectory=time_path(path_from_points(routes()["figure-eight"][0]), sc.limits, sc.robot,
                                               margin=MARGIN, smooth_time=0.5))  # fmt: skip
    r2 = relaxed.simulate()
    e2 = np.hypot(*r2.position_error.T)
    print(f"  with smooth_time = 0.5 s: duration {relaxed.trajectory.end_time:.3f} s, max error after "
          f"{sc.settle_time:g} s {e2[r2.t >= sc.settle_time].max():.2e} m")
    time_scaling()


def time_scaling() -> None:
    from varipole.compare.suite import CONDITIONS, MODELS, SUITE_TRAJECTORIES
    from varipole.paths._scaling import TimeScaledTrajectory

    limits = next(c for c in CONDITIONS if c.name == "limits")
    print(f"{'suite path':<13} {'model':<9} {'scaling':<7} {'final m':>9} {'rms 2nd half m':>14} {'cut':>6} {'s(T)/T':>7}")
    for traj in SUITE_TRAJECTORIES:
        for model in MODELS:
            sc = limits.apply(traj, scenarios.from_dict(traj.table(model)))
            for scaled in (False, True):
                run = replace(sc, trajectory=TimeScaledTrajectory(sc.trajectory)) if scaled else sc
                r = run.simulate()
                e = np.hypot(*r.position_error.T)
                rms = float(np.sqrt(np.mean(e[r.t >= sc.duration / 2] ** 2)))
                ratio = run.trajectory.clock.history()[1][-1] / sc.duration if scaled else 1.0
                print(f"{traj.name:<13} {model:<9} {'on' if scaled else 'off':<7} {e[-1]:>9.2e} {rms:>14.2e} "
                      f"{r.info['saturated_fraction']:>6.3f} {ratio:>7.4f}")


if __name__ == "__main__":
    main()
