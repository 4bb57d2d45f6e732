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
           "PAPER_SLICES", "MOVE_STYLES", "rates_at_threshold", "slice_grid"]

#: The paper's four voltage levels of Figs. 5-6 (V).
PAPER_SLICES = (111.6, 151.5, 159.4, 171.5)


def slice_grid(n: int) -> tuple[int, int]:
    """``(rows, cols)`` of the panels of ``n`` slices: one row up to three, then 2x2, then 3 wide.

    Panels past ``n`` in the last row are removed from the figure, so no empty
    panel is left.
    """
    n = max(int(n), 1)
    cols = n if n <= 3 else (2 if n == 4 else 3)
    return int(np.ceil(n / cols)), cols


def _slice_axes(plt: Any, n: int, width: float, height: float) -> tuple[Any, list[Any]]:
    """A figure with :func:`slice_grid` panels for ``n`` slices, the unused ones removed."""
    rows, cols = slice_grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.remove()
    return fig, flat[:n]


#: How :func:`plot_slices` draws each kind of ``moves``: (tentative marker, its
#: colour, line style, line width, executed marker size, legend text).
MOVE_STYLES: dict[str, tuple[str, str, str, float, float, str]] = {
    "stability": ("x", "k", "-", 1.0, 6.0,
                  "stability projection: tentative point outside S_tau (x) to executed (solid)"),
    "limits": ("+", "0.35", "--", 0.7, 4.0,
               "limit clip: beyond the operating limits, not outside S_tau (+) to executed "
               "(dashed)"),
    "guard": (".", "0.55", ":", 0.6, 3.0,
              "voltage-guard scaling: inside S_tau, not moved by the projector (.) to executed "
              "(dotted)"),
}


def plot_slices(
    region: StabilityRegion,
    path: str | Path,
    vds: Sequence[float] = PAPER_SLICES,
    *,
    scan_ops: np.ndarray | None = None,
    points: dict[str, np.ndarray] | None = None,
    projections: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    moves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] | None = None,
    counts: dict[str, dict[str, int]] | None = None,
    title: str | None = None,
    note: str | None = None,
    resolution: int = 161,
    i_range: tuple[float, float] = (-20.0, 20.0),
) -> Path:
    """Draw (id, iq) slices: learned boundary (DNN2 = tau), true boundary, points.

    ``scan_ops`` (scanned operating points within 1 V of a slice) are drawn as
    dots; ``points`` maps a legend label to ``(n, 3)`` points to mark;
    ``projections`` maps a method name to ``(raw, projected)`` point arrays,
    drawn as a cross, the method's marker and a connecting line (the paper's
    Figs. 5-6); a tentative point is called *outside S_tau* in the legend only
    where DNN2 puts it there (a grey cross otherwise).

    ``moves`` maps a controller to ``{kind: (raw, executed)}`` with the kinds
    of :data:`MOVE_STYLES` (``stability``, ``limits``, ``guard``: why its
    filter changed each action), drawn in the controller's colour in each
    kind's style; ``counts`` (``{controller: {kind: n, "total": n}}``) adds
    the whole run's numbers to the legend. ``title`` replaces the figure's
    title; ``note`` is printed under the legend. Only the ``len(vds)`` panels
    are drawn (:func:`slice_grid`).
    """
    plt = pyplot()
    g = np.linspace(*i_range, resolution)
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    n = len(vds)
    fig, axes = _slice_axes(plt, n, 5.2, 4.6)
    proj_labels: dict[str, Any] = {}
    for ax, vd in zip(axes, vds, strict=True):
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
            raw, proj = np.asarray(raw, float), np.asarray(proj, float)
            sel = np.abs(raw[:, 0] - vd) <= 1e-6
            if k == 0 and sel.any():
                out = region.margin(raw[sel], validate=False) < 0
                for mask, color, text in ((out, "k", "tentative, outside S_tau (DNN2 < tau)"),
                                          (~out, "0.5", "tentative, inside S_tau")):
                    if mask.any():
                        h, = ax.plot(raw[sel][mask, 1], raw[sel][mask, 2], "x", ms=8,
                                     color=color)
                        proj_labels.setdefault(text, h)
            for r, q in zip(raw[sel], proj[sel], strict=True):
                ax.plot([r[1], q[1]], [r[2], q[2]], "-", lw=0.8, color=f"C{k + 2}")
            h, = ax.plot(proj[sel, 1], proj[sel, 2], "os^Dv"[k % 5], ms=5, mfc="none",
                         color=f"C{k + 2}")
            proj_labels.setdefault(label, h)
        _draw_moves(ax, vd, moves or {})
        ax.set_title(_slice_title(vd, moves), fontsize=10)
        ax.set_xlabel("id (A)")
        ax.set_ylabel("iq (A)")
        ax.set_aspect("equal")
    handles = [
        plt.Line2D([], [], color="k", lw=1.6, label="true boundary (eigenvalues)"),
        plt.Line2D([], [], color="tab:blue", lw=1.6, ls="--",
                   label=f"learned boundary (DNN2 = {region.tau:.3g})"),
    ]
    for label in (points or {}):
        for h in axes[0].get_lines():
            if h.get_label() == label:
                handles.append(h)
                break
    handles += [h.__class__([], [], **_line_style(h), label=t) for t, h in proj_labels.items()]
    if moves:
        for mk, col, ls, lw, _, text in MOVE_STYLES.values():
            handles.append(plt.Line2D([], [], color=col, marker=mk, ls=ls, lw=lw, label=text))
        for k, name in enumerate(moves):
            c = (counts or {}).get(name)
            extra = (f": {c.get('stability', 0)} stability / {c.get('limits', 0)} limits / "
                     f"{c.get('guard', 0)} guard of {c.get('total', 0)} changed actions "
                     "(whole run)") if c else ""
            handles.append(plt.Line2D([], [], color=f"C{k + 2}", marker="os^Dv"[k % 5],
                                      mfc="none", ls="-", label=name + extra))
    ncol = 1 if moves else min(4, max(2, n))
    fig.suptitle(title or "Stability region slices: green stable, red unstable (ground truth)")
    fig.tight_layout(rect=(0, 0, 1, 0.95 if slice_grid(n)[0] > 1 else 0.92))
    _legend_and_note(fig, handles, ncol, note, fontsize=8 if moves else 10)
    path = Path(path)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _legend_and_note(fig: Any, handles: list[Any], ncol: int, note: str | None, *,
                     fontsize: float = 10) -> None:
    """A figure legend under the panels, and ``note`` under the legend."""
    leg = fig.legend(handles, [h.get_label() for h in handles], loc="upper center",
                     bbox_to_anchor=(0.5, 0.0), ncol=ncol, frameon=False, fontsize=fontsize)
    if note:
        fig.canvas.draw()
        bb = leg.get_window_extent().transformed(fig.transFigure.inverted())
        fig.text(0.5, bb.y0 - 0.005, note, ha="center", va="top", fontsize=8)


