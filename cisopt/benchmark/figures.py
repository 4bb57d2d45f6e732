"""Figures of a `cisopt compare` run (the paper's Figs. 5-12): they take results and draw.

:func:`compare_figures` writes, from a :class:`~cisopt.benchmark.CompareResult`
and the data :func:`~cisopt.benchmark.evidence.figure_data` computes for it
on the run's own system and region model:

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

from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.benchmark.evidence import FIG12_RAW_POINT, FigureData, figure_data, stability_filtered
from cisopt.model import OperatingLimits
from cisopt.model.plot import plot_simulation, pyplot
from cisopt.region.plot import plot_roc_pr, plot_slices

__all__ = ["compare_figures", "plot_training_curves", "FIG12_RAW_POINT"]


def _episode(result: Any, name: str, episode: int = 0) -> list[dict[str, Any]]:
    return [r for r in result.rows if r["controller"] == name and r["episode"] == episode]


def _pick(result: Any) -> dict[str, str]:
    """Base case, unfiltered and filtered controller present in the run."""
    names = list(result.config.controllers)
    pick = {}
    if "no-ess" in names:
        pick["base (no ESS)"] = "no-ess"
    unf = [n for n in names if n == "td3-limits"] or [
        n for n in names if not stability_filtered(CONTROLLERS[n].projector) and n not in (
            "no-ess", "mpc")]
    if unf:
        pick[f"no stability filter ({unf[0]})"] = unf[0]
    filt = [n for n in names if n == "safe-td3-bisection"] or [
        n for n in names if stability_filtered(CONTROLLERS[n].projector)]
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


def _fig10(result: Any, out: Path, plt, dt: float | None = None) -> Path:
    base = result.config.controllers[0]
    rs = _episode(result, base)
    k = int(np.argmax([abs(r["dp"]) for r in rs])) if rs else 0
    dt = OperatingLimits().dt if dt is None else dt  # the run's limits are the defaults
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


def plot_training_curves(logs: dict[str, Path], path: str | Path, *,
                         window: int = 20) -> Path | None:
    """Return and max |df| per training episode (moving average of ``window``)."""
    plt = pyplot()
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


def compare_figures(result: Any, out: str | Path, data: FigureData | None = None) -> list[Path]:
    """Write the figures of a comparison run to ``out``; return their paths.

    ``data`` defaults to :func:`~cisopt.benchmark.evidence.figure_data` of ``result``.
    """
    data = figure_data(result) if data is None else data
    plt = pyplot()
    out = Path(out)
    paths = [_fig9(result, out, plt), _fig10(result, out, plt)]
    p = _fig11(result, out, plt)
    if p is not None:
        paths.append(p)
    if data.projections:
        p = out / "fig05_06_projections.png"
        plot_slices(data.region, p, vds=data.slice_vds, projections=data.projections,
                    resolution=121)
        paths.append(p)
    p = out / "fig07_roc_pr.png"
    plot_roc_pr(data.roc_truth, data.roc_probability, p)
    paths.append(p)
    p = plot_training_curves(data.training_logs, out / "fig08_training_curves.png")
    if p is not None:
        paths.append(p)
    p = out / "fig12_time_domain.png"
    plot_simulation(data.simulations, str(p))
    paths.append(p)
    return paths
