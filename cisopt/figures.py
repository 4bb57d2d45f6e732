"""Figures of a `cisopt compare` run (the paper's Figs. 5-12).

:func:`compare_figures` writes, from a :class:`~cisopt.compare.CompareResult`:

* ``fig09_frequency.png`` - df and |df| over the steps of episode 0 for the
  base case, the unfiltered agent and the filtered agent (paper Fig. 9);
* ``fig10_within_step.png`` - the within-step frequency response of the
  step with the largest load change (paper Fig. 10);
* ``fig11_power_soc_currents.png`` - load and grid power, ESS power and
  SOC, dq currents of the filtered agent (paper Fig. 11);
* ``fig05_06_projections.png`` - (id, iq) slices of the region with the
  projections the filters made during the run (paper Figs. 5-6);
* ``fig07_roc_pr.png`` - ROC and PR curves of DNN2 on 20,000 uniform
  eigenvalue-labelled points (paper Fig. 7);
* ``fig08_training_curves.png`` - episode return and max |df| while the
  agents trained (paper Figs. 8 and 10), when their training logs exist;
* ``fig12_time_domain.png`` - the software analogue of the hardware
  experiment: the nonlinear model at a raw unstable tentative action and
  at its projection (paper Fig. 12).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.region.plot import _plt

__all__ = ["compare_figures", "plot_training_curves", "FIG12_RAW_POINT"]

#: The paper's hardware test point: (vd, id, iq) = (171.5 V, 18 A, -8.7 A), unstable.
FIG12_RAW_POINT = (171.5, 18.0, -8.7)


def _episode(result: Any, name: str, episode: int = 0) -> list[dict[str, Any]]:
    return [r for r in result.rows if r["controller"] == name and r["episode"] == episode]


def _pick(result: Any) -> dict[str, str]:
    """Base case, unfiltered and filtered controller present in the run."""
    names = list(result.config.controllers)
    from cisopt.compare import CONTROLLERS

    pick = {}
    if "no-ess" in names:
        pick["base (no ESS)"] = "no-ess"
    unf = [n for n in names if n == "td3-limits"] or [
        n for n in names if CONTROLLERS[n].projector in (None, "limits") and n not in (
            "no-ess", "mpc")]
    if unf:
        pick[f"no stability filter ({unf[0]})"] = unf[0]
    filt = [n for n in names if n == "safe-td3-bisection"] or [
        n for n in names if CONTROLLERS[n].projector not in (None, "limits")]
    if filt:
        pick[f"stability filter ({filt[0]})"] = filt[0]
    return pick


def _fig9(result: Any, out: Path, plt) -> Path:
    fig, (a, b) = plt.subplots(2, 1, figsize=(8.5, 6.2), sharex=True)
    for label, name in _pick(result).items():
        rs = _episode(result, name)
        t = [r["step"] + 1 for r in rs]
        a.plot(t, [r["df"] for r in rs], "-o", ms=2.5, lw=1.1, label=label)
        b.plot(t, [abs(r["df"]) for r in rs], "-o", ms=2.5, lw=1.1, label=label)
    a.axhline(0, color="0.6", lw=0.6)
    a.set_ylabel("df (Hz)")
    b.set_ylabel("|df| (Hz)")
    b.set_xlabel("decision step")
    a.legend(fontsize=8)
    a.set_title(f"Frequency deviation over episode 0 (seed {result.config.seed})")
    fig.tight_layout()
    p = out / "fig09_frequency.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig10(result: Any, out: Path, plt) -> Path:
    base = result.config.controllers[0]
    rs = _episode(result, base)
    k = int(np.argmax([abs(r["dp"]) for r in rs])) if rs else 0
    from cisopt.envs.ess_frequency import FrequencyParams

    dt = FrequencyParams().dt
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for label, name in _pick(result).items():
        tr = result.traces.get(name, [])
        if k < len(tr):
            x = np.linspace(0.0, dt, len(tr[k]))
            ax.plot(x, tr[k], lw=1.3, label=label)
    ax.set_xlabel("time within the decision step (s)")
    ax.set_ylabel("df (Hz)")
    dp = rs[k]["dp"] if rs else float("nan")
    ax.set_title(f"Within-step frequency response, step {k + 1} of episode 0 "
                 f"(dP = {dp:.0f} W)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "fig10_within_step.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig11(result: Any, out: Path, plt) -> Path | None:
    pick = _pick(result)
    name = list(pick.values())[-1]
    rs = _episode(result, name)
    if not rs:
        return None
    t = np.array([r["step"] + 1 for r in rs])
    dp = np.array([r["dp"] for r in rs])
    P = np.array([r["p"] for r in rs])
    Q = np.array([r["q"] for r in rs])
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(8.5, 8.0), sharex=True)
    a.step(t, -dp, where="mid", label="load change -dP (W)")
    a.step(t, -(dp + P), where="mid", label="left to the grid's generators -(dP + P_ESS) (W)")
    a.set_ylabel("power (W)")
    a.legend(fontsize=8)
    b.step(t, P, where="mid", label="P_ESS (W)")
    b.step(t, Q, where="mid", label="Q_ESS (var)")
    b.set_ylabel("ESS power")
    b2 = b.twinx()
    b2.plot(t, [r["soc"] for r in rs], "k--", lw=1.0, label="SOC")
    b2.set_ylabel("SOC")
    b.legend(fontsize=8, loc="upper left")
    b2.legend(fontsize=8, loc="upper right")
    c.plot(t, [r["id"] for r in rs], "-o", ms=2.5, label="id (A)")
    c.plot(t, [r["iq"] for r in rs], "-o", ms=2.5, label="iq (A)")
    c.set_ylabel("current (A)")
    c.set_xlabel("decision step")
    c.legend(fontsize=8)
    a.set_title(f"{name}, episode 0: load, grid and ESS power, SOC, dq currents")
    fig.tight_layout()
    p = out / "fig11_power_soc_currents.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig5_6(result: Any, out: Path, region) -> Path | None:
    from cisopt.compare import CONTROLLERS
    from cisopt.region.plot import plot_slices

    proj: dict[str, tuple[list, list]] = {}
    for r in result.rows:
        spec = CONTROLLERS[r["controller"]]
        if not r["projected"] or spec.projector in (None, "limits", "none"):
            continue
        vd = r["vd_before"]
        raw = (vd, r["p_raw"] / vd, r["q_raw"] / vd)
        ex = (vd, r["p"] / vd, r["q"] / vd)
        proj.setdefault(r["controller"], ([], []))
        proj[r["controller"]][0].append(raw)
        proj[r["controller"]][1].append(ex)
    if not proj:
        return None
    allv = np.concatenate([np.asarray(v[0])[:, 0] for v in proj.values()])
    levels = np.unique(np.round(np.quantile(allv, [0.125, 0.375, 0.625, 0.875]), 0))
    # each point goes to its nearest slice and is drawn at that slice's vd
    arrays = {}
    for name, (raw, ex) in proj.items():
        raw, ex = np.asarray(raw), np.asarray(ex)
        near = levels[np.argmin(np.abs(raw[:, [0]] - levels[None, :]), axis=1)]
        keep = np.abs(raw[:, 0] - near) <= 2.5
        raw, ex = raw[keep].copy(), ex[keep].copy()
        raw[:, 0] = ex[:, 0] = near[keep]
        arrays[name] = (raw, ex)
    p = out / "fig05_06_projections.png"
    plot_slices(region, p, vds=tuple(float(v) for v in levels), projections=arrays,
                resolution=121)
    return p


def _fig7(region, out: Path, seed: int) -> Path:
    from cisopt.model.stability import eigen_stability
    from cisopt.region.plot import plot_roc_pr

    rng = np.random.default_rng(seed)
    ops = np.column_stack([rng.uniform(100, 200, 20_000), rng.uniform(-20, 20, 20_000),
                           rng.uniform(-20, 20, 20_000)])
    truth = eigen_stability(ops, region.params).stable
    p = out / "fig07_roc_pr.png"
    plot_roc_pr(truth, region.probability(ops), p)
    return p


def plot_training_curves(logs: dict[str, Path], path: str | Path, *,
                         window: int = 20) -> Path | None:
    """Return and max |df| per training episode (moving average of ``window``)."""
    plt = _plt()
    data = {}
    for name, p in logs.items():
        if Path(p).is_file():
            with Path(p).open() as fh:
                rows = list(csv.DictReader(fh))
            if rows:
                data[name] = rows
    if not data:
        return None
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, rows in data.items():
        ret = np.array([float(r["return"]) for r in rows])
        mx = np.array([float(r["max_abs_df"]) for r in rows])
        steps = np.array([int(r["timesteps"]) for r in rows])
        w = min(window, len(rows))
        k = np.ones(w) / w
        a.plot(steps[w - 1:], np.convolve(ret, k, "valid"), lw=1.2, label=name)
        b.plot(steps[w - 1:], np.convolve(mx, k, "valid"), lw=1.2, label=name)
    a.set_xlabel("environment steps")
    a.set_ylabel(f"episode return ({window}-episode mean)")
    b.set_xlabel("environment steps")
    b.set_ylabel(f"max |df| per episode (Hz, {window}-episode mean)")
    a.legend(fontsize=8)
    fig.suptitle("Training curves (with exploration noise)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fig12(region, out: Path, seconds: float = 2.0) -> Path:
    from cisopt.model.simulate import plot_simulation, simulate
    from cisopt.projection import make_projector

    vd, id_, iq = FIG12_RAW_POINT
    proj = make_projector("bisection", region=region)
    res = proj.project([(vd * id_, vd * iq)], vd)
    P, Q = res.action[0]
    target = (vd, P / vd, Q / vd)
    kw = {"kick": 0.0, "angle_kick": 0.05}
    sims = {"raw tentative action": simulate(FIG12_RAW_POINT, seconds, region.params, **kw),
            "projected (bisection)": simulate(target, seconds, region.params, **kw)}
    p = out / "fig12_time_domain.png"
    plot_simulation(sims, str(p))
    return p


def compare_figures(result: Any, out: str | Path) -> list[Path]:
    """Write the figures of a comparison run to ``out``; return their paths."""
    from cisopt.compare import CONTROLLERS, policy_path
    from cisopt.region.region import load_default_region

    plt = _plt()
    out = Path(out)
    region = load_default_region()
    paths = [_fig9(result, out, plt), _fig10(result, out, plt)]
    for p in (_fig11(result, out, plt), _fig5_6(result, out, region)):
        if p is not None:
            paths.append(p)
    paths.append(_fig7(region, out, result.config.seed))
    logs = {}
    for name in result.config.controllers:
        spec = CONTROLLERS[name]
        if spec.agent:
            path = policy_path(spec.agent, result.config.agents)
            logs.setdefault(spec.agent, path.parent / "training_log.csv")
    p = plot_training_curves(logs, out / "fig08_training_curves.png")
    if p is not None:
        paths.append(p)
    paths.append(_fig12(region, out))
    return paths
