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
