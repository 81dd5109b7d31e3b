"""Tests of varipole.compare and the ``varipole compare`` command.

Oracles, none of them numbers produced by the package:

* the metrics on hand-made signals: ``e0 e^{-t}`` falls below 1 cm at
  ``t = ln(100 e0)``; a constant distance has that RMS and peak; ``|A sin|``
  over whole periods has RMS ``A/√2``; a constant input ``u`` has effort
  ``u·u`` per second; a zero-order hold of ``u_k`` over periods ``T`` has
  effort ``Σ u_k² T / (K T)``;
* the conditions by construction: the nominal start is the paper's, 0.1 m
  behind and 0.1 m left of the desired start (distance ``√0.02`` m); the
  large error starts 1 m away; under the limits condition the applied
  torques never exceed the README's 0.2 N m and wheel speeds 8 rad/s;
* the command line's contract: the files it must write, exit 0 / 2, one
  line on stderr naming the option.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from varipole._errors import ScenarioError
from varipole.cli import main
from varipole.compare import (
    CONDITIONS,
    CSV_COLUMNS,
    SETTLE_TOLERANCE,
    SUITE_TRAJECTORIES,
    SuiteTrajectory,
    csv_text,
    effort,
    error_after,
    markdown,
    peak_effort,
    run_suite,
    select,
    settle_time,
)
from varipole.compare.suite import paper_poles
from varipole.scenarios import load

DATA = Path(__file__).parent / "scenarios"
#: The README's limits of the `limits` condition for the default robot on the paper's S-curve.
TORQUE_LIMIT = 0.2
WHEEL_SPEED_LIMIT = 8.0
#: The default robot's wheel radius and half track.
WHEEL_RADIUS, HALF_TRACK = 0.05, 0.2
#: Floating-point slack of sums over ~1e4 samples.
SUM_RTOL = 1e-12
CLI_TIMEOUT = 300


# --- metrics -------------------------------------------------------------------------------------


@pytest.mark.parametrize("e0", [0.05, 0.5, 2.0])
def test_settle_time_of_an_exponential_is_ln_100_e0(e0):
    dt = 1e-3
    t = np.arange(0.0, 12.0 + dt / 2, dt)
    crossing = math.log(e0 / SETTLE_TOLERANCE)  # e0 e^{-t} = 0.01
    got = settle_time(t, e0 * np.exp(-t))
    assert crossing <= got <= crossing + dt


def test_settle_time_is_after_the_last_excursion():
    t = np.arange(0.0, 4.0, 0.5)  # 0, 0.5, ..., 3.5
    d = np.array([0.02, 0.005, 0.005, 0.02, 0.003, 0.002, 0.001, 0.001])
    assert settle_time(t, d) == 2.0


def test_settle_time_is_the_first_sample_when_always_within():
    assert settle_time([1.0, 2.0, 3.0], [0.001, 0.002, 0.003]) == 1.0


@pytest.mark.parametrize("d", [[0.001, 0.001, 0.02], [0.001, 0.001, np.nan]])
def test_settle_time_is_inf_when_the_end_is_outside(d):
    assert settle_time([0.0, 1.0, 2.0], d) == math.inf


def test_error_after_of_a_constant_tail():
    t = np.linspace(0.0, 10.0, 1001)
    d = np.where(t < 4.0, 1.0, 0.003)
    rms, peak = error_after(t, d, 4.0)
    assert rms == pytest.approx(0.003, rel=SUM_RTOL)
    assert peak == 0.003


def test_error_after_of_a_rectified_sine_over_whole_periods():
    amplitude, n = 0.004, 4000
    t = np.arange(n) * (2 * np.pi / n) * 3  # three periods, endpoint excluded
    rms, peak = error_after(t, amplitude * np.abs(np.sin(t)), 0.0)
    assert rms == pytest.approx(amplitude / math.sqrt(2), rel=1e-12)
    assert peak == pytest.approx(amplitude, rel=1e-6)


def test_error_after_refuses_a_start_after_the_run():
    with pytest.raises(ScenarioError, match="`start`"):
        error_after([0.0, 1.0], [0.1, 0.1], 2.0)


def test_effort_of_a_constant_input_is_its_square_per_second():
    t = np.sort(np.random.default_rng(3).uniform(0.0, 7.0, 500))  # any grid
    u = np.tile([0.3, -0.4], (t.size, 1))
    assert effort(t, u) == pytest.approx(0.25, rel=SUM_RTOL)
    assert peak_effort(u) == pytest.approx(0.25, rel=SUM_RTOL)


def test_effort_of_a_zero_order_hold_is_exact():
    period, per, held = 0.02, 4, np.array([[0.1, 0.0], [0.2, -1.0], [0.0, 0.5], [-0.3, 0.3]])
    t = np.arange(held.shape[0] * per + 1) * (period / per)
    u = np.vstack([np.repeat(held, per, axis=0), held[-1:]])  # the last sample ends the run
    exact = np.sum(held**2) * period / (held.shape[0] * period)
    assert effort(t, u) == pytest.approx(exact, rel=SUM_RTOL)
    assert peak_effort(u) == pytest.approx(1.04, rel=SUM_RTOL)


# --- suite data ----------------------------------------------------------------------------------


def test_paper_poles_are_the_papers_for_a_20_s_run_and_stretched_otherwise():
    assert paper_poles("kinematic", 20.0) == ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
    assert paper_poles("dynamic", 40.0)[2] == "-2 - 0.125*t"


def test_the_nominal_paper_start_is_the_papers_initial_state():
    paper = next(t for t in SUITE_TRAJECTORIES if t.name == "paper-s")
    assert paper.initial_state("dynamic") == pytest.approx(
        {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05, "a": 0.0, "omega": 0.0}, abs=1e-15
    )


def test_a_scenario_file_gives_trajectory_duration_initial_state_and_robot():
    traj = SuiteTrajectory.from_scenario(load(DATA / "circle-dynamic.toml"), "circle-dynamic.toml")
    assert (traj.name, traj.duration, dict(traj.trajectory)) == ("circle-dynamic", 10.0,
                                                                  {"x": "cos(0.2*t)", "y": "sin(0.2*t)"})  # fmt: skip
    assert traj.initial_state("dynamic") == {"x": 1.05, "y": -0.05, "theta": 1.4, "v": 0.15, "a": 0.01, "omega": 0.1}
    assert traj.initial_state("kinematic") == {"x": 1.05, "y": -0.05, "theta": 1.4, "v": 0.15}
    table = traj.table("dynamic")
    assert table["robot"]["mass"] == 4.0 and table["robot"]["half_track"] == 0.12
    assert table["poles"]["x"] == paper_poles("dynamic", 10.0)


@pytest.mark.parametrize("names, pattern", [(["nope"], "`--x`: must name some of a, b; got 'nope'"),
                                            ([], "`--x`: must name at least one")])  # fmt: skip
def test_select_names_the_option(names, pattern):
    with pytest.raises(ScenarioError, match=pattern):
        select(names, ["a", "b"], "--x")


def test_select_keeps_the_available_order():
    assert select(["b", "a"], ["a", "b", "c"], "--x") == ("a", "b")


# --- a small suite ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    conditions = [c for c in CONDITIONS if c.name in ("ideal", "limits", "large-error")]
    return run_suite(trajectories=SUITE_TRAJECTORIES[:1], conditions=conditions, quick=True,
                     controllers=("variable-poles", "kanayama", "fierro-lewis"), jobs=1)  # fmt: skip


def test_the_small_suite_runs_every_combination(small):
    keys = {(r.model, r.condition, r.label) for r in small.runs}
    expected = {(m, c, lab) for c in ("ideal", "limits", "large-error")
                for m, lab in (("kinematic", "variable-poles"), ("kinematic", "kanayama/initial"),
                               ("dynamic", "variable-poles"), ("dynamic", "fierro-lewis/initial"))}  # fmt: skip
    assert keys == expected and len(small.runs) == len(expected)
    assert all(r.status == "ok" for r in small.runs)


def test_runs_start_at_the_conditions_initial_error(small):
    for r in small.runs:
        assert r.distance[0] == pytest.approx(1.0 if r.condition == "large-error" else math.sqrt(0.02), rel=1e-12)


def test_limits_bind_and_hold(small):
    for r in (r for r in small.runs if r.condition == "limits"):
        assert r.saturated_fraction > 0 and r.peak_limit_ratio > 1
        assert r.peak_v <= WHEEL_RADIUS * WHEEL_SPEED_LIMIT * (1 + 1e-12) if r.model == "kinematic" else True
        if r.model == "dynamic":
            assert max(r.peak_tau_r, r.peak_tau_l) <= TORQUE_LIMIT * (1 + 1e-12)
    for r in (r for r in small.runs if r.condition != "limits"):
        assert r.saturated_fraction == 0


def test_peaks_are_those_of_the_models_inputs(small):
    for r in small.runs:
        has = [math.isfinite(x) for x in (r.peak_v, r.peak_omega, r.peak_tau_r, r.peak_tau_l)]
        assert has == ([True, True, False, False] if r.model == "kinematic" else [False, False, True, True])


def test_compute_times_are_measured(small):
    for r in small.runs:
        assert 0 < r.step_us_median <= r.step_us_p99
        assert r.control_rate == (None if r.condition == "ideal" else 50.0)


def test_csv_has_the_documented_columns_and_one_row_per_run(small):
    rows = list(csv.reader(csv_text(small.runs).splitlines()))
    assert tuple(rows[0]) == CSV_COLUMNS
    for name in ("settle_time", "rms_after", "peak_after", "effort", "peak_effort", "peak_v", "peak_omega",
                 "peak_tau_r", "peak_tau_l", "saturated_fraction", "step_us_median", "step_us_p99"):  # fmt: skip
        assert name in rows[0]
    assert len(rows) == 1 + len(small.runs)
    i = rows[0].index("label")
    assert {row[i] for row in rows[1:]} == {r.label for r in small.runs}


def test_markdown_has_the_headline_tables_and_every_run(small):
    text = markdown(small)
    header = "| model | controller | ideal | limits | large-error |"
    assert text.count(header) >= 6
    for label in ("variable-poles", "kanayama/initial", "fierro-lewis/initial"):
        assert f"| {label} |" in text
    assert "## Every run" in text
    assert len([ln for ln in text.split("## Every run")[1].splitlines() if ln.startswith("| paper-s ")]) == 12


# --- the command line ----------------------------------------------------------------------------


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "varipole", "compare", *map(str, args)], check=False,
                          capture_output=True, text=True, timeout=CLI_TIMEOUT, cwd=cwd)  # fmt: skip


def _lines(text):
    return [line for line in text.splitlines() if line.strip()]


@pytest.mark.slow
def test_compare_quick_writes_the_tables_and_figures(tmp_path):
    out = tmp_path / "cmp"
    proc = _cli("--quick", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [".varipole-output.json", "compare.csv", "compare.json",
                                                     "compare.md", "figures"]  # fmt: skip
    names = sorted(p.name for p in (out / "figures").iterdir())
    assert names == sorted(f"{s}.{f}" for s in ("envelopes-dynamic", "envelopes-kinematic", "tradeoff")
                           for f in ("png", "svg"))  # fmt: skip
    with open(out / "compare.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["trajectory"] for r in rows} == {t.name for t in SUITE_TRAJECTORIES}
    assert {r["condition"] for r in rows} == {c.name for c in CONDITIONS}
    assert len(rows) == len(SUITE_TRAJECTORIES) * len(CONDITIONS) * 2 * 4  # 4 controllers per model, rule initial
    settings = json.loads((out / "compare.json").read_text())
    assert settings["seed"] == 2026 and settings["quick"] is True
    assert "written to" in proc.stdout


def test_compare_runs_a_scenario_file_through_every_condition(tmp_path):
    out = tmp_path / "hidden"
    proc = _cli("--quick", "--trajectory", DATA / "circle-dynamic.toml", "--trajectories", "circle-dynamic",
                "--controllers", "variable-poles,ltv-lqr", "--no-plots", "--out", out)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    with open(out / "compare.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["model"], r["condition"], r["label"]) for r in rows} == {
        (m, c.name, lab) for m in ("kinematic", "dynamic") for c in CONDITIONS
        for lab in ("variable-poles", "ltv-lqr/initial")}  # fmt: skip
    assert {r["trajectory"] for r in rows} == {"circle-dynamic"} and {r["status"] for r in rows} == {"ok"}
    (hidden,) = json.loads((out / "compare.json").read_text())["trajectories"]
    assert hidden["initial"]["theta"] == 1.4 and hidden["robot"]["mass"] == 4.0


@pytest.mark.parametrize(
    "args, option",
    [
        (["--conditions", "ideal,bogus"], "--conditions"),
        (["--trajectories", "nowhere"], "--trajectories"),
        (["--trajectories", ","], "--trajectories"),
        (["--controllers", "pid"], "--controllers"),
        (["--rules", "median"], "--rules"),
        (["--model", "both2"], "--model"),
        (["--jobs", "0"], "--jobs"),
        (["--jobs", "two"], "--jobs"),
        (["--seed", "-1"], "--seed"),
        (["--trajectory", str(DATA / "bad-key.toml")], "initial.speed"),
        (["--trajectory", "missing.toml"], "scenario"),
    ],
)
def test_compare_bad_options_exit_2_with_one_line(args, option, tmp_path, capsys):
    assert main(["compare", "--out", str(tmp_path / "x"), *args]) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and option in err[0], err
    assert not (tmp_path / "x").exists()


def test_compare_refuses_an_output_path_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("")
    assert main(["compare", "--out", str(target)]) == 2
    assert "`--out`" in capsys.readouterr().err


# --- conditions ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_bases():
    from varipole.scenarios import from_dict

    paper = SUITE_TRAJECTORIES[0]
    return paper, {m: from_dict(paper.table(m)) for m in ("kinematic", "dynamic")}


def test_limits_of_the_paper_s_curve_are_the_documented_ones(paper_bases):
    from varipole.compare.suite import suite_limits

    _, bases = paper_bases
    assert suite_limits(bases["dynamic"]) == {"wheel_torque": TORQUE_LIMIT, "wheel_speed": WHEEL_SPEED_LIMIT,
                                              "linear_acceleration": 0.5, "angular_acceleration": 3.0}  # fmt: skip
    assert "wheel_torque" not in suite_limits(bases["kinematic"])


def test_dynamic_mismatch_makes_the_plant_20_percent_heavier(paper_bases):
    paper, bases = paper_bases
    sc = next(c for c in CONDITIONS if c.name == "mismatch").apply(paper, bases["dynamic"])
    believed, real = sc.robot, sc.plant_robot
    assert (real.mass, real.inertia, real.com_offset) == pytest.approx((12.0, 0.6, 0.06), rel=1e-15)
    assert (real.wheel_radius, real.half_track) == (believed.wheel_radius, believed.half_track)
    assert sc.plant().params == real


def test_kinematic_mismatch_moves_the_robot_at_1_2_times_the_command(paper_bases):
    from varipole.compare.suite import _plant

    paper, bases = paper_bases
    plant = _plant(next(c for c in CONDITIONS if c.name == "mismatch").apply(paper, bases["kinematic"]))
    theta, v, w = 0.7, 0.15, -0.4
    assert plant.rhs(np.array([1.0, 2.0, theta]), np.array([v, w])) == pytest.approx(
        [1.2 * v * math.cos(theta), 1.2 * v * math.sin(theta), 1.2 * w], rel=1e-15
    )


def test_noise_condition_records_its_seed(paper_bases):
    paper, bases = paper_bases
    sc = next(c for c in CONDITIONS if c.name == "noise").apply(paper, bases["dynamic"], seed=11)
    assert (sc.sensors.seed, sc.sensors.x, sc.sensors.theta, sc.sensors.v) == (11, 0.002, 0.005, 0.005)
    assert sc.control.rate == 50.0


@pytest.mark.parametrize("kw, key", [({"controllers": ["pid"]}, "`controllers`"), ({"rules": ["median"]}, "`rules`"),
                                     ({"models": ["wheeled"]}, "`models`"), ({"jobs": 0}, "`jobs`"),
                                     ({"seed": -2}, "`seed`")])  # fmt: skip
def test_run_suite_rejects_bad_arguments_naming_them(kw, key):
    with pytest.raises(ScenarioError, match=key):
        run_suite(trajectories=SUITE_TRAJECTORIES[:1], conditions=CONDITIONS[:1], **kw)
