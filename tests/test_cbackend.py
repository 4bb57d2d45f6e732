"""The compiled backend of the bisection projector (``backend="c"``, ``projection.cbackend``).

The c backend's results equal the numpy backend's (statuses, reasons, evaluations and
iterations identical, actions to 1e-9 A) on 2,000 benchmark actions, one at a time and in
batches; the library is cached (built once per key, rebuilt when corrupted or missing);
unsupported settings are refused naming ``backend``; the env's safety filter takes it.
Every test uses its own cache folder (``CISOPT_CACHE``).
"""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from cisopt.errors import InvalidOperatingPointError, InvalidParameterError
from cisopt.projection import Status, make_projector
from cisopt.projection import cbackend as cb
from cisopt.projection.bench import bench_actions
from cisopt.projection.bisection import BisectionProjector
from cisopt.projection.export_c import find_c_compiler

needs_cc = pytest.mark.skipif(find_c_compiler() is None,
                              reason="no C compiler (cc, gcc or clang) on PATH: backend='c' "
                              "cannot be built")

N = 2000


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A cache folder for the module (set as ``CISOPT_CACHE`` around each use)."""
    return tmp_path_factory.mktemp("cisopt_cache")


@pytest.fixture
def in_cache(cache, monkeypatch):
    monkeypatch.setenv("CISOPT_CACHE", str(cache))
    return cache


@pytest.fixture(scope="module")
def pair(cache):
    """``(numpy projector, c projector)``, the c one built into the module's cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("CISOPT_CACHE", str(cache))
    cb._LOADED.clear()  # a library another test loaded from another cache is not this one's
    try:
        return make_projector("bisection"), make_projector("bisection", backend="c")
    finally:
        mp.undo()


@pytest.fixture(scope="module")
def actions(pair):
    return bench_actions(pair[0].limits, N, 0)  # as cisopt bench projection draws them


def _same(rn, rc, vd):
    """Two ProjectionResults agree: statuses, reasons, counts exactly; actions to 1e-9 A."""
    np.testing.assert_array_equal(rc.status, rn.status)
    assert rc.reason == rn.reason
    np.testing.assert_array_equal(rc.evals, rn.evals)
    np.testing.assert_array_equal(rc.iterations, rn.iterations)
    diff = np.abs(rc.action - rn.action).max(axis=1) / vd
    assert diff.max() <= 1e-9, diff.max()
    np.testing.assert_allclose(rc.distance, rn.distance, rtol=0, atol=1e-9)
    un = rn.status == Status.UNCHANGED
    np.testing.assert_array_equal(rc.action[un], rn.action[un])


@needs_cc
def test_single_calls_equal_numpy(pair, actions):
    pn, pc = pair
    a, vd = actions
    assert pc.backend_used == "c" and "backend_used='c'" in repr(pc)
    st = []
    for j in range(N):
        rn, rc = pn.project(a[j:j + 1], float(vd[j])), pc.project(a[j:j + 1], float(vd[j]))
        _same(rn, rc, vd[j:j + 1])
        assert rc.wall_time > 0.0
        st.append(rc.status[0])
    counts = np.bincount(st, minlength=4)
    assert counts[Status.UNCHANGED] > 0 and counts[Status.PROJECTED] > 0


@needs_cc
@pytest.mark.parametrize("batch", [1024, 7])
def test_batches_equal_numpy(pair, actions, batch):
    pn, pc = pair
    a, vd = actions
    for j in range(0, N if batch > 8 else 70, batch):
        s = slice(j, j + batch)
        _same(pn.project(a[s], vd[s]), pc.project(a[s], vd[s]), vd[s])


