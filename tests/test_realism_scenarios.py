"""The real-robot scenarios end to end: built-ins, mismatch, stops, reversals, cusps, the CLI, validation.

Oracles: the limits checked on the run's applied commands with the wheel map
``(v ± b ω)/r``; the analytic solution of the designed error equation
(conftest's ``designed_error`` with the paper's dynamic modes) for the
reversed S-curve; the stop-and-go trajectory's speed written out by hand,
``|z_d'| = s'(t) sqrt(1 + 0.36 cos²(2 s(t)))`` with ``s' = 0.1 (1 - t/10)²``,
for the time at which the ``error`` policy must stop; an a-priori bound on
the guarded turning command, ``|ω| <= |(ux, uy)| / max(|v|, v_min)`` with
``|(ux, uy)| <= |z_d''| + α1 |e| + α2 |e'|`` and the paper's closed-form
gains ``α1 = 2a²``, ``α2 = 2a - 0.25/a``, ``a = 1 + t/4`` (METHOD §3);
the noise level as the yardstick of the tracking error; bitwise
reproducibility from the seed; one faulty key per invalid table.

Tracking errors are computed from the true pose and the trajectory at the
same time (the logged ``e1, e2`` of sampled runs are off, see
test_sampled.py).
"""

from __future__ import annotations

import copy
import functools
import importlib.util
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import brentq

from varipole._errors import ScenarioError, SimulationError
from varipole._outdir import write_manifest
from varipole.controllers import DynamicFlatnessController
from varipole.models import DynamicPlant, RobotParams
from varipole.scenarios import builtin, builtin_names, from_dict
from varipole.simulation import simulate

HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
SUBPROCESS_TIMEOUT = 120

#: Slack on a limit (the applied command is computed in floating point), relative.
LIMIT_RTOL = 1e-9
#: Wheel speeds of the dynamic model are states, predicted one period ahead: relative slack on the true ones.
WHEEL_STATE_RTOL = 1e-3
#: Final position error through a cusp (m), from the issue.
CUSP_FINAL_TOL = 0.01
#: Peak turning rate through a cusp (rad/s).
CUSP_OMEGA_MAX = 10.0
#: Reversed S-curve against the designed error equation (m): RK4 at 1 ms, as for the forward runs.
ERROR_ODE_TOL = 1e-8
#: Noise-driven tracking error after the transient, in units of the position noise σ.
NOISE_RMS_FACTOR = 5.0
NOISE_MAX_FACTOR = 10.0
#: Position noise bound used in the guarded-command bound: 6σ per axis.
NOISE_BOUND_SIGMAS = 6.0

PAIR = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
THIRD = "-2 - 0.25*t"


def tracking_error(sc, r):
    """``|z(t) - z_d(t)|`` from the true pose, shape ``(T,)``."""
    return np.linalg.norm(r.y[..., :2] - sc.trajectory(r.t), axis=-1)


def _merge(base, patch):
    """Deep-merge ``patch`` into a copy of ``base`` (tables merge, other values replace)."""
    out = copy.deepcopy(base)
    for k, v in patch.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


@functools.cache
def run_builtin(name):
    sc = builtin(name)
    if sc.plant_kind == "mujoco":
        from varipole.mujoco_plant import simulate_mujoco

        return sc, simulate_mujoco(sc)
    return sc, sc.simulate()


def assert_within_limits(sc, r):
    """Every applied command within every limit of the scenario."""
    lim, g = sc.limits, sc.robot
    if not lim.active:
        return
    period = r.info["control_period"]
    steps = max(1, round((r.t[1] - r.t[0]) / period))  # control samples between two outputs
    if sc.model == "kinematic":
        v, om = r.u[..., 0], r.u[..., 1]
        if lim.wheel_speed is not None:
            wheels = np.maximum(np.abs(v + g.half_track * om), np.abs(v - g.half_track * om)) / g.wheel_radius
            assert wheels.max() <= lim.wheel_speed * (1 + LIMIT_RTOL)
        for key, x in (("linear_acceleration", v), ("angular_acceleration", om)):
            if getattr(lim, key) is not None:
                assert np.abs(np.diff(x)).max() <= getattr(lim, key) * period * steps * (1 + LIMIT_RTOL) + 1e-15
    else:
        if lim.wheel_torque is not None:
            assert np.abs(r.u).max() <= lim.wheel_torque * (1 + LIMIT_RTOL)
        if lim.wheel_speed is not None and sc.plant_robot == sc.robot and sc.plant_kind == "model":
            v, om = r.y[..., 3], r.y[..., 4]
            wheels = np.maximum(np.abs(v + g.half_track * om), np.abs(v - g.half_track * om)) / g.wheel_radius
            assert wheels.max() <= lim.wheel_speed * (1 + WHEEL_STATE_RTOL)


