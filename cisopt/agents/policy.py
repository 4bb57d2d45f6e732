"""Trained policies as small, dependency-free files, and the shipped default agents.

A trained Safe-TD3 ``model.zip`` holds the actor, the twin critics, their
targets and the optimizer states (about 6 MB). Evaluation needs the actor
alone, so :func:`save_policy` writes its weights as a plain ``.npz`` (no
pickle) with a JSON header - layer sizes, the projector it was trained
behind, its training configuration and a SHA-256 of the weights - and
:class:`Policy` evaluates it in numpy. The deterministic action equals
stable-baselines3's ``model.predict(obs, deterministic=True)`` (tested).

The package ships one policy per training setup under
``cisopt/data/agents/<name>/`` (``policy.npz``, ``training_log.csv``,
``manifest.json``); :func:`shipped_agents` lists them and
:func:`load_shipped_policy` loads one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.manifest import sha256_arrays

__all__ = ["Policy", "save_policy", "load_policy", "shipped_agents", "load_shipped_policy",
           "agents_dir", "SCHEMA"]

SCHEMA = "cisopt.policy/1"


def agents_dir(system: str = "paper") -> Path:
    """Folder of the agents shipped for ``system`` (the paper's at the top level)."""
    root = Path(__file__).resolve().parent.parent / "data" / "agents"
    return root if system == "paper" else root / system


class Policy:
    """A LayerNorm-MLP actor evaluated in numpy.

    Args:
        layers: ``[(W, b, ln_gain, ln_bias), ...]`` for each hidden layer and
            ``(W, b)`` for the output layer (``W`` of shape ``(out, in)``).
        meta: Header: ``obs_dim``, ``action_dim``, ``projector``, ``config``.
    """

    def __init__(self, layers: list[tuple[np.ndarray, ...]], meta: dict[str, Any]) -> None:
        self.layers = [tuple(np.asarray(a, dtype=np.float64) for a in layer) for layer in layers]
        self.meta = dict(meta)
        self.obs_dim = int(self.layers[0][0].shape[1])
        self.action_dim = int(self.layers[-1][0].shape[0])

    @property
    def projector(self) -> str:
        """Projector the policy was trained behind (``"none"`` for unfiltered)."""
        return str(self.meta.get("projector", "none"))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action(s) in [-1, 1] for one observation or a batch."""
        x = np.asarray(obs, dtype=np.float32).astype(np.float64)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.shape[1] != self.obs_dim:
            raise InvalidParameterError(
                f"observation must have {self.obs_dim} entries; got {x.shape[1]}")
        for W, b, g, beta in self.layers[:-1]:
            x = x @ W.T + b
            mu = x.mean(axis=1, keepdims=True)
            var = x.var(axis=1, keepdims=True)
            x = (x - mu) / np.sqrt(var + 1e-5) * g + beta
            x = np.maximum(x, 0.0)
        W, b = self.layers[-1]
        a = np.tanh(x @ W.T + b).astype(np.float32)
        return a[0] if single else a


def _actor_layers(model: Any) -> list[tuple[np.ndarray, ...]]:
    """Extract ``Linear``/``LayerNorm`` weights from a Safe-TD3 actor."""
    from torch import nn

    mods = list(model.policy.actor.mu)
    layers, k = [], 0
    while k < len(mods):
        m = mods[k]
        if isinstance(m, nn.Linear):
            W = m.weight.detach().cpu().numpy()
            b = m.bias.detach().cpu().numpy()
            if k + 1 < len(mods) and isinstance(mods[k + 1], nn.LayerNorm):
                ln = mods[k + 1]
                layers.append((W, b, ln.weight.detach().cpu().numpy(),
                               ln.bias.detach().cpu().numpy()))
                k += 3  # Linear, LayerNorm, ReLU
                continue
            layers.append((W, b))
        k += 1
    if len(layers[-1]) != 2 or any(len(layer) != 4 for layer in layers[:-1]):
        raise ValueError("actor is not a LayerNorm MLP (cisopt's LayerNormTD3Policy)")
    return layers


def save_policy(model: Any, path: str | Path, *, projector: str,
                config: dict[str, Any] | None = None) -> Path:
    """Write the actor of a trained Safe-TD3 ``model`` to ``path`` (``.npz``)."""
    layers = _actor_layers(model)
    arrays: dict[str, np.ndarray] = {}
    for i, layer in enumerate(layers):
        for name, a in zip(("W", "b", "g", "beta"), layer, strict=False):
            arrays[f"{name}{i}"] = np.asarray(a, dtype=np.float32)
    meta = {"schema": SCHEMA, "n_layers": len(layers), "projector": projector,
            "obs_dim": int(layers[0][0].shape[1]), "action_dim": int(layers[-1][0].shape[0]),
            "config": config or {}, "sha256": sha256_arrays(arrays)}
    path = Path(path)
    np.savez_compressed(path, header=np.array(json.dumps(meta, default=str)), **arrays)
    return path


def load_policy(path: str | Path) -> Policy:
    """Load a policy written by :func:`save_policy` (checks schema and SHA-256)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file not found: {path}")
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["header"]))
        arrays = {k: z[k] for k in z.files if k != "header"}
    if meta.get("schema") != SCHEMA:
        raise ValueError(f"{path}: schema {meta.get('schema')!r}, expected {SCHEMA!r}")
    if sha256_arrays(arrays) != meta.get("sha256"):
        raise ValueError(f"{path}: weights do not match their SHA-256 (file corrupted)")
    n = int(meta["n_layers"])
    layers = []
    for i in range(n):
        keys = ("W", "b", "g", "beta") if i < n - 1 else ("W", "b")
        layers.append(tuple(arrays[f"{k}{i}"] for k in keys))
    return Policy(layers, meta)


def shipped_agents(system: str = "paper") -> list[str]:
    """Names of the agents shipped in the package for ``system`` (trained on it)."""
    d = agents_dir(system)
    return sorted(p.parent.name for p in d.glob("*/policy.npz")) if d.is_dir() else []


def load_shipped_policy(name: str, system: str = "paper") -> Policy:
    """Load the agent ``name`` shipped for ``system`` (see :func:`shipped_agents`)."""
    names = shipped_agents(system)
    if name not in names:
        raise InvalidParameterError(
            f"no shipped agent {name!r} for system {system!r}{did_you_mean(name, names)}; "
            f"shipped: {', '.join(names) or 'none'}")
    return load_policy(agents_dir(system) / name / "policy.npz")