@needs_cc
def test_soc_and_vd_edges_equal_numpy(pair):
    pn, pc = pair
    lim = pn.limits
    rng = np.random.default_rng(1)
    a = rng.uniform(-1.0, 1.0, (300, 2)) * [lim.p_max, lim.q_max]
    vd = rng.uniform(lim.v_min - 20, lim.v_max + 20, 300)
    # at a SOC limit the shrunk bounds exclude the origin (the anchor): the search fails
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 100), [lim.soc_min] * 50,
                          lim.soc_max - rng.uniform(0, 8e-4, 100), [lim.soc_max] * 50])
    rn, rc = pn.project(a, vd, soc), pc.project(a, vd, soc)
    _same(rn, rc, vd)
    assert (rc.status == Status.INFEASIBLE).any()  # vd out of range
    assert any("no admissible anchor" in why for why in rc.reason)
    for j in range(0, 300, 7):
        _same(pn.project(a[j], float(vd[j]), float(soc[j])),
              pc.project(a[j], float(vd[j]), float(soc[j])), vd[j:j + 1])


@needs_cc
def test_library_entry_points_equal_the_filter(pair, actions):
    """project_one / project_many (the whole C filter in C) match the projector."""
    pn, pc = pair
    a, vd = actions
    lib = pc._clib
    out, st = lib.project_many(a[:500], vd[:500])
    r = pn.project(a[:500], vd[:500])
    np.testing.assert_array_equal(st, r.status)
    assert np.max(np.abs(out - r.action).max(axis=1) / vd[:500]) <= 1e-9
    for j in range(0, 500, 25):
        s, P, Q = lib.project_one(a[j, 0], a[j, 1], vd[j])
        assert isinstance(s, Status) and s == st[j]
        assert (P, Q) == tuple(out[j])
    with pytest.raises(InvalidOperatingPointError, match="soc"):
        lib.project_one(1.0, 1.0, 170.0, soc=2.0)
    with pytest.raises(InvalidOperatingPointError, match="rejected action 1"):
        lib.project_many([[1.0, 1.0], [np.nan, 1.0]], 170.0)


@needs_cc
def test_cache_is_reused(pair, in_cache):
    _, pc = pair
    builds = cb.build_count()
    entry = in_cache / "c-filter" / pc._clib.key
    lib_file = pc._clib.path
    mtime = lib_file.stat().st_mtime_ns
    cb._LOADED.clear()  # as a fresh process would: only the folder is left
    p2 = make_projector("bisection", backend="c")
    assert cb.build_count() == builds
    assert p2._clib.path == lib_file and lib_file.stat().st_mtime_ns == mtime
    assert p2._clib.key == pc._clib.key and entry.is_dir()
    # another key (tau, seed) is another entry
    p3 = make_projector("bisection", backend="c", seed=3)
    assert cb.build_count() == builds + 1 and p3._clib.key != pc._clib.key


@needs_cc
@pytest.mark.parametrize("damage", ["corrupt", "missing", "no-manifest"])
def test_damaged_entry_is_rebuilt(pair, actions, in_cache, damage):
    pn, _ = pair
    p = make_projector("bisection", backend="c", seed=11)
    entry = p._clib.path.parent
    if damage == "corrupt":
        # replace the file, as another process would: writing into the library in place
        # would change the pages this process has mapped (SIGBUS later, at exit)
        tmp = p._clib.path.with_name(p._clib.path.name + ".damaged")
        tmp.write_bytes(b"not a library")
        os.replace(tmp, p._clib.path)
    elif damage == "missing":
        p._clib.path.unlink()
    else:
        (entry / "build.json").unlink()
    cb._LOADED.clear()
    builds = cb.build_count()
    p2 = make_projector("bisection", backend="c", seed=11)
    assert cb.build_count() == builds + 1
    assert p2._clib.path.is_file() and p2._clib.path.parent == entry
    assert not [d for d in entry.parent.iterdir() if d.name.startswith(f".{p2._clib.key}")]
    a, vd = actions
    pn11 = make_projector("bisection", seed=11)
    _same(pn11.project(a[:300], vd[:300]), p2.project(a[:300], vd[:300]), vd[:300])


