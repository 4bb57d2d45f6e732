"""Filters under an uncertain grid: the information boundary, grid beliefs, adaptive regions.

Independent numbers: the folded adaptive region against the 4-input network
evaluated by hand, the robust labels against per-grid eigenvalues, the
guard's networks against the circuit of each believed grid.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from cisopt.baselines import Droop
from cisopt.envs import (
    ESSFrequencyEnv,
    EstimatedBelief,
    InformedBelief,
    NominalBelief,
    RangeBelief,
    SafetyFilter,
    make_filter,
)
from cisopt.errors import CisoptError, InvalidParameterError
from cisopt.model import GridFollowingVSC, GridSet, VSCParams, grid_thevenin
from cisopt.region import (
    DNN2Config,
    GridAdaptiveRegion,
    RegionFileError,
    RegionTrainConfig,
    StabilityRegion,
    load_region,
    train_adaptive_region,
    train_region,
)

TINY = dict(train_dnn1=False, n_uniform=3000, n_boundary_seeds=3000, n_calibration=1000,
            n_calibration_boundary_seeds=1000, n_evaluation=1000, falsify_points=1000,
            dnn2=DNN2Config(hidden=(16, 16), epochs=4))


@pytest.fixture(scope="module")
def adaptive() -> GridAdaptiveRegion:
    return train_adaptive_region(RegionTrainConfig(grid_uncertainty="adaptive", n_lg=3, **TINY))


@pytest.fixture(scope="module")
def robust() -> StabilityRegion:
    return train_region(RegionTrainConfig(grid_uncertainty="robust", n_lg=3, **TINY))


# ------------------------------------------------------------ adaptive region
def _logit4(a: GridAdaptiveRegion, ops: np.ndarray, lg: float) -> np.ndarray:
    """The 4-input network by hand: standardize, tanh layers, one logit."""
    x = np.column_stack([ops, np.full(len(ops), lg)])
    h = (x - a.in_mean) / a.in_std
    for W, b in a.weights[:-1]:
        h = np.tanh(h @ W.T + b)
    W, b = a.weights[-1]
    return (h @ W.T + b)[:, 0]


def test_folded_region_equals_the_four_input_network(adaptive):
    rng = np.random.default_rng(3)
    ops = np.column_stack([rng.uniform(100, 200, 500), rng.uniform(-20, 20, 500),
                           rng.uniform(-20, 20, 500)])
    for lg in (12e-3, 17.3e-3, 32e-3):
        r = adaptive.at(lg)
        assert r.params.Lg == lg and r.tau == adaptive.tau
        np.testing.assert_allclose(r.logit(ops), _logit4(adaptive, ops, lg), rtol=0, atol=1e-10)
        np.testing.assert_allclose(adaptive.logit(ops, lg), _logit4(adaptive, ops, lg),
                                   atol=1e-12)


def test_adaptive_region_refuses_a_grid_it_was_not_trained_for(adaptive):
    for bad in (11e-3, 33e-3, math.nan):
        with pytest.raises(CisoptError, match="Lg must be within"):
            adaptive.at(bad)


def test_adaptive_file_round_trip_and_every_verb_reads_it(adaptive, tmp_path):
    path = adaptive.save(tmp_path / "region_adaptive.npz")
    back = load_region(path)
    assert isinstance(back, GridAdaptiveRegion) and back.sha256 == adaptive.sha256
    # StabilityRegion.load (what --model does) conditions it on the Lg of the system
    r = StabilityRegion.load(path, VSCParams(Lg=25e-3))
    assert r.params.Lg == 25e-3
    assert StabilityRegion.load(path).params.Lg == adaptive.params.Lg
    with pytest.raises(RegionFileError, match="adapts to Lg"):
        StabilityRegion.load(path, VSCParams(Lg=25e-3, kp_pll=6.0))
    with pytest.raises(RegionFileError, match="not grid-adaptive"):
        GridAdaptiveRegion.load(StabilityRegion.load(path).save(tmp_path / "plain.npz"))


def test_adaptive_file_tampered_is_refused(adaptive, tmp_path):
    path = adaptive.save(tmp_path / "a.npz")
    with np.load(path) as d:
        members = {k: d[k] for k in d.files}
    members["W0"] = members["W0"] * 1.01
    np.savez(tmp_path / "t.npz", **members)
    with pytest.raises(RegionFileError, match="SHA-256"):
        load_region(tmp_path / "t.npz")


def test_adaptive_calibration_holds_on_its_slices(adaptive):
    """On every calibration slice, no sampled point of the learned boundary is truly unstable."""
    cal = adaptive.metadata["metrics"]["calibration"]
    assert cal["tau"] == adaptive.tau
    last = {}
    for rep in cal["falsification"]:
        last[rep["Lg"]] = rep
    assert len(last) == cal["n_slices"] == 5
    for rep in last.values():
        assert rep["tau_out"] <= adaptive.tau


# ------------------------------------------------------------ robust region
def test_robust_region_metadata_records_the_truth(robust):
    gt = robust.metadata["ground_truth"]
    assert gt["grids"]["lg_min"] == 12e-3 and gt["grids"]["lg_max"] == 32e-3
    assert robust.metadata["metrics"]["worst_case"]["n"] > 0


def test_robust_labels_are_the_and_over_grids():
    from cisopt.region import ground_truth

    cfg = RegionTrainConfig(grid_uncertainty="robust", n_lg=3, n_rg=2, train_dnn1=False)
    truth = ground_truth(cfg)
    rng = np.random.default_rng(0)
    ops = np.column_stack([rng.uniform(120, 190, 400), rng.uniform(-20, 20, 400),
                           rng.uniform(-20, 20, 400)])
    want = np.ones(len(ops), bool)
    for lg in (12e-3, 22e-3, 32e-3):
        for rg in (0.0, 0.5):
            A = GridFollowingVSC(VSCParams(Lg=lg, Rg=rg)).closed_loop_matrix(ops)
            want &= np.linalg.eigvals(A).real.max(axis=1) < 0
    np.testing.assert_array_equal(truth.stable(ops), want)


def test_config_refuses_margin_with_gnc_labels():
    with pytest.raises(InvalidParameterError, match="label_source = 'eigen'"):
        RegionTrainConfig(margin=1.0, label_source="dnn1-gnc")
    with pytest.raises(InvalidParameterError, match="grid_uncertainty"):
        RegionTrainConfig(grid_uncertainty="robst")
    with pytest.raises(InvalidParameterError, match="lg_range"):
        RegionTrainConfig(lg_range=(0.0, 0.03))


# ------------------------------------------------------------ beliefs
def test_range_belief_networks_span_the_box():
    nets = RangeBelief(VSCParams(), GridSet()).networks()
    want = {complex(rg, 2 * math.pi * 50 * lg) for lg in (12e-3, 22e-3, 32e-3)
            for rg in (0.0, 0.5)}
    got = {complex(n.impedance) for n in nets}
    assert len(got) == 6
    for z in want:
        assert min(abs(z - g) for g in got) < 1e-9


def test_guard_is_safe_for_every_believed_grid():
    """A robust filter's executed action keeps the post-action vd in range through every grid."""
    env = ESSFrequencyEnv(scenario="uncertain-grid")
    belief = RangeBelief(VSCParams(), GridSet())
    f = SafetyFilter(env, "limits", grid=belief)
    f.reset(seed=5)
    lim = env.limits
    for _ in range(20):
        m = env.measure()
        _, _, term, trunc, info = f.step(np.array([1.0, -1.0], dtype=np.float32))
        P, Q = info["projection"].executed
        for net in belief.networks():
            vg = net.source_from_measurement(m.vd, m.p, m.q)
            vd = net.pcc_voltage(vg, P, Q)
            assert vd is not None and lim.v_min <= vd <= lim.v_max
        if term or trunc:
            break


