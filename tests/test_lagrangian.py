"""TD3-Lagrangian: the cost signal, the multiplier, training end to end, and td3 unchanged."""

from __future__ import annotations

import csv
import re
from dataclasses import asdict

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger

from cisopt.agents import (
    AgentConfig,
    SafeTD3,
    TD3Lagrangian,
    build_agent,
    cost_terms,
    load_policy,
    make_training_env,
    step_cost,
    train_agent,
)
from cisopt.agents.lagrangian import CostPrioritizedReplayBuffer
from cisopt.errors import InvalidParameterError

TINY = {"steps": 300, "learning_starts": 100, "hidden": (16, 16)}


def _lagrangian_config(**kw) -> AgentConfig:
    return AgentConfig(**{"projector": "limits", "algorithm": "td3-lagrangian", **TINY, **kw})


def _independent_cost(info, region) -> float:
    """The cost recomputed from the step's record: the region at op_after, raw vs executed."""
    op = np.asarray(info["op_after"], dtype=float)
    outside = bool(np.isnan(op).any()) or float(region.margin(op[None])[0]) < 0.0
    proj = info["projection"]
    clipped = tuple(proj.raw) != tuple(proj.executed)
    return float(outside or clipped or info["violations"]["voltage_collapse"])


class _Record(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.infos: list[dict] = []

    def _on_step(self) -> bool:
        self.infos.append(self.locals["infos"][0])
        return True


def test_cost_equals_an_independent_recomputation_and_is_what_the_buffer_stores():
    cfg = _lagrangian_config(steps=200, learning_starts=200)  # random actions, no updates
    env = make_training_env(cfg)
    model = build_agent(cfg, env)
    assert isinstance(model, TD3Lagrangian)
    assert isinstance(model.replay_buffer, CostPrioritizedReplayBuffer)
    rec = _Record()
    model.learn(total_timesteps=200, callback=rec)
    region = env.unwrapped.region
    ours = np.array([step_cost(i) for i in rec.infos])
    theirs = np.array([_independent_cost(i, region) for i in rec.infos])
    assert np.array_equal(ours, theirs)
    assert np.array_equal(model.replay_buffer.costs[:200, 0], ours.astype(np.float32))
    # the replay holds the agent's own action (what the cost is about), not the executed one
    raw = np.array([i["action_raw"] for i in rec.infos])
    applied = np.array([i["action_applied"] for i in rec.infos])
    np.testing.assert_allclose(model.replay_buffer.actions[:200, 0], raw, atol=1e-6)
    assert not np.allclose(model.replay_buffer.actions[:200, 0], applied, atol=1e-3)
    terms = np.array([cost_terms(i) for i in rec.infos])
    # both kinds of cost occur on this rollout, and steps without any
    assert terms[:, 0].sum() > 0 and terms[:, 1].sum() > 0 and (ours == 0).sum() > 0
    # the information boundary: the hidden truth does not enter the cost
    for info in rec.infos[:50]:
        flipped = {**info, "truly_stable": not info["truly_stable"],
                   "true_margin": -info["true_margin"]}
        assert step_cost(flipped) == step_cost(info)


def test_cost_without_a_filter_uses_the_environments_own_flags():
    base = {"margin_hat": 1.0, "violations": {"voltage_collapse": False, "soc": False,
                                              "current_limit_commanded": False,
                                              "voltage": False}}
    assert step_cost(base) == 0.0
    assert step_cost({**base, "margin_hat": -1e-9}) == 1.0
    assert step_cost({**base, "margin_hat": float("-inf")}) == 1.0
    assert step_cost({**base, "margin_hat": float("nan")}) == 1.0
    for flag in ("soc", "current_limit_commanded", "voltage", "voltage_collapse"):
        assert step_cost({**base, "violations": {**base["violations"], flag: True}}) == 1.0


def _agent(**kw) -> TD3Lagrangian:
    cfg = _lagrangian_config(**kw)
    model = build_agent(cfg, make_training_env(cfg))
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def test_multiplier_rises_above_the_budget_and_falls_to_zero_below():
    model = _agent(cost_limit=2.0, lagrangian_lr=0.1)
    assert model.lagrange_multiplier == 0.0
    assert model.update_multiplier([5.0, 5.0, 5.0]) == pytest.approx(0.3)
    assert model.update_multiplier(4.0) == pytest.approx(0.5)
    seen = [model.update_multiplier(np.zeros(8)) for _ in range(5)]
    assert seen[0] == pytest.approx(0.3) and seen[1] == pytest.approx(0.1)
    assert seen[2:] == [0.0, 0.0, 0.0]  # projected: exactly 0, never below
    assert model.update_multiplier(th.tensor([2.0])) == 0.0  # at the budget: no change
    with pytest.raises(InvalidParameterError, match="episode_costs must be finite"):
        model.update_multiplier([float("nan")])


def test_pid_multiplier_follows_the_cost_with_a_small_integral():
    """The PID update (Stooke et al. 2020), against values worked out by hand."""
    model = _agent(cost_limit=1.0, multiplier="pid", pid_gains=(0.1, 0.01, 0.5))
    model.pid_smoothing = 0.5
    # e = 10: smooth 11, I 10 -> 0.1 * 10 + 0.01 * 10
    assert model.update_multiplier(11.0) == pytest.approx(1.1)
    # e = 0: smooth 6, I 10, no rise -> 0.1 * 5 + 0.1
    assert model.update_multiplier(1.0) == pytest.approx(0.6)
    # e = -1: smooth 3, I 9 -> 0.1 * 2 + 0.09
    assert model.update_multiplier(0.0) == pytest.approx(0.29)
    # e = 20: smooth 12, I 29, rise 9 -> 0.1 * 11 + 0.29 + 0.5 * 9
    assert model.update_multiplier(21.0) == pytest.approx(5.89)
    # a long cost-free stretch: the integral is projected at 0 and lambda reaches 0
    for _ in range(200):
        lam = model.update_multiplier(0.0)
    assert lam == 0.0 and model._pid_integral == 0.0
    # against dual ascent on the noise's early costs: no wind-up to the hundreds
    da = _agent(cost_limit=1.0)
    pid = _agent(cost_limit=1.0, multiplier="pid")
    for cost in [44.0] * 400 + [0.0] * 100:
        lam_da, lam_pid = da.update_multiplier(cost), pid.update_multiplier(cost)
    assert lam_da > 150.0 and lam_pid < 3.0


@pytest.mark.parametrize("kw, match", [
    ({"multiplier": "pi"}, "multiplier must be one of dual-ascent, pid"),
    ({"multiplier": "pid", "pid_gains": (0.1, 1e-4)}, "pid_gains must be three numbers"),
    ({"multiplier": "pid", "pid_gains": (0.1, -1.0, 0.0)},
     r"pid_gains K_i must be a finite number >= 0"),
    ({"multiplier": "pid", "pid_gains": (0.1, 0.0, float("inf"))},
     r"pid_gains K_d must be a finite number"),
])
def test_pid_options_are_refused_by_name(kw, match):
    with pytest.raises(InvalidParameterError, match=match):
        _lagrangian_config(**kw)


def _fill(buffer: CostPrioritizedReplayBuffer, n: int, outside: bool) -> None:
    rng = np.random.default_rng(0)
    viol = {"voltage_collapse": False, "soc": False, "current_limit_commanded": False,
            "voltage": False}
    info = {"margin_hat": -1.0 if outside else 1.0, "violations": viol}
    for _ in range(n):
        obs = rng.uniform(-1, 1, (1, 6)).astype(np.float32)
        buffer.add(obs, obs, rng.uniform(-1, 1, (1, 2)).astype(np.float32),
                   np.array([-0.1]), np.array([True]), [info])


def _step(model, outside: bool, done: bool) -> None:
    """One synthetic transition through the training loop's own storage path."""
    viol = {"voltage_collapse": False, "soc": False, "current_limit_commanded": False,
            "voltage": False}
    info = {"margin_hat": -1.0 if outside else 1.0, "violations": viol}
    if done:
        info["terminal_observation"] = np.zeros(6, dtype=np.float32)
    model._store_transition(model.replay_buffer, np.zeros((1, 2), dtype=np.float32),
                            np.zeros((1, 6), dtype=np.float32), np.array([-0.1]),
                            np.array([done]), [info])


def test_multiplier_ascends_on_synthetic_episodes_through_the_training_loop():
    """Episodes over the budget raise lambda at their end; cost-free ones bring it to 0."""
    model = _agent(cost_limit=2.0, lagrangian_lr=0.01)
    model._last_obs = np.zeros((1, 6), dtype=np.float32)
    model.num_timesteps = model.learning_starts + 1  # past the random-action phase
    lams = []
    for _ in range(3):  # 10 of 50 steps outside S_tau: cost 10 > 2
        for k in range(50):
            _step(model, outside=k < 10, done=k == 49)
            if k < 49:
                assert model.lagrange_multiplier == (lams[-1] if lams else 0.0)
        lams.append(model.lagrange_multiplier)
    assert lams == pytest.approx([0.08, 0.16, 0.24])
    for _ in range(15):  # cost-free episodes: -0.02 each, to exactly 0
        for k in range(50):
            _step(model, outside=False, done=k == 49)
        lams.append(model.lagrange_multiplier)
    assert lams[3] == pytest.approx(0.22) and lams[-3:] == [0.0] * 3
    assert model.episode_costs == [10.0] * 3 + [0.0] * 15
    assert np.array_equal(model.replay_buffer.costs[:150, 0],
                          np.tile((np.arange(50) < 10).astype(np.float32), 3))


def test_cost_critic_learns_the_stored_cost():
    """Every transition costs 1 and is terminal: Q_c -> 1 (and 0 when nothing costs)."""
    model = _agent(learning_rate=1e-2)
    for outside, want in ((True, 1.0), (False, 0.0)):
        model.replay_buffer.reset()
        _fill(model.replay_buffer, 256, outside=outside)
        model.train(gradient_steps=100, batch_size=64)
        obs = th.as_tensor(model.replay_buffer.observations[:256, 0])
        with th.no_grad():
            q_c = model.cost_critic.q1_forward(obs, model.actor(obs))
        assert float(q_c.mean()) == pytest.approx(want, abs=0.1)
    assert model.lagrange_multiplier == 0.0  # only episodes move it, not gradient steps


def test_tiny_training_end_to_end_writes_a_loadable_policy(tmp_path):
    cfg = _lagrangian_config(cost_limit=0.5, lagrangian_lr=0.05)
    model, rows = train_agent(cfg, tmp_path)
    assert len(rows) == 6 and model.num_timesteps == 300
    with (tmp_path / "training_log.csv").open() as fh:
        logged = list(csv.DictReader(fh))
    assert {"cost", "cost_outside", "cost_clipped", "lagrange_multiplier"} <= set(logged[0])
    assert all(0 <= int(r["cost"]) <= int(r["length"]) for r in logged)
    assert [float(r["cost"]) for r in logged] == model.episode_costs
    # lambda moves from the first episode after learning_starts (100 steps) on
    costs = model.episode_costs
    want = 0.0
    for c in costs[2:]:
        want = max(0.0, want + 0.05 * (c - 0.5))
    assert model.lagrange_multiplier == pytest.approx(want) and want > 0
    pol = load_policy(tmp_path / "policy.npz")
    assert pol.projector == "limits" and pol.config["algorithm"] == "td3-lagrangian"
    assert (pol.obs_dim, pol.action_dim) == (6, 2)
    obs = np.random.default_rng(3).uniform(-1, 1, (20, 6)).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(model.policy.scale_action(want), pol(obs), atol=1e-5)
    # the whole model, cost critic and multiplier included, loads back
    again = TD3Lagrangian.load(tmp_path / "model.zip", device="cpu")
    assert again.lagrange_multiplier == model.lagrange_multiplier
    assert again.cost_limit == 0.5 and again.lagrangian_lr == 0.05
    for a, b in zip(again.cost_critic.parameters(), model.cost_critic.parameters(),
                    strict=True):
        assert th.equal(a, b)


def test_pid_lagrangian_behind_the_bisection_is_safe_while_it_learns(tmp_path):
    """Behind a stability filter the cost is the filter's corrections; nothing unstable runs.

    The PID state survives a save and load (a resumed run continues it).
    """
    cfg = _lagrangian_config(projector="bisection", multiplier="pid", pid_gains=(0.1, 1e-3, 0.0),
                             region_penalty=1.0)
    model, rows = train_agent(cfg, tmp_path)
    with (tmp_path / "training_log.csv").open() as fh:
        logged = list(csv.DictReader(fh))
    # the filter keeps every executed point stable by the eigenvalue truth
    assert all(int(r["truly_unstable_steps"]) == 0 for r in logged)
    # the random-action episodes are corrected by the filter: the clipped term is the cost
    assert sum(int(r["cost_clipped"]) for r in logged) > 0
    # the multiplier is the PID law on the logged episode costs from learning_starts on
    kp, ki, _ = cfg.pid_gains
    integral, smooth = 0.0, None
    for c in model.episode_costs[2:]:
        smooth = c if smooth is None else 0.9 * smooth + 0.1 * c
        integral = max(0.0, integral + c - cfg.cost_limit)
        want = max(0.0, kp * (smooth - cfg.cost_limit) + ki * integral)
    assert model.lagrange_multiplier == pytest.approx(want) and want > 0
    again = TD3Lagrangian.load(tmp_path / "model.zip", device="cpu")
    assert (again.multiplier, tuple(again.pid_gains)) == ("pid", (0.1, 1e-3, 0.0))
    assert again._pid_integral == pytest.approx(integral)
    assert load_policy(tmp_path / "policy.npz").projector == "bisection"


def test_cli_trains_seeds_with_the_lagrangian(tmp_path, capsys):
    from cisopt.cli import main

    out = tmp_path / "sweep"
    assert main(["train-agent", "--algorithm", "td3-lagrangian", "--projector", "limits",
                 "--steps", "100", "--seeds", "0-1", "--backend", "serial",
                 "--cost-limit", "2", "--output", str(out)]) == 0
    text = capsys.readouterr().out
    assert "last-10 cost | final lambda |" in text
    for seed in (0, 1):
        pol = load_policy(out / f"seed-{seed}" / "policy.npz")
        assert pol.config["algorithm"] == "td3-lagrangian" and pol.config["cost_limit"] == 2.0
        assert pol.config["seed"] == seed


@pytest.mark.parametrize("field, value, match", [
    ("algorithm", "ppo", r"algorithm must be one of td3, td3-lagrangian; got 'ppo'"),
    ("algorithm", None, r"algorithm must be one of td3, td3-lagrangian; got None"),
    ("cost_limit", -1.0, r"cost_limit must be a finite number >= 0 and <= 1e\+06; got -1.0"),
    ("cost_limit", float("nan"), r"cost_limit must be a finite number .*; got nan"),
    ("cost_limit", "1", r"cost_limit must be a finite number .*; got '1'"),
    ("lagrangian_lr", 0.0, r"lagrangian_lr must be a finite number > 0 and <= 1000; got 0.0"),
    ("lagrangian_lr", float("inf"), r"lagrangian_lr must be a finite number .*; got inf"),
])
def test_bad_values_are_refused_by_field(field, value, match):
    with pytest.raises(InvalidParameterError, match=match):
        AgentConfig(**{field: value})


@pytest.mark.parametrize("argv, match", [
    (["--cost-limit", "2"], r"--cost-limit sets td3-lagrangian's multiplier; give it with "
                            r"--algorithm td3-lagrangian"),
    (["--algorithm", "td3", "--lagrangian-lr", "0.1"], r"--lagrangian-lr sets td3-lagrangian"),
    (["--algorithm", "sac"], r"--algorithm must be one of td3, td3-lagrangian; got 'sac'"),
    (["--algorithm", "td3-lagrangian", "--cost-limit", "-1"],
     r"--cost-limit must be a finite number >= 0"),
    (["--algorithm", "td3-lagrangian", "--lagrangian-lr", "0"],
     r"--lagrangian-lr must be a finite number > 0"),
    (["--multiplier", "pid"], r"--multiplier sets td3-lagrangian's multiplier"),
    (["--algorithm", "td3-lagrangian", "--multiplier", "PI"],
     r"--multiplier must be one of dual-ascent, pid; got 'PI'"),
    (["--algorithm", "td3-lagrangian", "--pid-gains", "0.1", "0", "0"],
     r"--pid-gains is the pid multiplier's; give it with --multiplier pid"),
    (["--algorithm", "td3-lagrangian", "--multiplier", "pid", "--lagrangian-lr", "0.1"],
     r"--lagrangian-lr is the dual-ascent multiplier's"),
    (["--algorithm", "td3-lagrangian", "--multiplier", "pid", "--pid-gains", "0.1", "-1", "0"],
     r"--pid-gains K_i must be a finite number >= 0 and <= 1000; got -1"),
])
def test_cli_refuses_bad_lagrangian_options_by_name(tmp_path, capsys, argv, match):
    from cisopt.cli import main

    assert main(["train-agent", *argv, "--steps", "10", "--output", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cisopt train-agent: error: ") and len(err.splitlines()) == 1
    assert re.search(match, err), err
    assert not (tmp_path / "a").exists()


def test_an_old_policy_files_config_is_a_td3_config():
    from cisopt.agents import load_shipped_policy

    old = load_shipped_policy("td3-limits").config
    assert "algorithm" not in old
    cfg = AgentConfig(**{**old, "hidden": tuple(old["hidden"])})
    assert cfg.algorithm == "td3" and AgentConfig(**asdict(cfg)) == cfg
    assert AgentConfig(algorithm="TD3-Lagrangian").algorithm == "td3-lagrangian"


def _actor(model) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in model.policy.actor.parameters()]


def test_td3_is_bit_identical_to_safe_td3_built_as_before():
    """``algorithm="td3"`` builds exactly the SafeTD3 that build_agent built before it."""
    from cisopt.agents.per import PrioritizedReplayBuffer
    from cisopt.agents.safe_td3 import (
        PAPER_HYPERPARAMETERS,
        DecayingGaussianNoise,
        LayerNormTD3Policy,
    )

    cfg = AgentConfig(projector="limits", steps=120, learning_starts=60, hidden=(16, 16))
    new = build_agent(cfg, make_training_env(cfg))
    assert type(new) is SafeTD3 and type(new.replay_buffer) is PrioritizedReplayBuffer
    new.learn(total_timesteps=cfg.steps)
    # the construction of build_agent before td3-lagrangian existed, verbatim
    old = SafeTD3(
        LayerNormTD3Policy, make_training_env(cfg),
        policy_kwargs={"hidden": tuple(cfg.hidden), "optimizer_kwargs": {"fused": True}},
        replay_buffer_class=PrioritizedReplayBuffer,
        replay_buffer_kwargs={"alpha": cfg.per_alpha, "beta_steps": max(1, cfg.steps)},
        action_noise=DecayingGaussianNoise(2, cfg.noise_sigma0, cfg.noise_sigma_min,
                                           decay_steps=int(0.8 * cfg.steps), seed=cfg.seed),
        learning_starts=cfg.learning_starts, tau=cfg.tau, seed=cfg.seed, verbose=0,
        device="cpu", region_penalty=None,
        **{**PAPER_HYPERPARAMETERS, "gamma": cfg.gamma, "learning_rate": cfg.learning_rate})
    old.learn(total_timesteps=cfg.steps)
    a, b = _actor(new), _actor(old)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert new._n_updates == old._n_updates > 0


def test_twin_cost_critics_and_a_buffer_without_costs():
    from cisopt.agents.per import PrioritizedReplayBuffer
    from cisopt.agents.safe_td3 import LayerNormTD3Policy

    cfg = _lagrangian_config()
    env = make_training_env(cfg)
    kw = {"policy_kwargs": {"hidden": (8,)}, "learning_starts": 10, "device": "cpu", "seed": 0}
    model = TD3Lagrangian(LayerNormTD3Policy, env, n_cost_critics=2, **kw)
    assert len(model.cost_critic.q_networks) == 2 and len(model.critic.q_networks) == 2
    model.set_logger(Logger(folder=None, output_formats=[]))
    _fill(model.replay_buffer, 32, outside=True)
    model.train(gradient_steps=4, batch_size=16)
    assert all(th.isfinite(p).all() for p in model.cost_critic.parameters())
    with pytest.raises(InvalidParameterError, match="needs replay_buffer_class=CostPrior"):
        TD3Lagrangian(LayerNormTD3Policy, env, replay_buffer_class=PrioritizedReplayBuffer,
                      **kw)
    with pytest.raises(InvalidParameterError, match=r"n_cost_critics must be an integer in "
                                                    r"\[1, 2\]; got 3"):
        TD3Lagrangian(LayerNormTD3Policy, env, n_cost_critics=3, **kw)
