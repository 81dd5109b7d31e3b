"""Controllers: the paper's flatness laws with variable poles, and the control loop.

A controller is a dynamic system of its own: it has an internal state ``c``
(for the flatness laws, the prolonged ``v`` or ``a``) and maps time,
measured plant state ``y`` and ``c`` to a plant input ``u`` and ``c'``.
The work splits in two so that batch simulation can vectorise over time:

* :meth:`Controller.reference` depends on time only (feedforward, gains) and
  is evaluated for many times at once;
* :meth:`Controller.law` is the feedback, ``(ref, y, c) -> (u, c')``,
  batch-first in every argument.

A new controller subclasses :class:`Controller` and implements :meth:`law`
(the default reference is the time itself). :class:`ControlLoop` runs any
controller one sample at a time, as on a real robot.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _cbackend
from . import _kernels as _k
from ._errors import MissingDependency, ScenarioError, SingularityError
from ._numbers import describe, finite_array, real, whole
from .hardware import V_MIN
from .models import RobotParams, components, stack
from .poles import PoleSchedule
from .spectral import C_MAX_ORDER, gains
from .trajectories import Trajectory

__all__ = ["Controller", "KinematicFlatnessController", "DynamicFlatnessController", "ControlLoop"]

Array = NDArray[np.float64]


class Controller(ABC):
    """A feedback law with internal state.

    Attributes
    ----------
    state_names : tuple of str
        Names of the internal state ``c`` (may be empty).
    input_names : tuple of str
        Names of the plant inputs it commands.
    plant_state_size : int or None
        Length of the plant state ``y`` the law reads (3 for the unicycle,
        5 for the dynamic model), or ``None`` when not declared.
    kernel : callable or None
        The component-form law ``(p, r, y, c, cs) -> (u, c', aux)`` of the
        built-ins (see :mod:`varipole._kernels`), which lets the simulator
        compile them; ``None`` for controllers written with arrays.
    """

    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    kernel: Callable[..., tuple[Any, Any, Any]] | None = None
    #: Length of the plant state the law reads, when it is fixed (``None``: not declared, not checked).
    plant_state_size: int | None = None

    @property
    def n_state(self) -> int:
        """Length of the internal state."""
        return len(self.state_names)

    @property
    def kernel_params(self) -> Array:
        """Parameters passed to :attr:`kernel`, a 1-D float array."""
        return np.zeros(1)

    def reference(self, t: ArrayLike) -> Array:
        """The time-only part of the law, shape ``(..., n_ref)``; default ``t[..., None]``."""
        return np.asarray(t, dtype=float)[..., None]

    def _reference_plan(self) -> tuple | None:
        """The C programs of :meth:`reference` (see :meth:`_FlatnessController._reference_plan`), or None: none."""
        return None

    @abstractmethod
    def law(self, ref: Array, y: Array, c: Array) -> tuple[Array, Array]:
        """The feedback.

        Parameters
        ----------
        ref : ndarray, shape (..., n_ref)
            :meth:`reference` at the current time.
        y : ndarray, shape (..., n_plant_state)
            Measured plant state.
        c : ndarray, shape (..., n_state)
            Internal state.

        Returns
        -------
        u : ndarray, shape (..., n_input)
        c_dot : ndarray, shape (..., n_state)
        """

    def compiled_law(
        self, n_plant_state: int | None = None, *, checked: bool = True, backend: str = "auto"
    ) -> Callable[..., tuple[float, ...]]:
        """The law of one robot, compiled, for a control loop written in Python.

        Parameters
        ----------
        n_plant_state : int, optional
            Size of the plant state ``y`` (3 for the unicycle, 5 for the
            dynamic model); default :attr:`plant_state_size`, which every
            built-in law declares.
        checked : bool
            numba only: call through numba's dispatcher, which refuses
            anything but 1-D contiguous float64 arrays (``TypeError``).
            ``False`` enters the compiled code directly, about 0.3 µs faster
            per call, and leaves those types to the caller (other dtypes are
            misread). The C law always checks them, and is faster still.
        backend : {"auto", "c", "numba"}
            The C extension built at install (``"auto"`` where it holds this
            law) or numba.

        Returns
        -------
        callable
            ``f(ref_row, y, c)`` with ``ref_row`` a row of :meth:`reference`
            (shape ``(n_ref,)``), ``y`` shape ``(n_plant_state,)``, ``c`` shape
            ``(n_state,)``; returns ``u`` followed by ``c'`` as one tuple of
            floats. Other sizes raise ``ValueError``.

        Raises
        ------
        ScenarioError
            The controller has no kernel, the backend is unknown or not
            available for it, or numba is not installed.
        """
        from . import _cbackend

        if self.kernel is None:
            raise ScenarioError("controller", f"{type(self).__name__} has no kernel to compile (it is written with arrays).")
        if backend not in ("auto", "c", "numba"):
            raise ScenarioError("backend", f"must be one of ['auto', 'c', 'numba']; got {backend!r}.")
        if n_plant_state is None:
            if self.plant_state_size is None:
                raise ScenarioError("n_plant_state", f"{type(self).__name__} declares no plant_state_size: give it.")
            n_plant_state = self.plant_state_size
        ny = whole(n_plant_state, "n_plant_state", minimum=1)
        sizes = (int(np.shape(self.reference(0.0))[-1]), ny, self.n_state)
        if backend != "numba" and _cbackend.holds_law(self.kernel):
            return _cbackend.one_robot_law(self.kernel, self.kernel_params, sizes)
        if backend == "c":
            raise ScenarioError("backend", f"'c': the C extension does not hold {self.kernel.__name__} (or was not built).")
        try:
            from . import _jit
        except ImportError:
            raise MissingDependency("a compiled law", "numba", "fast") from None
        return _jit.one_robot_law(self.kernel, self.kernel_params, sizes, checked=checked)

    def initial_state(self, y0: ArrayLike, t0: float = 0.0) -> Array:
        """The internal state to start from at ``t0`` with the plant at ``y0``: what ``c0`` defaults to.

        Parameters
        ----------
        y0 : array_like, shape (..., n_plant_state)
        t0 : float
            Start time, s.

        Returns
        -------
        ndarray, shape (..., n_state)
            Default zeros (and an empty state for a controller without one).
        """
        return np.zeros(np.shape(y0)[:-1] + (self.n_state,))

    def __call__(self, t: ArrayLike, y: ArrayLike, c: ArrayLike) -> tuple[Array, Array]:
        """``law(reference(t), y, c)``."""
        return self.law(self.reference(t), np.asarray(y, dtype=float), np.asarray(c, dtype=float))

    def signals(self, t: ArrayLike, y: ArrayLike, c: ArrayLike) -> dict[str, Array]:
        """Named signals for logging at times ``t`` (shape ``(...)``): :meth:`signals_at` of the reference."""
        return self.signals_at(self.reference(t), y, c)

    def signals_at(self, ref: ArrayLike, y: ArrayLike, c: ArrayLike) -> dict[str, Array]:
        """Named signals for logging, from reference rows ``ref`` (shape ``(..., n_ref)``); default none."""
        return {}

    def held_rate(self, c: Array, c_dot: Array, saturated: NDArray[np.bool_]) -> Array:
        """The internal state's rate over a period whose command the limits cut (``saturated``, shape ``(...)``).

        Anti-windup of integral action (:mod:`varipole.integral`): an
        integrator is held while the actuators cannot follow. The default
        keeps ``c_dot``.
        """
        return c_dot

    def sync(self, y: Array, c: Array, u_applied: Array) -> Array:
        """The internal state after the actuators applied ``u_applied`` instead of the command.

        Anti-windup: a controller whose internal state integrates its own
        command (the prolonged ``v`` or ``a``) makes it follow what was really
        applied. The default keeps ``c``.

        Parameters
        ----------
        y : ndarray, shape (..., n_plant_state)
            The measurement the command was computed from.
        c : ndarray, shape (..., n_state)
        u_applied : ndarray, shape (..., n_input)

        Returns
        -------
        ndarray, shape (..., n_state)
        """
        return c


class _FlatnessController(Controller):
    """Shared machinery of the two flatness laws (19)+(7) and (21)+(15)."""

    order: int  # order of the error equation per axis
    model: str
    #: Integral action (:mod:`varipole.integral`): one more PD-eigenvalue per axis.
    integral: bool = False
    #: Auxiliary signals the law kernel returns beside ``u`` and ``c'`` (which the C law does not).
    n_aux: int
    kernel: Callable[..., tuple[Any, Any, Any]]

    def __init__(
        self,
        trajectory: Trajectory,
        poles_x: PoleSchedule,
        poles_y: PoleSchedule | None = None,
        *,
        v_min: float = V_MIN,
    ) -> None:
        poles_y = poles_x if poles_y is None else poles_y
        self.v_min = real(v_min, "control.v_min", nonnegative=True)
        for key, p in (("poles.x", poles_x), ("poles.y", poles_y)):
            if p.n != self.n_poles:
                with_integral = " with integral action" if self.integral else ""
                raise ScenarioError(
                    key,
                    f"must list {self.n_poles} PD-eigenvalues for the {self.model} model{with_integral}; got {p.n}.",
                )
        self.trajectory = trajectory
        self.poles_x = poles_x
        self.poles_y = poles_y

    @property
    def n_poles(self) -> int:
        """PD-eigenvalues per axis: the order of the designed error equation (``order``, + 1 with integral action)."""
        return self.order + int(self.integral)

    def reference(self, t: ArrayLike) -> Array:
        """``[flag (z … z^{(n)}) flattened, α_x, α_y]``, shape ``(..., 2(n+1) + 2 n_poles)``."""
        t = np.asarray(t, dtype=float)
        n, m = self.order, self.n_poles
        k = 2 * (n + 1)
        rows = _cbackend.flat_reference(self._reference_plan(), t, k + 2 * m) if t.ndim == 1 else None
        if rows is not None:
            return rows
        ax = gains(self.poles_x, t, field="poles.x")  # first: its temporaries are gone before the rows exist
        ay = ax if self.poles_y is self.poles_x else gains(self.poles_y, t, field="poles.y")
        rows = np.empty(t.shape + (k + 2 * m,))
        self.trajectory.flag_into(t, n + 1, rows)  # the flag straight into the rows (expression tapes)
        rows[..., k : k + m], rows[..., k + m :] = ax, ay
        return rows

    def _reference_plan(self) -> tuple | None:
        """The C programs of :meth:`reference`, as ``varipole._ckernels.flat_reference`` takes them, or None.

        ``(trajectory, poles_x, poles_y, n_poles, fused)``: the expression tapes of the flag and of the
        eigenvalues' derivatives (:meth:`varipole.expressions.Stack.tapes`; ``poles_y`` None when it is
        ``poles_x``). None without the C extension, where a part has no such tape, or in a subclass that
        computes its reference otherwise.
        """
        if type(self).reference is not _FlatnessController.reference or _cbackend.load() is None:
            return None
        n, m = self.order, self.n_poles
        flag = self.trajectory._flag_tapes(n + 1)
        if flag is None or len(flag) != 1 or m > C_MAX_ORDER:  # the flag: one real tape
            return None
        px = self.poles_x._derivative_tapes(m)
        py = None if self.poles_y is self.poles_x or px is None else self.poles_y._derivative_tapes(m)
        if px is None or (py is None and self.poles_y is not self.poles_x):
            return None
        from .expressions._tape import FUSED

        return flag[0], px, py, m, FUSED

    def split_reference(self, ref: Array) -> tuple[Array, Array, Array]:
        """``(flag (..., n+1, 2), α_x (..., n_poles), α_y (..., n_poles))`` from reference rows."""
        n, m = self.order, self.n_poles
        k = 2 * (n + 1)
        return ref[..., :k].reshape(ref.shape[:-1] + (n + 1, 2)), ref[..., k : k + m], ref[..., k + m :]

    @property
    def adaptation(self):
        """The :class:`~varipole.poles.PoleScale` of limit-aware poles (or of a time-scaled trajectory's clock), or ``None``."""
        poles = getattr(self.poles_x, "scale", None) or getattr(self.poles_y, "scale", None)
        return poles or getattr(self.trajectory, "clock", None)

    def initial_state(self, y0: ArrayLike, t0: float = 0.0) -> Array:
        """The prolonged state that matches the desired motion at ``t0`` along the robot's heading.

        Kinematic law: ``v = ż_d(t0) · (cos θ0, sin θ0)``, the speed along
        the heading closest to the desired velocity (negative when the
        robot faces away from it, as for driving backwards). Dynamic law:
        ``a = z̈_d(t0) · (cos θ0, sin θ0)``, which is ``v'`` when the robot
        is on the desired motion. Shape ``(..., 1)``.
        """
        y0 = np.asarray(y0, dtype=float)
        d = np.asarray(self.trajectory(float(t0), order=1 if self.model == "kinematic" else 2), dtype=float)
        theta = y0[..., 2]
        return (d[0] * np.cos(theta) + d[1] * np.sin(theta))[..., None]

    def speed(self, y: Array, c: Array) -> Array:
        """The speed ``v`` the law divides by, shape ``(...)``."""
        return np.asarray(c if self.model == "kinematic" else y, dtype=float)[..., 0 if self.model == "kinematic" else 3]

    def _kernel(self, ref: Array, y: Array, c: Array) -> tuple[tuple, tuple, tuple]:
        with np.errstate(divide="ignore", invalid="ignore"):
            yc = components(y)
            return self.kernel(self.kernel_params, components(ref), yc, components(c), _k.heading(yc))

    def law(self, ref: Array, y: Array, c: Array) -> tuple[Array, Array]:
        u, c_dot, _ = self._kernel(ref, y, c)
        return stack(u), stack(c_dot)

    def signals_at(self, ref: ArrayLike, y: ArrayLike, c: ArrayLike, law: tuple | None = None) -> dict[str, Array]:
        """:meth:`Controller.signals_at`; ``law``: the law's ``(u, c_dot)`` at those rows and states, computed
        already (shapes ``(..., n_input)``, ``(..., n_state)``; for laws without auxiliary signals,
        :attr:`n_aux` 0), instead of evaluating it here."""
        ref = np.asarray(ref, dtype=float)
        y, c = np.asarray(y, dtype=float), np.asarray(c, dtype=float)
        u, c_dot, aux = self._kernel(ref, y, c) if law is None else (components(law[0]), components(law[1]), ())
        flag = self.split_reference(ref)[0]
        out = {"x": y[..., 0], "y": y[..., 1], "theta": y[..., 2]}
        out.update(x_d=flag[..., 0, 0], y_d=flag[..., 0, 1])
        out.update(e1=out["x"] - out["x_d"], e2=out["y"] - out["y_d"])
        out.update(self._named(components(y), components(c), u, c_dot, aux))
        shape = y.shape[:-1]  # every signal's, unless the reference or c broadcast the batch further
        if any(getattr(v, "shape", ()) != shape for v in out.values()):
            shape = np.broadcast_shapes(*(np.shape(v) for v in out.values()))
        return {k: _read_only(v, shape) for k, v in out.items()}

    @abstractmethod
    def _named(self, y: tuple, c: tuple, u: tuple, c_dot: tuple, aux: tuple) -> dict[str, Array]:
        """The model-specific signals by name."""


class KinematicFlatnessController(_FlatnessController):
    """The kinematic law (19) with the decoupling (7), driving the unicycle.

    Plant state ``y = (x, y, theta)``; internal state ``c = (v,)``, the
    prolonged speed; command ``u = (v, omega)``; ``c' = u1``. On the exact
    model the error obeys ``e'' + α2 e' + α1 e = 0`` per axis.

    Parameters
    ----------
    trajectory : Trajectory
    poles_x, poles_y : PoleSchedule
        Two PD-eigenvalues per axis; ``poles_y`` defaults to ``poles_x``.
    v_min : float
        Low-speed guard: the division of eq. (7) uses
        ``sign(v) max(|v|, v_min)``, exact wherever ``|v| >= v_min``;
        default :data:`varipole.hardware.V_MIN` (0.02 m/s), as in scenario files;
        0 is the paper's law as is (singular at zero speed).
    """

    order = 2
    model = "kinematic"
    n_aux = 0  # the law's auxiliary signals
    state_names: tuple[str, ...] = ("v",)
    input_names = ("v", "omega")
    plant_state_size = 3
    kernel = staticmethod(_k.kinematic_flatness_law)

    @property
    def kernel_params(self) -> Array:
        return np.array([self.v_min])

    def sync(self, y: Array, c: Array, u_applied: Array) -> Array:
        """The prolonged speed is the speed applied."""
        return np.asarray(u_applied, dtype=float)[..., :1].copy()

    def _named(self, y: tuple, c: tuple, u: tuple, c_dot: tuple, aux: tuple) -> dict[str, Array]:
        return {"v": c[0], "omega": u[1], "u1": c_dot[0], "u2": u[1]}


class DynamicFlatnessController(_FlatnessController):
    """The dynamic law (21) with the decoupling (15) and torque recovery.

    Plant state ``y = (x, y, theta, v, omega)``; internal state ``c = (a,)``,
    the prolonged acceleration ``ū1``; command the wheel torques
    ``tau = B^{-1}(ū - A)`` with ``ū = (a, ū2)``; ``c' = w1``. On the exact
    model the error obeys ``e''' + α3 e'' + α2 e' + α1 e = 0`` per axis.

    Parameters
    ----------
    trajectory : Trajectory
    poles_x, poles_y : PoleSchedule
        Three PD-eigenvalues per axis; ``poles_y`` defaults to ``poles_x``.
    params : RobotParams
        The robot the controller believes it drives.
    v_min : float
        Low-speed guard: the division of eq. (15) uses
        ``sign(v) max(|v|, v_min)``, exact wherever ``|v| >= v_min``;
        default :data:`varipole.hardware.V_MIN` (0.02 m/s), as in scenario files;
        0 is the paper's law as is (singular at zero speed).
    """

    order = 3
    model = "dynamic"
    n_aux = 1  # the law's auxiliary signals: ū2
    state_names: tuple[str, ...] = ("a",)
    input_names = ("tau_r", "tau_l")
    plant_state_size = 5
    kernel = staticmethod(_k.dynamic_flatness_law)

    def __init__(
        self,
        trajectory: Trajectory,
        poles_x: PoleSchedule,
        poles_y: PoleSchedule | None = None,
        *,
        params: RobotParams = RobotParams(),
        v_min: float = V_MIN,
    ) -> None:
        super().__init__(trajectory, poles_x, poles_y, v_min=v_min)
        self.params = params

    @property
    def kernel_params(self) -> Array:
        return np.append(self.params.as_array(), self.v_min)

    def sync(self, y: Array, c: Array, u_applied: Array) -> Array:
        """The prolonged acceleration is ``ū1 = A1 + (B tau)_1`` of the torques applied (believed model)."""
        y, u = np.asarray(y, dtype=float), np.asarray(u_applied, dtype=float)
        return self.params.accelerations(y[..., 3], y[..., 4], u)[..., :1]

    def _named(self, y: tuple, c: tuple, u: tuple, c_dot: tuple, aux: tuple) -> dict[str, Array]:
        return {
            "v": y[3], "omega": y[4], "a": c[0], "w1": c_dot[0], "u2bar": aux[0],
            "tau_r": u[0], "tau_l": u[1],
        }  # fmt: skip


def _read_only(a: Any, shape: tuple[int, ...]) -> Array:
    """``np.broadcast_to(a, shape)``: a read-only view; for an array of that shape already, a cheaper one."""
    if type(a) is np.ndarray and a.shape == shape:
        a = a.view()
        a.flags.writeable = False
        return a
    return np.broadcast_to(a, shape)


class ControlLoop:
    """Run a controller one sample at a time, as on a real robot.

    Each :meth:`step` integrates the internal state over the time elapsed
    since the previous call (exact for a zero-order hold, since ``c'`` is
    held constant between samples), then computes the command.

    Parameters
    ----------
    controller : Controller
    c0 : array_like, shape (..., n_state), optional
        Initial internal state (for the flatness laws: ``v(0)``, resp.
        ``a(0)``); default ``controller.initial_state(y, t)`` of the first
        :meth:`step`'s measurement.
    t0 : float
        Time of the first sample.

    Examples
    --------
    >>> loop = ControlLoop(controller, [0.05])          # doctest: +SKIP
    >>> while running:                                  # doctest: +SKIP
    ...     u = loop.step(clock(), read_pose())
    ...     send(u)
    """

    def __init__(self, controller: Controller, c0: ArrayLike | None = None, *, t0: float = 0.0) -> None:
        if not isinstance(controller, Controller):
            raise ScenarioError("controller", f"must be a varipole.controllers.Controller; got {describe(controller)}.")
        self.controller = controller
        self.state: Array | None = None
        if c0 is not None:
            self.state = self._checked_state(c0)
        self.time = real(t0, "t0")
        self._rate = np.zeros_like(self.state) if self.state is not None else 0.0

    def _checked_state(self, c: ArrayLike) -> Array:
        return finite_array(c, "c0", self.controller.n_state, f"the internal state of {type(self.controller).__name__}")

    def step(self, t: float, y: ArrayLike) -> Array:
        """The command for measurement ``y`` taken at time ``t``.

        Parameters
        ----------
        t : float
            Must not be earlier than the previous call.
        y : array_like, shape (..., n_plant_state)
            Finite.

        Returns
        -------
        ndarray, shape (..., n_input)

        Raises
        ------
        ScenarioError
            ``t`` not a finite number or earlier than the previous call;
            ``y`` not finite numbers of the controller's plant state size.
            Nothing is changed.
        SingularityError
            The command is not finite (e.g. zero speed without a low-speed
            guard); nothing is changed.
        """
        t = real(t, "t")
        if t < self.time:
            raise ScenarioError("t", f"must not go backwards; got {t:g} after {self.time:g}.")
        y = finite_array(y, "y", self.controller.plant_state_size, "the plant state")
        start = self.state if self.state is not None else self._checked_state(self.controller.initial_state(y, t))
        state = start + self._rate * (t - self.time)
        u, rate = self.controller(t, y, state)
        if not np.isfinite(u).all():
            raise SingularityError(f"the command is not finite (u = {np.asarray(u).ravel()[:4]}): the law is singular "
                                   "here, e.g. at zero speed without a low-speed guard (`v_min`)", time=t)  # fmt: skip
        self.state, self.time, self._rate = state, t, rate
        return u

