"""The controller against MuJoCo (varipole.mujoco_plant).

Oracles, none of them produced by the code under test:

* MuJoCo's own compiled model fields (body masses, inertias, centres of
  mass, joint axes, geom sizes) against the robot parameters;
* statics of the chassis at rest and under a torque push (moments about the
  axle), written out here;
* the reduced dynamics of a rigid robot with massive wheels (uniform discs,
  inertias written out here from first principles) and a Coulomb drag at
  the caster: an ODE, integrated by varipole's RK4 as an independent plant,
  against which the MuJoCo closed loop must agree;
* the quasi-static lag of the designed error equation under a constant
  deceleration ``δ``: ``|e| = α3/α1 δ``, with the gains from the
  closed-form fundamental solutions of conftest (sympy).

The whole module skips without MuJoCo except the test of the install hint.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from dataclasses import dataclass, replace

import numpy as np
import pytest

from varipole import MissingDependency, ScenarioError, SimulationError
from varipole._kernels import heading
from varipole.models import Plant, RobotParams, components, stack
from varipole.scenarios import builtin, from_dict
from varipole.simulation import simulate

HAVE_MUJOCO = importlib.util.find_spec("mujoco") is not None  # found without importing it: see _mujoco()
needs_mujoco = pytest.mark.skipif(not HAVE_MUJOCO, reason="needs the mujoco extra")

G = 9.81
#: BodyDetails defaults restated: wheel mass ratio, width ratio, caster distance ratio, caster friction.
WHEEL_MASS, WHEEL_WIDTH, CASTER_AT, CASTER_MU = 0.02, 0.5, 3.0, 0.01
PAPER_ROBOT = dict(mass=10.0, inertia=0.5, com_offset=0.05, wheel_radius=0.05, half_track=0.2)
#: A robot no scenario of the package uses: heavier, larger wheels, centre of mass further ahead.
HIDDEN_ROBOT = dict(mass=14.0, inertia=0.8, com_offset=0.08, wheel_radius=0.075, half_track=0.25)
#: Tolerance on the MuJoCo closed loop against the wheel-and-caster ODE, after the transient, m.
ODE_AGREEMENT = 2e-4


def mujoco_dict(oracle, model: str, robot: dict = PAPER_ROBOT, **extra) -> dict:
    d = oracle.paper_dict(model)
    d.update(name=f"test-{model}-mujoco", plant="mujoco", robot=dict(robot))
    d.update(extra)
    d["metrics"] = {"settle_time": min(10.0, d["duration"])}
    return d


def body(
    robot: dict, caster_mu: float = CASTER_MU, *, wheel_mass: float = WHEEL_MASS, width: float = WHEEL_WIDTH,
    caster_at: float = CASTER_AT,
) -> dict:
    """Effective mass and turning inertia, caster distance and drag of the body, from first principles."""
    m, inertia, d, r, b = (robot[k] for k in ("mass", "inertia", "com_offset", "wheel_radius", "half_track"))
    m_w = wheel_mass * m
    j_spin = m_w * r**2 / 2  # uniform disc about its axle
    j_diam = m_w * (3 * r**2 + (width * r) ** 2) / 12  # ... about a diameter
    L = caster_at * d
    return dict(
        m=m, d=d, r=r, b=b, m_w=m_w, j_spin=j_spin, L=L, mu=caster_mu,
        M=m + 2 * m_w + 2 * j_spin / r**2,
        J=inertia + m * d**2 + 2 * m_w * b**2 + 2 * j_diam + 2 * j_spin * b**2 / r**2,
    )  # fmt: skip


def _wheel_caster_rhs(p, y, u, cs):
    """Reduced dynamics with massive wheels and Coulomb drag at the caster (forward motion).

    ``p = (M, J, m d, r, b, L, mu, m g d, eps)``. The caster load follows the
    chassis' pitch balance about the axle, ``N (L - r mu) = m g d - (tau_r + tau_l)``.
    """
    M, J, md, r, b, L, mu, mgd, eps = p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8]
    v, w = y[3], y[4]
    drag = mu * (mgd - u[0] - u[1]) / (L - r * mu)
    speed = np.sqrt(v * v + w * w * L * L + eps * eps)
    dv = (md * w * w + (u[0] + u[1]) / r - drag * v / speed) / M
    dw = (-md * w * v + b * (u[0] - u[1]) / r - L * drag * w * L / speed) / J
    return v * cs[0], v * cs[1], w, dv, dw


@dataclass(frozen=True)
class WheelCasterPlant(Plant):
    """The independent ODE oracle, in component form so varipole's RK4 runs it on floats."""

    params: tuple = ()
    state_names = ("x", "y", "theta", "v", "omega")
    input_names = ("tau_r", "tau_l")
    kernel = staticmethod(_wheel_caster_rhs)

    @property
    def kernel_params(self):
        return np.array(self.params)

    def rhs(self, y, u):
        yc = components(y)
        return stack(self.kernel(self.kernel_params, yc, components(u), heading(yc)))

    @classmethod
    def of(cls, robot: dict, caster_mu: float = CASTER_MU) -> "WheelCasterPlant":
        k = body(robot, caster_mu)
        return cls((k["M"], k["J"], k["m"] * k["d"], k["r"], k["b"], k["L"], k["mu"], k["m"] * G * k["d"], 1e-4))


