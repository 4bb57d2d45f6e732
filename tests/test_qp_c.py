"""The qp projector in C: its export (``export_c``) and its compiled backend (``backend="c"``).

The C search is the Python one ported line by line, except that each QP of the
SQP is solved in closed form (Python: OSQP, then the same closed form on OSQP's
active rows) and the screens are in float64 (Python: float32, which only picks
the starts). On the paper system the two agree on every action: identical
statuses and reasons, currents equal to 1e-9 A (the benchmark's 10,000 actions,
SOC near its limits, vd out of range). On a non-convex preset a float32 and a
float64 screen can start the SQP a few 1e-7 A apart, which moves its answer
within the step tolerance and, rarely, into another local solution: there the
statuses agree and the answers to 1e-6 A on all but a few actions.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.model import system_params
from cisopt.projection import Status, make_projector
from cisopt.projection.bench import bench_actions
from cisopt.projection.export_c import compile_c, export_c, find_c_compiler, run_c
from cisopt.region import load_default_region

needs_cc = pytest.mark.skipif(find_c_compiler() is None,
                              reason="no C compiler (cc, gcc or clang) on PATH")


def _actions(lim, n: int, seed: int = 0):
    """Actions drawn like ``cisopt bench projection``."""
    return bench_actions(lim, n, seed)


def _one_by_one(p, a, vd, soc=None):
    rs = [p.project(a[j:j + 1], float(vd[j]), None if soc is None else float(soc[j]))
          for j in range(len(a))]
    return (np.concatenate([r.action for r in rs]), np.concatenate([r.status for r in rs]),
            [r.reason[0] for r in rs])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cisopt_cache")


def _built_in(cache, *specs):
    """The projectors ``make_projector(name, **options)`` of ``specs``, built with ``cache``
    as ``CISOPT_CACHE`` (skipped where no C compiler exists)."""
    if find_c_compiler() is None:
        pytest.skip("no C compiler (cc, gcc or clang) on PATH")
    mp = pytest.MonkeyPatch()
    mp.setenv("CISOPT_CACHE", str(cache))
    try:
        return tuple(make_projector(name, **options) for name, options in specs)
    finally:
        mp.undo()


@pytest.fixture(scope="module")
def qp_pair(cache):
    """``(numpy qp, c qp)``, the c one built into the module's cache."""
    return _built_in(cache, ("qp", {}), ("qp", {"backend": "c"}))


@pytest.fixture(scope="module")
def bench(qp_pair):
    """The benchmark's 10,000 actions and the numpy projector's answers, one call each."""
    pn, _ = qp_pair
    a, vd = _actions(pn.limits, 10_000)
    return a, vd, _one_by_one(pn, a, vd)


@pytest.fixture(scope="module")
def qp_filter(qp_pair, tmp_path_factory):
    pn, _ = qp_pair
    exp = export_c(pn, tmp_path_factory.mktemp("qp_filter"))
    return exp, compile_c(exp)


def _assert_equal(got, want, vd, tol=1e-9):
    (ga, gs, *gr), (wa, ws, *wr) = got, want
    np.testing.assert_array_equal(gs, ws)
    if gr and wr:
        assert gr[0] == wr[0]
    diff = np.abs(ga - wa).max(axis=1) / vd
    off = np.flatnonzero(diff > tol)
    assert off.size == 0, (off, diff[off])


@needs_cc
def test_backend_equals_numpy_one_at_a_time(qp_pair, bench):
    pn, pc = qp_pair
    a, vd, want = bench
    assert pc.backend_used == "c" and "backend_used='c'" in repr(pc)
    got = _one_by_one(pc, a[:3000], vd[:3000])
    _assert_equal(got, tuple(x[:3000] for x in want), vd[:3000])
    counts = np.bincount(got[1], minlength=4)
    assert counts[Status.UNCHANGED] > 0 and counts[Status.PROJECTED] > 500


@needs_cc
def test_backend_batches_equal_its_single_calls(qp_pair, bench):
    _, pc = qp_pair
    a, vd, want = bench
    for j in range(0, 2048, 1024):
        s = slice(j, j + 1024)
        r = pc.project(a[s], vd[s])
        _assert_equal((r.action, r.status, list(r.reason)),
                      (want[0][s], want[1][s], want[2][s]), vd[s])


