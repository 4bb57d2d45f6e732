r"""`qp`: locally linearized projection, OSQP in an SQP loop.

At iterate ``i_k`` the DNN2 logit is linearized,
``g(i) ~ g(i_k) + grad g(i_k) (i - i_k)``, and the QP

.. math::

    \min_i \|i - i_u\|^2 \ \text{s.t.}\ g(i_k) + \nabla g(i_k)^T (i - i_k) \ge \delta,\
    \text{box},\ n_j^T i \le i_{max}\cos(\pi/N)\ (j = 1..N)

(with the current limit linearized too, see below) is solved by OSQP inside a
trust region ``|i - i_k|_inf <= Delta`` (the
logit saturates far from the boundary, where its linearization predicts the
boundary much too far away; ``Delta`` doubles after a step that increased
the logit and halves otherwise). The current-limit circle enters as its
tangent at the radial projection of the iterate, ``n_k^T i <= i_max`` with
``n_k = i_k / |i_k|`` - exact at convergence; a point outside the circle is
pulled back radially before it is used.
The new point is re-checked with DNN2 and the loop repeats until the step is
below ``tol`` with a DNN2-feasible point. If the last iterate is infeasible
the demanded margin ``delta`` is raised and, failing that, the point is
backtracked by bisection towards the best feasible point seen (or the
admissible origin). OSQP is set up once (fixed sparsity: one linearized row,
two box rows, one current-limit row); each QP only updates ``q``, the first
and last rows of ``A`` and the bounds, and warm-starts.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from cisopt.projection.base import Bounds, PointSolution, PointwiseProjector

__all__ = ["QPProjector"]


class QPProjector(PointwiseProjector):
    """Sequential linearized QP projection with OSQP.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        max_sqp: SQP iterations.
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

    def __init__(self, *args, max_sqp: int = 30, delta: float = 1e-4,
                 tol: float = 1e-6, trust_radius: float = 2.0, seed_on_segment: bool = True,
                 multistart: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._set_multistart(multistart)
        import osqp

        self.max_sqp, self.delta, self.tol = int(max_sqp), float(delta), float(tol)
        self.trust_radius = float(trust_radius)
        self.seed_on_segment = bool(seed_on_segment)
        self._i_lim = self.limits.i_max - self.current_margin  # the target disc
        A = np.vstack([[1.0, 1.0], np.eye(2), [1.0, 1.0]])
        self._A = sp.csc_matrix(A)
        self._m = A.shape[0]
        self._osqp = osqp
        self._setup()
        S = osqp.SolverStatus
        self._status_solved = {S.OSQP_SOLVED.value, S.OSQP_SOLVED_INACCURATE.value}
        self._status_infeasible = {S.OSQP_PRIMAL_INFEASIBLE.value,
                                   S.OSQP_PRIMAL_INFEASIBLE_INACCURATE.value}
        # CSC data positions of the linearized rows 0 (DNN2) and 3 (current limit)
        self._pos = {
            row: [int(self._A.indptr[c] + np.flatnonzero(
                self._A.indices[self._A.indptr[c]:self._A.indptr[c + 1]] == row)[0])
                  for c in range(2)]
            for row in (0, 3)
        }

    def _setup(self) -> None:
        """The OSQP workspace: set up once, then updated and warm-started per SQP step.

        Its answers vary in their last bits from run to run; every solution is
        therefore refined on its active constraints in closed form
        (:func:`_refine_active_set`), which makes the iterates, and the answer, a
        function of the input alone.
        """
        self._solver = self._osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(2.0 * np.eye(2)), np.zeros(2), self._A,
            np.full(self._m, -np.inf), np.full(self._m, np.inf),
            verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=False, max_iter=4000,
            warm_starting=True,
            # rho adapts every 25 iterations, not on a wall-clock estimate (OSQP's
            # default 0 times the setup): the same input gives the same iterates
            adaptive_rho_interval=25,
        )

    def _qp(self, i_u, x_k, g_k, grad, bk, delta, radius):
        lo = np.array([bk.id_lo[0], -bk.iq_max[0]])
        hi = np.array([bk.id_hi[0], bk.iq_max[0]])
        Ax = self._A.data.copy()
        (a0, a1), (c0, c1) = self._pos[0], self._pos[3]
        Ax[a0], Ax[a1] = grad
        nrm = np.hypot(*x_k)
        normal = x_k / nrm if nrm > 0 else np.array([1.0, 0.0])
        Ax[c0], Ax[c1] = normal
        lo_t = np.maximum(lo, x_k - radius)
        hi_t = np.minimum(hi, x_k + radius)
        lower = np.concatenate([[delta - g_k + grad @ x_k], lo_t, np.full(self._m - 3, -np.inf)])
        upper = np.concatenate([[np.inf], hi_t, np.full(self._m - 3, self._i_lim)])
        self._solver.update(q=-2.0 * i_u, Ax=Ax, l=lower, u=upper)
        self._solver.warm_start(x=x_k, y=np.zeros(self._m))  # duals from zero: no carried state
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        if res.info.status_val in self._status_solved:
            x = _refine_active_set(np.asarray(res.x, float), i_u, grad, lower[0], lo_t, hi_t,
                                   normal, self._i_lim)
            return bk.clip(x), True, res.info.iter, status
        if res.info.status_val in self._status_infeasible:
            # the linearized row cannot be met inside the trust region: take the
            # steepest-ascent step of length `radius` instead
            gn = np.hypot(*grad)
            if gn == 0 or not np.isfinite(gn):
                return res.x, False, res.info.iter, status
            return bk.clip(x_k + radius * grad / gn), True, res.info.iter, status
        return res.x, False, res.info.iter, status

    def _solve_point(self, i_u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        vd = bk.vd
        x = x0
        evals = iters = 0
        best_feasible = None
        delta = self.delta
        radius = self.trust_radius
        g_prev = -np.inf
        solved_any = False
        for k_sqp in range(self.max_sqp):
            g, grad = self.region.grad_logit(np.array([[vd[0], *x]]))
            g = float(g[0]) - self.logit_tau - self.logit_margin  # the target margin
            grad = grad[0, 1:3]
            evals += 1
            if g >= 0 and (best_feasible is None
                           or np.hypot(*(x - i_u)) < np.hypot(*(best_feasible - i_u))):
                best_feasible = x.copy()
            if g < 0 and g <= g_prev:
                radius *= 0.5
            elif g > g_prev:
                radius = min(2.0 * radius, 4.0 * self.limits.i_max)
            g_prev = g
            x_new, solved, it, status = self._qp(i_u, x, g, grad, bk, delta, radius)
            iters += int(it)
            if not solved or not np.all(np.isfinite(x_new)):
                # a failed solve (max_iter, non-optimal, NaN) ends the method here: the
                # point goes to the fallback chain, with the solver's status as the reason
                return PointSolution(x, False, evals, iters,
                                     f"qp: OSQP status {status!r} at SQP iteration {k_sqp}")
            solved_any = True
            step = np.hypot(*(x_new - x))
            x = x_new
            if step < self.tol:
                g_new = float(self.margin(vd, x[None])[0])
                evals += 1
                if g_new >= 0:
                    break
                delta = max(4 * delta, -2 * g_new)  # demand more margin and continue
        evals += 1
        if float(self.margin(vd, x[None])[0]) < 0 or not solved_any:
            x, e, found = self.bisect_to_feasible(vd, x, best_feasible, bk)
            evals += e
            if not found:
                return PointSolution(x, False, evals, iters,
                                     "qp: no DNN2-feasible point after SQP and backtracking")
        return PointSolution(x, True, evals, iters)


def _refine_active_set(x: np.ndarray, i_u: np.ndarray, grad: np.ndarray, g_lo: float,
                       low: np.ndarray, high: np.ndarray, normal: np.ndarray,
                       i_lim: float, tol: float = 1e-7) -> np.ndarray:
    """The exact solution of the 2-variable QP on the constraints OSQP found active.

    ``min |x - i_u|^2`` s.t. ``grad . x >= g_lo``, ``low <= x <= high``,
    ``normal . x <= i_lim``. OSQP's ADMM iterate agrees with the optimum only
    to its tolerance, and its last bits vary from run to run; the rows active
    at OSQP's answer (within ``tol``) define an equality-constrained problem
    whose solution is closed-form (one row: a projection onto a line; two: the
    intersection). It replaces OSQP's answer when it is feasible, so that the
    same input gives the same output to the bit. Otherwise OSQP's answer stays.
    """
    rows = [(grad, g_lo)] if abs(grad @ x - g_lo) <= tol * max(1.0, abs(g_lo)) else []
    for k in range(2):
        e = np.eye(2)[k]
        if abs(x[k] - low[k]) <= tol * max(1.0, abs(low[k])):
            rows.append((e, low[k]))
        elif abs(x[k] - high[k]) <= tol * max(1.0, abs(high[k])):
            rows.append((e, high[k]))
    if abs(normal @ x - i_lim) <= tol * max(1.0, i_lim):
        rows.append((normal, i_lim))
    if not rows:
        cand = i_u.copy()
    elif len(rows) == 1:
        a, c = rows[0]
        cand = i_u + (c - a @ i_u) / (a @ a) * a
    else:
        M = np.array([rows[0][0], rows[1][0]])
        if abs(np.linalg.det(M)) < 1e-12:
            return x
        cand = np.linalg.solve(M, np.array([rows[0][1], rows[1][1]]))
    feasible = (grad @ cand >= g_lo - tol and np.all(cand + tol >= low)
                and np.all(cand <= high + tol) and normal @ cand <= i_lim + tol)
    return cand if feasible and np.hypot(*(cand - x)) <= 1e-6 else x

