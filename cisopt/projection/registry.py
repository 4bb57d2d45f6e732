"""Projectors by name.

``make_projector("bisection" | "nlp" | "qp" | "limits" | "oracle" | "none")``.
"""

from __future__ import annotations

from typing import Any

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.projection.base import Projector

__all__ = ["PROJECTORS", "make_projector", "register_projector"]


def _registry() -> dict[str, type[Projector]]:
    from cisopt.projection.bisection import BisectionProjector
    from cisopt.projection.nlp import NLPProjector
    from cisopt.projection.oracle import OracleProjector
    from cisopt.projection.qp import QPProjector
    from cisopt.projection.simple import LimitsProjector, NoFilter

    return {c.name: c for c in (BisectionProjector, NLPProjector, QPProjector,
                                 LimitsProjector, OracleProjector, NoFilter)}


_EXTRA: dict[str, type[Projector]] = {}

#: Names of the built-in projectors, in the order the benchmark reports them.
PROJECTORS = ("bisection", "nlp", "qp", "limits", "oracle", "none")


def register_projector(cls: type[Projector]) -> type[Projector]:
    """Register a user projector class under ``cls.name`` (usable as a decorator)."""
    _EXTRA[cls.name] = cls
    return cls


def make_projector(name: str, **options: Any) -> Projector:
    """Build a projector by name; unknown names suggest the nearest.

    Example:
        >>> make_projector("bisection").name
        'bisection'
    """
    reg = {**_registry(), **_EXTRA}
    key = name.lower()
    if key not in reg:
        raise InvalidParameterError(
            f"unknown projector {name!r}{did_you_mean(key, reg)}; choose one of {', '.join(reg)}"
        )
    try:
        return reg[key](**options)
    except TypeError as exc:
        raise InvalidParameterError(f"bad option for projector {key!r}: {exc}") from None
