"""Figures of the physics layer: slice shapes and time-domain waveforms.

The model computes and returns data (:func:`~cisopt.model.shape.slice_shape`,
:func:`~cisopt.model.simulate.simulate`); the functions here take those
results and draw. Matplotlib is imported lazily, with the non-interactive
Agg backend (:func:`pyplot`), so importing this module costs nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cisopt.model.params import VSCParams
from cisopt.model.shape import SliceShape
from cisopt.model.simulate import SimulationResult
from cisopt.model.stability import eigen_stability

__all__ = ["pyplot", "plot_shapes", "plot_simulation", "simulation_rates", "simulation_text",
           "fit_window"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_shapes(shapes: list[SliceShape], path: str, title: str = "") -> str:
    """Slices coloured by the critical mode's frequency on the unstable cells."""
    from matplotlib.colors import LogNorm

    plt = pyplot()
    n = len(shapes)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.4), squeeze=False)
    im = None
    for ax, sh in zip(axes[0], shapes, strict=True):
        g = sh.grid
        f = np.where(sh.stable, np.nan, np.maximum(sh.critical_hz, 0.01))
        im = ax.pcolormesh(g, g, f, shading="nearest", cmap="viridis",
                           norm=LogNorm(vmin=0.01, vmax=1000.0))
        ax.contour(g, g, sh.stable.astype(float), levels=[0.5], colors="k", linewidths=1.2)
        ax.set_title(f"vd = {sh.vd:g} V\nstable {100 * sh.stable_fraction:.1f} %, "
                     f"non-convexity {sh.nonconvexity:.3f}", fontsize=9)
        ax.set_xlabel("id (A)")
        ax.set_ylabel("iq (A)")
        ax.set_aspect("equal")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label="critical mode frequency (Hz), unstable cells",
                     shrink=0.85)
    fig.suptitle(title or "Stable set (white) and the mode that goes unstable")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def fit_window(result: SimulationResult) -> tuple[float, float]:
    """The time window ``(t0, t1)`` (s) :attr:`SimulationResult.growth_rate` is fitted over.

    :func:`~cisopt.model.simulate.envelope_rate`: the second half of the run.
    """
    t = np.asarray(result.t, dtype=float)
    return float(0.5 * t[-1]), float(t[-1])


def simulation_rates(result: SimulationResult, params: VSCParams) -> dict[str, float]:
    """What the linearization at ``result.op`` says, next to the fitted envelope rate.

    Returns ``max_re`` (max Re lambda of the closed loop, 1/s), ``decay_rate``
    (``-max_re``: the eigenvalue margin, > 0 decays), ``critical_hz`` (the
    frequency of that mode), ``fit_rate`` (the fitted growth rate of the
    current envelope, 1/s) and ``fit_t0``, ``fit_t1`` (its window, s).
    """
    eig = eigen_stability([result.op], params)
    t0, t1 = fit_window(result)
    return {"max_re": float(-eig.margin[0]), "decay_rate": float(eig.margin[0]),
            "critical_hz": float(eig.critical_hz[0]), "fit_rate": float(result.growth_rate),
            "fit_t0": t0, "fit_t1": t1}


def simulation_text(result: SimulationResult, params: VSCParams | None = None) -> str:
    """The annotation of one run: the eigenvalue decay rate (given ``params``), then the fit."""
    t0, t1 = fit_window(result)
    fit = (f"fitted envelope rate over t = {t0:g}-{t1:g} s: {result.growth_rate:+.4f} 1/s "
           "(a fit, not the eigenvalue)"
           if np.isfinite(result.growth_rate) else
           f"no envelope fit over t = {t0:g}-{t1:g} s")
    if params is None:
        return fit
    r = simulation_rates(result, params)
    verdict = "stable: decays" if r["max_re"] < 0 else "unstable: grows"
    tc = abs(1.0 / r["max_re"]) if r["max_re"] != 0 else float("inf")
    return (f"linearization: max Re \u03bb = {r['max_re']:+.4f} 1/s at {r['critical_hz']:.2f} Hz"
            f"\n({verdict}, time constant {tc:.3g} s; margin \u2212max Re \u03bb = "
            f"{r['decay_rate']:+.4f} 1/s)\n{fit}")


def plot_simulation(results: dict[str, SimulationResult], path: str, *,
                    window: float = 0.06, params: VSCParams | None = None,
                    notes: dict[str, str] | None = None) -> str:
    """Three-phase PCC voltage and converter current (start and end of each run).

    One column per labelled result (e.g. ``{"raw": ..., "projected": ...}``):
    the current over the whole run on top, then the last ``window`` seconds of
    the three-phase voltage and current. Each column says what the
    linearization at its point says (max Re lambda and the margin, given the
    system's ``params``: :func:`simulation_rates`) and, labelled as a fit
    with its window, the fitted envelope rate; ``notes`` adds a line per label.
    """
    plt = pyplot()
    n = len(results)
    width = max(6.4 * n, 8.0)
    fig, axes = plt.subplots(3, n, figsize=(width, 9.0), squeeze=False)
    for j, (label, r) in enumerate(results.items()):
        a0, a1, a2 = axes[:, j]
        a0.plot(r.t, r.i_dq[:, 0], lw=0.8, label="id")
        a0.plot(r.t, r.i_dq[:, 1], lw=0.8, label="iq")
        extra = f"\n{notes[label]}" if notes and label in notes else ""
        a0.set_title(f"{label}: (vd, id, iq) = ({r.op[0]:.1f} V, {r.op[1]:.2f} A, "
                     f"{r.op[2]:.2f} A)\n{simulation_text(r, params)}{extra}", fontsize=8.5)
        a0.set_xlabel("t (s)")
        a0.set_ylabel("dq current (A)")
        a0.legend(fontsize=8, loc="upper right")
        sel = r.t >= r.t[-1] - window
        for k, ph in enumerate("abc"):
            a1.plot(r.t[sel], r.v_abc[sel, k], lw=0.9, label=f"v{ph}")
            a2.plot(r.t[sel], r.i_abc[sel, k], lw=0.9, label=f"i{ph}")
        a1.set_ylabel("PCC voltage (V)")
        a2.set_ylabel("converter current (A)")
        a2.set_xlabel("t (s)")
        a1.set_title(f"last {1e3 * window:.0f} ms", fontsize=9)
        a1.legend(fontsize=8, loc="upper right")
        a2.legend(fontsize=8, loc="upper right")
    fig.suptitle("Nonlinear time-domain model after a small kick\n"
                 "(current and/or PLL angle)" if n == 1 else
                 "Nonlinear time-domain model after a small kick (current and/or PLL angle)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
