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
import time
import traceback
import warnings
from pathlib import Path
from typing import Iterator, Sequence

from . import __version__
from ._errors import OutputError, ResourceError, SimulationError, VaripoleError, VaripoleWarning
from ._outdir import Terminated, catch_signals, check_signals, received, scratch_folder
from ._progress import note, set_quiet

__all__ = ["main"]

from ._cli_common import (
    _OUT_HELP,
    _OVERWRITE_HELP,
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    _BadInput,
    _load,
    _num,
    _out_folder,
    _print_rows,
    _warn,
    _whole,
    _writing,
    command_seconds,
)
from ._cli_features import add_feature_parsers
from ._cli_pictures import add_picture_parsers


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
    if args.gif and scenario.plant_kind != "mujoco":
        raise _BadInput(f'`--gif`: renders a run on MuJoCo (plant = "mujoco") into figures/run.gif; '
                        f"{scenario.name!r} is simulated on the {scenario.model} model (plant = "
                        f"{scenario.plant_kind!r}): run a MuJoCo scenario (`varipole scenarios` lists "
                        f"{', '.join(_mujoco_names())}).")  # fmt: skip
    if args.gif and args.no_plots:
        raise _BadInput("`--gif`: the GIF goes into figures/, which `--no-plots` skips; drop one of the two.")
    max_memory = _max_memory(args.max_memory)
    _note_long_run(scenario, max_memory)
    ideal = None  # the ideal-model run of a scenario simulated on another plant
    with out, scratch_folder() as scratch:
        gif = scratch / "run.gif" if args.gif else None
        figures = None
        if not args.no_plots:
            from ._drawing import early_figures

            save_run_figures = early_figures(scenario, formats=("png", "svg", "pdf") if args.pdf else None)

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
    whole = command_seconds(getattr(args, "started", None))
    window = f"max |e| t>={m['after_window_start']:g} s (m)"
    settled = (f"{_num(m['settling_time'], '.3g')} s (|e| < {m['settle_tolerance']:g} m from then on)"
               if m["settled"] else f"never (|e| >= {m['settle_tolerance']:g} m at the end)")  # fmt: skip
    rows = [
        ("scenario", f"{scenario.name} ({scenario.model}, {scenario.duration:g} s, {result.method}, "
                     f"{data['run']['backend']} backend)"),
        ("max |e| (m)", _num(m["max_error"], ".3e")),
        ("rms |e| (m)", _num(m["rms_error"], ".3e")),
        ("settling time", settled),
        (window, _num(m["max_error_after_window"], ".3e")),
        ("final (e1, e2) (m)", f"({_num(m['final_error']['e1'], '.3e')}, {_num(m['final_error']['e2'], '.3e')})"),
        ("peaks", ", ".join(f"{k} {_num(v, '.3g')}" for k, v in m["peaks"].items())),
        *([("control", _control_row(data))] if data["run"]["sampled"] else []),
        *(
            [(f"ideal model: {window}", _num(ideal.max_error(after=scenario.settle_time), ".3e"))]
            if ideal is not None else []
        ),  # fmt: skip
        ("stability", ", ".join(f"{axis} {'stable' if r['stable'] else 'NOT shown stable'}"
                                for axis, r in stability.items()) + f" on [0, {scenario.duration:g}] s"),
        ("wall time (s)", f"{result.wall_time:.3f} simulation, {whole:.2f} whole command"),
        ("written to", out.shown),
    ]  # fmt: skip
    _print_rows(rows)
    return EXIT_OK


def _control_row(data: dict) -> str:
    """The summary's ``control`` row: period, saturation, and the noise seed only when there is noise."""
    run, m = data["run"], data["metrics"]
    noise = f"noise seed {run['seed']}" if run["noise"] else "no noise"
    hold = " (midpoint hold)" if run.get("hold") == "midpoint" else ""
    return (f"sampled, period {run['control_period_s']:g} s{hold}, saturated "
            f"{_num(m['saturated_fraction'], '.1f', scale=100)} % of samples, {noise}")  # fmt: skip


def _mujoco_names() -> list[str]:
    """The built-in scenarios simulated on MuJoCo (read from their files, not simulated)."""
    from .scenarios import builtin, builtin_names

    return [n for n in builtin_names() if builtin(n).plant_kind == "mujoco"]


