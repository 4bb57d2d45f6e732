"""The figures say what the data say: checked on the data behind them, not on pixels.

* Figs. 5-6: every action a stability filter changed is a stability
  projection, a limit clip or a guard scaling, the three counts add up to
  the changed actions and match the rows; only a stability projection's
  tentative point is drawn as outside S_tau;
* Fig. 7: the marker at tau is the (FPR, TPR) and (recall, precision) of
  "stable where DNN2 >= tau", computed here independently;
* slice plots draw exactly one panel per slice (no empty fourth panel);
* Fig. 12: the annotated max Re lambda is that of an independent
  eigenvalue call at the simulated point;
* Figs. 8 and 10: seed bands are the numpy mean / min / max over the seeds'
  curves; both log layouts are found; old logs without the new columns draw;
* Fig. 11's legends and ``simulate --plot``'s titles stay off the data and
  inside the figure.
"""

from __future__ import annotations

import csv
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cisopt.benchmark import CompareConfig, compare
from cisopt.benchmark.evidence import (
    MOVE_KINDS,
    PAPER_SLICE_VDS,
    SLICE_TOL,
    agent_logs,
    filter_changes,
    projections_at_slices,
    time_domain,
    training_logs,
)
from cisopt.benchmark.figures import (
    _fig11,
    plot_training_curves,
    read_training_log,
    training_bands,
)
from cisopt.model import eigen_stability, operating_point
from cisopt.model.plot import plot_simulation, pyplot, simulation_rates, simulation_text
from cisopt.region import load_default_region
from cisopt.region.plot import plot_roc_pr, plot_slices, rates_at_threshold


@pytest.fixture
def figures(monkeypatch):
    """Every matplotlib figure saved while the test runs (still open to inspection)."""
    from matplotlib.figure import Figure

    saved: list[Figure] = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        saved.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


@pytest.fixture(scope="module")
def run():
    """One short run with a droop behind bisection (it is projected for stability) and an agent."""
    return compare(CompareConfig(controllers=("no-ess", "droop+bisection", "safe-td3-bisection"),
                                 episodes=1, episode_steps=50, backend="serial",
                                 figures=False))


@pytest.fixture(scope="module")
def region():
    return load_default_region()


# ------------------------------------------------------------------ Figs. 5-6
def test_changed_actions_split_into_three_kinds_that_match_the_rows(run, region):
    changes = filter_changes(run, region)
    assert set(changes) == {"droop+bisection", "safe-td3-bisection"}
    for name, ch in changes.items():
        rows = [r for r in run.rows if r["controller"] == name]
        counts = ch.counts()
        assert sum(counts[k] for k in MOVE_KINDS) == counts["total"]
        assert counts["total"] == sum(r["projected"] for r in rows)
        assert counts["guard"] == sum(r["projected"] and not r["projector_moved"]
                                      and r["guard_scaled"] for r in rows)
        assert counts["stability"] + counts["limits"] == sum(r["projector_moved"] for r in rows)
        # stability: moved, with the tentative point outside S_tau by DNN2 (independent call)
        moved = [r for r in rows if r["projector_moved"]]
        stab = 0
        for r in moved:
            if 100.0 <= r["vd_before"] <= 200.0:
                op = operating_point(r["vd_before"], r["p_raw"], r["q_raw"])
                m = float(region.margin(np.asarray(op)[None], validate=False)[0])
                stab += bool(np.isfinite(m) and m < 0)
        assert counts["stability"] == stab
        # and every stability projection's tentative point is outside S_tau, no other is
        m = region.margin(ch.raw, validate=False)
        assert np.all(m[ch.kind == "stability"] < 0)
        assert not np.any(np.isfinite(m[ch.kind == "guard"]) & (m[ch.kind == "guard"] < 0))
    assert changes["droop+bisection"].counts()["stability"] > 0
    assert changes["safe-td3-bisection"].counts()["guard"] > 0