def ode_run(scenario, plant: Plant):
    """The scenario's continuous loop on an ODE plant; RK4 at 5 ms is exact here to ~1e-9 m."""
    y0, c0 = scenario.initial_state()
    return simulate(plant, scenario.controller(), y0, c0, duration=scenario.duration, dt=0.005,
                    sample_dt=scenario.sample_dt, backend="numpy")  # fmt: skip


def distance(a, b):
    return np.hypot(a.signals["x"] - b.signals["x"], a.signals["y"] - b.signals["y"])


# --- without the extra ---------------------------------------------------------------


def test_without_mujoco_one_line_says_how_to_install(monkeypatch):
    from varipole.mujoco_plant import simulate_mujoco

    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'varipole\[mujoco\]'") as info:
        simulate_mujoco(builtin("paper-dynamic-mujoco"))
    assert "\n" not in str(info.value)
    assert isinstance(info.value, MissingDependency) and info.value.extra == "mujoco" and info.value.name == "mujoco"


def test_importing_the_module_does_not_import_mujoco():
    code = "import sys, varipole.mujoco_plant; assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"caster_distance_ratio": 1.0}, "details.caster_distance_ratio"),
        ({"wheel_mass_ratio": 0.0}, "details.wheel_mass_ratio"),
        ({"caster_friction": -0.1}, "details.caster_friction"),
        ({"servo_time_constant": float("nan")}, "details.servo_time_constant"),
    ],
)
def test_body_details_validate_themselves(kwargs, field):
    from varipole.mujoco_plant import BodyDetails

    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        BodyDetails(**kwargs)


@pytest.mark.parametrize("robot", [PAPER_ROBOT, HIDDEN_ROBOT], ids=["paper", "hidden"])
def test_body_effects_and_equivalent_params_match_first_principles(robot):
    from varipole.mujoco_plant import body_effects, equivalent_params

    k = body(robot)
    eff = body_effects(RobotParams(**robot))
    assert eff.effective_mass == pytest.approx(k["M"], rel=1e-12)
    assert eff.effective_turning_inertia == pytest.approx(k["J"], rel=1e-12)
    assert eff.caster_load == pytest.approx(k["m"] * G * k["d"] / k["L"], rel=1e-12)
    eq = equivalent_params(RobotParams(**robot))
    # the paper's model with these parameters has the massive-wheel dynamics
    v, w, tau = 0.3, -0.7, np.array([0.4, -0.1])
    expected = [
        (k["m"] * k["d"] * w**2 + tau.sum() / k["r"]) / k["M"],
        (-k["m"] * k["d"] * w * v + k["b"] * (tau[0] - tau[1]) / k["r"]) / k["J"],
    ]
    np.testing.assert_allclose(eq.accelerations(v, w, tau), expected, rtol=1e-12)


