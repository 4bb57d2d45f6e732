"""Grid scenarios: the TRUE grid of ESSFrequencyEnv moves, the converter's knowledge does not.

Every physical check recomputes its number independently of the environment:
the circuit as phasor arithmetic (``vg' = |vd - Z (P + j Q) / vd|``), the
eigenvalue truth from a fresh ``GridFollowingVSC`` of ``VSCParams(Lg=.., Rg=..)``,
the LCL Thevenin ratio from the filter's own impedances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest

import cisopt  # noqa: F401  (registers the environment)
from cisopt.envs import (
    SCENARIOS,
    ESSFrequencyEnv,
    GridDrift,
    GridScenario,
    LineTrip,
    NominalGrid,
    make_scenario,
    register_scenario,
)
from cisopt.errors import InvalidParameterError
from cisopt.model import DEFAULT_GRID_SET, GridFollowingVSC, GridSet, VSCParams, system_params

BUILTINS = ("nominal", "uncertain-grid", "line-trip", "drift")
W0 = 2.0 * math.pi * 50.0  # the paper's grid frequency (rad/s)
BOX = DEFAULT_GRID_SET
RANGE = BOX.lg_max - BOX.lg_min


@pytest.fixture(scope="module")
def envs() -> dict[str, ESSFrequencyEnv]:
    return {name: ESSFrequencyEnv(scenario=name) for name in BUILTINS}


def _action(t: int) -> np.ndarray:
    """A fixed, moderate action sequence (stays below the weakest grid's transfer limit)."""
    return np.array([0.25 * math.sin(0.7 * t), -0.2 + 0.1 * math.cos(0.3 * t)], dtype=np.float32)


def _source_residual(vd: float, P: float, Q: float, vg: float, Lg: float, Rg: float) -> float:
    """``|vd - Z (P + j Q) / vd| - vg`` for the inductive grid ``Z = Rg + j w0 Lg`` (V)."""
    Z = complex(Rg, W0 * Lg)
    return abs(vd - Z * complex(P, Q) / vd) - vg


def _margin(op: np.ndarray, Lg: float, Rg: float) -> float:
    A = GridFollowingVSC(VSCParams(Lg=Lg, Rg=Rg)).closed_loop_matrix(op[None])[0]
    return float(-np.linalg.eigvals(A).real.max())


# ------------------------------------------------------------------ physics per step
@pytest.mark.parametrize("name", BUILTINS)
def test_every_step_uses_the_true_grid(envs, name):
    env = envs[name]
    for seed in (11, 12):
        env.reset(seed=seed)
        scen = env.scenario()
        for t in range(env.params.episode_steps):
            assert env.grid == (scen.lg[t], scen.rg[t])
            Lg, Rg = env.grid
            assert env.network.impedance == pytest.approx(complex(Rg, W0 * Lg), rel=1e-12)
            _, _, term, trunc, info = env.step(_action(t))
            assert info["grid"] == (scen.lg[t], scen.rg[t])
            assert info["vg"] == scen.vg[t]
            if info["violations"]["voltage_collapse"]:
                break
            vd = info["vd_after"]
            P, Q = info["action_executed"]
            # the executed vd solves the TRUE grid's circuit, on the high-voltage root
            assert abs(_source_residual(vd, P, Q, info["vg"], Lg, Rg)) < 1e-9
            assert 2 * vd**2 >= info["vg"] ** 2 + 2 * (Rg * P - W0 * Lg * Q) - 1e-9
            # the eigenvalue truth is that of the TRUE system at the executed point
            assert info["true_margin"] == pytest.approx(_margin(info["op_after"], Lg, Rg),
                                                        rel=1e-9, abs=1e-9)
            assert info["truly_stable"] == (info["true_margin"] > 0)
            # the next measurement: this injection through the NEXT step's grid
            vd_next = env.measured_vd
            assert abs(_source_residual(vd_next, P, Q, scen.vg[t + 1], scen.lg[t + 1],
                                        scen.rg[t + 1])) < 1e-9
            if term or trunc:
                break
        assert info["step"] >= 20, "the check should cover most of an episode"


def test_lcl_source_ratio_follows_the_true_grid():
    # behind the LCL capacitor the Thevenin source is vg Zc / (Zg + Zc): it changes with the
    # grid. The model's steady state must then need exactly the exogenous grid amplitude.
    p = system_params("lcl")
    env = ESSFrequencyEnv(vsc=p, scenario="drift")
    plain = ESSFrequencyEnv(vsc=p, scenario="nominal")
    env.reset(seed=5)
    plain.reset(seed=5)
    scen = env.scenario()
    zc = complex(p.Rd, -1.0 / (W0 * p.Cf))
    k_nom = abs(zc / (complex(p.Rg, W0 * p.Lg) + zc))
    vg_grid = plain.scenario().vg / k_nom  # the exogenous amplitude of the grid itself
    for t, (lg, rg) in enumerate(zip(scen.lg, scen.rg, strict=True)):
        k = abs(zc / (complex(rg, W0 * lg) + zc))
        assert scen.vg[t] == pytest.approx(k * vg_grid[t], rel=1e-12)
    for t in range(10):
        _, _, _, _, info = env.step(_action(t))
        Lg, Rg = info["grid"]
        ss = GridFollowingVSC(p.replace(Lg=Lg, Rg=Rg)).steady_state(info["op_after"])
        assert ss.vg_amplitude == pytest.approx(vg_grid[t], rel=1e-9)


# ------------------------------------------------------------------ seeds and the nominal case
def test_one_seed_gives_the_same_exogenous_episode_in_every_scenario(envs):
    for seed in (0, 1, 2):
        ref = None
        for env in envs.values():
            env.reset(seed=seed)
            s = env.scenario()
            if ref is None:
                ref = s
            assert np.array_equal(s.dp, ref.dp)
            assert np.array_equal(s.vg, ref.vg)  # k = 1 for the paper's inductive grid
            assert s.soc0 == ref.soc0


def test_nominal_scenario_is_the_fixed_grid_step_for_step():
    a, b = ESSFrequencyEnv(), ESSFrequencyEnv(scenario="nominal")
    assert a.scenario_name == b.scenario_name == "nominal"
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert np.array_equal(oa, ob)
    assert np.all(b.scenario().lg == VSCParams().Lg) and np.all(b.scenario().rg == 0.0)
    for t in range(50):
        ra, rb = a.step(_action(t)), b.step(_action(t))
        assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]
        assert ra[4]["vd_after"] == rb[4]["vd_after"]
        assert ra[4]["true_margin"] == rb[4]["true_margin"]
        assert ra[4]["grid"] == (0.02, 0.0)
        if ra[2] or ra[3]:
            break


