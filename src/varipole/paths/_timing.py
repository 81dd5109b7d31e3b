"""Limit-aware timing of a geometric path: the fastest ``s(t)`` whose commands stay within the limits.

Along a segment ``z(s)`` timed by ``s(t)`` (``x = ṡ²``, ``u = s̈``), with
``g = |z'|``, ``k = (z' × z'')/g²`` (turning per unit of ``s``):

* speed ``v = ±g ṡ``, turning rate ``ω = k ṡ``: wheel speeds ``(|v| ± b ω)/r``
  and ``max_speed`` bound ``x`` alone;
* ``v' = ±(g' x + g u)``, ``ω' = k' x + k u`` and the torques
  ``τ = B⁻¹(ū - A(v, ω))`` are linear in ``(u, x)``.

That is the structure of time-optimal path parameterisation (TOPP). On a
grid over ``s`` a backward pass computes the largest reachable ``x`` at each
point from which the end (at rest) can still be reached, and a forward pass
accelerates as hard as the limits and that bound allow (the reachability
analysis of TOPP-RA, in closed form since every constraint is one row).
The profile's ``s̈`` jumps, so ``ṡ(t)`` is then smoothed: sampled every
``h`` seconds it becomes the coefficients of a quartic B-spline (a
variation-diminishing smoother), whose integral is the quintic ``s(t)``:
``s⃛`` is continuous and bounded, ``z'''`` too. The result is checked on a
dense time grid through the flatness maps, and every time of the segment is
stretched by the smallest factor that brings each demand back within
``margin`` of its limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._numbers import real, whole
from .._series import check_order
from ..hardware import Limits
from ..models import RobotParams
from ..trajectories import Trajectory
from ._geometry import GeometricPath, PathSegment, path_from_points

__all__ = ["TimedPath", "time_path", "demands", "compose", "SPEED_LIMITS", "DEFAULT_MARGIN"]

#: Default fraction of every limit the timed reference may use (the rest is the feedback's).
DEFAULT_MARGIN = 0.8
#: Longest default smoothing step of ``ṡ(t)``, s: longer is gentler on a sampled controller (smaller jerk) and slower.
DEFAULT_SMOOTH_TIME = 0.06
#: Longest smoothing step where a segment starts and stops, s; and at most its unsmoothed time over ``END_SHARE``
#: (the wider steps cost about ``3 END_SMOOTH_TIME`` of time per segment).
END_SMOOTH_TIME = 0.5
END_SHARE = 60.0
#: The smoothing step widens to ``END_SMOOTH_TIME`` within this time of a start or a stop, s.
END_WINDOW = 1.0
#: Demands that scale with ``ṡ`` (the others scale with ``ṡ²``).
SPEED_LIMITS = ("wheel_speed", "max_speed")
#: Slowest speed (m/s) a timing may need somewhere on a path before it is refused as infeasible there.
MIN_SPEED = 1e-4
#: Rounds of tightening the limits where the smoothed timing overshot them, before the final uniform stretch.
REFINE = 3
#: A timing faster than this somewhere (m/s) means nothing bounds the speed there.
MAX_SPEED = 1e4
#: Samples per smoothing step on the dense grid that checks the timed reference.
CHECK_PER_STEP = 12


def compose(zs: list[NDArray], d: list[NDArray]) -> NDArray:
    """Derivatives of ``z(s(t))`` by Faà di Bruno's formula: ``z^(n) = Σ_k Z^(k)(s) B_{n,k}(s', s'', …)``.

    Parameters
    ----------
    zs : list of ndarray, shape (..., 2)
        ``Z, Z', …`` at ``s(t)`` (as many as derivatives wanted).
    d : list of ndarray, shape (...)
        ``s', s'', …`` at ``t`` (one fewer).

    Returns
    -------
    ndarray, shape (..., len(zs), 2)
    """
    out = [zs[0]]
    bell = {(0, 0): np.ones_like(d[0]) if d else 1.0}  # Bell polynomials B_{n,k} by their recursion
    for n in range(1, len(zs)):
        bell[(n, 0)] = np.zeros_like(d[0])
        total = np.zeros_like(zs[0])
        for k in range(1, n + 1):
            bell[(n, k)] = sum(math.comb(n - 1, i - 1) * d[i - 1] * bell[(n - i, k - 1)]
                               for i in range(1, n - k + 2) if (n - i, k - 1) in bell)  # fmt: skip
            total = total + zs[k] * np.asarray(bell[(n, k)])[..., None]
        out.append(total)
    return np.stack(out, axis=-2)


@dataclass(frozen=True)
class _TimedSegment:
    segment: PathSegment
    s_of_t: Any  # BSpline of degree 5: s(t - start)
    start: float
    duration: float


class TimedPath(Trajectory):
    """A geometric path with a limit-aware clock: a :class:`~varipole.trajectories.Trajectory`.

    Built by :func:`time_path`. The robot starts at rest at ``t = 0``, stops
    at every cusp and rests at the end (the position is held after
    :attr:`end_time`).

    Attributes
    ----------
    end_time : float
        s.
    info : mapping
        ``duration``, ``margin``, the largest demand/limit ratio ``peak_ratio`` and the limit
        it belongs to (``binding``), each limit's peak ratio (``ratios``) and share of the time
        within 2 % of the margin (``binding_share``), the stretch applied after smoothing per
        segment, the grid. ``summary.json`` shows it under ``trajectory``.
    """

    def __init__(self, pieces: tuple[_TimedSegment, ...], info: Mapping[str, Any]) -> None:
        self.pieces = pieces
        self.end_time = float(pieces[-1].start + pieces[-1].duration)
        self._starts = np.array([p.start for p in pieces])
        self.info = info

    @staticmethod
    def segment_flag(piece: _TimedSegment, tau: NDArray, count: int) -> NDArray:
        """``z … z^(count-1)`` on one piece at local times ``tau`` (clipped to it): shape ``(..., count, 2)``."""
        tau = np.clip(tau, 0.0, piece.duration)
        s = piece.s_of_t(tau)
        d = [piece.s_of_t(tau, nu=k) if k <= 5 else np.zeros_like(tau) for k in range(1, count)]
        return compose([piece.segment.curve(s, k) for k in range(count)], d)

    def flag(self, t: ArrayLike, count: int) -> NDArray[np.float64]:
        """Derivatives ``0 … count-1`` stacked: shape ``(..., count, 2)``; at rest outside ``[0, end_time]``."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (count, 2))
        seg = np.clip(np.searchsorted(self._starts, t, side="right") - 1, 0, len(self.pieces) - 1)
        for i, piece in enumerate(self.pieces):
            mask = seg == i
            if mask.any():
                out[mask] = self.segment_flag(piece, t[mask] - piece.start, count)
        outside = (t < 0) | (t > self.end_time)
        out[outside, 1:] = 0.0
        return out

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        order = check_order(order)
        return self.flag(t, order + 1)[..., order, :]

    def __repr__(self) -> str:
        return f"TimedPath({len(self.pieces)} segment(s), end_time={self.end_time:.6g})"


