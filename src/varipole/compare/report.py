"""The suite's outputs: ``compare.csv``, ``compare.md``, ``compare.json``, written atomically."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._outdir import OutputFolder
from ..export import atomic_folder, json_ready
from .metrics import SETTLE_TOLERANCE
from .run import LATE_FRACTION, QUICK_DURATION, RunResult, Suite

Array = NDArray[np.float64]



# --- outputs -----------------------------------------------------------------------------------


#: Columns of ``compare.csv``: the fields of :class:`RunResult` without the time series, and the label.
CSV_COLUMNS = ("label",) + tuple(f.name for f in fields(RunResult) if f.name not in ("t", "distance"))


def csv_text(runs: Iterable[RunResult]) -> str:
    """``compare.csv``: one row per run, :data:`CSV_COLUMNS`, numbers in full precision."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for run in runs:
        writer.writerow([_cell(getattr(run, c)) for c in CSV_COLUMNS])
    return buf.getvalue()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "" if math.isnan(value) else "-inf")
    return str(value)


def _fmt(x: float, unit: float = 1.0, digits: int = 2) -> str:
    """A number for the tables: ``digits`` significant digits, ``-`` for NaN, ``never`` for inf."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if math.isinf(x):
        return "never"
    v = x / unit
    if v == 0:
        return "0"
    if 1e-2 <= abs(v) < 1e4:
        return f"{v:.{max(0, digits - 1 - math.floor(math.log10(abs(v))))}f}"
    return f"{v:.{digits - 1}e}"


def _median(values: Sequence[float]) -> float:
    """The median (``inf`` ranks last); NaN if empty."""
    return float(np.median(np.asarray(values, dtype=float))) if len(values) else math.nan


def _settle_cell(runs: Sequence[RunResult]) -> str:
    """Median settling time (a failed run counts as never settled), with ``n/N`` unless all settled."""
    n = sum(r.settled for r in runs)
    median = _fmt(_median([r.settle_time if r.settled else math.inf for r in runs]))
    return median if n == len(runs) else f"{median} ({n}/{len(runs)})"


def _metric_cell(runs: Sequence[RunResult], name: str, unit: float = 1.0, digits: int = 2) -> str:
    """Median of a metric over the finished runs, noting the failed ones."""
    ok = [getattr(r, name) for r in runs if r.status == "ok"]
    failed = len(runs) - len(ok)
    return _fmt(_median(ok), unit, digits) + (f" ({failed} failed)" if failed else "")


#: Columns of the headline table: (title, condition, metric, unit); ``settle`` is :func:`_settle_cell`.
HEADLINE = (
    ("settle s, ideal", "ideal", "settle", 1.0),
    ("settle s, limits", "limits", "settle", 1.0),
    ("settle s, mismatch", "mismatch", "settle", 1.0),
    ("settle s, large error", "large-error", "settle", 1.0),
    ("RMS late mm, ideal", "ideal", "rms_late", 1e-3),
    ("RMS late mm, 50 Hz", "50hz", "rms_late", 1e-3),
    ("RMS late mm, noise", "noise", "rms_late", 1e-3),
    ("RMS run mm, ideal", "ideal", "rms_run", 1e-3),
    ("peak effort, ideal", "ideal", "peak_effort", 1.0),
    ("peak effort, large error", "large-error", "peak_effort", 1.0),
    ("effort, noise", "noise", "effort", 1.0),
    ("saturated %, limits", "limits", "saturated_fraction", 1e-2),
)


def markdown(suite: Suite) -> str:
    """``compare.md``: the headline table, one table per metric and condition, and every run.

    Every cell of the summary tables is the median over the trajectories of
    one controller, model and condition.
    """
    runs = suite.runs
    conds = list(dict.fromkeys(r.condition for r in runs))
    groups: dict[tuple[str, str], dict[str, list[RunResult]]] = {}
    for r in runs:
        groups.setdefault((r.model, r.label), {}).setdefault(r.condition, []).append(r)
    trajs = list(dict.fromkeys(r.trajectory for r in runs))
    quick = f"; quick mode (runs cut at {QUICK_DURATION:g} s)" if suite.settings.get("quick") else ""
    lines = [
        "# varipole compare",
        "",
        (f"{len(runs)} runs: {len(trajs)} trajectories ({', '.join(trajs)}), {len(conds)} conditions "
         f"({', '.join(conds)}), {len(groups)} controller/model pairs{quick}."),
        "",
        ("Each cell is the median over the trajectories. Settling: to within "
         f"{SETTLE_TOLERANCE * 100:g} cm until the end, `never` where the median run never settled, "
         "`(n/N)` where not every run settled. Errors are distances |(e1, e2)|; \"late\" is the last "
         f"{LATE_FRACTION:.0%} of the run. Effort: (1/T)∫u·u dt, peak effort max u·u, with u = (v, ω) "
         "((m/s)² + (rad/s)²) or (τr, τl) ((N m)²)."),
        "",
    ]

    def row(model: str, label: str, cells: Iterable[str]) -> str:
        return f"| {model} | {label} | " + " | ".join(cells) + " |"

    def cell(rs: Sequence[RunResult], name: str, unit: float) -> str:
        return _settle_cell(rs) if name == "settle" else _metric_cell(rs, name, unit)

    heads = [h for h in HEADLINE if h[1] in conds]
    timing = ("`ControlLoop.step` µs, median / p99", "compiled law µs")
    lines.extend(["## Headline", "", row("model", "controller", [h[0] for h in heads] + list(timing)),
                  "|---|---|" + "---|" * (len(heads) + len(timing))])  # fmt: skip
    for (model, label), by_cond in groups.items():
        every = [r for rs in by_cond.values() for r in rs]
        cells = [cell(by_cond.get(c, []), name, unit) if c in by_cond else "" for _, c, name, unit in heads]
        cells += [f"{_metric_cell(every, 'step_us_median', digits=3)} / {_metric_cell(every, 'step_us_p99', digits=3)}",
                  _metric_cell(every, "kernel_us_median")]  # fmt: skip
        lines.append(row(model, label, cells))
    lines.append("")

    tables = (
        ("Settling time, s", "settle", 1.0),
        ("RMS error after settling, mm", "rms_after", 1e-3),
        ("Peak error after settling, mm", "peak_after", 1e-3),
        ("RMS error over the last half, mm", "rms_late", 1e-3),
        ("RMS error over the whole run, mm", "rms_run", 1e-3),
        ("Effort (1/T)∫u·u dt", "effort", 1.0),
        ("Peak effort max u·u", "peak_effort", 1.0),
        ("Saturated control samples, %", "saturated_fraction", 1e-2),
        ("Largest command/limit ratio", "peak_limit_ratio", 1.0),
    )
    lines.extend(["## By condition", ""])
    for title, name, unit in tables:
        lines.extend([f"### {title}", "", row("model", "controller", conds), "|---|---|" + "---|" * len(conds)])
        for (model, label), by_cond in groups.items():
            lines.append(row(model, label, [cell(by_cond[c], name, unit) if c in by_cond else "" for c in conds]))
        lines.append("")

    failed = [r for r in runs if r.status != "ok"]
    if failed:
        lines.extend(["## Failed runs", ""] + [f"* {r.trajectory}, {r.model}, {r.condition}, {r.label}: {r.status}"
                                               for r in failed] + [""])  # fmt: skip

    cols = ("trajectory", "model", "condition", "controller", "settle s", "RMS after mm", "peak after mm",
            "RMS late mm", "RMS run mm", "effort", "peak effort", "peak v", "peak ω", "peak τr", "peak τl",
            "sat. %", "step µs median / p99")  # fmt: skip
    lines.extend(["## Every run", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)])
    for r in runs:
        values = [_fmt(r.settle_time), _fmt(r.rms_after, 1e-3), _fmt(r.peak_after, 1e-3), _fmt(r.rms_late, 1e-3),
                  _fmt(r.rms_run, 1e-3), _fmt(r.effort), _fmt(r.peak_effort), _fmt(r.peak_v), _fmt(r.peak_omega),
                  _fmt(r.peak_tau_r), _fmt(r.peak_tau_l), _fmt(r.saturated_fraction, 1e-2),
                  f"{_fmt(r.step_us_median, digits=3)} / {_fmt(r.step_us_p99, digits=3)}"]  # fmt: skip
        lines.append("| " + " | ".join([r.trajectory, r.model, r.condition, r.label] + values) + " |")
    lines.append("")
    return "\n".join(lines)


def write_compare(
    out_dir: str | os.PathLike[str] | OutputFolder,
    suite: Suite,
    *,
    figures: Callable[[Path, Suite], object] | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Write ``compare.csv``, ``compare.md``, ``compare.json`` (and ``figures/``) into ``out_dir`` atomically.

    Everything goes to a temporary sibling folder, which replaces ``out_dir``
    as a whole only when every file is complete, and only if varipole wrote
    it (or ``overwrite``): see :func:`varipole.export.atomic_folder`.

    Parameters
    ----------
    out_dir : path-like or OutputFolder
    suite : Suite
    figures : callable, optional
        Called with the (temporary) ``figures`` folder and the suite to fill it.
    overwrite : bool
        Replace a non-empty folder varipole did not write, or changed since.

    Returns
    -------
    list of Path
        The files written, under ``out_dir``.
    """
    with atomic_folder(out_dir, overwrite=overwrite) as tmp:
        (tmp / "compare.csv").write_text(csv_text(suite.runs), encoding="utf-8")
        (tmp / "compare.md").write_text(markdown(suite), encoding="utf-8")
        (tmp / "compare.json").write_text(json.dumps(json_ready(suite.settings), indent=2, ensure_ascii=False) + "\n",
                                          encoding="utf-8")  # fmt: skip
        if figures is not None:
            (tmp / "figures").mkdir()
            figures(tmp / "figures", suite)
        written = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
    return [Path(out_dir) / p for p in written]
