"""Identification of m, d, I (varipole.identify) against the truth.

The oracle is the robot the data were generated with: drives are integrated
here, open loop, from METHOD §2's equations written out by hand (RK4 with
fine steps under torques held over each 20 ms sample, as a digital
controller applies them), independently of varipole's simulator; one test
runs the whole chain (plan, `varipole run`, `varipole identify`) and one the
MuJoCo body against its documented equivalent parameters.
"""

from __future__ import annotations

import csv
import math
import sys

import numpy as np
import pytest

from varipole import ScenarioError
from varipole.cli import main
from varipole.identify import CONDITION_TARGET, Drive, identify, noise_level, plan_excitation, read_drive, robot_toml
from varipole.identify._regression import lateral_speed, savgol_derivative
from varipole.models import RobotParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TRUTH = dict(m=12.0, I=0.62, d=0.07, r=0.05, b=0.2)
RATE = 50.0
DURATION = 30.0


def _rhs(state, tau_r, tau_l, m, I, d, r, b, drag=0.0, L=0.0):
    """METHOD §2, ``[v', ω'] = A + B τ``, plus an optional sliding contact's drag at ``L`` ahead of the axle."""
    x, y, th, v, w = state
    J = m * d * d + I
    speed = math.hypot(v, L * w) or 1.0
    dv = d * w * w + (tau_r + tau_l) / (m * r) - drag * v / speed
    dw = (-d * m * w * v + b * (tau_r - tau_l) / r) / J - drag * (m / J) * L * L * w / speed
    return np.array([v * math.cos(th), v * math.sin(th), w, dv, dw])


def torques(t):
    """An exciting torque pair: sums of sinusoids, N m."""
    s = 0.12 * np.sin(0.7 * t) + 0.06 * np.sin(1.9 * t + 0.4)
    dd = 0.05 * np.sin(0.5 * t) + 0.03 * np.sin(1.3 * t + 1.0)
    return (s + dd) / 2, (s - dd) / 2


