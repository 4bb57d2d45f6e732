"""The shape of the stable set on (id, iq) slices: how hard a system is for a projector.

For a slice at fixed vd the box ``[-20, 20]^2`` A is gridded and labelled by
eigenvalues; :func:`slice_shape` reports

* the **stable fraction** of the box;
* a **non-convexity score**: the unstable share of the convex hull of the
  stable cells (0 for a convex stable set such as a half-plane);
* the number of connected **stable and unstable pieces** (4-connectivity);
* which **mode** goes unstable where: the frequency of the rightmost
  eigenvalue on the unstable cells (the share per frequency band).

A projector onto a convex, single-piece set has one local minimum; holes,
several pieces or a non-convex boundary are where bisection, the NLP and the
linearized QP part ways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, Delaunay, QhullError

from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability

__all__ = ["SliceShape", "slice_shape", "mask_shape"]


@dataclass(frozen=True)
class SliceShape:
    """Shape figures of one slice (see the module doc)."""

    vd: float
    stable_fraction: float
    nonconvexity: float
    stable_pieces: int
    unstable_pieces: int
    mode_bands: dict[str, float]
    grid: np.ndarray  # (n, n) id values
    stable: np.ndarray  # (n, n) bool
    critical_hz: np.ndarray  # (n, n)


_BANDS = ((0.0, 0.5, "static (< 0.5 Hz)"), (0.5, 20.0, "0.5-20 Hz"),
          (20.0, 200.0, "20-200 Hz"), (200.0, np.inf, ">= 200 Hz"))


def slice_shape(vd: float, params: VSCParams | None = None, *, resolution: int = 161,
                i_range: tuple[float, float] = (-20.0, 20.0)) -> SliceShape:
    """Label the (id, iq) slice at ``vd`` and measure its shape."""
    g = np.linspace(*i_range, resolution)
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    ops = np.column_stack([np.full(ID.size, float(vd)), ID.ravel(), IQ.ravel()])
    res = eigen_stability(ops, params)
    stable = res.stable.reshape(ID.shape)
    crit = res.critical_hz.reshape(ID.shape)
    nonconvex, n_st, n_un = mask_shape(stable, g)
    bands = {}
    un = ~stable
    for lo, hi, name in _BANDS:
        bands[name] = float(((crit >= lo) & (crit < hi) & un).sum() / max(1, un.sum()))
    return SliceShape(vd=float(vd), stable_fraction=float(stable.mean()),
                      nonconvexity=nonconvex, stable_pieces=int(n_st),
                      unstable_pieces=int(n_un), mode_bands=bands, grid=g, stable=stable,
                      critical_hz=crit)


def mask_shape(stable: np.ndarray, g: np.ndarray) -> tuple[float, int, int]:
    """``(non-convexity, stable pieces, unstable pieces)`` of a boolean mask on grid ``g``."""
    ID, IQ = np.meshgrid(g, g, indexing="xy")
    _, n_st = ndimage.label(stable)
    _, n_un = ndimage.label(~stable)
    pts = np.column_stack([ID[stable], IQ[stable]])
    nonconvex = 0.0
    if len(pts) >= 3:
        try:
            hull = ConvexHull(pts)
            tri = Delaunay(pts[hull.vertices])
            inside = tri.find_simplex(np.column_stack([ID.ravel(), IQ.ravel()])) >= 0
            inside = inside.reshape(ID.shape)
            nonconvex = float((inside & ~stable).sum() / max(1, inside.sum()))
        except QhullError:  # all stable cells on a line
            nonconvex = 0.0
    return nonconvex, int(n_st), int(n_un)
