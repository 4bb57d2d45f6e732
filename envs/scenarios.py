r"""Grid scenarios: how the TRUE grid impedance of :class:`~cisopt.envs.ESSFrequencyEnv` moves.

A real converter faces a grid whose impedance changes (a line trips, the
network is reconfigured, load and generation drift), while everything the
converter knows stays nominal: its :class:`~cisopt.model.VSCParams`, the
stability region trained for them, its measurements. A
:class:`GridScenario` draws the true grid inductance ``Lg`` (H) and
resistance ``Rg`` (Ohm) of every decision step ``t = 0 .. n_steps - 1`` of
an episode from a :class:`~cisopt.model.GridSet` (a box
``[lg_min, lg_max] x [rg_min, rg_max]``; :data:`~cisopt.model.DEFAULT_GRID_SET`
is 12-32 mH, 0-0.5 Ohm). The environment then computes the PCC voltage and
the eigenvalue truth of each step with that step's grid.

Built-ins (:data:`SCENARIOS`; ``r = lg_max - lg_min``, ``U`` uniform,
``n = n_steps = episode_steps + 1``):

==================  =========================================================
name                true grid of step ``t``
==================  =========================================================
``nominal``         the nominal system's own ``(Lg, Rg)`` every step; draws
                    nothing (episodes identical to a fixed-grid environment)
``uncertain-grid``  one ``(Lg, Rg) ~ U(box)`` per episode, constant within it
``line-trip``       ``Lg0 ~ U(lg_min, lg_min + 0.5 r)`` until step
                    ``k ~ U{round(0.2 n) .. round(0.8 n)}``, then
                    ``Lg1 ~ U(Lg0 + 0.3 r, lg_max)``; ``Rg ~ U(rg_min, rg_max)``
                    once
``drift``           ``Lg`` linear from ``a ~ U(lg_min, lg_max)`` at ``t = 0``
                    to ``b ~ U(lg_min, lg_max)`` at ``t = n - 1``;
                    ``Rg ~ U(rg_min, rg_max)`` once
==================  =========================================================

A scenario draws only from the generator it is given (the environment's
``np_random``, after all its other draws), so one seed gives the same
disturbances, grid-voltage profile and initial SOC in every scenario.

**Plug-ins.** Subclass :class:`GridScenario`, implement :meth:`GridScenario._draw`
and register it with :func:`register_scenario` (or through the entry-point
group ``cisopt.scenarios``, see :mod:`cisopt.registry`); the environment then
takes its name::

    @register_scenario
    @dataclass(frozen=True)
    class Weak(GridScenario):
        name: ClassVar[str] = "weak"

        def _draw(self, rng, n_steps, nominal, grids):
            return np.full(n_steps, grids.lg_max), np.full(n_steps, grids.rg_max)

    ESSFrequencyEnv(scenario="weak")
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model import GridSet, VSCParams
from cisopt.registry import Registry
from cisopt.types import FloatArray

__all__ = [
    "GridScenario", "NominalGrid", "UncertainGrid", "LineTrip", "GridDrift",
    "SCENARIOS", "make_scenario", "register_scenario",
]


def _fraction(owner: str, name: str, value: Any, *, lo_open: bool = False) -> float:
    """``value`` as a finite float in [0, 1] (``(0, 1]`` with ``lo_open``), else a named error."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and math.isfinite(value) and (0.0 < value if lo_open else 0.0 <= value) and value <= 1.0)
    if not ok:
        rng = "(0, 1]" if lo_open else "[0, 1]"
        raise InvalidParameterError(
            f"{owner}.{name} must be a finite fraction of the grid set's range in {rng}; "
            f"got {value!r}")
    return float(value)


