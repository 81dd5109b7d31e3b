"""Tests of the C backend: the kernels translated by varipole._cgen, run by varipole._ckernels.

Oracles: the Python kernels themselves (the numpy backend runs them on floats;
the controllers' ``law`` on arrays), and the committed header against what the
translator writes today.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from varipole import _cbackend, _cgen
from varipole._errors import ScenarioError
from varipole.baselines import baseline_suite
from varipole.registry import MODELS
from varipole.scenarios import builtin
from varipole.simulation import simulate

ext = _cbackend.load()
needs_ext = pytest.mark.skipif(ext is None, reason="the C extension was not built (no C compiler at install)")

#: C against the Python kernels on floats: the same operations in the same order; only cos and sin may differ (ulps).
C_TOL = 1e-12


def test_the_committed_header_is_what_the_translator_writes():
    assert _cgen.OUTPUT.read_text(encoding="utf-8") == _cgen.c_source(), "run python -m varipole._cgen"


def test_every_builtin_law_and_plant_is_translated():
    names = {f"{k.module}.{k.name}" for k in _cgen.kernels()}
    for name in ("paper-kinematic", "paper-dynamic"):
        sc = builtin(name)
        for ctrl in [sc.controller(), *baseline_suite(sc).values()]:
            if ctrl.kernel is not None:
                assert f"{ctrl.kernel.__module__}.{ctrl.kernel.__name__}" in names
        assert f"{sc.plant().kernel.__module__}.{sc.plant().kernel.__name__}" in names
    assert {m.name for m in MODELS.values()} == {"kinematic", "dynamic"}


def test_the_translator_refuses_what_c_cannot_take_naming_file_and_line(tmp_path):
    bad = tmp_path / "bad_kernels.py"
    bad.write_text("import numpy as np\n\n\ndef law(p, r, y, c, cs):\n    if y[0] > 0:\n        return (1.0, 2.0), (), ()\n"
                   "    return (0.0, 0.0), (), ()\n", encoding="utf-8")  # fmt: skip
    with pytest.raises(_cgen.TranslationError, match=r"bad_kernels\.py:5: the statement If cannot be translated"):
        _cgen.translate(bad, "varipole.bad_kernels")
    bad.write_text("import numpy as np\n\n\ndef rhs(p, y, u, cs):\n    return (np.fft(y[0]),)\n", encoding="utf-8")
    with pytest.raises(_cgen.TranslationError, match=r"bad_kernels\.py:5: np\.fft cannot be translated"):
        _cgen.translate(bad, "varipole.bad_kernels")


def test_the_lane_translation_refuses_a_return_inside_an_if_on_lane_values(tmp_path, monkeypatch):
    import importlib

    from varipole._cgen_loops import translate_module

    (tmp_path / "lane_kernels.py").write_text(
        "def first_big(a):\n    for i in range(a.shape[0]):\n        if a[i] > 1.0:\n            return a[i]\n"
        "    return 0.0\n\n\ndef best(a):\n    b = a[0]\n    for i in range(a.shape[0]):\n        if a[i] > b:\n"
        "            b = a[i]\n    return b\n", encoding="utf-8")  # fmt: skip
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("lane_kernels")
    text, name = translate_module(module, "best", ("arr",), lanes=True)  # an if on lane values: lane by lane
    assert name == "best_lanes_a" and "if ((a.p[(i) * a.st[0] + _ln] > b[_ln]))" in text
    with pytest.raises(_cgen.TranslationError, match=r"lane_kernels\.py:4: a return inside an if on values"):
        translate_module(module, "first_big", ("arr",), lanes=True)


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic"])
def test_c_runs_equal_the_python_kernels_for_every_builtin_law(name):
    """The paper's law and every baseline with a kernel, one robot and a batch, against the numpy backend."""
    sc = builtin(name)
    y0, _ = sc.initial_state()
    rng = np.random.default_rng(3)
    batch = y0 + rng.normal(scale=0.02, size=(3, y0.size))
    for ctrl in [sc.controller(), *baseline_suite(sc).values()]:
        if ctrl.kernel is None:
            continue
        for y in (y0, batch):
            c0 = ctrl.initial_state(y)
            a = simulate(sc.plant(), ctrl, y, c0, duration=2.0, sample_dt=0.1, backend="c")
            b = simulate(sc.plant(), ctrl, y, c0, duration=2.0, sample_dt=0.1, backend="numpy")
            assert a.info["backend"] == "c" and b.info["backend"] == "numpy"
            np.testing.assert_allclose(a.y, b.y, rtol=0, atol=C_TOL, err_msg=ctrl.kernel.__name__)
            np.testing.assert_allclose(a.c, b.c, rtol=0, atol=C_TOL, err_msg=ctrl.kernel.__name__)


