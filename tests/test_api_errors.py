"""Errors of the Python API and diagnostics of the command line (issue 10, items 12, 14-17).

Oracles: the exception class and its exact message (the argument named, the
rule, what was received); that no work ran before an argument error (a
controller whose ``reference`` records its calls); the exit status, the
exact number of lines on stderr and the files written by ``varipole run``;
numba's own failure when it has nowhere to write its cache (reproduced in a
subprocess with a cache path under a regular file).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import varipole
from varipole import ScenarioError, SimulationError, SingularityError, VaripoleWarning, cli
from varipole.cli import main
from varipole.controllers import ControlLoop, DynamicFlatnessController, KinematicFlatnessController
from varipole.models import DynamicPlant, KinematicPlant
from varipole.poles import ExpressionPoles, paper_poles
from varipole.simulation import simulate
from varipole.trajectories import ExpressionTrajectory, paper_trajectory

#: The paper's trajectory and PD-eigenvalues (METHOD §5), as scenario text.
PAPER_X, PAPER_Y = "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "-3e-4*t**3 + 9e-3*t**2"
PAPER_PAIR = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
PAPER_THIRD = "-2 - 0.25*t"
SRC = Path(varipole.__file__).parent.parent
SUBPROCESS_TIMEOUT = 600
#: Poles with positive real parts: `varipole gains` says "NOT shown stable".
UNSTABLE = ["2 + 1*I", "2 - 1*I"]


def _stderr_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _kinematic_toml(tmp_path: Path, *, poles_x=PAPER_PAIR, poles_y=None, duration=2.0, initial=None,
                    control="", name="probe") -> Path:  # fmt: skip
    init = {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05, **(initial or {})}
    lines = [
        f'name = "{name}"', 'model = "kinematic"', f"duration = {duration}", "dt = 0.001", "sample_dt = 0.01",
        "[trajectory]", f'x = "{PAPER_X}"', f'y = "{PAPER_Y}"',
        "[poles]", f"x = {json.dumps(poles_x)}", *([f"y = {json.dumps(poles_y)}"] if poles_y else []),
        "[initial]", *(f"{k} = {v!r}" for k, v in init.items()), control,
    ]  # fmt: skip
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _run(tmp_path: Path, scenario: Path | str, *extra: str) -> tuple[int, Path]:
    out = tmp_path / "out"
    return main(["run", str(scenario), "--no-plots", "--out", str(out), "--backend", "numpy", *extra]), out


class _Recording(DynamicFlatnessController):
    """The dynamic law, recording every call of :meth:`reference` (the first work of a simulation)."""

    def __init__(self) -> None:
        super().__init__(paper_trajectory(), paper_poles(3))
        self.calls: list[object] = []

    def reference(self, t):
        self.calls.append(t)
        return super().reference(t)


Y0_DYNAMIC, C0_DYNAMIC = [-0.1, 0.1, -0.5, 0.05, 0.0], [0.0]


# --- item 14: simulate checks its arguments up front -----------------------------------------


@pytest.mark.parametrize(
    ("y0", "c0", "pattern"),
    [
        (np.zeros((3, 5)), np.zeros((4, 1)), r"^`c0`: its batch shape \(4,\) does not broadcast against `y0`'s \(3,\)\.$"),
        (np.zeros((0, 5)), np.zeros(1), r"^`y0`: must hold at least one initial state; got shape \(0, 5\)\.$"),
        (np.zeros(5), np.zeros((2, 0, 1)), r"^`c0`: must hold at least one initial state; got shape \(2, 0, 1\)\.$"),
        ("abc", C0_DYNAMIC, r"^`y0`: must be an array of numbers; got str 'abc'\.$"),
        (Y0_DYNAMIC, {"a": 0.0}, r"^`c0`: must be an array of numbers; got a table\.$"),
        (np.zeros((3, 4)), C0_DYNAMIC, r"^`y0`: must have shape \(\.\.\., 5\) for the dynamic model; got \(3, 4\)\.$"),
        (Y0_DYNAMIC, [np.inf], r"^`c0`: all components must be finite; got inf\.$"),
    ],
    ids=["batches-mismatch", "empty-y0-batch", "empty-c0-batch", "string", "table", "wrong-size", "infinite"],
)
def test_simulate_rejects_bad_initial_states_before_any_work(y0, c0, pattern):
    ctrl = _Recording()
    with pytest.raises(ScenarioError, match=pattern):
        simulate(DynamicPlant(), ctrl, y0, c0, duration=0.1)
    assert ctrl.calls == []


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_simulate_rejects_a_kinematic_plant_with_the_dynamic_controller(backend):
    ctrl = _Recording()
    with pytest.raises(ScenarioError, match=r"^`controller`: _Recording commands \(tau_r, tau_l\) but KinematicPlant "
                       r"takes \(v, omega\): pair each model's plant with its own controller\.$"):  # fmt: skip
        simulate(KinematicPlant(), ctrl, [0.0, 0.0, 0.0], C0_DYNAMIC, duration=0.1, backend=backend)
    assert ctrl.calls == []


def test_simulate_rejects_a_dynamic_plant_with_the_kinematic_controller():
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    with pytest.raises(ScenarioError, match=r"^`controller`: KinematicFlatnessController commands \(v, omega\) but "
                       r"DynamicPlant takes \(tau_r, tau_l\)"):  # fmt: skip
        simulate(DynamicPlant(), ctrl, Y0_DYNAMIC, [0.05], duration=0.1)


def test_simulate_rejects_what_is_not_a_plant():
    with pytest.raises(ScenarioError, match=r"^`plant`: must be a varipole\.models\.Plant; got str 'dynamic'\.$"):
        simulate("dynamic", _Recording(), Y0_DYNAMIC, C0_DYNAMIC, duration=0.1)


# --- item 14: ControlLoop.step ----------------------------------------------------------------


def _loop() -> ControlLoop:
    return ControlLoop(DynamicFlatnessController(paper_trajectory(), paper_poles(3)), C0_DYNAMIC)


@pytest.mark.parametrize(
    ("t", "y", "pattern"),
    [
        (0.1, [0.0, 0.0, 0.0], r"^`y`: must have shape \(\.\.\., 5\) for the plant state; got \(3,\)\.$"),
        (0.1, [np.nan, 0.1, -0.5, 0.05, 0.0], r"^`y`: all components must be finite; got nan\.$"),
        (0.1, "pose", r"^`y`: must be an array of numbers; got str 'pose'\.$"),
        (np.nan, Y0_DYNAMIC, r"^`t`: must be finite; got nan\.$"),
        ("0.1", Y0_DYNAMIC, r"^`t`: must be a number; got str '0\.1'\.$"),
    ],
    ids=["wrong-size", "nan-state", "string-state", "nan-time", "string-time"],
)
def test_control_loop_step_rejects_bad_arguments_and_changes_nothing(t, y, pattern):
    loop = _loop()
    loop.step(0.05, Y0_DYNAMIC)
    before = (loop.time, loop.state.copy())
    with pytest.raises(ScenarioError, match=pattern):
        loop.step(t, y)
    assert (loop.time, loop.state.tolist()) == (before[0], before[1].tolist())


def test_control_loop_step_rejects_time_going_backwards():
    loop = _loop()
    loop.step(1.0, Y0_DYNAMIC)
    with pytest.raises(ScenarioError, match=r"^`t`: must not go backwards; got 0\.5 after 1\.$"):
        loop.step(0.5, Y0_DYNAMIC)
    assert loop.time == 1.0


def test_control_loop_step_raises_on_a_non_finite_command_at_zero_speed():
    loop = ControlLoop(KinematicFlatnessController(paper_trajectory(), paper_poles(2), v_min=0.0), [0.0])  # v = 0, no guard
    with pytest.raises(SingularityError, match=r"^the command is not finite .*zero speed.* at t = 0\.1 s$"):
        loop.step(0.1, [0.0, 0.0, 0.0])
    assert loop.time == 0.0


def test_control_loop_rejects_a_wrong_sized_internal_state():
    ctrl = DynamicFlatnessController(paper_trajectory(), paper_poles(3))
    with pytest.raises(ScenarioError, match=r"^`c0`: must have shape \(\.\.\., 1\) for the internal state of "
                       r"DynamicFlatnessController; got \(2,\)\.$"):  # fmt: skip
        ControlLoop(ctrl, [0.0, 0.0])


# --- item 14: derivative orders and the other bare errors -------------------------------------


@pytest.mark.parametrize(
    "function",
    [
        paper_trajectory(),
        ExpressionTrajectory(PAPER_X, PAPER_Y),
        paper_poles(3),
        ExpressionPoles(PAPER_PAIR + [PAPER_THIRD]),
    ],
    ids=["polynomial-trajectory", "expression-trajectory", "polynomial-poles", "expression-poles"],
)
def test_a_negative_derivative_order_is_a_scenario_error(function):
    with pytest.raises(ScenarioError, match=r"^`order`: must be a whole number >= 0; got -1\.$"):
        function(0.0, -1)


def test_series_reject_a_negative_order():
    from varipole._series import polyval

    with pytest.raises(ScenarioError, match=r"^`order`: must be a whole number >= 0; got -1\.$"):
        polyval(np.ones((1, 3)), 0.0, -1)


def test_paper_poles_of_another_order_is_a_scenario_error():
    with pytest.raises(ScenarioError, match=r"^`order`: the paper has poles of order 2 and 3; got 4\.$"):
        paper_poles(4)


def _bad_flag():
    from varipole.flatness import kinematic_from_flat

    kinematic_from_flat(np.zeros((2, 2)))


def _bad_spectrum():
    from varipole.spectral import gains_from_spectrum

    gains_from_spectrum(np.zeros((2, 3)))


def _bad_riccati():
    from varipole.spectral import riccati_polynomials

    riccati_polynomials(np.zeros((2, 1)), 3)


def _batch_table():
    from varipole.export import trajectory_table
    from varipole.scenarios import builtin

    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    result = simulate(sc.plant(), sc.controller(), np.stack([y0, y0]), c0, duration=0.02, backend="numpy")
    trajectory_table(result, "kinematic")


def _bad_limit_model():
    from varipole.hardware import Limits, apply_limits
    from varipole.models import RobotParams

    apply_limits(Limits(wheel_torque=1.0), "tricycle", RobotParams(), np.zeros(3), np.zeros(2), np.zeros(2), 0.01)


@pytest.mark.parametrize(
    ("call", "pattern"),
    [
        (_bad_flag, r"^`flag`: must have shape \(\.\.\., K >= 3, 2\); got \(2, 2\)\.$"),
        (_bad_spectrum, r"^`rho`: must have shape \(\.\.\., n, n\); got \(2, 3\)\.$"),
        (_bad_riccati, r"^`rho`: must hold derivatives up to order 2; got 0\.$"),
        (_batch_table, r"^`result`: trajectory_table takes the result of one robot"),
        (_bad_limit_model, r"^`model`: must be 'kinematic' or 'dynamic'; got 'tricycle'\.$"),
    ],
    ids=["flag", "spectrum", "riccati", "batch-table", "limit-model"],
)
def test_former_bare_value_errors_are_scenario_errors(call, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        call()


# --- item 17: what made the state non-finite --------------------------------------------------


def test_an_overflowing_state_is_blamed_on_its_size_not_on_the_speed():
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    with pytest.raises(SimulationError, match=r"^the closed loop became non-finite between t = 0 s and t = 0\.01 s: "
                       r"the state grew too large for floating point \(y = 1e\+308 at the last finite sample\)"):  # fmt: skip
        simulate(KinematicPlant(), ctrl, [0.0, 1e308, 0.0], [0.05], duration=0.1, sample_dt=0.01, backend="numpy")


def test_zero_speed_without_guard_is_blamed_on_the_law():
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2), v_min=0.0)  # the paper's law
    with pytest.raises(SimulationError, match=r": the law divides by the speed, down to \|v\| = 0 m/s at the last "
                       r"finite sample: it is singular at zero speed"):  # fmt: skip
        simulate(KinematicPlant(), ctrl, [0.0, 0.0, 0.0], [0.0], duration=0.1, sample_dt=0.01, backend="numpy")


def test_the_failing_robot_of_a_batch_is_named():
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    y0 = np.array([[0.0, 0.0, 0.0], [0.0, 1e308, 0.0]])
    with pytest.raises(SimulationError, match=r"\(y = 1e\+308 \(robot \(1,\)\) at the last finite sample\)"):
        simulate(KinematicPlant(), ctrl, y0, [0.05], duration=0.1, sample_dt=0.01, backend="numpy")


def test_cli_overflow_is_one_line_with_the_real_cause(tmp_path, capsys):
    status, out = _run(tmp_path, _kinematic_toml(tmp_path, initial={"y": 1e308}))
    err = _stderr_lines(capsys.readouterr().err)
    assert status == 1 and not out.exists()
    assert len(err) == 1, err
    assert err[0].startswith("varipole: run failed: the closed loop became non-finite")
    assert "the state grew too large for floating point (y = 1e+308" in err[0] and "zero speed" not in err[0]


def test_cli_silences_numpy_floating_point_warnings(tmp_path, capsys, monkeypatch):
    def overflowing(args):
        np.float64(1e308) * 10.0  # RuntimeWarning: overflow
        np.log(np.zeros(1))  # RuntimeWarning: divide by zero
        return 0

    monkeypatch.setattr(cli, "_cmd_scenarios", overflowing)
    assert main(["scenarios"]) == 0
    assert capsys.readouterr().err == ""


def test_cli_prints_varipole_warnings_as_one_line(tmp_path, capsys, monkeypatch):
    def warning(args):
        warnings.warn("something to know\nover two lines", VaripoleWarning)
        return 0

    monkeypatch.setattr(cli, "_cmd_scenarios", warning)
    assert main(["scenarios"]) == 0
    assert _stderr_lines(capsys.readouterr().err) == ["varipole: warning: something to know over two lines"]


def test_cli_restores_the_warning_filters(monkeypatch):
    monkeypatch.setattr(cli, "_cmd_scenarios", lambda args: 0)
    before = (list(warnings.filters), warnings.showwarning)
    main(["scenarios"])
    assert (list(warnings.filters), warnings.showwarning) == before


def test_cli_mujoco_failure_is_one_line(tmp_path, capsys):
    pytest.importorskip("mujoco")
    from varipole.scenarios import builtin_names

    assert "paper-kinematic-mujoco" in builtin_names()
    source = Path(varipole.__file__).parent / "builtin_scenarios" / "paper-kinematic-mujoco.toml"
    text = source.read_text(encoding="utf-8").replace("\ny = 0.1\n", "\ny = 1e30\n")
    assert "y = 1e30" in text
    path = tmp_path / "huge-mujoco.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    assert main(["run", str(path), "--no-plots", "--out", str(out)]) == 1
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("varipole: run failed: the MuJoCo simulation became non-finite"), err


# --- item 16: the stability verdict of a run -------------------------------------------------


def test_run_with_unstable_poles_warns_in_one_line_and_records_it(tmp_path, capsys):
    status, out = _run(tmp_path, _kinematic_toml(tmp_path, poles_x=UNSTABLE))
    captured = capsys.readouterr()
    err = _stderr_lines(captured.err)
    assert status == 0
    assert len(err) == 1, err
    assert err[0].startswith("varipole: warning: the PD-eigenvalues of poles.x and poles.y are NOT shown stable "
                             "on [0, 2] s: (i)")  # fmt: skip
    record = json.loads((out / "summary.json").read_text(encoding="utf-8"))["stability"]
    assert [record[a]["stable"] for a in "xy"] == [False, False]
    assert record["x"]["negative_mean"] is False and record["x"]["extended_mean"] == pytest.approx([2.0, 2.0])
    assert "x NOT shown stable, y NOT shown stable on [0, 2] s" in captured.out


def test_run_names_only_the_unstable_axis(tmp_path, capsys):
    status, out = _run(tmp_path, _kinematic_toml(tmp_path, poles_x=PAPER_PAIR, poles_y=UNSTABLE))
    err = _stderr_lines(capsys.readouterr().err)
    assert status == 0 and len(err) == 1, err
    assert err[0].startswith("varipole: warning: the PD-eigenvalues of poles.y are NOT shown stable")
    record = json.loads((out / "summary.json").read_text(encoding="utf-8"))["stability"]
    assert (record["x"]["stable"], record["y"]["stable"]) == (True, False)


def test_run_with_stable_poles_says_nothing_on_stderr(tmp_path, capsys):
    status, out = _run(tmp_path, _kinematic_toml(tmp_path))
    captured = capsys.readouterr()
    assert status == 0 and captured.err == ""
    record = json.loads((out / "summary.json").read_text(encoding="utf-8"))["stability"]
    assert record["x"]["stable"] and record["y"]["stable"]
    assert record["x"]["horizon_s"] == [0.0, 2.0]
    assert "x stable, y stable on [0, 2] s" in captured.out


def test_a_run_diverging_under_unstable_poles_says_so_in_its_line(tmp_path, capsys):
    status, out = _run(tmp_path, _kinematic_toml(tmp_path, poles_x=["40 + 1*I", "40 - 1*I"], duration=20.0))
    err = _stderr_lines(capsys.readouterr().err)
    assert status == 1 and not out.exists()
    assert len(err) == 1, err
    assert err[0].startswith("varipole: run failed: the closed loop became non-finite")
    assert err[0].endswith("; the PD-eigenvalues of poles.x and poles.y are NOT shown stable on [0, 20] s "
                           "(see `varipole gains`)")  # fmt: skip


def test_summary_records_the_stability_of_the_paper_poles():
    from varipole.export import stability
    from varipole.scenarios import builtin

    record = stability(builtin("paper-dynamic"))
    assert record["x"] == record["y"]
    assert record["x"]["stable"] and record["x"]["distinct"] and record["x"]["polynomial_order"]
    assert record["x"]["verdict"].startswith("stable on [0, 20] s")
    json.dumps(record, allow_nan=False)


# --- item 15: --debug and internal errors ----------------------------------------------------


def test_bad_input_is_one_line_without_debug(capsys):
    assert main(["run", "no-such-scenario"]) == 2
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("varipole: error: `scenario`: no built-in scenario 'no-such-scenario'")


def test_debug_adds_the_traceback_before_the_one_line(capsys):
    assert main(["--debug", "run", "no-such-scenario"]) == 2
    err = _stderr_lines(capsys.readouterr().err)
    assert err[0] == "Traceback (most recent call last):"
    assert err[-1].startswith("varipole: error: `scenario`: no built-in scenario 'no-such-scenario'")
    assert sum(line.startswith("varipole:") for line in err) == 1


def _boom(args):
    raise ZeroDivisionError("float division\nby zero")


def test_an_internal_error_is_one_line_with_exit_1(capsys, monkeypatch):
    monkeypatch.setattr(cli, "_cmd_scenarios", _boom)
    assert main(["scenarios"]) == 1
    assert _stderr_lines(capsys.readouterr().err) == [
        "varipole: internal error: ZeroDivisionError: float division by zero (run with --debug for the traceback)"
    ]


def test_an_internal_error_under_debug_shows_where(capsys, monkeypatch):
    monkeypatch.setattr(cli, "_cmd_scenarios", _boom)
    assert main(["--debug", "scenarios"]) == 1
    err = _stderr_lines(capsys.readouterr().err)
    assert err[0] == "Traceback (most recent call last):"
    assert any("in _boom" in line for line in err)
    assert err[-1] == "varipole: internal error: ZeroDivisionError: float division by zero"


# --- item 12: no writable numba cache -------------------------------------------------------


def _without_cache(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """``python *args`` where numba can write no cache: its cache folder lies under a regular file."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    env = {**os.environ, "PYTHONPATH": str(SRC), "NUMBA_CACHE_DIR": str(blocker / "cache"),
           "NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator"}  # fmt: skip
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=tmp_path,
                          timeout=SUBPROCESS_TIMEOUT)  # fmt: skip


def test_no_writable_numba_cache_compiles_anyway_with_one_warning(tmp_path):
    pytest.importorskip("numba")
    code = ("from varipole import _jit, _kernels\n"
            "print(_jit.jitted(_kernels.heading)((0.0, 0.0, 0.0)))\n"
            "print(_jit.jitted(_kernels.unicycle_rhs) is not None)\n")  # fmt: skip
    proc = _without_cache(tmp_path, "-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:2] == ["(1.0, 0.0)", "True"]
    assert proc.stderr.count("VaripoleWarning: numba finds no writable cache folder") == 1, proc.stderr
    assert not (tmp_path / "a-file").is_dir()


@pytest.mark.slow
def test_cli_run_without_numba_cache_warns_in_one_line(tmp_path):
    pytest.importorskip("numba")
    proc = _without_cache(tmp_path, "-m", "varipole", "run", "paper-kinematic", "--no-plots", "--out", "out",
                          "--backend", "numba")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    from varipole._jit import NO_CACHE_WARNING

    assert _stderr_lines(proc.stderr) == [f"varipole: warning: {NO_CACHE_WARNING}"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".varipole-output.json", "summary.json", "trajectory.csv"]