class GridScenario(abc.ABC):
    """How the true grid ``(Lg, Rg)`` moves over an episode: the contract of the family.

    :meth:`draw` validates its inputs, calls the one hook a scenario
    implements, :meth:`_draw`, and checks what the hook returned (two float
    arrays of ``n_steps`` finite values, ``Lg > 0``, ``Rg >= 0``).
    Subclasses are frozen dataclasses whose fields are the scenario's
    parameters, validated in ``__post_init__``; ``name`` is a class variable.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> lg, rg = make_scenario("uncertain-grid").draw(rng, 4, VSCParams(), GridSet())
        >>> lg.shape, bool(np.all(lg == lg[0]))
        ((4,), True)
    """

    #: The registry name (lowercase).
    name: ClassVar[str] = ""

    def draw(self, rng: np.random.Generator, n_steps: int, nominal: VSCParams,
             grids: GridSet) -> tuple[FloatArray, FloatArray]:
        """The true grid of each decision step ``t = 0 .. n_steps - 1``.

        Args:
            rng: The only source of randomness (the environment's ``np_random``).
            n_steps: Number of decision steps with a grid (``episode_steps + 1``).
            nominal: The nominal system (what the converter believes).
            grids: The box the scenario draws from.

        Returns:
            ``(lg, rg)``: arrays of shape ``(n_steps,)``, H and Ohm.
        """
        if not (isinstance(n_steps, (int, np.integer)) and not isinstance(n_steps, bool)
                and n_steps >= 1):
            raise InvalidParameterError(f"n_steps must be an integer >= 1; got {n_steps!r}")
        if not isinstance(rng, np.random.Generator):
            raise InvalidParameterError(
                f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
        if not isinstance(nominal, VSCParams):
            raise InvalidParameterError(
                f"nominal must be a VSCParams; got {type(nominal).__name__}")
        if not isinstance(grids, GridSet):
            raise InvalidParameterError(f"grids must be a GridSet; got {type(grids).__name__}")
        n = int(n_steps)
        lg, rg = self._draw(rng, n, nominal, grids)
        out = []
        for what, arr, lo in (("Lg", lg, 0.0), ("Rg", rg, 0.0)):
            a = np.array(arr, dtype=float).reshape(-1) if np.ndim(arr) else np.full(n, float(arr))
            if a.shape != (n,):
                raise InvalidParameterError(
                    f"grid scenario {self.name!r} returned {a.size} values of {what}; "
                    f"expected one per step, {n}")
            bad = ~np.isfinite(a) | (a <= lo if what == "Lg" else a < lo)
            if bad.any():
                raise InvalidParameterError(
                    f"grid scenario {self.name!r}: {what} must be finite and "
                    f"{'> 0 H' if what == 'Lg' else '>= 0 Ohm'} at every step; got "
                    f"{a[bad][0]!r} at step {int(np.flatnonzero(bad)[0])}")
            out.append(a)
        return out[0], out[1]

    @abc.abstractmethod
    def _draw(self, rng: np.random.Generator, n_steps: int, nominal: VSCParams,
              grids: GridSet) -> tuple[FloatArray, FloatArray]:
        """The hook: ``(lg, rg)`` of ``n_steps`` steps (validated inputs).

        Each of the two may also be a scalar, held at every step.
        """


@dataclass(frozen=True)
class NominalGrid(GridScenario):
    """``nominal``: the nominal system's own grid every step; draws nothing from ``rng``.

    ``lg[t] = nominal.Lg``, ``rg[t] = nominal.Rg`` (whether or not the grid
    set contains them), so an episode is bit for bit that of a fixed grid.

    Example:
        >>> lg, rg = NominalGrid().draw(np.random.default_rng(0), 3, VSCParams(), GridSet())
        >>> lg.tolist(), rg.tolist()
        ([0.02, 0.02, 0.02], [0.0, 0.0, 0.0])
    """

    name: ClassVar[str] = "nominal"

    def _draw(self, rng, n_steps, nominal, grids):
        return np.full(n_steps, float(nominal.Lg)), np.full(n_steps, float(nominal.Rg))


@dataclass(frozen=True)
class UncertainGrid(GridScenario):
    """``uncertain-grid``: one grid per episode, ``(Lg, Rg) ~ U(box)``, constant within it.

    ``Lg ~ U(lg_min, lg_max)`` and ``Rg ~ U(rg_min, rg_max)``
    (:meth:`GridSet.draw <cisopt.model.GridSet.draw>`, in that order); the
    default box: 12-32 mH, 0-0.5 Ohm.

    Example:
        >>> lg, rg = UncertainGrid().draw(np.random.default_rng(1), 5, VSCParams(), GridSet())
        >>> bool(12e-3 <= lg[0] <= 32e-3 and np.all(lg == lg[0]) and np.all(rg == rg[0]))
        True
    """

    name: ClassVar[str] = "uncertain-grid"

    def _draw(self, rng, n_steps, nominal, grids):
        lg, rg = grids.draw(rng)
        return np.full(n_steps, lg), np.full(n_steps, rg)


@dataclass(frozen=True)
class LineTrip(GridScenario):
    """``line-trip``: a strong grid that weakens by one step when a line trips.

    With ``r = lg_max - lg_min`` and ``n = n_steps`` (drawn in this order):

    * ``Lg0 ~ U(lg_min, lg_min + start_fraction r)`` (default: the lower
      half of the box, 12-22 mH);
    * the trip step ``k`` ~ a uniform integer in
      ``[round(trip_window[0] n), round(trip_window[1] n)]`` (default
      ``[round(0.2 n), round(0.8 n)]``: steps 10-41 of the 51 of a 50-step
      episode), kept within ``[1, n - 1]`` so that both grids occur;
    * ``Lg1 ~ U(Lg0 + min_jump r, lg_max)`` (default: at least 0.3 r = 6 mH
      more), clipped to the box;
    * ``Rg ~ U(rg_min, rg_max)``, constant.

    ``lg[t] = Lg0`` for ``t < k`` and ``Lg1`` for ``t >= k``: the grid of
    step ``k`` is already the weak one, so the measurement before step ``k``
    sees it.

    Attributes:
        start_fraction: Upper end of ``Lg0`` as a fraction of the range, in (0, 1].
        min_jump: Smallest increase of ``Lg`` at the trip, a fraction of the
            range in [0, 1]; ``start_fraction + min_jump <= 1``.
        trip_window: ``(lo, hi)`` fractions of ``n`` bounding the trip
            step, ``0 <= lo <= hi <= 1``.

    Example:
        >>> lg, _ = LineTrip().draw(np.random.default_rng(2), 51, VSCParams(), GridSet())
        >>> int(np.count_nonzero(np.diff(lg))), bool(np.diff(lg).max() >= 0.3 * 20e-3 - 1e-15)
        (1, True)
    """

    name: ClassVar[str] = "line-trip"

    start_fraction: float = 0.5
    min_jump: float = 0.3
    trip_window: tuple[float, float] = (0.2, 0.8)

    def __post_init__(self) -> None:
        s = _fraction("LineTrip", "start_fraction", self.start_fraction, lo_open=True)
        j = _fraction("LineTrip", "min_jump", self.min_jump)
        if s + j > 1.0 + 1e-12:
            raise InvalidParameterError(
                f"LineTrip.start_fraction + LineTrip.min_jump must be <= 1 (the weak grid must "
                f"fit in the box); got {s!r} + {j!r} = {s + j!r}")
        w = self.trip_window
        if not (isinstance(w, (tuple, list)) and len(w) == 2):
            raise InvalidParameterError(
                f"LineTrip.trip_window must be a pair (lo, hi) of fractions; got {w!r}")
        lo = _fraction("LineTrip", "trip_window[0]", w[0])
        hi = _fraction("LineTrip", "trip_window[1]", w[1])
        if lo > hi:
            raise InvalidParameterError(
                f"LineTrip.trip_window must satisfy 0 <= lo <= hi <= 1; got {tuple(w)!r}")
        object.__setattr__(self, "start_fraction", s)
        object.__setattr__(self, "min_jump", j)
        object.__setattr__(self, "trip_window", (lo, hi))

    def _draw(self, rng, n_steps, nominal, grids):
        r = grids.lg_max - grids.lg_min
        lg0 = float(rng.uniform(grids.lg_min, grids.lg_min + self.start_fraction * r))
        k_lo = round(self.trip_window[0] * n_steps)
        k_hi = round(self.trip_window[1] * n_steps)
        k = int(rng.integers(k_lo, k_hi, endpoint=True))
        if n_steps >= 2:
            k = min(max(k, 1), n_steps - 1)
        low = min(lg0 + self.min_jump * r, grids.lg_max)
        lg1 = float(np.clip(rng.uniform(low, grids.lg_max), grids.lg_min, grids.lg_max))
        rg = float(rng.uniform(grids.rg_min, grids.rg_max))
        lg = np.where(np.arange(n_steps) < k, lg0, lg1)
        return lg, np.full(n_steps, rg)


@dataclass(frozen=True)
class GridDrift(GridScenario):
    """``drift``: ``Lg`` changes slowly and linearly over the episode.

    ``a ~ U(lg_min, lg_max)``, ``b ~ U(lg_min, lg_max)``,
    ``lg[t] = a + (b - a) t / (n - 1)`` (``lg[0] = a``, ``lg[n-1] = b``;
    ``a`` alone when ``n = 1``), and ``Rg ~ U(rg_min, rg_max)`` constant
    (drawn in this order). Default box: 12-32 mH, 0-0.5 Ohm.

    Example:
        >>> lg, _ = GridDrift().draw(np.random.default_rng(3), 11, VSCParams(), GridSet())
        >>> bool(np.allclose(np.diff(lg, 2), 0.0, atol=1e-15))
        True
    """

    name: ClassVar[str] = "drift"

    def _draw(self, rng, n_steps, nominal, grids):
        a = float(rng.uniform(grids.lg_min, grids.lg_max))
        b = float(rng.uniform(grids.lg_min, grids.lg_max))
        rg = float(rng.uniform(grids.rg_min, grids.rg_max))
        lg = np.clip(np.linspace(a, b, n_steps), grids.lg_min, grids.lg_max)
        return lg, np.full(n_steps, rg)


def _adapt(name: str, obj: Any) -> type[GridScenario]:
    if not (isinstance(obj, type) and issubclass(obj, GridScenario)):
        raise TypeError(f"a grid scenario must be a subclass of cisopt.envs.GridScenario; "
                        f"got {obj!r}")
    if getattr(obj, "__abstractmethods__", None):
        raise TypeError(f"{obj.__name__} does not implement "
                        f"{', '.join(sorted(obj.__abstractmethods__))}")
    return obj


#: Grid scenario classes by name (a :class:`~cisopt.registry.Registry`,
#: entry-point group ``cisopt.scenarios``), the built-ins sealed.
SCENARIOS: Registry[type[GridScenario]] = Registry("grid scenario", "cisopt.scenarios",
                                                   adapt=_adapt)
for _cls in (NominalGrid, UncertainGrid, LineTrip, GridDrift):
    SCENARIOS.register(_cls.name, _cls)
SCENARIOS.seal_builtins()
del _cls


def register_scenario(cls: type[GridScenario]) -> type[GridScenario]:
    """Register a user scenario class under ``cls.name`` (usable as a decorator).

    A built-in name cannot be taken; a user name registered again is replaced.
    """
    SCENARIOS.register(getattr(cls, "name", None), cls, replace=True)
    return cls


def make_scenario(name: str, **options: Any) -> GridScenario:
    """Build a grid scenario by name; an unknown name suggests the nearest and lists the choices.

    Example:
        >>> make_scenario("line-trip", min_jump=0.4).min_jump
        0.4
        >>> try:
        ...     make_scenario("line_trip")
        ... except ValueError as exc:  # InvalidParameterError
        ...     print(str(exc).split(";")[0])
        scenario: unknown grid scenario 'line_trip' (did you mean 'line-trip'?)
    """
    cls = SCENARIOS.get_or_raise(name, "scenario")
    try:
        return cls(**options)
    except TypeError as exc:
        raise InvalidParameterError(f"bad option for grid scenario {str(name).lower()!r}: "
                                    f"{exc}") from None
