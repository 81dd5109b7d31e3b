"""varipole sweep: the sweep file, seeded draws, batch runs against single runs, backends, resume, failures.

Oracles: numpy's generators seeded as the format documents, the scenario
reader and ``simulate`` called on ONE robot with the row's values set by hand
here, metrics recomputed here from that run's samples by plain loops, and
hashes of the results of other backends and chunk sizes.
"""

from __future__ import annotations

import hashlib
import math
import os
import signal
import zlib

import numpy as np
import pytest
import tomllib

pytest.importorskip("pyarrow")

from conftest import PAPER_PAIR, PAPER_X, PAPER_Y  # noqa: E402

from varipole import scenarios, simulate  # noqa: E402
from varipole._errors import OutputError, ScenarioError  # noqa: E402
from varipole._outdir import OutputFolder  # noqa: E402
from varipole.sweep import backends, load_sweep, read_results, run_sweep  # noqa: E402
from varipole.sweep.driver import make_plan  # noqa: E402
from varipole.sweep.run import run_chunk  # noqa: E402

#: A short paper-kinematic run (4 s), as a scenario file.
BASE = f"""
name = "short"
model = "kinematic"
duration = 4.0
dt = 0.001
sample_dt = 0.01
[trajectory]
x = "{PAPER_X}"
y = "{PAPER_Y}"
[poles]
x = {PAPER_PAIR!r}
[initial]
x = -0.1
y = 0.1
theta = -0.5
v = 0.05
""".replace("'", '"')

SWEEP = """
base = "short.toml"
runs = 6
seed = 11
[axes."initial.across"]
uniform = [-0.5, 0.5]
[axes."initial.heading"]
values = [-0.6, 0.0, 0.6]
[axes."poles.scale"]
factor = { values = [0.8, 1.5] }
[success]
tolerance = 0.02
"""


def _files(tmp_path, sweep=SWEEP, base=BASE):
    (tmp_path / "short.toml").write_text(base)
    path = tmp_path / "study.toml"
    path.write_text(sweep)
    return path


def _run(tmp_path, name="out", **options):
    sweep = load_sweep(tmp_path / "study.toml")
    out = OutputFolder(tmp_path / name, overwrite=options.pop("overwrite", False))
    with out:
        run_sweep(sweep, out, figures=False, progress=False, **options)
    return read_results(tmp_path / name)


def _csv_hash(folder) -> str:
    return hashlib.sha256((folder / "results.csv").read_bytes()).hexdigest()


def _col(table, name):
    return np.asarray(table.column(name).to_pylist())


# --- the file and the draws ---------------------------------------------------------------------

def test_draws_follow_the_documented_seeding(tmp_path):
    sweep = load_sweep(_files(tmp_path))
    rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(zlib.crc32(b"initial.across"),)))
    expected = rng.uniform(-0.5, 0.5, 6)
    rows = sweep.rows(0, sweep.count)
    assert sweep.count == 3 * 2 * 6
    for g in range(6):  # every grid point sees the same draws
        np.testing.assert_array_equal(rows["initial.across"][g * 6 : (g + 1) * 6], expected)
    heading = [-0.6, -0.6, 0.0, 0.0, 0.6, 0.6]  # the first grid axis is the slowest
    np.testing.assert_array_equal(rows["initial.heading"][::6], heading)
    np.testing.assert_array_equal(rows["poles.scale.factor"][::6], [0.8, 1.5] * 3)


def test_bounded_normal_draws_stay_within_the_bounds(tmp_path):
    text = SWEEP + '[axes."control.v_min"]\nnormal = [0.02, 0.05]\nbounds = [0.01, 0.03]\n'
    sweep = load_sweep(_files(tmp_path, text))
    v = sweep.rows(0, sweep.count)["control.v_min"]
    assert v.min() >= 0.01 and v.max() <= 0.03 and len(np.unique(v)) == 6


