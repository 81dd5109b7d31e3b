"""Know your robot: identify the dynamic model's ``m``, ``I`` and ``d`` from a recorded drive.

With the wheel radius ``r`` and half track ``b`` measured, the dynamic model
(METHOD §2) is linear in ``θ = (d, 1/(m r), d m/(m d² + I), b/(r (m d² + I)))``;
:func:`identify` fits it by least squares to the recorded speeds and wheel
torques of a :class:`Drive` (read one with :func:`read_drive`) and returns
``m, d, I`` with standard errors and 95 % intervals, the residuals, the
condition number of the regression and the parameters the data cannot see
(the method is in :mod:`varipole.identify._fit`'s notes).
:func:`plan_excitation` plans a drive that makes every parameter
observable, as a scenario ``varipole run`` accepts.

The command line is ``varipole identify DATA`` and ``varipole identify --plan``.
"""

from __future__ import annotations

from ._data import MIN_DURATION, MIN_SAMPLES, REQUIRED_COLUMNS, Drive, read_bag, read_drive
from ._fit import fit_geometry, identify
from ._plan import Plan, plan_excitation, to_toml
from ._regression import noise_level
from ._report import report, robot_toml, save_figure
from ._result import CONDITION_TARGET, Estimate, Identification

__all__ = [
    "Drive",
    "read_drive",
    "read_bag",
    "REQUIRED_COLUMNS",
    "MIN_SAMPLES",
    "MIN_DURATION",
    "Estimate",
    "Identification",
    "identify",
    "fit_geometry",
    "noise_level",
    "CONDITION_TARGET",
    "Plan",
    "plan_excitation",
    "to_toml",
    "report",
    "robot_toml",
    "save_figure",
    "write_identification",
    "write_plan",
]


def write_identification(out, result: Identification, *, figures: bool = True, overwrite: bool = False,
                         truth: dict | None = None, geometry: tuple[Estimate, Estimate] | None = None) -> dict:  # fmt: skip
    """Write ``robot.toml``, ``identify.json``, ``accelerations.csv`` and ``figures/accelerations.{png,svg}``, atomically.

    ``accelerations.csv`` holds, per window used, ``t`` and the measured,
    predicted and residual ``v'`` (m/s²) and ``ω'`` (rad/s²).

    Parameters
    ----------
    out : path-like or OutputFolder
        Replaced whole if varipole wrote it (see :mod:`varipole._outdir`).
    result : Identification
    figures : bool
        Also draw the figure of measured against predicted accelerations.
    geometry : (Estimate, Estimate), optional
        ``r`` and ``b`` from :func:`fit_geometry`, recorded in the report.

    Returns
    -------
    dict
        The report written.
    """
    import json

    import numpy as np

    from ..export import atomic_folder, json_ready, write_csv

    data = report(result, truth=truth)
    if geometry is not None:
        data["geometry"] = {e.name: e.as_dict() for e in geometry}
        data["geometry"]["method"] = "wheel speeds: v = r (w_r + w_l)/2, omega = (r/b)(w_r - w_l)/2; not propagated"
    table = np.column_stack([result.t, result.measured[:, 0], result.predicted[:, 0], result.residuals[:, 0],
                             result.measured[:, 1], result.predicted[:, 1], result.residuals[:, 1]])  # fmt: skip
    header = ("t", "v_dot", "v_dot_predicted", "v_dot_residual", "omega_dot", "omega_dot_predicted", "omega_dot_residual")
    with atomic_folder(out, overwrite=overwrite) as tmp:
        (tmp / "robot.toml").write_text(robot_toml(result), encoding="utf-8")
        write_csv(tmp / "accelerations.csv", header, table)
        (tmp / "identify.json").write_text(json.dumps(json_ready(data), indent=2) + "\n", encoding="utf-8")
        if figures:
            (tmp / "figures").mkdir()
            save_figure(tmp / "figures", result)
    return data


def write_plan(out, plan: Plan, *, overwrite: bool = False) -> dict:
    """Write ``<name>.toml`` (the scenario), ``reference.csv`` and ``plan.json`` into ``out``, atomically.

    ``reference.csv`` holds ``t, x, y, theta, v, omega, tau_r, tau_l`` of the
    planned drive on the nominal robot, for a robot that follows a trajectory
    itself.
    """
    import json

    import numpy as np

    from ..export import atomic_folder, json_ready, write_csv

    pred = plan.predicted
    data = {
        "scenario_file": f"{plan.scenario['name']}.toml",
        "shape": plan.shape,
        "peaks_on_nominal_robot": plan.peaks,
        "predicted": {
            "condition_number": pred.condition_number,
            "window_s": pred.window_s,
            "noise": {"v": pred.noise[0], "omega": pred.noise[1]},
            "std_error": {e.name: e.std_error for e in pred.estimates},
            "relative_std_error": {e.name: e.std_error / abs(e.value) if e.value else None for e in pred.estimates},
        },
        "scenario": plan.scenario,
    }
    with atomic_folder(out, overwrite=overwrite) as tmp:
        (tmp / f"{plan.scenario['name']}.toml").write_text(plan.toml, encoding="utf-8")
        write_csv(tmp / "reference.csv", ("t", "x", "y", "theta", "v", "omega", "tau_r", "tau_l"),
                  np.column_stack([plan.t, plan.reference]))  # fmt: skip
        (tmp / "plan.json").write_text(json.dumps(json_ready(data), indent=2) + "\n", encoding="utf-8")
    return data
