r"""`cisopt/ESSFrequency-v0`: an ESS converter supporting grid frequency (paper Sec. II-III).

Each decision step ``t`` is one load-disturbance scenario ``dP_t``; within it
the short-term frequency response is simulated by the discretized swing
equation with damping (paper eq. 2), sub-stepped ``n_sub`` times:

.. math::

    \Delta f_{k+1} = \Delta f_k + \frac{\delta t}{2H}
        \big(\Delta P_t + P_{ESS}(t) - D\,\Delta f_k\big)
    \qquad (\text{per unit of } S_{base} \text{ and } f_0)

*Sign.* ``dP_t`` is the net generation surplus without the ESS (a load step
is negative) and ``P_ESS > 0`` is discharge into the grid, so discharging
raises the frequency. The paper writes ``dP_t - P_ESS`` (its eq. 2), which is
the same physics with ``P_ESS`` counted as absorbed power; cisopt keeps the
paper's sign of ``P_ESS`` everywhere else (``P = P_dis - P_ch``, eqs. 3-7).

*ESS* (eqs. 3-10): ``P = P_dis - P_ch`` with ``P_dis = max(P, 0)``,
``P_ch = max(-P, 0)``; ``SOC_{t+1} = SOC_t + (eta_c P_ch - P_dis / eta_d) dt / E``.
The battery cannot leave ``[SOC_min, SOC_max]``: power beyond what the SOC
allows is not delivered (and flagged). The battery and the decision
interval ``dt`` are one model, :class:`cisopt.model.OperatingLimits`
(the projectors' SOC bound uses the same).

*PCC voltage.* The grid source amplitude ``Vg(t)`` follows an exogenous,
seeded profile; the PCC voltage then follows from the converter's own
injection through the network's Thevenin equivalent
(:func:`cisopt.model.solve_pcc_voltage`; for the paper's grid
``(vd^2 + X Q)^2 + (X P)^2 = Vg^2 vd^2``, ``X = w0 Lg``, the high-voltage
root). The *measured* vd that the agent and the filter see at step t is the
circuit's answer with the previous action; the operating point that
actually occurs after the action is computed again from the circuit with
the executed action. No real root means voltage collapse: the episode
terminates.

*Grid scenarios.* The true grid (``Lg``, ``Rg``) behind the PCC may change
while the converter's own knowledge (the nominal ``vsc``, its stability
region, its measurements) stays nominal: ``scenario=`` names a
:class:`~cisopt.envs.scenarios.GridScenario` (``nominal``, the default and a
fixed grid; ``uncertain-grid``; ``line-trip``; ``drift``; or a plug-in of
:data:`~cisopt.envs.scenarios.SCENARIOS`) drawing the grid of each decision
step from ``grid_set`` (:data:`~cisopt.model.DEFAULT_GRID_SET`, 12-32 mH,
0-0.5 Ohm). Step t's post-action vd, its eigenvalue truth and the source
amplitude ``Vg(t)`` (through the Thevenin ratio ``k`` of that grid) use the
true grid of step t; the vd measured for step t+1 uses the grid of step t+1,
so a line trip between two steps shows in the next measurement, as on a
real converter.

Action (``Box(-1, 1, (2,))``; with ``p_only=True`` ``(1,)`` and Q = 0):

=====  ==============================  ======================
index  meaning                         scaling
=====  ==============================  ======================
0      active power P_ESS (W)          ``a0 * Pmax``
1      reactive power Q_ESS (var)      ``a1 * Qmax``
=====  ==============================  ======================

Observation (``Box(-10, 10, (6,))``, float32; paper eq. 14):

=====  ======================================  ===========================
index  quantity                                scaling
=====  ======================================  ===========================
0      SOC                                     ``2 SOC - 1``
1      disturbance dP_t (W)                    ``/ dp_scale``
2      frequency deviation df_t (Hz)           ``/ 1 Hz``
3      measured vd (V)                         ``(vd - 150 V) / 50 V``
                                               (:func:`vd_from_obs` inverts it)
4      Q_ESS of the last step (var)            ``/ Qmax``
5      estimated margin m_hat(o_t)             ``tanh((logit - logit tau) / 5)``
=====  ======================================  ===========================

Reward: ``-|df(t+1)|`` in Hz (paper eq. 17), minus ``collapse_penalty`` on
the step that collapses the PCC voltage.

Episode end: ``truncated`` after ``episode_steps`` (50, as the paper's
evaluation); ``terminated`` on voltage collapse.

``info`` holds the executed action (W, var), the operating point before
(measured vd, commanded currents) and after (the circuit's vd and the
currents that P and Q then need), the DNN2 margin and the eigenvalue
ground truth of the actual operating point, the true grid ``(Lg, Rg)`` of
the executed step, the within-step peak |df|, the SOC, and a flag for each
violated constraint.

All randomness (disturbances, grid-voltage profile, initial SOC, and last
the true grid) comes from ``reset(seed=...)`` through ``self.np_random``;
the grid is drawn after everything else, so one seed gives the same
disturbances, grid-voltage profile and initial SOC in every grid scenario.

*What may be read.* A controller or filter uses the observation, the
:class:`~cisopt.envs.interface.Measurement` of :meth:`ESSFrequencyEnv.measure`
and the power conversion (:class:`~cisopt.envs.interface.ConverterPort`).
The episode's hidden truth — :meth:`ESSFrequencyEnv.scenario` (the
disturbances, grid voltage and true grid ahead), :attr:`ESSFrequencyEnv.network`
(the present true grid's Thevenin equivalent) and :attr:`ESSFrequencyEnv.grid`
(the present true ``(Lg, Rg)``) — is public only for the clairvoyant MPC
bound, the *informed* yardstick filter and tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cisopt.envs.interface import Measurement
from cisopt.envs.scenarios import SCENARIOS, GridScenario, make_scenario
from cisopt.errors import InvalidOperatingPointError, InvalidParameterError, did_you_mean
from cisopt.model import (
    DEFAULT_GRID_SET,
    GridFollowingVSC,
    GridSet,
    OperatingLimits,
    Thevenin,
    VSCParams,
    eigen_stability,
    grid_thevenin,
    operating_point,
)
from cisopt.region import StabilityRegion, load_default_region

__all__ = [
    "FrequencyParams", "ESSFrequencyEnv", "Scenario", "VD_OBS_OFFSET", "VD_OBS_SCALE",
    "vd_from_obs",
]

#: Observation index 3 is ``(vd - VD_OBS_OFFSET) / VD_OBS_SCALE`` (V).
VD_OBS_OFFSET = 150.0
VD_OBS_SCALE = 50.0


def vd_from_obs(obs: Any, index: int = 3) -> Any:
    """The measured vd (V) held in an observation (numpy array or torch tensor).

    The one inverse of the observation's vd scaling (row ``index`` of the
    last axis).
    """
    return VD_OBS_OFFSET + VD_OBS_SCALE * obs[..., index]


@dataclass(frozen=True)
class FrequencyParams:
    """Frequency dynamics, disturbances and grid-voltage profile.

    Attributes:
        s_base: System base power (W).
        f0: Nominal frequency (Hz).
        H: Inertia constant (s).
        D: Damping (per unit power per unit frequency).
        n_sub: Sub-steps of the swing equation within a decision interval
            (the interval itself is the battery's ``OperatingLimits.dt``).
        episode_steps: Decision steps per episode.
        step_prob: Probability that a new load step starts at a decision step.
        step_max: Largest load-step magnitude (W).
        renewable_sigma: Std of the renewable fluctuation (W).
        renewable_rho: AR(1) coefficient of the renewable fluctuation.
        vg_nominal: Grid source amplitude without variation (V, peak phase).
        vg_swing: Relative amplitude of the slow grid-voltage variation.
        vg_period_steps: Period of that variation (decision steps).
        vg_noise: Relative std of the step-to-step voltage noise.
        soc_init: Range of the initial SOC.
        dp_scale: Observation scale of dP (W).
        collapse_penalty: Extra negative reward (Hz) when the PCC voltage
            collapses; without it ending the episode early would *raise*
            the return, since every step's reward is <= 0.

    The defaults are calibrated so that with no ESS the maximum |df| over
    the standard 50-step evaluation episode is about 0.73 Hz (the paper's
    base case, 0.7338 Hz); ``cisopt compare --controllers no-ess`` prints it
    (0.7311 Hz on the 20 evaluation episodes).
    """

    s_base: float = 60e3
    f0: float = 50.0
    H: float = 2.5
    D: float = 5.0
    n_sub: int = 100
    episode_steps: int = 50
    step_prob: float = 0.3
    step_max: float = 4600.0
    renewable_sigma: float = 550.0
    renewable_rho: float = 0.8
    vg_nominal: float = 155.6
    vg_swing: float = 0.12
    vg_period_steps: float = 40.0
    vg_noise: float = 0.01
    soc_init: tuple[float, float] = (0.4, 0.6)
    dp_scale: float = 5000.0
    collapse_penalty: float = 10.0

    def step_gains(self, dt: float) -> tuple[float, float]:
        """``(a, b)`` of one decision interval of the sub-stepped swing equation (eq. 2).

        ``df_{t+1} = a df_t + b (dP_t + P_t) / S_base`` with ``h = dt / n_sub``,
        ``a = (1 - h D / (2H))^n_sub`` and ``b = (1 - a) / D``: the closed form
        of :meth:`ESSFrequencyEnv.step`'s ``n_sub`` Euler sub-steps (per unit).
        """
        h = dt / self.n_sub
        a = (1.0 - h * self.D / (2.0 * self.H)) ** self.n_sub
        return a, (1.0 - a) / self.D

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "soc_init":
                lo, hi = v
                if not 0.0 <= lo <= hi <= 1.0:
                    raise InvalidParameterError(f"soc_init must be [lo, hi] within [0, 1]; got {v}")
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidParameterError(f"{f.name} must be a finite number >= 0; got {v!r}")
        for name in ("s_base", "f0", "H", "D", "n_sub", "episode_steps", "vg_nominal"):
            if getattr(self, name) <= 0:
                raise InvalidParameterError(f"{name} must be > 0; got {getattr(self, name)!r}")


@dataclass(frozen=True)
class Scenario:
    """The episode's exogenous truth, drawn at ``reset``: hidden from causal controllers.

    Attributes:
        dp: Net generation surplus without the ESS per decision step (W),
            ``episode_steps + 1`` values.
        vg: Thevenin source amplitude behind the network per decision step (V).
        soc0: Initial state of charge.
        lg: True grid inductance per decision step (H).
        rg: True grid resistance per decision step (Ohm).
    """

    dp: np.ndarray
    vg: np.ndarray
    soc0: float
    lg: np.ndarray
    rg: np.ndarray


class ESSFrequencyEnv(gym.Env[np.ndarray, np.ndarray]):
    """ESS frequency support with converter-grid interaction stability (see module doc).

    *What may be read.* A causal controller or filter reads the observation,
    :meth:`measure` and the power conversion. The true grid —
    :attr:`grid`, :attr:`network`, ``scenario().lg / .rg`` and
    ``info["grid"]`` — is hidden truth, public only for the clairvoyant MPC,
    the *informed* yardstick filter and tests.

    Args:
        params: Frequency and disturbance parameters.
        vsc: The nominal converter and grid parameters: what the converter
            knows, and the true system too except for the grid (``Lg``,
            ``Rg``), which ``scenario`` sets.
        limits: Operating limits and battery (Pmax, Qmax, imax, SOC, vd range, dt).
        region: The learned stability region for the observed margin.
        p_only: Act on P only (Q = 0).
        scenario: How the true grid moves: a name of
            :data:`~cisopt.envs.scenarios.SCENARIOS` (``"nominal"``: the
            nominal grid of ``vsc`` every step, today's fixed grid) or a
            :class:`~cisopt.envs.scenarios.GridScenario` instance.
        grid_set: The box of grids the scenario draws from (default
            :data:`~cisopt.model.DEFAULT_GRID_SET`); it need not contain the
            nominal grid.

    Example:
        >>> env = ESSFrequencyEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((6,), (2,))
        >>> env = ESSFrequencyEnv(scenario="line-trip")
        >>> _ = env.reset(seed=0)
        >>> lg = env.scenario().lg
        >>> int((lg[1:] != lg[:-1]).sum())  # one trip: the grid weakens once
        1
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        params: FrequencyParams | None = None,
        vsc: VSCParams | None = None,
        limits: OperatingLimits | None = None,
        region: StabilityRegion | None = None,
        p_only: bool = False,
        scenario: str | GridScenario = "nominal",
        grid_set: GridSet | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__()
        if overrides:
            names = [f.name for f in fields(FrequencyParams)]
            for k in overrides:
                if k == "dt":
                    raise InvalidParameterError(
                        "dt is the battery's decision interval, one parameter for the "
                        "environment and the projectors: pass limits=OperatingLimits(dt=...)")
                if k not in names:
                    raise InvalidParameterError(
                        f"unknown environment parameter {k!r}{did_you_mean(k, names)}"
                    )
            params = FrequencyParams(**{**(params or FrequencyParams()).__dict__, **overrides})
        self.params = params or FrequencyParams()
        self.vsc = vsc or VSCParams()
        self.limits = limits or OperatingLimits()
        self.region = region or load_default_region(self.vsc)
        self.p_only = bool(p_only)
        if isinstance(scenario, str):
            self._grid_scenario = make_scenario(scenario)
        elif isinstance(scenario, GridScenario):
            self._grid_scenario = scenario
        else:
            raise InvalidParameterError(
                "scenario must be a grid scenario name (one of "
                f"{', '.join(SCENARIOS)}) or a GridScenario instance; got {scenario!r}")
        if grid_set is None:
            grid_set = DEFAULT_GRID_SET
        if not isinstance(grid_set, GridSet):
            raise InvalidParameterError(
                f"grid_set must be a cisopt.model.GridSet (an Lg/Rg box); got {grid_set!r}")
        self.grid_set = grid_set
        # the nominal system's model and network seen from the PCC (reactance or Thevenin
        # impedance, source ratio); the true grid of each step comes from the scenario
        self._model = GridFollowingVSC(self.vsc)
        self._network = grid_thevenin(self.vsc)
        self._nominal_grid = (float(self.vsc.Lg), float(self.vsc.Rg))
        #: (Lg, Rg) -> (Thevenin, GridFollowingVSC) of the true systems of this episode
        self._grids: dict[tuple[float, float], tuple[Thevenin, GridFollowingVSC]] = {
            self._nominal_grid: (self._network, self._model)}
        self.action_space = spaces.Box(-1.0, 1.0, (1 if self.p_only else 2,), dtype=np.float32)
        self.observation_space = spaces.Box(-10.0, 10.0, (6,), dtype=np.float32)
        self._t = 0
        self._running = False

    # ------------------------------------------------ power <-> action
    def action_to_power(self, action: np.ndarray) -> tuple[float, float]:
        """Normalized action -> (P in W, Q in var), clipped to the action box.

        The action must be finite with the action space's shape; anything else
        raises :class:`~cisopt.errors.InvalidOperatingPointError` naming it.
        """
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise InvalidOperatingPointError(
                f"action must be a numeric array of shape {self.action_space.shape}; "
                f"got {action!r}") from None
        if a.shape != self.action_space.shape and a.size != self.action_space.shape[0]:
            raise InvalidOperatingPointError(
                f"action must have shape {self.action_space.shape} (normalized P"
                f"{'' if self.p_only else ', Q'} in [-1, 1]); got shape {a.shape}")
        a = a.ravel()
        if not np.all(np.isfinite(a)):
            raise InvalidOperatingPointError(f"action must be finite; got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        P = float(a[0]) * self.limits.p_max
        Q = 0.0 if self.p_only else float(a[1]) * self.limits.q_max
        return P, Q

    def power_to_action(self, P: float, Q: float) -> np.ndarray:
        """(P, Q) -> normalized action of this environment's action space."""
        a = [P / self.limits.p_max] if self.p_only else [P / self.limits.p_max,
                                                          Q / self.limits.q_max]
        return np.clip(np.asarray(a, dtype=np.float32), -1.0, 1.0)

    def as_executed(self, P: float, Q: float) -> tuple[float, float]:
        """(P, Q) as :meth:`step` executes it: after the float32 action's round trip.

        Equal to ``action_to_power(power_to_action(P, Q))`` (the safety
        filter's guard calls it about twenty times a step): the same float32
        rounding and clip on Python floats, without building arrays. A NaN
        takes the checked path, which refuses it.
        """
        lim = self.limits
        p = float(np.float32(P / lim.p_max))
        q = 0.0 if self.p_only else float(np.float32(Q / lim.q_max))
        if p != p or q != q:  # NaN
            return self.action_to_power(self.power_to_action(P, Q))
        return (min(max(p, -1.0), 1.0) * lim.p_max,
                0.0 if self.p_only else min(max(q, -1.0), 1.0) * lim.q_max)

    # ------------------------------------------------ what is measured
    def measure(self) -> Measurement:
        """The controller's measurement before its next action (:class:`Measurement`)."""
        self._require_running()
        return Measurement(vd=self._vd, p=self._p, q=self._q, soc=self._soc, step=self._t)

    def _require_running(self) -> None:
        """Gymnasium's order: ``reset`` before ``step``, and again after an episode ends."""
        if not self._running:
            raise gym.error.ResetNeeded(
                "call reset() before step(): " + ("the episode has ended (terminated or "
                                                   "truncated)" if self._t else
                                                   "the environment was never reset"))

    @property
    def measured_vd(self) -> float:
        """The vd the controller measures before choosing its action (V)."""
        return self._vd

    @property
    def last_injection(self) -> tuple[float, float]:
        """(P, Q) the converter injects while vd is measured (W, var)."""
        return self._p, self._q

    @property
    def soc(self) -> float:
        """State of charge."""
        return self._soc

    @property
    def disturbance(self) -> float:
        """The present step's disturbance dP_t (W), as observed (index 1 of the observation)."""
        return self._dp

    # ------------------------------------------------ hidden truth
    @property
    def network(self) -> Thevenin:
        """The present true network's Thevenin equivalent (hidden truth: not for causal filters).

        The grid of the step about to be executed (after the last step: of
        the last measurement); the nominal network before the first ``reset``.
        """
        return self._system(self._t)[0] if hasattr(self, "_lg_seq") else self._network

    @property
    def grid(self) -> tuple[float, float]:
        """The present true grid ``(Lg, Rg)`` (H, Ohm) of :attr:`network` (hidden truth)."""
        if not hasattr(self, "_lg_seq"):
            return self._nominal_grid
        return self._grid_at(self._t)

    @property
    def scenario_name(self) -> str:
        """Name of the grid scenario (``"nominal"``, ``"line-trip"``, ...)."""
        return self._grid_scenario.name

    @property
    def grid_scenario(self) -> GridScenario:
        """The grid scenario drawing the true grid at each ``reset``."""
        return self._grid_scenario

    def scenario(self) -> Scenario:
        """The whole episode's disturbances, grid voltage and true grid (hidden truth)."""
        if not hasattr(self, "_dp_seq"):
            raise gym.error.ResetNeeded("call reset() before scenario(): no episode drawn yet")
        n = len(self._dp_seq)
        return Scenario(dp=self._dp_seq.copy(), vg=np.array([self._vg(t) for t in range(n)]),
                        soc0=self._soc0, lg=self._lg_seq.copy(), rg=self._rg_seq.copy())

    # ------------------------------------------------ internals
    def _grid_at(self, t: int) -> tuple[float, float]:
        """The true ``(Lg, Rg)`` of decision step ``t``."""
        t = min(t, len(self._lg_seq) - 1)
        return float(self._lg_seq[t]), float(self._rg_seq[t])

    def _system(self, t: int) -> tuple[Thevenin, GridFollowingVSC]:
        """Thevenin equivalent and small-signal model of the true system of step ``t``."""
        key = self._grid_at(t)
        sys_ = self._grids.get(key)
        if sys_ is None:
            params = self.grid_set.params_for(self.vsc, *key)
            sys_ = self._grids[key] = (grid_thevenin(params), GridFollowingVSC(params))
        return sys_

    def _vg(self, t: int) -> float:
        """Amplitude of the source behind step ``t``'s true Thevenin impedance (V)."""
        p = self.params
        return self._system(t)[0].k * p.vg_nominal * (
            1.0 + p.vg_swing * math.sin(2 * math.pi * t / p.vg_period_steps + self._vg_phase)
            + self._vg_noise[min(t, len(self._vg_noise) - 1)]
        )

    def _margin(self, vd: float, P: float, Q: float, *, extrapolate: bool = False) -> float:
        return float(self.region.margin(operating_point(vd, P, Q)[None],
                                        extrapolate=extrapolate)[0])

    def _obs(self) -> np.ndarray:
        p = self.params
        return np.array(
            [
                2.0 * self._soc - 1.0,
                self._dp / p.dp_scale,
                self._df * p.f0,
                (self._vd - VD_OBS_OFFSET) / VD_OBS_SCALE,
                self._q / self.limits.q_max,
                # an observation feature, not a safety statement: the network's value
                # also where the measured vd lies outside the region's domain
                math.tanh(self._margin(self._vd, self._p, self._q, extrapolate=True) / 5.0),
            ],
            dtype=np.float32,
        ).clip(-10.0, 10.0)

    # ------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: draw the disturbances, the voltage profile, the SOC, then the grid."""
        super().reset(seed=seed)
        p = self.params
        rng = self.np_random
        n = p.episode_steps + 1
        steps = np.zeros(n)
        level = 0.0
        for k in range(n):
            if rng.random() < p.step_prob:
                level = float(rng.uniform(-p.step_max, p.step_max))
            steps[k] = level
        ren = np.zeros(n)
        for k in range(1, n):
            ren[k] = p.renewable_rho * ren[k - 1] + p.renewable_sigma * math.sqrt(
                1 - p.renewable_rho**2) * float(rng.standard_normal())
        self._dp_seq = steps + ren
        self._vg_phase = float(rng.uniform(0.0, 2 * math.pi))
        self._vg_noise = p.vg_noise * rng.standard_normal(n)
        self._soc = float(rng.uniform(*p.soc_init))
        self._soc0 = self._soc
        # the true grid last, so the draws above are the same in every scenario
        self._lg_seq, self._rg_seq = self._grid_scenario.draw(rng, n, self.vsc, self.grid_set)
        # keep the systems of this episode's grids (and the nominal one) only
        keys = set(zip(self._lg_seq.tolist(), self._rg_seq.tolist(), strict=True))
        self._grids = {k: v for k, v in self._grids.items()
                       if k in keys or k == self._nominal_grid}
        self._t = 0
        self._running = True
        self._df = 0.0
        self._p = 0.0
        self._q = 0.0
        self._dp = float(self._dp_seq[0])
        vd = self._system(0)[0].pcc_voltage(self._vg(0), 0.0, 0.0)
        if vd is None:  # only a non-positive source amplitude does this
            raise InvalidParameterError(
                f"no PCC voltage at zero injection: source amplitude {self._vg(0)!r} V")
        self._vd = float(vd)
        return self._obs(), {"dp": self._dp, "vd": self._vd, "soc": self._soc}

    def step(self, action: np.ndarray):
        """Execute one decision step (see the module doc for the order of events)."""
        self._require_running()
        p, lim = self.params, self.limits
        P_cmd, Q_cmd = self.action_to_power(action)
        vd_before = self._vd
        # --- the battery delivers only what the SOC allows over this interval
        p_ch_max, p_dis_max = lim.deliverable_power(self._soc)
        P = min(max(P_cmd, -p_ch_max), p_dis_max)
        soc_violation = P != P_cmd
        Q = Q_cmd
        # --- the operating point that actually occurs
        grid = self._grid_at(self._t)
        network, model = self._system(self._t)
        vg = self._vg(self._t)
        vd_after = network.pcc_voltage(vg, P, Q)
        collapse = vd_after is None
        if collapse:
            vd_after = float("nan")
            actual_op = np.array([np.nan, np.nan, np.nan])
            truly_stable, true_margin, margin_hat = False, float("-inf"), float("-inf")
        else:
            actual_op = operating_point(vd_after, P, Q)
            truth = eigen_stability(actual_op, model=model)
            truly_stable, true_margin = bool(truth.stable[0]), float(truth.margin[0])
            margin_hat = self._margin(vd_after, P, Q)
        # --- frequency within the step (eq. 2, sub-stepped)
        dp_pu = self._dp / p.s_base
        pe_pu = P / p.s_base
        h = lim.dt / p.n_sub
        df = self._df
        peak = abs(df)
        traj = np.empty(p.n_sub + 1)
        traj[0] = df
        for k in range(p.n_sub):
            df = df + h / (2.0 * p.H) * (dp_pu + pe_pu - p.D * df)
            traj[k + 1] = df
            peak = max(peak, abs(df))
        self._df = df
        # --- ESS state (eq. 7)
        p_dis, p_ch = max(P, 0.0), max(-P, 0.0)
        self._soc += lim.soc_change(p_dis, p_ch)
        self._soc = min(max(self._soc, lim.soc_min), lim.soc_max)
        self._p, self._q = P, Q
        self._t += 1
        reward = -abs(self._df) * p.f0
        i_cmd = math.hypot(P, Q) / vd_before
        i_act = math.hypot(P, Q) / vd_after if not collapse else float("inf")
        info = {
            "step": self._t,
            "dp": self._dp,
            "action_executed": np.array([P, Q]),
            "action_commanded": np.array([P_cmd, Q_cmd]),
            "op_before": operating_point(vd_before, P, Q),
            "op_after": actual_op,
            "vd_before": vd_before,
            "vd_after": vd_after,
            "vg": vg,
            "grid": grid,
            "margin_hat": margin_hat,
            "truly_stable": truly_stable,
            "true_margin": true_margin,
            "df": self._df * p.f0,
            "df_peak": peak * p.f0,
            "df_trajectory": traj * p.f0,
            "soc": self._soc,
            "p_dis": p_dis,
            "p_ch": p_ch,
            "violations": {
                "soc": soc_violation,
                "current_limit": i_act > lim.i_max + 1e-9,
                "current_limit_commanded": i_cmd > lim.i_max + 1e-9,
                "voltage": collapse or not (lim.v_min <= vd_after <= lim.v_max),
                "voltage_collapse": collapse,
                "unstable": not truly_stable,
            },
        }
        if not collapse:
            self._dp = float(self._dp_seq[min(self._t, len(self._dp_seq) - 1)])
            # what the converter measures next: the next step's grid and grid voltage,
            # this injection (a line trip between the steps shows here already)
            vd_meas = self._system(self._t)[0].pcc_voltage(self._vg(self._t), P, Q)
            if vd_meas is None:
                collapse = True
                info["violations"]["voltage_collapse"] = True
            else:
                self._vd = vd_meas
        terminated = collapse
        if collapse:
            reward -= p.collapse_penalty
        truncated = self._t >= p.episode_steps and not terminated
        self._running = not (terminated or truncated)
        return self._obs(), reward, terminated, truncated, info
