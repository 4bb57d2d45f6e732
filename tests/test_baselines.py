"""Baseline controllers behind one interface."""

from __future__ import annotations

import numpy as np
import pytest

from cisopt.baselines import Controller, Droop, NoESS
from cisopt.envs import ESSFrequencyEnv
from cisopt.errors import InvalidParameterError


@pytest.mark.parametrize("ctrl", [NoESS(), Droop()])
def test_interface_and_action_space(ctrl):
    assert isinstance(ctrl, Controller)
    env = ESSFrequencyEnv()
    obs, _ = env.reset(seed=1)
    ctrl.reset(env)
    for _ in range(5):
        a = ctrl.act(obs)
        assert env.action_space.contains(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break


def test_droop_law():
    d = Droop(k_p=10_000.0, k_q=100.0, v_ref=155.6)
    obs = np.zeros(6, dtype=np.float32)
    obs[2] = -0.1  # 0.1 Hz under-frequency -> discharge 1 kW
    obs[3] = (145.6 - 150.0) / 50.0  # 10 V low -> deliver 1 kvar (Q < 0)
    a = d.act(obs)
    assert np.allclose(a, [1000.0 / 3000.0, -1000.0 / 3000.0], atol=1e-6)
    obs[2] = -5.0
    assert d.act(obs)[0] == 1.0  # clipped to the rating
    with pytest.raises(InvalidParameterError, match="k_p must be"):
        Droop(k_p=-1.0)


def test_p_only_droop_hits_the_static_transfer_limit():
    # On the paper's weak grid (X = 6.3 ohm) active power above Vg^2/(2X)
    # cannot be delivered without reactive support: the PCC voltage collapses.
    env = ESSFrequencyEnv()
    obs, _ = env.reset(seed=1000)
    d = Droop(k_p=20_000.0, k_q=0.0)
    collapsed = False
    for _ in range(50):
        obs, _, term, trunc, info = env.step(d.act(obs))
        if term:
            collapsed = info["violations"]["voltage_collapse"]
            X = env.vsc.w0 * env.vsc.Lg
            assert abs(info["action_executed"][0]) > 0.9 * info["vg"] ** 2 / (2 * X)
            break
    assert collapsed


def test_agent_controller_wraps_a_trained_model(tmp_path):
    from cisopt.agents import AgentConfig, build_agent, make_training_env
    from cisopt.baselines import AgentController

    cfg = AgentConfig(projector="bisection", steps=120, learning_starts=60, hidden=(16, 16))
    model = build_agent(cfg, make_training_env(cfg))
    model.learn(total_timesteps=cfg.steps)
    model.save(tmp_path / "m.zip")
    ctrl = AgentController(tmp_path / "m.zip", "tiny")
    env = ESSFrequencyEnv()
    obs, _ = env.reset(seed=0)
    a = ctrl.act(obs)
    assert env.action_space.contains(a)
    assert np.allclose(a, model.predict(obs, deterministic=True)[0])


def test_clairvoyant_mpc_is_admissible_and_beats_no_ess():
    from cisopt.baselines import ClairvoyantMPC

    env = ESSFrequencyEnv()
    obs, _ = env.reset(seed=1000)
    mpc = ClairvoyantMPC()
    mpc.reset(env)
    assert mpc.status == "Solve_Succeeded"
    dfs, base = [], []
    for _ in range(50):
        obs, _, term, trunc, info = env.step(mpc.act(obs))
        dfs.append(abs(info["df"]))
        assert info["truly_stable"] and info["margin_hat"] >= 0.0
        assert not any(info["violations"][k] for k in ("voltage", "current_limit", "soc"))
        if term or trunc:
            break
    assert len(dfs) == 50
    env.reset(seed=1000)
    for _ in range(50):
        _, _, term, trunc, info = env.step(np.zeros(2))
        base.append(abs(info["df"]))
    assert max(dfs) < 0.6 * max(base)