@needs_cc
def test_pickles_for_workers(pair, actions):
    _, pc = pair
    p2 = pickle.loads(pickle.dumps(pc))
    a, vd = actions
    assert p2.backend_used == "c" and p2._clib is not None
    _same(pc.project(a[:50], vd[:50]), p2.project(a[:50], vd[:50]), vd[:50])


@pytest.mark.parametrize("opts, word", [
    ({"search": "halving"}, "search"), ({"search": "paper"}, "search"),
    ({"refine": 1}, "refine"), ({"n_directions": 8}, "n_directions"),
    ({"eps_r": 1e-3}, "eps_r"), ({"max_iter": 20}, "max_iter"),
    ({"update_anchors": True}, "update_anchors"), ({"anchors": [[1.0, 0.0]]}, "anchors"),
])
def test_unsupported_settings_are_refused(opts, word, in_cache):
    with pytest.raises(InvalidParameterError, match=rf"backend='c'.*{word}"):
        make_projector("bisection", backend="c", **opts)
    p = make_projector("bisection", backend="auto", **opts)  # auto: numpy, and why
    assert p.backend_used == "numpy" and word in p.backend_reason


def test_bad_backend_name():
    with pytest.raises(InvalidParameterError, match="backend must be one of"):
        BisectionProjector(backend="fortran")


def test_no_compiler(monkeypatch, in_cache):
    import importlib

    ex = importlib.import_module("cisopt.projection.export_c")  # the module, not the function
    monkeypatch.setattr(ex, "find_c_compiler", lambda: None)
    with pytest.raises(InvalidParameterError, match=r"backend='c'.*no C compiler"):
        make_projector("bisection", backend="c")
    p = make_projector("bisection", backend="auto")
    assert p.backend_used == "numpy" and "no C compiler" in p.backend_reason
    assert "backend_used='numpy'" in repr(p)


@needs_cc
def test_auto_picks_c(in_cache):
    assert make_projector("bisection", backend="auto").backend_used == "c"
    assert make_projector("bisection").backend_used == "numpy"


@needs_cc
def test_in_the_env_safety_filter(in_cache):
    from cisopt.envs import ESSFrequencyEnv, make_filter

    envs = [make_filter(ESSFrequencyEnv(), "bisection", backend=b) for b in ("c", "numpy")]
    assert envs[0].projector.backend_used == "c"
    steps = []
    for env in envs:
        env.reset(seed=0)
        rng = np.random.default_rng(5)
        rows = []
        for _ in range(60):
            _, r, term, trunc, info = env.step(rng.uniform(-1.0, 1.0, 2).astype(np.float32))
            out = info["projection"]
            rows.append((r, out.status, out.projector_status, out.executed, out.evals,
                         out.reason))
            if term or trunc:
                break
        steps.append(rows)
    assert len(steps[0]) == len(steps[1]) > 10
    moved = 0
    for (r0, *s0, e0, ev0, w0), (r1, *s1, e1, ev1, w1) in zip(*steps, strict=True):
        assert s0 == s1 and ev0 == ev1 and w0 == w1
        assert abs(r0 - r1) <= 1e-9 * max(1.0, abs(r0))
        np.testing.assert_allclose(e0, e1, rtol=0, atol=1e-6)  # W, var: 1e-9 A at 1e3 V
        moved += s0[1] is not Status.UNCHANGED
    assert moved > 0


@needs_cc
def test_use_region_follows(actions, in_cache):
    import copy

    pc = make_projector("bisection", backend="c")
    pn = make_projector("bisection")
    builds, lib = cb.build_count(), pc._clib
    same = copy.deepcopy(pc.region)  # another object, the same content: the same library
    pc.use_region(same)
    pn.use_region(copy.deepcopy(pn.region))
    assert pc._clib is lib and cb.build_count() == builds
    a, vd = actions
    _same(pn.project(a[:200], vd[:200]), pc.project(a[:200], vd[:200]), vd[:200])
