"""The one-step linearized safety layer (Dalal et al. 2018) as a projector.

Expected values are computed here independently of the projector's code: the
gradient of ``c(i) = logit tau + m - logit(vd, i)`` by central finite
differences of :meth:`StabilityRegion.logit`, the step ``i_u - c g / (g.g)``
written out, and hand-built regions whose boundary is known in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.cli import main
from cisopt.errors import InvalidParameterError
from cisopt.projection import (
    LOGIT_MARGIN,
    PROJECTORS,
    Guarantee,
    SafetyLayerProjector,
    Status,
    make_projector,
)
from cisopt.projection.safety_layer import DEFAULT_STEP_MARGIN, MISS
from cisopt.region import StabilityRegion, load_default_region
from cisopt.testing import check_projector, check_safety_filter

M = DEFAULT_STEP_MARGIN


@pytest.fixture(scope="module")
def region():
    return load_default_region()


@pytest.fixture(scope="module")
def layer(region):
    return make_projector("safety-layer", region=region)


def _c(region, vd, i):
    """c(i) = logit tau + m - logit(vd, i), from the region's public logit."""
    i = np.atleast_2d(i)
    o = np.column_stack([np.full(len(i), vd), i])
    return region.logit_tau + M - region.logit(o)


def _fd_grad(region, vd, i, h=1e-6):
    """Central finite-difference gradient of c in (id, iq)."""
    g = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        g[k] = (_c(region, vd, i + e)[0] - _c(region, vd, i - e)[0]) / (2 * h)
    return g


def _one_step(region, vd, i_u):
    """Dalal's closed form for one constraint: i_u - max(0, c / g.g) g."""
    c = _c(region, vd, i_u)[0]
    g = _fd_grad(region, vd, i_u)
    return i_u - max(0.0, c / (g @ g)) * g


def _line_region(a=(0.6, 0.8), d=2.0, s=1e-5, tau=0.5):
    """logit = logit tau + m + tanh(s (a.i - d)) / s: S_tau is the half-plane a.i >= d.

    Its boundary ``a.i = d`` is a straight line (tanh is monotone), and near it
    the logit is linear to O(s^2): one linearized step from a distance y lands
    ``(2/3) s^2 y^3`` inside the line (3e-8 A at y = 8 A).
    """
    a = np.asarray(a, float)
    lt = np.log(tau / (1 - tau))
    W0 = np.array([[0.0, s * a[0], s * a[1]]])
    return StabilityRegion(weights=[(W0, np.array([-s * d])),
                                    (np.array([[1.0 / s]]), np.array([lt + M]))],
                           in_mean=np.zeros(3), in_std=np.ones(3), tau=tau)


def _flat_region(level=-1.0):
    """A constant logit below logit tau (= 0): nothing is stable, the gradient is zero."""
    return StabilityRegion(weights=[(np.zeros((1, 3)), np.zeros(1)),
                                    (np.ones((1, 1)), np.array([level]))],
                           in_mean=np.zeros(3), in_std=np.ones(3), tau=0.5)


def test_registered_with_the_stability_guarantee_and_the_bisection_fallback(layer):
    assert PROJECTORS["safety-layer"] is SafetyLayerProjector
    assert "safety-layer" in PROJECTORS.builtins
    assert layer.guarantee is Guarantee.STABILITY
    assert layer.fallback is not None and layer.fallback.name == "bisection"
    assert layer.step_margin == M and M > LOGIT_MARGIN
    with pytest.raises(InvalidParameterError, match="step_margin"):
        SafetyLayerProjector(step_margin=LOGIT_MARGIN)  # a plane step would fail by round-off
    with pytest.raises(InvalidParameterError, match="grad_tol"):
        SafetyLayerProjector(grad_tol=float("nan"))