@needs_ext
def test_auto_runs_single_robots_and_batches_of_a_builtin_pair_in_c():
    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    assert simulate(sc.plant(), sc.controller(), y0, c0, duration=0.5, sample_dt=0.1).info["backend"] == "c"
    many = np.tile(y0, (300, 1))
    assert simulate(sc.plant(), sc.controller(), many, c0, duration=0.5, sample_dt=0.1).info["backend"] == "c"


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic"])
def test_the_c_loop_gives_each_robot_the_same_bits_whatever_its_batch_and_threads(name, monkeypatch):
    """A robot alone, in a batch of 70 (blocks of 32: the last one partial) on 1 and 3 threads: one result.

    The starts spread the heading and the speed widely, and the step is long (50 ms), so that some stages
    turn by more than the rotation formulas take (the loop then calls cos and sin).
    """
    sc = builtin(name)
    plant, ctrl = sc.plant(), sc.controller()
    y_base, c_base = sc.initial_state()
    rng = np.random.default_rng(5)
    y0 = y_base + rng.normal(0.0, [0.3, 0.3, 2.0] + [0.5] * (len(y_base) - 3), (70, len(y_base)))
    c0 = np.tile(c_base, (70, 1))
    run = dict(duration=2.0, dt=0.05, sample_dt=0.1, backend="c", on_failure="stop")
    batches = []
    for count in (1, 3):
        monkeypatch.setattr(_cbackend, "THREADED_FROM", 1)  # threads even for this small job
        _cbackend.set_threads(count)
        try:
            batches.append(simulate(plant, ctrl, y0, c0, **run))
        finally:
            _cbackend.set_threads(None)
    for other in batches[1:]:
        np.testing.assert_array_equal(other.y, batches[0].y)
        np.testing.assert_array_equal(other.u, batches[0].u)
    for i in (0, 31, 32, 69):
        alone = simulate(plant, ctrl, y0[i], c0[i], **run)
        np.testing.assert_array_equal(alone.y, batches[0].y[i])
        np.testing.assert_array_equal(alone.u, batches[0].u[i])
    numpy = simulate(plant, ctrl, y0[:8], c0[:8], **{**run, "backend": "numpy"})  # the oracle: rk4_step in numpy
    finite = np.isfinite(numpy.y).all(axis=(-1, -2))
    np.testing.assert_allclose(batches[0].y[:8][finite], numpy.y[finite], rtol=0, atol=C_TOL)
    np.testing.assert_allclose(batches[0].u[:8][finite], numpy.u[finite], rtol=0, atol=C_TOL)


@needs_ext
def test_without_the_extension_auto_falls_back_and_c_is_refused(monkeypatch):
    monkeypatch.setattr(_cbackend, "_MODULE", [None])
    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    r = simulate(sc.plant(), sc.controller(), y0, c0, duration=0.2, sample_dt=0.1)
    assert r.info["backend"] in ("numba", "numpy")
    with pytest.raises(ScenarioError, match=r"^`backend`: 'c': the C extension varipole\._ckernels was not built"):
        simulate(sc.plant(), sc.controller(), y0, c0, duration=0.2, sample_dt=0.1, backend="c")


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic"])
def test_the_c_law_of_one_robot_equals_the_array_law(name):
    sc = builtin(name)
    ctrl = sc.controller()
    law = ctrl.compiled_law(backend="c")
    rng = np.random.default_rng(5)
    y0, c0 = sc.initial_state()
    for t in rng.uniform(0, sc.duration, 5):
        y = y0 + rng.normal(scale=0.1, size=y0.size)
        c = np.asarray(c0, dtype=float) + 0.1
        ref = ctrl.reference(t)
        u, c_dot = ctrl.law(ref, y, c)
        np.testing.assert_allclose(law(ref, y, c), np.concatenate([u, c_dot]), rtol=1e-14, atol=1e-14)


@needs_ext
def test_the_c_law_refuses_wrong_sizes_types_and_short_parameters():
    sc = builtin("paper-kinematic")
    ctrl = sc.controller()
    law = ctrl.compiled_law(backend="c")
    ref, y, c = ctrl.reference(1.0), np.array([0.1, 0.0, 0.2]), np.array([0.1])
    with pytest.raises(ValueError, match=r"sizes 10, 3 and 1; got 10, 2 and 1"):
        law(ref, y[:2], c)
    with pytest.raises(TypeError, match=r"^y: must be a C-contiguous float64 array"):
        law(ref, y.astype(np.int64), c)
    with pytest.raises(TypeError, match=r"^y: must be a numpy array; got list"):
        law(ref, [0.1, 0.0, 0.2], c)
    with pytest.raises(TypeError, match=r"three positional arguments"):
        law(ref, y)
    index = ext.LAWS["varipole._kernels.kinematic_flatness_law"][0]
    with pytest.raises(ValueError, match=r"^p: needs 1 float64 values; got 0"):
        ext.bind(index, 10, 3, 1, np.empty(0))
    with pytest.raises(ValueError, match=r"cannot take sizes 10, 3 and 2"):
        ext.bind(index, 10, 3, 2, np.array([0.02]))


