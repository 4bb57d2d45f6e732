"""One entry point for stability labels: eigenvalues, full GNC, band-limited GNC.

The ``eigen`` method also labels by a :class:`~cisopt.model.uncertainty.StabilityRequirement`
(stable *with margin*: a decay rate and a damping ratio); the GNC methods judge only
encirclements of -1 and cannot express a decay-rate margin, so they refuse one.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.gnc import gnc_band, gnc_full
from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.model.uncertainty import StabilityRequirement, min_damping
from cisopt.model.vsc import GridFollowingVSC, as_operating_points
from cisopt.registry import Registry
from cisopt.types import BoolArray, FloatArray

__all__ = ["LABEL_METHODS", "LabelMethod", "LabelResult", "label"]


@dataclass(frozen=True)
class LabelResult:
    """Stability labels of a batch of operating points.

    Attributes:
        method: The label method used.
        ops: ``(n, 3)`` operating points (vd, id, iq).
        stable: Boolean labels.
        margin: Signed margin, positive on the stable side: ``-max Re(lambda)``
            in 1/s for ``eigen``; the signed distance of the eigenloci from -1
            for the GNC methods.
        extra: Method-specific columns (e.g. ``critical_hz``).
        margin_unit: Unit of ``margin`` for display (``"1/s"`` for ``eigen``).
        requirement: The requirement ``stable`` stands for (``eigen`` with
            ``requirement=``); ``None``: plain stability.
    """

    method: str
    ops: FloatArray
    stable: BoolArray
    margin: FloatArray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    margin_unit: str = ""
    requirement: StabilityRequirement | None = None

    def columns(self) -> dict[str, np.ndarray]:
        """Tidy columns ``vd, id, iq, stable, margin, *extra``."""
        cols: dict[str, np.ndarray] = {
            "vd": self.ops[:, 0],
            "id": self.ops[:, 1],
            "iq": self.ops[:, 2],
            "stable": self.stable.astype(int),
            "margin": self.margin,
        }
        cols.update(self.extra)
        return cols


#: A label method: validated ``(n, 3)`` points and a model -> labels.
LabelMethod = Callable[..., LabelResult]


def _label_eigen(ops: FloatArray, model: GridFollowingVSC, *,
                 requirement: StabilityRequirement | None = None,
                 damping: bool = False) -> LabelResult:
    """Eigenvalue labels; with ``requirement``, ``stable`` means the requirement holds.

    ``margin`` stays ``-max Re lambda`` (1/s) either way. ``damping=True`` (implied by
    ``requirement.zeta_min > 0``) adds the smallest damping ratio of an oscillatory
    pole (1 where none).
    """
    if requirement is not None and not isinstance(requirement, StabilityRequirement):
        raise InvalidParameterError(
            f"requirement must be a StabilityRequirement or None; got {requirement!r}")
    if not isinstance(damping, bool):
        raise InvalidParameterError(f"damping must be True or False; got {damping!r}")
    need = damping or (requirement is not None and requirement.zeta_min > 0.0)
    r = eigen_stability(ops, model=model, return_poles=need)
    extra: dict[str, np.ndarray] = {"critical_hz": r.critical_hz}
    zeta = None
    if need:
        zeta = min_damping(r.poles)
        extra["damping"] = zeta
    stable = r.stable if requirement is None else requirement.holds(r.margin, zeta)
    return LabelResult("eigen", ops, stable, r.margin, extra, "1/s", requirement)


def _label_gnc(ops: FloatArray, model: GridFollowingVSC) -> LabelResult:
    g = gnc_full(ops, model=model)
    extra = {"encirclements": g.encirclements, "open_loop_rhp": g.open_loop_rhp,
             "resolved": g.resolved.astype(int)}
    return LabelResult("gnc", ops, g.stable, g.margin, extra)


def _label_gnc_band(ops: FloatArray, model: GridFollowingVSC) -> LabelResult:
    g = gnc_band(ops, model=model)
    extra = {"encirclements": g.encirclements, "open_loop_rhp": g.open_loop_rhp}
    return LabelResult("gnc-band", ops, g.stable, g.margin, extra)


def _takes(fn: LabelMethod, option: str) -> bool:
    """``fn`` has a parameter named ``option`` (or takes ``**kwargs``)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True  # no signature to read: let the call decide
    return any(p.name == option or p.kind is p.VAR_KEYWORD for p in params)


def _adapt(name: str, obj: Any) -> LabelMethod:
    if not callable(obj):
        raise TypeError(f"a label method must be callable (ops, model, **options); got {obj!r}")
    return obj


#: Label methods by name (a :class:`~cisopt.registry.Registry`; entry-point group
#: ``cisopt.label_methods``). Each is ``fn(ops, model, **options) -> LabelResult``
#: on validated ``(n, 3)`` points; ``eigen`` is the ground truth. The learned
#: region adds ``dnn2`` (:mod:`cisopt.region`).
LABEL_METHODS: Registry[LabelMethod] = Registry("label method", "cisopt.label_methods",
                                                adapt=_adapt)
LABEL_METHODS.register("eigen", _label_eigen)
LABEL_METHODS.register("gnc", _label_gnc)
LABEL_METHODS.register("gnc-band", _label_gnc_band)
LABEL_METHODS.seal_builtins()


def label(
    ops: object,
    method: str = "eigen",
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
    **options: Any,
) -> LabelResult:
    """Label operating points as stable (1) or unstable (0).

    Args:
        ops: ``(n, 3)`` array of (vd, id, iq), or one point.
        method: A name of :data:`LABEL_METHODS`: ``"eigen"`` (closed-loop
            eigenvalues, the ground truth), ``"gnc"`` (full generalized
            Nyquist criterion), ``"gnc-band"`` (the paper's 1-100 Hz sweep),
            ``"dnn2"`` (the learned region, once :mod:`cisopt.region` is
            imported; options ``region``, ``tau``) or a plug-in's.
        params: System parameters.
        model: A prebuilt model (overrides ``params``).
        **options: Options of the method (unknown ones raise). ``eigen`` takes
            ``requirement`` (a :class:`~cisopt.model.uncertainty.StabilityRequirement`:
            ``stable`` then means stable with that margin) and ``damping`` (add the
            ``damping`` column); a method without a ``requirement`` option refuses
            one that demands a margin (a plain one, or ``None``, is dropped).

    Example:
        >>> label([(171.5, 18.0, -8.7)], "gnc").stable.tolist()
        [False]
        >>> label([(171.5, 13.1, -6.3)], "eigen",
        ...       requirement=StabilityRequirement(sigma=1.0)).stable.tolist()
        [False]
    """
    fn = LABEL_METHODS.get_or_raise(method, "method")
    if "requirement" in options and not _takes(fn, "requirement"):
        req = options.pop("requirement")
        if req is not None and not (isinstance(req, StabilityRequirement) and req.plain):
            raise InvalidParameterError(
                f"label method {method!r} cannot express a stability requirement (a decay-rate "
                f"margin or a damping ratio); use method 'eigen'; got {req!r}")
    ops = as_operating_points(ops)
    model = model if model is not None else GridFollowingVSC(params)
    try:
        return fn(ops, model, **options)
    except TypeError as exc:
        if options:
            raise InvalidParameterError(f"bad option for label method {method!r}: {exc}") from None
        raise
