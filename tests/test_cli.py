"""Tests of the ``varipole`` command line, in-process (``cli.main``) and as a console script.

Oracles: the files a run must write, the closed-form gains of METHOD §3
(``α1 = 2a², α2 = 2a - 0.25/a``, ``a = 1 + t/4``; for the dynamic poles the
Wronskian system of the closed-form fundamental solutions), and the exit
status contract (0 ok, 1 run failed, 2 bad input; one line on stderr).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import varipole
from varipole.cli import main
from varipole.scenarios import builtin_names

DATA = Path(__file__).parent / "scenarios"
#: The gains are printed with 8 significant digits.
PRINTED_RTOL = 1e-7
SUBPROCESS_TIMEOUT = 120

_SCRIPT = Path(sys.executable).with_name("varipole")
SCRIPT = str(_SCRIPT) if _SCRIPT.exists() else shutil.which("varipole")
needs_script = pytest.mark.skipif(SCRIPT is None, reason="the varipole console script is not installed")


def _script(*args, cwd=None):
    return subprocess.run([SCRIPT, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=SUBPROCESS_TIMEOUT)


def _stderr_lines(text):
    return [line for line in text.splitlines() if line.strip()]


# --- run ---------------------------------------------------------------------------------------

def test_run_without_plots_writes_csv_and_summary(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "paper-kinematic", "--out", str(out), "--no-plots"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".varipole-output.json", "summary.json", "trajectory.csv"]
    stdout = capsys.readouterr().out
    assert re.search(rf"written to\s+{re.escape(str(out))}$", stdout, re.M)


def test_run_with_plots_writes_figures_in_both_formats(tmp_path):
    out = tmp_path / "out"
    assert main(["run", "paper-kinematic", "--out", str(out)]) == 0
    names = sorted(p.name for p in (out / "figures").iterdir())
    assert names == ["path.png", "path.svg", "signals.png", "signals.svg"]
    for stem in ("path", "signals"):
        assert (out / "figures" / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (out / "figures" / f"{stem}.svg").read_bytes()[:2000]


def test_run_default_output_folder_is_named_after_the_scenario(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper-dynamic", "--no-plots"]) == 0
    assert (tmp_path / "varipole-out" / "paper-dynamic" / "trajectory.csv").is_file()


def test_run_from_a_toml_path(tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(DATA / "circle-dynamic.toml"), "--out", str(out), "--no-plots", "--backend", "numpy"]) == 0
    header = (out / "trajectory.csv").read_text(encoding="utf-8").splitlines()[0]
    assert "a,w1,u2bar,tau_r,tau_l" in header


def test_run_failure_exits_1_with_one_line_naming_the_time(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(DATA / "rest-start.toml"), "--out", str(out), "--no-plots"]) == 1
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert re.match(r"^varipole: run failed: .*t = 0 s and t = 0\.01 s", err[0])


def test_run_failure_writes_nothing(tmp_path):
    out = tmp_path / "out"
    main(["run", str(DATA / "rest-start.toml"), "--out", str(out)])
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_run_refuses_an_output_path_that_is_a_file(tmp_path, capsys):
    out = tmp_path / "out"
    out.write_text("keep me", encoding="utf-8")
    assert main(["run", "paper-kinematic", "--out", str(out), "--no-plots"]) == 2
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("varipole: error: `--out`:")
    assert out.read_text(encoding="utf-8") == "keep me"


@pytest.mark.parametrize(
    ("scenario", "pattern"),
    [
        (str(DATA / "bad-key.toml"), r"^varipole: error: `initial\.speed`: unknown key"),
        ("no-such-scenario", r"^varipole: error: `scenario`: no built-in scenario 'no-such-scenario'"),
        (str(DATA / "missing.toml"), r"^varipole: error: `scenario`: cannot read"),
    ],
    ids=["bad-key", "unknown-builtin", "missing-file"],
)
def test_bad_input_exits_2_with_one_line_and_no_traceback(scenario, pattern, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", scenario, "--out", str(out), "--no-plots"]) == 2
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert re.match(pattern, err[0]) and "Traceback" not in err[0]
    assert not out.exists()


# --- scenarios -------------------------------------------------------------------------------

def test_scenarios_lists_every_builtin_with_its_model(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    listed = {line.split()[0]: line.split()[1] for line in lines if line.strip()}
    assert set(listed) == set(builtin_names())
    assert listed["paper-kinematic"] == "kinematic" and listed["paper-dynamic"] == "dynamic"


# --- gains -----------------------------------------------------------------------------------

def _parse_gains(text):
    """{axis: (times, alphas (len(times), n), verdict line)} from the `gains` output."""
    blocks = {}
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"^axis (\w+): ", line)
        if not m:
            continue
        assert lines[i + 1].split()[:2] == ["t", "(s)"]
        rows, j = [], i + 2
        while re.match(r"^\s*[-+0-9.]", lines[j]):
            rows.append([float(v) for v in lines[j].split()])
            j += 1
        rows = np.array(rows)
        blocks[m.group(1)] = (rows[:, 0], rows[:, 1:], lines[j])
    return blocks


@pytest.fixture
def kinematic_gains(capsys):
    assert main(["gains", "paper-kinematic", "--at", "0", "4", "8"]) == 0
    return _parse_gains(capsys.readouterr().out)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_gains_prints_the_closed_form_kinematic_gains(kinematic_gains, axis):
    times, alpha, _ = kinematic_gains[axis]
    np.testing.assert_array_equal(times, [0.0, 4.0, 8.0])
    a = 1 + times / 4
    np.testing.assert_allclose(alpha[:, 0], 2 * a**2, rtol=PRINTED_RTOL)
    np.testing.assert_allclose(alpha[:, 1], 2 * a - 0.25 / a, rtol=PRINTED_RTOL)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_gains_prints_a_stability_verdict(kinematic_gains, axis):
    *_, verdict = kinematic_gains[axis]
    assert verdict.startswith("stable on [0, 20] s:")


def test_gains_prints_the_dynamic_gains_of_the_closed_form_modes(capsys, oracle):
    assert main(["gains", "paper-dynamic", "--at", "0", "2.5", "10"]) == 0
    times, alpha, _ = _parse_gains(capsys.readouterr().out)["x"]
    expected = oracle.closed_form_gains(oracle.paper_dynamic_modes, times)
    np.testing.assert_allclose(alpha, expected, rtol=PRINTED_RTOL)


def test_gains_default_times_are_quarters_of_the_run(capsys):
    assert main(["gains", "paper-kinematic"]) == 0
    times, _, _ = _parse_gains(capsys.readouterr().out)["x"]
    np.testing.assert_array_equal(times, [0.0, 5.0, 10.0, 15.0, 20.0])


def test_gains_horizon_sets_the_checked_interval(capsys):
    assert main(["gains", "paper-kinematic", "--at", "1", "--horizon", "2", "6"]) == 0
    *_, verdict = _parse_gains(capsys.readouterr().out)["x"]
    assert verdict.startswith("stable on [2, 6] s:")


@pytest.mark.parametrize(
    ("args", "pattern"),
    [(["--at", "nan"], r"^varipole: error: `--at`: times must be finite"),
     (["--horizon", "6", "2"], r"^varipole: error: `--horizon`: must satisfy 0 <= T0 < T1")],
    ids=["at-nan", "horizon-reversed"],
)
def test_gains_bad_input_exits_2_with_one_line(args, pattern, capsys):
    assert main(["gains", "paper-kinematic", *args]) == 2
    err = _stderr_lines(capsys.readouterr().err)
    assert len(err) == 1 and re.match(pattern, err[0]), err


# --- help and version -----------------------------------------------------------------------------

@pytest.mark.parametrize("command", [[], ["run"], ["scenarios"], ["gains"]], ids=["top", "run", "scenarios", "gains"])
def test_help_exits_0(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: varipole {' '.join(command)}".rstrip())


def test_version_exits_0_and_prints_the_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"varipole {varipole.__version__}"


def test_missing_command_is_a_usage_error():
    with pytest.raises(SystemExit) as info:
        main([])
    assert info.value.code == 2


# --- the console script -----------------------------------------------------------------------------

@needs_script
def test_script_run_exits_0_and_writes_files(tmp_path):
    out = tmp_path / "out"
    proc = _script("run", "paper-kinematic", "--out", out, "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert (out / "trajectory.csv").is_file() and (out / "summary.json").is_file()


@needs_script
@pytest.mark.parametrize(
    "scenario", [str(DATA / "bad-key.toml"), "no-such-scenario"], ids=["bad-key", "unknown-builtin"]
)
def test_script_bad_input_exits_2_with_one_line(scenario, tmp_path):
    proc = _script("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert proc.returncode == 2
    err = _stderr_lines(proc.stderr)
    assert len(err) == 1 and err[0].startswith("varipole: error: "), err
    assert "Traceback" not in proc.stderr


@needs_script
def test_script_run_failure_exits_1_naming_the_time_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    proc = _script("run", DATA / "rest-start.toml", "--out", out)
    assert proc.returncode == 1
    err = _stderr_lines(proc.stderr)
    assert len(err) == 1 and re.match(r"^varipole: run failed: .*t = 0 s", err[0]), err
    assert "Traceback" not in proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


@needs_script
def test_script_help_exits_0():
    proc = _script("gains", "--help")
    assert proc.returncode == 0 and proc.stdout.startswith("usage: varipole gains")


def test_python_dash_m_runs_the_cli():
    proc = subprocess.run([sys.executable, "-m", "varipole", "scenarios"], capture_output=True, text=True,
                          timeout=SUBPROCESS_TIMEOUT)  # fmt: skip
    assert proc.returncode == 0
    assert "paper-kinematic" in proc.stdout
