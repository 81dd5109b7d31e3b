"""Resources and numeric ranges (issue 10): nothing large is allocated before the input is validated.

Oracles: the exit status and the exact number of stderr lines of the CLI,
the key named in the message, that no output folder appears, the process's
peak memory (``resource.getrusage``) staying far below the refused estimate,
and hand-computed step counts and byte figures.
"""

from __future__ import annotations

import copy
import re
import resource
import tomllib
from pathlib import Path

import numpy as np
import pytest

from varipole import ResourceError, ScenarioError, SingularityError
from varipole import _memory, simulation
from varipole._numbers import MAX_MAGNITUDE, byte_size
from varipole.cli import main
from varipole.models import PARAM_RANGES, RobotParams
from varipole.scenarios import MAX_CHECK_POINTS, _check_grid, builtin, builtin_names, from_dict
from varipole.simulation import MAX_STEPS, estimate_run, sample_grid, simulate
from varipole.spectral import check_stability, gains
from varipole.trajectories import MAX_TIME_SCALE, WaypointTrajectory

GIB = 2**30


def _write(tmp_path: Path, data: dict, name: str = "probe.toml") -> Path:
    """``data`` as a TOML file (flat tables of numbers, strings and lists only)."""

    def value(v):
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    top = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [f"\n[{k}]\n" + "\n".join(f"{kk} = {value(vv)}" for kk, vv in v.items())
              for k, v in data.items() if isinstance(v, dict)]  # fmt: skip
    path = tmp_path / name
    path.write_text("\n".join(top) + "\n" + "\n".join(tables) + "\n", encoding="utf-8")
    return path


def _run_refused(tmp_path, capsys, data, *args):
    """Run the CLI on ``data``; return its one stderr line, after checking exit 2 and that nothing was written."""
    out = tmp_path / "out"
    rc = main(["run", str(_write(tmp_path, data)), "--out", str(out), "--no-plots", *args])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert rc == 2 and len(err) == 1 and not out.exists(), (rc, err)
    return err[0]


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kB on Linux


@pytest.fixture
def paper() -> dict:
    return copy.deepcopy(tomllib.loads((Path(simulation.__file__).parent / "builtin_scenarios"
                                        / "paper-kinematic.toml").read_text(encoding="utf-8")))  # fmt: skip


# --- item 9: the time grid -----------------------------------------------------------------------

@pytest.mark.parametrize("key, value, named", [
    ("duration", 1e308, "duration"), ("dt", 5e-324, "dt"), ("dt", 1e-300, "dt"), ("duration", 1e9, "duration"),
])  # fmt: skip
def test_time_grid_overflow_is_refused_naming_the_key(tmp_path, capsys, paper, key, value, named):
    paper[key] = value
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith(f"varipole: error: `{named}`: ") and str(MAX_STEPS) in line


def test_step_count_is_bounded_at_max_steps():
    assert sample_grid(MAX_STEPS * 1e-3, 1e-3, 1e-3) == (MAX_STEPS, 1)
    with pytest.raises(ScenarioError, match=r"^`dt`: .* 2\.15e\+09 steps; at most 2147483648 steps per run"):
        sample_grid((MAX_STEPS + 10) * 1e-3, 1e-3, 1e-2)


# --- item 6: memory, before allocating -----------------------------------------------------------

def test_check_grid_is_capped_whatever_the_duration():
    assert _check_grid(1e9).size == MAX_CHECK_POINTS
    assert _check_grid(20.0).size == 401 and _check_grid(1.0).size == 201


def test_invalid_key_of_a_long_run_is_reported_without_a_large_allocation(tmp_path, capsys, paper):
    paper["duration"] = 1e6  # 1e9 steps: allowed by the step bound; the check grid stays capped
    paper["trajectory"]["x"] = "t +"
    before = _peak_rss_bytes()
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith("varipole: error: `trajectory.x`: ")
    assert _peak_rss_bytes() - before < 200 * 2**20


def test_cheap_keys_are_checked_before_the_trajectory_is_evaluated(paper):
    paper["trajectory"]["x"] = "1/(t - 5)"  # not finite on the check grid: found only when evaluated
    paper["initial"]["bogus"] = 1.0
    with pytest.raises(ScenarioError, match=r"^`initial\.bogus`: unknown key"):
        from_dict(paper)


