"""Projectors by name: :data:`PROJECTORS` and :func:`make_projector`.

``make_projector("bisection" | "nlp" | "qp" | "limits" | "oracle" | "none")``,
or the name of a projector registered with :func:`register_projector` or
installed by another package through the entry-point group
``cisopt.projectors`` (:mod:`cisopt.registry`). The CLI's ``--method``
choices, ``cisopt bench projection`` and the benchmark read this registry.
"""

from __future__ import annotations

from typing import Any

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import Projector
from cisopt.region import load_default_region
from cisopt.registry import Registry

__all__ = ["PROJECTORS", "make_projector", "register_projector"]


def _adapt(name: str, obj: Any) -> type[Projector]:
    if not (isinstance(obj, type) and issubclass(obj, Projector)):
        raise TypeError(f"a projector must be a subclass of cisopt.projection.Projector; "
                        f"got {obj!r}")
    return obj


#: Projector classes by name, built-ins in the order the benchmark reports them.
PROJECTORS: Registry[type[Projector]] = Registry("projector", "cisopt.projectors",
                                                 adapt=_adapt)


def register_projector(cls: type[Projector]) -> type[Projector]:
    """Register a user projector class under ``cls.name`` (usable as a decorator)."""
    PROJECTORS.register(cls.name, cls, replace=True)
    return cls


def make_projector(name: str, **options: Any) -> Projector:
    """Build a projector by name, its fallback chain composed; unknown names suggest the nearest.

    Unless ``options`` give a ``fallback`` (a projector, or ``None`` for
    none), the class's :attr:`~cisopt.projection.Projector.fallback_method`
    (the paper's bisection for the solver-based methods) is built on the same
    region, limits and tau and composed as the first fallback stage.

    Example:
        >>> make_projector("bisection").name
        'bisection'
        >>> make_projector("nlp").fallback.name
        'bisection'
    """
    cls = PROJECTORS.get_or_raise(name, "projector")
    key = str(name).lower()
    if options.get("region") is None:
        options["region"] = load_default_region()
    if "fallback" not in options and cls.fallback_method and cls.fallback_method != key:
        shared = {k: options[k] for k in ("region", "limits", "tau") if k in options}
        options["fallback"] = make_projector(cls.fallback_method, fallback=None, **shared)
    try:
        return cls(**options)
    except TypeError as exc:
        raise InvalidParameterError(f"bad option for projector {key!r}: {exc}") from None
