"""`cisopt compare-projectors`: every projector on the same raw actions at the same states."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from cisopt.benchmark import DEFAULT_PROJECTORS, CompareConfig, counterfactual, run_cell
from cisopt.benchmark.counterfactual import CF_COLUMNS, pairwise_disagreement
from cisopt.errors import InvalidParameterError
from cisopt.model import OperatingLimits, eigen_stability, operating_point, system_params

STEPS = 6
INPUTS = ("a_raw_p", "a_raw_q", "p_raw", "q_raw", "vd", "soc", "p_meas", "q_meas", "lg_true",
          "rg_true", "vg")


@pytest.fixture(scope="module")
def agent_run():
    """The default reference (Safe-TD3 behind bisection), every default projector."""
    return counterfactual(episodes=2, episode_steps=STEPS, backend="serial")


@pytest.fixture(scope="module")
def droop_run():
    """The droop behind bisection: raw actions far outside S_tau, so the projectors move."""
    return counterfactual("droop+bisection", ("bisection", "qp", "oracle", "none"),
                          episodes=1, seed=1001, episode_steps=8, backend="serial")


def _by_step(rows):
    out = {}
    for r in rows:
        out.setdefault((r["episode"], r["step"]), {})[r["projector"]] = r
    return out


@pytest.mark.parametrize("run", ["agent_run", "droop_run"])
def test_every_projector_sees_the_same_raw_action_at_the_same_state(run, request):
    res = request.getfixturevalue(run)
    names = res.config["projectors"]
    rollout = {(r["episode"], r["step"]): r for r in res.rollout}
    steps = _by_step(res.rows)
    assert set(steps) == set(rollout)
    for key, by in steps.items():
        assert list(by) == names  # every projector at every step, in order
        first = by[names[0]]
        for name in names[1:]:
            assert tuple(by[name][c] for c in INPUTS) == tuple(first[c] for c in INPUTS), \
                (key, name)
        # ... and those are what the reference's own filter was given
        assert (first["p_raw"], first["q_raw"]) == (rollout[key]["p_raw"], rollout[key]["q_raw"])
    assert all(set(r) == set(CF_COLUMNS) for r in res.rows)


@pytest.mark.parametrize("run", ["agent_run", "droop_run"])
def test_the_reference_projector_reproduces_what_the_rollout_executed(run, request):
    res = request.getfixturevalue(run)
    own = [r for r in res.rows if r["projector"] == "bisection"]
    assert own
    for r in own:
        assert abs(r["p"] - r["rollout_p"]) <= 1e-9 and abs(r["q"] - r["rollout_q"]) <= 1e-9
    assert res.summary[0]["rollout_max_dev_w"] <= 1e-9
    assert all(math.isnan(s["rollout_max_dev_w"]) for s in res.summary[1:])


def test_the_rollout_is_the_episode_compare_runs(agent_run):
    """Independent check: the same seeds give run_cell's executed actions and frequency."""
    cfg = CompareConfig(controllers=("safe-td3-bisection",), episodes=2, episode_steps=STEPS,
                        figures=False).to_dict()
    for ep in range(2):
        want = run_cell(cfg, "safe-td3-bisection", ep)["rows"]
        got = [r for r in agent_run.rollout if r["episode"] == ep]
        assert [(r["seed"], r["step"]) for r in got] == [(w["seed"], w["step"]) for w in want]
        for g, w in zip(got, want, strict=True):
            assert (g["p"], g["q"], g["df"]) == (w["p"], w["q"], w["df"])
            assert (g["p_raw"], g["q_raw"]) == (w["p_raw"], w["q_raw"])


def test_the_counterfactual_filters_do_not_change_the_rollout(droop_run):
    alone = counterfactual("droop+bisection", ("none",), episodes=1, seed=1001,
                           episode_steps=8, backend="serial")
    key = ("step", "p_raw", "q_raw", "p", "q", "df", "true_margin")
    assert [tuple(r[k] for k in key) for r in alone.rollout] == \
        [tuple(r[k] for k in key) for r in droop_run.rollout]


@pytest.mark.parametrize("run", ["agent_run", "droop_run"])
def test_none_returns_the_raw_action_clipped_to_the_box(run, request):
    lim = OperatingLimits()
    rows = [r for r in request.getfixturevalue(run).rows if r["projector"] == "none"]
    assert rows
    for r in rows:
        if not lim.v_min <= r["vd"] <= lim.v_max:  # no admissible action at all (eq. 10)
            assert (r["p_proj"], r["q_proj"], r["proj_status"]) == (0.0, 0.0, "infeasible")
            continue
        p = min(max(r["p_raw"], -lim.p_max), lim.p_max)
        q = min(max(r["q_raw"], -lim.q_max), lim.q_max)
        assert (r["p_proj"], r["q_proj"]) == (p, q)
        assert r["proj_status"] == ("unchanged" if (p, q) == (r["p_raw"], r["q_raw"])
                                    else "projected")


