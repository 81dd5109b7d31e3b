"""Figures of a run, as in the paper (Figs. 2-4). The figure modules are the only ones that import matplotlib.

* ``path``: the robot's path against the desired one, with start and end
  markers and the heading along the way (Fig. 2; :func:`paper_figures` puts
  the kinematic and dynamic runs side by side as panels (a) and (b));
* ``signals``: (a) ``e1`` and ``e2``, (b) the distance ``|e|`` on a log scale
  (where the exactness, ``|e| ~ 1e-13 m``, shows), (c), (d) the two control
  signals (Fig. 3 for the kinematic model: ``v``, ``omega``; Fig. 4 for the
  dynamic model: ``ū1``, ``ū2``); a start-up spike that would flatten a
  panel is drawn off scale with its value written beside it;
* ``limits`` (runs with actuator limits): each limited command against its limit;
* ``comparison`` (runs on MuJoCo): the run against the ideal-model run of the
  same scenario;

and those of ``varipole compare``: the error envelopes of each controller
and the trade-off of settling time against peak effort.

The look (colours per quantity, typeset labels with units, sizes) is
:mod:`varipole._style`'s. No run figure has a title: the file name and the
caption that cites it say what it shows.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
import numpy as np
from matplotlib.lines import Line2D

from . import _style
from ._style import COLOUR, FORMATS, NAME, figure, label, log_axis, panel_letter, place_labels

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from .compare import RunResult, Suite
    from .scenarios import Scenario
    from .simulation import SimulationResult

__all__ = [
    "path_figure",
    "signals_figure",
    "limits_figure",
    "comparison_figure",
    "paper_figures",
    "run_figures",
    "save_run_figures",
    "FORMATS",
    "error_envelope_figure",
    "tradeoff_figure",
    "save_compare_figures",
]

#: The two control signals of each model: (key in ``result.signals``, colour key).
_CONTROLS = {"kinematic": ("v", "omega"), "dynamic": ("a", "u2bar")}

#: Smallest distance drawn on a log scale (m): an exact zero sits on the floor.
FLOOR = 1e-16

#: A start-up peak this many times the rest of the run's largest value is drawn off scale.
SPIKE = 4.0

#: Heading arrows drawn along a path.
ARROWS = 9


def _rc():
    return matplotlib.rc_context(_style.RC)


def _draw_path(ax, result: SimulationResult, *, name: str = "robot", colour: str = COLOUR["run"],
               desired: bool = True, heading: bool = True) -> None:  # fmt: skip
    """The tracked path (wide, light) under the desired one (thin, dashed), start and end marked."""
    s = result.signals
    x, y = np.asarray(s["x"]), np.asarray(s["y"])
    ax.plot(x, y, color=colour, lw=2.6, alpha=0.55, solid_capstyle="round", label=name, zorder=2)
    if desired:
        xd, yd = np.asarray(s["x_d"]), np.asarray(s["y_d"])
        ax.plot(xd, yd, "--", color=COLOUR["desired"], lw=0.9, label="desired", zorder=3)
        ax.plot(xd[-1], yd[-1], "x", color=COLOUR["desired"], ms=6, mew=1.2, zorder=4, label="desired end")
    marks = "" if desired else "_"  # the markers of a second path stay out of the legend
    ax.plot(x[0], y[0], "o", color=colour, mec="k", mew=0.6, ms=5, zorder=5, label=marks + "start")
    ax.plot(x[-1], y[-1], "s", color=colour, mec="k", mew=0.6, ms=5, zorder=5, label=marks + "end")
    if heading and "theta" in s:
        theta = np.asarray(s["theta"])
        k = np.linspace(0, x.size - 1, ARROWS).round().astype(int)
        span = max(np.ptp(x), np.ptp(y), 1e-9)
        ax.quiver(x[k], y[k], np.cos(theta[k]), np.sin(theta[k]), color=colour, angles="xy", scale_units="xy",
                  scale=12.0 / span, width=0.006, headwidth=3.5, zorder=4)  # fmt: skip
    ax.set_xlabel(label("x"))
    ax.set_ylabel(label("y"))
    ax.set_aspect("equal", adjustable="datalim")


def path_figure(result: SimulationResult | Sequence[SimulationResult], *, names: Sequence[str] = ()) -> Figure:
    """The path of the axle centre against the desired one; several runs side by side as panels (a), (b), ...

    Parameters
    ----------
    result : SimulationResult or sequence of them
        One robot each (no batch axis).
    names : sequence of str
        A caption per panel (e.g. "kinematic model"), written after its letter.
    """
    results = [result] if not isinstance(result, Sequence) else list(result)
    fig, axes = figure(1, len(results), panel=(3.4, 2.9), left=0.62, bottom=0.48, top=0.28 if len(results) > 1 else 0.1,
                       wspace=0.7)  # fmt: skip
    for i, (ax, res) in enumerate(zip(axes, results)):
        with _rc():
            _draw_path(ax, res)
            if len(results) > 1:
                panel_letter(ax, "abcdefgh"[i], names[i] if i < len(names) else "")
            ax.legend(loc="best", fontsize=7, handlelength=1.6, numpoints=1)
        place_labels(fig)
    return fig


def _off_scale(ax, t: np.ndarray | Sequence[np.ndarray], y: np.ndarray | Sequence[np.ndarray], unit: str) -> None:
    """Keep a start-up spike from flattening the panel: the y range of the rest, the spike's value written.

    ``t`` and ``y`` are one series or several (each run drawn in the panel).
    The first 5 % of the run is left out of the range when its peak is over
    :data:`SPIKE` times the rest's; the clipped peak is named with its time and value.
    """
    ts, ys = (list(t), list(y)) if isinstance(y, (list, tuple)) else ([t], [y])
    ts, ys = [np.asarray(a) for a in ts], [np.asarray(a) for a in ys]
    late = [tk >= tk[0] + 0.05 * (tk[-1] - tk[0]) for tk in ts]
    if any(m.sum() < 2 for m in late) or not all(np.all(np.isfinite(yk)) for yk in ys):
        return
    lo = min(float(np.min(yk[m])) for yk, m in zip(ys, late))
    hi = max(float(np.max(yk[m])) for yk, m in zip(ys, late))
    half = max(abs(lo), abs(hi), 1e-300)
    k = int(np.argmax([np.max(np.abs(yk)) for yk in ys]))
    peak = int(np.argmax(np.abs(ys[k])))
    value, when = float(ys[k][peak]), float(ts[k][peak])
    if abs(value) <= SPIKE * half:
        return
    pad = 0.12 * max(hi - lo, 1e-12)
    ax.set_ylim(lo - pad, hi + pad)
    top = value > 0
    ax.annotate(f"{value:.3g} {unit} at $t$ = {when:.3g} s (off scale)", xy=(when, hi + pad if top else lo - pad),
                xytext=(0.22, 0.9 if top else 0.1), textcoords="axes fraction", fontsize=7, va="center",
                arrowprops=dict(arrowstyle="->", lw=0.6, color="0.3"))  # fmt: skip


_UNITS = {"v": "m/s", "omega": "rad/s", "a": "m/s$^2$", "u2bar": "rad/s$^2$"}


def signals_figure(result: SimulationResult, model: str) -> Figure:
    """Four panels over time: (a) ``e1``, ``e2``; (b) ``|e|``, log scale; (c), (d) the model's two control signals."""
    s, t = result.signals, np.asarray(result.t)
    fig, axes = figure(2, 2, panel=(3.1, 1.85), left=0.7, wspace=0.78, hspace=0.42, top=0.22, sharex=True)
    with _rc():
        ax = axes[0]
        for key in ("e1", "e2"):
            ax.plot(t, s[key], color=COLOUR[key], label=NAME[key])
        ax.set_ylabel(label("errors"))
        ax.legend(loc="upper right", ncols=2)
        ax = axes[1]
        ax.plot(t, np.maximum(np.hypot(s["e1"], s["e2"]), FLOOR), color=COLOUR["distance"])
        log_axis(ax)
        ax.set_ylabel(label("distance"))
        for ax, key in zip(axes[2:], _CONTROLS[model]):
            ax.plot(t, s[key], color=COLOUR[key])
            ax.set_ylabel(label(key))
            _off_scale(ax, t, np.asarray(s[key]), _UNITS[key])
        for ax, letter in zip(axes, "abcd"):
            panel_letter(ax, letter)
        for ax in axes[2:]:
            ax.set_xlabel(label("t"))
        axes[0].set_xlim(t[0], t[-1])
        place_labels(fig, y=0.55)
    return fig


