r"""`nlp`: the projection as a nonlinear program, CasADi + IPOPT.

.. math::

    \min_{i}\ \|i - i_u\|^2 \quad\text{s.t.}\quad
    \mathrm{logit}\,\mathrm{DNN2}(v_d, i) \ge \mathrm{logit}\,\tau + \delta,\quad
    i_{d,lo} \le i_d \le i_{d,hi},\ |i_q| \le i_{q,max},\ i_d^2 + i_q^2 \le i_{max}^2

DNN2 enters as a CasADi MX expression of its weights (dense matrix-vector
products, the input standardization folded into the first layer); exact
first and second derivatives come from CasADi's AD on that graph, a few
dozen operations where the scalar SX expansion of the 64 x 64 layer has tens
of thousands. The solver is built once, with ``vd`` and the tentative current
as parameters; the box (which depends on vd and SOC) is passed as variable
bounds at each call, intersected with DNN2's domain box.

The problem is not convex (on the non-convex presets the unstable set bites
into the stable one), and IPOPT is an expensive local solver (on the order of
fifty DNN2 evaluations per call before its first iteration). So the search
for the right basin is the shared one of
:class:`~cisopt.projection.qp.NearestSearch` - the segment towards the origin
and a polar set of candidates, each in one batched DNN2 call, local solves by
the `qp` method's SQP (a few OSQP steps each) from the best candidates, a
ring check for a nearer basin - and IPOPT then solves the NLP once, from the
nearest local solution with the KKT multipliers of its active constraints
(the DNN2 row, the disc, the box faces; by least squares on the
stationarity condition there): a warm start at the answer, so with a tiny
initial barrier parameter (1e-10), decreased monotonically (IPOPT's adaptive
strategy costs more than it saves here), and IPOPT's warm-start
initialization with pushes off the bounds far below its tolerances (1e-12).
The search's SQP solves to a step of 1e-10 (a Newton step or two beyond the
`qp` method's 1e-6), and so IPOPT's own convergence test at its start
(iteration 0: the KKT error within ``tol``, the constraints within 1e-10)
passes on most projected actions: 96 % of the paper's 664 projected benchmark
actions end there, the others after one iteration. IPOPT's call then costs
what its set-up costs (about 0.44 ms here, ``benchmarks/nlp_floor.py``):
against 2.6 iterations on average with the search's DNN2-row multiplier
alone, a barrier parameter of 1e-6 and pushes of 1e-8, and one iteration with
the KKT multipliers and those pushes (the former settings; the cold solver,
for a start that is no KKT point, keeps that barrier parameter and those
pushes). Where IPOPT fails there, it
is started again from the best admissible candidate; a point where that
fails too is reported (``ok = False``, IPOPT's status as the reason) and
handled by the base class's fallback chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import Bounds, PointSolution
from cisopt.projection.cbackend import CBackend
from cisopt.projection.qp import NearestSearch, QPProjector
from cisopt.validate import finite_in_range, integer_in_range

__all__ = ["NLPProjector"]

#: Relative distance to a disc or box face within which a local solution's
#: constraint counts as active (for IPOPT's starting multipliers).
_ACTIVE = 1e-9
#: Logit distance to the target within which the DNN2 row counts as active there.
_ACTIVE_LOGIT = 1e-6
#: Stationarity residual, relative to the objective's gradient, above which a
#: search's answer is not taken for a KKT point (its multipliers not estimated).
_KKT_TOL = 1e-3


def _warm_start_pushes(push: float) -> dict[str, float]:
    """IPOPT's three warm-start pushes off the bounds (start, slacks, multipliers), all ``push``."""
    return {f"ipopt.warm_start_{k}_push": float(push)
            for k in ("bound", "slack_bound", "mult_bound")}


class _Ipopt:
    """The projector's two IPOPT solvers: from a KKT point (warm), and from any other start.

    ``solver(cold=..., **inputs)`` calls one; :meth:`stats` are the last call's.
    """

    def __init__(self, warm: Any, cold: Any) -> None:
        self.warm, self.cold, self._last = warm, cold, warm

    def __call__(self, *, cold: bool = False, **inputs: Any) -> Any:
        self._last = self.cold if cold else self.warm
        return self._last(**inputs)

    def stats(self) -> dict:
        return self._last.stats()


