r"""The clairvoyant MPC bound: the whole episode optimized with perfect foresight.

**What it is given — more than any real controller.** At ``reset`` it reads
the environment's hidden truth through its public, documented accessors:
:meth:`~cisopt.envs.ESSFrequencyEnv.scenario` (the whole episode's
disturbance sequence ``dP_t``, the grid-voltage profile ``Vg(t)`` and the
initial SOC, and the true grid ``Lg``, ``Rg`` of every step), plus the
environment's frequency parameters, limits and region. Under a grid scenario
other than ``nominal`` its stability constraint at step t is the shipped
grid-adaptive region conditioned on that step's *true* ``Lg`` (the nominal
region where none is shipped). It is a labelled lower bound, not a controller.

One CasADi/IPOPT problem chooses every (P_t, Q_t) at once:

.. math::

    \min \sum_t |\Delta f_{t+1}| \quad\text{s.t.}\quad
    \Delta f_{t+1} = a\,\Delta f_t + b\,(\Delta P_t + P_t)\ \text{(eq. 2, n_sub steps)},\
    SOC_{t+1} = SOC_t - P^{dis}_t \Delta t/(\eta_d E) + \eta_c P^{ch}_t \Delta t/E,\
    P_t = P^{dis}_t - P^{ch}_t,\ P^{dis}, P^{ch} \ge 0,

    (v_t^2 + X Q_t)^2 + (X P_t)^2 = V_g(t)^2 v_t^2,\ 2 v_t^2 \ge V_g^2 - 2 X Q_t,\
    v_{min} \le v_t \le v_{max},\
    P_t^2 + Q_t^2 \le (i_{max} v_t)^2,\
    \mathrm{logit\,DNN2}(v_t, P_t/v_t, Q_t/v_t) \ge \mathrm{logit}\,\tau,

the same admissible set the filtered agents face, evaluated at the
operating point that actually occurs (``v_t`` is the post-action PCC
voltage; ``X`` is the true grid of step t), and the same circuit with the
*next* step's source and grid at this injection, ``w_t`` in
``[v_min, v_max]`` (the converter measures again before it acts: no
collapse in between). ``|.|`` is written with slacks. It is a lower bound on the max and
mean |df| that any safe controller can reach on the episode - up to local
optimality of IPOPT on this non-convex problem, which is warm-started from
zero power (feasible whenever the grid voltage itself is in range).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cisopt.baselines.base import Controller
from cisopt.model import pcc_equation

__all__ = ["ClairvoyantMPC"]

#: Distance from the nose of the PV curve the plan keeps, ``2 v^2 - (vg^2 + 2 a) >=
#: NOSE_MARGIN vg^2`` (i.e. ``sqrt(disc)``): without it the optimum sits on the nose,
#: where the float32 action's rounding alone collapses the PCC voltage.
NOSE_MARGIN = 0.01


class ClairvoyantMPC(Controller):
    """Open-loop optimal plan of the whole episode, replayed step by step.

    Args:
        max_iter: IPOPT iteration limit.
        logit_margin: Margin beyond ``logit tau`` demanded of DNN2, so that
            solver tolerances do not put a planned point just outside S_tau.

    After :meth:`reset`, ``status`` is IPOPT's return status and ``plan`` the
    planned ``(P_t, Q_t)``; a failed solve falls back to zero power for the
    episode and says so in ``status``.
    """

    name = "mpc"

    clairvoyant = True

    def __init__(self, max_iter: int = 3000, logit_margin: float = 1e-3) -> None:
        self.max_iter = int(max_iter)
        self.logit_margin = float(logit_margin)
        self.plan = np.zeros((0, 2))
        self.status = "not solved"
        self._t = 0
        self._p_max = self._q_max = 1.0

    def reset(self, env: Any) -> None:
        """Solve the episode's problem from the environment's scenario (clairvoyant)."""
        import casadi as ca

        p, lim = env.params, env.limits
        T = p.episode_steps
        from cisopt.model import grid_thevenin

        scen = env.scenario()
        # the true grid of every step (hidden truth: the bound is clairvoyant)
        Zs = [grid_thevenin(env.vsc.replace(Lg=float(lg), Rg=float(rg))).impedance
              for lg, rg in zip(scen.lg[:T + 1], scen.rg[:T + 1], strict=True)]
        regions = self._regions(env, scen.lg[:T])
        dp = np.asarray(scen.dp[:T], dtype=float)
        vg = np.asarray(scen.vg[:T + 1], dtype=float)
        a, b = p.step_gains(lim.dt)
        opti = ca.Opti()
        pdis = opti.variable(T)
        pch = opti.variable(T)
        q = opti.variable(T)
        v = opti.variable(T)
        w = opti.variable(T)  # the next measurement: this injection, the next step's source
        s = opti.variable(T)
        df = opti.variable(T + 1)
        soc = opti.variable(T + 1)
        opti.subject_to(df[0] == 0.0)
        opti.subject_to(soc[0] == scen.soc0)
        P = pdis - pch
        for t in range(T):
            opti.subject_to(df[t + 1] == a * df[t] + b * (dp[t] + P[t]) / p.s_base)
            opti.subject_to(soc[t + 1] == soc[t] + lim.soc_change(pdis[t], pch[t]))
            # |v^2 - Z S| = vg v, on the high-voltage root the circuit settles on
            (lhs, rhs), (lhs2, rhs2) = pcc_equation(v[t], P[t], q[t], vg[t], Zs[t])
            opti.subject_to(lhs == rhs)
            opti.subject_to(lhs2 >= rhs2 + NOSE_MARGIN * vg[t] ** 2)
            # the converter measures again before the next action: the same injection must
            # still have a PCC voltage in range at the next source and grid (no collapse)
            (lhs, rhs), (lhs2, rhs2) = pcc_equation(w[t], P[t], q[t], vg[t + 1], Zs[t + 1])
            opti.subject_to(lhs == rhs)
            opti.subject_to(lhs2 >= rhs2 + NOSE_MARGIN * vg[t + 1] ** 2)
            opti.subject_to(P[t] ** 2 + q[t] ** 2 <= ((lim.i_max - 1e-3) * v[t]) ** 2)
            f, logit_tau = regions[t]
            opti.subject_to(f(ca.vertcat(v[t], P[t] / v[t], q[t] / v[t]))
                            >= logit_tau + self.logit_margin)
            opti.subject_to(s[t] >= df[t + 1] * p.f0)
            opti.subject_to(s[t] >= -df[t + 1] * p.f0)
        opti.subject_to(opti.bounded(0.0, pdis, lim.p_max))
        opti.subject_to(opti.bounded(0.0, pch, lim.p_max))
        opti.subject_to(opti.bounded(-lim.q_max, q, lim.q_max))
        # small margins so that float32 actions and solver tolerances stay inside
        opti.subject_to(opti.bounded(lim.v_min + 0.01, v, lim.v_max - 0.01))
        opti.subject_to(opti.bounded(lim.v_min + 0.01, w, lim.v_max - 0.01))
        opti.subject_to(opti.bounded(lim.soc_min, soc, lim.soc_max))
        opti.minimize(ca.sum1(s) + 1e-9 * ca.sumsqr(pdis + pch))
        opti.set_initial(v, vg[:T])
        opti.set_initial(w, vg[1:])
        opti.set_initial(soc, scen.soc0)
        opti.set_initial(pdis, 0.0)
        opti.set_initial(pch, 0.0)
        opti.set_initial(q, 0.0)
        opti.solver("ipopt", {"print_time": False},
                    {"print_level": 0, "sb": "yes", "max_iter": self.max_iter})
        try:
            sol = opti.solve()
            plan = np.column_stack([sol.value(pdis) - sol.value(pch), sol.value(q)])
            self.status = "Solve_Succeeded"
        except RuntimeError:
            self.status = f"{opti.stats().get('return_status', 'failed')}: zero power executed"
            plan = np.zeros((T, 2))
        self.plan = plan
        self._t = 0
        self._p_max, self._q_max = lim.p_max, lim.q_max

    @staticmethod
    def _regions(env: Any, lgs: np.ndarray) -> list[tuple[Any, float]]:
        """``(CasADi logit, logit tau)`` of the stability constraint of each step."""
        from cisopt.envs import condition_lg
        from cisopt.region import GridAdaptiveRegion, default_region_path

        path = default_region_path(kind="adaptive")
        if getattr(env, "scenario_name", "nominal") == "nominal" or not path.is_file():
            f = env.region.to_casadi()
            return [(f, env.region.logit_tau)] * len(lgs)
        adaptive = GridAdaptiveRegion.load(path)
        cache: dict[float, tuple[Any, float]] = {}
        out = []
        for lg in lgs:
            # the same rounding (up, to the 0.1 mH quantum) as the filters' conditioning
            key = condition_lg(float(lg), adaptive)
            if key not in cache:
                r = adaptive.at(key)
                cache[key] = (r.to_casadi(), r.logit_tau)
            out.append(cache[key])
        return out

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The planned action of the current step."""
        k = min(self._t, len(self.plan) - 1)
        self._t += 1
        P, Q = self.plan[k] if len(self.plan) else (0.0, 0.0)
        return np.clip(np.array([P / self._p_max, Q / self._q_max], dtype=np.float32), -1, 1)
