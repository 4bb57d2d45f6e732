"""Baseline controllers of cisopt, installed as ``cisopt.baselines``.

One interface (:class:`Controller`): no ESS (the paper's base case) and
frequency droop with Q-V support. TD3 without stability filter, Safe-TD3
with each projector and the clairvoyant MPC bound are to come (issue 5).
"""

from cisopt.baselines.base import Controller
from cisopt.baselines.simple import Droop, NoESS

__all__ = ["Controller", "Droop", "NoESS"]