# --- every built-in -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_runs_with_finite_results_and_commands_within_limits(name):
    sc = builtin(name)
    if sc.plant_kind == "mujoco" and not HAS_MUJOCO:
        pytest.skip("needs mujoco")
    sc, r = run_builtin(name)
    assert r.t[-1] == pytest.approx(sc.duration, rel=1e-12)
    for arr in (r.y, r.c, r.u):
        assert np.all(np.isfinite(arr))
    assert np.all(np.isfinite(tracking_error(sc, r)))
    assert_within_limits(sc, r)
    sampled = sc.control.rate is not None or sc.sensors.active or sc.limits.active or sc.plant_kind == "mujoco"
    assert r.info["sampled"] == sampled
    if sc.limits.active:
        assert 0.0 <= r.info["saturated_fraction"] <= 1.0


@pytest.mark.parametrize("name", [n for n in builtin_names() if n != "parallel-park"])
def test_every_builtin_tracks_after_its_settle_time(name):
    """All but the cusp end tracking within 1 cm after the transient (the cusp has its own test)."""
    sc, r = run_builtin(name)
    assert tracking_error(sc, r)[r.t >= sc.settle_time].max() < 0.01


def test_paper_kinematic_50hz_is_sampled_at_50hz_with_a_delay():
    sc, r = run_builtin("paper-kinematic-50hz")
    assert (sc.control.rate, sc.control.delay) == (50.0, 1)
    assert r.info["control_period"] == pytest.approx(0.02)
    ideal_sc, ideal = run_builtin("paper-kinematic")
    e, e_ideal = tracking_error(sc, r), tracking_error(ideal_sc, ideal)
    after = r.t >= sc.settle_time
    assert e[after].max() > 100 * e_ideal[after].max()  # the hold and the delay cost accuracy ...
    assert e[after].max() < 5e-3  # ... millimetres


def test_paper_dynamic_limits_saturates_and_recovers():
    sc, r = run_builtin("paper-dynamic-limits")
    assert r.info["saturated_fraction"] > 0.01 and r.info["peak_limit_ratio"] > 1.0
    e = tracking_error(sc, r)
    assert e[0] > 0.4  # 0.5 m off at the start
    assert e[r.t >= 10.0].max() < 1e-3


def test_paper_dynamic_noise_mismatch_records_its_seed_and_tracks_within_the_noise():
    sc, r = run_builtin("paper-dynamic-noise-mismatch")
    assert r.info["seed"] == 2026 == sc.sensors.seed
    assert (sc.plant_robot.mass, sc.robot.mass) == (12.0, 10.0)
    sigma = sc.sensors.x
    e = tracking_error(sc, r)[r.t >= sc.settle_time]
    assert np.sqrt(np.mean(e**2)) < NOISE_RMS_FACTOR * sigma
    assert e.max() < NOISE_MAX_FACTOR * sigma


# --- model mismatch ---------------------------------------------------------------------------------------

def _mismatch_dict(oracle, duration=20.0, **plant):
    d = oracle.paper_dict("dynamic")
    d.update(duration=duration, robot={"inertia": 0.6})
    if plant:
        d["plant"] = plant
    return d


def test_plant_table_overrides_the_simulated_robot_only(oracle):
    sc = from_dict(_mismatch_dict(oracle, mass=12.0))
    assert sc.robot == RobotParams(inertia=0.6)
    assert sc.plant_robot == RobotParams(mass=12.0, inertia=0.6)  # the rest inherited from [robot]
    assert sc.plant().params == sc.plant_robot
    assert sc.controller().params == sc.robot
    assert sc.plant_kind == "model"


@pytest.fixture(scope="module")
def mismatch_run(oracle):
    sc = from_dict(_mismatch_dict(oracle, mass=12.0))
    return sc, sc.simulate()


