"""Tests of varipole.simulation: shapes, backends, accuracy, errors and metrics.

Oracles: per-robot runs against batch runs; the two backends against each
other; the RK4 convergence order against a tight DOP853 reference; a
hand-written scipy ``solve_ivp`` of a custom closed loop; and numpy
computations on ``result.signals`` for the metrics.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from varipole._errors import ScenarioError, SimulationError
from varipole.controllers import Controller
from varipole.models import KinematicPlant
from varipole.scenarios import builtin, from_dict
from varipole.simulation import sample_grid, simulate

#: Two backends / batch vs single runs: same arithmetic up to round-off (state units).
BACKEND_TOL = 1e-12
#: RK4 against a hand-written solve_ivp of the same closed loop (state units).
CUSTOM_LOOP_TOL = 1e-9
#: Fitted RK4 order must lie within this range of 4.
ORDER_RANGE = (3.6, 4.4)
#: Metrics against numpy on the signals (m).
METRIC_TOL = 1e-15
#: Time tolerance for "is a sample time" in the test's own index lookup (s).
TIME_TOL = 1e-9

MODELS = ["kinematic", "dynamic"]
BACKENDS = ["c", "numba", "numpy"]
SHORT = 1.0  # s: runs where only shapes or equality matter


def _short_scenario(oracle, model, duration=SHORT, sample_dt=0.05):
    d = oracle.paper_dict(model)
    d.update(duration=duration, sample_dt=sample_dt)
    return from_dict(d)


def _perturbed_initial(sc, n, seed=0):
    """n initial plant states scattered around the scenario's, shape (n, ny)."""
    y0, _ = sc.initial_state()
    rng = np.random.default_rng(seed)
    dy = rng.normal(scale=0.05, size=(n, y0.size))
    return y0 + dy


# --- shapes and batches -----------------------------------------------------------------------

BATCHES = [
    pytest.param((), (), id="single"),
    pytest.param((4,), (), id="y0-batch4"),
    pytest.param((2, 1), (3,), id="y0(2,1)xc0(3)"),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("ybatch", "cbatch"), BATCHES)
@pytest.mark.parametrize("model", MODELS)
def test_result_shapes_are_batch_first(oracle, model, ybatch, cbatch, backend):
    sc = _short_scenario(oracle, model)
    plant, ctrl = sc.plant(), sc.controller()
    n_y = int(np.prod(ybatch, dtype=int))
    y0 = _perturbed_initial(sc, n_y).reshape(ybatch + (plant.n_state,))
    c0 = np.linspace(0.05, 0.1, int(np.prod(cbatch, dtype=int))).reshape(cbatch + (1,))
    r = simulate(plant, ctrl, y0, c0, duration=SHORT, sample_dt=0.1, backend=backend)
    batch = np.broadcast_shapes(ybatch, cbatch)
    T = 11
    assert r.t.shape == (T,)
    assert r.y.shape == batch + (T, plant.n_state)
    assert r.c.shape == batch + (T, 1)
    assert r.u.shape == batch + (T, 2)
    assert all(v.shape == batch + (T,) for v in r.signals.values())
    assert r.position_error.shape == batch + (T, 2)
    assert r.max_error().shape == batch


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("model", MODELS)
def test_batch_run_equals_per_robot_runs(oracle, model, backend):
    sc = _short_scenario(oracle, model)
    plant, ctrl = sc.plant(), sc.controller()
    y0 = _perturbed_initial(sc, 2, seed=1).reshape(2, 1, plant.n_state)
    c0 = np.array([[0.04], [0.06], [0.08]])
    batch = simulate(plant, ctrl, y0, c0, duration=0.5, sample_dt=0.1, backend=backend)
    for i in range(2):
        for j in range(3):
            one = simulate(plant, ctrl, y0[i, 0], c0[j], duration=0.5, sample_dt=0.1, backend=backend)
            where = f"robot [{i}, {j}]"
            np.testing.assert_allclose(batch.y[i, j], one.y, rtol=0, atol=BACKEND_TOL, err_msg=where)
            np.testing.assert_allclose(batch.c[i, j], one.c, rtol=0, atol=BACKEND_TOL, err_msg=where)
            np.testing.assert_allclose(batch.u[i, j], one.u, rtol=0, atol=BACKEND_TOL, err_msg=where)


