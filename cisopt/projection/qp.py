r"""`qp`: locally linearized projection, OSQP in an SQP loop.

At iterate ``i_k`` the DNN2 logit is linearized,
``g(i) ~ g(i_k) + grad g(i_k) (i - i_k)``, and the QP

.. math::

    \min_i \|i - i_u\|^2 \ \text{s.t.}\ g(i_k) + \nabla g(i_k)^T (i - i_k) \ge \delta,\
    \text{box},\ n_j^T i \le i_{max}\cos(\pi/N)\ (j = 1..N)

is solved by OSQP inside a trust region ``|i - i_k|_inf <= Delta`` (the
logit saturates far from the boundary, where its linearization predicts the
boundary much too far away; ``Delta`` doubles after a step that increased
the logit and halves otherwise); the current-limit circle is replaced by the inscribed
regular N-gon (conservative: every QP point satisfies the exact limit; it
gives up at most ``i_max (1 - cos(pi/N))``, 0.024 A for N = 64 and 20 A).
The new point is re-checked with DNN2 and the loop repeats until the step is
below ``tol`` with a DNN2-feasible point. If the last iterate is infeasible
the demanded margin ``delta`` is raised and, failing that, the point is
backtracked by bisection towards the best feasible point seen (or the
admissible origin). OSQP is set up once (fixed sparsity: one linearized row,
two box rows, N polygon rows); each QP only updates ``q``, the first row of
``A`` and the bounds, and warm-starts.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from cisopt.projection.base import Bounds, HookResult, Projector

__all__ = ["QPProjector"]


class QPProjector(Projector):
    """Sequential linearized QP projection with OSQP.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        max_sqp: SQP iterations.
        polygon: Sides N of the inscribed current-limit polygon.
        delta: Initial margin (logit units) demanded of the linearized row.
        tol: Step tolerance (A).
        trust_radius: Initial trust-region half-width (A).
        seed_on_segment: Start the SQP where the segment from the tentative
            point to the origin crosses the DNN2 boundary (else at the
            A_op-clipped tentative point).

    Example:
        >>> r = QPProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name
        'PROJECTED'
    """

    name = "qp"

    def __init__(self, *args, max_sqp: int = 30, polygon: int = 64, delta: float = 1e-4,
                 tol: float = 1e-6, trust_radius: float = 2.0, seed_on_segment: bool = True,
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        import osqp

        self.max_sqp, self.delta, self.tol = int(max_sqp), float(delta), float(tol)
        self.trust_radius = float(trust_radius)
        self.seed_on_segment = bool(seed_on_segment)
        ang = (np.arange(polygon) + 0.5) * 2 * np.pi / polygon
        normals = np.column_stack([np.cos(ang), np.sin(ang)])
        self._poly_rhs = self.limits.i_max * np.cos(np.pi / polygon)
        A = np.vstack([[1.0, 1.0], np.eye(2), normals])
        self._A = sp.csc_matrix(A)
        self._m = A.shape[0]
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(2.0 * np.eye(2)), np.zeros(2), self._A,
            np.full(self._m, -np.inf), np.full(self._m, np.inf),
            verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=False, max_iter=4000,
            warm_starting=True,
        )
        self._status_solved = osqp.SolverStatus.OSQP_SOLVED.value
        # CSC data order of the first row's two entries (column-major)
        self._row0 = [int(np.flatnonzero((self._A.indices == 0) &
                                         (np.arange(self._A.nnz) >= self._A.indptr[c])
                                         & (np.arange(self._A.nnz) < self._A.indptr[c + 1]))[0])
                      for c in range(2)]

    def _qp(self, i_u, x_k, g_k, grad, lo, hi, delta, radius):
        Ax = self._A.data.copy()
        Ax[self._row0[0]], Ax[self._row0[1]] = grad
        lo_t = np.maximum(lo, x_k - radius)
        hi_t = np.minimum(hi, x_k + radius)
        lower = np.concatenate([[delta - g_k + grad @ x_k], lo_t, np.full(self._m - 3, -np.inf)])
        upper = np.concatenate([[np.inf], hi_t, np.full(self._m - 3, self._poly_rhs)])
        self._solver.update(q=-2.0 * i_u, Ax=Ax, l=lower, u=upper)
        self._solver.warm_start(x=x_k)
        res = self._solver.solve(raise_error=False)
        if res.info.status_val != self._status_solved:
            # the linearized row cannot be met inside the trust region: take the
            # steepest-ascent step of length `radius` instead
            gn = np.hypot(*grad)
            if gn == 0 or not np.isfinite(gn):
                return res.x, False, res.info.iter
            x = np.clip(x_k + radius * grad / gn, lo, hi)
            nrm = np.hypot(*x)
            if nrm > self._poly_rhs:
                x *= self._poly_rhs / nrm
            return x, True, res.info.iter
        return res.x, True, res.info.iter

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.ones(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        raw_ok = b.contains(i_u) & (self.logit(b.vd, i_u) >= 0.0)
        for k in np.flatnonzero(~raw_ok):
            vd = b.vd[k : k + 1]
            lo = np.array([b.id_lo[k], -b.iq_max[k]])
            hi = np.array([b.id_hi[k], b.iq_max[k]])
            x = np.clip(i_u[k], lo, hi)
            nrm = np.hypot(*x)
            if nrm > self._poly_rhs:
                x *= self._poly_rhs / nrm
            # Seed: where the segment from the clipped point to the (admissible)
            # origin crosses the DNN2 boundary - a point where the linearization
            # is accurate. Without it the saturated logit far from the boundary
            # sends the SQP to distant boundary pieces.
            if self.seed_on_segment and self.logit(vd, x[None])[0] < 0:
                x_seed, e, good = self.bisect_to_feasible(vd, x, None, b[k])
                evals[k] += e
                if good:
                    x = x_seed
            best_feasible = None
            delta = self.delta
            radius = self.trust_radius
            g_prev = -np.inf
            solved_any = False
            for _ in range(self.max_sqp):
                g, grad = self.region.grad_logit(np.array([[vd[0], *x]]))
                g = float(g[0]) - self.logit_tau
                grad = grad[0, 1:3]
                evals[k] += 1
                if g >= 0 and (best_feasible is None or
                               np.hypot(*(x - i_u[k])) < np.hypot(*(best_feasible - i_u[k]))):
                    best_feasible = x.copy()
                if g < 0 and g <= g_prev:
                    radius *= 0.5
                elif g > g_prev:
                    radius = min(2.0 * radius, 4.0 * self.limits.i_max)
                g_prev = g
                x_new, solved, it = self._qp(i_u[k], x, g, grad, lo, hi, delta, radius)
                iters[k] += int(it)
                if not solved or not np.all(np.isfinite(x_new)):
                    break
                solved_any = True
                step = np.hypot(*(x_new - x))
                x = x_new
                if step < self.tol:
                    g_new = float(self.logit(vd, x[None])[0])
                    evals[k] += 1
                    if g_new >= 0:
                        break
                    delta = max(4 * delta, -2 * g_new)  # demand more margin and continue
            g_fin = float(self.logit(vd, x[None])[0])
            evals[k] += 1
            if g_fin < 0 or not solved_any:
                x, e, good = self.bisect_to_feasible(vd, x, best_feasible, b[k])
                evals[k] += e
                if not good:
                    ok[k] = False
                    reason[k] = "qp: OSQP failed" if not solved_any else \
                        "qp: no DNN2-feasible point after SQP and backtracking"
            out[k] = x
        return HookResult(out, ok, evals, iters, reason)
