"""Reading scenario input safely (issue 10): what is read, how much, how deep, in which encoding.

Each test feeds one hostile or unusual input to :func:`varipole.scenarios.load`,
:func:`~varipole.scenarios.from_dict`, :meth:`~varipole.compare.SuiteTrajectory.from_scenario`
or the command line, and checks the exit status, the single stderr line and
the files left behind.
"""

from __future__ import annotations

import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from varipole import ScenarioError
from varipole.cli import main
from varipole.compare import SuiteTrajectory
from varipole.scenarios import MAX_FILE_SIZE, NAME_RULE, builtin, builtin_names, from_dict, load

TESTS = Path(__file__).parent
BUILTIN = resources.files("varipole") / "builtin_scenarios"
PAPER = (BUILTIN / "paper-kinematic.toml").read_text(encoding="utf-8")


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _bad_input(argv: list[str], capsys) -> str:
    """Run the CLI; assert exit 2 and exactly one stderr line; return that line."""
    assert main(argv) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert err[0].startswith("varipole: error: ")
    return err[0]


def _write(folder: Path, text: str, name: str = "s.toml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def _with_trajectory(x: str, v: str, name: str) -> str:
    """The paper's kinematic scenario with desired path ``(x(t), 0)`` starting at speed ``v``."""
    text = PAPER.replace('name = "paper-kinematic"', f'name = "{name}"')
    text = text.replace('x = "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"', f'x = "{x}"')
    text = text.replace('y = "-3e-4*t**3 + 9e-3*t**2"', 'y = "0"')
    return text.replace("v = 0.05", f"v = {v}").replace("theta = -0.5", "theta = 0.0")


# --- item 5: only regular files, of bounded size ---------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_fifo_is_refused_at_once_instead_of_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    proc = subprocess.run([sys.executable, "-m", "varipole", "run", str(fifo), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert _lines(proc.stderr) == [f"varipole: error: `scenario`: {str(fifo)!r} is a named pipe (FIFO); "
                                   "a scenario must be a regular .toml file."]  # fmt: skip
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
@pytest.mark.parametrize("argv", [["run", "/dev/zero"], ["gains", "/dev/zero"], ["compare", "--trajectory", "/dev/zero"]])
def test_an_endless_device_is_refused_by_every_command(argv, tmp_path, capsys):
    line = _bad_input([*argv, "--out", str(tmp_path / "out")] if argv[0] != "gains" else argv, capsys)
    assert "'/dev/zero' is a character device; a scenario must be a regular .toml file." in line
    assert not (tmp_path / "out").exists()


def test_a_folder_given_as_a_path_is_refused(tmp_path, capsys):
    folder = tmp_path / "scen.toml"
    folder.mkdir()
    line = _bad_input(["gains", str(folder)], capsys)
    assert line == f"varipole: error: `scenario`: {str(folder)!r} is a folder; a scenario must be a regular .toml file."


def test_a_file_over_1_mb_is_refused_naming_its_size(tmp_path):
    path = _write(tmp_path, PAPER + "#" * (MAX_FILE_SIZE + 1 - len(PAPER.encode())))
    with pytest.raises(ScenarioError, match=rf"is {MAX_FILE_SIZE + 1} bytes; a scenario file may be at most "
                       rf"{MAX_FILE_SIZE} bytes \(1 MB\)\.$"):  # fmt: skip
        load(path)


def test_a_file_of_exactly_1_mb_is_read(tmp_path):
    path = _write(tmp_path, PAPER + "#" * (MAX_FILE_SIZE - len(PAPER.encode())))
    assert path.stat().st_size == MAX_FILE_SIZE
    assert dict(load(path).source) == dict(builtin("paper-kinematic").source)


def test_a_file_longer_than_its_stat_said_is_cut_at_the_limit_plus_one_byte(tmp_path, monkeypatch):
    """The size check on the descriptor is not trusted alone: at most limit + 1 bytes are ever read."""
    path = _write(tmp_path, PAPER + "#" * 2 * MAX_FILE_SIZE)
    real_fstat, reads = os.fstat, []

    def small_fstat(fd):
        st = real_fstat(fd)
        return os.stat_result((*tuple(st)[:6], 100, *tuple(st)[7:]))  # st_size = 100

    def counting_read(fd, n):
        reads.append(n)
        return real_read(fd, n)

    real_read = os.read
    monkeypatch.setattr(os, "fstat", small_fstat)
    monkeypatch.setattr(os, "read", counting_read)
    with pytest.raises(ScenarioError, match=r"is more than 1000000 bytes \(1 MB\)"):
        load(path)
    assert sum(reads) <= MAX_FILE_SIZE + 1


