"""Data shipped with cisopt: the default stability region model."""
