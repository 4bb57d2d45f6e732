"""The safety filter: any registered projector wrapped around the environment.

:class:`SafetyFilter` maps the agent's tentative action to (P, Q), projects
it at the *measured* vd and SOC with the chosen projector, executes the
projected action and puts the projection result into ``info["projection"]``,
so that training and `compare` read the same fields. ``info["action_raw"]``
and ``info["action_applied"]`` hold the normalized tentative and executed
actions (a replay buffer that must store the executed action reads the
latter).

When the measured vd lies outside ``[v_min, v_max]`` the admissible set is
empty by definition (paper eq. 10): the projector reports status
``INFEASIBLE`` and zero power, which the filter executes - it never forwards
an unchecked action.

**What the filter knows.** Only a converter controller's knowledge: the
environment's :class:`~cisopt.envs.interface.ConverterPort` (the
:class:`~cisopt.envs.interface.Measurement` before the action and the
power <-> action conversion) and the *nominal* parameters — the system the
projector's region was trained for (``projector.region.params``), from
which it takes its estimate of the grid (:func:`cisopt.model.grid_thevenin`).
It never reads the environment's hidden state.

**What it believes about the grid** (``grid=``, a
:class:`~cisopt.envs.belief.GridBelief`; default ``nominal``): the grids its
voltage guard must be safe for, and, for a grid-adaptive filter, the region
the projector uses at this step. ``range`` checks every corner of a grid
box (the robust filter), ``estimate`` its own online estimate with its
confidence interval (the adaptive filter), ``informed`` the true grid (a
yardstick given the hidden truth, named so). The guard below runs through
*each* believed grid and must pass for all.

**Voltage guard** (``voltage_guard=True``, default). The paper's A_op bounds
the *measured* vd, but on this weak grid the action itself moves vd through
``Lg`` - far enough to leave ``[v_min, v_max]`` or to collapse the PCC voltage.
The guard predicts the post-action vd from the nominal grid's Thevenin
estimate - ``Z`` (``j w0 Lg`` on the paper's grid, the grid impedance the
impedance scan measures; complex with ``Rg`` or the LCL filter) and
``Vg = |v - Z i|`` from the measured vd and the present injection - and,
if the projected action would leave the voltage range, collapse, exceed the
current limit at the new vd, fail the projector's own stability check at
the new operating point (:meth:`~cisopt.projection.Projector.stability_margin`:
DNN2 for the learned filters, the eigenvalues for the oracle, the certified
cells for the certified filters (depth in A); with
``limits`` the guard enforces the operating limits alone), or sit so close
to the nose of the PV curve that a grid-voltage sag of ``vg_margin`` (8 %)
before the next step would collapse it, or leave the voltage range if the
grid voltage drifts by ``vg_drift`` (3 %) before the next measurement (a
measured vd out of range forces zero power), scales it towards zero power
by bisection on the scale (zero power itself checked). The outcome of every
step is a :class:`FilterOutcome` in ``info["projection"]``: the final
status, the projector's own status (before the guard), the guard's scale,
the projector's and the whole filter's wall time. The guard checks each
candidate as the environment will execute it, after the float32 round trip
of the normalized action, so that a point projected onto
the boundary cannot slip outside ``S_tau`` by rounding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from cisopt.envs.belief import GridBelief, NominalBelief
from cisopt.envs.interface import ConverterPort, Measurement
from cisopt.errors import InvalidParameterError
from cisopt.model import Thevenin, VSCParams, grid_thevenin, operating_point
from cisopt.projection import Projector, Status, make_projector

__all__ = ["SafetyFilter", "FilterOutcome", "make_filter", "FILTER_KNOWLEDGE"]


@dataclass(frozen=True)
class FilterOutcome:
    """What the safety filter did with one action (``info["projection"]``).

    Attributes:
        status: Final :class:`~cisopt.projection.Status` of the executed action
            (after the voltage guard).
        projector_status: The projector's own status, before the guard.
        raw: Tentative (P, Q) of the agent (W, var).
        executed: (P, Q) the filter passed on (W, var), before the
            environment's own SOC limiting.
        distance: ``||(executed - raw) / vd||`` (A) at the measured vd.
        evals: Model evaluations of the projector (DNN2, or eigen-solves).
        iterations: Projector iterations.
        projector_time: Wall time of the projector call (s).
        filter_time: Wall time of projector and guard (s). The two wall times
            are left out of equality (``==``), so that two runs of one seed
            compare equal (gymnasium's determinism check sees ``info``).
        guard_scale: Scale the voltage guard applied (1: none; 0: zero power,
            also when the measured vd was out of range).
        reason: Why a fallback or infeasibility happened ('' otherwise).
        method: Name of the projector.
        measurement: What the filter measured before acting.
        grid: What the filter's grid belief held at this step (e.g. its
            estimate ``lg_estimate`` and interval ``lg_low``, ``lg_high``, H).
    """

    status: Status
    projector_status: Status
    raw: tuple[float, float]
    executed: tuple[float, float]
    distance: float
    evals: int
    iterations: int
    projector_time: float = field(compare=False)
    filter_time: float = field(compare=False)
    guard_scale: float
    reason: str
    method: str
    measurement: Measurement
    grid: dict[str, float] = field(default_factory=dict)

    @property
    def status_name(self) -> str:
        """``status`` in lower case (``"unchanged"``, ``"projected"``, ...)."""
        return self.status.name.lower()

    @property
    def moved_by_projector(self) -> bool:
        """The projector itself changed the action."""
        return self.projector_status is not Status.UNCHANGED

    @property
    def scaled_by_guard(self) -> bool:
        """The voltage guard scaled the action (or zero power was forced)."""
        return self.guard_scale < 1.0

    @property
    def fallback(self) -> bool:
        """A fallback or zero power (infeasible) was executed."""
        return self.status in (Status.FALLBACK, Status.INFEASIBLE)


class SafetyFilter(gym.Wrapper):
    """Project every action before the environment executes it.

    Args:
        env: An :class:`~cisopt.envs.ess_frequency.ESSFrequencyEnv` (or a
            wrapper of one); its unwrapped environment must provide the
            :class:`~cisopt.envs.interface.ConverterPort` contract.
        projector: A :class:`~cisopt.projection.Projector` (its limits must be the
            environment's: one battery model) or a registered name (built on
            the environment's limits and on its ``region``, the nominal
            system's learned region, when it has one).
        voltage_guard: Check the post-action operating point (module doc).
        vg_margin: Grid-voltage sag the post-action point must survive.
        vg_drift: Grid-voltage drift (relative) over which the post-action
            vd must stay within ``[v_min, v_max]``, so that the next measured
            vd is still in range.
        logit_margin: Margin beyond the projector's stability check that the
            guard demands at the predicted post-action point (in the units of
            :meth:`~cisopt.projection.Projector.stability_margin`: logit for
            DNN2 filters, 1/s for the oracle, A for the certified filters).
        nominal: Nominal system parameters the guard's grid estimate comes
            from (default: those the projector's region was trained for).
        grid: The filter's :class:`~cisopt.envs.belief.GridBelief` (default:
            the nominal grid).
        **options: Options for :func:`~cisopt.projection.make_projector`.

    Example:
        >>> from cisopt.envs.ess_frequency import ESSFrequencyEnv
        >>> env = SafetyFilter(ESSFrequencyEnv(), "bisection")
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample())
        >>> info["projection"].method
        'bisection'
    """

    def __init__(self, env: gym.Env, projector: Projector | str, *,
                 voltage_guard: bool = True, vg_margin: float = 0.08, vg_drift: float = 0.03,
                 logit_margin: float = 1e-4, nominal: VSCParams | None = None,
                 grid: GridBelief | None = None, **options: Any) -> None:
        super().__init__(env)
        port = env.unwrapped
        if not isinstance(port, ConverterPort):
            raise InvalidParameterError(
                f"SafetyFilter needs an environment with the ConverterPort contract "
                f"(measure, action_to_power, power_to_action, as_executed, limits); got "
                f"{type(port).__name__}")
        self._port: ConverterPort = port
        self.vg_drift = float(vg_drift)
        self.logit_margin = float(logit_margin)
        self.voltage_guard = bool(voltage_guard)
        self.vg_margin = float(vg_margin)
        if isinstance(projector, str):
            # the filter's knowledge: the converter's limits and battery, and the nominal
            # region the environment was built with (its trained system), if it has one
            options.setdefault("region", getattr(port, "region", None))
            options.setdefault("limits", port.limits)
            projector = make_projector(projector, **options)
        elif projector.limits != port.limits:
            # one battery model: the projector's SOC bound must use the converter's own
            raise InvalidParameterError(
                f"the projector's limits {projector.limits} differ from the environment's "
                f"{port.limits}; build the projector with limits=env.limits (or pass its name)")
        self.projector = projector
        nominal = nominal if nominal is not None else projector.region.params
        #: The nominal system's Thevenin equivalent (what the ``nominal`` belief assumes).
        self.nominal_network: Thevenin = grid_thevenin(nominal)
        if grid is not None and not isinstance(grid, GridBelief):
            raise InvalidParameterError(f"grid must be a GridBelief; got {type(grid).__name__}")
        #: The filter's belief about the grid.
        self.grid: GridBelief = grid if grid is not None else NominalBelief(nominal)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the environment, and the projector's state if it keeps any (``reset()``)."""
        reset = getattr(self.projector, "reset", None)
        if callable(reset):
            reset()
        self.grid.reset()
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        """Project ``action`` at the measured vd and SOC, then execute it."""
        port = self._port
        P, Q = port.action_to_power(action)
        m = port.measure()
        t0 = time.perf_counter()
        self.grid.update(m)
        region = self.grid.region()
        if region is not None:
            self.projector.use_region(region)
        res = self.projector.project([(P, Q)], m.vd, soc=m.soc)
        executed = (float(res.action[0, 0]), float(res.action[0, 1]))
        proj_status = Status(int(res.status[0]))
        status, distance, scale = proj_status, float(res.distance[0]), 1.0
        if proj_status is Status.INFEASIBLE:
            scale = 0.0  # zero power is forced: the guard has nothing to scale
        elif self.voltage_guard:
            scale = self._guard(m, executed)
            if scale < 1.0:
                executed = (executed[0] * scale, executed[1] * scale)
                status = Status.PROJECTED if scale > 0 else Status.FALLBACK
                distance = float(np.hypot(P - executed[0], Q - executed[1]) / m.vd)
        outcome = FilterOutcome(
            status=status, projector_status=proj_status, raw=(P, Q), executed=executed,
            distance=distance, evals=int(res.evals[0]), iterations=int(res.iterations[0]),
            projector_time=res.wall_time, filter_time=time.perf_counter() - t0,
            guard_scale=scale, reason=res.reason[0], method=self.projector.name,
            measurement=m, grid=self.grid.info())
        applied = port.power_to_action(*executed)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["projection"] = outcome
        info["action_raw"] = np.asarray(action, dtype=np.float32)
        info["action_applied"] = applied
        return obs, reward, terminated, truncated, info

    def _post_action_ok(self, net: Thevenin, vg: float, P: float, Q: float) -> bool:
        lim = self.projector.limits
        vd = net.pcc_voltage(vg, P, Q)
        if vd is None or not (lim.v_min <= vd <= lim.v_max):
            return False
        op = operating_point(vd, P, Q)
        v, i = op[:1], op[None, 1:]
        # A_op at the new vd (the current limit binds; the box holds by construction), exact
        if not self.projector.bounds(v, None).contains(i, tol=0.0)[0]:
            return False
        if not self.projector.guarantee.enforces_stability:
            return True  # `limits` / `none`: operating limits only, no stability
        # the projector's own stability check (DNN2, or the eigenvalues for the oracle);
        # a small margin absorbs the round-off of the Thevenin estimate
        return bool(self.projector.stability_margin(v, i)[0] >= self.logit_margin)

    def _guard(self, m: Measurement, executed: tuple[float, float]) -> float:
        """Largest scale in [0, 1] (by bisection) keeping the post-action point admissible.

        Admissible through every grid of the belief: for each, the Thevenin
        source implied by the measurement, ``vg' = |vd - Z (P + j Q) / vd|``,
        then the post-action point through that grid; and, through every
        contingency grid of the belief (a trip before the next measurement), a
        PCC voltage at all (no collapse) with the smallest of those sources
        sagged by ``vg_margin``.
        """
        nets = [(net, net.source_from_measurement(m.vd, m.p, m.q))
                for net in self.grid.networks()]
        # grids that may appear before the next measurement (a trip): the source stays what
        # the present grid implies (its most pessimistic value over the believed grids),
        # sagged by vg_margin, and the PCC voltage must still exist there
        vg_spare = min(vg for _, vg in nets) * (1.0 - self.vg_margin)
        spares = [(net, vg_spare) for net in self.grid.contingencies()]
        P, Q = executed
        lim = self.projector.limits

        def ok(p: float, q: float) -> bool:
            # checked as executed: after the float32 round trip of the action
            p, q = self._port.as_executed(p, q)
            for net, vg in spares:
                if net.pcc_voltage(vg, p, q) is None:
                    return False
            for net, vg in nets:
                # still solvable if the grid voltage sags by vg_margin (closed form, cheap)
                if net.pcc_voltage(vg * (1.0 - self.vg_margin), p, q) is None:
                    return False
                # the next measurement stays in range if the grid voltage drifts by vg_drift
                hi = net.pcc_voltage(vg * (1.0 + self.vg_drift), p, q)
                lo = net.pcc_voltage(vg * (1.0 - self.vg_drift), p, q)
                if hi is None or hi > lim.v_max or lo is None or lo < lim.v_min:
                    return False
            # admissible now through every grid: voltage range, current limit, stability
            return all(self._post_action_ok(net, vg, p, q) for net, vg in nets)

        if ok(P, Q):
            return 1.0
        lo, hi = 0.0, 1.0
        if not ok(0.0, 0.0):
            return 0.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            if ok(mid * P, mid * Q):
                lo = mid
            else:
                hi = mid
        return lo