def test_run_over_max_memory_is_refused_with_the_estimate(tmp_path, capsys, paper):
    paper["duration"], paper["sample_dt"] = 1e5, 1e-3  # 1e8 samples
    line = _run_refused(tmp_path, capsys, paper, "--max-memory", "2GiB")
    assert line.startswith("varipole: error: `sample_dt`: the run needs 1e+08 steps, 100000001 samples x 1 robot, about ")
    assert "more than the 2 GiB allowed" in line


def test_run_over_available_memory_is_refused(tmp_path, capsys, paper, monkeypatch):
    monkeypatch.setattr(_memory, "available_memory", lambda: 2**20)  # the paper's run needs about 2.3 MiB
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith("varipole: error: `") and "more than the 1 MiB of memory available now" in line


@pytest.mark.parametrize("text", ["lots", "-1GB", "0", "nan"])
def test_bad_max_memory_is_refused(tmp_path, capsys, paper, text):
    line = _run_refused(tmp_path, capsys, paper, f"--max-memory={text}")
    assert line.startswith("varipole: error: `--max-memory`: must be a size")


def test_byte_size_units():
    assert byte_size("2GiB", "m") == 2 * GIB and byte_size("500 MB", "m") == 500 * 10**6
    assert byte_size("1.5e9", "m") == 1_500_000_000 and byte_size(4096, "m") == 4096


def test_api_tiny_dt_raises_resource_error_before_allocating():
    sc = builtin("paper-kinematic")
    y0, c0 = sc.initial_state()
    before = _peak_rss_bytes()
    with pytest.raises(ResourceError, match=r"^`dt`: the run needs 1e\+09 steps, 101 samples x 1 robot, about 8\.") as info:
        simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, dt=1e-9, sample_dt=0.01, max_memory="2GiB")
    assert isinstance(info.value, MemoryError) and info.value.field == "dt"
    assert _peak_rss_bytes() - before < 100 * 2**20


def test_api_million_robot_batch_raises_resource_error(monkeypatch):
    monkeypatch.setattr(_memory, "available_memory", lambda: 16 * GIB)
    sc = builtin("paper-kinematic")
    y0 = np.zeros((10**6, 3))
    with pytest.raises(ResourceError, match=r"^`sample_dt`: .* x 1000000 robots, about 3\d\d GiB, more than the 16 GiB "
                       r"of memory available now: .*simulate fewer robots at once\.$"):  # fmt: skip
        simulate(sc.plant(), sc.controller(), y0, [0.05], duration=20.0, sample_dt=0.01)


def test_estimate_counts_output_samples_robots_and_reference_chunks():
    one = estimate_run(steps=20000, stride=10, robots=1, n_state=4, n_input=2, sampled=False)
    many = estimate_run(steps=20000, stride=10, robots=1000, n_state=4, n_input=2, sampled=False)
    assert one.samples == 2001 and many.nbytes - one.nbytes == 2001 * 999 * 8 * (4 + 2 + simulation.REF_WIDTH)
    wide = estimate_run(steps=10**9, stride=10**7, robots=1, n_state=4, n_input=2, sampled=False)
    assert wide.key == "dt" and wide.nbytes > 3 * 8 * 2 * 10**7 * simulation.REF_WIDTH


@pytest.mark.slow
def test_estimate_covers_the_measured_peak():
    sc = builtin("paper-dynamic")
    y0, c0 = sc.initial_state()
    steps, stride = sample_grid(200.0, 1e-3, 1e-3)
    size = estimate_run(steps=steps, stride=stride, robots=1, n_state=6, n_input=2, sampled=False)
    import tracemalloc

    simulate(sc.plant(), sc.controller(), y0, c0, duration=0.1, dt=1e-3, sample_dt=1e-3)  # compiles, untraced
    tracemalloc.start()
    simulate(sc.plant(), sc.controller(), y0, c0, duration=200.0, dt=1e-3, sample_dt=1e-3)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert 0.5 * size.nbytes < peak < size.nbytes