# --- the generated body ------------------------------------------------------------------


@needs_mujoco
@pytest.mark.parametrize("robot", [PAPER_ROBOT, HIDDEN_ROBOT], ids=["paper", "hidden"])
@pytest.mark.parametrize("model", ["dynamic", "kinematic"])
def test_mjcf_body_has_the_robot_parameters(robot, model):
    from varipole.hardware import Limits
    from varipole.mujoco_plant import MujocoRobot

    k = body(robot)
    limits = Limits(wheel_torque=0.3) if model == "dynamic" else Limits(wheel_speed=4.0)
    m = MujocoRobot(RobotParams(**robot), model, limits=limits).mj_model
    chassis = m.body("chassis")
    assert chassis.mass[0] == pytest.approx(k["m"], rel=1e-12)
    np.testing.assert_allclose(chassis.ipos, [k["d"], 0, 0], atol=1e-12)  # centre of mass ahead of the axle
    assert chassis.inertia[2] == pytest.approx(robot["inertia"], rel=1e-12)  # yaw inertia about it
    assert m.body_subtreemass[chassis.id] == pytest.approx(k["m"] + 2 * k["m_w"], rel=1e-12)
    for side, y in (("right", -k["b"]), ("left", k["b"])):
        wheel = m.body(f"{side}_wheel")
        np.testing.assert_allclose(wheel.pos, [0, y, 0], atol=1e-12)
        assert wheel.mass[0] == pytest.approx(k["m_w"], rel=1e-12)
        assert wheel.inertia[1] == pytest.approx(k["j_spin"], rel=1e-12)
        np.testing.assert_allclose(m.joint(side).axis, [0, 1, 0])
        assert m.geom(f"{side}_tyre").size[0] == pytest.approx(k["r"])
    np.testing.assert_allclose(m.geom("caster").pos[[0, 1]], [k["L"], 0], atol=1e-12)
    assert m.geom("caster").pos[2] - m.geom("caster").size[0] == pytest.approx(-k["r"])  # touches the floor
    assert m.geom("caster").priority[0] > m.geom("floor").priority[0]
    lim = 0.3 if model == "dynamic" else 4.0
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-lim, lim]] * 2)
    bias = m.actuator_biasprm[:, 2]  # velocity servos: -kv qvel; motors none
    assert np.all(bias < 0) if model == "kinematic" else np.all(bias == 0)


@needs_mujoco
def test_frictionless_caster_is_condim_1():
    from varipole.mujoco_plant import BodyDetails, MujocoRobot

    m = MujocoRobot(RobotParams(**PAPER_ROBOT), "dynamic", BodyDetails(caster_friction=0.0)).mj_model
    assert m.geom("caster").condim[0] == 1
    assert m.geom("floor").condim[0] == 3


@needs_mujoco
@pytest.mark.parametrize("robot", [PAPER_ROBOT, HIDDEN_ROBOT], ids=["paper", "hidden"])
def test_at_rest_the_caster_carries_its_share(robot):
    from varipole.mujoco_plant import MujocoRobot

    k = body(robot)
    bot = MujocoRobot(RobotParams(**robot), "dynamic")
    bot.reset(0.3, -0.2, 1.0)
    bot.step(200)
    # moments about the axle: N L = m g d; the wheels' own weight rests on their contacts
    assert bot.caster_load() == pytest.approx(k["m"] * G * k["d"] / k["L"], rel=2e-3)
    state = bot.state()
    np.testing.assert_allclose(state[:3], [0.3, -0.2, 1.0], atol=1e-5)
    np.testing.assert_allclose(state[3:], 0.0, atol=1e-5)