def test_mismatch_run_is_the_heavier_plant_under_the_believing_controller(oracle, mismatch_run):
    sc, r = mismatch_run
    y0, c0 = sc.initial_state()
    heavy = RobotParams(mass=12.0, inertia=0.6)
    ctrl = DynamicFlatnessController(sc.trajectory, sc.poles_x, params=RobotParams(inertia=0.6), v_min=sc.control.v_min)
    ref = simulate(DynamicPlant(heavy), ctrl, y0, c0, duration=sc.duration, dt=sc.dt, sample_dt=sc.sample_dt)
    np.testing.assert_allclose(r.y, ref.y, rtol=0, atol=1e-12)


def test_mismatch_stays_bounded_and_tracks(oracle, mismatch_run):
    sc, r = mismatch_run
    exact = from_dict(_mismatch_dict(oracle)).simulate()
    e, e_exact = tracking_error(sc, r), tracking_error(sc, exact)
    late = r.t >= 10.0
    assert np.all(np.isfinite(r.y))
    assert e[late].max() < 1e-3  # the feedback absorbs a 20 % mass error (METHOD's law is exact only on the model)
    assert e[late].max() > 1e3 * e_exact[late].max()  # but it is visible


@pytest.mark.parametrize(("plant", "key", "rule"), [
    ({"mass": -1.0}, "plant.mass", "must be positive and finite"),
    ({"mass": 0.0}, "plant.mass", "must be positive and finite"),
    ({"inertia": "heavy"}, "plant.inertia", "must be a number"),
    ({"com_offset": -0.01}, "plant.com_offset", "must be finite and >= 0"),
    ({"wheel_radius": math.inf}, "plant.wheel_radius", "must be finite"),
    ({"half_track": True}, "plant.half_track", "must be a number"),
    ({"tyres": 4}, "plant.tyres", "unknown key"),
    ({"kind": "x"}, "plant.kind", "must be one of 'model', 'mujoco'"),
    ({"kind": 3}, "plant.kind", "must be a string"),
    ("submarine", "plant", "must be one of 'model', 'mujoco'"),
    (5, "plant", "must be a string"),
])  # fmt: skip
def test_plant_errors_name_the_key(oracle, plant, key, rule):
    d = oracle.paper_dict("dynamic")
    d["plant"] = plant
    with pytest.raises(ScenarioError, match=rf"^`{re.escape(key)}`: {re.escape(rule)}"):
        from_dict(d)


@pytest.mark.parametrize("plant", ["mujoco", {"kind": "mujoco", "mass": 12.0}, {"kind": "model"}])
def test_plant_kind_is_read(oracle, plant):
    d = oracle.paper_dict("dynamic")
    d["plant"] = plant
    sc = from_dict(d)
    assert sc.plant_kind == (plant if isinstance(plant, str) else plant["kind"])


def test_empty_plant_table_means_no_mismatch(oracle):
    d = oracle.paper_dict("dynamic")
    d["plant"] = {}
    sc = from_dict(d)
    assert sc.plant_robot == sc.robot and sc.plant_kind == "model"


# --- the hidden-scenario checks: noise, mismatch, limits and sampled control together ---------------------

def _combo_dict(duration=20.0, seed=2026):
    """The paper's dynamic run at 100 Hz, noisy, 20 % heavier than believed, with all four limits."""
    return {
        "name": "combo", "model": "dynamic", "duration": duration,
        "trajectory": {"x": "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "y": "-3e-4*t**3 + 9e-3*t**2"},
        "poles": {"x": PAIR + [THIRD]},
        "initial": {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05},
        "control": {"rate": 100.0},
        "sensors": {"seed": seed, "x": 0.001, "y": 0.001, "theta": 0.002, "v": 0.002, "omega": 0.005},
        "plant": {"mass": 12.0, "inertia": 0.6},
        "limits": {"wheel_torque": 0.6, "wheel_speed": 8.0, "linear_acceleration": 0.3, "angular_acceleration": 3.0},
    }  # fmt: skip


@pytest.fixture(scope="module")
def combo_run():
    sc = from_dict(_combo_dict())
    return sc, sc.simulate()


def test_combined_realism_keeps_the_limits_and_tracks_within_the_noise(combo_run):
    sc, r = combo_run
    assert r.info["saturated_fraction"] > 0.01  # the limits bind
    assert np.abs(r.u).max() <= 0.6 * (1 + LIMIT_RTOL)
    sigma = sc.sensors.x
    e = tracking_error(sc, r)[r.t >= 10.0]
    assert np.sqrt(np.mean(e**2)) < NOISE_RMS_FACTOR * sigma
    assert e.max() < NOISE_MAX_FACTOR * sigma


def test_combined_realism_is_reproducible_from_its_seed():
    a = from_dict(_combo_dict(duration=3.0)).simulate()
    b = from_dict(_combo_dict(duration=3.0)).simulate()
    c = from_dict(_combo_dict(duration=3.0, seed=1)).simulate()
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)
    assert np.abs(a.y - c.y).max() > 1e-6


