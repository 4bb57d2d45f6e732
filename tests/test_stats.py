"""Seed-and-episode statistics: intervals that cover, tests that hold their level, IQM."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from cisopt.benchmark.stats import Bootstrap, Scores, cluster_differences, iqm

SPLIT = (np.arange(20)[None, :] % 5) == np.arange(5)[:, None]   # seed s plays episodes e % 5 == s
BLOCKS = np.arange(20) % 5
EPISODES = np.arange(20)  # 5-seed agents: their blocks are EPISODES % 5 == BLOCKS


def _agent(rng, mean, episodes, seed_sd=0.1, noise=0.05, split=True):
    v = mean + rng.normal(0, seed_sd, (5, 1)) + episodes + rng.normal(0, noise, (5, 20))
    return np.where(SPLIT, v, np.nan) if split else v


@pytest.mark.parametrize("split", [True, False])
def test_mean_interval_covers(split):
    """Simulated seeds and episodes: the 95 % interval of a mean holds the truth ~95 % of runs."""
    rng = np.random.default_rng(7)
    hits, n = 0, 100
    for t in range(n):
        ep = rng.normal(0, 0.2, (1, 20))
        bs = Bootstrap({"a": Scores(_agent(rng, 1.0, ep, split=split), "g")}, n=500, seed=t,
                       episodes=EPISODES if split else None)
        lo, hi = bs.interval("a")
        hits += lo <= 1.0 <= hi
    assert 0.84 <= hits / n <= 1.0


def test_difference_test_holds_its_level_and_has_power():
    """Paired t on the blocks: ~5 % false positives with equal means, power with a real gap."""
    rng = np.random.default_rng(3)
    false_pos, power, cover, n = 0, 0, 0, 150
    for t in range(n):
        ep = rng.normal(0, 0.2, (1, 20))
        a = _agent(rng, 1.0, ep)
        b = _agent(rng, 1.0, ep)
        c = _agent(rng, 1.4, ep)
        bs = Bootstrap({"a": Scores(a, "ga"), "b": Scores(b, "gb"), "c": Scores(c, "gc")},
                       n=50, seed=t, episodes=EPISODES)
        d = bs.difference("b", "a")
        false_pos += d["significant"]
        cover += d["ci_low"] <= 0.0 <= d["ci_high"]
        power += bs.difference("c", "a")["significant"]
    assert false_pos / n <= 0.10
    assert cover / n >= 0.90
    assert power / n >= 0.8


def test_difference_matches_scipy_paired_t():
    rng = np.random.default_rng(0)
    ep = rng.normal(0, 0.2, (1, 20))
    a, b = _agent(rng, 1.0, ep), _agent(rng, 1.1, ep)
    d = Bootstrap({"a": Scores(a, "ga"), "b": Scores(b, "gb")}, n=100, episodes=EPISODES)\
        .difference("b", "a")
    xa, xb = np.nanmean(a, axis=0), np.nanmean(b, axis=0)
    per_block = np.array([np.mean(xb[BLOCKS == k] - xa[BLOCKS == k]) for k in range(5)])
    assert d["p_value"] == pytest.approx(sps.ttest_1samp(per_block, 0.0).pvalue, rel=1e-12)
    half = sps.t.ppf(0.975, 4) * per_block.std(ddof=1) / math.sqrt(5)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((per_block.mean() - half,
                                                         per_block.mean() + half))
    assert d["difference"] == pytest.approx(np.nanmean(b) - np.nanmean(a))
    # the ratio's interval excludes 1 exactly when the difference's excludes 0
    assert (d["ratio_ci_low"] > 1 or d["ratio_ci_high"] < 1) == d["significant"]


def test_one_seed_pairs_by_episode():
    a = Scores(np.array([[1.0, 2.0, 3.0, 4.0]]))
    b = Scores(np.array([[1.5, 2.4, 3.6, 4.3]]))
    np.testing.assert_allclose(cluster_differences(b, a), [0.5, 0.4, 0.6, 0.3])


def test_crossed_clusters_are_seeds():
    a = Scores(np.array([[1.0, 2.0], [3.0, 5.0]]), "g")
    b = Scores(np.array([[0.0, 1.0]]))
    np.testing.assert_allclose(cluster_differences(a, b), [1.0, 3.5])


def test_iqm_is_scipy_trim_mean():
    x = np.array([[0.1, 5.0, 0.3, np.nan], [0.2, 0.25, 9.0, 0.4]])
    assert iqm(x) == pytest.approx(sps.trim_mean(x[np.isfinite(x)], 0.25))


def test_bootstrap_is_seeded_and_refuses_mismatch():
    s = Scores(np.arange(8.0).reshape(1, 8))
    a = Bootstrap({"a": s}, n=300, seed=5).interval("a")
    assert a == Bootstrap({"a": s}, n=300, seed=5).interval("a")
    assert a != Bootstrap({"a": s}, n=300, seed=6).interval("a")
    with pytest.raises(ValueError, match="same episodes"):
        Bootstrap({"a": s, "b": Scores(np.ones((1, 3)))})
    with pytest.raises(ValueError, match="played by one seed"):
        Bootstrap({"a": Scores(np.ones((2, 8)), "g")}, episodes=np.arange(8))
    with pytest.raises(ValueError, match="at least one played"):
        Scores(np.full((1, 3), np.nan))


def _split_agent(rng, mean, ep, seeds, seed_sd=0.1, noise=0.05):
    """An agent with ``seeds`` training runs; seed ``e % seeds`` plays episode ``e``."""
    own = (np.arange(20)[None, :] % seeds) == np.arange(seeds)[:, None]
    v = mean + rng.normal(0, seed_sd, (seeds, 1)) + ep + rng.normal(0, noise, (seeds, 20))
    return np.where(own, v, np.nan)


def test_mixed_seed_counts_hold_the_level():
    """Each pair's clusters hold whole seeds of both sides: 4 vs 2 seeds, 5 vs untrained."""
    rng = np.random.default_rng(11)
    fp_42, fp_5u, n = 0, 0, 200
    for t in range(n):
        ep = rng.normal(0, 0.2, (1, 20))
        a, b, c = (_split_agent(rng, 1.0, ep, 4), _split_agent(rng, 1.0, ep, 2),
                   _split_agent(rng, 1.0, ep, 5))
        u = 1.0 + ep + rng.normal(0, 0.05, (1, 20))  # not trained: episodes only
        bs = Bootstrap({"a": Scores(a, "ga"), "b": Scores(b, "gb"), "c": Scores(c, "gc"),
                        "u": Scores(u)}, n=20, seed=t, episodes=np.arange(20))
        d = bs.difference("a", "b")
        assert d["clusters"] == 2  # gcd(4, 2) blocks, each with whole seeds of both
        fp_42 += d["significant"]
        e = bs.difference("c", "u")
        assert e["clusters"] == 5
        fp_5u += e["significant"]
    # the untrained side has no seed spread: its truth is its mean, c's spread is in the blocks
    assert fp_42 / n <= 0.09 and fp_5u / n <= 0.09