@needs_ext
def test_the_c_loop_refuses_buffers_too_small_for_the_run():
    law, plant = ext.LAWS["varipole._kernels.kinematic_flatness_law"][0], ext.PLANTS["varipole._kernels.unicycle_rhs"][0]
    pc, pp, s = np.array([0.02]), np.empty(0), np.zeros((1, 4))
    ref, out = np.zeros((21, 10)), np.zeros((10, 1, 4))
    assert ext.rk4(law, plant, pc, pp, ref, s, 0.01, 10, 1, out, 10) == -1
    with pytest.raises(ValueError, match=r"^ref: needs 210 float64 values; got 200"):
        ext.rk4(law, plant, pc, pp, ref[:20], s, 0.01, 10, 1, out, 10)
    with pytest.raises(ValueError, match=r"^out: needs 40 float64 values; got 36"):
        ext.rk4(law, plant, pc, pp, ref, s, 0.01, 10, 1, out[:9], 10)
    with pytest.raises(TypeError, match=r"^s: must be a C-contiguous writable float64 array"):
        ext.rk4(law, plant, pc, pp, ref, s[:, ::2], 0.01, 10, 1, out, 10)
    with pytest.raises(ValueError, match=r"^s: needs a positive multiple of 6 float64 values; got 4"):
        ext.rk4(law, ext.PLANTS["varipole._kernels.dynamic_rhs"][0], np.zeros(6), pp, ref, s, 0.01, 10, 1, out, 10)
    dynamic_law = ext.LAWS["varipole._kernels.dynamic_flatness_law"][0]
    with pytest.raises(ValueError, match=r"dynamic_flatness_law does not fit varipole\._kernels\.unicycle_rhs"):
        ext.rk4(dynamic_law, plant, np.zeros(6), pp, np.zeros((21, 14)), s, 0.01, 10, 1, out, 14)


def _plants():
    from varipole.disturbances import DisturbedDynamicPlant, DisturbedKinematicPlant, Disturbance
    from varipole.models import DynamicPlant, KinematicPlant

    push = Disturbance(drag=0.3, viscous=0.2, coulomb=0.1, torque_bias=(0.02, -0.01), slope=0.05, slope_direction=1.0)
    return [KinematicPlant(), DynamicPlant(), DisturbedDynamicPlant(disturbance=push),
            DisturbedKinematicPlant(disturbance=push)]  # fmt: skip


@needs_ext
@pytest.mark.parametrize("plant", _plants(), ids=lambda p: type(p).__name__)
def test_the_c_plant_step_under_a_held_command_is_the_python_rk4_step(plant):
    """ext.hold against varipole._rk4.rk4_step on the Python kernel (the sampled loop's step), 50 steps."""
    from varipole._kernels import heading
    from varipole._rk4 import rk4_step

    step = _cbackend.hold_stepper(plant)
    assert step is not None
    rng = np.random.default_rng(11)
    rhs, p = plant.kernel, plant.kernel_params
    for _ in range(5):
        y0 = rng.normal(0.0, 1.0, plant.n_state)
        u = rng.normal(0.0, 0.5, 2)
        ys, uu = tuple(y0.tolist()), tuple(u.tolist())
        for _ in range(50):
            ys = rk4_step(lambda a, y: rhs(p, y, a, heading(y)), ys, 1e-3, (uu, uu, uu))
        y = y0.copy()
        step(y, u, 1e-3, 50)
        np.testing.assert_allclose(y, ys, rtol=C_TOL, atol=C_TOL)


@needs_ext
def test_the_c_plant_step_takes_a_batch_each_robot_on_its_own():
    """A batch of robots under their own commands (and under one for all) equals each robot stepped alone."""
    plant = _plants()[2]
    step = _cbackend.hold_stepper(plant)
    rng = np.random.default_rng(5)
    y0, u = rng.normal(0.0, 1.0, (4, 3, plant.n_state)), rng.normal(0.0, 0.5, (4, 3, 2))
    for commands in (u, u[0, 0]):
        y = y0.copy()
        step(y, np.ascontiguousarray(commands), 1e-3, 20)
        for i in np.ndindex(4, 3):
            alone = y0[i].copy()
            step(alone, np.ascontiguousarray(np.broadcast_to(commands, u.shape)[i]), 1e-3, 20)
            np.testing.assert_array_equal(y[i], alone)