def simulate(duration=DURATION, rate=RATE, sub=20, drag=0.0, L=0.0, torque=torques, **params):
    """Sampled speeds and the held torques of an open-loop drive, integrated by RK4 with ``sub`` steps per sample."""
    p = {**TRUTH, **params}
    n = int(round(duration * rate))
    t = np.arange(n + 1) / rate
    tr, tl = torque(t)
    state = np.array([0.0, 0.0, 0.0, 0.5, 0.0])
    out = np.empty((n + 1, 5))
    h = 1.0 / rate / sub
    for i in range(n + 1):
        out[i] = state
        for _ in range(sub):
            f = lambda s: _rhs(s, tr[i], tl[i], p["m"], p["I"], p["d"], p["r"], p["b"], drag, L)  # noqa: E731
            k1 = f(state)
            k2 = f(state + h / 2 * k1)
            k3 = f(state + h / 2 * k2)
            k4 = f(state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return t, out, tr, tl


@pytest.fixture(scope="module")
def clean():
    t, s, tr, tl = simulate()
    return Drive(t, s[:, 3], s[:, 4], tr, tl, pose=s[:, :3])


def noisy(drive, seed, fraction=0.01):
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return drive.with_noise(v=fraction * rms(drive.v), omega=fraction * rms(drive.omega), seed=seed)


def fit(drive, **kw):
    return identify(drive, wheel_radius=TRUTH["r"], half_track=TRUTH["b"], **kw)


# --- the differentiator and the noise estimate ------------------------------------------------


@pytest.mark.parametrize("window", [7, 31, 101])
def test_savgol_derivative_equals_scipys_coefficients(window):
    from scipy.signal import savgol_coeffs

    ours = savgol_derivative(window, 3, 0.02)
    np.testing.assert_allclose(ours, savgol_coeffs(window, 3, deriv=1, delta=0.02, use="dot"), rtol=0, atol=1e-9)


def test_savgol_derivative_is_exact_on_a_cubic():
    h = savgol_derivative(21, 3, 0.1)
    x = np.arange(-10, 11) * 0.1
    assert h @ (2 + 3 * x - x**2 + 0.5 * x**3) == pytest.approx(3.0, abs=1e-10)  # the slope at 0


def test_noise_level_estimates_white_noise_on_a_smooth_signal():
    t = np.linspace(0, 30, 1501)
    x = np.sin(0.5 * t) + 0.01 * np.random.default_rng(3).standard_normal(t.size)
    assert noise_level(x) == pytest.approx(0.01, rel=0.1)


# --- recovering the truth ------------------------------------------------------------------------


def test_recovers_the_parameters_of_a_noise_free_drive(clean):
    res = fit(clean)
    assert res.mass.value == pytest.approx(TRUTH["m"], rel=1e-3)
    assert res.com_offset.value == pytest.approx(TRUTH["d"], rel=1e-3)
    assert res.inertia.value == pytest.approx(TRUTH["I"], rel=1e-3)


def test_recovers_the_parameters_within_2_percent_under_1_percent_noise(clean):
    res = fit(noisy(clean, seed=11))
    for est, truth in zip(res.estimates, (TRUTH["m"], TRUTH["d"], TRUTH["I"])):
        assert est.value == pytest.approx(truth, rel=0.02)


def test_the_95_percent_intervals_cover_the_truth_on_most_seeds(clean):
    seeds = range(20)
    covered = {"mass": 0, "com_offset": 0, "inertia": 0}
    for seed in seeds:
        res = fit(noisy(clean, seed))
        for est, truth in zip(res.estimates, (TRUTH["m"], TRUTH["d"], TRUTH["I"])):
            covered[est.name] += est.covers(truth)
    # with a true coverage of 95 %, fewer than 16 of 20 has a probability of 0.3 %
    assert all(c >= 16 for c in covered.values()), covered


def test_intervals_are_not_vacuous(clean):
    res = fit(noisy(clean, seed=5))
    assert all(0 < e.std_error < 0.01 * abs(e.value) for e in res.estimates)


def test_the_wheel_geometry_is_taken_as_given(clean):
    res = fit(clean)
    assert (res.robot.wheel_radius, res.robot.half_track) == (TRUTH["r"], TRUTH["b"])


def test_a_wrong_half_track_is_flagged_by_the_consistency_test(clean):
    res = identify(clean, wheel_radius=TRUTH["r"], half_track=1.3 * TRUTH["b"])
    assert res.consistency[1] < 1e-3
    assert any("check wheel_radius and half_track" in w for w in res.warnings)


def test_contact_friction_is_fitted_where_the_paper_model_is_biased():
    t, s, tr, tl = simulate(drag=0.02, L=0.15)
    drive = Drive(t, s[:, 3], s[:, 4], tr, tl)
    with_drag = fit(drive, friction="contact")
    without = fit(drive, friction="none")
    for est, truth in zip(with_drag.estimates, (TRUTH["m"], TRUTH["d"], TRUTH["I"])):
        assert est.value == pytest.approx(truth, rel=1e-3)
    assert with_drag.contact_distance == pytest.approx(0.15)  # on the grid: 0.75 b
    assert with_drag.theta[4].value == pytest.approx(0.02, rel=1e-3)  # c_v, the drag's deceleration
    assert abs(without.mass.value / TRUTH["m"] - 1) > 0.005  # without it the drag leaks into the mass


def test_condition_number_is_that_of_the_unit_norm_regression(clean):
    res = fit(clean, friction="none")
    assert 1.0 <= res.condition_number < 20.0
    assert res.unseen == ()


def test_a_nearly_steady_circle_has_an_ill_conditioned_turning_equation():
    def circle(t):  # an almost constant torque difference: the turning rate settles, omega' ~ 0
        s = 0.02 * np.sin(0.7 * t)
        dd = 0.04 + 0.0002 * np.sin(0.3 * t)
        return (s + dd) / 2, (s - dd) / 2

    t, s, tr, tl = simulate(torque=circle)
    res = fit(noisy(Drive(t, s[:, 3], s[:, 4], tr, tl), seed=1), friction="none")
    assert res.condition_numbers[1] > CONDITION_TARGET > 2 > res.condition_numbers[0]
    assert res.condition_number == res.condition_numbers[1]
    assert res.verdict.startswith("adequately excited")


def test_a_short_noisy_drive_reports_what_it_cannot_see():
    t, s, tr, tl = simulate(duration=6.0)
    res = fit(noisy(Drive(t, s[:, 3], s[:, 4], tr, tl), seed=1, fraction=0.05))
    assert res.unseen and set(res.unseen) <= {"mass", "com_offset", "inertia"}
    assert "cannot see" in res.verdict and all(name in res.verdict for name in res.unseen)


# --- the data rules -----------------------------------------------------------------------------


def _arrays(drive):
    return dict(t=drive.t.copy(), v=drive.v.copy(), omega=drive.omega.copy(), tau_r=drive.tau_r.copy(),
                tau_l=drive.tau_l.copy())  # fmt: skip


def test_too_few_samples_are_refused(clean):
    a = {k: v[:50] for k, v in _arrays(clean).items()}
    with pytest.raises(ScenarioError, match=r"^`t`: the drive is too short: at least 100 samples"):
        Drive(**a)


def test_too_short_a_drive_is_refused(clean):
    a = {k: v[:200] for k, v in _arrays(clean).items()}  # 4 s
    with pytest.raises(ScenarioError, match=r"^`t`: the drive is too short: at least 5 s"):
        Drive(**a)


@pytest.mark.parametrize("column", ["t", "v", "omega", "tau_r", "tau_l"])
def test_non_finite_values_are_refused_naming_the_column_and_row(clean, column):
    a = _arrays(clean)
    a[column][37] = np.nan
    with pytest.raises(ScenarioError, match=rf"^`{column}`: must be finite; row 37"):
        Drive(**a)


def test_time_that_does_not_increase_is_refused(clean):
    a = _arrays(clean)
    a["t"][10] = a["t"][9]
    with pytest.raises(ScenarioError, match=r"^`t`: must increase strictly; row 10"):
        Drive(**a)


def test_unevenly_spaced_time_is_refused(clean):
    a = _arrays(clean)
    a["t"][10:] += 0.005
    with pytest.raises(ScenarioError, match=r"^`t`: must be evenly spaced"):
        Drive(**a)


def test_a_drive_that_does_not_turn_is_refused(clean):
    a = _arrays(clean)
    a["omega"][:] = 0.0
    with pytest.raises(ScenarioError, match=r"^`omega`: the drive does not turn enough"):
        fit(Drive(**a))


def test_equal_wheel_torques_are_refused(clean):
    a = _arrays(clean)
    a["tau_l"] = a["tau_r"].copy()
    with pytest.raises(ScenarioError, match=r"^`tau_r`: tau_r - tau_l never changes"):
        fit(Drive(**a))


def test_saturated_torques_are_flagged_and_excluded():
    limit = 0.12
    t, st, tr, tl = simulate(torque=lambda t: tuple(1.3 * x for x in torques(t)))  # what the wheels received
    # the recording holds the commands the actuator clipped: not the torques applied
    recorded = Drive(t, st[:, 3], st[:, 4], np.clip(tr, -limit, limit), np.clip(tl, -limit, limit))
    blind = fit(recorded)
    aware = fit(recorded, torque_limit=limit)
    assert aware.saturated > 0 and aware.excluded > 0
    assert aware.mass.value == pytest.approx(TRUTH["m"], rel=5e-3)
    assert abs(blind.mass.value / TRUTH["m"] - 1) > 3 * abs(aware.mass.value / TRUTH["m"] - 1)


def test_a_drive_mostly_at_the_torque_limit_is_refused(clean):
    with pytest.raises(ScenarioError, match=r"^`tau_r`: .* are at the torque limit"):
        fit(clean, torque_limit=0.003)


def test_lateral_speed_of_a_pose_that_crabs_sideways():
    t = np.linspace(0, 10, 501)
    theta = 0.3 + 0 * t
    x = -np.sin(theta) * 0.2 * t  # moving 0.2 m/s to the robot's left, no forward motion
    y = np.cos(theta) * 0.2 * t
    d = Drive(t, 0 * t, 0 * t, 0 * t, 0 * t, pose=np.stack([x, y, theta], -1))
    np.testing.assert_allclose(lateral_speed(d), 0.2, atol=1e-12)


def test_lateral_pose_without_a_pose_is_refused(clean):
    a = _arrays(clean)
    with pytest.raises(ScenarioError, match=r"^`lateral`: 'pose' needs the recorded pose"):
        fit(Drive(**a), lateral="pose")


# --- files and the command line --------------------------------------------------------------------


def _write_csv(path, drive, columns=("t", "v", "omega", "tau_r", "tau_l")):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in zip(*(getattr(drive, c) for c in columns)):
            w.writerow([repr(float(x)) for x in row])


def test_a_csv_reads_back_to_the_same_drive(tmp_path, clean):
    path = tmp_path / "drive.csv"
    _write_csv(path, clean)
    drive, known = read_drive(path)
    np.testing.assert_array_equal(drive.v, clean.v)
    assert known == {} and drive.torque_hold == "zoh"


def test_a_csv_with_jittered_time_is_resampled_and_still_identifies(tmp_path, clean):
    a = _arrays(clean)
    a["t"] = a["t"] + 0.002 * np.random.default_rng(4).uniform(-1, 1, a["t"].size)  # a logger's 10 % jitter
    path = tmp_path / "drive.csv"
    _write_csv(path, _Plain(a))
    drive, _ = read_drive(path)
    assert np.allclose(np.diff(drive.t), np.median(np.diff(a["t"])))
    assert drive.notes and "resampled at the median step" in drive.notes[0]
    res = fit(drive)
    assert res.mass.value == pytest.approx(TRUTH["m"], rel=0.02) and drive.notes[0] in res.warnings


def test_a_csv_with_a_dropout_is_refused_naming_the_row(tmp_path, clean):
    a = {k: np.delete(v, np.s_[300:310]) for k, v in _arrays(clean).items()}
    a["t"][:5] += 1e-4  # uneven, so a resampling would be tried
    path = tmp_path / "drive.csv"
    _write_csv(path, _Plain(a))
    with pytest.raises(ScenarioError, match=r"^`t`: has a gap of 0.22 s after row 299"):
        read_drive(path)


def test_a_csv_without_a_column_is_refused_naming_it(tmp_path, clean):
    path = tmp_path / "drive.csv"
    _write_csv(path, clean, columns=("t", "v", "omega", "tau_r"))
    with pytest.raises(ScenarioError, match=r"^`DATA`: .* has no column 'tau_l'"):
        read_drive(path)


def test_robot_toml_is_a_robot_table_a_scenario_accepts(clean):
    from varipole.scenarios import from_dict

    text = robot_toml(fit(clean))
    table = tomllib.loads(text)
    robot = RobotParams(**table["robot"])
    assert robot.mass == pytest.approx(TRUTH["m"], rel=1e-3)
    plan = plan_excitation(duration=20.0)
    assert from_dict(dict(plan.scenario, robot=table["robot"])).robot == robot


def test_cli_identifies_a_csv_and_writes_its_outputs(tmp_path, clean, capsys):
    path, out = tmp_path / "drive.csv", tmp_path / "out"
    _write_csv(path, noisy(clean, seed=2))
    code = main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--out", str(out)])
    assert code == 0
    assert {p.name for p in out.iterdir()} >= {"robot.toml", "identify.json", "accelerations.csv", "figures"}
    acc = np.loadtxt(out / "accelerations.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(acc[:, 1] - acc[:, 2], acc[:, 3], atol=1e-12)  # measured - predicted = residual
    assert (out / "figures" / "accelerations.png").stat().st_size > 0
    robot = tomllib.loads((out / "robot.toml").read_text())["robot"]
    assert robot["mass"] == pytest.approx(TRUTH["m"], rel=0.02)
    assert "[robot]" in capsys.readouterr().out


def test_cli_needs_the_wheel_geometry_for_a_csv(tmp_path, clean, capsys):
    path = tmp_path / "drive.csv"
    _write_csv(path, clean)
    assert main(["identify", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("varipole: error: `--wheel-radius`: is required") and err.count("\n") == 1


def test_cli_refuses_bad_data_in_one_line(tmp_path, clean, capsys):
    path = tmp_path / "drive.csv"
    a = _arrays(clean)
    a["v"][5] = np.inf
    _write_csv(path, _Plain(a))
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "varipole: error: `v`: must be finite; row 5 (t = 0.1 s) is inf.\n"
    assert not (tmp_path / "o").exists()


class _Plain:
    def __init__(self, arrays):
        self.__dict__.update(arrays)


def test_cli_refuses_a_missing_file_and_an_option_out_of_range(tmp_path, clean, capsys):
    assert main(["identify", str(tmp_path / "nothing.csv"), "--wheel-radius", "0.05", "--half-track", "0.2"]) == 2
    path = tmp_path / "drive.csv"
    _write_csv(path, clean)
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--window", "8"]) == 2
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--window", "5"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert "does not exist" in err[0]
    assert err[1] == "varipole: error: `--window`: must be an odd number of samples in [7, 750]; got 8."
    assert err[2] == "varipole: error: `--window`: must be a number of samples >= 7 and <= 750; got 5."


def test_cli_identify_without_data_or_plan_is_refused(capsys):
    assert main(["identify"]) == 2
    assert capsys.readouterr().err.startswith("varipole: error: `DATA`: give a finished run's folder")


def test_a_non_finite_pose_is_refused_naming_the_column(clean):
    pose = clean.pose.copy()
    pose[3, 2] = np.nan
    with pytest.raises(ScenarioError, match=r"^`theta`: must be finite; row 3"):
        Drive(clean.t, clean.v, clean.omega, clean.tau_r, clean.tau_l, pose=pose)


def test_cli_plan_writes_a_scenario_that_loads_within_its_limits(tmp_path, capsys):
    from varipole.scenarios import load

    out = tmp_path / "plan"
    assert main(["identify", "--plan", "--floor", "2", "2", "--max-speed", "0.6", "--torque-limit", "0.3",
                 "--duration", "20", "--out", str(out)]) == 0  # fmt: skip
    sc = load(out / "excitation.toml")
    assert sc.model == "dynamic" and sc.limits.wheel_torque == 0.3 and sc.control.rate == 50.0
    ref = np.loadtxt(out / "reference.csv", delimiter=",", skiprows=1)
    assert np.abs(ref[:, 1]).max() <= 1.0 and np.abs(ref[:, 2]).max() <= 1.0  # inside the 2 m x 2 m floor
    assert np.abs(ref[:, 4]).max() <= 0.6 and np.abs(ref[:, 6:8]).max() <= 0.3  # speed and torque limits
    xd = sc.trajectory(ref[:, 0])
    np.testing.assert_allclose(xd, ref[:, 1:3], atol=1e-12)  # the scenario drives the planned path


def test_cli_plan_refuses_an_impossible_request(tmp_path, capsys):
    assert main(["identify", "--plan", "--floor", "0.2", "0.2", "--max-speed", "0.01", "--out", str(tmp_path / "p")]) == 2
    assert capsys.readouterr().err.startswith("varipole: error: `--floor`: no figure-eight fits")


def test_cli_plan_refuses_a_name_that_is_not_a_file_name(tmp_path, capsys):
    assert main(["identify", "--plan", "--name", "../escape", "--out", str(tmp_path / "p")]) == 2
    assert capsys.readouterr().err.startswith("varipole: error: `--name`: must be 1-100 characters")
    assert not (tmp_path / "p").exists() and not (tmp_path / "escape.toml").exists()


def test_cli_plan_refuses_data(tmp_path, capsys):
    assert main(["identify", "some.csv", "--plan"]) == 2


def test_plan_run_identify_recovers_the_plant_not_the_controllers_belief(tmp_path, capsys):
    """The whole chain: the plan for the nominal robot, run on a heavier plant, identified from the run folder."""
    plan_dir, run_dir, out = tmp_path / "plan", tmp_path / "run", tmp_path / "id"
    assert main(["identify", "--plan", "--out", str(plan_dir)]) == 0
    text = (plan_dir / "excitation.toml").read_text() + "\n[plant]\nmass = 12.0\ninertia = 0.62\ncom_offset = 0.07\n"
    (plan_dir.parent / "mismatch.toml").write_text(text)
    assert main(["run", str(plan_dir.parent / "mismatch.toml"), "--out", str(run_dir), "--no-plots"]) == 0
    assert main(["identify", str(run_dir), "--out", str(out), "--no-plots"]) == 0
    robot = tomllib.loads((out / "robot.toml").read_text())["robot"]
    assert robot["mass"] == pytest.approx(12.0, rel=1e-3)
    assert robot["inertia"] == pytest.approx(0.62, rel=1e-3)
    assert robot["com_offset"] == pytest.approx(0.07, rel=1e-3)


def test_mujoco_body_is_identified_within_5_percent_of_its_equivalent_parameters():
    pytest.importorskip("mujoco")
    from dataclasses import asdict

    from varipole.mujoco_plant import equivalent_params
    from varipole.scenarios import from_dict

    robot = RobotParams(mass=14.0, inertia=0.8, com_offset=0.08, wheel_radius=0.075, half_track=0.25)
    plan = plan_excitation(robot=RobotParams(wheel_radius=0.075, half_track=0.25), duration=20.0)
    res = from_dict(dict(plan.scenario, robot=asdict(robot), plant="mujoco")).simulate()
    sg = res.signals
    drive = Drive(res.t, sg["v"], sg["omega"], sg["tau_r"], sg["tau_l"], pose=np.stack([sg["x"], sg["y"], sg["theta"]], -1))
    fitted = identify(drive, wheel_radius=0.075, half_track=0.25)
    eq = equivalent_params(robot)
    for name in ("mass", "com_offset", "inertia"):
        assert getattr(fitted, name).value == pytest.approx(getattr(eq, name), rel=0.05), name


def test_cli_reads_the_torque_limit_and_geometry_of_a_run_folder(tmp_path, capsys):
    import json

    plan_dir, run_dir = tmp_path / "plan", tmp_path / "run"
    assert main(["identify", "--plan", "--torque-limit", "0.25", "--duration", "20", "--out", str(plan_dir)]) == 0
    assert main(["run", str(plan_dir / "excitation.toml"), "--out", str(run_dir), "--no-plots"]) == 0
    assert main(["identify", str(run_dir), "--out", str(tmp_path / "id"), "--no-plots"]) == 0
    data = json.loads((tmp_path / "id" / "identify.json").read_text())
    assert data["data"]["torque_limit"] == 0.25 and data["data"]["torque_hold"] == "zoh"
    assert data["robot"]["wheel_radius"] == 0.05 and data["robot"]["half_track"] == 0.2


def test_cli_never_replaces_the_run_folder_it_reads(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["identify", "--plan", "--duration", "20", "--out", str(tmp_path / "plan")]) == 0
    assert main(["run", str(tmp_path / "plan" / "excitation.toml"), "--out", str(run_dir), "--no-plots"]) == 0
    before = (run_dir / "trajectory.csv").read_bytes()
    capsys.readouterr()
    assert main(["identify", str(run_dir), "--out", str(run_dir), "--overwrite"]) == 2
    assert "holds the input file" in capsys.readouterr().err
    assert (run_dir / "trajectory.csv").read_bytes() == before


@pytest.mark.parametrize("special", ["/dev/zero", "fifo"])
def test_cli_refuses_data_that_is_not_a_regular_file(tmp_path, special, capsys):
    import os

    path = special
    if special == "fifo":
        path = str(tmp_path / "fifo.csv")
        os.mkfifo(path)
    assert main(["identify", path, "--wheel-radius", "0.05", "--half-track", "0.2", "--out", str(tmp_path / "o")]) == 2
    assert "is not a regular file" in capsys.readouterr().err


def test_cli_refuses_a_kinematic_run(tmp_path, capsys):
    assert main(["run", "paper-kinematic", "--out", str(tmp_path / "k"), "--no-plots"]) == 0
    capsys.readouterr()
    assert main(["identify", str(tmp_path / "k"), "--out", str(tmp_path / "o")]) == 2
    assert "is a kinematic run: it has no wheel torques" in capsys.readouterr().err


# --- ROS 2 bags (written here by rosbags' own writer and serializer) ---------------------------------


def _write_bag(path, drive, *, right_first=False, effort_topic="/effort_controller/commands"):
    rosbags = pytest.importorskip("rosbags")
    del rosbags
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        effort = writer.add_connection(effort_topic, "std_msgs/msg/Float64MultiArray", typestore=ts)
        for i, t in enumerate(drive.t):
            ns = int(round((100.0 + t) * 1e9))  # a bag starts at some clock time, not 0
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            x, y, th = drive.pose[i]
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2)))
            twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=drive.v[i], y=0.0, z=0.0),
                                                 angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=drive.omega[i]))
            msg = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
            writer.write(odom, ns, ts.serialize_cdr(msg, msg.__msgtype__))
            pair = [drive.tau_r[i], drive.tau_l[i]] if right_first else [drive.tau_l[i], drive.tau_r[i]]
            layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            cmd = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array(pair))
            writer.write(effort, ns, ts.serialize_cdr(cmd, cmd.__msgtype__))


