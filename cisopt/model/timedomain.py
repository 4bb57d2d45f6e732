r"""An independent time-domain truth: the averaged model in the stationary frame, exact delay.

The certificate (:mod:`cisopt.model.certify`) is exact for the linear model
of :mod:`cisopt.model.vsc`; this module checks that model where the
certificate is decided, near the stability boundary, with a third truth
written apart from it:

* the circuit in the **stationary (alpha-beta) frame**, space vectors as
  complex numbers ``x = x_alpha + j x_beta``: ``Lf di/dt = e - v - Rf i``,
  the grid ``Lg dig/dt = v - vg - Rg ig`` with ``vg(t) = Vg e^{j w0 t}``
  (no rotating-frame cross terms, no linearization);
* the controller as built (SRF-PLL on ``Im(v e^{-j theta})``, PI current
  control in the PLL frame with feed-forward and decoupling, the DC-link or
  P/Q outer loops, the damped LCL capacitor), its own equilibrium solved
  from phasors;
* the computation + PWM delay ``Td = 1.5 / f_s`` as an **exact transport
  delay** (a history buffer, fourth-order interpolation at the Runge-Kutta
  stages), not a Pade approximant, in one of two places:

  - ``"controller"``: the dq command is delayed and the modulator turns it
    with the present PLL angle, ``e(t) = e*_c(t - Td) e^{j theta(t)}`` (what
    the linear model of :mod:`cisopt.model.vsc` assumes: the modulator
    compensates the ``w0 Td`` angle);
  - ``"stationary"``: the alpha-beta command is delayed as it is,
    ``e(t) = e*_ab(t - Td)`` (no compensation: a lag of ``w0 Td`` = 2.7
    degrees at 50 Hz on top of the delay).

A small PLL-angle kick starts the response; the growth rate of the current
deviation (log-envelope slope over the second half,
:func:`cisopt.model.simulate.envelope_rate`) is compared with the rightmost
eigenvalue of the linear model (``benchmarks/certify_validation.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.params import VSCParams
from cisopt.model.simulate import envelope_rate
from cisopt.model.vsc import as_operating_points

__all__ = ["DELAY_FRAMES", "StationaryResult", "simulate_stationary"]

#: Where the transport delay acts (see the module docstring).
DELAY_FRAMES = ("controller", "stationary")


@dataclass(frozen=True)
class StationaryResult:
    """Responses of a batch of operating points.

    Attributes:
        ops: ``(m, 3)`` operating points.
        t: Sample times (s), ``(N,)``.
        deviation: ``|i e^{-j w0 t} - i0|`` (A), ``(m, N)``: the converter
            current's distance from its equilibrium phasor.
        growth_rate: Fitted exponential rate of the deviation (1/s), ``(m,)``;
            ``inf`` where the response diverged (overflow) within the run.
        delay_frame: Where the delay acted.
    """

    ops: np.ndarray
    t: np.ndarray
    deviation: np.ndarray
    growth_rate: np.ndarray
    delay_frame: str

    @property
    def linear(self) -> np.ndarray:
        """Where the response stayed small-signal (deviation below 1 A throughout).

        Beyond it an unstable point can settle on a large oscillation (a limit
        cycle of the averaged model) whose fitted growth rate is near 0: the
        growth rate measures the linear model only where this holds.
        """
        with np.errstate(invalid="ignore"):
            return np.isfinite(self.deviation).all(axis=1) & (self.deviation.max(axis=1) < 1.0)

    @property
    def unstable(self) -> np.ndarray:
        """The simulation's verdict: the deviation grew, diverged, or left the small signal."""
        return (self.growth_rate > 0) | ~self.linear


