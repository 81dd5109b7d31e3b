"""The ``varipole`` command: a thin layer over the library.

Exit status: 0 on success, 2 on bad input (one line on stderr, no
traceback), a refused ``--out`` folder (also one another varipole is
writing) included; 1 on a failure while running or an internal error (one
line; ``varipole --debug COMMAND`` adds the traceback); 130 on SIGINT and
143 on SIGTERM (one line; the previous output is left as it was). Warnings
are one line each, ``varipole: warning: ...``; numpy's floating-point
warnings are not shown (a failure's one line says what happened).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import signal
import sys
import traceback
import warnings
from pathlib import Path
from typing import Iterator, Sequence

from . import __version__
from ._errors import OutputError, ResourceError, SimulationError, VaripoleError, VaripoleWarning
from ._outdir import OutputFolder, Terminated, catch_signals, check_signals, received, scratch_folder

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _BadInput(Exception):
    pass


def _load(spec: str, option: str = ""):
    """The scenario ``spec`` (a built-in name or a path); errors as bad input, prefixed with ``option``."""
    from .scenarios import load

    try:
        return load(spec)
    except VaripoleError as exc:
        raise _BadInput(f"{option} {spec!r}: {exc}" if option else str(exc)) from None


def _out_folder(args: argparse.Namespace, default: Path, inputs: Sequence[str]) -> OutputFolder:
    """The checked ``--out`` folder (not locked yet); ``inputs`` are files it may not hold."""
    out = args.out if args.out is not None else default
    return OutputFolder(out, overwrite=args.overwrite, protect=[f for f in inputs if Path(f).is_file()],
                        field="--out", overwrite_option="--overwrite", command=args.command_line)  # fmt: skip


@contextlib.contextmanager
def _writing(out: OutputFolder) -> Iterator[None]:
    """A failure to write the output (disk full...) is a failed run, in one line."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise VaripoleError(f"could not write {out.shown!r}: {exc.strerror or exc}.") from None