@pytest.mark.parametrize("batch", [(), (3,)], ids=["single", "batch3"])
@pytest.mark.parametrize("model", MODELS)
def test_numba_and_numpy_backends_agree(oracle, model, batch):
    sc = _short_scenario(oracle, model, duration=3.0)
    plant, ctrl = sc.plant(), sc.controller()
    y0 = _perturbed_initial(sc, int(np.prod(batch, dtype=int)), seed=2).reshape(batch + (plant.n_state,))
    _, c0 = sc.initial_state()
    a = simulate(plant, ctrl, y0, c0, duration=3.0, sample_dt=0.1, backend="numba")
    b = simulate(plant, ctrl, y0, c0, duration=3.0, sample_dt=0.1, backend="numpy")
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=BACKEND_TOL)
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=BACKEND_TOL)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e3 * BACKEND_TOL)  # torques are O(10) N m


@pytest.mark.slow
def test_numba_parallel_batch_agrees_with_numpy(oracle):
    """71 robots run the compiled loop in parallel, as a full block and a partial one (first compile is slow)."""
    from varipole._jit import BLOCK, PARALLEL_FROM

    sc = _short_scenario(oracle, "kinematic")
    plant, ctrl = sc.plant(), sc.controller()
    n = BLOCK + 7
    assert n >= PARALLEL_FROM and n % BLOCK
    y0 = _perturbed_initial(sc, n, seed=3)
    _, c0 = sc.initial_state()
    a = simulate(plant, ctrl, y0, c0, duration=SHORT, sample_dt=0.1, backend="numba")
    b = simulate(plant, ctrl, y0, c0, duration=SHORT, sample_dt=0.1, backend="numpy")
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=BACKEND_TOL)


_FAST_SPIN = "def law(p, r, y, c, cs):\n    return (0.5, 10.0), (0.0,), ()\n"


