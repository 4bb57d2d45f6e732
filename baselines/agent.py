"""Adapter: a trained stable-baselines3 model as a :class:`Controller`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cisopt.baselines.base import Controller

__all__ = ["AgentController"]


class AgentController(Controller):
    """Deterministic actions of a trained (Safe-)TD3 model.

    Args:
        model: A loaded stable-baselines3 model, or the path of its ``.zip``.
        name: Name in results tables.
    """

    def __init__(self, model: Any, name: str = "agent") -> None:
        if isinstance(model, (str, Path)):
            from cisopt.agents import SafeTD3

            model = SafeTD3.load(str(model), device="cpu")
        self.model = model
        self.name = name

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's deterministic action."""
        action, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(action, dtype=np.float32)
