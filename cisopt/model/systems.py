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
from typing import Any, NamedTuple

from cisopt.model.params import VSCParams
from cisopt.registry import Registry

__all__ = ["SYSTEMS", "DEFAULT_SYSTEM", "SystemPreset", "system_params", "system_names",
           "system_of"]


class SystemPreset(NamedTuple):
    """A benchmark system: a description and the :class:`VSCParams` it overrides.

    Unpacks as ``(description, overrides)``. A plug-in package registers one
    through the entry-point group ``cisopt.systems``.
    """

    description: str
    overrides: dict[str, Any]


def _adapt(name: str, obj: Any) -> SystemPreset:
    if isinstance(obj, SystemPreset):
        preset = obj
    elif isinstance(obj, tuple) and len(obj) == 2:
        preset = SystemPreset(str(obj[0]), dict(obj[1]))
    else:
        raise TypeError(f"a system is a SystemPreset(description, overrides); got {obj!r}")
    VSCParams(**preset.overrides)  # refuse presets that do not build (field-named errors)
    return preset


#: Preset name -> :class:`SystemPreset` (a :class:`~cisopt.registry.Registry`,
#: entry-point group ``cisopt.systems``).
SYSTEMS: Registry[SystemPreset] = Registry("system", "cisopt.systems", adapt=_adapt)
SYSTEMS.register("paper", SystemPreset("the paper's converter and inductive grid (Table I)", {}))
SYSTEMS.register("dc-link", SystemPreset("paper + DC-link voltage loop setting id*",
                                         {"dc_link": True}))
SYSTEMS.register("pq", SystemPreset("paper + outer integral P/Q loops (20 Hz filtered)",
                                    {"outer_pq": True}))
SYSTEMS.register("pq-lcl", SystemPreset("paper + outer P/Q loops + LCL filter",
                                        {"outer_pq": True, "lcl": True}))
SYSTEMS.register("lcl", SystemPreset("paper + LCL filter (10 uF, 1.5 Ohm at the PCC)",
                                     {"lcl": True}))
SYSTEMS.seal_builtins()
DEFAULT_SYSTEM = "paper"


def system_names() -> tuple[str, ...]:
    """The preset names, in order."""
    return tuple(SYSTEMS)


def system_params(name: str = DEFAULT_SYSTEM, overrides: Iterable[str] = ()) -> VSCParams:
    """Parameters of preset ``name`` with ``NAME=VALUE`` ``overrides`` applied."""
    preset = SYSTEMS.get_or_raise(name, "system")
    return VSCParams(**preset.overrides).with_overrides(list(overrides))


def system_of(params: VSCParams) -> str:
    """The preset of ``params``.

    The preset with exactly these parameters, else the one whose element flags
    ``params`` has (parameter values aside), else ``"custom"``.
    """
    for name, preset in SYSTEMS.items():
        if VSCParams(**preset.overrides) == params:
            return name
    keys = ("dc_link", "outer_pq", "lcl")
    flags = tuple(bool(getattr(params, k)) for k in keys)
    for name, preset in SYSTEMS.items():
        if tuple(bool(preset.overrides.get(k, False)) for k in keys) == flags:
            return name
    return "custom"
