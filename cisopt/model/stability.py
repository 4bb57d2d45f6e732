"""Ground-truth small-signal stability by eigenvalues of the closed loop.

The converter-grid system is stable at an operating point when every
eigenvalue of its closed-loop state matrix lies in the open left half plane.
The margin is ``-max Re(lambda)`` (1/s, positive on the stable side) and the
critical mode is the eigenvalue with the largest real part; its frequency
``|Im lambda| / (2 pi)`` is in the dq frame (a dq mode at f appears in the
phase quantities at f0 +/- f).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cisopt.model.params import VSCParams
from cisopt.model.vsc import GridFollowingVSC, as_operating_points
from cisopt.types import BoolArray, ComplexArray, FloatArray

__all__ = ["EigenResult", "eigen_stability"]

_CHUNK = 20_000


@dataclass(frozen=True)
class EigenResult:
    """Eigenvalue stability of a batch of operating points.

    Attributes:
        ops: Operating points ``(n, 3)``: vd (V), id (A), iq (A).
        stable: ``True`` where all closed-loop poles have ``Re < 0``.
        margin: ``-max Re(lambda)`` (1/s); positive on the stable side.
        critical_hz: dq-frame frequency of the critical mode (Hz).
        critical: The critical eigenvalue itself (1/s).
        poles: All closed-loop poles, shape ``(n, nx)``, if requested.
    """

    ops: FloatArray
    stable: BoolArray
    margin: FloatArray
    critical_hz: FloatArray
    critical: ComplexArray
    poles: ComplexArray | None = None

    def __len__(self) -> int:
        return int(self.stable.shape[0])


def eigen_stability(
    ops: object,
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
    return_poles: bool = False,
) -> EigenResult:
    """Label operating points by the eigenvalues of the closed loop.

    The state matrices are stacked into one ``(n, nx, nx)`` array and solved
    in one batched ``numpy.linalg.eigvals`` call (in chunks of 20,000 points
    to bound memory).

    Args:
        ops: ``(n, 3)`` array of (vd, id, iq), or one point.
        params: System parameters (ignored when ``model`` is given).
        model: A prebuilt model, to reuse across calls.
        return_poles: Also return every pole (memory: ``n * nx`` complex).

    Example:
        >>> r = eigen_stability([(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
        >>> r.stable.tolist()
        [False, True]
    """
    ops = as_operating_points(ops)
    model = model if model is not None else GridFollowingVSC(params)
    n = ops.shape[0]
    margin = np.empty(n)
    crit = np.empty(n, dtype=complex)
    poles = np.empty((n, model.nx_closed), dtype=complex) if return_poles else None
    for start in range(0, n, _CHUNK):
        sl = slice(start, min(n, start + _CHUNK))
        ev = np.linalg.eigvals(model.closed_loop_matrix(ops[sl]))
        k = np.argmax(ev.real, axis=1)
        c = ev[np.arange(ev.shape[0]), k]
        crit[sl] = c
        margin[sl] = -c.real
        if poles is not None:
            poles[sl] = ev
    return EigenResult(
        ops=ops,
        stable=margin > 0.0,
        margin=margin,
        critical_hz=np.abs(crit.imag) / (2.0 * np.pi),
        critical=crit,
        poles=poles,
    )
