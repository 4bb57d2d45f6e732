"""Gymnasium environments of cisopt and the safety filter, installed as ``cisopt.envs``.

``cisopt/ESSFrequency-v0`` is registered when :mod:`cisopt.envs` is imported
(``import cisopt`` does it). The public API of the environment layer:
:class:`ESSFrequencyEnv` and its parameters, the typed contract of what a
filter may know (:class:`ConverterPort`, :class:`Measurement`), the
:class:`SafetyFilter` and its :class:`FilterOutcome`, and the grid scenarios
(:class:`GridScenario`, :data:`SCENARIOS`) that move the true grid.
"""

from __future__ import annotations

from cisopt.envs.belief import (
    GRID_BELIEFS,
    EstimatedBelief,
    GridBelief,
    InformedBelief,
    NominalBelief,
    RangeBelief,
    condition_lg,
)
from cisopt.envs.ess_frequency import (
    VD_OBS_OFFSET,
    VD_OBS_SCALE,
    ESSFrequencyEnv,
    FrequencyParams,
    Scenario,
    vd_from_obs,
)
from cisopt.envs.interface import ConverterPort, ConverterView, Measurement
from cisopt.envs.scenarios import (
    SCENARIOS,
    GridDrift,
    GridScenario,
    LineTrip,
    NominalGrid,
    UncertainGrid,
    make_scenario,
    register_scenario,
)
from cisopt.envs.wrappers import FILTER_KNOWLEDGE, FilterOutcome, SafetyFilter, make_filter

__all__ = [
    "FILTER_KNOWLEDGE",
    "GRID_BELIEFS",
    "make_filter",
    "EstimatedBelief",
    "GridBelief",
    "InformedBelief",
    "NominalBelief",
    "RangeBelief",
    "condition_lg",
    "ConverterPort",
    "ConverterView",
    "ESSFrequencyEnv",
    "FilterOutcome",
    "FrequencyParams",
    "GridDrift",
    "GridScenario",
    "LineTrip",
    "Measurement",
    "NominalGrid",
    "SCENARIOS",
    "SafetyFilter",
    "Scenario",
    "UncertainGrid",
    "VD_OBS_OFFSET",
    "VD_OBS_SCALE",
    "make_scenario",
    "register_scenario",
    "vd_from_obs",
]
