"""Baseline controllers of cisopt, installed as ``cisopt.baselines``.

One interface (:class:`Controller`): no ESS (the paper's base case),
frequency droop with optional Q-V support, and :class:`AgentController` for
trained (Safe-)TD3 models. The clairvoyant MPC bound is to come (issue 5).
"""

from cisopt.baselines.agent import AgentController
from cisopt.baselines.base import Controller
from cisopt.baselines.simple import Droop, NoESS

__all__ = ["AgentController", "Controller", "Droop", "NoESS"]
