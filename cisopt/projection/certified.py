"""`certified`: the nearest point of the *certified* stability region, and a gate for any projector.

The certificate (:class:`~cisopt.region.Certificate`, ``cisopt certify``)
proves, cell by cell, that every point of a certified-stable box of
operating points has every closed-loop pole at ``Re lambda < -sigma``. At
the measured ``vd`` those cells are a union of rectangles in ``(id, iq)``,
and A_op is a box and a disc, so the nearest admissible point is exact:
for each rectangle ``R`` (intersected with the box), the projection onto
``R ∩ disc`` is the clip onto ``R`` when that lies in the disc, else the
point of the circle nearest the tentative current if it lies in ``R``, else
the nearest intersection of the circle with an edge of ``R`` (the disc
constraint is active, and on an arc the distance is smallest at the radial
point or an end). The nearest over the rectangles wins.

Admission is by the proof only: a point is certified when it lies in a
closed certified-stable cell. Moved points land :data:`CURRENT_MARGIN`
inside their rectangle, so that the float round trip ``P = vd id``,
``id = P / vd`` cannot carry them out. Points of no certified cell (unknown
volume, or beyond the certificate's domain) are never admitted, whatever
DNN2 says: 0 truly unstable executed points by construction, at the price
of the unknown volume.

:class:`CertifiedGate` puts the certificate behind another projector (the
registered ``bisection+gate``, ``nlp+gate``, ``qp+gate``): the inner
projector searches, its output is executed only if it is certified, else
the nearest certified point is (status ``FALLBACK``, with the reason).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model import vertex_offsets
from cisopt.projection.base import (
    CURRENT_MARGIN,
    Bounds,
    Guarantee,
    HookResult,
    Projector,
)
from cisopt.region import Certificate, load_default_certificate

_CORNERS = vertex_offsets(3)

__all__ = ["CertifiedProjector", "CertifiedGate", "nearest_in_rectangles", "gated",
           "GatedBisection", "GatedNlp", "GatedQp"]


def nearest_in_rectangles(x: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          r: float) -> tuple[np.ndarray | None, float]:
    """Nearest point to ``x`` (2,) of the union of ``[lo_j, hi_j] ∩ {|y| <= r}``.

    Returns ``(point, distance)``; ``(None, inf)`` when the union is empty.
    """
    if lo.shape[0] == 0:
        return None, np.inf
    y = np.clip(x, lo, hi)
    d = np.hypot(*(y - x).T)
    inside = np.hypot(*y.T) <= r
    best, best_d = None, np.inf
    if inside.any():
        k = int(np.argmin(np.where(inside, d, np.inf)))
        best, best_d = y[k], float(d[k])
    # rectangles whose clip leaves the disc: the disc is active there
    todo = np.flatnonzero(~inside & (d < best_d))
    if todo.size:
        a, b = lo[todo], hi[todo]
        nx = float(np.hypot(*x))
        cands = []
        if nx > 0:
            rad = x * (r / nx)
            ok = np.all((a <= rad) & (rad <= b), axis=1)
            cands.append(np.where(ok[:, None], rad, np.nan))
        for axis in (0, 1):  # circle meets the lines x_axis = a or b
            other = 1 - axis
            for c in (a[:, axis], b[:, axis]):
                s2 = r * r - c * c
                s = np.sqrt(np.where(s2 >= 0, s2, np.nan))
                for sign in (1.0, -1.0):
                    pt = np.empty((todo.size, 2))
                    pt[:, axis] = c
                    pt[:, other] = sign * s
                    ok = (pt[:, other] >= a[:, other]) & (pt[:, other] <= b[:, other])
                    cands.append(np.where(ok[:, None], pt, np.nan))
        C = np.stack(cands, axis=1).reshape(-1, 2)
        dc = np.hypot(*(C - x).T)
        if np.isfinite(dc).any():
            k = int(np.nanargmin(dc))
            if dc[k] < best_d:
                best, best_d = C[k], float(dc[k])
    return (None if best is None else np.asarray(best, float)), best_d


class _CertifiedMixin:
    """Admission and nearest point by a :class:`~cisopt.region.Certificate`."""

    certificate: Certificate
    limits: Any
    region: Any
    name: str

    def _init_certificate(self, certificate: Certificate | None, region_params: Any) -> None:
        cert = certificate if certificate is not None else load_default_certificate(
            region_params)
        if not isinstance(cert, Certificate):
            raise InvalidParameterError(
                f"certificate must be a cisopt.region.Certificate; got {type(cert).__name__}")
        self.certificate = cert

    def _region_changed(self) -> None:
        """A certificate holds for one system: a region for other parameters is refused."""
        if self.region.params != self.certificate.params:
            raise InvalidParameterError(
                f"the {self.name} filter's certificate holds for one system; a region for "
                "other parameters (another grid) needs its own certificate")

    #: Half-width (V and A) of the small box whose corners :meth:`stability_margin` checks.
    stencil: float = 2e-4

    def stability_margin(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Signed margin (A) of the certified union, ``>= 0`` where it admits.

        ``stencil`` (2e-4) when the point and the 8 corners of the box
        ``stencil`` (V, A) around it lie in certified cells - no gap of the
        union is that narrow, cells being at least the minimum width -; 0 when
        only the point does (on a cell face, say); minus the distance (A) to
        the nearest certified rectangle at this vd when it lies outside. The
        safety filter's guard asks this of the predicted post-action point.
        """
        vd = np.atleast_1d(np.asarray(vd, float))
        i = np.atleast_2d(np.asarray(i, float))
        n = i.shape[0]
        pts = np.column_stack([vd, i])
        inside = self.certificate.contains(pts)
        out = np.zeros(n)
        s = self.stencil
        if inside.any():
            sel = np.flatnonzero(inside)
            corners = (pts[sel, None, :] + s * _CORNERS[None]).reshape(-1, 3)
            deep = self.certificate.contains(corners).reshape(sel.size, 8).all(axis=1)
            out[sel[deep]] = s
        for k in np.flatnonzero(~inside):
            lo, hi = self.certificate.rectangles(vd[k])
            out[k] = (-float(np.hypot(*(np.clip(i[k], lo, hi) - i[k]).T).min())
                      if lo.shape[0] else -np.inf)
        return out

    def stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Whether the point lies in a closed certified-stable cell (the proof)."""
        vd = np.atleast_1d(np.asarray(vd, float))
        i = np.atleast_2d(np.asarray(i, float))
        return self.certificate.contains(np.column_stack([vd, i]))

    def target_stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """A moved point: certified (it lies ``CURRENT_MARGIN`` inside by construction)."""
        return self.stable(vd, i)

    def _nearest(self, x: np.ndarray, bk: Bounds) -> tuple[np.ndarray | None, int]:
        # the certified boxes CURRENT_MARGIN inside, then the (margin-shrunk) A_op box
        lo, hi = self.certificate.rectangles(bk.vd[0], CURRENT_MARGIN)
        blo = np.array([bk.id_lo[0], -bk.iq_max[0]])
        bhi = np.array([bk.id_hi[0], bk.iq_max[0]])
        lo = np.maximum(lo, blo)
        hi = np.minimum(hi, bhi)
        keep = (hi[:, 0] >= lo[:, 0]) & (hi[:, 1] >= lo[:, 1])
        if not keep.all():
            lo, hi = lo[keep], hi[keep]
        p, _ = nearest_in_rectangles(x, lo, hi, bk.i_max)
        return p, int(keep.size)


class CertifiedProjector(_CertifiedMixin, Projector):
    """Nearest point of A_op inside the certified-stable cells at the measured vd.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`
            (the region's parameters choose the shipped certificate; its DNN2
            is not used).
        certificate: The certificate (default: the one shipped for the
            region's system, :func:`~cisopt.region.load_default_certificate`).

    Example:
        >>> r = CertifiedProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name, bool(r.distance[0] > 0)
        ('PROJECTED', True)
    """

    name = "certified"
    guarantee = Guarantee.CERTIFIED
    fallback_method = None

    def __init__(self, *args: Any, certificate: Certificate | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._init_certificate(certificate, self.region.params)

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.zeros(n, dtype=int)
        reason = [""] * n
        for k in range(n):
            p, nrect = self._nearest(i_u[k], b[k])
            evals[k] = nrect
            if p is None:
                ok[k], reason[k] = False, "certified: no certified cell in A_op at this vd"
            else:
                out[k] = p
        return HookResult(out, ok, evals, np.zeros(n, dtype=int), reason)


class CertifiedGate(_CertifiedMixin, Projector):
    """A certified final gate behind another projector.

    The inner projector moves the tentative point; its output is executed if
    it lies in a certified-stable cell (and A_op), else the nearest certified
    point is (status ``FALLBACK``; the reason names the gate). A tentative
    point that is already certified is executed unchanged.

    Args:
        inner: The projector that searches (an instance).
        certificate: As for :class:`CertifiedProjector`.
        region, limits, tau: Default to the inner projector's.
    """

    name = "gate"
    guarantee = Guarantee.CERTIFIED
    fallback_method = None

    def __init__(self, inner: Projector | None = None, *args: Any,
                 certificate: Certificate | None = None, **kwargs: Any) -> None:
        if not isinstance(inner, Projector):
            raise InvalidParameterError(
                f"inner must be a Projector instance; got {type(inner).__name__}")
        kwargs.setdefault("region", inner.region)
        kwargs.setdefault("limits", inner.limits)
        kwargs.setdefault("tau", inner.tau)
        super().__init__(*args, **kwargs)
        self.inner = inner
        self._init_certificate(certificate, self.region.params)

    def use_region(self, region: Any) -> None:
        """Follow the inner projector's region (the certificate must still hold)."""
        self.inner.use_region(region)
        super().use_region(region)

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        try:
            h = self.inner._project(i_u, b)
            out, ok = np.array(h.i, float), np.array(h.ok, bool)
            evals = np.asarray(h.evals, int).copy()
            iters = np.asarray(h.iterations, int).copy()
            reason = list(h.reason) if h.reason else [""] * n
        except Exception as exc:  # the inner solver raised: the gate decides alone
            out, ok = i_u.copy(), np.zeros(n, dtype=bool)
            evals, iters = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
            reason = [f"{self.inner.name}: {type(exc).__name__}: {exc}"] * n
        good = ok & np.all(np.isfinite(out), axis=1)
        if good.any():
            sel = np.flatnonzero(good)
            good[sel] = b[sel].contains(out[sel]) & self.stable(b.vd[sel], out[sel])
        fell = np.zeros(n, dtype=bool)
        for k in np.flatnonzero(~good):
            p, nrect = self._nearest(i_u[k], b[k])
            evals[k] += nrect
            why = f"certified gate: the {self.inner.name} output is not in a certified cell"
            if p is None:
                ok[k] = False
                reason[k] = why + "; no certified cell in A_op at this vd"
            else:
                out[k], ok[k], fell[k] = p, True, True
                reason[k] = why + "; the nearest certified point is executed"
        return HookResult(out, ok, evals, iters, reason, fallback=fell)


def gated(inner_name: str) -> type[CertifiedGate]:
    """The registrable class ``<inner_name>+gate``: ``inner_name`` behind the certified gate."""
    from cisopt.projection.registry import make_projector

    class _Gated(CertifiedGate):
        name = f"{inner_name}+gate"
        __doc__ = f"The {inner_name} projector behind the certified gate."

        def __init__(self, *args: Any, certificate: Certificate | None = None,
                     **kwargs: Any) -> None:
            shared = {k: kwargs[k] for k in ("region", "limits", "tau") if k in kwargs}
            inner = make_projector(inner_name, **shared)
            super().__init__(inner, *args, certificate=certificate, **kwargs)

    _Gated.__name__ = _Gated.__qualname__ = f"Gated{inner_name.capitalize()}"
    return _Gated


#: The gate behind each DNN2 projector, registered as ``<name>+gate``.
GatedBisection = gated("bisection")
GatedNlp = gated("nlp")
GatedQp = gated("qp")
