"""The output folder (``--out``): what varipole may replace, how it replaces it, and signals.

Oracles: the file system after the command (which files exist, their bytes,
their mode), the exit status and the exact number of stderr lines. The
rules are those of :mod:`varipole._outdir` and the README "Output files".
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from varipole import OutputError, VaripoleError
from varipole import _outdir
from varipole.cli import main
from varipole.scenarios import Scenario

DATA = Path(__file__).parent / "scenarios"
MANIFEST = ".varipole-output.json"

#: A kinematic scenario that runs in well under a second with the numpy backend.
QUICK = """\
name = "{name}"
model = "kinematic"
duration = {duration}

[trajectory]
x = "0.05*t**2 + 0.1*t"
y = "0.02*t**2"

[poles]
x = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]

[initial]
x = 0.01
y = -0.01
theta = 0.0
v = 0.1
"""


def _quick(folder: Path, name: str = "quick", duration: float = 1.0) -> Path:
    path = folder / f"{name[:20]}.toml"
    path.write_text(QUICK.format(name=name, duration=duration), encoding="utf-8")
    return path


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _run(scenario: Path, out, *extra: str) -> int:
    return main(["run", str(scenario), "--out", str(out), "--no-plots", "--backend", "numpy", *extra])


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


@pytest.fixture
def sims(monkeypatch):
    """Counts the simulations, to show a refusal comes before any."""
    calls = []
    original = Scenario.simulate

    def counted(self, *a, **k):
        calls.append(self.name)
        return original(self, *a, **k)

    monkeypatch.setattr(Scenario, "simulate", counted)
    return calls


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A current folder ``work/`` holding a quick scenario, under ``tmp_path``."""
    folder = tmp_path / "work"
    folder.mkdir()
    monkeypatch.chdir(folder)
    return folder


# --- 1. only a folder varipole wrote is replaced -----------------------------------------------

def test_run_refuses_a_folder_it_did_not_write_and_keeps_its_files(work, sims, capsys):
    (work / "d").mkdir()
    (work / "d" / "thesis.txt").write_text("x\n", encoding="utf-8")
    assert _run(_quick(work), "d") == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert re.match(r"^varipole: error: `--out`: 'd' holds 'thesis\.txt', which varipole did not write; .*--overwrite",
                    err[0])  # fmt: skip
    assert _tree(work / "d") == {"thesis.txt": b"x\n"}
    assert sims == []


def test_compare_refuses_a_folder_it_did_not_write_before_running(work, capsys):
    (work / "d").mkdir()
    (work / "d" / "thesis.txt").write_text("x\n", encoding="utf-8")
    assert main(["compare", "--quick", "--out", "d", "--jobs", "1"]) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and "'thesis.txt', which varipole did not write" in err[0], err
    assert _tree(work / "d") == {"thesis.txt": b"x\n"}


def test_overwrite_replaces_a_folder_it_did_not_write(work):
    (work / "d").mkdir()
    (work / "d" / "thesis.txt").write_text("x\n", encoding="utf-8")
    assert _run(_quick(work), "d", "--overwrite") == 0
    assert sorted(_tree(work / "d")) == [MANIFEST, "summary.json", "trajectory.csv"]


def test_manifest_lists_each_file_with_size_and_sha256_version_and_command(work):
    scenario = _quick(work)
    assert _run(scenario, "d") == 0
    data = json.loads((work / "d" / MANIFEST).read_text(encoding="utf-8"))
    files = {p: b for p, b in _tree(work / "d").items() if p != MANIFEST}
    assert data["files"] == {p: {"size": len(b), "sha256": hashlib.sha256(b).hexdigest()} for p, b in files.items()}
    assert data["varipole"] == __import__("varipole").__version__
    assert data["command"] == f"varipole run {scenario} --out d --no-plots --backend numpy"


def test_rerun_replaces_its_own_output_and_leaves_nothing_beside_it(work):
    scenario = _quick(work)
    assert _run(scenario, "d") == 0
    (work / "d" / "trajectory.csv").unlink()  # removing one of varipole's files does not make the folder foreign
    assert main(["run", str(scenario), "--out", "d", "--backend", "numpy"]) == 0
    assert "figures/path.png" in _tree(work / "d")
    assert sorted(os.listdir(work)) == ["d", scenario.name]