@needs_mujoco
@pytest.mark.parametrize("caster_mu", [0.0, CASTER_MU])
@pytest.mark.parametrize("robot", [PAPER_ROBOT, HIDDEN_ROBOT], ids=["paper", "hidden"])
def test_straight_torque_push_gives_m_a(robot, caster_mu):
    """Equal torques from rest: M a = (tau_r + tau_l)/r - mu N, N from the pitch balance."""
    from varipole.mujoco_plant import BodyDetails, MujocoRobot

    k = body(robot, caster_mu)
    tau = 0.1 * k["m"] * k["r"]  # drives about 0.19 m/s^2
    bot = MujocoRobot(RobotParams(**robot), "dynamic", BodyDetails(caster_friction=caster_mu))
    bot.reset(0.0, 0.0, 0.4)
    bot.command([tau, tau], RobotParams(**robot))
    bot.step(200)
    v0, t0 = bot.state()[3], bot.time
    bot.step(800)
    s, t1 = bot.state(), bot.time
    load = (k["m"] * G * k["d"] - 2 * tau) / (k["L"] - k["r"] * caster_mu)
    expected = (2 * tau / k["r"] - caster_mu * load) / k["M"]
    assert (s[3] - v0) / (t1 - t0) == pytest.approx(expected, abs=3e-3 * 2 * tau / (k["r"] * k["M"]))
    assert abs(s[4]) < 1e-6 and s[2] == pytest.approx(0.4, abs=1e-6)  # straight
    assert np.abs(bot.slip()).max() < 1e-3  # m/s: the tyres roll


@needs_mujoco
def test_other_body_details_follow_through():
    """Heavier wheels, a caster closer to the centre of mass, more drag: the same oracles hold."""
    from varipole.mujoco_plant import BodyDetails, MujocoRobot, body_effects

    details = BodyDetails(wheel_mass_ratio=0.05, wheel_width_ratio=0.3, caster_distance_ratio=2.0, caster_friction=0.03)
    k = body(HIDDEN_ROBOT, 0.03, wheel_mass=0.05, width=0.3, caster_at=2.0)
    robot = RobotParams(**HIDDEN_ROBOT)
    eff = body_effects(robot, details)
    assert (eff.effective_mass, eff.effective_turning_inertia) == pytest.approx((k["M"], k["J"]), rel=1e-12)
    bot = MujocoRobot(robot, "dynamic", details)
    assert bot.mj_model.body("left_wheel").mass[0] == pytest.approx(k["m_w"], rel=1e-12)
    assert bot.mj_model.geom("caster").pos[0] == pytest.approx(k["L"], rel=1e-12)
    bot.reset(0.0, 0.0, 0.0)
    assert bot.caster_load() == pytest.approx(k["m"] * G * k["d"] / k["L"], rel=2e-3)
    tau = 0.1 * k["m"] * k["r"]
    bot.command([tau, tau], robot)
    bot.step(200)
    v0, t0 = bot.state()[3], bot.time
    bot.step(800)
    load = (k["m"] * G * k["d"] - 2 * tau) / (k["L"] - k["r"] * 0.03)
    expected = (2 * tau / k["r"] - 0.03 * load) / k["M"]
    assert (bot.state()[3] - v0) / (bot.time - t0) == pytest.approx(expected, abs=3e-3 * 2 * tau / (k["r"] * k["M"]))


@needs_mujoco
@pytest.mark.parametrize("robot", [PAPER_ROBOT, HIDDEN_ROBOT], ids=["paper", "hidden"])
def test_opposite_torques_turn_the_effective_inertia(robot):
    from varipole.mujoco_plant import BodyDetails, MujocoRobot

    k = body(robot)
    tau = 0.05 * k["J"] * k["r"] / k["b"]
    bot = MujocoRobot(RobotParams(**robot), "dynamic", BodyDetails(caster_friction=0.0))
    bot.reset(0.0, 0.0, 0.0)
    bot.command([tau, -tau], RobotParams(**robot))
    bot.step(100)
    w0, t0 = bot.state()[4], bot.time
    bot.step(400)
    rate = (bot.state()[4] - w0) / (bot.time - t0)
    assert rate == pytest.approx(2 * k["b"] * tau / (k["r"] * k["J"]), rel=3e-3)


