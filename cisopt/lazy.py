"""Lazy attributes of a package (PEP 562): heavy submodules imported on first use.

A layer's package is its public API, but some of its parts import torch or
stable-baselines3. :func:`lazy_attributes` gives the package a module-level
``__getattr__`` and ``__dir__`` that import the submodule holding a name the
first time the name is read, so that ``from cisopt.agents import Policy``
(numpy only) does not pay for ``SafeTD3`` (torch).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_attributes"]


def lazy_attributes(package: str, names: Mapping[str, str], public: Iterable[str],
                    namespace: dict[str, Any]) -> tuple[Callable[[str], Any],
                                                        Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``; ``names`` maps a name to its submodule.

    A name read once is stored in ``namespace`` (the package's ``globals()``),
    so the import happens once.
    """
    listed = sorted(public)

    def __getattr__(name: str) -> Any:
        sub = names.get(name)
        if sub is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{sub}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return listed

    return __getattr__, __dir__
