r"""The converter's dq impedance seen from the PCC, three independent ways.

Convention: ``Zdq`` is the impedance of the converter in load convention at
the PCC, in the global dq frame: with ``I`` the small-signal current flowing
*into* the converter from the PCC and ``V`` the PCC voltage,
``V = Zdq I`` (paper eq. for ``Zdq = V_dq I_dq^-1``). With the converter's
small-signal admittance ``Yc(s) = C (sI - A)^-1 B`` (``di = Yc dv``, current
out of the converter) this is ``Zdq = -Yc^-1``; at high frequency
``Zdq -> s Lf / (1 - c)`` with ``c`` the delay feed-through of the ideal
voltage feed-forward.

1. :func:`impedance_analytic` - from the linear model, batched over points
   and frequencies through one eigendecomposition per point.
2. :func:`impedance_by_injection` - as the paper measures it: two linearly
   independent small-signal injections at the PCC of the *closed*
   converter-grid system, phasors of V and I from the linear closed-loop
   equations, ``Zdq = V I^-1``.
3. :func:`impedance_time_domain` - the nonlinear averaged model integrated
   with ``scipy.integrate.solve_ivp`` while a multisine is injected at the
   PCC; the fundamental phasors are taken by a Hann-windowed DFT of the
   steady response.

The grid impedance in the same frame is
``Zg,dq(s) = [[s Lg + Rg, -w0 Lg], [w0 Lg, s Lg + Rg]]`` (:func:`grid_impedance`);
with the LCL filter it is the network seen from the PCC, ``Lg`` in parallel
with the damped filter capacitor (:class:`cisopt.model.elements.LCLNetwork`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from cisopt.model.elements import InductiveGrid, make_network
from cisopt.model.params import VSCParams
from cisopt.model.vsc import J2, GridFollowingVSC, as_operating_points
from cisopt.types import ComplexArray, FloatArray

__all__ = [
    "admittance_analytic",
    "impedance_analytic",
    "impedance_by_injection",
    "impedance_time_domain",
    "grid_impedance",
    "TimeDomainImpedance",
]

_I2 = np.eye(2)


def _as_freqs(freqs: object) -> FloatArray:
    f = np.atleast_1d(np.asarray(freqs, dtype=float))
    if f.ndim != 1 or not np.all(np.isfinite(f)) or np.any(f < 0):
        raise ValueError(f"frequencies must be finite and >= 0 Hz; got {freqs!r}")
    return f


def grid_impedance(freqs: object, params: VSCParams | None = None) -> ComplexArray:
    """Network impedance seen from the PCC, ``Zg,dq(j 2 pi f)``, shape ``(F, 2, 2)``."""
    p = params if params is not None else VSCParams()
    s = 2j * np.pi * _as_freqs(freqs)
    return make_network(p).impedance(s)


def _resolvent_parts(
    A: FloatArray, B: FloatArray, C: FloatArray
) -> tuple[ComplexArray, ComplexArray, ComplexArray, np.ndarray]:
    """Eigen-decomposition pieces: ``C V``, ``V^-1 B``, eigenvalues, well-conditioned mask."""
    lam, V = np.linalg.eig(A)
    cond = np.linalg.cond(V)
    ok = np.isfinite(cond) & (cond < 1e8)
    VinvB = np.linalg.solve(V, B.astype(complex))
    CV = np.einsum("ak,nkm->nam", C, V)
    return CV, VinvB, lam, ok


def admittance_analytic(
    ops: object,
    freqs: object,
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
) -> ComplexArray:
    """Converter admittance ``Yc(j 2 pi f) = C (sI - A)^-1 B``, shape ``(n, F, 2, 2)``.

    Uses ``A = V diag(lambda) V^-1`` so that every frequency costs ``O(nx)``;
    points whose eigenvector matrix is ill-conditioned (cond > 1e8) are
    recomputed by direct solves.
    """
    model = model if model is not None else GridFollowingVSC(params)
    ops = as_operating_points(ops)
    f = _as_freqs(freqs)
    s = 2j * np.pi * f
    A, B, C = model.linearize(ops)
    CV, VinvB, lam, ok = _resolvent_parts(A, B, C)
    Y = np.einsum("nak,nfk,nkb->nfab", CV, 1.0 / (s[None, :, None] - lam[:, None, :]), VinvB)
    bad = np.flatnonzero(~ok)
    for k in bad:
        for j, sj in enumerate(s):
            Y[k, j] = C @ np.linalg.solve(sj * np.eye(model.nx) - A[k], B[k])
    return Y


def _inv2(M: ComplexArray) -> ComplexArray:
    det = M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] * M[..., 1, 0]
    out = np.empty_like(M)
    out[..., 0, 0] = M[..., 1, 1]
    out[..., 1, 1] = M[..., 0, 0]
    out[..., 0, 1] = -M[..., 0, 1]
    out[..., 1, 0] = -M[..., 1, 0]
    return out / det[..., None, None]


def impedance_analytic(
    ops: object,
    freqs: object,
    params: VSCParams | None = None,
    *,
    model: GridFollowingVSC | None = None,
) -> ComplexArray:
    """Converter impedance ``Zdq = -Yc^-1`` from the linear model, ``(n, F, 2, 2)``.

    Example:
        >>> Z = impedance_analytic([(155.6, 10.0, 0.0)], [1000.0])
        >>> Z.shape
        (1, 1, 2, 2)
    """
    return -_inv2(admittance_analytic(ops, freqs, params, model=model))


def impedance_by_injection(
    ops: object,
    freqs: object,
    params: VSCParams | None = None,
    *,
    injection: str = "voltage",
    model: GridFollowingVSC | None = None,
) -> ComplexArray:
    """"Measured" ``Zdq = V I^-1`` from two independent injections at the PCC.

    For each frequency the phasor equations of the *closed* converter-grid
    system are solved twice, with the injection along d and along q. With
    ``injection="voltage"`` (default) a series voltage source ``v_inj`` sits
    between the PCC and ``Lg``::

        (jw I - A) X - B V = 0
        -(Zs C + Lg A_i) X + (I - Lg B_i) V = V_inj

    With ``injection="current"`` (the paper's wording) a current ``i_inj`` is
    injected into the PCC node and the grid carries ``i + i_inj``; the right
    side becomes ``(Zs + jw Lg) I_inj``. On a lossless grid (Rg = 0) the
    current injection degenerates at ``f = f0`` (``Zg,dq(j w0)`` is singular:
    that dq component is DC in the phase quantities and the inductor shorts
    it), which is why the voltage injection is the default.

    ``V`` collects the two PCC-voltage phasors as columns and ``I = -C X``
    the two phasors of the current into the converter; ``Zdq = V I^-1``.
    Batched over points; one dense solve per frequency.
    """
    if injection not in ("voltage", "current"):
        raise ValueError(f"injection must be 'voltage' or 'current'; got {injection!r}")
    model = model if model is not None else GridFollowingVSC(params)
    p = model.params
    ops = as_operating_points(ops)
    f = _as_freqs(freqs)
    A, B, C = model.linearize(ops)
    if not isinstance(model.network, InductiveGrid):
        return _injection_closed(model, A, B, C, f, injection)
    n, nx = A.shape[0], model.nx
    Zs = p.Rg * _I2 + p.w0 * p.Lg * J2
    M = np.zeros((n, nx + 2, nx + 2), dtype=complex)
    M[:, :nx, nx:] = -B
    M[:, nx:, :nx] = -((Zs @ C)[None] + p.Lg * A[:, 0:2, :])
    M[:, nx:, nx:] = _I2 - p.Lg * B[:, 0:2, :]
    out = np.empty((n, f.size, 2, 2), dtype=complex)
    eye = np.eye(nx)
    for j, fj in enumerate(f):
        w = 2.0 * np.pi * fj
        Mj = M.copy()
        Mj[:, :nx, :nx] = 1j * w * eye - A
        rhs = np.zeros((n, nx + 2, 2), dtype=complex)
        rhs[:, nx:, :] = _I2 if injection == "voltage" else Zs + 1j * w * p.Lg * _I2
        sol = np.linalg.solve(Mj, rhs)
        V = sol[:, nx:, :]
        Iin = -np.einsum("ak,nkb->nab", C, sol[:, :nx, :])
        out[:, j] = V @ _inv2(Iin)
    return out


def _injection_closed(
    model: GridFollowingVSC, A: FloatArray, B: FloatArray, C: FloatArray, f: FloatArray,
    injection: str,
) -> ComplexArray:
    """Injection into a closed loop whose PCC voltage is an output of the states.

    ``(jw I - A_cl) X = B_u U``, ``V = C_v X + D_u U``, ``I = -C X`` with the
    voltage injection entering as a grid-source perturbation and the current
    injection at the PCC node.
    """
    Acl, Bvg, Cv, Dv = model.network.close(A, B, C)
    if injection == "voltage":
        Bu, Du = Bvg, Dv
    else:
        Bu, Du = model.network.current_injection_input(B)
    n, ncl = Acl.shape[0], Acl.shape[1]
    eye = np.eye(ncl)
    out = np.empty((n, f.size, 2, 2), dtype=complex)
    for j, fj in enumerate(f):
        X = np.linalg.solve(2j * np.pi * fj * eye - Acl, Bu.astype(complex))
        V = Cv @ X + Du
        Iin = -np.einsum("ak,nkb->nab", C, X[:, : C.shape[1], :])
        out[:, j] = V @ _inv2(Iin)
    return out


@dataclass(frozen=True)
class TimeDomainImpedance:
    """Impedance identified from a nonlinear time-domain simulation.

    Attributes:
        freqs: Injection frequencies (Hz).
        Z: ``(F, 2, 2)`` complex impedance ``V I^-1``.
        settle: Settling time discarded before the DFT window (s).
        window: Length of the DFT window (s).
        injection: ``"voltage"`` (series source) or ``"current"`` (into the PCC).
        amplitude: Amplitude of each injected tone (V or A).
        max_modulation: Largest ``|e| / (Vdc / sqrt(3))`` seen (linear
            modulation needs <= 1).
    """

    freqs: FloatArray
    Z: ComplexArray
    settle: float
    window: float
    injection: str
    amplitude: float
    max_modulation: float


def impedance_time_domain(
    op: object,
    freqs: object,
    params: VSCParams | None = None,
    *,
    injection: str = "voltage",
    amplitude: float | None = None,
    settle: float = 1.5,
    window: float = 1.0,
    sample_rate: float = 5000.0,
    rtol: float = 1e-8,
    atol: float = 1e-9,
) -> TimeDomainImpedance:
    """Identify ``Zdq`` at ``op`` from the nonlinear averaged model.

    Two simulations, one per injection axis (d, then q), each with a
    multisine of all ``freqs`` (Schroeder phases, ``amplitude`` per tone:
    default 1 V for a series voltage injection, 0.2 A for a current injected
    into the PCC node; see :func:`impedance_by_injection`) applied to the
    converter-grid system, starting from the equilibrium. After ``settle``
    seconds the PCC voltage and converter current are sampled over ``window``
    seconds and the phasors at each frequency taken by a Hann-windowed DFT.
    Every frequency must be an integer multiple (>= 2) of ``1 / window`` and
    the tones at least two DFT bins apart, so that the Hann window neither
    leaks nor mixes them.

    The operating point must be stable (the transient of the slowest mode
    has to decay within ``settle``).
    """
    if injection not in ("voltage", "current"):
        raise ValueError(f"injection must be 'voltage' or 'current'; got {injection!r}")
    if amplitude is None:
        amplitude = 1.0 if injection == "voltage" else 0.2
    model = GridFollowingVSC(params)
    p = model.params
    f = _as_freqs(freqs)
    if np.any(f <= 0):
        raise ValueError("time-domain identification needs frequencies > 0 Hz")
    k = f * window
    if not np.allclose(k, np.round(k), atol=1e-9) or np.any(np.round(k) < 2):
        raise ValueError(
            f"every frequency must be an integer multiple >= 2 of 1/window = {1 / window:g} Hz"
        )
    bins = np.round(k).astype(int)
    if np.any(np.diff(np.sort(bins)) < 2):
        raise ValueError("frequencies must be at least two DFT bins (2/window Hz) apart")
    ss = model.steady_state(op)
    phases = -np.pi * np.arange(f.size) * (np.arange(f.size) + 1) / f.size  # Schroeder
    w = 2 * np.pi * f
    t_eval = settle + np.arange(int(round(window * sample_rate))) / sample_rate
    hann = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(t_eval.size) / t_eval.size)
    basis = np.exp(-1j * np.outer(w, t_eval - settle)) * hann  # (F, N)
    gain = 2.0 / hann.sum()
    v_ph = np.empty((f.size, 2, 2), dtype=complex)
    i_ph = np.empty((f.size, 2, 2), dtype=complex)
    vmax = p.Vdc / math.sqrt(3.0)
    max_mod = 0.0
    zero = np.zeros(2)
    for axis in (0, 1):
        direction = np.zeros(2)
        direction[axis] = 1.0

        def inj(
            t: float, direction: FloatArray = direction
        ) -> tuple[FloatArray, FloatArray, FloatArray]:
            """Return (grid-side source voltage, injected current, its derivative)."""
            arg = w * t + phases
            if injection == "voltage":
                return ss.vg + direction * (amplitude * np.sin(arg).sum()), zero, zero
            return (
                ss.vg,
                direction * (amplitude * np.sin(arg).sum()),
                direction * (amplitude * (w * np.cos(arg)).sum()),
            )

        def rhs(t: float, x: FloatArray, inj=inj) -> FloatArray:
            vg_t, i_inj, di_inj = inj(t)
            return model.closed_loop_dynamics(x, vg_t, ss.ref, i_inj, di_inj)[0]

        sol = solve_ivp(
            rhs, (0.0, t_eval[-1]), ss.x_closed, method="LSODA", t_eval=t_eval, rtol=rtol, atol=atol
        )
        if not sol.success:
            raise RuntimeError(f"time-domain simulation failed at {op}: {sol.message}")
        X = sol.y  # (nx, N)
        V = np.empty((2, X.shape[1]))
        for m in range(X.shape[1]):
            vg_m, i_inj, di_inj = inj(t_eval[m])
            V[:, m] = model.pcc_voltage(X[:, m], vg_m, ss.ref, i_inj, di_inj)
            e = model.converter_voltage(X[:, m], V[:, m], ss.ref)
            max_mod = max(max_mod, float(np.hypot(*e)) / vmax)
        dv = V - ss.v[:, None]
        di_in = -(X[0:2] - ss.i[:, None])
        v_ph[:, :, axis] = gain * (dv @ basis.T).T
        i_ph[:, :, axis] = gain * (di_in @ basis.T).T
    Z = v_ph @ _inv2(i_ph)
    return TimeDomainImpedance(
        freqs=f,
        Z=Z,
        settle=settle,
        window=window,
        injection=injection,
        amplitude=amplitude,
        max_modulation=max_mod,
    )
