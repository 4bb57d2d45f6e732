r"""Prioritized experience replay (Schaul et al., 2016) for stable-baselines3.

Transition ``i`` is sampled with probability ``P(i) = p_i^alpha / sum_k p_k^alpha``
where ``p_i = |delta_i| + eps`` is its last TD error; new transitions get the
largest priority seen so far. The bias is corrected by importance weights
``w_i = (N P(i))^-beta / max_j w_j`` with ``beta`` annealed linearly from
``beta0`` to 1 over ``beta_steps`` sampled batches. Sampling is stratified:
the total mass is cut into ``batch`` equal segments and one prefix sum is
drawn uniformly in each, then located in a sum tree in ``O(log N)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer

__all__ = ["SumTree", "PrioritizedReplayBuffer", "PrioritizedSamples"]


class SumTree:
    """Binary tree over ``capacity`` leaves where each node holds the sum of its leaves.

    Example:
        >>> t = SumTree(4)
        >>> t.update(np.array([0, 1, 2, 3]), np.array([1.0, 2.0, 3.0, 4.0]))
        >>> t.total, int(t.find(np.array([0.5]))[0]), int(t.find(np.array([6.5]))[0])
        (10.0, 0, 3)
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.capacity = int(capacity)
        size = 1
        while size < capacity:
            size *= 2
        self._size = size
        self._tree = np.zeros(2 * size)

    @property
    def total(self) -> float:
        """Sum of all priorities."""
        return float(self._tree[1])

    def leaves(self, n: int | None = None) -> np.ndarray:
        """The priorities of the first ``n`` leaves (default: all ``capacity``), a copy."""
        n = self.capacity if n is None else min(int(n), self.capacity)
        return self._tree[self._size : self._size + n].copy()

    def update(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``idx`` to ``values`` (>= 0) and refresh their ancestors."""
        idx = np.asarray(idx, dtype=np.int64)
        values = np.asarray(values, dtype=float)
        if np.any(values < 0) or not np.all(np.isfinite(values)):
            raise ValueError("priorities must be finite and >= 0")
        pos = idx + self._size
        self._tree[pos] = values
        if pos.size == 1:  # one new transition: a plain walk up the tree
            tree, node = self._tree, int(pos[0]) // 2
            while node >= 1:
                tree[node] = tree[2 * node] + tree[2 * node + 1]
                node //= 2
            return
        # every leaf is at the same depth, so the ancestors of one level are one level up;
        # a repeated ancestor is assigned the same sum twice (no np.unique needed)
        pos = pos // 2
        while pos.size and pos[0] >= 1:  # none given: nothing to refresh
            self._tree[pos] = self._tree[2 * pos] + self._tree[2 * pos + 1]
            pos //= 2

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """Leaf index ``i`` with ``sum(p[:i]) <= prefix < sum(p[:i+1])`` for each prefix."""
        node = np.ones(len(prefix), dtype=np.int64)
        rest = np.asarray(prefix, dtype=float).copy()
        while node[0] < self._size:
            left = 2 * node
            go_right = rest >= self._tree[left]
            rest = np.where(go_right, rest - self._tree[left], rest)
            node = np.where(go_right, left + 1, left)
        return np.minimum(node - self._size, self.capacity - 1)


class PrioritizedSamples(NamedTuple):
    """A sampled batch with its importance weights and buffer indices."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    weights: th.Tensor
    indices: np.ndarray


class PrioritizedReplayBuffer(ReplayBuffer):
    """stable-baselines3 ``ReplayBuffer`` with proportional prioritization (one env).

    Args:
        buffer_size, observation_space, action_space, device, n_envs: As SB3.
        alpha: Prioritization exponent (0 = uniform).
        beta0: Initial importance-sampling exponent.
        beta_steps: Sampled batches over which beta anneals to 1.
        eps: Added to |TD error| so no transition starves.
    """

    def __init__(self, buffer_size: int, observation_space: Any, action_space: Any,
                 device: Any = "auto", n_envs: int = 1, alpha: float = 0.6,
                 beta0: float = 0.4, beta_steps: int = 100_000, eps: float = 1e-6,
                 **kwargs: Any) -> None:
        if n_envs != 1:
            raise ValueError("PrioritizedReplayBuffer supports one environment")
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs,
                         **kwargs)
        self.alpha, self.beta0, self.beta_steps, self.eps = alpha, beta0, beta_steps, eps
        self.tree = SumTree(self.buffer_size)
        self.max_priority = 1.0
        self.n_sampled = 0

    @property
    def beta(self) -> float:
        """Current importance-sampling exponent."""
        frac = min(1.0, self.n_sampled / max(1, self.beta_steps))
        return self.beta0 + frac * (1.0 - self.beta0)

    def add(self, *args: Any, **kwargs: Any) -> None:
        """Store a transition with the largest priority seen so far."""
        idx = self.pos
        super().add(*args, **kwargs)
        self.tree.update(np.array([idx]), np.array([self.max_priority**self.alpha]))

    def sample_indices(self, batch_size: int, rng: np.random.Generator | None = None
                       ) -> np.ndarray:
        """Stratified proportional sample of buffer indices."""
        rng = rng if rng is not None else np.random.default_rng(
            int(th.randint(0, 2**31 - 1, (1,)).item()))
        total = self.tree.total
        edges = np.linspace(0.0, total, batch_size + 1)
        prefix = rng.uniform(edges[:-1], edges[1:])
        return self.tree.find(prefix)

    def importance_weights(self, idx: np.ndarray) -> np.ndarray:
        """``(N P(i))^-beta`` normalized by the largest weight over the buffer."""
        n = self.size()
        leaves = self.tree.leaves(n)
        probs = leaves / leaves.sum()
        w = (n * probs[idx]) ** (-self.beta)
        w_max = (n * probs[probs > 0].min()) ** (-self.beta)
        return w / w_max

    def sample(self, batch_size: int, env: Any = None) -> PrioritizedSamples:  # type: ignore[override]
        """Sample a batch proportionally to priority, with importance weights."""
        idx = self.sample_indices(batch_size)
        weights = self.importance_weights(idx)
        self.n_sampled += 1
        data = super()._get_samples(idx, env=env)
        return PrioritizedSamples(
            observations=data.observations,
            actions=data.actions,
            next_observations=data.next_observations,
            dones=data.dones,
            rewards=data.rewards,
            discounts=getattr(data, "discounts", None),
            weights=self.to_torch(weights.reshape(-1, 1).astype(np.float32)),
            indices=idx,
        )

    def update_priorities(self, idx: np.ndarray, td_errors: np.ndarray) -> None:
        """New priorities ``|delta| + eps`` for the sampled transitions."""
        p = np.abs(np.asarray(td_errors, dtype=float)).ravel() + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        self.tree.update(idx, p**self.alpha)