def _print_rows(rows: list[tuple[str, str]]) -> None:
    """A two-column summary table."""
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenarios import builtin, builtin_names

    names = builtin_names()
    width = max(len(n) for n in names)
    for n in names:
        sc = builtin(n)
        print(f"{n:<{width}}  {sc.model:<9}  {sc.description}")
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    import shutil

    from .export import write_run

    scenario = _load(args.scenario)
    out = _out_folder(args, Path("varipole-out") / scenario.name, [args.scenario])
    if args.gif and (scenario.plant_kind != "mujoco" or args.no_plots):
        raise _BadInput('`--gif`: renders a run on MuJoCo (plant = "mujoco") into figures/run.gif; '
                        "not with `--no-plots`.")  # fmt: skip
    max_memory = _max_memory(args.max_memory)
    _note_long_run(scenario, max_memory)
    ideal = None  # the ideal-model run of a scenario simulated on another plant
    with out, scratch_folder() as scratch:
        gif = scratch / "run.gif" if args.gif else None
        figures = None
        if not args.no_plots:
            from .plots import save_run_figures

            def figures(folder: Path) -> None:
                save_run_figures(folder, scenario, result, ideal=ideal)
                if gif is not None:
                    shutil.move(gif, folder / "run.gif")

        try:
            if scenario.plant_kind == "mujoco":
                with _mujoco_warnings() as mujoco_said:
                    result = scenario.simulate(video=gif, max_memory=max_memory)
                ideal = scenario.on_model().simulate(method=args.method, backend=args.backend, max_memory=max_memory)
            else:
                mujoco_said = []
                result = scenario.simulate(method=args.method, backend=args.backend, max_memory=max_memory)
        except SimulationError as exc:  # a diverged run: say if the poles were the cause
            from .export import stability

            unstable = " and ".join(keys for keys, _ in _unstable(stability(scenario)))
            if unstable:
                raise SimulationError(f"{exc}; the PD-eigenvalues of {unstable} are NOT shown stable on "
                                      f"[0, {scenario.duration:g}] s (see `varipole gains`)") from exc  # fmt: skip
            raise
        check_signals()  # an interrupt a library swallowed still stops the run here
        with _writing(out):
            data = write_run(out, scenario, result, backend=args.backend, figures=figures)
    for text in dict.fromkeys(mujoco_said):
        _warn(f"MuJoCo: {text}")
    stability = data["stability"]
    for keys, verdict in _unstable(stability):
        _warn(f"the PD-eigenvalues of {keys} are {verdict}")
    m = data["metrics"]
    rows = [
        ("scenario", f"{scenario.name} ({scenario.model}, {scenario.duration:g} s, {result.method})"),
        ("max |e| (m)", _num(m["max_error"], ".3e")),
        ("rms |e| (m)", _num(m["rms_error"], ".3e")),
        (f"max |e| t>={m['settle_time']:g} s (m)", _num(m["max_error_after_settle"], ".3e")),
        ("final (e1, e2) (m)", f"({_num(m['final_error']['e1'], '.3e')}, {_num(m['final_error']['e2'], '.3e')})"),
        ("peaks", ", ".join(f"{k} {_num(v, '.3g')}" for k, v in m["peaks"].items())),
        *(
            [("control", f"sampled, period {data['run']['control_period_s']:g} s, saturated "
                         f"{_num(m['saturated_fraction'], '.1f', scale=100)} % of samples, noise seed {data['run']['seed']}")]
            if data["run"]["sampled"] else []
        ),  # fmt: skip
        *(
            [(f"ideal model: max |e| t>={m['settle_time']:g} s (m)",
              _num(ideal.max_error(after=scenario.settle_time), ".3e"))]
            if ideal is not None else []
        ),  # fmt: skip
        ("stability", ", ".join(f"{axis} {'stable' if r['stable'] else 'NOT shown stable'}"
                                for axis, r in stability.items()) + f" on [0, {scenario.duration:g}] s"),
        ("wall time (s)", f"{result.wall_time:.3f}"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
    return EXIT_OK


def _unstable(stability: dict) -> list[tuple[str, str]]:
    """``(keys, verdict)`` of each axis of :func:`varipole.export.stability` not shown stable (one for shared poles)."""
    shared = stability["x"] == stability["y"]
    return [
        ("poles.x and poles.y" if shared else f"poles.{axis}", r["verdict"])
        for axis, r in ((("x", stability["x"]),) if shared else stability.items())
        if not r["stable"]
    ]


def _warn(text: str) -> None:
    print(f"varipole: warning: {text}", file=sys.stderr)


@contextlib.contextmanager
def _mujoco_warnings() -> Iterator[list[str]]:
    """MuJoCo's warnings collected into the list yielded instead of printed.

    MuJoCo prints a warning (e.g. "Nan, Inf or huge value in QPOS") as
    several lines on stderr; the simulator reads the same warnings from
    MuJoCo's counters and fails with one line, so the text is only shown
    (one line each) if the run succeeds.
    """
    said: list[str] = []
    try:
        import mujoco
    except ImportError:  # the simulator says how to install it
        yield said
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda text: said.append(" ".join(str(text).split())))
    try:
        yield said
    finally:
        mujoco.set_mju_user_warning(previous)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """:func:`warnings.showwarning` for the command line: ``varipole: warning: ...``, one line."""
    kind = "" if issubclass(category, VaripoleWarning) else f"{category.__name__}: "
    _warn(kind + " ".join(str(message).split()))


def _num(value: object, spec: str, *, scale: float = 1.0) -> str:
    """A summary number (times ``scale``); ``nan`` for a metric the JSON holds as null (non-finite), never an error."""
    import math

    x = math.nan if value is None else scale * float(value)  # type: ignore[arg-type]
    return format(x, spec) if math.isfinite(x) else str(x)


def _max_memory(value: str | None) -> int | None:
    """The ``--max-memory`` option in bytes, or ``None``."""
    if value is None:
        return None
    from ._numbers import byte_size

    try:
        return byte_size(value, "--max-memory")
    except VaripoleError as exc:
        raise _BadInput(str(exc)) from None


def _note_long_run(scenario, max_memory: int | None) -> None:
    """Refuse a run too large for the memory; before one of more than ``LONG_RUN_STEPS`` steps, one line on its size."""
    from .simulation import LONG_RUN_STEPS, scenario_size

    size = scenario_size(scenario)
    size.check(max_memory)
    if size.steps > LONG_RUN_STEPS:
        print(f"varipole: note: a long run, {size.describe()} (raise `dt` or `sample_dt`, or shorten `duration`, "
              "for a quicker one)", file=sys.stderr, flush=True)  # fmt: skip


def _time(value: float, option: str, message: str) -> float:
    """A time option's value if it is finite and >= 0, else ``message`` as the one line."""
    from ._numbers import real

    try:
        return real(value, option, nonnegative=True)
    except VaripoleError:
        raise _BadInput(f"`{option}`: {message}.") from None


def _cmd_gains(args: argparse.Namespace) -> int:
    import numpy as np

    from .spectral import check_stability, gains

    scenario = _load(args.scenario)
    if args.at:
        times = [_time(t, "--at", f"times must be finite and >= 0; got {t!r}") for t in args.at]
    else:
        times = [scenario.duration * q for q in (0.0, 0.25, 0.5, 0.75, 1.0)]
    horizon = args.horizon or (0.0, scenario.duration)
    rule = f"must satisfy 0 <= T0 < T1, both finite; got {horizon[0]:g} {horizon[1]:g}"
    t0, t1 = (_time(t, "--horizon", rule) for t in horizon)
    if not t0 < t1:
        raise _BadInput(f"`--horizon`: {rule}.")
    n = scenario.order
    header = f"{'t (s)':>10}  " + "  ".join(f"{f'alpha{j}':>14}" for j in range(1, n + 1))
    for axis, poles in (("x", scenario.poles_x), ("y", scenario.poles_y)):
        try:
            alpha = gains(poles, np.array(times), field=f"poles.{axis}", finite=True)
            report = check_stability(poles, t0, t1)
        except VaripoleError as exc:
            raise _BadInput(str(exc).replace("`horizon`", "`--horizon`", 1)) from None
        print(f"axis {axis}: " + ", ".join(getattr(poles, "texts", [repr(poles)])))
        print(header)
        for t, row in zip(times, alpha):
            print(f"{t:>10.4g}  " + "  ".join(f"{a:>14.8g}" for a in row))
        print(report.verdict())
        print()
    return EXIT_OK


def _names(value: str | None, option: str) -> list[str] | None:
    """A comma-separated list of names, or ``None`` if the option was not given."""
    if value is None:
        return None
    names = [n.strip() for n in value.split(",") if n.strip()]
    if not names:
        raise _BadInput(f"`{option}`: must name at least one; got {value!r}.")
    return names


def _whole(value: str, option: str, minimum: int) -> int:
    try:
        n = int(value)
    except ValueError:
        n = minimum - 1
    if n < minimum:
        raise _BadInput(f"`{option}`: must be a whole number >= {minimum}; got {value!r}.")
    return n


def _cmd_compare(args: argparse.Namespace) -> int:
    import os

    # many tiny linear-algebra problems in `jobs` processes: BLAS threads would only contend (before numpy loads)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from . import compare
    from .baselines import POLE_RULES

    out = _out_folder(args, Path("varipole-out") / "compare", args.trajectory or [])
    models = {"both": compare.MODELS, "kinematic": ("kinematic",), "dynamic": ("dynamic",)}
    if args.model not in models:
        raise _BadInput(f"`--model`: must be one of {', '.join(models)}; got {args.model!r}.")
    jobs = _whole(args.jobs, "--jobs", 1) if args.jobs is not None else os.cpu_count() or 1
    seed = _whole(args.seed, "--seed", 0) if args.seed is not None else compare.NOISE_SEED
    extra = []
    for path in args.trajectory or []:
        scenario = _load(path, "`--trajectory`")
        try:
            extra.append(compare.SuiteTrajectory.from_scenario(scenario, path, models[args.model]))
        except VaripoleError as exc:
            raise _BadInput(f"`--trajectory` {path!r}: {exc}") from None
    available = {t.name: t for t in compare.SUITE_TRAJECTORIES}
    for t in extra:
        if t.name in available:
            raise _BadInput(f"`--trajectory`: {t.source!r} is named {t.name!r}, which is taken; "
                            "rename it (its `name` key).")  # fmt: skip
        available[t.name] = t
    conditions = {c.name: c for c in compare.CONDITIONS}
    all_controllers = list(dict.fromkeys(k for m in compare.MODELS for k in compare.CONTROLLERS[m]))
    try:
        trajs = compare.select(_names(args.trajectories, "--trajectories"), list(available), "--trajectories")
        conds = compare.select(_names(args.conditions, "--conditions"), list(conditions), "--conditions")
        keys = compare.select(_names(args.controllers, "--controllers"), all_controllers, "--controllers")
        rules = compare.select(_names(args.rules, "--rules"), POLE_RULES, "--rules")
    except VaripoleError as exc:
        raise _BadInput(str(exc)) from None
    if args.controllers is None:
        keys = tuple(k for k in keys if k != "nmpc" or args.with_mpc)
    elif args.with_mpc and "nmpc" not in keys:
        keys = keys + ("nmpc",)
    if "nmpc" in keys:
        try:
            import casadi  # noqa: F401
        except ImportError:
            raise _BadInput("`--with-mpc`: the NMPC needs CasADi: pip install 'varipole[mpc]'.") from None
    interactive = sys.stderr.isatty()

    def progress(done: int, total: int, what: str) -> None:
        if interactive:
            print(f"\r[{done}/{total}] {what:<60}", end="" if done < total else "\n", file=sys.stderr, flush=True)

    with out:
        suite = compare.run_suite(
            trajectories=[available[n] for n in trajs], conditions=[conditions[n] for n in conds],
            models=models[args.model], controllers=keys, rules=None if args.rules is None else rules,
            quick=args.quick, seed=seed, jobs=jobs, progress=progress,
        )  # fmt: skip
        check_signals()
        figures = None
        if not args.no_plots:
            from .plots import save_compare_figures

            figures = save_compare_figures
        with _writing(out):
            compare.write_compare(out, suite, figures=figures)
    failed = [r for r in suite.runs if r.status != "ok"]
    rows = [
        ("runs", f"{len(suite.runs)} ({len(failed)} failed)"),
        ("trajectories", ", ".join(trajs)),
        ("conditions", ", ".join(conds)),
        ("controllers", ", ".join(dict.fromkeys(r.label for r in suite.runs))),
        ("wall time (s)", f"{suite.settings['wall_time_s']:.1f} ({jobs} job{'s' if jobs > 1 else ''})"),
        ("written to", out.shown),
    ]
    _print_rows(rows)
    return EXIT_OK


#: The identification API's argument names and the options that set them.
_IDENTIFY_OPTIONS = {"window": "--window", "torque_limit": "--torque-limit", "wheel_torque": "--torque-limit",
                     "wheel_radius": "--wheel-radius", "half_track": "--half-track", "floor.width": "--floor",
                     "floor.depth": "--floor", "max_speed": "--max-speed", "wheel_speed": "--wheel-speed",
                     "duration": "--duration", "rate": "--rate", "noise": "--noise",
                     "condition_target": "--condition-target", "floor": "--floor", "lateral": "--lateral",
                     "odom_topic": "--odom-topic", "effort_topic": "--effort-topic", "name": "--name",
                     "robot.wheel_radius": "--wheel-radius", "robot.half_track": "--half-track",
                     "wheel_speeds": "--fit-geometry"}  # fmt: skip


def _as_options(message: str) -> str:
    """A message of the identification API with its leading argument name spelled as the option."""
    for name, option in _IDENTIFY_OPTIONS.items():
        if message.startswith(f"`{name}`"):
            return f"`{option}`" + message[len(name) + 2 :]
    return message


def _cmd_identify(args: argparse.Namespace) -> int:
    """``varipole identify DATA`` (fit m, d, I) or ``varipole identify --plan`` (an excitation scenario)."""
    from . import identify as ident

    if args.plan:
        return _cmd_identify_plan(args, ident)
    if args.data is None:
        raise _BadInput("`DATA`: give a finished run's folder or a CSV file to identify, or --plan for an excitation.")
    try:
        bag = {"odom_topic": args.odom_topic, "effort_topic": args.effort_topic, "right_first": args.right_first}
        drive, known = ident.read_drive(args.data, torque_hold=args.torque_hold, bag=bag)
        lengths = {}
        geometry = ident.fit_geometry(drive) if args.fit_geometry else None
        for option, key in (("--wheel-radius", "wheel_radius"), ("--half-track", "half_track")):
            value = getattr(args, key) if getattr(args, key) is not None else known.get(key)
            if geometry is not None:
                value = (geometry[0] if key == "wheel_radius" else geometry[1]).value
            if value is None:
                raise _BadInput(f"`{option}`: is required for a CSV file or a bag (the fit takes r and b as measured), in m.")
            lengths[key] = value
        limit = args.torque_limit if args.torque_limit is not None else known.get("wheel_torque")
        result = ident.identify(drive, **lengths, torque_limit=limit, window=args.window, friction=args.friction,
                                 lateral=args.lateral)  # fmt: skip
    except VaripoleError as exc:  # bad data: one line naming the column or option
        raise _BadInput(_as_options(str(exc))) from None
    stem = Path(args.data.rstrip("/")).name
    stem = stem[: -len(".csv")] if stem.endswith(".csv") else stem
    data_path = Path(args.data)  # a folder's files too: the output may not replace the folder read
    inputs = [str(f) for f in data_path.iterdir() if f.is_file()] if data_path.is_dir() else [args.data]
    out = _out_folder(args, Path("varipole-out") / f"identify-{stem or 'data'}", inputs)
    with out:
        check_signals()
        with _writing(out):
            ident.write_identification(out, result, figures=not args.no_plots, geometry=geometry)
    for text in result.warnings:
        _warn(text)
    rows = [(name, f"{e.value:.6g} ± {e.std_error:.2g} {e.unit}  (95 %: {e.low:.6g} .. {e.high:.6g})")
            for name, e in (("mass m", result.mass), ("com offset d", result.com_offset), ("inertia I", result.inertia))]  # fmt: skip
    if geometry is not None:
        rows += [(name, f"{e.value:.6g} ± {e.std_error:.2g} m (from the wheel speeds; not propagated)")
                 for name, e in zip(("wheel radius r", "half track b"), geometry)]  # fmt: skip
    rows += [
        ("data", f"{drive.n} samples at {drive.rate:.4g} Hz, {drive.duration:.4g} s; window {result.window_s:.3g} s"
                 f"; {result.saturated} saturated samples, {result.excluded} windows excluded"),
        ("excitation", result.verdict),
        ("consistency", f"chi-square {result.consistency[0]:.3g}, p = {result.consistency[1]:.2g}"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
    print()
    print(ident.robot_toml(result), end="")
    return EXIT_OK


def _cmd_identify_plan(args: argparse.Namespace, ident) -> int:  # noqa: ANN001
    from .models import RobotParams

    robot = _load(args.robot, "`--robot`").robot if args.robot else RobotParams()
    if args.data is not None:
        raise _BadInput(f"`--plan`: plans a drive; it takes no DATA (got {args.data!r}).")
    try:
        from dataclasses import replace

        robot = replace(robot, **{k: getattr(args, k) for k in ("wheel_radius", "half_track") if getattr(args, k) is not None})
        plan = ident.plan_excitation(
            robot=robot, floor=tuple(args.floor), max_speed=args.max_speed, wheel_torque=args.torque_limit,
            wheel_speed=args.wheel_speed, duration=args.duration, rate=args.rate, noise=args.noise,
            condition_target=args.condition_target, name=args.name,
        )  # fmt: skip
    except VaripoleError as exc:
        raise _BadInput(_as_options(str(exc))) from None
    out = _out_folder(args, Path("varipole-out") / f"plan-{args.name}", [args.robot] if args.robot else [])
    with out:
        check_signals()
        with _writing(out):
            ident.write_plan(out, plan)
    pred = plan.predicted
    rows = [
        ("scenario", f"{Path(out.shown) / (args.name + '.toml')} (drive it: `varipole run` it, or reference.csv)"),
        ("drive", plan.scenario["description"]),
        ("peaks", ", ".join(f"{k} {v:.3g}" for k, v in plan.peaks.items())),
        ("condition number", f"{pred.condition_number:.3g} (target <= {args.condition_target:g})"),
        ("predicted std errors", ", ".join(f"{e.name} {100 * e.std_error / abs(e.value):.2g} %" for e in pred.estimates)
                                 + f" (noise {100 * args.noise:g} % of the RMS speeds)"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import load_sweep, run_sweep

    try:
        sweep = load_sweep(args.sweep)
    except VaripoleError as exc:
        raise _BadInput(f"{args.sweep!r}: {exc}") from None
    backends = [o for o, v in (("--jobs", args.jobs), ("--scheduler", args.scheduler),
                               ("--local-cluster", args.local_cluster)) if v is not None]  # fmt: skip
    if len(backends) > 1:
        raise _BadInput(f"`{backends[0]}` and `{backends[1]}`: choose one backend.")
    jobs = _whole(args.jobs, "--jobs", 1) if args.jobs is not None else None
    local = _whole(args.local_cluster, "--local-cluster", 1) if args.local_cluster is not None else None
    chunk = _whole(args.chunk_size, "--chunk-size", 1) if args.chunk_size is not None else None
    every = _whole(args.save_trajectories, "--save-trajectories", 1) if args.save_trajectories is not None else 0
    inputs = [args.sweep] + ([str(sweep.base_path)] if sweep.base_path is not None else [])
    out = _out_folder(args, Path("varipole-out") / f"sweep-{Path(args.sweep).stem}", inputs)
    with out:
        with _writing(out):
            summary = run_sweep(sweep, out, chunk_size=chunk or 1000, jobs=jobs, scheduler=args.scheduler,
                                local_cluster=local, resume=args.resume, save_every=every,
                                figures=not args.no_plots)  # fmt: skip
    _print_rows([
        ("sweep", f"{summary['count']} runs of {summary['base']} (seed {summary['seed']})"),
        ("success", f"{_num(summary['success_rate'], '.1f', scale=100)} % within {summary['tolerance_m']:g} m"),
        ("failed", str(summary["failed"])),
        ("median settling (s)", _num(summary["median_settling_time_s"], ".3g")),
        ("wall time (s)", f"{summary['wall_time_s']:.1f}"),
        ("written to", out.shown),
    ])  # fmt: skip
    return EXIT_OK


_OUT_HELP = ("output folder (default ./varipole-out/{}); replaced whole if varipole wrote it, "
             "a non-empty folder it did not write is refused")  # fmt: skip
_OVERWRITE_HELP = ("replace the --out folder even if varipole did not write it or it was changed since "
                   "(never the current folder, its parents, or the scenario's folder)")  # fmt: skip


def _cmd_ros(args: argparse.Namespace) -> int:
    from ._errors import ScenarioError
    from .ros import _cli

    scenario = _load(args.scenario)
    try:
        node = _cli.build(args, scenario)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    return _cli.run(node)


def _cmd_bag(args: argparse.Namespace) -> int:
    from ._errors import ScenarioError
    from .ros.bag import read_run, write_bag

    try:
        read_run(args.run_dir)
    except ScenarioError as exc:
        raise _BadInput(str(exc)) from None
    run_dir = Path(args.run_dir)
    base = run_dir.resolve()
    out = _out_folder(args, base.with_name(base.name + "-bag"), [str(run_dir / "summary.json")])
    with out, _writing(out):
        counts = write_bag(run_dir, out, storage=args.storage)
    print(f"bag {out.shown} ({args.storage}): " + ", ".join(f"{k} {n}" for k, n in counts.items()))
    return EXIT_OK


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="varipole",
        description="Trajectory tracking of differential-drive robots by differential flatness "
        "and time-varying (PD-spectral) pole assignment.",
    )
    p.add_argument("--version", action="version", version=f"varipole {__version__}")
    p.add_argument("--debug", action="store_true",
                   help="on an error, print the full traceback too (for bug reports); show warnings as Python does")  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="simulate a scenario and write its outputs",
                         description="Simulate SCENARIO; write trajectory.csv, summary.json and figures/.")  # fmt: skip
    run.add_argument("scenario", metavar="SCENARIO", help="a built-in name (see `varipole scenarios`) or a .toml path")
    run.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("<name>"))
    run.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    run.add_argument("--no-plots", action="store_true", help="skip the figures")
    run.add_argument("--gif", action="store_true",
                     help='render a MuJoCo run (plant = "mujoco") offscreen into figures/run.gif')  # fmt: skip
    run.add_argument("--method", choices=("rk4", "dop853"), default="rk4",
                     help="fixed-step RK4 at the scenario's dt (default) or adaptive DOP853")  # fmt: skip
    run.add_argument("--backend", choices=("auto", "numba", "numpy"), default="auto",
                     help="RK4 engine: compiled (numba, if installed) or pure numpy (default auto)")  # fmt: skip
    run.add_argument("--max-memory", metavar="SIZE",
                     help="refuse a run estimated to need more memory, e.g. 2GiB or 500MB "
                          "(default: the memory available now)")  # fmt: skip
    run.set_defaults(func=_cmd_run)

    sc = sub.add_parser("scenarios", help="list the built-in scenarios", description="List the built-in scenarios.")
    sc.set_defaults(func=_cmd_scenarios)

    g = sub.add_parser("gains", help="print the gains alpha_j(t) and the stability verdict",
                       description="Print the gains alpha_j(t) per axis and check the stability conditions.")  # fmt: skip
    g.add_argument("scenario", metavar="SCENARIO", help="a built-in name or a .toml path")
    g.add_argument("--at", metavar="T", type=float, nargs="+", help="times (s); default 0, T/4, T/2, 3T/4, T")
    g.add_argument("--horizon", metavar=("T0", "T1"), type=float, nargs=2,
                   help="horizon of the stability check (default the scenario's [0, duration])")  # fmt: skip
    g.set_defaults(func=_cmd_gains)

    c = sub.add_parser(
        "compare", help="run the comparison suite: variable poles against the classic controllers",
        description="Run every trajectory under every condition with every controller, on both models; "
        "write compare.csv, compare.md, compare.json and figures/. NAMES are comma-separated.",
    )  # fmt: skip
    c.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("compare"))
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    c.add_argument("--trajectory", metavar="FILE", action="append",
                   help="add a scenario TOML's trajectory, duration, initial state and robot (repeatable)")  # fmt: skip
    c.add_argument("--trajectories", metavar="NAMES", help="run only these (built-ins and added files' names)")
    c.add_argument("--conditions", metavar="NAMES",
                   help="ideal, 50hz, noise, limits, mismatch, large-error (default all)")  # fmt: skip
    c.add_argument("--controllers", metavar="NAMES", help="variable-poles, constant-poles, kanayama, fierro-lewis, "
                   "ltv-lqr, nmpc (default all but nmpc; each model runs its own)")  # fmt: skip
    c.add_argument("--rules", metavar="NAMES", help="tuning rules of the baselines: initial, mean "
                   "(default both; initial with --quick)")  # fmt: skip
    c.add_argument("--model", default="both", metavar="MODEL", help="kinematic, dynamic or both (default)")
    c.add_argument("--with-mpc", action="store_true", help="add the NMPC at 20 Hz (about 10 s per run)")
    c.add_argument("--quick", action="store_true", help="runs cut at 1.5 s, rule initial only: a smoke test")
    c.add_argument("--seed", metavar="N", help="seed of the sensor noise (default 2026)")
    c.add_argument("--jobs", metavar="N", help="worker processes (default: the number of CPUs)")
    c.add_argument("--no-plots", action="store_true", help="skip the figures")
    c.set_defaults(func=_cmd_compare)

    i = sub.add_parser(
        "identify", help="identify the robot's mass, inertia and centre-of-mass offset from a recorded drive",
        description="Fit m, d, I (r and b given) to a finished run's folder or a CSV (t, v, omega, tau_r, tau_l); "
        "write robot.toml (a [robot] table), identify.json and figures/accelerations.*. With --plan, write "
        "an excitation scenario instead.",
    )  # fmt: skip
    i.add_argument("data", metavar="DATA", nargs="?", help="a `varipole run` output folder, a CSV file or a ROS 2 bag")
    i.add_argument("--wheel-radius", type=float, metavar="R", help="r, m (default: the run's; required for a CSV)")
    i.add_argument("--half-track", type=float, metavar="B", help="b, m (default: the run's; required for a CSV)")
    i.add_argument("--torque-limit", type=float, metavar="T",
                   help="wheel torque limit, N m: saturated samples are excluded (default: the run's [limits]); "
                        "with --plan, the limit to plan within")  # fmt: skip
    i.add_argument("--fit-geometry", action="store_true",
                   help="estimate r and b from the wheels' spin rates (CSV columns wheel_speed_r, wheel_speed_l) first")  # fmt: skip
    i.add_argument("--window", type=int, metavar="N", help="differentiator window, odd samples (default: chosen)")
    i.add_argument("--friction", choices=("contact", "none"), default="contact",
                   help="contact (default): also fit the drag of a sliding contact (caster, skid); "
                        "none: the paper's model alone")  # fmt: skip
    i.add_argument("--lateral", choices=("auto", "pose", "none"), default="auto",
                   help="account for the axle's sideways tyre slip from the recorded pose (x, y, theta): "
                        "auto (default) when the pose is precise enough")  # fmt: skip
    i.add_argument("--torque-hold", choices=("zoh", "linear"),
                   help="torques held between samples (zoh) or continuous (default: zoh, or the run's)")  # fmt: skip
    i.add_argument("--odom-topic", default="/odom", metavar="TOPIC",
                   help="a bag's nav_msgs/msg/Odometry topic (default /odom)")  # fmt: skip
    i.add_argument("--effort-topic", default="/effort_controller/commands", metavar="TOPIC",
                   help="a bag's std_msgs/msg/Float64MultiArray wheel efforts, left first "
                        "(default /effort_controller/commands)")  # fmt: skip
    i.add_argument("--right-first", action="store_true", help="the bag's efforts list the right wheel first")
    i.add_argument("--plan", action="store_true", help="plan an excitation drive: write a scenario for `varipole run`")
    i.add_argument("--floor", type=float, nargs=2, metavar=("W", "D"), default=(3.0, 3.0),
                   help="--plan: free floor width and depth, m, centred on the start (default 3 3)")  # fmt: skip
    i.add_argument("--max-speed", type=float, default=1.0, metavar="V", help="--plan: largest speed, m/s (default 1)")
    i.add_argument("--wheel-speed", type=float, metavar="W", help="--plan: wheel speed limit, rad/s")
    i.add_argument("--duration", type=float, default=30.0, metavar="T", help="--plan: drive length, s (default 30)")
    i.add_argument("--rate", type=float, default=50.0, metavar="HZ", help="--plan: control and recording rate (default 50)")
    i.add_argument("--noise", type=float, default=0.01, metavar="F",
                   help="--plan: expected speed noise as a fraction of the RMS speeds (default 0.01)")  # fmt: skip
    i.add_argument("--condition-target", type=float, default=20.0, metavar="C",
                   help="--plan: largest acceptable condition number (default 20)")  # fmt: skip
    i.add_argument("--robot", metavar="SCENARIO", help="--plan: take the nominal [robot] from this scenario")
    i.add_argument("--name", default="excitation", help="--plan: the scenario's name (default excitation)")
    i.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("identify-<DATA>, or plan-<name> with --plan"))
    i.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    i.add_argument("--no-plots", action="store_true", help="skip the figure")
    i.set_defaults(func=_cmd_identify)

    from .ros._cli import add_bag_parser, add_parsers

    add_parsers(sub, _cmd_ros)
    add_bag_parser(sub, _cmd_bag, "bag folder (default DIR-bag beside DIR); replaced whole if varipole wrote it, "
                   "a non-empty folder it did not write is refused", _OVERWRITE_HELP)
    sw = sub.add_parser(
        "sweep", help="run a Monte-Carlo or parameter study (a sweep file)",
        description="Run every run of SWEEP.toml in batches; write results.parquet, results.csv, the sweep file, "
        "versions.json, summary.json and figures/.",
    )  # fmt: skip
    sw.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (see the README's Sweeps section)")
    sw.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("sweep-<file name>"))
    sw.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP + "; also drops an interrupted run's chunks")
    sw.add_argument("--resume", action="store_true", help="keep the chunks an interrupted run of this sweep finished")
    sw.add_argument("--chunk-size", metavar="N", help="runs per chunk (a task, a file; default 1000)")
    sw.add_argument("--jobs", metavar="N", help="run the chunks in N worker processes on this machine")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="run the chunks on a running Dask scheduler (tcp://host:8786)")
    sw.add_argument("--local-cluster", metavar="N", help="start a Dask LocalCluster of N workers on 127.0.0.1")
    sw.add_argument("--save-trajectories", metavar="EVERY",
                    help="also keep every EVERY-th sample of each run's trajectory (in results.parquet)")  # fmt: skip
    sw.add_argument("--no-plots", action="store_true", help="skip the figures")
    sw.set_defaults(func=_cmd_sweep)
    return p