def _line_style(h: Any) -> dict[str, Any]:
    """The drawing style of a ``Line2D`` (colour, marker, line), for a legend proxy."""
    return {"color": h.get_color(), "marker": h.get_marker(), "ls": h.get_linestyle(),
            "mfc": h.get_markerfacecolor(), "ms": h.get_markersize()}


def _slice_title(vd: float, moves: dict[str, dict[str, tuple]] | None) -> str:
    """A panel's title: its vd, and with ``moves`` how many of each kind it shows."""
    if not moves:
        return f"vd = {vd:g} V"
    n = dict.fromkeys(MOVE_STYLES, 0)
    for kinds in moves.values():
        for kind, (raw, _) in kinds.items():
            raw = np.asarray(raw, dtype=float).reshape(-1, 3)
            n[kind] = n.get(kind, 0) + int(np.sum(np.abs(raw[:, 0] - vd) <= 1e-6))
    return (f"vd = {vd:g} V: {n['stability']} stability projections,\n"
            f"{n['limits']} limit clips, {n['guard']} guard scalings")


def _draw_moves(ax: Any, vd: float, moves: dict[str, dict[str, tuple]]) -> None:
    """Draw the changed actions of each controller at ``vd`` (:data:`MOVE_STYLES`)."""
    from matplotlib.collections import LineCollection

    order = ("guard", "limits", "stability")  # the projections on top
    for kind in order:
        mk, col, ls, lw, ms, _ = MOVE_STYLES[kind]
        for k, kinds in enumerate(moves.values()):
            if kind not in kinds or not len(kinds[kind][0]):
                continue
            raw, ex = (np.asarray(a, float) for a in kinds[kind])
            sel = np.abs(raw[:, 0] - vd) <= 1e-6
            if not sel.any():
                continue
            c = f"C{k + 2}"
            z = {"guard": 2, "limits": 3, "stability": 4}[kind]
            segs = np.stack([raw[sel][:, 1:], ex[sel][:, 1:]], axis=1)
            ax.add_collection(LineCollection(segs, colors=c, linestyles=ls, linewidths=lw,
                                             alpha=0.8 if kind == "stability" else 0.55,
                                             zorder=z))
            ax.plot(raw[sel, 1], raw[sel, 2], mk, color=col, ms=ms + 1, zorder=z)
            ax.plot(ex[sel, 1], ex[sel, 2], "os^Dv"[k % 5], ms=ms, mfc="none", color=c,
                    zorder=z)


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
    fig, axes = _slice_axes(plt, n, 5.2, 4.8)
    colors = {1: "#8fd19e", -1: "#f2a19a", 0: "#bdbdbd"}
    for ax, vd in zip(axes, vds, strict=True):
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
    handles = [
        plt.Rectangle((0, 0), 1, 1, color=colors[1], label="certified stable"),
        plt.Rectangle((0, 0), 1, 1, color=colors[-1], label="certified unstable"),
        plt.Rectangle((0, 0), 1, 1, color=colors[0], label="unknown"),
        plt.Line2D([], [], color="k", lw=1.4, label="true boundary (eigenvalues)"),
    ]
    if region is not None:
        handles.append(plt.Line2D([], [], color="tab:blue", lw=1.4, ls="--",
                                  label=f"learned boundary (DNN2 = {region.tau:.3g})"))
    sigma = f", margin {cert.sigma:g} 1/s" if cert.sigma else ""
    fig.suptitle(f"Certified region ({system_of(cert.params)}{sigma}): "
                 "proof by cell, not by sample")
    fig.tight_layout(rect=(0, 0, 1, 0.95 if slice_grid(n)[0] > 1 else 0.92))
    _legend_and_note(fig, handles, 3, None)
    path = Path(path)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def rates_at_threshold(truth: np.ndarray, prob: np.ndarray, tau: float) -> dict[str, float]:
    """The classifier "stable where ``prob >= tau``" against ``truth``: its ROC and PR point.

    Returns ``fpr`` (truly unstable called stable, over the unstable),
    ``tpr`` = ``recall`` (truly stable called stable, over the stable) and
    ``precision`` (truly stable over those called stable; 1 when none is),
    and the counts ``tp``, ``fp``, ``stable``, ``unstable``.
    """
    truth = np.asarray(truth, dtype=bool)
    called = np.asarray(prob, dtype=float) >= tau
    tp = int(np.sum(called & truth))
    fp = int(np.sum(called & ~truth))
    pos, neg = int(truth.sum()), int((~truth).sum())
    tpr = tp / pos if pos else float("nan")
    return {"fpr": fp / neg if neg else float("nan"), "tpr": tpr, "recall": tpr,
            "precision": tp / (tp + fp) if tp + fp else 1.0,
            "tp": tp, "fp": fp, "stable": pos, "unstable": neg}