def simulate_stationary(
    ops: object,
    params: VSCParams | None = None,
    *,
    delay_frame: str = "controller",
    seconds: float = 3.0,
    steps_per_delay: int = 6,
    angle_kick: float = 0.01,
    sample_every: int = 8,
) -> StationaryResult:
    """Simulate every operating point of ``ops`` after a PLL-angle kick (batched RK4).

    Args:
        ops: ``(m, 3)`` operating points (V, A, A), simulated side by side.
        params: System parameters (defaults: the paper's). ``pade_order`` is
            ignored: the delay is exact.
        delay_frame: ``"controller"`` or ``"stationary"``.
        seconds: Simulated time, in (0, 30] s.
        steps_per_delay: Runge-Kutta steps per ``Td`` (step ``Td / N``).
        angle_kick: Initial PLL-angle deviation (rad), ``0 < |kick| <= 0.1``.
        sample_every: Keep every k-th step in the output.
    """
    p = params if params is not None else VSCParams()
    ops = as_operating_points(ops)
    if delay_frame not in DELAY_FRAMES:
        raise InvalidParameterError(f"delay_frame must be one of {DELAY_FRAMES}; "
                                    f"got {delay_frame!r}")
    if not (0.0 < seconds <= 30.0):
        raise InvalidParameterError(f"seconds must be in (0, 30]; got {seconds!r}")
    if not (0.0 < abs(angle_kick) <= 0.1):
        raise InvalidParameterError(f"angle_kick must satisfy 0 < |kick| <= 0.1 rad; "
                                    f"got {angle_kick!r}")
    if int(steps_per_delay) < 2:
        raise InvalidParameterError(f"steps_per_delay must be >= 2; got {steps_per_delay!r}")
    sim = _Stationary(p, ops, delay_frame)
    N = int(steps_per_delay)
    h = p.Td / N
    n_steps = int(math.ceil(seconds / h))
    x = sim.x0.copy()
    x[:, sim.TH] += angle_kick
    # history of the delayed quantity at the step times t_k = k h, from t = -Td - 2h
    hist = np.empty((ops.shape[0], n_steps + N + 4), dtype=complex)
    off = N + 2  # index of t = 0
    for k in range(off + 1):
        hist[:, k] = sim.q_equilibrium((k - off) * h)
    hist[:, off] = sim.q(x, 0.0, hist[:, off - N])
    out_t, out_dev = [], []
    with np.errstate(over="ignore", invalid="ignore"):
        _run(sim, x, hist, off, N, h, n_steps, sample_every, out_t, out_dev)
    tt = np.array(out_t)
    dev = np.array(out_dev).T
    rates = np.array([envelope_rate(tt, d) if np.isfinite(d).all() else np.inf for d in dev])
    return StationaryResult(ops=ops, t=tt, deviation=dev, growth_rate=rates,
                            delay_frame=delay_frame)


def _run(sim: _Stationary, x: np.ndarray, hist: np.ndarray, off: int, N: int, h: float,
         n_steps: int, sample_every: int, out_t: list, out_dev: list) -> None:
    """The Runge-Kutta loop (a diverging point runs on to inf/nan; its rate is inf)."""
    for n in range(n_steps):
        t = n * h
        j = n + off - N  # index of t - Td
        q0 = hist[:, j]
        q1 = hist[:, j + 1]
        qm = (-hist[:, j - 1] + 9.0 * q0 + 9.0 * q1 - hist[:, j + 2]) / 16.0 \
            if j + 2 <= n + off else 0.5 * (q0 + q1)
        k1 = sim.rhs(x, t, q0)
        k2 = sim.rhs(x + 0.5 * h * k1, t + 0.5 * h, qm)
        k3 = sim.rhs(x + 0.5 * h * k2, t + 0.5 * h, qm)
        k4 = sim.rhs(x + h * k3, t + h, q1)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        hist[:, n + off + 1] = sim.q(x, t + h, q1)
        if n % sample_every == 0:
            out_t.append(t + h)
            out_dev.append(sim.deviation(x, t + h))