@needs_mujoco
def test_a_blow_up_is_reported_not_reset_away(monkeypatch, tmp_path):
    from varipole.mujoco_plant import MujocoRobot

    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT

    bot = MujocoRobot(RobotParams(**PAPER_ROBOT), "dynamic")
    bot.reset(0.0, 0.0, 0.0)
    bot.step(10)
    assert not bot.diverged()
    bot.command([1e200, -1e200], RobotParams(**PAPER_ROBOT))  # MuJoCo zeroes such a control and warns
    bot.step(2)
    assert bot.diverged()
    bot.reset(0.0, 0.0, 0.0)
    assert not bot.diverged()


# --- closed loop ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_run():
    if not HAVE_MUJOCO:
        pytest.skip("needs the mujoco extra")
    from varipole.mujoco_plant import simulate_mujoco

    scenario = builtin("paper-dynamic-mujoco")
    return scenario, simulate_mujoco(scenario)


@pytest.fixture(scope="module")
def hidden_run(oracle):
    if not HAVE_MUJOCO:
        pytest.skip("needs the mujoco extra")
    from varipole.mujoco_plant import simulate_mujoco

    scenario = from_dict(mujoco_dict(oracle, "dynamic", HIDDEN_ROBOT))
    return scenario, simulate_mujoco(scenario)


def quasi_static_lag(oracle, robot: dict, times):
    """``α3/α1 δ``: the error a constant deceleration ``δ`` leaves in the designed error equation."""
    k = body(robot)
    alpha = oracle.closed_form_gains(oracle.paper_dynamic_modes, times)
    load = k["m"] * G * k["d"] / k["L"]
    return alpha[:, 2] / alpha[:, 0] * CASTER_MU * load / k["M"]


@needs_mujoco
@pytest.mark.parametrize("which, robot", [("paper", PAPER_ROBOT), ("hidden", HIDDEN_ROBOT)], ids=["paper", "hidden"])
def test_tracking_agrees_with_the_wheel_and_caster_ode(which, robot, paper_run, hidden_run):
    scenario, res = paper_run if which == "paper" else hidden_run
    ode = ode_run(scenario, WheelCasterPlant.of(robot))
    gap = distance(res, ode)
    assert gap[res.t >= 10].max() < ODE_AGREEMENT
    assert gap.max() < 2e-3  # through the transient


@needs_mujoco
@pytest.mark.parametrize("which, robot", [("paper", PAPER_ROBOT), ("hidden", HIDDEN_ROBOT)], ids=["paper", "hidden"])
def test_error_after_the_transient_is_the_caster_drag_lag(which, robot, paper_run, hidden_run, oracle):
    scenario, res = paper_run if which == "paper" else hidden_run
    times = [10.0, 15.0, 20.0]
    err = np.hypot(*res.error_at(times).T)
    np.testing.assert_allclose(err, quasi_static_lag(oracle, robot, times), rtol=0.2)
    assert res.max_error(after=10.0) < 5e-3
    assert res.rms_error(after=10.0) < 3e-3
    ideal = replace(scenario, plant_kind="model").simulate()
    assert ideal.max_error(after=10.0) < 1e-9  # the gap is the body's, not the law's


@needs_mujoco
def test_the_robot_stays_on_its_wheels_and_caster(paper_run, hidden_run):
    for scenario, res in (paper_run, hidden_run):
        s = res.signals
        nominal = body(dict(zip(("mass", "inertia", "com_offset", "wheel_radius", "half_track"),
                                (getattr(scenario.plant_robot, f) for f in ("mass", "inertia", "com_offset",
                                                                            "wheel_radius", "half_track")))))  # fmt: skip
        load = nominal["m"] * G * nominal["d"] / nominal["L"]
        assert 0.9 * load < s["caster_load"].min() and s["caster_load"].max() < 1.1 * load
        late = res.t >= 1.0
        for name in ("slip_r", "slip_l", "slip_lateral"):
            assert np.abs(s[name][late]).max() < 1e-3  # m/s