# --- item 7: bounded text fields ---------------------------------------------------------------


def test_a_description_of_10000_characters_is_kept(kinematic_dict):
    kinematic_dict["description"] = "d" * 10_000
    assert from_dict(kinematic_dict).description == "d" * 10_000


def test_a_longer_description_is_refused_naming_its_length(kinematic_dict):
    kinematic_dict["description"] = "d" * 10_001
    with pytest.raises(ScenarioError, match=r"^`description`: must be at most 10000 characters; got 10001\.$"):
        from_dict(kinematic_dict)


@pytest.mark.parametrize(
    "key",
    ["model", "plant", "plant.kind", "control.low_speed", "trajectory.type"],
)
def test_every_other_string_key_is_bounded_by_the_expression_limit(kinematic_dict, key):
    where, _, leaf = key.rpartition(".")
    table = kinematic_dict.setdefault(where, {}) if where else kinematic_dict
    table[leaf] = "x" * 1001
    with pytest.raises(ScenarioError, match=rf"^`{key}`: must be at most 1000 characters; got 1001\.$"):
        from_dict(kinematic_dict)


def test_a_huge_value_of_the_wrong_type_is_shown_shortened(kinematic_dict):
    kinematic_dict["model"] = ["kinematic"] * 100_000
    with pytest.raises(ScenarioError, match=r"^`model`: must be a string; got list \[") as info:
        from_dict(kinematic_dict)
    assert len(str(info.value)) < 120


def test_an_unknown_key_with_a_newline_is_shown_quoted_on_one_line(tmp_path, capsys):
    path = _write(tmp_path, PAPER + '\n[robot]\n"mass\\nx" = 1.0\n')
    line = _bad_input(["gains", str(path)], capsys)
    assert line.startswith("varipole: error: `robot.'mass\\nx'`: unknown key")


# --- item 10: nesting ----------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["[" * 5000 + "]" * 5000, "{a = " * 5000 + "1" + "}" * 5000])
def test_toml_nested_5000_deep_is_one_error_line(value, tmp_path, capsys):
    path = _write(tmp_path, f"a = {value}\n")
    line = _bad_input(["run", str(path), "--out", str(tmp_path / "out")], capsys)
    assert line == (f"varipole: error: `scenario`: {str(path)!r} nests arrays or tables too deeply "
                    "(more than 16 levels are refused).")  # fmt: skip


def test_nesting_of_17_levels_is_refused_naming_the_key(tmp_path):
    path = _write(tmp_path, PAPER + "\n[metrics]\ntimes = " + "[" * 16 + "]" * 16 + "\n")
    with pytest.raises(ScenarioError, match=r"^`metrics\.times(\[0\]){15}`: nests arrays or tables more than 16"):
        load(path)


def test_nesting_of_16_levels_passes_the_reader(tmp_path):
    path = _write(tmp_path, PAPER + "\n[metrics]\ntimes = " + "[" * 15 + "]" * 15 + "\n")
    with pytest.raises(ScenarioError, match=r"^`metrics\.times\[0\]`: must be a number; got list \[\[\[\["):
        load(path)


def test_an_integer_beyond_64_bits_is_refused_naming_the_key(tmp_path):
    path = _write(tmp_path, PAPER.replace("duration = 20.0", f"duration = {2**64}"))
    with pytest.raises(ScenarioError, match=r"^`duration`: must be a 64-bit integer \(TOML's range\); got one of 65"):
        load(path)


def test_an_integer_of_5000_digits_is_one_error_line(tmp_path, capsys):
    path = _write(tmp_path, PAPER.replace("duration = 20.0", "duration = 1" + "0" * 5000))
    line = _bad_input(["gains", str(path)], capsys)
    assert line.startswith(f"varipole: error: `scenario`: {str(path)!r} is not valid TOML: Exceeds the limit")


# --- item 18: encoding ---------------------------------------------------------------------------


def test_utf8_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + PAPER.encode("utf-8"))
    assert dict(load(path).source) == dict(builtin("paper-kinematic").source)


