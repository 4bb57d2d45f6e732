"""Figures of a `cisopt compare` run (the paper's Figs. 5-12): they take results and draw.

:func:`compare_figures` writes, from a :class:`~cisopt.benchmark.CompareResult`
and the data :func:`~cisopt.benchmark.evidence.figure_data` computes for it
on the run's own system and region model:

* ``fig09_frequency.png`` - df and |df| over the steps of episode 0 for the
  base case, the unfiltered agent and the filtered agent (paper Fig. 9);
* ``fig10_within_step.png`` - the frequency within the decision steps: (a)
  the step with the largest load change (the swing equation over one 1 s
  interval, a piece of an exponential), (b) every step of episode 0 joined
  end to end (paper Fig. 10);
* ``fig11_power_soc_currents.png`` - load and grid power, ESS power and
  SOC, dq currents of the filtered agent, legends beside the panels (paper
  Fig. 11);
* ``fig05_06_projections.png`` - (id, iq) slices of the region at the
  paper's four slice voltages with the actions the stability filters
  changed near them, each drawn as what it was: a stability projection, a
  limit clip or a voltage-guard scaling, with the whole run's counts
  (paper Figs. 5-6);
* ``fig07_roc_pr.png`` - ROC and PR curves of DNN2 on 20,000 uniform
  eigenvalue-labelled points, with the operating point at the region's tau
  (paper Fig. 7);
* ``fig08_training_curves.png`` - episode return, max |df| and the
  cumulative truly unstable executed steps while the agents trained, mean
  over the training seeds found with a min-max band (paper Figs. 8 and 10),
  when their training logs exist;
* ``fig12_time_domain.png`` - the software analogue of the hardware
  experiment: the nonlinear model at a raw unstable tentative action and
  at its projection, each with max Re lambda of its linearization and its
  margin next to the fitted envelope rate (paper Fig. 12).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.benchmark.controllers import CONTROLLERS
from cisopt.benchmark.evidence import FIG12_RAW_POINT, FigureData, figure_data, stability_filtered
from cisopt.envs import FrequencyParams
from cisopt.model import OperatingLimits
from cisopt.model.plot import plot_simulation, pyplot
from cisopt.region.plot import plot_roc_pr, plot_slices

__all__ = ["compare_figures", "plot_training_curves", "training_bands", "read_training_log",
           "TRAINING_METRICS", "FIG12_RAW_POINT"]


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
    fp = FrequencyParams()  # the run's frequency dynamics are the defaults
    tau_f = 2.0 * fp.H / fp.D
    fig, (a, b) = plt.subplots(2, 1, figsize=(9.0, 7.0))
    for label, name in _pick(result).items():
        tr = result.traces.get(name, [])
        if k < len(tr):
            x = np.linspace(0.0, dt, len(tr[k]))
            a.plot(x, tr[k], lw=1.3, label=label)
        if tr:
            t = np.concatenate([j * dt + np.linspace(0.0, dt, len(seg))
                                for j, seg in enumerate(tr)])
            b.plot(t, np.concatenate(tr), lw=1.0, label=label)
    a.set_xlabel("time within the decision step (s)")
    a.set_ylabel("df (Hz)")
    dp = rs[k]["dp"] if rs else float("nan")
    a.set_title(f"(a) step {k + 1}, the largest load change of episode 0 (dP = {dp:.0f} W):\n"
                f"{fp.n_sub} sub-steps over one {dt:g} s decision interval, a piece of an "
                f"exponential (2H/D = {tau_f:g} s)", fontsize=9.5)
    a.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    b.axvspan(k * dt, (k + 1) * dt, color="0.8", zorder=0, label=f"step {k + 1}, panel (a)")
    b.axhline(0, color="0.6", lw=0.6)
    b.set_xlabel(f"time since the start of episode 0 (s); step j spans [(j - 1) dt, j dt], "
                 f"dt = {dt:g} s")
    b.set_ylabel("df (Hz)")
    b.set_title("(b) the same response over every step of episode 0 (steps joined end to end)",
                fontsize=9.5)
    b.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Within-step frequency response (swing equation, paper eq. 2)")
    fig.tight_layout()
    p = out / "fig10_within_step.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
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
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(11.0, 8.4), sharex=True)
    a.step(t, -dp, where="mid", label="load change -dP (W)")
    a.step(t, -(dp + P), where="mid", label="left to the grid's\ngenerators -(dP + P_ESS) (W)")
    a.set_ylabel("power (W)")
    b.step(t, P, where="mid", label="P_ESS (W)")
    b.step(t, Q, where="mid", label="Q_ESS (var)")
    b.set_ylabel("ESS power")
    b2 = b.twinx()
    b2.plot(t, [r["soc"] for r in rs], "k--", lw=1.0, label="SOC (right axis)")
    b2.set_ylabel("SOC")
    c.plot(t, [r["id"] for r in rs], "-o", ms=2.5, label="id (A)")
    c.plot(t, [r["iq"] for r in rs], "-o", ms=2.5, label="iq (A)")
    c.set_ylabel("current (A)")
    c.set_xlabel("decision step")
    # legends outside the axes, right of the SOC axis: none covers the data
    kw = {"fontsize": 8, "loc": "upper left", "bbox_to_anchor": (1.09, 1.0), "frameon": False}
    a.legend(**kw)
    hb, lb = b.get_legend_handles_labels()
    h2, l2 = b2.get_legend_handles_labels()
    b.legend(hb + h2, lb + l2, **kw)
    c.legend(**kw)
    a.set_title(f"{name}, episode 0: load, grid and ESS power, SOC, dq currents")
    fig.tight_layout()
    p = out / "fig11_power_soc_currents.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return p


#: What :func:`training_bands` computes per run: ``(log column, smoothed)``;
#: unsmoothed columns are summed over the episodes (cumulative over training).
TRAINING_METRICS: dict[str, tuple[str, bool]] = {
    "return": ("return", True),
    "max_abs_df": ("max_abs_df", True),
    "truly_unstable_steps": ("truly_unstable_steps", False),
    "collapses": ("collapses", False),
}


def read_training_log(path: str | Path) -> dict[str, np.ndarray] | None:
    """A ``training_log.csv`` as ``{column: array}`` (``None`` if missing or empty).

    Columns a log lacks (``collapses`` and ``true_margin_min`` exist in new
    logs only) are absent from the dict.
    """
    path = Path(path)
    if not path.is_file():
        return None
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    cols = {}
    for key in rows[0]:
        try:
            cols[key] = np.array([float(r[key]) for r in rows])
        except (TypeError, ValueError):
            continue
    return cols if "timesteps" in cols else None


def training_bands(runs: Sequence[dict[str, np.ndarray]], *, window: int = 20
                   ) -> dict[str, dict[str, np.ndarray]]:
    """The training curves of several seeds of one agent: mean over seeds and min-max band.

    Per run (one seed's :func:`read_training_log`): ``return`` and
    ``max_abs_df`` as moving means over ``window`` episodes (the same window
    for every run: the shortest run's length if shorter), at the
    environment step that ends each window; ``truly_unstable_steps`` and
    ``collapses`` cumulative over training. Runs with the same episode ends
    are compared step for step; otherwise each is interpolated onto 400
    points of the steps all of them cover. A metric is left out if a run
    lacks its column.

    Returns:
        ``{metric: {"steps", "mean", "lo", "hi", "runs"}}``: ``runs`` the
        per-seed curves ``(n_seeds, n_points)``, ``lo`` / ``hi`` their min /
        max, ``mean`` their mean.
    """
    runs = [r for r in runs if r is not None and r["timesteps"].size]
    out: dict[str, dict[str, np.ndarray]] = {}
    if not runs:
        return out
    w = max(1, min(int(window), *(r["timesteps"].size for r in runs)))
    for metric, (col, smooth) in TRAINING_METRICS.items():
        if not all(col in r for r in runs):
            continue
        curves = []
        for r in runs:
            if smooth:
                y = np.convolve(r[col], np.ones(w) / w, "valid")
                x = r["timesteps"][w - 1:]
            else:
                y, x = np.cumsum(r[col]), r["timesteps"]
            curves.append((x, y))
        if all(c[0].shape == curves[0][0].shape and np.array_equal(c[0], curves[0][0])
               for c in curves):
            x = curves[0][0]
            ys = np.stack([c[1] for c in curves])
        else:
            lo, hi = max(c[0][0] for c in curves), min(c[0][-1] for c in curves)
            x = np.linspace(lo, hi, 400) if hi > lo else np.array([lo])
            ys = np.stack([np.interp(x, cx, cy) for cx, cy in curves])
        out[metric] = {"steps": np.asarray(x, dtype=float), "mean": ys.mean(axis=0),
                       "lo": ys.min(axis=0), "hi": ys.max(axis=0), "runs": ys}
    return out


def _log_paths(value: Any) -> list[Path]:
    """One agent's logs: a path or a sequence of paths."""
    if isinstance(value, (str, Path)):
        return [Path(value)]
    return [Path(v) for v in value]


def plot_training_curves(logs: Mapping[str, Any], path: str | Path, *,
                         window: int = 20) -> Path | None:
    """Training curves of each agent: mean over its seeds and the min-max band over them.

    ``logs`` maps an agent to its ``training_log.csv`` or to a list of them,
    one per training seed (:func:`~cisopt.benchmark.evidence.training_logs`).
    Three panels: episode return and max |df| (moving means over ``window``
    episodes), and the truly unstable executed steps, cumulative over
    training (eigenvalues of the true grid; dashed: cumulative voltage
    collapses, where the logs count them) - what safe exploration means.
    Returns ``None`` when no log exists.
    """
    plt = pyplot()
    data = {}
    for name, value in logs.items():
        runs = [read_training_log(p) for p in _log_paths(value)]
        runs = [r for r in runs if r is not None]
        if runs:
            data[name] = (len(runs), training_bands(runs, window=window))
    if not data:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    handles: list[Any] = []
    panels = (("return", f"episode return ({window}-episode moving mean)"),
              ("max_abs_df", f"max |df| per episode (Hz, {window}-episode moving mean)"),
              ("truly_unstable_steps", "truly unstable executed steps,\ncumulative over "
                                       "training (eigenvalues)"))
    for k, (name, (n_seeds, bands)) in enumerate(data.items()):
        color = f"C{k}"
        what = f"mean of {n_seeds} seeds, band min-max" if n_seeds > 1 else "1 seed"
        for ax, (metric, _) in zip(axes, panels, strict=True):
            band = bands.get(metric)
            if band is None:
                continue
            ax.plot(band["steps"], band["mean"], lw=1.2, color=color)
            if n_seeds > 1:
                ax.fill_between(band["steps"], band["lo"], band["hi"], color=color, alpha=0.2,
                                lw=0)
        uns = bands.get("truly_unstable_steps")
        tail = ""
        if uns is not None:
            last = uns["runs"][:, -1]
            tail = (f"; truly unstable steps in training: {last.mean():,.0f}" if n_seeds == 1
                    else f"; truly unstable steps in training: mean {last.mean():,.0f}, "
                         f"{last.min():,.0f}-{last.max():,.0f}")
        handles.append(plt.Line2D([], [], color=color, lw=1.2, label=f"{name} ({what}{tail})"))
        col = bands.get("collapses")
        if col is not None:
            axes[2].plot(col["steps"], col["mean"], "--", lw=1.0, color=color)
            if n_seeds > 1:
                axes[2].fill_between(col["steps"], col["lo"], col["hi"], color=color,
                                     alpha=0.1, lw=0)
    for ax, (_, label) in zip(axes, panels, strict=True):
        ax.set_xlabel("environment steps")
        ax.set_ylabel(label)
    if any("collapses" in b for _, b in data.values()):
        handles.append(plt.Line2D([], [], ls="--", color="0.3",
                                  label="dashed (right panel): cumulative voltage collapses"))
    fig.suptitle("Training curves (with exploration noise): mean over training seeds, "
                 "shaded min-max over seeds")
    fig.tight_layout()
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2,
               frameon=False, fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _projection_note(data: FigureData) -> str:
    """Figs. 5-6's caption: what is drawn, and where the run's stability projections were."""
    counts = data.projection_counts
    n_stab = sum(c.get("stability", 0) for c in counts.values())
    drawn = sum(len(kinds.get("stability", ((),))[0]) for kinds in data.projections.values())
    vds = ", ".join(f"{v:g}" for v in data.slice_vds)
    lines = [f"Slices at the paper's voltages ({vds} V); a changed action whose measured vd is "
             f"within +-{data.slice_tol:g} V of a slice is drawn on it, at the slice's vd.",
             "'Stability projection': the projector moved a tentative point outside its "
             "filter's stable set (S_tau; the oracle: eigenvalues).",
             "'Guard scaling': the projector did not move it, the voltage guard scaled it "
             "toward zero power.",
             "'Limit clip': the projector moved it for the operating limits (current rating, "
             "SOC, vd range) and it was not outside S_tau (a point beyond DNN2's domain, "
             "a box around the rating, counts here).",
             f"The run made {n_stab} stability projections in all, {drawn} of them near a "
             "slice."]
    by = [f"{name} {c.get('stability', 0)}" for name, c in counts.items()
          if c.get("stability", 0)]
    if by:
        lines[-1] += " By controller: " + ", ".join(by) + "."
    empty = [f"{v:g}" for v in data.slice_vds
             if not any(np.any(np.abs(np.asarray(k.get("stability", np.zeros((0, 3)))[0])
                                      .reshape(-1, 3)[:, 0] - v) <= 1e-6)
                        for k in data.projections.values())]
    if empty:
        lines.append(f"No stability projection lies within +-{data.slice_tol:g} V of "
                     f"{', '.join(empty)} V in this run.")
    return "\n".join(lines)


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
        plot_slices(data.region, p, vds=data.slice_vds, moves=data.projections,
                    counts=data.projection_counts, resolution=121, note=_projection_note(data),
                    title="Actions the stability filters changed during the run, and why "
                          "(green stable, red unstable: eigenvalues)")
        paths.append(p)
    p = out / "fig07_roc_pr.png"
    plot_roc_pr(data.roc_truth, data.roc_probability, p, tau=data.region.tau)
    paths.append(p)
    p = plot_training_curves(data.training_logs, out / "fig08_training_curves.png")
    if p is not None:
        paths.append(p)
    p = out / "fig12_time_domain.png"
    region = data.region
    notes = {}
    for label, r in data.simulations.items():
        m = float(region.margin([r.op])[0])
        notes[label] = (f"DNN2 margin (logit \u2212 logit \u03c4) {m:+.3f}: "
                        + ("inside S_\u03c4" if m >= 0 else "outside S_\u03c4"))
    plot_simulation(data.simulations, str(p), params=region.params, notes=notes)
    paths.append(p)
    return paths