@pytest.mark.parametrize("run", ["agent_run", "droop_run"])
def test_the_oracle_executes_only_truly_stable_points(run, request):
    """Checked again here by the eigenvalues of the executed point under the true grid."""
    params = system_params("paper")
    rows = [r for r in request.getfixturevalue(run).rows if r["projector"] == "oracle"]
    assert rows
    for r in rows:
        assert r["truly_stable"] and r["true_margin"] > 0 and not r["collapse"]
        # nominal scenario: the step's true grid is the nominal one
        assert (r["lg_true"], r["rg_true"]) == (params.Lg, params.Rg)
        op = operating_point(r["vd_after"], r["p"], r["q"])
        truth = eigen_stability(op[None], params)
        assert bool(truth.stable[0])
        assert math.isclose(float(truth.margin[0]), r["true_margin"], rel_tol=1e-9)


def test_the_projectors_move_the_droop_and_land_in_s_tau(droop_run):
    rows = droop_run.rows
    moved = {n: sum(r["proj_moved"] for r in rows if r["projector"] == n)
             for n in ("bisection", "qp", "oracle")}
    assert all(v > 0 for v in moved.values()), moved
    for r in rows:
        if r["projector"] in ("bisection", "qp") and r["proj_status"] in ("unchanged",
                                                                          "projected"):
            assert r["proj_in_s"], r
        if r["proj_moved"]:
            assert r["proj_distance"] > 0
    s = {x["projector"]: x for x in droop_run.summary}
    assert s["none"]["projector_moved"] == 0 and math.isnan(s["none"]["not_nearest"])
    assert 0.0 <= s["bisection"]["not_nearest"] <= 1.0
    assert s["bisection"]["not_nearest_steps"] > 0


def test_disagreement_with_itself_is_zero_and_symmetric(droop_run):
    rows = droop_run.rows
    self_ = pairwise_disagreement(rows, "qp", "qp")
    for k in ("proj_median_a", "proj_p95_a", "proj_max_a", "proj_share_above_tol",
              "exec_median_a", "exec_p95_a", "exec_max_a", "exec_share_above_tol"):
        assert self_[k] == 0.0
    ab = pairwise_disagreement(rows, "bisection", "none", tol=0.01)
    ba = pairwise_disagreement(rows, "none", "bisection", tol=0.01)
    assert {k: v for k, v in ab.items() if k not in ("a", "b")} == \
        {k: v for k, v in ba.items() if k not in ("a", "b")}
    # by hand: the projectors' own outputs, A at the measured vd
    d = [math.hypot(by["bisection"]["p_proj"] - by["none"]["p_proj"],
                    by["bisection"]["q_proj"] - by["none"]["q_proj"]) / by["none"]["vd"]
         for by in _by_step(rows).values()]
    assert ab["steps"] == len(d) == 8
    assert ab["proj_max_a"] == pytest.approx(max(d), rel=1e-12)
    assert ab["proj_share_above_tol"] == pytest.approx(np.mean(np.array(d) > 0.01))
    assert ab["proj_max_a"] > 0.01  # the droop leaves S_tau: bisection moves, none does not
    pairs = {(x["a"], x["b"]) for x in droop_run.disagreement}
    assert len(pairs) == 6 and ("bisection", "none") in pairs


def test_tables_and_summary_follow_from_the_rows(agent_run):
    assert [s["projector"] for s in agent_run.summary] == list(DEFAULT_PROJECTORS)
    for s in agent_run.summary:
        rs = [r for r in agent_run.rows if r["projector"] == s["projector"]]
        assert s["steps"] == len(rs) == 2 * STEPS
        assert s["truly_unstable"] == sum(not r["truly_stable"] for r in rs)
        assert s["true_margin_min"] == min(r["true_margin"] for r in rs)
    text = agent_run.table()
    assert text.count("\n| ") >= len(DEFAULT_PROJECTORS) + 15
    assert "| bisection vs nlp |" in text and "not nearest vs oracle" in text


def test_bad_projector_lists_are_refused_by_name():
    with pytest.raises(InvalidParameterError, match="projectors must be one of"):
        counterfactual(projectors=("bisection", "bogus"), episodes=1, episode_steps=1)
    with pytest.raises(InvalidParameterError, match="'qp' twice"):
        counterfactual(projectors=("qp", "qp"), episodes=1, episode_steps=1)
    with pytest.raises(InvalidParameterError, match="controllers must be one of"):
        counterfactual("nobody", episodes=1, episode_steps=1)


def test_cli_quick_writes_tables_files_and_manifest(tmp_path, capsys):
    from cisopt.cli import main

    out = tmp_path / "cf"
    assert main(["compare-projectors", "--quick", "--episodes", "1", "--projectors",
                 "bisection,none", "--backend", "serial", "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| bisection |" in printed and "| bisection vs none |" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "compare-projectors"
    assert manifest["config"]["reference"] == "safe-td3-bisection"
    assert manifest["config"]["projectors"] == ["bisection", "none"]
    assert manifest["seeds"] == [1000] and manifest["git_revision"]
    assert set(manifest["files"]) == {"results.csv", "rollout.csv", "summary.csv",
                                      "disagreement.csv", "summary.json"}
    for name in manifest["files"]:
        assert (out / name).is_file()
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 10 and list(rows[0]) == list(CF_COLUMNS)
    summary = json.loads((out / "summary.json").read_text())
    assert [s["projector"] for s in summary["summary"]] == ["bisection", "none"]


def test_cli_refuses_an_unknown_projector(tmp_path, capsys):
    from cisopt.cli import main

    assert main(["compare-projectors", "--projectors", "bisection,bogus", "--quick",
                 "--output", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--projectors must be one of" in err and "bogus" in err
