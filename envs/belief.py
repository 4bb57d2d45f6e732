"""What a safety filter believes about the grid: one plug-in family, four built-ins.

Converter-grid interaction stability is decided by the grid impedance, which
a real converter never knows exactly. A :class:`GridBelief` is the filter's
knowledge of it, updated once per step from the
:class:`~cisopt.envs.interface.Measurement` alone, and it gives the
:class:`~cisopt.envs.SafetyFilter`

* :meth:`GridBelief.networks` — the grids (Thevenin equivalents) its
  voltage guard must be safe for: the post-action point is checked through
  each of them, and must be admissible for all;
* :meth:`GridBelief.region` — the stability region the projector uses at
  this step (``None``: the projector's own, unchanged).

=============  =============================================  ================
name           what it knows                                  reads the truth
=============  =============================================  ================
``nominal``    the nominal grid (today's filter)              no
``range``      every grid of a :class:`~cisopt.model.GridSet`  no
               (the robust filter: the box's corners)
``estimate``   its own online estimate                        no
               (:class:`~cisopt.model.GridEstimator`) and
               its confidence interval, conditioning a
               :class:`~cisopt.region.GridAdaptiveRegion`
``informed``   the *true* grid of the present step            **yes** (a
                                                              yardstick only)
=============  =============================================  ================

The ``informed`` belief is the only one given the environment's hidden
truth; it exists as the yardstick of what knowing the grid is worth, and
says so in its name. Every other belief is built from the nominal
parameters and its own measurements only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from cisopt.envs.interface import Measurement
from cisopt.errors import InvalidParameterError
from cisopt.model import (
    DEFAULT_GRID_SET,
    GridSet,
    Thevenin,
    VSCParams,
    grid_thevenin,
)
from cisopt.region import GridAdaptiveRegion, StabilityRegion
from cisopt.registry import Registry

__all__ = ["GridBelief", "NominalBelief", "RangeBelief", "EstimatedBelief", "InformedBelief",
           "GRID_BELIEFS", "condition_lg"]

#: The adaptive filter conditions its region on ``Lg`` rounded *up* to this step (H),
#: so that regions (and the projectors built on them) can be reused across steps.
LG_QUANTUM = 1e-4


def condition_lg(lg: float, adaptive: GridAdaptiveRegion) -> float:
    """``lg`` rounded up to :data:`LG_QUANTUM`, kept in the adaptive region's range."""
    lo, hi = adaptive.lg_range
    q = math.ceil(lg / LG_QUANTUM - 1e-9) * LG_QUANTUM
    return float(min(max(q, lo), hi))


class _Conditioned:
    """The adaptive region conditioned on ``condition_lg(lg)``, one object per quantum (cached).

    Cached so that the projector's :meth:`~cisopt.projection.Projector.use_region`
    sees the same region object again and keeps what it built for it.
    """

    def __init__(self, adaptive: GridAdaptiveRegion) -> None:
        self.adaptive = adaptive
        self._cache: dict[float, StabilityRegion] = {}

    def __call__(self, lg: float) -> StabilityRegion:
        key = condition_lg(lg, self.adaptive)
        r = self._cache.get(key)
        if r is None:
            r = self._cache[key] = self.adaptive.at(key)
        return r


class GridBelief:
    """The filter's knowledge of the grid (module doc). Subclasses set :attr:`name`.

    Attributes:
        name: Registered name.
        reads_truth: True only for a yardstick given the environment's hidden grid.
    """

    name = "base"
    reads_truth = False

    def reset(self) -> None:
        """Forget everything learned in the last episode."""

    def update(self, m: Measurement) -> None:
        """Take this step's measurement (before the action)."""

    def networks(self) -> list[Thevenin]:
        """The grids the post-action point must be safe for."""
        raise NotImplementedError

    def region(self) -> StabilityRegion | None:
        """The projector's region for this step (``None``: keep its own)."""
        return None

    def contingencies(self) -> list[Thevenin]:
        """Grids the post-action injection must merely *survive* (a voltage exists).

        A grid that may appear before the next measurement (a line trip, not
        seen before it happens): the guard demands only that the PCC voltage
        still exists there — no collapse — for the most pessimistic source the
        believed grids imply from the measurement, sagged by the filter's
        ``vg_margin``; not the full admissibility. Default: none.
        """
        return []

    def info(self) -> dict[str, float]:
        """What the belief holds now, for the filter's outcome (numbers only)."""
        return {}