def plot_roc_pr(truth: np.ndarray, prob: np.ndarray, path: str | Path, *,
                tau: float | None = None) -> Path:
    """ROC and precision-recall curves of DNN2 against the eigenvalue truth.

    With ``tau`` (the region's threshold) the operating point of the filter,
    "stable where DNN2 >= tau", is marked on both curves
    (:func:`rates_at_threshold`).
    """
    plt = pyplot()
    fpr, tpr, _ = roc_curve(truth, prob)
    prec, rec, _ = pr_curve(truth, prob)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.3))
    a.plot(fpr, tpr, color="tab:blue", label="DNN2")
    a.plot([0, 1], [0, 1], ":", color="0.5", label="chance")
    a.set_xlabel("false positive rate (unstable called stable)")
    a.set_ylabel("true positive rate (stable called stable)")
    a.set_title(f"ROC, AUC = {roc_auc(truth, prob):.5f}")
    b.plot(rec, prec, color="tab:orange", label="DNN2")
    b.set_xlabel("recall (stable)")
    b.set_ylabel("precision (stable)")
    b.set_title(f"PR, AP = {average_precision(truth, prob):.5f}")
    lo = min(0.9, float(prec.min()))
    if tau is not None:
        r = rates_at_threshold(truth, prob, tau)
        a.plot([r["fpr"]], [r["tpr"]], "o", ms=8, mfc="none", mew=2, color="k",
               label=f"at tau = {tau:.4g}: FPR {r['fpr']:.4f} ({r['fp']:,} of "
                     f"{r['unstable']:,} unstable\ncalled stable), TPR {r['tpr']:.4f}")
        b.plot([r["recall"]], [r["precision"]], "o", ms=8, mfc="none", mew=2, color="k",
               label=f"at tau = {tau:.4g}: recall {r['recall']:.4f}, precision "
                     f"{r['precision']:.4f}")
        lo = min(lo, r["precision"] - 0.01)
        # inset: the corner the operating point sits in
        ins = a.inset_axes((0.42, 0.1, 0.52, 0.5))
        ins.plot(fpr, tpr, color="tab:blue")
        ins.plot([r["fpr"]], [r["tpr"]], "o", ms=7, mfc="none", mew=2, color="k")
        span = max(0.01, 3 * r["fpr"])
        ins.set_xlim(-0.05 * span, span)
        ins.set_ylim(max(0.0, min(0.99, r["tpr"] - 0.01)), 1.0005)
        ins.tick_params(labelsize=7)
        ins.set_title("zoom on the corner", fontsize=7)
    a.legend(fontsize=8, loc="lower right" if tau is None else "center right",
             bbox_to_anchor=None if tau is None else (1.0, 0.75))
    b.legend(fontsize=8, loc="lower left")
    b.set_ylim(lo, 1.001)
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