def test_slices_are_the_papers_and_keep_the_kinds(run, region):
    changes = filter_changes(run, region)
    vds, proj = projections_at_slices(run, region, changes=changes)
    assert vds == PAPER_SLICE_VDS
    levels = np.array(vds)
    for name, ch in changes.items():
        near = np.abs(ch.raw[:, [0]] - levels[None, :]).min(axis=1) <= SLICE_TOL
        for kind in MOVE_KINDS:
            raw, ex = proj[name][kind]
            assert len(raw) == len(ex) == int(np.sum(near & (ch.kind == kind)))
            assert set(np.unique(raw[:, 0])) <= set(vds)
            assert np.array_equal(raw[:, 0], ex[:, 0])


def test_only_stability_projections_are_drawn_as_outside_s_tau(run, region, figures, tmp_path):
    changes = filter_changes(run, region)
    vds, proj = projections_at_slices(run, region, changes=changes)
    plot_slices(region, tmp_path / "s.png", vds=vds, moves=proj, resolution=21,
                counts={k: v.counts() for k, v in changes.items()})
    fig = figures[-1]
    assert len(fig.axes) == len(vds)
    for ax, vd in zip(fig.axes, vds, strict=True):
        crosses = np.concatenate([ln.get_xydata() for ln in ax.get_lines()
                                  if ln.get_marker() == "x"] or [np.zeros((0, 2))])
        stab = np.concatenate([k["stability"][0] for k in proj.values()])
        expect = stab[stab[:, 0] == vd][:, 1:]
        assert sorted(map(tuple, crosses)) == sorted(map(tuple, expect))
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    outside = [t for t in labels if re.search(r"(?<!not )outside S_tau", t)]
    assert len(outside) == 1 and outside[0].startswith("stability projection")
    for name, ch in changes.items():
        c = ch.counts()
        assert any(t.startswith(f"{name}: {c['stability']} stability / {c['limits']} limits / "
                                f"{c['guard']} guard") for t in labels)


# ------------------------------------------------------------------ panels
def test_three_slices_leave_no_empty_panel(region, figures, tmp_path):
    plot_slices(region, tmp_path / "three.png", [111.6, 151.5, 171.5], resolution=21)
    fig = figures[-1]
    assert len(fig.axes) == 3
    assert all(ax.has_data() and ax.get_visible() and ax.axison for ax in fig.axes)


def test_three_certificate_slices_leave_no_empty_panel(figures, tmp_path):
    from cisopt.region import load_default_certificate
    from cisopt.region.plot import plot_certificate_slices

    plot_certificate_slices(load_default_certificate(), tmp_path / "c.png",
                            [111.6, 151.5, 171.5], resolution=21)
    fig = figures[-1]
    assert len(fig.axes) == 3
    assert all(ax.has_data() for ax in fig.axes)


# ------------------------------------------------------------------ Fig. 7
def test_roc_marker_is_the_operating_point_at_tau(figures, tmp_path):
    rng = np.random.default_rng(7)
    truth = rng.random(5000) < 0.6
    prob = np.clip(np.where(truth, 0.75, 0.25) + rng.normal(0, 0.2, truth.size), 0, 1)
    tau = 0.62
    plot_roc_pr(truth, prob, tmp_path / "roc.png", tau=tau)
    called = prob >= tau
    fpr = np.sum(called & ~truth) / np.sum(~truth)
    tpr = np.sum(called & truth) / np.sum(truth)
    precision = np.sum(called & truth) / np.sum(called)
    fig = figures[-1]
    roc_ax, pr_ax = fig.axes[0], fig.axes[1]

    def marker(ax):
        pts = [ln.get_xydata() for ln in ax.get_lines()
               if ln.get_marker() == "o" and len(ln.get_xydata()) == 1]
        assert pts, "no marker at tau"
        return pts[0][0]

    assert marker(roc_ax) == pytest.approx([fpr, tpr], abs=1e-12)
    assert marker(pr_ax) == pytest.approx([tpr, precision], abs=1e-12)
    r = rates_at_threshold(truth, prob, tau)
    assert (r["fpr"], r["tpr"], r["precision"]) == pytest.approx((fpr, tpr, precision))


