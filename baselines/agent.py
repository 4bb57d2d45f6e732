"""Adapter: a trained agent as a :class:`Controller`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cisopt.baselines.base import Controller

__all__ = ["AgentController"]


class AgentController(Controller):
    """Deterministic actions of a trained (Safe-)TD3 agent.

    Args:
        model: A :class:`~cisopt.agents.Policy`, a loaded stable-baselines3
            model, or a path: ``policy.npz`` (see :mod:`cisopt.agents.policy`)
            or an SB3 ``model.zip``.
        name: Name in results tables.
    """

    def __init__(self, model: Any, name: str = "agent") -> None:
        if isinstance(model, (str, Path)):
            path = Path(model)
            if path.suffix == ".npz":
                from cisopt.agents import load_policy

                model = load_policy(path)
            else:
                from cisopt.agents import SafeTD3

                model = SafeTD3.load(str(path), device="cpu")
        self.model = model
        self.name = name

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's deterministic action."""
        from cisopt.agents import Policy

        if isinstance(self.model, Policy):
            return self.model(obs)
        action, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(action, dtype=np.float32)
