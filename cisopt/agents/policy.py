"""Trained policies as small, dependency-free files, and the shipped default agents.

A trained Safe-TD3 ``model.zip`` holds the actor, the twin critics, their
targets and the optimizer states (about 6 MB). Evaluation needs the actor
alone, so :func:`save_policy` writes its weights as a plain ``.npz`` (no
pickle) with a JSON header - layer count, dimensions, the projector it was
trained behind and its training configuration - and :class:`Policy`
evaluates it in numpy. The deterministic action equals stable-baselines3's
``model.predict(obs, deterministic=True)`` (tested).

The file's SHA-256 (schema :data:`SCHEMA`) covers every array with its name,
dtype and shape and every header field (:func:`cisopt.manifest.content_sha256`);
:func:`load_policy` recomputes it from what it read, checks the structure and
the values (float32, finite, consistent shapes, ``obs_dim``/``action_dim``
equal to the weights') and refuses anything else with
:class:`PolicyFileError` naming the file and the reason in one line.
:attr:`Policy.sha256` is the hash of the loaded content: what a manifest
records.

The package ships the agents of each training setup under
``cisopt/data/agents/<name>/``: one run per training seed in
``seed-<k>/`` (``policy.npz``, ``training_log.csv``, ``manifest.json``),
or a single run at the folder's top level; :func:`shipped_agents` lists
them, :func:`shipped_seeds` their seeds, :func:`seed_policies` the files
and :func:`load_shipped_policy` loads one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import CisoptError, InputFileError, InvalidParameterError, did_you_mean
from cisopt.manifest import (
    canonical_json,
    check_file_arrays,
    content_sha256,
    read_hashed_npz,
    write_hashed_npz,
)

__all__ = ["Policy", "save_policy", "load_policy", "shipped_agents", "load_shipped_policy",
           "shipped_seeds", "seed_policies", "agents_dir", "SCHEMA", "PolicyFileError"]

SCHEMA = "cisopt.policy/2"
_HEADER_FIELDS = ("schema", "n_layers", "projector", "obs_dim", "action_dim", "config")
_MAX_LAYERS = 64


class PolicyFileError(InputFileError):
    """A policy file is missing, corrupted, tampered with, or does not hold a valid policy."""


class _MissingPolicyFile(PolicyFileError, FileNotFoundError):
    """A policy file that does not exist (also a ``FileNotFoundError``)."""


def agents_dir(system: str = "paper") -> Path:
    """Folder of the agents shipped for ``system`` (the paper's at the top level)."""
    root = Path(__file__).resolve().parent.parent / "data" / "agents"
    return root if system == "paper" else root / system


def _names(i: int, last: bool) -> tuple[str, ...]:
    return tuple(f"{k}{i}" for k in (("W", "b") if last else ("W", "b", "g", "beta")))


class Policy:
    """A LayerNorm-MLP actor evaluated in numpy.

    Args:
        layers: ``[(W, b, ln_gain, ln_bias), ...]`` for each hidden layer and
            ``(W, b)`` for the output layer (``W`` of shape ``(out, in)``).
            The weights are held as float32 (what a policy file stores) and
            evaluated in float64.
        meta: Header: ``projector``, ``config`` (``obs_dim``, ``action_dim``
            follow from the weights).

    Raises:
        InvalidParameterError: Layers of the wrong count or shape, or
            non-finite weights.
    """

    def __init__(self, layers: list[tuple[np.ndarray, ...]], meta: dict[str, Any]) -> None:
        layers = list(layers)
        if not 1 <= len(layers) <= _MAX_LAYERS:
            raise InvalidParameterError(
                f"a policy has 1 to {_MAX_LAYERS} layers; got {len(layers)}")
        checked, n_in = [], None
        for i, layer in enumerate(layers):
            names = _names(i, i == len(layers) - 1)
            if len(layer) != len(names):
                raise InvalidParameterError(
                    f"layer {i} must hold {', '.join(names)}; got {len(layer)} arrays")
            arrs = tuple(np.asarray(a, dtype=np.float32).astype(np.float64) for a in layer)
            W = arrs[0]
            if W.ndim != 2 or min(W.shape) < 1 or (n_in is not None and W.shape[1] != n_in):
                raise InvalidParameterError(
                    f"{names[0]} has shape {W.shape}; it must be (out, "
                    f"{'in' if n_in is None else n_in})")
            for name, a in zip(names[1:], arrs[1:], strict=True):
                if a.shape != (W.shape[0],):
                    raise InvalidParameterError(
                        f"{name} has shape {a.shape}; it must be ({W.shape[0]},)")
            for name, a in zip(names, arrs, strict=True):
                if not np.all(np.isfinite(a)):
                    raise InvalidParameterError(f"{name} holds a non-finite value (NaN or inf)")
            checked.append(arrs)
            n_in = W.shape[0]
        self.layers = checked
        self.meta = dict(meta)
        self.obs_dim = int(self.layers[0][0].shape[1])
        self.action_dim = int(self.layers[-1][0].shape[0])

    @property
    def projector(self) -> str:
        """Projector the policy was trained behind (``"none"`` for unfiltered)."""
        return str(self.meta.get("projector", "none"))

    @property
    def config(self) -> dict[str, Any]:
        """The training configuration recorded with the policy (``{}`` if none)."""
        cfg = self.meta.get("config")
        return cfg if isinstance(cfg, dict) else {}

    def _content(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The header and the arrays of the policy's file (hashed as a whole)."""
        arrays: dict[str, np.ndarray] = {}
        for i, layer in enumerate(self.layers):
            for name, a in zip(_names(i, i == len(self.layers) - 1), layer, strict=True):
                arrays[name] = a.astype(np.float32)
        header = {"schema": SCHEMA, "n_layers": len(self.layers), "projector": self.projector,
                  "obs_dim": self.obs_dim, "action_dim": self.action_dim,
                  "config": self.config}
        return header, arrays

    @property
    def sha256(self) -> str:
        """SHA-256 of the policy's whole content (:func:`cisopt.manifest.content_sha256`).

        Every weight array with its name, dtype and shape, and every header
        field (layer count, dimensions, projector, training configuration).
        For a policy from :func:`load_policy` it is the hash computed from the
        file as read: what manifests record.
        """
        return content_sha256(*self._content())

    def save(self, path: str | Path) -> Path:
        """Write the policy to exactly ``path`` (a compressed ``.npz``, see :func:`load_policy`)."""
        path = Path(path)
        header, arrays = self._content()
        write_hashed_npz(path, "header", header, arrays, compressed=True)
        return path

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
    """Write the actor of a trained Safe-TD3 ``model`` to exactly ``path`` (``.npz``)."""
    return Policy(_actor_layers(model), {"projector": projector, "config": config or {}}).save(path)


def load_policy(path: str | Path) -> Policy:
    """Load a policy written by :func:`save_policy` or :meth:`Policy.save`.

    Raises :class:`PolicyFileError` (a ``FileNotFoundError`` too when the
    file does not exist), in one line naming the file and the reason, for a
    missing file, a directory, an unreadable file (truncated, corrupted, not
    an ``.npz``), another schema version, content that does not match its
    recorded SHA-256 (any array or header field edited), or invalid content
    (arrays missing, extra, not float32, of inconsistent shapes or
    non-finite; ``obs_dim``/``action_dim``/``n_layers`` that do not match the
    weights; a header field of the wrong type). A file that passes is
    self-consistent; its :attr:`Policy.sha256` is computed from what was read.
    """
    path = Path(path)
    name = f"policy file {str(path)!r}"
    header, arrays, sha = read_hashed_npz(
        path, "header", schema=SCHEMA, what="policy file", error=PolicyFileError,
        missing_error=_MissingPolicyFile, header_fields=_HEADER_FIELDS,
        old_schema_hint=(" (an older cisopt's format, whose hash does not cover dtypes and the "
                         "header; export it again from its model.zip with "
                         "cisopt.agents.save_policy, or retrain with `cisopt train-agent`)"))

    def invalid(reason: str) -> PolicyFileError:
        return PolicyFileError(f"{name} is invalid: {reason}")

    for key in ("n_layers", "obs_dim", "action_dim"):
        v = header[key]
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            raise invalid(f"{key} must be a positive integer; got {v!r}")
    n = header["n_layers"]
    if n > _MAX_LAYERS:
        raise invalid(f"n_layers must be at most {_MAX_LAYERS}; got {n}")
    if not (isinstance(header["projector"], str) and header["projector"]):
        raise invalid(f"projector must be a non-empty string; got {header['projector']!r}")
    cfg = header["config"]
    if not isinstance(cfg, dict):
        raise invalid(f"config must be a table; got {cfg!r}")
    if cfg.get("system") is not None and not isinstance(cfg["system"], str):
        raise invalid(f"config.system must be a system name; got {cfg['system']!r}")
    wanted = [_names(i, i == n - 1) for i in range(n)]
    check_file_arrays(invalid, arrays, {k for names in wanted for k in names},
                      dtype=np.float32, what="policy", context=f"for n_layers = {n}")
    try:
        policy = Policy([tuple(arrays[k] for k in names) for names in wanted], header)
    except CisoptError as exc:
        raise invalid(str(exc)) from None
    if (policy.obs_dim, policy.action_dim) != (header["obs_dim"], header["action_dim"]):
        raise invalid(f"header says {header['obs_dim']} observations -> "
                      f"{header['action_dim']} actions; the weights map {policy.obs_dim} -> "
                      f"{policy.action_dim}")
    if policy.sha256 != sha:
        fields = [k for k in _HEADER_FIELDS
                  if canonical_json(policy._content()[0][k]) != canonical_json(header[k])]
        raise invalid(f"header field(s) {fields} are not in the form cisopt writes")
    return policy


def seed_policies(location: str | Path) -> list[tuple[int, Path]]:
    """The policy files of one agent, by training seed, sorted by seed.

    ``location`` is a policy file (one seed: its configuration's ``seed``)
    or an agent folder holding either ``seed-<k>/policy.npz`` (several
    seeds, as ``cisopt train-agent --seeds`` writes them) or ``policy.npz``
    (one). An empty list when there is none; the files are not opened
    except to read a single file's seed.
    """
    loc = Path(location)
    if loc.is_file():
        return [(int(load_policy(loc).config.get("seed", 0)), loc)]
    found = []
    for p in loc.glob("seed-*/policy.npz"):
        k = p.parent.name[len("seed-"):]
        if k.isdigit():
            found.append((int(k), p))
    if found:
        return sorted(found)
    one = loc / "policy.npz"
    return [(int(load_policy(one).config.get("seed", 0)), one)] if one.is_file() else []


def shipped_agents(system: str = "paper") -> list[str]:
    """Names of the agents shipped in the package for ``system`` (trained on it)."""
    d = agents_dir(system)
    if not d.is_dir():
        return []
    return sorted(p.name for p in d.iterdir() if p.is_dir() and (
        (p / "policy.npz").is_file() or any(p.glob("seed-*/policy.npz"))))


def shipped_seeds(name: str, system: str = "paper") -> list[int]:
    """Training seeds of the agent ``name`` shipped for ``system``."""
    _check_shipped(name, system)
    return [k for k, _ in seed_policies(agents_dir(system) / name)]


def _check_shipped(name: str, system: str) -> None:
    names = shipped_agents(system)
    if name not in names:
        raise InvalidParameterError(
            f"no shipped agent {name!r} for system {system!r}{did_you_mean(name, names)}; "
            f"shipped: {', '.join(names) or 'none'}")


def load_shipped_policy(name: str, system: str = "paper", seed: int | None = None) -> Policy:
    """Load the agent ``name`` shipped for ``system`` (see :func:`shipped_agents`).

    ``seed``: which training seed (:func:`shipped_seeds`); default the lowest.
    """
    _check_shipped(name, system)
    runs = dict(seed_policies(agents_dir(system) / name))
    if seed is None:
        seed = min(runs)
    if seed not in runs:
        raise InvalidParameterError(
            f"seed must be a shipped training seed of {name!r} ({', '.join(map(str, runs))}); "
            f"got {seed!r}")
    return load_policy(runs[seed])
