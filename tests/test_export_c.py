"""The exported C safety filter (``cisopt.projection.export_c``) equals the Python projector.

Every comparison calls the Python projector one action at a time (the
control-loop path the C filter ports) and checks identical statuses and
executed currents equal to 1e-9 A: for the default dense network (every action
set) and the CasADi forms (mx on the benchmark, SOC and vd sets, sx on another
system's region); the Python answers are computed once per action set.

(The root finder counts a bisection step as halving its bracket instead of
testing ``hi - lo > 0.5 * w0`` after it, an exact tie in real arithmetic that
the last-bit difference between the CasADi-generated network and numpy's
could flip; so the two agree on every action.)
"""

from __future__ import annotations

import json
import math
import re
import subprocess

import numpy as np
import pytest

from cisopt.errors import CisoptError, InvalidOperatingPointError, InvalidParameterError
from cisopt.model import system_params
from cisopt.projection import Status, make_projector
from cisopt.projection.bench import bench_actions
from cisopt.projection.export_c import (
    CFLAGS,
    NATIVE_FLAGS,
    NETWORK_FORMS,
    TANH_MAX_ULP,
    compile_c,
    export_c,
    find_c_compiler,
    run_c,
    time_c,
)
from cisopt.region import load_default_region

needs_cc = pytest.mark.skipif(find_c_compiler() is None,
                              reason="no C compiler (cc, gcc or clang) on PATH")

def _bench_actions(lim, n: int, seed: int = 0):
    """Actions drawn like ``cisopt bench projection``."""
    return bench_actions(lim, n, seed)


def _python(p, actions, vd, soc=None):
    out = np.empty_like(actions)
    st = np.empty(len(actions), dtype=np.int8)
    for j in range(len(actions)):
        s = None if soc is None else float(soc[j])
        r = p.project(actions[j:j + 1], float(vd[j]), s)
        out[j], st[j] = r.action[0], r.status[0]
    return out, st


def _compare(p, harness, actions, vd, soc=None, py=None):
    """Statuses equal everywhere; currents equal to 1e-9 A everywhere.

    ``py``: the Python answers ``(actions, status)`` if already computed.
    """
    c_out, c_st = run_c(harness, actions, vd, soc)
    py_out, py_st = _python(p, actions, vd, soc) if py is None else py
    np.testing.assert_array_equal(c_st, py_st)
    diff = np.abs(c_out - py_out).max(axis=1) / vd
    off = np.flatnonzero(diff > 1e-9)
    assert off.size == 0, (off, diff[off])
    un = c_st == Status.UNCHANGED  # an unchanged action is returned exactly as given
    np.testing.assert_array_equal(c_out[un], actions[un])
    return c_st, off.size


#: The network forms whose filter the module-scoped fixture builds for the default projector.
_FORMS = ("dense", "mx")
#: Words of dynamic allocation, none of which the written C may contain.
_ALLOC = re.compile(r"\b(malloc|calloc|realloc|alloca|free)\s*\(")


def _assert_no_allocation(exp):
    for f in (exp.source, exp.harness, *exp.network, exp.header):
        hit = _ALLOC.search(f.read_text())
        assert hit is None, (f.name, hit and hit.group(0))


@pytest.fixture(scope="module")
def filters(tmp_path_factory):
    """The default projector exported in each of :data:`_FORMS` and compiled."""
    p = make_projector("bisection")
    out = {}
    for form in _FORMS:
        d = tmp_path_factory.mktemp(f"c_filter_{form}")
        # the dense form is export_c's default: written without naming it
        exp = export_c(p, d) if form == "dense" else export_c(p, d, network=form)
        out[form] = (exp, compile_c(exp))
    return p, out


@pytest.fixture(scope="module")
def default_filter(filters):
    """``(projector, export, harness)`` of the default (dense) form."""
    p, out = filters
    return (p, *out["dense"])


@pytest.fixture(scope="module")
def bench_reference(filters):
    """The benchmark's 10,000 actions and the Python answers, one call each."""
    p, _ = filters
    actions, vd = _bench_actions(p.limits, 10_000)
    return actions, vd, _python(p, actions, vd)


@pytest.fixture(scope="module")
def edge_reference(filters):
    """SOC near its limits, vd out of range (with and without a SOC): sets and answers."""
    p, _ = filters
    lim = p.limits
    rng = np.random.default_rng(1)
    actions, vd = _bench_actions(lim, 600, seed=1)
    # at a SOC limit the shrunk bounds exclude the origin (the anchor): the lattice answers
    soc = np.concatenate([lim.soc_min + rng.uniform(0, 8e-4, 250), [lim.soc_min] * 50,
                          lim.soc_max - rng.uniform(0, 8e-4, 250), [lim.soc_max] * 50])
    # vd outside [v_min, v_max] (and exactly at the ends): infeasible, zero power
    a2, _ = _bench_actions(lim, 200, seed=2)
    v2 = np.concatenate([rng.uniform(50.0, lim.v_min, 95), rng.uniform(lim.v_max, 260.0, 95),
                         [lim.v_min, lim.v_max] * 5])
    v2[:95] = np.minimum(v2[:95], np.nextafter(lim.v_min, 0.0))
    v2[95:190] = np.maximum(v2[95:190], np.nextafter(lim.v_max, np.inf))
    s2 = np.full(200, 0.5)
    return [(actions, vd, soc, _python(p, actions, vd, soc)), (a2, v2, None, _python(p, a2, v2)),
            (a2, v2, s2, _python(p, a2, v2, s2))]


