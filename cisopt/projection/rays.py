r"""Ray searches on DNN2: the margin along a ray, and a bracketing root finder.

A ray from a tentative point ``u`` in the (id, iq) plane at the measured vd is
``p(r) = u + r d`` (``|d| = 1``). Along it the first affine layer of DNN2 is
affine in ``r``, ``W0 x(p) + b0 = a + r B``, with ``a`` the pre-activation at
``u`` and ``B = W0_i d`` computed once per ray (:class:`RayNet` folds the
input standardization into the first layer). One evaluation at ``r`` then
costs the hidden layers only.

The admissible part of a ray is where the margin is ``>= 0`` *and* the point
lies in the target bounds (A_op shrunk by the output margin, intersected with
the region's domain box). The bounds are convex, so along a ray they are an
interval ``[t_in, t_out]`` (:func:`interval`, closed form), and the search
works on one *score*: the margin inside the interval, ``KAPPA`` times the
(negative) distance to it outside - no network evaluation there.

:func:`root` finds the entry radius in a bracket ``[lo, hi]`` with
``score(lo) < 0 <= score(hi)`` by the Illinois method (regula falsi whose
retained end's value is halved when the same end is kept twice), with every
trial point kept at least ``0.4 eps`` from both ends (so that once the
estimate is good the next evaluation lands on the other side of the root and
closes the bracket) and a bisection step when the bracket fails to halve in
three evaluations (a bisection step counts as halving it). ``halving=True``
makes every step a bisection: the paper's radius halving, for reproduction
and tests. :func:`roots` is the same method for many rays in lockstep (one
batched network evaluation per step), equal to :func:`root` ray by ray up to
the rounding of the batched matrix products.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["FEAS_TOL", "KAPPA", "RayNet", "interval", "intervals", "nearest_in_bounds",
           "root", "roots"]

#: A point counts as admissible in a ray search when its score is at least
#: this (logit units): the folded first layer's arithmetic differs from
#: :meth:`~cisopt.region.StabilityRegion.margin` in the last bits, and the
#: final check of every output uses the latter.
FEAS_TOL = 1e-10
#: Slope (logit units per A) of the score outside the bounds interval.
KAPPA = 10.0


class RayNet:
    """DNN2 with its first layer folded (input standardization included), for rays.

    Args:
        region: A :class:`~cisopt.region.StabilityRegion` (tanh hidden layers).
        offset: Subtracted from the logit: ``logit tau`` plus the output margin
            for a target-set search.
    """

    def __init__(self, region, offset: float) -> None:
        (W0T, b0), *rest = region.folded_layers()  # W0T: (3, H)
        self.w_vd = np.ascontiguousarray(W0T[0])
        self.w_id = np.ascontiguousarray(W0T[1])
        self.w_iq = np.ascontiguousarray(W0T[2])
        self.W_i = np.ascontiguousarray(W0T[1:3])  # (2, H)
        self.b0 = b0
        self.hidden = rest[:-1]
        WT, b = rest[-1]
        self.w_out = np.ascontiguousarray(WT[:, 0])
        self.b_out = float(b[0]) - float(offset)
        dom = np.asarray(region.domain, dtype=float)
        self.vd_lo, self.vd_hi = float(dom[0, 0]), float(dom[0, 1])
        self.dom = (float(dom[1, 0]), float(dom[1, 1]), float(dom[2, 0]), float(dom[2, 1]))

    # ------------------------------------------------------------ one ray
    def const(self, vd: float) -> np.ndarray:
        """The vd part of the first layer, ``(H,)`` (one per measured vd)."""
        return vd * self.w_vd + self.b0

    def pre(self, c: np.ndarray, x0: float, x1: float) -> np.ndarray:
        """First-layer pre-activation at the current ``(x0, x1)`` given :meth:`const`."""
        return c + x0 * self.w_id + x1 * self.w_iq

    def at(self, a: np.ndarray) -> float:
        """Margin at the point of first-layer pre-activation ``a`` (``(H,)``)."""
        h = np.tanh(a)
        for WT, b in self.hidden:
            h = np.tanh(h @ WT + b)
        return float(h @ self.w_out) + self.b_out

    def value(self, a: np.ndarray, B: np.ndarray, r: float) -> float:
        """Margin at ``r`` along the ray ``(a, B)`` (``(H,)`` each)."""
        h = np.tanh(a + r * B)
        for WT, b in self.hidden:
            h = np.tanh(h @ WT + b)
        return float(h @ self.w_out) + self.b_out

    def grad(self, a: np.ndarray) -> tuple[float, float, float]:
        """Margin and its gradient ``(d/d id, d/d iq)`` at the point of pre-activation ``a``."""
        hs = [np.tanh(a)]
        for WT, b in self.hidden:
            hs.append(np.tanh(hs[-1] @ WT + b))
        h = hs[-1]
        g = self.w_out * (1.0 - h * h)
        for (WT, _), hp in zip(reversed(self.hidden), reversed(hs[:-1]), strict=True):
            g = (WT @ g) * (1.0 - hp * hp)
        return float(h @ self.w_out) + self.b_out, float(g @ self.w_id), float(g @ self.w_iq)

    # ---------------------------------------------------------- many rays
    def at_many(self, a: np.ndarray) -> np.ndarray:
        """:meth:`at` of points ``a`` (..., H): margins of shape ``a.shape[:-1]``."""
        h = np.tanh(a)
        for WT, b in self.hidden:
            h = np.tanh(h @ WT + b)
        return h @ self.w_out + self.b_out

    def values(self, a: np.ndarray, B: np.ndarray, r: np.ndarray) -> np.ndarray:
        """:meth:`value` of ``m`` rays: ``a``, ``B`` (m, H), ``r`` (m,)."""
        h = np.tanh(a + r[:, None] * B)
        for WT, b in self.hidden:
            h = np.tanh(h @ WT + b)
        return h @ self.w_out + self.b_out

    def grads(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`grad` of ``m`` points: margin (m,) and gradient (m, 2)."""
        hs = [np.tanh(a)]
        for WT, b in self.hidden:
            hs.append(np.tanh(hs[-1] @ WT + b))
        h = hs[-1]
        g = self.w_out * (1.0 - h * h)
        for (WT, _), hp in zip(reversed(self.hidden), reversed(hs[:-1]), strict=True):
            g = (g @ WT.T) * (1.0 - hp * hp)
        return h @ self.w_out + self.b_out, g @ self.W_i.T