def _stationary_multipliers(grads: list[tuple[float, float]], r0: float,
                            r1: float) -> list[float]:
    """Least-squares ``lam`` of ``sum_i lam_i grads[i] = (r0, r1)`` (closed form for 1 or 2)."""
    if len(grads) == 1:
        (a0, a1), = grads
        n2 = a0 * a0 + a1 * a1
        return [(a0 * r0 + a1 * r1) / n2 if n2 > 0.0 else 0.0]
    if len(grads) == 2:
        (a0, a1), (b0, b1) = grads
        det = a0 * b1 - a1 * b0
        if abs(det) > 1e-12 * math.hypot(a0, a1) * math.hypot(b0, b1):
            return [(r0 * b1 - r1 * b0) / det, (a0 * r1 - a1 * r0) / det]
    A = np.array(grads, dtype=float).T
    return np.linalg.lstsq(A, np.array([r0, r1]), rcond=None)[0].tolist()


@dataclass
class _LocalSolution(PointSolution):
    """A local solution of the search with its DNN2-row multiplier (IPOPT's warm start)."""

    lam: float = 0.0


class NLPProjector(CBackend, NearestSearch):
    """CasADi/IPOPT projection on the differentiable DNN2.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`.
        delta: Margin (logit units) demanded beyond ``logit tau`` (and
            ``LOGIT_MARGIN``), so that the final DNN2 check passes despite
            solver tolerances.
        max_iter: IPOPT iteration limit.
        tol: IPOPT tolerance.
        mu_init: IPOPT's initial barrier parameter from a KKT point (the
            search's local solution with its multipliers; tiny).
        warm_push: IPOPT's warm-start pushes from a KKT point (how far the
            start and its multipliers are moved off their bounds: the
            ``warm_start_bound_push``, ``warm_start_slack_bound_push`` and
            ``warm_start_mult_bound_push`` options, relative). Far below IPOPT's
            tolerances (the default 1e-12), so that IPOPT's convergence test at
            its start (iteration 0) sees the KKT point the search found, not one
            moved by the push; the cold solver keeps 1e-8.
        search_tol: Step tolerance of the search's SQP (the local solution IPOPT
            starts from; the `qp` method's ``tol``). Tight (1e-10, a Newton step
            or two below the `qp` method's 1e-6) so that the start meets IPOPT's
            own tolerances.
        cold_mu_init: The same from any other start (a local solution that is
            no KKT point, or the search's best candidate after a failure).
        multistart: Also solve from the bisection answer and keep the nearest
            admissible candidate (needs the composed fallback).
        global_step: The batched global first step
            (:class:`~cisopt.projection.qp.NearestSearch`); False starts at the
            segment point only.
        n_rays, n_radii, n_segment, n_verify: Size of the global step's batches
            and of the ring check (0: none).
        max_sqp: SQP iterations of each local solve of the search.
        ipopt_options: Further IPOPT options (without the ``ipopt.`` prefix),
            e.g. ``{"hessian_approximation": "limited-memory"}``.
        backend: Who answers the search before IPOPT: ``"numpy"`` (default),
            ``"c"`` (the `qp` projector's C search with this projector's search
            settings and SQP, :mod:`cisopt.projection.export_qp`, compiled once
            into a cache; ``global_step=True`` and no multi-start, and a C
            compiler is needed) or ``"auto"`` (``"c"`` where available). IPOPT
            then finishes from the same local solution and multiplier.
        jit: Compile IPOPT's functions (the NLP's value, gradient, Jacobian and
            Hessian of the Lagrangian) with CasADi's JIT and the system C
            compiler at construction (about a second) instead of evaluating
            CasADi's MX graph; the same answers, a cheaper IPOPT iteration.

    A result's ``iterations`` are IPOPT's; its ``evals`` count the search's
    DNN2 evaluations (batched candidates one each) and IPOPT's.

    Example:
        >>> r = NLPProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name
        'PROJECTED'
    """

    name = "nlp"

    def __init__(self, *args, delta: float = 1e-6, max_iter: int = 300, tol: float = 1e-8,
                 mu_init: float = 1e-10, cold_mu_init: float = 1e-6, warm_push: float = 1e-12,
                 search_tol: float = 1e-10, multistart: bool = False,
                 global_step: bool = True,
                 n_rays: int = NearestSearch.n_rays, n_radii: int = NearestSearch.n_radii,
                 n_segment: int = NearestSearch.n_segment, n_verify: int = 48,
                 max_sqp: int = 30, ipopt_options: dict[str, Any] | None = None,
                 backend: str = "numpy", jit: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._set_multistart(multistart)
        self._set_search(global_step, n_rays, n_radii, n_segment, n_verify)
        self._options = (
            finite_in_range("delta", delta, 0.0, 1.0), integer_in_range("max_iter", max_iter, 0,
                                                                        100_000),
            finite_in_range("tol", tol, 0.0, 1.0, lo_open=True),
            finite_in_range("mu_init", mu_init, 0.0, 1e3, lo_open=True),
            finite_in_range("cold_mu_init", cold_mu_init, 0.0, 1e3, lo_open=True),
            finite_in_range("warm_push", warm_push, 0.0, 1e-3, lo_open=True),
            dict(ipopt_options or {}))
        search_tol = finite_in_range("search_tol", search_tol, 0.0, 1e-2, lo_open=True)
        # the search's local solver: the qp method's SQP on the same target set
        self._sqp = QPProjector(self.region, self.limits, tau=self.tau, delta=float(delta),
                                max_sqp=max_sqp, tol=search_tol, global_step=False)
        self._solvers: dict[int, Any] = {}
        self.jit = bool(jit)
        if self.jit:
            from cisopt.projection.export_c import find_c_compiler

            if find_c_compiler() is None:
                raise InvalidParameterError("jit=True needs a C compiler (cc, gcc or clang on "
                                            "PATH); none was found")
        self._build()
        self._set_backend(backend)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(backend={self.backend!r}, "
                f"backend_used={self.backend_used!r}, jit={self.jit!r})")

    def _region_changed(self) -> None:
        self._sqp.use_region(self.region)
        self._build()
        super()._region_changed()  # the compiled search of the new region

    def _c_target(self) -> QPProjector:
        """The qp projector whose C search is this one's: the same search settings and SQP."""
        for name, want in (("multistart", False), ("global_step", True)):
            if getattr(self, name) != want:
                raise InvalidParameterError(
                    f"the nlp's compiled search implements {name}={want!r} only; got "
                    f"{name}={getattr(self, name)!r}")
        s = self._sqp
        return QPProjector(self.region, self.limits, tau=self.tau, fallback=self.fallback,
                           delta=s.delta, max_sqp=s.max_sqp, tol=s.tol,
                           trust_radius=s.trust_radius, n_rays=self.n_rays,
                           n_radii=self.n_radii, n_segment=self.n_segment,
                           n_verify=self.n_verify)

    def _nearest(self, u: np.ndarray, bk: Bounds) -> PointSolution:
        """The search in C (``backend="c"``), then :meth:`_finish` (IPOPT) as in Python."""
        if self._clib is None:
            return super()._nearest(u, bk)
        from cisopt.projection.export_qp import QP_AS_GIVEN, QP_RAISES, failure_reason

        vd = float(bk.vd[0])
        code, x0, x1, ev, _, (s0, s1, lam) = self._clib.qp_search_one(
            float(u[0]), float(u[1]), vd, float(bk.id_lo[0]), float(bk.id_hi[0]),
            float(bk.iq_max[0]), float(bk.i_max))
        if code == QP_RAISES:
            return super()._nearest(u, bk)
        if code == QP_AS_GIVEN:
            return PointSolution(np.array(u, dtype=float), True, ev, 0)
        if code in (11, 12):  # no search start: the Python search returns before IPOPT
            return PointSolution(np.array(u, dtype=float), False, ev, 0,
                                 failure_reason(code, vd))
        start = np.array([s0, s1])
        if code == 1:
            out = self._finish(u, _LocalSolution(np.array([x0, x1]), True, 0, 0, "", lam),
                               start, bk, "")
        else:  # every local solve failed: IPOPT from the start
            out = self._finish(u, None, start, bk, failure_reason(code, vd))
        out.evals += ev
        return out

    def _build(self) -> None:
        """The IPOPT solver of the present region (cached per region object)."""
        cached = self._solvers.get(id(self.region))
        if cached is not None and cached[0] is self.region:
            self._solver = cached[1]
            return
        import casadi as ca

        delta, max_iter, tol, mu_init, cold_mu_init, warm_push, extra = self._options
        region = self.region
        x = ca.MX.sym("x", 2)
        p = ca.MX.sym("p", 3)  # vd, iu_d, iu_q
        (W0, b0), *rest = region.weights
        W0f = W0 / region.in_std
        h = ca.tanh(ca.mtimes(ca.DM(W0f[:, 1:]), x) + ca.DM(W0f[:, 0]) * p[0]
                    + ca.DM(b0 - W0f @ region.in_mean))
        for W, b in rest[:-1]:
            h = ca.tanh(ca.mtimes(ca.DM(W), h) + ca.DM(b))
        W, b = rest[-1]
        logit = ca.mtimes(ca.DM(W), h) + ca.DM(b)
        obj = ca.sumsqr(x - p[1:3])
        # the target set: DNN2 logit >= logit tau + LOGIT_MARGIN (+ delta), inside the disc
        # by CURRENT_MARGIN
        g = ca.vertcat(logit - self.logit_tau - self.logit_margin, ca.sumsqr(x))
        opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.acceptable_iter": 0,
            # the start is a local solution: a small barrier parameter, decreased
            # monotonically, and the start's multipliers
            "ipopt.mu_strategy": "monotone",
            "ipopt.mu_init": float(mu_init),
            "ipopt.warm_start_init_point": "yes",
            **_warm_start_pushes(warm_push),
            "ipopt.nlp_scaling_method": "none",
            # IPOPT's tolerances agree with the final check (CHECK_TOL): variable bounds
            # are not relaxed, the constraints are met to far below it
            "ipopt.bound_relax_factor": 0.0,
            "ipopt.constr_viol_tol": 1e-10,
            # the parameters' multipliers are not used
            "calc_lam_p": False,
        }
        opts.update({f"ipopt.{k}": v for k, v in extra.items()})
        if self.jit:  # the NLP's functions compiled by the system C compiler
            opts.update({"jit": True, "compiler": "shell",
                         "jit_options": {"flags": ["-O2"], "verbose": False}})
        nlp = {"x": x, "p": p, "f": obj, "g": g}
        self._solver = _Ipopt(
            ca.nlpsol("cis_projection", "ipopt", nlp, opts),
            # from a start that is not a KKT point: the former, larger barrier parameter
            # and pushes off the bounds (a start on a bound to 1e-12 would crawl)
            ca.nlpsol("cis_projection_cold", "ipopt", nlp, {
                **opts, "ipopt.mu_init": float(cold_mu_init),
                **_warm_start_pushes(1e-8), **{f"ipopt.{k}": v for k, v in extra.items()}}))
        self._solvers[id(self.region)] = (self.region, self._solver)
        self._lbg = np.array([float(delta), -np.inf])
        self._ubg = np.array([np.inf, (self.limits.i_max - self.current_margin) ** 2])

    def _local(self, u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        sol = self._sqp._solve_point(u, x0, bk)
        # (the reported iterations are IPOPT's; the search's are the qp method's)
        return _LocalSolution(sol.i, sol.ok, sol.evals, 0, sol.reason,
                              self._sqp.last_multipliers[0])

    def _finish(self, u: np.ndarray, win: PointSolution | None, start: np.ndarray,
                bk: Bounds, failure: str) -> PointSolution:
        """IPOPT from the search's answer (warm), else, or where that fails, from ``start``."""
        if win is not None:
            sol = self._ipopt(u, win.i, getattr(win, "lam", 0.0), bk, local=True)
            if sol.ok:
                return sol
            again = self._ipopt(u, start, 0.0, bk)
            again.evals += sol.evals
            again.iterations += sol.iterations
            if not again.ok:
                again.i, again.reason = sol.i, sol.reason
            return again
        return self._ipopt(u, start, 0.0, bk)

    def _solve_point(self, i_u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        local = self._local(i_u, x0, bk)
        out = self._finish(i_u, local if local.ok else None, x0, bk, local.reason)
        out.evals += local.evals
        out.iterations += local.iterations
        return out

    def _warm_multipliers(self, i_u: np.ndarray, x: np.ndarray, lam: float, lean,
                          box: tuple) -> tuple[list[float], list[float]] | None:
        """IPOPT's starting multipliers ``(lam_g0, lam_x0)`` at a local solution ``x``.

        The KKT multipliers of the constraints active at ``x`` (DNN2 row, disc,
        box faces; CasADi's signs: ``grad f + sum lam_i grad c_i = 0``, negative
        at an active lower bound), by least squares on the stationarity
        condition at ``x``, each clipped to its sign (the DNN2 row counts as
        active where the search's multiplier ``lam`` is positive or its margin
        is at the target; the search's ``lam`` itself is that of its last QP,
        a step behind). A start with the multipliers of its own active set is a
        KKT point already: IPOPT's first iteration converges instead of taking a
        long, cut-back step to mend the duals. ``None`` where ``x`` is no KKT
        point (no active constraint, or a stationarity residual above
        ``_KKT_TOL``: a search that ended short of stationarity).
        """
        x0, x1 = float(x[0]), float(x[1])
        lo0, lo1, hi0, hi1, _ = box
        r2 = float(self._ubg[1])
        active = []  # (gradient, sign of the multiplier, (kind, index))
        if x0 * x0 + x1 * x1 >= r2 * (1.0 - _ACTIVE):
            active.append(((2.0 * x0, 2.0 * x1), 1.0, ("g", 1)))
        for k, (v, lo, hi) in enumerate(((x0, lo0, hi0), (x1, lo1, hi1))):
            e = (1.0, 0.0) if k == 0 else (0.0, 1.0)
            if v <= lo + _ACTIVE * max(1.0, abs(lo)):
                active.append((e, -1.0, ("x", k)))
            elif v >= hi - _ACTIVE * max(1.0, abs(hi)):
                active.append((e, 1.0, ("x", k)))
        m, gx, gy = lean.margin_grad(x0, x1)
        if lam > 0.0 or m - float(self._lbg[0]) <= _ACTIVE_LOGIT:
            active.append(((gx, gy), -1.0, ("g", 0)))
        lam_g, lam_x = [0.0, 0.0], [0.0, 0.0]
        if not active:  # on no constraint: not a local solution of the projection
            return None
        f0, f1 = 2.0 * (x0 - float(i_u[0])), 2.0 * (x1 - float(i_u[1]))
        est = _stationary_multipliers([g for g, _, _ in active], -f0, -f1)
        lams = [value if value * sign > 0.0 else 0.0
                for value, (_, sign, _) in zip(est, active, strict=True)]
        r0 = f0 + sum(lm * g[0] for lm, (g, _, _) in zip(lams, active, strict=True))
        r1 = f1 + sum(lm * g[1] for lm, (g, _, _) in zip(lams, active, strict=True))
        if math.hypot(r0, r1) > _KKT_TOL * max(1.0, math.hypot(f0, f1)):
            # not a KKT point after all (the search ended short of stationarity): its
            # multipliers would mislead IPOPT, the search's own is the better guess
            return None
        for lm, (_, _, (kind, k)) in zip(lams, active, strict=True):
            (lam_g if kind == "g" else lam_x)[k] = lm
        return lam_g, lam_x

    def _ipopt(self, i_u: np.ndarray, x0: np.ndarray, lam: float, bk: Bounds, *,
               local: bool = False) -> PointSolution:
        """One IPOPT solve from ``x0``: a ``local`` solution, with the DNN2 row's ``lam``.

        From a local solution that is a KKT point IPOPT starts with its KKT
        multipliers (:meth:`_warm_multipliers`) and the barrier parameter
        ``mu_init``; from any other start (with the search's ``lam``, or none)
        the ``cold_mu_init`` solver: a tiny barrier parameter far from a
        solution makes IPOPT crawl along the boundary, or end in a farther basin.
        """
        vd = float(bk.vd[0])
        lean = self._lean(vd)
        box = lean.box(bk)
        lo0, lo1, hi0, hi1, _ = box
        warm = self._warm_multipliers(i_u, x0, lam, lean, box) if local else None
        lam_g0, lam_x0 = warm if warm is not None else ([-float(lam), 0.0], [0.0, 0.0])
        sol = self._solver(x0=x0, p=[vd, float(i_u[0]), float(i_u[1])], lbx=[lo0, lo1],
                           ubx=[hi0, hi1], lbg=self._lbg, ubg=self._ubg,
                           lam_g0=lam_g0, lam_x0=lam_x0, cold=warm is None)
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