class NominalBelief(GridBelief):
    """The nominal grid, as today's filter assumes."""

    name = "nominal"

    def __init__(self, nominal: VSCParams) -> None:
        self._nets = [grid_thevenin(nominal)]

    def networks(self) -> list[Thevenin]:
        """See :meth:`GridBelief.networks`."""
        return self._nets


def _lattice_networks(nominal: VSCParams, lg: tuple[float, float],
                      rg: tuple[float, float]) -> list[Thevenin]:
    """Thevenin equivalents of a 3 x 2 lattice of ``lg x rg``: both ends and the middle of ``lg``.

    Duplicates (a degenerate interval) are dropped.
    """
    out: list[Thevenin] = []
    seen = set()
    lo, hi = lg
    for a in (lo, 0.5 * (lo + hi), hi):
        for b in rg:
            key = (round(a, 12), round(b, 12))
            if key in seen:
                continue
            seen.add(key)
            out.append(grid_thevenin(nominal.replace(Lg=float(a), Rg=float(b))))
    return out


class RangeBelief(GridBelief):
    """Every grid of a :class:`~cisopt.model.GridSet`: the robust filter's knowledge.

    The guard checks a 3 x 2 lattice of the box (both ends and the middle of
    the ``Lg`` range, both ends of the ``Rg`` range); the stability region
    itself is the robust one, trained on the whole lattice of its file.
    ``secure=True`` (default) also makes the lattice :meth:`contingencies`:
    a grid that is constant is not a grid that cannot trip.
    """

    name = "range"

    def __init__(self, nominal: VSCParams, grids: GridSet = DEFAULT_GRID_SET, *,
                 secure: bool = True) -> None:
        if not isinstance(grids, GridSet):
            raise InvalidParameterError(f"grids must be a GridSet; got {type(grids).__name__}")
        self.grids = grids
        self.secure = bool(secure)
        self._nets = _lattice_networks(nominal, (grids.lg_min, grids.lg_max),
                                       (grids.rg_min, grids.rg_max))

    def networks(self) -> list[Thevenin]:
        """See :meth:`GridBelief.networks`."""
        return self._nets

    def contingencies(self) -> list[Thevenin]:
        """The same lattice when ``secure``: a trip from one grid of the box to another."""
        return self._nets if self.secure else []


class EstimatedBelief(GridBelief):
    """Its own online estimate of the grid, with a confidence interval.

    Each step the :class:`~cisopt.model.GridEstimator` takes the measurement;
    the projector's region is the adaptive region conditioned on the *upper*
    end of the ``Lg`` interval (rounded up to :data:`LG_QUANTUM`: the stable
    set shrinks as the grid weakens, measured on the paper's system by
    :meth:`cisopt.model.GroundTruth.worst_case_report` and recorded in
    the README), and the voltage guard checks a lattice of the interval.
    While the data do not identify the grid the interval is the prior box
    and the filter is the robust one over it.

    ``secure=True`` (default) makes the prior box's lattice
    :meth:`contingencies`: a line trip between two measurements cannot be
    seen before it happens, so the injection must keep a PCC voltage (no
    collapse) on every grid of the box as well — N-1 security against
    collapse, while admissibility (voltage range, current, stability) follows
    the estimate. Measured without it (uniform random actions, ``line-trip``):
    PCC-voltage collapses on the steps that follow an undetected trip.
    """

    name = "estimate"

    def __init__(self, nominal: VSCParams, adaptive: GridAdaptiveRegion, *,
                 estimator: Any = None, secure: bool = True) -> None:
        if not isinstance(adaptive, GridAdaptiveRegion):
            raise InvalidParameterError(
                f"the estimate belief needs a GridAdaptiveRegion (a region file trained with "
                f"`cisopt train-region --grid adaptive`); got {type(adaptive).__name__}")
        req = (adaptive.metadata.get("ground_truth") or {}).get("requirement") or {}
        if req.get("sigma") or req.get("zeta_min"):
            # plain stability shrinks as Lg grows (measured); stability with a margin does not
            raise InvalidParameterError(
                "the estimate belief conditions on the upper end of its Lg interval, which is "
                "the worst case for plain stability only; this adaptive region was trained with "
                f"a margin ({req}): train it with --margin 0")
        from cisopt.model import GridEstimator

        self.nominal = nominal
        self.adaptive = adaptive
        lo, hi = adaptive.lg_range
        rlo, rhi = adaptive.rg_range
        self.estimator = estimator or GridEstimator(
            nominal, GridSet(lo, hi, rlo, rhi))
        self._regions = _Conditioned(adaptive)
        self.secure = bool(secure)
        self._box = _lattice_networks(nominal, (lo, hi), (rlo, rhi)) if self.secure else []
        self.reset()

    def reset(self) -> None:
        """See :meth:`GridBelief.reset`."""
        self.estimator.reset()
        self._est = self.estimator.estimate

    def update(self, m: Measurement) -> None:
        """See :meth:`GridBelief.update`."""
        self._est = self.estimator.update(m.vd, m.p, m.q)

    def networks(self) -> list[Thevenin]:
        """See :meth:`GridBelief.networks`."""
        e = self._est
        return _lattice_networks(self.nominal, (e.lg_low, e.lg_high), (e.rg_low, e.rg_high))

    def contingencies(self) -> list[Thevenin]:
        """The prior box's lattice when ``secure`` (see the class doc)."""
        return self._box

    def region(self) -> StabilityRegion:
        """See :meth:`GridBelief.region`."""
        return self._regions(self._est.lg_high)

    def info(self) -> dict[str, float]:
        """See :meth:`GridBelief.info`."""
        e = self._est
        return {"lg_estimate": e.Lg, "lg_low": e.lg_low, "lg_high": e.lg_high,
                "rg_estimate": e.Rg, "lg_condition": condition_lg(e.lg_high, self.adaptive)}


