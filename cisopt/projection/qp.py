r"""`qp`: the projection by sequential quadratic programming, OSQP solving each QP.

The problem is the projection of one tentative current ``i_u`` onto the target
set at the measured vd,

.. math::

    \min_i \|i - i_u\|^2 \ \text{s.t.}\ g(i) \ge 0,\ i_{d,lo} \le i_d \le i_{d,hi},\
    |i_q| \le i_{q,max},\ \|i\| \le i_{max}

with ``g`` the DNN2 margin (logit - logit tau - ``LOGIT_MARGIN``) and the box
and disc shrunk by ``CURRENT_MARGIN`` (and intersected with DNN2's domain box).
``g`` is not convex: on the non-convex presets (dc-link, pq, pq-lcl) the
unstable set bites into the stable one, and a local solver from a poor start
(the former segment point) ends at the wrong horn of the bite. So the method
is a global search in two batched DNN2 calls and local solves from where it
points (:class:`NearestSearch`, shared with `nlp`, which finishes with IPOPT).

**1. The global step.** One batched call screens the segment from the nearest
point of the bounds (box and disc, in closed form) towards the (clipped)
origin; its first admissible sample bounds the distance, ``d_ub``. (If the
nearest point of the bounds is itself admissible it is the answer, polished
by one QP.) A second batched call screens a polar set around ``i_u``:
``n_rays`` rays, each sampled at ``n_radii`` radii up to ``d_ub`` (samples
outside the bounds are not evaluated). The first crossing of each ray is
interpolated from the margins and the best ray refined by a parabola through
its neighbours; the local solver starts there. If it does not end nearer than
the best admissible sample, it starts again from that sample. Optionally
(``n_verify``, `nlp`'s default) a ring of points just inside the distance found
is screened, and an admissible one (a thin horn the polar set missed) starts
a third solve. The nearest local solution is the answer. The screening runs
in float32 (``tanh`` is vectorized there; a fifth of the cost), which only
chooses starts: every answer is a local solution in float64, and the base
class checks it with the region itself.

**2. The local solve: SQP with the exact Hessian of the Lagrangian.** At the
iterate ``i_k`` with multipliers ``lambda`` (DNN2 row) and ``mu`` (disc) from
the previous QP, the QP

.. math::

    \min_d\ 2 (i_k - i_u)^T d + \tfrac12 d^T M d \ \text{s.t.}\
    g_k + \nabla g_k^T d \ge \delta,\ \text{box},\ n_k^T (i_k + d) \le i_{max},\
    \|d\|_\infty \le \Delta

with ``M = 2 I - lambda H_g + mu (I - n n^T) / |i_k|`` (``H_g`` the Hessian of
the DNN2 logit, in closed form for the tanh network, :class:`LeanDNN2`;
``n_k`` the radial unit vector: the disc enters by its tangent) is solved by
OSQP. ``M`` is made positive definite along the normal of the DNN2 row, which
leaves the QP's answer unchanged while that row is active, and along the
tangent only where the problem is locally non-convex. The demanded margin is
relaxed to half of what the trust region can reach where ``delta`` cannot be
(the QP stays feasible). The steps converge quadratically; a step is accepted
by the ratio of actual to predicted decrease of the l1 merit
``|i - i_u|^2 + nu max(0, -g)``, and only while its violation stays within a
budget (deep in the unstable set the logit's local model is poor); the trust
region ``Delta`` doubles after good steps and shrinks after rejected ones.
The loop ends after a step below ``tol`` at a DNN2-feasible point, or below
``sqrt(tol)`` (or with a predicted next step below ``tol``) for an unmodified
Newton step, whose error is of the order of its square. An infeasible last
iterate is backtracked by bisection towards the best feasible point seen.

OSQP is set up once (fixed sparsity: one linearized DNN2 row, two box rows,
one current-limit row, a dense upper-triangular ``M``); each QP updates ``M``,
``q``, the two linearized rows and the bounds into preallocated arrays, resets
``rho`` and is warm-started, through the extension object's own calls (no
Python-level rebuilding). Its answers vary in their last bits; every solution
is refined on its active constraints in closed form
(:func:`_refine_active_set`), which makes the iterates, the multipliers, and
the answer, a function of the input alone.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import Bounds, HookResult, PointSolution, PointwiseProjector
from cisopt.projection.cbackend import CBackend
from cisopt.projection.rays import FEAS_TOL, nearest_in_bounds
from cisopt.region import StabilityRegion

__all__ = ["QPProjector", "NearestSearch", "LeanDNN2"]

#: OSQP's infinity.
_INF = 1e30


class LeanDNN2:
    """DNN2's target margin in the (id, iq) plane at one measured vd, without validation.

    ``margin(i) = logit(vd, i) - offset`` (``offset``: logit tau + ``LOGIT_MARGIN``,
    what :meth:`~cisopt.projection.base.Projector.margin` subtracts). The
    input standardization is folded into the first layer and vd into its bias
    (:meth:`at`), so one evaluation is the hidden layers only. There is no
    domain test: callers keep their points inside the domain box (intersected
    into their bounds, :meth:`box`). The value and gradient agree with
    :meth:`~cisopt.region.StabilityRegion.logit` and
    :meth:`~cisopt.region.StabilityRegion.grad_logit` to ~1e-13; the Hessian is
    the exact one of the tanh network.

    Args:
        region: The learned stability region (tanh activation).
        offset: Subtracted from the logit.
    """

    def __init__(self, region: StabilityRegion, offset: float) -> None:
        if region.activation != "tanh":
            raise InvalidParameterError(
                f"the qp and nlp projectors need a tanh DNN2; got activation "
                f"{region.activation!r}")
        self._src = self._sources(region, offset)
        (W0T, b0), *rest = region.folded_layers()  # the one folding (W0T: (3, H))
        self._a = np.ascontiguousarray(W0T[1:])  # (2, H): currents -> first layer
        self._a_rows = np.ascontiguousarray(W0T[1:].T)  # (H, 2): its Jacobian
        self._v = W0T[0].copy()
        self._c = b0
        self._hidden = [(WT, b, np.ascontiguousarray(WT.T)) for WT, b in rest[:-1]]
        WT, b = rest[-1] if rest else (W0T, b0)
        self._w = np.ascontiguousarray(WT[:, 0])
        self._wm2 = -2.0 * self._w
        self._b = float(b[0]) - float(offset)
        # float32 copies for the batched screening of candidate points (:meth:`screen`)
        self._a32 = self._a.astype(np.float32)
        self._hidden32 = [(WT.astype(np.float32), b.astype(np.float32)) for WT, b, _ in
                          self._hidden]
        self._w32 = self._w.astype(np.float32)
        dom = np.asarray(region.domain, dtype=float)
        self.vd_range = (float(dom[0, 0]), float(dom[0, 1]))
        self.lo = (float(dom[1, 0]), float(dom[2, 0]))
        self.hi = (float(dom[1, 1]), float(dom[2, 1]))
        self._c0 = self._c
        self._c0_32 = self._c.astype(np.float32)

    @staticmethod
    def _sources(region: StabilityRegion, offset: float) -> tuple:
        return (region, region.weights, region.in_mean, region.in_std, region.domain,
                float(offset))

    def matches(self, region: StabilityRegion, offset: float) -> bool:
        """Whether this copy is of ``region``'s present arrays and domain, and ``offset``."""
        return all(a is b for a, b in zip(self._src[:5], self._sources(region, offset)[:5],
                                          strict=True)) and self._src[5] == float(offset)

    def at(self, vd: float) -> LeanDNN2:
        """Fold the measured ``vd`` into the first layer's bias (returns self)."""
        self._c0 = self._c + vd * self._v
        self._c0_32 = self._c0.astype(np.float32)
        return self

    def box(self, bk: Bounds) -> tuple[float, float, float, float, float]:
        """``(id_lo, iq_lo, id_hi, iq_hi, i_max)`` of ``bk`` (one point) within the domain."""
        return (max(float(bk.id_lo[0]), self.lo[0]), max(-float(bk.iq_max[0]), self.lo[1]),
                min(float(bk.id_hi[0]), self.hi[0]), min(float(bk.iq_max[0]), self.hi[1]),
                float(bk.i_max))

    def margins(self, pts: np.ndarray) -> np.ndarray:
        """Margins of currents ``(m, 2)`` in one batched evaluation, shape ``(m,)``.

        One point goes by matrix-vector products (a third of the cost of a
        batch of one; equal to it to round-off).
        """
        if pts.shape[0] == 1:
            h = np.tanh(np.dot(self._a_rows, pts[0]) + self._c0)
            for _, b, W in self._hidden:
                h = np.tanh(np.dot(W, h) + b)
            return np.array([float(np.dot(self._w, h)) + self._b])
        h = np.tanh(pts @ self._a + self._c0)
        for WT, b, _ in self._hidden:
            h = np.tanh(h @ WT + b)
        return h @ self._w + self._b

    def screen(self, pts: np.ndarray) -> np.ndarray:
        """Approximate margins of currents ``(m, 2)`` in float32, shape ``(m,)`` (float64).

        For choosing where a local solver starts, never for an answer: its
        error is ~1e-5 in logit units, and it costs a fifth of :meth:`margins`
        (float32 ``tanh`` is vectorized where float64's is not).
        """
        h = np.tanh(pts.astype(np.float32) @ self._a32 + self._c0_32)
        for WT, b in self._hidden32:
            h = np.tanh(h @ WT + b)
        return (h @ self._w32).astype(np.float64) + self._b

    def margin_grad(self, x0: float, x1: float) -> tuple[float, float, float]:
        """Margin and gradient (two floats) of the logit at one point (reverse mode)."""
        h = np.tanh(np.dot(self._a_rows, (x0, x1)) + self._c0)
        ds = [1.0 - h * h]
        for WT, b, _ in self._hidden:
            h = np.tanh(np.dot(h, WT) + b)
            ds.append(1.0 - h * h)
        az = self._w * ds[-1]
        for k in range(len(self._hidden) - 1, -1, -1):
            az = np.dot(az, self._hidden[k][2]) * ds[k]
        g = np.dot(az, self._a_rows)
        return float(np.dot(self._w, h)) + self._b, float(g[0]), float(g[1])

    def margin_grad_hess(self, x0: float, x1: float) -> tuple[float, float, float, Any]:
        """Margin, gradient (two floats) and Hessian ``(2, 2)`` of the logit at one point.

        Reverse mode for the gradient; the Hessian of a tanh network is
        ``sum_l J_l^T diag(a_l tanh''(z_l)) J_l`` over its hidden layers, with
        ``J_l = dz_l / di`` (forward) and ``a_l`` the adjoint of the layer's output
        (``tanh'' = -2 tanh (1 - tanh^2)``).
        """
        A = self._a_rows
        h1 = np.tanh(np.dot(A, (x0, x1)) + self._c0)
        d1 = 1.0 - h1 * h1
        if len(self._hidden) == 1:  # the shipped architecture, unrolled
            WT, b, W = self._hidden[0]
            J = np.dot(W, A * d1[:, None])
            h = np.tanh(np.dot(h1, WT) + b)
            d = 1.0 - h * h
            az = self._w * d
            adj = np.dot(az, W)
            g = np.dot(adj * d1, A)
            H = np.dot(J.T * (self._wm2 * h * d), J) + np.dot(
                self._a * (-2.0 * adj * h1 * d1), A)
            return float(np.dot(self._w, h)) + self._b, float(g[0]), float(g[1]), H
        hs, ds, Js = [h1], [d1], [A]
        h, d, J = h1, d1, A
        for WT, b, W in self._hidden:
            J = np.dot(W, J * d[:, None])
            h = np.tanh(np.dot(h, WT) + b)
            d = 1.0 - h * h
            hs.append(h)
            ds.append(d)
            Js.append(J)
        m = float(np.dot(self._w, h)) + self._b
        az = self._w * d
        H = np.dot(J.T * (self._wm2 * h * d), J)
        for k in range(len(hs) - 2, -1, -1):
            adj = np.dot(az, self._hidden[k][2])
            h, d, Jk = hs[k], ds[k], Js[k]
            H += np.dot(Jk.T * (-2.0 * adj * h * d), Jk)
            az = adj * d
        g = np.dot(az, A)
        return m, float(g[0]), float(g[1]), H