# --- low speed: stop-and-go ------------------------------------------------------------------------------------

V_MIN = 0.02
STOP_SIGMA = 1e-3  # m, position noise in the noisy stop-and-go runs


def stop_and_go_speed(t):
    """``|z_d'|`` of the stop-and-go path by hand: z_d = (s, 0.3 sin 2s), s = 0.1 (t - t²/10 + t³/300)."""
    s = 0.1 * (t - t**2 / 10 + t**3 / 300)
    ds = 0.1 * (1 - t / 10) ** 2
    return ds * np.sqrt(1 + (0.6 * np.cos(2 * s)) ** 2)


def _stop_and_go(duration=20.0, sample_dt=0.01, **control):
    """The stop-and-go path (as in the built-in), noiseless, with the given [control]."""
    return {
        "name": "stop", "model": "kinematic", "duration": duration, "sample_dt": sample_dt,
        "trajectory": {"x": "0.1*(t - t**2/10 + t**3/300)", "y": "0.3*sin(2*0.1*(t - t**2/10 + t**3/300))"},
        "poles": {"x": PAIR},
        "initial": {"x": -0.05, "y": 0.05, "theta": 0.3, "v": 0.1},
        "control": {"v_min": V_MIN, **control},
    }  # fmt: skip


def _noisy_stop_and_go(policy):
    d = _stop_and_go(sample_dt=0.02, low_speed=policy, rate=50.0)
    d["sensors"] = {"x": STOP_SIGMA, "y": STOP_SIGMA, "seed": 3}
    return from_dict(d)


def test_builtin_stop_and_go_stops_at_10s_and_the_guard_drives_through():
    sc, r = run_builtin("stop-and-go")
    np.testing.assert_allclose(sc.trajectory(10.0, 1), [0.0, 0.0], atol=1e-15)
    t = np.linspace(0, 20, 401)
    np.testing.assert_allclose(np.hypot(*sc.trajectory(t, 1).T), stop_and_go_speed(t), rtol=1e-12, atol=1e-15)
    assert sc.control.low_speed == "guard"
    assert np.abs(r.u[:, 1]).max() < CUSP_OMEGA_MAX
    e = tracking_error(sc, r)[r.t >= 12.0]
    sigma = max(sc.sensors.x, sc.sensors.y)
    assert e.max() < (NOISE_MAX_FACTOR * sigma if sigma else 1e-3)


def test_noiseless_guarded_stop_is_tracked_exactly():
    sc = from_dict(_stop_and_go(low_speed="guard"))
    r = sc.simulate()
    assert not r.info["sampled"]
    e = tracking_error(sc, r)
    # inside the low-speed window (5.8 s .. 14.2 s) the guarded division is not the exact law: micrometres
    assert e[r.t >= 8.0].max() < 1e-5
    assert e[r.t >= 16.0].max() < 1e-9  # exact tracking resumes once |v| >= v_min
    assert np.abs(r.u[:, 1]).max() < 1.0  # rad/s


@pytest.fixture(scope="module")
def noisy_stop_runs():
    out = {}
    for policy in ("none", "guard"):
        sc = _noisy_stop_and_go(policy)
        try:
            out[policy] = (sc, sc.simulate())
        except SimulationError as exc:
            out[policy] = (sc, exc)
    return out


def _low_speed_window():
    t_in = brentq(lambda t: stop_and_go_speed(t) - V_MIN, 0.0, 10.0)
    t_out = brentq(lambda t: stop_and_go_speed(t) - V_MIN, 10.0, 20.0)
    return t_in, t_out


def test_unguarded_law_commands_huge_turning_rates_through_a_noisy_stop(noisy_stop_runs):
    _, r = noisy_stop_runs["none"]
    if isinstance(r, SimulationError):
        return  # the run failed at the stop: also acceptable
    t_in, t_out = _low_speed_window()
    window = (r.t >= t_in) & (r.t <= t_out)
    assert np.abs(r.u[window, 1]).max() > 1e3  # rad/s


