"""Tests of varipole.export: the CSV time series, the JSON summary, atomic writes.

Oracles: the column order the project specifies (written here), round trips
of the files against the in-memory result, and numpy computations on the
result's signals for every metric.
"""

from __future__ import annotations

import importlib.util
import json
import platform

import numpy as np
import pytest

import varipole
from varipole import OutputError
from varipole.export import columns, run_table, trajectory_table, write_run
from varipole.scenarios import from_dict
from varipole.simulation import simulate

#: Metrics in summary.json against numpy on the signals (relative).
METRIC_RTOL = 1e-14

COMMON = ["t", "x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2"]
EXPECTED_COLUMNS = {
    "kinematic": COMMON + ["u1", "u2"],
    "dynamic": COMMON + ["a", "w1", "u2bar", "tau_r", "tau_l"],
}
#: The whole trajectory.csv header of a continuous run: signals, e and the desired motion, the law, the gains.
EXPECTED_HEADER = {
    "kinematic": COMMON + ["e", "theta_d", "v_d", "u1", "u2", "alpha_x1", "alpha_x2", "alpha_y1", "alpha_y2"],
    "dynamic": COMMON + ["e", "theta_d", "v_d", "a", "w1", "u2bar", "tau_r", "tau_l",
                         "alpha_x1", "alpha_x2", "alpha_x3", "alpha_y1", "alpha_y2", "alpha_y3"],
}
EXPECTED_PEAKS = {
    "kinematic": {"v", "omega", "u1", "u2"},
    "dynamic": {"v", "omega", "a", "w1", "u2bar", "tau_r", "tau_l"},
}
MODELS = ["kinematic", "dynamic"]
DURATION = 2.0