def test_a_ros2_bag_reads_back_to_the_drive_and_identifies(tmp_path, clean):
    path = tmp_path / "drive_bag"
    _write_bag(path, clean)
    drive, _ = read_drive(path)
    np.testing.assert_allclose(drive.t, clean.t, atol=1e-8)
    np.testing.assert_allclose(drive.v, clean.v, atol=1e-9)
    np.testing.assert_allclose(drive.tau_r, clean.tau_r, rtol=0, atol=0)  # held, not interpolated
    np.testing.assert_allclose(drive.pose[:, 2], np.unwrap(clean.pose[:, 2]), atol=1e-9)
    res = fit(drive)
    assert res.mass.value == pytest.approx(TRUTH["m"], rel=1e-3)


def test_cli_reads_a_bag_with_the_right_wheel_first(tmp_path, clean):
    path = tmp_path / "drive_bag"
    _write_bag(path, clean, right_first=True, effort_topic="/wheels")
    out = tmp_path / "out"
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--effort-topic", "/wheels",
                 "--right-first", "--out", str(out), "--no-plots"]) == 0  # fmt: skip
    robot = tomllib.loads((out / "robot.toml").read_text())["robot"]
    assert robot["inertia"] == pytest.approx(TRUTH["I"], rel=1e-3)


