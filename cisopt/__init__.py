"""cisopt: converter-grid interaction stability safety filters for ESS frequency support.

Reproduces and extends CIS-DRL (Liu, Zhang, Li, Blaabjerg, Xu): a grid-following
ESS converter supports grid frequency while every action is kept inside the
converter-grid interaction stability region.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cisopt")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]


def _register_envs() -> None:
    """Register ``cisopt/ESSFrequency-v0`` with gymnasium (entry point imported lazily)."""
    try:
        import gymnasium as gym
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "cisopt/ESSFrequency-v0" not in gym.registry:
        gym.register(id="cisopt/ESSFrequency-v0",
                     entry_point="cisopt.envs.ess_frequency:ESSFrequencyEnv")


_register_envs()
