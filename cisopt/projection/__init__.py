"""Projection into the admissible set A(t) = A_stab(t) ∩ A_op(t): one interface, six methods."""

from cisopt.projection.base import (
    Bounds,
    Guarantee,
    HookResult,
    OperatingLimits,
    ProjectionResult,
    Projector,
    Status,
)
from cisopt.projection.registry import PROJECTORS, make_projector, register_projector

__all__ = [
    "Bounds",
    "Guarantee",
    "HookResult",
    "OperatingLimits",
    "PROJECTORS",
    "ProjectionResult",
    "Projector",
    "Status",
    "make_projector",
    "register_projector",
]