@needs_cc
@pytest.mark.parametrize("form", _FORMS)
def test_filter_equals_python_on_the_benchmark_actions(filters, bench_reference, form):
    p, out = filters
    _, harness = out[form]
    actions, vd, py = bench_reference
    st, n_off = _compare(p, harness, actions, vd, py=py)
    counts = np.bincount(st, minlength=4)
    assert counts[Status.UNCHANGED] > 0 and counts[Status.PROJECTED] > 0
    # the C filter is timed like the benchmark (and is far below Python's per-call latency)
    assert 0.0 < time_c(harness, actions[:2000], vd[:2000], repeat=1) < 1e7


@needs_cc
@pytest.mark.parametrize("form", _FORMS)
def test_filter_with_soc_near_its_limits_and_vd_out_of_range(filters, edge_reference, form):
    p, out = filters
    _, harness = out[form]
    (a1, v1, s1, py1), (a2, v2, _, py2), (a3, v3, s3, py3) = edge_reference
    st, _ = _compare(p, harness, a1, v1, s1, py=py1)
    assert {Status.UNCHANGED, Status.PROJECTED, Status.FALLBACK} <= set(st.tolist())
    st2, _ = _compare(p, harness, a2, v2, py=py2)
    assert np.all(st2[:190] == Status.INFEASIBLE)
    # the same with a SOC
    st3, _ = _compare(p, harness, a3, v3, s3, py=py3)
    assert np.all(st3[:190] == Status.INFEASIBLE)


@needs_cc
def test_non_default_system_dense_and_sx_networks(tmp_path):
    """The dc-link preset's region: the dense network and the one generated from ``to_casadi``
    (SX), on the same actions."""
    region = load_default_region(system_params("dc-link"))
    p = make_projector("bisection", region=region)
    actions, vd = _bench_actions(p.limits, 2000, seed=3)
    py = _python(p, actions, vd)
    for form in ("dense", "sx"):
        exp = export_c(p, tmp_path / form, network=form)
        _compare(p, compile_c(exp), actions, vd, py=py)
        assert region.sha256 in exp.header.read_text()
        _assert_no_allocation(exp)


#: Reads ``n`` tanh arguments, then ``m`` points ``vd id iq``; prints the tanh values, then
#: per point the logit, the batched logit, RayNet's value at the point one by one and in one
#: batch (at the point's vd), and the gradient (all ``%.17g``).
_DRIVER = r"""
#include <stdio.h>
#include "cis_dnn2.h"
#define M 40
int main(void)
{
    static double x[4096], vd[M], id[M], iq[M], zb[M], ab[M], c[CIS_DNN2_N0], a[CIS_DNN2_N0];
    int n, m, j;
    if (scanf("%d", &n) != 1 || n > 4096) return 2;
    for (j = 0; j < n; ++j) if (scanf("%lf", &x[j]) != 1) return 2;
    cis_dnn2_tanh(x, n);
    for (j = 0; j < n; ++j) printf("%.17g\n", x[j]);
    if (scanf("%d", &m) != 1 || m > M) return 2;
    for (j = 0; j < m; ++j) if (scanf("%lf %lf %lf", &vd[j], &id[j], &iq[j]) != 3) return 2;
    cis_dnn2_logits(m, vd[0], id, iq, zb);
    cis_dnn2_const(vd[0], c);
    cis_dnn2_at_many(m, c, id, iq, ab);
    for (j = 0; j < m; ++j) {
        double g[2], one, val;
        cis_dnn2_pre(c, id[j], iq[j], a);
        one = cis_dnn2_at(a);
        val = cis_dnn2_grad(a, g);
        printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", cis_dnn2_logit(vd[0], id[j], iq[j]),
               zb[j], one, ab[j], val, g[0], g[1]);
    }
    return 0;
}
"""


def _ulps(got: float, x: float) -> tuple[float, float]:
    """|got - tanh(x)| in ulps of tanh(x), and the reference's own error bound (ulp).

    The reference is mpmath's tanh (exact to the ulp); without mpmath, libm's (up to about
    2.5 ulp off itself).
    """
    try:
        import mpmath
    except ImportError:  # pragma: no cover - mpmath comes with torch's sympy
        want = math.tanh(x)
        return (abs(got - want) / math.ulp(want) if want else float(got != 0.0)), 2.5
    with mpmath.workprec(160):
        want = mpmath.tanh(mpmath.mpf(x))
        w = float(want)
        err = float(abs(mpmath.mpf(got) - want) / math.ulp(w)) if w else float(got != 0.0)
    return err, 0.0


