r"""The ESS converter's operating limits and its battery: one model, one source of parameters.

:class:`OperatingLimits` holds the ratings (paper eqs. 3-10) and the battery
(energy, efficiencies, SOC range) together with the decision interval
``dt`` over which one action is held. Everything that needs the battery —
the projectors' SOC power bound, the environment's delivered power and SOC
update, the clairvoyant MPC's constraints — calls the methods here:

* :meth:`OperatingLimits.deliverable_power`: the charge and discharge power
  the SOC allows over the next interval,
  ``P_dis <= (SOC - SOC_min) E eta_d / dt``,
  ``P_ch <= (SOC_max - SOC) E / (eta_c dt)``;
* :meth:`OperatingLimits.soc_change`: ``(eta_c P_ch - P_dis / eta_d) dt / E``
  (paper eq. 7), written so that it also builds CasADi expressions;
* :meth:`OperatingLimits.clip_box`: the action box ``|P| <= Pmax``,
  ``|Q| <= Qmax``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError, did_you_mean

__all__ = ["OperatingLimits"]


@dataclass(frozen=True)
class OperatingLimits:
    """Operating limits A_op of the ESS converter and its battery (paper eqs. 3-10).

    Defaults fit the paper's scan ranges: currents within 20 A and vd within
    100-200 V. SOC limits apply only when a SOC is passed to ``project``.

    Attributes:
        p_max: Rated active power Pmax (W).
        q_max: Reactive capability Qmax (var).
        i_max: Converter current rating (A), ``sqrt(id^2 + iq^2) <= i_max``.
        v_min, v_max: Voltage operating range of vd (V).
        soc_min, soc_max: SOC bounds (fraction).
        energy: Energy capacity E (J).
        eta_c, eta_d: Charging and discharging efficiency.
        dt: Decision interval (s): how long one action is held. The SOC
            bounds hold over it, the environment's battery integrates over
            it and its swing equation is simulated over it.

    Example:
        >>> OperatingLimits().i_max
        20.0
        >>> OperatingLimits().deliverable_power(0.5)  # (charge, discharge) W over 1 s
        (1515789.4736842106, 1368000.0)
    """

    p_max: float = 3000.0
    q_max: float = 3000.0
    i_max: float = 20.0
    v_min: float = 100.0
    v_max: float = 200.0
    soc_min: float = 0.1
    soc_max: float = 0.9
    energy: float = 3.6e6
    eta_c: float = 0.95
    eta_d: float = 0.95
    dt: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidParameterError(f"{f.name} must be a finite number > 0; got {v!r}")
        if not self.v_min < self.v_max:
            raise InvalidParameterError(
                f"v_min must be below v_max; got {self.v_min} and {self.v_max}"
            )
        if not 0 <= self.soc_min < self.soc_max <= 1:
            raise InvalidParameterError(
                f"need 0 <= soc_min < soc_max <= 1; got {self.soc_min}, {self.soc_max}"
            )
        if self.eta_c > 1 or self.eta_d > 1:
            raise InvalidParameterError("eta_c and eta_d must lie in (0, 1]")

    def replace(self, **changes: Any) -> OperatingLimits:
        """Copy with changes; unknown names raise."""
        names = [f.name for f in fields(self)]
        for k in changes:
            if k not in names:
                raise InvalidParameterError(f"unknown limit {k!r}{did_you_mean(k, names)}")
        return replace(self, **changes)

    # ------------------------------------------------------------ battery
    def deliverable_power(self, soc: Any) -> tuple[Any, Any]:
        """``(p_ch_max, p_dis_max)``: charge and discharge power (W) the SOC allows over ``dt``.

        Both are >= 0; ``soc`` may be a float or an array (then arrays).
        """
        p_dis = (soc - self.soc_min) * self.energy * self.eta_d / self.dt
        p_ch = (self.soc_max - soc) * self.energy / (self.eta_c * self.dt)
        if isinstance(p_dis, np.ndarray):
            return np.maximum(p_ch, 0.0), np.maximum(p_dis, 0.0)
        return max(0.0, p_ch), max(0.0, p_dis)

    def soc_change(self, p_dis: Any, p_ch: Any) -> Any:
        """SOC change over ``dt`` for discharge ``p_dis`` >= 0 and charge ``p_ch`` >= 0 (W).

        Paper eq. 7; plain arithmetic, so floats, arrays and CasADi symbols work.
        """
        return (self.eta_c * p_ch - p_dis / self.eta_d) * self.dt / self.energy

    def clip_box(self, actions: np.ndarray) -> np.ndarray:
        """Clip ``(n, 2)`` actions (P in W, Q in var) to ``|P| <= Pmax``, ``|Q| <= Qmax``."""
        return np.column_stack(
            [np.clip(actions[:, 0], -self.p_max, self.p_max),
             np.clip(actions[:, 1], -self.q_max, self.q_max)]
        )