# ------------------------------------------------------------------ Fig. 12
def test_time_domain_annotation_is_the_eigenvalue_rate(region, figures, tmp_path):
    sims = time_domain(region, seconds=0.3)
    plot_simulation(sims, str(tmp_path / "td.png"), params=region.params)
    fig = figures[-1]
    titles = [ax.get_title() for ax in fig.axes]
    for label, res in sims.items():
        poles = eigen_stability([res.op], region.params, return_poles=True).poles[0]
        max_re = float(np.max(poles.real))
        rates = simulation_rates(res, region.params)
        assert rates["max_re"] == pytest.approx(max_re, abs=1e-9)
        assert rates["decay_rate"] == pytest.approx(-max_re, abs=1e-9)
        text = simulation_text(res, region.params)
        shown = float(re.search(r"max Re \u03bb = ([+-][0-9.]+) 1/s", text).group(1))
        assert shown == pytest.approx(max_re, abs=6e-5)
        assert "fitted envelope rate over t = 0.15-0.3 s" in text and "a fit" in text
        assert any(t.startswith(label) and text in t for t in titles)
    # the projected point is stable by its eigenvalues and the figure says so
    proj = sims["projected (bisection)"]
    assert "stable: decays" in simulation_text(proj, region.params)


def test_simulate_plot_titles_stay_inside_the_figure(figures, tmp_path):
    from cisopt.cli import main

    assert main(["simulate", "--vd", "171.5", "--id", "13.1", "--iq", "-6.3", "--seconds",
                 "0.3", "--plot", str(tmp_path / "sim.png")]) == 0
    fig = figures[-1]
    fig.canvas.draw()
    width = fig.bbox.width
    texts = [fig._suptitle] + [ax.title for ax in fig.axes]
    for t in texts:
        if t is None or not t.get_text():
            continue
        bb = t.get_window_extent()
        assert bb.x0 >= 0 and bb.x1 <= width, t.get_text()


# ------------------------------------------------------------------ Fig. 11
def test_power_soc_legends_stay_off_the_data(run, figures, tmp_path):
    assert _fig11(run, tmp_path, pyplot()) is not None
    fig = figures[-1]
    fig.canvas.draw()
    panels = [ax.get_window_extent() for ax in fig.axes]
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == 3
    for leg in legends:
        bb = leg.get_window_extent()
        assert not any(bb.overlaps(p) for p in panels)


# ------------------------------------------------------------------ Figs. 8 and 10
def _write_log(path: Path, rng, n: int = 30, *, new: bool = True) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = ["episode", "timesteps", "return", "max_abs_df", "mean_abs_df", "length",
            "projections", "truly_unstable_steps"] + (["collapses", "true_margin_min"]
                                                       if new else [])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for k in range(n):
            row = [k + 1, 50 * (k + 1), -20 + k * 0.3 + rng.normal(), 0.8 - 0.01 * k
                   + 0.05 * rng.random(), 0.3, 50, int(rng.integers(0, 50)),
                   int(rng.integers(0, 3))]
            if new:
                row += [int(rng.integers(0, 2)), float(rng.normal(0.4, 0.1))]
            w.writerow(row)


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    c = np.cumsum(np.r_[0.0, x])
    return (c[w:] - c[:-w]) / w


