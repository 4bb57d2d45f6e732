"""The safety filter's typed contract, and the bugs the architecture step fixed.

* the eigenvalue-oracle filter checks every candidate by eigenvalues, end to end;
* the filter needs only the :class:`~cisopt.envs.ConverterPort` of an environment;
* the clairvoyant MPC is given exactly its documented truth;
* one battery model: the projectors' SOC bound and the environment share ``dt``;
* the figures of a run follow its ``--system``;
* docstrings point at scripts that exist.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from cisopt.baselines import ClairvoyantMPC
from cisopt.benchmark import CompareConfig, compare
from cisopt.benchmark.evidence import figure_data
from cisopt.envs import ESSFrequencyEnv, FilterOutcome, Measurement, SafetyFilter
from cisopt.errors import InvalidParameterError
from cisopt.model import OperatingLimits, eigen_stability, system_params
from cisopt.projection import Status, make_projector
from cisopt.region import StabilityRegion, default_region_path

ROOT = Path(__file__).resolve().parents[1]


def _dnn2_blind_region() -> StabilityRegion:
    """A separate copy of the shipped region whose DNN2 may not be evaluated at all."""
    region = StabilityRegion.load(default_region_path())

    def refuse(*args, **kwargs):
        raise AssertionError("DNN2 was evaluated by the eigenvalue-oracle filter")

    region._forward = refuse  # every numpy evaluation of DNN2 goes through _forward
    return region


def test_oracle_filter_never_asks_dnn2():
    # The environment keeps its own region for its observation; the filter's
    # oracle gets a region whose DNN2 refuses to be evaluated. Before the fix the
    # guard's post-action check called region.logit and failed here.
    env = ESSFrequencyEnv()
    oracle = make_projector("oracle", region=_dnn2_blind_region(), n_angles=24)
    filt = SafetyFilter(env, oracle)
    filt.reset(seed=3)
    rng = np.random.default_rng(0)
    guarded = 0
    for _ in range(12):
        _, _, term, trunc, info = filt.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out = info["projection"]
        assert isinstance(out, FilterOutcome) and out.method == "oracle"
        # what was executed is truly stable at the operating point that occurred
        assert info["truly_stable"], info["op_after"]
        guarded += out.scaled_by_guard
        if term or trunc:
            filt.reset()
    assert guarded > 0  # the guard ran (and asked the eigenvalues)


def test_oracle_guard_margin_is_the_eigenvalue_margin():
    env = ESSFrequencyEnv()
    filt = SafetyFilter(env, make_projector("oracle", region=_dnn2_blind_region()))
    vd, i = np.array([171.5]), np.array([[18.0, -8.7]])
    truth = eigen_stability([(171.5, 18.0, -8.7)]).margin[0]
    assert filt.projector.stability_margin(vd, i)[0] == pytest.approx(
        truth - filt.projector.eig_margin)


class PortOnly(gym.Env):
    """An environment with nothing but the ConverterPort contract (no hidden state)."""

    def __init__(self) -> None:
        self.limits = OperatingLimits()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (6,), dtype=np.float32)
        self.received: list[np.ndarray] = []

    def measure(self) -> Measurement:
        return Measurement(vd=160.0, p=0.0, q=0.0, soc=0.5, step=len(self.received))

    def action_to_power(self, action):
        a = np.clip(np.asarray(action, float), -1, 1)
        return float(a[0]) * self.limits.p_max, float(a[1]) * self.limits.q_max

    def power_to_action(self, P, Q):
        return np.clip(np.array([P / self.limits.p_max, Q / self.limits.q_max],
                                dtype=np.float32), -1, 1)

    def as_executed(self, P, Q):
        return self.action_to_power(self.power_to_action(P, Q))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(6, np.float32), {}

    def step(self, action):
        self.received.append(np.asarray(action))
        return np.zeros(6, np.float32), 0.0, False, False, {}


def test_filter_needs_only_the_converter_port():
    env = PortOnly()
    filt = SafetyFilter(env, make_projector("bisection"))
    filt.reset(seed=0)
    _, _, _, _, info = filt.step(np.array([1.0, -1.0], dtype=np.float32))
    out = info["projection"]
    assert out.measurement == Measurement(vd=160.0, p=0.0, q=0.0, soc=0.5, step=0)
    P, Q = env.action_to_power(env.received[-1])
    # what reached the environment is admissible at the measured vd (and the nominal grid)
    assert make_projector("bisection").admissible(160.0, [[P / 160.0, Q / 160.0]], 0.5)[0]
    assert out.executed == pytest.approx((P, Q), abs=1e-3)


def test_filter_refuses_an_environment_without_the_contract():
    class Opaque(gym.Env):
        action_space = gym.spaces.Box(-1.0, 1.0, (2,))
        observation_space = gym.spaces.Box(-1.0, 1.0, (1,))

    with pytest.raises(InvalidParameterError, match="ConverterPort"):
        SafetyFilter(Opaque(), make_projector("bisection"))


class TruthOnly:
    """Exactly what the clairvoyant MPC is documented to be given."""

    def __init__(self, env: ESSFrequencyEnv) -> None:
        self.params, self.limits, self.region = env.params, env.limits, env.region
        # the nominal system and the scenario's name are public; the true grid of every
        # step comes with the scenario (hidden truth, the bound's documented privilege)
        self.vsc, self.scenario_name = env.vsc, env.scenario_name
        self._scenario = env.scenario()

    def scenario(self):
        return self._scenario


def test_mpc_is_given_only_its_documented_truth():
    env = ESSFrequencyEnv(episode_steps=6)
    env.reset(seed=1001)
    a, b = ClairvoyantMPC(), ClairvoyantMPC()
    a.reset(env)
    b.reset(TruthOnly(env))
    assert a.status == b.status == "Solve_Succeeded"
    assert np.array_equal(a.plan, b.plan)


# ------------------------------------------------------------------ battery
def test_one_battery_model_one_time_step():
    # SOC just above its minimum: the discharge the battery allows over dt
    lim = OperatingLimits(dt=2.0)
    soc0 = lim.soc_min + 5e-4
    allowed = (soc0 - lim.soc_min) * lim.energy * lim.eta_d / lim.dt  # 855 W over 2 s
    env = ESSFrequencyEnv(limits=lim, soc_init=(soc0, soc0))
    filt = SafetyFilter(env, "limits", voltage_guard=False)
    filt.reset(seed=0)
    _, _, _, _, info = filt.step(np.array([1.0, 0.0], dtype=np.float32))
    # the projector bounded P with the environment's own dt: nothing left to cut
    assert not info["violations"]["soc"]
    assert info["action_executed"][0] == pytest.approx(allowed, rel=1e-5)
    assert info["soc"] == pytest.approx(lim.soc_min, abs=1e-9)
    # the swing equation runs over the same interval: n_sub sub-steps of dt / n_sub
    assert len(info["df_trajectory"]) == env.params.n_sub + 1
    with pytest.raises(InvalidParameterError, match="OperatingLimits"):
        ESSFrequencyEnv(dt=2.0)


def test_frequency_uses_the_battery_interval():
    # constant surplus, no ESS: after one step of dt, df follows the discretized swing eq.
    for dt in (1.0, 0.5):
        env = ESSFrequencyEnv(limits=OperatingLimits(dt=dt), step_prob=0.0, renewable_sigma=0.0)
        env.reset(seed=0)
        env._dp = 3000.0
        _, _, _, _, info = env.step(np.zeros(2))
        p = env.params
        h = dt / p.n_sub
        a = (1.0 - h * p.D / (2.0 * p.H)) ** p.n_sub
        expected = (1.0 - a) / p.D * 3000.0 / p.s_base * p.f0
        assert info["df"] == pytest.approx(expected, rel=1e-9)


# ------------------------------------------------------------------ figures
def test_figures_follow_the_system_of_the_run():
    res = compare(CompareConfig(system="pq-lcl", controllers=("safe-td3-bisection",),
                                episodes=1, episode_steps=4, backend="serial", figures=False))
    data = figure_data(res)
    assert data.region.params == system_params("pq-lcl")
    logs = data.training_logs["safe-td3-bisection"]
    assert logs and all("pq-lcl" in p.parts and p.is_file() for p in logs)
    # Fig. 7 is labelled by the pq-lcl truth, not the paper's
    rng = np.random.default_rng(res.config.seed)
    ops = np.column_stack([rng.uniform(100, 200, 20_000), rng.uniform(-20, 20, 20_000),
                           rng.uniform(-20, 20, 20_000)])
    assert np.array_equal(data.roc_truth, eigen_stability(ops, system_params("pq-lcl")).stable)
    paper = eigen_stability(ops, system_params("paper")).stable
    assert not np.array_equal(data.roc_truth, paper)


# -------------------------------------------------------------------- docs
def test_docstrings_point_at_scripts_that_exist():
    missing = []
    for path in [*ROOT.joinpath("cisopt").rglob("*.py"), *ROOT.joinpath("envs").glob("*.py"),
                 *ROOT.joinpath("baselines").glob("*.py")]:
        for ref in re.findall(r"benchmarks/[\w-]+\.py", path.read_text()):
            if not (ROOT / ref).is_file():
                missing.append(f"{path.relative_to(ROOT)}: {ref}")
    assert not missing, missing


def test_infeasible_voltage_is_a_status_not_a_recheck():
    # the projector itself reports an out-of-range measured vd
    res = make_projector("qp").project([(1000.0, 0.0)], 95.0)
    assert Status(res.status[0]) is Status.INFEASIBLE
    assert np.all(res.action == 0.0) and "outside [100, 200] V" in res.reason[0]
    assert math.isclose(res.distance[0], 1000.0 / 95.0)


# ---------------------------------------------------- the filter's conformance check
@pytest.mark.parametrize("name", ["bisection", "qp", "limits", "none"])
def test_check_safety_filter_passes_on_the_filters(name):
    from cisopt.testing import check_safety_filter

    counts = check_safety_filter(SafetyFilter(ESSFrequencyEnv(), name), steps=25, seed=2)
    assert sum(counts.values()) == 25


def test_check_safety_filter_passes_without_the_guard():
    from cisopt.testing import check_safety_filter

    filt = SafetyFilter(ESSFrequencyEnv(), "bisection", voltage_guard=False)
    check_safety_filter(filt, steps=15, seed=5)


class ForwardsRaw(SafetyFilter):
    """Reports the projection but sends the agent's raw action to the environment."""

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        return obs, r, term, trunc, {**info, "action_commanded": np.asarray(
            self.unwrapped.action_to_power(action))}


class GuardAsleep(SafetyFilter):
    """Claims a voltage guard but never scales anything."""

    def _guard(self, m, executed):
        return 1.0


class SaysUnchanged(SafetyFilter):
    """Rewrites every outcome's status to UNCHANGED."""

    def step(self, action):
        from dataclasses import replace

        obs, r, term, trunc, info = super().step(action)
        info["projection"] = replace(info["projection"], status=Status.UNCHANGED)
        return obs, r, term, trunc, info


@pytest.mark.parametrize("broken", [ForwardsRaw, GuardAsleep, SaysUnchanged])
def test_check_safety_filter_catches_broken_filters(broken):
    from cisopt.testing import check_safety_filter

    with pytest.raises(AssertionError, match="check_safety_filter failed for filter 'bisection'"):
        check_safety_filter(broken(ESSFrequencyEnv(), "bisection"), steps=40, seed=2)
