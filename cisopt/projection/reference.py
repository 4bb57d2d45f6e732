"""Dense polar-grid projection: the independent reference and the oracle's engine.

For one tentative point ``i_u`` and a black-box admissibility test, rays are
cast from ``i_u`` at ``n_angles`` directions; along each ray the first
admissible radius of a grid is refined by bisection; the best ray is then
refined in angle. All evaluations of one stage go through one batched call.
The result is the nearest admissible point up to the angular resolution
(relative error ~1e-4 for a smooth boundary), assuming the admissible set
seen along a ray starts at its first admissible grid point.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["dense_polar_projection"]


def _ray_search(
    admissible: Callable[[np.ndarray], np.ndarray],
    i_u: np.ndarray,
    angles: np.ndarray,
    r_max: float,
    n_radii: int,
    n_bisect: int,
) -> tuple[np.ndarray, int]:
    d = np.column_stack([np.cos(angles), np.sin(angles)])
    r = np.linspace(0.0, r_max, n_radii)[1:]
    pts = i_u + r[None, :, None] * d[:, None, :]
    ok = admissible(pts.reshape(-1, 2)).reshape(len(angles), len(r))
    evals = pts.shape[0] * pts.shape[1]
    first = np.where(ok.any(axis=1), ok.argmax(axis=1), -1)
    hi = np.where(first >= 0, r[np.maximum(first, 0)], np.inf)
    lo = np.where(first > 0, r[np.maximum(first - 1, 0)], 0.0)
    has = np.isfinite(hi)
    for _ in range(n_bisect):
        if not has.any():
            break
        mid = 0.5 * (lo + hi)
        m_ok = np.zeros(len(angles), dtype=bool)
        m_ok[has] = admissible(i_u + mid[has, None] * d[has])
        evals += int(has.sum())
        hi = np.where(has & m_ok, mid, hi)
        lo = np.where(has & ~m_ok, mid, lo)
    return hi, evals


def dense_polar_projection(
    admissible: Callable[[np.ndarray], np.ndarray],
    i_u: np.ndarray,
    r_max: float,
    *,
    n_angles: int = 180,
    n_radii: int = 60,
    n_bisect: int = 30,
    refine: int = 2,
) -> tuple[np.ndarray | None, int]:
    """Nearest admissible point to ``i_u`` (2,) within ``r_max``; ``(None, evals)`` if none.

    ``admissible`` maps ``(m, 2)`` currents to a boolean ``(m,)``.
    """
    if admissible(i_u[None])[0]:
        return i_u.copy(), 1
    angles = np.linspace(0, 2 * np.pi, n_angles, endpoint=False)
    dist, evals = _ray_search(admissible, i_u, angles, r_max, n_radii, n_bisect)
    if not np.isfinite(dist).any():
        return None, evals + 1
    width = 2 * np.pi / n_angles
    for _ in range(refine):
        k = int(np.argmin(dist))
        best_a, best_d = angles[k], dist[k]
        angles = best_a + np.linspace(-width, width, 21)
        # refine radii: search near the best distance only
        d2, e2 = _ray_search(admissible, i_u, angles, min(r_max, 2.0 * best_d + 1e-9), 24,
                             n_bisect)
        evals += e2
        dist = np.where(np.isfinite(d2), d2, np.inf)
        if not np.isfinite(dist).any() or dist.min() > best_d:
            angles = np.array([best_a])
            dist = np.array([best_d])
        width /= 10
    k = int(np.argmin(dist))
    return i_u + dist[k] * np.array([np.cos(angles[k]), np.sin(angles[k])]), evals + 1
