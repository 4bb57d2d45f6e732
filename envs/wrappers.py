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
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from cisopt.projection import Projector, Status, make_projector

__all__ = ["SafetyFilter"]


class SafetyFilter(gym.Wrapper):
    """Project every action before the environment executes it.

    Args:
        env: An :class:`~cisopt.envs.ess_frequency.ESSFrequencyEnv` (or a
            wrapper of one).
        projector: A :class:`~cisopt.projection.Projector` or a registered name.
        **options: Options for :func:`~cisopt.projection.make_projector`.

    Example:
        >>> from cisopt.envs.ess_frequency import ESSFrequencyEnv
        >>> env = SafetyFilter(ESSFrequencyEnv(), "bisection")
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(env.action_space.sample())
        >>> sorted(info["projection"])[:3]
        ['distance', 'evals', 'reason']
    """

    def __init__(self, env: gym.Env, projector: Projector | str, **options: Any) -> None:
        super().__init__(env)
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
        if not (lim.v_min <= vd <= lim.v_max):
            proj = {
                "status": int(Status.INFEASIBLE), "status_name": "infeasible",
                "distance": float(np.hypot(P, Q) / vd), "evals": 0, "iterations": 0,
                "wall_time": 0.0,
                "reason": f"measured vd {vd:.1f} V outside [{lim.v_min:g}, {lim.v_max:g}] V: "
                          "zero power executed",
                "method": self.projector.name,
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
            }
        applied = base.power_to_action(*executed)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["projection"] = proj
        info["action_raw"] = np.asarray(action, dtype=np.float32)
        info["action_applied"] = applied
        return obs, reward, terminated, truncated, info
