r"""Stability with margin, and over a grid nobody knows exactly: the ground truth.

Two generalizations of the eigenvalue truth (:func:`eigen_stability`):

* :class:`StabilityRequirement` — *stable with margin*: every closed-loop
  pole has ``Re lambda <= -sigma`` (1/s) and every oscillatory pole a damping
  ratio ``zeta = -Re lambda / |lambda| >= zeta_min``. ``sigma = zeta_min = 0``
  is plain asymptotic stability (``max Re lambda < 0``).
* :class:`GridSet` — the range of grid impedances a converter may face
  (grid inductance ``Lg`` and resistance ``Rg``, a box), and
  :class:`GroundTruth`, the requirement checked for one grid or for *every*
  grid of the set (the robust truth: the worst case over a lattice of the
  box, never only its ends — :meth:`GroundTruth.worst_case_report` says
  where the worst case lies).

The one home of "which grid, which margin": the region pipeline labels,
calibrates, falsifies and evaluates with a :class:`GroundTruth`, the
environment's scenarios draw their grids from a :class:`GridSet`, and
`cisopt compare` counts executed points by the requirement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.model.vsc import GridFollowingVSC, as_operating_points
from cisopt.types import BoolArray, FloatArray

__all__ = ["StabilityRequirement", "RequirementResult", "GridSet", "GroundTruth",
           "DEFAULT_GRID_SET", "min_damping"]

#: Poles with ``|Im| <= _OSC_TOL * |lambda|`` count as real (no damping-ratio demand).
_OSC_TOL = 1e-9


@dataclass(frozen=True)
class RequirementResult:
    """A :class:`StabilityRequirement` evaluated on a batch of operating points.

    Attributes:
        ok: The requirement holds (margin ``>= sigma`` and damping ``>= zeta_min``).
        margin: ``-max Re lambda`` (1/s) of the worst grid.
        damping: Smallest damping ratio of an oscillatory pole (1 where none);
            ``nan`` where it was not computed (``zeta_min = 0``).
    """

    ok: BoolArray
    margin: FloatArray
    damping: FloatArray

    @property
    def stable(self) -> BoolArray:
        """``ok``, under the name :class:`~cisopt.model.EigenResult` uses."""
        return self.ok

    def __len__(self) -> int:
        return int(self.ok.shape[0])


@dataclass(frozen=True)
class StabilityRequirement:
    """Stable with margin: ``max Re lambda <= -sigma`` and ``zeta >= zeta_min``.

    Attributes:
        sigma: Required decay rate (1/s), ``>= 0``. 0: asymptotic stability
            (``max Re lambda < 0``, strict, as :func:`eigen_stability`).
        zeta_min: Required damping ratio of every oscillatory pole, in [0, 1).

    Example:
        >>> point = [(171.5, 13.1, -6.3)]  # -max Re(lambda) = 0.2047 1/s
        >>> StabilityRequirement(sigma=0.2).evaluate(point).ok.tolist()
        [True]
        >>> StabilityRequirement(sigma=0.3).evaluate(point).ok.tolist()
        [False]
    """

    sigma: float = 0.0
    zeta_min: float = 0.0

    def __post_init__(self) -> None:
        for name, hi in (("sigma", 1e4), ("zeta_min", 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    and 0.0 <= v < hi):
                raise InvalidParameterError(
                    f"{name} must be a finite number >= 0 and < {hi:g}; got {v!r}")
        object.__setattr__(self, "sigma", float(self.sigma))
        object.__setattr__(self, "zeta_min", float(self.zeta_min))

    @property
    def plain(self) -> bool:
        """Asymptotic stability only (no margin demanded)."""
        return self.sigma == 0.0 and self.zeta_min == 0.0

    def holds(self, margin: FloatArray, damping: FloatArray | None = None) -> BoolArray:
        """The requirement from a margin ``-max Re lambda`` (and a damping ratio)."""
        margin = np.asarray(margin, dtype=float)
        ok = margin > 0.0 if self.sigma == 0.0 else margin >= self.sigma
        if self.zeta_min > 0.0:
            if damping is None:
                raise InvalidParameterError("zeta_min > 0 needs the damping ratio of the poles")
            ok = ok & (np.asarray(damping) >= self.zeta_min)
        return ok

    def evaluate(self, ops: object, params: VSCParams | None = None, *,
                 model: GridFollowingVSC | None = None) -> RequirementResult:
        """The requirement at operating points ``(n, 3)`` for one system."""
        need_poles = self.zeta_min > 0.0
        r = eigen_stability(ops, params, model=model, return_poles=need_poles)
        if need_poles:
            damping = min_damping(r.poles)
        else:
            damping = np.full(len(r), np.nan)
        return RequirementResult(self.holds(r.margin, damping if need_poles else None),
                                 r.margin, damping)

    def describe(self) -> str:
        """``"max Re(lambda) < 0"``, or the margin in words."""
        if self.plain:
            return "max Re(lambda) < 0"
        s = f"max Re(lambda) <= -{self.sigma:g} 1/s"
        return s + (f", damping ratio >= {self.zeta_min:g}" if self.zeta_min else "")

    def to_dict(self) -> dict[str, float]:
        """JSON-able (recorded in region files and manifests)."""
        return {"sigma": self.sigma, "zeta_min": self.zeta_min}


def min_damping(poles: np.ndarray) -> FloatArray:
    """Smallest damping ratio ``-Re / |lambda|`` of the oscillatory poles per row (1 if none)."""
    poles = np.asarray(poles)
    mag = np.abs(poles)
    osc = np.abs(poles.imag) > _OSC_TOL * np.maximum(mag, 1e-300)
    zeta = np.where(osc, -poles.real / np.where(mag > 0, mag, 1.0), np.inf)
    out = zeta.min(axis=1)
    return np.where(np.isfinite(out), out, 1.0)


@dataclass(frozen=True)
class GridSet:
    """A box of grid impedances: ``Lg`` in ``[lg_min, lg_max]`` (H), ``Rg`` in ``[rg_min, rg_max]``.

    The default, :data:`DEFAULT_GRID_SET`, is the range of cisopt's grid
    scenarios for the paper's system: 12-32 mH (the shipped region's 20 mH
    is inside; SCR from about 1.6 down to 0.6 at rated power) with 0-0.5 Ohm of
    grid resistance.

    Example:
        >>> DEFAULT_GRID_SET.contains(20e-3, 0.0)
        True
    """

    lg_min: float = 12e-3
    lg_max: float = 32e-3
    rg_min: float = 0.0
    rg_max: float = 0.5
    n_lg: int = 6
    n_rg: int = 2

    def __post_init__(self) -> None:
        for name in ("lg_min", "lg_max", "rg_min", "rg_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    and v >= 0.0):
                raise InvalidParameterError(f"{name} must be a finite number >= 0; got {v!r}")
        if not 0.0 < self.lg_min <= self.lg_max <= 10.0:
            raise InvalidParameterError(
                f"the grid inductance range must satisfy 0 < lg_min <= lg_max <= 10 H; got "
                f"[{self.lg_min!r}, {self.lg_max!r}]")
        if not self.rg_min <= self.rg_max <= 1e3:
            raise InvalidParameterError(
                f"the grid resistance range must satisfy 0 <= rg_min <= rg_max <= 1000 Ohm; "
                f"got [{self.rg_min!r}, {self.rg_max!r}]")
        for name in ("n_lg", "n_rg"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 200):
                raise InvalidParameterError(f"{name} must be an integer in [1, 200]; got {v!r}")

    def contains(self, Lg: float, Rg: float = 0.0) -> bool:
        """``(Lg, Rg)`` lies in the box."""
        return bool(self.lg_min <= Lg <= self.lg_max and self.rg_min <= Rg <= self.rg_max)

    def lattice(self) -> list[tuple[float, float]]:
        """``n_lg x n_rg`` grids ``(Lg, Rg)`` spanning the box, ends included."""
        lgs = np.linspace(self.lg_min, self.lg_max, self.n_lg) if self.n_lg > 1 else [self.lg_max]
        rgs = np.linspace(self.rg_min, self.rg_max, self.n_rg) if self.n_rg > 1 else [self.rg_max]
        return [(float(a), float(b)) for a in lgs for b in rgs]

    def params_for(self, nominal: VSCParams, Lg: float, Rg: float) -> VSCParams:
        """The system ``nominal`` with grid ``(Lg, Rg)``."""
        return nominal.replace(Lg=float(Lg), Rg=float(Rg))

    def draw(self, rng: np.random.Generator) -> tuple[float, float]:
        """One grid drawn uniformly from the box."""
        return (float(rng.uniform(self.lg_min, self.lg_max)),
                float(rng.uniform(self.rg_min, self.rg_max)))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able."""
        return {"lg_min": self.lg_min, "lg_max": self.lg_max, "rg_min": self.rg_min,
                "rg_max": self.rg_max, "n_lg": self.n_lg, "n_rg": self.n_rg}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GridSet:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)


