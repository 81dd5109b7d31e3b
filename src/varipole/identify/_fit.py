"""Least-squares identification of the dynamic model's parameters from a recorded drive.

The model (METHOD §2) with ``r`` and ``b`` known::

    v'     =  θ1 ω² + θ2 (τr + τl)              [- c_v v / |(v, L ω)|]
    ω'     = -θ3 ω v + θ4 (τr - τl)             [- c_ω L ω / |(v, L ω)|]
    θ = (d, 1/(m r), d m/(m d² + I), b/(r (m d² + I)))

is linear in ``θ`` (the bracketed terms, a sliding contact's drag, are
optional nuisance parameters; see 6.). How the fit works:

1. **Accelerations** come from the speeds by a Savitzky-Golay derivative
   (:func:`~varipole.identify._regression.savgol_derivative`: the coefficients of ``scipy.signal.savgol_coeffs``,
   cubic, window ``N`` samples): the
   measured ``v'`` and ``ω'`` at the window centres.
2. **The same filter on both sides.** A derivative filter ``h`` applied to
   samples of ``v`` equals ``Σ_i G_i (v_{i+1} - v_i)`` with the weights
   ``G_i = Σ_{j>i} h_j``, and ``v_{i+1} - v_i`` is exactly the integral of
   the right-hand side over one step. So each regressor is filtered as
   ``Σ_i G_i ∫_step φ dt`` (held torques: exact; state products: trapezoid
   rule). The regression then holds at every window whatever its length:
   the window trades noise against nothing but the excitation it averages
   out, and the smoothing biases nothing.
3. **The window** is chosen from the rate and the noise: candidates of
   0.1-2 s (odd, at least 7 samples, at most a fifth of the drive); the
   noise of each speed is estimated from its second differences
   (``σ = 1.4826 MAD(Δ²x) / √6``); each candidate's covariance of ``θ1..θ4``
   is predicted from those noise levels (through the measured accelerations,
   as in 4.) and the one of smallest determinant (D-optimal) is used. ``ω² - σ_ω²`` removes the noise's bias
   from the ``ω²`` regressor.
4. **Uncertainty.** White measurement noise on the speeds reaches the fit
   twice: through the measured accelerations (the derivative filter) and,
   to first order, through the regressors built from the speeds (``ω²``,
   ``ω v``). Both paths are linear maps of the noise samples, so the
   covariance of the scores ``Xᵀe`` of both equations together is exact,
   ``Σ_x σ_x² W_xᵀ W_x`` (``W_x`` the regressors convolved with each path's
   filter; overlapping windows and the correlation between the equations
   are accounted for), and ``Cov θ = B⁻¹ (Σ_x σ_x² W_xᵀ W_x) B⁻¹`` with
   ``B = blockdiag(XᵀX)``. Where the residuals exceed what this noise
   predicts (a model that misses something), that equation's covariance is
   scaled up by the ratio of mean squares.
5. **m, d, I** follow by minimum distance: ``(m, d, I)`` minimising
   ``(θ̂ - g)ᵀ (Cov θ)⁻¹ (θ̂ - g)`` (Gauss-Newton from the closed-form
   values), four equations for three unknowns; their covariance is
   ``(Gᵀ (Cov θ)⁻¹ G)⁻¹`` (the delta method through the map),
   ``G = ∂g/∂(m, d, I)``, and the minimum is a χ²(1) test of the model (a
   wrong ``r`` or ``b`` shows there). Intervals are ``±1.96`` standard
   errors (95 %).
6. **What the paper's model leaves out**, optionally: the drag of a sliding
   contact (a caster, a skid) at ``L`` ahead of the axle (``friction``),
   and the sideways slip ``u`` of compliant tyres, measured from the
   recorded pose (``lateral``): in body axes ``v' = u ω + ...`` and the
   ``θ3`` term is ``ω v + u'``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._errors import ScenarioError
from .._numbers import real, whole
from ..models import RobotParams
from ._data import Drive
from ._regression import MIN_WINDOW, _covariance, _Equation, _equations, _Filter, _windows, lateral_speed, noise_level
from ._result import VISIBLE, Estimate, Identification

__all__ = ["identify", "fit_geometry"]

Array = NDArray[np.float64]

#: Above this condition number the regression is singular: refused.
SINGULAR = 1e8
#: Residuals beyond the noise are warned about when their RMS exceeds this fraction of the measured acceleration's.
MATERIAL = 0.005
#: Noise level used where the estimate is 0 (exact data): only the ratios of the two equations matter then.
TINY = 1e-12
#: Fewest rows (windows) left after excluding saturated ones.
MIN_ROWS = 50
#: Turning slower than this RMS (rad/s) is no excitation of the turning dynamics.
MIN_TURNING = 0.02
#: Ways of :func:`identify` to treat the axle's sideways slip.
LATERAL = ("auto", "pose", "none")
#: ``lateral="auto"`` uses the pose when the noise of the sideways speed is at most this fraction of the RMS speed.
SLIP_NOISE = 0.002
#: Friction models of :func:`identify`.
FRICTIONS = ("contact", "none")
#: Distances of the drag contact ahead of the axle tried, in half tracks ``b``.
CONTACT_DISTANCES = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
#: Names and units of θ, then of the nuisance parameters.
THETA = (("d", "m"), ("1/(m r)", "1/(kg m)"), ("d m/(m d^2 + I)", "1/m"), ("b/(r (m d^2 + I))", "1/(kg m^2)"))
FRICTION = (("c_v", "m/s^2"), ("c_omega", "rad/s^2"))
PHYSICAL = (("mass", "kg"), ("com_offset", "m"), ("inertia", "kg m^2"))


def _g(phi: Array, r: float, b: float) -> Array:
    m, d, i = phi
    j = m * d * d + i
    return np.array([d, 1 / (m * r), d * m / j, b / (r * j)])


def _jacobian(phi: Array, r: float, b: float) -> Array:
    m, d, i = phi
    j = m * d * d + i
    return np.array([
        [0.0, 1.0, 0.0],
        [-1 / (m * m * r), 0.0, 0.0],
        [d * i / j**2, m * (i - m * d * d) / j**2, -d * m / j**2],
        [-b * d * d / (r * j**2), -2 * b * m * d / (r * j**2), -b / (r * j**2)],
    ])  # fmt: skip


def _minimum_distance(theta: Array, cov: Array, r: float, b: float) -> tuple[Array, Array, float]:
    """``(m, d, I)`` from ``θ`` by minimum distance; their covariance and the χ²(1) statistic."""
    if not (theta[1] > 0 and theta[3] > 0):
        raise ScenarioError("tau_r", f"the fit gives a non-positive {'1/(m r)' if not theta[1] > 0 else 'b/(r J)'} "
                            f"({theta[1]:.3g}, {theta[3]:.3g}): the torques do not drive the recorded speeds "
                            "(check the sign conventions: tau_r > tau_l turns counter-clockwise).")  # fmt: skip
    m = 1 / (theta[1] * r)
    j = b / (r * theta[3])
    # d is seen twice: θ1 directly and θ3 J/m; start from their precision-weighted mean
    d1, d3 = theta[0], theta[2] * j / m
    w1 = 1 / max(cov[0, 0], 1e-300)
    w3 = 1 / max(cov[2, 2] * (j / m) ** 2, 1e-300)
    d = (w1 * d1 + w3 * d3) / (w1 + w3)
    phi = np.array([m, d, max(j - m * d * d, 1e-3 * j)])
    Winv = np.linalg.pinv(cov)
    for _ in range(50):
        G = _jacobian(phi, r, b)
        res = theta - _g(phi, r, b)
        step = np.linalg.solve(G.T @ Winv @ G, G.T @ Winv @ res)
        new = phi + step
        while new[0] <= 0 or new[2] <= 0:  # stay where the map is defined
            step /= 2
            new = phi + step
        phi = new
        if np.all(np.abs(step) <= 1e-12 * (np.abs(phi) + 1e-9)):
            break
    G = _jacobian(phi, r, b)
    res = theta - _g(phi, r, b)
    return phi, np.linalg.pinv(G.T @ Winv @ G), float(res @ Winv @ res)


def fit_geometry(drive: Drive) -> tuple[Estimate, Estimate]:
    """``r`` and ``b`` from the wheels' spin rates: ``v = r (ω_r + ω_l)/2``, ``ω = (r/b) (ω_r - ω_l)/2``.

    Two least-squares slopes through the origin, each regressing the side
    with the larger relative noise (estimated from second differences) on
    the other, so that noise in the regressor does not bias the slope; the
    standard errors are the ordinary ones of each slope (residuals taken as
    white), through the delta method to ``r`` and ``b``. Tyre slip makes ``r`` an
    effective rolling radius.

    Returns
    -------
    (Estimate, Estimate)
        ``wheel_radius`` and ``half_track``, m.

    Raises
    ------
    ScenarioError
        The drive has no wheel speeds, or they do not roll or turn.
    """
    if drive.wheel_speeds is None:
        raise ScenarioError("wheel_speeds", "fitting r and b needs the wheels' spin rates (columns wheel_speed_r, "
                            "wheel_speed_l, rad/s); this drive has none.")  # fmt: skip
    wr, wl = drive.wheel_speeds.T
    fits = []
    for wheels, body, what in (((wr + wl) / 2, drive.v, "roll"), ((wr - wl) / 2, drive.omega, "turn")):
        # the noisier side (relative noise, from second differences) is the one regressed: no attenuation bias
        rel = [noise_level(x) / max(float(np.sqrt(np.mean(x**2))), 1e-300) for x in (wheels, body)]
        x, y = (body, wheels) if rel[0] > rel[1] else (wheels, body)
        xx = float(x @ x)
        if not xx > 0 or not float(y @ y) > 0:
            raise ScenarioError("wheel_speeds", f"the wheels never {what}: r and b cannot be fitted.")
        k = float(x @ y) / xx
        res = y - k * x
        se = math.sqrt(float(res @ res) / max(x.size - 1, 1) / xx)
        fits.append((k, se) if x is wheels else (1 / k, se / k**2))  # body = slope x wheels
    (r, sr), (q, sq) = fits  # r, and q = r / b
    b = r / q
    sb = math.hypot(sr / q, r * sq / q**2)
    return Estimate("wheel_radius", r, sr, "m"), Estimate("half_track", b, sb, "m")


def _refuse_unexcited(drive: Drive, sig: tuple[float, float]) -> None:
    """Refuse a drive that does not turn, or whose torques never differ or never change together."""
    turning = float(np.sqrt(np.mean(drive.omega**2)))
    if turning < max(MIN_TURNING, 5 * sig[1]):
        raise ScenarioError("omega", f"the drive does not turn enough: RMS turning rate {turning:.3g} rad/s, below "
                            f"{max(MIN_TURNING, 5 * sig[1]):.3g} rad/s (the larger of {MIN_TURNING:g} and 5 times its "
                            "noise); the turning inertia and the centre-of-mass offset cannot be identified. "
                            "Drive a planned excitation (`varipole identify --plan`).")  # fmt: skip
    for name, x in (("tau_r - tau_l", drive.tau_r - drive.tau_l), ("tau_r + tau_l", drive.tau_r + drive.tau_l)):
        if np.ptp(x) <= 1e-9 * max(1e-12, float(np.abs(drive.tau_r).max() + np.abs(drive.tau_l).max())):
            raise ScenarioError("tau_r", f"{name} never changes ({x[0]:.6g} N m throughout): the drive does not "
                                f"{'turn' if '-' in name else 'accelerate'} under torque, so "
                                f"{'the turning inertia' if '-' in name else 'the mass'} cannot be identified.")  # fmt: skip


def _saturated(drive: Drive, torque_limit: float | None, notes: list[str]) -> Array:
    """Samples at the torque limit, shape (n,) bool; without a limit, a note where a torque sits at a plateau."""
    saturated = np.zeros(drive.n, bool)
    if torque_limit is not None:
        at = torque_limit * (1 - 1e-6)
        saturated = (np.abs(drive.tau_r) >= at) | (np.abs(drive.tau_l) >= at)
    else:
        for name in ("tau_r", "tau_l"):
            tau = np.abs(getattr(drive, name))
            top = tau.max()
            share = float(np.mean(tau >= top * (1 - 1e-9)))
            if top > 0 and share >= 0.05:
                notes.append(f"`{name}` sits at its largest magnitude {top:.4g} N m in {100 * share:.0f} % of the "
                             "samples: saturated? Give the torque limit to exclude them.")  # fmt: skip
    return saturated


def _best_window(drive: Drive, candidates: list[int], saturated: Array, torque_limit: float | None,
                 sig: tuple[float, float], contact: tuple[float, ...] | None, b: float, slip: Array | None):  # fmt: skip
    """The D-optimal window of ``candidates`` and its regression (the windows holding a saturated sample left out)."""
    best = None
    for w in candidates:
        filt = _Filter(w, drive.dt)
        rows = drive.n - 2 * filt.half
        keep = np.ones(rows, bool)
        if saturated.any():
            near = np.convolve(saturated.astype(float), np.ones(w), "valid") > 0
            keep = ~near
        if keep.sum() < MIN_ROWS:
            if len(candidates) == 1 or w == candidates[0]:
                lost = int(saturated.sum())
                raise ScenarioError("tau_r", f"{lost} of {drive.n} samples ({100 * lost / drive.n:.0f} %) are at the "
                                    f"torque limit {torque_limit:g} N m; after excluding every window that holds one, "
                                    f"{int(keep.sum())} windows are left, fewer than {MIN_ROWS}. Drive within the "
                                    "limits (`varipole identify --plan`).")  # fmt: skip
            continue
        eq_v, eq_w, raw, known = _equations(drive, filt, keep, sig, None if contact is None else b, slip)
        score = 0.0
        for eq in (eq_v, eq_w):
            c = eq.covariance(max(eq.sigma, TINY))[:2, :2]
            sign, logdet = np.linalg.slogdet(c)
            score += logdet if sign > 0 else math.inf
        if best is None or score < best[0]:
            best = (score, w, filt, keep, eq_v, eq_w, raw, known)
    assert best is not None  # the first candidate either fits or raises
    return best[1:]


def _best_contact(drive: Drive, filt: _Filter, keep: Array, sig: tuple[float, float], contact: tuple[float, ...],
                  b: float, slip: Array | None) -> tuple[float, _Equation, _Equation]:  # fmt: skip
    """The drag contact's distance (in ``b``) of least noise-normalised residual, and its two equations."""
    fits = []
    for ratio in contact:
        ev, ew, *_ = _equations(drive, filt, keep, sig, ratio * b, slip)
        cost = sum(float(np.sum((e.y - e.X @ e.solve()[0]) ** 2)) / max(e.sigma, TINY) ** 2 for e in (ev, ew))
        fits.append((cost, ratio, ev, ew))
    _, ratio, eq_v, eq_w = min(fits, key=lambda f: f[0])
    return ratio, eq_v, eq_w


