r"""The grid-following VSC, its grid connection, steady state and linearization.

System (paper Sec. IV, Fig. 3): a three-phase VSC behind the converter-side
inductor ``Lf`` feeds the point of common coupling (PCC); the PCC connects to
an ideal grid voltage source through the grid-side inductor ``Lg``. The
converter is controlled in the frame of an SRF-PLL by PI current controllers
with PCC-voltage feed-forward and dq decoupling; the modulator adds the
computation + PWM delay ``Td``.

Frames and conventions
----------------------
* The *global* dq frame rotates at ``w0 = 2*pi*f0`` and is aligned with the
  steady-state PCC voltage, so at the operating point ``v = (vd, 0)``. The
  PLL frame is rotated from it by the PLL angle deviation ``theta`` (zero at
  the operating point). Space vectors are ``x = xd + j xq`` with the q axis
  *leading* d by 90 degrees; ``J = [[0, -1], [1, 0]]`` is the +90 degree
  rotation and ``R(theta) = cos(theta) I + sin(theta) J``.
* Park's transform is amplitude-invariant: ``vd`` is the peak phase voltage.
* Currents ``i`` flow *out of the converter* into the PCC (generator
  convention). Powers follow the paper, eqs. (P = vd id, Q = vd iq): with the
  q axis leading, ``iq > 0`` is a current that leads the PCC voltage, so the
  paper's ``Q > 0`` is reactive power *absorbed* by the converter in the usual
  IEEE sense (Q_ieee = vq id - vd iq = -Q). The factor 3/2 of the
  amplitude-invariant transform is left out of P and Q as in the paper.

State vector (converter subsystem, input PCC voltage ``v``, output ``i``)
--------------------------------------------------------------------------
``x = [id, iq, theta, w, zd, zq, xdel (2 n_pade), vf (2, filtered ff only)]``

.. math::

    \dot\theta &= k_{p,pll}\,\varepsilon + w, \qquad
    \dot w = k_{i,pll}\,\varepsilon, \qquad
    \varepsilon = g\, [R(-\theta) v]_q \\
    \dot z &= i^\ast - R(-\theta) i \\
    e^\ast_c &= k_{p,i}(i^\ast - R(-\theta) i) + k_{i,i} z + v_{ff}
               + d\,\omega_0 L_f J R(-\theta) i \\
    e_c &= \mathrm{Pade}_n(e^{-s T_d})\{e^\ast_c\} \quad\text{(per axis)} \\
    L_f \dot i &= R(\theta) e_c - v - R_f i - \omega_0 L_f J i

with ``g = 1/(sqrt(2) v_base)`` (``pll_input="per_unit"``, default), ``1/|v|``
(``"normalized"``) or ``1`` (``"volts"``),
``v_ff = R(-theta) v`` (ideal), a first-order low-pass of it (filtered) or 0,
``d = 1`` with decoupling. The delay is modelled in the controller frame (the
modulator is assumed to advance its angle by ``w0 Td``, the usual practice).

Grid (stiff source ``vg`` behind ``Lg``, ``Rg``)::

    Lg di/dt = v - vg - Rg i - w0 Lg J i

With no capacitor at the PCC the PCC voltage is algebraic: eliminating
``di/dt`` between the two inductor equations gives ``v`` as an affine function
of the state, which closes the loop (``closed_loop_matrix``).

Composition
-----------
The flags ``dc_link``, ``outer_pq`` and ``lcl`` of
:class:`~cisopt.model.params.VSCParams` add the elements of
:mod:`cisopt.model.elements`: an outer loop whose states follow the core
states and produce ``i*`` (the core then takes ``i*`` from it), and a network
whose states (if any) follow the converter's in the closed-loop state
``x_cl = [x, x_net]``. Named combinations are the presets of
:mod:`cisopt.model.systems`. The converter subsystem (input ``v``, output
``i``) always has ``D = 0``, so its admittance is strictly proper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.signal

from cisopt.errors import InvalidOperatingPointError
from cisopt.model.elements import J2, InductiveGrid, make_network, make_outer_loop
from cisopt.model.params import VSCParams
from cisopt.types import FloatArray

__all__ = [
    "GridFollowingVSC",
    "SteadyState",
    "J2",
    "as_operating_points",
    "pade_realization",
]

_I2 = np.eye(2)
_UNIT_D = np.array([1.0, 0.0])


def rot(theta: float) -> FloatArray:
    """Rotation matrix R(theta) = cos I + sin J."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def pade_realization(Td: float, order: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """State-space realization ``(A, B, C, D)`` of the order-``n`` Pade of exp(-s Td).

    The realization is built for the normalized delay ``exp(-s')`` (well
    scaled coefficients) and mapped by ``s' = s Td``. ``order = 0`` or
    ``Td = 0`` is the identity (no states, ``D = 1``).
    """
    if order == 0 or Td == 0.0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), 1.0
    num, den = _pade_coeffs(order)
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return A / Td, B / Td, C, float(D[0, 0])


def _pade_coeffs(n: int) -> tuple[FloatArray, FloatArray]:
    # Pade (n, n) of exp(-s): den_k = (2n-k)! n! / ((2n)! k! (n-k)!), num_k = (-1)^k den_k
    den = np.array(
        [
            math.factorial(2 * n - k) * math.factorial(n)
            / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k))
            for k in range(n + 1)
        ]
    )
    num = den * np.array([(-1.0) ** k for k in range(n + 1)])
    # numpy polynomial order: highest power first
    return num[::-1].copy(), den[::-1].copy()


def as_operating_points(ops: object, *, name: str = "operating points") -> FloatArray:
    """Validate and return operating points as a float array of shape ``(n, 3)``.

    Columns are ``(vd, id, iq)`` in V, A, A. A single point ``(vd, id, iq)`` is
    a batch of one. Non-finite values and ``vd <= 0`` raise
    :class:`~cisopt.errors.InvalidOperatingPointError` naming the first bad
    row and field; nothing is dropped.
    """
    arr = np.asarray(ops, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidOperatingPointError(
            f"{name} must have shape (n, 3) with columns vd, id, iq; got shape {np.shape(ops)}"
        )
    fields = ("vd", "id", "iq")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise InvalidOperatingPointError(
            f"{fields[col]} must be a finite number (row {row}); got {arr[row, col]!r}"
        )
    nonpos = arr[:, 0] <= 0.0
    if nonpos.any():
        row = int(np.argmax(nonpos))
        raise InvalidOperatingPointError(
            f"vd must be a finite float > 0 V (row {row}); got {arr[row, 0]!r}"
        )
    return arr


@dataclass(frozen=True)
class SteadyState:
    """Equilibrium of the converter-grid system at one operating point.

    Attributes:
        op: ``(vd, id, iq)`` at the PCC in the PLL frame (V, A, A).
        x: Converter state vector at equilibrium (core and outer-loop states).
        v: PCC voltage in the global frame, ``(vd, 0)`` (V).
        i: Converter output current ``(id, iq)`` (A).
        e: Converter terminal voltage (global frame, V).
        vg: Grid source voltage behind Lg (global frame, V); its magnitude is
            the grid voltage amplitude, its angle the load angle of the PCC
            relative to the grid.
        P: Active power ``vd * id`` (W, paper convention).
        Q: Reactive power ``vd * iq`` (var, paper convention; see module doc).
        ref: Set-points of the outermost loop that make ``op`` the
            equilibrium: ``(id*, iq*)`` for the bare current loop,
            ``(P_src, iq*)`` with the DC link, ``(P*, Q*)`` with the outer
            power loops (``GridFollowingVSC.ref_names``).
        x_net: Network states at equilibrium (empty without an LCL filter).
    """

    op: tuple[float, float, float]
    x: FloatArray
    v: FloatArray
    i: FloatArray
    e: FloatArray
    vg: FloatArray
    P: float
    Q: float
    ref: FloatArray
    x_net: FloatArray

    @property
    def x_closed(self) -> FloatArray:
        """Closed-loop state ``[x, x_net]`` at equilibrium."""
        return np.concatenate([self.x, self.x_net])

    @property
    def vg_amplitude(self) -> float:
        """Grid source voltage amplitude (V, peak phase)."""
        return float(np.hypot(*self.vg))

    @property
    def delta(self) -> float:
        """Angle of the PCC voltage ahead of the grid voltage (rad)."""
        return float(-math.atan2(self.vg[1], self.vg[0]))


class GridFollowingVSC:
    """The paper's converter-grid system: model, steady state, linearization.

    Args:
        params: VSC and grid parameters (defaults: the paper's Table I).

    Example:
        >>> vsc = GridFollowingVSC()
        >>> ss = vsc.steady_state((155.6, 10.0, 0.0))
        >>> round(ss.P)
        1556
        >>> vsc.closed_loop_matrix([(155.6, 10.0, 0.0)]).shape[-1] == vsc.nx
        True
    """

    def __init__(self, params: VSCParams | None = None) -> None:
        self.params = params if params is not None else VSCParams()
        p = self.params
        self._Ad, self._Bd, self._Cd, self._Dd = pade_realization(p.Td, p.pade_order)
        self.n_pade = self._Ad.shape[0]
        #: Delay in the stationary frame: the Pade acts on the alpha-beta command, i.e. on
        #: the global-frame command with s -> s + j w0 (its states turn at -w0: H(s + j w0)).
        self._stationary = p.delay_frame == "stationary" and self.n_pade > 0
        self.outer = make_outer_loop(p)
        self.network = make_network(p)

    # --------------------------------------------------------------- layout
    @cached_property
    def core_state_names(self) -> tuple[str, ...]:
        """Names of the current-loop, PLL, delay and feed-forward states."""
        names = ["id", "iq", "theta", "w_pll", "z_d", "z_q"]
        names += [f"delay_d{k}" for k in range(self.n_pade)]
        names += [f"delay_q{k}" for k in range(self.n_pade)]
        if self.params.feedforward == "filtered":
            names += ["vff_d", "vff_q"]
        return tuple(names)

    @cached_property
    def state_names(self) -> tuple[str, ...]:
        """Names of the converter states (core, then outer loop), in order."""
        return self.core_state_names + self.outer.state_names

    @cached_property
    def closed_state_names(self) -> tuple[str, ...]:
        """Names of the closed-loop states (converter, then network)."""
        return self.state_names + self.network.state_names

    @property
    def nx(self) -> int:
        """Number of converter states."""
        return len(self.state_names)

    @property
    def nx_core(self) -> int:
        """Number of core states."""
        return len(self.core_state_names)

    @property
    def nx_closed(self) -> int:
        """Number of closed-loop states."""
        return len(self.closed_state_names)

    @property
    def ref_names(self) -> tuple[str, ...]:
        """Names of the set-points in :attr:`SteadyState.ref`."""
        return self.outer.ref_names

    @property
    def _sl_del_d(self) -> slice:
        return slice(6, 6 + self.n_pade)

    @property
    def _sl_del_q(self) -> slice:
        return slice(6 + self.n_pade, 6 + 2 * self.n_pade)

    @property
    def _i_vf(self) -> int:
        return 6 + 2 * self.n_pade

    @property
    def ff_feedthrough(self) -> float:
        """Gain ``c`` from PCC voltage to converter voltage at infinite frequency.

        ``e = e_x(x) + c v``: the Pade feed-through times the ideal
        feed-forward (0 when the feed-forward is filtered or off). With the
        delay in the stationary frame the gain is the matrix ``c R(-w0 Td)``
        (:attr:`ff_feedthrough_matrix`).
        """
        return self._Dd if self.params.feedforward == "ideal" else 0.0

    @property
    def ff_feedthrough_matrix(self) -> FloatArray:
        """``C`` in ``e = e_x(x) + C v`` (2 x 2): ``c I`` in either delay frame.

        The Pade's feed-through ``D`` passes the feed-forward unrotated: with
        the delay in the stationary frame the rotation ``e^{-j w0 Td}`` is
        the low-frequency value of ``H(s + j w0)``, carried by its states.
        """
        return self.ff_feedthrough * _I2

    # --------------------------------------------------------- steady state
    def steady_state(self, op: tuple[float, float, float] | FloatArray) -> SteadyState:
        """Equilibrium for the PCC operating point ``(vd, id, iq)``, ``vq = 0``.

        The current references equal ``(id, iq)``; the PLL angle is zero; the
        grid voltage behind ``Lg`` follows from the grid equation.
        """
        vd, id_, iq = (float(a) for a in as_operating_points(op)[0])
        p = self.params
        if p.ki_i <= 0.0:
            raise InvalidOperatingPointError(
                "ki_i must be > 0 for the current references to be an equilibrium; got "
                f"{p.ki_i}"
            )
        i0 = np.array([id_, iq])
        v0 = np.array([vd, 0.0])
        e0 = v0 + p.Rf * i0 + p.w0 * p.Lf * (J2 @ i0)
        vff0 = v0 if p.feedforward != "off" else np.zeros(2)
        dec = 1.0 if p.decoupling else 0.0
        # the command that the delay turns into e0 (stationary: e0 = H(j w0) e*0)
        estar0 = self._delay_dc_inverse() @ e0
        z0 = (estar0 - vff0 - dec * p.w0 * p.Lf * (J2 @ i0)) / p.ki_i
        x = np.zeros(self.nx_core)
        x[0:2] = i0
        x[4:6] = z0
        if self._stationary:
            # 0 = (A - j w0) z + B u0 with z = x_d + j x_q, u0 = e*0 as a complex number
            z = -np.linalg.solve(self._Ad - 1j * p.w0 * np.eye(self.n_pade),
                                 self._Bd[:, 0] * complex(estar0[0], estar0[1]))
            x[self._sl_del_d] = z.real
            x[self._sl_del_q] = z.imag
        elif self.n_pade:
            xd_unit = -np.linalg.solve(self._Ad, self._Bd[:, 0])
            x[self._sl_del_d] = xd_unit * estar0[0]
            x[self._sl_del_q] = xd_unit * estar0[1]
        if p.feedforward == "filtered":
            x[self._i_vf : self._i_vf + 2] = v0
        x_outer, ref = self.outer.steady_state(v0, i0, e0)
        x_net, vg = self.network.steady_state(v0, i0)
        return SteadyState(
            op=(vd, id_, iq), x=np.concatenate([x, x_outer]), v=v0, i=i0, e=e0, vg=vg,
            P=vd * id_, Q=vd * iq, ref=ref, x_net=x_net,
        )

    def _delay_dc_inverse(self) -> FloatArray:
        """``M`` with ``e*0 = M e0``: I, or the inverse of ``H(j w0)`` (stationary frame)."""
        if not self._stationary:
            return np.eye(2)
        w0 = self.params.w0
        h = complex(self._Cd[0] @ np.linalg.solve(1j * w0 * np.eye(self.n_pade) - self._Ad,
                                                  self._Bd[:, 0])) + self._Dd
        g = 1.0 / h
        return np.array([[g.real, -g.imag], [g.imag, g.real]])

    # ------------------------------------------------------------ nonlinear
    def _terminal_voltage(
        self, x: FloatArray, v: FloatArray, iref: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, FloatArray]:
        """Return ``(e_x, xdot_ctrl, eps, v_c)`` where ``e = e_x + c v``.

        ``x`` are the core states; ``xdot_ctrl`` holds the derivatives of the
        core states except the current.
        """
        p = self.params
        th = x[2]
        R = rot(th)
        Rt = R.T
        i = x[0:2]
        i_c = Rt @ i
        v_c = Rt @ v
        eps = p.pll_gain_scale(math.hypot(v[0], v[1])) * v_c[1]
        err = iref - i_c
        dec = 1.0 if p.decoupling else 0.0
        if p.feedforward == "filtered":
            vf = x[self._i_vf : self._i_vf + 2]
            v_ff_x, ideal = vf, False
        elif p.feedforward == "ideal":
            v_ff_x, ideal = v_c, True
        else:
            v_ff_x, ideal = np.zeros(2), False
        e_star = p.kp_i * err + p.ki_i * x[4:6] + v_ff_x + dec * p.w0 * p.Lf * (J2 @ i_c)
        dx = np.zeros(self.nx_core)
        dx[2] = p.kp_pll * eps + x[3]
        dx[3] = p.ki_pll * eps
        dx[4:6] = err
        # stationary frame: the delay carries the global-frame command R(theta) e*
        e_in = R @ e_star if self._stationary else e_star
        if self.n_pade:
            xd, xq = x[self._sl_del_d], x[self._sl_del_q]
            dx[self._sl_del_d] = self._Ad @ xd + self._Bd[:, 0] * e_in[0]
            dx[self._sl_del_q] = self._Ad @ xq + self._Bd[:, 0] * e_in[1]
            if self._stationary:  # (A - j w0) on z = x_d + j x_q
                dx[self._sl_del_d] += p.w0 * xq
                dx[self._sl_del_q] -= p.w0 * xd
            e_c = np.array([self._Cd[0] @ xd, self._Cd[0] @ xq]) + self._Dd * e_in
        else:
            e_c = e_in
        if p.feedforward == "filtered":
            wf = 2.0 * math.pi * p.ff_cutoff_hz
            dx[self._i_vf : self._i_vf + 2] = wf * (v_c - x[self._i_vf : self._i_vf + 2])
        e = e_c if self._stationary else R @ e_c
        # Split off the part of e proportional to v (ideal feed-forward through D).
        e_x = e - self._Dd * v if ideal else e
        return e_x, dx, eps, v_c

    def converter_voltage(self, x: FloatArray, v: FloatArray, ref: FloatArray) -> FloatArray:
        """Converter terminal voltage ``e`` (global frame) for PCC voltage ``v``.

        ``x`` is the converter state (closed-loop states beyond it are
        ignored), ``ref`` the set-points (:attr:`SteadyState.ref`).
        """
        iref = self._iref(x, ref)
        return (self._terminal_voltage(x[: self.nx_core], v, iref)[0]
                + self.ff_feedthrough_matrix @ v)

    def _iref(self, x: FloatArray, ref: FloatArray) -> FloatArray:
        """Current reference from the outer-loop states of the converter state ``x``."""
        return self.outer.iref(x[self.nx_core : self.nx], ref)

    def converter_dynamics(self, x: FloatArray, v: FloatArray, ref: FloatArray) -> FloatArray:
        """``dx/dt`` of the converter for PCC voltage ``v`` (global frame)."""
        p = self.params
        iref = self._iref(x, ref)
        e_x, dx, _, _ = self._terminal_voltage(x[: self.nx_core], v, iref)
        e = e_x + self.ff_feedthrough_matrix @ v
        i = x[0:2]
        dx[0:2] = (e - v - p.Rf * i - p.w0 * p.Lf * (J2 @ i)) / p.Lf
        xo = x[self.nx_core : self.nx]
        return np.concatenate([dx, self.outer.dynamics(xo, ref, v, i, e)])

    def pcc_voltage(
        self,
        x: FloatArray,
        vg: FloatArray,
        ref: FloatArray,
        i_inj: FloatArray | None = None,
        di_inj: FloatArray | None = None,
    ) -> FloatArray:
        """PCC voltage from the closed-loop state ``x`` (converter, then network).

        ``i_inj`` is a current injected into the PCC node (A, global frame)
        with derivative ``di_inj``. Without a capacitor at the PCC the node is
        algebraic and solved here (the grid current is ``i + i_inj``); with
        the LCL filter ``v = vc + Rd (i + i_inj - ig)``.
        """
        p = self.params
        i = x[0:2]
        zero = np.zeros(2)
        i_inj = zero if i_inj is None else i_inj
        di_inj = zero if di_inj is None else di_inj
        if not isinstance(self.network, InductiveGrid):
            return self.network.pcc_voltage(x[self.nx :], i, i_inj)
        c = self.ff_feedthrough_matrix
        # e_x does not depend on v (v enters e only through C v); any v will do.
        e_x, _, _, _ = self._terminal_voltage(x[: self.nx_core], _UNIT_D, self._iref(x, ref))
        num = (
            p.Lg * (e_x - p.Rf * i)
            + p.Lf * (vg + p.Rg * (i + i_inj))
            + p.w0 * p.Lf * p.Lg * (J2 @ i_inj)
            + p.Lf * p.Lg * di_inj
        )
        return np.linalg.solve(p.Lf * _I2 + p.Lg * (_I2 - c), num)

    def closed_loop_dynamics(
        self,
        x: FloatArray,
        vg: FloatArray,
        ref: FloatArray,
        i_inj: FloatArray | None = None,
        di_inj: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """``(dx/dt, v)`` of the closed-loop state ``[x, x_net]`` (with injection)."""
        v = self.pcc_voltage(x, vg, ref, i_inj, di_inj)
        dx = self.converter_dynamics(x[: self.nx], v, ref)
        if self.network.n:
            i_inj = np.zeros(2) if i_inj is None else i_inj
            dx = np.concatenate([dx, self.network.dynamics(x[self.nx :], v, x[0:2], vg, i_inj)])
        return dx, v

    # ------------------------------------------------------------ linear
    def linearize(self, ops: object) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Batched small-signal model of the converter at ``ops``.

        Returns ``(A, B, C)`` with ``A`` of shape ``(n, nx, nx)``, ``B`` of
        shape ``(n, nx, 2)`` (input: PCC voltage, global frame) and ``C`` of
        shape ``(2, nx)`` (output: converter current). Around the operating
        point ``R(theta) ~ I + theta J``, so the operating point enters only the
        column of ``theta``::

            d i_c = d i - d theta J i0,  d v_c = d v - d theta J v0,
            d e   = d e_c + d theta J e0.

        The core rows are built over ``[dx_core, dv, di*]``; the outer loop's
        ``di* = G dx_outer`` and its own rows (from ``di``, ``dv``, ``de``)
        complete the converter model.
        """
        ops = as_operating_points(ops)
        rows, d_e, e0 = self._core_rows(ops)
        n = ops.shape[0]
        nc, nx = self.nx_core, self.nx
        V, IR = slice(nc, nc + 2), slice(nc + 2, nc + 4)
        A = np.zeros((n, nx, nx))
        B = np.zeros((n, nx, 2))
        A[:, :nc, :nc] = rows[:, :, :nc]
        B[:, :nc] = rows[:, :, V]
        if self.outer.n:
            G = self.outer.G
            A[:, :nc, nc:] = rows[:, :, IR] @ G
            # de over [dx, dv]
            de_x = np.concatenate([d_e[:, :, :nc], d_e[:, :, IR] @ G], axis=2)
            de_v = d_e[:, :, V]
            r = self.outer.linear_rows(ops, e0)
            A[:, nc:, nc:] = r["x"]
            A[:, nc:, 0:2] += r["i"]
            A[:, nc:, :] += r["e"] @ de_x
            B[:, nc:] = r["v"] + r["e"] @ de_v
        C = np.zeros((2, nx))
        C[:, 0:2] = _I2
        return A, B, C

    def _core_rows(self, ops: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Core rows over ``[dx_core, dv, di*]`` and the rows of ``de``; also ``e0``."""
        p = self.params
        n = ops.shape[0]
        nx = self.nx_core
        vd, id_, iq = ops[:, 0], ops[:, 1], ops[:, 2]
        # Rows of the map [dx; dv; di*] -> quantity, shape (n, k, nx + 4).
        ncol = nx + 4
        TH, W, Z = 2, 3, slice(4, 6)
        V = slice(nx, nx + 2)
        IR = slice(nx + 2, nx + 4)

        Jv0 = np.stack([np.zeros(n), vd], axis=1)  # J v0 = (0, vd)
        Ji0 = np.stack([-iq, id_], axis=1)  # J i0
        e0 = np.stack([vd, np.zeros(n)], axis=1) + p.Rf * ops[:, 1:3] + p.w0 * p.Lf * Ji0
        Je0 = np.stack([-e0[:, 1], e0[:, 0]], axis=1)

        def zeros(k: int) -> FloatArray:
            return np.zeros((n, k, ncol))

        d_ic = zeros(2)
        d_ic[:, :, 0:2] = _I2
        d_ic[:, :, TH] = -Ji0
        d_vc = zeros(2)
        d_vc[:, :, V] = _I2
        d_vc[:, :, TH] = -Jv0
        d_eps = np.asarray(p.pll_gain_scale(vd)).reshape(-1, 1) * d_vc[:, 1, :]
        d_err = -d_ic
        d_err[:, :, IR] += _I2
        dec = 1.0 if p.decoupling else 0.0
        if p.feedforward == "ideal":
            d_vff = d_vc
        elif p.feedforward == "filtered":
            d_vff = zeros(2)
            d_vff[:, :, self._i_vf : self._i_vf + 2] = _I2
        else:
            d_vff = zeros(2)
        d_estar = p.kp_i * d_err + d_vff + dec * p.w0 * p.Lf * np.einsum("ab,nbk->nak", J2, d_ic)
        d_estar[:, :, Z] += p.ki_i * _I2

        rows = zeros(nx)
        rows[:, TH] = p.kp_pll * d_eps
        rows[:, TH, W] += 1.0
        rows[:, W] = p.ki_pll * d_eps
        rows[:, Z] = d_err
        if self._stationary:
            # the delay carries R(theta) e*: d(R e*) = d e* + J e*0 d theta
            estar0 = e0 @ self._delay_dc_inverse().T
            d_in = d_estar.copy()
            d_in[:, :, TH] += np.stack([-estar0[:, 1], estar0[:, 0]], axis=1)
        else:
            d_in = d_estar
        if self.n_pade:
            m = self.n_pade
            for axis, sl in ((0, self._sl_del_d), (1, self._sl_del_q)):
                r = np.zeros((n, m, ncol))
                r[:, :, sl] = self._Ad
                r += self._Bd[None, :, 0:1] * d_in[:, axis : axis + 1, :]
                if self._stationary:  # (A - j w0): x_d gains +w0 x_q, x_q gains -w0 x_d
                    other = self._sl_del_q if axis == 0 else self._sl_del_d
                    r[:, :, other] += (p.w0 if axis == 0 else -p.w0) * np.eye(m)
                rows[:, sl] = r
            d_ec = zeros(2)
            d_ec[:, 0, self._sl_del_d] = self._Cd[0]
            d_ec[:, 1, self._sl_del_q] = self._Cd[0]
            d_ec += self._Dd * d_in
        else:
            d_ec = d_in
        if p.feedforward == "filtered":
            wf = 2.0 * math.pi * p.ff_cutoff_hz
            sl = slice(self._i_vf, self._i_vf + 2)
            r = wf * d_vc.copy()
            r[:, :, sl] -= wf * _I2
            rows[:, sl] = r
        if self._stationary:
            d_e = d_ec.copy()
        else:
            d_e = d_ec.copy()
            d_e[:, :, TH] += Je0
        d_i = d_e.copy()
        d_i[:, :, V] -= _I2
        d_i[:, :, 0:2] -= p.Rf * _I2 + p.w0 * p.Lf * J2
        rows[:, 0:2] = d_i / p.Lf
        return rows, d_e, e0

    def closed_loop_matrix(self, ops: object) -> FloatArray:
        """Batched state matrix ``(n, nx_closed, nx_closed)`` of the closed loop.

        Without a capacitor at the PCC the algebraic PCC voltage is
        eliminated, ``dv = (I - Lg B_i)^-1 ((Rg I + w0 Lg J) C + Lg A_i) dx``
        (``A_i, B_i`` the current rows of ``A, B``) and ``A_cl = A + B K``;
        with the LCL filter the network states join
        (:meth:`cisopt.model.elements.LCLNetwork.close`).
        """
        A, B, C = self.linearize(ops)
        return self._close(A, B, C)

    def _close(self, A: FloatArray, B: FloatArray, C: FloatArray) -> FloatArray:
        return self.network.close(A, B, C)[0]

    # ---------------------------------------------------- python-control
    def state_space(self, op: object):  # -> control.StateSpace
        """Converter small-signal model as a ``control.StateSpace`` (v -> i)."""
        import control

        A, B, C = self.linearize(op)
        return control.ss(
            A[0], B[0], C, np.zeros((2, 2)),
            states=list(self.state_names), inputs=["vd", "vq"], outputs=["id", "iq"],
        )

    def closed_loop_state_space(self, op: object):  # -> control.StateSpace
        """Closed loop with the grid as a ``control.StateSpace``.

        Input: a perturbation of the grid source voltage ``vg`` (global frame,
        V); outputs: the PCC voltage (V) and the converter current (A). Its
        poles are the ground-truth modes of the converter-grid interaction.
        """
        import control

        A, B, C = self.linearize(op)
        closed = self.network.close(A, B, C)
        Acl, Bvg, Cv, Dv = (m[0] for m in closed)
        Ci = np.zeros((2, self.nx_closed))
        Ci[:, 0:2] = _I2
        return control.ss(
            Acl, Bvg, np.vstack([Cv, Ci]), np.vstack([Dv, np.zeros((2, 2))]),
            states=list(self.closed_state_names),
            inputs=["vg_d", "vg_q"], outputs=["vd", "vq", "id", "iq"],
        )