@needs_ext
def test_the_c_plant_step_refuses_what_does_not_fit():
    plant = _plants()[1]
    index = ext.PLANTS["varipole._kernels.dynamic_rhs"][0]
    pp, u = np.ascontiguousarray(plant.kernel_params), np.zeros(2)
    with pytest.raises(ValueError, match=r"^y: needs a positive multiple of 5 float64 values; got 3"):
        ext.hold(index, pp, np.zeros(3), u, 1e-3, 1)
    with pytest.raises(ValueError, match=r"^u: needs 2 or 6 float64 values; got 4"):
        ext.hold(index, pp, np.zeros(15), np.zeros(4), 1e-3, 1)
    with pytest.raises(ValueError, match=r"^pp: needs 5 float64 values; got 2"):
        ext.hold(index, pp[:2].copy(), np.zeros(5), u, 1e-3, 1)
    with pytest.raises(ValueError, match=r"^hold: needs n >= 0"):
        ext.hold(index, pp, np.zeros(5), u, 1e-3, -1)
    with pytest.raises(TypeError, match=r"^y: must be a C-contiguous writable float64 array"):
        ext.hold(index, pp, np.zeros(10)[::2], u, 1e-3, 1)
    with pytest.raises(ValueError, match=r"^plant: no entry 99"):
        ext.hold(99, pp, np.zeros(5), u, 1e-3, 1)


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic-50hz", "paper-dynamic-noise-mismatch", "paper-dynamic-limits"])
@pytest.mark.parametrize("robots", [(), (3,)])
def test_sampled_runs_step_the_plant_in_c_and_equal_the_python_loop(name, robots):
    sc = builtin(name)
    y0, c0 = sc.initial_state()
    y0 = y0 + np.random.default_rng(1).normal(0.0, 0.01, robots + y0.shape)
    opts = {"duration": 4.0, "dt": sc.dt, "sample_dt": sc.sample_dt, "hardware": sc.hardware}
    a = simulate(sc.plant(), sc.controller(), y0, c0, **opts)
    b = simulate(sc.plant(), sc.controller(), y0, c0, backend="numpy", **opts)
    assert (a.info["backend"], b.info["backend"]) == ("c", "numpy")
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=C_TOL)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=C_TOL)


@needs_ext
def test_the_c_commands_refuse_what_does_not_fit_and_equal_the_array_law():
    sc = builtin("paper-kinematic")
    ctrl = sc.controller()
    law = ext.LAWS["varipole._kernels.kinematic_flatness_law"][0]
    t = np.linspace(0.0, 2.0, 5)
    ref = np.ascontiguousarray(ctrl.reference(t))
    rng = np.random.default_rng(2)
    s = np.concatenate([rng.normal(0.0, 0.3, (5, 3, 3)), rng.uniform(0.05, 0.3, (5, 3, 1))], axis=-1)
    u = _cbackend.commands(ctrl, ref, s, 3)
    expected, _ = ctrl.law(ref[:, None, :], s[..., :3], s[..., 3:])  # the oracle: the kernel on numpy arrays
    np.testing.assert_allclose(u, expected, rtol=1e-14, atol=1e-14)
    pc, out = np.array([0.02]), np.empty((5, 3, 2))
    with pytest.raises(ValueError, match=r"^s: needs a multiple of 20 float64 values \(5 sample rows of 4\); got 56"):
        ext.commands(law, pc, ref, np.zeros((14, 4)), out, 10, 3)
    with pytest.raises(ValueError, match=r"^u: needs 30 float64 values; got 28"):
        ext.commands(law, pc, ref, s, np.empty(28), 10, 3)
    with pytest.raises(ValueError, match=r"cannot take a reference row of 10 and 2 plant states"):
        ext.commands(law, pc, ref, s, out, 10, 2)
    with pytest.raises(TypeError, match=r"^s: must be a C-contiguous float64 array"):
        ext.commands(law, pc, ref, s[:, ::2], out, 10, 3)


def test_a_numba_compilation_says_so_on_stderr_unless_turned_off(tmp_path, monkeypatch, capsys):
    """numba fires the event only when it compiles (a function loaded from its disk cache is silent)."""
    pytest.importorskip("numba")
    from varipole import _jit

    (tmp_path / "notice_kernel.py").write_text("def twice(x):\n    return 2.0 * x\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    import notice_kernel

    monkeypatch.setitem(_jit._NOTICES, "on", True)
    first = _jit._njit(notice_kernel.twice)
    assert first(1.5) == 3.0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].startswith("varipole: compiling twice with numba, once (about")
    assert err[1].startswith("varipole: compiled in ")
    assert first(2.0) == 4.0 and capsys.readouterr().err == ""  # compiled already
    _jit.compile_notices(False)
    assert _jit._njit(lambda x: x - 1.0)(1.0) == 0.0
    assert capsys.readouterr().err == ""
    _jit.compile_notices(None)  # the default: a terminal and not --quiet; pytest's stderr is no terminal
    assert _jit._njit(lambda x: x - 2.0)(2.0) == 0.0
    assert capsys.readouterr().err == ""


@needs_ext
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_c_runs_the_integral_laws_on_the_disturbed_plants_as_the_python_kernels(model):
    base = builtin(f"paper-{model}").source
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    d["poles"]["integral"] = True
    d["plant"] = {"drag": 0.3, "slope": 0.02, **({"torque_bias": [0.02, -0.01]} if model == "dynamic" else {})}
    d["duration"] = 2.0
    from varipole.scenarios import from_dict

    sc = from_dict(d)
    a, b = sc.simulate(backend="c"), sc.simulate(backend="numpy")
    assert a.info["backend"] == "c" and b.info["backend"] == "numpy"
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=C_TOL)
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=C_TOL)


