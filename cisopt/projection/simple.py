"""The two filters without stability: `none` (action box) and `limits` (A_op by cvxpy)."""

from __future__ import annotations

import numpy as np

from cisopt.projection.base import Bounds, Guarantee, HookResult, Projector

__all__ = ["NoFilter", "LimitsProjector"]


class NoFilter(Projector):
    """``none``: clip to the action box |P| <= Pmax, |Q| <= Qmax only.

    The no-filter baseline: it enforces neither the current limit nor the SOC
    bounds nor stability, and says so in its guarantee (``BOX``).

    Example:
        >>> NoFilter().project([(5000.0, 0.0)], 150.0).action.tolist()
        [[3000.0, 0.0]]
    """

    name = "none"
    guarantee = Guarantee.BOX
    fallback_method = None

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:  # pragma: no cover
        raise NotImplementedError("the box clip is done in Projector.project")


class LimitsProjector(Projector):
    """``limits``: Euclidean projection onto A_op alone, solved by cvxpy.

    ``min ||i - i_u||^2  s.t.  id_lo <= id <= id_hi, |iq| <= iq_max,
    ||i||_2 <= i_max`` - the current limit as the exact second-order cone.
    This is the paper's "ESS without stability consideration" filter and the
    first stage other filters may reuse. The cvxpy problem is built once with
    parameters (DPP) and solved by Clarabel; a failed solve falls back to the
    nearest point of the base class's lattice inside A_op (the origin, zero
    power, is always one).

    Example:
        >>> r = LimitsProjector().project([(3000.0, 3000.0)], 100.0)
        >>> [round(float(x), 3) for x in r.op[0, 1:]]
        [14.142, 14.142]
    """

    name = "limits"
    guarantee = Guarantee.LIMITS
    fallback_method = None

    def __init__(self, *args, solver: str = "CLARABEL", **kwargs) -> None:
        super().__init__(*args, **kwargs)
        import cvxpy as cp

        self._x = cp.Variable(2)
        self._iu = cp.Parameter(2)
        self._lo = cp.Parameter(2)
        self._hi = cp.Parameter(2)
        # the target set: A_op shrunk by CURRENT_MARGIN (the hook's bounds carry the box)
        cons = [self._x >= self._lo, self._x <= self._hi,
                cp.norm(self._x, 2) <= self.limits.i_max - self.current_margin]
        self._prob = cp.Problem(cp.Minimize(cp.sum_squares(self._x - self._iu)), cons)
        self._solver = solver

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        import cvxpy as cp

        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        inside = b.contains(i_u, tol=0.0)
        for k in np.flatnonzero(~inside):
            self._iu.value = i_u[k]
            self._lo.value = np.array([b.id_lo[k], -b.iq_max[k]])
            self._hi.value = np.array([b.id_hi[k], b.iq_max[k]])
            try:
                self._prob.solve(solver=self._solver)
            except cp.SolverError as exc:
                ok[k], reason[k] = False, f"cvxpy: {exc}"
                continue
            if self._prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                ok[k], reason[k] = False, f"cvxpy status {self._prob.status}"
                continue
            # into A_op exactly: the solver's round-off must not fail the final check
            out[k] = b[k].clip(np.asarray(self._x.value, dtype=float))
            iters[k] = int(self._prob.solver_stats.num_iters or 0)
        return HookResult(out, ok, np.zeros(n, dtype=int), iters, reason)
