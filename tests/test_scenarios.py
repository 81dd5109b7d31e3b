"""Tests of varipole.scenarios: the built-ins, loading, and every validation rule.

Oracles: the built-ins against the values METHOD §5 prints; each invalid
table is a valid one (the paper's, from conftest) with a single fault, and
the error must name the faulty key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from varipole._errors import ExpressionError, ScenarioError, SingularityError
from varipole.controllers import DynamicFlatnessController, KinematicFlatnessController
from varipole.models import DynamicPlant, KinematicPlant, RobotParams
from varipole.scenarios import builtin, builtin_names, from_dict, load

DATA = Path(__file__).parent / "scenarios"
#: Built-in trajectories and poles against METHOD §5's closed forms (relative).
CLOSED_FORM_RTOL = 1e-12
#: Times at which the built-ins are compared with METHOD §5.
TIMES = np.linspace(0.0, 20.0, 41)

PAPER = {
    "paper-kinematic": {"model": "kinematic", "n": 2, "y0": [-0.1, 0.1, -0.5], "c0": [0.05]},
    "paper-dynamic": {"model": "dynamic", "n": 3, "y0": [-0.1, 0.1, -0.5, 0.05, 0.0], "c0": [0.0]},
}


# --- the built-ins -----------------------------------------------------------------------------

def test_builtin_names_list_the_paper_scenarios():
    assert {"paper-kinematic", "paper-dynamic"} <= set(builtin_names())
    assert builtin_names() == sorted(builtin_names())


@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_loads_and_builds(name):
    sc = builtin(name)
    assert sc.name == name
    plant, ctrl = sc.plant(), sc.controller()
    y0, c0 = sc.initial_state()
    assert y0.shape == (plant.n_state,) and c0.shape == (ctrl.n_state,)
    u, c_dot = ctrl(0.0, y0, c0)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(c_dot))


@pytest.mark.parametrize("name", builtin_names())
def test_load_by_name_gives_the_builtin(name):
    a, b = load(name), builtin(name)
    assert (a.name, a.model, a.duration, a.dt, a.sample_dt, dict(a.initial)) == (
        b.name, b.model, b.duration, b.dt, b.sample_dt, dict(b.initial))  # fmt: skip


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_builtin_has_methods_model_and_initial_state(name):
    sc, expected = builtin(name), PAPER[name]
    y0, c0 = sc.initial_state()
    assert sc.model == expected["model"] and sc.order == expected["n"]
    assert sc.duration == 20.0
    np.testing.assert_array_equal(y0, expected["y0"])
    np.testing.assert_array_equal(c0, expected["c0"])
    ctrl_cls = KinematicFlatnessController if sc.model == "kinematic" else DynamicFlatnessController
    plant_cls = KinematicPlant if sc.model == "kinematic" else DynamicPlant
    assert isinstance(sc.controller(), ctrl_cls) and isinstance(sc.plant(), plant_cls)


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_builtin_trajectory_is_methods_s_curve(name, k, oracle):
    got = builtin(name).trajectory(TIMES, order=k)
    np.testing.assert_allclose(got[:, 0], oracle.paper_xd(TIMES, k), rtol=CLOSED_FORM_RTOL, atol=1e-15)
    np.testing.assert_allclose(got[:, 1], oracle.paper_yd(TIMES, k), rtol=CLOSED_FORM_RTOL, atol=1e-15)


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_builtin_poles_are_methods(name):
    sc = builtin(name)
    a = 1 + TIMES / 4
    expected = [-a + 1j * a, -a - 1j * a] + ([-2 - TIMES / 4] if sc.order == 3 else [])
    np.testing.assert_allclose(sc.poles_x(TIMES), np.stack(expected, axis=-1), rtol=CLOSED_FORM_RTOL)
    assert sc.poles_y is sc.poles_x


def test_paper_dynamic_builtin_documents_robot_defaults():
    assert builtin("paper-dynamic").robot == RobotParams()


# --- loading from files --------------------------------------------------------------------------

def test_load_from_path_reads_every_section():
    sc = load(DATA / "circle-dynamic.toml")
    assert (sc.name, sc.model, sc.duration) == ("circle-dynamic", "dynamic", 10.0)
    assert isinstance(sc.duration, float)
    assert dict(sc.initial) == {"x": 1.05, "y": -0.05, "theta": 1.4, "v": 0.15, "a": 0.01, "omega": 0.1}
    assert sc.robot == RobotParams(mass=4.0, inertia=0.1, com_offset=0.02, wheel_radius=0.03, half_track=0.12)
    assert sc.report_times == (1.0, 5.0, 10.0) and sc.settle_time == 3.0
    t = np.array([0.0, 2.5, 7.0])
    np.testing.assert_allclose(sc.poles_x(t), np.tile([-1.0, -2.0, -3.0], (3, 1)))
    np.testing.assert_allclose(sc.poles_y(t), np.stack([-1 + 2j + 0 * t, -1 - 2j + 0 * t, -0.5 - 0.1 * t], -1))
    np.testing.assert_allclose(sc.trajectory(t), np.stack([np.cos(0.2 * t), np.sin(0.2 * t)], -1), rtol=1e-14)


def test_load_from_string_path(tmp_path):
    path = tmp_path / "copy.toml"
    path.write_text((DATA / "circle-dynamic.toml").read_text(encoding="utf-8"), encoding="utf-8")
    assert load(str(path)).name == "circle-dynamic"


def test_load_existing_file_without_toml_suffix(tmp_path):
    path = tmp_path / "scenario.txt"
    path.write_text((DATA / "rest-start.toml").read_text(encoding="utf-8"), encoding="utf-8")
    assert load(path).name == "rest-start"


def test_source_table_is_kept_for_the_record():
    sc = load(DATA / "circle-dynamic.toml")
    assert sc.source["poles"]["y"] == ["-1 + 2*I", "-1 - 2*I", "-0.5 - 0.1*t"]


# --- defaults ----------------------------------------------------------------------------------

def test_defaults_for_optional_keys(kinematic_dict):
    for key in ("dt", "sample_dt", "description"):
        kinematic_dict.pop(key)
    sc = from_dict(kinematic_dict)
    assert (sc.dt, sc.sample_dt, sc.description) == (1e-3, 1e-2, "")
    assert sc.robot == RobotParams()
    assert sc.settle_time == 10.0
    assert sc.report_times == (5.0, 10.0, 15.0, 20.0)


def test_dynamic_initial_acceleration_and_turn_rate_default_to_zero(dynamic_dict):
    del dynamic_dict["initial"]["a"], dynamic_dict["initial"]["omega"]
    sc = from_dict(dynamic_dict)
    assert (sc.initial["a"], sc.initial["omega"]) == (0.0, 0.0)


def test_poles_y_defaults_to_poles_x(kinematic_dict):
    sc = from_dict(kinematic_dict)
    assert sc.poles_y is sc.poles_x


def test_number_is_accepted_as_constant_trajectory(kinematic_dict):
    kinematic_dict["trajectory"] = {"x": "0.1*t", "y": 0}
    sc = from_dict(kinematic_dict)
    np.testing.assert_array_equal(sc.trajectory(np.array([0.0, 3.0]))[:, 1], [0.0, 0.0])


def test_default_report_times_do_not_reject_a_valid_grid(kinematic_dict):
    """Without [metrics], quarter durations off the sample grid (0.25 s at 0.1 s) must not be an error."""
    kinematic_dict.update(duration=1.0, sample_dt=0.1)
    sc = from_dict(kinematic_dict)
    k = np.array(sc.report_times) / sc.sample_dt
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_scenario_is_immutable(kinematic_dict):
    sc = from_dict(kinematic_dict)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.duration = 5.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        sc.initial["x"] = 1.0  # type: ignore[index]


# --- validation: one fault per case ---------------------------------------------------------------

def _set(path, value):
    def op(d):
        *head, last = path.split(".")
        for k in head:
            d = d.setdefault(k, {})
        d[last] = value

    return op


def _del(path):
    def op(d):
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        del d[last]

    return op


P2 = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
P3 = P2 + ["-2 - 0.25*t"]

INVALID = [
    # unknown keys
    ("kinematic", _set("colour", "red"), ScenarioError, r"^`colour`: unknown key; allowed here: "),
    ("kinematic", _set("initial.speed", 1.0), ScenarioError, r"^`initial\.speed`: unknown key"),
    ("kinematic", _set("trajectory.z", "t"), ScenarioError, r"^`trajectory\.z`: unknown key"),
    ("kinematic", _set("poles.z", P2), ScenarioError, r"^`poles\.z`: unknown key"),
    ("dynamic", _set("robot.colour", 1.0), ScenarioError, r"^`robot\.colour`: unknown key"),
    ("kinematic", _set("metrics.when", [1.0]), ScenarioError, r"^`metrics\.when`: unknown key"),
    ("kinematic", _set("initial.a", 0.0), ScenarioError, r"^`initial\.a`: unknown key; allowed here: theta, v, x, y"),
    ("kinematic", _set("initial.omega", 0.0), ScenarioError, r"^`initial\.omega`: unknown key"),
    # missing keys
    ("kinematic", _del("name"), ScenarioError, r"^`name`: is missing"),
    ("kinematic", _del("model"), ScenarioError, r"^`model`: is missing"),
    ("kinematic", _del("duration"), ScenarioError, r"^`duration`: is missing"),
    ("kinematic", _del("trajectory"), ScenarioError, r"^`trajectory`: is missing"),
    ("kinematic", _del("trajectory.x"), ScenarioError, r"^`trajectory\.x`: is missing"),
    ("kinematic", _del("trajectory.y"), ScenarioError, r"^`trajectory\.y`: is missing"),
    ("kinematic", _del("poles"), ScenarioError, r"^`poles`: is missing"),
    ("kinematic", _del("poles.x"), ScenarioError, r"^`poles\.x`: is missing \(a list of 2 PD-eigenvalues"),
    ("kinematic", _del("initial"), ScenarioError, r"^`initial`: is missing"),
    ("kinematic", _del("initial.theta"), ScenarioError, r"^`initial\.theta`: is missing"),
    ("dynamic", _del("initial.v"), ScenarioError, r"^`initial\.v`: is missing"),
    # wrong types
    ("kinematic", _set("duration", "20"), ScenarioError, r"^`duration`: must be a number; got str '20'"),
    ("kinematic", _set("duration", True), ScenarioError, r"^`duration`: must be a number; got bool True"),
    ("kinematic", _set("poles.x", "-1"), ScenarioError, r"^`poles\.x`: must be a list of 2 PD-eigenvalues; got str"),
    ("kinematic", _set("poles.x", ["-1", ["-2"]]), ScenarioError, r"^`poles\.x\[1\]`: must be an expression in t"),
    ("kinematic", _set("trajectory.x", True), ScenarioError,
     r"^`trajectory\.x`: must be an expression in t \(a string\) or a number; got bool True"),
    ("kinematic", _set("trajectory", "t"), ScenarioError, r"^`trajectory`: must be a table"),
    ("kinematic", _set("name", 3), ScenarioError, r"^`name`: must be a string; got int 3"),
    ("kinematic", _set("name", "a/b"), ScenarioError, r"^`name`: must be 1-100 characters of ASCII letters, digits, '-', '_' and '\.'"),
    ("kinematic", _set("model", "wheeled"), ScenarioError, r"^`model`: must be one of 'kinematic', 'dynamic'"),
    ("kinematic", _set("initial.x", "0"), ScenarioError, r"^`initial\.x`: must be a number"),
    ("kinematic", _set("metrics.times", 5.0), ScenarioError, r"^`metrics\.times`: must be a list of times"),
    # non-finite numbers
    ("kinematic", _set("duration", math.inf), ScenarioError, r"^`duration`: must be positive and finite; got inf"),
    ("kinematic", _set("initial.x", math.nan), ScenarioError, r"^`initial\.x`: must be finite; got nan"),
    ("kinematic", _set("trajectory.y", math.inf), ScenarioError, r"^`trajectory\.y`: must be finite; got inf"),
    ("dynamic", _set("robot.mass", math.inf), ScenarioError, r"^`robot\.mass`: must be finite; got inf"),
    # the time grid
    ("kinematic", _set("duration", 0.0), ScenarioError, r"^`duration`: must be positive"),
    ("kinematic", _set("dt", -0.001), ScenarioError, r"^`dt`: must be positive"),
    ("kinematic", _set("sample_dt", 0.0015), ScenarioError, r"^`sample_dt`: must be a whole multiple of `dt`"),
    ("kinematic", _set("duration", 20.005), ScenarioError, r"^`duration`: must be a whole multiple of `sample_dt`"),
    # number of poles
    ("kinematic", _set("poles.x", P3), ScenarioError,
     r"^`poles\.x`: must list 2 PD-eigenvalues for the kinematic model; got 3\.$"),
    ("dynamic", _set("poles.x", P2), ScenarioError,
     r"^`poles\.x`: must list 3 PD-eigenvalues for the dynamic model; got 2\.$"),
    ("dynamic", _set("poles.y", P2), ScenarioError,
     r"^`poles\.y`: must list 3 PD-eigenvalues for the dynamic model; got 2\.$"),
    # the spectrum
    ("kinematic", _set("poles.x", ["-1 + I", "-2 - I"]), ScenarioError,
     r"^`poles\.x`: the PD-eigenvalues must be real or in complex-conjugate pairs; at t = 0 s"),
    ("kinematic", _set("poles.y", ["-1 + I", "-1 - 2*I"]), ScenarioError,
     r"^`poles\.y`: the PD-eigenvalues must be real or in complex-conjugate pairs"),
    ("kinematic", _set("poles.x", ["-1", "-1"]), SingularityError,
     r"^`poles\.x`: the PD-eigenvalues are repeated .* at t = 0 s$"),
    ("kinematic", _set("poles.x", ["-1 - 0.1*t", "-1.5"]), SingularityError,
     r"^`poles\.x`: the PD-eigenvalues are repeated .* at t = 5 s$"),
    ("dynamic", _set("poles.y", ["-1", "-2", "-1"]), SingularityError, r"^`poles\.y`: the PD-eigenvalues are repeated"),
    ("kinematic", _set("poles.x", ["log(t) - 2", "-1"]), ScenarioError,
     r"^`poles\.x\[0\]`: this PD-eigenvalue or one of its derivatives is not finite at t = 0 s"),
    # expressions
    ("kinematic", _set("trajectory.x", "__import__('os')"), ExpressionError,
     r"^`trajectory\.x`: call of '__import__' is not allowed"),
    ("kinematic", _set("poles.x", ["__import__('os')", "-1"]), ExpressionError,
     r"^`poles\.x\[0\]`: call of '__import__' is not allowed"),
    ("kinematic", _set("poles.x", ["-1", "t.real"]), ExpressionError, r"^`poles\.x\[1\]`: attributes are not allowed"),
    ("kinematic", _set("trajectory.y", "I*t"), ScenarioError, r"^`trajectory\.y`: a trajectory must be real"),
    ("kinematic", _set("trajectory.x", "log(t)"), ScenarioError,
     r"^`trajectory\.x`: .*first 2 derivatives is not finite at t = 0 s"),
    ("dynamic", _set("trajectory.y", "log(10 - t)"), ScenarioError,
     r"^`trajectory\.y`: .*first 3 derivatives is not finite at t = 10 s"),
    # robot
    ("dynamic", _set("robot.mass", -1.0), ScenarioError, r"^`robot\.mass`: must be positive"),
    ("dynamic", _set("robot.half_track", 0.0), ScenarioError, r"^`robot\.half_track`: must be positive"),
    # metrics
    ("kinematic", _set("metrics.times", [1.005]), ScenarioError, r"^`metrics\.times\[0\]`: must be a sample time"),
    ("kinematic", _set("metrics.times", [5.0, 25.0]), ScenarioError, r"^`metrics\.times\[1\]`: must be a sample time"),
    ("kinematic", _set("metrics.times", [-1.0]), ScenarioError, r"^`metrics\.times\[0\]`: must be a sample time"),
    ("kinematic", _set("metrics.settle_time", 30.0), ScenarioError, r"^`metrics\.settle_time`: must lie in \[0, duration"),
]


def _case_id(case):
    model, op, exc, pattern = case
    key = re.match(r"\^`([^`]*)`", pattern).group(1)
    return f"{model}-{key}-{exc.__name__}"


@pytest.mark.parametrize(
    ("model", "op", "exc", "pattern"),
    [pytest.param(*c, id=f"{i:02d}-{_case_id(c)}") for i, c in enumerate(INVALID)],
)
def test_invalid_table_names_the_key(oracle, model, op, exc, pattern):
    d = oracle.paper_dict(model)
    op(d)
    with pytest.raises(exc, match=pattern):
        from_dict(d)


def test_singular_poles_error_carries_the_time(kinematic_dict):
    kinematic_dict["poles"]["x"] = ["-1 - 0.1*t", "-1.5"]
    with pytest.raises(SingularityError) as info:
        from_dict(kinematic_dict)
    assert info.value.time == pytest.approx(5.0, abs=1e-9)


def test_invalid_error_carries_the_field(kinematic_dict):
    kinematic_dict["initial"]["speed"] = 1.0
    with pytest.raises(ScenarioError) as info:
        from_dict(kinematic_dict)
    assert info.value.field == "initial.speed"


def test_from_dict_rejects_a_non_table():
    with pytest.raises(ScenarioError, match=r"^`scenario`: must be a table; got list"):
        from_dict([1, 2])  # type: ignore[arg-type]


def test_from_dict_does_not_modify_its_input(kinematic_dict):
    before = copy.deepcopy(kinematic_dict)
    from_dict(kinematic_dict)
    assert kinematic_dict == before


# --- validation through TOML text -----------------------------------------------------------------

VALID_TOML = """\
name = "t"
model = "kinematic"
duration = {duration}