class InformedBelief(GridBelief):
    """The TRUE grid of each step: a yardstick, given the environment's hidden truth.

    ``truth()`` returns the present true ``(Lg, Rg)`` (for the environment:
    ``lambda: env.unwrapped.grid``). The region is the adaptive one at the
    true ``Lg`` (rounded up to :data:`LG_QUANTUM`); the guard uses the true
    network. No converter can do this; the row says what not knowing the
    grid costs. Like the others (``secure=True``) it does not know a trip
    before it happens: the box's lattice is its :meth:`contingencies`.
    """

    name = "informed"
    reads_truth = True

    def __init__(self, nominal: VSCParams, adaptive: GridAdaptiveRegion,
                 truth: Callable[[], tuple[float, float]], *, secure: bool = True) -> None:
        if not isinstance(adaptive, GridAdaptiveRegion):
            raise InvalidParameterError(
                f"the informed belief needs a GridAdaptiveRegion; got {type(adaptive).__name__}")
        self.nominal = nominal
        self.adaptive = adaptive
        self._truth = truth
        self._regions = _Conditioned(adaptive)
        self._grid = (nominal.Lg, nominal.Rg)
        self.secure = bool(secure)
        lo, hi = adaptive.lg_range
        self._box = _lattice_networks(nominal, (lo, hi), adaptive.rg_range) if secure else []

    def update(self, m: Measurement) -> None:
        """See :meth:`GridBelief.update`."""
        self._grid = tuple(float(x) for x in self._truth())  # type: ignore[assignment]

    def networks(self) -> list[Thevenin]:
        """See :meth:`GridBelief.networks`."""
        lg, rg = self._grid
        return [grid_thevenin(self.nominal.replace(Lg=lg, Rg=rg))]

    def region(self) -> StabilityRegion:
        """See :meth:`GridBelief.region`."""
        return self._regions(self._grid[0])

    def contingencies(self) -> list[Thevenin]:
        """The box's lattice when ``secure``: knowing the grid now is not knowing its trips."""
        return self._box

    def info(self) -> dict[str, float]:
        """See :meth:`GridBelief.info`."""
        return {"lg_true": self._grid[0], "rg_true": self._grid[1]}


def _adapt(name: str, obj: Any) -> Any:
    if not (isinstance(obj, type) and issubclass(obj, GridBelief)):
        raise TypeError(f"a grid belief is a GridBelief subclass; got {obj!r}")
    return obj


#: Grid beliefs by name (entry-point group ``cisopt.grid_beliefs``).
GRID_BELIEFS: Registry[type[GridBelief]] = Registry("grid belief", "cisopt.grid_beliefs",
                                                    adapt=_adapt)
for _cls in (NominalBelief, RangeBelief, EstimatedBelief, InformedBelief):
    GRID_BELIEFS.register(_cls.name, _cls)
del _cls
GRID_BELIEFS.seal_builtins()