def has_limits(scenario: Scenario) -> bool:
    """Whether the scenario limits any actuator (the ``limits`` figure is drawn only then)."""
    lim = scenario.limits
    return any(getattr(lim, k) is not None for k in ("wheel_torque", "wheel_speed", "linear_acceleration",
                                                     "angular_acceleration"))  # fmt: skip


def limits_figure(result: SimulationResult, scenario: Scenario) -> Figure:
    """Each limited command against its limit: wheel torques and speeds, accelerations; the pole scale if any."""
    s, t = result.signals, np.asarray(result.t)
    lim, geo = scenario.limits, scenario.robot
    r, b = geo.wheel_radius, geo.half_track
    panels: list[tuple[str, list[tuple[str, np.ndarray]], float | None]] = []
    if scenario.model == "dynamic" and "tau_r" in s and lim.wheel_torque is not None:
        panels.append(("torque", [("right", s["tau_r"]), ("left", s["tau_l"])], lim.wheel_torque))
    if lim.wheel_speed is not None:
        panels.append(("wheel_speed", [("right", (s["v"] + b * s["omega"]) / r), ("left", (s["v"] - b * s["omega"]) / r)],
                       lim.wheel_speed))  # fmt: skip
    if lim.linear_acceleration is not None:
        panels.append(("linear_acceleration", [("v", np.gradient(s["v"], t))], lim.linear_acceleration))
    if lim.angular_acceleration is not None:
        panels.append(("angular_acceleration", [("omega", np.gradient(s["omega"], t))], lim.angular_acceleration))
    if "pole_scale" in s:
        panels.append(("pole_scale", [("pole_scale", s["pole_scale"])], None))
    fig, axes = figure(len(panels), 1, panel=(6.2, 1.35), left=0.75, hspace=0.3, top=0.22, sharex=True)
    with _rc():
        for ax, (key, lines, limit), letter in zip(axes, panels, "abcdefg"):
            for name, values in lines:
                ax.plot(t, values, color=COLOUR[name], lw=1.1, label=NAME.get(name, None) if len(lines) > 1 else None)
            if limit is not None:
                ax.axhline(limit, color=COLOUR["limit"], ls="--", lw=0.9, label="limit")
                ax.axhline(-limit, color=COLOUR["limit"], ls="--", lw=0.9)
            ax.set_ylabel(label(key))
            ax.legend(loc="upper right", ncols=3, fontsize=7)
            panel_letter(ax, letter)
        axes[-1].set_xlabel(label("t"))
        axes[0].set_xlim(t[0], t[-1])
        place_labels(fig, y=0.6)
    return fig


