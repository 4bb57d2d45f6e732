"""qp and nlp: nearest by default, no solver fallbacks, deterministic (issue 16).

Behavioural checks, not timings: on random actions of the non-convex presets
the projection is within 1 % of the exact nearest distance to the target set
(a dense polar search on the same margin) for the stated share, no point
ends in the fallback chain because a solver failed, and the same input gives
the same output to the bit. The lean DNN2 of the SQP agrees with the region.
"""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.model import system_params
from cisopt.projection import Status, dense_polar_projection, make_projector
from cisopt.projection.bench import bench_actions
from cisopt.projection.qp import LeanDNN2
from cisopt.region import load_default_region

NON_CONVEX = ("dc-link", "pq", "pq-lcl")
#: Most projections per preset farther than 1.01 x the exact nearest distance, of the
#: ~80 of 160 random actions that need one (issue 16: nlp <= 0.5 %, qp <= 2 % on 10,000
#: actions; before it, nlp missed 2-4 % and qp 8-12 %, i.e. 2-3 and 6-10 of these).
MAX_NOT_NEAREST = {"nlp": 1, "qp": 2}


def _actions(p, n, seed):
    return bench_actions(p.limits, n, seed)


def _exact_distance(p, action, vd):
    """Distance to the target set (bounds shrunk by the output margin, margin >= 0)."""
    b = p.bounds(np.array([vd]), None).shrunk(p.current_margin)
    i_u = action / vd

    def admissible(pts):
        ok = b.contains(pts)
        if ok.any():
            ok[ok] = p.margin(np.full(int(ok.sum()), vd), pts[ok]) >= 0.0
        return ok

    x, _ = dense_polar_projection(admissible, i_u, float(np.hypot(*i_u)) + p.limits.i_max)
    return np.inf if x is None else float(np.hypot(*(x - i_u)))


@pytest.fixture(scope="module")
def regions():
    return {s: load_default_region(system_params(s)) for s in NON_CONVEX}


@pytest.fixture(scope="module")
def cases(regions):
    """Per preset: the actions that need a projection and their exact distances."""
    out = {}
    for s, region in regions.items():
        p = make_projector("qp", region=region)
        a, v = _actions(p, 160, seed=16)
        need = ~p.admissible(v, a / v[:, None])
        a, v = a[need], v[need]
        out[s] = (a, v, np.array([_exact_distance(p, a[k], v[k]) for k in range(len(a))]))
    return out


@pytest.mark.parametrize("method", ["qp", "nlp"])
@pytest.mark.parametrize("system", NON_CONVEX)
def test_nearest_by_default_and_no_solver_fallback(method, system, regions, cases):
    p = make_projector(method, region=regions[system])
    a, v, d_ref = cases[system]
    res = [p.project(a[k:k + 1], float(v[k])) for k in range(len(a))]
    status = np.array([r.status[0] for r in res])
    reasons = [r.reason[0] for r in res]
    assert np.all(status == Status.PROJECTED), [r for r in reasons if r]
    dist = np.array([r.distance[0] for r in res])
    # (the dense search can miss a thin horn of the set: a projection may be nearer)
    misses = int(np.sum(dist > 1.01 * d_ref))
    assert misses <= MAX_NOT_NEAREST[method], (misses, len(dist), np.sort(dist / d_ref)[-5:])


@pytest.mark.parametrize("method", ["qp", "nlp"])
def test_same_input_same_output_to_the_bit(method, regions):
    p = make_projector(method, region=regions["pq-lcl"])
    a, v = _actions(p, 60, seed=3)
    first = p.project(a, v)
    p.project(np.array([[3000.0, -3000.0], [-2500.0, 2900.0]]), 130.0)  # some history
    again = p.project(a, v)
    singles = np.array([p.project(a[k:k + 1], float(v[k])).action[0] for k in range(len(a))])
    assert np.array_equal(first.action, again.action)
    assert np.array_equal(first.action, singles)
    assert np.array_equal(first.status, again.status)
    # a second projector of the same kind (its own solver workspace) agrees too
    other = make_projector(method, region=regions["pq-lcl"]).project(a, v)
    assert np.array_equal(first.action, other.action)


@pytest.mark.parametrize("method", ["qp", "nlp"])
def test_multistart_and_the_local_only_path_still_work(method, regions, cases):
    region = regions["dc-link"]
    a, v, d_ref = cases["dc-link"]
    a, v, d_ref = a[:25], v[:25], d_ref[:25]
    default = make_projector(method, region=region).project(a, v)
    multi = make_projector(method, region=region, multistart=True).project(a, v)
    local = make_projector(method, region=region, global_step=False).project(a, v)
    for res in (multi, local):
        assert np.all(res.status == Status.PROJECTED)
        assert np.all(region.is_safe(res.op, tau=region.tau))
    # the extra start keeps the nearest admissible candidate: never farther
    assert np.all(multi.distance <= default.distance + 1e-9)