@needs_cc
def test_backend_at_soc_and_vd_edges(qp_pair):
    pn, pc = qp_pair
    lim = pn.limits
    rng = np.random.default_rng(1)
    a, _ = _actions(lim, 400, seed=1)
    vd = rng.uniform(lim.v_min - 20, lim.v_max + 20, 400)
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 150), [lim.soc_min] * 50,
                          lim.soc_max - rng.uniform(0, 8e-4, 150), [lim.soc_max] * 50])
    want = _one_by_one(pn, a, vd, soc)
    _assert_equal(_one_by_one(pc, a, vd, soc), want, vd)
    assert (want[1] == Status.INFEASIBLE).any()  # vd out of range: zero power
    rb = pc.project(a, vd, soc)
    _assert_equal((rb.action, rb.status, list(rb.reason)), want, vd)


@needs_cc
def test_export_equals_python_on_the_benchmark(qp_pair, bench, qp_filter):
    pn, _ = qp_pair
    a, vd, want = bench
    exp, harness = qp_filter
    c_act, c_st = run_c(harness, a, vd)
    _assert_equal((c_act, c_st), want[:2], vd)
    un = c_st == Status.UNCHANGED
    np.testing.assert_array_equal(c_act[un], a[un])
    assert (c_st == Status.PROJECTED).sum() > 2000
    man = json.loads(exp.manifest.read_text())
    assert man["config"]["method"] == "qp"
    assert man["config"]["settings"]["n_rays"] == pn.n_rays
    assert man["config"]["settings"]["fallback"]["search"] == "illinois"
    header = exp.header.read_text()
    assert "projector:      qp;" in header and "int cis_filter_qp_search(" in header
    for f in (exp.source, exp.harness, *exp.network, exp.header):
        text = f.read_text()
        assert not any(w + "(" in text for w in ("malloc", "calloc", "realloc", "free "))


@needs_cc
def test_export_at_soc_and_vd_edges(qp_pair, qp_filter):
    pn, _ = qp_pair
    _, harness = qp_filter
    lim = pn.limits
    rng = np.random.default_rng(4)
    a, vd = _actions(lim, 500, seed=4)
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 200), [lim.soc_min] * 50,
                          lim.soc_max - rng.uniform(0, 8e-4, 200), [lim.soc_max] * 50])
    _assert_equal(run_c(harness, a, vd, soc), _one_by_one(pn, a, vd, soc)[:2], vd)
    v2 = np.concatenate([rng.uniform(50.0, lim.v_min, 40), rng.uniform(lim.v_max, 260.0, 40)])
    v2[:40] = np.minimum(v2[:40], np.nextafter(lim.v_min, 0.0))
    c_act, c_st = run_c(harness, a[:80], v2)
    assert (c_st == Status.INFEASIBLE).all() and (c_act == 0.0).all()


@needs_cc
def test_export_on_a_non_convex_preset(tmp_path):
    """dc-link: statuses equal; answers to 1e-6 A but for a few that start another basin."""
    region = load_default_region(system_params("dc-link"))
    p = make_projector("qp", region=region)
    a, vd = _actions(p.limits, 2000, seed=3)
    py_act, py_st, _ = _one_by_one(p, a, vd)
    c_act, c_st = run_c(compile_c(export_c(p, tmp_path)), a, vd)
    np.testing.assert_array_equal(c_st, py_st)
    diff = np.abs(c_act - py_act).max(axis=1) / vd
    assert np.mean(diff <= 1e-6) >= 0.995, np.sort(diff)[-12:]
    # every C answer passes the projector's own check (the guarantee is not round-off)
    moved = c_st == Status.PROJECTED
    assert p.admissible(vd[moved], c_act[moved] / vd[moved, None]).all()
    d_c = np.hypot(*(c_act - a).T) / vd
    d_py = np.hypot(*(py_act - a).T) / vd
    assert np.mean(d_c <= d_py + 1e-6) >= 0.995