def comparison_figure(result: SimulationResult, ideal: SimulationResult) -> Figure:
    """A run on another plant (e.g. MuJoCo) against the ideal-model run of the same scenario.

    Panels: (a) the desired path and both tracked paths; (b) the distance
    ``|e|`` to the desired point, log scale; (c), (d) the right and the left
    wheel's input of both runs; (e) the tyre slip speeds of the MuJoCo body,
    when the run has them. Colour is the run (blue this plant, orange the ideal
    model) in (a)-(d) and the slip in (e).
    """
    name = {"mujoco": "MuJoCo"}.get(result.method, result.method)
    slips = [k for k in ("slip_r", "slip_l", "slip_lateral") if k in result.signals]
    rows = 3 if slips else 2
    fig, axes = figure(rows, 2, panel=(3.1, 2.0), left=0.72, wspace=0.8, hspace=0.5, top=0.22)
    runs = ((ideal, "ideal model", COLOUR["ideal"]), (result, name, COLOUR["run"]))
    with _rc():
        ax = axes[0]
        _draw_path(ax, ideal, name="ideal model", colour=COLOUR["ideal"], desired=False, heading=False)
        _draw_path(ax, result, name=name, colour=COLOUR["run"], heading=False)
        handles = [Line2D([], [], color=c, lw=2.6, alpha=0.55, label=n) for _, n, c in runs]
        handles.append(Line2D([], [], color=COLOUR["desired"], ls="--", lw=0.9, label="desired"))
        ax.legend(handles=handles, loc="best", fontsize=7)
        ax = axes[1]
        for res, n, c in runs:
            ax.plot(res.t, np.maximum(np.hypot(res.signals["e1"], res.signals["e2"]), FLOOR), color=c, label=n)
        log_axis(ax)
        ax.set_ylabel(label("distance"))
        ax.legend(loc="best")
        inputs = list(result.input_names)
        for j, ax in enumerate(axes[2:4]):
            key = inputs[j] if j < len(inputs) else f"u{j + 1}"
            for res, n, c in runs:
                ax.plot(res.t, res.u[..., j], color=c, lw=1.1, label=n)
            ax.set_ylabel(label(key))
            _off_scale(ax, [res.t for res, _, _ in runs], [res.u[..., j] for res, _, _ in runs],
                       {"tau_r": "N m", "tau_l": "N m", **_UNITS}.get(key, ""))  # fmt: skip
        for ax in axes[1:4]:
            ax.set_xlabel(label("t"))
        if slips:
            ax = axes[4]
            for k, c in zip(slips, ("right", "left", "lateral")):
                ax.plot(result.t, 1e3 * np.asarray(result.signals[k]), color=COLOUR[c], lw=1.0, label=NAME[k])
            ax.set(xlabel=label("t"), ylabel=f"{name} body: " + label("slip"))
            ax.legend(loc="best", fontsize=7)
            axes[5].set_visible(False)
        for letter, ax in zip("abcde", axes[: 4 + bool(slips)]):
            panel_letter(ax, letter)
        place_labels(fig, y=0.58)
    return fig


