"""One interface for every controller that `compare` runs.

A controller maps the environment's observation to a normalized action.
``reset(env)`` is called at the start of each episode with the (unwrapped)
environment, so that clairvoyant baselines (the MPC bound) can read the
scenario; causal controllers ignore it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

__all__ = ["Controller"]


class Controller(ABC):
    """Base class of the baselines and of the agents' adapters."""

    #: Registry name of the controller.
    name: str = "controller"

    def reset(self, env: Any) -> None:  # noqa: B027 - optional hook
        """Called at the start of an episode with the unwrapped environment."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Normalized action for observation ``obs``."""
