r"""Certified stability of whole boxes of operating points, proved, not sampled.

A *cell* is a box ``B = [vd_lo, vd_hi] x [id_lo, id_hi] x [iq_lo, iq_hi]`` of
operating points. :class:`CellCertifier` returns, for every cell, one of

* ``STABLE``: every ``x`` in ``B`` has ``max Re lambda(A(x)) < -sigma``;
* ``UNSTABLE``: every ``x`` in ``B`` has ``max Re lambda(A(x)) > -sigma``;
* ``UNKNOWN``: neither could be proved at this cell size,

where ``A(x)`` is the closed-loop state matrix of the model
(:meth:`GridFollowingVSC.closed_loop_matrix`). No point of the cell other
than its centre and vertices is ever evaluated, and the argument holds for
the continuum of points in between.

The soundness argument
----------------------
1. **Structure (exact).** With a PLL gain that does not depend on the
   measured voltage (``pll_input = "per_unit"`` or ``"volts"``) every entry
   of ``A(x)`` is a polynomial of total degree <= 2 in ``x = (vd, id, iq)``:
   the operating point enters the linearization only through the equilibrium
   vectors ``v0, i0, e0``, which are affine in ``x``
   (:meth:`GridFollowingVSC._core_rows`); an outer loop multiplies two such
   affine factors at most once (``P = v.i``, the DC-link power ``e.i``); the
   algebraic PCC voltage is eliminated with ``M = I - Lg B_i``, which does
   not depend on ``x``, and ``A + B K`` multiplies at most two affine
   factors. So ``A(x) = M_B(x) + sum_k q_k(x) S_k``, where ``M_B`` is the
   multilinear interpolant of the eight vertex matrices of the cell, ``S_k``
   the constant coefficient of ``x_k**2`` and
   ``q_k = (x_k - lo_k)(x_k - hi_k)`` in ``[-h_k**2, 0]`` (``h_k`` the
   half-width). ``M_B(x)`` is a convex combination of the vertex matrices
   (weights ``prod t_k`` or ``1 - t_k``). A normalized PLL (gain ``1/vd``)
   is not polynomial; it is refused. ``tests/test_certify.py`` checks the
   structure on every preset (third differences vanish).
2. **Inertia (exact).** For the centre matrix ``A_c`` with eigenvalues
   ``a_k + j b_k`` and real modal basis ``T`` (columns ``Re v``, ``Im v``,
   scaled per mode by ``balance``: any exact float basis will do),
   ``P = T^-T diag(p) T^-1`` with ``p_k = 1 / (2 (a_k + sigma))``. If
   ``Q(A) = (A + sigma I)^T P + P (A + sigma I)`` is positive definite, the
   Ostrowski-Schneider inertia theorem gives: ``A + sigma I`` has no
   eigenvalue on the imaginary axis and exactly as many in the right half
   plane as ``P`` has positive eigenvalues (the number of ``p_k > 0``).
   ``Q`` is affine in ``A``, so ``Q(A(x)) >= min_v Q(A_v) - r I`` with
   ``r = sum_k h_k**2 ||S_k^T P + P S_k||``: if every vertex's ``Q(A_v)``
   exceeds ``r`` in its smallest eigenvalue, the count holds for *every*
   ``x`` in the cell. Zero positive ``p_k``: stable with margin; at least
   one: unstable. The same test gives both verdicts; at the centre,
   ``Q(A_c) = I`` in modal coordinates.
3. **Rounding (bounded).** The vertex matrices are computed in float64; each
   entry is taken as a ball of radius ``eval_rel_error`` (default ``1e-11``)
   times the largest entry of its row at that vertex, two orders of
   magnitude above the round-off of the model's ~50 operations per entry.
   The check of a cell that float64 calls decided is then redone in ball
   arithmetic (python-flint's ``arb``): the modal transform ``T^-1 A_v T``
   (``T`` an exact float matrix, its inverse enclosed by ``arb_mat.solve``),
   ``Q``, the remainder ``r`` and positive definiteness of ``Q - r I``
   (congruence with a float Cholesky factor, then Gershgorin discs, all in
   ball arithmetic). Only cells that pass the ball check keep their verdict;
   the others become ``UNKNOWN``.

What it does not cover: the damping-ratio part of a
:class:`~cisopt.model.uncertainty.StabilityRequirement` (only the margin
``sigma``), and grid parameters as extra dimensions (a cell holds for the
``Lg``, ``Rg`` of the parameters). The certificate is exact for the *model*;
how far the model is the converter is a separate question
(``benchmarks/certify_validation.py``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.params import VSCParams
from cisopt.model.vsc import GridFollowingVSC
from cisopt.types import FloatArray

IntArray = np.ndarray

__all__ = ["Verdict", "CellCertifier", "CellResult", "vertex_offsets"]


class Verdict(enum.IntEnum):
    """Verdict of a cell: proved stable, proved unstable, or not decided."""

    UNSTABLE = -1
    UNKNOWN = 0
    STABLE = 1


def vertex_offsets(d: int = 3) -> FloatArray:
    """The ``2**d`` vertices of the box ``[-1, 1]**d``, shape ``(2**d, d)``."""
    return np.array([[1.0 if (k >> j) & 1 else -1.0 for j in range(d)]
                     for k in range(2 ** d)])


_VERTS = vertex_offsets(3)


@dataclass(frozen=True)
class CellResult:
    """Verdicts of a batch of cells.

    Attributes:
        verdict: ``Verdict`` values per cell, shape ``(m,)``.
        slack: Smallest eigenvalue of ``Q(A_v) - r I`` over the vertices
            (float64; ``Q(A_c) = I`` so 1 is the most a cell can have);
            ``nan`` where the modal transform failed.
        split_axis: Index (0 vd, 1 id, 2 iq) of the axis whose half-width
            costs the cell most slack: where to cut an undecided cell.
        verified: Whether the ball-arithmetic check ran and passed (only
            cells that float64 decided are checked).
    """

    verdict: IntArray
    slack: FloatArray
    split_axis: IntArray
    verified: np.ndarray


class CellCertifier:
    """Decide boxes of operating points stable or unstable by a Lyapunov proof.

    Args:
        params: System parameters (``pll_input`` must not be ``"normalized"``).
        sigma: Required margin (1/s): stable means every pole at
            ``Re lambda < -sigma``.
        domain: The operating box the curvature ``S_k`` is measured over
            (any box works: ``S_k`` is constant).
        eval_rel_error: Ball radius of each vertex-matrix entry, relative to
            the largest entry of its row.
        slack_tol: Float64 slack a cell needs before the ball check runs.
        balance: Scale the modal basis (one factor per mode, shared by a
            complex pair) so that the couplings the cell's spread puts between
            modes are balanced (Osborne's iteration on ``|p_i dA_ij|``): the
            same kind of certificate, 2-7 times larger cells on the presets
            with outer loops or an LCL filter.
        verify: Run the ball-arithmetic check (needs python-flint). ``False``
            gives the float64 verdicts only - for exploration, not proof.

    Example:
        >>> c = CellCertifier()
        >>> c.certify([(160.0, 4.0, -2.0)], [(161.0, 4.5, -1.5)]).verdict.tolist()
        [1]
    """

    def __init__(
        self,
        params: VSCParams | None = None,
        *,
        sigma: float = 0.0,
        domain: tuple[tuple[float, float], ...] = ((100.0, 200.0), (-20.0, 20.0),
                                                  (-20.0, 20.0)),
        eval_rel_error: float = 1e-11,
        slack_tol: float = 1e-6,
        verify: bool = True,
        balance: bool = True,
    ) -> None:
        self.params = params if params is not None else VSCParams()
        self.balance = bool(balance)
        if self.params.pll_input == "normalized":
            raise InvalidParameterError(
                "pll_input must be 'per_unit' or 'volts' to certify cells: the normalized "
                "PLL gain 1/vd makes A(x) rational, not polynomial; got 'normalized'")
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise InvalidParameterError(f"sigma must be a finite float >= 0 1/s; got {sigma}")
        if not (0.0 < eval_rel_error < 1e-3):
            raise InvalidParameterError(
                f"eval_rel_error must be in (0, 1e-3); got {eval_rel_error}")
        self.sigma = float(sigma)
        self.eval_rel_error = float(eval_rel_error)
        self.slack_tol = float(slack_tol)
        self.verify = bool(verify)
        self.model = GridFollowingVSC(self.params)
        self.n = self.model.nx_closed
        self.domain = tuple((float(a), float(b)) for a, b in domain)
        self.S = self._curvature()

    # ----------------------------------------------------------- structure
    def _curvature(self) -> FloatArray:
        """``S_k``: the coefficient of ``x_k**2`` in ``A(x)``, shape ``(3, n, n)``.

        Exact by the second difference over the domain (``A`` has degree <= 2).
        """
        lo = np.array([a for a, _ in self.domain])
        hi = np.array([b for _, b in self.domain])
        c, h = (lo + hi) / 2.0, (hi - lo) / 2.0
        pts = [c]
        for k in range(3):
            e = np.zeros(3)
            e[k] = h[k]
            pts += [c + e, c - e]
        A = self.model.closed_loop_matrix(np.array(pts))
        # each value is within eval_rel_error x its row's largest entry: so is S_k / 4 h^2
        row = np.abs(A).max(axis=(0, 2)) * self.eval_rel_error
        self.S_rad = np.stack([4.0 * row / (2.0 * h[k] ** 2) for k in range(3)])
        return np.stack([(A[1 + 2 * k] - 2.0 * A[0] + A[2 + 2 * k]) / (2.0 * h[k] ** 2)
                         for k in range(3)])

    # -------------------------------------------------------------- verdicts
    def certify(self, lo: object, hi: object) -> CellResult:
        """Verdicts of the cells ``[lo, hi]`` (arrays ``(m, 3)`` of vd, id, iq)."""
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        if lo.shape != hi.shape or lo.shape[1] != 3:
            raise InvalidParameterError(
                f"lo and hi must both have shape (m, 3); got {lo.shape} and {hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi >= lo).all()):
            raise InvalidParameterError("cells must be finite boxes with hi >= lo")
        m = lo.shape[0]
        c, h = (lo + hi) / 2.0, (hi - lo) / 2.0
        verts = c[:, None, :] + h[:, None, :] * _VERTS[None]
        A_c = self.model.closed_loop_matrix(c)
        A_v = self.model.closed_loop_matrix(verts.reshape(-1, 3)).reshape(m, 8, self.n, self.n)
        verdict = np.zeros(m, dtype=int)
        slack = np.full(m, np.nan)
        split = np.argmax(h / np.array([50.0, 20.0, 20.0]), axis=1)
        verified = np.zeros(m, dtype=bool)
        T, p, ok = _modal(A_c, self.sigma)
        idx = np.flatnonzero(ok)
        if idx.size and self.balance:
            T[idx] = _balanced(T[idx], p[idx], A_v[idx] - A_c[idx, None])
        if idx.size:
            s, ax, Qf, rf = self._float_slack(A_v[idx], T[idx], p[idx], h[idx])
            slack[idx] = s
            split[idx] = ax
            unstable = (p[idx] > 0).any(axis=1)
            decided = s > self.slack_tol
            for j in np.flatnonzero(decided):
                k = idx[j]
                if self.verify:
                    try:
                        proved = self._ball_check(A_v[k], T[k], p[k], h[k], Qf[j], float(rf[j]))
                    except (ArithmeticError, ValueError):  # no proof: the cell stays unknown
                        proved = False
                    if not proved:
                        continue
                verified[k] = self.verify
                verdict[k] = Verdict.UNSTABLE if unstable[j] else Verdict.STABLE
        return CellResult(verdict=verdict, slack=slack, split_axis=split, verified=verified)

    def _float_slack(self, A_v, T, p, h):
        """Float64 slack ``min_v lambda_min(Q(A_v)) - r``, the axis that costs most, ``Q``."""
        m, n = T.shape[0], self.n
        eye = np.eye(n)
        At = np.linalg.solve(T[:, None], (A_v + self.sigma * eye) @ T[:, None])
        PA = p[:, None, :, None] * At
        Q = PA + np.swapaxes(PA, -1, -2)
        lam = np.linalg.eigvalsh(Q).min(axis=-1)
        St = np.linalg.solve(T[:, None], self.S[None] @ T[:, None])  # (m, 3, n, n)
        PS = p[:, None, :, None] * St
        rk = np.linalg.norm(PS + np.swapaxes(PS, -1, -2), ord=2, axis=(-2, -1))
        r = (h ** 2 * rk).sum(axis=1)
        # the slack each axis costs: spread of Q over that axis plus its curvature
        dQ = np.empty((m, 3))
        for k in range(3):
            D = np.einsum("v,mvab->mab", _VERTS[:, k], Q) / 8.0
            dQ[:, k] = np.linalg.norm(D, ord=2, axis=(-2, -1)) + h[:, k] ** 2 * rk[:, k]
        return lam.min(axis=-1) - r, np.argmax(dQ, axis=1), Q, r

    def _ball_check(self, A_v: FloatArray, T: FloatArray, p: FloatArray, h: FloatArray,
                    Q_float: FloatArray, r_float: float) -> bool:
        """The float64 verdict of one cell, redone in ball arithmetic (python-flint).

        ``T`` and ``diag(p)`` are exact float matrices; ``T^-1`` is enclosed by
        ``arb_mat.solve``; each vertex matrix is its float64 value plus a ball
        of radius ``eval_rel_error`` times its row's largest entry. Positive
        definiteness of ``Q_v - r I``: with ``W`` the inverse of a float
        Cholesky factor of ``Q_v`` (any nonsingular ``W`` keeps the inertia),
        ``F = W (Q_v - r I) W^T - I`` has ``||F||_2 <= ||F||_F < 1``.
        """
        import flint

        arb, arb_mat = flint.arb, flint.arb_mat
        n = self.n
        Tb = arb_mat(T.tolist())
        eye = arb_mat(np.eye(n).tolist())
        try:
            Tinv = Tb.solve(eye)
        except (ZeroDivisionError, ValueError):  # T not provably nonsingular: no proof
            return False
        P = _diag(p)
        scale = (np.abs(A_v).max(axis=(0, 2)) * self.eval_rel_error).tolist()
        E = arb_mat([[arb(0, s)] * n for s in scale])
        r = arb(0)
        for k in range(3):
            if h[k] == 0.0:
                continue
            Sb = arb_mat(self.S[k].tolist()) + arb_mat(
                [[arb(0, float(rad))] * n for rad in self.S_rad[k]])
            M = P * (Tinv * Sb * Tb)
            M = M + M.transpose()
            fro2 = (M.transpose() * M).trace()  # ||M||_F^2, a ball that may reach below 0
            r += arb(float(h[k])) ** 2 * arb(fro2.upper()).sqrt()
        sig = arb(self.sigma)
        for v in range(8):
            try:
                W = np.linalg.inv(np.linalg.cholesky(Q_float[v] - r_float * np.eye(n)))
            except np.linalg.LinAlgError:
                return False
            if not np.isfinite(W).all():
                return False
            Ab = arb_mat(A_v[v].tolist()) + E
            At = Tinv * Ab * Tb + sig * eye
            PA = P * At
            Q = PA + PA.transpose() - r * eye
            Wb = arb_mat(W.tolist())
            F = Wb * Q * Wb.transpose() - eye
            if not ((F.transpose() * F).trace() < 1):
                return False
        return True


def _diag(p: FloatArray):
    import flint

    n = p.size
    M = flint.arb_mat(n, n)
    for i in range(n):
        M[i, i] = float(p[i])
    return M


def _balanced(T: FloatArray, p: FloatArray, dA: FloatArray, iters: int = 12) -> FloatArray:
    """``T diag(s)``: the modal basis scaled to balance ``|p_i (T^-1 dA_v T)_ij|``.

    ``dA`` are the vertex spreads ``A_v - A_c`` ``(m, 8, n, n)``. Any scaling
    keeps the block-diagonal centre and ``Q(A_c) = I`` (a complex pair gets one
    factor); only the certificate's reach changes.
    """
    m, n = T.shape[0], T.shape[1]
    Dt = np.linalg.solve(T[:, None], dA @ T[:, None])
    B = (np.abs(p[:, None, :, None] * Dt)).sum(axis=1)
    B[:, np.arange(n), np.arange(n)] = 0.0
    # partner of each column: the other column of its complex pair (itself when real)
    partner = np.tile(np.arange(n), (m, 1))
    same_next = np.zeros((m, n), dtype=bool)
    same_next[:, :-1] = p[:, 1:] == p[:, :-1]
    # pairs were laid out as consecutive columns with equal p; mark the first of each pair
    first = np.zeros((m, n), dtype=bool)
    for k in range(n - 1):
        first[:, k] = same_next[:, k] & ~(first[:, k - 1] if k else False)
    rows = np.arange(m)
    for k in range(n - 1):
        sel = first[:, k]
        partner[rows[sel], k] = k + 1
        partner[rows[sel], k + 1] = k
    logs = np.zeros((m, n))
    for _ in range(iters):
        s = np.exp(logs)
        Bs = B * s[:, None, :] / s[:, :, None]
        r = Bs.sum(axis=2)
        c = Bs.sum(axis=1)
        step = 0.5 * np.log(np.maximum(r, 1e-300) / np.maximum(c, 1e-300))
        step = np.where((r > 0) & (c > 0), step, 0.0)
        # a pair moves together: the mean of its two steps
        step = 0.5 * (step + np.take_along_axis(step, partner, axis=1))
        logs = np.clip(logs + 0.5 * step, -30.0, 30.0)
    return T * np.exp(logs)[:, None, :]


def _modal(A_c: FloatArray, sigma: float) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """Real modal bases ``T`` (m, n, n), ``p_k = 1/(2 (a_k + sigma))`` and an ok mask.

    A complex pair ``a +/- j b`` with eigenvector ``v`` gives the columns
    ``Re v, Im v`` and the block ``[[a, b], [-b, a]]``; ``p`` repeats on the
    pair. Cells whose centre has an eigenvalue within 1e-9 of ``-sigma`` or a
    singular basis are not ok.
    """
    m, n = A_c.shape[0], A_c.shape[1]
    w, V = np.linalg.eig(A_c)
    T = np.zeros((m, n, n))
    p = np.zeros((m, n))
    ok = np.ones(m, dtype=bool)
    for k in range(m):
        wk, Vk = w[k], V[k]
        col = 0
        used = np.zeros(n, dtype=bool)
        order = np.argsort(-np.abs(wk.imag))
        for j in order:
            if used[j]:
                continue
            a = wk[j].real
            if abs(a + sigma) < 1e-9:
                ok[k] = False
                break
            if abs(wk[j].imag) > 1e-12 * max(1.0, abs(wk[j])):
                # find its conjugate partner
                cand = np.flatnonzero(~used)
                partner = cand[np.argmin(np.abs(wk[cand] - np.conj(wk[j])))]
                v = Vk[:, j] if wk[j].imag > 0 else Vk[:, partner]
                T[k, :, col], T[k, :, col + 1] = v.real, v.imag
                p[k, col] = p[k, col + 1] = 1.0 / (2.0 * (a + sigma))
                used[j] = used[partner] = True
                col += 2
            else:
                T[k, :, col] = Vk[:, j].real
                p[k, col] = 1.0 / (2.0 * (a + sigma))
                used[j] = True
                col += 1
        if not ok[k] or col != n:
            ok[k] = False
            continue
        if np.linalg.cond(T[k]) > 1e12:
            ok[k] = False
    return T, p, ok
