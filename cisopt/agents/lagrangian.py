r"""TD3-Lagrangian: the usual constrained-RL baseline to compare projection against.

Instead of projecting every action into ``S_tau``, the agent trains behind
the operating-limits filter only (``limits``, the paper's Case 1) and learns
stability through a **cost**: a constrained MDP

.. math::

    \max_\pi J_r(\pi) \quad\text{s.t.}\quad J_c(\pi) \le d,

solved by the Lagrangian relaxation :math:`\min_{\lambda \ge 0} \max_\pi
J_r - \lambda (J_c - d)`: the actor ascends the reward and descends the
weighted cost, the multiplier ascends the constraint violation.

**Per-step cost** (:func:`step_cost`, from ``info`` of the step): 1 when any
of these holds, else 0 —

* *outside* ``S_tau`` by the controller's **own** region model: the
  region's margin of the executed operating point, ``info["margin_hat"] < 0``
  (``-inf`` after a voltage collapse);
* *clipped*: the raw action left the operating limits, i.e. the safety
  filter had to change it (``info["projection"].status`` is not
  ``UNCHANGED``: moved into A_op by the projector or scaled by the voltage
  guard); without a filter, the environment's own flags of a commanded
  current above the rating, an SOC clip or a voltage out of range;
* *collapse*: the PCC voltage collapsed (``violations["voltage_collapse"]``;
  the converter measures that too).

**Behind a stability filter** (``projector="bisection"``, controller
``safe-td3-lagrangian``): the same agent, trained behind a projector that
enforces ``S_tau``. The filter keeps every executed point in ``S_tau`` while it
learns (safe exploration, as Safe-TD3); its cost is then almost only the
*clipped* term, what the projector or the voltage guard had to change, so the
multiplier teaches the actor to propose actions the filter leaves alone.

Information boundary: the cost is built only from what the controller can
know — its region model, its own limits and its measurements — never from
``info["truly_stable"]`` or ``info["true_margin"]`` (the hidden eigenvalue
truth, which only the training log reads, to count safety afterwards).

**The agent's own action in the replay.** Unlike Safe-TD3 (which stores the
executed, projected action), the replay stores the action the agent chose
(after exploration noise, before the filter): the filter is part of the
environment, as in the usual constrained-RL setting. It must be: the clip
cost is caused by the raw action, and a filtered action always lies inside
the limits, so critics trained on executed actions could never learn which
actions the filter clips (in a 4,000-step trial on executed actions, the
clipped steps stayed at 45 of 50 per episode while ``lambda`` grew to 30; on
raw actions they fell to 0 within 70 episodes).

**Cost critic.** A single critic ``Q_c(s, a)`` (the same LayerNorm MLP as
each reward critic, with its own target network and Adam optimizer; pass
``n_cost_critics=2`` for twin cost critics whose target takes the *max*, the
pessimistic choice for a cost), trained with the TD target
``c + gamma (1 - done) Q_c'(s', a')``, ``a'`` the reward critics' smoothed
target action, and the prioritized replay's importance weights (the
priorities stay the reward critic's TD errors). The costs live in the
replay buffer next to the rewards (:class:`CostPrioritizedReplayBuffer`).

**Actor loss** (every ``policy_delay`` updates, as TD3):
``(-Q_r(s, pi(s)) + lambda Q_c(s, pi(s))) / (1 + lambda)`` with
``lambda`` detached; the ``1 + lambda`` normalization (common practice, e.g.
OmniSafe's off-policy Lagrangian agents) keeps the actor's step size bounded
as ``lambda`` grows. An optional :class:`~cisopt.agents.safe_td3.RegionPenalty`
adds to it un-normalized, as for Safe-TD3.

**Multiplier** (:meth:`TD3Lagrangian.update_multiplier`): projected dual
ascent, once per finished training episode (from ``learning_starts`` on),

.. math::

    \lambda \leftarrow \max\big(0,\; \lambda + \eta\,(\hat J_c - d)\big),

with ``eta = lagrangian_lr``, ``d = cost_limit`` the per-episode budget and
``hat J_c`` the episode's cost (its number of cost steps): the on-policy
estimate of the episode cost that the usual Lagrangian baselines ascend on
(e.g. OmniSafe's, from the training episodes' cost). It includes the
exploration noise's excursions; the cost critic's own level
(``T (1 - gamma) Q_c(s, pi(s))``) is not used, because it lags the truth
under the slow target updates (in a 4,000-step trial it still estimated 2.8
cost steps per episode for a policy whose deterministic episodes cost 34.5,
and with a cost discount of 0.9 still 10 once they cost 0). Plain SGD on ``lambda`` itself, not
Adam and not ``softplus``: the step is proportional to the violation, and
``lambda`` reaches exactly 0 when the budget is met (``lambda`` starts at
0). With ``d = 0`` the multiplier can only grow (any cost step is a
violation); a small positive budget lets it come back down, by ``eta d`` per
cost-free episode.

**PID multiplier** (``multiplier="pid"``, Stooke, Achiam and Abbeel 2020,
*Responsive safety in reinforcement learning by PID Lagrangian methods*):
dual ascent is the integral term alone, and here it winds up. The early
episode costs are the exploration noise's (``sigma`` starts at 0.9 of the
action range: 43-45 of 50 steps clipped whatever the actor does), and
``lambda`` integrates them to about 165 before the noise has decayed, then
falls by ``eta d`` per cost-free episode: the shipped dual-ascent agents end
over-cautious. The PID update, once per finished episode,

.. math::

    e = \hat J_c - d,\quad I \leftarrow \max(0, I + e),\quad
    \bar J \leftarrow \alpha \bar J + (1 - \alpha) \hat J_c,\quad
    \lambda = \max\big(0,\; K_p (\bar J - d) + K_i I
    + K_d \max(0, \bar J - \bar J_{prev})\big),

follows the present (smoothed, ``alpha = pid_smoothing``) cost with its
proportional term, which falls as soon as the cost does, and keeps a small
integral term that still removes a lasting excess. Default gains
``(K_p, K_i, K_d) = (0.1, 1e-4, 0)``: ``lambda`` of about 4 at the noise's 43
cost steps, at most about 2 from the integral after a whole run of them.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
import torch as th

from cisopt.agents.per import PrioritizedReplayBuffer, PrioritizedSamples
from cisopt.agents.safe_td3 import SafeTD3, weighted_td_loss
from cisopt.errors import InvalidParameterError
from cisopt.projection import Status
from cisopt.validate import choice, finite_in_range, integer_in_range

__all__ = ["TD3Lagrangian", "CostPrioritizedReplayBuffer", "CostSamples", "step_cost",
           "cost_terms", "DEFAULT_COST_LIMIT", "DEFAULT_LAGRANGIAN_LR", "DEFAULT_PID_GAINS",
           "MULTIPLIER_UPDATES", "check_pid_gains"]

#: Default per-episode cost budget ``d``: one cost step in a 50-step episode (2 %).
DEFAULT_COST_LIMIT = 1.0
#: Default multiplier step ``eta`` per episode and unit of episode-cost excess.
DEFAULT_LAGRANGIAN_LR = 0.01
#: The multiplier's update rules (module doc).
MULTIPLIER_UPDATES = ("dual-ascent", "pid")
#: Default PID gains ``(K_p, K_i, K_d)`` of ``multiplier="pid"`` (module doc).
DEFAULT_PID_GAINS = (0.1, 1e-4, 0.0)
#: Largest gain accepted (per unit of episode cost).
_MAX_GAIN = 1e3


def check_pid_gains(gains: Any) -> tuple[float, float, float]:
    """``(K_p, K_i, K_d)`` as floats, each finite in [0, 1000], or a clear error."""
    if isinstance(gains, (str, bytes)) or not hasattr(gains, "__len__") or len(gains) != 3:
        raise InvalidParameterError(
            f"pid_gains must be three numbers (K_p, K_i, K_d), each in [0, {_MAX_GAIN:g}]; "
            f"got {gains!r}")
    return tuple(finite_in_range(f"pid_gains {name}", g, 0.0, _MAX_GAIN)
                 for name, g in zip(("K_p", "K_i", "K_d"), gains, strict=True))


def cost_terms(info: Mapping[str, Any]) -> tuple[bool, bool, bool]:
    """``(outside, clipped, collapse)`` of one step, from what the controller knows.

    ``outside``: the region model's margin of the executed point is negative
    (``info["margin_hat"] < 0``). ``clipped``: the safety filter changed the
    raw action (``info["projection"].status`` not ``UNCHANGED``); without a
    filter, a commanded current above the rating, an SOC clip or a voltage out
    of range (the environment's own flags). ``collapse``: the PCC voltage
    collapsed. Never reads ``truly_stable`` or ``true_margin``.
    """
    viol = info["violations"]
    outside = not (float(info["margin_hat"]) >= 0.0)  # -inf (collapse), nan: outside
    proj = info.get("projection")
    if proj is not None:
        clipped = proj.status is not Status.UNCHANGED
    else:
        clipped = bool(viol["current_limit_commanded"] or viol["soc"] or viol["voltage"])
    return outside, clipped, bool(viol["voltage_collapse"])


def step_cost(info: Mapping[str, Any]) -> float:
    """The per-step cost: 1.0 if any of :func:`cost_terms` holds, else 0.0."""
    return float(any(cost_terms(info)))


class CostSamples(namedtuple("CostSamples", (*PrioritizedSamples._fields, "costs"))):
    """A prioritized batch (:class:`~cisopt.agents.per.PrioritizedSamples`) with its costs."""

    __slots__ = ()


class CostPrioritizedReplayBuffer(PrioritizedReplayBuffer):
    """:class:`~cisopt.agents.per.PrioritizedReplayBuffer` that also stores the step cost.

    ``costs[i]`` is the cost of transition ``i`` (the same index as its
    reward), computed by ``cost_fn`` (default :func:`step_cost`) from the
    step's ``info`` when the transition is added; :meth:`sample` returns it
    with the batch (:class:`CostSamples`). Arguments as the parent's.
    """

    cost_fn: Callable[[Mapping[str, Any]], float] = staticmethod(step_cost)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(self, obs: Any, next_obs: Any, action: Any, reward: Any, done: Any,
            infos: list[dict[str, Any]]) -> None:
        """Store a transition and its cost (from ``infos``)."""
        self.costs[self.pos] = [self.cost_fn(info) for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    def sample(self, batch_size: int, env: Any = None) -> CostSamples:  # type: ignore[override]
        """A prioritized batch with the costs of its transitions."""
        data = super().sample(batch_size, env=env)
        costs = self.costs[data.indices, 0].reshape(-1, 1)
        return CostSamples(*data, costs=self.to_torch(costs))


class TD3Lagrangian(SafeTD3):
    """Safe-TD3 with a cost critic and a learned Lagrange multiplier (module doc).

    Everything else is :class:`~cisopt.agents.safe_td3.SafeTD3`'s (prioritized
    replay, the LayerNorm networks, the schedules) except that the replay
    holds the agent's own action, not the executed one (module doc); the
    actor is the same network, so :func:`~cisopt.agents.save_policy` writes
    the same ``policy.npz`` format.

    Args:
        *args, **kwargs: As :class:`~cisopt.agents.safe_td3.SafeTD3`; the
            replay buffer defaults to (and must be) a
            :class:`CostPrioritizedReplayBuffer`.
        cost_limit: Per-episode cost budget ``d`` (>= 0; cost steps per episode).
        lagrangian_lr: Multiplier step ``eta`` (> 0) per episode and unit of
            episode-cost excess.
        lagrange_multiplier: Initial ``lambda`` (>= 0, default 0).
        n_cost_critics: 1 (default) or 2 (twin cost critics, target = max).
        multiplier: ``"dual-ascent"`` (default; ``lagrangian_lr``) or ``"pid"``
            (``pid_gains``, ``pid_smoothing``; module doc).
        pid_gains: ``(K_p, K_i, K_d)``, each in [0, 1000].
        pid_smoothing: ``alpha`` in [0, 1) of the proportional and derivative
            terms' smoothed episode cost.

    Attributes:
        lagrange_multiplier: The current ``lambda``.
        episode_costs: The cost of every finished training episode, in order.
    """

    def __init__(self, *args: Any, cost_limit: float = DEFAULT_COST_LIMIT,
                 lagrangian_lr: float = DEFAULT_LAGRANGIAN_LR,
                 lagrange_multiplier: float = 0.0, n_cost_critics: int = 1,
                 multiplier: str = "dual-ascent",
                 pid_gains: tuple[float, float, float] = DEFAULT_PID_GAINS,
                 pid_smoothing: float = 0.9, **kwargs: Any) -> None:
        self.cost_limit = finite_in_range("cost_limit", cost_limit, 0.0, 1e6)
        self.lagrangian_lr = finite_in_range("lagrangian_lr", lagrangian_lr, 0.0, 1e3,
                                             lo_open=True)
        self.lagrange_multiplier = finite_in_range("lagrange_multiplier", lagrange_multiplier,
                                                   0.0, 1e9)
        self.n_cost_critics = integer_in_range("n_cost_critics", n_cost_critics, 1, 2)
        self.multiplier = choice("multiplier", multiplier, MULTIPLIER_UPDATES)
        self.pid_gains = check_pid_gains(pid_gains)
        self.pid_smoothing = finite_in_range("pid_smoothing", pid_smoothing, 0.0, 1.0,
                                             hi_open=True)
        self._pid_integral = 0.0
        self._pid_cost: float | None = None  # the smoothed episode cost (None: no episode yet)
        self.episode_costs: list[float] = []
        self._episode_cost = 0.0
        kwargs.setdefault("replay_buffer_class", CostPrioritizedReplayBuffer)
        cls = kwargs["replay_buffer_class"]
        if not (isinstance(cls, type) and issubclass(cls, CostPrioritizedReplayBuffer)):
            raise InvalidParameterError(
                "TD3Lagrangian needs replay_buffer_class=CostPrioritizedReplayBuffer (it "
                f"stores the step costs); got {getattr(cls, '__name__', cls)!r}")
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------- model and saving
    def _setup_model(self) -> None:
        super()._setup_model()
        self.cost_critic = self._make_cost_critic()
        self.cost_critic_target = self._make_cost_critic()
        self.cost_critic_target.load_state_dict(self.cost_critic.state_dict())
        self.cost_critic_target.set_training_mode(False)
        self.cost_critic.optimizer = self.policy.optimizer_class(
            self.cost_critic.parameters(), lr=self.lr_schedule(1),
            **self.policy.optimizer_kwargs)

    def _make_cost_critic(self):
        """A critic built as the policy builds its reward critics, with ``n_cost_critics`` nets."""
        policy = self.policy
        saved = policy.critic_kwargs
        policy.critic_kwargs = {**saved, "n_critics": self.n_cost_critics}
        try:
            return policy.make_critic(features_extractor=None)
        finally:
            policy.critic_kwargs = saved

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_critic_target"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_critic_target",
                "cost_critic.optimizer"], variables

    # ------------------------------------------------------------- cost and multiplier
    def update_multiplier(self, episode_costs: float | Iterable[float]) -> float:
        """One multiplier update on the mean of ``episode_costs``; the new ``lambda``.

        ``"dual-ascent"``: ``lambda <- max(0, lambda + lagrangian_lr * (mean -
        cost_limit))``; ``"pid"``: the PID update of the module doc. Training
        passes each finished episode's cost.
        """
        costs = np.atleast_1d(np.asarray(episode_costs, dtype=float))
        if costs.size == 0 or not np.all(np.isfinite(costs)):
            raise InvalidParameterError(
                "episode_costs must be finite numbers, at least one; got "
                f"{costs.ravel()[:8].tolist()!r}")
        cost = float(costs.mean())
        excess = cost - self.cost_limit
        if self.multiplier == "dual-ascent":
            self.lagrange_multiplier = max(0.0, self.lagrange_multiplier
                                           + self.lagrangian_lr * excess)
            return self.lagrange_multiplier
        kp, ki, kd = self.pid_gains
        a = self.pid_smoothing
        prev = self._pid_cost
        smooth = cost if prev is None else a * prev + (1.0 - a) * cost
        self._pid_cost = smooth
        self._pid_integral = max(0.0, self._pid_integral + excess)
        rise = 0.0 if prev is None else max(0.0, smooth - prev)
        self.lagrange_multiplier = max(0.0, kp * (smooth - self.cost_limit)
                                       + ki * self._pid_integral + kd * rise)
        return self.lagrange_multiplier

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        """Store the transition with the agent's own action and its cost; ascend at episode end.

        SB3's storage, skipping Safe-TD3's swap to the executed action (module doc).
        """
        super(SafeTD3, self)._store_transition(replay_buffer, buffer_action, new_obs, reward,
                                               dones, infos)
        self._episode_cost += step_cost(infos[0])
        if dones[0]:
            self.episode_costs.append(self._episode_cost)
            if self.num_timesteps > self.learning_starts:
                self.update_multiplier(self._episode_cost)
            self._episode_cost = 0.0

    def _soft_update(self) -> None:
        """SafeTD3's fused Polyak update, then the cost critic's target."""
        super()._soft_update()
        with th.no_grad():
            th._foreach_lerp_(list(self.cost_critic_target.parameters()),
                              list(self.cost_critic.parameters()), self.tau)

    # ------------------------------------------------------------- training hooks
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SafeTD3's update loop (its hooks add the cost critic and the Lagrangian loss)."""
        self._lam = float(self.lagrange_multiplier)  # a constant during one call
        super().train(gradient_steps, batch_size)

    def _optimizers(self) -> list[th.optim.Optimizer]:
        return [*super()._optimizers(), self.cost_critic.optimizer]

    def _train_extra(self, data: Any, next_actions: th.Tensor, discounts: Any,
                     weights: th.Tensor, losses: dict[str, list[float]]) -> None:
        """The cost critic's TD step on the batch, at the reward critics' target actions."""
        with th.no_grad():
            next_c = th.cat(self.cost_critic_target(data.next_observations, next_actions),
                            dim=1)
            next_c, _ = th.max(next_c, dim=1, keepdim=True)  # pessimistic for a cost
            target_c = data.costs + (1 - data.dones) * discounts * next_c
        current_c = self.cost_critic(data.observations, data.actions)
        cost_loss = weighted_td_loss(current_c, target_c, weights)
        losses.setdefault("cost_critic_loss", []).append(float(cost_loss.item()))
        self.cost_critic.optimizer.zero_grad()
        cost_loss.backward()
        self.cost_critic.optimizer.step()

    def _actor_objective(self, obs: th.Tensor, pi: th.Tensor,
                         losses: dict[str, list[float]]) -> th.Tensor:
        """``(-Q_r(s, pi(s)) + lambda Q_c(s, pi(s))) / (1 + lambda)``."""
        lam = self._lam
        q_r = self.critic.q1_forward(obs, pi).mean()
        q_c = self.cost_critic.q1_forward(obs, pi).mean()
        losses.setdefault("cost_q", []).append(float(q_c.item()))
        return (-q_r + lam * q_c) / (1.0 + lam)

    def _record_train(self, losses: dict[str, list[float]]) -> None:
        super()._record_train(losses)
        self.logger.record("train/lagrange_multiplier", self._lam)