@needs_mujoco
def test_frictionless_caster_closes_the_gap_to_wheel_inertia_alone():
    from varipole.mujoco_plant import BodyDetails, equivalent_params, simulate_mujoco
    from varipole.models import DynamicPlant

    scenario = builtin("paper-dynamic-mujoco")
    res = simulate_mujoco(scenario, details=BodyDetails(caster_friction=0.0))
    assert res.max_error(after=10.0) < 2e-4
    model = ode_run(scenario, DynamicPlant(equivalent_params(scenario.plant_robot)))
    assert distance(res, model)[res.t >= 10].max() < 1e-4


@needs_mujoco
def test_result_carries_what_export_needs(paper_run, tmp_path):
    import json

    from varipole.export import run_table, write_run

    scenario, res = paper_run
    write_run(tmp_path / "out", scenario, res)
    header = (tmp_path / "out" / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == run_table(scenario, res)[0]
    assert {"wheel_speed_r", "wheel_speed_l", "slip_r", "slip_l", "slip_lateral"} <= set(header)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["metrics"]["max_error_after_window"] == pytest.approx(float(res.max_error(after=10.0)))
    assert summary["versions"]["mujoco"] == res.info["mujoco_version"]
    assert res.method == "mujoco" and res.info["plant"] == "mujoco"
    assert res.y.shape == (res.t.size, 5) and res.u.shape == (res.t.size, 2)
    np.testing.assert_allclose(res.signals["e1"], res.y[:, 0] - scenario.trajectory(res.t)[:, 0], atol=1e-15)


@needs_mujoco
def test_plant_table_sizes_the_body_not_the_controller(oracle):
    from varipole.mujoco_plant import simulate_mujoco

    d = mujoco_dict(oracle, "dynamic", duration=1.0)
    d["plant"] = {"kind": "mujoco", "mass": 12.0}
    res = simulate_mujoco(from_dict(d))
    heavier = body(dict(PAPER_ROBOT, mass=12.0))
    assert res.info["body_effects"]["effective_mass"] == pytest.approx(heavier["M"], rel=1e-12)


# --- digital control, limits, noise ------------------------------------------------------------


@needs_mujoco
def test_50hz_with_limits_stays_stable_and_within_them():
    from varipole.mujoco_plant import simulate_mujoco

    scenario = builtin("paper-dynamic-mujoco-limits")
    res = simulate_mujoco(scenario)
    s, lim = res.signals, scenario.limits
    assert res.info["control_period"] == pytest.approx(0.02)
    assert res.info["peak_limit_ratio"] > 1.2  # the limits did bind
    assert max(np.abs(s["tau_r"]).max(), np.abs(s["tau_l"]).max()) <= lim.wheel_torque * (1 + 1e-12)
    # wheel speeds are states: the limit holds on the controller's model, the body's wheels overshoot by its mismatch
    assert max(np.abs(s["wheel_speed_r"]).max(), np.abs(s["wheel_speed_l"]).max()) < lim.wheel_speed * 1.01
    assert res.max_error(after=10.0) < 5e-3


@needs_mujoco
def test_noisy_sensors_and_limits_stay_stable(oracle):
    from varipole.mujoco_plant import simulate_mujoco

    d = mujoco_dict(oracle, "dynamic", control={"rate": 50.0}, limits={"wheel_torque": 0.2, "wheel_speed": 5.0},
                    sensors={"x": 0.002, "y": 0.002, "theta": 0.01, "v": 0.005, "omega": 0.01, "seed": 7})  # fmt: skip
    res = simulate_mujoco(from_dict(d))
    s = res.signals
    assert res.info["seed"] == 7
    assert max(np.abs(s["tau_r"]).max(), np.abs(s["tau_l"]).max()) <= 0.2 * (1 + 1e-12)
    assert max(np.abs(s["wheel_speed_r"]).max(), np.abs(s["wheel_speed_l"]).max()) < 5.0 * 1.02
    assert res.max_error(after=10.0) < 2e-2


@needs_mujoco
def test_same_seed_same_run_and_delay_is_applied(oracle):
    from varipole.mujoco_plant import simulate_mujoco

    d = mujoco_dict(oracle, "dynamic", duration=2.0, control={"rate": 100.0, "delay": 2},
                    sensors={"x": 0.001, "y": 0.001, "seed": 3})  # fmt: skip
    a, b = simulate_mujoco(from_dict(d)), simulate_mujoco(from_dict(d))
    np.testing.assert_array_equal(a.y, b.y)
    d["control"]["delay"] = 0
    c = simulate_mujoco(from_dict(d))
    assert np.abs(a.y - c.y).max() > 1e-4  # the delay changes the run


@needs_mujoco
def test_kinematic_servos_track_the_commanded_speeds():
    from varipole.mujoco_plant import simulate_mujoco

    scenario = builtin("paper-kinematic-mujoco")
    res = simulate_mujoco(scenario)
    s = res.signals
    assert res.y.shape == (res.t.size, 3)
    assert res.max_error(after=10.0) < 1e-3
    # the servos follow (v, omega) = u with the speed lag of a 20 ms servo
    late = res.t >= 2.0
    assert np.abs(s["v"][late] - res.u[late, 0]).max() < 2e-3
    assert np.abs(s["omega"][late] - res.u[late, 1]).max() < 2e-2
    np.testing.assert_array_equal(s["u2"], res.u[:, 1])


# --- errors ----------------------------------------------------------------------------------------


@needs_mujoco
def test_centre_of_mass_on_the_axle_is_refused(oracle):
    from varipole.mujoco_plant import simulate_mujoco

    d = mujoco_dict(oracle, "dynamic", robot=dict(PAPER_ROBOT, com_offset=0.0))
    with pytest.raises(ScenarioError, match=r"plant\.com_offset.*caster"):
        simulate_mujoco(from_dict(d))


@needs_mujoco
def test_control_period_must_be_whole_steps(oracle):
    from varipole.mujoco_plant import simulate_mujoco

    with pytest.raises(ScenarioError, match=r"control\.rate"):
        simulate_mujoco(from_dict(mujoco_dict(oracle, "dynamic", control={"rate": 300.0})))


@needs_mujoco
@pytest.mark.parametrize("kwargs, field", [({"video": "run.mp4"}, "video"), ({"video": "r.gif", "size": (0, 10)}, "size"),
                                           ({"video": "r.gif", "fps": 0.0}, "fps")])  # fmt: skip
def test_bad_video_options(kwargs, field, oracle, tmp_path):
    from varipole.mujoco_plant import simulate_mujoco

    kwargs["video"] = tmp_path / kwargs["video"]
    with pytest.raises(ScenarioError, match=f"`{field}`"):
        simulate_mujoco(from_dict(mujoco_dict(oracle, "dynamic", duration=1.0)), **kwargs)


def short_gif(oracle, tmp_path, size):
    """The GIF of a 1 s dynamic run at 10 fps, ``size`` = (height, width); skipped without OpenGL (not on CI)."""
    import os

    from varipole.mujoco_plant import simulate_mujoco

    path = tmp_path / "run.gif"
    try:
        simulate_mujoco(from_dict(mujoco_dict(oracle, "dynamic", duration=1.0)), video=path, fps=10, size=size)
    except SimulationError as exc:
        if "OpenGL" in str(exc) and not os.environ.get("CI"):
            pytest.skip(f"no OpenGL here: {exc}")
        raise
    return path


@needs_mujoco
def test_gif_of_a_short_run(oracle, tmp_path):
    from PIL import Image

    with Image.open(short_gif(oracle, tmp_path, (120, 160))) as gif:
        assert gif.n_frames == 11 and gif.size == (160, 120)
        frame = np.asarray(gif.convert("RGB"))
    assert frame.std() > 5  # not blank


@needs_mujoco
def test_gif_frames_carry_a_time_stamp_and_a_legend(oracle, tmp_path):
    from PIL import Image

    from varipole.mujoco_plant._frames import DESIRED_RGBA, TRAIL_RGBA

    with Image.open(short_gif(oracle, tmp_path, (240, 320))) as gif:
        first = np.asarray(gif.convert("RGB")).astype(int)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB")).astype(int)

    def share(region, rgb, tol=40):
        return float((np.abs(region - np.array(rgb)).max(axis=-1) < tol).mean())

    stamp = (slice(0, 30), slice(0, 110))  # top left
    for f in (first, last):
        assert share(f[stamp], (255, 255, 255)) > 0.3 and share(f[stamp], (0, 0, 0), 60) > 0.005, "no time stamp"
    assert np.abs(first[stamp] - last[stamp]).sum() > 500, "the time stamp does not change"
    legend = first[-50:, :160]  # bottom left; the first frame has no trail in the scene yet
    for rgba in (DESIRED_RGBA, TRAIL_RGBA):
        rgb = tuple(round(255 * c) for c in rgba[:3])
        assert share(legend, rgb) > 0.003, f"no legend line of colour {rgb}"


# --- command line ------------------------------------------------------------------------------------


def short_mujoco_toml(tmp_path, name: str = "paper-dynamic-mujoco"):
    from importlib import resources

    text = (resources.files("varipole") / "builtin_scenarios" / f"{name}.toml").read_text(encoding="utf-8")
    text = text.replace("duration = 20.0", "duration = 2.0").replace("settle_time = 10.0", "settle_time = 1.0")
    path = tmp_path / f"{name}-short.toml"
    path.write_text(text, encoding="utf-8")
    return path


@needs_mujoco
def test_cli_run_writes_the_comparison_with_the_ideal_model(tmp_path, capsys):
    import json

    from varipole.cli import main

    out = tmp_path / "out"
    assert main(["run", str(short_mujoco_toml(tmp_path)), "--out", str(out)]) == 0
    assert {"comparison.png", "comparison.svg", "path.png", "signals.png"} <= {p.name for p in (out / "figures").iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["method"] == "mujoco" and summary["parameters"]["plant"] == "mujoco"
    printed = capsys.readouterr().out
    assert "mujoco" in printed.splitlines()[0] and "ideal model" in printed


@needs_mujoco
def test_cli_gif(tmp_path):
    from PIL import Image

    from varipole.cli import main

    out = tmp_path / "out"
    assert main(["run", str(short_mujoco_toml(tmp_path, "paper-kinematic-mujoco")), "--out", str(out), "--gif"]) == 0
    with Image.open(out / "figures" / "run.gif") as gif:
        assert gif.n_frames == 21  # 10 frames per simulated second, both ends


def test_cli_without_mujoco_says_how_to_install_in_one_line(monkeypatch, tmp_path, capsys):
    from varipole.cli import main

    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["run", "paper-dynamic-mujoco", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'varipole[mujoco]'" in err
    assert not (tmp_path / "out").exists()


def test_cli_gif_is_for_mujoco_runs(tmp_path, capsys):
    from varipole.cli import main

    assert main(["run", "paper-dynamic", "--gif", "--out", str(tmp_path / "out")]) == 2
    assert "`--gif`" in capsys.readouterr().err


@needs_mujoco
def test_limit_aware_poles_run_on_the_mujoco_body():
    from varipole.mujoco_plant import simulate_mujoco
    from varipole.poles import LimitAwarePoles, PoleScale

    scenario = builtin("paper-dynamic-mujoco-limits")
    poles = LimitAwarePoles(scenario.poles_x, PoleScale(min_scale=0.2))
    res = simulate_mujoco(replace(scenario, poles_x=poles, poles_y=poles))
    scale, ratio = res.signals["pole_scale"], res.signals["limit_ratio"]
    first = int(np.argmax(ratio > 1.0 + 1e-12))  # the first output sample whose command hit a limit
    assert ratio[first] > 1.0 and np.all(scale[: first + 1] == 1.0)  # the poles learn of it one sample late
    assert scale.min() < 0.95 and scale.min() >= 0.2  # slowed, within the floor
    assert scale[-1] == pytest.approx(1.0, abs=1e-6)  # restored once the limits stop binding
    assert res.max_error(after=10.0) < 5e-3