def test_nominal_draws_nothing_and_needs_no_box_around_the_nominal_grid():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    lg, rg = NominalGrid().draw(rng, 7, VSCParams(Lg=0.04, Rg=0.2), BOX)
    assert rng.bit_generator.state == state
    assert lg.tolist() == [0.04] * 7 and rg.tolist() == [0.2] * 7
    far = GridSet(lg_min=25e-3, lg_max=30e-3)
    env = ESSFrequencyEnv(grid_set=far)
    env.reset(seed=0)
    assert env.grid == (0.02, 0.0)


# ------------------------------------------------------------------ the built-in scenarios
def test_uncertain_grid_is_constant_per_episode_and_covers_the_box(envs):
    env = envs["uncertain-grid"]
    lgs, rgs = [], []
    for seed in range(200):
        env.reset(seed=seed)
        s = env.scenario()
        assert np.all(s.lg == s.lg[0]) and np.all(s.rg == s.rg[0])
        lgs.append(s.lg[0])
        rgs.append(s.rg[0])
    lgs, rgs = np.array(lgs), np.array(rgs)
    assert BOX.lg_min <= lgs.min() < BOX.lg_min + 0.05 * RANGE
    assert BOX.lg_max - 0.05 * RANGE < lgs.max() <= BOX.lg_max
    assert BOX.rg_min <= rgs.min() < 0.05 * BOX.rg_max
    assert 0.95 * BOX.rg_max < rgs.max() <= BOX.rg_max
    assert abs(lgs.mean() - 0.5 * (BOX.lg_min + BOX.lg_max)) < 0.1 * RANGE