@pytest.mark.parametrize("change", ["added", "changed", "folder"])
def test_own_output_changed_by_the_user_is_refused_naming_the_file(work, change, capsys):
    scenario = _quick(work)
    assert _run(scenario, "d") == 0
    if change == "added":
        (work / "d" / "notes.txt").write_text("mine", encoding="utf-8")
        named = "'notes.txt', which varipole did not write"
    elif change == "changed":
        with open(work / "d" / "summary.json", "a", encoding="utf-8") as fh:
            fh.write(" ")
        named = "'summary.json', changed since varipole wrote it"
    else:
        (work / "d" / "mine").mkdir()
        named = "'mine/', which varipole did not write"
    before = _tree(work / "d")
    capsys.readouterr()
    assert _run(scenario, "d") == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and named in err[0], err
    assert _tree(work / "d") == before


def test_an_empty_existing_folder_is_used(work):
    (work / "d").mkdir()
    assert _run(_quick(work), "d") == 0
    assert sorted(_tree(work / "d")) == [MANIFEST, "summary.json", "trajectory.csv"]


@pytest.mark.parametrize("out", [".", "..", "{cwd}", "{parent}", "/", "sub/.."])
def test_current_folder_and_its_parents_are_refused_even_with_overwrite(work, out, sims, capsys):
    (work / "thesis.txt").write_text("x", encoding="utf-8")
    (work / "sub").mkdir()
    out = out.format(cwd=work, parent=work.parent)
    assert _run(_quick(work), out, "--overwrite") == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and "is the current folder or one of its parents; varipole never replaces it" in err[0], err
    assert (work / "thesis.txt").read_text(encoding="utf-8") == "x" and sims == []


@pytest.mark.parametrize("out", ["a/sc", "a"])
def test_the_scenario_s_folder_and_its_parents_are_refused_even_with_overwrite(tmp_path, monkeypatch, out, capsys):
    (tmp_path / "a" / "sc").mkdir(parents=True)
    scenario = _quick(tmp_path / "a" / "sc")
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert _run(scenario, tmp_path / out, "--overwrite") == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and f"holds the input file {str(scenario)!r}; varipole never replaces it" in err[0], err
    assert scenario.is_file()


def test_compare_refuses_the_folder_of_a_trajectory_file(work, capsys):
    (work / "sc").mkdir()
    shutil.copy(DATA / "circle-dynamic.toml", work / "sc")
    assert main(["compare", "--quick", "--trajectory", "sc/circle-dynamic.toml", "--out", "sc", "--overwrite"]) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and "holds the input file 'sc/circle-dynamic.toml'" in err[0], err
    assert (work / "sc" / "circle-dynamic.toml").is_file()


def test_output_folder_mode_follows_the_umask(work):
    old = os.umask(0o022)
    try:
        assert _run(_quick(work), "d") == 0
    finally:
        os.umask(old)
    assert (work / "d").stat().st_mode & 0o777 == 0o755


def test_write_run_refuses_a_foreign_folder_with_an_output_error(work):
    from varipole.export import write_run
    from varipole.scenarios import load

    scenario = load(_quick(work))
    result = scenario.simulate(backend="numpy")
    (work / "d").mkdir()
    (work / "d" / "thesis.txt").write_text("x", encoding="utf-8")
    with pytest.raises(OutputError, match=r"^`out_dir`: 'd' holds 'thesis\.txt'.*overwrite=True") as info:
        write_run("d", scenario, result)
    assert isinstance(info.value, VaripoleError) and isinstance(info.value, OSError)
    assert _tree(work / "d") == {"thesis.txt": b"x"}
    write_run("d", scenario, result, overwrite=True)
    assert sorted(_tree(work / "d")) == [MANIFEST, "summary.json", "trajectory.csv"]


# --- 2. the swap: atomic, signals blocked, recovered, one writer ------------------------------

def _previous_output(work: Path) -> dict[str, bytes]:
    assert _run(_quick(work), "d") == 0
    return _tree(work / "d")


