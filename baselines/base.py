"""One interface for every controller that `compare` runs.

A controller maps the environment's observation to a normalized action.
``reset(env)`` is called at the start of each episode. A causal controller
(``clairvoyant = False``, the default) gets a
:class:`~cisopt.envs.ConverterView` — what a converter's controller can
know: its measurements, its limits and the nominal parameters — and any
other attribute raises. Only a controller that declares ``clairvoyant =
True`` (the MPC bound, labelled so) gets the environment itself, hidden
truth included.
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
    #: Given the environment's hidden truth at ``reset`` (a labelled bound only).
    clairvoyant: bool = False

    def reset(self, env: Any) -> None:  # noqa: B027 - optional hook
        """Called at the start of an episode: a ConverterView, or the environment if clairvoyant."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Normalized action for observation ``obs``."""
