"""One conformance suite over every registered projector, plus property tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cisopt.errors import InvalidOperatingPointError, InvalidParameterError
from cisopt.model.stability import eigen_stability
from cisopt.projection import PROJECTORS, Status, make_projector
from cisopt.projection.base import Bounds, HookResult, Projector
from cisopt.testing import check_projector

# stated distance factors against the dense reference (qp can stop at a local
# minimum of the non-convex corner at low vd)
FACTORS = {"bisection": (1.3, 1.02), "nlp": (1.01, 1.001), "qp": (2.0, 1.01),
           "limits": (1.001, 1.0001), "oracle": (1.02, 1.005), "none": (1.0, 1.0),
           # exact nearest point of the certified union; the gates keep the inner
           # projector's answer when it is certified, which need not be the nearest
           "certified": (1.01, 1.001), "bisection+gate": (1.6, 1.05), "nlp+gate": (1.6, 1.02),
           "qp+gate": (2.0, 1.05),
           # one linearized step, not a nearest-point method: long steps where the tanh
           # network saturates (max 8.5, median 1.5 at this seed; misses fall back)
           "safety-layer": (12.0, 2.0)}


@pytest.fixture(scope="module")
def projectors():
    return {name: make_projector(name) for name in PROJECTORS}


@pytest.mark.parametrize("name", PROJECTORS)
def test_conformance(name, projectors):
    mx, med = FACTORS[name]
    n = 12 if name == "oracle" else 60
    report = check_projector(projectors[name], n=n, seed=1, max_factor=mx, median_factor=med)
    assert report["projected"] > 0


@pytest.mark.parametrize("name", ["bisection", "nlp", "qp", "oracle"])
def test_stability_filters_fix_the_hardware_point(name, projectors):
    res = projectors[name].project_currents([(171.5, 18.0, -8.7)])
    assert res.status[0] == Status.PROJECTED
    # the executed point is truly stable (the learned region is conservative)
    assert eigen_stability(res.op).stable[0]


def test_unknown_projector_suggests():
    with pytest.raises(InvalidParameterError, match="did you mean 'bisection'"):
        make_projector("bisect")
    with pytest.raises(InvalidParameterError, match="bad option"):
        make_projector("qp", no_such_option=1)


def test_soc_limits_bound_the_power():
    p = make_projector("limits")
    lim = p.limits
    # nearly empty battery: no discharge beyond what the SOC allows
    soc = lim.soc_min + 1e-4
    res = p.project([(3000.0, 0.0)], 150.0, soc=soc)
    p_dis = (soc - lim.soc_min) * lim.energy * lim.eta_d / lim.dt
    assert res.action[0, 0] <= p_dis + 1e-6
    with pytest.raises(InvalidOperatingPointError, match="soc must be a finite float in"):
        p.project([(0.0, 0.0)], 150.0, soc=1.5)


class _BrokenProjector(Projector):
    """Always returns an unsafe point and claims success: the base must catch it."""

    name = "broken"

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = len(i_u)
        bad = np.tile([19.0, -6.0], (n, 1))  # deep in the unstable region
        return HookResult(bad, np.ones(n, bool), np.zeros(n, int), np.zeros(n, int))


def test_unsafe_hook_output_is_never_executed():
    p = _BrokenProjector()
    res = p.project_currents([(171.5, 18.0, -8.7), (150.0, 0.0, 0.0)])
    # the admissible input never reaches the hook; the other's unsafe output is refused
    assert res.status.tolist() == [Status.FALLBACK, Status.UNCHANGED]
    assert p.region.is_safe(res.op).all()
    assert "final admissibility check" in res.reason[0]


def test_solver_failure_falls_back_and_says_so(projectors):
    # IPOPT cut off before its first iteration, with a tolerance its start cannot meet
    # (from the search's KKT point its convergence test at the start passes otherwise)
    nlp = make_projector("nlp", max_iter=0, tol=1e-15, ipopt_options={"constr_viol_tol": 1e-30})
    res = nlp.project_currents([(171.5, 18.0, -8.7)])
    assert res.status[0] == Status.FALLBACK
    assert "IPOPT" in res.reason[0]
    assert nlp.region.is_safe(res.op)[0]


def test_infeasible_when_nothing_is_admissible():
    from cisopt.projection import BisectionProjector

    class NothingIsStable(BisectionProjector):
        name = "nothing"

        def margin(self, vd, i):
            return np.full(len(i), -1.0)

        def stable(self, vd, i):
            return np.zeros(len(i), dtype=bool)

    res = NothingIsStable().project_currents([(150.0, 5.0, 5.0)])
    assert res.status[0] == Status.INFEASIBLE
    assert np.all(res.action == 0.0) and "zero power" in res.reason[0]


@settings(max_examples=60, deadline=None)
@given(
    P=st.floats(-4000, 4000), Q=st.floats(-4000, 4000), vd=st.floats(100, 200),
    name=st.sampled_from(["bisection", "qp", "limits"]),
)
def test_property_outputs_are_admissible(P, Q, vd, name, projectors):
    p = projectors[name]
    res = p.project([(P, Q)], vd)
    b = p.bounds(np.array([vd]), None)
    assert b.contains(res.op[:, 1:3])[0]
    if name != "limits" and res.status[0] != Status.INFEASIBLE:
        assert p.region.is_safe(res.op, tau=p.tau)[0]


def test_vd_and_soc_shapes_are_checked(projectors):
    p = projectors["bisection"]
    with pytest.raises(InvalidOperatingPointError, match=r"vd must be a scalar or have shape"):
        p.project(np.zeros((2, 2)), [150.0, 150.0, 150.0])
    with pytest.raises(InvalidOperatingPointError, match=r"soc must be a scalar"):
        p.project(np.zeros((2, 2)), 150.0, soc=[0.5, 0.5, 0.5])


@pytest.mark.parametrize("name", ["nlp", "qp"])
def test_multistart_passes_conformance_and_is_never_farther(name, projectors):
    ms = make_projector(name, multistart=True)
    check_projector(ms, n=40, seed=2, max_factor=1.02, median_factor=1.001)
    rng = np.random.default_rng(7)
    lim = ms.limits
    actions = rng.uniform(-1, 1, (150, 2)) * [lim.p_max, lim.q_max]
    vd = rng.uniform(100, 200, 150)
    single = projectors[name].project(actions, vd)
    multi = ms.project(actions, vd)
    bis = projectors["bisection"].project(actions, vd)
    ok = (single.status <= Status.PROJECTED) & (multi.status <= Status.PROJECTED) & (
        bis.status <= Status.PROJECTED)
    # the nearest of the candidates: never farther than either start alone
    assert np.all(multi.distance[ok] <= single.distance[ok] + 1e-6)
    assert np.all(multi.distance[ok] <= bis.distance[ok] + 1e-6)