def _unstable(stability: dict) -> list[tuple[str, str]]:
    """``(keys, verdict)`` of each axis of :func:`varipole.export.stability` not shown stable (one for shared poles)."""
    shared = stability["x"] == stability["y"]
    return [
        ("poles.x and poles.y" if shared else f"poles.{axis}", r["verdict"])
        for axis, r in ((("x", stability["x"]),) if shared else stability.items())
        if not r["stable"]
    ]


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
        note(f"a long run, {size.describe()} (raise `dt` or `sample_dt`, or shorten `duration`, for a quicker one)")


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
    n = scenario.poles_x.n  # the order of the designed error equation (+ 1 with integral action)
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
    if args.controllers is None:  # nmpc (with --with-mpc), time-scaling and the variable-pole variants: when named
        keys = tuple(k for k in keys if (k not in compare.ON_REQUEST or (k == "nmpc" and args.with_mpc))
                     and k not in compare.VARIANTS)  # fmt: skip
    elif args.with_mpc and "nmpc" not in keys:
        keys = keys + ("nmpc",)
    if "nmpc" in keys:
        try:
            import casadi  # noqa: F401
        except ImportError:
            raise _BadInput("`--with-mpc`: the NMPC needs CasADi: pip install 'varipole[mpc]'.") from None
    from ._progress import Progress

    bar = Progress(0, label="compare", unit="jobs")  # its total comes with the first call

    def progress(done: int, total: int, what: str) -> None:
        bar.total = total
        bar.update(done - bar.done, what or "starting")

    with out:
        with bar:  # the line ends before any error is said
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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="varipole",
        description="Trajectory tracking of differential-drive robots by differential flatness "
        "and time-varying (PD-spectral) pole assignment.",
    )
    p.add_argument("--version", action="version", version=f"varipole {__version__}")
    p.add_argument("--debug", action="store_true",
                   help="on an error, print the full traceback too (for bug reports); show warnings as Python does")  # fmt: skip
    p.add_argument("--quiet", action="store_true",
                   help="no progress bars and no notes on stderr (warnings and errors are still said); "
                        "progress is drawn only on a terminal anyway")  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="simulate a scenario and write its outputs",
                         description="Simulate SCENARIO; write trajectory.csv, summary.json and figures/.")  # fmt: skip
    run.add_argument("scenario", metavar="SCENARIO", help="a built-in name (see `varipole scenarios`) or a .toml path")
    run.add_argument("--out", metavar="DIR", help=_OUT_HELP.format("<name>"))
    run.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)
    run.add_argument("--no-plots", action="store_true", help="skip the figures")
    run.add_argument("--pdf", action="store_true", help="also write each figure as PDF (fonts embedded, for print)")
    run.add_argument("--gif", action="store_true",
                     help='render a MuJoCo run (plant = "mujoco") offscreen into figures/run.gif')  # fmt: skip
    run.add_argument("--method", choices=("rk4", "dop853"), default="rk4",
                     help="fixed-step RK4 at the scenario's dt (default) or adaptive DOP853")  # fmt: skip
    run.add_argument("--backend", choices=("auto", "c", "numba", "numpy"), default="auto",
                     help="RK4 engine: the C extension built at install, numba's compiled loop, or numpy; "
                          "auto (default) picks the fastest for the run, loading included")  # fmt: skip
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
    c.add_argument("--controllers", metavar="NAMES", help="variable-poles, integral, flat-kalman, "
                   "flat-kalman-bounded, time-scaling, constant-poles, kanayama, fierro-lewis, ltv-lqr, nmpc (default "
                   "all but nmpc, time-scaling and the variable-pole variants integral, flat-kalman*; each model runs "
                   "its own)")  # fmt: skip
    c.add_argument("--rules", metavar="NAMES", help="tuning rules of the baselines: initial, mean "
                   "(default both; initial with --quick)")  # fmt: skip
    c.add_argument("--model", default="both", metavar="MODEL", help="kinematic, dynamic or both (default)")
    c.add_argument("--with-mpc", action="store_true", help="add the NMPC at 20 Hz (about 10 s per run)")
    c.add_argument("--quick", action="store_true", help="runs cut at 1.5 s, rule initial only: a smoke test")
    c.add_argument("--seed", metavar="N", help="seed of the sensor noise (default 2026)")
    c.add_argument("--jobs", metavar="N", help="worker processes (default: the number of CPUs)")
    c.add_argument("--no-plots", action="store_true", help="skip the figures")
    c.set_defaults(func=_cmd_compare)

    add_feature_parsers(sub)
    add_picture_parsers(sub)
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
    started = None if argv is None else time.perf_counter()  # the process's command: timed from its start
    words = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(_protect_negative_times(words))
    args.command_line = shlex.join(["varipole", *words])
    args.started = started
    set_quiet(args.quiet)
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