def interval(u0: float, u1: float, d0: float, d1: float, box: tuple[float, float, float, float],
             R: float) -> tuple[float, float]:
    """``[t_in, t_out]`` of the ray ``u + t d`` in ``box`` (lo0, hi0, lo1, hi1) and ``|p| <= R``.

    Empty when ``t_in > t_out``.
    """
    t_in, t_out = -math.inf, math.inf
    for u, d, lo, hi in ((u0, d0, box[0], box[1]), (u1, d1, box[2], box[3])):
        if d == 0.0:
            if not lo <= u <= hi:
                return math.inf, -math.inf
            continue
        t1, t2 = (lo - u) / d, (hi - u) / d
        if t1 > t2:
            t1, t2 = t2, t1
        t_in, t_out = max(t_in, t1), min(t_out, t2)
    ud = u0 * d0 + u1 * d1
    disc = ud * ud - (u0 * u0 + u1 * u1) + R * R
    if disc < 0.0:
        return math.inf, -math.inf
    q = math.sqrt(disc)
    return max(t_in, -ud - q), min(t_out, -ud + q)


def intervals(u: np.ndarray, d: np.ndarray, box: np.ndarray, R: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interval` of ``m`` rays: ``u``, ``d`` (m, 2), ``box`` (m, 4)."""
    m = u.shape[0]
    t_in = np.full(m, -np.inf)
    t_out = np.full(m, np.inf)
    empty = np.zeros(m, dtype=bool)
    for k in range(2):
        dk, uk, lo, hi = d[:, k], u[:, k], box[:, 2 * k], box[:, 2 * k + 1]
        zero = dk == 0.0
        empty |= zero & ~((lo <= uk) & (uk <= hi))
        safe = np.where(zero, 1.0, dk)
        t1, t2 = (lo - uk) / safe, (hi - uk) / safe
        t_in = np.where(zero, t_in, np.maximum(t_in, np.minimum(t1, t2)))
        t_out = np.where(zero, t_out, np.minimum(t_out, np.maximum(t1, t2)))
    ud = u[:, 0] * d[:, 0] + u[:, 1] * d[:, 1]
    disc = ud * ud - (u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1]) + R * R
    q = np.sqrt(np.maximum(disc, 0.0))
    empty |= disc < 0.0
    t_in = np.where(empty, np.inf, np.maximum(t_in, -ud - q))
    t_out = np.where(empty, -np.inf, np.minimum(t_out, -ud + q))
    return t_in, t_out


def nearest_in_bounds(u0: float, u1: float, box: tuple[float, float, float, float],
                      R: float) -> tuple[float, float]:
    """The point of ``box ∩ {|p| <= R}`` nearest ``u`` (the box holds the origin).

    The box's clip if it lies in the disc; otherwise the optimum lies on the
    circle: the radial point if it is in the box, else the nearest of the
    circle's intersections with the box edges.
    """
    c0, c1 = min(max(u0, box[0]), box[1]), min(max(u1, box[2]), box[3])
    if c0 * c0 + c1 * c1 <= R * R:
        return c0, c1
    nu = math.sqrt(u0 * u0 + u1 * u1)
    r0, r1 = R * u0 / nu, R * u1 / nu
    if box[0] <= r0 <= box[1] and box[2] <= r1 <= box[3]:
        return r0, r1
    best, out = math.inf, (0.0, 0.0)
    for k, edge in ((0, box[0]), (0, box[1]), (1, box[2]), (1, box[3])):
        if abs(edge) > R:
            continue
        h = math.sqrt(R * R - edge * edge)
        for other in (-h, h):
            q0, q1 = (edge, other) if k == 0 else (other, edge)
            if not (box[0] <= q0 <= box[1] and box[2] <= q1 <= box[3]):
                continue
            dist = (q0 - u0) ** 2 + (q1 - u1) ** 2
            if dist < best:
                best, out = dist, (q0, q1)
    return out


def outside_score(r: float, t_in: float, t_out: float) -> float:
    """The score of a point outside the bounds interval (``KAPPA`` times minus its distance)."""
    return KAPPA * min(r - t_in, t_out - r)


def _trial(lo: float, hi: float, flo: float, fhi: float, eps: float, bisect: bool) -> float:
    w = hi - lo
    if bisect or not (math.isfinite(flo) and fhi > flo):
        return lo + 0.5 * w
    r = lo - flo * w / (fhi - flo)
    d = min(0.4 * eps, 0.25 * w)
    return min(max(r, lo + d), hi - d)


def root(f: Callable[[float], tuple[float, bool]], lo: float, hi: float, flo: float,
         fhi: float, *, eps: float, max_iter: int, halving: bool = False,
         entry: float = -math.inf) -> tuple[float, bool, int, int]:
    """Entry radius of one ray: ``f(r) -> (score, evaluated)`` with ``f(lo) < 0 <= f(hi)``.

    ``entry`` is where the ray enters the bounds (``t_in``): the score jumps
    there, so when it lies inside the bracket it is tried first - if the margin
    is positive there the ray's admissible part begins at the bounds, else the
    search goes on where the score is the (smooth) margin.

    Returns ``(hi, moved, network evaluations, iterations)``: the admissible end
    of the final bracket (width ``< eps`` unless ``max_iter`` ran out) and
    whether it moved from the given ``hi``.
    """
    moved, n_ev, n_it, kept, stall = False, 0, 0, 0, 0
    if lo < entry < hi and hi - lo >= eps:
        s, ev = f(entry)
        n_ev, n_it = n_ev + ev, 1
        if s >= FEAS_TOL:
            return entry, True, n_ev, n_it
        lo, flo = entry, s
    w0 = hi - lo
    while hi - lo >= eps and n_it < max_iter:
        bis = halving or stall >= 3 or not (math.isfinite(flo) and fhi > flo)
        r = _trial(lo, hi, flo, fhi, eps, bis)
        s, ev = f(r)
        n_ev += ev
        n_it += 1
        if s >= FEAS_TOL:
            hi, moved = r, True
            fhi = s
            kept = kept + 1 if kept > 0 else 1
            if kept >= 2:
                flo *= 0.5
        else:
            lo, flo = r, s
            kept = kept - 1 if kept < 0 else -1
            if kept <= -2:
                fhi *= 0.5
        # a bisection step halves the bracket by construction (not tested in floats,
        # where the halves of a width can round either way)
        if not bis and hi - lo > 0.5 * w0:
            stall += 1
        else:
            stall, w0 = 0, hi - lo
    return hi, moved, n_ev, n_it


def roots(f: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
          lo: np.ndarray, hi: np.ndarray, flo: np.ndarray, fhi: np.ndarray, *, eps: float,
          max_iter: int, halving: bool = False, entry: np.ndarray | None = None,
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`root` of ``m`` rays in lockstep; ``f(idx, r)`` scores the rays ``idx``."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    flo, fhi = np.array(flo, dtype=float), np.array(fhi, dtype=float)
    m = lo.size
    moved = np.zeros(m, dtype=bool)
    n_ev = np.zeros(m, dtype=int)
    n_it = np.zeros(m, dtype=int)
    kept = np.zeros(m, dtype=int)
    stall = np.zeros(m, dtype=int)
    act = np.flatnonzero(hi - lo >= eps)
    if entry is not None:
        e = act[(lo[act] < entry[act]) & (entry[act] < hi[act])]
        if e.size:
            s, ev = f(e, entry[e])
            n_ev[e] += ev
            n_it[e] = 1
            ok = s >= FEAS_TOL
            hi[e[ok]], moved[e[ok]] = entry[e[ok]], True
            lo[e[~ok]], flo[e[~ok]] = entry[e[~ok]], s[~ok]
            act = np.setdiff1d(act, e[ok], assume_unique=True)
    w0 = hi - lo
    while act.size:
        la, ha, fla, fha = lo[act], hi[act], flo[act], fhi[act]
        w = ha - la
        bis = halving | (stall[act] >= 3) | ~(np.isfinite(fla) & (fha > fla))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            rf = la - fla * w / (fha - fla)
        d = np.minimum(0.4 * eps, 0.25 * w)
        r = np.where(bis, la + 0.5 * w, np.minimum(np.maximum(rf, la + d), ha - d))
        s, ev = f(act, r)
        n_ev[act] += ev
        n_it[act] += 1
        ok = s >= FEAS_TOL
        up, dn = act[ok], act[~ok]
        hi[up], fhi[up], moved[up] = r[ok], s[ok], True
        kept[up] = np.where(kept[up] > 0, kept[up] + 1, 1)
        flo[up] = np.where(kept[up] >= 2, 0.5 * flo[up], flo[up])
        lo[dn], flo[dn] = r[~ok], s[~ok]
        kept[dn] = np.where(kept[dn] < 0, kept[dn] - 1, -1)
        fhi[dn] = np.where(kept[dn] <= -2, 0.5 * fhi[dn], fhi[dn])
        wn = hi[act] - lo[act]
        slow = ~bis & (wn > 0.5 * w0[act])
        stall[act] = np.where(slow, stall[act] + 1, 0)
        w0[act] = np.where(slow, w0[act], wn)
        act = act[(wn >= eps) & (n_it[act] < max_iter)]
    return hi, moved, n_ev, n_it