@pytest.mark.skipif(_outdir._renameat2() is None, reason="no renameat2 in this C library")
def test_the_swap_is_one_rename_exchange_where_linux_has_it(work, monkeypatch):
    before = _previous_output(work)
    calls = []
    real = _outdir._exchange
    monkeypatch.setattr(_outdir, "_exchange", lambda a, b: calls.append((a.name, b.name)) or real(a, b))
    monkeypatch.setattr(os, "rename", lambda *a: pytest.fail("renamed instead of exchanged"))
    (work / "q2.toml").write_text((work / "quick.toml").read_text().replace("duration = 1.0", "duration = 0.5"))
    assert _run(work / "q2.toml", "d") == 0
    assert len(calls) == 1 and calls[0][1] == "d" and re.fullmatch(r"\.d\.varipole-\d+-[0-9a-f]{8}\.tmp", calls[0][0])
    assert _tree(work / "d") != before
    assert sorted(os.listdir(work)) == ["d", "q2.toml", "quick.toml"]


def test_without_rename_exchange_two_renames_replace_the_folder(work, monkeypatch):
    before = _previous_output(work)
    monkeypatch.setattr(_outdir, "_exchange", lambda a, b: False)
    (work / "q2.toml").write_text((work / "quick.toml").read_text().replace("duration = 1.0", "duration = 0.5"))
    assert _run(work / "q2.toml", "d") == 0
    assert _tree(work / "d") != before and "0.5" in (work / "d" / "summary.json").read_text()
    assert sorted(os.listdir(work)) == ["d", "q2.toml", "quick.toml"]


@pytest.mark.parametrize("code", [errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP])
def test_a_file_system_refusing_the_exchange_means_fall_back(tmp_path, monkeypatch, code):
    def refusing(*args):
        ctypes.set_errno(code)
        return -1

    monkeypatch.setattr(_outdir, "_renameat2", lambda: refusing)
    assert _outdir._exchange(tmp_path / "a", tmp_path / "b") is False


def test_sigint_and_sigterm_are_blocked_during_the_swap(work, monkeypatch):
    _previous_output(work)
    masks = []
    real = _outdir._swap
    monkeypatch.setattr(_outdir, "_swap", lambda *a: masks.append(signal.pthread_sigmask(signal.SIG_BLOCK, [])) or real(*a))
    assert _run(_quick(work), "d") == 0
    assert len(masks) == 1 and {signal.SIGINT, signal.SIGTERM} <= masks[0]
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


def test_an_old_copy_left_by_a_dead_run_without_the_folder_is_restored(work):
    before = _previous_output(work)
    dead = _dead_pid()
    os.rename(work / "d", work / f".d.varipole-{dead}.old")  # a SIGKILL between the two renames
    (work / f".d.varipole-{dead}-0123abcd.tmp").mkdir()
    assert _run(DATA / "rest-start.toml", "d") == 1  # this run fails: the previous results must be back
    assert _tree(work / "d") == before
    assert sorted(os.listdir(work)) == ["d", "quick.toml"]


def test_a_second_writer_is_refused_with_one_line(work, capsys):
    before = _previous_output(work)
    with _outdir.OutputFolder("d"):
        assert _run(_quick(work), "d") == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert err[0] == (f"varipole: error: `--out`: 'd' is being written by another varipole process (pid {os.getpid()}); "
                      "wait for it to end, or choose another folder.")  # fmt: skip
    assert _tree(work / "d") == before
    assert sorted(os.listdir(work)) == ["d", "quick.toml"]  # the lock file is removed when done


# --- 3. signals and what dead processes leave ----------------------------------------------------

def test_leftovers_of_dead_varipole_processes_are_removed_and_nothing_else(work, tmp_path, monkeypatch):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    dead, live = _dead_pid(), os.getppid()
    stale = [f".d.varipole-{dead}-0123abcd.tmp"]
    kept = [f".d.varipole-{live}-0123abcd.tmp", f".d.varipole-{dead}-0123abc.tmp", f".e.varipole-{dead}-0123abcd.tmp",
            f".d.varipole-{dead}-0123abcd.tmp.bak", "thesis"]  # fmt: skip
    for name in stale + kept:
        (work / name).mkdir()
    for name in (f"varipole-{dead}-abc_1234", f"varipole-{live}-abc_1234", f"varipole-{dead}-notes", "mine"):
        (scratch / name).mkdir()
    assert _run(_quick(work), "d") == 0
    assert sorted(os.listdir(work)) == sorted(["d", "quick.toml", *kept])
    assert sorted(os.listdir(scratch)) == sorted([f"varipole-{live}-abc_1234", f"varipole-{dead}-notes", "mine"])


