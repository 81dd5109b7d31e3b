"""What every number of a run's outputs means: the units and meanings written into ``summary.json``.

One scheme for both files of ``varipole run``: ``summary.json`` holds a
``units`` map from the dotted path of each of its numbers (``[]`` for any list
index, e.g. ``metrics.error_at[].t``) to its unit, and a ``columns`` map from
each ``trajectory.csv`` column to ``{"unit", "meaning"}``. Units are SI, as
text: ``"m"``, ``"s"``, ``"m/s"``, ``"1/s^2"``, ``"N m"``; ``"1"`` marks a
dimensionless number or a count.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["SIGNAL_UNITS", "column_docs", "summary_units", "gain_unit"]

#: Unit and meaning of each signal a run can write (``trajectory.csv`` columns, ``metrics.peaks`` keys).
SIGNALS: Mapping[str, tuple[str, str]] = {
    "t": ("s", "sample time"),
    "x": ("m", "robot position x (axle centre)"),
    "y": ("m", "robot position y (axle centre)"),
    "theta": ("rad", "robot heading, continuous (not wrapped)"),
    "v": ("m/s", "robot speed along its heading (negative: backwards)"),
    "omega": ("rad/s", "robot turn rate"),
    "x_d": ("m", "desired position x"),
    "y_d": ("m", "desired position y"),
    "e1": ("m", "x - x_d"),
    "e2": ("m", "y - y_d"),
    "e": ("m", "distance to the desired point, hypot(e1, e2)"),
    "theta_d": ("rad", "direction of the desired velocity, atan2(y_d', x_d'), unwrapped; held from the last "
                       "moving sample where the desired point rests (a robot driving backwards faces theta_d + pi)"),
    "v_d": ("m/s", "desired speed, hypot(x_d', y_d') (never negative)"),
    "u1": ("m/s^2", "kinematic law: u1 = v' (eq. 7)"),
    "u2": ("rad/s", "kinematic law: u2 = omega command (eq. 7)"),
    "a": ("m/s^2", "dynamic law: a = v' (the prolonged state)"),
    "w1": ("m/s^3", "dynamic law: w1 = a'"),
    "u2bar": ("rad/s^2", "dynamic law: omega'"),
    "tau_r": ("N m", "right wheel torque"),
    "tau_l": ("N m", "left wheel torque"),
    "pole_scale": ("1", "limit-aware poles: the factor sigma the nominal PD-eigenvalues are multiplied by"),
    "limit_ratio": ("1", "largest command / limit ratio at the last control sample (0 without limits)"),
    "wheel_speed_r": ("rad/s", "MuJoCo body: right wheel spin rate"),
    "wheel_speed_l": ("rad/s", "MuJoCo body: left wheel spin rate"),
    "slip_r": ("m/s", "MuJoCo body: right tyre's longitudinal slip, hub speed minus r * wheel speed"),
    "slip_l": ("m/s", "MuJoCo body: left tyre's longitudinal slip"),
    "slip_lateral": ("m/s", "MuJoCo body: sideways speed of the axle centre (the no-slip constraint sets it to 0)"),
    "caster_load": ("N", "MuJoCo body: normal load on the caster"),
}
SIGNAL_UNITS = {name: unit for name, (unit, _) in SIGNALS.items()}


def gain_unit(order: int, j: int) -> str:
    """The unit of ``α_j`` in ``e^(n) + α_n e^(n-1) + ... + α_1 e = 0`` (``α_j`` multiplies ``e^(j-1)``)."""
    power = order - j + 1
    return "1/s" if power == 1 else f"1/s^{power}"


def column_docs(header: tuple[str, ...], order: int, *, nominal: bool) -> dict[str, dict[str, str]]:
    """``{column: {"unit", "meaning"}}`` for a ``trajectory.csv`` header.

    ``nominal``: the gain columns are those of the nominal schedule (limit-aware poles).
    """
    out = {}
    for name in header:
        if name.startswith("alpha_"):
            axis, j = name[6], int(name[7:].split("_")[0])
            which = "nominal PD-eigenvalues (the law used those of pole_scale times them)" if nominal else "PD-eigenvalues"
            out[name] = {"unit": gain_unit(order, j),
                         "meaning": f"gain alpha_{j} of axis {axis} at t, from poles.{axis}'s {which}; "
                                    f"it multiplies the error's derivative of order {j - 1}"}  # fmt: skip
        else:
            unit, meaning = SIGNALS.get(name, ("", ""))
            out[name] = {"unit": unit, "meaning": meaning}
    return out


#: Units of the fixed entries of ``summary.json`` (``metrics.peaks.*`` and the CSV-backed keys are added per run).
_FIXED: Mapping[str, str] = {
    "metrics.max_error": "m", "metrics.rms_error": "m", "metrics.after_window_start": "s",
    "metrics.max_error_after_window": "m", "metrics.rms_error_after_window": "m",
    "metrics.settling_time": "s", "metrics.settle_tolerance": "m",
    "metrics.max_abs_e1": "m", "metrics.max_abs_e2": "m",
    "metrics.final_error.e1": "m", "metrics.final_error.e2": "m", "metrics.final_error.e": "m",
    "metrics.error_at[].t": "s", "metrics.error_at[].e1": "m", "metrics.error_at[].e2": "m", "metrics.error_at[].e": "m",
    "metrics.saturated_fraction": "1", "metrics.peak_limit_ratio": "1",
    "parameters.duration": "s", "parameters.dt": "s", "parameters.sample_dt": "s",
    "parameters.initial.x": "m", "parameters.initial.y": "m", "parameters.initial.theta": "rad",
    "parameters.initial.v": "m/s", "parameters.initial.a": "m/s^2", "parameters.initial.omega": "rad/s",
    **{f"parameters.{key}.{k}": u for key in ("robot", "plant_robot") for k, u in
       (("mass", "kg"), ("inertia", "kg m^2"), ("com_offset", "m"), ("wheel_radius", "m"), ("half_track", "m"))},
    "parameters.control.rate": "Hz", "parameters.control.delay": "1", "parameters.control.v_min": "m/s",
    "parameters.sensors.x": "m", "parameters.sensors.y": "m", "parameters.sensors.theta": "rad",
    "parameters.sensors.v": "m/s", "parameters.sensors.omega": "rad/s",
    "parameters.limits.wheel_torque": "N m", "parameters.limits.wheel_speed": "rad/s",
    "parameters.limits.linear_acceleration": "m/s^2", "parameters.limits.angular_acceleration": "rad/s^2",
    "parameters.poles.adaptive.min_scale": "1", "parameters.poles.adaptive.bandwidth": "rad/s",
    "parameters.poles.adaptive.margin": "1",
    "parameters.trajectory.time_scale": "1", "parameters.trajectory.end_time": "s",
    **{f"stability.{axis}.{k}": u for axis in "xy" for k, u in
       (("horizon_s[]", "s"), ("growth_exponent[]", "1"), ("extended_mean[]", "1/s"),
        ("worst_window_mean[]", "1/s"), ("window_s", "s"), ("min_separation", "1/s"))},
    "run.n_rhs": "1", "run.wall_time_s": "s", "run.samples": "1", "run.control_period_s": "s",
}  # fmt: skip


def summary_units(peaks: Mapping[str, Any]) -> dict[str, str]:
    """The ``units`` map of a summary whose ``metrics.peaks`` has these keys."""
    return {**_FIXED, **{f"metrics.peaks.{k}": SIGNAL_UNITS.get(k, "") for k in peaks}}