def test_make_filter_refuses_mismatched_knowledge(adaptive, robust):
    env = ESSFrequencyEnv()
    with pytest.raises(InvalidParameterError, match="knowledge must be one of"):
        make_filter(env, knowledge="clairvoyant")
    with pytest.raises(InvalidParameterError, match="grid-adaptive region"):
        make_filter(env, knowledge="adaptive", region=robust)
    with pytest.raises(InvalidParameterError, match="GridAdaptiveRegion"):
        EstimatedBelief(VSCParams(), robust)


def test_informed_belief_reads_the_true_grid(adaptive):
    env = ESSFrequencyEnv(scenario="line-trip")
    f = make_filter(env, knowledge="informed", region=adaptive)
    f.reset(seed=2)
    for _ in range(50):
        grid = env.grid
        _, _, term, trunc, info = f.step(np.zeros(2, dtype=np.float32))
        assert info["projection"].grid["lg_true"] == grid[0]
        assert info["grid"] == grid
        assert f.projector.region.params.Lg >= grid[0]
        if term or trunc:
            break


# ------------------------------------------------------------ the information boundary
class PortOnly(gym.Env):
    """An environment that exposes a converter's port and nothing else.

    Any other attribute — the true grid, the scenario ahead, the network —
    raises, so a filter that runs on it provably reads none of them.
    """

    _allowed = ("measure", "action_to_power", "power_to_action", "as_executed", "limits",
                "region")

    def __init__(self, env: ESSFrequencyEnv) -> None:
        self.__dict__["_env"] = env
        self.action_space = env.action_space
        self.observation_space = env.observation_space

    def __getattr__(self, name: str):
        if name in PortOnly._allowed:
            return getattr(self.__dict__["_env"], name)
        raise AssertionError(f"the filter read {name!r}, which a converter cannot know")

    @property
    def unwrapped(self):
        return self

    def reset(self, *, seed=None, options=None):
        return self.__dict__["_env"].reset(seed=seed, options=options)

    def step(self, action):
        return self.__dict__["_env"].step(action)


