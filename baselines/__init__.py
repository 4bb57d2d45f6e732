"""Baseline controllers of cisopt, installed as ``cisopt.baselines``.

One interface (:class:`Controller`): no ESS (the paper's base case),
frequency droop with optional Q-V support, :class:`AgentController` for
trained (Safe-)TD3 models, and the clairvoyant MPC bound.
"""

from cisopt.baselines.agent import AgentController
from cisopt.baselines.base import Controller
from cisopt.baselines.mpc import ClairvoyantMPC
from cisopt.baselines.simple import Droop, NoESS

__all__ = ["AgentController", "ClairvoyantMPC", "Controller", "Droop", "NoESS"]
