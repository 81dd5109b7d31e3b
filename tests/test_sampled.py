"""Tests of the sampled-data loop (varipole._sampled through simulate()): rate, hold, delay, noise, anti-windup.

Oracles: a hand-written digital loop (``ControlLoop`` and the exact unicycle
motion under a held command, METHOD §1 integrated) for the zero-order hold
and the measurement delay; the continuous closed loop as the limit of fast
sampling, with the convergence order fitted (1 for a zero-order hold of the
law at the sample, 2 for the law at the period's midpoint);
bitwise reproducibility from the seed; the noise level as the yardstick of
the tracking error; and the synced internal state written out by hand from
METHOD §1-2 (``v`` := applied ``v``; ``a`` := ``ū1 = d ω² + (τr + τl)/(m r)``
of the applied torques on the believed robot).

Tracking errors are computed here from the true pose and the trajectory at
the same time, ``|z(t) - z_d(t)|``; the logged ``e1, e2`` are checked against
that at the end.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from varipole._errors import ScenarioError
from varipole.controllers import ControlLoop
from varipole.export import write_run
from varipole.scenarios import from_dict
from varipole.simulation import simulate

#: The sampled loop against the hand-written loop with exact arcs (m): RK4 at 1 ms of a held command.
HAND_LOOP_TOL = 1e-9
#: The 1 kHz loop against the continuous one (m): first order, C/rate with C ~ 0.1 m s here.
ZOH_1KHZ_TOL = 2e-4
#: Fitted order of the sampled-vs-continuous error in the control period.
ORDER_RANGE = (0.8, 1.3)
#: The same under ``control.hold = "midpoint"`` (second order: the hold's half-period lag is predicted away).
MIDPOINT_ORDER_RANGE = (1.7, 2.4)
RATES = (50, 100, 200, 500)  # Hz: periods of whole milliseconds
CONVERGENCE_DURATION = 2.0  # s: the transient, where the hold matters most
#: Tracking error after the transient, in units of the position noise σ.
NOISE_RMS_FACTOR = 5.0
NOISE_MAX_FACTOR = 10.0
SIGMA = 1e-3  # m
#: Synced internal state against the hand formula (relative to |c| + 1).
SYNC_RTOL = 1e-12


def _scenario(oracle, model, *, duration, sample_dt=0.02, **tables):
    d = oracle.paper_dict(model)
    d.update(duration=duration, sample_dt=sample_dt, **tables)
    return from_dict(d)


def tracking_error(sc, r):
    """``|z(t) - z_d(t)|`` from the true pose, shape ``(..., T)``."""
    return np.linalg.norm(r.y[..., :2] - sc.trajectory(r.t), axis=-1)




def hand_loop(sc, rate, arc, delay=0):
    """A digital controller by hand: measure (``delay`` samples old), command, hold (``arc``: the exact
    unicycle motion); poses at the samples."""
    ctrl = sc.controller()
    y0, c0 = sc.initial_state()
    loop, h = ControlLoop(ctrl, c0), 1.0 / rate
    poses, commands = [y0], []
    for k in range(round(sc.duration * rate)):
        u = loop.step(k * h, poses[max(0, k - delay)])
        commands.append(u)
        poses.append(arc(poses[-1], u, h))
    return np.array(poses), np.array(commands)


# --- the zero-order hold ---------------------------------------------------------------------------

@pytest.mark.parametrize("delay", [0, 2])
def test_sampled_run_matches_a_hand_written_digital_loop(oracle, delay):
    sc = _scenario(oracle, "kinematic", duration=4.0, control={"rate": 50.0, "delay": delay, "hold": "sample"})
    r = sc.simulate()
    poses, commands = hand_loop(sc, 50.0, oracle.unicycle_arc, delay)
    assert r.t.size == poses.shape[0]  # sample_dt = period: one output per control sample
    np.testing.assert_allclose(r.y, poses, rtol=0, atol=HAND_LOOP_TOL)
    np.testing.assert_allclose(r.u[:-1], commands, rtol=0, atol=HAND_LOOP_TOL)
    assert r.info["sampled"] and r.info["control_period"] == pytest.approx(0.02, rel=1e-15)


def test_commands_are_held_between_control_samples(oracle):
    sc = _scenario(oracle, "dynamic", duration=1.0, sample_dt=0.001, control={"rate": 50.0})
    r = sc.simulate()
    held = r.u[:-1].reshape(50, 20, 2)  # 20 outputs per period
    np.testing.assert_array_equal(held, np.broadcast_to(held[:, :1], held.shape))
    assert np.all(np.abs(np.diff(held[:, 0], axis=0)).max(axis=-1) > 0)  # and change at the samples


@pytest.fixture(scope="module")
def convergence(oracle):
    """Max pose difference (m) between the sampled loop and the continuous loop, per model and rate."""
    out = {}
    for model in ("kinematic", "dynamic"):
        cont = _scenario(oracle, model, duration=CONVERGENCE_DURATION).simulate()
        assert not cont.info["sampled"]
        for rate in RATES + (1000,):
            control = {"rate": float(rate), "hold": "sample"}
            sc = _scenario(oracle, model, duration=CONVERGENCE_DURATION, control=control)
            r = sc.simulate()
            assert r.info["control_period"] == pytest.approx(1.0 / rate, rel=1e-12)
            out[model, rate] = np.abs(r.y[:, :2] - cont.y[:, :2]).max()
    return out


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_1khz_control_approaches_the_continuous_loop(convergence, model):
    assert convergence[model, 1000] < ZOH_1KHZ_TOL


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_sampled_error_converges_first_order_in_the_period(convergence, model):
    err = np.array([convergence[model, r] for r in RATES])
    assert np.all(np.diff(err) < 0), err
    order = np.polyfit(np.log(1.0 / np.array(RATES, float)), np.log(err), 1)[0]
    assert ORDER_RANGE[0] <= order <= ORDER_RANGE[1], (order, err)


@pytest.fixture(scope="module")
def midpoint_convergence(oracle):
    """Max pose difference (m) from the continuous loop under ``control.hold = "midpoint"``, per model and rate."""
    out = {}
    for model in ("kinematic", "dynamic"):
        cont = _scenario(oracle, model, duration=CONVERGENCE_DURATION).simulate()
        for rate in RATES:
            control = {"rate": float(rate), "hold": "midpoint"}
            r = _scenario(oracle, model, duration=CONVERGENCE_DURATION, control=control).simulate()
            out[model, rate] = np.abs(r.y[:, :2] - cont.y[:, :2]).max()
    return out


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_midpoint_hold_converges_second_order_in_the_period(midpoint_convergence, convergence, model):
    err = np.array([midpoint_convergence[model, r] for r in RATES])
    assert np.all(np.diff(err) < 0), err
    order = np.polyfit(np.log(1.0 / np.array(RATES, float)), np.log(err), 1)[0]
    assert MIDPOINT_ORDER_RANGE[0] <= order <= MIDPOINT_ORDER_RANGE[1], (order, err)
    assert err[0] < convergence[model, RATES[0]] / 10  # at 50 Hz already far closer than the sample's hold


def test_midpoint_hold_without_a_rate_samples_every_step(oracle):
    sc = _scenario(oracle, "kinematic", duration=0.5, control={"hold": "midpoint"})
    r = sc.simulate()
    assert r.info["sampled"] and r.info["control_period"] == pytest.approx(sc.dt, rel=1e-12)


@pytest.mark.parametrize(("model", "table", "expected"), [
    ("dynamic", {"control": {"rate": 50.0}}, "midpoint"),  # a rate and a model: predicted to the midpoint
    ("kinematic", {"control": {"rate": 50.0}}, "midpoint"),
    ("kinematic", {"limits": {"linear_acceleration": 0.1}}, "sample"),  # sampled at every dt only for the limits
    ("kinematic", {}, None),  # continuous: nothing is held
])  # fmt: skip
def test_the_default_hold_is_the_midpoint_where_there_is_a_rate(oracle, model, table, expected):
    """``hold = "auto"``: the same run, bit for bit, as the hold it resolves to, and recorded."""
    sc = _scenario(oracle, model, duration=0.5, **table)
    assert sc.control.hold == "auto"
    r = sc.simulate()
    assert r.info.get("hold") == expected
    if expected is not None:
        control = {**table.get("control", {}), "hold": expected}
        same = _scenario(oracle, model, duration=0.5, **{**table, "control": control}).simulate()
        np.testing.assert_array_equal(r.y, same.y)
        other = {**control, "hold": "sample" if expected == "midpoint" else "midpoint"}
        assert not np.array_equal(r.y, _scenario(oracle, model, duration=0.5, **{**table, "control": other}).simulate().y)


@pytest.mark.parametrize(("control", "message"), [
    ({"rate": 50.0, "hold": "end"}, "must be one of 'auto', 'sample', 'midpoint'; got 'end'"),
    ({"rate": 50.0, "hold": 1}, "must be a string"),
])  # fmt: skip
def test_hold_setting_is_checked(oracle, control, message):
    with pytest.raises(ScenarioError, match="control.hold") as err:
        _scenario(oracle, "kinematic", duration=1.0, control=control)
    assert message in str(err.value)


@pytest.fixture(scope="module")
def delay_runs(oracle):
    """RMS tracking error after the transient (t >= 4 s of 8 s) at 50 Hz, per model and delay."""
    out = {}
    for model, delays in (("kinematic", (0, 1, 2, 3)), ("dynamic", (0, 1, 2))):
        for delay in delays:
            sc = _scenario(oracle, model, duration=8.0, control={"rate": 50.0, "delay": delay})
            r = sc.simulate()
            e = tracking_error(sc, r)
            out[model, delay] = np.sqrt(np.mean(e[r.t >= 4.0] ** 2))
    return out


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_measurement_delay_degrades_tracking_monotonically(delay_runs, model):
    errs = [v for (m, _), v in sorted(delay_runs.items()) if m == model]
    assert np.all(np.diff(errs) > 0), errs
    assert errs[1] > 2 * errs[0], errs  # one sample of delay matters more than the hold itself


def test_control_period_is_recorded(oracle):
    r = _scenario(oracle, "kinematic", duration=0.2, control={"rate": 25.0}).simulate()
    assert r.info["control_period"] == pytest.approx(0.04, rel=1e-15)
    # limits without a rate: the controller runs at every step
    r = _scenario(oracle, "kinematic", duration=0.2, limits={"wheel_speed": 50.0}).simulate()
    assert r.info["sampled"] and r.info["control_period"] == pytest.approx(0.001, rel=1e-15)
    # ideal settings: continuous, nothing sampled recorded
    r = _scenario(oracle, "kinematic", duration=0.2).simulate()
    assert r.info["sampled"] is False and set(r.info) == {"sampled", "backend", "method"}


@pytest.mark.parametrize("rate", [300.0, 2000.0, 7.0])
def test_rate_whose_period_is_not_a_multiple_of_dt_is_rejected(oracle, rate):
    """simulate() itself checks the rate against dt (scenarios check it when built, see below)."""
    from varipole.hardware import ControlSettings
    from varipole.simulation import simulate

    sc = _scenario(oracle, "kinematic", duration=1.0, sample_dt=0.01)
    y0, c0 = sc.initial_state()
    with pytest.raises(ScenarioError, match=r"^`control\.rate`: its period 1/rate = .* must be a whole multiple of `dt`"):
        simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, sample_dt=0.01, control=ControlSettings(rate=rate))


def test_rate_incommensurate_with_dt_is_rejected_when_the_scenario_is_built(oracle):
    d = oracle.paper_dict("kinematic")
    d["control"] = {"rate": 300.0}
    with pytest.raises(ScenarioError, match=r"control\.rate"):
        from_dict(d)


@pytest.mark.parametrize("hold", ["sample", "midpoint"])
def test_batch_sampled_run_equals_single_runs(oracle, hold):
    sc = _scenario(oracle, "dynamic", duration=1.0, control={"rate": 50.0, "hold": hold},
                   limits={"wheel_torque": 0.2, "linear_acceleration": 0.5})  # fmt: skip
    y0, c0 = sc.initial_state()
    y0s = y0 + np.array([[0.0] * 5, [0.02, -0.01, 0.1, 0.01, 0.0], [-0.03, 0.02, -0.2, 0.0, 0.1]])
    opts = {"duration": 1.0, "sample_dt": 0.02, "control": sc.control, "limits": sc.limits, "geometry": sc.robot}
    batch = simulate(sc.plant(), sc.controller(), y0s, c0, **opts)
    assert batch.y.shape == (3, 51, 5) and batch.info["saturated_fraction"].shape == (3,)
    for i in range(3):
        one = simulate(sc.plant(), sc.controller(), y0s[i], c0, **opts)
        np.testing.assert_allclose(batch.y[i], one.y, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.u[i], one.u, rtol=0, atol=1e-12)


# --- sensor noise ----------------------------------------------------------------------------------------

NOISE = {"kinematic": {"x": SIGMA, "y": SIGMA, "theta": SIGMA},
         "dynamic": {"x": SIGMA, "y": SIGMA, "theta": SIGMA, "v": SIGMA, "omega": 2 * SIGMA}}  # fmt: skip


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_same_seed_gives_bitwise_identical_runs_and_another_seed_does_not(oracle, model):
    def run(seed):
        sc = _scenario(oracle, model, duration=1.0, control={"rate": 100.0}, sensors={**NOISE[model], "seed": seed})
        return sc.simulate()

    a, b, c = run(42), run(42), run(43)
    assert a.info["seed"] == b.info["seed"] == 42 and c.info["seed"] == 43
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.c, b.c)
    assert np.abs(a.y - c.y).max() > 1e-6
    assert np.abs(a.u - c.u).max() > 1e-6


def test_noise_without_a_seed_records_the_seed_it_drew_and_that_seed_reproduces_the_run(oracle, tmp_path):
    sensors = {"x": SIGMA, "y": SIGMA}
    sc = _scenario(oracle, "kinematic", duration=1.0, control={"rate": 100.0}, sensors=sensors)
    assert sc.sensors.seed is None
    first, second = sc.simulate(), sc.simulate()
    seed = first.info["seed"]
    assert isinstance(seed, int) and seed >= 0
    assert second.info["seed"] != seed  # a fresh seed per run ...
    again = _scenario(oracle, "kinematic", duration=1.0, control={"rate": 100.0},
                      sensors={**sensors, "seed": seed}).simulate()  # fmt: skip
    np.testing.assert_array_equal(again.y, first.y)  # ... and the recorded one reproduces it
    data = write_run(tmp_path / "out", sc, first)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    assert data["run"]["seed"] == on_disk["run"]["seed"] == seed
    assert on_disk["run"]["sampled"] is True and on_disk["run"]["control_period_s"] == pytest.approx(0.01)


def test_summary_records_the_given_seed(oracle, tmp_path):
    sc = _scenario(oracle, "dynamic", duration=0.5, sensors={"x": SIGMA, "seed": 2026})
    r = sc.simulate()
    write_run(tmp_path / "out", sc, r)
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    assert on_disk["run"]["seed"] == 2026 and on_disk["parameters"]["sensors"]["seed"] == 2026


def test_noise_off_records_no_seed(oracle):
    r = _scenario(oracle, "kinematic", duration=0.2, control={"rate": 50.0}).simulate()
    assert r.info["seed"] is None


@pytest.fixture(scope="module")
def noisy_runs(oracle):
    out = {}
    for model in ("kinematic", "dynamic"):
        sc = _scenario(oracle, model, duration=10.0, sample_dt=0.01, control={"rate": 100.0},
                       sensors={**NOISE[model], "seed": 7})  # fmt: skip
        out[model] = (sc, sc.simulate())
    return out


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_tracking_error_after_the_transient_is_within_a_few_noise_sigmas(noisy_runs, model):
    sc, r = noisy_runs[model]
    e = tracking_error(sc, r)[r.t >= 5.0]
    rms, peak = np.sqrt(np.mean(e**2)), e.max()
    assert rms < NOISE_RMS_FACTOR * SIGMA, rms
    assert peak < NOISE_MAX_FACTOR * SIGMA, peak
    assert rms > 1e-3 * SIGMA  # the noise does reach the robot


# --- anti-windup: the internal state follows what was applied -------------------------------------------

@pytest.fixture(scope="module")
def windup_runs(oracle):
    """A tight linear-acceleration limit (kinematic) and tight torque limits with a heavier plant (dynamic).

    Under the sample's hold: the sync formulas below are its."""
    kin = _scenario(oracle, "kinematic", duration=4.0, control={"rate": 50.0, "hold": "sample"},
                    limits={"linear_acceleration": 0.1})  # fmt: skip
    d = oracle.paper_dict("dynamic")
    d.update(duration=4.0, sample_dt=0.02, control={"rate": 50.0, "hold": "sample"}, plant={"mass": 12.0},
             limits={"wheel_torque": 0.15, "linear_acceleration": 0.3})  # fmt: skip
    d["initial"].update(x=-0.4, y=0.3)
    dyn = from_dict(d)
    return {"kinematic": (kin, kin.simulate()), "dynamic": (dyn, dyn.simulate())}


