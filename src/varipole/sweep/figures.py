"""Figures of a sweep (matplotlib, imported here only): heat maps over two axes, distributions.

* ``success_<a>_<b>.png`` and ``settling_<a>_<b>.png``: success rate and
  median settling time over the first two numeric axes (a random axis is
  binned in :data:`BINS` bins), e.g. the region of attraction over the start
  offset and the heading error;
* ``distributions.png``: histograms of the error after settling and of the
  control effort.

Every caption states the sweep's run count and seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["save_figures", "heat_map_data", "BINS"]

#: Bins of a random axis in a heat map.
BINS = 12


def _numeric(results, sweep) -> list[str]:
    keys = []
    for axis in sweep.axes:
        col = results.column(axis.key).to_numpy(zero_copy_only=False)
        if col.dtype.kind in "fi" and len(np.unique(col)) > 1:
            keys.append(axis.key)
    return keys


def _bins(values: np.ndarray, axis) -> tuple[np.ndarray, np.ndarray]:
    """``(index of each value, centres)``: a grid axis's own values, else equal-width bins."""
    if axis.grid:
        centres = np.unique(values)
        return np.searchsorted(centres, values), centres
    edges = np.linspace(values.min(), values.max(), BINS + 1)
    return np.clip(np.searchsorted(edges, values, side="right") - 1, 0, BINS - 1), 0.5 * (edges[1:] + edges[:-1])


def heat_map_data(results, sweep, a: str, b: str) -> dict[str, np.ndarray]:
    """Success rate and median settling time per cell of axes ``a`` (rows) and ``b`` (columns)."""
    axes = {x.key: x for x in sweep.axes}
    ia, ca = _bins(results.column(a).to_numpy(zero_copy_only=False).astype(float), axes[a])
    ib, cb = _bins(results.column(b).to_numpy(zero_copy_only=False).astype(float), axes[b])
    success = results.column("success").to_numpy(zero_copy_only=False).astype(float)
    settle = results.column("settling_time").to_numpy(zero_copy_only=False).astype(float)
    rate = np.full((len(ca), len(cb)), np.nan)
    median = np.full((len(ca), len(cb)), np.nan)
    for i in range(len(ca)):
        for j in range(len(cb)):
            cell = (ia == i) & (ib == j)
            if cell.any():
                rate[i, j] = success[cell].mean()
                s = settle[cell]
                if np.isfinite(s).any():
                    median[i, j] = np.nanmedian(s)
    return {"rows": ca, "columns": cb, "success_rate": rate, "median_settling_time": median}


def save_figures(folder: Path, results, sweep) -> list[Path]:
    """Draw the sweep's figures into ``folder``; the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    caption = f"{sweep.count} runs of {sweep.base}, seed {sweep.seed}, tolerance {sweep.tolerance:g} m"
    written = []
    keys = _numeric(results, sweep)
    if len(keys) >= 2:
        a, b = keys[:2]
        data = heat_map_data(results, sweep, a, b)
        for name, label, cmap in (("success", "success rate", "viridis"),
                                  ("settling", "median settling time (s)", "magma")):  # fmt: skip
            values = data["success_rate"] if name == "success" else data["median_settling_time"]
            fig, ax = plt.subplots(figsize=(6, 4.5))
            mesh = ax.pcolormesh(data["columns"], data["rows"], values, shading="nearest", cmap=cmap)
            fig.colorbar(mesh, ax=ax, label=label)
            ax.set_xlabel(b)
            ax.set_ylabel(a)
            ax.set_title(f"{label} over {a} and {b}")
            fig.subplots_adjust(bottom=0.17)
            fig.text(0.01, 0.01, caption, fontsize=7)
            path = folder / f"{name}_{a}_{b}.png".replace("/", "_")
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path)
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, key, label in ((axs[0], "rms_error_settled", "RMS error after settling (m)"),
                           (axs[1], "effort", "control effort")):  # fmt: skip
        v = results.column(key).to_numpy(zero_copy_only=False).astype(float)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=40)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    fig.suptitle("distributions")
    fig.text(0.01, 0.01, caption, fontsize=7)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path = folder / "distributions.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written
