"""Causal baselines: no ESS (the paper's base case) and frequency droop."""

from __future__ import annotations

from typing import Any

import numpy as np

from cisopt.baselines.base import Controller
from cisopt.envs import vd_from_obs
from cisopt.errors import InvalidParameterError

__all__ = ["NoESS", "Droop"]


class NoESS(Controller):
    """The paper's base case: the ESS stays idle (P = Q = 0).

    Example:
        >>> NoESS().act(np.zeros(6)).tolist()
        [0.0, 0.0]
    """

    name = "no-ess"

    def __init__(self, action_dim: int = 2) -> None:
        self.action_dim = int(action_dim)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Zero power."""
        return np.zeros(self.action_dim, dtype=np.float32)


class Droop(Controller):
    r"""Frequency droop as utilities deploy it, with Q-V voltage support.

    ``P = -k_p * df`` (discharge on under-frequency) and
    ``Q = k_q * (vd - v_ref)`` (paper convention: Q < 0 delivers reactive
    power and raises a low PCC voltage), both clipped to the ratings. On the
    paper's very weak grid the Q-V part is what keeps active power
    deliverable (static transfer limit ``Vg^2 / (2X)`` ~ 1.9 kW at Q = 0);
    ``k_q = 0`` gives the P-only droop.

    Args:
        k_p: Frequency droop gain (W/Hz).
        k_q: Voltage droop gain (var/V).
        v_ref: Voltage reference (V, peak phase).
        p_max, q_max: Ratings used to normalize the action (W, var).

    Example:
        >>> d = Droop(k_p=10000.0, k_q=0.0)
        >>> obs = np.array([0, 0, -0.15, 0, 0, 0], dtype=np.float32)  # df = -0.15 Hz
        >>> d.act(obs).round(3).tolist()
        [0.5, 0.0]
    """

    name = "droop"

    def __init__(self, k_p: float = 10_000.0, k_q: float = 100.0, v_ref: float = 155.6,
                 p_max: float = 3000.0, q_max: float = 3000.0) -> None:
        for n, v in (("k_p", k_p), ("k_q", k_q), ("p_max", p_max), ("q_max", q_max)):
            if not (np.isfinite(v) and v >= 0):
                raise InvalidParameterError(f"{n} must be a finite number >= 0; got {v!r}")
        self.k_p, self.k_q, self.v_ref = float(k_p), float(k_q), float(v_ref)
        self.p_max, self.q_max = float(p_max), float(q_max)

    def reset(self, env: Any) -> None:
        """Take the ratings from the environment's limits."""
        lim = getattr(env, "limits", None)
        if lim is not None:
            self.p_max, self.q_max = lim.p_max, lim.q_max

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Droop action from the observation (df in Hz at index 2, scaled vd at 3)."""
        df = float(obs[2])
        vd = float(vd_from_obs(np.asarray(obs, dtype=float)))
        P = -self.k_p * df
        Q = self.k_q * (vd - self.v_ref)
        return np.clip(np.array([P / self.p_max, Q / self.q_max], dtype=np.float32), -1.0, 1.0)