# --- demands ------------------------------------------------------------------


def demands(flag: NDArray, direction: ArrayLike, limits: Limits, robot: RobotParams, *,
            max_speed: float | None = None) -> dict[str, NDArray]:  # fmt: skip
    """The reference's own commands against each limit, as demand/limit ratios.

    Computed through the flatness maps (:func:`varipole.flatness.dynamic_from_flat` and
    :meth:`~varipole.models.RobotParams.torques`), independently of the timing's formulas.

    Parameters
    ----------
    flag : ndarray, shape (..., 4, 2)
        ``z, z', z'', z'''``.
    direction : array_like, shape (...)
        1 driving forwards, -1 backwards (the sign of ``v``).
    limits : Limits
    robot : RobotParams
    max_speed : float, optional
        m/s.

    Returns
    -------
    dict of str to ndarray, shape (...)
        One entry per limit set: ``|demand| / limit``.
    """
    from ..flatness import dynamic_from_flat

    sign = np.asarray(direction, dtype=float)
    q, w = dynamic_from_flat(flag)
    v, omega, a, w2 = sign * q[..., 3], q[..., 4], sign * q[..., 5], w[..., 1]
    r, b = robot.wheel_radius, robot.half_track
    out: dict[str, NDArray] = {}
    if limits.wheel_speed is not None:
        out["wheel_speed"] = (np.abs(v) + b * np.abs(omega)) / r / limits.wheel_speed
    if max_speed is not None:
        out["max_speed"] = np.abs(v) / max_speed
    if limits.linear_acceleration is not None:
        out["linear_acceleration"] = np.abs(a) / limits.linear_acceleration
    if limits.angular_acceleration is not None:
        out["angular_acceleration"] = np.abs(w2) / limits.angular_acceleration
    if limits.wheel_torque is not None:
        tau = robot.torques(v, omega, np.stack([a, w2], axis=-1))
        out["wheel_torque"] = np.abs(tau).max(axis=-1) / limits.wheel_torque
    return out


