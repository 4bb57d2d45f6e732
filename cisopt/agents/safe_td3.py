r"""Safe-TD3 (paper Algorithm 2, Table II) on stable-baselines3's TD3.

Differences from SB3's TD3, each the paper's:

* the replay buffer stores the **executed** (projected) action, read from
  ``info["action_applied"]`` of the :class:`~cisopt.envs.SafetyFilter`,
  not the raw policy output SB3 stores by default (Algorithm 2, line 15);
* actor and twin critics are 400-300 MLPs with **LayerNorm** and ReLU, the
  actor ending in tanh scaled to the bounds;
* **prioritized replay** (:mod:`cisopt.agents.per`): importance weights in
  the critic loss, priorities from the TD errors;
* Gaussian exploration noise starting at **0.9** and decaying
  (:class:`DecayingGaussianNoise`);
* the soft-update rate is **reduced late in training**
  (:class:`SoftUpdateSchedule`).

Table II: batch 256, buffer 1e6, learning rates 1e-4, gamma 0.99, target
policy smoothing 0.1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from cisopt.agents.per import PrioritizedReplayBuffer
from cisopt.envs import VD_OBS_OFFSET, VD_OBS_SCALE

__all__ = [
    "SafeTD3",
    "RegionPenalty",
    "LayerNormTD3Policy",
    "DecayingGaussianNoise",
    "SoftUpdateSchedule",
    "layer_norm_mlp",
    "PAPER_HYPERPARAMETERS",
]

#: Table II of the paper.
PAPER_HYPERPARAMETERS: dict[str, Any] = {
    "batch_size": 256,
    "buffer_size": 1_000_000,
    "learning_rate": 1e-4,
    "gamma": 0.99,
    "target_policy_noise": 0.1,
}


def layer_norm_mlp(n_in: int, n_out: int, hidden: tuple[int, ...], squash: bool) -> nn.Sequential:
    """``Linear -> LayerNorm -> ReLU`` per hidden layer, then ``Linear`` (and tanh)."""
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), nn.LayerNorm(h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, n_out))
    if squash:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class LayerNormTD3Policy(TD3Policy):
    """TD3 policy whose actor and critics are LayerNorm MLPs (default 400-300)."""

    def __init__(self, *args: Any, hidden: tuple[int, ...] = (400, 300), **kwargs: Any) -> None:
        self._hidden = tuple(hidden)
        kwargs.setdefault("net_arch", list(hidden))
        super().__init__(*args, **kwargs)

    def set_training_mode(self, mode: bool) -> None:
        """SB3's ``set_training_mode`` (actor and critics; not the targets), in one flat loop.

        SB3 switches the mode twice per environment step, and its recursive
        ``nn.Module.train`` costs about 1 ms a switch at the paper's widths.
        The modules of the actor and the critics are listed once (they are
        fixed after ``_build``); the flags end up exactly as SB3 sets them.
        """
        mods = self.__dict__.get("_mode_modules")
        if mods is None:
            mods = [*self.actor.modules(), *self.critic.modules()]
            self.__dict__["_mode_modules"] = mods
        mode = bool(mode)
        for m in mods:
            m.__dict__["training"] = mode  # what nn.Module.__setattr__ ends up doing
        self.training = mode

    def make_actor(self, features_extractor=None):
        """SB3's actor with its network replaced by a LayerNorm MLP."""
        actor = super().make_actor(features_extractor)
        n_in = actor.features_dim
        n_out = int(np.prod(self.action_space.shape))
        actor.mu = layer_norm_mlp(n_in, n_out, self._hidden, squash=True).to(self.device)
        return actor

    def make_critic(self, features_extractor=None):
        """SB3's twin critics with LayerNorm MLPs."""
        critic = super().make_critic(features_extractor)
        n_in = critic.features_extractor.features_dim + int(np.prod(self.action_space.shape))
        nets = []
        for k in range(critic.n_critics):
            q = layer_norm_mlp(n_in, 1, self._hidden, squash=False).to(self.device)
            critic.add_module(f"qf{k}", q)
            nets.append(q)
        critic.q_networks = nets
        return critic


class DecayingGaussianNoise(ActionNoise):
    """Gaussian exploration noise whose std decays linearly from ``sigma0`` to ``sigma_min``.

    Args:
        dim: Action dimension.
        sigma0: Initial std (the paper's initial exploration rate 0.9).
        sigma_min: Final std.
        decay_steps: Environment steps over which the std decays.
        seed: Seed of the noise generator.
    """

    def __init__(self, dim: int, sigma0: float = 0.9, sigma_min: float = 0.05,
                 decay_steps: int = 10_000, seed: int | None = None) -> None:
        super().__init__()
        self.dim, self.sigma0, self.sigma_min = dim, sigma0, sigma_min
        self.decay_steps = max(1, int(decay_steps))
        self.steps = 0
        self._rng = np.random.default_rng(seed)

    @property
    def sigma(self) -> float:
        """Current standard deviation."""
        frac = min(1.0, self.steps / self.decay_steps)
        return self.sigma0 + frac * (self.sigma_min - self.sigma0)

    def __call__(self) -> np.ndarray:
        """One noise sample; advances the decay by one step."""
        s = self.sigma
        self.steps += 1
        return (s * self._rng.standard_normal(self.dim)).astype(np.float32)

    def reset(self) -> None:
        """The decay runs across episodes; nothing to reset."""


