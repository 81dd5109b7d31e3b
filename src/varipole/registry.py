"""The models varipole knows, as data: one :class:`Model` per name in :data:`MODELS`.

A model ties together what the rest of the package used to test a string
for: the order of its designed error equation (PD-eigenvalues per axis), the
plant's state and input names, the law's internal state, the ``[initial]``
keys of a scenario, the law's own columns in ``trajectory.csv``, the plant
and the paper's law. Code asks the registry (``MODELS[name].plant(robot)``)
instead of branching on ``"kinematic"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ._errors import ScenarioError
from ._numbers import describe, quoted
from .controllers import Controller, DynamicFlatnessController, KinematicFlatnessController
from .models import DynamicPlant, KinematicPlant, Plant, RobotParams

__all__ = ["Model", "MODELS", "model_named", "model_of"]


@dataclass(frozen=True)
class Model:
    """One robot model and the paper's law for it (METHOD §1-2).

    Attributes
    ----------
    name : str
    order : int
        Order of the designed error equation per axis: the PD-eigenvalues per axis (2 or 3).
    state_names, input_names : tuple of str
        The plant's state and inputs.
    law_state : tuple of str
        The law's internal state (the prolonged speed ``v``, or acceleration ``a``).
    initial_keys : tuple of str
        The ``[initial]`` keys of a scenario, in the documented order.
    law_columns : tuple of str
        The law's own columns of ``trajectory.csv`` (after the shared ones).
    plant_type : type
    law_type : type
    """

    name: str
    order: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    law_state: tuple[str, ...]
    initial_keys: tuple[str, ...]
    law_columns: tuple[str, ...]
    plant_type: type
    law_type: type

    def plant(self, robot: RobotParams | None = None) -> Plant:
        """The model's plant (the dynamic one with ``robot``'s parameters; the unicycle has none)."""
        if self.plant_type is KinematicPlant:
            return KinematicPlant()
        return self.plant_type(robot or RobotParams())

    def controller(self, trajectory: Any, poles_x: Any, poles_y: Any, *, robot: RobotParams, v_min: float) -> Controller:
        """The paper's law of this model (the dynamic one believes in ``robot``)."""
        if self.law_type is KinematicFlatnessController:
            return KinematicFlatnessController(trajectory, poles_x, poles_y, v_min=v_min)
        return self.law_type(trajectory, poles_x, poles_y, params=robot, v_min=v_min)

    def initial_state(self, initial: Mapping[str, float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(y0, c0)`` from a scenario's ``[initial]`` values."""
        return (np.array([initial[k] for k in self.state_names], dtype=float),
                np.array([initial[k] for k in self.law_state], dtype=float))  # fmt: skip


#: The models, by the name a scenario's ``model`` key gives.
MODELS: Mapping[str, Model] = {
    "kinematic": Model(
        name="kinematic", order=2, state_names=("x", "y", "theta"), input_names=("v", "omega"), law_state=("v",),
        initial_keys=("x", "y", "theta", "v"), law_columns=("u1", "u2"), plant_type=KinematicPlant,
        law_type=KinematicFlatnessController,
    ),
    "dynamic": Model(
        name="dynamic", order=3, state_names=("x", "y", "theta", "v", "omega"), input_names=("tau_r", "tau_l"),
        law_state=("a",), initial_keys=("x", "y", "theta", "v", "a", "omega"),
        law_columns=("a", "w1", "u2bar", "tau_r", "tau_l"), plant_type=DynamicPlant, law_type=DynamicFlatnessController,
    ),
}  # fmt: skip


def model_named(name: Any, field: str = "model") -> Model:
    """The registered model called ``name``, or a :class:`ScenarioError` naming ``field``."""
    if isinstance(name, str) and name in MODELS:
        return MODELS[name]
    got = quoted(name) if isinstance(name, str) else describe(name)
    raise ScenarioError(field, f"must be one of {', '.join(repr(m) for m in MODELS)}; got {got}.")


def model_of(plant: Any) -> str | None:
    """The name of the model ``plant`` is (a registered plant type, or its ``model`` attribute), else ``None``."""
    for model in MODELS.values():
        if isinstance(plant, model.plant_type):
            return model.name
    return getattr(plant, "model", None)