def paper_figures(kinematic: SimulationResult, dynamic: SimulationResult) -> dict[str, Figure]:
    """The paper's Figs. 2-4 from the runs of ``paper-kinematic`` and ``paper-dynamic``.

    ``fig2``: the paths, (a) kinematic and (b) dynamic model; ``fig3`` and
    ``fig4``: the errors and the controls of each (see :func:`signals_figure`).
    """
    return {
        "fig2": path_figure([kinematic, dynamic], names=["kinematic model", "dynamic model"]),
        "fig3": signals_figure(kinematic, "kinematic"),
        "fig4": signals_figure(dynamic, "dynamic"),
    }


def _save(figs: dict[str, Figure], folder: Path, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Save each figure as ``folder/<name>.<fmt>`` for every format."""
    return _style.save(figs, folder, formats)


def run_figures(scenario: Scenario, result: SimulationResult, *, ideal: SimulationResult | None = None) -> dict[str, Figure]:
    """The run's figures by file name: ``path`` and ``signals`` always; ``limits`` when the scenario limits an
    actuator; ``comparison`` with ``ideal`` (the ideal-model run of the same scenario)."""
    figs = {"signals": signals_figure(result, scenario.model), "path": path_figure(result)}
    if has_limits(scenario):
        figs["limits"] = limits_figure(result, scenario)
    if ideal is not None:
        figs["comparison"] = comparison_figure(result, ideal)
    return figs


def save_run_figures(
    folder: Path, scenario: Scenario, result: SimulationResult, *, ideal: SimulationResult | None = None,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:  # fmt: skip
    """Save :func:`run_figures` into ``folder``, once per format (default PNG and SVG; ``"pdf"`` can be added)."""
    return _save(run_figures(scenario, result, ideal=ideal), Path(folder), formats)


# --- varipole compare ------------------------------------------------------------------------


def _subplots(*args, **kwargs):
    """A constrained-layout figure of the compare suite (its legends sit outside the panels)."""
    from matplotlib.figure import Figure

    with _rc():
        fig = Figure(figsize=kwargs.pop("figsize"), layout=kwargs.pop("layout", "constrained"))
        return fig, fig.subplots(*args, **kwargs)


def _envelope(runs: Sequence[RunResult], grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median, minimum and maximum of ``|e|`` across runs on a common time grid (NaN where no run is)."""
    import warnings

    d = np.array([np.interp(grid, r.t, r.distance, left=np.nan, right=np.nan) for r in runs])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns past the shorter runs
        return np.nanmedian(d, axis=0), np.nanmin(d, axis=0), np.nanmax(d, axis=0)


@matplotlib.rc_context(_style.RC)
def error_envelope_figure(runs: Sequence[RunResult], model: str, *, title: str = "") -> Figure:
    """One panel per controller: median and min-max band of ``|e|`` over its runs, log scale.

    The runs of each controller (every condition and trajectory of ``model``
    that finished) are interpolated onto a common time grid; the variable-pole
    law's median is repeated, dashed, in every other panel, and the settling
    tolerance is drawn in red.
    """
    from .compare import SETTLE_TOLERANCE

    ok = [r for r in runs if r.model == model and r.status == "ok"]
    labels = list(dict.fromkeys(r.label for r in ok))
    grid = np.linspace(0.0, max(r.t[-1] for r in ok), 801)
    floor = 1e-12
    ncols = min(4, len(labels))
    nrows = -(-len(labels) // ncols)
    fig, axes = _subplots(nrows, ncols, figsize=(3.6 * ncols, 2.8 * nrows + 0.6), sharex=True, sharey=True,
                             layout="constrained", squeeze=False)  # fmt: skip
    reference = _envelope([r for r in ok if r.controller == "variable-poles"], grid)[0] if any(
        r.controller == "variable-poles" for r in ok) else None  # fmt: skip
    for ax, lab in zip(axes.flat, labels):
        mine = [r for r in ok if r.label == lab]
        med, lo, hi = (np.maximum(x, floor) for x in _envelope(mine, grid))
        ax.fill_between(grid, lo, hi, color=COLOUR["distance"], alpha=0.25, lw=0, label="min-max")
        ax.plot(grid, med, color=COLOUR["distance"], lw=1.4, label="median")
        if reference is not None and not lab.startswith("variable-poles"):
            ax.plot(grid, np.maximum(reference, floor), "--", color="k", lw=0.9, label="variable poles, median")
        ax.axhline(SETTLE_TOLERANCE, color=COLOUR["tolerance"], lw=0.8, ls=":", label=f"{SETTLE_TOLERANCE * 100:g} cm")
        ax.set_yscale("log")
        ax.set_title(f"{lab} ({len(mine)} runs)", fontsize=9)
        ax.grid(True, alpha=0.3, which="both")
    for ax in axes.flat[len(labels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel(label("t"))
    for ax in axes[:, 0]:
        ax.set_ylabel(label("distance"))
    axes.flat[min(1, len(labels) - 1)].legend(loc="upper right", fontsize=7)
    fig.suptitle(title or f"{model.capitalize()} model: tracking error across conditions and trajectories")
    return fig


@matplotlib.rc_context(_style.RC)
def tradeoff_figure(runs: Sequence[RunResult], *, title: str = "") -> Figure:
    """Settling time against peak effort: one marker per controller and condition, per model.

    Each marker is the median over the trajectories; colour is the controller,
    shape the condition. Where the median run never settled the marker sits
    in the shaded band at the right, labelled "never".
    """
    ok = [r for r in runs if r.status == "ok"]
    models = list(dict.fromkeys(r.model for r in ok))
    labels = list(dict.fromkeys(r.label for r in ok))
    conditions = list(dict.fromkeys(r.condition for r in ok))
    colours = {lab: f"C{i % 10}" for i, lab in enumerate(labels)}
    markers = dict(zip(conditions, "osD^vP*Xh<>p"))
    fig, axes = _subplots(1, len(models), figsize=(6.2 * len(models), 5.2), layout="constrained", squeeze=False)
    for ax, model in zip(axes[0], models):
        mine = [r for r in ok if r.model == model]
        horizon = max(r.duration for r in mine)
        never = 1.08 * horizon
        for lab in labels:
            for cond in conditions:
                rs = [r for r in mine if r.label == lab and r.condition == cond]
                if not rs:
                    continue
                settle = float(np.median([r.settle_time for r in rs]))
                peak = float(np.median([r.peak_effort for r in rs]))
                ax.scatter(never if np.isinf(settle) else settle, peak, color=colours[lab], marker=markers[cond],
                           s=42, edgecolor="k", linewidth=0.4, zorder=3)  # fmt: skip
        ax.axvspan(1.02 * horizon, 1.14 * horizon, color="0.9", zorder=0)
        ax.text(never, 1.0, "never", transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=8)
        ax.set_xlim(0, 1.14 * horizon)
        ax.set_yscale("log")
        ax.set_xlabel("settling time to 1 cm (s), median over trajectories")
        unit = "(m/s)$^2$ + (rad/s)$^2$" if model == "kinematic" else "(N m)$^2$"
        ax.set_ylabel(rf"peak effort $\max\, u^\top u$ ({unit})")
        ax.set_title(f"{model} model")
        ax.grid(True, alpha=0.3, which="both")
    handles = [Line2D([], [], color=colours[lab], marker="o", ls="", label=lab) for lab in labels]
    handles += [Line2D([], [], color="0.4", marker=markers[c], ls="", label=c) for c in conditions]
    fig.legend(handles=handles, loc="outside right center", fontsize=8)
    fig.suptitle(title or "Settling time against peak effort")
    return fig


def save_compare_figures(folder: Path, suite: Suite) -> list[Path]:
    """Save the envelopes (one figure per model) and the trade-off plot in every format of :data:`FORMATS`."""
    folder = Path(folder)
    figs = {f"envelopes-{m}": error_envelope_figure(suite.runs, m)
            for m in dict.fromkeys(r.model for r in suite.runs if r.status == "ok")}  # fmt: skip
    if figs:
        figs["tradeoff"] = tradeoff_figure(suite.runs)
    return _save(figs, folder)
