r"""The stability region object: DNN2 as P(stable | o), the safe set, exports.

``S_tau = {o = (vd, id, iq) : DNN2(o) >= tau}`` (paper eq. safe_set_tau).
DNN2 is a standardized MLP with smooth (tanh) hidden layers ending in one
logit; ``probability = sigmoid(logit)``. The same weights are evaluated

* in numpy (:meth:`StabilityRegion.logit`, :meth:`probability`,
  :meth:`grad_logit` - forward and reverse pass by hand, batched, float64),
* in torch (:meth:`StabilityRegion.torch_logit`, differentiable), and
* in CasADi (:meth:`StabilityRegion.to_casadi`, an ``SX`` expression of the
  weights for the NLP projector).

One versioned ``.npz`` file holds the weights, standardization, ``tau``, the
system parameters the region was trained for, the training configuration,
a hash of the training data and the metrics (:meth:`save`, :meth:`load`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import CisoptError, InputFileError
from cisopt.manifest import json_default, sha256_arrays
from cisopt.model import LABEL_METHODS, LabelResult, VSCParams, as_operating_points, system_of

__all__ = [
    "StabilityRegion",
    "logit_of",
    "RegionFileError",
    "REGION_SCHEMA",
    "default_region_path",
    "load_default_region",
]

REGION_SCHEMA = "cisopt.region/1"
_ACT = {"tanh": (np.tanh, lambda y: 1.0 - y * y)}


def logit_of(p: float) -> float:
    """``log(p / (1 - p))`` of a probability ``p`` in (0, 1): the logit threshold of ``S_p``.

    The one home of this conversion: the safe set ``S_tau`` is ``logit >= logit_of(tau)``.

    Example:
        >>> logit_of(0.5)
        0.0
    """
    if not 0.0 < p < 1.0:
        raise CisoptError(f"tau must be a probability in (0, 1); got {p!r}")
    return math.log(p / (1.0 - p))


class RegionFileError(InputFileError):
    """A region model file is missing, corrupted, or does not match."""


def default_region_path(params: VSCParams | None = None) -> Path:
    """Path of the region model shipped for the system preset of ``params``.

    The paper's system (``params`` None or without elements) ships as
    ``region_default.npz``, another preset ``name`` as ``region_<name>.npz``.
    Raises :class:`RegionFileError` naming the preset when none is shipped.
    """
    name = "paper" if params is None else system_of(params)
    data = Path(str(resources.files("cisopt") / "data"))
    path = data / ("region_default.npz" if name == "paper" else f"region_{name}.npz")
    if not path.is_file():
        shipped = sorted(p.stem.removeprefix("region_") for p in data.glob("region_*.npz"))
        raise RegionFileError(
            f"no region model is shipped for system {name!r} (shipped: "
            f"{', '.join('paper' if s == 'default' else s for s in shipped)}); train one with "
            f"`cisopt train-region --system {name} --output FILE` and pass it with --model FILE"
        )
    return path


@dataclass
class StabilityRegion:
    """DNN2, its threshold and its provenance.

    Attributes:
        weights: Affine layers ``[(W, b), ...]`` input to output (float64,
            ``W`` of shape ``(out, in)``), acting on standardized inputs.
        in_mean, in_std: Input standardization of (vd, id, iq).
        activation: Hidden activation (``"tanh"``).
        tau: Default threshold of the safe set (probability).
        params: System parameters the region was trained for.
        metadata: Training configuration, data hash, metrics.
        dnn1: Optional DNN1 layers and standardization (the paper's surrogate).

    Example:
        >>> region = load_default_region()
        >>> region.is_safe([(171.5, 13.1, -6.3), (171.5, 18.0, -8.7)]).tolist()
        [True, False]
    """

    weights: list[tuple[np.ndarray, np.ndarray]]
    in_mean: np.ndarray
    in_std: np.ndarray
    activation: str = "tanh"
    tau: float = 0.5
    params: VSCParams = field(default_factory=VSCParams)
    metadata: dict[str, Any] = field(default_factory=dict)
    dnn1: dict[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.activation not in _ACT:
            raise CisoptError(f"activation must be one of {sorted(_ACT)}; got {self.activation!r}")
        if not 0.0 < self.tau < 1.0:
            raise CisoptError(f"tau must be a probability in (0, 1); got {self.tau!r}")

    # ------------------------------------------------------------ numpy
    def _forward(
        self, ops: object, *, validate: bool = True
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        o = as_operating_points(ops) if validate else ops
        x = (o - self.in_mean) / self.in_std
        act, _ = _ACT[self.activation]
        hs = []
        h = x
        for W, b in self.weights[:-1]:
            h = act(h @ W.T + b)
            hs.append(h)
        W, b = self.weights[-1]
        return (h @ W.T + b)[:, 0], hs

    def logit(self, ops: object) -> np.ndarray:
        """DNN2 logit ``log(p / (1 - p))`` for ``(n, 3)`` points, shape ``(n,)``."""
        return self._forward(ops)[0]

    def logit_trusted(self, ops: np.ndarray) -> np.ndarray:
        """:meth:`logit` without input validation, for callers that validated already."""
        return self._forward(ops, validate=False)[0]

    def probability(self, ops: object) -> np.ndarray:
        """P(stable) for ``(n, 3)`` points, shape ``(n,)``."""
        z = self.logit(ops)
        return 0.5 * (1.0 + np.tanh(0.5 * z))

    def grad_logit(self, ops: object) -> tuple[np.ndarray, np.ndarray]:
        """``(logit, d logit / d o)`` with the gradient of shape ``(n, 3)``."""
        z, hs = self._forward(ops)
        _, dact = _ACT[self.activation]
        g = np.broadcast_to(self.weights[-1][0], (z.size, self.weights[-1][0].shape[1])).copy()
        for (W, _), h in zip(reversed(self.weights[:-1]), reversed(hs), strict=True):
            g = (g * dact(h)) @ W
        return z, g / self.in_std

    @property
    def logit_tau(self) -> float:
        """``log(tau / (1 - tau))``: the safe set is ``logit >= logit_tau``."""
        return logit_of(self.tau)

    def margin(self, ops: object, tau: float | None = None, *,
               validate: bool = True) -> np.ndarray:
        """DNN2 logit minus ``logit tau``: ``>= 0`` exactly on ``S_tau``, shape ``(n,)``.

        The one implementation of "inside the learned set by how much" (in
        logit units); the projectors, the safety filter's guard, the
        environment's observed margin and ``cisopt label --method dnn2`` call
        it. ``tau`` defaults to the region's; ``validate=False`` skips the
        input checks for callers that validated already.
        """
        lt = self.logit_tau if tau is None else logit_of(float(tau))
        return self._forward(ops, validate=validate)[0] - lt

    def is_safe(self, ops: object, tau: float | None = None) -> np.ndarray:
        """Membership of the safe set ``S_tau`` (default ``tau``: the region's)."""
        return self.margin(ops, tau) >= 0.0

    # ------------------------------------------------------------ torch
    def torch_module(self):
        """A ``torch.nn.Module`` with these weights (float64), ``o -> logit``."""
        import torch
        from torch import nn

        from cisopt.region.nets import StandardizedMLP

        hidden = tuple(W.shape[0] for W, _ in self.weights[:-1])
        net = StandardizedMLP(3, 1, hidden, self.activation).double()
        with torch.no_grad():
            for lin, (W, b) in zip(net.linear_layers(), self.weights, strict=True):
                lin.weight.copy_(torch.as_tensor(W))
                lin.bias.copy_(torch.as_tensor(b))
            net.in_mean.copy_(torch.as_tensor(self.in_mean))
            net.in_std.copy_(torch.as_tensor(self.in_std))
        assert isinstance(net, nn.Module)
        return net.eval()

    def torch_logit(self, ops):
        """Differentiable logit of a ``(n, 3)`` torch tensor (float64)."""
        if not hasattr(self, "_torch_net"):
            self._torch_net = self.torch_module()
        return self._torch_net(ops)[..., 0]

    # ----------------------------------------------------------- casadi
    def to_casadi(self):
        """CasADi ``Function`` ``dnn2_logit(o[3]) -> logit`` built from the weights.

        Returns a function with one 3-vector input and one scalar output; its
        derivatives come from CasADi's algorithmic differentiation.
        """
        try:
            import casadi as ca
        except ImportError as exc:  # pragma: no cover
            raise CisoptError("the CasADi export needs casadi: pip install casadi") from exc
        o = ca.SX.sym("o", 3)
        h = (o - ca.DM(self.in_mean)) / ca.DM(self.in_std)
        for W, b in self.weights[:-1]:
            h = ca.tanh(ca.mtimes(ca.DM(W), h) + ca.DM(b))
        W, b = self.weights[-1]
        z = ca.mtimes(ca.DM(W), h) + ca.DM(b)
        return ca.Function("dnn2_logit", [o], [z], ["o"], ["logit"])

    # ------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write the region as one versioned ``.npz`` file."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "in_mean": self.in_mean,
            "in_std": self.in_std,
        }
        for k, (W, b) in enumerate(self.weights):
            arrays[f"W{k}"] = W
            arrays[f"b{k}"] = b
        if self.dnn1 is not None:
            for k, v in self.dnn1.items():
                arrays[f"dnn1_{k}"] = v
        meta = {
            "schema": REGION_SCHEMA,
            "n_layers": len(self.weights),
            "activation": self.activation,
            "tau": self.tau,
            "params": self.params.to_dict(),
            "metadata": self.metadata,
        }
        meta["weights_sha256"] = sha256_arrays(arrays)
        with path.open("wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta, default=json_default)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, params: VSCParams | None = None) -> StabilityRegion:
        """Read a region file; ``params`` (if given) must match the stored set.

        Raises :class:`RegionFileError` naming the file and what was expected
        when the file is missing, corrupted, of another schema version, or
        trained for other system parameters.
        """
        path = Path(path)
        if not path.is_file():
            raise RegionFileError(f"region model {str(path)!r} does not exist")
        try:
            with np.load(path, allow_pickle=False) as d:
                meta = json.loads(str(d["meta"]))
                arrays = {k: d[k] for k in d.files if k != "meta"}
        except Exception as exc:  # zipfile, JSON, key errors: all mean corrupted
            raise RegionFileError(
                f"region model {str(path)!r} is corrupted or not a cisopt region file "
                f"({type(exc).__name__}: {exc})"
            ) from None
        if meta.get("schema") != REGION_SCHEMA:
            raise RegionFileError(
                f"region model {str(path)!r} has schema {meta.get('schema')!r}; "
                f"this cisopt reads {REGION_SCHEMA!r} (retrain with `cisopt train-region`)"
            )
        if meta.get("weights_sha256") != sha256_arrays(arrays):
            raise RegionFileError(
                f"region model {str(path)!r} is corrupted: its weights do not match "
                "their recorded SHA-256"
            )
        stored = VSCParams.from_dict(meta["params"])
        if params is not None and params != stored:
            diff = {
                k: (v, getattr(params, k))
                for k, v in stored.to_dict().items()
                if getattr(params, k) != v
            }
            detail = ", ".join(f"{k}: file {a!r} vs requested {b!r}" for k, (a, b) in diff.items())
            raise RegionFileError(
                f"region model {str(path)!r} was trained for other system parameters "
                f"({detail}); train one for these with `cisopt train-region`"
            )
        n = int(meta["n_layers"])
        weights = [(arrays[f"W{k}"], arrays[f"b{k}"]) for k in range(n)]
        dnn1 = {k[5:]: v for k, v in arrays.items() if k.startswith("dnn1_")} or None
        return cls(
            weights=weights,
            in_mean=arrays["in_mean"],
            in_std=arrays["in_std"],
            activation=meta["activation"],
            tau=float(meta["tau"]),
            params=stored,
            metadata=meta.get("metadata", {}),
            dnn1=dnn1,
        )


def load_default_region(params: VSCParams | None = None) -> StabilityRegion:
    """The region model shipped with cisopt for the preset of ``params``."""
    return StabilityRegion.load(default_region_path(params), params)




def _label_dnn2(ops: np.ndarray, model: Any, *, region: StabilityRegion | None = None,
                tau: float | None = None) -> LabelResult:
    """Label method ``dnn2``: membership of the learned ``S_tau`` (margin in logit units).

    ``region`` defaults to the one shipped for the model's system, ``tau`` to
    the region's. Extra column ``probability`` (DNN2's P(stable)).
    """
    region = region if region is not None else load_default_region(model.params)
    m = region.margin(ops, tau)
    return LabelResult("dnn2", ops, m >= 0.0, m, {"probability": region.probability(ops)},
                       "(logit - logit tau)")


LABEL_METHODS.register("dnn2", _label_dnn2)
LABEL_METHODS.seal_builtins()  # dnn2 is a built-in too
