"""No exception past the filter; outputs that stay admissible; determinism.

A fault-injection suite over every registered projector (a solver that raises,
a solver that fails, a region that returns NaN or raises), run through the
public conformance checks; the output margins after a float32 round trip; the
gymnasium conventions of the environment and the filter.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cisopt.envs import ESSFrequencyEnv, SafetyFilter
from cisopt.errors import InvalidOperatingPointError
from cisopt.model import system_params
from cisopt.projection import (
    CHECK_TOL,
    CURRENT_MARGIN,
    LOGIT_MARGIN,
    PROJECTORS,
    Guarantee,
    Status,
    make_projector,
)
from cisopt.region import load_default_region
from cisopt.testing import check_output_admissible, check_result_consistent, sample_inputs

STABILITY = [n for n in PROJECTORS.builtins if PROJECTORS[n].guarantee.enforces_stability]
CHECKED = [n for n in PROJECTORS.builtins if PROJECTORS[n].guarantee is not Guarantee.BOX]


def _small(name: str) -> int:
    return 6 if name == "oracle" else 40


def _make(name: str):
    return make_projector(name, n_angles=24) if name == "oracle" else make_projector(name)


def _needing_projection(p, n, seed=0):
    a, v = sample_inputs(p, n, seed)
    keep = ~p.admissible(v, a / v[:, None])
    return a[keep], v[keep]


# ------------------------------------------------------------ fault injection
@pytest.mark.parametrize("name", CHECKED)
def test_a_hook_that_raises_ends_in_the_fallback_chain(name, monkeypatch):
    p = _make(name)

    def boom(i_u, b):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(p, "_project", boom)
    a, v = _needing_projection(p, _small(name))
    res = p.project(a, v)  # never raises
    assert set(res.status.tolist()) <= {int(Status.FALLBACK), int(Status.INFEASIBLE)}
    assert all("RuntimeError: solver exploded" in r for r in res.reason)
    check_output_admissible(p, a, v)
    check_result_consistent(p, a, v)


@pytest.mark.parametrize("name,attr", [("nlp", "_solver"), ("qp", "_qp"),
                                       ("limits", "_prob")])
def test_a_solver_that_raises_per_point_falls_back_with_the_reason(name, attr, monkeypatch):
    p = make_projector(name)

    class Raises:
        def __call__(self, *args, **kwargs):
            raise RuntimeError(f"{attr} raised inside")

        def solve(self, *args, **kwargs):
            raise RuntimeError(f"{attr} raised inside")

    monkeypatch.setattr(p, attr, Raises())
    a, v = _needing_projection(p, 30)
    res = p.project(a, v)
    assert np.all(res.status != Status.PROJECTED)
    assert all(f"{attr} raised inside" in r for r in res.reason)
    check_output_admissible(p, a, v)


def test_qp_reports_a_failed_osqp_status(monkeypatch):
    p = make_projector("qp")
    monkeypatch.setattr(p, "_qp", lambda *a, **k: (np.zeros(2), False, 4000,
                                                    "maximum iterations reached"))
    a, v = _needing_projection(p, 30)
    res = p.project(a, v)
    assert np.all(res.status == Status.FALLBACK)
    assert all("OSQP status 'maximum iterations reached' at SQP iteration 0" in r
               for r in res.reason)


@pytest.mark.parametrize("success,x,expected", [
    (False, [1.0, 1.0], "IPOPT: Maximum_Iterations_Exceeded"),
    (True, [np.nan, 1.0], "IPOPT returned a non-finite solution (status Solve_Succeeded)"),
])
def test_nlp_reports_the_real_ipopt_failure(success, x, expected, monkeypatch):
    import casadi as ca

    p = make_projector("nlp")
    status = "Solve_Succeeded" if success else "Maximum_Iterations_Exceeded"

    class FakeSolver:
        def __call__(self, **kwargs):
            return {"x": ca.DM(x)}

        def stats(self):
            return {"success": success, "return_status": status, "iter_count": 3}

    monkeypatch.setattr(p, "_solver", FakeSolver())
    a, v = _needing_projection(p, 20)
    res = p.project(a, v)
    assert np.all(res.status == Status.FALLBACK)
    assert all(r.startswith(expected) for r in res.reason)


# the oracle asks the eigenvalues and the certified filters their certificate, not the
# region: their own faults are the next test's (and tests/test_certify.py's)
@pytest.mark.parametrize("name", [n for n in STABILITY
                                  if PROJECTORS[n].guarantee is Guarantee.STABILITY])
def test_a_region_that_returns_nan_admits_nothing(name, monkeypatch):
    p = make_projector(name)
    monkeypatch.setattr(p.region, "margin", lambda ops, tau=None, validate=True:
                        np.full(np.asarray(ops).shape[0], np.nan))
    a, v = sample_inputs(p, 20, 1)
    res = p.project(a, v)
    assert np.all(res.status == Status.INFEASIBLE) and np.all(res.action == 0.0)


@pytest.mark.parametrize("name", STABILITY)
def test_a_region_that_raises_gives_zero_power_and_the_reason(name, monkeypatch):
    p = _make(name)
    # the oracle's and the certified filters' own check is `stable` (eigenvalues, the cells)
    target = ("stable" if name == "oracle" or PROJECTORS[name].guarantee is Guarantee.CERTIFIED
              else "stability_margin")

    def boom(*args, **kwargs):
        raise FloatingPointError("region broken")

    monkeypatch.setattr(p, target, boom)
    a, v = sample_inputs(p, 8, 2)
    res = p.project(a, v)
    assert np.all(res.status == Status.INFEASIBLE) and np.all(res.action == 0.0)
    assert all("region broken" in r for r in res.reason)


def test_the_filter_never_passes_an_exception(monkeypatch):
    env = SafetyFilter(ESSFrequencyEnv(), "nlp")
    monkeypatch.setattr(env.projector, "_solver", lambda **k: (_ for _ in ()).throw(
        RuntimeError("IPOPT segfault stand-in")))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out = info["projection"]
        if out.projector_status is not Status.UNCHANGED:
            assert out.projector_status in (Status.FALLBACK, Status.INFEASIBLE)
        if term or trunc:
            env.reset()


# --------------------------------------------------------------- output margins
@pytest.mark.parametrize("system", ["paper", "pq-lcl"])
@pytest.mark.parametrize("name", [n for n in CHECKED if n != "oracle"])
def test_moved_points_keep_their_margin_through_float32(name, system):
    region = load_default_region(system_params(system))
    p = make_projector(name, region=region)
    env = ESSFrequencyEnv(vsc=region.params, region=region)
    a, v = sample_inputs(p, 120, 4)
    res = p.project(a, v)
    moved = res.status == Status.PROJECTED
    assert moved.sum() > 10
    lim = p.limits
    i = res.op[moved, 1:3]
    # inside every rating face by the documented margin
    assert np.all(np.hypot(*i.T) <= lim.i_max - CURRENT_MARGIN + CHECK_TOL)
    assert np.all(np.abs(res.action[moved]) <= np.array([lim.p_max, lim.q_max])
                  - (CURRENT_MARGIN - CHECK_TOL) * v[moved, None])
    if p.guarantee is Guarantee.STABILITY:
        assert np.all(region.margin(res.op[moved]) >= LOGIT_MARGIN - 1e-12)
    if p.guarantee is Guarantee.CERTIFIED:
        assert p.certificate.contains(res.op[moved]).all()
    # and still admissible after the environment's float32 round trip of the action
    for k in np.flatnonzero(moved):
        P, Q = env.as_executed(*res.action[k])
        ik = np.array([[P / v[k], Q / v[k]]])
        assert p.admissible(v[k], ik)[0], (res.action[k], (P, Q))


# ----------------------------------------------------------------- determinism
@pytest.mark.parametrize("name", ["bisection", "qp", "nlp"])
def test_same_action_same_state_same_answer(name):
    p = make_projector(name)
    a, v = _needing_projection(p, 40, seed=7)
    first = p.project(a, v).action
    p.project(np.array([[3000.0, -3000.0], [-2500.0, 2900.0]]), 130.0)  # some history
    again = p.project(a, v).action
    reverse = p.project(a[::-1], v[::-1]).action[::-1]
    singles = np.array([p.project(a[k:k + 1], v[k]).action[0] for k in range(len(a))])
    assert np.array_equal(first, again)
    # a batch steps its points in lockstep through batched matrix products, whose last
    # bits depend on the batch: equal to 1e-9 A (times vd <= 200 V), not to the bit
    np.testing.assert_allclose(reverse, first, rtol=0, atol=2e-7)
    np.testing.assert_allclose(singles, first, rtol=0, atol=2e-7)


def test_the_papers_stateful_bisection_is_still_there():
    p = make_projector("bisection", update_anchors=True)
    a, v = _needing_projection(p, 20, seed=3)
    p.project(a, v)
    assert len(p.anchors) > 1  # Algorithm 2, line 11: projected points join the anchors
    p.reset()
    assert len(p.anchors) == 1


@pytest.mark.parametrize("name", list(PROJECTORS.builtins))
def test_gymnasium_check_env_passes_behind_every_projector(name):
    kw = {"n_angles": 24} if name == "oracle" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker's note that a wrapper is not unwrapped
        check_env(SafetyFilter(ESSFrequencyEnv(), name, **kw), skip_render_check=True)


# ------------------------------------------------------------ gymnasium order
def test_step_before_reset_is_refused():
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        ESSFrequencyEnv().step(np.zeros(2, dtype=np.float32))
    with pytest.raises(gym.error.ResetNeeded):
        SafetyFilter(ESSFrequencyEnv(), "bisection").step(np.zeros(2, dtype=np.float32))


def test_step_after_the_episode_ended_is_refused():
    env = ESSFrequencyEnv(episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        *_, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
    assert truncated
    with pytest.raises(gym.error.ResetNeeded, match="ended"):
        env.step(np.zeros(2, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(2, dtype=np.float32))  # a reset starts the next one


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((2, 2)), np.zeros(1),
                                    np.array([np.nan, 0.0]), np.array([0.0, np.inf]),
                                    "half"])
def test_bad_actions_are_refused_by_name(action):
    env = ESSFrequencyEnv()
    env.reset(seed=0)
    with pytest.raises(InvalidOperatingPointError, match="action"):
        env.step(action)


# ------------------------------------------------------- outputs read back from a file
def _ops_csv(path, n=40, seed=11):
    rng = np.random.default_rng(seed)
    vd = rng.uniform(100.0, 200.0, n)
    i = rng.uniform(-1.0, 1.0, (n, 2)) * 3000.0 / vd[:, None]
    with open(path, "w") as fh:
        fh.write("vd,id,iq\n")
        for v, (a, b) in zip(vd, i, strict=True):
            fh.write(f"{float(v)!r},{float(a)!r},{float(b)!r}\n")


@pytest.mark.parametrize("system", ["paper", "dc-link", "pq", "pq-lcl", "lcl"])
@pytest.mark.parametrize("method", ["bisection", "nlp", "qp", "limits"])
def test_projected_points_read_back_inside(method, system, tmp_path):
    import csv

    from cisopt.cli import main

    src, out, lab = tmp_path / "ops.csv", tmp_path / "proj.csv", tmp_path / "lab.csv"
    _ops_csv(src)
    assert main(["project", "--method", method, "--system", system, "--input", str(src),
                 "--output", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert {r["status"] for r in rows} <= {"unchanged", "projected", "fallback"}
    # the file holds the projector's own numbers, to the bit
    ops = np.array([[float(r["vd"]), float(r["id"]), float(r["iq"])] for r in rows])
    p = make_projector(method, region=load_default_region(system_params(system)))
    # (`cisopt project` projects each row alone, as a controller does)
    again = np.concatenate([
        p.project_currents(np.array([[float(r["vd"]), float(r["id_raw"]), float(r["iq_raw"])]]))
        .op for r in rows])
    assert np.array_equal(ops, again)
    # the current limit holds as read back, and after a float32 round trip
    assert np.all(np.hypot(ops[:, 1], ops[:, 2]) <= p.limits.i_max)
    i32 = ops[:, 1:].astype(np.float32).astype(float)
    assert np.all(np.hypot(*i32.T) <= p.limits.i_max)
    if method == "limits":
        return
    assert main(["label", "--method", "dnn2", "--system", system, "--input", str(out),
                 "--output", str(lab)]) == 0
    labelled = list(csv.DictReader(lab.open()))
    assert all(r["stable"] == "1" for r in labelled), [r for r in labelled if r["stable"] != "1"]
    # and still inside S_tau after rounding the currents to float32
    ops32 = np.column_stack([ops[:, 0], i32])
    assert p.region.is_safe(ops32).all()


@pytest.mark.parametrize("name", ["bisection", "nlp", "qp"])
def test_out_of_domain_is_not_admissible(name):
    import copy

    region = copy.copy(load_default_region())
    region.domain = ((100.0, 150.0), (-20.0, 20.0), (-20.0, 20.0))  # trained on vd <= 150 only
    p = make_projector(name, region=region)
    inside = p.project([(150.0 * 2.0, 0.0)], 140.0)
    outside = p.project([(170.0 * 2.0, 0.0), (170.0 * 18.0, -170.0 * 8.7)], 170.0)
    assert Status(inside.status[0]) is Status.UNCHANGED
    # vd = 170 V is in the operating range but not in what DNN2 learned: nothing admissible
    assert np.all(outside.status == Status.INFEASIBLE) and np.all(outside.action == 0.0)
    assert not p.admissible(170.0, [[2.0, 0.0]])[0]
