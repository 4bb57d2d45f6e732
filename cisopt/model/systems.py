"""Named benchmark systems: the paper's and harder ones built from the elements.

Every preset is a set of :class:`~cisopt.model.params.VSCParams` overrides on
top of the paper's Table I, so ``--param`` (or ``VSCParams.replace``) can
still change any field afterwards:

============  ==============================================================
``paper``     the paper's system: current loop + SRF-PLL behind ``Lf``,
              inductive grid ``Lg`` (default)
``dc-link``   + DC-link capacitor (1 mF at 500 V) whose voltage PI
              (0.279 A/V, 4.39 A/(V s)) sets ``id*``
``pq``        + outer integral P and Q loops (0.1 A/(W s) each) on 20 Hz
              low-pass-filtered PCC measurements
``pq-lcl``    + outer P/Q loops and the LCL filter (10 uF, 1.5 Ohm at the PCC)
``lcl``       + the LCL filter alone
============  ==============================================================

Example:
    >>> system_params("pq-lcl").outer_pq, system_params("pq-lcl").lcl
    (True, True)
    >>> system_params("lcl", ["Rd=3.0"]).Rd
    3.0
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.model.params import VSCParams

__all__ = ["SYSTEMS", "DEFAULT_SYSTEM", "system_params", "system_names", "system_of"]

#: Preset name -> (one-line description, VSCParams overrides).
SYSTEMS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper": ("the paper's converter and inductive grid (Table I)", {}),
    "dc-link": ("paper + DC-link voltage loop setting id*", {"dc_link": True}),
    "pq": ("paper + outer integral P/Q loops (20 Hz filtered)", {"outer_pq": True}),
    "pq-lcl": ("paper + outer P/Q loops + LCL filter", {"outer_pq": True, "lcl": True}),
    "lcl": ("paper + LCL filter (10 uF, 1.5 Ohm at the PCC)", {"lcl": True}),
}
DEFAULT_SYSTEM = "paper"


def system_names() -> tuple[str, ...]:
    """The preset names, in order."""
    return tuple(SYSTEMS)


def system_params(name: str = DEFAULT_SYSTEM, overrides: Iterable[str] = ()) -> VSCParams:
    """Parameters of preset ``name`` with ``NAME=VALUE`` ``overrides`` applied."""
    if name not in SYSTEMS:
        raise InvalidParameterError(
            f"system must be one of {', '.join(SYSTEMS)}; got {name!r}"
            + did_you_mean(str(name), SYSTEMS)
        )
    return VSCParams(**SYSTEMS[name][1]).with_overrides(list(overrides))


def system_of(params: VSCParams) -> str:
    """The preset whose element flags ``params`` has (parameter values aside)."""
    flags = (params.dc_link, params.outer_pq, params.lcl)
    for name, (_, over) in SYSTEMS.items():
        keys = ("dc_link", "outer_pq", "lcl")
        if tuple(bool(over.get(k, False)) for k in keys) == flags:
            return name
    return "custom"
