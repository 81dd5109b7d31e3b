"""What identification writes: the ``[robot]`` table, the JSON report, the acceleration figure."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ._result import CONDITION_TARGET, VISIBLE, Z95, Identification

__all__ = ["robot_toml", "report", "save_figure"]


def _num(x: float) -> str:
    return repr(float(x))


def robot_toml(result: Identification) -> str:
    """The identified robot as a ``[robot]`` table ready to paste into a scenario (with the intervals as comments)."""
    r = result.robot
    lines = [
        f"# identified by varipole {__version__} from {result.info.get('source', 'a drive')}",
        f"# 95 % intervals: mass [{result.mass.low:.6g}, {result.mass.high:.6g}] kg, "
        f"inertia [{result.inertia.low:.6g}, {result.inertia.high:.6g}] kg m^2, "
        f"com_offset [{result.com_offset.low:.6g}, {result.com_offset.high:.6g}] m",
        f"# excitation: {result.verdict}",
        "[robot]",
        f"mass = {_num(r.mass)}",
        f"inertia = {_num(r.inertia)}",
        f"com_offset = {_num(r.com_offset)}",
        f"wheel_radius = {_num(r.wheel_radius)}",
        f"half_track = {_num(r.half_track)}",
    ]
    return "\n".join(lines) + "\n"


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def report(result: Identification, *, truth: dict[str, float] | None = None) -> dict[str, Any]:
    """The JSON-ready report: estimates with standard errors and intervals, the fit, the excitation verdict."""
    res = result.residuals
    out: dict[str, Any] = {
        "robot": {k: getattr(result.robot, k) for k in ("mass", "inertia", "com_offset", "wheel_radius", "half_track")},
        "estimates": {e.name: e.as_dict() for e in result.estimates},
        "covariance": {"order": ["mass", "com_offset", "inertia"], "matrix": result.covariance.tolist()},
        "theta": {e.name: e.as_dict() for e in result.theta},
        "interval_method": (f"minimum distance from theta to (m, d, I), covariance (G' Cov(theta)^-1 G)^-1 "
                            f"(delta method); +-{Z95:.4f} standard errors (95 %)"),  # fmt: skip
        "consistency": {"chi2": result.consistency[0], "dof": 1, "p_value": result.consistency[1],
                        "largest_relative_misfit": result.info.get("misfit")},  # fmt: skip
        "excitation": {
            "condition_number": _finite(result.condition_number),
            "condition_numbers": {"v_dot": _finite(result.condition_numbers[0]),
                                  "omega_dot": _finite(result.condition_numbers[1])},  # fmt: skip
            "condition_target": CONDITION_TARGET,
            "unseen": list(result.unseen),
            "visible_rule": f"standard error <= {VISIBLE:g} x scale (|value|; com_offset at least 0.02 b)",
            "verdict": result.verdict,
        },
        "differentiator": {
            "method": "Savitzky-Golay derivative (scipy.signal.savgol_coeffs, cubic); regressors through the same filter",
            "window_samples": result.window,
            "window_s": result.window_s,
            "candidates_samples": result.info.get("candidate_windows"),
            "rule": "D-optimal: the candidate of smallest predicted det Cov(theta) under the estimated noise",
        },
        "noise": {"v": result.noise[0], "omega": result.noise[1],
                  "rule": "1.4826 MAD(second difference) / sqrt(6)"},  # fmt: skip
        "residuals": {
            "rms_v_dot": float(np.sqrt(np.mean(res[:, 0] ** 2))),
            "rms_omega_dot": float(np.sqrt(np.mean(res[:, 1] ** 2))),
            "rms_measured_v_dot": float(np.sqrt(np.mean(result.measured[:, 0] ** 2))),
            "rms_measured_omega_dot": float(np.sqrt(np.mean(result.measured[:, 1] ** 2))),
            "windows_used": int(result.t.size),
        },
        "data": {
            "source": result.info.get("source"),
            "samples": result.info.get("samples"),
            "rate_hz": result.info.get("rate_hz"),
            "duration_s": result.info.get("duration_s"),
            "torque_hold": result.torque_hold,
            "torque_limit": result.info.get("torque_limit"),
            "saturated_samples": result.saturated,
            "excluded_windows": result.excluded,
        },
        "friction": {"model": result.friction, "contact_distance": result.contact_distance},
        "warnings": list(result.warnings),
        "versions": {"varipole": __version__, "numpy": np.__version__},
    }
    if truth:
        out["truth"] = {k: {"value": v, "relative_error": getattr(result, k).value / v - 1,
                            "inside_ci95": getattr(result, k).covers(v)} for k, v in truth.items()}  # fmt: skip
    return out


def save_figure(folder: Path, result: Identification) -> list[Path]:
    """``accelerations.png`` and ``.svg``: measured against predicted ``v'`` and ``ω'``, and the residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex="col", gridspec_kw={"width_ratios": [3, 1]})
    labels = (("v' (m/s²)", "v"), ("ω' (rad/s²)", "ω"))
    for row, (label, _) in enumerate(labels):
        ax = axes[row, 0]
        ax.plot(result.t, result.measured[:, row], lw=1.0, label="measured (Savitzky-Golay)")
        ax.plot(result.t, result.predicted[:, row], lw=1.0, ls="--", label="identified model")
        ax.plot(result.t, result.residuals[:, row], lw=0.8, color="0.5", label="residual")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        sc = axes[row, 1]
        sc.plot(result.predicted[:, row], result.measured[:, row], ".", ms=2)
        lo, hi = float(result.measured[:, row].min()), float(result.measured[:, row].max())
        sc.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        sc.set_ylabel("measured")
        sc.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[1, 0].set_xlabel("t (s)")
    axes[1, 1].set_xlabel("predicted")
    m, d, i = result.estimates
    fig.suptitle(f"m = {m.value:.4g} ± {Z95 * m.std_error:.2g} kg, d = {d.value:.4g} ± {Z95 * d.std_error:.2g} m, "
                 f"I = {i.value:.4g} ± {Z95 * i.std_error:.2g} kg m²  (window {result.window_s:.3g} s, "
                 f"condition number {result.condition_number:.3g})", fontsize=10)  # fmt: skip
    fig.tight_layout()
    paths = [folder / "accelerations.png", folder / "accelerations.svg"]
    for p in paths:
        fig.savefig(p, dpi=120)
    plt.close(fig)
    return paths