def test_guarded_commands_obey_the_v_min_bound_through_a_noisy_stop(noisy_stop_runs):
    sc, r = noisy_stop_runs["guard"]
    t, v, om, theta = r.t, r.u[:, 0], r.u[:, 1], r.y[:, 2]  # sample_dt = control period: one row per sample
    a = 1 + t / 4
    alpha1, alpha2 = 2 * a**2, 2 * a - 0.25 / a
    zd, dzd, ddzd = sc.trajectory(t), sc.trajectory(t, 1), sc.trajectory(t, 2)
    e = np.linalg.norm(r.y[:, :2] - zd, axis=-1) + NOISE_BOUND_SIGMAS * math.sqrt(2) * STOP_SIGMA
    de = np.linalg.norm(np.stack([v * np.cos(theta), v * np.sin(theta)], -1) - dzd, axis=-1)
    bound = (np.linalg.norm(ddzd, axis=-1) + alpha1 * e + alpha2 * de) / np.maximum(np.abs(v), V_MIN)
    assert np.all(np.abs(om[:-1]) <= bound[:-1])
    assert np.abs(om).max() < 10.0  # rad/s, from 1 mm of noise
    assert np.abs(om).max() < 1e-2 * np.abs(noisy_stop_runs["none"][1].u[:, 1]).max()


def test_guarded_stop_tracks_within_the_noise_after_the_stop(noisy_stop_runs):
    sc, r = noisy_stop_runs["guard"]
    e = tracking_error(sc, r)[r.t >= 12.0]
    assert np.sqrt(np.mean(e**2)) < 2 * STOP_SIGMA
    assert e.max() < NOISE_MAX_FACTOR * STOP_SIGMA


def _reported_time(exc):
    m = re.search(r"at t = ([0-9.eE+-]+) s", str(exc))
    assert m, str(exc)
    return float(m.group(1))


@pytest.mark.parametrize(("rate", "interval"), [(None, 0.01), (50.0, 0.02)], ids=["continuous", "50Hz"])
def test_error_policy_stops_where_the_speed_falls_below_v_min(rate, interval):
    control = {"low_speed": "error"} | ({"rate": rate} if rate else {})
    sc = from_dict(_stop_and_go(duration=8.0, **control))
    with pytest.raises(SimulationError, match=r"speed \|v\| = .* fell below control\.v_min = 0\.02 m/s at t = ") as info:
        sc.simulate()
    t_cross = brentq(lambda t: stop_and_go_speed(t) - V_MIN, 0.0, 10.0)  # 5.76 s
    # the robot's speed is the desired one up to the decayed tracking error: within one sample interval
    assert abs(_reported_time(info.value) - t_cross) <= interval, (str(info.value), t_cross)
    assert "measured x = " in str(info.value) and "low_speed = \"guard\"" in str(info.value)


def test_error_policy_does_not_fire_above_v_min(oracle):
    d = oracle.paper_dict("kinematic")
    d.update(duration=20.0, control={"low_speed": "error"})
    r = from_dict(d).simulate()
    assert np.abs(r.c[:, 0]).min() >= V_MIN


STOP_ERROR_TOML = f"""
name = "stop-error"
model = "kinematic"
duration = 8.0
[trajectory]
x = "0.1*(t - t**2/10 + t**3/300)"
y = "0.3*sin(2*0.1*(t - t**2/10 + t**3/300))"
[poles]
x = {PAIR!r}
[initial]
x = -0.05
y = 0.05
theta = 0.3
v = 0.1
[control]
low_speed = "error"
v_min = {V_MIN}
""".replace("'", '"')


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "varipole", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=SUBPROCESS_TIMEOUT, check=False)  # fmt: skip


