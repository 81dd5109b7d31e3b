"""The number rules, written once: what a real, a positive or a whole number is.

Every check of a user-supplied number (a scenario key, a keyword of the
Python API, a command-line option) goes through these functions, so the rule
and the message are the same everywhere: the message names the field, the
rule and what was received, e.g. "`robot.mass`: must be positive and finite;
got -1.0."
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from ._errors import ScenarioError

__all__ = ["real", "whole", "describe", "quoted", "finite_array", "byte_size", "bytes_text", "MAX_MAGNITUDE"]

#: Largest magnitude accepted for trajectory values, waypoint coordinates and
#: noise levels: the laws multiply up to three such numbers, and ``1e100`` cubed
#: is still finite (a larger value could overflow to ``inf`` mid-run).
MAX_MAGNITUDE = 1e100


def quoted(text: str) -> str:
    """A received string as shown in a message: quoted, escaped, at most about 60 characters."""
    return repr(text if len(text) <= 60 else text[:57] + "...")


def describe(value: Any) -> str:
    """What was received, for a message: the type and a short repr (a string: :func:`quoted`)."""
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, str):
        return f"str {quoted(value)}"
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def _is_real(value: Any) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Real)


def real(
    value: Any,
    field: str,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    finite: bool = True,
    low: float | None = None,
    high: float | None = None,
    unit: str = "",
) -> float:
    """``value`` as a float if it is a real number obeying the rules, else a :class:`ScenarioError`.

    Parameters
    ----------
    value : Any
        What was received; ``bool`` is refused (it is an ``int`` in Python).
    field : str
        Dotted name of the key or argument, used in the message.
    positive, nonnegative : bool
        Require ``value > 0`` or ``value >= 0``.
    finite : bool
        Require a finite value (default).
    low, high : float, optional
        Inclusive bounds.
    unit : str
        Appended to the bounds in the message (e.g. ``" s"``).
    """
    if not _is_real(value):
        raise ScenarioError(field, f"must be a number; got {describe(value)}.")
    x = float(value)
    bad = math.isnan(x) or (finite and not math.isfinite(x))
    if positive and (bad or not x > 0):  # one message for the one rule, whichever part was broken
        raise ScenarioError(field, f"must be positive{' and finite' if finite else ''}; got {value!r}.")
    if nonnegative and (bad or not x >= 0):
        raise ScenarioError(field, f"must be {'finite and ' if finite else ''}>= 0; got {value!r}.")
    if bad:
        raise ScenarioError(field, f"must be finite; got {value!r}.")
    if low is not None and x < low:
        raise ScenarioError(field, f"must be >= {low:g}{unit}; got {value!r}.")
    if high is not None and x > high:
        raise ScenarioError(field, f"must be <= {high:g}{unit}; got {value!r}.")
    return x


def whole(
    value: Any, field: str, *, minimum: int | None = 0, maximum: int | None = None, noun: str = "whole number"
) -> int:
    """``value`` as an int if it is a whole number (not a bool, not a float) within the bounds.

    ``noun`` names the quantity in the message ("must be a whole number of
    samples >= 0").
    """
    bounds = " and ".join(f"{op} {b}" for op, b in ((">=", minimum), ("<=", maximum)) if b is not None)
    rule = f"must be a {noun}{' ' + bounds if bounds else ''}; got "
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ScenarioError(field, rule + (f"{value!r}." if bounds else f"{describe(value)}."))
    n = int(value)
    if (minimum is not None and n < minimum) or (maximum is not None and n > maximum):
        raise ScenarioError(field, rule + f"{value!r}.")
    return n


def finite_array(value: Any, field: str, size: int | None = None, owner: str = "") -> np.ndarray:
    """``value`` as a float array of finite numbers of shape ``(..., size)``, else a :class:`ScenarioError`.

    Parameters
    ----------
    value : Any
        What was received (a state vector or a batch of them).
    field : str
        Name of the argument, used in the message.
    size : int, optional
        Required length of the last axis; any when ``None`` (but at least 1-D).
    owner : str
        What the size belongs to, for the message: "must have shape (..., 5) for the dynamic model".
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(field, f"must be an array of numbers; got {describe(value)}.") from None
    if arr.ndim < 1 or (size is not None and arr.shape[-1] != size):
        wanted = f"(..., {size if size is not None else 'n'})" + (f" for {owner}" if owner else "")
        raise ScenarioError(field, f"must have shape {wanted}; got {arr.shape}.")
    if not np.isfinite(arr).all():  # the method: half the cost of np.all on a small array
        raise ScenarioError(field, f"all components must be finite; got {arr[~np.isfinite(arr)][0]}.")
    return arr


_BYTE_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
               "k": 2**10, "kib": 2**10, "m": 2**20, "mib": 2**20, "g": 2**30, "gib": 2**30, "t": 2**40, "tib": 2**40}  # fmt: skip


def byte_size(value: Any, field: str) -> int:
    """A memory size in bytes from a number of bytes or a text such as ``"2GiB"``, ``"500 MB"``, ``"1.5e9"``.

    ``KiB``/``MiB``/``GiB``/``TiB`` (and ``K``, ``M``, ``G``, ``T``) are powers
    of 1024, ``kB``/``MB``/``GB``/``TB`` powers of 1000; case is ignored.
    """
    amount = value
    if isinstance(value, str):
        text = value.strip().lower().replace(" ", "")
        number = text.rstrip("kmgtib")
        try:
            amount = float(number) * _BYTE_UNITS[text[len(number) :]]
        except (ValueError, KeyError):
            amount = None
    try:
        return int(real(amount, field, low=1.0))
    except ScenarioError:
        raise ScenarioError(field, f"must be a size of at least 1 byte, such as 2GiB, 500MB or 1e9; got {value!r}.") from None


def bytes_text(n: float) -> str:
    """A byte count for a message: ``"3.2 GiB"``."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"
