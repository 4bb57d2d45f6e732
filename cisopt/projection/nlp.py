r"""`nlp`: the projection as a nonlinear program, CasADi + IPOPT.

.. math::

    \min_{i}\ \|i - i_u\|^2 \quad\text{s.t.}\quad
    \mathrm{logit}\,\mathrm{DNN2}(v_d, i) \ge \mathrm{logit}\,\tau + \delta,\quad
    i_{d,lo} \le i_d \le i_{d,hi},\ |i_q| \le i_{q,max},\ i_d^2 + i_q^2 \le i_{max}^2

DNN2 enters as a CasADi expression of its weights
(:meth:`~cisopt.region.region.StabilityRegion.to_casadi`); exact derivatives
come from CasADi's AD. The solver is built once, with ``vd`` and the
tentative current as parameters; the box (which depends on vd and SOC) is
passed as variable bounds at each call. Each solve is warm-started where
the segment from the A_op-clipped tentative point to the origin crosses the
DNN2 boundary (a feasible point close to the answer).
A non-converged solve is reported (``ok = False``) and handled by the base
class's fallback chain.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cisopt.projection.base import Bounds, PointSolution, PointwiseProjector

__all__ = ["NLPProjector"]


class NLPProjector(PointwiseProjector):
    """CasADi/IPOPT projection on the differentiable DNN2.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        delta: Margin (logit units) demanded beyond ``logit tau``, so that the
            final DNN2 check passes despite solver tolerances.
        max_iter: IPOPT iteration limit.
        tol: IPOPT tolerance.

    Example:
        >>> r = NLPProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name
        'PROJECTED'
    """

    name = "nlp"

    def __init__(self, *args, delta: float = 1e-6, max_iter: int = 300, tol: float = 1e-8,
                 multistart: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._set_multistart(multistart)
        self._options = (float(delta), int(max_iter), float(tol))
        self._solvers: dict[int, Any] = {}
        self._build()

    def _region_changed(self) -> None:
        self._build()

    def _build(self) -> None:
        """The IPOPT solver of the present region (cached per region object)."""
        cached = self._solvers.get(id(self.region))
        if cached is not None and cached[0] is self.region:
            self._solver = cached[1]
            return
        import casadi as ca

        delta, max_iter, tol = self._options
        f = self.region.to_casadi()
        x = ca.SX.sym("x", 2)
        p = ca.SX.sym("p", 3)  # vd, iu_d, iu_q
        obj = ca.sumsqr(x - p[1:3])
        # the target set: DNN2 logit >= logit tau + LOGIT_MARGIN (+ delta), inside the disc
        # by CURRENT_MARGIN
        g = ca.vertcat(f(ca.vertcat(p[0], x)) - self.logit_tau - self.logit_margin,
                       ca.sumsqr(x))
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.acceptable_iter": 0,
            "ipopt.mu_strategy": "adaptive",
            # IPOPT's tolerances agree with the final check (CHECK_TOL): variable bounds
            # are not relaxed, the constraints are met to far below it
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.constr_viol_tol": 1e-10,
        }
        self._solver = ca.nlpsol("cis_projection", "ipopt", {"x": x, "p": p, "f": obj, "g": g},
                                 opts)
        self._solvers[id(self.region)] = (self.region, self._solver)
        self._lbg = np.array([float(delta), -np.inf])
        self._ubg = np.array([np.inf, (self.limits.i_max - self.current_margin) ** 2])

    def _solve_point(self, i_u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        lbx = [bk.id_lo[0], -bk.iq_max[0]]
        ubx = [bk.id_hi[0], bk.iq_max[0]]
        sol = self._solver(x0=x0, p=[bk.vd[0], *i_u], lbx=lbx, ubx=ubx,
                           lbg=self._lbg, ubg=self._ubg)
        st = self._solver.stats()
        evals = int(st.get("n_call_nlp_g", 0) or 0) + int(st.get("n_call_nlp_jac_g", 0) or 0)
        x = np.asarray(sol["x"], dtype=float).ravel()
        status = st.get("return_status", "unknown")
        finite = bool(np.all(np.isfinite(x)))
        good = bool(st.get("success", False)) and finite
        if good:
            why = ""
        elif not finite:
            why = f"IPOPT returned a non-finite solution (status {status})"
        else:
            why = f"IPOPT: {status}"
        return PointSolution(x, good, evals, int(st.get("iter_count", 0)), why)