def test_long_run_prints_one_note_with_its_size(tmp_path, capsys, paper, monkeypatch):
    paper["duration"] = 1e5  # 1e8 steps
    called = []
    monkeypatch.setattr(simulation, "simulate", lambda *a, **k: called.append(k) or (_ for _ in ()).throw(
        ResourceError("sample_dt", "stop here")))  # fmt: skip
    rc = main(["run", str(_write(tmp_path, paper)), "--out", str(tmp_path / "out"), "--no-plots"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(err) == 2 and called
    assert err[0].startswith("varipole: note: a long run, 1e+08 steps, 10000001 samples x 1 robot, about ")


def test_mujoco_run_over_max_memory_is_refused():
    pytest.importorskip("mujoco")
    from varipole.mujoco_plant import simulate_mujoco

    with pytest.raises(ResourceError, match=r"^`[a-z_.]+`: the run needs .* more than the 1 MiB allowed"):
        simulate_mujoco(builtin("paper-dynamic-mujoco"), max_memory="1MiB")


# --- item 13: physical ranges --------------------------------------------------------------------

@pytest.mark.parametrize("field", list(PARAM_RANGES))
def test_robot_parameters_outside_their_range_are_refused(field):
    low, high, unit = PARAM_RANGES[field]
    with pytest.raises(ScenarioError, match=rf"^`robot\.{field}`: must be <= {high:g}{re.escape(unit)}; got"):
        RobotParams(**{field: high * 1.5})
    if low > 0:
        with pytest.raises(ScenarioError, match=rf"^`robot\.{field}`: must be >= {low:g}{re.escape(unit)}; got"):
            RobotParams(**{field: low / 2})


def test_every_builtin_robot_lies_in_the_ranges():
    for name in builtin_names():
        sc = builtin(name)
        for robot in (sc.robot, sc.plant_robot):
            for field, (low, high, _) in PARAM_RANGES.items():
                assert low <= getattr(robot, field) <= high, (name, field)


def test_mujoco_tiny_mass_is_refused_in_one_line(tmp_path, capsys):
    data = tomllib.loads((Path(simulation.__file__).parent / "builtin_scenarios" / "paper-dynamic-mujoco.toml")
                         .read_text(encoding="utf-8"))  # fmt: skip
    data["robot"]["mass"] = 1e-299
    line = _run_refused(tmp_path, capsys, data)
    assert line == "varipole: error: `robot.mass`: must be >= 0.001 kg; got 1e-299."


def test_body_details_outside_their_range_are_refused():
    pytest.importorskip("mujoco")
    from varipole.mujoco_plant import BodyDetails

    with pytest.raises(ScenarioError, match=r"^`details\.wheel_mass_ratio`: must be <= 1; got 50\.0"):
        BodyDetails(wheel_mass_ratio=50.0)


def test_waypoint_time_scale_is_bounded(tmp_path, capsys, paper):
    paper["trajectory"] = {"type": "waypoints", "points": [[0, 0, 0], [10, 1, 1], [20, 2, 0]], "max_speed": 1e-300}
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith("varipole: error: `trajectory.max_speed`: would slow the waypoint times down 2.21e+299 "
                           f"times; at most {MAX_TIME_SCALE:g}")  # fmt: skip


def test_waypoint_time_scale_at_the_bound_is_accepted():
    traj = WaypointTrajectory([0.0, 1.0], [[0.0, 0.0], [1.0, 0.0]], max_speed=1.875 / 0.999e6)  # peak 15/8 m/s
    assert traj.time_scale == pytest.approx(0.999e6, rel=1e-6)


# --- item 8: magnitudes, and a summary that cannot crash -----------------------------------------

def test_huge_trajectory_is_refused_naming_the_key(tmp_path, capsys, paper):
    paper["trajectory"]["x"] = "1e200*t**3"
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith("varipole: error: `trajectory.x`: the trajectory or one of its first 2 derivatives is ")
    assert f"more than {MAX_MAGNITUDE:g}" in line


def test_huge_noise_level_is_refused(tmp_path, capsys, paper):
    paper["sensors"] = {"x": 1e300, "seed": 1}
    assert _run_refused(tmp_path, capsys, paper) == "varipole: error: `sensors.x`: must be <= 1e+100; got 1e+300."


def test_huge_waypoints_are_refused(tmp_path, capsys, paper):
    paper["trajectory"] = {"type": "waypoints", "points": [[0, -1e300, 0], [10, 1e300, 1], [20, 2, 0]]}
    line = _run_refused(tmp_path, capsys, paper)
    assert line.startswith("varipole: error: `trajectory.points[0]`: must be [t, x, y] of magnitude <= 1e+100")


def test_summary_prints_nan_for_a_non_finite_metric(tmp_path, capsys, monkeypatch):
    from varipole import export

    real_summary = export.summary

    def with_nan(*args, **kwargs):
        data = real_summary(*args, **kwargs)
        data["metrics"]["max_error"] = None  # what a non-finite metric becomes in summary.json
        data["metrics"]["peaks"]["v"] = None
        return data

    monkeypatch.setattr(export, "summary", with_nan)
    out = tmp_path / "out"
    assert main(["run", "paper-kinematic", "--out", str(out), "--no-plots"]) == 0
    stdout = capsys.readouterr().out
    assert "max |e| (m)          nan" in stdout and "peaks                v nan, " in stdout
    assert (out / "summary.json").exists()


# --- item 20: gains --at and --horizon -----------------------------------------------------------

def _gains(capsys, *args):
    rc = main(["gains", "paper-kinematic", *args])
    captured = capsys.readouterr()
    return rc, [line for line in captured.err.splitlines() if line.strip()], captured.out


@pytest.mark.parametrize("at", ["-1", "-1e300", "-0.5"])
def test_gains_negative_time_is_refused_in_one_line(capsys, at):
    rc, err, out = _gains(capsys, "--at", "1", at)
    assert rc == 2 and err == [f"varipole: error: `--at`: times must be finite and >= 0; got {float(at)!r}."] and out == ""


def test_gains_overflow_is_reported_naming_the_time(capsys):
    rc, err, out = _gains(capsys, "--at", "1e300")
    assert rc == 2 and len(err) == 1 and out == ""
    assert err[0].startswith("varipole: error: `poles.x`: the gains overflow (leave the floating-point range) at "
                             "t = 1e+300 s")  # fmt: skip


def test_overflowed_eigenvalues_are_not_called_repeated():
    poles = builtin("paper-dynamic").poles_x
    with pytest.raises(SingularityError):  # the plain API keeps its contract
        gains(poles, np.array([1e300]))
    with pytest.raises(ScenarioError, match=r"^`poles`: the gains overflow .* at t = 1e\+300 s"):
        gains(poles, np.array([0.0, 1e300]), finite=True)


def test_gains_long_horizon_of_stable_poles_is_stable(capsys):
    rc, err, out = _gains(capsys, "--horizon", "0", "1e300")
    assert rc == 0 and err == []
    assert out.count("stable on [0, 1e+300] s") == 2 and "NOT" not in out and "nan" not in out


def test_gains_horizon_where_eigenvalues_overflow_is_reported(capsys):
    rc, err, _ = _gains(capsys, "--horizon", "0", "1e308")
    assert rc == 2 and len(err) == 1 and err[0].startswith("varipole: error: `--horizon`: the PD-eigenvalues (or "
                                                           "their integral) overflow at t = ")  # fmt: skip


@pytest.mark.parametrize("horizon, message", [
    (["-1e300", "2"], "`--horizon`: must satisfy 0 <= T0 < T1, both finite; got -1e+300 2."),
    (["5", "5"], "`--horizon`: must satisfy 0 <= T0 < T1, both finite; got 5 5."),
    (["0", "inf"], "`--horizon`: must satisfy 0 <= T0 < T1, both finite; got 0 inf."),
])  # fmt: skip
def test_gains_bad_horizon_is_refused(capsys, horizon, message):
    rc, err, _ = _gains(capsys, "--horizon", *horizon)
    assert rc == 2 and err == [f"varipole: error: {message}"]


def test_check_stability_mean_of_a_long_horizon_is_finite():
    report = check_stability(builtin("paper-kinematic").poles_x, 0.0, 1e300)
    assert report.stable and np.all(np.isfinite(report.worst_window_mean))
    assert report.extended_mean == pytest.approx([-1.25e299, -1.25e299], rel=1e-3)  # mean of -(1 + t/4)
