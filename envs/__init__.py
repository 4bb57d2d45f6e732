"""Gymnasium environments of cisopt, installed as ``cisopt.envs``.

The frequency-regulation environment ``cisopt/ESSFrequency-v0`` (issue 5)
will live here; today the package holds no environment.
"""