@pytest.mark.parametrize(
    "extra, field",
    [
        ('[axes."robot.colour"]\nvalues = [1]\n', "axes.robot.colour"),
        ('[axes."plant.mass"]\nvalues = [1.0]\nuniform = [1, 2]\n', "axes.plant.mass"),
        ('[axes."plant.mass"]\nvalues = [-1.0]\n', "axes.plant.mass"),
        ('[axes."limits.wheel_speed"]\nfactor = { values = [1.1] }\n', "axes.limits.wheel_speed.factor"),
        ('[axes."plant.mass"]\nuniform = [2.0, 1.0]\n', "axes.plant.mass.uniform"),
        ('[axes."control.delay"]\nuniform = [0, 2]\n', "axes.control.delay.uniform"),
        ('[axes."initial.x"]\nvalues = [0.0]\n', "axes.initial.across"),
        ('[success]\ntolerance = -1\n', "success"),
    ],
)
def test_a_broken_rule_names_its_key(tmp_path, extra, field):
    with pytest.raises(ScenarioError) as info:
        load_sweep(_files(tmp_path, SWEEP.replace("[success]\ntolerance = 0.02\n", "") + extra))
    assert info.value.field.startswith(field)


def test_random_axes_need_a_seed(tmp_path):
    with pytest.raises(ScenarioError, match="seed"):
        load_sweep(_files(tmp_path, SWEEP.replace("seed = 11\n", "")))


# --- rows against independent single runs ---------------------------------------------------------

def _single(tmp_path, row):
    """The run of one row, set up here by hand and simulated alone."""
    data = tomllib.loads(BASE)
    s = row["poles.scale.factor"]
    data["poles"]["x"] = [f"{s!r}*({e})" for e in PAPER_PAIR]
    sc = scenarios.from_dict(data)
    # desired point and heading at t = 0 from the paper's trajectory, written out: x' = 0.15, y' = 0
    theta_d = math.atan2(0.0, 0.15)
    y0 = np.array([-row["initial.across"] * math.sin(theta_d), row["initial.across"] * math.cos(theta_d),
                   theta_d + row["initial.heading"]])  # fmt: skip
    return simulate(sc.plant(), sc.controller(), y0, np.array([0.05]), duration=4.0, dt=1e-3, sample_dt=0.01)


@pytest.mark.parametrize("run", [0, 13, 35])
def test_a_row_equals_its_single_run(tmp_path, run):
    _files(tmp_path)
    table = _run(tmp_path, chunk_size=16).to_pylist()
    row = table[run]
    assert row["run"] == run
    one = _single(tmp_path, row)
    e = np.hypot(one.signals["e1"], one.signals["e2"])
    above = [k for k in range(len(e)) if not e[k] <= 0.02]
    settled = not above or above[-1] < len(e) - 1
    assert row["success"] == settled
    if settled:
        start = above[-1] + 1 if above else 0
        assert row["settling_time"] == pytest.approx(one.t[start], abs=1e-12)
        assert row["rms_error_settled"] == pytest.approx(math.sqrt(np.mean(e[start:] ** 2)), rel=1e-12)
        assert row["peak_error_settled"] == pytest.approx(max(e[start:]), rel=1e-12)
    assert row["max_error"] == pytest.approx(max(e), rel=1e-12)
    assert row["effort"] == pytest.approx(float(np.sum(one.u**2)) * 0.01, rel=1e-12)
    assert row["peak_omega"] == pytest.approx(float(np.max(np.abs(one.u[:, 1]))), rel=1e-12)


def test_a_dynamic_row_with_a_heavier_plant_equals_its_single_run(tmp_path):
    (tmp_path / "study.toml").write_text('base = "paper-dynamic"\nruns = 2\nseed = 4\n'
                                         '[axes."plant.mass"]\nfactor = { uniform = [0.7, 1.3] }\n'
                                         '[axes."initial.speed"]\nvalues = [-0.05, 0.1]\n')  # fmt: skip
    row = _run(tmp_path).to_pylist()[3]  # grid point 1 (speed 0.1), draw 1
    rng = np.random.default_rng(np.random.SeedSequence(4, spawn_key=(zlib.crc32(b"plant.mass"),)))
    factor = rng.uniform(0.7, 1.3, 2)[1]
    assert row["plant.mass.factor"] == factor and row["plant.mass"] == pytest.approx(10.0 * factor, rel=1e-15)
    data = dict(scenarios.builtin("paper-dynamic").source)
    data["plant"] = {"mass": 10.0 * factor}
    sc = scenarios.from_dict(data)
    y0 = np.array([-0.1, 0.1, -0.5, 0.15 + 0.1, 0.0])  # desired speed at t = 0: x'(0) = 0.15, y'(0) = 0
    one = simulate(sc.plant(), sc.controller(), y0, np.array([0.0]), duration=20.0, dt=1e-3, sample_dt=0.01)
    e = np.hypot(one.signals["e1"], one.signals["e2"])
    assert row["max_error"] == pytest.approx(e.max(), rel=1e-12)
    assert row["final_error"] == pytest.approx(e[-1], rel=1e-9, abs=1e-15)
    assert row["peak_tau_r"] == pytest.approx(np.abs(one.u[:, 0]).max(), rel=1e-12)


