"""varipole: trajectory tracking of differential-drive robots by differential
flatness and time-varying (PD-spectral) pole assignment.

Importing the package is cheap: the core names (``simulate``, ``builtin``,
``load``, ``RobotParams``, the plants, controllers, trajectories, pole
schedules, ``gains``, ``check_stability``, the hardware settings …) are
importable from ``varipole`` itself, and each loads its module on first use
(``from varipole import simulate, builtin``); the submodules (``models``,
``flatness``, ``spectral``, ``poles``, ``trajectories``, ``expressions``,
``controllers``, ``hardware``, ``simulation``, ``scenarios``, ``baselines``,
``compare``, ``export``, ``plots``, ``cli``, ``mujoco_plant``, ``registry``,
``identify``) likewise.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._errors import (
    ExpressionError,
    MissingDependency,
    OutputError,
    ResourceError,
    ScenarioError,
    SimulationError,
    SingularityError,
    VaripoleError,
    VaripoleWarning,
)

__version__ = "0.1.0"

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
    "__version__",
]

_SUBMODULES = frozenset(
    {"models", "flatness", "spectral", "poles", "trajectories", "expressions", "controllers", "hardware",
     "simulation", "scenarios", "baselines", "compare", "export", "plots", "cli", "mujoco_plant", "registry",
     "identify"}
)  # fmt: skip

#: The core names, importable from ``varipole`` itself; each module loads on first use.
_EXPORTS = {
    "simulation": ("simulate", "SimulationResult"),
    "scenarios": ("Scenario", "load", "builtin", "builtin_names", "from_dict"),
    "models": ("RobotParams", "Plant", "KinematicPlant", "DynamicPlant"),
    "controllers": ("Controller", "KinematicFlatnessController", "DynamicFlatnessController", "ControlLoop"),
    "trajectories": ("Trajectory", "PolynomialTrajectory", "ExpressionTrajectory", "WaypointTrajectory"),
    "poles": ("PoleSchedule", "ConstantPoles", "PolynomialPoles", "ExpressionPoles", "LimitAwarePoles", "PoleScale"),
    "spectral": ("gains", "check_stability", "StabilityReport"),
    "hardware": ("ControlSettings", "SensorNoise", "Limits", "Hardware"),
    "registry": ("MODELS", "Model"),
    "flatness": ("kinematic_from_flat", "kinematic_to_flat", "dynamic_from_flat", "dynamic_to_flat"),
    "export": ("write_run",),
}
_HOME = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ += sorted(_HOME)


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _HOME:
        value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'varipole' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | _SUBMODULES | set(_HOME))
