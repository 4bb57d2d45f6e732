"""`oracle`: the white-box yardstick - nearest *truly* stable admissible point.

Ground truth instead of DNN2: an operating point is stable when every
closed-loop eigenvalue has ``Re < -margin`` (batched eigenvalues of the
converter-grid model, :func:`cisopt.model.eigen_stability`). The
nearest such point in A_op at the measured vd is found by the dense polar
search of :mod:`cisopt.projection.reference` (rays, bisection along each ray,
angular refinement). Slow by design (thousands of eigen-solves per point);
it measures what the learned filters give up or get wrong.
"""

from __future__ import annotations

import numpy as np

from cisopt.model import GridFollowingVSC, eigen_stability
from cisopt.projection.base import Bounds, Guarantee, HookResult, Projector
from cisopt.projection.reference import dense_polar_projection

__all__ = ["OracleProjector"]


class OracleProjector(Projector):
    """Nearest truly stable point (eigenvalues) in A_op.

    Args:
        region, limits, tau: See :class:`~cisopt.projection.base.Projector`
            (the region supplies the system parameters; its DNN2 is not used).
        margin: Required stability margin ``-max Re(lambda)`` (1/s).
        n_angles: Rays of the polar search.

    Example:
        >>> r = OracleProjector().project_currents([(171.5, 18.0, -8.7)])
        >>> bool(r.distance[0] > 0)
        True
    """

    name = "oracle"
    guarantee = Guarantee.TRUTH
    fallback_method = None

    def __init__(self, *args, margin: float = 1e-3, n_angles: int = 90, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.eig_margin = float(margin)
        self.n_angles = int(n_angles)
        self._model = GridFollowingVSC(self.region.params)

    def _region_changed(self) -> None:
        # the oracle's truth is the system of its region (an informed filter's true grid)
        self._model = GridFollowingVSC(self.region.params)

    def stability_margin(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Eigenvalue margin ``-max Re(lambda)`` beyond the required ``margin`` (1/s)."""
        ops = np.column_stack([vd, i])
        return eigen_stability(ops, model=self._model).margin - self.eig_margin

    def stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Ground truth: every closed-loop eigenvalue has ``Re < -margin``."""
        ops = np.column_stack([vd, i])
        return eigen_stability(ops, model=self._model).margin > self.eig_margin

    def target_stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """A moved point: the same eigenvalue test (``margin`` is its margin, 1/s)."""
        return self.stable(vd, i)

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        for k in range(n):
            bk = b[k]

            def admissible(pts: np.ndarray, bk: Bounds = bk) -> np.ndarray:
                res = bk.contains(pts)
                if res.any():
                    res[res] = self.stable(np.full(int(res.sum()), bk.vd[0]), pts[res])
                return res

            r_max = np.hypot(*i_u[k]) + self.limits.i_max
            x, e = dense_polar_projection(admissible, i_u[k], r_max, n_angles=self.n_angles,
                                          n_radii=40, n_bisect=20)
            evals[k] = e
            if x is None:
                ok[k], reason[k] = False, "oracle: no truly stable point in A_op"
            else:
                out[k] = x
        return HookResult(out, ok, evals, iters, reason)
