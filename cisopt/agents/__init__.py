"""Agents: Safe-TD3 (paper Algorithm 2), the TD3-Lagrangian baseline, trained policy files.

The public API of the agents layer. The policy files (:class:`Policy`,
:func:`load_policy`, ...) need numpy only and load eagerly; the training
side (:class:`SafeTD3`, :func:`train_agent`, ...) imports torch and
stable-baselines3 on first use (PEP 562 module ``__getattr__``), so that a
benchmark worker that only runs a trained policy does not pay for them.
"""

from __future__ import annotations

from cisopt.agents.policy import (
    Policy,
    PolicyFileError,
    agents_dir,
    load_policy,
    load_shipped_policy,
    save_policy,
    seed_policies,
    shipped_agents,
    shipped_seeds,
)
from cisopt.lazy import lazy_attributes

#: Names imported on first use, and the submodule that holds each.
_LAZY = {
    "PrioritizedReplayBuffer": "per", "SumTree": "per",
    "PAPER_HYPERPARAMETERS": "safe_td3", "DecayingGaussianNoise": "safe_td3",
    "LayerNormTD3Policy": "safe_td3", "RegionPenalty": "safe_td3", "SafeTD3": "safe_td3",
    "SoftUpdateSchedule": "safe_td3",
    "AgentConfig": "train", "EpisodeLogger": "train", "build_agent": "train",
    "make_training_env": "train", "train_agent": "train", "train_seeds": "train",
    "seed_folder": "train", "ALGORITHMS": "train", "RECIPES": "train",
    "TD3Lagrangian": "lagrangian", "CostPrioritizedReplayBuffer": "lagrangian",
    "step_cost": "lagrangian", "cost_terms": "lagrangian",
}

__all__ = [
    "ALGORITHMS",
    "AgentConfig",
    "RECIPES",
    "CostPrioritizedReplayBuffer",
    "DecayingGaussianNoise",
    "EpisodeLogger",
    "LayerNormTD3Policy",
    "PAPER_HYPERPARAMETERS",
    "Policy",
    "PolicyFileError",
    "PrioritizedReplayBuffer",
    "RegionPenalty",
    "SafeTD3",
    "SoftUpdateSchedule",
    "SumTree",
    "TD3Lagrangian",
    "agents_dir",
    "build_agent",
    "cost_terms",
    "load_policy",
    "load_shipped_policy",
    "make_training_env",
    "save_policy",
    "seed_policies",
    "shipped_agents",
    "shipped_seeds",
    "seed_folder",
    "step_cost",
    "train_agent",
    "train_seeds",
]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, __all__, globals())