def test_lean_dnn2_matches_the_region(regions):
    region = regions["pq"]
    p = make_projector("qp", region=region)
    offset = p.logit_tau + p.logit_margin
    rng = np.random.default_rng(5)
    ops = np.column_stack([rng.uniform(100, 200, 40), rng.uniform(-20, 20, (40, 2))])
    z, grad = region.grad_logit(ops)
    for k, (vd, i0, i1) in enumerate(ops):
        lean = LeanDNN2(region, offset).at(vd)
        m, g0, g1, H = lean.margin_grad_hess(i0, i1)
        assert abs(m + offset - z[k]) <= 1e-12 * max(1.0, abs(z[k]))
        assert np.allclose([g0, g1], grad[k, 1:], rtol=0, atol=1e-12)
        assert abs(lean.margins(np.array([[i0, i1]]))[0] - m) <= 1e-12
        assert np.allclose(lean.margin_grad(i0, i1), (m, g0, g1), rtol=0, atol=1e-12)
        # the Hessian against central differences of the region's own gradient
        h = 1e-5
        fd = np.array([(region.grad_logit(ops[k] + h * e)[1][0, 1:]
                        - region.grad_logit(ops[k] - h * e)[1][0, 1:]) / (2 * h)
                       for e in (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))])
        assert np.allclose(H, fd, rtol=1e-5, atol=1e-6)
        assert np.allclose(H, H.T)
        # the float32 screening is close, never an answer
        assert abs(lean.screen(np.array([[i0, i1]]))[0] - m) < 1e-3


def test_a_failed_start_is_retried_before_the_fallback_chain(regions, monkeypatch):
    # the first local solve of every point fails; the second start answers
    p = make_projector("nlp", region=regions["dc-link"])
    a, v = _needing(p)
    a, v = a[:10], v[:10]
    orig = p._solve_point
    calls = {"n": 0}

    def first_fails(i_u, x0, bk):
        calls["n"] += 1
        sol = orig(i_u, x0, bk)
        if calls["n"] % 2 == 1:
            sol.ok, sol.reason = False, "IPOPT: Restoration_Failed"
        return sol

    monkeypatch.setattr(p, "_solve_point", first_fails)
    res = [p.project(a[k:k + 1], float(v[k])) for k in range(len(a))]
    # points whose answer needs the polar step get a second start and stay PROJECTED
    assert sum(r.status[0] == Status.PROJECTED for r in res) >= 1
    for r in res:
        if r.status[0] != Status.PROJECTED:
            assert r.reason[0].startswith("IPOPT: Restoration_Failed")


def _needing(p, n=80, seed=21):
    a, v = _actions(p, n, seed)
    need = ~p.admissible(v, a / v[:, None])
    return a[need], v[need]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["qp", "nlp"])
@pytest.mark.parametrize("system", ["paper", "dc-link", "lcl", "pq", "pq-lcl"])
def test_no_solver_fallback_on_two_thousand_actions(method, system):
    region = load_default_region(system_params(system))
    p = make_projector(method, region=region)
    a, v = _actions(p, 2000, seed=0)
    res = [p.project(a[k:k + 1], float(v[k])) for k in range(len(a))]
    bad = [r.reason[0] for r in res if r.status[0] in (Status.FALLBACK, Status.INFEASIBLE)]
    assert not bad, bad[:5]


class _Recorder:
    """IPOPT's solver function, recording each call's starting multipliers and IPOPT's own.

    IPOPT's own are those of the cold solver from the same point without any
    multipliers (IPOPT's primal-dual iterates from scratch): the warm solver
    from a KKT point ends at its start, so its final multipliers would be the
    start's again.
    """

    def __init__(self, solver):
        self.solver, self.calls = solver, []

    def __call__(self, *, cold=False, **kw):
        out = self.solver(cold=cold, **kw)
        iters = int(self.solver.stats()["iter_count"])
        ref = self.solver.cold(**{**kw, "lam_g0": [0.0, 0.0], "lam_x0": [0.0, 0.0]})
        assert self.solver.cold.stats()["success"]
        assert np.allclose(np.asarray(ref["x"]).ravel(), np.asarray(out["x"]).ravel(),
                           rtol=0, atol=1e-6)
        self.calls.append((np.r_[kw["lam_g0"], kw["lam_x0"]],
                           np.r_[np.asarray(ref["lam_g"]).ravel(),
                                 np.asarray(ref["lam_x"]).ravel()], iters, cold))
        self.solver(cold=cold, **kw)  # the projector reads the warm call's stats
        return out

    def stats(self):
        return self.solver.stats()


@pytest.mark.parametrize("system", ["paper", "pq-lcl"])
def test_ipopt_starts_at_a_kkt_point(system):
    """IPOPT's warm start carries the KKT multipliers of the search's local solution.

    Checked against IPOPT's own multipliers at its answer (an independent
    computation: IPOPT's primal-dual iterates) on the actions that need a
    projection, among them some where the disc or a box face is active beside
    the DNN2 row; and so IPOPT's convergence test at its start passes on most
    (iteration 0), at most one iteration on every point (it needed two to
    four from the DNN2 row's multiplier alone).
    """
    region = load_default_region(system_params(system))
    p = make_projector("nlp", region=region)
    a, v = _actions(p, 120, seed=17)
    need = ~p.admissible(v, a / v[:, None])
    p._solver = rec = _Recorder(p._solver)
    res = p.project(a[need], v[need])
    assert (res.status == Status.PROJECTED).all()
    assert len(rec.calls) == int(need.sum()) >= 20  # one IPOPT call each: the warm one
    several = 0
    assert not any(c[3] for c in rec.calls)  # every start a KKT point: the warm solver
    for start, final, _, _ in rec.calls:
        scale = max(1.0, float(np.abs(final).max()))
        assert np.allclose(start, final, rtol=0, atol=1e-5 * scale)
        several += int(np.count_nonzero(start) > 1)
    assert several >= 1  # a point with the disc or a box face active beside the DNN2 row
    iters = np.array([c[2] for c in rec.calls])
    assert iters.max() <= 1 and np.mean(iters == 0) >= 0.75