# (1) ------------------------------------------------------------------ unchanged
def test_an_admissible_action_is_returned_unchanged(layer, region):
    vd, i = 171.5, np.array([13.1, -6.3])
    assert region.is_safe([(vd, *i)])[0]
    a = np.array([[vd * i[0], vd * i[1]]])
    for res in (layer.project(a, vd), layer.project(np.vstack([a, a]), np.array([vd, vd]))):
        assert np.all(res.status == Status.UNCHANGED)
        assert np.array_equal(res.action, np.vstack([a] * len(res)))
        assert np.all(res.distance == 0.0) and res.reason == ("",) * len(res)


def test_the_hook_takes_no_step_where_c_is_negative_inside_the_bounds(layer):
    # the hook itself: c(i_u) <= 0 and i_u in A_op gives lambda* = 0 and i_u back, exactly
    vd, i_u = 171.5, np.array([[13.1, -6.3]])
    assert _c(layer.region, vd, i_u[0])[0] < 0
    b = layer.bounds(np.array([vd]), None).shrunk(layer.current_margin)
    h = layer._project(i_u, b)
    assert np.array_equal(h.i, i_u) and h.ok[0] and h.iterations[0] == 0


# (2) ------------------------------------------------------------------ closed form
@pytest.mark.parametrize(("vd", "i_u"), [(107.5, (-9.85, -17.05)), (150.6, (13.27, -4.49))])
def test_the_correction_is_dalals_closed_form(layer, region, vd, i_u):
    i_u = np.array(i_u)
    assert _c(region, vd, i_u)[0] > 0  # outside S_tau
    expected = _one_step(region, vd, i_u)
    # the step stays inside A_op and DNN2's domain, so the A_op stage leaves it alone
    assert np.hypot(*expected) < layer.limits.i_max - 1e-3 and np.all(np.abs(expected) < 20)
    for res in (layer.project_currents([(vd, *i_u)]),
                layer.project_currents([(vd, *i_u), (vd, *i_u)])):
        assert np.all(res.status == Status.PROJECTED), res.reason
        np.testing.assert_allclose(res.op[:, 1:], np.vstack([expected] * len(res)), rtol=0,
                                   atol=1e-6)
        assert res.iterations[0] == 1


def test_the_operating_limits_come_after_the_step(layer, region):
    # inside S_tau (c < 0) but beyond the current disc: no step, the nearest point of the disc
    vd, i_u = 150.0, np.array([14.0, 15.0])
    assert _c(region, vd, i_u)[0] < 0
    res = layer.project_currents([(vd, *i_u)])
    r = layer.limits.i_max - layer.current_margin
    np.testing.assert_allclose(res.op[0, 1:], r * i_u / np.hypot(*i_u), rtol=0, atol=1e-9)
    assert res.status[0] == Status.PROJECTED


# (3) ------------------------------------------------------------------ plane boundary
def test_on_a_plane_boundary_the_step_lands_on_it():
    reg = _line_region()
    p = SafetyLayerProjector(region=reg, fallback=None)
    a, d = np.array([0.6, 0.8]), 2.0
    t = np.array([-0.8, 0.6])
    pts = np.array([d * a - 3.0 * a + 0.5 * t, d * a - 1.0 * a - 2.0 * t,
                    d * a - 8.0 * a + 4.0 * t])
    vd = 150.0
    res = p.project_currents(np.column_stack([np.full(3, vd), pts]))
    assert np.all(res.status == Status.PROJECTED), res.reason
    # the nearest point of the line a.i = d, and c = 0 there
    on_line = pts + (d - pts @ a)[:, None] * a
    np.testing.assert_allclose(res.op[:, 1:], on_line, rtol=0, atol=1e-6)
    np.testing.assert_allclose(_c(reg, vd, res.op[:, 1:]), 0.0, atol=1e-6)


def test_on_the_shipped_boundary_a_short_step_nearly_closes_c(layer, region):
    # locally near-linear: c falls from 0.14 to ~0, a second-order remainder
    vd, i_u = 150.6, np.array([13.27, -4.49])
    c0 = _c(region, vd, i_u)[0]
    res = layer.project_currents([(vd, *i_u)])
    c1 = _c(region, vd, res.op[:, 1:])[0]
    assert res.status[0] == Status.PROJECTED
    assert c0 > 0.1 and abs(c1) < 1e-2 * c0


