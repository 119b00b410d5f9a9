"""Flatness-based sliding-mode control of the N-mass cable (Ochoa et al.), numpy only.

Modules, one idea each:

- :mod:`controller.checks`: the rules every setting is checked by;
- :mod:`controller.config`: the settings, :class:`ControllerConfig`;
- :mod:`controller.flatness`: flat-output derivatives, parametrisation, equilibria, eq. (21);
- :mod:`controller.reference`: rest-to-rest reference schedules;
- :mod:`controller.estimators`: velocity estimators fed with sampled positions;
- :mod:`controller.smc`: sliding surface, its gains, the equivalent control and the laws;
- :mod:`controller.adaptive`: online ``k/m_c``, ``1/m_c`` and the maps at the estimate;
- :mod:`controller.joint`: state, ``k/m_c``, ``1/m_c`` and forces jointly estimated (an EKF);
- :mod:`controller.transition`: a planned transition from the estimated state onto the reference;
- :mod:`controller.robust`: the robust variant's stages composed into one step;
- :mod:`controller.pipeline`: the stages composed into one step;
- :mod:`controller.controller`: the composite called once per sampling step;
- :mod:`controller.actuator`: the rate limit and saturation between the controller and the plant.
"""
from .actuator import Actuator
from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .config import ESTIMATORS, GAINS_FORMS, LAWS, ControllerConfig
from .controller import FlatnessController
from .estimators import BackwardDifference, KalmanObserver, VelocityEstimator
from .joint import JointEstimator
from .flatness import FlatnessModel
from .reference import Schedule, Segment, paper_schedule, rest_to_rest_coefficients
from .robust import RobustPipeline
from .smc import BoundaryLayerLaw, EquivalentControlLaw, FlatCombination, SignLaw, SlidingSurface
from .smc import equivalent_control, equivalent_control_combination
from .smc import kappa_from_coefficients, kappa_from_roots, kappa_printed, kappa_standard
from .transition import plan_transition

__all__ = [
    "ControllerConfig",
    "FlatnessController",
    "Actuator",
    "LAWS",
    "GAINS_FORMS",
    "ESTIMATORS",
    "FlatnessModel",
    "Schedule",
    "Segment",
    "paper_schedule",
    "rest_to_rest_coefficients",
    "VelocityEstimator",
    "BackwardDifference",
    "KalmanObserver",
    "ChainParameterEstimator",
    "AdaptiveFlatness",
    "JointEstimator",
    "RobustPipeline",
    "plan_transition",
    "FlatCombination",
    "SlidingSurface",
    "SignLaw",
    "BoundaryLayerLaw",
    "EquivalentControlLaw",
    "equivalent_control",
    "equivalent_control_combination",
    "kappa_printed",
    "kappa_standard",
    "kappa_from_roots",
    "kappa_from_coefficients",
]