def test_a_bag_without_the_effort_topic_is_refused_naming_it(tmp_path, clean, capsys):
    path = tmp_path / "drive_bag"
    _write_bag(path, clean, effort_topic="/other")
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("varipole: error: `--effort-topic`: the bag") and "'/effort_controller/commands'" in err


# --- r and b from the wheel speeds ---------------------------------------------------------------------


def _with_wheels(drive, r, b, seed=None, noise=0.0):
    wr, wl = (drive.v + b * drive.omega) / r, (drive.v - b * drive.omega) / r  # rolling without slip
    if seed is not None:
        rng = np.random.default_rng(seed)
        wr, wl = wr + noise * rng.standard_normal(wr.size), wl + noise * rng.standard_normal(wl.size)
    return Drive(drive.t, drive.v, drive.omega, drive.tau_r, drive.tau_l, wheel_speeds=np.stack([wr, wl], -1))


def test_fit_geometry_recovers_r_and_b_of_rolling_wheels(clean):
    from varipole.identify import fit_geometry

    r, b = fit_geometry(_with_wheels(clean, 0.05, 0.2))
    assert r.value == pytest.approx(0.05, rel=1e-12) and b.value == pytest.approx(0.2, rel=1e-12)
    r, b = fit_geometry(_with_wheels(clean, 0.05, 0.2, seed=3, noise=0.1))
    assert r.covers(0.05) and b.covers(0.2) and b.std_error > 0


