"""Baseline controllers, on the same footing as the variable-pole flatness laws.

Each baseline is an ordinary :class:`~varipole.controllers.Controller`: it
drives the same plants (:class:`~varipole.models.KinematicPlant`,
:class:`~varipole.models.DynamicPlant`), runs in the same simulator and logs
the same signals, so the question "is variable-pole flatness control better
than what I use now, and where?" is answered by running both.

==========================================  =========  =================================================
controller                                  plant      source
==========================================  =========  =================================================
:func:`constant_pole_controller`            both       the paper's laws (19), (21) with constant poles
:class:`KanayamaController`                 kinematic  Kanayama, Kimura, Miyazaki, Noguchi, ICRA 1990
:class:`FierroLewisController`              dynamic    Fierro, Lewis, J. Robotic Systems 14(3), 1997
:class:`KinematicLTVLQRController`          kinematic  WPILib ``LTVUnicycleController`` (continuous ARE)
:class:`DynamicLTVLQRController`            dynamic    the same idea on the dynamic model's error
:class:`NMPCController`                     both       nonlinear MPC with CasADi (Andersson et al. 2019)
==========================================  =========  =================================================

**Fair tuning.** Each baseline is tuned by a documented rule to the speed of
the flatness law it is compared with. A constant spectrum (the variable poles
frozen at ``t = 0``, :func:`frozen_poles`, or averaged over the run,
:func:`mean_poles`) defines a :class:`Bandwidth`: the natural frequency
``ω_n`` of its pair, the magnitude ``k_in`` of the dynamic law's third pole,
and the nominal reference speed ``v_n`` (:func:`nominal_speed`) at which the
baselines' linearisations are matched:

* Kanayama: Kanayama et al.'s critical damping of the lateral loop,
  ``kθ = 2 √ky``, scaled so that the linearisation at ``v_n`` has every pole
  at ``-ω_n``: ``kx = ω_n``, ``ky = (ω_n / v_n)²``, ``kθ = 2 ω_n / v_n``;
* Fierro-Lewis: the same kinematic gains, and the inner velocity loop as fast
  as the flatness law's third pole, ``k4 = k_in``;
* LTV-LQR: Bryson's rule ``Q = diag(1/e_max²)``, ``R = diag(1/u_max²)``,
  weighting the position errors only, with the efforts chosen so that at
  ``v_n`` the LQR's closed-loop poles form the Butterworth pattern of radius
  ``ω_n`` (:meth:`LQRWeights.matched`);
* NMPC: the LQR's weights as stage cost and the LQR's Riccati matrix as
  terminal cost, at 20 Hz over a 1.5 s horizon (:class:`MPCSettings`).

:func:`baseline_suite` builds the whole set for a scenario.
"""

from __future__ import annotations

from .feedback import DynamicLTVLQRController, FierroLewisController, KanayamaController, KinematicLTVLQRController
from .nmpc import MPCSettings, NMPCController
from .suite import baseline_suite
from .tuning import (
    POLE_RULES,
    Bandwidth,
    FierroLewisGains,
    KanayamaGains,
    LQRWeights,
    RiccatiTable,
    constant_pole_controller,
    error_system,
    frozen_poles,
    mean_poles,
    nominal_speed,
    reference_motion,
)

__all__ = [
    "reference_motion",
    "nominal_speed",
    "frozen_poles",
    "mean_poles",
    "constant_pole_controller",
    "Bandwidth",
    "KanayamaGains",
    "FierroLewisGains",
    "LQRWeights",
    "MPCSettings",
    "error_system",
    "RiccatiTable",
    "KanayamaController",
    "FierroLewisController",
    "KinematicLTVLQRController",
    "DynamicLTVLQRController",
    "NMPCController",
    "baseline_suite",
    "POLE_RULES",
]