@pytest.mark.parametrize("knowledge", ["nominal", "robust", "adaptive"])
def test_no_filter_reads_the_hidden_state(knowledge, adaptive, robust):
    env = PortOnly(ESSFrequencyEnv(scenario="line-trip"))
    region = {"nominal": None, "robust": robust, "adaptive": adaptive}[knowledge]
    f = make_filter(env, "bisection", knowledge=knowledge, region=region)
    ctrl = Droop(k_p=10_000.0, k_q=0.0)
    obs, _ = f.reset(seed=7)
    for _ in range(15):
        obs, _, term, trunc, info = f.step(np.asarray(ctrl.act(obs), dtype=np.float32))
        if term or trunc:
            break


def test_the_informed_yardstick_is_the_one_that_reads_the_truth(adaptive):
    env = PortOnly(ESSFrequencyEnv(scenario="line-trip"))
    assert InformedBelief.reads_truth and not NominalBelief.reads_truth
    f = make_filter(env, knowledge="informed", region=adaptive)
    f.reset(seed=7)
    with pytest.raises(AssertionError, match="'grid'"):
        f.step(np.zeros(2, dtype=np.float32))


def test_estimated_belief_interval_and_guard_use_only_measurements(adaptive):
    env = ESSFrequencyEnv(scenario="uncertain-grid")
    f = make_filter(env, knowledge="adaptive", region=adaptive)
    f.reset(seed=11)
    for _ in range(30):
        _, _, term, trunc, info = f.step(np.array([0.5, -0.8], dtype=np.float32))
        g = info["projection"].grid
        assert 12e-3 - 1e-12 <= g["lg_low"] <= g["lg_estimate"] <= g["lg_high"] <= 32e-3 + 1e-12
        # the projector's region is conditioned on the interval's upper end (rounded up)
        assert f.projector.region.params.Lg >= g["lg_high"] - 1e-12
        if term or trunc:
            break
    assert grid_thevenin(VSCParams()).Z == pytest.approx(2 * math.pi * 50 * 20e-3)


# ------------------------------------------------------------ controllers' view
def test_a_causal_controller_sees_no_hidden_state():
    from cisopt.envs import ConverterView

    env = ESSFrequencyEnv(scenario="uncertain-grid")
    env.reset(seed=3)
    view = ConverterView(env)
    assert view.limits is env.limits and view.vsc is env.vsc
    assert view.measure() == env.measure()
    for hidden in ("grid", "network", "scenario", "_network", "np_random"):
        with pytest.raises(AttributeError, match="what a converter's controller can know"):
            getattr(view, hidden)
    with pytest.raises(AttributeError, match="read-only"):
        view.limits = None


