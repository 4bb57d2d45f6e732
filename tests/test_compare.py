"""`cisopt compare`: the library function, its backends, its files, its CLI."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cisopt.benchmark import CONTROLLERS, CompareConfig, comparable_rows, compare
from cisopt.errors import InvalidParameterError

SMALL = {"controllers": ("no-ess", "droop", "droop+bisection"), "episodes": 2,
         "episode_steps": 6, "figures": False, "backend": "serial"}


@pytest.fixture(scope="module")
def small_result():
    return compare(CompareConfig(**SMALL))


def test_rows_are_tidy_and_complete(small_result):
    rows = small_result.rows
    for name in SMALL["controllers"]:
        for ep in range(2):
            rs = [r for r in rows if r["controller"] == name and r["episode"] == ep]
            assert [r["step"] for r in rs] == list(range(len(rs)))
            # an episode runs all its steps unless the PCC voltage collapsed
            assert len(rs) == 6 or (rs[-1]["collapse"] and not any(r["collapse"]
                                                                    for r in rs[:-1]))
    assert len([r for r in rows if r["controller"] == "no-ess"]) == 12
    assert {r["seed"] for r in rows} == {1000, 1001}


def test_no_ess_frequency_matches_the_swing_equation(small_result):
    """Independent check: the closed-form discretized swing equation with P = 0."""
    from cisopt.envs import ESSFrequencyEnv

    env = ESSFrequencyEnv(episode_steps=6)
    p = env.params
    h = env.limits.dt / p.n_sub
    a1 = 1.0 - h * p.D / (2.0 * p.H)
    for ep in range(2):
        env.reset(seed=1000 + ep)
        dp = env.scenario().dp
        df, expected = 0.0, []
        for t in range(6):
            for _ in range(p.n_sub):
                df = a1 * df + h / (2.0 * p.H) * dp[t] / p.s_base
            expected.append(df * p.f0)
        got = [r["df"] for r in small_result.rows
               if r["controller"] == "no-ess" and r["episode"] == ep]
        assert np.allclose(got, expected, rtol=1e-12, atol=1e-15)


def test_summary_figures_follow_from_the_rows(small_result):
    s = small_result.summary_row("droop+bisection")
    rows = [r for r in small_result.rows if r["controller"] == "droop+bisection"]
    per_ep = [max(abs(r["df"]) for r in rows if r["episode"] == k) for k in range(2)]
    assert s["max_abs_df_hz"] == pytest.approx(np.mean(per_ep))
    assert s["steps_outside_s_tau"] == 0  # the filter keeps every executed point in S_tau
    assert s["steps_truly_unstable"] == 0
    assert small_result.summary_row("no-ess")["projections"] == 0
    assert math.isnan(s["gap_to_mpc_hz"])  # no MPC in this run
    assert "| droop+bisection | bisection |" in small_result.table()


def test_joblib_backend_equals_serial_row_for_row(small_result):
    res = compare(CompareConfig(**{**SMALL, "backend": "joblib", "n_jobs": 2}))
    assert comparable_rows(res.rows) == comparable_rows(small_result.rows)


def test_ray_backend_equals_serial_row_for_row(small_result):
    ray = pytest.importorskip("ray", reason="Ray is the [ray] extra")
    from cisopt.parallel import init_ray

    init_ray(num_cpus=2)
    try:
        res = compare(CompareConfig(**{**SMALL, "backend": "ray"}))
    finally:
        ray.shutdown()
    assert comparable_rows(res.rows) == comparable_rows(small_result.rows)


def test_agents_and_mpc_run_and_the_filters_hold():
    cfg = CompareConfig(controllers=("td3-limits", "safe-td3-bisection", "mpc"), episodes=1,
                        episode_steps=8, figures=False, backend="serial")
    res = compare(cfg)
    for name in ("safe-td3-bisection",):
        assert res.summary_row(name)["steps_outside_s_tau"] == 0
        assert res.summary_row(name)["steps_truly_unstable"] == 0
    assert res.controller_status["mpc"] == ["Solve_Succeeded"]
    # the MPC is the bound: nobody does better on the same episode
    mpc = res.summary_row("mpc")["max_abs_df_hz"]
    assert all(s["max_abs_df_hz"] >= mpc - 1e-6 for s in res.summary)
    assert res.summary_row("mpc")["gap_to_mpc_hz"] == 0.0
    assert set(res.manifest["agents"]) == {"td3-limits", "safe-td3-bisection"}


@pytest.mark.parametrize("bad, match", [
    ({"controllers": ("no-ess", "dropo")}, "did you mean 'droop'"),
    ({"controllers": ()}, "at least one"),
    ({"episodes": 0}, r"episodes must be an integer in \[1, 10000\]"),
    ({"episode_steps": 2.5}, "episode_steps"),
    ({"seed": -1}, "seed"),
    ({"backend": "dask"}, "backend must be one of serial, joblib, ray"),
    ({"droop_gain": float("nan")}, "droop_gain"),
    ({"agents": {"safe-td3-foo": "x.npz"}}, "unknown agent"),
])
def test_bad_config_names_the_field(bad, match):
    with pytest.raises(InvalidParameterError, match=match):
        CompareConfig(**bad)


def test_toml_config(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[compare]\ncontrollers = ["no-ess"]\nepisodes = 3\n')
    cfg = CompareConfig.from_toml(p)
    assert cfg.controllers == ("no-ess",) and cfg.episodes == 3
    p.write_text("[compare]\nepisode = 3\n")
    with pytest.raises(InvalidParameterError, match="unknown key 'episode'.*episodes"):
        CompareConfig.from_toml(p)


def test_missing_agent_file_fails_before_running(tmp_path):
    cfg = CompareConfig(controllers=("safe-td3-bisection",), episodes=1, episode_steps=2,
                        agents={"safe-td3-bisection": str(tmp_path / "nope.npz")})
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        compare(cfg)


def test_a_policy_that_does_not_fit_is_refused(tmp_path):
    from cisopt.agents import AgentConfig, build_agent, make_training_env, save_policy

    cfg = AgentConfig(projector="bisection", steps=10, learning_starts=5, hidden=(8,),
                      p_only=True)
    m = build_agent(cfg, make_training_env(cfg))
    path = save_policy(m, tmp_path / "p.npz", projector="bisection")
    with pytest.raises(InvalidParameterError, match="6 -> 2"):
        compare(CompareConfig(controllers=("safe-td3-bisection",), episodes=1, episode_steps=2,
                              agents={"safe-td3-bisection": str(path)}))


def test_every_controller_is_buildable():
    from cisopt.agents import shipped_agents

    for name, spec in CONTROLLERS.items():
        if spec.agent:
            assert spec.agent in shipped_agents(), name


def test_cli_writes_results_summary_manifest_and_figures(tmp_path):
    from cisopt.cli import main

    out = tmp_path / "out"
    rc = main(["compare", "--quick", "--controllers", "no-ess", "droop+bisection",
               "safe-td3-bisection", "--episodes", "1", "--output", str(out)])
    assert rc == 0
    for f in ("results.csv", "summary.csv", "summary.json", "manifest.json",
              "fig09_frequency.png", "fig10_within_step.png", "fig11_power_soc_currents.png",
              "fig07_roc_pr.png", "fig08_training_curves.png", "fig12_time_domain.png"):
        assert (out / f).is_file(), f
    man = json.loads((out / "manifest.json").read_text())
    for key in ("command", "config", "seed", "seeds", "versions", "git_revision", "machine"):
        assert key in man
    assert man["config"]["episode_steps"] == 10
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * 10
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert [s["controller"] for s in summary] == ["no-ess", "droop+bisection",
                                                  "safe-td3-bisection"]


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from cisopt.cli import main

    p = tmp_path / "c.toml"
    p.write_text("[compare]\nepisodes = -4\n")
    assert main(["compare", "--config", str(p), "--output", str(tmp_path / "o")]) == 2
    assert "episodes must be an integer" in capsys.readouterr().err


def test_scan_on_every_backend_equals_serial():
    from cisopt.model.scan import get_grid, run_scan

    grid = get_grid("paper-text").with_axes(vd="120:180:30", id="0:20:10", iq="-20:20:20",
                                            fp="1:100:33")
    ref = run_scan(grid, chunk=5)
    big = run_scan(grid, chunk=2000)  # the chunk size does not change the result
    other = [run_scan(grid, chunk=5, backend="joblib", n_jobs=2)]
    ray = pytest.importorskip("ray", reason="Ray is the [ray] extra")
    from cisopt.parallel import init_ray

    init_ray(num_cpus=2)
    try:
        other.append(run_scan(grid, chunk=5, backend="ray"))
    finally:
        ray.shutdown()
    for res in [big, *other]:
        assert np.array_equal(res.Z, ref.Z)
        assert np.array_equal(res.stable_eigen, ref.stable_eigen)
        assert np.array_equal(res.stable_gnc, ref.stable_gnc)
        assert np.array_equal(res.margin_gnc, ref.margin_gnc)