@needs_cc
def test_dense_network_tanh_batches_and_gradient(default_filter, tmp_path):
    """The dense form's C API: tanh to :data:`TANH_MAX_ULP`, batched == one point bit for bit,
    the logit and gradient equal to the region's."""
    p, exp, _ = default_filter
    drv = tmp_path / "driver.c"
    drv.write_text(_DRIVER)
    exe = tmp_path / "driver"
    subprocess.run([find_c_compiler(), *CFLAGS, *NATIVE_FLAGS, "-I", str(exp.out_dir), "-o",
                    str(exe), str(drv), str(exp.network[0]), "-lm"], check=True)
    rng = np.random.default_rng(7)
    xs = np.concatenate([rng.uniform(-21, 21, 600), rng.uniform(-1, 1, 600),
                         rng.uniform(0.6, 0.66, 300), rng.uniform(-19.5, -18.5, 100),
                         np.ldexp(rng.uniform(1, 2, 200), -rng.integers(1, 80, 200)),
                         [-0.6304284649111462, 0.625, np.nextafter(0.625, 0.0), 0.1733, 20.0]])
    special = [0.0, -0.0, 5e-324, -20.0, 25.0, -1e300, np.inf, -np.inf, np.nan]
    dom = np.asarray(p.region.domain, dtype=float)
    pts = dom[:, 0] + rng.uniform(0, 1, (37, 3)) * (dom[:, 1] - dom[:, 0])  # 16 + 16 + 5
    pts[:, 0] = pts[0, 0]  # one vd: the batched calls take one
    text = (f"{len(xs) + len(special)}\n" + "\n".join(map(repr, [*xs.tolist(), *special]))
            + f"\n{len(pts)}\n" + "\n".join(" ".join(map(repr, q)) for q in pts.tolist()) + "\n")
    lines = subprocess.run([str(exe)], input=text, capture_output=True, text=True,
                           check=True).stdout.splitlines()
    th = np.array(lines[:len(xs) + len(special)], dtype=float)
    errs = [_ulps(float(t), float(x)) for t, x in zip(th[:len(xs)], xs, strict=True)]
    err, slack = max(e for e, _ in errs), errs[0][1]
    assert err <= TANH_MAX_ULP + slack, err
    t_sp = th[len(xs):]
    assert t_sp[0] == 0.0 and math.copysign(1, t_sp[0]) == 1 and math.copysign(1, t_sp[1]) == -1
    assert t_sp[2] == 5e-324 and list(t_sp[3:8]) == [-1.0, 1.0, -1.0, 1.0, -1.0]
    assert np.isnan(t_sp[8])
    np.testing.assert_array_equal(th[:len(xs)], -_tanh_of(exe, -xs))  # odd, exactly
    rows = np.array([r.split() for r in lines[len(xs) + len(special):]], dtype=float)
    np.testing.assert_array_equal(rows[:, 0], rows[:, 1])  # logits: batched == one point
    np.testing.assert_array_equal(rows[:, 2], rows[:, 3])  # RayNet's value: batched == one
    np.testing.assert_array_equal(rows[:, 2], rows[:, 4])  # the gradient's value: the same
    z, g = p.region.grad_logit(pts)
    np.testing.assert_allclose(rows[:, 0], z, rtol=0, atol=1e-12 * (1 + np.abs(z).max()))
    b_out = float(p.region.folded_layers()[-1][1][0])
    np.testing.assert_allclose(rows[:, 2] + b_out, z, rtol=0, atol=1e-12 * (1 + np.abs(z).max()))
    np.testing.assert_allclose(rows[:, 5:7], g[:, 1:], rtol=1e-9, atol=1e-12)


def _tanh_of(exe, xs):
    text = f"{len(xs)}\n" + "\n".join(map(repr, xs.tolist())) + "\n0\n"
    out = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    return np.array(out.stdout.split(), dtype=float)


@needs_cc
@pytest.mark.parametrize("form", _FORMS)
def test_written_files_and_manifest(filters, form):
    p, out = filters
    exp, _ = out[form]
    assert all(f.is_file() for f in exp.files)
    header = exp.header.read_text()
    assert p.region.sha256 in header and repr(p.tau) in header
    assert "int cis_filter_project(double P, double Q, double vd, double soc, double out[2]);" \
        in header
    _assert_no_allocation(exp)  # no dynamic allocation in any written C
    man = json.loads(exp.manifest.read_text())
    assert man["kind"] == "c-filter"
    assert man["config"]["region_sha256"] == p.region.sha256
    assert man["config"]["settings"]["search"] == "illinois"
    assert man["config"]["network"] == form == man["config"]["network_c"]["form"]
    net_c = exp.network[0].read_text()
    if form == "dense":  # the weights as arrays, no CasADi, the tanh's bound stated
        assert "static const double cis_wt1[64][64]" in net_c and "casadi" not in net_c
        assert man["config"]["casadi_work"] is None
        assert f"max error {TANH_MAX_ULP} ulp" in exp.readme.read_text()
    else:
        assert "casadi" in net_c and man["config"]["casadi_work"]["w"] >= 1


def test_network_forms():
    assert NETWORK_FORMS[0] == "dense" and set(NETWORK_FORMS) == {"dense", "mx", "sx"}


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
