"""Baseline controllers of cisopt, installed as ``cisopt.baselines``.

No ESS, droop, TD3 without stability filter and the clairvoyant MPC bound
(issue 5) will live here; today the package holds no controller.
"""
