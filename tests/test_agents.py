"""Safe-TD3 pieces: prioritized replay, executed-action storage, checkpoints, seeds."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from cisopt.agents import AgentConfig, SafeTD3, SumTree, build_agent, make_training_env
from cisopt.agents.per import PrioritizedReplayBuffer
from cisopt.agents.safe_td3 import DecayingGaussianNoise
from cisopt.errors import InvalidParameterError


def test_sum_tree_matches_brute_force():
    rng = np.random.default_rng(0)
    for cap in (1, 5, 64, 1000):
        t = SumTree(cap)
        p = rng.random(cap) * 3
        t.update(np.arange(cap), p)
        p[rng.integers(0, cap, 3)] = 0.0
        t.update(np.arange(cap), p)
        assert np.isclose(t.total, p.sum())
        prefix = rng.uniform(0, p.sum(), 500)
        brute = np.searchsorted(np.cumsum(p), prefix, side="right")
        assert np.array_equal(t.find(prefix), np.minimum(brute, cap - 1))
        # a repeated index (the last value counts, as numpy assigns) and an empty update
        t.update(np.array([0, 0]), np.array([9.0, 1.0]))
        t.update(np.array([], dtype=np.int64), np.array([]))
        assert np.isclose(t.total, p[1:].sum() + 1.0)


def _buffer(n=50, alpha=0.7):
    obs = spaces.Box(-1, 1, (2,), dtype=np.float32)
    act = spaces.Box(-1, 1, (1,), dtype=np.float32)
    buf = PrioritizedReplayBuffer(100, obs, act, device="cpu", alpha=alpha, beta0=0.5,
                                  beta_steps=10)
    for k in range(n):
        buf.add(np.zeros(2), np.zeros(2), np.array([k / n]), np.array([0.0]),
                np.array([False]), [{}])
    return buf


def test_per_sampling_matches_a_brute_force_sampler():
    buf = _buffer()
    rng = np.random.default_rng(1)
    td = rng.random(50) * 5
    buf.update_priorities(np.arange(50), td)
    expected = (np.abs(td) + buf.eps) ** buf.alpha
    expected /= expected.sum()
    counts = np.zeros(50)
    for _ in range(4000):
        counts += np.bincount(buf.sample_indices(64, rng), minlength=50)
    freq = counts / counts.sum()
    # brute-force sampler with the same probabilities, for the tolerance
    brute = np.bincount(rng.choice(50, size=int(counts.sum()), p=expected), minlength=50)
    tol = 4 * np.abs(brute / brute.sum() - expected).max() + 1e-3
    assert np.abs(freq - expected).max() < tol


def test_importance_weights_formula():
    buf = _buffer()
    td = np.linspace(0.1, 2.0, 50)
    buf.update_priorities(np.arange(50), td)
    buf.n_sampled = 5  # beta halfway from 0.5 to 1
    assert np.isclose(buf.beta, 0.75)
    p = (td + buf.eps) ** buf.alpha
    P = p / p.sum()
    w = (50 * P) ** -0.75
    idx = np.array([0, 10, 49])
    assert np.allclose(buf.importance_weights(idx), w[idx] / w.max())
    batch = buf.sample(8)
    assert batch.weights.shape == (8, 1) and float(batch.weights.max()) <= 1.0 + 1e-6


def test_new_transitions_get_the_largest_priority():
    buf = _buffer(n=10)
    buf.update_priorities(np.arange(10), np.full(10, 3.0))
    buf.add(np.zeros(2), np.zeros(2), np.array([0.0]), np.array([0.0]), np.array([False]), [{}])
    leaves = buf.tree.leaves()
    assert np.isclose(leaves[10], leaves[:10].max())


def test_noise_decays_from_paper_value():
    n = DecayingGaussianNoise(2, sigma0=0.9, sigma_min=0.1, decay_steps=10, seed=0)
    assert n.sigma == 0.9
    for _ in range(10):
        n()
    assert np.isclose(n.sigma, 0.1)


class _Record(BaseCallback):
    def __init__(self):
        super().__init__()
        self.applied, self.raw = [], []

    def _on_step(self):
        info = self.locals["infos"][0]
        self.applied.append(info["action_applied"])
        self.raw.append(self.locals["buffer_actions"][0].copy())
        return True


def test_buffer_stores_the_executed_action():
    cfg = AgentConfig(projector="bisection", steps=120, learning_starts=200, hidden=(32, 32),
                      seed=3)
    env = make_training_env(cfg)
    model = build_agent(cfg, env)
    rec = _Record()
    model.learn(total_timesteps=120, callback=rec)
    n = len(rec.applied)
    stored = model.replay_buffer.actions[:n, 0]
    applied = np.asarray(rec.applied)
    raw = np.asarray(rec.raw)
    assert np.allclose(stored, applied, atol=1e-6)
    assert np.abs(raw - applied).max() > 1e-3  # the filter did change some actions


def test_train_save_load_and_seed(tmp_path):
    cfg = AgentConfig(projector="qp", steps=260, learning_starts=60, hidden=(32, 32), seed=5)

    def run():
        env = make_training_env(cfg)
        m = build_agent(cfg, env)
        m.learn(total_timesteps=cfg.steps)
        return m

    a, b = run(), run()
    pa = [p.detach().numpy() for p in a.actor.parameters()]
    pb = [p.detach().numpy() for p in b.actor.parameters()]
    assert all(np.array_equal(x, y) for x, y in zip(pa, pb, strict=True))
    a.save(tmp_path / "m.zip")
    c = SafeTD3.load(tmp_path / "m.zip", device="cpu")
    obs = np.zeros((4, 6), dtype=np.float32)
    assert np.allclose(a.predict(obs, deterministic=True)[0], c.predict(obs, deterministic=True)[0])
    assert isinstance(c.actor.mu[1], th.nn.LayerNorm)


def test_exported_policy_matches_sb3_predict(tmp_path):
    from cisopt.agents import load_policy, save_policy
    from cisopt.baselines import AgentController

    cfg = AgentConfig(projector="bisection", steps=150, learning_starts=50, hidden=(24, 16),
                      seed=2)
    env = make_training_env(cfg)
    m = build_agent(cfg, env)
    m.learn(total_timesteps=cfg.steps)
    path = save_policy(m, tmp_path / "policy.npz", projector="bisection")
    pol = load_policy(path)
    obs = np.random.default_rng(0).uniform(-2, 2, (50, 6)).astype(np.float32)
    expected = m.predict(obs, deterministic=True)[0]
    assert np.allclose(pol(obs), expected, atol=1e-5)
    assert pol.projector == "bisection"
    ctrl = AgentController(path)
    assert np.allclose(ctrl.act(obs[0]), expected[0], atol=1e-5)
    # a tampered file is refused
    with np.load(path) as z:
        arrays = dict(z)
    arrays["W0"] = arrays["W0"] + 1.0
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="SHA-256"):
        load_policy(tmp_path / "bad.npz")


def test_shipped_agents_load_and_act():
    from cisopt.agents import load_shipped_policy, shipped_agents

    names = shipped_agents()
    assert {"td3-limits", "safe-td3-bisection"} <= set(names)
    for name in names:
        pol = load_shipped_policy(name)
        a = pol(np.zeros(6, dtype=np.float32))
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    with pytest.raises(ValueError, match="no shipped agent"):
        load_shipped_policy("safe-td3-bisectoin")


def test_recipes_are_table_two_and_the_fast_one():
    from cisopt.agents import RECIPES

    # the paper's Table II and its 400-300 networks are the defaults
    assert AgentConfig.from_recipe("paper") == AgentConfig()
    paper = AgentConfig()
    assert (paper.hidden, paper.batch_size, paper.train_freq, paper.learning_rate) == (
        (400, 300), 256, 1, 1e-4)
    fast = AgentConfig.from_recipe("FAST", steps=40_000, batch_size=64)
    assert (fast.hidden, fast.batch_size, fast.train_freq, fast.learning_rate) == (
        (256, 256), 64, 2, 3e-4)  # a field given overrides the recipe
    assert set(RECIPES) == {"paper", "fast"}
    with pytest.raises(InvalidParameterError, match=r"recipe must be one of paper, fast"):
        AgentConfig.from_recipe("quick")


@pytest.mark.parametrize("train_freq, batch", [(1, 16), (2, 8), (3, 12)])
def test_train_freq_and_batch_size_reach_the_updates(train_freq, batch):
    cfg = AgentConfig(projector="limits", steps=120, learning_starts=20, hidden=(8, 8),
                      train_freq=train_freq, batch_size=batch, seed=1)
    model = build_agent(cfg, make_training_env(cfg))
    sizes = []
    sample = model.replay_buffer.sample

    def record(n, env=None):
        sizes.append(n)
        return sample(n, env=env)

    model.replay_buffer.sample = record
    model.learn(total_timesteps=cfg.steps)
    # SB3 trains after each rollout of train_freq steps once past learning_starts:
    # rollouts end at train_freq, 2 train_freq, ...; those beyond step 20 train once
    expected = sum(1 for end in range(train_freq, 121, train_freq) if end > 20)
    assert sizes == [batch] * expected
    assert model._n_updates == expected
    # the importance-sampling exponent anneals over the batches training samples
    assert model.replay_buffer.beta_steps == 120 // train_freq