def test_numba_stages_turning_beyond_the_small_angle_agree_with_numpy(tmp_path, monkeypatch):
    """ω = 10 rad/s at dt = 0.2 s turns the heading by 1 and 2 rad within the stages, far beyond
    SMALL_ANGLE (where the rotation's series would be off by ~1e-10): the compiled loop must call
    cos and sin there, and agree with the numpy backend."""
    from varipole._jit import SMALL_ANGLE

    (tmp_path / "fast_spin_kernels.py").write_text(_FAST_SPIN, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    import fast_spin_kernels

    class FastSpin(Controller):
        state_names = ("z",)
        input_names = ("v", "omega")
        kernel = staticmethod(fast_spin_kernels.law)

        def law(self, ref, y, c):
            return np.broadcast_to([0.5, 10.0], y.shape[:-1] + (2,)), np.zeros_like(c)

    dt = 0.2
    assert 0.5 * dt * 10.0 > 5 * SMALL_ANGLE
    runs = [simulate(KinematicPlant(), FastSpin(), [0.0, 0.0, 0.3], [0.0], duration=4.0, dt=dt, sample_dt=dt,
                     backend=backend) for backend in ("numba", "numpy")]  # fmt: skip
    np.testing.assert_allclose(runs[0].y, runs[1].y, rtol=0, atol=BACKEND_TOL)


def test_overlapped_integrates_on_the_worker_while_the_next_reference_is_prepared():
    import threading

    from varipole.simulation import _overlapped

    where = {}

    def integrate():
        where["integrate"] = threading.current_thread().name
        return "state", -1

    def prepare():
        where["prepare"] = threading.current_thread().name
        return "next"

    assert _overlapped(integrate, prepare) == ("state", -1, "next")
    assert where["integrate"].startswith("varipole-rk4") and where["prepare"] == threading.current_thread().name


def test_overlapped_reports_an_earlier_blow_up_before_a_later_reference_error():
    from varipole.simulation import _overlapped

    def later_fails():
        raise ArithmeticError("a later time's reference")

    with pytest.raises(ArithmeticError, match="later time"):
        _overlapped(lambda: ("state", -1), later_fails)  # the chunk was finite: the later error stands
    assert _overlapped(lambda: ("state", 7), later_fails) == ("state", 7, None)  # the blow-up came first


def test_compiled_runs_overlap_their_chunks_and_agree_with_one_chunk(oracle, monkeypatch):
    """Several chunks (the reference of each next one computed during the loop) against a single chunk."""
    import varipole.simulation as simulation

    sc = _short_scenario(oracle, "kinematic", duration=3.0)
    plant, ctrl = sc.plant(), sc.controller()
    y0, c0 = sc.initial_state()
    one = simulate(plant, ctrl, y0, c0, duration=3.0, sample_dt=0.05, backend="numba")
    monkeypatch.setattr(simulation, "CHUNK_STEPS", 250)  # 12 chunks
    calls = []
    real = simulation._overlapped
    monkeypatch.setattr(simulation, "_overlapped", lambda *a: calls.append(1) or real(*a))
    many = simulate(plant, ctrl, y0, c0, duration=3.0, sample_dt=0.05, backend="numba")
    assert len(calls) == 11
    np.testing.assert_array_equal(many.y, one.y)


def test_stage_rotation_is_libm_to_an_ulp():
    """The Taylor rotation of the compiled stages against numpy's cos and sin over |d| <= SMALL_ANGLE."""
    from varipole._jit import SMALL_ANGLE, _rotation

    d = np.concatenate([np.random.default_rng(7).uniform(-SMALL_ANGLE, SMALL_ANGLE, 100_000),
                        [0.0, -0.0, SMALL_ANGLE, -SMALL_ANGLE, 1e-300, 1e-8]])  # fmt: skip
    cos, sin = _rotation(d)
    assert np.all(np.abs(cos - np.cos(d)) <= np.spacing(np.cos(d)))
    assert np.all(np.abs(sin - np.sin(d)) <= np.spacing(np.abs(np.sin(d))))


# --- accuracy: RK4 is fourth order ------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_rk4_converges_with_order_four(oracle, model):
    duration, sample_dt = 4.0, 0.2
    sc = _short_scenario(oracle, model, duration=duration, sample_dt=sample_dt)
    plant, ctrl = sc.plant(), sc.controller()
    y0, c0 = sc.initial_state()
    ref = simulate(plant, ctrl, y0, c0, duration=duration, dt=0.01, sample_dt=sample_dt,
                   method="dop853", rtol=1e-12, atol=1e-14)  # fmt: skip
    steps = np.array([0.05, 0.025, 0.0125])
    errors = []
    for dt in steps:
        r = simulate(plant, ctrl, y0, c0, duration=duration, dt=dt, sample_dt=sample_dt, backend="numba")
        errors.append(max(np.abs(r.y - ref.y).max(), np.abs(r.c - ref.c).max()))
    order = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert ORDER_RANGE[0] < order < ORDER_RANGE[1], (order, errors)


# --- the result's bookkeeping -------------------------------------------------------------------

@pytest.mark.parametrize("t0", [0.0, 1.5])
def test_sample_times_and_counters(oracle, t0):
    sc = _short_scenario(oracle, "kinematic")
    y0, c0 = sc.initial_state()
    r = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, dt=0.002, sample_dt=0.1, t0=t0)
    np.testing.assert_allclose(r.t, t0 + np.linspace(0.0, 1.0, 11), rtol=0, atol=1e-12)
    assert r.n_rhs == 4 * 500
    assert (r.method, r.dt) == ("rk4", 0.002)
    assert r.state_names == ("x", "y", "theta") and r.input_names == ("v", "omega")
    np.testing.assert_array_equal(r.y[0], y0)
    np.testing.assert_array_equal(r.c[0], c0)


def test_dop853_result_has_nan_step_and_counts_evaluations(oracle):
    sc = _short_scenario(oracle, "kinematic")
    y0, c0 = sc.initial_state()
    r = simulate(sc.plant(), sc.controller(), y0, c0, duration=SHORT, sample_dt=0.1, method="dop853")
    assert r.method == "dop853" and np.isnan(r.dt)
    assert r.n_rhs > 0
    np.testing.assert_allclose(r.t, np.linspace(0.0, SHORT, 11), rtol=0, atol=1e-12)


# --- the time grid and option errors ---------------------------------------------------------

def test_sample_grid_counts_steps_and_stride():
    assert sample_grid(20.0, 1e-3, 1e-2) == (20000, 10)
    assert sample_grid(1.0, 0.1, 0.1) == (10, 1)