@needs_ext
def test_an_extension_built_from_other_kernels_is_not_used(monkeypatch):
    """A stale build (the kernels edited, the header regenerated, the extension not rebuilt) warns and steps aside."""
    from varipole import _ckernels
    from varipole._errors import VaripoleWarning

    assert _cbackend._current(_ckernels)  # this build is the header's
    monkeypatch.setattr(_ckernels, "KERNELS_DIGEST", "0" * 64)
    monkeypatch.setattr(_cbackend, "_MODULE", [])
    with pytest.warns(VaripoleWarning, match=r"built from other kernels than these \(rebuild it"):
        assert _cbackend.load() is None
    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    assert simulate(sc.plant(), sc.controller(), y0, c0, duration=0.2, sample_dt=0.1).info["backend"] != "c"


# --- reused_memory: numpy's buffers through the extension's cache ---------------------------------------------

def _handler(a=None) -> str:
    """numpy's name of the allocator in use here (or of ``a``'s); numpy has only a private spelling."""
    try:
        from numpy._core.multiarray import get_handler_name
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import get_handler_name
    return get_handler_name() if a is None else get_handler_name(a)


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


@needs_ext
def test_reused_memory_hands_a_freed_buffer_out_again_for_the_same_size_only():
    outside = _handler()
    with _cbackend.reused_memory():
        assert _handler() == "varipole_reuse"
        a = np.full(40_000, 7.0)
        where = _address(a)
        del a
        b = np.empty(40_000)
        assert _address(b) == where  # the same pages, already mapped
        c = np.empty(40_001)
        assert _address(c) != where
        del b
        z = np.zeros(40_000)  # a reused buffer is zeroed for zeros (calloc)
        assert _address(z) == where and not z.any()
    assert _handler() == outside


@needs_ext
def test_reused_memory_arrays_outlive_the_block_and_the_handler_comes_back_after_an_error():
    outside = _handler()
    with pytest.raises(ZeroDivisionError), _cbackend.reused_memory():
        kept = np.arange(10_000.0)
        1 / 0
    assert _handler() == outside and _handler(kept) == "varipole_reuse"
    np.testing.assert_array_equal(kept * 2, 2 * np.arange(10_000.0))
    del kept
    assert _handler(np.ones(10_000)) == outside


@needs_ext
def test_reused_memory_is_this_threads_own():
    import threading

    seen = []
    with _cbackend.reused_memory():
        t = threading.Thread(target=lambda: seen.append(_handler(np.ones(10_000))))
        t.start()
        t.join()
    assert seen == ["default_allocator"]


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic"])
def test_a_run_is_the_same_with_and_without_the_cache(monkeypatch, name):
    import contextlib

    sc = builtin(name)
    cached = sc.simulate()
    monkeypatch.setattr(_cbackend, "reused_memory", contextlib.nullcontext)
    plain = sc.simulate()
    np.testing.assert_array_equal(cached.y, plain.y)
    np.testing.assert_array_equal(cached.u, plain.u)


# --- the flatness laws' reference in C (flat_reference, rk4_flat) ----------------------------------------------


def _flat_controllers():
    """Controllers whose reference has C tapes: real and complex eigenvalues, own y poles, integral action."""
    from varipole.controllers import DynamicFlatnessController, KinematicFlatnessController
    from varipole.integral import IntegralDynamicController, IntegralKinematicController
    from varipole.poles import ExpressionPoles
    from varipole.trajectories import ExpressionTrajectory

    wave = ExpressionTrajectory("0.5*t + 0.2*sin(0.7*t)", "0.3*cos(0.4*t) - 0.3 + exp(-t)*t**2")
    pair = ExpressionPoles(["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"])
    real = ExpressionPoles(["-2 - 0.1*t", "-3"])
    three = ExpressionPoles(["-1.5 + 0.5*I*cos(t)", "-1.5 - 0.5*I*cos(t)", "-2 - sqrt(1 + t)"])
    four = ExpressionPoles(["-1 + I", "-1 - I", "-2 - 0.05*t", "-3.5"])
    return {
        "paper-kinematic": builtin("paper-kinematic").controller(),
        "paper-dynamic": builtin("paper-dynamic").controller(),
        "kinematic, own y poles": KinematicFlatnessController(wave, pair, real),
        "dynamic, sin and sqrt": DynamicFlatnessController(wave, three),
        "kinematic integral": IntegralKinematicController(wave, three, ExpressionPoles(["-1", "-2", "-3 - t"])),
        "dynamic integral": IntegralDynamicController(wave, four),
    }


def _without_plan(monkeypatch):
    from varipole.controllers import _FlatnessController

    monkeypatch.setattr(_FlatnessController, "_reference_plan", lambda self: None)


