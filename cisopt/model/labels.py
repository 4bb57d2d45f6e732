"""One entry point for stability labels: eigenvalues, full GNC, band-limited GNC."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.model.gnc import gnc_band, gnc_full
from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.model.vsc import GridFollowingVSC, as_operating_points
from cisopt.types import BoolArray, FloatArray

__all__ = ["LABEL_METHODS", "LabelResult", "label"]

#: Label methods by name; ``eigen`` is the ground truth.
LABEL_METHODS = ("eigen", "gnc", "gnc-band")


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
    """

    method: str
    ops: FloatArray
    stable: BoolArray
    margin: FloatArray
    extra: dict[str, np.ndarray] = field(default_factory=dict)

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


def label(
    ops: object,
    method: str = "eigen",
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
) -> LabelResult:
    """Label operating points as stable (1) or unstable (0).

    Args:
        ops: ``(n, 3)`` array of (vd, id, iq), or one point.
        method: ``"eigen"`` (closed-loop eigenvalues, the ground truth),
            ``"gnc"`` (full generalized Nyquist criterion) or ``"gnc-band"``
            (the paper's 1-100 Hz sweep).
        params: System parameters.
        model: A prebuilt model (overrides ``params``).

    Example:
        >>> label([(171.5, 18.0, -8.7)], "gnc").stable.tolist()
        [False]
    """
    if method not in LABEL_METHODS:
        raise InvalidParameterError(
            f"method must be one of {', '.join(LABEL_METHODS)}; got {method!r}"
            + did_you_mean(method, LABEL_METHODS)
        )
    ops = as_operating_points(ops)
    model = model if model is not None else GridFollowingVSC(params)
    if method == "eigen":
        r = eigen_stability(ops, model=model)
        return LabelResult(
            method, ops, r.stable, r.margin, {"critical_hz": r.critical_hz}
        )
    g = gnc_full(ops, model=model) if method == "gnc" else gnc_band(ops, model=model)
    extra = {"encirclements": g.encirclements, "open_loop_rhp": g.open_loop_rhp}
    if method == "gnc":
        extra["resolved"] = g.resolved.astype(int)
    return LabelResult(method, ops, g.stable, g.margin, extra)
