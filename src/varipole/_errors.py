"""The exception hierarchy: one root, each subclass also a matching builtin.

Catch :class:`VaripoleError` to catch everything the package raises on
purpose; catch the builtin (``ValueError``, ``ArithmeticError``) where the
caller only cares about the kind of failure.
"""

from __future__ import annotations

__all__ = [
    "VaripoleError",
    "ScenarioError",
    "ExpressionError",
    "SingularityError",
    "SimulationError",
    "MissingDependency",
    "VaripoleWarning",
    "ResourceError",
    "OutputError",
]


class VaripoleError(Exception):
    """Root of every error raised on purpose by varipole."""


class _FieldError(VaripoleError):
    """An error about one named key, argument or option: the message starts with its name."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"`{field}`: {message}" if field else message)


class ScenarioError(_FieldError, ValueError):
    """A scenario, parameter or option is invalid.

    Parameters
    ----------
    field : str
        Dotted name of the offending key, e.g. ``"poles.x"``; empty when the
        error is not about one field.
    message : str
        What rule was broken and what was received.
    """


class ExpressionError(ScenarioError):
    """A text expression is malformed or uses syntax outside the whitelist."""


class SingularityError(VaripoleError, ArithmeticError):
    """The method is singular: repeated PD-eigenvalues, or zero speed.

    Parameters
    ----------
    message : str
        What became singular.
    time : float or None
        The time (s) where it happened, when known.
    """

    def __init__(self, message: str, time: float | None = None) -> None:
        self.time = time
        super().__init__(message if time is None else f"{message} at t = {time:.6g} s")


class SimulationError(VaripoleError, RuntimeError):
    """A simulation failed while running (non-finite state, solver failure)."""


class MissingDependency(VaripoleError, ImportError):
    """An optional package a feature needs is not installed.

    Parameters
    ----------
    feature : str
        What needs it, e.g. ``"the NMPC"``.
    package : str
        The import name, e.g. ``"casadi"``.
    extra : str
        The extra of varipole that installs it, e.g. ``"mpc"``.
    """

    def __init__(self, feature: str, package: str, extra: str) -> None:
        self.feature, self.package, self.extra = feature, package, extra
        super().__init__(f"{feature} needs the {package} package, which is not installed: "
                         f"pip install 'varipole[{extra}]'.")  # fmt: skip
        self.name = package  # ImportError's attribute: the missing module


class VaripoleWarning(UserWarning):
    """Something the user should know that does not stop the work (e.g. no disk cache for compiled code).

    The command line prints each as one line, ``varipole: warning: ...``.
    """


class ResourceError(_FieldError, MemoryError):
    """A run would need more memory (or steps) than allowed; refused before allocating.

    Parameters
    ----------
    field : str
        The key to change, e.g. ``"sample_dt"``.
    message : str
        The estimate, the limit and what to change.
    """


class OutputError(_FieldError, OSError):
    """An output folder is refused: not varipole's to replace, protected, busy or unusable.

    Parameters
    ----------
    field : str
        The argument or option naming the folder, e.g. ``"out_dir"`` or ``"--out"``.
    message : str
        Which folder, what rule it breaks, and what to do instead.
    """
