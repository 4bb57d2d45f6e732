"""Gymnasium environments of cisopt and the safety filter, installed as ``cisopt.envs``.

``cisopt/ESSFrequency-v0`` is registered when :mod:`cisopt.envs` is imported
(``import cisopt`` does it). The public API of the environment layer:
:class:`ESSFrequencyEnv` and its parameters, the typed contract of what a
filter may know (:class:`ConverterPort`, :class:`Measurement`), the
:class:`SafetyFilter` and its :class:`FilterOutcome`.
"""

from __future__ import annotations

from cisopt.envs.ess_frequency import (
    VD_OBS_OFFSET,
    VD_OBS_SCALE,
    ESSFrequencyEnv,
    FrequencyParams,
    Scenario,
    vd_from_obs,
)
from cisopt.envs.interface import ConverterPort, Measurement
from cisopt.envs.wrappers import FilterOutcome, SafetyFilter

__all__ = [
    "ConverterPort",
    "ESSFrequencyEnv",
    "FilterOutcome",
    "FrequencyParams",
    "Measurement",
    "SafetyFilter",
    "Scenario",
    "VD_OBS_OFFSET",
    "VD_OBS_SCALE",
    "vd_from_obs",
]
