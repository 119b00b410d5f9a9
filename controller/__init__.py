"""Flatness-based sliding-mode control of the N-mass cable (Ochoa et al.), pure numpy/scipy.

Modules, one idea each:

- :mod:`controller.flatness`: flat-output derivatives, parametrisation, equilibria, eq. (21);
- :mod:`controller.reference`: rest-to-rest reference schedules;
- :mod:`controller.estimators`: velocity estimators fed with sampled positions;
- :mod:`controller.smc`: sliding surface, its gains, and the laws;
- :mod:`controller.adaptive`: online ``k/m_c``, ``1/m_c`` and the maps at the estimate;
- :mod:`controller.controller`: the composite called once per sampling step.
"""
from .controller import ESTIMATORS, GAINS_FORMS, LAWS, ControllerConfig, FlatnessController
from .adaptive import AdaptiveFlatness, ChainParameterEstimator
from .estimators import BackwardDifference, KalmanObserver, VelocityEstimator
from .flatness import FlatnessModel
from .reference import Schedule, Segment, paper_schedule, rest_to_rest_coefficients
from .smc import (
    BoundaryLayerLaw,
    EquivalentControlLaw,
    SignLaw,
    SlidingSurface,
    equivalent_control,
    kappa_from_coefficients,
    kappa_from_roots,
    kappa_printed,
    kappa_standard,
)

__all__ = [
    "ControllerConfig",
    "FlatnessController",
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
    "SlidingSurface",
    "SignLaw",
    "BoundaryLayerLaw",
    "EquivalentControlLaw",
    "equivalent_control",
    "kappa_printed",
    "kappa_standard",
    "kappa_from_roots",
    "kappa_from_coefficients",
]
