"""The safety filter: any registered projector wrapped around the environment.

:class:`SafetyFilter` maps the agent's tentative action to (P, Q), projects
it at the *measured* vd and SOC with the chosen projector, executes the
projected action and puts the projection result into ``info["projection"]``,
so that training and `compare` read the same fields. ``info["action_raw"]``
and ``info["action_applied"]`` hold the normalized tentative and executed
actions (a replay buffer that must store the executed action reads the
latter).

When the measured vd lies outside ``[v_min, v_max]`` the admissible set is
empty by definition (paper eq. 10): the filter executes zero power and
reports status ``INFEASIBLE`` - it never forwards an unchecked action.

**Voltage guard** (``voltage_guard=True``, default). The paper's A_op bounds
the *measured* vd, but on this weak grid the action itself moves vd through
``Lg`` - far enough to leave ``[v_min, v_max]`` or to collapse the PCC voltage.
The guard predicts the post-action vd from the grid's Thevenin estimate -
``X = w0 Lg`` (the grid impedance the impedance scan measures) and
``Vg = |v - j X i|`` from the measured vd and the present injection - and,
if the projected action would leave the voltage range, collapse, exceed the
current limit at the new vd, land outside ``S_tau`` at the new operating
point (stability filters only: with ``limits`` the guard enforces the
operating limits alone), or sit so close to the nose of the PV curve that a grid-voltage sag
of ``vg_margin`` (8 %) before the next step would collapse it, or leave the
voltage range if the grid voltage drifts by ``vg_drift`` (3 %) before the
next measurement (a measured vd out of range forces zero power), scales it
towards zero power by bisection on the scale (zero power itself checked).
The scale is reported as ``info["projection"]["voltage_guard"]``, the
projector's own status (before the guard) as ``"projector_status"``, the
projector's wall time as ``"wall_time"`` and the whole filter's (projector
and guard) as ``"filter_time"``. The
guard checks each candidate as the environment will execute it, after the
float32 round trip of the normalized action, so that a point projected onto
the boundary cannot slip outside ``S_tau`` by rounding.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from cisopt.envs.ess_frequency import as_impedance, solve_pcc_voltage
from cisopt.projection import Guarantee, Projector, Status, make_projector

__all__ = ["SafetyFilter"]


class SafetyFilter(gym.Wrapper):
    """Project every action before the environment executes it.

    Args:
        env: An :class:`~cisopt.envs.ess_frequency.ESSFrequencyEnv` (or a
            wrapper of one).
        projector: A :class:`~cisopt.projection.Projector` or a registered name.
        voltage_guard: Check the post-action operating point (module doc).
        vg_margin: Grid-voltage sag the post-action point must survive.
        vg_drift: Grid-voltage drift (relative) over which the post-action
            vd must stay within ``[v_min, v_max]``, so that the next measured
            vd is still in range.
        logit_margin: Logit margin beyond ``logit tau`` the guard demands at the
            predicted post-action point.
        **options: Options for :func:`~cisopt.projection.make_projector`.

    Example:
        >>> from cisopt.envs.ess_frequency import ESSFrequencyEnv
        >>> env = SafetyFilter(ESSFrequencyEnv(), "bisection")
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample())
        >>> sorted(info["projection"])[:3]
        ['distance', 'evals', 'reason']
    """

    def __init__(self, env: gym.Env, projector: Projector | str, *,
                 voltage_guard: bool = True, vg_margin: float = 0.08, vg_drift: float = 0.03,
                 logit_margin: float = 1e-4, **options: Any) -> None:
        super().__init__(env)
        self.vg_drift = float(vg_drift)
        self.logit_margin = float(logit_margin)
        self.voltage_guard = bool(voltage_guard)
        self.vg_margin = float(vg_margin)
        base = env.unwrapped
        if isinstance(projector, str):
            options.setdefault("region", base.region)
            options.setdefault("limits", base.limits)
            projector = make_projector(projector, **options)
        self.projector = projector

    def step(self, action):
        """Project ``action`` at the measured vd and SOC, then execute it."""
        base = self.env.unwrapped
        P, Q = base.action_to_power(action)
        vd, soc = base.measured_vd, base.soc
        lim = self.projector.limits
        t0 = time.perf_counter()
        if not (lim.v_min <= vd <= lim.v_max):
            proj = {
                "status": int(Status.INFEASIBLE), "status_name": "infeasible",
                "distance": float(np.hypot(P, Q) / vd), "evals": 0, "iterations": 0,
                "wall_time": 0.0,
                "reason": f"measured vd {vd:.1f} V outside [{lim.v_min:g}, {lim.v_max:g}] V: "
                          "zero power executed",
                "method": self.projector.name,
                "voltage_guard": 0.0,
            }
            executed = (0.0, 0.0)
        else:
            res = self.projector.project([(P, Q)], vd,
                                         soc=min(max(soc, lim.soc_min), lim.soc_max))
            executed = tuple(float(x) for x in res.action[0])
            proj = {
                "status": int(res.status[0]), "status_name": Status(res.status[0]).name.lower(),
                "distance": float(res.distance[0]), "evals": int(res.evals[0]),
                "iterations": int(res.iterations[0]), "wall_time": res.wall_time,
                "reason": res.reason[0], "method": self.projector.name,
                "voltage_guard": 1.0,
            }
        proj["projector_status"] = proj["status"]
        if self.voltage_guard and proj["status"] != int(Status.INFEASIBLE):
            scale = self._guard(base, executed)
            if scale < 1.0:
                executed = (executed[0] * scale, executed[1] * scale)
                proj["status"] = int(Status.PROJECTED) if scale > 0 else int(Status.FALLBACK)
                proj["status_name"] = Status(proj["status"]).name.lower()
                proj["distance"] = float(np.hypot(P - executed[0], Q - executed[1]) / vd)
            proj["voltage_guard"] = scale
        proj["filter_time"] = time.perf_counter() - t0
        applied = base.power_to_action(*executed)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["projection"] = proj
        info["action_raw"] = np.asarray(action, dtype=np.float32)
        info["action_applied"] = applied
        return obs, reward, terminated, truncated, info

    def _post_action_ok(self, vg: float, X: float | complex, P: float, Q: float) -> bool:
        lim = self.projector.limits
        vd = solve_pcc_voltage(vg, P, Q, X)
        if vd is None or not (lim.v_min <= vd <= lim.v_max):
            return False
        if np.hypot(P, Q) / vd > lim.i_max:
            return False
        if self.projector.guarantee not in (Guarantee.STABILITY, Guarantee.TRUTH):
            return True  # `limits` / `none`: operating limits only, no stability
        op = np.array([[vd, P / vd, Q / vd]])
        # a small logit margin absorbs the round-off of the Thevenin estimate
        return bool(self.projector.region.logit(op)[0] >= self.projector.logit_tau
                    + self.logit_margin)

    def _guard(self, base: Any, executed: tuple[float, float]) -> float:
        """Largest scale in [0, 1] (by bisection) keeping the post-action point admissible."""
        vd = base.measured_vd
        X = base._X  # reactance, or complex Thevenin impedance (grid_thevenin)
        p_prev, q_prev = base.last_injection
        # Thevenin source amplitude from the measurement: vg' = vd - Z (P + j Q) / vd
        vg = float(abs(vd - as_impedance(X) * complex(p_prev, q_prev) / vd))
        P, Q = executed

        lim = self.projector.limits

        def ok(p: float, q: float) -> bool:
            # checked as executed: after the float32 round trip of the action
            p, q = base.action_to_power(base.power_to_action(p, q))
            # still solvable if the grid voltage sags by vg_margin (closed form, cheap)
            if solve_pcc_voltage(vg * (1.0 - self.vg_margin), p, q, X) is None:
                return False
            # the next measurement stays in range if the grid voltage drifts by vg_drift
            hi = solve_pcc_voltage(vg * (1.0 + self.vg_drift), p, q, X)
            lo = solve_pcc_voltage(vg * (1.0 - self.vg_drift), p, q, X)
            if hi is None or hi > lim.v_max or lo is None or lo < lim.v_min:
                return False
            # admissible now: voltage range, current limit, S_tau (one DNN2 call, last)
            return self._post_action_ok(vg, X, p, q)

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