# (4) ------------------------------------------------------------------ misses reported
def test_a_miss_on_the_shipped_region_is_reported_and_caught(layer, region):
    vd, i_u = 108.4, np.array([0.97, -15.83])
    one = _one_step(region, vd, i_u)
    # independently: the single linear step stays in A_op and ends outside S_tau
    assert np.hypot(*one) < layer.limits.i_max and np.all(np.abs(one) < 20)
    assert region.margin([(vd, *one)])[0] < LOGIT_MARGIN
    res = layer.project_currents([(vd, *i_u)])
    assert res.status[0] == Status.FALLBACK
    assert res.reason[0].startswith(MISS) and "DNN2 margin -" in res.reason[0]
    # the fallback chain (the composed bisection) delivered an admissible point instead
    assert region.is_safe(res.op)[0]
    assert layer.bounds(np.array([vd]), None).contains(res.op[:, 1:])[0]
    # built without a fallback projector, the lattice answers: still reported
    bare = SafetyLayerProjector(region=region, fallback=None)
    res = bare.project_currents([(vd, *i_u), (vd, 5.0, 0.0)])
    assert res.status.tolist() == [Status.FALLBACK, Status.UNCHANGED]
    assert res.reason[0].startswith(MISS) and res.reason[1] == ""


def test_misses_are_counted_over_many_actions(layer, region):
    # every FALLBACK carries the miss reason; every PROJECTED output is in S_tau by itself
    lim = layer.limits
    rng = np.random.default_rng(11)
    vd = rng.uniform(lim.v_min, lim.v_max, 400)
    a = rng.uniform(-1, 1, (400, 2)) * [lim.p_max, lim.q_max]
    res = layer.project(a, vd)
    fb = res.status == Status.FALLBACK
    assert all(res.reason[k].startswith(MISS) for k in np.flatnonzero(fb))
    assert all(res.reason[k] == "" for k in np.flatnonzero(res.status == Status.PROJECTED))
    assert region.is_safe(res.op).all()


def test_a_vanishing_gradient_takes_no_step_and_says_so():
    p = SafetyLayerProjector(region=_flat_region(), fallback=None)
    res = p.project_currents([(150.0, 3.0, -2.0), (120.0, 0.0, 0.0)])
    # nothing is stable: after the missing step, the lattice finds nothing either
    assert np.all(res.status == Status.INFEASIBLE) and np.all(res.action == 0.0)
    assert all("gradient vanishes" in r and "no linearized correction" in r for r in res.reason)
    assert res.iterations.tolist() == [0, 0]


# (5) ------------------------------------------------------------------ in the env filter
def test_it_runs_inside_the_environment_filter():
    from cisopt.envs import ESSFrequencyEnv, make_filter

    env = make_filter(ESSFrequencyEnv(), "safety-layer")
    assert env.projector.name == "safety-layer"
    counts = check_safety_filter(env, steps=30, seed=0)
    assert sum(counts.values()) == 30


# (6) ------------------------------------------------------------------ conformance
def test_conformance_with_its_stated_distance_factors(layer):
    # not a nearest-point method: long steps where the tanh network saturates
    report = check_projector(layer, n=60, seed=2, max_factor=12.0, median_factor=2.0)
    assert report["projected"] > 0


# ------------------------------------------------------------------ command line
def test_the_cli_verbs_read_it_from_the_registry(capsys, tmp_path):
    assert main(["project", "--method", "safety-layer", "--vd", "108.4", "--id", "0.97",
                 "--iq", "-15.83"]) == 0
    out = capsys.readouterr().out
    assert "safety-layer:" in out and "fallback" in out and MISS in out
    assert main(["bench", "projection", "--methods", "safety-layer", "--n", "30", "--no-c",
                 "--output", str(tmp_path / "bench.json")]) == 0
    assert "| safety-layer | 30 |" in capsys.readouterr().out
