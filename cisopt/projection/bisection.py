"""`bisection`: the paper's CIS projection layer (Algorithm 1), batched.

For a tentative point ``o_u`` outside ``S_tau ∩ A_op``:

1. choose the reference ``o_ref``: the nearest anchor that is admissible at
   the measured ``vd`` (anchors are re-checked at every call, since a point
   admissible at one vd need not be at another); ``r_min = 0``,
   ``r_max = ||o_ref - o_u||``, the current projection is ``o_ref``;
2. for ``g = 0 .. G_max``: stop when ``r_max - r_min < eps_r``; otherwise test
   ``r = (r_min + r_max) / 2``: candidates on the circle of radius ``r``
   around ``o_u`` along the directions to every admissible anchor plus ``M``
   random unit directions; **all candidates of all points of the batch at
   this radius go through one DNN2 call**; if any candidate is admissible,
   the one with the largest DNN2 margin becomes the projection and
   ``r_max = r``, else ``r_min = r``;
3. the projected points join the anchor set (Algorithm 2, line 11; first in,
   first out beyond ``max_anchors``).

The search runs in the (id, iq) plane at the measured vd (see
:mod:`cisopt.projection.base` for why not the paper's 3-D sphere). The random
directions come from ``seed``; one set is drawn per radius step and shared by
the whole batch, so a batch and the same points one by one (from the same
state) give the same result.
"""

from __future__ import annotations

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import Bounds, HookResult, Projector

__all__ = ["BisectionProjector"]


class BisectionProjector(Projector):
    """The paper's outer radius bisection with inner direction search.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        n_directions: ``M``, random unit directions per radius.
        max_iter: ``G_max``, radius bisection steps.
        eps_r: ``eps_r``, radius tolerance (A).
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
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        if n_directions < 0 or max_iter < 1 or not eps_r > 0 or max_anchors < 1:
            raise InvalidParameterError(
                "need n_directions >= 0, max_iter >= 1, eps_r > 0 and max_anchors >= 1; got "
                f"{n_directions}, {max_iter}, {eps_r}, {max_anchors}"
            )
        self.n_directions = int(n_directions)
        self.max_iter = int(max_iter)
        self.eps_r = float(eps_r)
        self.max_anchors = int(max_anchors)
        self.update_anchors = bool(update_anchors)
        self.seed = seed
        self._initial_anchors = (
            np.zeros((1, 2)) if anchors is None else np.asarray(anchors, float).reshape(-1, 2)
        )
        self.reset()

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
        n = i_u.shape[0]
        out = i_u.copy()
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        ok = np.ones(n, dtype=bool)
        reason = [""] * n
        anchors = self.anchors
        # stateless by default: the same directions at every call (paper mode: one stream)
        rng = self.rng if self.update_anchors else np.random.default_rng(self.seed)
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
        vd = b.vd[todo]
        m = todo.size
        # 1. reference: nearest admissible anchor at this vd
        adm = marg_all[todo, 1:] >= 0.0
        dist = np.linalg.norm(anchors[None] - u[:, None], axis=2)
        dist = np.where(adm, dist, np.inf)
        has_ref = np.isfinite(dist).any(axis=1)
        kref = np.argmin(dist, axis=1)
        proj = anchors[kref].copy()
        r_lo = np.zeros(m)
        r_hi = np.where(has_ref, dist[np.arange(m), kref], 0.0)
        to_anchor = anchors[None] - u[:, None]  # (m, k, 2)
        nrm = np.linalg.norm(to_anchor, axis=2, keepdims=True)
        anc_dirs = np.where(nrm > 0, to_anchor / np.where(nrm > 0, nrm, 1.0), 0.0)
        n_anc = anc_dirs.shape[1]
        dirs = np.empty((m, n_anc + self.n_directions, 2))
        dirs[:, :n_anc] = anc_dirs
        active = has_ref.copy()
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
            marg = self._admissible_batch(vd[a_idx], cand, bt[a_idx] if m > 1 else bt)
            evals[todo[a_idx]] += cand.shape[1]
            iters[todo[a_idx]] += 1
            found = (marg >= 0.0).any(axis=1)
            best = np.argmax(marg, axis=1)
            sel_f = a_idx[found]
            proj[sel_f] = cand[found, best[found]]
            r_hi[sel_f] = r[sel_f]
            r_lo[a_idx[~found]] = r[a_idx[~found]]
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