def _rows(seg: PathSegment, s: NDArray, limits: Limits, robot: RobotParams, margin: float,
          max_speed: float | None) -> tuple[list[str], NDArray, NDArray, NDArray, dict[str, NDArray]]:  # fmt: skip
    """Per grid point: ``|P u + R x| <= L`` rows (names, P, R, L) and the caps on ``x`` by name."""
    z = seg.flag(s, 4)
    z1, z2, z3 = z[:, 1], z[:, 2], z[:, 3]
    g = np.hypot(z1[:, 0], z1[:, 1])
    dot12 = np.einsum("ij,ij->i", z1, z2)
    cr12 = z1[:, 0] * z2[:, 1] - z1[:, 1] * z2[:, 0]
    cr13 = z1[:, 0] * z3[:, 1] - z1[:, 1] * z3[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        gp, k1 = dot12 / g, cr12 / g**2
        k1p = cr13 / g**2 - 2 * cr12 * dot12 / g**4
    sig = float(seg.direction)
    names, P, R, L = [], [], [], []

    def row(name: str, p: NDArray, q: NDArray, limit: float) -> None:
        names.append(name), P.append(p), R.append(q), L.append(margin * limit)

    if limits.linear_acceleration is not None:
        row("linear_acceleration", sig * g, sig * gp, limits.linear_acceleration)
    if limits.angular_acceleration is not None:
        row("angular_acceleration", k1, k1p, limits.angular_acceleration)
    if limits.wheel_torque is not None:
        m, j, d, r, b = robot.mass, robot.turning_inertia, robot.com_offset, robot.wheel_radius, robot.half_track
        base_p, base_r = m * r / 2 * sig * g, m * r / 2 * (sig * gp - d * k1**2)
        turn_p, turn_r = r * j / (2 * b) * k1, r * j / (2 * b) * (k1p + d * m / j * sig * g * k1)
        row("wheel_torque", base_p + turn_p, base_r + turn_r, limits.wheel_torque)
        row("wheel_torque", base_p - turn_p, base_r - turn_r, limits.wheel_torque)
    caps: dict[str, NDArray] = {}
    with np.errstate(divide="ignore"):
        if limits.wheel_speed is not None:
            caps["wheel_speed"] = (margin * robot.wheel_radius * limits.wheel_speed / (g + robot.half_track * np.abs(k1)))**2
        if max_speed is not None:
            caps["max_speed"] = (margin * max_speed / g) ** 2
    n = s.size
    stack = (lambda a: np.stack(a, axis=1)) if names else (lambda a: np.zeros((n, 0)))
    return names, stack(P), stack(R), np.array(L), caps


def _reachability(names: list[str], P: NDArray, R: NDArray, L: NDArray, caps: dict[str, NDArray], ds: float,
                  tight: NDArray):  # fmt: skip
    """TOPP on the grid: ``x_i = ṡ²`` at the grid points, at rest at both ends, and what bounds it.

    ``tight`` (per grid point, <= 1) scales every limit in units of ``x`` (accelerations, torques, ``ṡ²`` caps).
    """
    n = P.shape[0]
    p = np.concatenate([P, -P], axis=1)
    r = np.concatenate([R, -R], axis=1)
    lim = np.concatenate([L, L])[None, :] * tight[:, None]
    row_names = names + names
    tiny = 1e-12 * max(1.0, float(np.abs(p).max(initial=0.0)))
    up, lo = p > tiny, p < -tiny
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(up, lim / p, np.inf)  # u <= alpha - beta x
        beta = np.where(up, r / p, 0.0)
        gamma = np.where(lo, lim / p, -np.inf)  # u >= gamma - delta x
        delta = np.where(lo, r / p, 0.0)
        # caps on x: rows without u, and pairs of an upper and a lower row that would cross
        zero_cap = np.where(~(up | lo) & (r > 0), lim / r, np.inf)
        slope = beta[:, :, None] - delta[:, None, :]
        pair = np.where(slope > 0, (alpha[:, :, None] - gamma[:, None, :]) / slope, np.inf)
    cap_by = {name: np.full(n, np.inf) for name in set(row_names) | set(caps)}
    for j, name in enumerate(row_names):
        cap_by[name] = np.minimum(cap_by[name], np.minimum(zero_cap[:, j], pair[:, j, :].min(axis=1, initial=np.inf)))
    for name, cap in caps.items():
        cap_by[name] = np.minimum(cap_by[name], np.nan_to_num(cap, nan=0.0) * tight)
    xcap = np.min(np.stack(list(cap_by.values())), axis=0) if cap_by else np.full(n, np.inf)
    xcap = np.maximum(np.nan_to_num(xcap, nan=0.0), 0.0)
    # backward: the largest x from which the rest at the end stays reachable
    k_hi = np.empty(n)
    k_hi[-1] = 0.0
    coef = 1.0 - 2 * ds * delta
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(n - 2, -1, -1):
            bound = np.where(coef[i] > 0, (k_hi[i + 1] - 2 * ds * gamma[i]) / coef[i], np.inf)
            k_hi[i] = min(xcap[i], bound.min(initial=np.inf))
    # forward: as fast as the limits and the backward bound allow
    x = np.zeros(n)
    with np.errstate(over="ignore", invalid="ignore"):  # an unbounded speed is refused by the caller
        x = _forward(x, alpha, beta, k_hi, ds)
    return x, xcap, cap_by


def _forward(x: NDArray, alpha: NDArray, beta: NDArray, k_hi: NDArray, ds: float) -> NDArray:
    """TOPP's forward pass: from rest, the largest ``s̈`` the limits and the backward bound ``k_hi`` allow."""
    for i in range(x.size - 1):
        u = min((alpha[i] - beta[i] * x[i]).min(initial=np.inf), (k_hi[i + 1] - x[i]) / (2 * ds))
        x[i + 1] = min(max(x[i] + 2 * ds * u, 0.0), k_hi[i + 1])
    return x


def _refuse_infeasible(seg_index: int, seg: PathSegment, s: NDArray, x: NDArray, xcap: NDArray,
                       cap_by: Mapping[str, NDArray]) -> None:  # fmt: skip
    """Raise naming the place on the path and the limit where no timing can move (or nothing bounds the speed)."""
    g = np.hypot(*seg.curve(s, 1).T)
    if not np.all(np.sqrt(x) * g < MAX_SPEED):
        raise ScenarioError("limits", "nothing bounds the speed along the path (e.g. a straight stretch with only "
                            "an angular acceleration limit): set `limits.wheel_speed`, a linear acceleration or "
                            "torque limit, or `max_speed`.")  # fmt: skip
    speed = np.sqrt(xcap) * g
    inner = np.arange(1, s.size - 1)
    slow = inner[speed[inner] < MIN_SPEED]
    if slow.size:
        i = int(slow[0])
        name = min(cap_by, key=lambda k: cap_by[k][i])
        pos = seg.curve(np.array([s[i]]), 0)[0]
        curv = seg.curve(np.array([s[i]]), 2)[0]
        raise ScenarioError(
            "trajectory",
            f"no timing can move along the path at s = {s[i]:.6g} m of segment {seg_index} (x, y) = "
            f"({pos[0]:.6g}, {pos[1]:.6g}) within `{'limits.' if name != 'max_speed' else ''}{name}`: it allows "
            f"at most {speed[i]:.3g} m/s there (|z''| = {np.hypot(*curv):.3g} 1/m): the path is too sharp there; "
            "smooth it or split it at a cusp.",
        )


def _spacing(total: float, h: float, h_end: float) -> NDArray:
    """Knots of the smoothing spline over ``[0, total]``: every ``h``, widening to ``h_end`` near both ends."""
    window = min(END_WINDOW, total / 4)
    knots = [0.0]
    while knots[-1] < total:
        x = knots[-1]
        near = min(x, total - x)
        w = float(np.clip(2 - near / window, 0.0, 1.0))  # 1 within `window` of an end, 0 beyond twice that
        knots.append(x + h + (h_end - h) * w)
    return np.array(knots) * (total / knots[-1])


def _smooth(t: NDArray, q: NDArray, length: float, h: float, h_end: float):
    """``ṡ(t)`` sampled at the Greville points of a quartic B-spline, as its coefficients; ``s(t)`` its integral.

    A B-spline with non-negative coefficients taken from ``ṡ`` is a variation-diminishing smoother of it;
    its integral is a quintic spline, continuous up to ``s⁗``. The knots are every ``h``, widening to
    ``h_end`` where the robot starts and stops (where a sampled law is most sensitive to jerk).
    """
    from scipy.interpolate import BSpline

    k = 4
    inner = _spacing(float(t[-1]), h, max(h, h_end))
    lead, tail = inner[1] - inner[0], inner[-1] - inner[-2]
    knots = np.concatenate([inner[0] - lead * np.arange(2 * k, 0, -1), inner, inner[-1] + tail * np.arange(1, 2 * k + 1)])
    greville = np.convolve(knots[1:-1], np.ones(k) / k, mode="valid")[: knots.size - k - 1]
    coef = np.where((greville > 0) & (greville < t[-1]), np.interp(greville, t, q), 0.0)
    live = np.nonzero(coef > 0)[0]
    start, end = knots[live[0]], knots[live[-1] + k + 1]
    area = float(np.sum(coef * (knots[k + 1 :] - knots[: -k - 1]) / (k + 1)))
    speed = BSpline(knots - start, coef * (length / area), k, extrapolate=False)
    s_of_t = speed.antiderivative()
    s_of_t.extrapolate = True
    return s_of_t, float(end - start)


def _stretch_needed(ratios: Mapping[str, NDArray], margin: float) -> NDArray:
    """Per sample, the time stretch that would bring every demand back within ``margin`` (1 where none is over)."""
    out = np.ones(next(iter(ratios.values())).shape) if ratios else np.ones(1)
    for key, value in ratios.items():
        out = np.maximum(out, value / margin if key in SPEED_LIMITS else np.sqrt(value / margin))
    return out


def _stretched(s_of_t: Any, lam: float):
    from scipy.interpolate import BSpline

    return BSpline(s_of_t.t * lam, s_of_t.c, s_of_t.k)


def _segment_flag(seg: PathSegment, s_of_t: Any, tau: NDArray) -> NDArray:
    piece = _TimedSegment(seg, s_of_t, 0.0, float(tau[-1]))
    return TimedPath.segment_flag(piece, tau, 4)


def time_path(
    path: GeometricPath | ArrayLike,
    limits: Limits,
    robot: RobotParams = RobotParams(),
    *,
    margin: float = DEFAULT_MARGIN,
    max_speed: float | None = None,
    grid_points: int = 2000,
    smooth_time: float | None = None,
) -> TimedPath:
    """The fastest smooth timing of ``path`` whose reference stays within ``margin`` of every limit.

    Parameters
    ----------
    path : GeometricPath or array_like, shape (N, 2)
        A path, or points to interpolate (:func:`~varipole.paths.path_from_points`).
    limits : Limits
        Wheel speed (through ``robot``'s wheel radius and half track), linear and angular
        acceleration, and wheel torque (through ``robot``'s dynamic parameters; set it for the
        dynamic model only).
    robot : RobotParams
    margin : float
        In ``(0, 1]``: the fraction of each limit (and of ``max_speed``) the reference may use.
    max_speed : float, optional
        m/s, a bound on ``|v|``.
    grid_points : int
        Grid points over ``s`` for the whole path (shared out by length, at least 50 per segment).
    smooth_time : float, optional
        The smoothing step ``h`` of ``ṡ(t)``, s; default ``min(DEFAULT_SMOOTH_TIME, duration / 40)``
        per segment. Each segment takes ``3 h`` longer than its unsmoothed optimum
        before the final stretch.

    Returns
    -------
    TimedPath
        At rest at ``t = 0``, at each cusp and at the end; ``info`` records the check.

    Raises
    ------
    ScenarioError
        No limit bounds the speed, or somewhere on the path no speed fits the limits
        (the message names the place and the limit).
    """
    if not isinstance(path, GeometricPath):
        path = path_from_points(path, field="path")
    if not isinstance(limits, Limits):
        raise ScenarioError("limits", f"must be a varipole.hardware.Limits; got {type(limits).__name__}.")
    margin = real(margin, "margin", positive=True, high=1.0)
    if max_speed is not None:
        max_speed = real(max_speed, "max_speed", positive=True)
    grid_points = whole(grid_points, "grid_points", minimum=2)
    if smooth_time is not None:
        smooth_time = real(smooth_time, "smooth_time", positive=True)
    from scipy.ndimage import maximum_filter1d

    pieces, start, stretches, check = [], 0.0, [], []
    for index, seg in enumerate(path.segments):
        n = max(50, round(grid_points * seg.length / path.length))
        s = np.linspace(0.0, seg.length, n + 1)
        rows = _rows(seg, s, limits, robot, margin, max_speed)
        tight = np.ones(n + 1)
        for sweep in range(REFINE + 1):
            x, xcap, cap_by = _reachability(*rows, seg.length / n, tight)
            if sweep == 0:
                _refuse_infeasible(index, seg, s, x, xcap, cap_by)
            q = np.sqrt(x)
            with np.errstate(divide="ignore"):
                t = np.concatenate([[0.0], np.cumsum(2 * (s[1] - s[0]) / (q[:-1] + q[1:]))])
            h = smooth_time if smooth_time is not None else min(DEFAULT_SMOOTH_TIME, max(t[-1] / 40, 1e-3))
            s_of_t, duration = _smooth(t, q, seg.length, h, min(END_SMOOTH_TIME, t[-1] / END_SHARE))
            tau = np.linspace(0.0, duration, CHECK_PER_STEP * math.ceil(duration / h) + 1)[1:-1]  # v = 0 at the ends
            ratios = demands(_segment_flag(seg, s_of_t, tau), seg.direction, limits, robot, max_speed=max_speed)
            stretch = _stretch_needed(ratios, margin)
            if sweep == REFINE or stretch.max() <= 1 + 1e-3:
                break
            # where the smoothing overshot a limit, tighten the limits around that place and time again
            over = np.ones(n + 1)
            np.maximum.at(over, np.clip(np.searchsorted(s, s_of_t(tau)), 0, n), stretch)
            reach = max(1, math.ceil(3 * max(h, END_SMOOTH_TIME) * float(q.max()) / (s[1] - s[0])))
            tight /= maximum_filter1d(over, 2 * reach + 1) ** 2
        lam = max(1.0, float(stretch.max()))
        s_of_t = _stretched(s_of_t, lam)
        pieces.append(_TimedSegment(seg, s_of_t, start, duration * lam))
        check.append((seg, s_of_t, tau * lam))
        stretches.append(lam)
        start += duration * lam
    info = _record(check, limits, robot, margin, max_speed, start, stretches, grid_points)
    return TimedPath(tuple(pieces), info)


def _record(check, limits, robot, margin, max_speed, duration, stretches, grid_points) -> dict[str, Any]:
    """The dense-grid check of the final timing, for ``info`` (and ``summary.json``)."""
    per: dict[str, list[NDArray]] = {}
    for seg, s_of_t, tau in check:
        for k, v in demands(_segment_flag(seg, s_of_t, tau), seg.direction, limits, robot, max_speed=max_speed).items():
            per.setdefault(k, []).append(v)
    ratios = {k: float(np.max(np.concatenate(v))) for k, v in per.items()}
    share = {k: float(np.mean(np.concatenate(v) >= 0.98 * margin)) for k, v in per.items()}
    binding = max(ratios, key=ratios.get) if ratios else None
    return {
        "type": "path",
        "timing": "limits",
        "duration": float(duration),
        "end_time": float(duration),
        "margin": margin,
        "segments": len(check),
        "binding": binding,
        "peak_ratio": ratios.get(binding) if binding else None,
        "ratios": ratios,
        "binding_share": share,
        "stretch": [float(v) for v in stretches],
        "grid_points": grid_points,
        "checked_samples": int(sum(tau.size for _, _, tau in check)),
    }