class SoftUpdateSchedule(BaseCallback):
    """Reduce TD3's soft-update rate ``tau`` by ``factor`` after ``late_fraction`` of training."""

    def __init__(self, total_steps: int, late_fraction: float = 0.7, factor: float = 0.2) -> None:
        super().__init__()
        self.total_steps, self.late_fraction, self.factor = total_steps, late_fraction, factor
        self._tau0: float | None = None

    def _on_step(self) -> bool:
        if self._tau0 is None:
            self._tau0 = self.model.tau
        late = self.num_timesteps >= self.late_fraction * self.total_steps
        self.model.tau = self._tau0 * (self.factor if late else 1.0)
        return True


class RegionPenalty:
    """Differentiable penalty keeping the actor's output inside ``S_tau`` and the current limit.

    The critic learns Q only on executed (projected) actions, so its value
    outside the admissible set is an extrapolation, and the actor's
    gradient pushes the raw action there: the policy ends up at the action
    box's corners and the filter decides for it. This penalty (not in the
    paper; ``weight = 0`` switches it off) adds to the actor loss, per
    sample, ``weight * [relu(logit_tau + margin - logit(o)) / scale +
    relu(|S| / vd - i_max)]`` with ``o = (vd, P/vd, Q/vd)`` from the observed
    vd and the actor's (P, Q), so that the actor learns where the region is.

    Args:
        region: The :class:`~cisopt.region.StabilityRegion`.
        limits: The :class:`~cisopt.model.OperatingLimits`.
        weight: Penalty weight (0: off).
        margin: Logit margin inside the boundary.
        scale: Logit units per unit of penalty.
        vd_index, vd_offset, vd_scale: where and how the observation holds
            vd (``vd = offset + scale * obs[index]``; defaults: the
            environment's scaling, :data:`cisopt.envs.VD_OBS_OFFSET` and
            :data:`~cisopt.envs.VD_OBS_SCALE`).
        stability: Include the ``S_tau`` term (``False`` for an agent that
            trains with the operating limits only, the paper's Case 1: it
            must not learn from the stability region).
    """

    def __init__(self, region: Any, limits: Any, weight: float = 1.0, margin: float = 2.0,
                 scale: float = 10.0, vd_index: int = 3, vd_offset: float = VD_OBS_OFFSET,
                 vd_scale: float = VD_OBS_SCALE, stability: bool = True) -> None:
        self.stability = bool(stability)
        self.net = region.torch_module().float()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.logit_tau = float(region.logit_tau)
        self.p_max, self.q_max, self.i_max = limits.p_max, limits.q_max, limits.i_max
        self.weight, self.margin, self.scale = float(weight), float(margin), float(scale)
        self.vd_index, self.vd_offset, self.vd_scale = vd_index, vd_offset, vd_scale

    def __call__(self, obs: th.Tensor, action: th.Tensor) -> th.Tensor:
        """Mean penalty of a batch of observations and normalized actions."""
        # the observation's vd scaling (defaults: cisopt.envs.VD_OBS_OFFSET, VD_OBS_SCALE)
        vd = (self.vd_offset + self.vd_scale * obs[:, self.vd_index]).clamp(min=50.0)
        P = action[:, 0] * self.p_max
        Q = action[:, 1] * self.q_max if action.shape[1] > 1 else th.zeros_like(P)
        pen = th.relu(th.sqrt(P * P + Q * Q + 1e-6) / vd - self.i_max)
        if self.stability:
            logit = self.net(th.stack([vd, P / vd, Q / vd], dim=1))[..., 0]
            pen = pen + th.relu(self.logit_tau + self.margin - logit) / self.scale
        return self.weight * pen.mean()


