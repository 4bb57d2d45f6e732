r"""Nonlinear time-domain simulation of the converter on the grid (the paper's Fig. 12).

:func:`simulate` starts the averaged nonlinear model
(:meth:`GridFollowingVSC.closed_loop_dynamics`) at the equilibrium of an
operating point ``(vd, id, iq)``, kicks the converter current (``kick`` A on
the d axis) and/or the PLL angle (``angle_kick`` rad, a grid phase jump), integrates with
``solve_ivp`` (LSODA) and returns the dq and three-phase PCC voltage and
converter current. Three-phase quantities are the dq phasors in the
global frame turned at ``w0``:

.. math::

    x_a(t) = \mathrm{Re}\{(x_d + j x_q) e^{j w_0 t}\},\quad
    x_{b,c}(t) = \mathrm{Re}\{(x_d + j x_q) e^{j (w_0 t \mp 2\pi/3)}\}.

At an unstable point the oscillation grows (the paper's hardware
experiment before projection); at a stable one it decays to steady
sinusoids. :attr:`SimulationResult.growth_rate` is the least-squares slope
of the log envelope of the current deviation over the second half of the
run - it matches the real part of the rightmost eigenvalue (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from cisopt.errors import InvalidParameterError
from cisopt.model.params import VSCParams
from cisopt.model.vsc import GridFollowingVSC, as_operating_points

__all__ = ["SimulationResult", "simulate", "envelope_rate"]


@dataclass(frozen=True)
class SimulationResult:
    """Time-domain response at one operating point.

    Attributes:
        op: ``(vd, id, iq)``.
        t: Sample times (s).
        v_dq, i_dq: PCC voltage (V) and converter current (A), dq, ``(N, 2)``.
        v_abc, i_abc: Three-phase PCC voltage and converter current, ``(N, 3)``.
        growth_rate: Fitted exponential rate of the current deviation (1/s;
            > 0 grows, < 0 decays).
        modulation_peak: Largest converter-voltage magnitude over the DC-link
            limit ``Vdc / sqrt(3)`` (the averaged model has no saturation;
            > 1 means a real converter would saturate).
    """

    op: tuple[float, float, float]
    t: np.ndarray
    v_dq: np.ndarray
    i_dq: np.ndarray
    v_abc: np.ndarray
    i_abc: np.ndarray
    growth_rate: float
    modulation_peak: float


def _abc(x_dq: np.ndarray, t: np.ndarray, w0: float) -> np.ndarray:
    ph = x_dq[:, 0] + 1j * x_dq[:, 1]
    shifts = np.array([0.0, -2 * math.pi / 3, 2 * math.pi / 3])
    return np.real(ph[:, None] * np.exp(1j * (w0 * t[:, None] + shifts[None, :])))


def simulate(op: object, seconds: float = 3.0, params: VSCParams | None = None, *,
             kick: float = 0.5, angle_kick: float = 0.0, sample_rate: float = 5000.0,
             rtol: float = 1e-7, atol: float = 1e-8) -> SimulationResult:
    """Simulate ``seconds`` of the nonlinear model after a ``kick`` (A) at ``op``.

    Args:
        op: Operating point ``(vd, id, iq)`` (V, A, A).
        seconds: Simulated time, in (0, 60] s.
        params: Converter and grid parameters (default: the paper's).
        kick: Initial d-axis current deviation (A), in [0, 5].
        angle_kick: Initial PLL angle deviation (rad), in [-0.5, 0.5]: a phase
            jump of the grid voltage as the PLL sees it; it excites the PLL
            modes, the ones that go unstable on this grid.
        sample_rate: Output samples per second, in [1000, 100000] (at
            least 20 per fundamental period).
    """
    model = GridFollowingVSC(params)
    p = model.params
    vd, id_, iq = (float(a) for a in as_operating_points(op)[0])
    if not (0.0 < seconds <= 60.0):
        raise InvalidParameterError(f"seconds must be in (0, 60]; got {seconds!r}")
    if not (0.0 <= kick <= 5.0):
        raise InvalidParameterError(f"kick must be in [0, 5] A; got {kick!r}")
    if not (-0.5 <= angle_kick <= 0.5):
        raise InvalidParameterError(f"angle_kick must be in [-0.5, 0.5] rad; got {angle_kick!r}")
    if kick == 0.0 and angle_kick == 0.0:
        raise InvalidParameterError("kick and angle_kick are both 0: nothing to respond to")
    if not (1000.0 <= sample_rate <= 1e5):
        raise InvalidParameterError(f"sample_rate must be in [1000, 100000] Hz; "
                                    f"got {sample_rate!r}")
    ss = model.steady_state((vd, id_, iq))
    x0 = ss.x_closed.copy()
    x0[0] += kick
    x0[2] += angle_kick
    t_eval = np.arange(int(round(seconds * sample_rate)) + 1) / sample_rate

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return model.closed_loop_dynamics(x, ss.vg, ss.ref)[0]

    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), x0, method="LSODA", t_eval=t_eval,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"time-domain simulation failed at {op}: {sol.message}")
    X = sol.y.T
    n = X.shape[0]
    V = np.empty((n, 2))
    mod = 0.0
    vmax = p.Vdc / math.sqrt(3.0)
    for m in range(n):
        V[m] = model.pcc_voltage(X[m], ss.vg, ss.ref)
        if m % 10 == 0:
            mod = max(mod, float(np.hypot(*model.converter_voltage(X[m], V[m], ss.ref))) / vmax)
    cur = X[:, 0:2]
    dev = np.hypot(cur[:, 0] - ss.i[0], cur[:, 1] - ss.i[1])
    growth = envelope_rate(sol.t, dev)
    return SimulationResult(op=(vd, id_, iq), t=sol.t, v_dq=V, i_dq=cur,
                            v_abc=_abc(V, sol.t, p.w0), i_abc=_abc(cur, sol.t, p.w0),
                            growth_rate=growth, modulation_peak=mod)


def envelope_rate(t: np.ndarray, dev: np.ndarray) -> float:
    """Slope of log(envelope) over the second half (envelope: peaks per 50 ms window)."""
    half = t >= 0.5 * t[-1]
    tt, dd = t[half], dev[half]
    win = max(1, int(round(0.05 / max(tt[1] - tt[0], 1e-9))))
    k = (len(tt) // win) * win
    if k < 2 * win:
        return float("nan")
    env = dd[:k].reshape(-1, win).max(axis=1)
    tc = tt[:k].reshape(-1, win).mean(axis=1)
    good = env > 1e-12
    if good.sum() < 2:
        return float("-inf")
    return float(np.polyfit(tc[good], np.log(env[good]), 1)[0])