#: What a filter knows about the grid, by name: ``(shipped region kind, grid belief)``.
#: ``informed`` is the yardstick given the true grid (hidden truth).
FILTER_KNOWLEDGE: dict[str, tuple[str, str]] = {
    "nominal": ("nominal", "nominal"),
    "margin": ("margin", "nominal"),
    "robust": ("robust", "range"),
    "adaptive": ("adaptive", "estimate"),
    "informed": ("adaptive", "informed"),
}


def make_filter(env: gym.Env, projector: str = "bisection", *, knowledge: str = "nominal",
                region: Any = None, **options: Any) -> SafetyFilter:
    """A :class:`SafetyFilter` with the knowledge of the grid named ``knowledge``.

    ====================  =================================  =========================
    ``knowledge``         region                             grid belief
    ====================  =================================  =========================
    ``nominal``           the environment's (nominal) region  the nominal grid
    ``margin``            ``region_margin.npz`` (stable with  the nominal grid
                          a decay-rate margin)
    ``robust``            ``region_robust.npz`` (stable for   every grid of its range
                          every grid of the range)           (:class:`RangeBelief`)
    ``adaptive``          ``region_adaptive.npz`` (Lg input)  its own estimate
                                                             (:class:`EstimatedBelief`)
    ``informed``          ``region_adaptive.npz``             the TRUE grid (hidden
                                                             truth: a yardstick)
    ====================  =================================  =========================

    ``region`` replaces the shipped file of that kind (a
    :class:`~cisopt.region.StabilityRegion`, a
    :class:`~cisopt.region.GridAdaptiveRegion` for ``adaptive`` / ``informed``,
    or a path). Options go to :class:`SafetyFilter` / the projector.
    """
    from cisopt.envs.belief import EstimatedBelief, InformedBelief, RangeBelief
    from cisopt.model import GridSet
    from cisopt.region import (
        GridAdaptiveRegion,
        StabilityRegion,
        default_region_path,
        load_region,
    )

    if knowledge not in FILTER_KNOWLEDGE:
        from cisopt.errors import did_you_mean

        raise InvalidParameterError(
            f"knowledge must be one of {', '.join(FILTER_KNOWLEDGE)}; got {knowledge!r}"
            + did_you_mean(str(knowledge), list(FILTER_KNOWLEDGE)))
    port = env.unwrapped
    kind, belief = FILTER_KNOWLEDGE[knowledge]
    if region is None:
        own = getattr(port, "region", None)
        # the shipped region of that kind for the nominal system (refused by name where
        # none is shipped: the margin, robust and adaptive ones exist for the paper's only)
        region = own if kind == "nominal" else load_region(default_region_path(
            own.params if own is not None else None, kind=kind))
    elif not isinstance(region, (StabilityRegion, GridAdaptiveRegion)):
        region = load_region(region)
    nominal = options.pop("nominal", None)
    if isinstance(region, GridAdaptiveRegion):
        adaptive = region
        nominal = nominal or adaptive.params
        if belief == "estimate":
            grid = EstimatedBelief(nominal, adaptive)
        elif belief == "informed":
            grid = InformedBelief(nominal, adaptive, lambda: port.grid)
        else:
            raise InvalidParameterError(f"knowledge {knowledge!r} takes a StabilityRegion, "
                                        "not a grid-adaptive one")
        region = grid.region()
    else:
        if belief in ("estimate", "informed"):
            raise InvalidParameterError(
                f"knowledge {knowledge!r} needs a grid-adaptive region (trained with "
                f"`cisopt train-region --grid adaptive`); got a {type(region).__name__}")
        nominal = nominal or region.params
        grid = None
        if belief == "range":
            gt = region.metadata.get("ground_truth", {}).get("grids")
            grids = GridSet.from_dict(gt) if isinstance(gt, dict) and "lg_min" in gt \
                else GridSet()
            grid = RangeBelief(nominal, grids)
    return SafetyFilter(env, projector, region=region, nominal=nominal, grid=grid, **options)
