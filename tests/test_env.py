"""The frequency-regulation environment and the safety-filter wrapper."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import cisopt  # noqa: F401  (registers the environment)
from cisopt.envs import ESSFrequencyEnv, SafetyFilter
from cisopt.errors import InvalidOperatingPointError, InvalidParameterError
from cisopt.model import solve_pcc_voltage
from cisopt.projection import Status


def _rollout(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(60):
        obs, r, term, trunc, info = env.step(policy(obs))
        out.append((obs, r, info))
        if term or trunc:
            break
    return out


def test_registered_and_passes_check_env():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("cisopt/ESSFrequency-v0")
    check_env(env.unwrapped)
    sb3_check_env(ESSFrequencyEnv())
    sb3_check_env(ESSFrequencyEnv(p_only=True))


def test_circuit_matches_phasor_arithmetic():
    # independent: v = vg + j X i with i = (P + jQ)/vd in the frame of v
    X = 2 * math.pi * 50 * 0.02
    for P, Q in [(0.0, 0.0), (1500.0, -800.0), (-1200.0, -500.0), (2500.0, -3000.0)]:
        vd = solve_pcc_voltage(150.0, P, Q, X)
        vg = vd - 1j * X * complex(P / vd, Q / vd)
        assert math.isclose(abs(vg), 150.0, rel_tol=1e-12)
    # beyond the static transfer limit Vg^2 / (2X) at Q = 0 there is no solution
    assert solve_pcc_voltage(150.0, 150.0**2 / (2 * X) * 1.01, 0.0, X) is None
    assert solve_pcc_voltage(150.0, 150.0**2 / (2 * X) * 0.99, 0.0, X) is not None


def test_no_ess_base_case_is_calibrated():
    env = ESSFrequencyEnv()
    peaks = []
    for seed in range(1000, 1020):  # the standard evaluation scenario set
        steps = _rollout(env, lambda o: np.zeros(2), seed)
        assert len(steps) == 50 and not any(s[2]["violations"]["voltage_collapse"] for s in steps)
        peaks.append(max(abs(s[2]["df"]) for s in steps))
    assert 0.70 <= np.mean(peaks) <= 0.76  # the paper's base case: 0.7338 Hz


def test_swing_equation_steady_state_and_sign():
    # a constant surplus dP with no ESS settles at df = dP / D (per unit)
    env = ESSFrequencyEnv(step_prob=0.0, renewable_sigma=0.0)
    env.reset(seed=0)
    env._dp_seq[:] = 3000.0
    env._dp = 3000.0
    for _ in range(30):
        _, _, _, _, info = env.step(np.zeros(2))
    p = env.params
    assert math.isclose(info["df"], 3000.0 / p.s_base / p.D * p.f0, rel_tol=1e-6)
    # discharging (P > 0) raises the frequency
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, -0.5]))
    assert info["df"] > 0


def test_seed_fixes_the_episode():
    env = ESSFrequencyEnv()
    a = _rollout(env, lambda o: np.array([0.1, -0.2]), 7)
    b = _rollout(env, lambda o: np.array([0.1, -0.2]), 7)
    assert all(np.array_equal(x[0], y[0]) and x[1] == y[1] for x, y in zip(a, b, strict=True))


def test_info_reports_the_actual_operating_point():
    env = ESSFrequencyEnv()
    env.reset(seed=3)
    vd0 = env.measured_vd
    _, _, _, _, info = env.step(np.array([0.5, -0.6]))
    P, Q = info["action_executed"]
    assert info["vd_before"] == vd0
    assert info["vd_after"] != vd0  # the injection moves the PCC voltage
    vd = info["vd_after"]
    assert np.allclose(info["op_after"], [vd, P / vd, Q / vd])
    assert isinstance(info["truly_stable"], bool)
    assert set(info["violations"]) >= {"soc", "current_limit", "voltage", "unstable"}


def test_soc_bound_limits_delivered_power():
    env = ESSFrequencyEnv(soc_init=(0.1, 0.1))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, -0.5]))
    assert info["violations"]["soc"] and info["action_executed"][0] == 0.0
    assert info["soc"] >= env.limits.soc_min


def test_unknown_parameter_is_rejected():
    with pytest.raises(InvalidParameterError, match="did you mean 'H'"):
        ESSFrequencyEnv(HH=3.0)


@pytest.mark.parametrize("name", ["bisection", "qp"])
def test_safety_filter_executes_only_safe_actions(name):
    env = SafetyFilter(ESSFrequencyEnv(), name)
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    seen_projection = False
    for _ in range(40):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        _, _, term, trunc, info = env.step(a)
        proj = info["projection"]
        assert proj.method == name
        if proj.status != Status.INFEASIBLE:
            P, Q = env.unwrapped.action_to_power(info["action_applied"])
            op = np.array([[info["vd_before"], P / info["vd_before"], Q / info["vd_before"]]])
            assert env.projector.region.is_safe(op, tau=env.projector.tau)[0]
        seen_projection |= proj.status == Status.PROJECTED
        if term or trunc:
            env.reset()
    assert seen_projection


def test_filter_refuses_out_of_range_voltage():
    env = SafetyFilter(ESSFrequencyEnv(), "bisection")
    env.reset(seed=0)
    env.unwrapped._vd = 90.0  # measured below v_min
    _, _, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
    assert info["projection"].status == Status.INFEASIBLE
    assert np.all(info["action_executed"] == 0.0)
    assert "outside [100, 200] V" in info["projection"].reason


@pytest.mark.parametrize("name", ["bisection", "nlp"])
def test_voltage_guard_prevents_collapse_and_instability(name):
    env = SafetyFilter(ESSFrequencyEnv(), name)
    rng = np.random.default_rng(4)
    env.reset(seed=21)
    guarded = 0
    for _ in range(300):
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert not info["violations"]["voltage_collapse"]
        assert info["truly_stable"]
        # the point that actually occurs (not only the projected one) is in S_tau
        assert info["margin_hat"] >= 0.0
        lim = env.projector.limits
        assert lim.v_min <= info["vd_after"] <= lim.v_max
        guarded += info["projection"].guard_scale < 1.0
        if term or trunc:
            env.reset()
    assert guarded > 0


def test_without_the_guard_random_actions_collapse_the_voltage():
    env = SafetyFilter(ESSFrequencyEnv(), "bisection", voltage_guard=False)
    rng = np.random.default_rng(4)
    env.reset(seed=21)
    collapses = 0
    for _ in range(300):
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        collapses += info["violations"]["voltage_collapse"]
        if term or trunc:
            env.reset()
    assert collapses > 0


@pytest.mark.parametrize("p_only", [False, True])
def test_as_executed_is_the_float32_round_trip(p_only):
    """The guard's fast path equals action_to_power(power_to_action(P, Q)) bit for bit."""
    import warnings

    env = ESSFrequencyEnv(p_only=p_only)
    lim = env.limits
    rng = np.random.default_rng(7)
    points = [tuple(x) for x in rng.normal(0, 1.5, (3000, 2)) * [lim.p_max, lim.q_max]]
    points += [(lim.p_max, lim.q_max), (-lim.p_max, -lim.q_max), (0.0, -0.0),
               (np.inf, -np.inf), (1e300, -1e300), (5e-324, 1e-45),
               (lim.p_max * (1 + 1e-8), lim.q_max * (1 - 1e-9))]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # float32 overflow of 1e300
        for P, Q in points:
            assert env.as_executed(P, Q) == env.action_to_power(env.power_to_action(P, Q))
    with pytest.raises(InvalidOperatingPointError, match="action must be finite"):
        env.as_executed(np.nan, 0.0)