#: Options whose values are times: a negative one ("-1e300") is passed to argparse as a value, not an option.
_TIME_OPTIONS = ("--at", "--horizon")


def _protect_negative_times(argv: Sequence[str]) -> list[str]:
    """``argv`` with a space before each negative number following ``--at``/``--horizon``.

    argparse takes "-1e300" for an option (only "-1"-like texts count as
    numbers) and would fail with a confusing message; with the space it is a
    value, which ``float`` still reads, and the command refuses it in one line.
    """
    out, in_times = [], False
    for arg in argv:
        if arg.startswith("-") and in_times:
            try:
                float(arg)
            except ValueError:
                pass
            else:
                arg = " " + arg
        in_times = arg in _TIME_OPTIONS or (in_times and not arg.startswith("-"))
        out.append(arg)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status.

    SIGINT and SIGTERM stop the run (also one a library swallowed: the
    command checks for it before writing): exit 130 or 143, one line.
    """
    words = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(_protect_negative_times(words))
    args.command_line = shlex.join(["varipole", *words])
    with warnings.catch_warnings():
        if not args.debug:
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy's floating-point warnings
            warnings.showwarning = _one_line_warning
        with catch_signals():
            return _run(args)


def _run(args: argparse.Namespace) -> int:
    """``args.func(args)``; every error as one line on stderr (with the traceback before it under ``--debug``)."""
    error: BaseException | None = None
    line, status = "", EXIT_OK
    try:
        status = args.func(args)
        check_signals()
    except (KeyboardInterrupt, Terminated) as exc:
        error = exc
    except (_BadInput, ResourceError, OutputError) as exc:  # a run too large or a refused folder: bad input
        error, line, status = exc, f"varipole: error: {exc}", EXIT_BAD_INPUT
    except VaripoleError as exc:
        error, line, status = exc, f"varipole: run failed: {exc}", EXIT_FAILED
    except Exception as exc:  # a bug (said in one line; --debug gives the traceback), or a signal a library wrapped
        text = " ".join(str(exc).split())
        text = text if len(text) <= INTERNAL_TEXT else text[: INTERNAL_TEXT - 3] + "..."
        hint = "" if args.debug else " (run with --debug for the traceback)"
        error, line, status = exc, f"varipole: internal error: {type(exc).__name__}: {text}{hint}", EXIT_FAILED
    except BaseException as exc:  # e.g. SystemExit: not ours to report, unless a signal caused it
        if received() is None:
            raise
        error = exc
    stop = received()  # a signal overrides whatever error it caused
    if stop is None and isinstance(error, (KeyboardInterrupt, Terminated)):
        stop = signal.SIGINT if isinstance(error, KeyboardInterrupt) else signal.SIGTERM
    if stop is not None:
        line, status = f"varipole: {'interrupted' if stop == signal.SIGINT else 'terminated'}", 128 + stop
    if args.debug and error is not None:
        traceback.print_exception(error, file=sys.stderr)
    if line:
        print(line, file=sys.stderr)
    return status


#: Longest message of an unexpected exception shown in its one line (the rest is in the traceback).
INTERNAL_TEXT = 300


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