def test_latin1_text_is_refused_naming_the_file_and_the_byte(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(PAPER.replace("∓", "+").replace("paper-kinematic", "caf\xe9").encode("latin-1"))
    line = _bad_input(["gains", str(path)], capsys)
    assert line == f"varipole: error: `scenario`: {str(path)!r} is not UTF-8 text (byte 0xe9 at offset 11)."


# --- item 19: an added trajectory is checked up front ---------------------------------------------


@pytest.mark.parametrize(
    ("x", "v", "reason"),
    [
        ("1e-170*t", "1e-170", r"a gain is out of the float range \(OverflowError\)\."),
        ("0", "0.0", r"its `nominal_speed`: must be positive and finite; got 0\.0\."),
    ],
)
def test_a_path_the_baselines_cannot_be_tuned_to_is_refused_by_from_scenario(x, v, reason, tmp_path):
    scenario = load(_write(tmp_path, _with_trajectory(x, v, "odd")))
    with pytest.raises(ScenarioError, match=r"^`trajectory`: the suite cannot build its controllers for this path "
                       rf"on the kinematic model \(rule 'initial'\): {reason}$"):  # fmt: skip
        SuiteTrajectory.from_scenario(scenario, "odd.toml")


def test_a_path_too_fast_for_floating_point_is_refused_when_read(tmp_path):
    """At 1e170 m/s the Kanayama gain ky = (w_n / v_n)**2 would underflow to 0: the scenario never gets that far."""
    with pytest.raises(ScenarioError, match=r"^`trajectory\.x`: the trajectory or one of its first 2 derivatives is "
                       r"1e\+170 in magnitude, more than 1e\+100"):  # fmt: skip
        load(_write(tmp_path, _with_trajectory("1e170*t", "1e170", "odd")))


def test_compare_refuses_such_a_path_with_exit_2_before_running(tmp_path, capsys):
    path = _write(tmp_path, _with_trajectory("1e-170*t", "1e-170", "odd"))
    out = tmp_path / "out"
    line = _bad_input(["compare", "--quick", "--no-plots", "--trajectory", str(path), "--out", str(out)], capsys)
    assert line.startswith(f"varipole: error: `--trajectory` {str(path)!r}: `trajectory`: the suite cannot build")
    assert not out.exists()


def test_compare_names_the_trajectory_option_when_the_file_cannot_be_read(tmp_path, capsys):
    line = _bad_input(["compare", "--trajectory", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")], capsys)
    assert line.startswith(f"varipole: error: `--trajectory` {str(tmp_path / 'missing.toml')!r}: `scenario`: cannot read")


# --- item 21: names and paths ----------------------------------------------------------------------


def test_a_folder_named_like_a_builtin_does_not_hide_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("paper-kinematic").mkdir()
    assert main(["gains", "paper-kinematic", "--at", "0"]) == 0
    assert capsys.readouterr().out.startswith("axis x: -(1 + 0.25*t)")
    assert dict(load("paper-kinematic").source) == dict(builtin("paper-kinematic").source)


def test_a_name_with_a_separator_is_read_as_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("paper-kinematic").write_text(PAPER.replace('name = "paper-kinematic"', 'name = "local"'))
    assert load("paper-kinematic").name == "paper-kinematic"
    assert load("./paper-kinematic").name == "local"


def test_an_unknown_builtin_says_how_to_give_a_file(capsys):
    line = _bad_input(["gains", "my-scenario"], capsys)
    assert line.startswith("varipole: error: `scenario`: no built-in scenario 'my-scenario'; the built-ins are ")
    assert line.endswith("; or give a file as a path ending in .toml (or containing a /).")


# --- item 22: the scenario name ----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["a\nb", "", ".hidden", "a b", "x" * 101, "café", "a/b", "a\\b", "..", "nul\0"])
def test_a_name_that_is_not_a_safe_folder_name_is_refused(kinematic_dict, name):
    kinematic_dict["name"] = name
    with pytest.raises(ScenarioError, match=r"^`name`: must be 1-100 characters of ASCII letters, digits, '-', '_' "
                       r"and '\.', not starting with '\.' \(it names the output folder\); got '"):  # fmt: skip
        from_dict(kinematic_dict)


@pytest.mark.parametrize("name", ["a", "x" * 100, "v1.2_b-c", "-dash", "paper.toml"])
def test_a_safe_folder_name_is_kept(kinematic_dict, name):
    kinematic_dict["name"] = name
    assert from_dict(kinematic_dict).name == name


def test_every_builtin_and_test_file_name_obeys_the_rule():
    import tomllib

    files = [BUILTIN / f"{n}.toml" for n in builtin_names()] + sorted(TESTS.rglob("*.toml"))
    names = {str(f): tomllib.loads(f.read_text(encoding="utf-8"))["name"] for f in files}
    assert len(names) >= 15
    assert [f for f, n in names.items() if not NAME_RULE.fullmatch(n)] == []