[trajectory]
x = "0.1*t"
y = "0.05*t"

[poles]
x = ["-1 + I", "-1 - I"]

[initial]
x = {x}
y = 0.0
theta = 0.0
v = 0.1
"""


def _write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_valid_toml_text_loads(tmp_path):
    sc = load(_write(tmp_path, VALID_TOML.format(duration="4.0", x="0.0")))
    assert sc.duration == 4.0 and sc.initial["x"] == 0.0


@pytest.mark.parametrize(
    ("duration", "x", "pattern"),
    [("inf", "0.0", r"^`duration`: must be positive and finite; got inf"),
     ("4.0", "nan", r"^`initial\.x`: must be finite; got nan"),
     ('"4"', "0.0", r"^`duration`: must be a number; got str '4'")],
    ids=["duration-inf", "initial.x-nan", "duration-string"],
)
def test_bad_value_in_toml_names_the_key(tmp_path, duration, x, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        load(_write(tmp_path, VALID_TOML.format(duration=duration, x=x)))


def test_unknown_key_in_toml_file_names_it():
    with pytest.raises(ScenarioError, match=r"^`initial\.speed`: unknown key"):
        load(DATA / "bad-key.toml")


def test_invalid_toml_names_the_file(tmp_path):
    path = _write(tmp_path, 'name = "t"\nmodel = \n')
    with pytest.raises(ScenarioError, match=rf"^`scenario`: {re.escape(repr(str(path)))} is not valid TOML"):
        load(path)


def test_non_utf8_file_is_rejected(tmp_path):
    path = tmp_path / "latin.toml"
    path.write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"^`scenario`: .* is not UTF-8 text"):
        load(path)


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError, match=rf"^`scenario`: cannot read '{re.escape(str(path))}'"):
        load(path)


@pytest.mark.parametrize("loader", [load, builtin], ids=["load", "builtin"])
def test_unknown_builtin_lists_the_builtins(loader):
    with pytest.raises(ScenarioError, match=r"^`scenario`: no built-in scenario 'no-such-scenario'; the built-ins are "
                       r"(?=.*paper-dynamic)(?=.*paper-kinematic)"):
        loader("no-such-scenario")