@pytest.mark.parametrize(
    ("kwargs", "key", "fragment"),
    [
        ({"dt": 0.001, "sample_dt": 0.0015}, "sample_dt", "whole multiple of `dt`"),
        ({"duration": 1.005, "sample_dt": 0.01}, "duration", "whole multiple of `sample_dt`"),
        ({"duration": 0.0}, "duration", "positive finite"),
        ({"duration": -1.0}, "duration", "positive finite"),
        ({"dt": 0.0}, "dt", "positive finite"),
        ({"dt": -0.001}, "dt", "positive finite"),
        ({"sample_dt": 0.0}, "sample_dt", "positive finite"),
        ({"sample_dt": float("nan")}, "sample_dt", "positive finite"),
        ({"duration": float("inf")}, "duration", "positive finite"),
        ({"dt": True}, "dt", "positive finite"),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_bad_time_grid_names_the_key(oracle, kwargs, key, fragment):
    sc = _short_scenario(oracle, "kinematic")
    y0, c0 = sc.initial_state()
    options = {"duration": SHORT, "dt": 1e-3, "sample_dt": 0.1, **kwargs}
    with pytest.raises(ScenarioError, match=rf"^`{key}`: .*{re.escape(fragment)}"):
        simulate(sc.plant(), sc.controller(), y0, c0, **options)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"method": "euler"}, "method"), ({"backend": "cuda"}, "backend")],
    ids=["method", "backend"],
)
def test_unknown_method_or_backend_names_the_key(oracle, kwargs, key):
    sc = _short_scenario(oracle, "kinematic")
    y0, c0 = sc.initial_state()
    value = next(iter(kwargs.values()))
    with pytest.raises(ScenarioError, match=rf"^`{key}`: must be one of .*got '{value}'"):
        simulate(sc.plant(), sc.controller(), y0, c0, duration=SHORT, sample_dt=0.1, **kwargs)


@pytest.mark.parametrize(
    ("y0", "c0", "key", "fragment"),
    [
        ([0.0, 0.0], [0.05], "y0", "must have shape (..., 3) for the kinematic model; got (2,)"),
        ([0.0, 0.0, 0.0], [0.05, 0.0], "c0", "must have shape (..., 1) for KinematicFlatnessController; got (2,)"),
        (0.0, [0.05], "y0", "must have shape (..., 3) for the kinematic model; got ()"),
        ([0.0, np.nan, 0.0], [0.05], "y0", "must be finite"),
        ([0.0, 0.0, 0.0], [np.inf], "c0", "must be finite"),
    ],
    ids=["y0-short", "c0-long", "y0-scalar", "y0-nan", "c0-inf"],
)
def test_bad_initial_state_names_the_key(oracle, y0, c0, key, fragment):
    sc = _short_scenario(oracle, "kinematic")
    with pytest.raises(ScenarioError, match=rf"^`{key}`: .*{re.escape(fragment)}"):
        simulate(sc.plant(), sc.controller(), y0, c0, duration=SHORT, sample_dt=0.1)


# --- a controller without a kernel: the array path ------------------------------------------------

class HeadingPI(Controller):
    """Constant speed; PI control of the heading to θr(t) = 0.3 sin(0.5 t) with feedforward."""

    state_names = ("integral",)
    input_names = ("v", "omega")

    def __init__(self, v=0.5, kp=2.0, ki=1.0):
        self.v, self.kp, self.ki = v, kp, ki

    def reference(self, t):
        t = np.asarray(t, dtype=float)
        return np.stack([0.3 * np.sin(0.5 * t), 0.15 * np.cos(0.5 * t)], axis=-1)

    def law(self, ref, y, c):
        err = ref[..., 0] - y[..., 2]
        omega = ref[..., 1] + self.kp * err + self.ki * c[..., 0]
        return np.stack(np.broadcast_arrays(self.v, omega), axis=-1), err[..., None]


def heading_pi_reference(y0, c0, t_eval, v=0.5, kp=2.0, ki=1.0):
    """The HeadingPI closed loop written out for scipy."""

    def f(t, s):
        x, y, th, integral = s
        err = 0.3 * np.sin(0.5 * t) - th
        om = 0.15 * np.cos(0.5 * t) + kp * err + ki * integral
        return [v * np.cos(th), v * np.sin(th), om, err]

    sol = solve_ivp(f, (t_eval[0], t_eval[-1]), np.r_[y0, c0], method="DOP853", t_eval=t_eval, rtol=1e-12, atol=1e-13)
    assert sol.success
    return sol.y.T