class _Stationary:
    """States, equilibrium and right-hand side of the stationary-frame model, batched."""

    def __init__(self, p: VSCParams, ops: np.ndarray, frame: str) -> None:
        self.p, self.frame = p, frame
        m = ops.shape[0]
        vd, id_, iq = ops[:, 0], ops[:, 1], ops[:, 2]
        w0, Td = p.w0, p.Td
        v0 = vd.astype(complex)
        i0 = id_ + 1j * iq
        self.i0 = i0
        if p.lcl:
            vc0 = v0 / (1.0 + 1j * w0 * p.Cf * p.Rd)
            ig0 = i0 - 1j * w0 * p.Cf * vc0
        else:
            vc0, ig0 = np.zeros(m, complex), i0
        self.vg0 = v0 - (p.Rg + 1j * w0 * p.Lg) * ig0
        e0 = v0 + (p.Rf + 1j * w0 * p.Lf) * i0
        estar0 = e0 * (np.exp(1j * w0 * Td) if frame == "stationary" else 1.0)
        self.estar0 = estar0
        vff0 = v0 if p.feedforward != "off" else np.zeros(m, complex)
        dec = 1.0 if p.decoupling else 0.0
        z0 = (estar0 - vff0 - dec * 1j * w0 * p.Lf * i0) / p.ki_i
        # layout of the real state vector
        names = ["i_r", "i_i", "th", "w", "z_r", "z_i"]
        if p.feedforward == "filtered":
            names += ["vf_r", "vf_i"]
        if p.dc_link:
            names += ["vdc", "zdc"]
        elif p.outer_pq:
            names += ["pf", "qf", "zp", "zq"]
        if p.lcl:
            names += ["vc_r", "vc_i", "ig_r", "ig_i"]
        self.idx = {n: k for k, n in enumerate(names)}
        self.TH = self.idx["th"]
        x = np.zeros((m, len(names)))
        self._set(x, "i", i0)
        self._set(x, "z", z0)
        if p.feedforward == "filtered":
            self._set(x, "vf", v0)
        if p.dc_link:
            x[:, self.idx["vdc"]] = p.Vdc
            x[:, self.idx["zdc"]] = id_ / p.ki_dc
            self.p_src = np.real(e0 * np.conj(i0))
        elif p.outer_pq:
            x[:, self.idx["pf"]] = vd * id_
            x[:, self.idx["qf"]] = vd * iq
            x[:, self.idx["zp"]] = id_
            x[:, self.idx["zq"]] = iq
            self.p_ref, self.q_ref = vd * id_, vd * iq
        if p.lcl:
            self._set(x, "vc", vc0)
            self._set(x, "ig", ig0)
        self.iq_ref = iq
        self.x0 = x

    def _get(self, x: np.ndarray, name: str) -> np.ndarray:
        return x[:, self.idx[name + "_r"]] + 1j * x[:, self.idx[name + "_i"]]

    def _set(self, x: np.ndarray, name: str, val: np.ndarray) -> None:
        x[:, self.idx[name + "_r"]] = val.real
        x[:, self.idx[name + "_i"]] = val.imag

    def q_equilibrium(self, t: float) -> np.ndarray:
        """The delayed quantity before the kick (``t <= 0``)."""
        if self.frame == "controller":
            return self.estar0
        return self.estar0 * np.exp(1j * self.p.w0 * t)

    def _controller(self, x: np.ndarray, t: float, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(estar_c, theta_abs, eps, i_c, v_c, iref)`` at state ``x`` and PCC voltage ``v``."""
        p = self.p
        tha = p.w0 * t + x[:, self.TH]
        rot = np.exp(-1j * tha)
        i_c = self._get(x, "i") * rot
        v_c = v * rot
        eps = p.pll_gain_scale(np.abs(v)) * v_c.imag
        if p.dc_link:
            iref = p.kp_dc * (x[:, self.idx["vdc"]] - p.Vdc) + p.ki_dc * x[:, self.idx["zdc"]] \
                + 1j * self.iq_ref
        elif p.outer_pq:
            iref = x[:, self.idx["zp"]] + 1j * x[:, self.idx["zq"]]
        else:
            iref = self.i0
        if p.feedforward == "ideal":
            vff = v_c
        elif p.feedforward == "filtered":
            vff = self._get(x, "vf")
        else:
            vff = 0.0
        dec = 1.0 if p.decoupling else 0.0
        estar = p.kp_i * (iref - i_c) + p.ki_i * self._get(x, "z") + vff \
            + dec * 1j * p.w0 * p.Lf * i_c
        return estar, tha, eps, i_c, v_c, iref

    def _terminal(self, x: np.ndarray, t: float, q_delayed: np.ndarray) -> np.ndarray:
        if self.frame == "controller":
            return q_delayed * np.exp(1j * (self.p.w0 * t + x[:, self.TH]))
        return q_delayed

    def _pcc(self, x: np.ndarray, t: float, e: np.ndarray) -> np.ndarray:
        """The PCC voltage given the converter voltage ``e``."""
        p = self.p
        i = self._get(x, "i")
        if p.lcl:  # v = vc + Rd (i - ig): a state output
            return self._get(x, "vc") + p.Rd * (i - self._get(x, "ig"))
        # algebraic: Lf di/dt = e - v - Rf i and Lg di/dt = v - vg - Rg i
        vg = self.vg0 * np.exp(1j * p.w0 * t)
        return (p.Lg * (e - p.Rf * i) + p.Lf * (vg + p.Rg * i)) / (p.Lf + p.Lg)

    def q(self, x: np.ndarray, t: float, q_delayed: np.ndarray) -> np.ndarray:
        """The quantity the delay carries, at state ``x`` and time ``t``.

        It needs the PCC voltage, which needs the terminal voltage: the
        delayed command ``q_delayed`` of ``Td`` ago, already in the history.
        """
        e = self._terminal(x, t, q_delayed)
        v = self._pcc(x, t, e)
        estar, tha, *_ = self._controller(x, t, v)
        return estar if self.frame == "controller" else estar * np.exp(1j * tha)

    def rhs(self, x: np.ndarray, t: float, q_delayed: np.ndarray) -> np.ndarray:
        """``dx/dt`` given the delayed quantity ``q(t - Td)``."""
        p = self.p
        e = self._terminal(x, t, q_delayed)
        v = self._pcc(x, t, e)
        estar, tha, eps, i_c, v_c, iref = self._controller(x, t, v)
        i = self._get(x, "i")
        dx = np.zeros_like(x)
        self._set(dx, "i", (e - v - p.Rf * i) / p.Lf)
        dx[:, self.TH] = p.kp_pll * eps + x[:, self.idx["w"]]
        dx[:, self.idx["w"]] = p.ki_pll * eps
        self._set(dx, "z", iref - i_c)
        if p.feedforward == "filtered":
            wf = 2.0 * math.pi * p.ff_cutoff_hz
            self._set(dx, "vf", wf * (v_c - self._get(x, "vf")))
        if p.dc_link:
            vdc = x[:, self.idx["vdc"]]
            dx[:, self.idx["vdc"]] = (self.p_src - np.real(e * np.conj(i))) / (p.Cdc * vdc)
            dx[:, self.idx["zdc"]] = vdc - p.Vdc
        elif p.outer_pq:
            wf = 2.0 * math.pi * p.pq_filter_hz
            P = np.real(v * np.conj(i))
            Q = np.imag(np.conj(v) * i)
            dx[:, self.idx["pf"]] = wf * (P - x[:, self.idx["pf"]])
            dx[:, self.idx["qf"]] = wf * (Q - x[:, self.idx["qf"]])
            dx[:, self.idx["zp"]] = p.ki_p * (self.p_ref - x[:, self.idx["pf"]])
            dx[:, self.idx["zq"]] = p.ki_q * (self.q_ref - x[:, self.idx["qf"]])
        if p.lcl:
            ig = self._get(x, "ig")
            vg = self.vg0 * np.exp(1j * p.w0 * t)
            self._set(dx, "vc", (i - ig) / p.Cf)
            self._set(dx, "ig", (v - vg - p.Rg * ig) / p.Lg)
        return dx

    def deviation(self, x: np.ndarray, t: float) -> np.ndarray:
        """Distance of the current phasor (global frame) from its equilibrium (A)."""
        return np.abs(self._get(x, "i") * np.exp(-1j * self.p.w0 * t) - self.i0)
