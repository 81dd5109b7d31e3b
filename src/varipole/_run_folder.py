"""A finished run's folder read back: ``summary.json`` and ``trajectory.csv`` by column name.

Shared by the commands that work on a run ``varipole run`` wrote (``bag``,
``animate``, ``report``); numpy and the standard library only.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ._errors import ScenarioError

__all__ = ["read_run"]


def read_run(run_dir: str | os.PathLike[str], *, field: str = "DIR") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(summary, columns)`` of a run folder: ``summary.json`` and ``trajectory.csv`` by column name.

    Raises
    ------
    ScenarioError
        Not a run folder of varipole (a file missing, unreadable or of another shape).
    """
    folder = Path(run_dir)
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        with open(folder / "trajectory.csv", encoding="utf-8") as f:
            header = f.readline().strip().split(",")
            table = np.loadtxt(f, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise ScenarioError(field, f"must be a folder `varipole run` wrote (summary.json and trajectory.csv); "
                            f"{os.fspath(run_dir)!r}: {getattr(exc, 'strerror', None) or exc}.") from None  # fmt: skip
    model = summary.get("model") if isinstance(summary, dict) else None
    need = {"t", "x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2"} | (
        {"tau_r", "tau_l"} if model == "dynamic" else set())  # fmt: skip
    if model not in ("kinematic", "dynamic") or not need <= set(header) or table.shape[1] != len(header):
        raise ScenarioError(field, f"must be a folder `varipole run` wrote; {os.fspath(run_dir)!r} has no model "
                            "or lacks columns of trajectory.csv.")  # fmt: skip
    return summary, {name: table[:, j] for j, name in enumerate(header)}
