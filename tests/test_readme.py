"""The README's code blocks run as written.

Every ``python`` block runs whole, in a fresh interpreter in an empty folder.
Every command line of a ``bash`` block is checked: ``pip install`` lines name
extras that pyproject.toml defines, ``python benchmarks/X.py`` names a script
that exists, and each ``varipole ...`` line is run by the real command line
when it takes a few seconds, or else (the comparison suite, MuJoCo runs:
minutes in all) parsed by the real argument parser with its scenario names
resolved. Every ``toml`` block is valid TOML, and a scenario where it is a
whole one.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)
BLOCKS = [(lang, body, README[: m.start()].count("\n") + 1) for m in BLOCK.finditer(README) for lang, body in [m.groups()]]

#: ``varipole`` sub-commands too long for the suite (or nodes that wait for peers on the network, or that read
#: a folder or file an earlier block wrote): their lines are parsed, not run.
PARSED_ONLY = ("compare", "ros", "bag", "sweep", "animate", "report")


def _blocks(lang: str) -> list[tuple[str, int]]:
    return [(body, line) for kind, body, line in BLOCKS if kind == lang]


def _commands() -> list[tuple[list[str], int]]:
    """Every command of the bash blocks, split at ``&&``, comments dropped, with its README line."""
    out = []
    for body, start in _blocks("bash"):
        for i, line in enumerate(body.splitlines()):
            words = shlex.split(line, comments=True)
            while words:
                cut = words.index("&&") if "&&" in words else len(words)
                out.append((words[:cut], start + 1 + i))
                words = words[cut + 1 :]
    return out


def _env() -> dict[str, str]:
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT / "src")}


def test_the_readme_has_the_blocks_it_promises():
    kinds = [kind for kind, _, _ in BLOCKS]
    assert kinds.count("python") >= 3 and kinds.count("bash") >= 3 and kinds.count("toml") >= 3
    quick_start = _blocks("bash")[0][0].strip().splitlines()
    assert len(quick_start) == 2, "the quick start is exactly two commands"


def _python_blocks() -> list:
    """The python blocks; those that run the MuJoCo body (tens of seconds each) are marked slow."""
    return [pytest.param(body, line, marks=[pytest.mark.slow] if "mujoco" in body else [], id=f"line{line}")
            for body, line in _blocks("python")]  # fmt: skip


@pytest.mark.parametrize("body, line", _python_blocks())
def test_python_block_runs(body, line, tmp_path):
    proc = subprocess.run([sys.executable, "-c", body], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"README line {line}:\n{proc.stderr[-3000:]}"


def _extras() -> set[str]:
    return set(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["optional-dependencies"])


@pytest.mark.parametrize("words, line", _commands(), ids=lambda v: f"line{v}" if isinstance(v, int) else "")
def test_bash_command_runs_or_parses(words, line, tmp_path):
    from varipole import cli, scenarios

    program, args = words[0], words[1:]
    if program == "pip":
        assert args[0] == "install"
        for spec in args[1:]:
            extras = re.fullmatch(r"-e|\.|\.\[([\w,-]+)\]", spec)
            assert extras, f"README line {line}: unexpected pip argument {spec!r}"
            if extras.group(1):
                assert set(extras.group(1).split(",")) <= _extras(), f"README line {line}: unknown extra in {spec}"
        return
    if program == "python":
        if args[:2] == ["-m", "pytest"]:
            return  # the suite itself
        assert (ROOT / args[0]).is_file(), f"README line {line}: no {args[0]}"
        return
    assert program == "varipole", f"README line {line}: unexpected command {program!r}"
    parsed = cli._parser().parse_args(args)  # exits (SystemExit) on a line the parser refuses
    if getattr(parsed, "scenario", None):
        scenarios.load(parsed.scenario)
    if args[0] in PARSED_ONLY or (args[0] == "run" and scenarios.load(parsed.scenario).plant_kind == "mujoco"):
        return
    proc = subprocess.run([sys.executable, "-m", "varipole", *args], cwd=tmp_path, env=_env(), capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, f"README line {line}:\n{proc.stderr[-3000:]}"


def test_toml_blocks_are_valid_and_the_whole_scenario_loads():
    from varipole.scenarios import from_dict

    tables = [tomllib.loads(body) for body, _ in _blocks("toml")]
    whole = [t for t in tables if "model" in t and "trajectory" in t]
    assert whole, "the scenario format block is a whole scenario"
    for table in whole:
        from_dict(table)