def test_seed_bands_are_the_numpy_statistics_of_the_seeds(tmp_path, figures):
    rng = np.random.default_rng(3)
    folder = tmp_path / "safe-td3-bisection"
    paths = [folder / f"seed-{k}" / "training_log.csv" for k in range(3)]
    for p in paths:
        _write_log(p, rng)
    runs = [read_training_log(p) for p in paths]
    w = 5
    bands = training_bands(runs, window=w)
    for metric in ("return", "max_abs_df"):
        curves = np.stack([_moving_mean(r[metric], w) for r in runs])
        assert np.allclose(bands[metric]["mean"], np.mean(curves, axis=0))
        assert np.allclose(bands[metric]["lo"], curves.min(axis=0))
        assert np.allclose(bands[metric]["hi"], curves.max(axis=0))
        assert np.array_equal(bands[metric]["steps"], runs[0]["timesteps"][w - 1:])
    for metric in ("truly_unstable_steps", "collapses"):
        cum = np.stack([np.cumsum(r[metric]) for r in runs])
        assert np.allclose(bands[metric]["mean"], cum.mean(axis=0))
        assert np.allclose(bands[metric]["hi"], cum.max(axis=0))
    # the figure draws that mean, a band, and a third panel of unsafe steps
    assert plot_training_curves({"safe-td3-bisection": paths}, tmp_path / "t.png",
                                window=w) is not None
    fig = figures[-1]
    assert len(fig.axes) == 3
    ret_ax = fig.axes[0]
    assert np.allclose(ret_ax.get_lines()[0].get_ydata(), bands["return"]["mean"])
    assert ret_ax.collections, "no seed band"
    assert "truly unstable" in fig.axes[2].get_ylabel()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("mean of 3 seeds, band min-max" in t for t in labels)


def test_old_logs_and_the_one_path_form_still_draw(tmp_path, figures):
    rng = np.random.default_rng(4)
    old = tmp_path / "old" / "training_log.csv"
    _write_log(old, rng, new=False)
    bands = training_bands([read_training_log(old)], window=5)
    assert "collapses" not in bands and "truly_unstable_steps" in bands
    assert plot_training_curves({"td3-limits": old}, tmp_path / "o.png") is not None
    assert len(figures[-1].axes) == 3
    assert plot_training_curves({"x": tmp_path / "missing.csv"}, tmp_path / "m.png") is None


def test_both_log_layouts_are_found(tmp_path):
    rng = np.random.default_rng(5)
    folder = tmp_path / "agent"
    for k in (0, 1, 2):
        _write_log(folder / f"seed-{k}" / "training_log.csv", rng)
    assert agent_logs(folder) == [folder / f"seed-{k}" / "training_log.csv" for k in range(3)]
    # a log beside the seed folders is not one of the runs (as seed_policies)
    shutil.copy(folder / "seed-0" / "training_log.csv", folder / "training_log.csv")
    assert len(agent_logs(folder)) == 3
    one = tmp_path / "one"
    _write_log(one / "training_log.csv", rng)
    assert agent_logs(one) == [one / "training_log.csv"]
    # an agent given as one seed's policy has every seed of its folder
    cfg = SimpleNamespace(controllers=("safe-td3-bisection", "no-ess"), system="paper",
                          agents={"safe-td3-bisection": str(folder / "seed-1" / "policy.npz")})
    logs = training_logs(SimpleNamespace(config=cfg))
    assert list(logs) == ["safe-td3-bisection"]
    assert logs["safe-td3-bisection"] == agent_logs(folder)
    # ... and one given as a folder of seeds (policy files present) too
    for k in (0, 1, 2):
        (folder / f"seed-{k}" / "policy.npz").write_bytes(b"")
    cfg.agents = {"safe-td3-bisection": str(folder)}
    assert training_logs(SimpleNamespace(config=cfg))["safe-td3-bisection"] == agent_logs(folder)


def test_shipped_agents_have_lists_of_logs():
    cfg = SimpleNamespace(controllers=("td3-limits", "safe-td3-bisection"), system="paper",
                          agents={})
    logs = training_logs(SimpleNamespace(config=cfg))
    assert set(logs) == {"td3-limits", "safe-td3-bisection"}
    for paths in logs.values():
        assert paths and all(p.is_file() and p.name == "training_log.csv" for p in paths)