CUSTOM_Y0 = np.array([[0.0, 0.0, 0.4], [1.0, -1.0, -0.2], [0.5, 0.2, 1.0]])
CUSTOM_C0 = np.array([0.1])


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_custom_controller_without_kernel_matches_solve_ivp(backend):
    r = simulate(KinematicPlant(), HeadingPI(), CUSTOM_Y0[0], CUSTOM_C0, duration=2.0, sample_dt=0.1, backend=backend)
    ref = heading_pi_reference(CUSTOM_Y0[0], CUSTOM_C0, r.t)
    np.testing.assert_allclose(np.concatenate([r.y, r.c], axis=-1), ref, rtol=0, atol=CUSTOM_LOOP_TOL)


def test_custom_controller_batch_matches_solve_ivp_per_robot():
    r = simulate(KinematicPlant(), HeadingPI(), CUSTOM_Y0, CUSTOM_C0, duration=2.0, sample_dt=0.1)
    assert r.y.shape == (3, 21, 3) and r.c.shape == (3, 21, 1)
    for k in range(3):
        ref = heading_pi_reference(CUSTOM_Y0[k], CUSTOM_C0, r.t)
        np.testing.assert_allclose(np.concatenate([r.y[k], r.c[k]], axis=-1), ref, rtol=0, atol=CUSTOM_LOOP_TOL,
                                   err_msg=f"robot {k}")


def test_custom_controller_with_dop853_matches_solve_ivp():
    r = simulate(KinematicPlant(), HeadingPI(), CUSTOM_Y0[1], CUSTOM_C0, duration=5.0, sample_dt=0.1, method="dop853")
    ref = heading_pi_reference(CUSTOM_Y0[1], CUSTOM_C0, r.t)
    np.testing.assert_allclose(np.concatenate([r.y, r.c], axis=-1), ref, rtol=0, atol=CUSTOM_LOOP_TOL)


def test_custom_controller_commands_are_logged_at_sample_times():
    r = simulate(KinematicPlant(), HeadingPI(), CUSTOM_Y0[2], CUSTOM_C0, duration=1.0, sample_dt=0.1)
    expected_omega = 0.15 * np.cos(0.5 * r.t) + 2.0 * (0.3 * np.sin(0.5 * r.t) - r.y[:, 2]) + 1.0 * r.c[:, 0]
    np.testing.assert_allclose(r.u[:, 0], 0.5, rtol=0, atol=0)
    np.testing.assert_allclose(r.u[:, 1], expected_omega, rtol=1e-14, atol=1e-14)


def test_numba_backend_refuses_controller_without_kernel():
    with pytest.raises(ScenarioError, match=r"^`backend`: 'numba' needs a plant and controller with kernels"):
        simulate(KinematicPlant(), HeadingPI(), CUSTOM_Y0[0], CUSTOM_C0, duration=1.0, sample_dt=0.1, backend="numba")


# --- singular runs -----------------------------------------------------------------------------

@pytest.mark.parametrize("backend", BACKENDS)
def test_run_from_rest_raises_simulation_error_naming_the_time(rest_dict, backend):
    sc = from_dict(rest_dict)
    with pytest.raises(SimulationError, match=r"non-finite between t = 0 s and t = 0\.01 s"):
        sc.simulate(backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_singular_run_started_later_names_its_own_time(rest_dict, backend):
    sc = from_dict(rest_dict)
    y0, c0 = sc.initial_state()
    with pytest.raises(SimulationError, match=r"between t = 2\.5 s and t = 2\.51 s"):
        simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, sample_dt=0.01, t0=2.5, backend=backend)


class SingularAtHalf(HeadingPI):
    """ω = 1 / (t - 0.5): infinite at t = 0.5 s, a stage time of the RK4 grid."""

    def reference(self, t):
        t = np.asarray(t, dtype=float)
        with np.errstate(divide="ignore"):
            return np.stack([0 * t, 1.0 / (t - 0.5)], axis=-1)

    def law(self, ref, y, c):
        with np.errstate(invalid="ignore"):
            return super().law(ref, y, c)


def test_custom_controller_singular_run_names_the_time():
    with pytest.raises(SimulationError, match=r"between t = 0\.4 s and t = 0\.5 s"):
        simulate(KinematicPlant(), SingularAtHalf(), CUSTOM_Y0[0], CUSTOM_C0, duration=1.0, sample_dt=0.1)


