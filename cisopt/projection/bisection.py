"""`bisection`: the paper's CIS projection layer (Algorithm 1) and its fast ray searches.

Both find, for a tentative point ``o_u`` outside ``S_tau ∩ A_op``, the
smallest radius around ``o_u`` at which some search direction reaches the
admissible set, starting from the reference ``o_ref``: the nearest anchor
admissible at the measured ``vd`` (anchors are re-checked at every call,
since a point admissible at one vd need not be at another).

``search="paper"`` is Algorithm 1 as printed:

1. ``r_min = 0``, ``r_max = ||o_ref - o_u||``, the current projection is ``o_ref``;
2. for ``g = 0 .. G_max``: stop when ``r_max - r_min < eps_r``; otherwise test
   ``r = (r_min + r_max) / 2``: candidates on the circle of radius ``r``
   around ``o_u`` along the directions to every admissible anchor plus ``M``
   random unit directions; **all candidates of all points of the batch at
   this radius go through one DNN2 call**; if any candidate is admissible,
   the one with the largest DNN2 margin becomes the projection and
   ``r_max = r``, else ``r_min = r``;
3. with ``update_anchors``, the projected points join the anchor set
   (Algorithm 2, line 11; first in, first out beyond ``max_anchors``).

``search="illinois"`` (the default) uses the logit's smoothness instead of
fixed halvings and a few well-chosen directions instead of many random ones
(:mod:`cisopt.projection.rays`):

0. outside the bounds, the ray towards the nearest point of A_op: if that
   point is admissible it is the nearest admissible point (one evaluation);
1. the ray towards ``o_ref``: its entry radius into the target set by the
   Illinois method (a bracketing root finder: regula falsi with the retained
   end's value halved, each trial kept ``0.4 eps_r`` from the bracket ends so
   that the bracket closes, the bounds' entry point tried first);
2. ``refine`` times, the ray along the DNN2 gradient at the present answer
   (at the nearest boundary point the gradient points back at ``o_u``),
   searched the same way within the present radius, kept if nearer;
3. ``fan_rounds`` times, the paper's inner search at one radius: the fan of
   ``M`` evenly spaced directions (a seeded random rotation) just inside the
   present radius in one DNN2 call; if one is admissible, its ray's entry
   radius is the new answer (nearer pieces of a non-convex set).

``search="halving"`` runs the same rays with plain halving (for tests and
comparison). Every answer is checked by the base class like any other.

The search runs in the (id, iq) plane at the measured vd (see
:mod:`cisopt.projection.base` for why not the paper's 3-D sphere). The
random directions come from ``seed``. A batch of at least :data:`VECTOR_MIN`
points steps all its points in lockstep through batched DNN2 calls; its
answers equal the one-at-a-time answers to the rounding of the batched
matrix products (~1e-14 A).
"""

from __future__ import annotations

import math

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import Bounds, HookResult, Projector
from cisopt.projection.cbackend import BACKENDS, CBackend
from cisopt.projection.rays import (
    FEAS_TOL,
    KAPPA,
    RayNet,
    interval,
    intervals,
    nearest_in_bounds,
    outside_score,
    root,
    roots,
)

__all__ = ["BACKENDS", "BisectionProjector", "SEARCHES"]

#: Radius searches of :class:`BisectionProjector`.
SEARCHES = ("illinois", "halving", "paper")
#: Batch size from which the ray searches step all points in lockstep.
VECTOR_MIN = 8


