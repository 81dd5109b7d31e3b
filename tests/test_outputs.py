"""What a run's outputs say: summary.json's keys and units against trajectory.csv, the CLI's lines, progress.

Oracles: the files read back and recomputed here independently (the settling
time from the CSV's ``e`` column by its definition, ``e = hypot(e1, e2)``);
the paper trajectory's derivatives written out by hand (conftest) for the
desired speed and heading; the closed-form gains of METHOD §3 (conftest's
Wronskian system); the quintic rest-to-rest blend's peak speed ``15/8 L/T``
for the waypoint time stretch; a stream that says it is (or is not) a
terminal for the progress bar.
"""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from varipole import _progress
from varipole.cli import main
from varipole.export import write_run
from varipole.scenarios import from_dict

#: Tolerance the summary's settling time is measured to, m (the definition's, written here).
TOLERANCE = 0.01
DURATION = 4.0


def _read_csv(path):
    lines = path.read_text(encoding="utf-8").splitlines()
    table = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return {name: table[:, j] for j, name in enumerate(lines[0].split(","))}


@pytest.fixture(scope="module")
def paper_run(oracle, tmp_path_factory):
    """A 4 s paper kinematic run (y's poles default to x's), written, and read back."""
    d = oracle.paper_dict("kinematic")
    d.update(name="outputs", duration=DURATION, metrics={"settle_time": 2.5})
    sc = from_dict(d)
    result = sc.simulate(backend="numpy")
    out = tmp_path_factory.mktemp("outputs") / "out"
    write_run(out, sc, result, backend="numpy")
    return sc, json.loads((out / "summary.json").read_text(encoding="utf-8")), _read_csv(out / "trajectory.csv")


