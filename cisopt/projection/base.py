r"""The projection contract: operating limits, result type, and the base class.

The admissible set (paper eq. 13) at time t is
``A(t) = A_stab(t) ∩ A_op(t)``:

* ``A_op(t)`` (eqs. 3-10): ``|P| <= Pmax``, ``|Q| <= Qmax``, the converter
  current limit ``sqrt(P^2 + Q^2) / vd <= imax``, the charge and discharge
  power the SOC allows over the next interval
  (``P <= (SOC - SOC_min) E eta_d / dt``, ``-P <= (SOC_max - SOC) E / (eta_c dt)``),
  and the measured ``vd`` in ``[vmin, vmax]``;
* ``A_stab(t)`` (eq. 12): ``DNN2(vd, P/vd, Q/vd) >= tau`` at the measured vd.

**Why a plane, not the paper's sphere.** The paper's Algorithm 1 searches a
sphere in ``(vd, id, iq)`` around the tentative operating point. But ``vd``
is *measured*, not commanded: the converter chooses only ``(P, Q)``, i.e.
``(id, iq)`` at the present ``vd``. A projected point with another ``vd``
cannot be executed. cisopt therefore projects in the ``(id, iq)`` plane at
the measured ``vd`` - the paper's sphere intersected with the plane
``vd = vd(t)`` - and the distance is ``||i - i_u||`` in A (``vd`` times it in
W/var). (When the executed injection then moves ``vd`` through ``Lg``, the
environment checks the operating point that actually occurs.)

Every projector implements one hook, :meth:`Projector._project`, on
validated, batched currents. :meth:`Projector.project` validates, converts
(P, Q) to currents, times the call, applies the final guarantee check and
the fallback chain, and returns a :class:`ProjectionResult`.
"""

from __future__ import annotations

import enum
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from cisopt.errors import InvalidOperatingPointError, InvalidParameterError
from cisopt.model import OperatingLimits
from cisopt.region import StabilityRegion, load_default_region, logit_of

__all__ = [
    "CHECK_TOL",
    "CURRENT_MARGIN",
    "EXACT_TOL",
    "LOGIT_MARGIN",
    "Status",
    "OperatingLimits",
    "Bounds",
    "HookResult",
    "ProjectionResult",
    "Projector",
    "Guarantee",
    "PointSolution",
    "PointwiseProjector",
]

# OperatingLimits lives in the model layer (the ESS and its battery); it is
# part of the projection contract and re-exported here.

#: Output margin on the ratings (A): a point a projector *moves* lies at least
#: this far inside every face of A_op (box, current disc, SOC power), so that it
#: stays inside after a float32 round trip of the action (<= 2e-6 A at 100 V),
#: a text file, or the environment's own checks.
CURRENT_MARGIN = 1e-5
#: Output margin on the learned set (logit units): a moved point of a DNN2
#: filter has ``DNN2 logit >= logit tau + LOGIT_MARGIN``.
LOGIT_MARGIN = 1e-3
#: Tolerance of the final check of a moved point against the margin-shrunk
#: A_op (A): below ``CURRENT_MARGIN``, so a point that passes is inside A_op by
#: at least ``CURRENT_MARGIN - CHECK_TOL``. Solvers are set up to meet it.
CHECK_TOL = 2e-6
#: Tolerance of the admissibility of a tentative (unmoved) point (A): round-off
#: of ``P / vd`` only; a tentative action exactly at a rating is admissible.
EXACT_TOL = 1e-9


class Status(enum.IntEnum):
    """Closed set of projection outcomes."""

    UNCHANGED = 0  #: the tentative action was admissible and is executed as is
    PROJECTED = 1  #: the method moved the action into the admissible set
    FALLBACK = 2  #: the method failed; a designated, checked safe action is executed
    INFEASIBLE = 3  #: no admissible action was found; zero power is executed


class Guarantee(enum.Enum):
    """What a projector's output is checked against before it is returned."""

    BOX = "box"  #: only the action box |P| <= Pmax, |Q| <= Qmax (the `none` filter)
    LIMITS = "limits"  #: A_op (the paper's "ESS without stability consideration")
    STABILITY = "stability"  #: A_op and S_tau (DNN2 >= tau)
    TRUTH = "truth"  #: A_op and eigenvalue stability (the white-box oracle)
    CERTIFIED = "certified"  #: A_op and a certified-stable cell (``cisopt certify``)

    @property
    def enforces_stability(self) -> bool:
        """Whether outputs are checked for stability (``STABILITY``, ``TRUTH``, ``CERTIFIED``)."""
        return self in (Guarantee.STABILITY, Guarantee.TRUTH, Guarantee.CERTIFIED)