#: The grid range of the scenarios of the paper's system (12-32 mH, 0-0.5 Ohm).
DEFAULT_GRID_SET = GridSet()


@dataclass
class GroundTruth:
    """The requirement, checked for the nominal grid or for every grid of a set.

    Args:
        params: The nominal system.
        requirement: Margin and damping demanded.
        grids: ``None``: the nominal grid only. A :class:`GridSet`: a point is
            admissible only when the requirement holds for every grid of the
            set's lattice (the robust truth).

    Example:
        >>> t = GroundTruth(VSCParams(), grids=GridSet(n_lg=3, n_rg=1))
        >>> t.stable([(171.5, 13.1, -6.3)]).tolist()
        [False]
    """

    params: VSCParams = field(default_factory=VSCParams)
    requirement: StabilityRequirement = field(default_factory=StabilityRequirement)
    grids: GridSet | None = None

    def __post_init__(self) -> None:
        if self.grids is None:
            self._systems = [self.params]
        else:
            self._systems = [self.grids.params_for(self.params, lg, rg)
                             for lg, rg in self.grids.lattice()]
        self._models = [GridFollowingVSC(p) for p in self._systems]

    @property
    def systems(self) -> list[VSCParams]:
        """The systems checked (one per grid of the lattice)."""
        return list(self._systems)

    def evaluate(self, ops: object) -> RequirementResult:
        """Worst case over the grids: ``ok`` for all, smallest margin and damping."""
        ops = as_operating_points(ops)
        ok = np.ones(len(ops), dtype=bool)
        margin = np.full(len(ops), np.inf)
        damping = np.full(len(ops), np.inf)
        for m in self._models:
            r = self.requirement.evaluate(ops, model=m)
            ok &= r.ok
            margin = np.minimum(margin, r.margin)
            damping = np.fmin(damping, r.damping)
        damping[~np.isfinite(damping)] = np.nan
        return RequirementResult(ok, margin, damping)

    def stable(self, ops: object) -> BoolArray:
        """The requirement holds (for every grid of the set)."""
        return self.evaluate(ops).ok

    def worst_case_report(self, ops: object) -> dict[str, Any]:
        """Where the smallest margin over the lattice lies: at an end of the ``Lg`` range or not.

        Returns the share of points whose worst grid is the largest ``Lg``,
        the smallest, or an interior one, and the share where an interior
        grid is *strictly* worse (by more than 1e-6 1/s) than both ends.
        """
        if self.grids is None:
            raise InvalidParameterError("worst_case_report needs a grid set")
        ops = as_operating_points(ops)
        margins = np.stack([eigen_stability(ops, model=m).margin for m in self._models], axis=1)
        lat = self.grids.lattice()
        lgs = np.array([lg for lg, _ in lat])
        worst = np.argmin(margins, axis=1)
        at_hi = lgs[worst] == lgs.max()
        at_lo = lgs[worst] == lgs.min()
        ends = (lgs == lgs.max()) | (lgs == lgs.min())
        end_min = margins[:, ends].min(axis=1)
        interior_min = margins[:, ~ends].min(axis=1) if (~ends).any() else end_min
        return {
            "n": int(len(ops)),
            "grids": [list(g) for g in lat],
            "worst_at_lg_max": float(at_hi.mean()),
            "worst_at_lg_min": float(at_lo.mean()),
            "worst_interior": float((~at_hi & ~at_lo).mean()),
            "interior_strictly_worse_than_ends": float((interior_min < end_min - 1e-6).mean()),
            "label_differs_from_ends_only": float(
                ((margins > 0).all(axis=1) != (margins[:, ends] > 0).all(axis=1)).mean()),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (recorded in region files)."""
        return {"requirement": self.requirement.to_dict(),
                "grids": None if self.grids is None else self.grids.to_dict()}
