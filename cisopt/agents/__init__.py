"""Agents: Safe-TD3 (paper Algorithm 2) with prioritized replay."""

from cisopt.agents.per import PrioritizedReplayBuffer, SumTree
from cisopt.agents.policy import (
    Policy,
    agents_dir,
    load_policy,
    load_shipped_policy,
    save_policy,
    shipped_agents,
)
from cisopt.agents.safe_td3 import (
    PAPER_HYPERPARAMETERS,
    DecayingGaussianNoise,
    LayerNormTD3Policy,
    SafeTD3,
    SoftUpdateSchedule,
)
from cisopt.agents.train import AgentConfig, build_agent, make_training_env, train_agent

__all__ = [
    "AgentConfig",
    "DecayingGaussianNoise",
    "LayerNormTD3Policy",
    "PAPER_HYPERPARAMETERS",
    "Policy",
    "PrioritizedReplayBuffer",
    "SafeTD3",
    "SoftUpdateSchedule",
    "SumTree",
    "agents_dir",
    "build_agent",
    "load_policy",
    "load_shipped_policy",
    "make_training_env",
    "save_policy",
    "shipped_agents",
    "train_agent",
]