def test_line_trip_weakens_the_grid_once(envs):
    env = envs["line-trip"]
    n = env.params.episode_steps + 1
    ks = []
    for seed in range(60):
        env.reset(seed=seed)
        s = env.scenario()
        d = np.diff(s.lg)
        assert np.count_nonzero(d) == 1
        k = int(np.flatnonzero(d)[0]) + 1  # first step on the weak grid
        ks.append(k)
        lg0, lg1 = s.lg[0], s.lg[-1]
        assert BOX.lg_min <= lg0 <= BOX.lg_min + 0.5 * RANGE
        assert lg1 - lg0 >= 0.3 * RANGE - 1e-15 and lg1 <= BOX.lg_max
        assert round(0.2 * n) <= k <= round(0.8 * n)
        assert np.all(s.rg == s.rg[0]) and BOX.rg_min <= s.rg[0] <= BOX.rg_max
    assert min(ks) < 16 and max(ks) > 35  # the trip step spreads over its window


def test_drift_is_linear(envs):
    env = envs["drift"]
    slopes = []
    for seed in range(20):
        env.reset(seed=seed)
        s = env.scenario()
        t = np.arange(len(s.lg))
        expect = s.lg[0] + (s.lg[-1] - s.lg[0]) * t / (len(t) - 1)
        assert np.allclose(s.lg, expect, rtol=0, atol=1e-15)
        assert BOX.lg_min <= s.lg.min() and s.lg.max() <= BOX.lg_max
        assert np.all(s.rg == s.rg[0])
        slopes.append(s.lg[-1] - s.lg[0])
    assert min(slopes) < 0 < max(slopes)


def test_measured_vd_after_a_trip_reflects_the_new_grid(envs):
    env = envs["line-trip"]
    env.reset(seed=4)
    s = env.scenario()
    k = int(np.flatnonzero(np.diff(s.lg))[0]) + 1
    lg0, lg1, rg = s.lg[0], s.lg[k], s.rg[0]
    action = np.array([0.2, -0.1], dtype=np.float32)
    for _ in range(k):
        _, _, term, _, info = env.step(action)
        assert not term
    assert info["grid"] == (lg0, rg)  # step k-1 ran on the strong grid ...
    P, Q = info["action_executed"]
    vd = env.measure().vd  # ... and the measurement before step k sees the weak one
    assert abs(_source_residual(vd, P, Q, s.vg[k], lg1, rg)) < 1e-9
    assert abs(_source_residual(vd, P, Q, s.vg[k], lg0, rg)) > 0.5
    assert env.grid == (lg1, rg)
    assert env.network.impedance == pytest.approx(complex(rg, W0 * lg1), rel=1e-12)
    _, _, _, _, info = env.step(action)
    assert info["grid"] == (lg1, rg)


def test_a_configured_scenario_instance_and_a_custom_box():
    box = GridSet(lg_min=10e-3, lg_max=20e-3, rg_min=0.1, rg_max=0.2)
    env = ESSFrequencyEnv(scenario=LineTrip(start_fraction=0.2, min_jump=0.7), grid_set=box)
    assert env.scenario_name == "line-trip" and env.grid_set is box
    env.reset(seed=9)
    s = env.scenario()
    assert 10e-3 <= s.lg[0] <= 12e-3 and s.lg[-1] - s.lg[0] >= 7e-3 - 1e-15
    assert 0.1 <= s.rg[0] <= 0.2


