r"""Elements that compose the converter-grid system around the current loop.

The core of every system is the paper's grid-following converter
(:class:`cisopt.model.vsc.GridFollowingVSC`: SRF-PLL, PI current control with
feed-forward and decoupling, computation + PWM delay, behind ``Lf``). Two
kinds of element attach to it, chosen by flags of
:class:`~cisopt.model.params.VSCParams`:

* an **outer loop** that produces the current references ``i* = (id*, iq*)``
  from its own states (:class:`CurrentReference` — none, the references are
  the operating point —, :class:`DCLink`, :class:`OuterPQ`);
* a **network** between the PCC and the stiff grid source ``vg``
  (:class:`InductiveGrid` — ``Lg``, ``Rg``, the paper's —, :class:`LCLNetwork`
  — a damped shunt capacitor at the PCC before ``Lg``).

Every element shares the operating point ``(vd, id, iq)``: ``vd`` the PCC
voltage (d axis of the PLL frame, ``vq = 0``), ``(id, iq)`` the converter
current. Outer-loop set-points (``SteadyState.ref``) are chosen so that this
point is the equilibrium. Each element supplies its steady state, its
nonlinear equations and their batched linearization; the model checks them
against finite differences, eigenvalues against the generalized Nyquist
criterion, and so on (``tests/test_systems.py``).

Powers follow the package convention (paper: ``P = vd id``, ``Q = vd iq``,
no factor 3/2), also on the DC side of :class:`DCLink` — the DC-link gains
are the ones for this convention.
"""

from __future__ import annotations

import math

import numpy as np

from cisopt.model.params import VSCParams
from cisopt.types import ComplexArray, FloatArray

__all__ = [
    "Element",
    "OuterLoop",
    "CurrentReference",
    "DCLink",
    "OuterPQ",
    "Network",
    "InductiveGrid",
    "LCLNetwork",
    "make_outer_loop",
    "make_network",
]

#: The +90 degree rotation ``J`` of the dq plane (q leads d).
J2 = np.array([[0.0, -1.0], [1.0, 0.0]])
_I2 = np.eye(2)


class Element:
    """Common part of every element: its parameters and its state names."""

    state_names: tuple[str, ...] = ()

    def __init__(self, params: VSCParams) -> None:
        """Bind the element to the system parameters it reads."""
        self.params = params

    @property
    def n(self) -> int:
        """Number of the element's states."""
        return len(self.state_names)


