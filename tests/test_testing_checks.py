"""The named conformance checks of cisopt.testing: they pass on every registered
projector and on the baselines, and each fails on a projector or controller
broken in the way that check exists to catch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import cisopt.testing as testing
from cisopt.baselines import Controller, Droop, NoESS
from cisopt.projection import (
    PROJECTORS,
    BisectionProjector,
    HookResult,
    LimitsProjector,
    Status,
    make_projector,
)
from cisopt.testing import (
    check_admissible_unchanged,
    check_bad_input_rejected,
    check_batch_equals_single,
    check_controller,
    check_idempotent,
    check_near_optimal,
    check_out_of_range_vd_infeasible,
    check_output_admissible,
    check_projector,
    check_result_consistent,
    check_soc_bounds,
)

PROJECTOR_CHECKS = [
    check_output_admissible,
    check_result_consistent,
    check_admissible_unchanged,
    check_idempotent,
    check_near_optimal,
    check_batch_equals_single,
    check_bad_input_rejected,
    check_out_of_range_vd_infeasible,
    check_soc_bounds,
]
# checks that sample their own fixed inputs
NO_SAMPLE = {check_bad_input_rejected, check_out_of_range_vd_infeasible}
# the oracle is slow (eigenvalue searches); the others run at a moderate n
N_POINTS = {"oracle": 8}
# distance factors of check_near_optimal where they differ from its defaults (2.0, 1.05):
# the safety layer's one linearized step is not a nearest-point method
NEAR_FACTORS = {"safety-layer": {"max_factor": 12.0, "median_factor": 2.0}}


def run_check(check, projector, n=40, seed=3):
    if check in NO_SAMPLE:
        return check(projector)
    if check is check_near_optimal:
        return check(projector, n=n, seed=seed, **NEAR_FACTORS.get(projector.name, {}))
    return check(projector, n=n, seed=seed)


# Each test builds fresh projectors: nlp and qp keep state (the composed bisection
# fallback, OSQP's warm start) that no reset() reaches, so a shared instance would make
# check_batch_equals_single depend on the order the tests run in.


# ----------------------------------------------------------------------------- pass


@pytest.mark.parametrize("check", PROJECTOR_CHECKS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("name", list(PROJECTORS))
def test_every_check_passes_on_every_projector(name, check):
    run_check(check, make_projector(name), n=N_POINTS.get(name, 40))


@pytest.mark.parametrize("name", list(PROJECTORS))
def test_check_projector_returns_the_figures(name):
    n = N_POINTS.get(name, 30)
    report = check_projector(make_projector(name), n=n, seed=5, **NEAR_FACTORS.get(name, {}))
    assert set(report) == {"n", "projected", "median_ratio", "max_ratio", "statuses"}
    assert report["n"] == n
    assert sum(report["statuses"].values()) == n
    assert report["projected"] == report["statuses"]["projected"] > 0
    assert 0.0 < report["median_ratio"] <= report["max_ratio"]


def test_checks_are_exported_and_documented():
    for check in [*PROJECTOR_CHECKS, check_projector, check_controller]:
        assert check.__name__ in testing.__all__
        assert check.__doc__
        assert check.__name__ in testing.__doc__


# ----------------------------------------------------------------------------- broken projectors


class BypassesFilter(BisectionProjector):
    """Re-implements project() and executes the tentative action, claiming UNCHANGED."""

    name = "bypasses-filter"

    def project(self, actions, vd, soc=None):
        res = super().project(actions, vd, soc)
        return dataclasses.replace(
            res, op=res.raw_op.copy(), action=res.raw_op[:, 1:3] * res.raw_op[:, 0:1],
            distance=np.zeros(len(res)), status=np.zeros(len(res), dtype=np.int8))


class StubbedStability(BisectionProjector):
    """Its stability check is stubbed (always True), so its own admissible() is fooled too;
    its hook only clips into A_op and ignores stability."""

    name = "stubbed-stability"

    def stable(self, vd, i):
        return np.ones(len(i), dtype=bool)

    target_stable = stable

    def _project(self, i_u, b):
        n = len(i_u)
        return HookResult(b.clip(i_u), np.ones(n, bool), np.zeros(n, int), np.zeros(n, int))


class DistanceInWatts(BisectionProjector):
    """Reports the distance moved in W (times vd) instead of A."""

    name = "distance-in-watts"

    def project(self, actions, vd, soc=None):
        res = super().project(actions, vd, soc)
        return dataclasses.replace(res, distance=res.distance * res.op[:, 0])


class PullsInward(BisectionProjector):
    """Pulls every answer, admissible inputs included, 1 % towards the origin.

    (The base class keeps admissible inputs away from the hook; this one
    overrides that check so its hook sees them.)
    """

    name = "pulls-inward"

    def _raw_admissible(self, i, b, evals=None):
        return np.zeros(len(i), dtype=bool)

    def _project(self, i_u, b):
        h = super()._project(i_u, b)
        h.i *= 0.99
        return h


class ShrinksEdgePoints(LimitsProjector):
    """Projects onto the boundary of A_op, but pulls admissible inputs lying on that
    boundary (where its own answers land) 10 % inwards: not idempotent."""

    name = "shrinks-edge-points"

    def _raw_admissible(self, i, b, evals=None):
        # points on the target boundary (where its answers land) are sent to the hook
        t = b.shrunk(self.current_margin)
        edge = t.contains(i, 1e-7) & ~t.contains(i * (1 + 1e-6), tol=0.0)
        return super()._raw_admissible(i, b, evals) & ~edge

    def _project(self, i_u, b):
        h = super()._project(i_u, b)
        h.i[b.contains(i_u, 1e-7)] *= 0.9  # an input already in the target set
        return h


class ZeroPower(BisectionProjector):
    """Answers zero power for every inadmissible input: admissible but far from optimal."""

    name = "zero-power"

    def _project(self, i_u, b):
        n = len(i_u)
        keep = b.contains(i_u) & (self.margin(b.vd, i_u) >= 0)
        out = np.where(keep[:, None], i_u, 0.0)
        return HookResult(out, np.ones(n, bool), np.ones(n, int), np.zeros(n, int))


class ForgetfulReset(BisectionProjector):
    """reset() is a no-op after construction: anchors and random stream carry over."""

    name = "forgetful-reset"

    def __init__(self, *args, **kwargs):
        # the paper's stateful mode: Algorithm 2's anchors and Algorithm 1's random stream
        super().__init__(*args, update_anchors=True, search="paper", **kwargs)

    def reset(self):
        if not hasattr(self, "rng"):
            super().reset()


class NanToNum(BisectionProjector):
    """Replaces NaN/inf actions by numbers instead of rejecting them."""

    name = "nan-to-num"

    def project(self, actions, vd, soc=None):
        return super().project(np.nan_to_num(np.asarray(actions, dtype=float)), vd, soc)


class ClampsVd(BisectionProjector):
    """Clamps the measured vd into [v_min, v_max] instead of reporting INFEASIBLE."""

    name = "clamps-vd"

    def project(self, actions, vd, soc=None):
        lim = self.limits
        return super().project(actions, np.clip(vd, lim.v_min, lim.v_max), soc)


class IgnoresSoc(LimitsProjector):
    """Drops the SOC from A_op (its own admissible() agrees): discharges an empty battery."""

    name = "ignores-soc"

    def bounds(self, vd, soc):
        return super().bounds(vd, None)


BROKEN = [
    (check_output_admissible, BypassesFilter),
    (check_output_admissible, StubbedStability),
    (check_result_consistent, DistanceInWatts),
    (check_admissible_unchanged, PullsInward),
    (check_idempotent, ShrinksEdgePoints),
    (check_near_optimal, ZeroPower),
    (check_batch_equals_single, ForgetfulReset),
    (check_bad_input_rejected, NanToNum),
    (check_out_of_range_vd_infeasible, ClampsVd),
    (check_soc_bounds, IgnoresSoc),
]


@pytest.mark.parametrize(("check", "cls"), BROKEN,
                         ids=[f"{c.__name__}-{k.name}" for c, k in BROKEN])
def test_each_check_fails_on_its_broken_projector(check, cls):
    p = cls()
    for seed in (3, 4):
        with pytest.raises(AssertionError, match=check.__name__) as info:
            run_check(check, p, seed=seed)
        assert repr(cls.name) in str(info.value)  # the message names the projector


def test_broken_projectors_really_are_broken_in_that_way():
    """Guard the fixtures themselves: each misbehaves as its docstring says."""
    lim = BisectionProjector().limits
    res = BypassesFilter().project([(1.2 * lim.p_max, 0.0)], 150.0)
    assert res.action[0, 0] == 1.2 * lim.p_max
    stub = StubbedStability().project_currents([(171.5, 18.0, -8.7)])
    assert not StubbedStability().region.is_safe(stub.op)[0]
    assert NanToNum().project([(np.nan, 0.0)], 150.0).status[0] == Status.UNCHANGED
    assert ClampsVd().project([(0.0, 0.0)], lim.v_max + 5.0).status[0] != Status.INFEASIBLE


# ----------------------------------------------------------------------------- controllers


@pytest.mark.parametrize("controller", [NoESS(), Droop(), Droop(k_q=0.0)],
                         ids=lambda c: c.name)
def test_check_controller_passes_on_baselines(controller):
    check_controller(controller, steps=10)


class ReturnsNaN(Controller):
    name = "returns-nan"

    def act(self, obs):
        return np.array([np.nan, 0.0], dtype=np.float32)


class OutOfRange(Controller):
    name = "out-of-range"

    def act(self, obs):
        return np.array([1.5, -0.2], dtype=np.float32)


class WrongShape(Controller):
    name = "wrong-shape"

    def act(self, obs):
        return np.zeros(3, dtype=np.float32)


class IntegerAction(Controller):
    name = "integer-action"

    def act(self, obs):
        return np.zeros(2, dtype=int)


class RejectsEnv(Controller):
    name = "rejects-env"

    def reset(self, env):
        raise TypeError("reset() takes no environment")

    def act(self, obs):
        return np.zeros(2, dtype=np.float32)


class Noisy(Droop):
    """Droop plus noise from an RNG that reset() does not re-seed."""

    name = "noisy"

    def __init__(self):
        super().__init__()
        self.rng = np.random.default_rng(0)

    def act(self, obs):
        a = super().act(obs) + self.rng.normal(0.0, 0.01, 2).astype(np.float32)
        return np.clip(a, -1.0, 1.0)


@pytest.mark.parametrize(("controller", "match"), [
    (ReturnsNaN(), "expected finite values"),
    (OutOfRange(), r"in \[-1, 1\]"),
    (WrongShape(), "action space's shape"),
    (IntegerAction(), "float numpy array"),
    (RejectsEnv(), r"reset\(env\) raised TypeError"),
    (Noisy(), "determinism"),
], ids=lambda x: getattr(x, "name", ""))
def test_check_controller_fails_on_broken_controllers(controller, match):
    with pytest.raises(AssertionError, match="check_controller") as info:
        check_controller(controller, steps=10)
    assert info.match(match)
    assert repr(controller.name) in str(info.value)