@dataclass(frozen=True)
class Bounds:
    """A_op at each point, in currents: ``id in [id_lo, id_hi]``, ``|iq| <= iq_max``, disc."""

    vd: np.ndarray
    id_lo: np.ndarray
    id_hi: np.ndarray
    iq_max: np.ndarray
    i_max: float

    def contains(self, i: np.ndarray, tol: float = EXACT_TOL) -> np.ndarray:
        """Membership of currents ``(n, 2)``, or ``(n, c, 2)`` (c candidates per point).

        Point ``k``'s bounds apply to ``i[k]``; a small tolerance ``tol`` (A).
        The one implementation of A_op membership.
        """
        i = np.asarray(i, dtype=float)
        if i.shape == (1, 2):  # one point: Python floats (the control-loop case)
            x, y = float(i[0, 0]), float(i[0, 1])
            return np.array([float(self.id_lo[0]) - tol <= x <= float(self.id_hi[0]) + tol
                             and abs(y) <= float(self.iq_max[0]) + tol
                             and math.hypot(x, y) <= self.i_max + tol])
        shape = (-1,) + (1,) * (i.ndim - 2)
        lo, hi = self.id_lo.reshape(shape), self.id_hi.reshape(shape)
        qm = self.iq_max.reshape(shape)
        return (
            (i[..., 0] >= lo - tol)
            & (i[..., 0] <= hi + tol)
            & (np.abs(i[..., 1]) <= qm + tol)
            & (np.hypot(i[..., 0], i[..., 1]) <= self.i_max + tol)
        )

    def clip(self, i: np.ndarray) -> np.ndarray:
        """Currents ``(n, 2)`` (or ``(2,)`` for one point) clipped into A_op.

        First into the box ``[id_lo, id_hi] x [-iq_max, iq_max]``, then scaled
        into the current disc (the box holds the origin, so the result stays
        in both). The one box-then-disc clipping of the package.
        """
        x = np.asarray(i, dtype=float)
        one = x.ndim == 1
        x = np.atleast_2d(x)
        x = np.column_stack([np.clip(x[:, 0], self.id_lo, self.id_hi),
                             np.clip(x[:, 1], -self.iq_max, self.iq_max)])
        nrm = np.hypot(x[:, 0], x[:, 1])
        over = nrm > self.i_max
        x[over] *= (self.i_max / nrm[over])[:, None]
        return x[0] if one else x

    def shrunk(self, m: float) -> Bounds:
        """The same bounds ``m`` (A) inside every face: the target set of a projection."""
        return Bounds(self.vd, self.id_lo + m, self.id_hi - m, self.iq_max - m, self.i_max - m)

    def __getitem__(self, k: slice | np.ndarray | int) -> Bounds:
        if (isinstance(k, np.ndarray) and k.dtype.kind == "i" and k.size == self.vd.size
                and (k.size == 1 and k[0] == 0 or np.array_equal(k, np.arange(k.size)))):
            return self  # the whole set, in order (bounds are never modified in place)
        sel = np.atleast_1d(np.arange(self.vd.size)[k])
        return Bounds(self.vd[sel], self.id_lo[sel], self.id_hi[sel], self.iq_max[sel],
                      self.i_max)

    def __len__(self) -> int:
        return int(self.vd.size)


@dataclass
class HookResult:
    """What a projector's hook returns for a batch (arrays of length n).

    ``ok`` is False where the method failed (solver not converged, NaN, no
    candidate found); ``reason`` says why. The base class then runs the
    fallback chain for those points. ``fallback`` (optional, bool) marks
    points the hook itself answered with its designated safe action (the
    certified gate's nearest certified point): their status is ``FALLBACK``.
    """

    i: np.ndarray
    ok: np.ndarray
    evals: np.ndarray
    iterations: np.ndarray
    reason: list[str] = field(default_factory=list)
    fallback: np.ndarray | None = None


@dataclass(frozen=True)
class ProjectionResult:
    """Result of projecting a batch of tentative actions.

    Attributes:
        action: Executed actions ``(n, 2)``: (P in W, Q in var).
        op: Executed operating points ``(n, 3)``: (vd, id, iq).
        raw_op: Tentative operating points ``(n, 3)``.
        status: :class:`Status` value per point (int8 array; compare with
            ``Status.PROJECTED`` etc., or ``Status(res.status[k]).name``).
        distance: ``||i - i_u||`` (A) moved.
        evals: DNN2 (or eigenvalue, for the oracle) point evaluations.
        iterations: Method iterations (bisection steps, solver iterations).
        wall_time: Wall time of the whole call (s).
        reason: Why a fallback or infeasibility happened ('' otherwise).
        method: Name of the projector.
    """

    action: np.ndarray
    op: np.ndarray
    raw_op: np.ndarray
    status: np.ndarray
    distance: np.ndarray
    evals: np.ndarray
    iterations: np.ndarray
    wall_time: float
    reason: tuple[str, ...]
    method: str

    def __len__(self) -> int:
        return int(self.status.size)

    @property
    def time_per_action(self) -> float:
        """Wall time divided by the batch size (s)."""
        return self.wall_time / max(len(self), 1)

    def counts(self) -> dict[str, int]:
        """Number of points per status name."""
        return {s.name.lower(): int((self.status == s).sum()) for s in Status}