def test_cli_run_that_stops_exits_1_with_one_line_and_writes_nothing(tmp_path):
    toml = tmp_path / "stop-error.toml"
    toml.write_text(STOP_ERROR_TOML, encoding="utf-8")
    parent = tmp_path / "runs"
    out = parent / "stop"
    proc = _cli("run", toml, "--out", out, "--no-plots", cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert "t = " in lines[0] and lines[0].startswith("varipole: run failed:")
    assert "Traceback" not in proc.stderr
    assert not out.exists()
    assert not parent.exists() or list(parent.iterdir()) == []  # no temporary folder either
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stop-error.toml"]


def test_cli_run_that_stops_leaves_an_existing_output_folder_untouched(tmp_path):
    toml = tmp_path / "stop-error.toml"
    toml.write_text(STOP_ERROR_TOML, encoding="utf-8")
    out = tmp_path / "runs" / "stop"
    out.mkdir(parents=True)
    (out / "summary.json").write_text('{"old": true}\n', encoding="utf-8")
    (out / "figures").mkdir()
    (out / "figures" / "path.png").write_bytes(b"old png")
    write_manifest(out, "an earlier run")  # varipole's own folder, which it would replace
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    proc = _cli("run", toml, "--out", out, cwd=tmp_path)
    assert proc.returncode == 1 and "t = " in proc.stderr and "Traceback" not in proc.stderr
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["stop"]


# --- reverse driving and cusps ------------------------------------------------------------------------------

def test_reverse_s_drives_backwards_throughout():
    sc, r = run_builtin("reverse-s")
    assert sc.initial["v"] < 0
    assert r.y[:, 3].max() < 0  # the speed never changes sign ...
    assert np.abs(r.y[:, 3]).min() >= sc.control.v_min  # ... nor enters the guard band
    # the heading opposes the motion
    vel = sc.trajectory(r.t, 1)
    heading = np.stack([np.cos(r.y[:, 2]), np.sin(r.y[:, 2])], -1)
    late = r.t >= 5.0
    assert np.all(np.sum(vel * heading, -1)[late] < 0)


def test_reverse_s_error_is_the_designed_error_equation_solution(oracle):
    sc, r = run_builtin("reverse-s")
    i = sc.initial
    x0, y0, th, v, a, om = (i[k] for k in ("x", "y", "theta", "v", "a", "omega"))
    # e(0), e'(0), e''(0) from z' = v (cos, sin) θ and z'' = a (cos, sin) θ + v ω (-sin, cos) θ
    e1_0 = [x0 - oracle.paper_xd(0.0), v * math.cos(th) - oracle.paper_xd(0.0, 1),
            a * math.cos(th) - v * om * math.sin(th) - oracle.paper_xd(0.0, 2)]  # fmt: skip
    e2_0 = [y0 - oracle.paper_yd(0.0), v * math.sin(th) - oracle.paper_yd(0.0, 1),
            a * math.sin(th) + v * om * math.cos(th) - oracle.paper_yd(0.0, 2)]  # fmt: skip
    e1 = oracle.designed_error(oracle.paper_dynamic_modes, 0.0, e1_0, r.t)
    e2 = oracle.designed_error(oracle.paper_dynamic_modes, 0.0, e2_0, r.t)
    np.testing.assert_allclose(r.y[:, 0] - oracle.paper_xd(r.t), e1, rtol=0, atol=ERROR_ODE_TOL)
    np.testing.assert_allclose(r.y[:, 1] - oracle.paper_yd(r.t), e2, rtol=0, atol=ERROR_ODE_TOL)


def test_parallel_park_is_tracked_through_its_cusp():
    sc, r = run_builtin("parallel-park")
    e = tracking_error(sc, r)
    assert e[-1] < CUSP_FINAL_TOL
    assert np.abs(r.u[:, 1]).max() < CUSP_OMEGA_MAX
    assert_within_limits(sc, r)
    # the desired motion reverses at the stop ...
    before, after = sc.trajectory(np.array([7.9, 8.1]), 1)
    assert np.dot(before, after) < 0
    np.testing.assert_allclose(sc.trajectory(8.0, 1), [0.0, 0.0], atol=1e-14)
    # ... and so does the robot's signed speed
    v = r.u[:, 0]
    assert v[(r.t > 1.0) & (r.t < 7.0)].min() > 0
    assert v[(r.t > 9.0) & (r.t < 19.0)].max() < 0


def _cusp_dict(model):
    poles = PAIR + ([THIRD] if model == "dynamic" else [])
    return {
        "name": f"cusp-{model}", "model": model, "duration": 16.0,
        "trajectory": {"type": "waypoints", "stops": [6.0],
                       "points": [[0, 0, 0], [3, 0.4, 0.05], [6, 0.8, 0.0], [9, 0.5, -0.1], [12, 0.1, -0.2]]},
        "poles": {"x": poles},
        "initial": {"x": -0.02, "y": 0.01, "theta": 0.0, "v": 0.0},
        "control": {"rate": 50.0, "low_speed": "guard", "v_min": 0.03},
        "limits": {"wheel_speed": 10.0} | ({"wheel_torque": 1.0} if model == "dynamic" else {}),
        "sensors": {"x": 2e-4, "y": 2e-4, "theta": 5e-4, "seed": 11},
    }  # fmt: skip


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_noisy_stop_and_reverse_is_tracked_through_the_cusp_with_bounded_commands(model):
    sc = from_dict(_cusp_dict(model))
    r = sc.simulate()
    e = tracking_error(sc, r)
    assert e[-1] < CUSP_FINAL_TOL
    assert_within_limits(sc, r)
    omega = r.u[:, 1] if model == "kinematic" else r.y[:, 4]
    assert np.abs(omega).max() < CUSP_OMEGA_MAX
    speed = r.u[:, 0] if model == "kinematic" else r.y[:, 3]
    assert speed[(r.t > 1) & (r.t < 5)].min() > 0 > speed[(r.t > 7) & (r.t < 11)].max()


# --- validation of every new key -------------------------------------------------------------------------------

K, D = "kinematic", "dynamic"
LIMITS = ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration")
VALIDATION = [
    *[(D, {"limits": {k: v}}, f"limits.{k}", rule) for k in LIMITS for v, rule in
      ((0, "must be positive and finite"), (-1.0, "must be positive and finite"), ("1", "must be a number"),
       (math.inf, "must be finite"), (math.nan, "must be finite"))],
    (K, {"limits": {"wheel_torque": 1.0}}, "limits.wheel_torque", "applies to the dynamic model only"),
    (D, {"limits": {"torque": 1.0}}, "limits.torque", "unknown key"),
    (D, {"limits": 1.0}, "limits", "must be a table"),
    (K, {"control": {"rate": 0.5}}, "control.rate", "must be at least 1 Hz"),
    (K, {"control": {"rate": 0}}, "control.rate", "must be positive and finite"),
    (K, {"control": {"rate": "fast"}}, "control.rate", "must be a number"),
    (K, {"control": {"rate": math.inf}}, "control.rate", "must be finite"),
    (K, {"control": {"rate": 10.0, "delay": 200}}, "control.delay", "must be shorter than the run (20 s)"),
    (K, {"control": {"rate": 1.0, "delay": 25}}, "control.delay", "must be shorter than the run"),
    (K, {"control": {"delay": 1}}, "control.delay", "needs `control.rate`"),
    (K, {"control": {"rate": 50.0, "delay": -1}}, "control.delay", "must be a whole number of samples >= 0"),
    (K, {"control": {"rate": 50.0, "delay": 1.5}}, "control.delay", "must be a whole number"),
    (K, {"control": {"rate": 50.0, "delay": 1.0}}, "control.delay", "must be a whole number"),
    (K, {"control": {"low_speed": "maybe"}}, "control.low_speed", "must be one of 'guard', 'error', 'none'"),
    (K, {"control": {"low_speed": True}}, "control.low_speed", "must be a string"),
    (K, {"control": {"v_min": 0}}, "control.v_min", "must be positive and finite"),
    (K, {"control": {"v_min": -0.02}}, "control.v_min", "must be positive and finite"),
    (K, {"control": {"hz": 50}}, "control.hz", "unknown key"),
    *[(D, {"sensors": {k: -0.001}}, f"sensors.{k}", "must be finite and >= 0")
      for k in ("x", "y", "theta", "v", "omega")],
    (D, {"sensors": {"x": "noisy"}}, "sensors.x", "must be a number"),
    (D, {"sensors": {"x": math.nan}}, "sensors.x", "must be finite"),
    (D, {"sensors": {"x": 0.001, "seed": -1}}, "sensors.seed", "must be a whole number >= 0"),
    (D, {"sensors": {"x": 0.001, "seed": 1.5}}, "sensors.seed", "must be a whole number"),
    (D, {"sensors": {"x": 0.001, "seed": "7"}}, "sensors.seed", "must be a whole number"),
    (K, {"sensors": {"v": 0.01}}, "sensors.v", "applies to the dynamic model only"),
    (K, {"sensors": {"omega": 0.01}}, "sensors.omega", "applies to the dynamic model only"),
    (D, {"sensors": {"z": 0.01}}, "sensors.z", "unknown key"),
    (D, {"poles": {"adaptive": {}}}, "poles.adaptive", "adapts the poles to actuator limits: it needs a [limits] table"),
    *[(D, {"poles": {"adaptive": {"min_scale": v}}, "limits": {"wheel_torque": 1.0}}, "poles.adaptive.min_scale",
       r"must be in (0, 1]") for v in (0, -0.5, 1.5)],
    (D, {"poles": {"adaptive": {"margin": 0}}, "limits": {"wheel_torque": 1.0}}, "poles.adaptive.margin",
     r"must be in (0, 1]"),
    (D, {"poles": {"adaptive": {"bandwidth": -4}}, "limits": {"wheel_torque": 1.0}}, "poles.adaptive.bandwidth",
     "must be positive and finite"),
    (D, {"poles": {"adaptive": {"bandwidth": "fast"}}, "limits": {"wheel_torque": 1.0}}, "poles.adaptive.bandwidth",
     "must be a number"),
    (D, {"poles": {"adaptive": {"gain": 1}}, "limits": {"wheel_torque": 1.0}}, "poles.adaptive.gain", "unknown key"),
    (K, {"trajectory": {"type": "spline"}}, "trajectory.type", "must be 'expression', 'waypoints'"),
    (K, {"trajectory": {"type": "waypoints", "points": [[0, 0, 0], [5, 1, 0], [4, 2, 0]]}}, "trajectory.points[2]",
     "waypoint times must increase strictly"),
    (K, {"trajectory": {"type": "waypoints", "points": [[0, 0, 0], [5, 1, 0]], "stops": [5.0]}}, "trajectory.stops",
     "must be times of interior waypoints"),
    (K, {"plant": "submarine"}, "plant", "must be one of 'model', 'mujoco'"),
    (K, {"plant": {"kind": "x"}}, "plant.kind", "must be one of 'model', 'mujoco'"),
]  # fmt: skip


def _validation_id(case):
    _, patch, key, _ = case
    value = repr(patch).replace(" ", "")
    return f"{key}:{value[:40]}"


@pytest.mark.parametrize(("model", "patch", "key", "rule"), VALIDATION, ids=[_validation_id(c) for c in VALIDATION])
def test_every_new_key_is_validated_naming_the_key(oracle, model, patch, key, rule):
    d = _merge(oracle.paper_dict(model), patch)
    if "trajectory" in patch and patch["trajectory"].get("type") in ("waypoints", "spline"):
        d["trajectory"] = patch["trajectory"]  # replace, not merge (the expression keys would be unknown here)
    with pytest.raises(ScenarioError, match=rf"^`{re.escape(key)}`: {re.escape(rule)}"):
        from_dict(d)


def test_adaptive_that_is_not_a_table_names_poles_adaptive(oracle):
    d = oracle.paper_dict("dynamic")
    d["poles"]["adaptive"] = 3
    d["limits"] = {"wheel_torque": 1.0}
    with pytest.raises(ScenarioError, match=r"^`poles\.adaptive`: must be a table"):
        from_dict(d)


def test_valid_new_keys_are_accepted_and_kept(oracle):
    d = _merge(oracle.paper_dict("dynamic"), {
        "control": {"rate": 50, "delay": 2, "low_speed": "error", "v_min": 0.01},
        "sensors": {"x": 0.001, "y": 0.002, "theta": 0.003, "v": 0.004, "omega": 0.005, "seed": 9},
        "limits": {"wheel_torque": 1, "wheel_speed": 9, "linear_acceleration": 2, "angular_acceleration": 4},
        "poles": {"adaptive": {"min_scale": 1.0, "bandwidth": 2.0, "margin": 1.0}},
        "plant": {"mass": 11.0},
    })  # fmt: skip
    sc = from_dict(d)
    assert (sc.control.rate, sc.control.delay, sc.control.low_speed, sc.control.v_min) == (50.0, 2, "error", 0.01)
    assert (sc.sensors.omega, sc.sensors.seed) == (0.005, 9)
    assert sc.limits.as_array().tolist() == [1.0, 9.0, 2.0, 4.0]
    assert sc.poles_x.scale.bandwidth == 2.0 and sc.poles_y is sc.poles_x
    assert sc.plant_robot.mass == 11.0 and sc.robot.mass == 10.0


@pytest.mark.skipif(not HAS_MUJOCO, reason="needs mujoco")
def test_plant_mujoco_scenario_is_simulated_by_mujoco(oracle):
    d = oracle.paper_dict("kinematic")
    d.update(duration=0.2, plant="mujoco", control={"rate": 50.0})
    r = from_dict(d).simulate()
    assert r.method == "mujoco"
