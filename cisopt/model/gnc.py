r"""The generalized Nyquist criterion (GNC) on the impedance ratio.

Loop: ``L(s) = Zg,dq(s) Zdq(s)^-1`` (paper eq. Le). The closed converter-grid
system is stable iff the eigenloci ``lambda_i(L(j w))`` over ``w`` in
``(-inf, inf)`` encircle ``-1`` counter-clockwise exactly ``P`` times, ``P``
the number of right-half-plane poles of ``L`` (here: of the converter
admittance, i.e. of the converter against a stiff voltage; ``Zg`` has no
poles, and behind the LCL filter only the stable poles of a damped passive
circuit). ``Zg`` is the network seen from the PCC
(:func:`cisopt.model.impedance.grid_impedance`).

:func:`gnc_full` counts the encirclements through the determinant
``Delta(jw) = det(I + L(jw)) = prod_i (1 + lambda_i)``, whose winding about
the origin equals the total winding of the eigenloci about ``-1`` and needs
no eigenvalue sorting. The sweep starts at ``w = 0`` and reaches far beyond
the fastest pole, with the ``w -> inf`` limit ``L(inf)`` appended
(``-Lg C B``; 0 behind the LCL filter);
negative frequencies are the complex conjugates (the dq model is real), so
the winding over ``(-inf, inf)`` is twice the phase change over ``[0, inf)``:
``N_ccw = (arg Delta(j inf) - arg Delta(0)) / pi``. Steps whose phase change
exceeds ``pi/4`` are refined locally until none does (or the refinement
budget is spent, and the point is flagged ``resolved = False``).
Closed-loop RHP poles ``Z = P - N_ccw``; stable iff ``Z = 0``.

:func:`gnc_band` is the paper's band-limited practice: the eigenloci on
``f = 1, 2, ..., 100 Hz`` only, tracked by nearest-neighbour continuation,
encirclements counted as signed crossings of the ray ``(-inf, -1)`` (doubled
for the mirrored negative frequencies). It misses every crossing outside
the band and between grid points; the README reports what that costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cisopt.model.impedance import admittance_analytic, grid_impedance
from cisopt.model.params import VSCParams
from cisopt.model.vsc import GridFollowingVSC, as_operating_points
from cisopt.types import BoolArray, ComplexArray, FloatArray

__all__ = [
    "GNCResult",
    "gnc_full",
    "gnc_band",
    "loop_from_impedance",
    "eigenloci",
    "count_ray_crossings",
    "DEFAULT_FULL_FREQS",
    "PAPER_BAND_FREQS",
]

#: Frequencies of the full sweep (Hz): 0, then 1e-2 ... 1e6 Hz log-spaced.
DEFAULT_FULL_FREQS = np.concatenate([[0.0], np.logspace(-2, 6, 800)])
#: The paper's band-limited sweep: 1 to 100 Hz in 1 Hz steps.
PAPER_BAND_FREQS = np.arange(1.0, 101.0)

_PHASE_STEP = np.pi / 4
_CHUNK = 2000


@dataclass(frozen=True)
class GNCResult:
    """Generalized-Nyquist stability of a batch of operating points.

    Attributes:
        ops: ``(n, 3)`` operating points.
        stable: ``N_ccw == P``.
        encirclements: Counter-clockwise encirclements of -1 (``N_ccw``).
        open_loop_rhp: ``P``, right-half-plane poles of ``L``.
        margin: ``+/- min_w,i |1 + lambda_i(L(jw))|`` over the sweep, the
            distance of the eigenloci from -1; positive when stable.
        resolved: ``False`` where the phase of ``det(I + L)`` could not be
            resolved on the (refined) grid: the count is then uncertain.
    """

    ops: FloatArray
    stable: BoolArray
    encirclements: np.ndarray
    open_loop_rhp: np.ndarray
    margin: FloatArray
    resolved: BoolArray


def loop_from_impedance(
    Zdq: ComplexArray, freqs: object, params: VSCParams | None = None
) -> ComplexArray:
    """``L = Zg,dq Zdq^-1`` for impedances of shape ``(..., F, 2, 2)``."""
    Zg = grid_impedance(freqs, params)
    return Zg @ np.linalg.inv(Zdq)


def eigenloci(L: ComplexArray) -> ComplexArray:
    """Eigenvalues of 2x2 loops ``(..., 2, 2)`` -> ``(..., 2)`` (closed form)."""
    tr = L[..., 0, 0] + L[..., 1, 1]
    det = L[..., 0, 0] * L[..., 1, 1] - L[..., 0, 1] * L[..., 1, 0]
    root = np.sqrt(tr * tr / 4.0 - det)
    return np.stack([tr / 2.0 + root, tr / 2.0 - root], axis=-1)


def _det_i_plus(L: ComplexArray) -> ComplexArray:
    return (1.0 + L[..., 0, 0]) * (1.0 + L[..., 1, 1]) - L[..., 0, 1] * L[..., 1, 0]


def _loop_model(
    model: GridFollowingVSC, ops: FloatArray, freqs: FloatArray
) -> ComplexArray:
    # L = Zg Zdq^-1 = -Zg Yc: no inversion of the (ill-conditioned) impedance.
    Y = admittance_analytic(ops, freqs, model=model)
    return -grid_impedance(freqs, model.params)[None] @ Y


def gnc_full(
    ops: object,
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
    freqs: object | None = None,
    max_refine: int = 6,
) -> GNCResult:
    """Full generalized Nyquist criterion from the model's analytic impedance.

    Example:
        >>> r = gnc_full([(171.5, 18.0, -8.7), (171.5, 13.1, -6.3)])
        >>> r.stable.tolist(), r.resolved.tolist()
        ([False, True], [True, True])
    """
    model = model if model is not None else GridFollowingVSC(params)
    ops = as_operating_points(ops)
    f = np.asarray(DEFAULT_FULL_FREQS if freqs is None else freqs, dtype=float)
    n = ops.shape[0]
    A, B, C = model.linearize(ops)
    P = (np.linalg.eigvals(A).real > 0).sum(axis=1)
    # L(inf): -Lg C B on the inductive grid (first Markov parameter of Yc
    # times s Lg); 0 behind the LCL filter (Zg -> Rd).
    Linf = model.network.loop_at_infinity(C, B)
    d_inf = _det_i_plus(Linf.astype(complex))
    N = np.empty(n)
    margin = np.empty(n)
    resolved = np.ones(n, dtype=bool)
    for start in range(0, n, _CHUNK):
        sl = slice(start, min(n, start + _CHUNK))
        L = _loop_model(model, ops[sl], f)
        d = np.concatenate([_det_i_plus(L), d_inf[sl, None]], axis=1)
        steps = np.angle(d[:, 1:] / d[:, :-1])
        N[sl] = steps.sum(axis=1) / np.pi
        lam = eigenloci(L)
        margin[sl] = np.abs(1.0 + lam).min(axis=(1, 2))
        # Refine points whose phase steps are too large to be trusted.
        for k in np.flatnonzero(np.abs(steps[:, :-1]).max(axis=1) > _PHASE_STEP):
            g = start + k
            N[g], m_k, resolved[g] = _refined_winding(model, ops[g], f, d_inf[g], max_refine)
            margin[g] = min(margin[g], m_k)
    Nint = np.rint(N)
    resolved &= np.abs(N - Nint) < 0.25
    stable = Nint == P
    return GNCResult(
        ops=ops,
        stable=stable,
        encirclements=Nint.astype(int),
        open_loop_rhp=P,
        margin=np.where(stable, margin, -margin),
        resolved=resolved,
    )


def _refined_winding(
    model: GridFollowingVSC,
    op: FloatArray,
    f: FloatArray,
    d_inf: complex,
    max_refine: int,
) -> tuple[float, float, bool]:
    """Winding of one point on a grid refined where the phase jumps."""
    grid = f.copy()
    for _ in range(max_refine):
        L = _loop_model(model, op[None], grid)[0]
        d = np.append(_det_i_plus(L), d_inf)
        steps = np.angle(d[1:] / d[:-1])
        big = np.flatnonzero(np.abs(steps[:-1]) > _PHASE_STEP)
        margin = float(np.abs(1.0 + eigenloci(L)).min())
        if big.size == 0:
            return float(steps.sum() / np.pi), margin, True
        extra = [np.linspace(grid[k], grid[k + 1], 18)[1:-1] for k in big]
        grid = np.union1d(grid, np.concatenate(extra))
    return float(steps.sum() / np.pi), margin, False


def count_ray_crossings(lam: ComplexArray) -> np.ndarray:
    """Signed crossings of the ray ``(-inf, -1)`` by tracked eigenloci.

    ``lam`` has shape ``(n, F, 2)`` (frequency increasing). Branches are
    continued by nearest neighbour before counting; a crossing from
    ``Im > 0`` to ``Im < 0`` left of -1 counts +1 (counter-clockwise about -1).
    """
    lam = lam.copy()
    for j in range(1, lam.shape[1]):
        prev, cur = lam[:, j - 1], lam[:, j]
        keep = np.abs(cur - prev).sum(axis=1)
        swap = np.abs(cur[:, ::-1] - prev).sum(axis=1)
        sw = swap < keep
        lam[sw, j] = cur[sw, ::-1]
    a, b = lam[:, :-1], lam[:, 1:]
    crosses = (np.sign(a.imag) != np.sign(b.imag)) & (a.imag != b.imag)
    t = np.where(crosses, a.imag / np.where(crosses, a.imag - b.imag, 1.0), 0.0)
    re_cross = a.real + t * (b.real - a.real)
    left = crosses & (re_cross < -1.0)
    direction = np.where(a.imag > b.imag, 1, -1)
    return (left * direction).sum(axis=(1, 2))


def gnc_band(
    ops: object,
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
    freqs: object | None = None,
    Zdq: ComplexArray | None = None,
    open_loop_rhp: np.ndarray | None = None,
) -> GNCResult:
    """The paper's band-limited GNC (1-100 Hz, 1 Hz steps by default).

    ``Zdq`` (shape ``(n, F, 2, 2)``) may be given, e.g. from a surrogate; by
    default the model's analytic impedance is used. ``P`` comes from the
    model unless ``open_loop_rhp`` is given (0 is the usual assumption for
    a black-box converter that is stable on a stiff grid).
    """
    model = model if model is not None else GridFollowingVSC(params)
    ops = as_operating_points(ops)
    f = np.asarray(PAPER_BAND_FREQS if freqs is None else freqs, dtype=float)
    if Zdq is None:
        L = _loop_model(model, ops, f)
    else:
        L = loop_from_impedance(np.asarray(Zdq), f, model.params)
    if open_loop_rhp is None:
        A, _, _ = model.linearize(ops)
        P = (np.linalg.eigvals(A).real > 0).sum(axis=1)
    else:
        P = np.broadcast_to(np.asarray(open_loop_rhp), (ops.shape[0],))
    lam = eigenloci(L)
    N = 2 * count_ray_crossings(lam)
    margin = np.abs(1.0 + lam).min(axis=(1, 2))
    stable = N == P
    return GNCResult(
        ops=ops,
        stable=stable,
        encirclements=N.astype(int),
        open_loop_rhp=np.asarray(P),
        margin=np.where(stable, margin, -margin),
        resolved=np.ones(ops.shape[0], dtype=bool),
    )