@needs_ext
@pytest.mark.parametrize("name", list(_flat_controllers()))
def test_the_c_reference_rows_are_the_numpy_paths_bit_for_bit(name, monkeypatch):
    """Every block split (1 point, a block less one, one, one more, many) against the tapes and synthesis in numpy."""
    ctrl = _flat_controllers()[name]
    assert ctrl._reference_plan() is not None  # else this would compare numpy with itself
    times = [0.37 + 0.0005 * np.arange(n) for n in (1, 255, 256, 257, 4097)]
    fast = [ctrl.reference(t) for t in times]
    _without_plan(monkeypatch)
    for t, rows in zip(times, fast):
        np.testing.assert_array_equal(rows, ctrl.reference(t))


@needs_ext
@pytest.mark.parametrize("name", list(_flat_controllers()))
@pytest.mark.parametrize("robots", [1, 3])
@pytest.mark.parametrize("helper", [True, False], ids=["second thread", "one thread"])
@pytest.mark.parametrize("steps, every", [(5110, 7), (5109, 13)])
def test_a_run_with_the_reference_beside_the_c_loop_is_the_python_chunked_run(name, robots, helper, steps, every,
                                                                             monkeypatch):
    """rk4_flat (its chunks growing from 256 steps; on a second thread where a CPU is idle, else on this one)
    against the Python loop over chunks of 2048: the same bits, the commands (made behind the integration)
    included. Samples every 7 or 13 steps, so that chunks end off the samples; the sample times k 0.007 s are
    all the stage times (7 k) 0.001 s (their rows copied from the chunks'), k 0.013 s only 58 % of (13 k)
    0.001 s (the others computed at the end)."""
    from varipole.models import DynamicPlant, KinematicPlant

    ctrl = _flat_controllers()[name]
    plant = KinematicPlant() if ctrl.model == "kinematic" else DynamicPlant()
    rng = np.random.default_rng(11)
    y0 = np.zeros(plant.n_state) + rng.normal(0.0, 0.05, (robots, plant.n_state))
    y0[..., 2] += 0.3
    if ctrl.model == "dynamic":
        y0[..., 3] += 0.5
    c0 = ctrl.initial_state(y0)
    calls = []
    real = ext.rk4_flat

    def spy(*args):
        got = real(*args)
        calls.append((args[6], got[2], got[3], args[20]))  # steps; samples' rows made; their commands; the helper
        return got

    monkeypatch.setattr(ext, "rk4_flat", spy)
    monkeypatch.setattr(_cbackend, "spare_cpu", lambda: helper)
    run = dict(duration=steps * 0.001, dt=0.001, sample_dt=every * 0.001, backend="c")
    fast = simulate(plant, ctrl, y0, c0, **run)
    assert calls == [(steps, True, True, helper)]
    _without_plan(monkeypatch)
    plain = simulate(plant, ctrl, y0, c0, **run)
    for a, b in ((fast.y, plain.y), (fast.c, plain.c), (fast.u, plain.u)):
        np.testing.assert_array_equal(a, b)
    assert fast.signals.keys() == plain.signals.keys()
    for key in fast.signals:  # from the reference at the samples (x_d, y_d, e1, e2, ...)
        np.testing.assert_array_equal(fast.signals[key], plain.signals[key], err_msg=key)


@needs_ext
def test_a_synthesis_flagged_mid_run_gives_the_error_of_the_python_path(monkeypatch):
    """Eigenvalues that meet at t = 3 s: the C run stops before that chunk; numpy's path names the time."""
    from varipole._errors import SingularityError
    from varipole.controllers import KinematicFlatnessController
    from varipole.models import KinematicPlant
    from varipole.poles import ExpressionPoles
    from varipole.trajectories import ExpressionTrajectory

    ctrl = KinematicFlatnessController(ExpressionTrajectory("t", "0.1*t"), ExpressionPoles(["-1 - t", "-4"]))
    y0 = np.array([0.0, 0.0, 0.1])
    messages = []
    for plan in (True, False):
        if not plan:
            _without_plan(monkeypatch)
        with pytest.raises(SingularityError) as err:
            simulate(KinematicPlant(), ctrl, y0, duration=5.0, backend="c")
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "t = 3 s" in messages[0]


@needs_ext
@pytest.mark.parametrize("on_failure", ["raise", "stop"])
def test_a_run_that_turns_non_finite_ends_as_the_python_path(on_failure, monkeypatch):
    """Robot 0 at rest without the low-speed guard (a division by zero in the first step); robot 1 on, until the
    desired path overflows (t ≈ 9.3 s, in a later chunk): the same error, or the same stopped robots."""
    from varipole._errors import SimulationError
    from varipole.controllers import KinematicFlatnessController
    from varipole.models import KinematicPlant
    from varipole.poles import ExpressionPoles
    from varipole.trajectories import ExpressionTrajectory

    ctrl = KinematicFlatnessController(ExpressionTrajectory("t + exp(t**3 - 100)", "0.1*t"),
                                       ExpressionPoles(["-1 + I", "-1 - I"]), v_min=0.0)  # fmt: skip
    y0 = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.2]])
    c0 = ctrl.initial_state(y0) * np.array([[0.0], [1.0]])
    results = []
    for plan in (True, False):
        if not plan:
            _without_plan(monkeypatch)
        with np.errstate(all="ignore"):
            if on_failure == "raise":
                with pytest.raises(SimulationError) as err:
                    simulate(KinematicPlant(), ctrl, y0, c0, duration=10.0, backend="c")
                results.append(str(err.value))
            else:
                res = simulate(KinematicPlant(), ctrl, y0, c0, duration=10.0, backend="c", on_failure="stop")
                results.append((res.y, res.info["failed_at"]))
    if on_failure == "raise":
        assert results[0] == results[1] and "between t = 0 s and t = 0.001 s" in results[0]
    else:
        np.testing.assert_array_equal(results[0][0], results[1][0])
        np.testing.assert_array_equal(results[0][1], results[1][1])
        assert results[0][1][0] == 0.001 and 9.0 < results[0][1][1] < 9.5