def _cli(*args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1] / "src"),
                                                        os.environ.get("PYTHONPATH", "")])}  # fmt: skip
    return subprocess.Popen([sys.executable, "-m", "varipole", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


@pytest.mark.parametrize(("signum", "status", "line"), [(signal.SIGTERM, 143, "varipole: terminated"),
                                                         (signal.SIGINT, 130, "varipole: interrupted")])  # fmt: skip
def test_a_signal_during_the_run_exits_with_one_line_and_keeps_the_previous_output(work, signum, status, line):
    before = _previous_output(work)
    long = _quick(work, "long", duration=600.0)
    proc = _cli("run", long, "--out", "d", "--no-plots", "--backend", "numpy", cwd=work)
    deadline = time.monotonic() + 60
    while not (work / ".d.varipole.lock").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == status and _lines(stderr) == [line], stderr
    assert _tree(work / "d") == before
    assert sorted(os.listdir(work)) == ["d", "long.toml", "quick.toml"]


# --- 4. an interrupt a library swallows still stops the run -----------------------------------

class _SignalsWhenCollected:
    def __init__(self, signum):
        self.signum = signum

    def __del__(self):
        os.kill(os.getpid(), self.signum)
        time.sleep(0.05)


def _swallowed(signum):  # what llvmlite did to a KeyboardInterrupt during the numba cache write
    try:
        os.kill(os.getpid(), signum)
        time.sleep(0.05)
    except BaseException:
        pass


def _unraisable(signum):  # raised in a __del__: Python prints "Exception ignored in ..." and goes on
    obj = _SignalsWhenCollected(signum)
    del obj


def _converted(signum):  # a library that wraps every exception, as type.__new__ does in __set_name__
    try:
        os.kill(os.getpid(), signum)
        time.sleep(0.05)
    except BaseException as exc:
        raise RuntimeError("wrapped") from exc


@pytest.mark.parametrize("how", [_swallowed, _unraisable, _converted], ids=lambda f: f.__name__.strip("_"))
@pytest.mark.parametrize(("signum", "status", "line"), [(signal.SIGINT, 130, "varipole: interrupted"),
                                                         (signal.SIGTERM, 143, "varipole: terminated")])  # fmt: skip
def test_a_signal_a_library_swallows_stops_the_run_before_writing(work, monkeypatch, capsys, signum, status, line, how):
    before = _previous_output(work)
    original = Scenario.simulate

    def simulate(self, *a, **k):
        how(signum)
        return original(self, *a, **k)

    monkeypatch.setattr(Scenario, "simulate", simulate)
    monkeypatch.setattr(sys, "unraisablehook", sys.__unraisablehook__)  # Python's own, which prints to stderr
    capsys.readouterr()
    assert _run(_quick(work), "d") == status
    assert _lines(capsys.readouterr().err) == [line]
    assert _tree(work / "d") == before
    assert sorted(os.listdir(work)) == ["d", "quick.toml"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # main put the handlers back


# --- 11. bad targets, refused before simulating -----------------------------------------------

@pytest.mark.parametrize(
    ("make", "out", "message"),
    [
        (lambda w: (w / "real").mkdir() or (w / "link").symlink_to("real"), "link",
         "'link' is a symbolic link to a folder; varipole does not write through links"),
        (lambda w: (w / "link").symlink_to("nowhere"), "link", "'link' is a dangling symbolic link"),
        (lambda w: (w / "f").write_text("keep"), "f/out", "cannot create 'f/out': '{w}/f' is a file, not a folder."),
        (lambda w: (w / "f").write_text("keep"), "f/a/out", "cannot create 'f/a/out': '{w}/f' is a file, not a folder."),
        (lambda w: (w / "f").write_text("keep"), "f", "'f' exists and is not a folder."),
        (lambda w: None, "x" * 300, "the folder name 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx...' is 300 bytes long; "
         "at most 224 fit"),
        (lambda w: None, "", "must name a folder; got an empty string."),
    ],
    ids=["symlink-to-folder", "dangling-symlink", "parent-is-a-file", "ancestor-is-a-file", "a-file", "300-bytes",
         "empty"],
)  # fmt: skip
def test_bad_targets_are_refused_in_one_line_before_simulating(work, sims, capsys, make, out, message):
    make(work)
    scenario = _quick(work)
    before = sorted(os.listdir(work))
    assert _run(scenario, out) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("varipole: error: `--out`: "), err
    assert message.format(w=work) in err[0], err
    assert sims == [] and sorted(os.listdir(work)) == before


def test_a_folder_name_too_long_for_the_file_system_is_refused_before_simulating(work, sims, capsys):
    """Through `--out` (a scenario's `name`, the default folder, is at most 100 characters)."""
    assert main(["run", str(_quick(work, "quick")), "--no-plots", "--out", "n" * 300]) == 2
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and "is 300 bytes long; at most 224 fit" in err[0], err
    assert sims == [] and sorted(os.listdir(work)) == ["quick.toml"]


def test_compare_refuses_an_empty_out(work, capsys):
    assert main(["compare", "--out", ""]) == 2
    err = _lines(capsys.readouterr().err)
    assert err == ["varipole: error: `--out`: must name a folder; got an empty string."]


def _try(*command: str) -> bool:
    return subprocess.run(command, capture_output=True).returncode == 0


def test_an_immutable_folder_is_refused_before_simulating(work, sims, capsys):
    (work / "d").mkdir()
    if not shutil.which("chattr") or not _try("chattr", "+i", str(work / "d")):
        pytest.skip("cannot set the immutable flag here")
    try:
        assert _run(_quick(work), "d/out") == 2
    finally:
        _try("chattr", "-i", str(work / "d"))
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and f"'{work}/d' is not writable (no permission to write there, or it is immutable)" in err[0]
    assert sims == []


def test_a_read_only_file_system_is_refused_before_simulating(work, sims, capsys):
    (work / "ro").mkdir()
    if not _try("mount", "-t", "tmpfs", "-o", "ro", "none", str(work / "ro")):
        pytest.skip("cannot mount a read-only file system here")
    try:
        assert _run(_quick(work), "ro/out") == 2
    finally:
        _try("umount", str(work / "ro"))
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and f"'{work}/ro' is not writable (it is on a read-only file system)" in err[0], err
    assert sims == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in a read-only folder")
def test_a_read_only_folder_is_refused_before_simulating(work, sims, capsys):
    (work / "d").mkdir(mode=0o555)
    try:
        assert _run(_quick(work), "d/out") == 2
    finally:
        (work / "d").chmod(0o755)
    err = _lines(capsys.readouterr().err)
    assert len(err) == 1 and "is not writable" in err[0], err
    assert sims == []


def test_a_failure_to_write_is_a_failed_run_in_one_line(work, monkeypatch, capsys):
    before = _previous_output(work)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("varipole.export.write_csv", full)
    assert _run(_quick(work), "d") == 1
    assert _lines(capsys.readouterr().err) == ["varipole: run failed: could not write 'd': No space left on device."]
    assert _tree(work / "d") == before
    assert sorted(os.listdir(work)) == ["d", "quick.toml"]


@pytest.mark.slow
def test_sigterm_stops_compare_without_running_the_queued_runs(work):
    proc = _cli("compare", "--quick", "--jobs", "2", "--no-plots", "--out", "c", cwd=work)
    deadline = time.monotonic() + 60
    while not (work / ".c.varipole.lock").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(2)
    proc.send_signal(signal.SIGTERM)
    start = time.monotonic()
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143 and _lines(stderr) == ["varipole: terminated"], stderr
    assert time.monotonic() - start < 30  # the running tasks end (a few seconds); the full suite takes over a minute
    assert sorted(os.listdir(work)) == []
