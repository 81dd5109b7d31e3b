"""The whole set of baselines for a scenario, tuned by the documented rules."""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np
from numpy.typing import NDArray

from ..controllers import Controller, DynamicFlatnessController, KinematicFlatnessController
from .feedback import DynamicLTVLQRController, FierroLewisController, KanayamaController, KinematicLTVLQRController
from .tuning import Bandwidth, FierroLewisGains, KanayamaGains, LQRWeights, constant_pole_controller, nominal_speed

if TYPE_CHECKING:  # pragma: no cover
    from ..scenarios import Scenario

Array = NDArray[np.float64]
FlatnessController = KinematicFlatnessController | DynamicFlatnessController

# --- the suite --------------------------------------------------------------------------------


def baseline_suite(scenario: Scenario, *, rule: str = "initial") -> dict[str, Controller]:
    """Every kernel baseline for a scenario, tuned by the documented rules.

    The constant poles follow ``rule`` over ``[0, duration]``
    (:func:`constant_pole_controller`); their :class:`Bandwidth` (of the
    x axis) at the :func:`nominal_speed` tunes the others. The NMPC is not
    included: it is meant for sampled-data control (build it with
    ``MPCSettings(LQRWeights.matched(model, bandwidth))``).

    Parameters
    ----------
    scenario : Scenario
    rule : {"initial", "mean"}

    Returns
    -------
    dict of str to Controller
        ``"variable-poles"`` (the scenario's law), ``"constant-poles"``, and
        ``"kanayama"``, ``"ltv-lqr"`` (kinematic) or ``"fierro-lewis"``,
        ``"ltv-lqr"`` (dynamic). The two flatness laws start from the
        scenario's ``[initial]`` internal state (``scenario.initial_state()``),
        the others have none (``controller.initial_state(y0)`` is empty).
    """
    horizon = (0.0, scenario.duration)
    flat = cast(FlatnessController, scenario.controller())
    const = constant_pole_controller(flat, rule=rule, horizon=horizon)
    band = Bandwidth.of(const.poles_x, nominal_speed(scenario.trajectory, *horizon))  # type: ignore[arg-type]
    suite: dict[str, Controller] = {"variable-poles": flat, "constant-poles": const}
    traj = scenario.trajectory
    if scenario.model == "kinematic":
        suite["kanayama"] = KanayamaController(traj, KanayamaGains.matched(band))
        suite["ltv-lqr"] = KinematicLTVLQRController(traj, LQRWeights.matched("kinematic", band))
    else:
        params = scenario.robot
        suite["fierro-lewis"] = FierroLewisController(traj, FierroLewisGains.matched(band), params=params)
        suite["ltv-lqr"] = DynamicLTVLQRController(traj, LQRWeights.matched("dynamic", band), params=params)
    return suite