NOISY = BASE.replace("duration = 4.0", "duration = 2.0") + "[control]\nrate = 50.0\n[sensors]\nx = 0.002\ntheta = 0.01\n"


def test_noisy_runs_batch_yet_each_equals_its_single_run_with_its_seed(tmp_path):
    text = 'base = "short.toml"\nruns = 3\nseed = 9\n[axes."initial.across"]\nvalues = [0.0, 0.3]\n'
    _files(tmp_path, text, NOISY)
    whole = _run(tmp_path, "a", chunk_size=6).to_pylist()
    _run(tmp_path, "b", chunk_size=4)
    assert _csv_hash(tmp_path / "a") == _csv_hash(tmp_path / "b")
    seeds = [r["sensors.seed"] for r in whole]
    assert len(set(seeds)) == 6  # every run its own noise
    row = whole[4]
    sc = scenarios.from_dict({**tomllib.loads(NOISY), "sensors": {"x": 0.002, "theta": 0.01,
                                                                                  "seed": row["sensors.seed"]}})
    y0 = np.array([0.0, 0.3, -0.5])  # the desired point at t = 0 plus 0.3 m across (desired heading 0); base theta
    one = simulate(sc.plant(), sc.controller(), y0, np.array([0.05]), duration=2.0, dt=1e-3, sample_dt=0.01,
                   control=sc.control, sensors=sc.sensors)  # fmt: skip
    e = np.hypot(one.signals["e1"], one.signals["e2"])
    assert row["max_error"] == pytest.approx(e.max(), rel=1e-12)
    assert row["final_error"] == pytest.approx(e[-1], rel=1e-9)


# --- one bad robot ---------------------------------------------------------------------------------

def test_simulate_stops_a_singular_robot_and_runs_the_others_on():
    sc = scenarios.from_dict({**tomllib.loads(BASE), "control": {"low_speed": "none"}})
    y0 = np.array([[-0.1, 0.1, -0.5]] * 3)
    c0 = np.array([[0.05], [0.0], [0.05]])  # robot 1 starts at zero speed: the law divides by it
    batch = simulate(sc.plant(), sc.controller(), y0, c0, duration=1.0, on_failure="stop")
    assert batch.info["failed"].tolist() == [False, True, False]
    (failure,) = batch.info["failures"]
    assert failure.index == (1,) and 0 < failure.time <= 0.01 and "speed" in failure.cause
    alone = simulate(sc.plant(), sc.controller(), y0[2], c0[2], duration=1.0)
    np.testing.assert_array_equal(batch.y[2], alone.y)
    assert np.isnan(batch.y[1, 1:]).all()


def test_simulate_on_failure_names_its_values():
    sc = scenarios.from_dict(tomllib.loads(BASE))
    with pytest.raises(ScenarioError, match="`on_failure`: must be one of 'raise', 'stop'; got 'skip'"):
        simulate(sc.plant(), sc.controller(), *sc.initial_state(), duration=0.1, on_failure="skip")


def test_noise_seeds_give_each_robot_the_noise_of_its_seed_alone():
    import dataclasses

    sc = scenarios.from_dict(tomllib.loads(NOISY))
    y0, c0 = sc.initial_state()
    kw = dict(duration=0.5, control=sc.control)
    batch = simulate(sc.plant(), sc.controller(), np.tile(y0, (3, 1)), c0, sensors=sc.sensors,
                     noise_seeds=[3, 4, 5], **kw)  # fmt: skip
    assert batch.info["seed"] == [3, 4, 5]
    for i, seed in enumerate([3, 4, 5]):
        alone = simulate(sc.plant(), sc.controller(), y0, c0, sensors=dataclasses.replace(sc.sensors, seed=seed), **kw)
        np.testing.assert_allclose(batch.y[i], alone.y, rtol=0, atol=1e-15)
    assert not np.array_equal(batch.y[0], batch.y[1])


