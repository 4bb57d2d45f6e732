"""One entry point for stability labels: eigenvalues, full GNC, band-limited GNC."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.gnc import gnc_band, gnc_full
from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability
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
    """

    method: str
    ops: FloatArray
    stable: BoolArray
    margin: FloatArray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    margin_unit: str = ""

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


def _label_eigen(ops: FloatArray, model: GridFollowingVSC) -> LabelResult:
    r = eigen_stability(ops, model=model)
    return LabelResult("eigen", ops, r.stable, r.margin, {"critical_hz": r.critical_hz}, "1/s")


def _label_gnc(ops: FloatArray, model: GridFollowingVSC) -> LabelResult:
    g = gnc_full(ops, model=model)
    extra = {"encirclements": g.encirclements, "open_loop_rhp": g.open_loop_rhp,
             "resolved": g.resolved.astype(int)}
    return LabelResult("gnc", ops, g.stable, g.margin, extra)


def _label_gnc_band(ops: FloatArray, model: GridFollowingVSC) -> LabelResult:
    g = gnc_band(ops, model=model)
    extra = {"encirclements": g.encirclements, "open_loop_rhp": g.open_loop_rhp}
    return LabelResult("gnc-band", ops, g.stable, g.margin, extra)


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
        **options: Options of the method (unknown ones raise).

    Example:
        >>> label([(171.5, 18.0, -8.7)], "gnc").stable.tolist()
        [False]
    """
    fn = LABEL_METHODS.get_or_raise(method, "method")
    ops = as_operating_points(ops)
    model = model if model is not None else GridFollowingVSC(params)
    try:
        return fn(ops, model, **options)
    except TypeError as exc:
        if options:
            raise InvalidParameterError(f"bad option for label method {method!r}: {exc}") from None
        raise
