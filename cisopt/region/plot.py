"""Figures of the stability region: (id, iq) slices and ROC/PR curves.

Matplotlib is imported lazily with the non-interactive Agg backend
(:func:`cisopt.model.plot.pyplot`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.model import VSCParams, eigen_stability, system_of
from cisopt.model.plot import pyplot
from cisopt.region.metrics import average_precision, pr_curve, roc_auc, roc_curve
from cisopt.region.region import StabilityRegion

__all__ = ["plot_slices", "plot_roc_pr", "plot_grid_dependence", "plot_certificate_slices",
           "PAPER_SLICES"]

#: The paper's four voltage levels of Figs. 5-6 (V).
PAPER_SLICES = (111.6, 151.5, 159.4, 171.5)


def plot_slices(
    region: StabilityRegion,
    path: str | Path,
    vds: Sequence[float] = PAPER_SLICES,
    *,
    scan_ops: np.ndarray | None = None,
    points: dict[str, np.ndarray] | None = None,
    projections: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    resolution: int = 161,
    i_range: tuple[float, float] = (-20.0, 20.0),
) -> Path:
    """Draw (id, iq) slices: learned boundary (DNN2 = tau), true boundary, points.

    ``scan_ops`` (scanned operating points within 1 V of a slice) are drawn as
    dots; ``points`` maps a legend label to ``(n, 3)`` points to mark;
    ``projections`` maps a method name to ``(raw, projected)`` point arrays,
    drawn as a cross, the method's marker and a connecting line (the paper's
    Figs. 5-6).
    """
    plt = pyplot()
    g = np.linspace(*i_range, resolution)
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    n = len(vds)
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.6 * rows), squeeze=False)
    for ax, vd in zip(axes.ravel(), vds, strict=False):
        ops = np.column_stack([np.full(ID.size, vd), ID.ravel(), IQ.ravel()])
        p = region.probability(ops).reshape(ID.shape)
        truth = eigen_stability(ops, region.params).margin.reshape(ID.shape)
        ax.contourf(ID, IQ, (truth > 0).astype(float), levels=[-0.5, 0.5, 1.5],
                    colors=["#f4c7c3", "#d2e8d4"], alpha=0.9)
        ax.contour(ID, IQ, truth, levels=[0.0], colors="k", linewidths=1.6)
        ax.contour(ID, IQ, p, levels=[region.tau], colors="tab:blue", linewidths=1.6,
                   linestyles="--")
        if scan_ops is not None:
            sel = np.abs(scan_ops[:, 0] - vd) <= 1.0
            ax.plot(scan_ops[sel, 1], scan_ops[sel, 2], ".", ms=1.5, color="0.45")
        for k, (label, pts) in enumerate((points or {}).items()):
            pts = np.asarray(pts)
            sel = np.abs(pts[:, 0] - vd) <= 1e-6
            ax.plot(pts[sel, 1], pts[sel, 2], "oxs^v"[k % 5], ms=6, label=label)
        for k, (label, (raw, proj)) in enumerate((projections or {}).items()):
            sel = np.abs(raw[:, 0] - vd) <= 1e-6
            if k == 0:
                ax.plot(raw[sel, 1], raw[sel, 2], "kx", ms=8,
                        label="tentative (unstable)" if vd == vds[0] else None)
            for r, q in zip(raw[sel], proj[sel], strict=True):
                ax.plot([r[1], q[1]], [r[2], q[2]], "-", lw=0.8, color=f"C{k + 2}")
            ax.plot(proj[sel, 1], proj[sel, 2], "os^Dv"[k % 5], ms=5, mfc="none",
                    color=f"C{k + 2}", label=label if vd == vds[0] else None)
        ax.set_title(f"vd = {vd:g} V")
        ax.set_xlabel("id (A)")
        ax.set_ylabel("iq (A)")
        ax.set_aspect("equal")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    handles = [
        plt.Line2D([], [], color="k", lw=1.6, label="true boundary (eigenvalues)"),
        plt.Line2D([], [], color="tab:blue", lw=1.6, ls="--",
                   label=f"learned boundary (DNN2 = {region.tau:.3g})"),
    ]
    extra, labels = axes.ravel()[0].get_legend_handles_labels()
    fig.legend(handles + extra, [h.get_label() for h in handles] + labels,
               loc="lower center", ncol=4, frameon=False)
    fig.suptitle("Stability region slices: green stable, red unstable (ground truth)")
    fig.tight_layout(rect=(0, 0.04 + 0.03 * ((2 + len(labels) + 3) // 4), 1, 0.96))
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_certificate_slices(
    cert: Any,
    path: str | Path,
    vds: Sequence[float] = PAPER_SLICES,
    *,
    region: StabilityRegion | None = None,
    resolution: int = 201,
) -> Path:
    """(id, iq) slices of a certificate: certified stable, certified unstable, unknown cells.

    Over them the true boundary (eigenvalues, black) and, given ``region``, the
    learned boundary (DNN2 = tau, blue dashed).
    """
    from matplotlib.collections import PolyCollection

    plt = pyplot()
    (i0, i1), (q0, q1) = cert.domain[1], cert.domain[2]
    gi, gq = np.linspace(i0, i1, resolution), np.linspace(q0, q1, resolution)
    ID, IQ = np.meshgrid(gi, gq, indexing="xy")
    n = len(vds)
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.8 * rows), squeeze=False)
    colors = {1: "#8fd19e", -1: "#f2a19a", 0: "#bdbdbd"}
    for ax, vd in zip(axes.ravel(), vds, strict=False):
        lo, hi, v = cert.cells_at(vd)
        for verdict, color in colors.items():
            sel = v == verdict
            quads = np.stack([np.column_stack([lo[sel, 0], lo[sel, 1]]),
                              np.column_stack([hi[sel, 0], lo[sel, 1]]),
                              np.column_stack([hi[sel, 0], hi[sel, 1]]),
                              np.column_stack([lo[sel, 0], hi[sel, 1]])], axis=1)
            ax.add_collection(PolyCollection(quads, facecolors=color, edgecolors="none"))
        ops = np.column_stack([np.full(ID.size, vd), ID.ravel(), IQ.ravel()])
        truth = eigen_stability(ops, cert.params).margin.reshape(ID.shape) - cert.sigma
        ax.contour(ID, IQ, truth, levels=[0.0], colors="k", linewidths=1.4)
        if region is not None:
            p = region.probability(ops).reshape(ID.shape)
            ax.contour(ID, IQ, p, levels=[region.tau], colors="tab:blue", linewidths=1.4,
                       linestyles="--")
        ax.set_xlim(i0, i1)
        ax.set_ylim(q0, q1)
        ax.set_title(f"vd = {vd:g} V")
        ax.set_xlabel("id (A)")
        ax.set_ylabel("iq (A)")
        ax.set_aspect("equal")
    for ax in axes.ravel()[n:]:
        ax.remove()
    handles = [
        plt.Rectangle((0, 0), 1, 1, color=colors[1], label="certified stable"),
        plt.Rectangle((0, 0), 1, 1, color=colors[-1], label="certified unstable"),
        plt.Rectangle((0, 0), 1, 1, color=colors[0], label="unknown"),
        plt.Line2D([], [], color="k", lw=1.4, label="true boundary (eigenvalues)"),
    ]
    if region is not None:
        handles.append(plt.Line2D([], [], color="tab:blue", lw=1.4, ls="--",
                                  label=f"learned boundary (DNN2 = {region.tau:.3g})"))
    fig.legend(handles, [h.get_label() for h in handles], loc="lower center", ncol=3,
               frameon=False)
    sigma = f", margin {cert.sigma:g} 1/s" if cert.sigma else ""
    fig.suptitle(f"Certified region ({system_of(cert.params)}{sigma}): "
                 "proof by cell, not by sample")
    fig.tight_layout(rect=(0, 0.09, 1, 0.96))
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_roc_pr(truth: np.ndarray, prob: np.ndarray, path: str | Path) -> Path:
    """ROC and precision-recall curves of DNN2 against the eigenvalue truth."""
    plt = pyplot()
    fpr, tpr, _ = roc_curve(truth, prob)
    prec, rec, _ = pr_curve(truth, prob)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.3))
    a.plot(fpr, tpr, color="tab:blue")
    a.plot([0, 1], [0, 1], ":", color="0.5")
    a.set_xlabel("false positive rate (unstable called stable)")
    a.set_ylabel("true positive rate")
    a.set_title(f"ROC, AUC = {roc_auc(truth, prob):.5f}")
    b.plot(rec, prec, color="tab:orange")
    b.set_xlabel("recall (stable)")
    b.set_ylabel("precision")
    b.set_title(f"PR, AP = {average_precision(truth, prob):.5f}")
    b.set_ylim(min(0.9, float(prec.min())), 1.001)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_grid_dependence(path: str | Path, params: VSCParams | None = None, *,
                         lgs: tuple[float, ...] = (12e-3, 17e-3, 22e-3, 27e-3, 32e-3),
                         vds: tuple[float, ...] = (150.0, 175.0), n: int = 121,
                         regions: dict[str, Any] | None = None) -> Path:
    """How the stability region moves with the grid: the true boundary for each ``Lg``.

    One panel per ``vd``: the eigenvalue boundary ``max Re lambda = 0`` in
    (id, iq) for each grid inductance of ``lgs`` (solid), and, for each of
    ``regions`` (``{label: StabilityRegion or GridAdaptiveRegion}``), its learned boundary
    (dashed; an adaptive region conditioned on each ``Lg``, a fixed one once).
    """
    from cisopt.region.region import GridAdaptiveRegion

    params = params or VSCParams()
    plt = pyplot()
    g = np.linspace(-20.0, 20.0, n)
    ID, IQ = np.meshgrid(g, g)
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, len(vds), figsize=(5.2 * len(vds), 4.8), squeeze=False)
    fixed_styles = [("k", "--"), ("tab:red", ":"), ("tab:purple", "-.")]
    styles: dict[str, tuple[str, str]] = {}
    for name, reg in (regions or {}).items():
        if not isinstance(reg, GridAdaptiveRegion):
            styles[name] = fixed_styles[len(styles) % len(fixed_styles)]
    for ax, vd in zip(axes[0], vds, strict=True):
        ops = np.column_stack([np.full(ID.size, vd), ID.ravel(), IQ.ravel()])
        for k, lg in enumerate(lgs):
            c = cmap(k / max(len(lgs) - 1, 1))
            m = eigen_stability(ops, params.replace(Lg=lg)).margin.reshape(ID.shape)
            ax.contour(ID, IQ, m, levels=[0.0], colors=[c], linewidths=1.6)
            ax.plot([], [], color=c, label=f"truth, Lg = {1e3 * lg:g} mH")
            for name, reg in (regions or {}).items():
                if isinstance(reg, GridAdaptiveRegion):
                    z, col, ls = reg.at(lg).margin(ops), c, "--"
                elif k == 0:
                    (col, ls), z = styles[name], reg.margin(ops)
                else:
                    continue
                z = np.where(np.isfinite(z), z, -50.0).reshape(ID.shape)
                ax.contour(ID, IQ, z, levels=[0.0], colors=[col], linewidths=1.2,
                           linestyles=ls)
        for name, reg in (regions or {}).items():
            col, ls = styles.get(name, ("grey", "--"))
            extra = " (per Lg, in its colour)" if isinstance(reg, GridAdaptiveRegion) else ""
            ax.plot([], [], color=col, ls=ls, label=f"learned: {name}{extra}")
        ax.set_title(f"vd = {vd:g} V (stable: above / left of each line)", fontsize=10)
        ax.set_xlabel("id (A)")
        ax.set_ylabel("iq (A)")
        ax.set_aspect("equal")
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle("The converter-grid stability boundary moves with the grid inductance")
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
