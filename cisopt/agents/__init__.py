"""Agents: Safe-TD3 (paper Algorithm 2) with prioritized replay."""

from cisopt.agents.per import PrioritizedReplayBuffer, SumTree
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
    "PrioritizedReplayBuffer",
    "SafeTD3",
    "SoftUpdateSchedule",
    "SumTree",
    "build_agent",
    "make_training_env",
    "train_agent",
]
