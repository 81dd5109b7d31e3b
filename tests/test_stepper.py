"""The one sampled-data loop drives any plant through the stepper protocol (varipole._sampled).

The oracle of the protocol test is an independent plant: the unicycle
integrated exactly over each held command (circular arcs in closed form),
written here against the protocol alone. The model plant's RK4 must agree
with it to RK4's error, so the loop treats both plants the same way.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from varipole import scenarios
from varipole._errors import ScenarioError
from varipole._sampled import SteppedPlant, Stepper
from varipole.hardware import ControlSettings, Hardware, Limits, SensorNoise
from varipole.models import KinematicPlant, RobotParams
from varipole.registry import MODELS, model_named, model_of
from varipole.simulation import simulate


class _ArcStepper(Stepper):
    """The unicycle under a held ``(v, omega)``: each step an exact circular arc (a segment when omega = 0)."""

    def __init__(self, y0, batch):
        self.batch, self.state_names, self.record_names = batch, ("x", "y", "theta"), ("x", "y", "theta")
        self.y = np.broadcast_to(np.asarray(y0, dtype=float), batch + (3,)).copy()
        self.u = None
        self.steps = 0

    def state(self):
        return self.y.copy()

    def hold(self, u):
        self.u = np.array(u, dtype=float)

    def step(self, h):
        x, y, th = self.y[..., 0], self.y[..., 1], self.y[..., 2]
        v, w = self.u[..., 0], self.u[..., 1]
        th1 = th + w * h
        small = np.abs(w * h) < 1e-12
        ws = np.where(small, 1.0, w)
        dx = np.where(small, v * h * np.cos(th), v / ws * (np.sin(th1) - np.sin(th)))
        dy = np.where(small, v * h * np.sin(th), -v / ws * (np.cos(th1) - np.cos(th)))
        self.y = np.stack([x + dx, y + dy, th1], axis=-1)
        self.steps += 1


class _ArcPlant(SteppedPlant):
    state_names, input_names, model, method = ("x", "y", "theta"), ("v", "omega"), "kinematic", "arcs"

    def stepper(self, y0, *, batch, dt):
        self.last = _ArcStepper(y0, batch)
        return self.last

    def info(self, stepper):
        return {"arc_steps": stepper.steps}


@pytest.fixture(scope="module")
def kinematic_50hz():
    return scenarios.builtin("paper-kinematic-50hz")


def test_a_plant_of_exact_arcs_and_the_rk4_model_plant_give_the_same_run(kinematic_50hz):
    sc = replace(kinematic_50hz, duration=4.0)
    y0, c0 = sc.initial_state()
    arcs = simulate(_ArcPlant(), sc.controller(), y0, c0, duration=sc.duration, dt=sc.dt, sample_dt=sc.sample_dt,
                    hardware=sc.hardware)
    rk4 = sc.simulate()
    assert arcs.info["backend"] == arcs.method == "arcs" and arcs.info["arc_steps"] == round(sc.duration / sc.dt)
    assert np.abs(arcs.y - rk4.y).max() < 1e-9  # RK4's error over 4 s at dt = 1 ms, not the loop's
    assert np.abs(arcs.u - rk4.u).max() < 1e-7
    assert np.abs(arcs.u - rk4.u).max() > 0  # two different integrators, not one code path twice


def test_a_stepped_plant_runs_a_batch_and_each_robot_equals_its_own_run(kinematic_50hz):
    sc = replace(kinematic_50hz, duration=1.0)
    y0, c0 = sc.initial_state()
    y0s = y0 + np.array([[0.0, 0.0, 0.0], [0.05, -0.02, 0.1]])
    batch = simulate(_ArcPlant(), sc.controller(), y0s, c0, duration=1.0, dt=sc.dt, hardware=sc.hardware)
    for i in range(2):
        one = simulate(_ArcPlant(), sc.controller(), y0s[i], c0, duration=1.0, dt=sc.dt, hardware=sc.hardware)
        np.testing.assert_array_equal(batch.y[i], one.y)


def test_a_stepped_plant_runs_sampled_even_without_a_rate(kinematic_50hz):
    sc = scenarios.builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    r = simulate(_ArcPlant(), sc.controller(), y0, c0, duration=0.1, dt=sc.dt)
    assert r.info["sampled"] and r.info["control_period"] == sc.dt


def test_a_stepped_plant_refuses_dop853(kinematic_50hz):
    y0, c0 = kinematic_50hz.initial_state()
    with pytest.raises(ScenarioError, match=r"^`method`: 'dop853' integrates continuous control only; the arcs plant"):
        simulate(_ArcPlant(), kinematic_50hz.controller(), y0, c0, duration=0.1, method="dop853")


def test_the_hardware_bundle_is_the_four_keywords(kinematic_50hz):
    sc = replace(kinematic_50hz, duration=1.0, sensors=SensorNoise(x=0.01, seed=3),
                 limits=Limits(wheel_speed=30.0))
    y0, c0 = sc.initial_state()
    a = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, hardware=sc.hardware)
    b = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, control=sc.control, sensors=sc.sensors,
                 limits=sc.limits)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)


def test_hardware_and_one_of_its_parts_together_are_refused(kinematic_50hz):
    y0, c0 = kinematic_50hz.initial_state()
    with pytest.raises(ScenarioError, match=r"^`hardware`: give either `hardware` or `limits`, not both\.$"):
        simulate(KinematicPlant(), kinematic_50hz.controller(), y0, c0, duration=0.1, hardware=Hardware(),
                 limits=Limits())


def test_hardware_checks_its_parts():
    with pytest.raises(ScenarioError, match=r"^`control`: must be a ControlSettings; got dict\.$"):
        Hardware(control={})
    assert Hardware().robot == RobotParams() and not Hardware().sampled
    assert Hardware(ControlSettings(rate=50.0)).sampled


@pytest.mark.parametrize("name", sorted(MODELS))
def test_each_registered_model_fits_its_plant_its_law_and_its_scenarios(name):
    model = MODELS[name]
    sc = scenarios.builtin(f"paper-{name}")
    plant, law = model.plant(sc.robot), sc.controller()
    assert plant.state_names == model.state_names and plant.input_names == model.input_names
    assert law.input_names == model.input_names and law.state_names == model.law_state
    assert isinstance(law, model.law_type) and model_of(plant) == name
    assert sc.order == model.order == len(sc.poles_x(0.0))
    assert set(sc.initial) == set(model.initial_keys) == set(model.state_names + model.law_state) | (
        {"omega"} if name == "dynamic" else set())
    y0, c0 = sc.initial_state()
    assert y0.shape == (len(model.state_names),) and c0.shape == (len(model.law_state),)


def test_an_unknown_model_is_refused_naming_the_field():
    with pytest.raises(ScenarioError, match=r"^`model`: must be one of 'kinematic', 'dynamic'; got 'wheeled'\.$"):
        model_named("wheeled")
    with pytest.raises(ScenarioError, match=r"^`plant.model`: must be one of .*; got int 3\.$"):
        model_named(3, "plant.model")


def test_limits_are_enforced_with_the_robot_the_controller_believes_in():
    sc = scenarios.builtin("paper-dynamic-limits")
    robot = replace(sc.robot, mass=1.3 * sc.robot.mass, inertia=1.2 * sc.robot.inertia)
    ctrl = sc.controller().__class__(sc.trajectory, sc.poles_x, sc.poles_y, params=robot)
    y0, c0 = sc.initial_state()
    run = dict(duration=2.0, dt=sc.dt)
    implied = simulate(sc.plant(), ctrl, y0, c0, control=sc.control, limits=sc.limits, **run)
    named = simulate(sc.plant(), ctrl, y0, c0, hardware=Hardware(sc.control, limits=sc.limits, robot=robot), **run)
    other = simulate(sc.plant(), ctrl, y0, c0, hardware=Hardware(sc.control, limits=sc.limits), **run)
    np.testing.assert_array_equal(implied.u, named.u)
    assert np.abs(implied.u - other.u).max() > 1e-6  # the robot used matters, so the default was the belief
