r"""The ``qp`` projector in C: the search of :class:`~cisopt.projection.QPProjector` ported.

:func:`~cisopt.projection.export_c.export_c` writes it into ``cis_filter.c`` as
the filter's hook when it exports a ``qp`` projector; the compiled backend
(``QPProjector(backend="c")``, :mod:`cisopt.projection.cbackend`) calls it as
``cis_filter_qp_search``. It is :meth:`NearestSearch._nearest
<cisopt.projection.qp.NearestSearch._nearest>` (the segment from the nearest
point of the bounds to the clipped origin, the polar set of ``n_rays`` x
``n_radii`` samples, its crossing interpolated and refined by the parabola
through the neighbouring rays, the second start from the best admissible
sample) and :meth:`QPProjector._solve_point
<cisopt.projection.QPProjector._solve_point>` (the SQP with the exact Hessian of
the tanh network, the trust region, the l1 merit, the backtracking to the
best feasible point), line by line, with three differences:

* **The QP is solved in closed form**, not by OSQP. It has two variables and
  four rows (the linearized DNN2 row, the trust box, the disc's tangent): its
  solution is the least objective among the feasible minimizers of the
  objective over each face - no row, one row, or two rows active (a strictly
  convex QP's optimum is one of them) - and the multipliers of that face. The
  Python projector solves the same QP with OSQP and then replaces OSQP's
  answer by the same closed form on the rows OSQP found active
  (:func:`~cisopt.projection.qp._refine_active_set`), so both take the same
  steps to round-off. (OSQP's code generation would put an iterative ADMM in
  the controller for a problem that has a closed-form answer.)
* **The screens are in float64** and each ray (and the segment) stops at its
  first admissible sample: the search uses only that sample and the one
  before it, so the answer is the same; the evaluations counted are those
  made. (Python screens every sample in float32, one batched call.)
* **Iterations** count QPs solved (Python counts OSQP's iterations).

The settings it implements are those of the global step (``global_step=True``,
``multistart=False``); any ``n_rays``, ``n_radii``, ``n_segment``, ``n_verify``
(the ring that checks for a nearer basin), ``max_sqp``, ``delta``, ``tol`` and
``trust_radius``. The network is the dense form's (``cis_dnn2.c``, with its
value, gradient and Hessian, ``cis_dnn2_hess``). ``cis_filter_qp_search`` also
returns where the search would start again and the winning local solve's DNN2
multiplier: what the ``nlp`` projector's IPOPT finish starts from
(``NLPProjector(backend="c")``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: The search's failures, as ``cis_filter_qp_search`` returns them: code -> reason (the
#: Python projector's reason; ``{vd}`` is filled in).
QP_FAILURES = {
    11: "qp: no current at vd {vd:.1f} V lies in both the bounds and DNN2's domain",
    12: "qp: no DNN2-admissible sample on the segment to the origin or the polar set",
    13: "qp: the linearized QP is infeasible and the DNN2 gradient is zero",
    14: "qp: no DNN2-feasible point after SQP and backtracking",
}
#: Returned where the Python search raises (a division by zero in nearest_in_bounds).
QP_RAISES = 2
#: Returned where the tentative current is admissible as given (no local solve).
QP_AS_GIVEN = 3


def failure_reason(code: int, vd: float) -> str:
    """The Python projector's reason for the search's code (empty where it found a point)."""
    return QP_FAILURES[code].format(vd=vd) if code in QP_FAILURES else ""


def qp_substitutions(p: Any, c: Any) -> dict[str, str]:
    """The ``$qp_*`` substitutions of :data:`QP_SOURCE` for the projector ``p``.

    ``c`` formats a float as an exact C literal (export_c's ``_c``).
    """
    polar = np.asarray(p._polar, dtype=float)  # (K, R, 2) = radii_frac * dirs, as Python
    K, R = polar.shape[0], polar.shape[1]

    def arr(v: Any) -> str:
        return ", ".join(c(x) for x in np.asarray(v, dtype=float).ravel().tolist())

    rows = ",\n".join(
        "    {" + ", ".join("{" + c(polar[k, j, 0]) + ", " + c(polar[k, j, 1]) + "}"
                            for j in range(R)) + "}" for k in range(K))
    return {
        "qp_n_rays": str(K), "qp_n_radii": str(R), "qp_n_seg": str(p.n_segment),
        "qp_max_sqp": str(p.max_sqp), "qp_delta": c(p.delta), "qp_tol": c(p.tol),
        "qp_newton_tol": c(math.sqrt(p.tol)), "qp_trust": c(p.trust_radius),
        "qp_i_lim": c(p._i_lim), "qp_radius_max": c(4.0 * p.limits.i_max),
        "qp_theta_max": c(p.theta_max), "qp_curv_floor": c(p.curv_floor),
        "qp_polar": rows, "qp_rad_frac": arr(p._radii_frac), "qp_angles": arr(p._ray_angles),
        "qp_seg_t": arr(np.asarray(p._seg_t, dtype=float)[:, 0]),
        "qp_fallback_rays": "1" if p.fallback is not None else "0",
        "qp_n_verify": str(p.n_verify),
        "qp_ring": ", ".join("{" + c(x) + ", " + c(y) + "}"
                             for x, y in np.asarray(p._ring, dtype=float)[:p.n_verify].tolist()),
    }


#: The hook of a ``qp`` export (``$hook`` of export_c's ``_SOURCE``).
QP_SOURCE = r"""/* ---- the hook: QPProjector (qp.py): NearestSearch._nearest, _solve_point.
 * The QP of each SQP step is solved in closed form (the least objective among the feasible
 * face minimizers: no row, one row or two rows active), which is the answer the Python
 * projector's _refine_active_set makes of OSQP's. */
#define CIS_QP_N_RAYS $qp_n_rays
#define CIS_QP_N_RADII $qp_n_radii
#define CIS_QP_N_SEG $qp_n_seg
#define CIS_QP_MAX_SQP $qp_max_sqp
#define CIS_QP_DELTA $qp_delta
#define CIS_QP_TOL $qp_tol
#define CIS_QP_NEWTON_TOL $qp_newton_tol /* sqrt(tol) */
#define CIS_QP_TRUST $qp_trust
#define CIS_QP_I_LIM $qp_i_lim /* i_max - CURRENT_MARGIN: the target disc */
#define CIS_QP_RADIUS_MAX $qp_radius_max /* 4 i_max */
#define CIS_QP_THETA_MAX $qp_theta_max
#define CIS_QP_CURV_FLOOR $qp_curv_floor
#define CIS_QP_INF 1e30 /* OSQP's infinity, as qp.py uses it */
#define CIS_QP_PI 3.141592653589793 /* math.pi */
#define CIS_QP_FALLBACK_RAYS $qp_fallback_rays /* the composed bisection as the first fallback */

/* NearestSearch._polar (radii_frac[j] dirs[k]), _radii_frac, _ray_angles, _seg_t. */
static const double cis_qp_polar[CIS_QP_N_RAYS][CIS_QP_N_RADII][2] = {
$qp_polar
};
static const double cis_qp_rad_frac[CIS_QP_N_RADII] = {$qp_rad_frac};
static const double cis_qp_angles[CIS_QP_N_RAYS] = {$qp_angles};
static const double cis_qp_seg_t[CIS_QP_N_SEG + 1] = {$qp_seg_t};
#define CIS_QP_N_VERIFY $qp_n_verify /* NearestSearch.n_verify: the ring's points */
#if CIS_QP_N_VERIFY > 0
static const double cis_qp_ring[CIS_QP_N_VERIFY][2] = {$qp_ring};
#endif

/* LeanDNN2.box: (lo0, lo1, hi0, hi1, r). */
typedef struct {
    double lo0, lo1, hi0, hi1, r;
} cis_qbox;

/* The lean margin (logit - logit tau - LOGIT_MARGIN, no domain test) at the vd of
 * cis_net_begin; one evaluation. */
static double cis_qp_margin(double x0, double x1)
{
    ++cis_ev;
    return cis_ray_margin(0.0, x0, x1);
}

/* LeanDNN2.margin_grad_hess: the margin, its gradient and Hessian (h00, h01, h11). */
static double cis_qp_mgh(double x0, double x1, double *gx, double *gy, double H[3])
{
    double a[CIS_DNN2_N0], g[2], m;
    cis_dnn2_pre(cis_c, x0, x1, a);
    m = cis_dnn2_hess(a, g, H) + CIS_RAY_BIAS;
    *gx = g[0];
    *gy = g[1];
    return m;
}

/* qp._clip: into the box, then radially into the disc, then into the box again. */
static void cis_qp_clip(double x0, double x1, const cis_qbox *b, double x[2])
{
    double nrm;
    x0 = py_min(py_max(x0, b->lo0), b->hi0);
    x1 = py_min(py_max(x1, b->lo1), b->hi1);
    nrm = hypot(x0, x1);
    if (nrm > b->r) {
        x0 = x0 * (b->r / nrm);
        x1 = x1 * (b->r / nrm);
        x0 = py_min(py_max(x0, b->lo0), b->hi0);
        x1 = py_min(py_max(x1, b->lo1), b->hi1);
    }
    x[0] = x0;
    x[1] = x1;
}

/* qp._model_hessian: M = 2 I - lam H + mu (I - n n^T) / |x|, made positive definite; returns
 * whether it is unmodified. */
static int cis_qp_model(double lam, const double H[3], double mu, double nrm, double nx,
                        double ny, double gx, double gy, double M[3])
{
    double a = 2.0 - lam * H[0], b = -lam * H[1], c = 2.0 - lam * H[2];
    double gn, n0, n1, t0, t1, mtt, mtn, mnn;
    int exact;
    if (mu > 0.0 && nrm > 0.0) {
        double k = mu / nrm;
        a += k * (1.0 - nx * nx);
        b -= k * nx * ny;
        c += k * (1.0 - ny * ny);
    }
    gn = hypot(gx, gy);
    if (gn == 0.0) {
        double e = 0.5 * (a + c) - hypot(0.5 * (a - c), b);
        double s = py_max(0.0, CIS_QP_CURV_FLOOR - e);
        M[0] = a + s;
        M[1] = b;
        M[2] = c + s;
        return s == 0.0;
    }
    n0 = gx / gn;
    n1 = gy / gn;
    t0 = -n1;
    t1 = n0;
    mtt = a * t0 * t0 + 2.0 * b * t0 * t1 + c * t1 * t1;
    mtn = a * t0 * n0 + b * (t0 * n1 + t1 * n0) + c * t1 * n1;
    mnn = a * n0 * n0 + 2.0 * b * n0 * n1 + c * n1 * n1;
    exact = mtt >= CIS_QP_CURV_FLOOR;
    mtt = py_max(mtt, CIS_QP_CURV_FLOOR);
    mnn = py_max(mnn, mtn * mtn / mtt + CIS_QP_CURV_FLOOR);
    M[0] = mtt * t0 * t0 + 2.0 * mtn * t0 * n0 + mnn * n0 * n0;
    M[1] = mtt * t0 * t1 + mtn * (t0 * n1 + t1 * n0) + mnn * n0 * n1;
    M[2] = mtt * t1 * t1 + 2.0 * mtn * t1 * n1 + mnn * n1 * n1;
    return exact;
}

/* One face of the QP in the step d = x - x_k: a . d = beta, the row it belongs to (0 DNN2,
 * 1 and 2 the box, 3 the disc) and its sense (+1: a . d >= beta, -1: a . d <= beta). */
typedef struct {
    double a0, a1, beta;
    int row, sense;
} cis_qface;

/* Whether the step d satisfies every face (to round-off of its bound). */
static int cis_qp_feasible(const cis_qface f[6], const double tol[6], double d0, double d1)
{
    int i;
    for (i = 0; i < 6; ++i) {
        const double v = f[i].a0 * d0 + f[i].a1 * d1;
        if (f[i].sense > 0 ? v < f[i].beta - tol[i] : v > f[i].beta + tol[i]) return 0;
    }
    return 1;
}

/* The 2-variable QP of an SQP step in d = x - x_k: min 1/2 d^T M d + c^T d, c = 2 (x_k - u),
 * s.t. the six faces, in closed form: the least objective among the feasible minimizers
 * over no face, one face (along its tangent) or two faces (their intersection); M's inverse
 * is not formed on a face (M may be nearly singular along the DNN2 row's tangent). Returns 1
 * (solved: d and the multipliers w_g, w_n with M d + c = sum w_r a_r) or 0 (infeasible). */
static int cis_qp_solve_qp(const double M[3], double c0, double c1, const cis_qface f[6],
                           double d[2], double *w_g, double *w_n)
{
    const double m00 = M[0], m01 = M[1], m11 = M[2];
    double best = INFINITY, p0, p1, obj, tol[6];
    int i, j, found = 0;
    for (i = 0; i < 6; ++i) tol[i] = 1e-12 * py_max(1.0, fabs(f[i].beta));
#define CIS_QP_FEASIBLE(q0, q1) cis_qp_feasible(f, tol, q0, q1)
#define CIS_QP_OBJ(q0, q1)                                                                    \
    (0.5 * ((q0) * (m00 * (q0) + m01 * (q1)) + (q1) * (m01 * (q0) + m11 * (q1))) + c0 * (q0) \
     + c1 * (q1))
    { /* no face: -M^-1 c */
        const double det = m00 * m11 - m01 * m01;
        p0 = -(m11 * c0 - m01 * c1) / det;
        p1 = -(m00 * c1 - m01 * c0) / det;
        if (det > 0.0 && CIS_QP_FEASIBLE(p0, p1)) {
            best = CIS_QP_OBJ(p0, p1);
            d[0] = p0;
            d[1] = p1;
            *w_g = 0.0;
            *w_n = 0.0;
            found = 1;
        }
    }
    for (i = 0; i < 6; ++i) { /* one face: its point along a, then the minimum along it */
        const double a0 = f[i].a0, a1 = f[i].a1, na2 = a0 * a0 + a1 * a1;
        double b0, b1, t0, t1, tmt, s, r0, r1;
        if (!(na2 > 0.0)) continue;
        b0 = f[i].beta / na2 * a0;
        b1 = f[i].beta / na2 * a1;
        t0 = -a1;
        t1 = a0;
        tmt = t0 * (m00 * t0 + m01 * t1) + t1 * (m01 * t0 + m11 * t1);
        if (!(tmt > 0.0)) continue;
        s = -(t0 * (m00 * b0 + m01 * b1 + c0) + t1 * (m01 * b0 + m11 * b1 + c1)) / tmt;
        p0 = b0 + s * t0;
        p1 = b1 + s * t1;
        if (!CIS_QP_FEASIBLE(p0, p1)) continue;
        obj = CIS_QP_OBJ(p0, p1);
        if (!(obj < best)) continue;
        r0 = m00 * p0 + m01 * p1 + c0;
        r1 = m01 * p0 + m11 * p1 + c1;
        best = obj;
        d[0] = p0;
        d[1] = p1;
        *w_g = f[i].row == 0 ? (a0 * r0 + a1 * r1) / na2 : 0.0;
        *w_n = f[i].row == 3 ? (a0 * r0 + a1 * r1) / na2 : 0.0;
        found = 1;
    }
    for (i = 0; i < 6; ++i) /* two faces: their intersection */
        for (j = i + 1; j < 6; ++j) {
            const double a0 = f[i].a0, a1 = f[i].a1, e0 = f[j].a0, e1 = f[j].a1;
            const double det = a0 * e1 - a1 * e0;
            double r0, r1, wa, we;
            if (f[i].row == f[j].row || fabs(det) < 1e-12) continue;
            p0 = (f[i].beta * e1 - a1 * f[j].beta) / det;
            p1 = (a0 * f[j].beta - e0 * f[i].beta) / det;
            if (!CIS_QP_FEASIBLE(p0, p1)) continue;
            obj = CIS_QP_OBJ(p0, p1);
            if (!(obj < best)) continue;
            r0 = m00 * p0 + m01 * p1 + c0;
            r1 = m01 * p0 + m11 * p1 + c1;
            wa = (r0 * e1 - r1 * e0) / det;
            we = (a0 * r1 - a1 * r0) / det;
            best = obj;
            d[0] = p0;
            d[1] = p1;
            *w_g = f[i].row == 0 ? wa : (f[j].row == 0 ? we : 0.0);
            *w_n = f[i].row == 3 ? wa : (f[j].row == 3 ? we : 0.0);
            found = 1;
        }
#undef CIS_QP_FEASIBLE
#undef CIS_QP_OBJ
    return found;
}

/* Projector.bisect_to_feasible: the nearest DNN2-feasible point to x on the segment to the
 * anchor (none: the origin, if admissible). Returns 1 (found) or 0. */
static int cis_qp_backtrack(double vd, const cis_bounds *b, const double x[2], int has_anchor,
                            const double anchor[2], double out[2])
{
    double an0, an1, lo_t = 0.0, hi_t = 1.0;
    int k;
    if (has_anchor) {
        an0 = anchor[0];
        an1 = anchor[1];
    } else {
        ++cis_ev;
        if (!(cis_contains(b, 0.0, 0.0, CIS_EXACT_TOL)
              && cis_region_margin(vd, 0.0, 0.0) - CIS_LOGIT_MARGIN >= 0.0))
            return 0;
        an0 = 0.0;
        an1 = 0.0;
    }
    for (k = 0; k < 24; ++k) {
        double mid = 0.5 * (lo_t + hi_t);
        ++cis_ev;
        if (cis_region_margin(vd, x[0] + mid * (an0 - x[0]), x[1] + mid * (an1 - x[1]))
                - CIS_LOGIT_MARGIN >= 0.0)
            hi_t = mid;
        else
            lo_t = mid;
    }
    out[0] = x[0] + hi_t * (an0 - x[0]);
    out[1] = x[1] + hi_t * (an1 - x[1]);
    return 1;
}

static double cis_qp_sq(double x0, double x1, double u0, double u1)
{
    return pow(x0 - u0, 2.0) + pow(x1 - u1, 2.0);
}

/* QPProjector._solve_point from the start s. Returns 1 (x) or a failure code (13, 14); the
 * DNN2 row's multiplier at its end into *lam_out (QPProjector.last_multipliers[0]). */
static int cis_qp_local(double u0, double u1, double vd, const cis_bounds *bd,
                        const cis_qbox *b, double s0, double s1, double x_out[2],
                        double *lam_out)
{
    const double r = b->r;
    const double qlo0 = b->lo0 > -r ? b->lo0 : -CIS_QP_INF;
    const double qlo1 = b->lo1 > -r ? b->lo1 : -CIS_QP_INF;
    const double qhi0 = b->hi0 < r ? b->hi0 : CIS_QP_INF;
    const double qhi1 = b->hi1 < r ? b->hi1 : CIS_QP_INF;
    double x[2], H[3], g, gx, gy, gn2, lam, mu = 0.0, nu = 0.0, f, bf[2] = {0.0, 0.0};
    double radius = CIS_QP_TRUST, last_step = INFINITY, theta_max;
    double dual_g = 0.0, dual_n = 0.0;
    int has_bf, k;
    *lam_out = 0.0;
    cis_qp_clip(s0, s1, b, x);
    ++cis_ev;
    g = cis_qp_mgh(x[0], x[1], &gx, &gy, H);
    gn2 = gx * gx + gy * gy;
    lam = gn2 > 0 ? py_max(0.0, 2.0 * ((x[0] - u0) * gx + (x[1] - u1) * gy) / gn2) : 0.0;
    f = cis_qp_sq(x[0], x[1], u0, u1);
    has_bf = g >= CIS_FEAS_TOL;
    if (has_bf) {
        bf[0] = x[0];
        bf[1] = x[1];
    }
    theta_max = py_max(2.0 * py_max(0.0, -g), CIS_QP_THETA_MAX);
    for (k = 0; k < CIS_QP_MAX_SQP; ++k) {
        double nrm = hypot(x[0], x[1]), nx = 1.0, ny = 0.0, M[3], bt[4], reach, target;
        cis_qface fc[6];
        double dn[2] = {0.0, 0.0}, xn[2], w_g = 0.0, w_n = 0.0, dist, lam_new, mu_new, xt[2];
        double d0, d1;
        double step, gt, gxt, gyt, Ht[3], ft, model, viol, viol_t, pred, ared, rho;
        int exact, at_edge, quad, within, solved;
        if (nrm > 0) {
            nx = x[0] / nrm;
            ny = x[1] / nrm;
        }
        exact = cis_qp_model(lam, H, mu, nrm, nx, ny, gx, gy, M);
        bt[0] = py_max(qlo0, x[0] - radius);
        bt[1] = py_max(qlo1, x[1] - radius);
        bt[2] = py_min(qhi0, x[0] + radius);
        bt[3] = py_min(qhi1, x[1] + radius);
        reach = g + py_max(gx * (bt[0] - x[0]), gx * (bt[2] - x[0]))
                + py_max(gy * (bt[1] - x[1]), gy * (bt[3] - x[1]));
        target = reach >= CIS_QP_DELTA + 0.5 * (CIS_QP_DELTA - g) ? CIS_QP_DELTA
                                                                  : g + 0.5 * (reach - g);
        /* QPProjector._qp, in the step d = x - x_k: the DNN2 row g + grad . d >= target, the
         * trust box, the disc's tangent n . (x_k + d) <= i_lim */
        fc[0].a0 = gx, fc[0].a1 = gy, fc[0].beta = target - g, fc[0].row = 0, fc[0].sense = 1;
        fc[1].a0 = 1.0, fc[1].a1 = 0.0, fc[1].beta = bt[0] - x[0], fc[1].row = 1;
        fc[2].a0 = 1.0, fc[2].a1 = 0.0, fc[2].beta = bt[2] - x[0], fc[2].row = 1;
        fc[3].a0 = 0.0, fc[3].a1 = 1.0, fc[3].beta = bt[1] - x[1], fc[3].row = 2;
        fc[4].a0 = 0.0, fc[4].a1 = 1.0, fc[4].beta = bt[3] - x[1], fc[4].row = 2;
        fc[5].a0 = nx, fc[5].a1 = ny, fc[5].beta = CIS_QP_I_LIM - (nx * x[0] + ny * x[1]);
        fc[5].row = 3;
        fc[1].sense = fc[3].sense = 1;
        fc[2].sense = fc[4].sense = fc[5].sense = -1;
        ++cis_it;
        solved = cis_qp_solve_qp(M, 2.0 * (x[0] - u0), 2.0 * (x[1] - u1), fc, dn, &w_g, &w_n);
        xn[0] = x[0] + dn[0];
        xn[1] = x[1] + dn[1];
        if (solved) {
            dual_g = py_max(w_g, 0.0);
            dual_n = py_max(-w_n, 0.0);
        } else {
            /* infeasible: the steepest-ascent step to the trust region's edge */
            double gn = hypot(gx, gy), rr;
            if (gn == 0.0 || !isfinite(gn)) return 13;
            rr = 0.5 * py_min(bt[2] - bt[0], bt[3] - bt[1]);
            dual_g = 0.0;
            dual_n = 0.0;
            xn[0] = x[0] + rr * gx / gn;
            xn[1] = x[1] + rr * gy / gn;
        }
        if (!(isfinite(xn[0]) && isfinite(xn[1]))) return 13;
        dist = sqrt(f);
        lam_new = gn2 > 0 ? py_min(dual_g, 4.0 * dist / sqrt(gn2) + 1.0) : 0.0;
        mu_new = py_min(dual_n, 4.0 * dist + 1.0);
        cis_qp_clip(xn[0], xn[1], b, xt);
        d0 = xt[0] - x[0];
        d1 = xt[1] - x[1];
        step = hypot(d0, d1);
        at_edge = py_max(fabs(d0), fabs(d1)) >= 0.8 * radius;
        ++cis_ev;
        quad = exact && !at_edge
               && (step < CIS_QP_NEWTON_TOL
                   || (last_step < INFINITY
                       && pow(step, 3.0) < CIS_QP_TOL * pow(last_step, 2.0)));
        last_step = step;
        if (step < CIS_QP_TOL || quad) {
            double m_t = cis_ray_margin(0.0, xt[0], xt[1]);
            if (m_t >= CIS_FEAS_TOL) {
                x[0] = xt[0];
                x[1] = xt[1];
                g = m_t;
                break;
            }
        }
        gt = cis_qp_mgh(xt[0], xt[1], &gxt, &gyt, Ht);
        ft = cis_qp_sq(xt[0], xt[1], u0, u1);
        nu = py_max(nu, 1.5 * lam_new + 1e-3);
        model = 2.0 * ((x[0] - u0) * d0 + (x[1] - u1) * d1)
                + 0.5 * (M[0] * d0 * d0 + 2.0 * M[1] * d0 * d1 + M[2] * d1 * d1);
        viol = py_max(0.0, -g);
        viol_t = py_max(0.0, -gt);
        pred = -model + nu * (viol - py_max(0.0, -(g + gx * d0 + gy * d1)));
        ared = (f + nu * viol) - (ft + nu * viol_t);
        rho = pred > 1e-14 ? ared / pred : (ared >= -1e-14 ? 1.0 : -1.0);
        within = gt >= -theta_max || gt >= g;
        if (within && (rho >= 0.05 || (step <= CIS_QP_NEWTON_TOL && gt >= 0.0))) {
            x[0] = xt[0];
            x[1] = xt[1];
            g = gt;
            gx = gxt;
            gy = gyt;
            H[0] = Ht[0];
            H[1] = Ht[1];
            H[2] = Ht[2];
            f = ft;
            gn2 = gx * gx + gy * gy;
            lam = lam_new;
            mu = mu_new;
            if (g >= CIS_FEAS_TOL && (!has_bf || f < cis_qp_sq(bf[0], bf[1], u0, u1))) {
                bf[0] = x[0];
                bf[1] = x[1];
                has_bf = 1;
            }
            if (rho > 0.75 && at_edge) radius = py_min(2.0 * radius, CIS_QP_RADIUS_MAX);
        } else {
            radius = 0.5 * py_max(fabs(d0), fabs(d1));
            if (radius < 1e-12) break;
        }
    }
    *lam_out = lam;
    if (g >= CIS_FEAS_TOL) {
        x_out[0] = x[0];
        x_out[1] = x[1];
        return 1;
    }
    if (!cis_qp_backtrack(vd, bd, x, has_bf, bf, x_out)) return 14;
    return 1;
}

/* NearestSearch._polar_start: returns 1 with the start s and the best admissible sample
 * (at distance *d_best), or 0 (no admissible sample). */
static int cis_qp_polar_start(double u0, double u1, const cis_qbox *b, double d_ub,
                              double s[2], double best[2], double *d_best)
{
    double cross[CIS_QP_N_RAYS], rad[CIS_QP_N_RADII], db = INFINITY, rk, th, rm, rp;
    int k, j, kb = -1, jb = -1, K = CIS_QP_N_RAYS;
    for (j = 0; j < CIS_QP_N_RADII; ++j) rad[j] = d_ub * cis_qp_rad_frac[j];
    for (k = 0; k < K; ++k) {
        double g_prev = -INFINITY;
        cross[k] = INFINITY;
        for (j = 0; j < CIS_QP_N_RADII; ++j) {
            const double p0 = u0 + d_ub * cis_qp_polar[k][j][0];
            const double p1 = u1 + d_ub * cis_qp_polar[k][j][1];
            double g = -INFINITY;
            if (p0 >= b->lo0 && p1 >= b->lo1 && p0 <= b->hi0 && p1 <= b->hi1
                && p0 * p0 + p1 * p1 <= b->r * b->r)
                g = cis_qp_margin(p0, p1);
            if (g >= CIS_FEAS_TOL) { /* the ray's first admissible sample */
                if (rad[j] < db) {
                    kb = k;
                    jb = j;
                    db = rad[j];
                }
                cross[k] = g_prev > -INFINITY
                               ? rad[j - 1] + (rad[j] - rad[j - 1]) * (-g_prev) / (g - g_prev)
                               : rad[j];
                break;
            }
            g_prev = g;
        }
    }
    if (kb < 0) return 0;
    best[0] = u0 + d_ub * cis_qp_polar[kb][jb][0];
    best[1] = u1 + d_ub * cis_qp_polar[kb][jb][1];
    *d_best = db;
    k = 0;
    for (j = 1; j < K; ++j)
        if (cross[j] < cross[k]) k = j;
    rk = cross[k];
    th = cis_qp_angles[k];
    rm = cross[(k - 1 + K) % K];
    rp = cross[(k + 1) % K];
    if (isfinite(rm) && isfinite(rp)) {
        double den = rm - 2.0 * rk + rp;
        if (den > 0.0) {
            double t = py_min(py_max(0.5 * (rm - rp) / den, -1.0), 1.0);
            th += t * 2.0 * CIS_QP_PI / K;
            rk -= 0.25 * (rm - rp) * t;
        }
    }
    cis_qp_clip(u0 + rk * cos(th), u1 + rk * sin(th), b, s);
    return 1;
}

/* NearestSearch._verify: the ring of CIS_QP_N_VERIFY points at 0.99 d around u; returns 1
 * with its admissible point of largest margin in s, else 0. */
static int cis_qp_verify(double u0, double u1, const cis_qbox *b, double d, double s[2])
{
#if CIS_QP_N_VERIFY > 0
    double m_best = -INFINITY, p0, p1, m;
    int k, any = 0;
    for (k = 0; k < CIS_QP_N_VERIFY; ++k) {
        p0 = u0 + (0.99 * d) * cis_qp_ring[k][0];
        p1 = u1 + (0.99 * d) * cis_qp_ring[k][1];
        if (!(p0 >= b->lo0 && p0 <= b->hi0 && p1 >= b->lo1 && p1 <= b->hi1
              && p0 * p0 + p1 * p1 <= b->r * b->r))
            continue;
        m = cis_qp_margin(p0, p1);
        if (!any || m > m_best) {
            m_best = m;
            s[0] = p0;
            s[1] = p1;
        }
        any = 1;
    }
    return any && m_best >= CIS_FEAS_TOL;
#else
    (void)u0, (void)u1, (void)b, (void)d, (void)s;
    return 0;
#endif
}

/* NearestSearch._nearest (the global step). Returns 1 (x, the nearest local solution), 3 (u
 * admissible as given: x = u, no local solve), a failure code (11-14) or 2 (the Python search
 * raises here). info (may be NULL) receives where the search would start again (start0,
 * start1: NearestSearch._finish's start) and the winning local solve's DNN2 multiplier. */
static int cis_qp_nearest(double u0, double u1, double vd, const cis_bounds *bd,
                          const double box[4], double x[2], double *info)
{
    cis_qbox b;
    double bx[4], c0, c1, a[2], x0[2] = {0.0, 0.0}, best[2] = {0.0, 0.0}, d_best = INFINITY;
    double sol[3][2], dist[3] = {INFINITY, INFINITY, INFINITY}, lam[3] = {0.0, 0.0, 0.0};
    int k, first = -1, adm0 = 0, has_best = 0, x0_is_best = 0, code[3] = {0, 0, 0}, n = 0;
    int win = -1;
    x[0] = u0;
    x[1] = u1;
    if (info) info[0] = u0, info[1] = u1, info[2] = 0.0;
    b.lo0 = box[0];
    b.hi0 = box[1];
    b.lo1 = box[2];
    b.hi1 = box[3];
    b.r = bd->i_max;
    if (!(CIS_DOM_VD_LO <= vd && vd <= CIS_DOM_VD_HI) || b.lo0 > b.hi0 || b.lo1 > b.hi1)
        return 11;
    cis_net_begin(vd, u0, u1);
    bx[0] = b.lo0;
    bx[1] = b.hi0;
    bx[2] = b.lo1;
    bx[3] = b.hi1;
    if (!cis_nearest_in_bounds(u0, u1, bx, b.r, &c0, &c1)) return QP_RAISES_CODE;
    cis_qp_clip(0.0, 0.0, &b, a);
    /* the segment from the nearest point of the bounds to the clipped origin */
    for (k = 0; k <= CIS_QP_N_SEG; ++k) {
        const double t = cis_qp_seg_t[k];
        if (cis_qp_margin(c0 + t * (a[0] - c0), c1 + t * (a[1] - c1)) >= CIS_FEAS_TOL) {
            first = k;
            break;
        }
    }
    adm0 = first == 0;
    if (adm0 && c0 == u0 && c1 == u1) return 3; /* admissible as given */
    if (adm0) {
        x0[0] = c0;
        x0[1] = c1;
    } else {
        double d_ub, xs0 = 0.0, xs1 = 0.0;
        if (first > 0) {
            const double t = cis_qp_seg_t[first];
            xs0 = c0 + t * (a[0] - c0);
            xs1 = c1 + t * (a[1] - c1);
            d_ub = hypot(xs0 - u0, xs1 - u1);
        } else {
            d_ub = hypot(u0, u1) + b.r;
        }
        has_best = cis_qp_polar_start(u0, u1, &b, d_ub, x0, best, &d_best);
        if (!has_best && first > 0) {
            best[0] = xs0;
            best[1] = xs1;
            d_best = d_ub;
            has_best = 1;
            x0[0] = xs0;
            x0[1] = xs1;
            x0_is_best = 1;
        }
        if (!has_best) return 12;
    }
    if (info) { /* NearestSearch._finish's start: x0 if best is None else best */
        info[0] = has_best ? best[0] : x0[0];
        info[1] = has_best ? best[1] : x0[1];
    }
    /* the local solves: from x0, from the best sample where x0's ended farther, from the
     * ring's admissible point (n_verify) */
    code[n] = cis_qp_local(u0, u1, vd, bd, &b, x0[0], x0[1], sol[n], &lam[n]);
    if (code[n] == 1) dist[n] = hypot(sol[n][0] - u0, sol[n][1] - u1);
    ++n;
    if (has_best && !x0_is_best && dist[0] > d_best * (1 + 1e-9)) {
        code[n] = cis_qp_local(u0, u1, vd, bd, &b, best[0], best[1], sol[n], &lam[n]);
        if (code[n] == 1) dist[n] = hypot(sol[n][0] - u0, sol[n][1] - u1);
        ++n;
    }
    for (k = 0; k < n; ++k)
        if (code[k] == 1 && (win < 0 || dist[k] < dist[win])) win = k;
    if (win >= 0 && CIS_QP_N_VERIFY > 0 && !adm0) {
        double s2[2];
        if (cis_qp_verify(u0, u1, &b, dist[win], s2)) {
            code[n] = cis_qp_local(u0, u1, vd, bd, &b, s2[0], s2[1], sol[n], &lam[n]);
            if (code[n] == 1) {
                dist[n] = hypot(sol[n][0] - u0, sol[n][1] - u1);
                if (dist[n] < dist[win]) win = n;
            }
            ++n;
        }
    }
    if (win < 0) { /* every local solve failed: the first one's failure */
        if (info) {
            x[0] = info[0];
            x[1] = info[1];
        }
        return code[0];
    }
    x[0] = sol[win][0];
    x[1] = sol[win][1];
    if (info) info[2] = lam[win];
    return 1;
}

static int cis_hook(double u0, double u1, double vd, const cis_bounds *b, const double box[4],
                    double x[2])
{
    const int code = cis_qp_nearest(u0, u1, vd, b, box, x, 0);
    return code == 1 || code == 3;
}

/* Projector._fallback's first stage: the composed bisection on the same point, checked. */
static int cis_hook_fallback(double u0, double u1, double vd, const cis_bounds *b,
                             const double box[4], double x[2])
{
#if CIS_QP_FALLBACK_RAYS
    return cis_rays_one(u0, u1, vd, box, b->i_max, x) == 1 && isfinite(x[0])
           && isfinite(x[1]) && cis_contains(b, x[0], x[1], CIS_CHECK_TOL)
           && cis_region_margin(vd, x[0], x[1]) - CIS_LOGIT_MARGIN >= 0.0;
#else
    (void)u0, (void)u1, (void)vd, (void)b, (void)box, (void)x;
    return 0;
#endif
}

/* ---- the qp search alone (cisopt's compiled backend, QPProjector(backend="c")) */
int cis_filter_qp_search(double u0, double u1, double vd, double id_lo, double id_hi,
                         double iq_max, double i_max, double x[2], double info[3],
                         long counts[2])
{
    cis_bounds b;
    double box[4];
    int code;
    b.vd = vd;
    b.id_lo = id_lo;
    b.id_hi = id_hi;
    b.iq_max = iq_max;
    b.i_max = i_max;
    cis_domain_box(id_lo, id_hi, iq_max, box);
    cis_ev = 0;
    cis_it = 0;
    code = cis_qp_nearest(u0, u1, vd, &b, box, x, info);
    counts[0] = cis_ev;
    counts[1] = cis_it;
    return code;
}

void cis_filter_qp_search_many(int n, const double *u, const double *vd, const double *id_lo,
                               const double *id_hi, const double *iq_max, double i_max,
                               double *x, double *info, int *code, long *counts)
{
    int k;
    for (k = 0; k < n; ++k)
        code[k] = cis_filter_qp_search(u[2 * k], u[2 * k + 1], vd[k], id_lo[k], id_hi[k],
                                       iq_max[k], i_max, x + 2 * k, info + 3 * k,
                                       counts + 2 * k);
}
""".replace("QP_RAISES_CODE", str(QP_RAISES))

#: The declarations of a ``qp`` export's search (``$hook_api`` of export_c's ``_HEADER``).
QP_API = r"""
/* The qp search alone (QPProjector's NearestSearch._nearest, the hook cisopt's compiled
 * backend calls) for the tentative current (u0, u1) at vd on the target bounds (as
 * cis_filter_search): the answer in x; where the search would start again (info[0],
 * info[1]) and the winning local solve's DNN2 multiplier (info[2]); network evaluations and
 * QPs solved in counts[0], counts[1]. Returns 1 (found), 3 (admissible as given: x = u),
 * 11-14 (failed: no current in the bounds and the domain, no admissible sample, an
 * infeasible QP at a zero gradient, no feasible point after the SQP; x = the start) or 2
 * (cisopt's search raises here). No final check: the caller checks the answer. */
int cis_filter_qp_search(double u0, double u1, double vd, double id_lo, double id_hi,
                         double iq_max, double i_max, double x[2], double info[3],
                         long counts[2]);
/* cis_filter_qp_search of n points into x[2k..], info[3k..], code[k], counts[2k..]. */
void cis_filter_qp_search_many(int n, const double *u, const double *vd, const double *id_lo,
                               const double *id_hi, const double *iq_max, double i_max,
                               double *x, double *info, int *code, long *counts);
"""