# ===================================================================== outer loops
class OuterLoop(Element):
    """Produces the current references from its states; the base has none.

    Hooks (``x`` are the element's own states, ``ref`` its set-points):

    * :meth:`steady_state` — states and set-points at the equilibrium;
    * :meth:`iref` — the current reference ``(id*, iq*)`` (affine in ``x``
      with the constant Jacobian :attr:`G`);
    * :meth:`dynamics` — ``dx/dt`` given the PCC voltage ``v``, the converter
      current ``i`` and terminal voltage ``e`` (global frame);
    * :meth:`linear_rows` — the batched Jacobian of :meth:`dynamics` with
      respect to ``(x, di, dv, de)``.
    """

    @property
    def G(self) -> FloatArray:  # noqa: N802 - matrix name
        """``d i* / d x``, shape ``(2, n)``."""
        return np.zeros((2, self.n))

    #: Names of the set-points in ``SteadyState.ref``.
    ref_names: tuple[str, ...] = ("id*", "iq*")

    def steady_state(
        self, v0: FloatArray, i0: FloatArray, e0: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """``(x0, ref)`` at the equilibrium with PCC voltage ``v0``, current ``i0``."""
        return np.zeros(0), i0.copy()

    def iref(self, x: FloatArray, ref: FloatArray) -> FloatArray:
        """Current reference ``(id*, iq*)`` in the PLL frame (A)."""
        return np.asarray(ref, dtype=float)[:2]

    def dynamics(
        self, x: FloatArray, ref: FloatArray, v: FloatArray, i: FloatArray, e: FloatArray
    ) -> FloatArray:
        """``dx/dt`` of the element."""
        return np.zeros(0)

    def linear_rows(self, ops: FloatArray, e0: FloatArray) -> dict[str, FloatArray]:
        """Batched Jacobian blocks of :meth:`dynamics`, each ``(n_ops, n, k)``.

        Keys ``"x"`` (own states), ``"i"``, ``"v"``, ``"e"`` (2 columns each).
        """
        m = ops.shape[0]
        z2 = np.zeros((m, self.n, 2))
        return {"x": np.zeros((m, self.n, self.n)), "i": z2, "v": z2, "e": z2}


class CurrentReference(OuterLoop):
    """No outer loop: the current references are the operating point (the paper)."""


class DCLink(OuterLoop):
    r"""DC-link capacitor with a DC-voltage PI that sets ``id*``.

    .. math::

        C_{dc} V_{dc} \dot V_{dc} &= P_{src} - e \cdot i \\
        \dot z_{dc} &= V_{dc} - V_{dc}^\ast \\
        i_d^\ast &= k_{p,dc} (V_{dc} - V_{dc}^\ast) + k_{i,dc} z_{dc}, \qquad
        i_q^\ast = \text{set-point}

    ``e . i`` is the converter's AC terminal power (lossless switches;
    package power convention, no 3/2), ``P_src`` the constant power of the
    DC source (storage behind its own converter), ``Vdc* = params.Vdc``.
    At the equilibrium ``P_src = e0 . i0`` and ``z_dc = id / ki_dc``. A
    higher DC voltage raises ``id*`` (exports more power): negative feedback.
    Set-points ``ref = (P_src, iq*)``. With ``Kp = 0.279 A/V`` the loop
    ``vd Kp / (Cdc Vdc s)`` crosses over at ``vd Kp / (2 pi Cdc Vdc)``: 10 Hz
    at ``vd = 111.6 V``, 15 Hz at 171.5 V.
    """

    state_names = ("Vdc", "z_dc")
    ref_names = ("P_src", "iq*")

    @property
    def G(self) -> FloatArray:  # noqa: N802
        """See the base class."""
        p = self.params
        return np.array([[p.kp_dc, p.ki_dc], [0.0, 0.0]])

    def steady_state(self, v0, i0, e0):
        """See the base class."""
        p = self.params
        return np.array([p.Vdc, i0[0] / p.ki_dc]), np.array([float(e0 @ i0), i0[1]])

    def iref(self, x, ref):
        """See the base class."""
        p = self.params
        return np.array([p.kp_dc * (x[0] - p.Vdc) + p.ki_dc * x[1], ref[1]])

    def dynamics(self, x, ref, v, i, e):
        """See the base class."""
        p = self.params
        return np.array([(ref[0] - float(e @ i)) / (p.Cdc * x[0]), x[0] - p.Vdc])

    def linear_rows(self, ops, e0):
        """See the base class."""
        p = self.params
        m = ops.shape[0]
        i0 = ops[:, 1:3]
        k = 1.0 / (p.Cdc * p.Vdc)  # P_src = e0.i0, so d(1/Vdc) multiplies zero
        rx = np.zeros((m, 2, 2))
        rx[:, 1, 0] = 1.0
        ri = np.zeros((m, 2, 2))
        ri[:, 0, :] = -k * e0
        re = np.zeros((m, 2, 2))
        re[:, 0, :] = -k * i0
        return {"x": rx, "i": ri, "v": np.zeros((m, 2, 2)), "e": re}


class OuterPQ(OuterLoop):
    r"""Integral P and Q loops on low-pass-filtered PCC measurements.

    .. math::

        P &= v \cdot i = v_d i_d + v_q i_q, \qquad
        Q = v \times i = v_d i_q - v_q i_d \\
        \dot P_f &= \omega_f (P - P_f), \qquad \dot Q_f = \omega_f (Q - Q_f) \\
        \dot z_P &= k_{i,P} (P^\ast - P_f), \qquad \dot z_Q = k_{i,Q} (Q^\ast - Q_f) \\
        i^\ast &= (z_P, z_Q)

    ``omega_f = 2 pi pq_filter_hz``. Both products are invariant under the
    frame rotation, so they are computed in the global frame. ``P, Q`` are
    measured at the PCC from the PCC voltage and the converter current (the
    controller's own current sensor; with the LCL filter the capacitor's
    reactive current, ``w0 Cf vd`` ~ 0.5 A, is not counted). Set-points
    ``ref = (P*, Q*) = (vd id, vd iq)``: the package convention.
    """

    state_names = ("P_f", "Q_f", "z_P", "z_Q")
    ref_names = ("P*", "Q*")

    @property
    def G(self) -> FloatArray:  # noqa: N802
        """See the base class."""
        return np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

    def steady_state(self, v0, i0, e0):
        """See the base class."""
        P0 = float(v0 @ i0)
        Q0 = float(v0[0] * i0[1] - v0[1] * i0[0])
        return np.array([P0, Q0, i0[0], i0[1]]), np.array([P0, Q0])

    def iref(self, x, ref):
        """See the base class."""
        return np.array([x[2], x[3]])

    def dynamics(self, x, ref, v, i, e):
        """See the base class."""
        p = self.params
        wf = 2.0 * math.pi * p.pq_filter_hz
        P = float(v @ i)
        Q = float(v[0] * i[1] - v[1] * i[0])
        return np.array(
            [wf * (P - x[0]), wf * (Q - x[1]), p.ki_p * (ref[0] - x[0]),
             p.ki_q * (ref[1] - x[1])]
        )

    def linear_rows(self, ops, e0):
        """See the base class."""
        p = self.params
        m = ops.shape[0]
        wf = 2.0 * math.pi * p.pq_filter_hz
        vd, id_, iq = ops[:, 0], ops[:, 1], ops[:, 2]
        rx = np.zeros((m, 4, 4))
        rx[:, 0, 0] = rx[:, 1, 1] = -wf
        rx[:, 2, 0] = -p.ki_p
        rx[:, 3, 1] = -p.ki_q
        ri = np.zeros((m, 4, 2))
        ri[:, 0, 0] = wf * vd  # dP = v0 . di + i0 . dv, v0 = (vd, 0)
        ri[:, 1, 1] = wf * vd  # dQ = vd diq + iq dvd - id dvq
        rv = np.zeros((m, 4, 2))
        rv[:, 0, 0], rv[:, 0, 1] = wf * id_, wf * iq
        rv[:, 1, 0], rv[:, 1, 1] = wf * iq, -wf * id_
        return {"x": rx, "i": ri, "v": rv, "e": np.zeros((m, 4, 2))}


# ===================================================================== networks
class Network(Element):
    """What lies between the PCC and the stiff grid source ``vg``.

    Hooks: :meth:`steady_state`, :meth:`close` (batched closed-loop
    matrices), :meth:`impedance` (the network seen from the PCC, the
    ``Zg,dq`` of the generalized Nyquist criterion) and
    :meth:`loop_at_infinity`. A network with states also gives the PCC
    voltage from them (``pcc_voltage``) and their ``dynamics``; without
    states the PCC node is algebraic and the model solves it
    (:meth:`GridFollowingVSC.pcc_voltage`).
    """


class InductiveGrid(Network):
    r"""A stiff source ``vg`` behind ``Lg``, ``Rg`` (the paper).

    ``Lg di/dt = v - vg - Rg i - w0 Lg J i``. Without a capacitor at the PCC
    the PCC voltage is algebraic: eliminating ``di/dt`` between this and the
    converter's inductor equation gives it as an affine function of the
    converter state (:meth:`GridFollowingVSC.pcc_voltage`).
    """

    def steady_state(self, v0: FloatArray, i0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(x_net, vg)`` at the equilibrium."""
        p = self.params
        return np.zeros(0), v0 - p.Rg * i0 - p.w0 * p.Lg * (J2 @ i0)

    def impedance(self, s: ComplexArray) -> ComplexArray:
        """``Zg,dq(s) = (s I + w0 J) Lg + Rg I``, shape ``(F, 2, 2)``."""
        p = self.params
        Z = np.empty((s.size, 2, 2), dtype=complex)
        Z[:, 0, 0] = Z[:, 1, 1] = s * p.Lg + p.Rg
        Z[:, 0, 1] = -p.w0 * p.Lg
        Z[:, 1, 0] = p.w0 * p.Lg
        return Z

    def loop_at_infinity(self, C: FloatArray, B: FloatArray) -> FloatArray:
        """``L(inf) = -Lg C B`` (the first Markov parameter of ``Yc`` times ``s Lg``)."""
        return -self.params.Lg * np.einsum("ak,nkb->nab", C, B)

    def close(
        self, A: FloatArray, B: FloatArray, C: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Batched ``(A_cl, B_vg, K, M^-1)``: the algebraic PCC voltage eliminated.

        ``dv = K dx + M^-1 dvg`` with ``M = I - Lg B_i`` and
        ``K = M^-1 ((Rg I + w0 Lg J) C + Lg A_i)`` (``A_i, B_i`` the current
        rows of ``A, B``); ``A_cl = A + B K``, ``B_vg = B M^-1``.
        """
        p = self.params
        Ai, Bi = A[:, 0:2, :], B[:, 0:2, :]
        Zs = p.Rg * _I2 + p.w0 * p.Lg * J2
        M = _I2 - p.Lg * Bi
        Minv = np.linalg.inv(M)
        K = Minv @ ((Zs @ C)[None] + p.Lg * Ai)
        return A + B @ K, B @ Minv, K, Minv


class LCLNetwork(Network):
    r"""A shunt capacitor ``Cf`` with series ``Rd`` at the PCC, then ``Lg``, ``Rg``.

    With ``Lf`` on the converter side this is the LCL filter. States: the
    capacitor voltage ``vc`` and the grid current ``ig`` (global frame)::

        i_cap = i + i_inj - ig,        v = vc + Rd i_cap
        Cf dvc/dt = i_cap - w0 Cf J vc
        Lg dig/dt = v - vg - Rg ig - w0 Lg J ig

    ``Rd > 0`` makes the PCC voltage an output of the states (no algebraic
    loop). The network seen from the PCC is ``Lg`` in parallel with the
    capacitor branch, ``Zg' = Zg (I + Ycap Zg)^-1`` with
    ``Ycap = (Rd I + ((s I + w0 J) Cf)^-1)^-1``: stable (a damped passive
    circuit), so the open-loop RHP poles of the Nyquist loop are still the
    converter's; ``L(inf) = 0`` since ``Zg' -> Rd``.
    """

    state_names = ("vc_d", "vc_q", "ig_d", "ig_q")

    def steady_state(self, v0, i0):
        """See the base class."""
        p = self.params
        # i_cap = Cf w0 J vc and v0 = vc + Rd i_cap  =>  vc = (I + Rd Cf w0 J)^-1 v0
        vc = np.linalg.solve(_I2 + p.Rd * p.Cf * p.w0 * J2, v0)
        icap = p.Cf * p.w0 * (J2 @ vc)
        ig = i0 - icap
        vg = v0 - p.Rg * ig - p.w0 * p.Lg * (J2 @ ig)
        return np.concatenate([vc, ig]), vg

    def pcc_voltage(self, xn: FloatArray, i: FloatArray, i_inj: FloatArray) -> FloatArray:
        """``v = vc + Rd (i + i_inj - ig)``."""
        return xn[0:2] + self.params.Rd * (i + i_inj - xn[2:4])

    def dynamics(
        self, xn: FloatArray, v: FloatArray, i: FloatArray, vg: FloatArray, i_inj: FloatArray
    ) -> FloatArray:
        """``d/dt [vc, ig]``."""
        p = self.params
        vc, ig = xn[0:2], xn[2:4]
        dvc = (i + i_inj - ig) / p.Cf - p.w0 * (J2 @ vc)
        dig = (v - vg - p.Rg * ig - p.w0 * p.Lg * (J2 @ ig)) / p.Lg
        return np.concatenate([dvc, dig])

    def close(
        self, A: FloatArray, B: FloatArray, C: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Batched ``(A_cl, B_vg, C_v, D_v)`` of the closed loop ``[x, vc, ig]``.

        ``v = C_v x_cl + D_v dvg`` with ``D_v = 0`` (no feed-through from
        ``vg``); ``B_vg`` is the input matrix of a grid-source perturbation.
        """
        p = self.params
        n, nx = A.shape[0], A.shape[1]
        Cv = np.zeros((2, nx + 4))
        Cv[:, :nx] = p.Rd * C
        Cv[:, nx : nx + 2] = _I2
        Cv[:, nx + 2 :] = -p.Rd * _I2
        Acl = np.zeros((n, nx + 4, nx + 4))
        Acl[:, :nx, :nx] = A
        Acl[:, :nx, :] += B @ Cv
        Acl[:, nx : nx + 2, :nx] = C / p.Cf
        Acl[:, nx : nx + 2, nx : nx + 2] = -p.w0 * J2
        Acl[:, nx : nx + 2, nx + 2 :] = -_I2 / p.Cf
        Acl[:, nx + 2 :, :] = Cv / p.Lg
        Acl[:, nx + 2 :, nx + 2 :] -= (p.Rg * _I2 + p.w0 * p.Lg * J2) / p.Lg
        Bvg = np.zeros((n, nx + 4, 2))
        Bvg[:, nx + 2 :, :] = -_I2 / p.Lg
        return Acl, Bvg, np.broadcast_to(Cv, (n, 2, nx + 4)).copy(), np.zeros((n, 2, 2))

    def current_injection_input(self, B: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(B_inj, D_inj)``: a current ``i_inj`` into the PCC node, batched."""
        p = self.params
        n, nx = B.shape[0], B.shape[1]
        Bi = np.zeros((n, nx + 4, 2))
        Bi[:, :nx] = p.Rd * B
        Bi[:, nx : nx + 2] = _I2 / p.Cf
        Bi[:, nx + 2 :] = p.Rd * _I2 / p.Lg
        return Bi, np.broadcast_to(p.Rd * _I2, (n, 2, 2)).copy()

    def capacitor_admittance(self, s: ComplexArray) -> ComplexArray:
        """``Ycap(s)`` of the damped capacitor branch, shape ``(F, 2, 2)``."""
        p = self.params
        Yc = p.Cf * (s[:, None, None] * _I2 + p.w0 * J2)
        return Yc @ np.linalg.inv(_I2 + p.Rd * Yc)

    def impedance(self, s):
        """See the base class."""
        Zg = InductiveGrid(self.params).impedance(s)
        Ycap = self.capacitor_admittance(s)
        return Zg @ np.linalg.inv(_I2 + Ycap @ Zg)

    def loop_at_infinity(self, C, B):
        """See the base class."""
        return np.zeros((B.shape[0], 2, 2))


def make_outer_loop(params: VSCParams) -> OuterLoop:
    """The outer loop the parameters select."""
    if params.dc_link:
        return DCLink(params)
    if params.outer_pq:
        return OuterPQ(params)
    return CurrentReference(params)


def make_network(params: VSCParams) -> Network:
    """The network the parameters select."""
    return LCLNetwork(params) if params.lcl else InductiveGrid(params)
