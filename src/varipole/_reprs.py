"""Short ``repr`` texts and Jupyter's ``_repr_html_`` tables for results, scenarios and stability reports.

No plotting library: the result's table carries a small inline SVG of
``log10 |e|`` over time drawn here from the numbers. The classes call these
functions from one-line methods, so their modules import nothing more.
"""

from __future__ import annotations

import html
import math
from dataclasses import asdict
from typing import Any

import numpy as np

__all__ = ["result_repr", "result_html", "scenario_repr", "scenario_html", "stability_html", "sparkline"]

_TABLE = '<table style="border-collapse:collapse;font-size:90%">'


def _rows(title: str, rows: list[tuple[str, Any]], extra: str = "") -> str:
    cells = "".join(f'<tr><th style="text-align:left;padding:1px 8px">{html.escape(str(k))}</th>'
                    f'<td style="text-align:left;padding:1px 8px">{v}</td></tr>' for k, v in rows)  # fmt: skip
    return f"<div><b>{html.escape(title)}</b>{_TABLE}{cells}</table>{extra}</div>"


def _code(text: Any) -> str:
    return f"<code>{html.escape(str(text))}</code>"


def sparkline(t: np.ndarray, d: np.ndarray, *, width: int = 320, height: int = 70) -> str:
    """An inline SVG of ``log10(d)`` over ``t`` (``d`` floored at 1e-16), labelled with its decades."""
    t, d = np.asarray(t, dtype=float), np.log10(np.maximum(np.asarray(d, dtype=float), 1e-16))
    if t.size < 2 or not np.all(np.isfinite(d)):
        return ""
    step = max(1, t.size // width)
    t, d = t[::step], d[::step]
    lo, hi = math.floor(float(d.min())), math.ceil(float(d.max()))
    hi = hi if hi > lo else lo + 1
    x = 30 + (width - 34) * (t - t[0]) / max(t[-1] - t[0], 1e-300)
    y = 4 + (height - 18) * (hi - d) / (hi - lo)
    points = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img">'
            f'<title>log10 |e| over time</title>'
            f'<polyline fill="none" stroke="#0077BB" stroke-width="1.2" points="{points}"/>'
            f'<text x="0" y="12" font-size="10">1e{hi}</text><text x="0" y="{height - 12}" font-size="10">1e{lo}</text>'
            f'<text x="30" y="{height - 1}" font-size="10">t = {t[0]:g} s</text>'
            f'<text x="{width - 4}" y="{height - 1}" font-size="10" text-anchor="end">{t[-1]:g} s</text></svg>')  # fmt: skip


def _batch(result: Any) -> tuple[int, ...]:
    return tuple(np.shape(result.signals["e1"])[:-1])


def result_repr(result: Any) -> str:
    """``SimulationResult(rk4 numba, 2001 samples over [0, 20] s, max |e| 1.47e-01 m)``."""
    batch = _batch(result)
    robots = f", {math.prod(batch)} robots {batch}" if batch else ""
    worst = float(np.max(result.max_error()))
    backend = result.info.get("backend")
    return (f"SimulationResult({result.method}{' ' + backend if backend else ''}, {result.t.size} samples over "
            f"[{result.t[0]:g}, {result.t[-1]:g}] s{robots}, max |e| {worst:.3g} m)")  # fmt: skip


def result_html(result: Any) -> str:
    """The result as a table: run, metrics (worst over a batch) and the ``|e|`` sparkline of one robot."""
    batch = _batch(result)
    half = float(result.t[0] + (result.t[-1] - result.t[0]) / 2)
    rows = [
        ("method", _code(f"{result.method} ({result.info.get('backend') or 'n/a'})")),
        ("samples", f"{result.t.size} over [{result.t[0]:g}, {result.t[-1]:g}] s"),
        ("robots", f"{math.prod(batch)} {batch}" if batch else "1"),
        ("max |e| (m)", f"{float(np.max(result.max_error())):.3e}"),
        (f"max |e| for t ≥ {half:g} s (m)", f"{float(np.max(result.max_error(after=half))):.3e}"),
        ("rms |e| (m)", f"{float(np.max(result.rms_error())):.3e}"),
        ("inputs", _code(", ".join(result.input_names))),
        ("wall time (s)", f"{result.wall_time:.3f}"),
    ]
    if result.info.get("sampled"):
        rows.append(("saturated samples (%)", f"{100 * float(np.max(result.info.get('saturated_fraction', 0.0))):.2f}"))
    first = (0,) * len(batch)
    d = np.hypot(result.signals["e1"][first], result.signals["e2"][first])
    note = " (the first robot)" if batch else ""
    return _rows("SimulationResult", rows, f"<div>|e| over time, log scale{note}:<br>{sparkline(result.t, d)}</div>")


def _texts(poles: Any) -> str:
    return ", ".join(getattr(getattr(poles, "nominal", poles), "texts", None) or [repr(poles)])


def scenario_repr(scenario: Any) -> str:
    """``Scenario('paper-kinematic', kinematic on model, 20 s)``."""
    return f"Scenario({scenario.name!r}, {scenario.model} on {scenario.plant_kind}, {scenario.duration:g} s)"


def scenario_html(scenario: Any) -> str:
    """The scenario as a table: model and plant, grid, trajectory, poles, initial state, robot, set options."""
    traj = scenario.source.get("trajectory", {}) if isinstance(scenario.source, dict) else {}
    rows = [
        ("description", html.escape(scenario.description)),
        ("model, plant", f"{scenario.model}, {scenario.plant_kind}"),
        ("duration, dt, sample_dt (s)", f"{scenario.duration:g}, {scenario.dt:g}, {scenario.sample_dt:g}"),
        ("trajectory", "<br>".join(_code(f"{k} = {v}") for k, v in traj.items()) or _code(repr(scenario.trajectory))),
        ("poles x", _code(_texts(scenario.poles_x))),
        ("poles y", _code(_texts(scenario.poles_y))),
        ("initial", _code(", ".join(f"{k} = {v:g}" for k, v in scenario.initial.items()))),
        ("robot", _code(", ".join(f"{k} = {v:g}" for k, v in asdict(scenario.robot).items()))),
    ]
    limits = {k: v for k, v in asdict(scenario.limits).items() if v is not None}
    if limits:
        rows.append(("limits", _code(", ".join(f"{k} = {v:g}" for k, v in limits.items()))))
    return _rows(f"Scenario {scenario.name!r}", rows)


def stability_html(report: Any) -> str:
    """The stability report: the verdict and the numbers of both conditions."""
    word = ('<b style="color:#227722">stable</b>' if report.stable else '<b style="color:#bb2222">NOT shown stable</b>')
    fmt = lambda a: ", ".join(f"{v:.4g}" for v in np.atleast_1d(a))  # noqa: E731
    rows = [
        ("verdict", f"{word} on [{report.t0:g}, {report.t1:g}] s"),
        ("(i) growth exponents", f"{fmt(report.growth_exponent)} (≤ {report.max_growth:g})"),
        ("(ii) mean Re ρ", fmt(report.extended_mean)),
        (f"(ii) worst {report.window:g} s window mean", fmt(report.worst_window_mean)),
        ("min |ρk − ρl|", f"{report.min_separation:.4g}"),
    ]
    return _rows("StabilityReport", rows)