@needs_ext
def test_the_c_reference_refuses_plans_that_do_not_fit():
    ctrl = builtin("paper-kinematic").controller()
    traj, px, py, m, fused = ctrl._reference_plan()
    t, rows = np.linspace(0.0, 1.0, 5), np.empty((5, 10))
    assert ext.flat_reference(traj, px, py, m, fused, t, rows) == 0
    code = traj[0].copy()
    code[0, 2] = traj[2] + 5  # a slot past the tape's
    with pytest.raises(ValueError, match="trajectory has an instruction, a root or a column out of range"):
        ext.flat_reference((code, *traj[1:]), px, py, m, fused, t, rows)
    with pytest.raises(ValueError, match="poles_x has an instruction, a root or a column out of range"):
        ext.flat_reference(traj, ((px[0][0], px[0][1], px[0][2], px[0][3], px[0][4] + 9),), py, m, fused, t, rows)
    with pytest.raises(TypeError, match="poles_x must be a tuple of one or two tapes"):
        ext.flat_reference(traj, (), py, m, fused, t, rows)
    with pytest.raises(ValueError, match="n_poles"):
        ext.flat_reference(traj, px, py, 17, fused, t, rows)
    with pytest.raises(ValueError, match="rows"):
        ext.flat_reference(traj, px, py, m, fused, t, np.empty((4, 10)))


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "kinematic integral", "paper-dynamic"])
def test_a_c_runs_signals_are_the_numpy_laws_at_its_samples(name):
    """Laws without auxiliary signals take them from the C law's commands and rates: numpy's law as the oracle
    (the same operations; numpy's cos and sin may differ from the C library's in the last bit)."""
    from varipole.models import DynamicPlant, KinematicPlant

    ctrl = _flat_controllers()[name]
    plant = KinematicPlant() if ctrl.model == "kinematic" else DynamicPlant()
    y0 = np.array([0.05, -0.02, 0.3] + [0.4, 0.0] * (ctrl.model == "dynamic"))
    res = simulate(plant, ctrl, y0, duration=3.0, sample_dt=0.01, backend="c")
    oracle = ctrl.signals_at(ctrl.reference(res.t), res.y, res.c)
    assert res.info["backend"] == "c" and oracle.keys() == res.signals.keys()
    for key, value in oracle.items():
        np.testing.assert_allclose(res.signals[key], value, rtol=1e-13, atol=1e-15, err_msg=key)
    np.testing.assert_allclose(res.u, ctrl.law(ctrl.reference(res.t), res.y, res.c)[0], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("offset, spare", [(-1, True), (0, False), (3, False)])
def test_a_spare_cpu_is_one_that_no_runnable_thread_waits_for(offset, spare, monkeypatch):
    """/proc/loadavg's runnable threads (the caller among them) against the CPUs of this process's affinity."""
    cpus = len(os.sched_getaffinity(0))
    if cpus + offset < 1:
        pytest.skip("one CPU: the caller alone fills it")
    monkeypatch.setattr(_cbackend, "proc_bytes", lambda path: f"0.52 0.58 0.59 {cpus + offset}/417 38861\n".encode())
    assert _cbackend.spare_cpu() is spare


def test_a_spare_cpu_is_assumed_where_the_load_cannot_be_read(monkeypatch):
    def unreadable(path):
        raise OSError(2, "No such file or directory", path)

    monkeypatch.setattr(_cbackend, "proc_bytes", unreadable)
    assert _cbackend.spare_cpu() is True
    monkeypatch.setattr(_cbackend, "proc_bytes", lambda path: b"garbled")
    assert _cbackend.spare_cpu() is True


@needs_ext
def test_one_thread_asked_for_keeps_the_reference_on_the_calling_thread(monkeypatch):
    calls = []
    real = ext.rk4_flat
    monkeypatch.setattr(ext, "rk4_flat", lambda *args: calls.append(args[20]) or real(*args))
    monkeypatch.setattr(_cbackend, "spare_cpu", lambda: True)
    sc = builtin("paper-kinematic")
    _cbackend.set_threads(1)
    try:
        one = sc.simulate(backend="c")
    finally:
        _cbackend.set_threads(None)
    two = sc.simulate(backend="c")
    assert calls == [False, True]
    np.testing.assert_array_equal(one.y, two.y)


@needs_ext
def test_rk4_flat_refuses_commands_of_another_size_or_without_sample_times(monkeypatch):
    got = {}
    real = ext.rk4_flat
    monkeypatch.setattr(ext, "rk4_flat", lambda *args: got.setdefault("args", args) and real(*args))
    builtin("paper-kinematic").simulate(backend="c")
    args = list(got["args"])
    u, c_dot = args[21], args[22]
    assert u.shape == (2001, 2) and c_dot.shape == (2001, 1)
    for k, value in ((21, np.empty((2000, 2))), (22, np.empty((2001, 2)))):
        bad = list(args)
        bad[4], bad[k] = args[4].copy(), value
        with pytest.raises(ValueError, match=r"needs u \(T, \.\.\., n_u\) and cd"):
            real(*bad)
    bad = list(args)
    bad[4], bad[18], bad[19] = args[4].copy(), None, None
    with pytest.raises(ValueError, match="the commands at the samples need the sample times"):
        real(*bad)


@needs_ext
def test_runs_on_two_python_threads_at_once_share_the_kept_helper_or_start_their_own(monkeypatch):
    """The extension keeps one thread for the runs' reference; a run that finds it taken starts a thread of its
    own: four runs on two threads at once give the bits of the same runs one after the other."""
    import threading

    monkeypatch.setattr(_cbackend, "spare_cpu", lambda: True)
    scenarios = [builtin("paper-kinematic"), builtin("paper-dynamic")]
    alone = [sc.simulate(backend="c") for sc in scenarios]
    got: dict[int, list] = {0: [], 1: []}

    def work(k):
        for _ in range(2):
            got[k].append(scenarios[k].simulate(backend="c"))

    threads = [threading.Thread(target=work, args=(k,), daemon=True) for k in (0, 1)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=60.0)
    assert not any(th.is_alive() for th in threads), "a run waited for a thread that another run had taken"
    for k in (0, 1):
        assert len(got[k]) == 2
        for res in got[k]:
            np.testing.assert_array_equal(res.y, alone[k].y)
            np.testing.assert_array_equal(res.u, alone[k].u)


@needs_ext
@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork")
def test_a_child_process_after_fork_runs_with_a_helper_of_its_own(monkeypatch):
    """The kept thread does not exist in a forked child: the child starts its own and gets the same bits."""
    monkeypatch.setattr(_cbackend, "spare_cpu", lambda: True)
    sc = builtin("paper-kinematic")
    here = sc.simulate(backend="c")  # the kept thread started in this process
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: one run, its result's bytes to the parent
        try:
            res = sc.simulate(backend="c")
            os.write(write, np.ascontiguousarray(res.y).tobytes())
        finally:
            os._exit(0)
    os.close(write)
    import select
    import signal
    import time

    data, deadline = b"", time.monotonic() + 30.0  # a child waiting for its parent's thread would never end
    while time.monotonic() < deadline:
        if select.select([read], [], [], 0.5)[0]:
            chunk = os.read(read, 1 << 16)
            if not chunk:
                break
            data += chunk
    else:
        os.kill(pid, signal.SIGKILL)
    os.close(read)
    _, status = os.waitpid(pid, 0)
    assert status == 0, "the child did not finish its run"
    np.testing.assert_array_equal(np.frombuffer(data).reshape(here.y.shape), here.y)


@needs_ext
@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic", "kinematic integral"])
def test_a_producer_that_falls_behind_shares_its_chunks_with_the_integration(name, monkeypatch):
    """A producer pausing 3 ms before it takes each chunk (the tests' knob) leaves the integration waiting, which
    after STALLED_US makes the chunk it needs itself: the same bits as the Python path, the commands at the samples
    included (in a debug build, 25 chunks of these three runs were made so)."""
    from varipole.models import DynamicPlant, KinematicPlant

    ctrl = _flat_controllers()[name]
    plant = KinematicPlant() if ctrl.model == "kinematic" else DynamicPlant()
    y0 = np.array([0.05, -0.02, 0.3] + [0.4, 0.0] * (ctrl.model == "dynamic"))
    real = ext.rk4_flat
    calls = []

    def slow(*args):
        got = real(*args[:20], -3000, *args[21:])
        calls.append(got[2:])
        return got

    monkeypatch.setattr(ext, "rk4_flat", slow)
    run = dict(duration=8.0, dt=0.001, sample_dt=0.01, backend="c")
    fast = simulate(plant, ctrl, y0, **run)
    assert calls == [(True, True)]
    _without_plan(monkeypatch)
    plain = simulate(plant, ctrl, y0, **run)
    for a, b in ((fast.y, plain.y), (fast.c, plain.c), (fast.u, plain.u)):
        np.testing.assert_array_equal(a, b)
    for key in plain.signals:
        np.testing.assert_array_equal(fast.signals[key], plain.signals[key], err_msg=key)