class SafeTD3(TD3):
    """TD3 that learns from executed actions, with prioritized replay.

    Use it with the default :class:`LayerNormTD3Policy` (pass
    ``policy="LayerNormTD3Policy"`` or the class) and
    ``replay_buffer_class=PrioritizedReplayBuffer`` for the paper's agent;
    with a plain ``ReplayBuffer`` the critic loss is the usual unweighted one.
    ``region_penalty`` (a :class:`RegionPenalty`, default none) adds the
    region-aware term to the actor loss.
    """

    policy_aliases = {**TD3.policy_aliases, "LayerNormTD3Policy": LayerNormTD3Policy}

    def __init__(self, *args: Any, region_penalty: RegionPenalty | None = None,
                 **kwargs: Any) -> None:
        self.region_penalty = region_penalty
        super().__init__(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "region_penalty"]

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
        """Store the action the safety filter executed instead of the raw one."""
        executed = [info.get("action_applied") for info in infos]
        if all(a is not None for a in executed):
            buffer_action = self.policy.scale_action(np.asarray(executed, dtype=np.float32))
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def _actor_params(self) -> list[th.Tensor]:
        return [p for p in self.actor.parameters() if p.requires_grad]

    def _soft_update(self) -> None:
        """Polyak averaging of both target networks in one fused call (SB3's update, batched).

        ``target <- (1 - tau) target + tau online`` for every parameter, then
        the normalization statistics copied (``tau = 1``), as SB3's TD3 does.
        """
        with th.no_grad():
            pairs = [(t, p) for net, tgt in ((self.critic, self.critic_target),
                                             (self.actor, self.actor_target))
                     for t, p in zip(tgt.parameters(), net.parameters(), strict=True)]
            th._foreach_lerp_([t for t, _ in pairs], [p for _, p in pairs], self.tau)
            targets = self.critic_batch_norm_stats_target + self.actor_batch_norm_stats_target
            online = self.critic_batch_norm_stats + self.actor_batch_norm_stats
            for t, p in zip(targets, online, strict=True):
                t.copy_(p)

    # ------------------------------------------------------------- training hooks
    def _optimizers(self) -> list[th.optim.Optimizer]:
        """The optimizers whose learning rate follows the schedule."""
        return [self.actor.optimizer, self.critic.optimizer]

    def _train_extra(self, data: Any, next_actions: th.Tensor, discounts: Any,
                     weights: th.Tensor, losses: dict[str, list[float]]) -> None:
        """After the reward critics' step: train further critics (none here)."""

    def _actor_objective(self, obs: th.Tensor, pi: th.Tensor,
                         losses: dict[str, list[float]]) -> th.Tensor:
        """The actor's loss before the region penalty: TD3's ``-Q1(s, pi(s))``."""
        return -self.critic.q1_forward(obs, pi).mean()

    def _record_train(self, losses: dict[str, list[float]]) -> None:
        """Log the means of one :meth:`train` call's losses (``train/<name>``)."""
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in losses.items():
            if values:
                self.logger.record(f"train/{name}", np.mean(values))

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """TD3 updates with importance-weighted critic loss and priority updates.

        Subclasses change it through the hooks :meth:`_optimizers`,
        :meth:`_train_extra` (more critics, trained on the same batch and
        target actions) and :meth:`_actor_objective`, so every agent shares
        one update loop.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self._optimizers())
        per = isinstance(self.replay_buffer, PrioritizedReplayBuffer)
        losses: dict[str, list[float]] = {"actor_loss": [], "critic_loss": []}
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = getattr(data, "discounts", None)
            discounts = self.gamma if discounts is None else discounts
            with th.no_grad():
                noise = data.actions.clone().data.normal_(0, self.target_policy_noise)
                noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
                next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
                next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q, _ = th.min(next_q, dim=1, keepdim=True)
                target = data.rewards + (1 - data.dones) * discounts * next_q
            current = self.critic(data.observations, data.actions)
            weights = data.weights if per else th.ones_like(target)
            critic_loss = weighted_td_loss(current, target, weights)
            losses["critic_loss"].append(float(critic_loss.item()))
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            self._train_extra(data, next_actions, discounts, weights, losses)
            if per:
                td = (current[0] - target).detach().cpu().numpy()
                self.replay_buffer.update_priorities(data.indices, td)
            if self._n_updates % self.policy_delay == 0:
                actor_params = self._actor_params()
                pi = self.actor(data.observations)
                actor_loss = self._actor_objective(data.observations, pi, losses)
                if self.region_penalty is not None and self.region_penalty.weight > 0:
                    actor_loss = actor_loss + self.region_penalty(data.observations, pi)
                losses["actor_loss"].append(float(actor_loss.item()))
                self.actor.optimizer.zero_grad()
                # only the actor's gradients: no critic gets any from this loss
                actor_loss.backward(inputs=actor_params)
                self.actor.optimizer.step()
                self._soft_update()
        self._record_train(losses)


def weighted_td_loss(current: tuple[th.Tensor, ...], target: th.Tensor,
                     weights: th.Tensor) -> th.Tensor:
    """Sum over the critics of the importance-weighted mean squared TD error."""
    return sum((weights * (q - target) ** 2).mean() for q in current)
