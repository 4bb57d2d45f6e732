r"""The network's steady-state circuit at the fundamental: PCC voltage, Thevenin equivalent.

The converter injects ``S = P + j Q`` at the PCC (paper convention, q axis
leading, ``Q = vd iq``); the network seen from the PCC is a Thevenin source
``vg'`` behind an impedance ``Z``. In the PLL frame ``v = vg' + Z i`` with
``i = (P + j Q) / vd``, hence

.. math::

    |v_d^2 - Z S| = v_g' v_d, \qquad
    (v_d^2 - a)^2 + b^2 = v_g'^2 v_d^2 \quad (Z S = a + j b),

and for the paper's inductive grid ``Z = j X``, ``X = w0 Lg``:
``(vd^2 + X Q)^2 + (X P)^2 = vg^2 vd^2``. :func:`solve_pcc_voltage` returns
the high-voltage root, ``None`` when there is none (voltage collapse).

This is the one home of these facts: the environment (the truth) and the
safety filter's voltage guard (an estimate from nominal parameters) call
:func:`solve_pcc_voltage`; the clairvoyant MPC states the same circuit as
constraints with :func:`pcc_equation` (plain arithmetic, so CasADi symbols
work).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cisopt.model.params import VSCParams

__all__ = [
    "Thevenin",
    "solve_pcc_voltage",
    "as_impedance",
    "grid_thevenin",
    "operating_point",
    "pcc_equation",
]


def solve_pcc_voltage(vg: float, P: float, Q: float, X: float | complex) -> float | None:
    """PCC d-axis voltage for grid amplitude ``vg`` and injection (P, Q) through ``X``.

    ``X`` is the grid reactance (Ohm) or, complex, the Thevenin impedance
    ``Z`` seen from the PCC (then ``vg`` is the Thevenin source amplitude).
    Returns the high-voltage root of ``|vd^2 - Z (P + j Q)| = vg vd`` (module
    doc); ``None`` when no operating point exists (voltage collapse).

    Example:
        >>> round(solve_pcc_voltage(155.6, 0.0, 0.0, 6.283), 6)
        155.6
        >>> solve_pcc_voltage(155.6, 3000.0, 0.0, 6.283) is None  # beyond Vg^2 / (2 X)
        True
    """
    if isinstance(X, complex):
        zs = X * complex(P, Q)
        b = vg * vg + 2.0 * zs.real
        disc = b * b - 4.0 * abs(zs) ** 2
    else:
        b = vg * vg - 2.0 * X * Q
        disc = b * b - 4.0 * X * X * (P * P + Q * Q)
    if b <= 0.0 or disc < 0.0:
        return None
    u = 0.5 * (b + math.sqrt(disc))
    return math.sqrt(u) if u > 0 else None


def pcc_equation(v: Any, P: Any, Q: Any, vg: Any, Z: complex) -> tuple[tuple[Any, Any],
                                                                        tuple[Any, Any]]:
    """The circuit as constraints: ``((lhs, rhs), (lhs2, rhs2))``.

    ``lhs == rhs`` is ``(v^2 - a)^2 + b^2 = vg^2 v^2`` with ``Z (P + j Q) = a + j b``;
    ``lhs2 >= rhs2`` (``2 v^2 >= vg^2 + 2 a``) selects the high-voltage root
    that :func:`solve_pcc_voltage` returns. Plain arithmetic: floats, arrays
    and CasADi symbols work.
    """
    a = Z.real * P - Z.imag * Q
    b = Z.real * Q + Z.imag * P
    return ((v**2 - a) ** 2 + b**2, vg**2 * v**2), (2.0 * v**2, vg**2 + 2.0 * a)


def as_impedance(X: float | complex) -> complex:
    """The complex impedance of :func:`solve_pcc_voltage`'s ``X`` (a float is ``j X``)."""
    return X if isinstance(X, complex) else complex(0.0, X)


@dataclass(frozen=True)
class Thevenin:
    """The network seen from the PCC at the fundamental.

    Attributes:
        Z: The reactance ``X`` (a float, Ohm) of a purely inductive grid, else
            the complex Thevenin impedance (what :func:`solve_pcc_voltage` takes).
        k: ``|vg'| / |vg|``: the Thevenin source amplitude per grid amplitude.
    """

    Z: float | complex
    k: float = 1.0

    @property
    def impedance(self) -> complex:
        """``Z`` as a complex number (Ohm)."""
        return as_impedance(self.Z)

    def __iter__(self):
        """Unpack as ``Z, k``."""
        return iter((self.Z, self.k))

    def pcc_voltage(self, vg: float, P: float, Q: float) -> float | None:
        """:func:`solve_pcc_voltage` through this impedance (``vg``: Thevenin source)."""
        return solve_pcc_voltage(vg, P, Q, self.Z)

    def source_from_measurement(self, vd: float, P: float, Q: float) -> float:
        """Thevenin source amplitude implied by a measured ``vd`` at injection (P, Q).

        ``vg' = |vd - Z (P + j Q) / vd|``: the inverse of :meth:`pcc_voltage`.
        """
        return float(abs(vd - self.impedance * complex(P, Q) / vd))


def grid_thevenin(vsc: VSCParams) -> Thevenin:
    """The Thevenin equivalent of the network of ``vsc`` at the fundamental.

    The paper's grid is the reactance ``Z = w0 Lg`` (a float, ``k = 1``);
    with ``Rg > 0`` or the LCL filter's damped capacitor (``Zc = Rd +
    1/(j w0 Cf)``) it is the complex ``Z = Zg || Zc`` of the Thevenin
    equivalent, whose source is ``vg Zc / (Zg + Zc)``.

    Example:
        >>> th = grid_thevenin(VSCParams())
        >>> round(th.Z, 4), th.k
        (6.2832, 1.0)
    """
    zg = complex(vsc.Rg, vsc.w0 * vsc.Lg)
    if not vsc.lcl:
        return Thevenin(vsc.w0 * vsc.Lg, 1.0) if vsc.Rg == 0.0 else Thevenin(zg, 1.0)
    zc = complex(vsc.Rd, -1.0 / (vsc.w0 * vsc.Cf))
    return Thevenin(zg * zc / (zg + zc), abs(zc / (zg + zc)))


def operating_point(vd: float, P: float, Q: float) -> np.ndarray:
    """The operating point ``(vd, id, iq) = (vd, P / vd, Q / vd)`` of an injection.

    The one conversion from power (W, var) at a PCC voltage (V) to the
    currents (A) the stability region and the eigenvalue truth take.

    Example:
        >>> operating_point(150.0, 1500.0, -300.0).tolist()
        [150.0, 10.0, -2.0]
    """
    return np.array([vd, P / vd, Q / vd])