def test_dop853_singular_run_raises_simulation_error(rest_dict):
    sc = from_dict(rest_dict)
    with np.errstate(all="ignore"), pytest.raises(SimulationError, match=r"^DOP853 failed"):
        sc.simulate(method="dop853")


# --- metrics ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_run():
    d = {"name": "k", "model": "kinematic", "duration": 20.0, "sample_dt": 0.01,
         "trajectory": {"x": "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "y": "-3e-4*t**3 + 9e-3*t**2"},
         "poles": {"x": ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]},
         "initial": {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05}}  # fmt: skip
    return from_dict(d).simulate()


@pytest.fixture(scope="module")
def batch_run():
    d = {"name": "k", "model": "kinematic", "duration": 4.0, "sample_dt": 0.05,
         "trajectory": {"x": "0.1*t", "y": "0.05*t"},
         "poles": {"x": ["-1 + I", "-1 - I"]},
         "initial": {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05}}  # fmt: skip
    sc = from_dict(d)
    y0 = np.array([[-0.1, 0.1, -0.5], [0.2, 0.0, 0.3], [0.0, -0.3, 1.0], [0.05, 0.05, 0.0]])
    return simulate(sc.plant(), sc.controller(), y0, [0.05], duration=4.0, sample_dt=0.05)


def _distance(r):
    return np.hypot(r.signals["e1"], r.signals["e2"])


@pytest.mark.parametrize("run", ["paper_run", "batch_run"])
def test_max_error_is_largest_distance(request, run):
    r = request.getfixturevalue(run)
    np.testing.assert_allclose(r.max_error(), _distance(r).max(axis=-1), rtol=METRIC_TOL, atol=0)


@pytest.mark.parametrize("run", ["paper_run", "batch_run"])
def test_rms_error_is_root_mean_square_distance(request, run):
    r = request.getfixturevalue(run)
    np.testing.assert_allclose(r.rms_error(), np.sqrt(np.mean(_distance(r) ** 2, axis=-1)), rtol=1e-14, atol=0)


@pytest.mark.parametrize("after", [0.0, 1.0, 2.5, 4.0])
def test_rms_and_max_error_after_use_samples_from_that_time(batch_run, after):
    r = batch_run
    keep = r.t >= after - TIME_TOL
    d = _distance(r)[..., keep]
    np.testing.assert_allclose(r.rms_error(after=after), np.sqrt(np.mean(d**2, axis=-1)), rtol=1e-14, atol=0)
    np.testing.assert_allclose(r.max_error(after=after), d.max(axis=-1), rtol=METRIC_TOL, atol=0)


def test_error_after_beyond_last_sample_names_after(batch_run):
    with pytest.raises(ScenarioError, match=r"^`after`: must not exceed the last sample time 4"):
        batch_run.rms_error(after=4.5)


def test_error_at_returns_errors_at_sample_times(paper_run):
    r = paper_run
    times = [0.0, 5.0, 12.34, 20.0]
    idx = [int(np.argmin(np.abs(r.t - t))) for t in times]
    expected = np.stack([r.signals["e1"][idx], r.signals["e2"][idx]], axis=-1)
    np.testing.assert_array_equal(r.error_at(times), expected)


def test_error_at_batch_shape(batch_run):
    assert batch_run.error_at([0.0, 1.0, 2.0]).shape == (4, 3, 2)


@pytest.mark.parametrize("bad", [5.005, -0.01, 20.01])
def test_error_at_rejects_times_that_are_not_samples(paper_run, bad):
    with pytest.raises(ScenarioError, match=rf"^`times`: must be sample times of the run; got {bad:g}"):
        paper_run.error_at([1.0, bad])


@pytest.mark.parametrize("run", ["paper_run", "batch_run"])
def test_peaks_are_max_magnitudes_of_non_pose_signals(request, run):
    r = request.getfixturevalue(run)
    peaks = r.peaks()
    assert set(peaks) == {"v", "omega", "u1", "u2"}
    for k, value in peaks.items():
        np.testing.assert_array_equal(value, np.abs(r.signals[k]).max(axis=-1))


