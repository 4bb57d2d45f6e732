"""The exported C safety filter (``cisopt.projection.export_c``) equals the Python projector.

Every comparison calls the Python projector one action at a time (the
control-loop path the C filter ports) and checks identical statuses and
executed currents equal to 1e-9 A.

(The root finder counts a bisection step as halving its bracket instead of
testing ``hi - lo > 0.5 * w0`` after it, an exact tie in real arithmetic that
the last-bit difference between the CasADi-generated network and numpy's
could flip; so the two agree on every action.)
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cisopt.errors import CisoptError, InvalidOperatingPointError, InvalidParameterError
from cisopt.model import system_params
from cisopt.projection import Status, make_projector
from cisopt.projection.export_c import compile_c, export_c, find_c_compiler, run_c, time_c
from cisopt.region import load_default_region

needs_cc = pytest.mark.skipif(find_c_compiler() is None,
                              reason="no C compiler (cc, gcc or clang) on PATH")

def _bench_actions(lim, n: int, seed: int = 0):
    """Actions drawn like ``cisopt bench projection``."""
    rng = np.random.default_rng(seed)
    vd = rng.uniform(lim.v_min, lim.v_max, n)
    actions = rng.uniform(-1, 1, (n, 2)) * [lim.p_max, lim.q_max]
    return actions, vd


def _python(p, actions, vd, soc=None):
    out = np.empty_like(actions)
    st = np.empty(len(actions), dtype=np.int8)
    for j in range(len(actions)):
        s = None if soc is None else float(soc[j])
        r = p.project(actions[j:j + 1], float(vd[j]), s)
        out[j], st[j] = r.action[0], r.status[0]
    return out, st


def _compare(p, harness, actions, vd, soc=None):
    """Statuses equal everywhere; currents equal to 1e-9 A everywhere."""
    c_out, c_st = run_c(harness, actions, vd, soc)
    py_out, py_st = _python(p, actions, vd, soc)
    np.testing.assert_array_equal(c_st, py_st)
    diff = np.abs(c_out - py_out).max(axis=1) / vd
    off = np.flatnonzero(diff > 1e-9)
    assert off.size == 0, (off, diff[off])
    un = c_st == Status.UNCHANGED  # an unchanged action is returned exactly as given
    np.testing.assert_array_equal(c_out[un], actions[un])
    return c_st, off.size


@pytest.fixture(scope="module")
def default_filter(tmp_path_factory):
    p = make_projector("bisection")
    exp = export_c(p, tmp_path_factory.mktemp("c_filter"))
    return p, exp, compile_c(exp)


@needs_cc
def test_default_filter_equals_python_on_the_benchmark_actions(default_filter):
    p, _, harness = default_filter
    lim = p.limits
    actions, vd = _bench_actions(lim, 10_000)
    st, n_off = _compare(p, harness, actions, vd)
    counts = np.bincount(st, minlength=4)
    assert counts[Status.UNCHANGED] > 0 and counts[Status.PROJECTED] > 0
    # the C filter is timed like the benchmark (and is far below Python's per-call latency)
    assert 0.0 < time_c(harness, actions[:2000], vd[:2000], repeat=1) < 1e7


@needs_cc
def test_default_filter_with_soc_near_its_limits_and_vd_out_of_range(default_filter):
    p, _, harness = default_filter
    lim = p.limits
    rng = np.random.default_rng(1)
    actions, vd = _bench_actions(lim, 600, seed=1)
    # at a SOC limit the shrunk bounds exclude the origin (the anchor): the lattice answers
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 250), [lim.soc_min] * 50,
                          lim.soc_max - rng.uniform(0, 8e-4, 250), [lim.soc_max] * 50])
    st, _ = _compare(p, harness, actions, vd, soc)
    assert {Status.UNCHANGED, Status.PROJECTED, Status.FALLBACK} <= set(st.tolist())
    # vd outside [v_min, v_max] (and exactly at the ends): infeasible, zero power
    a2, _ = _bench_actions(lim, 200, seed=2)
    v2 = np.concatenate([rng.uniform(50.0, lim.v_min, 95), rng.uniform(lim.v_max, 260.0, 95),
                         [lim.v_min, lim.v_max] * 5])
    v2[:95] = np.minimum(v2[:95], np.nextafter(lim.v_min, 0.0))
    v2[95:190] = np.maximum(v2[95:190], np.nextafter(lim.v_max, np.inf))
    st2, _ = _compare(p, harness, a2, v2)
    assert np.all(st2[:190] == Status.INFEASIBLE)
    # the same with a SOC
    st3, _ = _compare(p, harness, a2, v2, np.full(200, 0.5))
    assert np.all(st3[:190] == Status.INFEASIBLE)


@needs_cc
def test_non_default_system_sx_network(tmp_path):
    """The dc-link preset's region, the network generated from ``to_casadi`` (SX)."""
    region = load_default_region(system_params("dc-link"))
    p = make_projector("bisection", region=region)
    exp = export_c(p, tmp_path, network="sx")
    harness = compile_c(exp)
    actions, vd = _bench_actions(p.limits, 2000, seed=3)
    _compare(p, harness, actions, vd)
    assert region.sha256 in exp.header.read_text()