def test_signals_false_keeps_the_errors_and_commands():
    sc = scenarios.from_dict(tomllib.loads(BASE))
    y0 = np.array([[-0.1, 0.1, -0.5], [0.2, -0.3, 0.4]])
    full = simulate(sc.plant(), sc.controller(), y0, np.array([0.05]), duration=1.0)
    lean = simulate(sc.plant(), sc.controller(), y0, np.array([0.05]), duration=1.0, signals=False)
    assert sorted(lean.signals) == ["e1", "e2"]
    for k in ("e1", "e2"):
        np.testing.assert_array_equal(lean.signals[k], full.signals[k])
    np.testing.assert_array_equal(lean.u, full.u)


def test_a_failed_run_is_a_row_with_its_reason(tmp_path):
    text = ('base = "short.toml"\n[axes."control.low_speed"]\nvalues = ["none"]\n'
            '[axes."initial.v"]\nvalues = [0.05, 0.0]\n')  # fmt: skip
    _files(tmp_path, text)
    table = _run(tmp_path).to_pylist()
    assert [r["failed"] for r in table] == [False, True]
    assert table[0]["success"] and not table[1]["success"]
    assert "singular at zero speed" in table[1]["failure"] and table[1]["failed_at"] <= 0.01


# --- backends, chunking, resume --------------------------------------------------------------------

def test_processes_and_chunk_sizes_give_the_same_bits(tmp_path):
    _files(tmp_path)
    _run(tmp_path, "a", chunk_size=100)
    _run(tmp_path, "b", chunk_size=7, jobs=2)
    assert _csv_hash(tmp_path / "a") == _csv_hash(tmp_path / "b")


@pytest.mark.slow  # about 13 s: two worker processes start and load numba
def test_local_dask_cluster_gives_the_same_bits(tmp_path):
    pytest.importorskip("distributed")
    _files(tmp_path)
    _run(tmp_path, "a", chunk_size=100)
    _run(tmp_path, "c", chunk_size=10, local_cluster=2)
    assert _csv_hash(tmp_path / "a") == _csv_hash(tmp_path / "c")


def test_a_killed_dask_worker_loses_no_chunk(tmp_path):
    distributed = pytest.importorskip("distributed")
    sweep = load_sweep(_files(tmp_path))
    plan = make_plan(sweep)
    tasks = [(i, sweep.rows(6 * i, 6 * i + 6)) for i in range(6)]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cl:
        pids = [nanny.pid for nanny in cl.workers.values()]  # no second client in this process: one event loop
        got = {}
        for index, cols in backends.dask_cluster(plan, iter(tasks), scheduler=cl.scheduler_address,
                                                 say=lambda _: None):  # fmt: skip
            if not got:
                os.kill(pids[0], signal.SIGKILL)  # a worker dies with chunks in flight
            got[index] = cols
    assert sorted(got) == list(range(6))
    for index, rows in tasks:
        np.testing.assert_array_equal(got[index]["max_error"], run_chunk(plan, rows)["max_error"])


def _interrupt_after(monkeypatch, n_chunks):
    """The in-process backend interrupted (SIGINT's exception) after ``n_chunks`` chunks."""
    real = backends.in_process

    def interrupted(plan, tasks):
        for n, item in enumerate(real(plan, tasks)):
            if n == n_chunks:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(backends, "in_process", interrupted)


def test_resume_runs_only_the_missing_chunks(tmp_path, monkeypatch):
    _files(tmp_path)
    _run(tmp_path, "whole", chunk_size=8)
    calls = []
    _interrupt_after(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, "out", chunk_size=8)
    assert not (tmp_path / "out").exists()
    with pytest.raises(OutputError, match="--resume"):
        _run(tmp_path, "out", chunk_size=8)

    def counting(plan, tasks):
        for index, rows in tasks:
            calls.append(index)
            yield index, run_chunk(plan, rows)

    monkeypatch.setattr(backends, "in_process", counting)
    _run(tmp_path, "out", chunk_size=8, resume=True)
    assert len(calls) == math.ceil(36 / 8) - 2
    assert _csv_hash(tmp_path / "out") == _csv_hash(tmp_path / "whole")
    assert not (tmp_path / ".out.sweep-partial").exists()


