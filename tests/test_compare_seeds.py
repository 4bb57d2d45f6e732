"""compare over training seeds: the split and crossed designs, agent@filter, the differences."""

from __future__ import annotations

import shutil

import pytest

from cisopt.agents import shipped_seeds
from cisopt.benchmark import CompareConfig, comparable_rows, compare, policy_path, run_cell
from cisopt.errors import InvalidParameterError

SMALL = {"episodes": 4, "episode_steps": 6, "figures": False, "backend": "serial"}


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory):
    """An agent folder with two 'seeds': two different shipped policies."""
    root = tmp_path_factory.mktemp("agent")
    for k, name in ((0, "safe-td3-bisection"), (3, "td3-limits")):
        (root / f"seed-{k}").mkdir()
        shutil.copy(policy_path(name, {}), root / f"seed-{k}" / "policy.npz")
    return root


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("controller", "train_seed")}
            for r in comparable_rows(rows)]


def test_split_design_deals_episodes_to_seeds(two_seeds):
    cfg = CompareConfig(controllers=("safe-td3-qp",), agents={"safe-td3-qp": str(two_seeds)},
                        **SMALL)
    res = compare(cfg)
    seeds = {r["episode"]: r["train_seed"] for r in res.rows}
    assert seeds == {0: 0, 1: 3, 2: 0, 3: 3}
    # episode 1 is exactly that seed's policy run alone
    alone = run_cell(cfg.to_dict(), "safe-td3-qp", 1, 3, str(two_seeds / "seed-3" / "policy.npz"))
    assert _strip(alone["rows"]) == _strip([r for r in res.rows if r["episode"] == 1])
    s = res.summary_row("safe-td3-qp")
    assert (s["train_seeds"], s["episodes"], s["cells"]) == (2, 4, 4)
    assert set(res.manifest["agents"]["safe-td3-qp"]["sha256_by_seed"]) == {"0", "3"}


def test_crossed_design_and_agent_seeds(two_seeds):
    base = {"controllers": ("safe-td3-qp",), "agents": {"safe-td3-qp": str(two_seeds)}, **SMALL}
    res = compare(CompareConfig(seed_design="crossed", **base))
    s = res.summary_row("safe-td3-qp")
    assert (s["train_seeds"], s["episodes"], s["cells"]) == (2, 4, 8)
    one = compare(CompareConfig(agent_seeds=(3,), **base))
    assert {r["train_seed"] for r in one.rows} == {3}
    crossed3 = [r for r in res.rows if r["train_seed"] == 3]
    assert _strip(crossed3) == _strip(one.rows)
    with pytest.raises(InvalidParameterError, match=r"agent_seeds: safe-td3-qp has training "
                                                    r"seeds \[0, 3\]"):
        compare(CompareConfig(agent_seeds=(1,), **base))


def test_agent_behind_another_filter_is_the_named_controller():
    """safe-td3-bisection@oracle is what safe-td3-oracle runs (the same agent, the oracle)."""
    res = compare(CompareConfig(controllers=("safe-td3-oracle", "safe-td3-bisection@oracle"),
                                **{**SMALL, "episodes": 2}))
    a = [r for r in res.rows if r["controller"] == "safe-td3-oracle"]
    b = [r for r in res.rows if r["controller"] == "safe-td3-bisection@oracle"]
    assert _strip(a) == _strip(b)
    assert res.summary_row("safe-td3-bisection@oracle")["filter"] == "oracle"
    with pytest.raises(InvalidParameterError, match="unknown filter 'orcale'"):
        CompareConfig(controllers=("safe-td3-qp@orcale",))
    with pytest.raises(InvalidParameterError, match="unknown controller"):
        CompareConfig(controllers=("safe-td3-nope@qp",))


def test_differences_name_the_cost_of_safety():
    res = compare(CompareConfig(controllers=("td3-limits", "safe-td3-bisection", "droop"),
                                **SMALL))
    kinds = {(d["kind"], d["a"], d["b"]) for d in res.differences}
    assert ("cost of safety", "safe-td3-bisection", "td3-limits") in kinds
    assert ("vs reference", "droop", "safe-td3-bisection") in kinds
    d = next(d for d in res.differences if d["kind"] == "cost of safety")
    lim, safe = res.summary_row("td3-limits"), res.summary_row("safe-td3-bisection")
    assert d["ratio"] == pytest.approx(safe["max_abs_df_hz"] / lim["max_abs_df_hz"])
    seeds = max(len(shipped_seeds(a)) for a in ("td3-limits", "safe-td3-bisection"))
    # one seed each: paired by episode; else one cluster per block of the split design
    assert d["clusters"] == (4 if seeds == 1 else min(seeds, 4))
    for s in (lim, safe):
        assert s["max_abs_df_hz_ci_low"] <= s["max_abs_df_hz"] <= s["max_abs_df_hz_ci_high"]
    assert "Differences in max |df|" in res.table()


def test_a_retrained_recipe_is_paired_with_its_own_baseline(two_seeds):
    """A fast-recipe agent: tested against the agent it re-trains, its cost of safety
    against the limits-only agent of its own recipe (never across recipes)."""
    fast = {"td3-limits-fast": str(two_seeds), "safe-td3-bisection-fast": str(two_seeds)}
    names = ("td3-limits", "td3-limits-fast", "safe-td3-bisection", "safe-td3-bisection-fast")
    res = compare(CompareConfig(controllers=names, agents=fast, **{**SMALL, "episodes": 2}))
    kinds = {(d["kind"], d["a"], d["b"]) for d in res.differences}
    assert {("recipe", "td3-limits-fast", "td3-limits"),
            ("recipe", "safe-td3-bisection-fast", "safe-td3-bisection"),
            ("cost of safety", "safe-td3-bisection", "td3-limits"),
            ("cost of safety", "safe-td3-bisection-fast", "td3-limits-fast")} <= kinds
    assert ("cost of safety", "safe-td3-bisection-fast", "td3-limits") not in kinds
    # without its own recipe's limits-only agent, a fast agent has no cost of safety
    res = compare(CompareConfig(controllers=names[::2] + names[3:], agents=fast,
                                **{**SMALL, "episodes": 2}))
    safety = {d["a"] for d in res.differences if d["kind"] == "cost of safety"}
    assert safety == {"safe-td3-bisection"}