@needs_cc
def test_written_files_and_manifest(default_filter):
    p, exp, _ = default_filter
    assert all(f.is_file() for f in exp.files)
    header = exp.header.read_text()
    assert p.region.sha256 in header and repr(p.tau) in header
    assert "int cis_filter_project(double P, double Q, double vd, double soc, double out[2]);" \
        in header
    for f in (exp.source, exp.harness, *exp.network, exp.header):
        assert "malloc" not in f.read_text()
    man = json.loads(exp.manifest.read_text())
    assert man["kind"] == "c-filter"
    assert man["config"]["region_sha256"] == p.region.sha256
    assert man["config"]["settings"]["search"] == "illinois"


@needs_cc
def test_bad_inputs_name_the_field(default_filter):
    p, _, harness = default_filter
    with pytest.raises(InvalidOperatingPointError, match="P must be a finite"):
        run_c(harness, [(np.nan, 0.0)], 150.0)
    with pytest.raises(InvalidOperatingPointError, match="shape"):
        run_c(harness, np.zeros((3, 3)), 150.0)
    with pytest.raises(InvalidOperatingPointError, match="vd"):
        run_c(harness, [(1.0, 0.0)], -1.0)
    with pytest.raises(InvalidOperatingPointError, match="vd"):
        run_c(harness, [(1.0, 0.0), (2.0, 0.0)], [150.0, np.inf])
    with pytest.raises(InvalidOperatingPointError, match=r"soc .*\[0.1, 0.9\]"):
        run_c(harness, [(1.0, 0.0)], 150.0, 0.95)  # the C filter itself rejects it
    with pytest.raises(InvalidParameterError, match="repeat"):
        time_c(harness, [(1.0, 0.0)], 150.0, repeat=0)
    with pytest.raises(CisoptError, match="no C harness"):
        run_c(harness.parent / "missing", [(1.0, 0.0)], 150.0)


@pytest.mark.parametrize("options, setting", [
    ({"search": "paper"}, "search"),
    ({"search": "halving"}, "search"),
    ({"update_anchors": True}, "update_anchors"),
    ({"n_directions": 8}, "n_directions"),
    ({"refine": 1}, "refine"),
    ({"eps_r": 1e-3}, "eps_r"),
    ({"max_iter": 20}, "max_iter"),
    ({"anchors": [(0.0, 0.0), (5.0, 0.0)]}, "anchors"),
])
def test_refused_settings_name_the_setting(tmp_path, options, setting):
    p = make_projector("bisection", **options)
    with pytest.raises(InvalidParameterError, match=setting):
        export_c(p, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_refused_projectors_and_options(tmp_path):
    with pytest.raises(InvalidParameterError, match="bisection"):
        export_c(make_projector("limits"), tmp_path)
    with pytest.raises(InvalidParameterError, match="fallback"):
        export_c(make_projector("bisection", fallback=make_projector("bisection")), tmp_path)
    with pytest.raises(InvalidParameterError, match="network"):
        export_c(make_projector("bisection"), tmp_path, network="mxx")


def test_compile_c_needs_an_export(tmp_path):
    with pytest.raises(CisoptError, match="missing"):
        compile_c(tmp_path)