@pytest.fixture(scope="module", params=MODELS)
def run(request):
    model = request.param
    d = {"name": f"short-{model}", "description": "export test", "model": model, "duration": DURATION,
         "trajectory": {"x": "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "y": "-3e-4*t**3 + 9e-3*t**2"},
         "poles": {"x": ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
                   + (["-2 - 0.25*t"] if model == "dynamic" else [])},
         "initial": {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05},
         "metrics": {"times": [0.0, 0.5, 2.0], "settle_time": 1.0}}  # fmt: skip
    sc = from_dict(d)
    return d, sc, sc.simulate()


def _read_csv(path):
    header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def _distance(result):
    return np.hypot(result.signals["e1"], result.signals["e2"])


# --- trajectory.csv ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_columns_are_the_specified_order(model):
    assert list(columns(model)) == EXPECTED_COLUMNS[model]


def test_csv_header_is_the_specified_order(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    header, _ = _read_csv(tmp_path / "out" / "trajectory.csv")
    assert header == EXPECTED_HEADER[sc.model]
    assert list(run_table(sc, r)[0]) == header


def test_csv_values_round_trip(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    header, table = _read_csv(tmp_path / "out" / "trajectory.csv")
    assert table.shape == (r.t.size, len(header))
    np.testing.assert_array_equal(table[:, 0], r.t)
    for j, name in enumerate(header[1:], start=1):
        if name in r.signals:
            np.testing.assert_array_equal(table[:, j], r.signals[name], err_msg=name)


def test_csv_state_columns_are_the_simulated_state(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    header, table = _read_csv(tmp_path / "out" / "trajectory.csv")
    col = {name: table[:, j] for j, name in enumerate(header)}
    for i, name in enumerate(r.state_names):
        np.testing.assert_array_equal(col[name], r.y[:, i], err_msg=name)
    speed = r.c[:, 0] if sc.model == "kinematic" else r.y[:, 3]
    np.testing.assert_array_equal(col["v"], speed)


def test_csv_e1_is_x_minus_x_d_in_the_file(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    header, table = _read_csv(tmp_path / "out" / "trajectory.csv")
    col = {name: table[:, j] for j, name in enumerate(header)}
    np.testing.assert_array_equal(col["e1"], col["x"] - col["x_d"])
    np.testing.assert_array_equal(col["e2"], col["y"] - col["y_d"])


def test_csv_desired_path_is_the_trajectory(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    header, table = _read_csv(tmp_path / "out" / "trajectory.csv")
    t = table[:, 0]
    np.testing.assert_allclose(table[:, header.index("x_d")], 3.75e-4 * t**3 - 1.125e-2 * t**2 + 0.15 * t, atol=1e-15)
    np.testing.assert_allclose(table[:, header.index("y_d")], -3e-4 * t**3 + 9e-3 * t**2, atol=1e-15)


def test_trajectory_table_refuses_a_batch(run):
    _, sc, _ = run
    y0, c0 = sc.initial_state()
    batch = simulate(sc.plant(), sc.controller(), np.stack([y0, y0]), c0, duration=0.1, sample_dt=0.01)
    with pytest.raises(ValueError, match="one robot"):
        trajectory_table(batch, sc.model)


# --- summary.json -----------------------------------------------------------------------------

@pytest.fixture
def written(run, tmp_path):
    d, sc, r = run
    returned = write_run(tmp_path / "out", sc, r, backend="auto")
    data = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    return d, sc, r, returned, data


def test_summary_file_equals_returned_summary(written):
    *_, returned, data = written
    assert data == returned


def test_summary_names_scenario_and_model(written):
    d, sc, *_, data = written
    assert (data["scenario"], data["model"], data["description"]) == (d["name"], d["model"], d["description"])


def test_summary_error_metrics_match_signals(written):
    _, sc, r, _, data = written
    m = data["metrics"]
    dist = _distance(r)
    late = dist[r.t >= sc.settle_time - 1e-9]
    assert m["max_error"] == pytest.approx(dist.max(), rel=METRIC_RTOL)
    assert m["rms_error"] == pytest.approx(np.sqrt(np.mean(dist**2)), rel=METRIC_RTOL)
    assert m["after_window_start"] == 1.0
    assert m["max_error_after_window"] == pytest.approx(late.max(), rel=METRIC_RTOL)
    assert m["rms_error_after_window"] == pytest.approx(np.sqrt(np.mean(late**2)), rel=METRIC_RTOL)
    assert m["max_abs_e1"] == pytest.approx(np.abs(r.signals["e1"]).max(), rel=METRIC_RTOL)
    assert m["max_abs_e2"] == pytest.approx(np.abs(r.signals["e2"]).max(), rel=METRIC_RTOL)
    assert m["final_error"] == {"e1": r.signals["e1"][-1], "e2": r.signals["e2"][-1], "e": dist[-1]}


def test_summary_error_at_report_times(written):
    _, sc, r, _, data = written
    got = data["metrics"]["error_at"]
    assert [e["t"] for e in got] == [0.0, 0.5, 2.0]
    for e in got:
        k = int(np.argmin(np.abs(r.t - e["t"])))
        assert (e["e1"], e["e2"], e["e"]) == (r.signals["e1"][k], r.signals["e2"][k], _distance(r)[k])


def test_summary_peaks_match_signals(written):
    _, sc, r, _, data = written
    peaks = data["metrics"]["peaks"]
    assert set(peaks) == EXPECTED_PEAKS[sc.model]
    for k, v in peaks.items():
        assert v == np.abs(r.signals[k]).max(), k


def test_summary_parameters_record_the_scenario(written):
    d, sc, _, _, data = written
    p = data["parameters"]
    assert (p["duration"], p["dt"], p["sample_dt"]) == (DURATION, 1e-3, 1e-2)
    expected_initial = dict(d["initial"], **({"a": 0.0, "omega": 0.0} if sc.model == "dynamic" else {}))
    assert p["initial"] == expected_initial
    assert p["robot"] == {"mass": 10.0, "inertia": 0.5, "com_offset": 0.05, "wheel_radius": 0.05, "half_track": 0.2}
    assert p["scenario_table"] == d


def test_summary_records_versions_and_run(written):
    _, _, r, _, data = written
    assert data["versions"]["varipole"] == varipole.__version__
    assert data["versions"]["numpy"] == np.__version__
    assert data["versions"]["python"] == platform.python_version()
    assert data["run"]["method"] == "rk4" and data["run"]["backend_requested"] == "auto"
    from varipole import _cbackend

    ran = "c" if _cbackend.load() is not None else ("numba" if importlib.util.find_spec("numba") else "numpy")
    assert data["run"]["backend"] == r.info["backend"] == ran
    assert data["run"]["samples"] == r.t.size == int(round(DURATION / 0.01)) + 1
    assert data["run"]["n_rhs"] == r.n_rhs


# --- atomic writes ------------------------------------------------------------------------------

class Boom(RuntimeError):
    pass


def _failing_figures(folder):
    (folder / "half.png").write_bytes(b"\x89PNG")
    raise Boom("figure failed")


def test_failed_figures_leave_no_target_and_no_temp(run, tmp_path):
    _, sc, r = run
    out = tmp_path / "out"
    with pytest.raises(Boom):
        write_run(out, sc, r, figures=_failing_figures)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_failed_figures_keep_old_content(run, tmp_path):
    _, sc, r = run
    out = tmp_path / "out"
    write_run(out, sc, r, figures=lambda folder: (folder / "old.png").write_bytes(b"previous run"))
    before = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(Boom):
        write_run(out, sc, r, figures=_failing_figures)
    assert {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_successful_write_replaces_the_folder_whole(run, tmp_path):
    _, sc, r = run
    out = tmp_path / "out"
    write_run(out, sc, r, figures=lambda folder: (folder / "old.png").write_bytes(b"previous run"))

    def figures(folder):
        (folder / "fig.png").write_bytes(b"\x89PNG")

    write_run(out, sc, r, figures=figures)
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        ".varipole-output.json", "figures", "figures/fig.png", "summary.json", "trajectory.csv"]  # fmt: skip
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_write_without_figures_creates_no_figures_folder(run, tmp_path):
    _, sc, r = run
    write_run(tmp_path / "out", sc, r)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".varipole-output.json", "summary.json",
                                                                     "trajectory.csv"]  # fmt: skip


def test_write_creates_missing_parents(run, tmp_path):
    _, sc, r = run
    out = tmp_path / "a" / "b" / "out"
    write_run(out, sc, r)
    assert (out / "trajectory.csv").is_file()


def test_target_that_is_a_file_is_refused_and_kept(run, tmp_path):
    _, sc, r = run
    out = tmp_path / "out"
    out.write_text("not a folder", encoding="utf-8")
    with pytest.raises(OutputError, match="is not a folder"):
        write_run(out, sc, r)
    assert out.read_text(encoding="utf-8") == "not a folder"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