def test_compare_gives_the_truth_only_to_a_clairvoyant_controller():
    from cisopt.baselines import ClairvoyantMPC, Controller, NoESS

    assert ClairvoyantMPC.clairvoyant and not NoESS.clairvoyant
    assert not Controller.clairvoyant


def test_true_margin_percentile_keeps_a_collapse():
    from cisopt.benchmark.summary import summarize

    rows = [{"controller": "no-ess", "episode": 0, "step": k, "df": 0.0, "reward": 0.0,
             "projected": False, "latency_ms": 0.0, "filter_ms": 0.0, "outside_s": False,
             "truly_stable": k != 0, "true_margin": -math.inf if k == 0 else 1.0 + k,
             "collapse": k == 0, "projector_moved": False, "guard_scaled": False,
             "distance": 0.0, "fallback": False, "soc": 0.5, "current": 1.0}
            for k in range(200)]
    s = summarize(rows, ("no-ess",), margin=2.5)[0]
    assert s["true_margin_min"] == -math.inf
    assert s["true_margin_p1"] == 2.0  # the 1st percentile of {-inf, 2, ..., 200}: an element
    assert s["steps_below_margin"] == 2  # -inf and 2.0 are below 2.5 1/s


def test_compare_runs_a_grid_scenario_and_counts_by_the_truth():
    from cisopt.benchmark import CompareConfig, compare

    res = compare(CompareConfig(scenario="line-trip", controllers=(
        "droop+bisection", "droop+robust", "droop+adaptive", "droop+informed"), episodes=2,
        episode_steps=12, figures=False, backend="serial", margin=0.05))
    by = {s["controller"]: s for s in res.summary}
    assert by["droop+robust"]["filter"] == "bisection/robust"
    for name in ("droop+robust", "droop+adaptive", "droop+informed"):
        assert by[name]["steps_truly_unstable"] == 0, name
        assert by[name]["true_margin_min"] > 0.0, name
    rows = [r for r in res.rows if r["controller"] == "droop+adaptive"]
    # the filter's own estimate is recorded beside the truth it never saw
    assert all(r["lg_low"] <= r["lg_estimate"] <= r["lg_high"] for r in rows)
    assert 0.0 <= by["droop+adaptive"]["estimate_coverage"] <= 1.0
    assert math.isnan(by["droop+robust"]["estimate_coverage"])
    # the truth column is the scenario's grid of each step
    for ep in (0, 1):
        lgs = [r["lg_true"] for r in res.rows
               if r["controller"] == "droop+bisection" and r["episode"] == ep]
        assert all(12e-3 <= lg <= 32e-3 for lg in lgs)
    assert res.config.scenario == "line-trip" and res.manifest["config"]["margin"] == 0.05