def test_two_one_run_agents_pair_by_episode_whatever_else_runs():
    rng = np.random.default_rng(2)
    ep = rng.normal(0, 0.2, (1, 20))
    five = _split_agent(rng, 1.0, ep, 5)
    x = 1.0 + ep + rng.normal(0, 0.05, (1, 20))
    y = 1.1 + ep + rng.normal(0, 0.05, (1, 20))
    bs = Bootstrap({"five": Scores(five, "g5"), "x": Scores(x, "gx"), "y": Scores(y, "gy")},
                   n=20, episodes=np.arange(20))
    d = bs.difference("y", "x")
    assert d["clusters"] == 20 and d["significant"]
    assert "given x's one training run" in d["note"] and "given y's" in d["note"]
    assert d["p_value"] == pytest.approx(sps.ttest_1samp((y - x)[0], 0.0).pvalue, rel=1e-12)


def test_coprime_seed_counts_are_not_testable():
    rng = np.random.default_rng(4)
    ep = rng.normal(0, 0.2, (1, 20))
    bs = Bootstrap({"a": Scores(_split_agent(rng, 1.0, ep, 5), "ga"),
                    "b": Scores(_split_agent(rng, 1.0, ep, 4), "gb")}, n=20,
                   episodes=np.arange(20))
    d = bs.difference("a", "b")
    assert not d["significant"] and math.isnan(d["p_value"]) and d["clusters"] == 0
    assert d["note"].startswith("not testable")
    # crossed: 5 and 2 seeds cannot be paired seed by seed either
    a = Scores(np.ones((5, 4)) + np.arange(5)[:, None], "ga")
    b = Scores(np.ones((2, 4)), "gb")
    d = Bootstrap({"a": a, "b": b}, n=20).difference("a", "b")
    assert d["note"].startswith("not testable") and not d["significant"]
    with pytest.raises(ValueError, match="cannot be paired"):
        cluster_differences(a, b)


def test_two_seed_interval_covers():
    """S = 2 seeds: the t interval on the two blocks covers ~95 % (a bootstrap of 2: ~70 %)."""
    rng = np.random.default_rng(9)
    hits, n = 0, 300
    for t in range(n):
        ep = rng.normal(0, 0.2, (1, 20))
        bs = Bootstrap({"a": Scores(_split_agent(rng, 1.0, ep, 2, seed_sd=0.1), "g")}, n=10,
                       seed=t, episodes=np.arange(20))
        lo, hi = bs.interval("a")
        hits += lo <= 1.0 <= hi
    assert 0.88 <= hits / n <= 0.99


def test_fieller_ratio_interval_covers_away_from_one():
    """The ratio's interval allows for the uncertainty of the denominator (ratio 2, 5 seeds)."""
    rng = np.random.default_rng(5)
    hits, n = 0, 300
    for _ in range(n):
        ep = rng.normal(0, 0.05, (1, 20))
        a = _split_agent(rng, 1.0, ep, 5, seed_sd=0.15)
        b = _split_agent(rng, 0.5, ep, 5, seed_sd=0.15)
        d = Bootstrap({"a": Scores(a, "ga"), "b": Scores(b, "gb")}, n=10,
                      episodes=np.arange(20)).difference("a", "b")
        lo, hi = d["ratio_ci_low"], d["ratio_ci_high"]
        hits += (not math.isfinite(lo)) or lo <= 2.0 <= hi  # unbounded: covers
    assert hits / n >= 0.90