def test_fit_geometry_without_wheel_speeds_is_refused(clean):
    from varipole.identify import fit_geometry

    with pytest.raises(ScenarioError, match=r"^`wheel_speeds`: fitting r and b needs the wheels' spin rates"):
        fit_geometry(clean)


def test_cli_fit_geometry_from_csv_wheel_columns(tmp_path, clean):
    drive = _with_wheels(clean, 0.05, 0.2)
    path = tmp_path / "drive.csv"
    cols = {"t": drive.t, "v": drive.v, "omega": drive.omega, "tau_r": drive.tau_r, "tau_l": drive.tau_l,
            "wheel_speed_r": drive.wheel_speeds[:, 0], "wheel_speed_l": drive.wheel_speeds[:, 1]}  # fmt: skip
    _write_csv(path, _Plain(cols), columns=tuple(cols))
    out = tmp_path / "out"
    assert main(["identify", str(path), "--fit-geometry", "--out", str(out), "--no-plots"]) == 0
    robot = tomllib.loads((out / "robot.toml").read_text())["robot"]
    assert robot["wheel_radius"] == pytest.approx(0.05, rel=1e-9) and robot["mass"] == pytest.approx(TRUTH["m"], rel=1e-3)
    import json

    assert json.loads((out / "identify.json").read_text())["geometry"]["half_track"]["value"] == pytest.approx(0.2)


def test_cli_a_failure_while_writing_exits_1_in_one_line(tmp_path, clean, capsys, monkeypatch):
    import errno

    import varipole.identify as ident

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ident, "write_identification", full)
    path = tmp_path / "drive.csv"
    _write_csv(path, clean)
    assert main(["identify", str(path), "--wheel-radius", "0.05", "--half-track", "0.2", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("varipole: run failed: could not write") and "No space left on device" in err
    assert err.count("\n") == 1