def test_position_error_is_position_minus_desired(paper_run):
    r = paper_run
    xd = 3.75e-4 * r.t**3 - 1.125e-2 * r.t**2 + 0.15 * r.t
    yd = -3e-4 * r.t**3 + 9e-3 * r.t**2
    np.testing.assert_allclose(r.position_error, np.stack([r.y[:, 0] - xd, r.y[:, 1] - yd], -1), rtol=0, atol=1e-15)


# --- the compiled kernels' disk cache ---------------------------------------------------------

_OLD_OPTIONS = textwrap.dedent(
    """
    import types, numba
    from varipole import _kernels as k
    # what an earlier _jit.py compiled: the same kernel, default (Python) error model
    f = numba.njit(cache=True)(types.FunctionType(k.kinematic_decoupling.__code__, dict(vars(k)), "kinematic_decoupling"))
    try:
        f((1.0, 0.0), 0.0, 1.0, 1.0)
    except ZeroDivisionError:
        pass
    """
)
_NOW = textwrap.dedent(
    """
    from varipole import _jit, _kernels as k
    print(_jit.jitted(k.kinematic_decoupling)((1.0, 0.0), 0.0, 1.0, 1.0)[1])
    """
)


@pytest.mark.slow  # compiles numba loops in a fresh cache
def test_numba_cache_written_with_other_options_is_not_reused(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    subprocess.run([sys.executable, "-c", _OLD_OPTIONS], env=env, check=True, capture_output=True, timeout=120)
    out = subprocess.run([sys.executable, "-c", _NOW], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr.strip().splitlines()[-1]
    assert out.stdout.strip() == "inf"


_KERNEL_USER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, sys.argv[1])
    import mykernels
    from varipole.controllers import Controller
    from varipole.models import KinematicPlant, components, stack
    from varipole.simulation import simulate

    class Spin(Controller):
        state_names = ("z",)
        input_names = ("v", "omega")
        kernel = staticmethod(mykernels.law)

        def law(self, ref, y, c):
            u, c_dot, _ = mykernels.law(self.kernel_params, components(ref), components(y), components(c), None)
            return stack(u), stack(c_dot)

    r = simulate(KinematicPlant(), Spin(), [0.0, 0.0, 0.0], [0.0], duration=1.0, sample_dt=0.5, backend="numba")
    print(repr(float(r.y[-1, 2])))
    """
)
_SPIN_LAW = "def law(p, r, y, c, cs):\n    return (0.5, {omega}), (0.0,), ()\n"


@pytest.mark.slow  # compiles numba loops in a fresh cache
def test_numba_loop_cache_follows_edits_of_the_kernels(tmp_path):
    """A constant-turn law ω = 0.3, then edited to ω = 0.7: θ(1 s) must be 0.7 (θ = ω t)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    module = tmp_path / "mod" / "mykernels.py"
    module.parent.mkdir()
    thetas = []
    for k, omega in enumerate((0.3, 0.7)):
        module.write_text(_SPIN_LAW.format(omega=omega), encoding="utf-8")
        os.utime(module, (1_700_000_000 + k, 1_700_000_000 + k))  # a distinct source stamp per edit
        out = subprocess.run([sys.executable, "-c", _KERNEL_USER, str(module.parent)], env=env,
                             capture_output=True, text=True, timeout=120)  # fmt: skip
        assert out.returncode == 0, out.stderr
        thetas.append(float(out.stdout))
    assert thetas[0] == pytest.approx(0.3, abs=1e-12)
    assert thetas[1] == pytest.approx(0.7, abs=1e-12)


@pytest.mark.parametrize(("asked", "sampled", "ran"), [
    ("auto", False, "c"), ("c", False, "c"), ("numba", False, "numba"), ("numpy", False, "numpy"),
    ("auto", True, "c"), ("numpy", True, "numpy"),  # sampled: one robot's plant steps in C unless numpy is asked
])  # fmt: skip
def test_result_info_records_the_engine_that_ran_not_the_one_asked(asked, sampled, ran):
    pytest.importorskip("numba")
    from varipole.hardware import ControlSettings

    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    control = ControlSettings(rate=50.0) if sampled else None
    res = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, sample_dt=0.1, backend=asked, control=control)
    assert (res.info["backend"], res.info["method"]) == (ran, "rk4")
    dop = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, sample_dt=0.1, method="dop853")
    assert (dop.info["backend"], dop.info["method"]) == ("numpy", "dop853")