def identify(
    drive: Drive,
    *,
    wheel_radius: float,
    half_track: float,
    torque_limit: float | None = None,
    window: int | None = None,
    friction: str = "contact",
    noise: tuple[float, float] | None = None,
    lateral: str = "auto",
) -> Identification:
    """Identify ``m, d, I`` from a recorded drive, ``r`` and ``b`` given.

    Parameters
    ----------
    drive : Drive
        Speeds and wheel torques, evenly sampled.
    wheel_radius, half_track : float
        ``r`` and ``b``, m (measured with a ruler).
    torque_limit : float, optional
        The actuators' torque limit, N m: samples with ``|τ|`` at it are
        flagged and every window holding one is left out (a clipped command
        is not the torque applied).
    window : int, optional
        Differentiator window in samples (odd, >= 7); default chosen as in
        the module's notes.
    friction : {"contact", "none"}
        ``"none"`` fits the paper's model alone; ``"contact"`` (default) also fits the drag of a sliding contact (a
        caster, a skid) at a distance ``L`` ahead of the axle, a force against
        its velocity ``(v, L ω)``: the terms ``-c_v v/|(v, Lω)|`` and
        ``-c_ω Lω/|(v, Lω)|``, with ``L`` the best of :data:`CONTACT_DISTANCES`
        times ``b`` (a short ``L`` is nearly Coulomb friction on ``v`` alone).

    noise : (float, float), optional
        Known standard deviations of the measured ``v`` (m/s) and ``omega``
        (rad/s); default estimated from the data (:func:`~varipole.identify.noise_level`).
    lateral : {"auto", "pose", "none"}
        Account for the axle's sideways slip ``u`` (tyres are compliant; the
        paper's model has ``u = 0``): ``v'`` gains ``u ω`` and ``ω'``'s
        ``θ3`` term ``u'``, with ``u`` from the recorded pose
        (:func:`~varipole.identify._regression.lateral_speed`). ``"pose"`` requires a pose; ``"auto"``
        (default) uses it when recorded and precise enough: the noise of
        ``u`` at most :data:`SLIP_NOISE` of the RMS speed (a noisy pose
        would add more noise than the slip removes bias).

    Returns
    -------
    Identification

    Raises
    ------
    ScenarioError
        Naming the column or option: no turning excitation (``omega``), no
        differential or common torque (``tau_r``), too few windows left after
        excluding saturated ones, a singular regression, a bad option.
    """
    r = real(wheel_radius, "wheel_radius", positive=True, unit=" m")
    b = real(half_track, "half_track", positive=True, unit=" m")
    if torque_limit is not None:
        torque_limit = real(torque_limit, "torque_limit", positive=True, unit=" N m")
    if lateral not in LATERAL:
        raise ScenarioError("lateral", f"must be one of {', '.join(map(repr, LATERAL))}; got {lateral!r}.")
    slip = lateral_speed(drive) if lateral != "none" else None
    if lateral == "pose" and slip is None:
        raise ScenarioError("lateral", "'pose' needs the recorded pose (columns x, y, theta); this drive has none.")
    if lateral == "auto" and slip is not None and not noise_level(slip) <= SLIP_NOISE * float(np.sqrt(np.mean(drive.v**2))):
        slip = None
    if friction not in FRICTIONS:
        raise ScenarioError("friction", f"must be one of {', '.join(map(repr, FRICTIONS))}; got {friction!r}.")
    contact = CONTACT_DISTANCES if friction == "contact" else None
    contact_ratio = None
    if noise is None:
        sig = (noise_level(drive.v), noise_level(drive.omega))
    else:
        sig = (real(noise[0], "noise.v", nonnegative=True), real(noise[1], "noise.omega", nonnegative=True))
    notes: list[str] = list(drive.notes)
    _refuse_unexcited(drive, sig)

    saturated = _saturated(drive, torque_limit, notes)

    if window is None:
        candidates = _windows(drive)
    else:
        rule = f"must be an odd number of samples in [{MIN_WINDOW}, {drive.n // 2}]"
        w = whole(window, "window", minimum=MIN_WINDOW, maximum=drive.n // 2, noun="number of samples")
        if w % 2 == 0:
            raise ScenarioError("window", f"{rule}; got {window!r}.")
        candidates = [w]

    w, filt, keep, eq_v, eq_w, raw, known = _best_window(drive, candidates, saturated, torque_limit, sig, contact, b,
                                                         slip)  # fmt: skip
    if contact is not None:
        contact_ratio, eq_v, eq_w = _best_contact(drive, filt, keep, sig, contact, b, slip)

    thetas, conds, fitted = [], [], []
    for eq in (eq_v, eq_w):
        theta, _, _, cond = eq.solve()
        if not cond < SINGULAR:
            raise ScenarioError("omega" if eq is eq_w else "v", f"the regression of {'omega' if eq is eq_w else 'v'}' "
                                f"is singular (condition number {cond:.3g}): the drive does not excite its terms "
                                "independently. Drive a planned excitation (`varipole identify --plan`).")  # fmt: skip
        thetas.append(theta)
        conds.append(cond)
        fitted.append(eq.X @ theta)
    if not all(sig):  # noise-free data: the residuals alone set the scale
        sig = tuple(x if x > 0 else TINY for x in sig)
    cov_stack, ratios = _covariance(drive, filt, (eq_v, eq_w), thetas, sig)
    for name, ratio, eq, theta in zip(("v", "omega"), ratios, (eq_v, eq_w), thetas):
        share = math.sqrt(float(np.mean((eq.y - eq.X @ theta) ** 2)) / max(float(np.mean(eq.y**2)), 1e-300))
        if ratio > 2.25 and share > MATERIAL:  # said only when the misfit matters beside the signal
            notes.append(f"the residuals of {name}' are {math.sqrt(ratio):.2g} times what the measurement noise "
                         f"explains ({100 * share:.2g} % of its RMS): the model misses something (friction, slip, "
                         "delay); the intervals are widened accordingly.")  # fmt: skip
    pv = len(thetas[0])
    core_index = [0, 1, pv, pv + 1]
    core = np.array([thetas[0][0], thetas[0][1], thetas[1][0], thetas[1][1]])
    cov_core = cov_stack[np.ix_(core_index, core_index)]
    phi, cov_phi, q = _minimum_distance(core, cov_core, r, b)
    se = np.sqrt(np.maximum(np.diag(cov_phi), 0.0))
    mass, com, inertia = (Estimate(n, float(v), float(s), u) for (n, u), v, s in zip(PHYSICAL, phi, se))
    p_value = math.erfc(math.sqrt(max(q, 0.0) / 2))  # chi-square survival, 1 degree of freedom
    misfit = float(np.max(np.abs(core - _g(phi, r, b)) / np.maximum(np.abs(core), 1e-12)))
    if p_value < 1e-3 and misfit > 2e-3:
        notes.append(f"the four fitted coefficients disagree with any (m, d, I) (chi-square {q:.3g}, p = {p_value:.2g}; "
                     f"up to {100 * misfit:.2g} % apart): "
                     "check wheel_radius and half_track, the sign conventions, and unmodelled forces (friction).")  # fmt: skip

    # the full θ (with the friction terms) and its covariance, in θ1..θ4, c_v, c_ω order
    order = [0, 1, pv, pv + 1] + ([2, pv + 2] if contact is not None else [])
    flat, cov_all = np.concatenate(thetas)[order], cov_stack[np.ix_(order, order)]
    names = THETA + (FRICTION if contact is not None else ())
    theta_est = tuple(Estimate(n, float(v), float(math.sqrt(max(c, 0.0))), u)
                      for (n, u), v, c in zip(names, flat, np.diag(cov_all)))  # fmt: skip

    scales = {"mass": abs(mass.value), "com_offset": max(abs(com.value), 0.02 * b), "inertia": abs(inertia.value)}
    unseen = tuple(e.name for e in (mass, com, inertia) if not e.std_error <= VISIBLE * scales[e.name])
    if inertia.value <= 0:
        notes.append(f"the fitted inertia about the centre of mass is not positive ({inertia.value:.3g} kg m^2).")
    try:
        robot = RobotParams(mass=mass.value, inertia=max(inertia.value, 1e-6), com_offset=max(com.value, 0.0),
                            wheel_radius=r, half_track=b)  # fmt: skip
    except ScenarioError as exc:
        raise ScenarioError(exc.field, f"the identified robot is outside the accepted range: {exc.message}") from None
    if com.value < 0:
        notes.append(f"the fitted centre-of-mass offset is negative ({com.value:.3g} m, behind the axle); the [robot] "
                     "table, which takes d >= 0, gets 0.")  # fmt: skip

    rows = np.arange(filt.half, drive.n - filt.half)[keep]
    measured = raw[keep]
    predicted = np.stack(fitted, axis=-1) + known
    return Identification(
        robot=robot, mass=mass, com_offset=com, inertia=inertia, covariance=cov_phi,
        theta=theta_est, theta_covariance=cov_all, t=drive.t[rows], measured=measured, predicted=predicted,
        window=w, window_s=w * drive.dt, noise=sig, condition_number=max(conds), condition_numbers=(conds[0], conds[1]),
        unseen=unseen, consistency=(q, p_value), saturated=int(saturated.sum()), excluded=int((~keep).sum()),
        lateral_slip=slip is not None, friction=friction,
        contact_distance=None if contact_ratio is None else contact_ratio * b, torque_hold=drive.torque_hold,
        warnings=tuple(notes),
        info={"candidate_windows": candidates, "rate_hz": drive.rate, "samples": drive.n, "duration_s": drive.duration,
              "source": drive.source, "misfit": misfit, "wheel_radius": r, "half_track": b, "torque_limit": torque_limit},
    )  # fmt: skip