def _law_rates(sc, r):
    """``c'`` the law computed at each control sample, from the true state and the pre-sync internal state."""
    ctrl = sc.controller()
    _, c_dot = ctrl(r.t[:-1], r.y[:-1], r.c[:-1])
    return c_dot[:, 0]


def test_kinematic_internal_speed_is_the_applied_speed_at_every_sample(windup_runs):
    sc, r = windup_runs["kinematic"]
    T = r.info["control_period"]
    assert r.info["saturated_fraction"] > 0.05  # the limit binds
    v_applied = r.u[:-1, 0]
    assert np.abs(np.diff(r.u[:, 0])).max() <= 0.1 * T * (1 + 1e-9)  # and is kept
    u1 = _law_rates(sc, r)
    # the internal v at the next sample = the applied v + the held rate over one period
    np.testing.assert_allclose(r.c[1:, 0], v_applied + u1 * T, rtol=SYNC_RTOL, atol=SYNC_RTOL)
    # without the sync it would have drifted away from the applied speed (wind-up)
    windup = r.c[:-1, 0] + u1 * T
    assert np.abs(windup - r.c[1:, 0]).max() > 1e-3


def test_dynamic_internal_acceleration_is_the_believed_ubar1_of_the_applied_torques(windup_runs):
    sc, r = windup_runs["dynamic"]
    T = r.info["control_period"]
    assert r.info["saturated_fraction"] > 0.05
    assert np.abs(r.u).max() <= 0.15 * (1 + 1e-12)
    tau, omega = r.u[:-1], r.y[:-1, 4]

    def ubar1(p):  # METHOD §2: d ω² + (τr + τl)/(m r)
        return p.com_offset * omega**2 + (tau[:, 0] + tau[:, 1]) / (p.mass * p.wheel_radius)

    w1 = _law_rates(sc, r)
    assert sc.robot.mass == 10.0 and sc.plant_robot.mass == 12.0
    np.testing.assert_allclose(r.c[1:, 0], ubar1(sc.robot) + w1 * T, rtol=SYNC_RTOL, atol=SYNC_RTOL)
    # the believed robot, not the simulated one
    assert np.abs(ubar1(sc.plant_robot) + w1 * T - r.c[1:, 0]).max() > 1e-3


