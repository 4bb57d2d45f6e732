"""Gymnasium environments of cisopt, installed as ``cisopt.envs``.

``cisopt/ESSFrequency-v0`` is registered when :mod:`cisopt.envs` is imported
(``import cisopt`` does it).
"""

from __future__ import annotations

from cisopt.envs.ess_frequency import (
    ESSFrequencyEnv,
    FrequencyParams,
    grid_thevenin,
    solve_pcc_voltage,
)
from cisopt.envs.wrappers import SafetyFilter

__all__ = [
    "ESSFrequencyEnv",
    "FrequencyParams",
    "SafetyFilter",
    "grid_thevenin",
    "solve_pcc_voltage",
]
