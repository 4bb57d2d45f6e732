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

import numpy as np

from cisopt.projection.base import Bounds, HookResult, Projector

__all__ = ["NLPProjector"]


class NLPProjector(Projector):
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
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        import casadi as ca

        f = self.region.to_casadi()
        x = ca.SX.sym("x", 2)
        p = ca.SX.sym("p", 3)  # vd, iu_d, iu_q
        obj = ca.sumsqr(x - p[1:3])
        g = ca.vertcat(f(ca.vertcat(p[0], x)) - self.logit_tau, ca.sumsqr(x))
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.acceptable_iter": 0,
            "ipopt.mu_strategy": "adaptive",
        }
        self._solver = ca.nlpsol("cis_projection", "ipopt", {"x": x, "p": p, "f": obj, "g": g},
                                 opts)
        self._lbg = np.array([float(delta), -np.inf])
        self._ubg = np.array([np.inf, self.limits.i_max**2])

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.ones(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        raw_ok = b.contains(i_u) & (self.logit(b.vd, i_u) >= 0.0)
        for k in np.flatnonzero(~raw_ok):
            lbx = [b.id_lo[k], -b.iq_max[k]]
            ubx = [b.id_hi[k], b.iq_max[k]]
            x0 = np.clip(i_u[k], lbx, ubx)
            nrm = np.hypot(*x0)
            if nrm > b.i_max:
                x0 *= b.i_max / nrm
            if self.logit(b.vd[k : k + 1], x0[None])[0] < 0:
                # start where the segment to the origin crosses the boundary
                x_seed, e, good = self.bisect_to_feasible(b.vd[k : k + 1], x0, None, b[k])
                evals[k] += e
                if good:
                    x0 = x_seed
            sol = self._solver(x0=x0, p=[b.vd[k], *i_u[k]], lbx=lbx, ubx=ubx,
                               lbg=self._lbg, ubg=self._ubg)
            st = self._solver.stats()
            iters[k] = int(st.get("iter_count", 0))
            evals[k] += int(st.get("n_call_nlp_g", 0) or 0)
            evals[k] += int(st.get("n_call_nlp_jac_g", 0) or 0)
            x = np.asarray(sol["x"], dtype=float).ravel()
            if not st.get("success", False) or not np.all(np.isfinite(x)):
                ok[k] = False
                reason[k] = f"IPOPT: {st.get('return_status', 'failed')}"
            out[k] = x
        return HookResult(out, ok, evals, iters, reason)