def test_limits_stop_the_commands_but_not_the_tracking(windup_runs):
    for model, (sc, r) in windup_runs.items():
        e = tracking_error(sc, r)
        assert np.all(np.isfinite(r.y)), model
        assert e[-1] < 0.2 * e[0], (model, e[0], e[-1])


# --- the held reference in the logged signals ----------------------------------------------------------

@pytest.fixture(scope="module")
def fine_output_run(oracle):
    """50 Hz control with outputs every 10 ms: every other output falls between two control samples."""
    sc = _scenario(oracle, "kinematic", duration=2.0, sample_dt=0.01, control={"rate": 50.0})
    return sc, sc.simulate()


def test_logged_pose_is_the_true_pose_at_the_output_times(fine_output_run):
    _, r = fine_output_run
    np.testing.assert_array_equal(r.signals["x"], r.y[:, 0])
    np.testing.assert_array_equal(r.signals["y"], r.y[:, 1])


def test_logged_desired_point_and_error_are_at_the_output_times(fine_output_run):
    """Regression: x_d, y_d were held from the last control sample while x, y are the true pose at the output
    time, so e1 = x(t) - x_d(t_k) was off by ~|z_d'|·period between samples and at the final sample."""
    sc, r = fine_output_run
    zd = sc.trajectory(r.t)
    np.testing.assert_allclose(r.signals["x_d"], zd[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.position_error, r.y[:, :2] - zd, rtol=0, atol=1e-12)


def test_final_error_of_a_sampled_run_is_the_error_at_the_final_time(oracle):
    sc = _scenario(oracle, "kinematic", duration=2.0, sample_dt=0.02, control={"rate": 50.0})
    r = sc.simulate()
    true_final = r.y[-1, :2] - sc.trajectory(r.t[-1])
    np.testing.assert_allclose(r.position_error[-1], true_final, rtol=0, atol=1e-12)
