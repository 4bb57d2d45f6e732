"""Training over seeds: parsing ``--seeds``, one run per seed, the same run as ``--seed``."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cisopt.errors import InvalidParameterError
from cisopt.validate import parse_seeds


@pytest.mark.parametrize("text, seeds", [
    ("0-4", (0, 1, 2, 3, 4)), ("3", (3,)), ("7,0,2", (0, 2, 7)), ("0-2, 9", (0, 1, 2, 9)),
    ("1-1", (1,)), (" 2 - 3 ", (2, 3)), ("0-2,1-3", (0, 1, 2, 3)),
])
def test_parse_seeds(text, seeds):
    assert parse_seeds("--seeds", text) == seeds


@pytest.mark.parametrize("text, match", [
    ("", "--seeds must be seeds like"), ("a-b", "--seeds must be seeds like"),
    ("-1", "--seeds must be seeds like"), ("4-0", "runs backwards; write it as 0-4"),
    ("1.5", "--seeds must be seeds like"), ("0,,1", "--seeds must be seeds like"),
    ("0-5000", "at most 1000 seeds"),
])
def test_parse_seeds_refuses(text, match):
    with pytest.raises(InvalidParameterError, match=match):
        parse_seeds("--seeds", text)


def test_parse_seeds_range():
    with pytest.raises(InvalidParameterError, match=r"in \[0, 9\]"):
        parse_seeds("seeds", "8-10", hi=9)


def _policy(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files if k != "header"}


def test_train_seeds_equals_single_runs(tmp_path):
    """Each seed's run is the run of that seed alone; the log counts safety by the truth."""
    from cisopt.agents import AgentConfig, seed_folder, train_agent, train_seeds

    cfg = AgentConfig(projector="bisection", steps=120, learning_starts=60, hidden=(16, 16),
                      region_penalty=1.0)
    res = train_seeds(cfg, [1, 0], tmp_path / "sweep", backend="serial")
    assert [r["seed"] for r in res] == [1, 0]
    for r in res:
        assert r["episodes"] == 2 and r["truly_unstable_steps"] == 0 and r["collapses"] == 0
        assert r["true_margin_min"] > 0
    train_agent(AgentConfig(**{**cfg.__dict__, "seed": 1}), tmp_path / "one")
    a = _policy(seed_folder(tmp_path / "sweep", 1) / "policy.npz")
    b = _policy(tmp_path / "one" / "policy.npz")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    c = _policy(seed_folder(tmp_path / "sweep", 0) / "policy.npz")
    assert not all(np.array_equal(a[k], c[k]) for k in a)
    with (seed_folder(tmp_path / "sweep", 0) / "training_log.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {"truly_unstable_steps", "collapses", "true_margin_min"} <= set(rows[0])


def test_unfiltered_training_counts_unstable_steps(tmp_path):
    """Without a filter, exploration leaves the stable set and the log says so."""
    from cisopt.agents import AgentConfig, train_seeds

    cfg = AgentConfig(projector="none", steps=200, learning_starts=200, hidden=(8,))
    (r,) = train_seeds(cfg, [0], tmp_path, backend="serial")
    assert r["truly_unstable_steps"] > 0 and r["true_margin_min"] < 0


def test_train_seeds_refuses_bad_seeds(tmp_path):
    from cisopt.agents import AgentConfig, train_seeds

    with pytest.raises(InvalidParameterError, match="seeds must not repeat"):
        train_seeds(AgentConfig(steps=10), [1, 1], tmp_path)
    with pytest.raises(InvalidParameterError, match="at least one seed"):
        train_seeds(AgentConfig(steps=10), [], tmp_path)


def test_cli_seeds(tmp_path, capsys):
    from cisopt.cli import main

    out = tmp_path / "runs"
    assert main(["train-agent", "--projector", "limits", "--steps", "60", "--seeds", "0,2",
                 "--backend", "serial", "--output", str(out)]) == 0
    text = capsys.readouterr()
    assert "| 0 | 1 |" in text.out and "| 2 | 1 |" in text.out
    assert sorted(p.name for p in out.iterdir()) == ["seed-0", "seed-2"]
    assert (out / "seed-2" / "policy.npz").is_file()
    assert main(["train-agent", "--seed", "1", "--seeds", "0-1", "--steps", "5",
                 "--output", str(tmp_path / "x")]) == 2
    assert "--seed and --seeds: give one" in capsys.readouterr().err
    assert main(["train-agent", "--seeds", "3-1", "--output", str(tmp_path / "y")]) == 2
    assert "--seeds: range '3-1' runs backwards" in capsys.readouterr().err


def test_shipped_seed_folders_are_what_they_say():
    """Each shipped seed folder holds the run of that seed, by the shipped recipe."""
    import json

    from cisopt.agents import (
        RECIPES,
        agents_dir,
        load_shipped_policy,
        seed_policies,
        shipped_seeds,
    )
    from cisopt.benchmark.controllers import CONTROLLERS

    assert {spec.recipe for spec in CONTROLLERS.values()} <= set(RECIPES)
    for name, projector, algorithm, least, system, scenario in (
            ("td3-limits", "limits", "td3", 5, "paper", "nominal"),
            ("safe-td3-bisection", "bisection", "td3", 5, "paper", "nominal"),
            ("safe-td3-nlp", "nlp", "td3", 5, "paper", "nominal"),
            ("safe-td3-qp", "qp", "td3", 5, "paper", "nominal"),
            ("safe-td3-robust", "bisection", "td3", 5, "paper", "uncertain-grid"),
            ("td3-limits-ug", "limits", "td3", 5, "paper", "uncertain-grid"),
            ("td3-lagrangian", "limits", "td3-lagrangian", 2, "paper", "nominal"),
            ("td3-lagrangian-pid", "limits", "td3-lagrangian", 5, "paper", "nominal"),
            ("safe-td3-lagrangian", "bisection", "td3-lagrangian", 5, "paper", "nominal"),
            ("td3-limits", "limits", "td3", 3, "pq-lcl", "nominal"),
            # the agents trained on the non-convex preset, one per projector (issue 17, item 6)
            ("safe-td3-bisection", "bisection", "td3", 3, "pq-lcl", "nominal"),
            ("safe-td3-nlp", "nlp", "td3", 3, "pq-lcl", "nominal"),
            ("safe-td3-qp", "qp", "td3", 3, "pq-lcl", "nominal"),
            # the fast recipe (issue 17, item 5), five seeds each
            ("td3-limits-fast", "limits", "td3", 5, "paper", "nominal"),
            ("safe-td3-bisection-fast", "bisection", "td3", 5, "paper", "nominal"),
            ("safe-td3-nlp-fast", "nlp", "td3", 5, "paper", "nominal"),
            ("safe-td3-qp-fast", "qp", "td3", 5, "paper", "nominal")):
        seeds = shipped_seeds(name, system)
        assert len(seeds) >= least and seeds == list(range(len(seeds))), (name, system)
        for k, path in seed_policies(agents_dir(system) / name):
            cfg = load_shipped_policy(name, system, seed=k).config
            assert (cfg["seed"], cfg["steps"], cfg["projector"]) == (k, 40_000, projector)
            assert (cfg["system"], cfg.get("scenario", "nominal")) == (system, scenario)
            assert cfg["region_penalty"] == 1.0
            assert cfg.get("algorithm", "td3") == algorithm, (name, k)
            # by its controller's recipe (a configuration older than the recipes: paper)
            recipe = RECIPES[CONTROLLERS[name].recipe]
            got = {"hidden": tuple(cfg["hidden"]), "batch_size": cfg.get("batch_size", 256),
                   "train_freq": cfg.get("train_freq", 1),
                   "learning_rate": cfg["learning_rate"]}
            assert got == {**recipe, "hidden": tuple(recipe["hidden"])}, (name, k)
            pid = name in ("td3-lagrangian-pid", "safe-td3-lagrangian")
            assert cfg.get("multiplier", "dual-ascent") == (
                "pid" if pid else "dual-ascent"), (name, k)
            manifest = json.loads((path.parent / "manifest.json").read_text())
            assert manifest["seed"] == k and manifest["torch_threads"] == 1
            with (path.parent / "training_log.csv").open() as fh:
                rows = list(csv.DictReader(fh))
            # the log holds whole episodes: one cut short by a collapse can leave the last,
            # unfinished one (< 50 steps) out
            assert 40_000 - 50 < sum(int(r["length"]) for r in rows) <= 40_000, (name, k)
            if projector in ("bisection", "nlp", "qp"):  # safe exploration: nothing truly
                # unstable executed while it learned
                assert all(int(r["truly_unstable_steps"]) == 0 for r in rows)
    with pytest.raises(InvalidParameterError, match="seed must be a shipped training seed"):
        load_shipped_policy("td3-limits", seed=99)