def _clip(x0: float, x1: float, box: tuple) -> tuple[float, float]:
    """A point into the box, then radially into the disc, then into the box again."""
    lo0, lo1, hi0, hi1, r = box
    x0, x1 = min(max(x0, lo0), hi0), min(max(x1, lo1), hi1)
    nrm = math.hypot(x0, x1)
    if nrm > r:
        x0, x1 = x0 * (r / nrm), x1 * (r / nrm)
        x0, x1 = min(max(x0, lo0), hi0), min(max(x1, lo1), hi1)
    return x0, x1


def _project_box_disc(u0: float, u1: float, box: tuple) -> tuple[float, float]:
    """The Euclidean projection onto the box intersected with the disc (closed form).

    ``box`` as :meth:`LeanDNN2.box` orders it, ``(id_lo, iq_lo, id_hi, iq_hi, i_max)``;
    the projection itself is :func:`~cisopt.projection.rays.nearest_in_bounds`.
    """
    lo0, lo1, hi0, hi1, r = box
    return nearest_in_bounds(u0, u1, (lo0, hi0, lo1, hi1), r)


class NearestSearch(PointwiseProjector):
    """Base of `qp` and `nlp`: the batched global first step, then local solves.

    The hook, point by point: the segment batch and the polar batch of the
    module docstring give a start (and a bound on the distance), :meth:`_local`
    (`qp`: the SQP) solves from it, a second local solve from the best
    admissible sample runs where the first did not end nearer than that sample,
    and with ``n_verify`` a third from an admissible point of the ring just
    inside the distance found. :meth:`_finish` makes the answer of the nearest
    local solution (`qp`: that solution; `nlp`: IPOPT from it).
    ``multistart=True`` then adds the base class's start from the bisection
    answer. A point whose local solves all fail (solver status, no feasible
    point) goes to the base class's fallback chain with the first failure's
    reason; an exception of a solver does so at once.
    """

    #: Rays of the polar candidate set.
    n_rays: int = 16
    #: Samples per ray, evenly spaced up to the segment's bound on the distance.
    n_radii: int = 6
    #: Samples of the segment from the clipped tentative point to the clipped origin.
    n_segment: int = 12
    #: Points of the ring that checks the answer for a nearer basin (0: no check).
    n_verify: int = 0
    #: Run the global first step (False: start at the segment point, the former default).
    global_step: bool = True

    def _set_search(self, global_step: bool, n_rays: int, n_radii: int, n_segment: int,
                    n_verify: int) -> None:
        if min(n_rays, n_radii, n_segment) < 1 or n_rays < 3 or n_verify < 0:
            raise InvalidParameterError(
                f"{self.name}: n_rays must be >= 3, n_radii and n_segment >= 1, n_verify "
                f">= 0; got {n_rays}, {n_radii}, {n_segment}, {n_verify}")
        self.global_step = bool(global_step)
        self.n_rays, self.n_radii, self.n_segment = int(n_rays), int(n_radii), int(n_segment)
        self.n_verify = int(n_verify)
        ang = 2 * np.pi * (np.arange(self.n_verify) + 0.25) / max(self.n_verify, 1)
        self._ring = np.column_stack([np.cos(ang), np.sin(ang)])
        ang = 2 * np.pi * (np.arange(self.n_rays) + 0.5) / self.n_rays
        self._dirs = np.column_stack([np.cos(ang), np.sin(ang)])
        self._ray_angles = ang
        t = np.arange(self.n_segment + 1) / self.n_segment
        self._seg_t = t[:, None]
        self._radii_frac = np.arange(1, self.n_radii + 1) / self.n_radii
        self._polar = self._radii_frac[None, :, None] * self._dirs[:, None, :]  # (K, R, 2)
        self._lean_cache: LeanDNN2 | None = None

    def _lean(self, vd: float) -> LeanDNN2:
        """The lean DNN2 of the present region at ``vd`` (rebuilt when the region changed)."""
        offset = self.logit_tau + self.logit_margin
        lean = self._lean_cache
        if lean is None or not lean.matches(self.region, offset):
            lean = self._lean_cache = LeanDNN2(self.region, offset)
        return lean.at(vd)

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        for k in range(n):
            bk = b[k]
            try:
                sol = self._nearest(i_u[k], bk)
            except Exception as exc:  # the solver raised: this point falls back, with why
                ok[k], reason[k] = False, f"{self.name}: {type(exc).__name__}: {exc}"
                continue
            out[k], ok[k], evals[k], iters[k], reason[k] = (
                sol.i, sol.ok, sol.evals, sol.iterations, sol.reason)
            if self.multistart and not (sol.ok and np.array_equal(sol.i, i_u[k])):
                out[k], ok[k], e, it = self._multistart(i_u[k], bk, sol)
                evals[k] += e
                iters[k] += it
                if ok[k]:
                    reason[k] = ""
        return HookResult(out, ok, evals, iters, reason)

    def _local(self, u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        """One local solve from ``x0`` during the search (the method's :meth:`_solve_point`)."""
        return self._solve_point(u, x0, bk)

    def _finish(self, u: np.ndarray, win: PointSolution | None, start: np.ndarray,
                bk: Bounds, failure: str) -> PointSolution:
        """The answer from the nearest local solution ``win`` (None: every solve failed).

        The default returns it (or the failure, reason ``failure``); `nlp`
        hands it to IPOPT. ``start`` is where the search would start again.
        """
        if win is None:
            return PointSolution(start, False, 0, 0, failure)
        return PointSolution(win.i, True, 0, 0, "")

    def _nearest(self, u: np.ndarray, bk: Bounds) -> PointSolution:
        """The global first step and the local solves for one point (see the class)."""
        vd = float(bk.vd[0])
        lean = self._lean(vd)
        box = lean.box(bk)
        lo0, lo1, hi0, hi1, _ = box
        if not (lean.vd_range[0] <= vd <= lean.vd_range[1]) or lo0 > hi0 or lo1 > hi1:
            return PointSolution(u, False, 0, 0, f"{self.name}: no current at vd {vd:.1f} V "
                                 "lies in both the bounds and DNN2's domain")
        u0, u1 = float(u[0]), float(u[1])
        if not self.global_step:
            x0, e0 = self.start_point(u, bk)
            sol = self._solve_point(u, x0, bk)
            sol.evals += e0
            return sol
        # the segment from the nearest point of the bounds to the clipped origin, in one call
        c = np.array(_project_box_disc(u0, u1, box))
        a = np.array(_clip(0.0, 0.0, box))
        seg = c + self._seg_t * (a - c)
        m = lean.screen(seg)
        evals = seg.shape[0]
        adm = m >= FEAS_TOL
        if adm[0] and c[0] == u0 and c[1] == u1 and lean.margins(c[None])[0] >= FEAS_TOL:
            return PointSolution(u, True, evals + 1, 0)  # admissible as given (a direct call)
        if adm[0]:
            # the nearest point of A_op is admissible: it is the answer (polished locally)
            x0, best = c, None
        else:
            if adm.any():
                x_s = seg[int(np.argmax(adm))]
                d_ub = math.hypot(x_s[0] - u0, x_s[1] - u1)
            else:  # the segment has no admissible sample: the polar set out to the disc
                x_s = None
                d_ub = math.hypot(u0, u1) + box[4]
            x0, best, d_best, e = self._polar_start(lean, u, box, d_ub)
            evals += e
            if best is None:
                best, d_best = x_s, d_ub
            if x0 is None:
                x0 = best
            if x0 is None:
                return PointSolution(u, False, evals, 0, f"{self.name}: no DNN2-admissible "
                                     "sample on the segment to the origin or the polar set")
        sols = [self._local(u, x0, bk)]
        if best is not None and x0 is not best and self._dist(sols[0], u) > d_best * (1 + 1e-9):
            sols.append(self._local(u, best, bk))
        good = [s for s in sols if s.ok]
        if good and self.n_verify and not adm[0]:
            # the ring just inside the best distance found: an admissible sample there
            # lies in another basin, nearer than the answer (a thin horn the polar set missed)
            win = min(good, key=lambda s: self._dist(s, u))
            x2, e = self._verify(lean, u, box, self._dist(win, u))
            evals += e
            if x2 is not None:
                sol = self._local(u, x2, bk)
                sols.append(sol)
                if sol.ok:
                    good.append(sol)
        win = min(good, key=lambda s: self._dist(s, u)) if good else None
        out = self._finish(u, win, x0 if best is None else best, bk, sols[0].reason)
        out.evals += evals + sum(s.evals for s in sols)
        out.iterations += sum(s.iterations for s in sols)
        return out

    def _verify(self, lean: LeanDNN2, u: np.ndarray, box: tuple,
                d: float) -> tuple[np.ndarray | None, int]:
        """The ring of ``n_verify`` points at ``0.99 d`` around ``u``, in one batched call.

        Returns the admissible ring point of largest margin (``None`` if there
        is none) and the number of evaluations.
        """
        lo0, lo1, hi0, hi1, r = box
        pts = u + (0.99 * d) * self._ring
        p0, p1 = pts[:, 0], pts[:, 1]
        inside = ((p0 >= lo0) & (p0 <= hi0) & (p1 >= lo1) & (p1 <= hi1)
                  & (p0 * p0 + p1 * p1 <= r * r))
        n_in = int(inside.sum())
        if n_in == 0:
            return None, 0
        m = lean.screen(pts[inside])
        k = int(np.argmax(m))
        return (pts[inside][k] if m[k] >= FEAS_TOL else None), n_in

    @staticmethod
    def _dist(sol: PointSolution, u: np.ndarray) -> float:
        if not sol.ok:
            return math.inf
        return math.hypot(float(sol.i[0]) - float(u[0]), float(sol.i[1]) - float(u[1]))

    def _polar_start(self, lean: LeanDNN2, u: np.ndarray, box: tuple,
                     d_ub: float) -> tuple[np.ndarray | None, np.ndarray | None, float, int]:
        """Polar candidates around ``u`` within ``d_ub``, in one batched call.

        Returns ``(start, best admissible sample, its distance, evaluations)``:
        the start is the first crossing of the best ray, interpolated along the
        ray from the margins and refined in angle by a parabola through the
        neighbouring rays; ``None`` where no sample is admissible.
        """
        lo0, lo1, hi0, hi1, r = box
        K = self.n_rays
        radii = d_ub * self._radii_frac
        pts = u + d_ub * self._polar  # (K, R, 2)
        inside = ((pts >= (lo0, lo1)) & (pts <= (hi0, hi1))).all(axis=2) & (
            np.einsum("krc,krc->kr", pts, pts) <= r * r)
        sel = pts[inside]
        if sel.shape[0] == 0:
            return None, None, math.inf, 0
        m = np.full(inside.shape, -np.inf)
        m[inside] = lean.screen(sel)
        # per ray (Python floats: K x R is small): the first admissible sample, and the
        # crossing interpolated between it and the last inadmissible evaluated one
        rad = radii.tolist()
        cross = [math.inf] * K
        kb, jb, d_best = -1, -1, math.inf
        for k, row in enumerate(m.tolist()):
            j = next((j for j, g in enumerate(row) if g >= FEAS_TOL), -1)
            if j < 0:
                continue
            g1 = row[j]
            if rad[j] < d_best:
                kb, jb, d_best = k, j, rad[j]
            g0 = row[j - 1] if j > 0 else -math.inf
            cross[k] = (rad[j - 1] + (rad[j] - rad[j - 1]) * (-g0) / (g1 - g0)
                        if g0 > -math.inf else rad[j])
        if kb < 0:
            return None, None, math.inf, sel.shape[0]
        best = pts[kb, jb]
        k = min(range(K), key=cross.__getitem__)
        rk, th = cross[k], float(self._ray_angles[k])
        rm, rp = cross[(k - 1) % K], cross[(k + 1) % K]
        if math.isfinite(rm) and math.isfinite(rp):
            den = rm - 2.0 * rk + rp
            if den > 0.0:
                s = min(max(0.5 * (rm - rp) / den, -1.0), 1.0)
                th += s * 2.0 * math.pi / K
                rk -= 0.25 * (rm - rp) * s
        x0 = np.array(_clip(float(u[0]) + rk * math.cos(th), float(u[1]) + rk * math.sin(th),
                            box))
        return x0, best, d_best, sel.shape[0]


#: Violation (logit units) an accepted SQP iterate may have beyond its start's.
_THETA_MAX = 0.5
#: Smallest curvature (per A^2) the model keeps along the DNN2 row's tangent.
_CURV_FLOOR = 0.1
#: The `qp` method's default step tolerance (A). Where a tighter ``tol`` (the `nlp`
#: method's search) asks for more, the last feasible trial point that met this one is
#: the answer if OSQP then fails on a next, nearly degenerate QP.
_SETTLED_TOL = 1e-6


class QPProjector(CBackend, NearestSearch):
    """Sequential QP projection (exact Hessian, trust region) with OSQP.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        max_sqp: SQP iterations per local solve.
        delta: Margin (logit units) demanded of the linearized DNN2 row.
        tol: Step tolerance (A); an unmodified Newton step ends the loop below
            ``sqrt(tol)`` (its error is of the order of its square).
        trust_radius: Initial trust-region half-width (A).
        seed_on_segment: Without the global step, start where the segment
            from the tentative point to the origin crosses the DNN2 boundary
            (else at the A_op-clipped tentative point).
        multistart: Also solve from the bisection answer and keep the nearest
            admissible candidate (needs the composed fallback).
        global_step: The batched global first step (module docstring); False
            starts at the segment point only.
        n_rays, n_radii, n_segment: Size of the global step's batches.
        backend: Who answers the search: ``"numpy"`` (default: OSQP), ``"c"``
            (the C export of this projector, :mod:`cisopt.projection.export_qp`:
            the same search with each QP in closed form, compiled once into a
            cache and loaded with ctypes, :mod:`cisopt.projection.cbackend`;
            ``global_step=True`` and no multi-start, and a C
            compiler is needed) or ``"auto"`` (``"c"`` where available, else
            ``"numpy"``; :attr:`backend_reason` says why). Validation, the final
            check and the fallback chain stay the base class's.

    Example:
        >>> r = QPProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name
        'PROJECTED'
    """

    name = "qp"
    #: The SQP's violation budget and curvature floor (the module's constants; the C
    #: export reads them here).
    theta_max: float = _THETA_MAX
    curv_floor: float = _CURV_FLOOR

    def __init__(self, *args, max_sqp: int = 30, delta: float = 1e-4,
                 tol: float = 1e-6, trust_radius: float = 2.0, seed_on_segment: bool = True,
                 multistart: bool = False, global_step: bool = True,
                 n_rays: int = NearestSearch.n_rays, n_radii: int = NearestSearch.n_radii,
                 n_segment: int = NearestSearch.n_segment,
                 n_verify: int = NearestSearch.n_verify, backend: str = "numpy",
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._set_multistart(multistart)
        self._set_search(global_step, n_rays, n_radii, n_segment, n_verify)
        import osqp

        self.max_sqp, self.delta, self.tol = int(max_sqp), float(delta), float(tol)
        self.trust_radius = float(trust_radius)
        self.seed_on_segment = bool(seed_on_segment)
        self._i_lim = self.limits.i_max - self.current_margin  # the target disc
        # A = [grad; e1; e2; n] in CSC: column 0 holds rows 0, 1, 3; column 1 rows 0, 2, 3
        self._A = sp.csc_matrix((np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
                                 np.array([0, 1, 3, 0, 2, 3]), np.array([0, 3, 6])),
                                shape=(4, 2))
        # M, upper triangle, dense: (0, 0), (0, 1), (1, 1)
        self._P = sp.csc_matrix((np.array([2.0, 0.5, 2.0]), np.array([0, 0, 1]),
                                 np.array([0, 1, 3])), shape=(2, 2))
        self._m = 4
        self._osqp = osqp
        S = osqp.SolverStatus
        self._status_solved = {S.OSQP_SOLVED.value, S.OSQP_SOLVED_INACCURATE.value}
        self._status_infeasible = {S.OSQP_PRIMAL_INFEASIBLE.value,
                                   S.OSQP_PRIMAL_INFEASIBLE_INACCURATE.value}
        # preallocated data of the QP updates
        self._q = np.zeros(2)
        self._l = np.zeros(4)
        self._u = np.zeros(4)
        self._Px = np.zeros(3)
        self._Ax = np.ones(6)
        self._xw = np.zeros(2)
        self._yw = np.zeros(4)
        self._duals = (0.0, 0.0)
        #: Multipliers (DNN2 row, disc) at the end of the last local solve.
        self.last_multipliers = (0.0, 0.0)
        self._setup()
        self._set_backend(backend)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(backend={self.backend!r}, "
                f"backend_used={self.backend_used!r})")

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        if self._clib is None or self.multistart:
            return super()._project(i_u, b)
        return self._project_c(i_u, b)

    def _project_c(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        """The search by the compiled library (``backend="c"``): :meth:`_nearest` in C.

        A point where the numpy search raises (C code 2) is searched by numpy, so
        that it fails the same way.
        """
        from cisopt.projection.export_qp import QP_AS_GIVEN, QP_RAISES, failure_reason

        lib, n = self._clib, i_u.shape[0]
        if n == 1:
            code, x0, x1, ev, it, _ = lib.qp_search_one(
                float(i_u[0, 0]), float(i_u[0, 1]), float(b.vd[0]), float(b.id_lo[0]),
                float(b.id_hi[0]), float(b.iq_max[0]), float(b.i_max))
            if code == QP_RAISES:
                return super()._project(i_u, b)
            return HookResult(np.array([[x0, x1]]), np.array([code in (1, QP_AS_GIVEN)]),
                              np.array([ev]), np.array([it]),
                              [failure_reason(code, float(b.vd[0]))])
        out, code, evals, iters = lib.qp_search_many(i_u, b.vd, b.id_lo, b.id_hi, b.iq_max,
                                                     b.i_max)
        ok = (code == 1) | (code == QP_AS_GIVEN)
        reason = [failure_reason(c, v) for c, v in zip(code.tolist(), b.vd.tolist(), strict=True)]
        for k in np.flatnonzero(code == QP_RAISES):
            h = super()._project(i_u[k:k + 1], b[np.array([k])])
            out[k], ok[k], evals[k], iters[k] = h.i[0], h.ok[0], h.evals[0], h.iterations[0]
            reason[k] = h.reason[0]
        return HookResult(out, ok, evals, iters, reason)

    def _setup(self) -> None:
        """The OSQP workspace: set up once, then updated and warm-started per SQP step.

        The updates go to the extension object's own calls where the installed
        OSQP has them (``osqp.OSQP``'s Python ``update``/``solve`` rebuild
        dictionaries and namespaces on every call); otherwise through the
        public interface.
        """
        self._solver = self._osqp.OSQP()
        self._solver.setup(
            self._P, np.zeros(2), self._A, np.full(self._m, -np.inf), np.full(self._m, np.inf),
            verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=False, max_iter=4000,
            warm_starting=True,
            # rho adapts every 25 iterations, not on a wall-clock estimate (OSQP's
            # default 0 times the setup): the same input gives the same iterates
            adaptive_rho_interval=25,
        )
        self._rho = float(self._solver.settings.rho)
        ext = getattr(self._solver, "_solver", None)
        need = ("update_data_vec", "update_data_mat", "update_rho", "warm_start", "solve", "info",
                "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, a) for a in need) else None

    def _osqp_solve(self) -> tuple[np.ndarray, np.ndarray, int, int, str]:
        """Solve the present data from the present warm start: ``(x, y, status, iter, text)``."""
        ext = self._ext
        if ext is not None:
            ext.update_data_vec(q=self._q, l=self._l, u=self._u)
            ext.update_data_mat(P_x=self._Px, P_i=None, A_x=self._Ax, A_i=None)
            ext.update_rho(self._rho)  # rho adapts within a solve, never across solves
            ext.warm_start(self._xw, self._yw)
            ext.solve()
            info, sol = ext.info, ext.solution
            return (np.array(sol.x, dtype=float), np.array(sol.y, dtype=float),
                    int(info.status_val), int(info.iter), str(info.status))
        s = self._solver
        s.update(q=self._q, l=self._l, u=self._u, Px=self._Px, Ax=self._Ax)
        s.update_settings(rho=self._rho)
        s.warm_start(x=self._xw, y=self._yw)
        res = s.solve(raise_error=False)
        return (np.asarray(res.x, dtype=float), np.asarray(res.y, dtype=float),
                int(res.info.status_val), int(res.info.iter), str(res.info.status))

    def _qp(self, i_u: np.ndarray, x_k: tuple, M: tuple, grad: tuple, g_lo: float,
            box_t: tuple, normal: tuple, duals: tuple) -> tuple:
        """One QP of the SQP loop; returns ``(x, solved, OSQP iterations, status text)``.

        ``x_k`` the iterate, ``M = (m00, m01, m11)`` the model Hessian, ``grad``
        the DNN2 row with lower bound ``g_lo`` (``grad . x >= g_lo``), ``box_t``
        the box within the trust region, ``normal`` the disc's tangent row
        (``normal . x <= i_max``), ``duals`` the multiplier estimates
        ``(lambda, mu)`` of the warm start. The multipliers of the answer are
        left in ``self._duals``.
        """
        x0, x1 = x_k
        m00, m01, m11 = M
        self._Px[0], self._Px[1], self._Px[2] = m00, m01, m11
        c0, c1 = 2.0 * (x0 - float(i_u[0])), 2.0 * (x1 - float(i_u[1]))
        q0 = c0 - (m00 * x0 + m01 * x1)
        q1 = c1 - (m01 * x0 + m11 * x1)
        self._q[0], self._q[1] = q0, q1
        Ax = self._Ax
        Ax[0], Ax[3] = grad
        Ax[2], Ax[5] = normal
        lo0, lo1, hi0, hi1 = box_t
        self._l[0], self._l[1], self._l[2], self._l[3] = g_lo, lo0, lo1, -_INF
        self._u[0], self._u[1], self._u[2], self._u[3] = _INF, hi0, hi1, self._i_lim
        self._xw[0], self._xw[1] = x0, x1
        self._yw[0], self._yw[3] = -duals[0], duals[1]
        x, y, status_val, it, status = self._osqp_solve()
        if status_val in self._status_solved and np.all(np.isfinite(x)):
            x, w_g, w_n = _refine_active_set(x, y, (m00, m01, m11), (q0, q1), grad, g_lo,
                                             box_t, normal, self._i_lim)
            self._duals = (max(w_g, 0.0), max(-w_n, 0.0))
            return x, True, it, status
        if status_val in self._status_infeasible:
            # the linearized row cannot be met inside the trust region: take the
            # steepest-ascent step to the trust region's edge instead
            gn = math.hypot(*grad)
            if gn == 0 or not math.isfinite(gn):
                return x, False, it, status
            r = 0.5 * min(hi0 - lo0, hi1 - lo1)
            self._duals = (0.0, 0.0)
            return np.array([x0 + r * grad[0] / gn, x1 + r * grad[1] / gn]), True, it, status
        return x, False, it, status

    def _solve_point(self, i_u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        vd = float(bk.vd[0])
        lean = self._lean(vd)
        box = lean.box(bk)
        lo0, lo1, hi0, hi1, _ = box
        u0, u1 = float(i_u[0]), float(i_u[1])
        self.last_multipliers = (0.0, 0.0)
        # box faces at or beyond the disc are redundant; in the QP they would be nearly
        # parallel to the disc's tangent there (an ill-posed dual that stalls OSQP's ADMM)
        r = box[4]
        qlo0, qlo1 = (lo0 if lo0 > -r else -_INF), (lo1 if lo1 > -r else -_INF)
        qhi0, qhi1 = (hi0 if hi0 < r else _INF), (hi1 if hi1 < r else _INF)
        x = _clip(float(x0[0]), float(x0[1]), box)
        g, gx, gy, H = lean.margin_grad_hess(*x)
        evals, iters = 1, 0
        gn2 = gx * gx + gy * gy
        lam = max(0.0, 2.0 * ((x[0] - u0) * gx + (x[1] - u1) * gy) / gn2) if gn2 > 0 else 0.0
        mu, nu = 0.0, 0.0
        f = (x[0] - u0) ** 2 + (x[1] - u1) ** 2
        best_feasible = x if g >= FEAS_TOL else None
        radius = self.trust_radius
        delta = self.delta
        newton_tol = math.sqrt(self.tol)
        pt = np.empty((1, 2))
        last_step = math.inf
        settled = None  # the last feasible trial point that met _SETTLED_TOL, and its margin
        # a budget on the violation of accepted iterates (logit units): the answer lies on
        # the boundary, and deep in the unstable set the logit's local model is poor
        theta_max = max(2.0 * max(0.0, -g), _THETA_MAX)
        for k_sqp in range(self.max_sqp):
            nrm = math.hypot(*x)
            nx, ny = (x[0] / nrm, x[1] / nrm) if nrm > 0 else (1.0, 0.0)
            M, exact = _model_hessian(lam, H, mu, nrm, nx, ny, gx, gy)
            box_t = (max(qlo0, x[0] - radius), max(qlo1, x[1] - radius),
                     min(qhi0, x[0] + radius), min(qhi1, x[1] + radius))
            # the demanded linearized margin, relaxed to what the trust region can reach
            reach = g + max(gx * (box_t[0] - x[0]), gx * (box_t[2] - x[0])) + max(
                gy * (box_t[1] - x[1]), gy * (box_t[3] - x[1]))
            target = delta if reach >= delta + 0.5 * (delta - g) else g + 0.5 * (reach - g)
            x_new, solved, it, status = self._qp(
                i_u, x, M, (gx, gy), target - g + gx * x[0] + gy * x[1], box_t, (nx, ny),
                (lam, mu))
            iters += int(it)
            if not solved or not np.all(np.isfinite(x_new)):
                if settled is not None:  # converged to the qp's default tolerance already
                    x, g = settled
                    break
                # a failed solve (max_iter, non-optimal, NaN) ends this local solve: the
                # point goes to the next start or the fallback chain, with the status
                return PointSolution(np.array(x), False, evals, iters,
                                     f"qp: OSQP status {status!r} at SQP iteration {k_sqp}")
            # multipliers capped at a few times their one-row value: two nearly parallel
            # active rows (where the model's curvature does not matter) give huge ones
            dist = math.sqrt(f)
            lam_new = min(self._duals[0], 4.0 * dist / math.sqrt(gn2) + 1.0) if gn2 > 0 else 0.0
            mu_new = min(self._duals[1], 4.0 * dist + 1.0)
            xt = _clip(float(x_new[0]), float(x_new[1]), box)
            d0, d1 = xt[0] - x[0], xt[1] - x[1]
            step = math.hypot(d0, d1)
            at_edge = max(abs(d0), abs(d1)) >= 0.8 * radius
            evals += 1
            # an unmodified Newton step: its error is ~ C step^2, C from the last two steps
            quad = exact and not at_edge and _newton_converged(step, last_step, self.tol)
            prev, last_step = last_step, step
            if step < self.tol or quad:
                # the last step (its error is below tol): the margin alone decides
                pt[0, 0], pt[0, 1] = xt
                gt = float(lean.margins(pt)[0])
                if gt >= FEAS_TOL:
                    x, g = xt, gt
                    break
            gt, gxt, gyt, Ht = lean.margin_grad_hess(*xt)
            if gt >= FEAS_TOL and (step < _SETTLED_TOL or (
                    exact and not at_edge and _newton_converged(step, prev, _SETTLED_TOL))):
                settled = (xt, gt)
            ft = (xt[0] - u0) ** 2 + (xt[1] - u1) ** 2
            # the l1 merit: actual against predicted decrease
            nu = max(nu, 1.5 * lam_new + 1e-3)
            m00, m01, m11 = M
            model = (2.0 * ((x[0] - u0) * d0 + (x[1] - u1) * d1)
                     + 0.5 * (m00 * d0 * d0 + 2.0 * m01 * d0 * d1 + m11 * d1 * d1))
            viol, viol_t = max(0.0, -g), max(0.0, -gt)
            pred = -model + nu * (viol - max(0.0, -(g + gx * d0 + gy * d1)))
            ared = (f + nu * viol) - (ft + nu * viol_t)
            rho = ared / pred if pred > 1e-14 else (1.0 if ared >= -1e-14 else -1.0)
            within = gt >= -theta_max or gt >= g
            if within and (rho >= 0.05 or (step <= newton_tol and gt >= 0.0)):
                x, g, gx, gy, H, f = xt, gt, gxt, gyt, Ht, ft
                gn2 = gx * gx + gy * gy
                lam, mu = lam_new, mu_new
                if g >= FEAS_TOL and (best_feasible is None or f < _sq(best_feasible, u0, u1)):
                    best_feasible = x
                if rho > 0.75 and at_edge:
                    radius = min(2.0 * radius, 4.0 * self.limits.i_max)
            else:
                radius = 0.5 * max(abs(d0), abs(d1))
                if radius < 1e-12:
                    break
        self.last_multipliers = (lam, mu)
        if g >= FEAS_TOL:  # converged, or out of iterations at a feasible point
            return PointSolution(np.array(x), True, evals, iters)
        # an infeasible last iterate: back towards the best feasible point
        anchor = None if best_feasible is None else np.array(best_feasible)
        xb, e, found = self.bisect_to_feasible(bk.vd, np.array(x), anchor, bk)
        evals += e
        if not found:
            return PointSolution(np.array(x), False, evals, iters,
                                 "qp: no DNN2-feasible point after SQP and backtracking")
        return PointSolution(xb, True, evals, iters)


def _newton_converged(step: float, last_step: float, tol: float) -> bool:
    """Whether an unmodified Newton step ends the SQP at step tolerance ``tol``.

    Its error is ~ C step^2: below ``sqrt(tol)``, or with C from the last two
    steps, ``step^3 < tol last_step^2``.
    """
    return step < math.sqrt(tol) or (last_step < math.inf and step ** 3 < tol * last_step ** 2)


def _sq(x: tuple, u0: float, u1: float) -> float:
    return (x[0] - u0) ** 2 + (x[1] - u1) ** 2




def _model_hessian(lam: float, H: np.ndarray, mu: float, nrm: float, nx: float, ny: float,
                   gx: float, gy: float) -> tuple[tuple[float, float, float], bool]:
    """``M = 2 I - lam H + mu (I - n n^T) / |x|``, made positive definite; ``(M, unmodified)``.

    In the basis (tangent, normal) of the DNN2 row: the tangent curvature is
    raised to ``_CURV_FLOOR`` where it is lower (the model is then no longer
    Newton's), the normal one to what positive definiteness needs (which does
    not move the QP's answer while the row is active).
    """
    a = 2.0 - lam * float(H[0, 0])
    b = -lam * float(H[0, 1])
    c = 2.0 - lam * float(H[1, 1])
    if mu > 0.0 and nrm > 0.0:
        k = mu / nrm
        a += k * (1.0 - nx * nx)
        b -= k * nx * ny
        c += k * (1.0 - ny * ny)
    gn = math.hypot(gx, gy)
    if gn == 0.0:
        e = 0.5 * (a + c) - math.hypot(0.5 * (a - c), b)
        s = max(0.0, _CURV_FLOOR - e)
        return (a + s, b, c + s), s == 0.0
    n0, n1 = gx / gn, gy / gn
    t0, t1 = -n1, n0
    mtt = a * t0 * t0 + 2.0 * b * t0 * t1 + c * t1 * t1
    mtn = a * t0 * n0 + b * (t0 * n1 + t1 * n0) + c * t1 * n1
    mnn = a * n0 * n0 + 2.0 * b * n0 * n1 + c * n1 * n1
    exact = mtt >= _CURV_FLOOR
    mtt = max(mtt, _CURV_FLOOR)
    mnn = max(mnn, mtn * mtn / mtt + _CURV_FLOOR)
    return ((mtt * t0 * t0 + 2.0 * mtn * t0 * n0 + mnn * n0 * n0),
            (mtt * t0 * t1 + mtn * (t0 * n1 + t1 * n0) + mnn * n0 * n1),
            (mtt * t1 * t1 + 2.0 * mtn * t1 * n1 + mnn * n1 * n1)), exact


def _refine_active_set(x: np.ndarray, y: np.ndarray, M: tuple, q: tuple, grad: tuple,
                       g_lo: float, box: tuple, normal: tuple, i_lim: float,
                       tol: float = 1e-7) -> tuple[np.ndarray, float, float]:
    """The exact solution of the 2-variable QP on the constraints OSQP found active.

    ``min 1/2 x^T M x + q^T x`` s.t. ``grad . x >= g_lo``, ``box`` (lo0, lo1,
    hi0, hi1), ``normal . x <= i_lim``. OSQP's ADMM iterate agrees with the
    optimum only to its tolerance, and its last bits vary from run to run; the
    rows active at OSQP's answer (within ``tol``) define an equality-constrained
    problem whose solution, and multipliers, are closed-form (none: the
    unconstrained minimizer; one row: along ``M^-1 a``; two: the intersection).
    They replace OSQP's when the solution is feasible and within 1e-6 of it, so
    that the same input gives the same output to the bit; otherwise OSQP's stay.
    Returns ``(x, w_grad, w_normal)``: the multipliers with ``M x + q = sum w_r a_r``.
    """
    m00, m01, m11 = M
    q0, q1 = q
    lo0, lo1, hi0, hi1 = box
    gx, gy = grad
    nx, ny = normal
    x0, x1 = float(x[0]), float(x[1])
    rows = []  # (a0, a1, bound, which): which 0 the DNN2 row, 3 the disc, 1/2 the box
    if abs(gx * x0 + gy * x1 - g_lo) <= tol * max(1.0, abs(g_lo)):
        rows.append((gx, gy, g_lo, 0))
    for k, (v, lo, hi) in enumerate(((x0, lo0, hi0), (x1, lo1, hi1))):
        e = (1.0, 0.0) if k == 0 else (0.0, 1.0)
        if abs(v - lo) <= tol * max(1.0, abs(lo)):
            rows.append((*e, lo, 1 + k))
        elif abs(v - hi) <= tol * max(1.0, abs(hi)):
            rows.append((*e, hi, 1 + k))
    if abs(nx * x0 + ny * x1 - i_lim) <= tol * max(1.0, i_lim):
        rows.append((nx, ny, i_lim, 3))
    det_m = m00 * m11 - m01 * m01
    i00, i01, i11 = m11 / det_m, -m01 / det_m, m00 / det_m  # M^-1
    xu0, xu1 = -(i00 * q0 + i01 * q1), -(i01 * q0 + i11 * q1)
    w = {}
    if not rows:
        c0, c1 = xu0, xu1
    elif len(rows) == 1:
        a0, a1, bnd, which = rows[0]
        p0, p1 = i00 * a0 + i01 * a1, i01 * a0 + i11 * a1
        t = (bnd - (a0 * xu0 + a1 * xu1)) / (a0 * p0 + a1 * p1)
        c0, c1 = xu0 + t * p0, xu1 + t * p1
        w[which] = t
    else:
        (a0, a1, b0, wa), (e0, e1, b1, we) = rows[0], rows[1]
        det = a0 * e1 - a1 * e0
        if abs(det) < 1e-12:
            return x, -float(y[0]), -float(y[3])
        c0, c1 = (b0 * e1 - a1 * b1) / det, (a0 * b1 - e0 * b0) / det
        r0, r1 = m00 * c0 + m01 * c1 + q0, m01 * c0 + m11 * c1 + q1  # = wa a + we e
        w[wa] = (r0 * e1 - r1 * e0) / det
        w[we] = (a0 * r1 - a1 * r0) / det
    feasible = (gx * c0 + gy * c1 >= g_lo - tol and lo0 - tol <= c0 <= hi0 + tol
                and lo1 - tol <= c1 <= hi1 + tol and nx * c0 + ny * c1 <= i_lim + tol)
    if feasible and math.hypot(c0 - x0, c1 - x1) <= 1e-6:
        return np.array([c0, c1]), w.get(0, 0.0), w.get(3, 0.0)
    return x, -float(y[0]), -float(y[3])
