"""Benchmark: issue 17's targets, integral action against disturbances (and the estimator against noise).

Run from the repository root (not part of the test suite)::

    python benchmarks/bench_integral.py [--repeats 3] [--no-mujoco]

Prints, measured in this one run:

* a 0.5 N drag on the dynamic model plant (``paper-dynamic``): the error
  after 10 s without integral action beside the quasi-static lag
  ``(α3/α1) δ`` (``δ = drag / m``) it should equal; with integral action but
  the disturbance observer off (``disturbance_observer = 0``) beside the
  quasi-static residual ``δ |(α4/α1)'|`` it should be near; with integral
  action and the observer (the default), max over ``t >= 10 s`` and at 10 s
  and 20 s, beside the target (1e-5 m); the compiled and numpy backends'
  agreement on that run; the median wall time with and without integral
  action (compiled, after a warm-up);
* other disturbances (slope, wheel torque bias, a mix; both models): max
  error over ``t >= 10 s`` beside the target;
* ``paper-dynamic-mujoco``: RMS error over ``t >= 10 s`` and the peak wheel
  torque without and with integral action, and their ratios;
* the comparison suite's ``noise`` condition (four paths, both models, seed
  2026): mean effort and mean RMS error over the last half of the variable-pole
  law, its variants (``integral``, ``flat-kalman``, ``flat-kalman-bounded``) and
  the baselines tuned to the initial poles, with each effort's ratio to the
  best baseline's, and the issue's targets (effort within 2x, RMS no worse
  than 0.61 mm) beside the estimator variants'.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _machine import describe, median_time

from varipole.scenarios import builtin, from_dict
from varipole.spectral import gains


#: Issue 17's targets.
DISTURBED_TARGET = 1e-5  # m, max error over t >= 10 s with integral action
MUJOCO_RMS_TARGET, MUJOCO_PEAK_RATIO = 0.2e-3, 1.2  # m; peak torque against the paper law's
NOISE_EFFORT_RATIO, NOISE_RMS_TARGET = 2.0, 0.61e-3  # against the best initial-tuned baseline; m


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def variant(name: str, *, integral: bool, plant: dict | None = None, observer: float | None = None):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in builtin(name).source.items()}
    d["poles"]["integral"] = integral
    if observer is not None:
        d["poles"]["disturbance_observer"] = observer
    if plant is not None:
        d["plant"] = plant
    return from_dict(d)


def distance(res) -> np.ndarray:
    return np.hypot(res.signals["e1"], res.signals["e2"])


def at(res, t: float) -> float:
    return float(distance(res)[int(round(t / (res.t[1] - res.t[0])))])


def drag(repeats: int) -> None:
    print("\n0.5 N drag on the dynamic model plant (paper-dynamic, dt = 1 ms)")
    base = builtin("paper-dynamic")
    alpha = gains(base.poles_x, 10.0)
    lag = alpha[2] / alpha[0] * 0.5 / base.plant_robot.mass
    runs = {}
    for key, integral, observer in (("paper law", False, None), ("no observer", True, 0.0), ("integral", True, None)):
        sc = variant("paper-dynamic", integral=integral, plant={"drag": 0.5}, observer=observer)
        wall, res = median_time(lambda sc=sc: sc.simulate(), repeats, warm_up=True)
        runs[key] = (wall, res, sc)
        e = distance(res)[res.t >= 10.0]
        print(f"  {key:<11} |e|(10 s) = {at(res, 10.0):.3e} m  max t>=10 = {e.max():.3e} m  |e|(20 s) = "
              f"{at(res, 20.0):.3e} m  median wall {wall * 1e3:.1f} ms  backend {res.info['backend']}")
    print(f"  quasi-static lag (α3/α1)(10 s) δ = {lag:.3e} m; paper law / lag = {at(runs['paper law'][1], 10.0) / lag:.3f}")
    sc_i = runs["integral"][2]
    ratio = [(lambda a: a[3] / a[0])(gains(sc_i.poles_x, t)) for t in (10.0 - 1e-4, 10.0 + 1e-4)]
    delta = 0.5 / base.plant_robot.mass
    print(f"  no observer: quasi-static residual δ |(α4/α1)'|(10 s) = {delta * abs(ratio[1] - ratio[0]) / 2e-4:.3e} m "
          "(the drag biases the law's own z'' by δ(cos θ, sin θ), which α4(t) multiplies)")
    worst = distance(runs["integral"][1])[runs["integral"][1].t >= 10.0].max()
    print(f"  TARGET max |e| over t >= 10 s with integral action: {worst:.3e} m against < {DISTURBED_TARGET:.0e} m: "
          f"{verdict(worst < DISTURBED_TARGET)}")
    print(f"  integral / paper law at 10 s = {at(runs['integral'][1], 10.0) / at(runs['paper law'][1], 10.0):.2e}; "
          f"wall-time ratio integral / paper = {runs['integral'][0] / runs['paper law'][0]:.2f}")
    numpy_run = runs["integral"][2].simulate(backend="numpy")
    print(f"  integral run, compiled vs numpy backend: max |Δy| = {np.abs(numpy_run.y - runs['integral'][1].y).max():.2e}")


def other_disturbances() -> None:
    print(f"\nother disturbances on the model plants: max |e| over t >= 10 s and |e|(20 s); target < {DISTURBED_TARGET:.0e} m")
    mixed = {"drag": 0.2, "slope": 0.03, "slope_direction": -1.0, "torque_bias": [-0.01, 0.01], "viscous": 0.3}
    cases = (("paper-dynamic", {"slope": 0.01, "slope_direction": 2.0}), ("paper-dynamic", {"slope": 0.05}),
             ("paper-dynamic", {"torque_bias": [0.01, -0.005]}), ("paper-dynamic", mixed),
             ("paper-kinematic", {"drag": 0.5}), ("paper-kinematic", {"slope": 0.01, "slope_direction": 2.0}),
             ("paper-kinematic", {"torque_bias": [0.01, -0.005]}), ("paper-kinematic", mixed))  # fmt: skip
    for name, plant in cases:
        cells, worst = [], 0.0
        for integral in (False, True):
            res = variant(name, integral=integral, plant=plant).simulate()
            worst = distance(res)[res.t >= 10.0].max()
            cells.append(f"{worst:.3e} m, {at(res, 20.0):.3e} m")
        print(f"  {name:<16} {str(plant):<44} paper law {cells[0]}  integral {cells[1]}  {verdict(worst < DISTURBED_TARGET)}")


def mujoco() -> None:
    print("\npaper-dynamic-mujoco (caster drag about 0.33 N)")
    out = {}
    for integral in (False, True):
        res = variant("paper-dynamic-mujoco", integral=integral).simulate()
        rms = float(np.sqrt(np.mean(distance(res)[res.t >= 10.0] ** 2)))
        peak = float(max(np.abs(res.signals["tau_r"]).max(), np.abs(res.signals["tau_l"]).max()))
        out[integral] = (rms, peak)
        label = "integral" if integral else "paper law"
        print(f"  {label:<10} RMS t>=10 = {rms * 1e3:.3f} mm  peak |tau| = {peak:.4f} N m")
    print(f"  ratios integral / paper: RMS {out[True][0] / out[False][0]:.3f}, peak torque {out[True][1] / out[False][1]:.3f}")
    print(f"  TARGET RMS < {MUJOCO_RMS_TARGET * 1e3:.1f} mm: {verdict(out[True][0] < MUJOCO_RMS_TARGET)}; peak torque "
          f"<= {MUJOCO_PEAK_RATIO:.1f} x the paper law's: {verdict(out[True][1] <= MUJOCO_PEAK_RATIO * out[False][1])}")


def noise_suite() -> None:
    from varipole.compare import CONDITIONS, run_suite

    print("\nsuite, noise condition (50 Hz; 2 mm, 5 mrad, dynamic + 5 mm/s, 10 mrad/s; seed 2026), rule 'initial'")
    keys = ["variable-poles", "integral", "flat-kalman", "flat-kalman-bounded", "constant-poles", "kanayama",
            "fierro-lewis", "ltv-lqr"]  # fmt: skip
    start = time.perf_counter()
    suite = run_suite(conditions=[c for c in CONDITIONS if c.name == "noise"], controllers=keys, rules=["initial"], jobs=2)
    print(f"  ({len(suite.runs)} runs in {time.perf_counter() - start:.0f} s)")
    for model in ("kinematic", "dynamic"):
        rows = {}
        for key in keys:
            runs = [r for r in suite.runs if r.model == model and r.controller == key]
            if runs:
                rows[key] = (statistics.mean(r.effort for r in runs), statistics.mean(r.rms_late for r in runs),
                             all(r.status == "ok" for r in runs))  # fmt: skip
        best = min(v[0] for k, v in rows.items() if k in ("constant-poles", "kanayama", "fierro-lewis", "ltv-lqr"))
        for key, (eff, rms, ok) in rows.items():
            target = ""
            if key.startswith("flat-kalman"):
                target = (f"  TARGET <= {NOISE_EFFORT_RATIO:g} x and <= {NOISE_RMS_TARGET * 1e3:.2f} mm: "
                          f"{verdict(ok and eff <= NOISE_EFFORT_RATIO * best and rms <= NOISE_RMS_TARGET)}")
            print(f"  {model:<9} {key:<20} mean effort {eff:.4g} ({eff / best:5.2f} x best baseline)  "
                  f"mean RMS last half {rms * 1e3:.3f} mm{'' if ok else '  (a run failed)'}{target}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-mujoco", action="store_true")
    ap.add_argument("--no-suite", action="store_true", help="skip the comparison suite's noise condition (3 min)")
    args = ap.parse_args()
    print(describe())
    drag(args.repeats)
    other_disturbances()
    if not args.no_mujoco:
        mujoco()
    if not args.no_suite:
        noise_suite()


if __name__ == "__main__":
    main()
