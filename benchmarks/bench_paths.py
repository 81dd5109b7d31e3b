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
4. The tracking target on limit-aware timed routes (paper's poles, exact
   model, 50 Hz, the ``all`` limits; torque for the dynamic model only):
   every route (a figure-eight, a noisy loop, an S with a cusp, a noisy S
   with a cusp) and model, under the default ``[control] hold`` (``auto``:
   the midpoint's, printed as ``midpoint*``) and under ``hold = "sample"``: commands
   cut after the first 2 s (target 0) and the largest error after settling
   (``metrics.settle_time``, half the run; target < 1e-4 m), each printed
   beside its target, with the largest error after 2 s
   (``--tracking-limits all torque kinematic tight-turn`` for the other limit sets).
5. Time scaling under saturation: every path and model of the comparison
   suite under its ``limits`` condition, the variable-poles law without and
   with ``[control] time_scaling`` (targets: the dynamic figure-eight ends
   within 1 cm with an RMS error over the last half below 1 mm; every run
   settles within 1 cm).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from _machine import describe, median_time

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
    d = np.linspace(0.0, 1.0, 60)
    noisy_s = np.vstack([np.column_stack([2 * d, 0.5 * np.sin(np.pi * d)]),
                         np.column_stack([2 - 1.5 * d[1:], -0.6 * np.sin(np.pi * d[1:])])])  # fmt: skip
    noisy_s = noisy_s + rng.normal(0.0, 0.003, noisy_s.shape)
    return {"figure-eight": (eight, None), "noisy-loop": (loop, 0.003), "s-cusp": (np.vstack([s_fwd, s_back]), None),
            "noisy-s-cusp": (noisy_s, 0.003)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--tracking-limits", nargs="+", default=["all"], choices=sorted(LIMITS),
                        help="limit sets of the tracking rows (default: all)")  # fmt: skip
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
    wall, _ = median_time(lambda: time_path(big, LIMITS["all"], robot, margin=MARGIN), args.repeats, warm_up=True)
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
    tracking(args.tracking_limits)
    time_scaling()


PAPER_POLES = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I", "-2 - 0.25*t"]
#: Targets of the tracking rows: no command cut after CUT_AFTER s, error after settling below ERROR_TARGET m.
CUT_AFTER, ERROR_TARGET = 2.0, 1e-4


def route_scenario(folder: Path, name: str, model: str, hold: str, limit_set: str = "all"):
    """The scenario of route ``name`` (written to ``folder`` as CSV), timed within the limits ``LIMITS[limit_set]``."""
    import warnings

    points, smoothing = routes()[name]
    route = folder / f"{name}.csv"
    route.write_text("x,y\n" + "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in points))
    limits = {k: v for k, v in vars(LIMITS[limit_set]).items()
              if v is not None and (model == "dynamic" or k != "wheel_torque")}  # fmt: skip
    table = {
        "name": name, "model": model, "duration": 1.0,
        "trajectory": {"type": "path", "file": route.name, "margin": MARGIN} | ({"smoothing": smoothing} if smoothing else {}),
        "poles": {"x": PAPER_POLES[: 2 if model == "kinematic" else 3]},
        "initial": {"x": float(points[0, 0]), "y": float(points[0, 1]), "theta": 0.0, "v": 0.0},
        "control": {"rate": 50.0, "hold": hold}, "limits": limits,
    }  # fmt: skip
    with warnings.catch_warnings():  # the first build learns the duration (a 1 s run ends before the route)
        warnings.simplefilter("ignore")
        timed = scenarios.from_dict(table, base=folder).trajectory
    start = timed.pieces[0].segment  # the robot starts on the route, at rest, along its fitted tangent
    x, y = start.curve(np.array([0.0]), 0)[0]
    dx, dy = start.curve(np.array([0.0]), 1)[0] * start.direction
    table["initial"] = {"x": float(x), "y": float(y), "theta": float(np.arctan2(dy, dx)), "v": 0.0}
    return scenarios.from_dict(table | {"duration": float(np.ceil(timed.end_time + 2.0))}, base=folder)


def tracking(limit_sets: list[str]) -> None:
    import tempfile

    print(f"{'route':<13} {'limits':<10} {'model':<9} {'hold':<9} {'T s':>6} {'cut after 2 s':>13} {'target':>6} "
          f"{'error after settling m':>22} {'target':>7} {'after 2 s m':>11}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for key in limit_sets:
            for name in ("figure-eight", "noisy-loop", "s-cusp", "noisy-s-cusp"):
                for model in ("kinematic", "dynamic"):
                    if model == "kinematic" and all(v is None for k, v in vars(LIMITS[key]).items() if k != "wheel_torque"):
                        continue  # nothing bounds the kinematic model's speed
                    for hold in ("sample", "auto"):  # auto, the default: the midpoint's here (it has a rate)
                        sc = route_scenario(Path(tmp), name, model, hold, key)
                        r = sc.simulate()
                        ran = r.info["hold"] + ("*" if hold == "auto" else "")
                        err, t = np.hypot(*r.position_error.T), r.t
                        cut = float(np.mean(r.signals["limit_ratio"][t >= CUT_AFTER] > 1.0 + 1e-12))
                        late = err[t >= sc.settle_time].max()
                        print(f"{name:<13} {key:<10} {model:<9} {ran:<9} {sc.trajectory.end_time:>6.2f} {cut:>13.4f} "
                              f"{'0':>6} {late:>22.2e} {ERROR_TARGET:>7.0e} {err[t >= CUT_AFTER].max():>11.2e}")  # fmt: skip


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
