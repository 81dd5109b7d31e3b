"""Nonlinear MPC with CasADi and IPOPT: the only module of varipole that imports CasADi.

CasADi is optional: ``pip install "varipole[mpc]"``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _kernels as _k
from .._errors import MissingDependency, ScenarioError, SimulationError
from .._numbers import whole
from .._rk4 import rk4_step
from ..controllers import Controller
from ..models import RobotParams, stack
from ..trajectories import Trajectory
from . import _kernels as _bk
from .tuning import LQRWeights, RiccatiTable, _positive, reference_motion

Array = NDArray[np.float64]

# --- nonlinear MPC ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MPCSettings:
    """Tuning of :class:`NMPCController`.

    Parameters
    ----------
    weights : LQRWeights
        Stage cost ``eᵀ Q e + δuᵀ R δu`` (the LQR's; its model decides the
        controller's); the terminal cost is the LQR's ``eᵀ P e`` at the
        reference speed at the end of the horizon.
    rate : float
        Control rate, Hz; the horizon's step is ``1/rate``.
    horizon : float
        Prediction horizon, s, a whole multiple of ``1/rate``.
    substeps : int
        RK4 steps of the prediction model per control step.
    max_input : (float, float) or None
        ``|u_i| <=`` these (``(v, ω)`` or ``(tau_r, tau_l)``); ``None`` unbounded.
    tolerance : float
        IPOPT's convergence tolerance.
    max_iter : int
        IPOPT's iteration limit per solve.
    """

    weights: LQRWeights
    rate: float = 20.0
    horizon: float = 1.5
    substeps: int = 2
    max_input: tuple[float, float] | None = None
    tolerance: float = 1e-8
    max_iter: int = 200
    steps: int = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.weights, LQRWeights):
            raise ScenarioError("mpc.weights", f"must be LQRWeights; got {type(self.weights).__name__}.")
        for key in ("rate", "horizon", "tolerance"):
            object.__setattr__(self, key, _positive(f"mpc.{key}", getattr(self, key)))
        for key in ("substeps", "max_iter"):
            whole(getattr(self, key), f"mpc.{key}", minimum=1)
        steps = round(self.horizon * self.rate)
        if steps < 1 or abs(steps - self.horizon * self.rate) > 1e-9 * steps:
            raise ScenarioError(
                "mpc.horizon",
                f"must be a whole multiple of the control period 1/rate = {1 / self.rate:g} s; got {self.horizon:g}.",
            )
        object.__setattr__(self, "steps", steps)
        if self.max_input is not None:
            if len(self.max_input) != 2:
                raise ScenarioError("mpc.max_input", f"must list 2 bounds; got {len(self.max_input)}.")
            bounds = tuple(_positive(f"mpc.max_input[{i}]", b) for i, b in enumerate(self.max_input))
            object.__setattr__(self, "max_input", bounds)

    @property
    def period(self) -> float:
        """Control period ``1/rate``, s."""
        return 1.0 / self.rate


class NMPCController(Controller):
    """Nonlinear model-predictive control with CasADi and IPOPT, the controller many would pick instead.

    At each call it solves, by multiple shooting over ``N = horizon·rate``
    steps of ``h = 1/rate`` (RK4 with ``substeps``, on the plant's own
    component-form model, held inputs),

        min  h Σ_k (e_kᵀ Q e_k + δu_kᵀ R δu_k) + e_Nᵀ P e_N

    with ``e`` the error posture of the LQR (the reference seen from the
    robot; and the velocity errors, dynamic model), ``δu`` the deviation
    from the reference input (``(v, ω)``, or the accelerations ``ū`` that
    the torques produce), ``Q, R`` the LQR's and ``P`` its Riccati solution
    at the final reference speed, and applies the first input.

    **Meant for sampled-data control**: one nonlinear program per call and
    per robot (tens of milliseconds), so call it at the control rate (a
    :class:`~varipole.controllers.ControlLoop`, or the simulator's
    sampled-data mode) and hold the command; :meth:`law` is a function of
    ``(t, y)`` to the solver tolerance, so calling it at every RK4 stage is
    correct, only slow. The previous solution, shifted by one step, is the
    initial guess of the next solve for one robot (a batch, or the samples
    given to :meth:`signals`, start each solve from the reference). Needs
    CasADi: ``pip install "varipole[mpc]"``.

    Source: J. A. E. Andersson, J. Gillis, G. Horn, J. B. Rawlings,
    M. Diehl, "CasADi: a software framework for nonlinear optimization and
    optimal control", Math. Prog. Comp. 11, 2019; IPOPT (Wächter, Biegler
    2006). Tuning: :class:`MPCSettings` with :meth:`LQRWeights.matched`.

    No internal state (``c0 = []``); commands and logged signals as
    :class:`KinematicLTVLQRController` (``u1`` NaN: the optimiser's
    command has no closed-form rate) or :class:`DynamicLTVLQRController`.

    Parameters
    ----------
    trajectory : Trajectory
    settings : MPCSettings
    params : RobotParams
        The robot the controller believes in (dynamic model).

    Raises
    ------
    SimulationError
        IPOPT fails to solve (the time is named).
    """

    def __init__(self, trajectory: Trajectory, settings: MPCSettings, *, params: RobotParams = RobotParams()) -> None:
        self.trajectory = trajectory
        self.settings = settings
        self.params = params
        self.model = settings.weights.model
        self.input_names = ("v", "omega") if self.model == "kinematic" else ("tau_r", "tau_l")
        self.nx = self.plant_state_size = 3 if self.model == "kinematic" else 5
        self.table = RiccatiTable(settings.weights)
        self._solver: Any = None
        self._guess: Array | None = None

    def reference(self, t: ArrayLike) -> Array:
        """``[t, states x_r (N+1, n), inputs u_r (N, 2), P (n, n)]`` flattened, shape ``(..., n_ref)``."""
        t = np.asarray(t, dtype=float)
        N, h, n = self.settings.steps, self.settings.period, self.nx
        motion = reference_motion(self.trajectory, t[..., None] + h * np.arange(N + 1))  # (..., N+1, 7)
        states = motion[..., :n]
        inputs = motion[..., :N, 3:5] if self.model == "kinematic" else motion[..., :N, 5:7]
        P = self.table.riccati(motion[..., N, 3])
        batch = t.shape
        return np.concatenate(
            [t[..., None], states.reshape(batch + (-1,)), inputs.reshape(batch + (-1,)), P.reshape(batch + (-1,))],
            axis=-1,
        )

    def _build(self) -> Any:
        try:
            import casadi as ca
        except ImportError:
            raise MissingDependency("NMPCController", "casadi", "mpc") from None
        s, n = self.settings, self.nx
        N, h = s.steps, s.period
        p = self.params.as_array()
        rhs = _k.unicycle_rhs if self.model == "kinematic" else _k.dynamic_rhs
        Q, R = s.weights.Q, s.weights.R
        X = ca.SX.sym("X", n, N + 1)
        U = ca.SX.sym("U", 2, N)
        par = ca.SX.sym("par", n + n * (N + 1) + 2 * N + n * n)
        y0 = par[:n]
        xr = ca.reshape(par[n : n + n * (N + 1)], n, N + 1)  # column k: reference state k (numpy row-major rows)
        ur = ca.reshape(par[n + n * (N + 1) : n + n * (N + 1) + 2 * N], 2, N)
        Pn = ca.reshape(par[n + n * (N + 1) + 2 * N :], n, n)

        def f(u: Any, xs: tuple) -> tuple:  # on the components, symbolic
            return tuple(rhs(p, xs, u, _k.heading(xs)))

        def step(x: Any, u: Any) -> Any:
            dt = h / s.substeps
            xs, us = tuple(x[i] for i in range(n)), (u[0], u[1])
            for _ in range(s.substeps):
                xs = rk4_step(f, xs, dt, (us, us, us))
            return ca.vertcat(*xs)

        def error(x: Any, r: Any) -> Any:
            e = _bk.tracking_errors(r[0], r[1], r[2], x[0], x[1], x[2], _k.heading(x))
            return ca.vertcat(*e, *[r[i] - x[i] for i in range(3, n)])

        def effort(x: Any, u: Any) -> Any:
            if self.model == "kinematic":
                return u
            return ca.vertcat(*_k.accelerations(p, x[3], x[4], u[0], u[1]))

        cost: Any = 0
        g = [X[:, 0] - y0]
        for k in range(N):
            e, du = error(X[:, k], xr[:, k]), effort(X[:, k], U[:, k]) - ur[:, k]
            cost += h * (ca.mtimes([e.T, Q, e]) + ca.mtimes([du.T, R, du]))
            g.append(X[:, k + 1] - step(X[:, k], U[:, k]))
        eN = error(X[:, N], xr[:, N])
        cost += ca.mtimes([eN.T, Pn, eN])
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": s.tolerance,
                "ipopt.max_iter": s.max_iter}  # fmt: skip
        nlp: dict[str, Any] = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": cost, "g": ca.vertcat(*g), "p": par}
        solver = ca.nlpsol("varipole_nmpc", "ipopt", nlp, opts)
        bound = np.inf * np.ones(2) if s.max_input is None else np.asarray(s.max_input)
        lbx = np.concatenate([np.full(n * (N + 1), -np.inf), np.tile(-bound, N)])
        return solver, lbx, -lbx

    def _solve(self, row: Array, y: Array, guess: Array | None) -> tuple[Array, Array]:
        """The first input of the plan from state ``y`` at reference row ``row``, and the shifted plan."""
        if self._solver is None:
            with warnings.catch_warnings():  # CasADi's notice on numpy functions of symbols (the kernels')
                warnings.simplefilter("ignore", FutureWarning)
                self._solver = self._build()
        solver, lbx, ubx = self._solver
        n, N = self.nx, self.settings.steps
        states = row[1 : 1 + n * (N + 1)].reshape(N + 1, n)
        inputs = row[1 + n * (N + 1) : 1 + n * (N + 1) + 2 * N].reshape(N, 2)
        P = row[1 + n * (N + 1) + 2 * N :].reshape(n, n)
        if guess is None:
            u_guess = inputs if self.model == "kinematic" else self._feedforward_torques(states[:N], inputs)
            guess = np.concatenate([states.ravel(), u_guess.ravel()])
        par = np.concatenate([y, states.ravel(), inputs.ravel(), P.T.ravel()])
        sol = solver(x0=guess, p=par, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        stats = solver.stats()
        if not stats["success"]:
            raise SimulationError(f"NMPC: IPOPT failed ({stats['return_status']}) at t = {row[0]:.6g} s")
        z = np.asarray(sol["x"]).ravel()
        X, U = z[: n * (N + 1)].reshape(N + 1, n), z[n * (N + 1) :].reshape(N, 2)
        return U[0], np.concatenate([np.vstack([X[1:], X[-1:]]).ravel(), np.vstack([U[1:], U[-1:]]).ravel()])

    def _feedforward_torques(self, states: Array, accelerations: Array) -> Array:
        """Torques that give the reference accelerations on the reference states, shape (N, 2)."""
        return stack(_k.torques(self.params.as_array(), states[:, 3], states[:, 4], accelerations[:, 0], accelerations[:, 1]))

    def law(self, ref: Array, y: Array, c: Array) -> tuple[Array, Array]:
        """The first input of the optimal plan for each robot, shape ``(..., 2)``; ``c' = ()``."""
        shape = np.broadcast_shapes(ref.shape[:-1], y.shape[:-1])
        refs = np.broadcast_to(ref, shape + ref.shape[-1:]).reshape(-1, ref.shape[-1])
        ys = np.broadcast_to(y, shape + y.shape[-1:]).reshape(-1, y.shape[-1])
        if len(ys) == 1:  # one robot: warm start from the previous plan
            u, self._guess = self._solve(refs[0], ys[0], self._guess)
        else:  # a batch, or many samples of one run: each from the reference
            u = np.array([self._solve(r, yb, None)[0] for r, yb in zip(refs, ys)])
        return u.reshape(shape + (2,)), np.zeros(shape + (0,))

    def signals(self, t: ArrayLike, y: ArrayLike, c: ArrayLike) -> dict[str, Array]:
        """As the LTV-LQR's; one solve per sample (``u1`` and ``w1`` NaN)."""
        t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
        motion = reference_motion(self.trajectory, t)
        shape = np.broadcast_shapes(t.shape, y.shape[:-1])
        u, _ = self.law(self.reference(np.broadcast_to(t, shape)), y, np.zeros(shape + (0,)))
        out = {"x": y[..., 0], "y": y[..., 1], "theta": y[..., 2], "x_d": motion[..., 0], "y_d": motion[..., 1]}
        out.update(e1=out["x"] - out["x_d"], e2=out["y"] - out["y_d"])
        nan = np.full(shape, np.nan)
        if self.model == "kinematic":
            out.update(v=u[..., 0], omega=u[..., 1], u1=nan, u2=u[..., 1])
        else:
            ub = self.params.accelerations(y[..., 3], y[..., 4], u)
            out.update(v=y[..., 3], omega=y[..., 4], a=ub[..., 0], w1=nan, u2bar=ub[..., 1], tau_r=u[..., 0], tau_l=u[..., 1])
        return {k: np.broadcast_to(v, shape) for k, v in out.items()}