class BisectionProjector(CBackend, Projector):
    """The paper's ray projection: radius search along directions from the tentative point.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        n_directions: ``M``, random unit directions per radius (``paper``), or
            the directions of the fan (``illinois``, ``halving``).
        max_iter: ``G_max``, radius bisection steps (per ray for the ray searches).
        eps_r: ``eps_r``, radius tolerance (A): the width of the final bracket.
        search: ``"illinois"`` (default), ``"halving"`` or ``"paper"`` (module doc).
        refine: Gradient rays of the ray searches (default 2; 0 for ``paper``).
        anchors: Initial anchor currents ``(k, 2)`` (default: the origin).
        max_anchors: Capacity of the anchor set.
        update_anchors: Add projected points to the anchors (Algorithm 2, line
            11). Off by default: then the projector is a pure function of its
            input (the same action at the same vd gives the same answer,
            whatever came before and in whatever order a batch lists it). On,
            it reproduces the paper's stateful Algorithm 2 (:meth:`reset`
            restores the initial anchors).
        seed: Seed of the random directions: the same set, drawn afresh from
            ``seed`` at every call (one draw per radius step, shared by the batch).
        backend: Who answers the search: ``"numpy"`` (default), ``"c"`` (the C
            export of this projector, compiled once into a cache and loaded with
            ctypes: :mod:`cisopt.projection.cbackend`; the default ``illinois``
            settings only, and a C compiler is needed) or ``"auto"`` (``"c"`` where
            a compiler is found and the settings allow it, else ``"numpy"``).
            Validation, the final check and the fallback stay the base class's,
            so both give the same results to round-off. :attr:`backend_used`
            says which one runs.

    Example:
        >>> p = BisectionProjector(n_directions=32, seed=0)
        >>> r = p.project_currents([(171.5, 18.0, -8.7)])
        >>> bool(p.region.is_safe(r.op)[0])
        True
    """

    name = "bisection"
    fallback_method = None

    def __init__(
        self,
        *args,
        n_directions: int = 16,
        max_iter: int = 30,
        eps_r: float = 5e-3,
        anchors: np.ndarray | None = None,
        max_anchors: int = 16,
        update_anchors: bool = False,
        seed: int = 0,
        search: str = "illinois",
        refine: int | None = None,
        backend: str = "numpy",
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        if n_directions < 0 or max_iter < 1 or not eps_r > 0 or max_anchors < 1:
            raise InvalidParameterError(
                "need n_directions >= 0, max_iter >= 1, eps_r > 0 and max_anchors >= 1; got "
                f"{n_directions}, {max_iter}, {eps_r}, {max_anchors}"
            )
        self.n_directions = int(n_directions)
        #: Rounds of the fan check of the ray searches (see :meth:`_rays_one`).
        self.fan_rounds = 2
        self.max_iter = int(max_iter)
        self.eps_r = float(eps_r)
        self.max_anchors = int(max_anchors)
        self.update_anchors = bool(update_anchors)
        self.seed = seed
        if search not in SEARCHES:
            raise InvalidParameterError(f"search must be one of {SEARCHES}; got {search!r}")
        self.search = search
        if refine is not None and (refine < 0 or (refine and search == "paper")):
            raise InvalidParameterError(
                f"refine must be an integer >= 0, and 0 for search='paper' (Algorithm 1 has no "
                f"refinement step); got {refine!r}")
        self.refine = (0 if search == "paper" else 2) if refine is None else int(refine)
        # the fixed fan of the ray searches: evenly spaced, at a seeded random rotation
        rot = np.random.default_rng(seed).uniform(0.0, 2 * np.pi / max(self.n_directions, 1))
        ang = rot + 2 * np.pi * np.arange(self.n_directions) / max(self.n_directions, 1)
        self._fan = np.column_stack([np.cos(ang), np.sin(ang)])
        self._initial_anchors = (
            np.zeros((1, 2)) if anchors is None else np.asarray(anchors, float).reshape(-1, 2)
        )
        self.reset()
        self._set_backend(backend)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(search={self.search!r}, backend={self.backend!r}, "
                f"backend_used={self.backend_used!r})")

    def reset(self) -> None:
        """Restore the initial anchors and the random stream (what ``update_anchors`` changes)."""
        self.anchors = self._initial_anchors.copy()
        self.rng = np.random.default_rng(self.seed)

    def _admissible_batch(self, vd: np.ndarray, pts: np.ndarray, b: Bounds) -> np.ndarray:
        """Admissibility of candidates ``pts`` (m, c, 2) of m points in one DNN2 call."""
        m, c, _ = pts.shape
        inside = b.contains(pts)
        margin = np.full((m, c), -np.inf)
        if inside.any():
            vds = np.broadcast_to(vd[:, None], (m, c))
            margin[inside] = self.margin(vds[inside], pts[inside])
        return margin

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        if self._clib is not None:
            return self._project_c(i_u, b)
        if self.search == "paper":
            return self._project_paper(i_u, b)
        return self._project_rays(i_u, b)

    def _project_paper(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        """Algorithm 1 on the batch (``search="paper"``)."""
        n = i_u.shape[0]
        out = i_u.copy()
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        ok = np.ones(n, dtype=bool)
        reason = [""] * n
        anchors = self.anchors
        # the tentative point and every anchor at each point's vd: one DNN2 call
        pts = np.concatenate([i_u[:, None, :], np.broadcast_to(anchors, (n, *anchors.shape))],
                             axis=1)
        marg_all = self._admissible_batch(b.vd, pts, b)
        evals += pts.shape[1]
        todo = np.flatnonzero(marg_all[:, 0] < 0.0)
        if todo.size == 0:
            return HookResult(out, ok, evals, iters, reason)
        bt = b[todo]
        u = i_u[todo]
        m = todo.size
        # 1. reference: nearest admissible anchor at this vd
        adm = marg_all[todo, 1:] >= 0.0
        dist = np.linalg.norm(anchors[None] - u[:, None], axis=2)
        dist = np.where(adm, dist, np.inf)
        has_ref = np.isfinite(dist).any(axis=1)
        kref = np.argmin(dist, axis=1)
        proj = anchors[kref].copy()
        r_ref = np.where(has_ref, dist[np.arange(m), kref], 0.0)
        to_anchor = anchors[None] - u[:, None]  # (m, k, 2)
        nrm = np.linalg.norm(to_anchor, axis=2, keepdims=True)
        anc_dirs = np.where(nrm > 0, to_anchor / np.where(nrm > 0, nrm, 1.0), 0.0)
        self._search_paper(u, bt, anc_dirs, proj, r_ref, has_ref, todo, evals, iters)
        out[todo] = proj
        for j, k in enumerate(todo):
            if not has_ref[j]:
                ok[k] = False
                reason[k] = "bisection: no admissible anchor at this vd"
        if self.update_anchors and has_ref.any():
            new = proj[has_ref]
            self.anchors = np.concatenate([anchors, new])[-self.max_anchors :]
            if not np.any(np.all(self.anchors == 0.0, axis=1)):
                # keep the origin as the anchor of last resort
                self.anchors = np.concatenate([np.zeros((1, 2)), self.anchors[1:]])
        return HookResult(out, ok, evals, iters, reason)

    # ------------------------------------------------------------ searches
    def _search_paper(self, u, bt, anc_dirs, proj, r_hi, active, todo, evals, iters) -> None:
        """Algorithm 1 as printed: radius halving, fresh random directions at every radius."""
        # stateless by default: the same directions at every call (paper mode: one stream)
        rng = self.rng if self.update_anchors else np.random.default_rng(self.seed)
        m, n_anc = anc_dirs.shape[:2]
        vd = bt.vd
        r_lo = np.zeros(m)
        r_hi = r_hi.copy()
        dirs = np.empty((m, n_anc + self.n_directions, 2))
        dirs[:, :n_anc] = anc_dirs
        active = active.copy()
        for _g in range(self.max_iter):
            active &= (r_hi - r_lo) >= self.eps_r
            if not active.any():
                break
            r = 0.5 * (r_lo + r_hi)
            ang = rng.uniform(0.0, 2 * np.pi, self.n_directions)
            dirs[:, n_anc:, 0] = np.cos(ang)
            dirs[:, n_anc:, 1] = np.sin(ang)
            a_idx = np.flatnonzero(active)
            cand = u[a_idx, None, :] + r[a_idx, None, None] * dirs[a_idx]
            marg = self._admissible_batch(vd[a_idx], cand, bt[a_idx])
            evals[todo[a_idx]] += cand.shape[1]
            iters[todo[a_idx]] += 1
            found = (marg >= 0.0).any(axis=1)
            best = np.argmax(marg, axis=1)
            sel_f = a_idx[found]
            proj[sel_f] = cand[found, best[found]]
            r_hi[sel_f] = r[sel_f]
            r_lo[a_idx[~found]] = r[a_idx[~found]]

    def _net(self) -> RayNet:
        net = self.__dict__.get("_ray_net")
        if net is None or net[0] is not self.region:
            net = self.__dict__["_ray_net"] = (
                self.region, RayNet(self.region, self.logit_tau + self.logit_margin))
        return net[1]

    def _project_rays(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        """The ray searches of ``search="illinois"`` and ``"halving"`` (see the class doc).

        Below :data:`VECTOR_MIN` points each point is searched on its own with
        Python floats around one network evaluation per step; from it on, all
        points step in lockstep with one batched evaluation per step. The two
        agree to the rounding of the batched matrix products.
        """
        n = i_u.shape[0]
        net = self._net()
        box = np.column_stack([np.maximum(b.id_lo, net.dom[0]), np.minimum(b.id_hi, net.dom[1]),
                               np.maximum(-b.iq_max, net.dom[2]),
                               np.minimum(b.iq_max, net.dom[3])])
        if n >= VECTOR_MIN:
            out, ok, evals, iters = self._rays_many(net, i_u, b.vd, box, b.i_max)
        else:
            out = i_u.copy()
            ok = np.ones(n, dtype=bool)
            evals = np.zeros(n, dtype=int)
            iters = np.zeros(n, dtype=int)
            for k in range(n):
                x, ok[k], evals[k], iters[k] = self._rays_one(
                    net, float(i_u[k, 0]), float(i_u[k, 1]), float(b.vd[k]),
                    tuple(box[k].tolist()), b.i_max)
                out[k] = x
        reason = ["" if g else "bisection: no admissible anchor at this vd" for g in ok]
        if self.update_anchors and ok.any():
            self._add_anchors(out[ok & np.any(out != i_u, axis=1)])
        return HookResult(out, ok, evals, iters, reason)

    def _project_c(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        """The ray search by the compiled library (``backend="c"``): :meth:`_rays_one` in C.

        A point where the numpy search raises (a division by zero the C search
        reports as code 2) is searched by numpy, so that it fails the same way.
        """
        lib, n = self._clib, i_u.shape[0]
        if n == 1:
            ok, x0, x1, ev, it = lib.search_one(
                float(i_u[0, 0]), float(i_u[0, 1]), float(b.vd[0]), float(b.id_lo[0]),
                float(b.id_hi[0]), float(b.iq_max[0]), float(b.i_max))
            if ok == 2:
                return self._project_rays(i_u, b)
            return HookResult(np.array([[x0, x1]]), np.array([ok == 1]), np.array([ev]),
                              np.array([it]),
                              ["" if ok == 1 else "bisection: no admissible anchor at this vd"])
        out, code, evals, iters = lib.search_many(i_u, b.vd, b.id_lo, b.id_hi, b.iq_max,
                                                  b.i_max)
        ok = code == 1
        reason = ["" if g else "bisection: no admissible anchor at this vd" for g in ok]
        for k in np.flatnonzero(code == 2):
            try:
                h = self._project_rays(i_u[k:k + 1], b[np.array([k])])
                out[k], ok[k], evals[k], iters[k] = h.i[0], h.ok[0], h.evals[0], h.iterations[0]
                reason[k] = h.reason[0]
            except Exception as exc:  # as the base class reports a raised search
                out[k], ok[k], evals[k], iters[k] = i_u[k], False, 0, 0
                reason[k] = f"{self.name}: {type(exc).__name__}: {exc}"
        return HookResult(out, ok, evals, iters, reason)

    def _add_anchors(self, new: np.ndarray) -> None:
        """Algorithm 2, line 11: projected points join the anchors (first in, first out)."""
        if new.size == 0:
            return
        self.anchors = np.concatenate([self.anchors, new])[-self.max_anchors :]
        if not np.any(np.all(self.anchors == 0.0, axis=1)):
            # keep the origin as the anchor of last resort
            self.anchors = np.concatenate([np.zeros((1, 2)), self.anchors[1:]])

    def _rays_one(self, net: RayNet, u0: float, u1: float, vd: float,
                  box: tuple[float, float, float, float], R: float):
        """One point: the anchor ray, then ``refine`` normal rays. Python floats."""
        eps, halving, it_max = self.eps_r, self.search == "halving", self.max_iter
        if not net.vd_lo <= vd <= net.vd_hi:
            return (u0, u1), False, 0, 0
        c = net.const(vd)
        a = net.pre(c, u0, u1)
        evals = iters = 0
        inside_u = (box[0] <= u0 <= box[1] and box[2] <= u1 <= box[3]
                    and u0 * u0 + u1 * u1 <= R * R)
        mu = -math.inf
        if inside_u:
            mu = net.at(a)
            evals += 1
            if mu >= FEAS_TOL:
                return (u0, u1), True, evals, iters
        else:
            # 0. the ray to the nearest point of the bounds: if that point is admissible,
            # it is the nearest admissible point
            q0, q1 = nearest_in_bounds(u0, u1, box, R)
            mq = net.at(net.pre(c, q0, q1))
            evals += 1
            if mq >= FEAS_TOL:
                return (q0, q1), True, evals, iters
        # 1. the nearest anchor admissible at this vd, and the ray to it
        best, ref, m_ref = math.inf, None, 0.0
        for p0, p1 in self.anchors.tolist():
            dist = math.sqrt((p0 - u0) ** 2 + (p1 - u1) ** 2)
            if dist >= best or not (box[0] <= p0 <= box[1] and box[2] <= p1 <= box[3]
                                    and p0 * p0 + p1 * p1 <= R * R):
                continue
            mp = net.at(net.pre(c, p0, p1))
            evals += 1
            if mp >= FEAS_TOL:
                best, ref, m_ref = dist, (p0, p1), mp
        if ref is None:
            return (u0, u1), False, evals, iters
        r = best
        d0, d1 = (ref[0] - u0) / r, (ref[1] - u1) / r
        x = ref
        f_hi = m_ref
        for step in range(1 + self.refine):
            B = d0 * net.w_id + d1 * net.w_iq
            t_in, t_out = interval(u0, u1, d0, d1, box, R)

            f = _score_one(net, a, B, t_in, t_out)

            if step > 0:  # the normal ray must be admissible at the present radius
                f_hi, ev = f(r)
                evals += ev
                if f_hi < FEAS_TOL:
                    break
            f_lo = mu if inside_u else outside_score(0.0, t_in, t_out)
            r2, moved, ev, it = root(f, 0.0, r, f_lo, f_hi, eps=eps, max_iter=it_max,
                                     halving=halving, entry=t_in)
            evals += ev
            iters += it
            if step == 0:
                if moved:
                    x, r = (u0 + r2 * d0, u1 + r2 * d1), r2
            elif moved and r2 < r - eps:
                x, r = (u0 + r2 * d0, u1 + r2 * d1), r2
            else:
                break
            if step == self.refine:
                break
            # the next ray: along the gradient at the present answer
            _, g0, g1 = net.grad(net.pre(c, x[0], x[1]))
            evals += 1
            gn = math.sqrt(g0 * g0 + g1 * g1)
            if not gn > 0.0:
                break
            d0, d1 = g0 / gn, g1 / gn
        # 3. the fan: any direction admissible just inside the present radius?
        for _ in range(self.fan_rounds if self.n_directions else 0):
            rho = r - 2.0 * eps
            if rho <= eps:
                break
            found, fd, f_rho = self._fan_pick(net, c[None], np.array([[u0, u1]]),
                                              np.array([rho]), np.array([box]), R)
            evals += self.n_directions
            if not found[0]:
                break
            d0, d1 = fd[0].tolist()
            B = d0 * net.w_id + d1 * net.w_iq
            t_in, t_out = interval(u0, u1, d0, d1, box, R)

            f = _score_one(net, a, B, t_in, t_out)

            f_lo = mu if inside_u else outside_score(0.0, t_in, t_out)
            r2, _, ev, it = root(f, 0.0, rho, f_lo, float(f_rho[0]), eps=eps,
                                 max_iter=it_max, halving=halving, entry=t_in)
            evals += ev
            iters += it
            x, r = (u0 + r2 * d0, u1 + r2 * d1), r2
        return x, True, evals, iters

    def _fan_pick(self, net: RayNet, C: np.ndarray, u: np.ndarray, rho: np.ndarray,
                  box: np.ndarray, R: float):
        """The fan's most admissible direction at radius ``rho`` around each ``u`` (one call).

        Returns ``(found, direction, score)`` per point: whether some direction
        of the fan is admissible at ``rho``, the one of largest margin, and its
        margin.
        """
        m, M = u.shape[0], self._fan.shape[0]
        pts = u[:, None, :] + rho[:, None, None] * self._fan  # (m, M, 2)
        p0, p1 = pts[..., 0], pts[..., 1]
        inb = ((box[:, 0:1] <= p0) & (p0 <= box[:, 1:2]) & (box[:, 2:3] <= p1)
               & (p1 <= box[:, 3:4]) & (p0 * p0 + p1 * p1 <= R * R))
        sc = np.full((m, M), -np.inf)
        if inb.any():
            pre = C[:, None, :] + p0[..., None] * net.w_id + p1[..., None] * net.w_iq
            sc[inb] = net.at_many(pre[inb])
        k = np.argmax(sc, axis=1)
        best = sc[np.arange(m), k]
        return best >= FEAS_TOL, self._fan[k], best

    def _rays_many(self, net: RayNet, i_u: np.ndarray, vd: np.ndarray, box: np.ndarray,
                   R: float):
        """:meth:`_rays_one` for many points in lockstep (one batched evaluation per step)."""
        eps, halving, it_max = self.eps_r, self.search == "halving", self.max_iter
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        u0, u1 = i_u[:, 0], i_u[:, 1]
        in_vd = (vd >= net.vd_lo) & (vd <= net.vd_hi)
        ok[~in_vd] = False
        C = vd[:, None] * net.w_vd + net.b0
        A = C + u0[:, None] * net.w_id + u1[:, None] * net.w_iq
        inside_u = (in_vd & (box[:, 0] <= u0) & (u0 <= box[:, 1]) & (box[:, 2] <= u1)
                    & (u1 <= box[:, 3]) & (u0 * u0 + u1 * u1 <= R * R))
        mu = np.full(n, -np.inf)
        if inside_u.any():
            mu[inside_u] = net.at_many(A[inside_u])
            evals[inside_u] += 1
        # 0. outside the bounds: the nearest point of the bounds, if admissible
        outb = np.flatnonzero(in_vd & ~inside_u)
        if outb.size:
            q = np.array([nearest_in_bounds(float(i_u[k, 0]), float(i_u[k, 1]),
                                            tuple(box[k].tolist()), R) for k in outb])
            mq = net.at_many(C[outb] + q[:, 0:1] * net.w_id + q[:, 1:2] * net.w_iq)
            evals[outb] += 1
            hit = mq >= FEAS_TOL
            out[outb[hit]] = q[hit]
            mu[outb[hit]] = np.inf  # done
        todo = np.flatnonzero(in_vd & ~(mu >= FEAS_TOL))
        if todo.size == 0:
            return out, ok, evals, iters
        # 1. the nearest admissible anchor (anchors in the order of _rays_one)
        P = self.anchors
        u = i_u[todo]
        bx = box[todo]
        dist = np.sqrt((P[None, :, 0] - u[:, 0:1]) ** 2 + (P[None, :, 1] - u[:, 1:2]) ** 2)
        inb = ((bx[:, 0:1] <= P[:, 0]) & (P[:, 0] <= bx[:, 1:2]) & (bx[:, 2:3] <= P[:, 1])
               & (P[:, 1] <= bx[:, 3:4]) & (P[:, 0] ** 2 + P[:, 1] ** 2 <= R * R))
        mp = np.full(dist.shape, -np.inf)
        if inb.any():
            pre = C[todo][:, None, :] + P[:, 0, None] * net.w_id + P[:, 1, None] * net.w_iq
            mp[inb] = net.at_many(pre[inb])
        # _rays_one evaluates an anchor only if nearer than the best so far
        best = np.full(todo.size, np.inf)
        m_ref = np.zeros(todo.size)
        kref = np.full(todo.size, -1)
        for k in range(P.shape[0]):
            cand = inb[:, k] & (dist[:, k] < best)
            evals[todo[cand]] += 1
            take = cand & (mp[:, k] >= FEAS_TOL)
            best[take], m_ref[take], kref[take] = dist[take, k], mp[take, k], k
        has = kref >= 0
        ok[todo[~has]] = False
        g = np.flatnonzero(has)
        todo, u, bx, best, m_ref, kref = todo[g], u[g], bx[g], best[g], m_ref[g], kref[g]
        if todo.size == 0:
            return out, ok, evals, iters
        Au, Cu, mu_t, ins = A[todo], C[todo], mu[todo], inside_u[todo]
        r = best.copy()
        ref = P[kref]
        d = (ref - u) / r[:, None]
        x = ref.copy()
        f_hi = m_ref.copy()
        live = np.arange(todo.size)  # points whose search goes on
        for step in range(1 + self.refine):
            B = d[live, 0:1] * net.w_id + d[live, 1:2] * net.w_iq
            t_in, t_out = intervals(u[live], d[live], bx[live], R)
            Al = Au[live]

            f = _scores_many(net, Al, B, t_in, t_out)

            if step > 0:
                fh, ev = f(np.arange(live.size), r[live])
                evals[todo[live]] += ev
                keep = fh >= FEAS_TOL
                live, B, t_in, t_out, Al = live[keep], B[keep], t_in[keep], t_out[keep], Al[keep]
                f_hi[live] = fh[keep]
                if live.size == 0:
                    break

                f = _scores_many(net, Al, B, t_in, t_out)

            f_lo = np.where(ins[live], mu_t[live], KAPPA * np.minimum(-t_in, t_out))
            r2, moved, ev, it = roots(f, np.zeros(live.size), r[live], f_lo, f_hi[live],
                                      eps=eps, max_iter=it_max, halving=halving, entry=t_in)
            evals[todo[live]] += ev
            iters[todo[live]] += it
            if step == 0:
                better = moved
            else:
                better = moved & (r2 < r[live] - eps)
            lb = live[better]
            x[lb] = u[lb] + r2[better, None] * d[lb]
            r[lb] = r2[better]
            live = lb if step > 0 else live
            if step == self.refine or live.size == 0:
                break
            _, grad = net.grads(Cu[live] + x[live, 0:1] * net.w_id + x[live, 1:2] * net.w_iq)
            evals[todo[live]] += 1
            gn = np.sqrt(grad[:, 0] * grad[:, 0] + grad[:, 1] * grad[:, 1])
            pos = gn > 0.0
            live, grad, gn = live[pos], grad[pos], gn[pos]
            d[live] = grad / gn[:, None]
            if live.size == 0:
                break
        # 3. the fan, as in _rays_one
        live = np.arange(todo.size)
        for _ in range(self.fan_rounds if self.n_directions else 0):
            rho = r[live] - 2.0 * eps
            live, rho = live[rho > eps], rho[rho > eps]
            if live.size == 0:
                break
            found, fd, f_rho = self._fan_pick(net, Cu[live], u[live], rho, bx[live], R)
            evals[todo[live]] += self.n_directions
            live, rho, fd, f_rho = live[found], rho[found], fd[found], f_rho[found]
            if live.size == 0:
                break
            B = fd[:, 0:1] * net.w_id + fd[:, 1:2] * net.w_iq
            t_in, t_out = intervals(u[live], fd, bx[live], R)
            Al = Au[live]

            f = _scores_many(net, Al, B, t_in, t_out)

            f_lo = np.where(ins[live], mu_t[live], KAPPA * np.minimum(-t_in, t_out))
            r2, _, ev, it = roots(f, np.zeros(live.size), rho, f_lo, f_rho, eps=eps,
                                  max_iter=it_max, halving=halving, entry=t_in)
            evals[todo[live]] += ev
            iters[todo[live]] += it
            x[live] = u[live] + r2[:, None] * fd
            r[live] = r2
        out[todo] = x
        return out, ok, evals, iters


def _scores_many(net: RayNet, A: np.ndarray, B: np.ndarray, t_in: np.ndarray,
                 t_out: np.ndarray):
    """The score of rays ``(A, B)`` with bounds intervals ``[t_in, t_out]``, for :func:`roots`.

    ``f(idx, t)``: the margin where ray ``idx`` is inside its interval at ``t``
    (one batched network call), ``KAPPA`` times minus the distance outside.
    """
    def f(idx: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ti, to = t_in[idx], t_out[idx]
        inside = (ti <= t) & (t <= to)
        s = KAPPA * np.minimum(t - ti, to - t)
        if inside.any():
            s[inside] = net.values(A[idx[inside]], B[idx[inside]], t[inside])
        return s, inside.astype(int)

    return f


def _score_one(net: RayNet, a: np.ndarray, B: np.ndarray, t_in: float, t_out: float):
    """:func:`_scores_many` of one ray, with Python floats, for :func:`root`."""
    def f(t: float) -> tuple[float, int]:
        if t_in <= t <= t_out:
            return net.value(a, B, t), 1
        return outside_score(t, t_in, t_out), 0

    return f
