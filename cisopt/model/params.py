"""Parameters of the grid-following VSC and its grid connection.

The defaults are the paper's Table I (VSC parameters) of CIS-DRL (Liu et al.);
the modelling options that the table leaves open are documented fields with
the defaults we justify in the README ("Modelling choices").
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any, Literal

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.types import FloatArray
from cisopt.validate import boolean, finite_in_range, integer_in_range, parse_float, parse_int

__all__ = ["VSCParams", "FeedForward", "PLLInput", "DelayFrame"]

FeedForward = Literal["ideal", "filtered", "off"]
PLLInput = Literal["volts", "per_unit", "normalized"]

_FEEDFORWARD = ("ideal", "filtered", "off")
DelayFrame = Literal["controller", "stationary"]
_DELAY_FRAME = ("controller", "stationary")
#: Fields added after files were first written, with their defaults (see ``to_dict``).
_LATER_FIELDS: dict[str, Any] = {"delay_frame": "controller"}
_PLL_INPUT = ("volts", "per_unit", "normalized")

#: The physical range of every real-valued field: ``(lower, lower excluded, upper, unit)``.
#: Generous (a 10 H grid, a 10 MHz controller) but finite, so that an override
#: such as ``Lg=1e300`` is refused by name instead of overflowing the model.
_RANGES: dict[str, tuple[float, bool, float, str]] = {
    "Vdc": (0.0, True, 1e6, "V"),
    "f_sw": (0.0, True, 1e7, "Hz"),
    "f_s": (0.0, True, 1e7, "Hz"),
    "f0": (0.0, True, 1e3, "Hz"),
    "Lf": (0.0, True, 10.0, "H"),
    "Lg": (0.0, False, 10.0, "H"),
    "v_base": (0.0, True, 1e6, "V"),
    "kp_i": (0.0, False, 1e6, "V/A"),
    "ki_i": (0.0, False, 1e9, "V/(A s)"),
    "kp_pll": (0.0, False, 1e6, ""),
    "ki_pll": (0.0, False, 1e9, ""),
    "Rf": (0.0, False, 1e6, "Ohm"),
    "Rg": (0.0, False, 1e6, "Ohm"),
    "delay_samples": (0.0, False, 100.0, "sampling periods"),
    "ff_cutoff_hz": (0.0, True, 1e7, "Hz"),
    "Cdc": (0.0, True, 100.0, "F"),
    "kp_dc": (0.0, False, 1e6, "A/V"),
    "ki_dc": (0.0, False, 1e9, "A/(V s)"),
    "ki_p": (0.0, False, 1e6, "A/(W s)"),
    "ki_q": (0.0, False, 1e6, "A/(var s)"),
    "pq_filter_hz": (0.0, True, 1e7, "Hz"),
    "Cf": (0.0, True, 1.0, "F"),
    "Rd": (0.0, False, 1e6, "Ohm"),
}


@dataclass(frozen=True)
class VSCParams:
    """Grid-following VSC with SRF-PLL and PI current control behind Lf, grid Lg.

    Units are SI throughout (V, A, H, Ohm, Hz, s). Voltages and currents in the
    dq frame are amplitude-invariant, so ``vd`` is the peak phase voltage:
    the AC base of 110 V rms phase is ``vd = 110*sqrt(2) = 155.6 V``.

    Attributes:
        Vdc: DC-side voltage (V), the reference ``Vdc*`` of the DC-link loop
            when ``dc_link`` is on. Otherwise it enters only the
            modulation-limit check of the time-domain model
            (``|e| <= Vdc/sqrt(3)``); the averaged small-signal model assumes
            linear modulation (the modulator divides by the measured DC
            voltage, so the AC voltage does not depend on it).
        f_sw: Switching frequency (Hz).
        f_s: Sampling frequency of the digital controller (Hz).
        f0: Nominal grid frequency (Hz); the global dq frame rotates at 2*pi*f0.
        Lf: Converter-side inductor (H).
        Lg: Grid-side inductor (H), the grid impedance behind the PCC.
        v_base: AC-side base voltage (V rms, phase). Used by ``pll_input =
            "per_unit"`` (the PLL error divided by ``v_base*sqrt(2)``).
        kp_i: Proportional gain of the current PI (V/A).
        ki_i: Integral gain of the current PI (V/(A s)).
        kp_pll: Proportional gain of the PLL PI ((rad/s)/V with ``"volts"``).
        ki_pll: Integral gain of the PLL PI ((rad/s^2)/V with ``"volts"``).
        Rf: Series resistance of Lf (Ohm). The paper lists none; default 0.
        Rg: Series resistance of Lg (Ohm). Default 0 (purely inductive grid,
            as the paper's Zg,dq).
        delay_samples: Computation plus PWM delay in sampling periods; the
            default 1.5 is one period of computation and half a period of
            zero-order-hold PWM, Td = delay_samples / f_s.
        pade_order: Order of the Pade approximation of exp(-s Td), 0 to 4;
            0 removes the delay.
        delay_frame: Where the delay acts: ``"controller"`` (default: on the
            dq command, which the modulator turns with the present PLL angle,
            i.e. it compensates the ``w0 Td`` rotation) or ``"stationary"``
            (on the alpha-beta command as it is: in the global dq frame
            ``e = R(-w0 Td) Delay{R(theta) e*}``).
        feedforward: PCC-voltage feed-forward in the current controller:
            ``"ideal"`` (the measured PCC voltage in the PLL frame, no filter),
            ``"filtered"`` (through a first-order low-pass of
            ``ff_cutoff_hz``) or ``"off"``.
        ff_cutoff_hz: Cut-off of the feed-forward low-pass (Hz).
        decoupling: Whether the current controller adds the dq cross-coupling
            term +w0*Lf*J*i (J the +90 degree rotation).
        dc_link: Add the DC-link element: a capacitor ``Cdc`` at
            ``Vdc`` (the reference ``Vdc*``) fed by a constant source power,
            whose voltage PI sets the d-axis current reference
            (:class:`cisopt.model.elements.DCLink`).
        Cdc: DC-link capacitance (F).
        kp_dc: Proportional gain of the DC-voltage PI (A/V).
        ki_dc: Integral gain of the DC-voltage PI (A/(V s)).
        outer_pq: Add outer active- and reactive-power loops: integral
            controllers set id* and iq* from the errors of P and Q measured at
            the PCC through a first-order low-pass
            (:class:`cisopt.model.elements.OuterPQ`).
        ki_p: Integral gain of the P loop (A/(W s)).
        ki_q: Integral gain of the Q loop (A/(var s)).
        pq_filter_hz: Cut-off of the P and Q measurement low-pass (Hz).
        lcl: Add a shunt capacitor ``Cf`` with series damping resistor ``Rd``
            at the PCC, making ``Lf``-``Cf``-``Lg`` an LCL filter
            (:class:`cisopt.model.elements.LCLNetwork`). Needs ``Lg > 0`` and
            ``Rd > 0``.
        Cf: LCL filter capacitance (F).
        Rd: Series damping resistor of the filter capacitor (Ohm).
        pll_input: What the PLL's PI acts on: ``"per_unit"`` (default:
            vq / (sqrt(2) v_base), the reading under which the paper's hardware
            facts at vd = 171.5 V come out as measured), ``"normalized"``
            (vq / |v|, an amplitude-normalized PLL) or ``"volts"`` (vq in V:
            a ~100 Hz PLL that is unstable on this grid at every operating
            point; see the README).

    Example:
        >>> p = VSCParams()
        >>> p.Lg
        0.02
        >>> p.replace(Lg=0.01).Lg
        0.01
    """

    Vdc: float = 500.0
    f_sw: float = 10e3
    f_s: float = 10e3
    f0: float = 50.0
    Lf: float = 3e-3
    Lg: float = 20e-3
    v_base: float = 110.0
    kp_i: float = 13.09
    ki_i: float = 3426.0
    kp_pll: float = 5.63
    ki_pll: float = 2591.0
    Rf: float = 0.0
    Rg: float = 0.0
    delay_samples: float = 1.5
    pade_order: int = 2
    delay_frame: DelayFrame = "controller"
    feedforward: FeedForward = "ideal"
    ff_cutoff_hz: float = 1000.0
    decoupling: bool = True
    pll_input: PLLInput = "per_unit"
    dc_link: bool = False
    Cdc: float = 1e-3
    kp_dc: float = 0.279
    ki_dc: float = 4.39
    outer_pq: bool = False
    ki_p: float = 0.1
    ki_q: float = 0.1
    pq_filter_hz: float = 20.0
    lcl: bool = False
    Cf: float = 10e-6
    Rd: float = 1.5

    # ------------------------------------------------------------------ checks
    def __post_init__(self) -> None:
        for name, (lo, strict, hi, unit) in _RANGES.items():
            finite_in_range(name, getattr(self, name), lo, hi, lo_open=strict, unit=unit)
        integer_in_range("pade_order", self.pade_order, 0, 4)
        if self.feedforward not in _FEEDFORWARD:
            raise InvalidParameterError(
                f"feedforward must be one of {_FEEDFORWARD}; got {self.feedforward!r}"
                + did_you_mean(str(self.feedforward), _FEEDFORWARD)
            )
        if self.delay_frame not in _DELAY_FRAME:
            raise InvalidParameterError(
                f"delay_frame must be one of {_DELAY_FRAME}; got {self.delay_frame!r}"
                + did_you_mean(str(self.delay_frame), _DELAY_FRAME)
            )
        if self.pll_input not in _PLL_INPUT:
            raise InvalidParameterError(
                f"pll_input must be one of {_PLL_INPUT}; got {self.pll_input!r}"
                + did_you_mean(str(self.pll_input), _PLL_INPUT)
            )
        for name in ("decoupling", "dc_link", "outer_pq", "lcl"):
            boolean(name, getattr(self, name))
        if self.dc_link and self.outer_pq:
            raise InvalidParameterError(
                "dc_link and outer_pq both set the d-axis current reference; enable at most one"
            )
        if self.dc_link and self.ki_dc <= 0.0:
            raise InvalidParameterError(
                f"ki_dc must be > 0 with dc_link (the DC-voltage PI needs its integrator); "
                f"got {self.ki_dc}"
            )
        if self.outer_pq and (self.ki_p <= 0.0 or self.ki_q <= 0.0):
            raise InvalidParameterError(
                f"ki_p and ki_q must be > 0 with outer_pq; got ki_p={self.ki_p}, ki_q={self.ki_q}"
            )
        if self.lcl and self.Lg <= 0.0:
            raise InvalidParameterError(
                f"Lg must be > 0 with lcl (the grid current is a state); got {self.Lg}"
            )
        if self.lcl and self.Rd <= 0.0:
            raise InvalidParameterError(
                f"Rd must be > 0 with lcl (the damping resistor keeps the PCC voltage an "
                f"output of the states); got {self.Rd}"
            )

    # -------------------------------------------------------------- derived
    @property
    def w0(self) -> float:
        """Nominal angular frequency (rad/s)."""
        return 2.0 * math.pi * self.f0

    @property
    def Td(self) -> float:
        """Computation plus PWM delay (s)."""
        return self.delay_samples / self.f_s

    def pll_gain_scale(self, v_amplitude: float | FloatArray) -> float | FloatArray:
        """Factor applied to the PLL error vq before its PI (1/V or 1).

        ``v_amplitude`` is the measured PCC voltage amplitude, used by the
        ``"normalized"`` PLL only.
        """
        if self.pll_input == "volts":
            return 1.0
        if self.pll_input == "per_unit":
            return 1.0 / (math.sqrt(2.0) * self.v_base)
        return 1.0 / v_amplitude

    # ------------------------------------------------------------ overrides
    def replace(self, **changes: Any) -> VSCParams:
        """Return a copy with ``changes`` applied; unknown names raise.

        Example:
            >>> VSCParams().replace(kp_pll=2.0).kp_pll
            2.0
        """
        names = self.field_names()
        for key in changes:
            if key not in names:
                raise InvalidParameterError(
                    f"unknown VSC parameter {key!r}{did_you_mean(key, names)}; "
                    f"known parameters: {', '.join(names)}"
                )
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all parameters, in declaration order."""
        return tuple(f.name for f in fields(cls))

    def with_overrides(self, assignments: Iterable[str]) -> VSCParams:
        """Apply ``NAME=VALUE`` strings (the CLI's ``--param``), typed by field.

        Example:
            >>> VSCParams().with_overrides(["Lg=0.01", "feedforward=off"]).feedforward
            'off'
        """
        changes: dict[str, Any] = {}
        types = {f.name: f.type for f in fields(self)}
        for item in assignments:
            if "=" not in item:
                raise InvalidParameterError(
                    f"--param expects NAME=VALUE; got {item!r}"
                )
            key, _, raw = item.partition("=")
            key, raw = key.strip(), raw.strip()
            if key not in types:
                names = self.field_names()
                raise InvalidParameterError(
                    f"unknown VSC parameter {key!r}{did_you_mean(key, names)}; "
                    f"known parameters: {', '.join(names)}"
                )
            changes[key] = _parse_value(key, raw, getattr(self, key))
        return self.replace(**changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary of the parameters (JSON-serialisable).

        A field added after files were first written (:data:`_LATER_FIELDS`:
        ``delay_frame``) appears only when it differs from its default, so
        that every region, policy and certificate written before keeps its
        content and hash; :meth:`from_dict` reads a missing one as the default.
        """
        d = dataclasses.asdict(self)
        for name, default in _LATER_FIELDS.items():
            if d[name] == default:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> VSCParams:
        """Inverse of :meth:`to_dict`; unknown keys raise."""
        return cls().replace(**dict(data))


def _parse_value(key: str, raw: str, current: Any) -> Any:
    if isinstance(current, bool):
        low = raw.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise InvalidParameterError(f"{key} must be true or false; got {raw!r}")
    if isinstance(current, int):
        return parse_int(key, raw)
    if isinstance(current, float):
        return parse_float(key, raw)
    return raw