class Projector(ABC):
    """Base class of every projection method.

    Subclasses set :attr:`name` and :attr:`guarantee` and implement
    :meth:`_project`. Inputs are validated here: actions must be finite with
    shape ``(n, 2)`` (or ``(2,)``), ``vd`` finite, ``soc`` (optional) in
    ``[soc_min, soc_max]``; violations raise
    :class:`~cisopt.errors.InvalidOperatingPointError` naming the field. A
    finite measured ``vd`` outside ``[v_min, v_max]`` is not bad input but an
    empty admissible set (paper eq. 10): those points get status
    ``INFEASIBLE``, zero power, and a reason naming the range.

    Args:
        region: The learned stability region (DNN2 and tau).
        limits: Operating limits A_op.
        tau: Threshold of S_tau (default: the region's calibrated tau).
        fallback: The projector tried first when this one's output fails its
            final check (stage 1 of :meth:`_fallback`; ``None``: go straight
            to the lattice). :func:`~cisopt.projection.make_projector`
            composes it from :attr:`fallback_method` (the paper's bisection);
            a projector built directly has none unless given one.
    """

    name: ClassVar[str] = "base"
    guarantee: ClassVar[Guarantee] = Guarantee.STABILITY
    #: Registered name of the projector that :func:`make_projector` composes
    #: as this one's ``fallback`` (None: no fallback projector, the lattice only).
    fallback_method: ClassVar[str | None] = "bisection"

    def __init__(
        self,
        region: StabilityRegion | None = None,
        limits: OperatingLimits | None = None,
        *,
        tau: float | None = None,
        fallback: Projector | None = None,
    ) -> None:
        if region is None:
            region = load_default_region()
        self.region = region
        self.limits = limits or OperatingLimits()
        t = region.tau if tau is None else float(tau)
        if not 0.0 < t < 1.0:
            raise InvalidParameterError(f"tau must be a probability in (0, 1); got {tau!r}")
        self.tau = t
        self.logit_tau = logit_of(t)
        if fallback is not None and not isinstance(fallback, Projector):
            raise InvalidParameterError(
                f"fallback must be a Projector or None; got {type(fallback).__name__}")
        self.fallback = fallback
        #: Output margins (module constants; ``LOGIT_MARGIN`` for the DNN2 filters).
        self.logit_margin = LOGIT_MARGIN
        self.current_margin = CURRENT_MARGIN
        self._fallback_lattice = _polar_lattice(self.limits.i_max)
        self._box = np.array([self.limits.p_max, self.limits.q_max])

    def use_region(self, region: StabilityRegion) -> None:
        """Project onto ``region`` from now on (a grid-adaptive filter's conditioned region).

        ``region`` must have this projector's ``tau`` (the conditioned regions
        of one :class:`~cisopt.region.GridAdaptiveRegion` share theirs) and
        domain. The fallback projector follows. Subclasses with state built
        from the region (the NLP's CasADi solver, the oracle's model) rebuild
        it in :meth:`_region_changed`.
        """
        if region is self.region:
            return
        if not isinstance(region, StabilityRegion):
            raise InvalidParameterError(f"region must be a StabilityRegion; got "
                                        f"{type(region).__name__}")
        if region.tau != self.region.tau or region.domain != self.region.domain:
            raise InvalidParameterError(
                "use_region needs a region with this projector's tau and domain (a conditioned "
                f"region of the same adaptive model); got tau {region.tau!r} vs "
                f"{self.region.tau!r}")
        self.region = region
        self._region_changed()
        if self.fallback is not None:
            self.fallback.use_region(region)

    def _region_changed(self) -> None:  # noqa: B027 - a hook, empty by default
        """Hook: rebuild what was derived from :attr:`region` (nothing by default)."""

    # ----------------------------------------------------------- helpers
    def margin(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Margin beyond the *target* learned set: DNN2 logit - logit tau - ``LOGIT_MARGIN``.

        What the methods search on: ``>= 0`` where a moved point may land. At
        currents ``i`` (n, 2) and ``vd`` (n,); ``-inf`` outside the region's domain.
        """
        return self.region.margin(np.concatenate([vd[:, None], i], axis=1), self.tau,
                                  validate=False) - self.logit_margin

    def stability_margin(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Signed margin of this projector's stability check, ``>= 0`` where it admits.

        DNN2 filters: DNN2 logit minus logit tau (logit units). The oracle
        overrides it with the eigenvalue margin beyond its required one (1/s).
        The safety filter's voltage guard asks this of the post-action point.
        """
        return self.region.margin(np.concatenate([vd[:, None], i], axis=1), self.tau,
                                  validate=False)

    def stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """The stability check of the guarantee: DNN2 >= tau (the oracle: eigenvalues)."""
        return self.stability_margin(vd, i) >= 0.0

    def target_stable(self, vd: np.ndarray, i: np.ndarray) -> np.ndarray:
        """The stability check of a moved point: inside by the output margin (``margin >= 0``)."""
        return self.margin(vd, i) >= 0.0

    def admissible(self, vd: object, i: object, soc: object | None = None) -> np.ndarray:
        """Whether currents ``i`` (n, 2) at ``vd`` satisfy this projector's guarantee.

        The public form of the final check every output passes: the action box
        for ``none``, A_op for ``limits`` (nothing is admissible at a measured
        vd outside ``[v_min, v_max]``), A_op and :meth:`stable` otherwise. Used
        by the conformance checks of :mod:`cisopt.testing`.
        """
        i = np.atleast_2d(np.asarray(i, dtype=float))
        v = np.broadcast_to(np.asarray(vd, dtype=float), (i.shape[0],)).copy()
        lim = self.limits
        if self.guarantee is Guarantee.BOX:
            a = i * v[:, None]
            return (np.abs(a[:, 0]) <= lim.p_max * (1 + 1e-12)) & (
                np.abs(a[:, 1]) <= lim.q_max * (1 + 1e-12))
        # outside [v_min, v_max] the admissible set is empty (paper eq. 10)
        ok = (v >= lim.v_min) & (v <= lim.v_max)
        if ok.any():
            s = None if soc is None else np.broadcast_to(np.asarray(soc, float), v.shape)[ok]
            ok[ok] = self._check(i[ok], self.bounds(v[ok], s), EXACT_TOL, self.stable, None)
        return ok

    def bounds(self, vd: np.ndarray, soc: np.ndarray | None) -> Bounds:
        """A_op in currents at each measured vd (and SOC), exact (no output margin)."""
        lim = self.limits
        p_hi = np.full(vd.shape, lim.p_max)
        p_lo = -p_hi
        if soc is not None:
            p_ch, p_dis = lim.deliverable_power(soc)
            p_hi = np.minimum(p_hi, p_dis)
            p_lo = np.maximum(p_lo, -p_ch)
        return Bounds(vd, p_lo / vd, p_hi / vd, lim.q_max / vd, lim.i_max)

    def _validate(self, actions: object, vd: object, soc: object) -> tuple:
        a = np.asarray(actions, dtype=float)
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] != 2:
            raise InvalidOperatingPointError(
                "actions must have shape (n, 2) with columns P (W), Q (var); "
                f"got {np.shape(actions)}"
            )
        n = a.shape[0]
        if not np.isfinite(a).all():
            r, c = np.argwhere(~np.isfinite(a))[0]
            raise InvalidOperatingPointError(
                f"{('P', 'Q')[c]} must be a finite number (row {r}); got {float(a[r, c])!r}"
            )
        lim = self.limits
        if isinstance(vd, (float, int, np.floating)) and not isinstance(vd, bool) and (
                math.isfinite(vd) and vd > 0.0):
            v = np.full(n, float(vd))  # the control loop's case: one measured scalar
        else:
            v = _batch_values("vd", vd, n, 0.0, np.inf, " V", strict_lo=True)
        s = None if soc is None else _batch_values("soc", soc, n, lim.soc_min, lim.soc_max, "")
        return a, v, s

    def clip_box(self, actions: np.ndarray) -> np.ndarray:
        """Clip (P, Q) to the action box ``|P| <= Pmax``, ``|Q| <= Qmax``."""
        return self.limits.clip_box(actions)

    # ------------------------------------------------------------ public
    def project(
        self, actions: object, vd: object, soc: object | None = None
    ) -> ProjectionResult:
        """Project tentative actions ``(n, 2)`` (P in W, Q in var) at measured ``vd``.

        Example:
            >>> from cisopt.projection import make_projector
            >>> res = make_projector("bisection").project([(171.5 * 18.0, -171.5 * 8.7)], 171.5)
            >>> Status(res.status[0]).name, bool(res.distance[0] > 0)
            ('PROJECTED', True)
        """
        one = self._project_one(actions, vd, soc)
        if one is not None:
            return one
        a, v, s = self._validate(actions, vd, soc)
        t0 = time.perf_counter()
        n = a.shape[0]
        i_u = a / v[:, None]
        lim = self.limits
        in_range = (v >= lim.v_min) & (v <= lim.v_max)
        if in_range.all():
            i, status, evals, iters, reasons, action = self._project_in_range(a, v, i_u, s)
        else:
            i = np.zeros((n, 2))
            status = np.full(n, Status.INFEASIBLE, dtype=np.int8)
            evals = np.zeros(n, dtype=int)
            iters = np.zeros(n, dtype=int)
            reasons = [
                "" if ok else f"measured vd {v[k]:.1f} V outside [{lim.v_min:g}, "
                f"{lim.v_max:g}] V: no admissible action (paper eq. 10), zero power executed"
                for k, ok in enumerate(in_range)
            ]
            sel = np.flatnonzero(in_range)
            action = None
            if sel.size:
                out = self._project_in_range(a[sel], v[sel], i_u[sel],
                                             None if s is None else s[sel])
                i[sel], status[sel], evals[sel], iters[sel] = out[:4]
                for j, k in enumerate(sel):
                    reasons[k] = out[4][j]
        if action is None:
            # an unchanged action is returned exactly as given (not through i * vd)
            action = np.where((status == Status.UNCHANGED)[:, None], a, i * v[:, None])
        op = np.empty((n, 3))
        op[:, 0] = v
        op[:, 1:] = i
        raw = np.empty((n, 3))
        raw[:, 0] = v
        raw[:, 1:] = i_u
        d = i - i_u
        wall = time.perf_counter() - t0
        return ProjectionResult(
            action=action,
            op=op,
            raw_op=raw,
            status=np.asarray(status, dtype=np.int8),
            distance=np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]),
            evals=evals,
            iterations=iters,
            wall_time=wall,
            reason=tuple(reasons),
            method=self.name,
        )

    def _project_one(self, actions: object, vd: object, soc: object) -> ProjectionResult | None:
        """:meth:`project` of one valid action at a scalar vd in range, with Python floats.

        The control loop's call: the same steps and the same arithmetic as the
        batch path (which it calls for every filter but ``none``), without the
        array bookkeeping around them. Returns None for anything else - a
        batch, an array vd, bad input or a vd out of range - which the general
        path handles (and reports).
        """
        a = actions if isinstance(actions, np.ndarray) else np.asarray(actions, dtype=float)
        if a.shape not in ((1, 2), (2,)) or a.dtype != np.float64 or not isinstance(
                vd, (float, int)) or isinstance(vd, bool):
            return None
        P, Q = a.ravel().tolist()
        v = float(vd)
        lim = self.limits
        if not (math.isfinite(P) and math.isfinite(Q) and lim.v_min <= v <= lim.v_max):
            return None
        s = None
        if soc is not None:
            if not (isinstance(soc, (float, int)) and not isinstance(soc, bool)
                    and lim.soc_min <= soc <= lim.soc_max):
                return None
            s = np.array([float(soc)])
        t0 = time.perf_counter()
        if self.guarantee is Guarantee.BOX:
            Pc, Qc = min(max(P, -lim.p_max), lim.p_max), min(max(Q, -lim.q_max), lim.q_max)
            st = int(Status.UNCHANGED if (Pc == P and Qc == Q) else Status.PROJECTED)
            i0, i1, ev, it, why = Pc / v, Qc / v, 0, 0, ""
        else:
            a2 = a.reshape(1, 2)
            i, status, evals, iters, reasons, _ = self._project_in_range(
                a2, np.array([v]), a2 / v, s)
            i0, i1 = i[0].tolist()
            st, ev, it, why = int(status[0]), int(evals[0]), int(iters[0]), reasons[0]
            Pc, Qc = (P, Q) if st == Status.UNCHANGED else (i0 * v, i1 * v)
        u0, u1 = P / v, Q / v
        d0, d1 = i0 - u0, i1 - u1
        wall = time.perf_counter() - t0
        return ProjectionResult(
            action=np.array([[Pc, Qc]]),
            op=np.array([[v, i0, i1]]),
            raw_op=np.array([[v, u0, u1]]),
            status=np.array([st], dtype=np.int8),
            distance=np.array([math.sqrt(d0 * d0 + d1 * d1)]),
            evals=np.array([ev]),
            iterations=np.array([it]),
            wall_time=wall,
            reason=(why,),
            method=self.name,
        )

    def _project_in_range(self, a: np.ndarray, v: np.ndarray, i_u: np.ndarray,
                          s: np.ndarray | None) -> tuple:
        """The hook, the final guarantee check and the fallback chain for vd in range."""
        n = a.shape[0]
        if self.guarantee is Guarantee.BOX:
            act = np.minimum(np.maximum(a, -self._box), self._box)  # (np.clip is slower)
            status = (act != a).any(axis=1).view(np.int8)  # UNCHANGED 0, PROJECTED 1
            zero = np.zeros(n, dtype=int)
            return act / v[:, None], status, zero, zero, [""] * n, act
        exact = self.bounds(v, s)
        if n == 1:
            return self._in_range_one(a, i_u, exact)
        i = i_u.copy()
        status = np.full(n, Status.UNCHANGED, dtype=np.int8)
        evals = np.zeros(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reasons = [""] * n
        # 1. a tentative action already admissible (exactly) is executed as given
        try:
            raw_ok = self._raw_admissible(i_u, exact, evals)
        except Exception as exc:  # the region or the model itself failed: nothing is checked
            why = f"admissibility check failed ({type(exc).__name__}: {exc}); zero power executed"
            return (np.zeros((n, 2)), np.full(n, Status.INFEASIBLE, dtype=np.int8), evals,
                    iters, [why] * n, None)
        todo = np.flatnonzero(~raw_ok)
        if todo.size == 0:
            return i, status, evals, iters, reasons, a
        # 2. the method moves the others into the target set (A_op and S_tau with margins)
        b = exact[todo].shrunk(self.current_margin)
        try:
            hook = self._project(i_u[todo], b)
            out, ok = np.array(hook.i, dtype=float), np.array(hook.ok, dtype=bool)
            evals[todo] += hook.evals
            iters[todo] = hook.iterations
            why = list(hook.reason) if hook.reason else [""] * todo.size
            own_fallback = (np.zeros(todo.size, dtype=bool) if hook.fallback is None
                            else np.asarray(hook.fallback, dtype=bool))
        except Exception as exc:  # a solver raised: every point of the call falls back
            out, ok = i_u[todo].copy(), np.zeros(todo.size, dtype=bool)
            why = [f"{self.name}: {type(exc).__name__}: {exc}"] * todo.size
            own_fallback = np.zeros(todo.size, dtype=bool)
        ok &= np.all(np.isfinite(out), axis=1)
        # 3. the hard guarantee: check every moved output, then the fallback chain
        good = ok.copy()
        if good.any():
            sel = np.flatnonzero(good)
            ev = np.zeros(sel.size, dtype=int)
            try:
                good[sel] = self._in_target(out[sel], b[sel], ev)
            except Exception as exc:
                good[sel] = False
                for j in sel:
                    why[j] = f"final check raised {type(exc).__name__}: {exc}"
            evals[todo[sel]] += ev
        # the checked outputs in one go (a third of a batch is moved: no Python loop over them)
        i[todo] = out
        status[todo] = np.where(good & own_fallback, Status.FALLBACK, Status.PROJECTED)
        for j, text in enumerate(why):
            if text:
                reasons[todo[j]] = text
        for j in np.flatnonzero(~good).tolist():
            k = int(todo[j])
            if not reasons[k]:
                reasons[k] = "output failed the final admissibility check"
            ik, st, ek, extra = self._fallback(i_u[k], b[j])
            i[k], status[k] = ik, st
            evals[k] += ek
            reasons[k] += extra
            if st is Status.INFEASIBLE:
                reasons[k] += "; no admissible fallback found, zero power executed"
        return i, status, evals, iters, reasons, None

    def _in_range_one(self, a: np.ndarray, i_u: np.ndarray, exact: Bounds) -> tuple:
        """:meth:`_project_in_range` of one action: the same steps, without array bookkeeping.

        (Every array operation costs a microsecond or two here: this path takes
        a third of the batch path's overhead for the control loop's case.)
        """
        one = np.zeros(1, dtype=int)
        evals = np.zeros(1, dtype=int)
        try:
            raw_ok = bool(self._raw_admissible(i_u, exact, evals)[0])
        except Exception as exc:  # the region or the model itself failed: nothing is checked
            why = f"admissibility check failed ({type(exc).__name__}: {exc}); zero power executed"
            return (np.zeros((1, 2)), np.array([Status.INFEASIBLE], dtype=np.int8), evals,
                    one, [why], None)
        if raw_ok:
            return i_u.copy(), np.zeros(1, dtype=np.int8), evals, one, [""], a
        b = exact.shrunk(self.current_margin)
        fb = False
        n_ev = int(evals[0])
        try:
            hook = self._project(i_u, b)
            out = np.array(hook.i, dtype=float).reshape(1, 2)
            ok = bool(np.asarray(hook.ok)[0])
            n_ev += int(np.asarray(hook.evals)[0])
            iters = np.array([int(np.asarray(hook.iterations)[0])])
            why = hook.reason[0] if hook.reason else ""
            fb = hook.fallback is not None and bool(np.asarray(hook.fallback)[0])
        except Exception as exc:  # a solver raised: the point falls back
            out, ok, iters = i_u.copy(), False, one
            why = f"{self.name}: {type(exc).__name__}: {exc}"
        x0, x1 = out[0].tolist()
        good = ok and math.isfinite(x0) and math.isfinite(x1)
        if good:
            ev = np.zeros(1, dtype=int)
            try:
                good = bool(self._in_target(out, b, ev)[0])
            except Exception as exc:
                good, why = False, f"final check raised {type(exc).__name__}: {exc}"
            n_ev += int(ev[0])
        if good:
            st = Status.FALLBACK if fb else Status.PROJECTED
            return (out, np.array([st], dtype=np.int8), np.array([n_ev]), iters, [why],
                    None)
        if not why:
            why = "output failed the final admissibility check"
        ik, st, ek, extra = self._fallback(i_u[0], b)
        why += extra
        if st is Status.INFEASIBLE:
            why += "; no admissible fallback found, zero power executed"
        return (np.asarray(ik, dtype=float).reshape(1, 2), np.array([st], dtype=np.int8),
                np.array([n_ev + ek]), iters, [why], None)

    def project_currents(self, ops: object, soc: object | None = None) -> ProjectionResult:
        """Project tentative operating points ``(n, 3)`` = (vd, id, iq)."""
        o = np.asarray(ops, dtype=float)
        if o.ndim == 1:
            o = o[None, :]
        if o.ndim != 2 or o.shape[1] != 3:
            raise InvalidOperatingPointError(
                f"operating points must have shape (n, 3): vd, id, iq; got {np.shape(ops)}"
            )
        # vd first: a bad vd would otherwise surface as a bad P = vd * id
        _batch_values("vd", o[:, 0], o.shape[0], 0.0, np.inf, " V", strict_lo=True)
        return self.project(o[:, 1:3] * o[:, 0:1], o[:, 0], soc)

    # ----------------------------------------------------- guarantee
    def _raw_admissible(self, i: np.ndarray, b: Bounds,
                        evals: np.ndarray | None = None) -> np.ndarray:
        """Exact admissibility (A_op to round-off, :meth:`stable`) of tentative points."""
        return self._check(i, b, EXACT_TOL, self.stable, evals)

    def _in_target(self, i: np.ndarray, b: Bounds, evals: np.ndarray | None = None) -> np.ndarray:
        """Moved points against the target set: margin-shrunk ``b``, :meth:`target_stable`."""
        return self._check(i, b, CHECK_TOL, self.target_stable, evals)

    def _check(self, i: np.ndarray, b: Bounds, tol: float, stable: Any,
               evals: np.ndarray | None) -> np.ndarray:
        inside = b.contains(i, tol)
        if self.guarantee is Guarantee.LIMITS:
            return inside
        if inside.shape == (1,):  # one point: no index bookkeeping
            if not inside[0]:
                return inside
            if evals is not None:
                evals[0] += 1
            return np.asarray(stable(b.vd, i), dtype=bool)
        ok = inside.copy()
        if inside.any():
            sel = np.flatnonzero(inside)
            ok[sel] = stable(b.vd[sel], i[sel])
            if evals is not None:
                evals[sel] += 1
        return ok

    def _fallback(self, i_u: np.ndarray, b: Bounds) -> tuple[np.ndarray, Status, int, str]:
        """The fallback chain for one point whose output failed.

        1. The composed :attr:`fallback` projector (by default the paper's
           bisection) on the same point, its output checked like any other;
        2. the designated safe fallback: the lattice (the origin, then rings
           out to ``i_max``) filtered by A_op and the stability check in one
           batched call, the admissible point nearest the tentative one;
        3. zero power with status ``INFEASIBLE`` if nothing is admissible.

        Every stage is checked against the target set ``b`` (margin-shrunk), and
        an exception of a stage moves on to the next. Returns ``(point, status,
        evaluations, text to append to the reason)``.
        """
        n_ev, extra = 0, ""
        if self.fallback is not None:
            try:
                h = self.fallback._project(i_u[None], b)
                n_ev += int(h.evals[0])
                ev = np.zeros(1, dtype=int)
                if (h.ok[0] and np.all(np.isfinite(h.i[0]))
                        and self._in_target(np.asarray(h.i, float), b, ev)[0]):
                    return np.asarray(h.i[0], float), Status.FALLBACK, n_ev + int(ev[0]), extra
            except Exception as exc:  # the fallback projector's own solver failed
                extra = f"; fallback {self.fallback.name} raised {type(exc).__name__}: {exc}"
        lat = self._fallback_lattice
        try:
            inside = b.contains(lat, CHECK_TOL)
            cand = lat[inside]
            ok = np.ones(len(cand), dtype=bool)
            if self.guarantee is not Guarantee.LIMITS and len(cand):
                ok = self.target_stable(np.full(len(cand), b.vd[0]), cand)
                n_ev += len(cand)
        except Exception as exc:  # nothing can be checked
            return (np.zeros(2), Status.INFEASIBLE, n_ev,
                    extra + f"; lattice check raised {type(exc).__name__}: {exc}")
        if not ok.any():
            return np.zeros(2), Status.INFEASIBLE, n_ev, extra
        good = cand[ok]
        k = int(np.argmin(np.hypot(*(good - i_u).T)))
        return good[k], Status.FALLBACK, n_ev, extra

    def bisect_to_feasible(
        self, vd: np.ndarray, x: np.ndarray, anchor: np.ndarray | None, bk: Bounds,
        steps: int = 24,
    ) -> tuple[np.ndarray, int, bool]:
        """Nearest DNN2-feasible point to ``x`` on the segment towards ``anchor``.

        ``anchor`` must be feasible; ``None`` means the origin, used only if it
        is admissible. Returns ``(point, evaluations, found)``.
        """
        evals = 0
        if anchor is None:
            origin = np.zeros((1, 2))
            evals += 1
            if not (bk.contains(origin)[0] and self.margin(vd, origin)[0] >= 0):
                return x, evals, False
            anchor = origin[0]
        lo_t, hi_t = 0.0, 1.0  # fraction of the way to the anchor; 1 is feasible
        for _ in range(steps):
            mid = 0.5 * (lo_t + hi_t)
            evals += 1
            if self.margin(vd, (x + mid * (anchor - x))[None])[0] >= 0:
                hi_t = mid
            else:
                lo_t = mid
        return x + hi_t * (anchor - x), evals, True

    # -------------------------------------------------------------- hook
    @abstractmethod
    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        """Map tentative currents ``(n, 2)`` into the admissible set at ``b.vd``."""


@dataclass
class PointSolution:
    """What :meth:`PointwiseProjector._solve_point` returns for one point."""

    i: np.ndarray
    ok: bool
    evals: int
    iterations: int
    reason: str = ""


class PointwiseProjector(Projector):
    """Base of the solver-based methods that treat one point at a time.

    The batch is first checked in one DNN2 call; admissible points are kept;
    each other point goes to :meth:`_solve_point` with a start point from
    :meth:`start_point`.

    Built directly (``QPProjector()``), a projector has no bisection stage in
    its fallback chain unless ``fallback=`` is given;
    :func:`~cisopt.projection.make_projector` composes it.
    """

    #: Start where the segment to the origin crosses the DNN2 boundary.
    seed_on_segment: bool = True
    #: Local-minimum handling: also solve from the :attr:`fallback`
    #: projector's answer (the bisection) and return the nearest admissible
    #: of the candidates (the two local solutions and that answer itself).
    multistart: bool = False

    def _set_multistart(self, multistart: bool) -> None:
        """Enable the second start; it needs the composed fallback (refused without one)."""
        if multistart and self.fallback is None:
            raise InvalidParameterError(
                f"{self.name}: multistart=True needs a fallback projector to seed the second "
                "start; build it with make_projector (which composes the bisection) or pass "
                "fallback=")
        self.multistart = bool(multistart)

    def start_point(self, i_u: np.ndarray, bk: Bounds) -> tuple[np.ndarray, int]:
        """Start point ``(x0, evaluations)`` for one tentative point.

        ``i_u`` is clipped into the box and the current disc, then moved to
        where the segment towards the admissible origin crosses the DNN2
        boundary: far from the boundary the logit saturates and its local
        model is useless; on the boundary it is accurate.
        """
        x = bk.clip(i_u)
        evals = 1
        if self.seed_on_segment and self.margin(bk.vd, x[None])[0] < 0:
            seed, e, found = self.bisect_to_feasible(bk.vd, x, None, bk)
            evals += e
            if found:
                x = seed
        return x, evals

    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        n = i_u.shape[0]
        out = i_u.copy()
        ok = np.ones(n, dtype=bool)
        evals = np.ones(n, dtype=int)
        iters = np.zeros(n, dtype=int)
        reason = [""] * n
        raw_ok = b.contains(i_u) & (self.margin(b.vd, i_u) >= 0.0)
        for k in np.flatnonzero(~raw_ok):
            bk = b[k]
            try:
                x0, e0 = self.start_point(i_u[k], bk)
                sol = self._solve_point(i_u[k], x0, bk)
            except Exception as exc:  # the solver raised: this point falls back, with why
                ok[k], reason[k] = False, f"{self.name}: {type(exc).__name__}: {exc}"
                continue
            out[k], ok[k] = sol.i, sol.ok
            evals[k] += e0 + sol.evals
            iters[k] = sol.iterations
            reason[k] = sol.reason
            if self.multistart:
                out[k], ok[k], e, it = self._multistart(i_u[k], bk, sol)
                evals[k] += e
                iters[k] += it
                if ok[k]:
                    reason[k] = ""
        return HookResult(out, ok, evals, iters, reason)

    def _multistart(self, i_u: np.ndarray, bk: Bounds,
                    first: PointSolution) -> tuple[np.ndarray, bool, int, int]:
        """Second start from the fallback's answer; the nearest admissible candidate wins."""
        if self.fallback is None:
            raise InvalidParameterError(
                f"{self.name}: multistart needs a fallback projector to seed the second start "
                "(make_projector composes the bisection)")
        seed = self.fallback._project(i_u[None], bk)
        evals, iters = int(seed.evals[0]), 0
        cands = [first.i] if first.ok else []
        if seed.ok[0]:
            x_b = seed.i[0]
            cands.append(x_b)
            sol = self._solve_point(i_u, x_b, bk)
            evals += sol.evals
            iters += sol.iterations
            if sol.ok:
                cands.append(sol.i)
        if not cands:
            return first.i, False, evals, iters
        c = np.asarray(cands)
        ev = np.zeros(len(c), dtype=int)
        adm = self._in_target(c, bk[np.zeros(len(c), dtype=int)], ev)
        evals += int(ev.sum())
        if not adm.any():
            return first.i, first.ok, evals, iters
        d = np.where(adm, np.hypot(*(c - i_u).T), np.inf)
        return c[int(np.argmin(d))], True, evals, iters

    @abstractmethod
    def _solve_point(self, i_u: np.ndarray, x0: np.ndarray, bk: Bounds) -> PointSolution:
        """Project one tentative point ``i_u`` (2,) starting from ``x0``."""


def _batch_values(name: str, value: object, n: int, lo: float, hi: float,
                  unit: str, *, strict_lo: bool = False) -> np.ndarray:
    """Broadcast a scalar or ``(n,)`` input; raise naming ``name`` and ``[lo, hi]``."""
    try:
        v = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    except ValueError:
        raise InvalidOperatingPointError(
            f"{name} must be a scalar or have shape ({n},); got shape {np.shape(value)}"
        ) from None
    bad = ~np.isfinite(v) | ((v <= lo) if strict_lo else (v < lo)) | (v > hi)
    if bad.any():
        r = int(np.argmax(bad))
        rng = f"> {lo:g}{unit}" if hi == np.inf else f"in [{lo:g}, {hi:g}]{unit}"
        raise InvalidOperatingPointError(
            f"{name} must be a finite float {rng} (row {r}); got {float(v[r])!r}"
        )
    return v


def _polar_lattice(i_max: float, rings: int = 20, per_ring: int = 48) -> np.ndarray:
    pts = [np.zeros((1, 2))]
    for r in np.linspace(i_max / rings, i_max, rings):
        ang = np.linspace(0, 2 * np.pi, per_ring, endpoint=False)
        pts.append(r * np.column_stack([np.cos(ang), np.sin(ang)]))
    return np.concatenate(pts)