# ------------------------------------------------------------------ errors and plug-ins
def test_bad_scenarios_and_boxes_are_refused_by_name():
    with pytest.raises(InvalidParameterError, match="did you mean 'line-trip'") as exc:
        ESSFrequencyEnv(scenario="line_trip")
    for name in BUILTINS:
        assert name in str(exc.value)
    with pytest.raises(InvalidParameterError, match="scenario must be"):
        ESSFrequencyEnv(scenario=LineTrip)  # the class, not an instance
    with pytest.raises(InvalidParameterError, match="grid_set must be a cisopt.model.GridSet"):
        ESSFrequencyEnv(grid_set={"lg_min": 0.01, "lg_max": 0.03})
    with pytest.raises(InvalidParameterError, match=r"min_jump .*\[0, 1\].*got 1.5"):
        LineTrip(min_jump=1.5)
    with pytest.raises(InvalidParameterError, match="start_fraction \\+ LineTrip.min_jump"):
        LineTrip(start_fraction=0.8, min_jump=0.3)
    with pytest.raises(InvalidParameterError, match="trip_window"):
        LineTrip(trip_window=(0.9, 0.1))
    with pytest.raises(InvalidParameterError, match="bad option for grid scenario 'drift'"):
        make_scenario("drift", speed=2.0)
    with pytest.raises(InvalidParameterError, match="built-in grid scenario"):
        register_scenario(type("Mine", (GridDrift,), {"name": "nominal"}))
    with pytest.raises(InvalidParameterError, match="subclass of cisopt.envs.GridScenario"):
        SCENARIOS.register("not-a-scenario", object)


def test_a_plug_in_registered_at_run_time_works():
    @dataclass(frozen=True)
    class Weakest(GridScenario):
        name: ClassVar[str] = "test-weakest"

        def _draw(self, rng, n_steps, nominal, grids):
            return np.full(n_steps, grids.lg_max), np.full(n_steps, grids.rg_max)

    @dataclass(frozen=True)
    class Broken(GridScenario):
        name: ClassVar[str] = "test-broken"

        def _draw(self, rng, n_steps, nominal, grids):
            return np.full(n_steps - 1, grids.lg_max), np.zeros(n_steps)

    register_scenario(Weakest)
    register_scenario(Broken)
    try:
        assert "test-weakest" in SCENARIOS
        env = gym.make("cisopt/ESSFrequency-v0", scenario="test-weakest").unwrapped
        env.reset(seed=0)
        assert env.scenario_name == "test-weakest" and env.grid == (BOX.lg_max, BOX.rg_max)
        _, _, _, _, info = env.step(np.array([0.1, 0.0], dtype=np.float32))
        P, Q = info["action_executed"]
        assert abs(_source_residual(info["vd_after"], P, Q, info["vg"], BOX.lg_max,
                                    BOX.rg_max)) < 1e-9
        with pytest.raises(InvalidParameterError, match="'test-broken' returned 50 values of Lg"):
            ESSFrequencyEnv(scenario="test-broken").reset(seed=0)
    finally:
        SCENARIOS.unregister("test-weakest")
        SCENARIOS.unregister("test-broken")
    assert "test-weakest" not in SCENARIOS


@pytest.mark.parametrize("name", BUILTINS)
def test_check_env_passes(name):
    from gymnasium.utils.env_checker import check_env

    check_env(ESSFrequencyEnv(scenario=name), skip_render_check=True)


def test_measure_holds_no_grid_and_the_cache_stays_bounded(envs):
    env = envs["drift"]
    for seed in range(30):
        env.reset(seed=seed)
        env.step(_action(0))
    assert set(vars(env.measure())) == {"vd", "p", "q", "soc", "step"}
    # one episode's grids (and the nominal one) are kept, not every episode's
    assert len(env._grids) <= env.params.episode_steps + 2
