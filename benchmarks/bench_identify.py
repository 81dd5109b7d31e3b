"""Identification of m, d, I against the truth (issue 18): accuracy, interval coverage, MuJoCo, tracking.

Usage: ``python benchmarks/bench_identify.py [--trials N] [--quick]``

1. The planned excitation (``varipole identify --plan`` defaults: 3 m x 3 m,
   1 m/s, 30 s at 50 Hz) drives the dynamic model plant of a robot the plan
   and the controller do not know (``[plant]`` mismatch). Each trial runs
   the loop with seeded sensor noise on ``v`` and ``ω`` of 1 % of their RMS
   (the controller sees it) and records the speeds with independent noise of
   the same size (seed 1000 + trial); the drive is then identified. Targets:
   ``m, I, d`` within 2 %, and each true value inside its 95 % interval in at
   least 90 of 100 trials.
2. The same plan on MuJoCo bodies (the default chassis, and the README's
   14 kg robot with its own plan), noise-free and with 1 % recorded noise:
   the identified parameters against ``mujoco_plant.equivalent_params``
   (wheel inertia folded in). Target: within 5 %.
3. ``paper-dynamic-mujoco`` with the identified robot as ``[robot]`` (the
   body kept as ``[plant]``) against the nominal one. Target: RMS error
   after t = 10 s at most the nominal's.

Prints the machine line first, then every figure and the targets.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import asdict, replace
from importlib import resources
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe  # noqa: E402

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from varipole.identify import Drive, identify, plan_excitation  # noqa: E402
from varipole.models import RobotParams  # noqa: E402
from varipole.scenarios import from_dict  # noqa: E402

TRUTH = RobotParams(mass=12.0, inertia=0.62, com_offset=0.07, wheel_radius=0.05, half_track=0.2)
NAMES = ("mass", "com_offset", "inertia")


def drive_of(result, *, sigma=(0.0, 0.0), seed=None) -> Drive:
    sg = result.signals
    pose = np.stack([sg["x"], sg["y"], sg["theta"]], axis=-1)
    d = Drive(result.t, sg["v"], sg["omega"], sg["tau_r"], sg["tau_l"], pose=pose, torque_hold="zoh", source="bench")
    return d if seed is None else d.with_noise(v=sigma[0], omega=sigma[1], seed=seed)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def model_trials(plan, trials: int) -> dict:
    base = dict(plan.scenario, plant={k: v for k, v in asdict(TRUTH).items()})
    clean = from_dict(base).simulate()
    sigma = (0.01 * rms(clean.signals["v"]), 0.01 * rms(clean.signals["omega"]))
    truth = {n: getattr(TRUTH, n) for n in NAMES}
    errors = {n: [] for n in NAMES}
    cover = {n: 0 for n in NAMES}
    all_cover = 0
    fit_times = []
    for i in range(trials):
        sc = from_dict(dict(base, sensors={"v": sigma[0], "omega": sigma[1], "seed": i}))
        res = sc.simulate()
        drive = drive_of(res, sigma=sigma, seed=1000 + i)
        t0 = time.perf_counter()
        fit = identify(drive, wheel_radius=TRUTH.wheel_radius, half_track=TRUTH.half_track)
        fit_times.append(time.perf_counter() - t0)
        inside = 0
        for n in NAMES:
            est = getattr(fit, n)
            errors[n].append(est.value / truth[n] - 1)
            if est.covers(truth[n]):
                cover[n] += 1
                inside += 1
        all_cover += inside == len(NAMES)
    return {"sigma": sigma, "errors": errors, "cover": cover, "all_cover": all_cover, "fit_time": statistics.median(fit_times)}


def mujoco_case(label: str, robot: RobotParams, plan) -> list[tuple]:
    from varipole.mujoco_plant import equivalent_params

    sc = from_dict(dict(plan.scenario, robot=asdict(robot), plant="mujoco"))
    res = sc.simulate()
    eq = equivalent_params(robot)
    sigma = (0.01 * rms(res.signals["v"]), 0.01 * rms(res.signals["omega"]))
    rows = []
    for noise, drive in (("none", drive_of(res)), ("1 %", drive_of(res, sigma=sigma, seed=7))):
        fit = identify(drive, wheel_radius=robot.wheel_radius, half_track=robot.half_track)
        rows.append((label, noise, {n: (getattr(fit, n).value, getattr(eq, n)) for n in NAMES}, fit))
    return rows


def tracking(identified: RobotParams) -> tuple[dict, dict]:
    text = (resources.files("varipole") / "builtin_scenarios" / "paper-dynamic-mujoco.toml").read_text()
    table = tomllib.loads(text)
    nominal = from_dict(table)
    body = dict(table["robot"])
    mine = from_dict(dict(table, plant={"kind": "mujoco", **body}, robot=asdict(identified)))
    assert mine.plant_robot == nominal.plant_robot  # the same body both times
    out = []
    for sc in (nominal, mine):
        r = sc.simulate()
        out.append({"rms_after_10s_mm": 1e3 * float(r.rms_error(after=10.0)), "max_after_10s_mm": 1e3 * float(r.max_error(after=10.0))})
    return out[0], out[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--quick", action="store_true", help="10 trials")
    args = parser.parse_args()
    trials = 10 if args.quick else args.trials
    print(describe())
    started = time.perf_counter()
    plan = plan_excitation()
    print(f"plan: {plan.scenario['description']}; predicted condition number {plan.predicted.condition_number:.3g}, "
          f"predicted relative std errors " + ", ".join(f"{e.name} {100 * e.std_error / e.value:.2g} %" for e in plan.predicted.estimates)
          + f" ({time.perf_counter() - started:.1f} s to plan)")  # fmt: skip

    m = model_trials(plan, trials)
    print(f"\n1. model plant, truth {asdict(TRUTH)} (the plan and the controller assume {asdict(RobotParams())})")
    print(f"   noise sigma v {m['sigma'][0]:.4g} m/s, omega {m['sigma'][1]:.4g} rad/s (1 % of RMS), {trials} trials, "
          f"median fit time {1e3 * m['fit_time']:.0f} ms")  # fmt: skip
    print(f"   {'param':<11} {'median err %':>12} {'max |err| %':>12} {'inside 95 % CI':>15}")
    ok_acc = ok_cov = True
    for n in NAMES:
        e = np.array(m["errors"][n]) * 100
        print(f"   {n:<11} {np.median(e):>12.3f} {np.abs(e).max():>12.3f} {m['cover'][n]:>10} / {trials}")
        ok_acc &= bool(np.abs(e).max() <= 2.0)
        ok_cov &= m["cover"][n] >= 0.9 * trials
    print(f"   all three inside together: {m['all_cover']} / {trials}")

    print("\n2. MuJoCo bodies against equivalent_params (wheel inertia folded in)")
    print(f"   {'body':<22} {'noise':<6} " + " ".join(f"{n + ' (fit / equiv, err %)':>36}" for n in NAMES))
    ok_mj = True
    first_fit = None
    other = RobotParams(mass=14.0, inertia=0.8, com_offset=0.08, wheel_radius=0.075, half_track=0.25)
    other_plan = plan_excitation(robot=replace(RobotParams(), wheel_radius=0.075, half_track=0.25))
    for label, robot, p in (("default chassis", RobotParams(), plan), ("14 kg robot", other, other_plan)):
        for label_, noise, vals, fit in mujoco_case(label, robot, p):
            cells = []
            for n in NAMES:
                f, t = vals[n]
                err = 100 * (f / t - 1)
                ok_mj &= abs(err) <= 5.0
                cells.append(f"{f:.5g} / {t:.5g} ({err:+.2f})")
            print(f"   {label_:<22} {noise:<6} " + " ".join(f"{c:>36}" for c in cells))
            if first_fit is None and label == "default chassis" and noise == "1 %":
                first_fit = fit

    print("\n3. paper-dynamic-mujoco: nominal [robot] against the identified one (default chassis, 1 % noise fit)")
    nominal, mine = tracking(first_fit.robot)
    print(f"   nominal    RMS after 10 s {nominal['rms_after_10s_mm']:.4f} mm, max {nominal['max_after_10s_mm']:.4f} mm")
    print(f"   identified RMS after 10 s {mine['rms_after_10s_mm']:.4f} mm, max {mine['max_after_10s_mm']:.4f} mm "
          f"(ratio {mine['rms_after_10s_mm'] / nominal['rms_after_10s_mm']:.4f})")  # fmt: skip
    ok_track = mine["rms_after_10s_mm"] <= nominal["rms_after_10s_mm"]

    print("\ntargets")
    print(f"   model plant: m, I, d within 2 % in every trial: {'PASS' if ok_acc else 'FAIL'}")
    print(f"   model plant: truth inside the 95 % interval in >= 90 % of trials, each parameter: {'PASS' if ok_cov else 'FAIL'}"
          + ("" if trials >= 100 else f" (on {trials} trials; the target is stated for 100)"))
    print(f"   MuJoCo: within 5 % of the equivalent parameters: {'PASS' if ok_mj else 'FAIL'}")
    print(f"   paper-dynamic-mujoco tracks at least as well with the identified robot: {'PASS' if ok_track else 'FAIL'}")
    print(f"total {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