# ------------------------------------------------------------ CLI
def test_cli_region_margin_scores_the_shipped_margin_model(capsys):
    from cisopt.cli import main
    from cisopt.region import default_region_path

    assert main(["region", "--margin", "1", "--model",
                 str(default_region_path(kind="margin"))]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "of which 0 (0.00 %) miss the margin" in line


def test_cli_train_region_grid_and_margin_flags(tmp_path, capsys):
    from cisopt.cli import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text("train_dnn1 = false\nn_uniform = 2000\nn_boundary_seeds = 2000\n"
                   "n_calibration = 500\nn_calibration_boundary_seeds = 500\n"
                   "n_evaluation = 500\nfalsify_points = 500\nn_lg = 3\n"
                   "lg_range = [0.014, 0.026]\n[dnn2]\nhidden = [8]\nepochs = 2\n")
    out = tmp_path / "r.npz"
    assert main(["train-region", "--config", str(cfg), "--grid", "adaptive", "--margin", "0.2",
                 "--output", str(out)]) == 0
    a = load_region(out)
    assert isinstance(a, GridAdaptiveRegion) and a.lg_range == (0.014, 0.026)
    assert a.metadata["ground_truth"]["requirement"]["sigma"] == 0.2
    text = capsys.readouterr().out
    assert "grid-adaptive: Lg input over 14-26 mH" in text
    assert main(["train-region", "--config", str(cfg), "--grid", "robust",
                 "--output", str(tmp_path / "b.npz")]) == 0
    assert "for every grid of Lg 14-26 mH" in capsys.readouterr().out


@pytest.mark.parametrize("knowledge,scenario", [
    ("nominal", "nominal"), ("margin", "nominal"), ("robust", "uncertain-grid"),
    ("robust", "line-trip"), ("adaptive", "drift"), ("informed", "line-trip")])
def test_conformance_of_every_knowledge_on_its_scenarios(knowledge, scenario):
    """The shipped filters pass the public safety-filter check under a moving true grid."""
    from cisopt.testing import check_safety_filter

    f = make_filter(ESSFrequencyEnv(scenario=scenario), "bisection", knowledge=knowledge)
    counts = check_safety_filter(f, steps=30, seed=4)
    assert sum(counts.values()) >= 1


def test_shipped_robust_and_adaptive_regions_hold_for_every_grid_of_the_range():
    """Projected points are truly stable for every grid of 12-32 mH x {0, 0.5} Ohm (seed 7)."""
    from cisopt.projection import bench_grid
    from cisopt.region import default_region_path

    regions = {k: load_region(default_region_path(kind=k)) for k in ("robust", "adaptive")}
    rows = bench_grid(regions, n=150, seed=7, lgs=(12e-3, 19e-3, 25e-3, 32e-3))
    assert {r.region for r in rows} == {"robust", "adaptive (Lg known)",
                                        "adaptive (Lg unknown: 32 mH)"}
    for r in rows:
        assert r.unstable_share == 0.0 and r.min_margin > 0.0, r
    # and the nominal region does not: the failure the robust forms exist for
    nominal = bench_grid({"nominal": load_region(default_region_path())}, n=150, seed=7,
                         lgs=(28e-3,), rgs=(0.0,))
    assert nominal[0].unstable_share > 0.1


def test_adaptive_guard_survives_a_trip_to_any_grid_of_the_box():
    """N-1: after the action, every grid of the box still has a PCC voltage (source sagged 8 %)."""
    env = ESSFrequencyEnv(scenario="line-trip")
    f = make_filter(env, knowledge="adaptive")
    spares = f.grid.contingencies()
    assert len(spares) == 6 and f.grid.secure
    rng = np.random.default_rng(1)
    f.reset(seed=9)
    for _ in range(25):
        m = env.measure()
        _, _, term, trunc, info = f.step(rng.uniform(-1, 1, 2).astype(np.float32))
        P, Q = info["projection"].executed
        # the source the present (believed) grids imply, sagged: the trip keeps the source
        vg = min(n.source_from_measurement(m.vd, m.p, m.q) for n in f.grid.networks())
        for net in spares:
            assert net.pcc_voltage(vg * (1 - f.vg_margin), P, Q) is not None
        assert not info["violations"]["voltage_collapse"]
        if term or trunc:
            break
    assert len(RangeBelief(VSCParams()).contingencies()) == 6
    assert RangeBelief(VSCParams(), secure=False).contingencies() == []
    assert NominalBelief(VSCParams()).contingencies() == []


def test_estimate_belief_refuses_an_adaptive_region_with_a_margin(adaptive):
    """Margin sets are not nested in Lg: the interval's upper end is no worst case for them."""
    import copy

    marg = copy.copy(adaptive)
    marg.metadata = {**adaptive.metadata,
                     "ground_truth": {"requirement": {"sigma": 1.0, "zeta_min": 0.0}}}
    with pytest.raises(InvalidParameterError, match="margin"):
        EstimatedBelief(VSCParams(), marg)


def test_a_shipped_uncertainty_region_is_never_borrowed_from_another_system():
    from cisopt.benchmark import CompareConfig, compare
    from cisopt.model import system_params

    env = ESSFrequencyEnv(vsc=system_params("pq"), scenario="uncertain-grid")
    with pytest.raises(RegionFileError, match="paper's system only"):
        make_filter(env, knowledge="robust")
    with pytest.raises(RegionFileError, match="paper's system only"):
        compare(CompareConfig(system="pq", scenario="uncertain-grid",
                              controllers=("droop+robust",), episodes=1, episode_steps=2,
                              figures=False))
