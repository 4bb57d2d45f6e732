"""The ray searches of the fast bisection: root finder, ray intervals, the folded network."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.projection import Status, make_projector
from cisopt.projection.bench import bench_actions, exact_distances
from cisopt.projection.bisection import VECTOR_MIN
from cisopt.projection.rays import FEAS_TOL, RayNet, interval, intervals, root, roots
from cisopt.region import load_default_region


# ------------------------------------------------------------------ root finder
@pytest.mark.parametrize("c", [0.013, 0.37, 0.5, 0.91, 0.9993])
@pytest.mark.parametrize("halving", [False, True])
def test_root_brackets_a_smooth_crossing(c, halving):
    def f(r):  # saturating like a logit: flat far from the crossing
        return 20.0 * math.tanh(8.0 * (r - c)), 1

    hi, moved, ev, it = root(f, 0.0, 1.0, f(0.0)[0], f(1.0)[0], eps=1e-4, max_iter=60,
                             halving=halving)
    assert moved and f(hi)[0] >= FEAS_TOL
    assert c <= hi < c + 1e-4
    assert ev == it


def test_root_beats_halving_on_smooth_functions():
    its = {}
    for halving in (False, True):
        n = []
        for c in np.linspace(0.05, 0.95, 19):
            def f(r, c=c):
                return math.tanh(3.0 * (r - c)) + 0.1 * (r - c), 1

            n.append(root(f, 0.0, 1.0, f(0.0)[0], f(1.0)[0], eps=1e-6, max_iter=80,
                          halving=halving)[3])
        its[halving] = np.array(n)
    # halving needs log2(1e6) = 20 steps; Illinois a fraction of that
    assert np.all(its[True] >= 19)
    assert np.median(its[False]) <= 0.5 * np.median(its[True])


def test_root_takes_the_entry_point_where_the_score_jumps():
    t_in = 0.42

    def f(r):  # outside the bounds below t_in; admissible from t_in on
        return (5.0, 1) if r >= t_in else (10.0 * (r - t_in), 0)

    hi, moved, ev, it = root(f, 0.0, 1.0, f(0.0)[0], 5.0, eps=1e-6, max_iter=60, entry=t_in)
    assert (hi, moved, ev, it) == (t_in, True, 1, 1)


def test_roots_equal_root_ray_by_ray():
    rng = np.random.default_rng(3)
    c = rng.uniform(0.02, 0.98, 50)
    k = rng.uniform(0.5, 30.0, 50)

    def f1(j):
        return lambda r: (float(np.tanh(k[j] * (r - c[j]))), 1)

    def fv(idx, r):
        return np.tanh(k[idx] * (r - c[idx])), np.ones(idx.size, dtype=int)

    lo, hi = np.zeros(50), np.ones(50)
    flo, fhi = np.tanh(-k * c), np.tanh(k * (1 - c))
    out = roots(fv, lo, hi, flo, fhi, eps=1e-7, max_iter=60)
    for j in range(50):
        one = root(f1(j), 0.0, 1.0, float(flo[j]), float(fhi[j]), eps=1e-7, max_iter=60)
        assert (out[0][j], out[1][j], out[2][j], out[3][j]) == one


# ------------------------------------------------------------------- intervals
def test_ray_interval_matches_sampling():
    rng = np.random.default_rng(0)
    for _ in range(300):
        u = rng.uniform(-30, 30, 2)
        ang = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(ang), np.sin(ang)])
        if rng.random() < 0.1:  # axis-parallel rays
            d = np.array([0.0, 1.0]) if rng.random() < 0.5 else np.array([-1.0, 0.0])
        lo0, lo1 = rng.uniform(-25, 0, 2)
        hi0, hi1 = rng.uniform(0, 25, 2)
        R = rng.uniform(5, 25)
        t_in, t_out = interval(*u, *d, (lo0, hi0, lo1, hi1), R)
        t = np.linspace(-80, 80, 16001)
        p = u + t[:, None] * d
        inside = ((p[:, 0] >= lo0) & (p[:, 0] <= hi0) & (p[:, 1] >= lo1) & (p[:, 1] <= hi1)
                  & (np.hypot(p[:, 0], p[:, 1]) <= R))
        if not inside.any():
            assert t_in > t_out or t_out - t_in < 0.02
            continue
        assert abs(t[inside][0] - t_in) <= 0.011 and abs(t[inside][-1] - t_out) <= 0.011
        vin, vout = intervals(u[None], d[None], np.array([[lo0, hi0, lo1, hi1]]), R)
        assert (float(vin[0]), float(vout[0])) == (t_in, t_out)


# --------------------------------------------------------------- folded network
def test_ray_net_agrees_with_the_region():
    region = load_default_region()
    off = region.logit_tau + 1e-3
    net = RayNet(region, off)
    rng = np.random.default_rng(1)
    for _ in range(50):
        vd = rng.uniform(100, 200)
        u = rng.uniform(-20, 20, 2)
        ang = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(ang), np.sin(ang)])
        r = rng.uniform(0, 10)
        a = net.pre(net.const(vd), *u)
        B = d[0] * net.w_id + d[1] * net.w_iq
        x = u + r * d
        z = region.logit(np.array([[vd, *x]]))[0] - off
        assert net.value(a, B, r) == pytest.approx(z, abs=1e-11)
        m, g0, g1 = net.grad(net.pre(net.const(vd), *x))
        _, g = region.grad_logit(np.array([[vd, *x]]))
        assert m == pytest.approx(z, abs=1e-11)
        assert (g0, g1) == pytest.approx(tuple(g[0, 1:]), abs=1e-10)


# ------------------------------------------------------------------ projector
def _inputs(p, n, seed):
    return bench_actions(p.limits, n, seed)


def test_illinois_halving_and_batch_agree():
    ill, hal = make_projector("bisection"), make_projector("bisection", search="halving")
    a, v = _inputs(ill, 150, 11)
    singles = [ill.project(a[j:j + 1], float(v[j])) for j in range(len(a))]
    op = np.concatenate([r.op for r in singles])
    st = np.concatenate([r.status for r in singles])
    assert len(a) >= VECTOR_MIN
    batch = ill.project(a, v)
    np.testing.assert_allclose(batch.op, op, rtol=0, atol=1e-9)
    assert np.array_equal(batch.status, st)
    h = hal.project(a, v)
    moved = st == Status.PROJECTED
    assert moved.sum() > 20
    # the same rays, bracketed to the same width: the same points to eps_r
    assert np.max(np.abs(h.distance[moved] - batch.distance[moved])) <= 2 * ill.eps_r
    # with fewer network evaluations
    assert batch.evals[moved].sum() < h.evals[moved].sum()


def test_illinois_is_mostly_the_nearest_point_and_far_better_than_the_paper_search():
    ill, paper = make_projector("bisection"), make_projector("bisection", search="paper")
    a, v = _inputs(ill, 200, 5)
    d_ref = exact_distances(ill.region, a, v, ill)
    need = d_ref > 1e-9
    assert need.sum() > 40
    r_ill = np.concatenate([ill.project(a[j:j + 1], float(v[j])).distance for j in range(200)])
    r_pap = np.concatenate([paper.project(a[j:j + 1], float(v[j])).distance
                            for j in range(200)])
    ratio_ill, ratio_pap = r_ill[need] / d_ref[need], r_pap[need] / d_ref[need]
    assert np.mean(ratio_ill > 1.01) <= 0.10
    assert np.mean(ratio_ill > 1.01) < np.mean(ratio_pap > 1.01)
    assert ratio_ill.max() <= 1.2


def test_bad_search_settings_are_refused():
    with pytest.raises(InvalidParameterError, match="search"):
        make_projector("bisection", search="bisect")
    with pytest.raises(InvalidParameterError, match="refine"):
        make_projector("bisection", search="paper", refine=2)
    with pytest.raises(InvalidParameterError, match="refine"):
        make_projector("bisection", refine=-1)


def test_nearest_in_bounds_matches_a_dense_search():
    from cisopt.projection.rays import nearest_in_bounds

    rng = np.random.default_rng(2)
    ang = np.linspace(0, 2 * np.pi, 4001)
    for _ in range(200):
        box = (rng.uniform(-25, -1), rng.uniform(1, 25), rng.uniform(-25, -1), rng.uniform(1, 25))
        R = rng.uniform(3, 30)
        u = rng.uniform(-40, 40, 2)
        q = np.array(nearest_in_bounds(*u, box, R))
        assert box[0] - 1e-12 <= q[0] <= box[1] + 1e-12 and box[2] - 1e-12 <= q[1] <= box[3] + 1e-12
        assert np.hypot(*q) <= R + 1e-9
        # dense candidates: a grid of the box clipped to the disc, and the circle
        g = np.stack(np.meshgrid(np.linspace(box[0], box[1], 301),
                                 np.linspace(box[2], box[3], 301)), -1).reshape(-1, 2)
        c = R * np.column_stack([np.cos(ang), np.sin(ang)])
        cand = np.concatenate([g[np.hypot(*g.T) <= R],
                               c[(c[:, 0] >= box[0]) & (c[:, 0] <= box[1]) & (c[:, 1] >= box[2])
                                 & (c[:, 1] <= box[3])]])
        assert np.hypot(*(q - u)) <= np.hypot(*(cand - u).T).min() + 1e-9