def _numbers(obj, path=""):
    """``(dotted path, value)`` of every number (not bool) in ``obj``; ``[]`` for a list index."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}" if path else k)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v, path + "[]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


# --- summary.json against trajectory.csv ------------------------------------------------------


def test_settling_time_is_recomputed_from_the_csv_e_column(paper_run):
    _, summary, csv = paper_run
    outside = np.flatnonzero(csv["e"] >= TOLERANCE)
    expected = csv["t"][outside[-1] + 1]  # the first sample after the last one outside the tolerance
    m = summary["metrics"]
    assert 0.5 < expected < DURATION - 0.5  # the run does settle, and not at once
    assert (m["settling_time"], m["settled"], m["settle_tolerance"]) == (expected, True, TOLERANCE)


def test_after_window_metrics_start_at_the_scenario_time(paper_run):
    _, summary, csv = paper_run
    m = summary["metrics"]
    late = csv["e"][csv["t"] >= 2.5 - 1e-9]
    assert "settle_time" not in m and m["after_window_start"] == 2.5
    assert m["max_error_after_window"] == pytest.approx(late.max(), rel=1e-14)
    assert m["rms_error_after_window"] == pytest.approx(np.sqrt(np.mean(late**2)), rel=1e-14)


def test_csv_e_is_the_distance(paper_run):
    _, summary, csv = paper_run
    np.testing.assert_array_equal(csv["e"], np.hypot(csv["e1"], csv["e2"]))
    assert summary["metrics"]["max_error"] == pytest.approx(csv["e"].max(), rel=1e-14)


def test_csv_desired_speed_and_heading_are_the_trajectory_derivative(paper_run, oracle):
    _, _, csv = paper_run
    dx, dy = oracle.paper_xd(csv["t"], 1), oracle.paper_yd(csv["t"], 1)
    np.testing.assert_allclose(csv["v_d"], np.hypot(dx, dy), rtol=1e-12)
    np.testing.assert_allclose(csv["theta_d"], np.unwrap(np.arctan2(dy, dx)), atol=1e-12)


def test_csv_gains_are_the_closed_form_gains_of_both_axes(paper_run, oracle):
    _, _, csv = paper_run
    every = slice(None, None, 40)
    expected = oracle.closed_form_gains(oracle.paper_kinematic_modes, csv["t"][every])  # (K, 2)
    for axis in "xy":  # y's poles default to x's: the same gains
        got = np.column_stack([csv[f"alpha_{axis}1"], csv[f"alpha_{axis}2"]])[every]
        np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_summary_spells_out_y_poles_defaulting_to_x(paper_run, oracle):
    _, summary, _ = paper_run
    poles = summary["parameters"]["poles"]
    assert poles["x"] == poles["y"] == oracle.paper_pair and poles["y_from_x"] is True
    assert "y" not in summary["parameters"]["scenario_table"]["poles"]


def test_every_number_of_the_summary_has_a_unit(paper_run):
    _, summary, _ = paper_run
    units = summary["units"]
    body = {k: v for k, v in summary.items() if k not in ("units", "columns")}
    missing = [p for p, _ in _numbers(body) if p not in units and not p.startswith("parameters.scenario_table")
               and not p.endswith(".seed")]  # fmt: skip
    assert missing == []


def test_every_csv_column_has_a_unit_and_a_meaning(paper_run):
    _, summary, csv = paper_run
    assert list(summary["columns"]) == list(csv)
    assert all(doc["unit"] and doc["meaning"] for doc in summary["columns"].values())


@pytest.mark.parametrize("key, column", [("metrics.max_error", "e"), ("metrics.final_error.e1", "e1"),
                                         ("metrics.peaks.omega", "omega"), ("metrics.peaks.u1", "u1"),
                                         ("metrics.error_at[].t", "t")])  # fmt: skip
def test_summary_units_agree_with_the_csv_columns(paper_run, key, column):
    _, summary, _ = paper_run
    assert summary["units"][key] == summary["columns"][column]["unit"]


def test_gain_units_follow_their_derivative_order(paper_run):
    _, summary, _ = paper_run
    # e'' + alpha_2 e' + alpha_1 e = 0 in metres: alpha_1 is 1/s^2, alpha_2 1/s
    assert [summary["columns"][f"alpha_x{j}"]["unit"] for j in (1, 2)] == ["1/s^2", "1/s"]


def test_summary_records_what_ran(paper_run):
    _, summary, _ = paper_run
    run = summary["run"]
    assert (run["method"], run["backend"], run["backend_requested"]) == ("rk4", "numpy", "numpy")
    assert summary["stable"] is all(a["stable"] for a in summary["stability"].values()) is True


def test_waypoints_record_their_time_stretch_and_end_time(tmp_path):
    import scipy

    # one segment: the quintic rest-to-rest blend over L = 1 m in T = 2 s peaks at 15/8 L/T = 0.9375 m/s
    d = {"name": "stretch", "model": "kinematic", "duration": 0.2,
         "trajectory": {"type": "waypoints", "points": [[0, 0, 0], [2, 1, 0]], "max_speed": 0.5},
         "poles": {"x": ["-1", "-2"]}, "initial": {"x": 0.0, "y": 0.01, "theta": 0.0, "v": 0.0}}  # fmt: skip
    sc = from_dict(d)
    data = write_run(tmp_path / "out", sc, sc.simulate(backend="numpy"))
    traj = data["parameters"]["trajectory"]
    assert traj["type"] == "waypoints"
    assert traj["time_scale"] == pytest.approx(0.9375 / 0.5, rel=1e-9)
    assert traj["end_time"] == pytest.approx(2 * 0.9375 / 0.5, rel=1e-9)
    assert data["versions"]["scipy"] == scipy.__version__  # the splines are scipy's


# --- the command line ---------------------------------------------------------------------------


def test_gif_on_a_model_scenario_says_it_is_not_a_mujoco_one(tmp_path, capsys):
    assert main(["run", "paper-kinematic", "--gif", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "paper-kinematic-mujoco" in err and "plant = 'model'" in err
    assert "--no-plots" not in err
    assert not (tmp_path / "out").exists()


_SAMPLED = """name = "sampled"
model = "kinematic"
duration = 0.5
trajectory = { x = "0.1*t", y = "0.0" }
poles = { x = ["-1", "-2"] }
initial = { x = 0.0, y = 0.01, theta = 0.0, v = 0.1 }
control = { rate = 50.0 }
"""


def test_printed_summary_of_a_noise_free_run_names_no_seed_and_both_wall_times(tmp_path, capsys):
    path = tmp_path / "sampled.toml"
    path.write_text(_SAMPLED, encoding="utf-8")
    assert main(["run", str(path), "--no-plots", "--backend", "numpy", "--out", str(tmp_path / "out")]) == 0
    rows = dict(line.split("  ", 1) for line in capsys.readouterr().out.splitlines())
    rows = {k.strip(): v.strip() for k, v in rows.items()}
    assert rows["control"].endswith("no noise") and "None" not in rows["control"]
    simulation, whole = (float(w) for w in rows["wall time (s)"].replace(",", "").split()[::2][:2])
    assert 0 < simulation <= whole + 0.005  # printed to 3 and 2 decimals


# --- progress -----------------------------------------------------------------------------------


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def loud():
    _progress.set_quiet(False)
    yield
    _progress.set_quiet(False)


def _drive(stream, total=3):
    with _progress.Progress(total, label="job", stream=stream) as bar:
        for _ in range(total):
            bar.update(1, "step")
    return stream.getvalue()


def test_progress_draws_on_a_terminal(loud):
    text = _drive(_Terminal())
    assert text.startswith("\r") and text.endswith("\n") and "3/3 runs" in text


def test_progress_is_off_when_not_a_terminal(loud):
    assert _drive(io.StringIO()) == ""


def test_quiet_turns_progress_off(loud):
    _progress.set_quiet(True)
    assert _drive(_Terminal()) == ""


def test_time_left_is_the_rate_extrapolated():
    bar = _progress.Progress(10, label="job", done=2, stream=io.StringIO())
    bar.done = 6  # 4 done in 8 s since the start: 0.5/s, 4 left: 8 s
    assert bar.line(8.0).endswith("6/10 runs, 0.5/s, 8s left")


def _compare(tmp_path, *options):
    return main([*options, "compare", "--quick", "--trajectories", "paper-s", "--conditions", "ideal",
                 "--controllers", "variable-poles", "--model", "kinematic", "--no-plots", "--jobs", "1",
                 "--out", str(tmp_path / "out"), "--overwrite"])  # fmt: skip


def test_compare_draws_progress_on_a_terminal_and_quiet_silences_it(tmp_path, monkeypatch, loud):
    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    assert _compare(tmp_path) == 0
    shown = terminal.getvalue()
    assert "compare [" in shown and "1/1 jobs" in shown and shown.endswith("\n")
    terminal.seek(0)
    terminal.truncate()
    assert _compare(tmp_path, "--quiet") == 0
    assert terminal.getvalue() == ""


def test_settling_time_never_reached_is_null(tmp_path):
    d = {"name": "far", "model": "kinematic", "duration": 0.5, "trajectory": {"x": "0.1*t", "y": "0.0"},
         "poles": {"x": ["-1", "-2"]}, "initial": {"x": 0.0, "y": 0.5, "theta": 0.0, "v": 0.1}}  # fmt: skip
    sc = from_dict(d)
    m = write_run(tmp_path / "out", sc, sc.simulate(backend="numpy"))["metrics"]
    assert m["settling_time"] is None and m["settled"] is False
    assert math.isclose(m["final_error"]["e"], math.hypot(m["final_error"]["e1"], m["final_error"]["e2"]))


def test_gif_with_no_plots_names_the_clash(tmp_path, capsys):
    assert main(["run", "paper-kinematic-mujoco", "--gif", "--no-plots", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "`--no-plots`" in err and "figures/" in err


def test_csv_writer_round_trips_every_double_through_numpy_loadtxt(tmp_path):
    from varipole.export import write_csv

    table = np.random.default_rng(7).standard_normal((50, 4)) * np.logspace(-300, 300, 4)
    table[1, 2], table[2, 3], table[3, 0], table[4, 1] = np.nan, -np.inf, -0.0, 5e-324
    write_csv(tmp_path / "ours.csv", ("a", "b", "c", "d"), table)
    text = (tmp_path / "ours.csv").read_text(encoding="utf-8")
    assert text.splitlines()[0] == "a,b,c,d" and text.endswith("\n")
    back = np.loadtxt(tmp_path / "ours.csv", delimiter=",", skiprows=1)
    assert back.tobytes() == table.tobytes()  # bit for bit, the sign of -0.0 and the subnormal included
    np.savetxt(tmp_path / "numpy.csv", table, delimiter=",", header="a,b,c,d", comments="", fmt="%.17g")
    assert (tmp_path / "ours.csv").read_bytes() == (tmp_path / "numpy.csv").read_bytes()


def test_progress_line_fits_the_terminal(loud, monkeypatch):
    import os

    monkeypatch.setattr("shutil.get_terminal_size", lambda *a, **k: os.terminal_size((40, 24)))
    drawn = _drive(_Terminal(), total=1).strip("\r\n").replace("\x1b[K", "")
    assert len(drawn) == 39


class _RestMoveRest:
    """Rests until t = 1, moves along +y until t = 2, rests until t = 3, then moves along -x (written out by hand)."""

    def __call__(self, t, order=0):
        assert order == 1
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (2,))
        out[(t > 1) & (t < 2), 1] = 0.5
        out[t > 3, 0] = -0.5
        return out


def test_desired_heading_is_held_where_the_desired_point_rests():
    from varipole.export import desired_heading_speed

    t = np.linspace(0.0, 4.0, 401)
    theta_d, v_d = desired_heading_speed(_RestMoveRest(), t)
    np.testing.assert_array_equal(v_d, np.where(((t > 1) & (t < 2)) | (t > 3), 0.5, 0.0))
    # the first motion's direction before it starts and through the rest; then -x, reached by a left turn
    np.testing.assert_allclose(theta_d, np.where(t > 3, np.pi, np.pi / 2), atol=1e-15)