@pytest.mark.parametrize("options, setting", [
    ({"multistart": True}, "multistart"),
    ({"global_step": False}, "global_step"),
])
def test_unsupported_settings_are_refused(tmp_path, options, setting):
    p = make_projector("qp", **options)
    with pytest.raises(InvalidParameterError, match=setting):
        export_c(p, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(InvalidParameterError, match=rf"backend='c' is not available.*{setting}"):
        make_projector("qp", backend="c", **options)
    auto = make_projector("qp", backend="auto", **options)
    assert auto.backend_used == "numpy" and setting in auto.backend_reason


def test_qp_export_needs_the_dense_network(tmp_path):
    with pytest.raises(InvalidParameterError, match="network='dense'"):
        export_c(make_projector("qp"), tmp_path, network="mx")


def test_qp_fallback_must_be_an_exportable_bisection(tmp_path):
    bad = make_projector("qp", fallback=make_projector("bisection", search="paper"))
    with pytest.raises(InvalidParameterError, match="fallback projector.*search"):
        export_c(bad, tmp_path)


@needs_cc
def test_qp_without_a_fallback_projector(tmp_path):
    """A qp built directly has no fallback projector: its C goes to the lattice alone."""
    from cisopt.projection import QPProjector

    p = QPProjector()
    assert p.fallback is None
    exp = export_c(p, tmp_path)
    assert "#define CIS_QP_FALLBACK_RAYS 0" in exp.source.read_text()
    a, vd = _actions(p.limits, 300, seed=5)
    _assert_equal(run_c(compile_c(exp), a, vd), _one_by_one(p, a, vd)[:2], vd)


@needs_cc
def test_search_failures_give_the_python_reasons(qp_pair):
    """The hook on bounds where the search fails: vd outside DNN2's domain (code 11), and a
    box of unstable currents only (the paper's unstable corner: no admissible sample, 12)."""
    from cisopt.projection.base import Bounds

    pn, pc = qp_pair
    one = np.ones(1)
    cases = [  # (tentative current, bounds)
        (np.array([[18.0, -8.7]]), Bounds(250.0 * one, -20.0 * one, 20.0 * one, 20.0 * one,
                                          25.0)),
        (np.array([[15.5, 0.5]]), Bounds(100.0 * one, 14.0 * one, 16.0 * one, 1.0 * one,
                                         25.0)),
    ]
    seen = set()
    for i_u, b in cases:
        hn = type(pn).__mro__[2]._project(pn, i_u, b)  # NearestSearch's numpy search
        hc = pc._project(i_u, b)
        assert not hn.ok[0] and not hc.ok[0]
        assert hc.reason == hn.reason
        seen.add(hn.reason[0].split(":")[1].strip()[:8])
    assert len(seen) == 2, seen


@needs_cc
def test_backend_follows_use_region(cache, monkeypatch):
    """use_region with another region object of the same content: the same library, no
    build; the answers stay equal to numpy's."""
    import copy

    from cisopt.projection import cbackend as cb

    monkeypatch.setenv("CISOPT_CACHE", str(cache))
    pn, pc = make_projector("qp"), make_projector("qp", backend="c")
    builds, lib = cb.build_count(), pc._clib
    pc.use_region(copy.deepcopy(pc.region))
    pn.use_region(copy.deepcopy(pn.region))
    assert pc._clib is lib and cb.build_count() == builds
    a, vd = _actions(pn.limits, 200, seed=6)
    _assert_equal(_one_by_one(pc, a, vd), _one_by_one(pn, a, vd), vd)


@needs_cc
def test_qp_with_the_verification_ring(tmp_path):
    """n_verify (the ring that checks for a nearer basin, nlp's default 48) in C too."""
    region = load_default_region(system_params("pq"))
    p = make_projector("qp", region=region, n_verify=48)
    a, vd = _actions(p.limits, 600, seed=7)
    want = _one_by_one(p, a, vd)
    got = run_c(compile_c(export_c(p, tmp_path)), a, vd)
    np.testing.assert_array_equal(got[1], want[1])
    diff = np.abs(got[0] - want[0]).max(axis=1) / vd
    assert np.mean(diff <= 1e-6) >= 0.99, np.sort(diff)[-8:]


@pytest.fixture(scope="module")
def nlp_pair(cache):
    return _built_in(cache, ("nlp", {}), ("nlp", {"backend": "c"}),
                     ("nlp", {"backend": "c", "jit": True}))


@needs_cc
def test_nlp_c_search_and_jit_equal_numpy(nlp_pair):
    """The nlp's search in C (its SQP settings, the ring) and IPOPT from the same local
    solution and multiplier, with and without JIT-compiled functions: numpy's answers."""
    pn, pc, pj = nlp_pair
    assert pc.backend_used == "c" and pj.jit and "jit=True" in repr(pj)
    lim = pn.limits
    a, vd = _actions(lim, 600)
    want = _one_by_one(pn, a, vd)
    assert (want[1] == Status.PROJECTED).sum() > 150
    for p in (pc, pj):
        _assert_equal(_one_by_one(p, a, vd), want, vd)
    rng = np.random.default_rng(8)  # SOC near its limits, vd out of range
    a2, _ = _actions(lim, 200, seed=8)
    v2 = rng.uniform(lim.v_min - 15, lim.v_max + 15, 200)
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 100),
                          lim.soc_max - rng.uniform(0, 8e-4, 100)])
    _assert_equal(_one_by_one(pc, a2, v2, soc), _one_by_one(pn, a2, v2, soc), v2)


def test_nlp_c_backend_refuses_multistart():
    with pytest.raises(InvalidParameterError, match="multistart"):
        make_projector("nlp", backend="c", multistart=True)
    auto = make_projector("nlp", backend="auto", global_step=False)
    assert auto.backend_used == "numpy" and "global_step" in auto.backend_reason