def test_resume_refuses_chunks_of_another_chunk_size(tmp_path, monkeypatch):
    _files(tmp_path)
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, "out", chunk_size=8)
    monkeypatch.undo()
    with pytest.raises(OutputError, match="chunk size"):
        _run(tmp_path, "out", chunk_size=9, resume=True)


def test_an_interruption_before_any_chunk_leaves_nothing(tmp_path, monkeypatch):
    _files(tmp_path)
    _interrupt_after(monkeypatch, 0)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, "out", chunk_size=8)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.toml", "study.toml"]


def test_saved_trajectories_start_at_the_initial_state(tmp_path):
    _files(tmp_path)
    rows = _run(tmp_path, save_every=50).to_pylist()
    for row in rows[:3]:
        t, x, y, theta, e1, e2 = row["trajectory"][0]
        assert (t, x, theta) == (0.0, 0.0, row["initial.heading"]) and y == row["initial.across"]
        assert len(row["trajectory"]) == 400 // 50 + 1


# --- the command ----------------------------------------------------------------------------------

def test_cli_sweep_writes_results_the_sweep_file_and_versions(tmp_path, capsys):
    from varipole.cli import main

    path = _files(tmp_path)
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 0
    for name in ("results.parquet", "results.csv", "sweep.toml", "versions.json", "summary.json",
                 "base-short.toml", "figures/distributions.png"):  # fmt: skip
        assert (tmp_path / "o" / name).is_file(), name
    assert (tmp_path / "o" / "sweep.toml").read_text() == SWEEP
    assert "36 runs of short.toml (seed 11)" in capsys.readouterr().out


def test_cli_bad_sweep_file_is_one_line_naming_the_key(tmp_path, capsys):
    from varipole.cli import main

    path = _files(tmp_path, SWEEP.replace("uniform = [-0.5, 0.5]", "uniform = [0.5, -0.5]"))
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "axes.initial.across.uniform" in err[0]


def test_a_missing_pyarrow_is_named_before_anything_runs(tmp_path, monkeypatch):
    import builtins

    from varipole._errors import MissingDependency

    sweep = load_sweep(_files(tmp_path))
    real_import = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.split(".")[0] == "pyarrow":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    with OutputFolder(tmp_path / "o") as out, pytest.raises(MissingDependency, match=r"varipole\[sweep\]"):
        run_sweep(sweep, out, figures=False, progress=False)
    assert not (tmp_path / ".o.sweep-partial").exists()


def test_heat_map_cells_hold_the_success_rate_of_their_runs(tmp_path):
    from varipole.sweep.figures import heat_map_data

    _files(tmp_path)
    table = _run(tmp_path)
    sweep = load_sweep(tmp_path / "study.toml")
    data = heat_map_data(table, sweep, "initial.heading", "poles.scale")
    rows = table.to_pylist()
    assert data["rows"].tolist() == [-0.6, 0.0, 0.6]
    for i, h in enumerate([-0.6, 0.0, 0.6]):
        for j, s in enumerate(sorted({r["poles.scale"] for r in rows})):
            cell = [r["success"] for r in rows if r["initial.heading"] == h and r["poles.scale"] == s]
            assert len(cell) == 6 and data["success_rate"][i, j] == sum(cell) / 6


def test_figures_name_the_count_and_seed(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from varipole.sweep.figures import save_figures

    _files(tmp_path)
    table = _run(tmp_path)
    sweep = load_sweep(tmp_path / "study.toml")
    captions = []
    import matplotlib.figure

    real = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kwargs):
        captions.append(" ".join(t.get_text() for t in fig.texts))
        return real(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    written = save_figures(tmp_path / "figs", table, sweep)
    assert len(written) == 3 and all(p.stat().st_size > 0 for p in written)
    assert all("36 runs" in c and "seed 11" in c for c in captions)
