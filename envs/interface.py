"""The typed contract between the environment and what acts on it (filters, controllers).

A safety filter on a real converter knows its own measurements and the
nominal parameters, nothing else. :class:`ConverterPort` is the part of an
environment a :class:`~cisopt.envs.SafetyFilter` may use — the measurement
before the action, the power <-> action conversion of the action space, and
the operating limits — and :class:`Measurement` is what one measurement
holds. The environment's hidden state (the scenario ahead, the true grid)
is not part of it; the clairvoyant MPC reads it through the separately
documented :meth:`~cisopt.envs.ESSFrequencyEnv.scenario` and
:attr:`~cisopt.envs.ESSFrequencyEnv.network`, and says so in its name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from cisopt.model import OperatingLimits

__all__ = ["Measurement", "ConverterPort", "ConverterView"]


@dataclass(frozen=True)
class Measurement:
    """What the converter's controller measures before it chooses an action.

    Attributes:
        vd: PCC d-axis voltage (V, peak phase) in the PLL frame.
        p: Active power the converter injects while vd is measured (W): the
            executed action of the previous step.
        q: Reactive power it injects (var).
        soc: State of charge of its battery.
        step: Decision step of the episode (0 at reset).
    """

    vd: float
    p: float
    q: float
    soc: float
    step: int


@runtime_checkable
class ConverterPort(Protocol):
    """What a safety filter may use of an environment (an unwrapped one)."""

    limits: OperatingLimits

    def measure(self) -> Measurement:
        """The measurement before the next action."""

    def action_to_power(self, action: np.ndarray) -> tuple[float, float]:
        """Normalized action -> (P in W, Q in var), clipped to the action box."""

    def power_to_action(self, P: float, Q: float) -> np.ndarray:
        """(P, Q) -> the environment's normalized (float32) action."""

    def as_executed(self, P: float, Q: float) -> tuple[float, float]:
        """(P, Q) as the environment will execute it (after the action's float32 round trip)."""


class ConverterView:
    """A causal controller's view of an environment: its port and the nominal parameters.

    Exposes :meth:`measure`, the power <-> action conversion, ``limits``, the
    frequency parameters ``params``, the nominal converter-grid system
    ``vsc`` and its region ``region`` — nothing else. Any other attribute
    (the true grid, the scenario ahead) raises :class:`AttributeError`
    naming it, so a controller given this view provably reads no hidden state.
    """

    _PUBLIC = ("measure", "action_to_power", "power_to_action", "as_executed", "limits",
               "params", "vsc", "region", "action_space", "observation_space")

    def __init__(self, env: object) -> None:
        object.__setattr__(self, "_env", env)

    def __getattr__(self, name: str):
        if name in ConverterView._PUBLIC:
            return getattr(object.__getattribute__(self, "_env"), name)
        raise AttributeError(
            f"{name!r} is not part of what a converter's controller can know (measurements, "
            f"limits, nominal parameters); a clairvoyant bound sets clairvoyant = True")

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("a ConverterView is read-only")
