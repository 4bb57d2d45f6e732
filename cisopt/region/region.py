r"""The stability region object: DNN2 as P(stable | o), the safe set, exports.

``S_tau = {o = (vd, id, iq) in D : DNN2(o) >= tau}`` (paper eq. safe_set_tau),
with ``D`` the *domain*: the box of operating points DNN2 was trained on
(:attr:`StabilityRegion.domain`, from the training configuration's
``vd_range``, ``id_range``, ``iq_range``). Outside its domain the learned set
admits nothing: :meth:`StabilityRegion.margin` is ``-inf`` there, so every
caller that asks ``margin >= 0`` (the projectors, the safety filter's guard,
the environment) treats an out-of-domain point as not admissible. DNN2 is a
standardized MLP with smooth (tanh) hidden layers ending in one logit;
``probability = sigmoid(logit)``. The same weights are evaluated

* in numpy (:meth:`StabilityRegion.logit`, :meth:`probability`,
  :meth:`grad_logit` - forward and reverse pass by hand, batched, float64),
* in torch (:meth:`StabilityRegion.torch_logit`, differentiable), and
* in CasADi (:meth:`StabilityRegion.to_casadi`, an ``SX`` expression of the
  weights for the NLP projector).

These are the raw network: they are defined everywhere, but they are no
safety statement outside the domain (:meth:`margin` is).

One versioned ``.npz`` file (schema :data:`REGION_SCHEMA`) holds the weights,
standardization, ``tau``, the domain, the system parameters the region was
trained for and the metadata (training configuration, a hash of the training
data, the metrics) (:meth:`save`, :meth:`load`). Its SHA-256 covers all of it,
every array with its name, dtype and shape and every header field
(:func:`cisopt.manifest.content_sha256`); :attr:`StabilityRegion.sha256` is
that hash of the region's content, which for a loaded region is the hash
computed from the file as read.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import CisoptError, InputFileError
from cisopt.manifest import (
    canonical_json,
    check_file_arrays,
    content_sha256,
    read_hashed_npz,
    write_hashed_npz,
)
from cisopt.model import LABEL_METHODS, LabelResult, VSCParams, as_operating_points, system_of

__all__ = [
    "StabilityRegion",
    "logit_of",
    "RegionFileError",
    "REGION_SCHEMA",
    "DEFAULT_DOMAIN",
    "default_region_path",
    "load_default_region",
    "GridAdaptiveRegion",
    "ADAPTIVE_SCHEMA",
    "REGION_KINDS",
    "load_region",
]

REGION_SCHEMA = "cisopt.region/2"
#: Schema of a grid-adaptive region file (DNN2 with the grid inductance as an input).
ADAPTIVE_SCHEMA = "cisopt.region-adaptive/1"
_ADAPTIVE_FIELDS = ("schema", "n_layers", "activation", "tau", "params", "domain", "grid",
                    "metadata")
_ACT = {"tanh": (np.tanh, lambda y: 1.0 - y * y)}

#: The training box of the default :class:`~cisopt.region.RegionTrainConfig`:
#: ``((vd_lo, vd_hi), (id_lo, id_hi), (iq_lo, iq_hi))`` in V, A, A.
DEFAULT_DOMAIN: tuple[tuple[float, float], ...] = ((100.0, 200.0), (-20.0, 20.0), (-20.0, 20.0))
_AXES = ("vd", "id", "iq")
_HEADER_FIELDS = ("schema", "n_layers", "activation", "tau", "params", "domain", "metadata")
_DNN1_NAME = re.compile(r"(W|b)\d{1,3}|in_mean|in_std|out_mean|out_std")
_MAX_LAYERS = 64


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
    """A region model file is missing, corrupted, tampered with, or does not match."""


def _is_real(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def _check_domain(domain: object) -> tuple[tuple[float, float], ...]:
    """``domain`` as three ``(lo, hi)`` float pairs; raises :class:`CisoptError` if malformed."""
    try:
        pairs = tuple(tuple(pair) for pair in domain)  # type: ignore[union-attr]
    except TypeError:
        pairs = ()
    if len(pairs) != 3 or any(len(p) != 2 or not all(_is_real(v) for v in p) for p in pairs):
        raise CisoptError("domain must be three (low, high) pairs for vd, id, iq; "
                          f"got {domain!r}")
    out = tuple((float(lo), float(hi)) for lo, hi in pairs)
    for axis, (lo, hi) in zip(_AXES, out, strict=True):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise CisoptError(f"domain {axis} must be finite [low, high] with low < high; "
                              f"got [{lo!r}, {hi!r}]")
    if out[0][0] <= 0.0:
        raise CisoptError(f"domain vd must lie above 0 V; got [{out[0][0]!r}, {out[0][1]!r}]")
    return out


def _finite_float64(name: str, a: object, ndim: int) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != ndim:
        raise CisoptError(f"{name} must be {ndim}-D; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CisoptError(f"{name} holds a non-finite value (NaN or inf)")
    return arr


#: The region models shipped for the paper's system beside the nominal one
#: (``region_<kind>.npz``): see :func:`default_region_path`.
REGION_KINDS = ("nominal", "margin", "robust", "adaptive")


def default_region_path(params: VSCParams | None = None, *, kind: str = "nominal") -> Path:
    """Path of the region model shipped for the system preset of ``params``.

    The paper's system (``params`` None or without elements) ships as
    ``region_default.npz``, another preset ``name`` as ``region_<name>.npz``.
    For the paper's system ``kind`` picks one of :data:`REGION_KINDS`:
    ``"nominal"`` (the default), ``"margin"`` (stable with a decay-rate
    margin), ``"robust"`` (stable for every grid of the uncertainty range) or
    ``"adaptive"`` (the grid inductance as an input), shipped as
    ``region_<kind>.npz``. Raises :class:`RegionFileError` naming the preset
    when none is shipped.
    """
    name = "paper" if params is None else system_of(params)
    data = Path(str(resources.files("cisopt") / "data"))
    if kind not in REGION_KINDS:
        raise RegionFileError(f"kind must be one of {REGION_KINDS}; got {kind!r}")
    if kind != "nominal":
        if name != "paper":
            raise RegionFileError(f"a {kind} region is shipped for the paper's system only; "
                                  f"got system {name!r}")
        return data / f"region_{kind}.npz"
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
    """DNN2, its threshold, its domain and its provenance.

    Attributes:
        weights: Affine layers ``[(W, b), ...]`` input to output (float64,
            ``W`` of shape ``(out, in)``), acting on standardized inputs.
        in_mean, in_std: Input standardization of (vd, id, iq) (``in_std > 0``).
        activation: Hidden activation (``"tanh"``).
        tau: Default threshold of the safe set (probability in (0, 1)).
        params: System parameters the region was trained for.
        metadata: Training configuration, data hash, metrics.
        dnn1: Optional DNN1 layers and standardization (the paper's surrogate).
        domain: The box DNN2 was trained on, ``((vd_lo, vd_hi), (id_lo, id_hi),
            (iq_lo, iq_hi))`` in V, A, A (default :data:`DEFAULT_DOMAIN`, the
            default training box); outside it the learned set admits nothing.

    Construction checks the content (finite float64 weights of consistent
    shapes ending in one logit, ``in_std > 0``, ``tau`` in (0, 1), a known
    activation, a well-formed domain) and raises :class:`CisoptError` with
    the reason.

    Example:
        >>> region = load_default_region()
        >>> region.is_safe([(171.5, 13.1, -6.3), (171.5, 18.0, -8.7)]).tolist()
        [True, False]
        >>> region.in_domain([(171.5, 13.1, -6.3), (90.0, 13.1, -6.3)]).tolist()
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
    domain: tuple[tuple[float, float], ...] = DEFAULT_DOMAIN

    def __post_init__(self) -> None:
        if not isinstance(self.activation, str) or self.activation not in _ACT:
            raise CisoptError(f"activation must be one of {sorted(_ACT)}; got {self.activation!r}")
        if not (_is_real(self.tau) and 0.0 < float(self.tau) < 1.0):
            raise CisoptError(f"tau must be a probability in (0, 1); got {self.tau!r}")
        self.tau = float(self.tau)
        self.domain = _check_domain(self.domain)
        if not isinstance(self.params, VSCParams):
            raise CisoptError(f"params must be VSCParams; got {type(self.params).__name__}")
        if not isinstance(self.metadata, dict):
            raise CisoptError(f"metadata must be a dict; got {type(self.metadata).__name__}")
        layers = list(self.weights)
        if not 1 <= len(layers) <= _MAX_LAYERS:
            raise CisoptError(f"weights must hold 1 to {_MAX_LAYERS} layers; got {len(layers)}")
        weights, n_in = [], 3
        for k, layer in enumerate(layers):
            if len(layer) != 2:
                raise CisoptError(f"layer {k} must be a pair (W{k}, b{k})")
            W = _finite_float64(f"W{k}", layer[0], 2)
            b = _finite_float64(f"b{k}", layer[1], 1)
            if W.shape[1] != n_in or W.shape[0] < 1 or b.shape != (W.shape[0],):
                raise CisoptError(
                    f"W{k} has shape {W.shape} and b{k} {b.shape}; layer {k} must map {n_in} "
                    f"inputs: W{k} of shape (out, {n_in}) and b{k} of shape (out,)")
            weights.append((W, b))
            n_in = W.shape[0]
        if n_in != 1:
            raise CisoptError(f"the last layer must give one logit; W{len(layers) - 1} gives "
                              f"{n_in} outputs")
        self.weights = weights
        self.in_mean = _finite_float64("in_mean", self.in_mean, 1)
        self.in_std = _finite_float64("in_std", self.in_std, 1)
        if self.in_mean.shape != (3,) or self.in_std.shape != (3,):
            raise CisoptError(f"in_mean and in_std must have shape (3,); got "
                              f"{self.in_mean.shape} and {self.in_std.shape}")
        if not np.all(self.in_std > 0.0):
            raise CisoptError(f"in_std must be > 0 (a scale); got {self.in_std.tolist()}")
        if self.dnn1 is not None:
            if not isinstance(self.dnn1, dict):
                raise CisoptError(f"dnn1 must be a dict of arrays; got {type(self.dnn1).__name__}")
            dnn1 = {}
            for k, v in self.dnn1.items():
                if not (isinstance(k, str) and _DNN1_NAME.fullmatch(k)):
                    raise CisoptError(f"unknown DNN1 array {k!r}")
                dnn1[k] = _finite_float64(f"dnn1_{k}", v, np.ndim(v))
            self.dnn1 = dnn1

    # ----------------------------------------------------------- domain
    def in_domain(self, ops: object) -> np.ndarray:
        """Whether each of ``(n, 3)`` points lies in the training box (closed), shape ``(n,)``."""
        return self._inside(as_operating_points(ops))

    def _inside(self, o: np.ndarray) -> np.ndarray:
        cached = self.__dict__.get("_box")
        if cached is None or cached[0] is not self.domain:  # domain reassigned: rebuild
            box = np.asarray(self.domain, dtype=np.float64)
            cached = self.__dict__["_box"] = (self.domain, box[:, 0].copy(), box[:, 1].copy(),
                                              box.tolist())
        _, lo, hi, pairs = cached
        if o.shape == (1, 3):  # one point: Python floats
            return np.array([self._inside_one(o[0].tolist(), pairs)])
        return ((o >= lo) & (o <= hi)).all(axis=1)

    @staticmethod
    def _inside_one(x: list[float], pairs: list[list[float]]) -> bool:
        return (pairs[0][0] <= x[0] <= pairs[0][1] and pairs[1][0] <= x[1] <= pairs[1][1]
                and pairs[2][0] <= x[2] <= pairs[2][1])

    # ------------------------------------------------------------ numpy
    def _forward(
        self, ops: object, *, validate: bool = True
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        o = as_operating_points(ops) if validate else ops
        act, _ = _ACT[self.activation]
        layers = self.folded_layers()
        hs = []
        h = o
        for WT, b in layers[:-1]:
            h = act(h @ WT + b)
            hs.append(h)
        WT, b = layers[-1]
        return (h @ WT + b)[:, 0], hs

    def folded_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The affine layers with the input standardization folded in: ``[(W.T, b), ...]``.

        ``W0 / in_std`` and ``b0 - (W0 / in_std) in_mean`` for the first layer
        (so ``logit(o) = ... act(o @ W0f.T + b0f) ...`` on raw (vd, id, iq)),
        the others as stored; transposed and contiguous. The one folding of
        the package: :meth:`logit` and the projectors' lean evaluations
        (:class:`~cisopt.projection.rays.RayNet`, the qp's
        :class:`~cisopt.projection.qp.LeanDNN2`) use it. Built once per set of
        arrays (a region's arrays are not modified in place; reassigning
        ``weights``, ``in_mean`` or ``in_std`` rebuilds it).
        """
        key = (id(self.weights), id(self.in_mean), id(self.in_std))
        cached = self.__dict__.get("_folded_cache")
        if cached is None or cached[0] != key:
            (W0, b0), *rest = self.weights
            W0f = W0 / self.in_std
            layers = [(np.ascontiguousarray(W0f.T), b0 - W0f @ self.in_mean)]
            layers += [(np.ascontiguousarray(W.T), b) for W, b in rest]
            cached = self.__dict__["_folded_cache"] = (key, layers)
        return cached[1]

    def _logit_one(self, x: np.ndarray) -> float:
        """The logit of one raw point ``x`` (3,), by matrix-vector products.

        :meth:`_forward`'s network on the control loop's case (one point), a
        third cheaper than a batch of one; equal to it to round-off (the
        products sum in another order).
        """
        act = _ACT[self.activation][0]
        key = (id(self.weights), id(self.in_mean), id(self.in_std))
        cached = self.__dict__.get("_point_cache")
        if cached is None or cached[0] != key:
            layers = [(np.ascontiguousarray(WT.T), b) for WT, b in self.folded_layers()]
            W, b = layers[-1]
            cached = self.__dict__["_point_cache"] = (
                key, layers[:-1], np.ascontiguousarray(W[0]), float(b[0]))
        _, hidden, w_out, b_out = cached
        h = x
        for W, b in hidden:
            h = act(W @ h + b)
        return float(w_out @ h) + b_out

    def logit(self, ops: object) -> np.ndarray:
        """DNN2 logit ``log(p / (1 - p))`` for ``(n, 3)`` points, shape ``(n,)``.

        The raw network output, defined everywhere; outside :attr:`domain` it
        is an extrapolation and no safety statement (use :meth:`margin`).
        """
        return self._forward(ops)[0]

    def logit_trusted(self, ops: np.ndarray) -> np.ndarray:
        """:meth:`logit` without input validation, for callers that validated already."""
        return self._forward(ops, validate=False)[0]

    def probability(self, ops: object) -> np.ndarray:
        """P(stable) for ``(n, 3)`` points, shape ``(n,)``.

        The raw network output like :meth:`logit`: outside :attr:`domain` it
        is no safety statement.
        """
        z = self.logit(ops)
        return 0.5 * (1.0 + np.tanh(0.5 * z))

    def grad_logit(self, ops: object) -> tuple[np.ndarray, np.ndarray]:
        """``(logit, d logit / d o)`` with the gradient of shape ``(n, 3)`` (raw network)."""
        z, hs = self._forward(ops)
        _, dact = _ACT[self.activation]
        g = np.broadcast_to(self.weights[-1][0], (z.size, self.weights[-1][0].shape[1])).copy()
        for (W, _), h in zip(reversed(self.weights[:-1]), reversed(hs), strict=True):
            g = (g * dact(h)) @ W
        return z, g / self.in_std

    @property
    def logit_tau(self) -> float:
        """``log(tau / (1 - tau))``: the safe set is ``logit >= logit_tau`` in the domain."""
        return logit_of(self.tau)

    def margin(self, ops: object, tau: float | None = None, *,
               validate: bool = True, extrapolate: bool = False) -> np.ndarray:
        """DNN2 logit minus ``logit tau``: ``>= 0`` exactly on ``S_tau``, shape ``(n,)``.

        The one implementation of "inside the learned set by how much" (in
        logit units); the projectors, the safety filter's guard, the
        environment's observed margin and ``cisopt label --method dnn2`` call
        it. Outside :attr:`domain` (and for a non-finite point when
        ``validate=False``) it is ``-inf``: outside its domain the learned
        set admits nothing, so every ``margin >= 0`` test refuses the point.
        ``tau`` defaults to the region's; ``validate=False`` skips the input
        checks for callers that validated already. ``extrapolate=True``
        returns the raw network's value outside the domain too: a *feature*
        (e.g. an observation an agent was trained on), never an admissibility
        test.
        """
        lt = self.logit_tau if tau is None else logit_of(float(tau))
        o = as_operating_points(ops) if validate else np.asarray(ops, dtype=np.float64)
        if o.shape == (1, 3) and not extrapolate:  # one point (the control loop's case)
            cached = self.__dict__.get("_box")
            if cached is None or cached[0] is not self.domain:
                self._inside(o)  # builds the domain cache
                cached = self.__dict__["_box"]
            if not self._inside_one(o[0].tolist(), cached[3]):
                return np.array([-np.inf])
            return np.array([self._logit_one(o[0]) - lt])
        z = self._forward(o, validate=False)[0] - lt
        if extrapolate:
            return z
        inside = self._inside(o)
        if not inside.all():
            z[~inside] = -np.inf
        return z

    def is_safe(self, ops: object, tau: float | None = None) -> np.ndarray:
        """Membership of ``S_tau`` (default ``tau``: the region's); never outside the domain."""
        return self.margin(ops, tau) >= 0.0

    # ------------------------------------------------------------ torch
    def torch_module(self):
        """A ``torch.nn.Module`` with these weights (float64), ``o -> logit`` (raw network)."""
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
        """Differentiable logit of a ``(n, 3)`` torch tensor (float64; raw network)."""
        if not hasattr(self, "_torch_net"):
            self._torch_net = self.torch_module()
        return self._torch_net(ops)[..., 0]

    # ----------------------------------------------------------- casadi
    def to_casadi(self):
        """CasADi ``Function`` ``dnn2_logit(o[3]) -> logit`` built from the weights.

        Returns a function with one 3-vector input and one scalar output; its
        derivatives come from CasADi's algorithmic differentiation. It is the
        raw network: a caller keeps its points in :attr:`domain` itself (and
        checks its result with :meth:`margin`).
        """
        try:
            import casadi as ca
        except ImportError as exc:  # pragma: no cover
            raise CisoptError("the CasADi export needs casadi: pip install casadi") from exc
        o = ca.SX.sym("o", 3)
        return ca.Function("dnn2_logit", [o], [self.casadi_logit(o)], ["o"], ["logit"])

    def casadi_logit(self, o):
        """The logit as a CasADi expression of a symbolic 3-vector ``o`` (``SX`` or ``MX``).

        The recipe of :meth:`to_casadi` (which uses it on ``SX``); on ``MX`` the
        weights stay constant matrices (what ``cisopt export-c`` generates).
        """
        import casadi as ca

        h = (o - ca.DM(self.in_mean)) / ca.DM(self.in_std)
        for W, b in self.weights[:-1]:
            h = ca.tanh(ca.mtimes(ca.DM(W), h) + ca.DM(b))
        W, b = self.weights[-1]
        return ca.mtimes(ca.DM(W), h) + ca.DM(b)

    # ------------------------------------------------------ persistence
    def _content(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The header and the arrays of the region's file (hashed as a whole)."""
        arrays: dict[str, np.ndarray] = {"in_mean": self.in_mean, "in_std": self.in_std}
        for k, (W, b) in enumerate(self.weights):
            arrays[f"W{k}"] = W
            arrays[f"b{k}"] = b
        if self.dnn1 is not None:
            for k, v in self.dnn1.items():
                arrays[f"dnn1_{k}"] = v
        header = {
            "schema": REGION_SCHEMA,
            "n_layers": len(self.weights),
            "activation": self.activation,
            "tau": self.tau,
            "params": self.params.to_dict(),
            "domain": {axis: list(pair) for axis, pair in zip(_AXES, self.domain, strict=True)},
            "metadata": self.metadata,
        }
        return header, arrays

    @property
    def sha256(self) -> str:
        """SHA-256 of the region's whole content (:func:`cisopt.manifest.content_sha256`).

        Every array with its name, dtype and shape, ``tau``, the activation,
        the layer count, the domain, the system parameters and the metadata.
        It is what :meth:`save` records; for a region from :meth:`load` it is
        the hash computed from the file as read (load refuses a file whose
        recorded hash differs). Computed from the current content on each
        access.
        """
        return content_sha256(*self._content())

    def save(self, path: str | Path) -> Path:
        """Write the region as one versioned ``.npz`` file at exactly ``path``."""
        path = Path(path)
        header, arrays = self._content()
        write_hashed_npz(path, "meta", header, arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, params: VSCParams | None = None) -> StabilityRegion:
        """Read a region file; ``params`` (if given) must match the stored set.

        Raises :class:`RegionFileError`, in one line naming the file and the
        reason, when the file is missing, a directory, unreadable (truncated,
        corrupted, not an ``.npz``), of another schema version, when its
        content does not match its recorded SHA-256 (any array or header
        field edited), when its content is invalid (an array missing, extra,
        of another dtype than float64 or of inconsistent shape; non-finite
        weights; ``in_std <= 0``; ``tau`` outside (0, 1); an unknown
        activation; a malformed domain), when it contradicts its own hashed
        training record (``tau`` below the calibrated ``tau`` in
        ``metadata.metrics.calibration``, a domain beyond the training box in
        ``metadata.config``), or when it was trained for other system
        parameters than ``params``.

        A file that passes is self-consistent: cisopt cannot tell it from a
        retrained model, and records its :attr:`sha256` (computed from what
        was read) wherever it records the model.
        """
        path = Path(path)
        name = f"region model {str(path)!r}"
        header, arrays, sha = _read_region_file(path)
        if header["schema"] == ADAPTIVE_SCHEMA:
            # a grid-adaptive region, conditioned on the grid inductance of ``params``
            # (default: its nominal system's): usable wherever a region is
            adaptive = GridAdaptiveRegion._from_file(path, header, arrays, sha)
            return adaptive.at_system(params)
        _check_fields(name, header, _HEADER_FIELDS)

        def invalid(reason: str) -> RegionFileError:
            return RegionFileError(f"{name} is invalid: {reason}")

        dnn1_names = {k for k in arrays if k.startswith("dnn1_")}
        weights = _file_layers(invalid, header, arrays, dnn1_names)
        if not isinstance(header["params"], dict):
            raise invalid("params is not a table of system parameters")
        try:
            stored = VSCParams.from_dict(header["params"])
        except Exception as exc:  # any refusal of the parameters
            raise invalid(f"params: {exc}") from None
        domain = _file_domain(invalid, header)
        try:
            region = cls(
                weights=weights,
                in_mean=arrays["in_mean"],
                in_std=arrays["in_std"],
                activation=header["activation"],
                tau=header["tau"],
                params=stored,
                metadata=header["metadata"],
                dnn1={k[5:]: v for k, v in arrays.items() if k in dnn1_names} or None,
                domain=domain,
            )
        except CisoptError as exc:
            raise invalid(str(exc)) from None
        reason = region._contradiction()
        if reason:
            raise invalid(reason)
        if region.sha256 != sha:
            fields = [k for k in _HEADER_FIELDS
                      if canonical_json(region._content()[0][k]) != canonical_json(header[k])]
            raise invalid(f"header field(s) {fields} are not in the form cisopt writes")
        if params is not None and params != stored:
            diff = {
                k: (v, getattr(params, k))
                for k, v in stored.to_dict().items()
                if getattr(params, k) != v
            }
            detail = ", ".join(f"{k}: file {a!r} vs requested {b!r}" for k, (a, b) in diff.items())
            raise RegionFileError(
                f"{name} was trained for other system parameters "
                f"({detail}); train one for these with `cisopt train-region`"
            )
        return region

    def _contradiction(self) -> str:
        """Why the header contradicts the hashed training record in ``metadata`` ('' if not)."""
        meta = self.metadata
        cal = meta.get("metrics", {}).get("calibration", {}) if isinstance(
            meta.get("metrics"), dict) else {}
        cal_tau = cal.get("tau") if isinstance(cal, dict) else None
        if _is_real(cal_tau) and self.tau < float(cal_tau):
            return (f"tau {self.tau!r} is below the tau calibrated for this model "
                    f"({float(cal_tau)!r}, metadata.metrics.calibration.tau)")
        cfg = meta.get("config")
        if isinstance(cfg, dict):
            for axis, (lo, hi) in zip(_AXES, self.domain, strict=True):
                rng = cfg.get(f"{axis}_range")
                if (isinstance(rng, list) and len(rng) == 2 and all(_is_real(v) for v in rng)
                        and not (float(rng[0]) <= lo and hi <= float(rng[1]))):
                    return (f"domain {axis} [{lo!r}, {hi!r}] reaches beyond the box it was "
                            f"trained on ({rng!r}, metadata.config.{axis}_range)")
        return ""


def _read_region_file(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], str]:
    return read_hashed_npz(
        path, "meta", schema=(REGION_SCHEMA, ADAPTIVE_SCHEMA), what="region model",
        error=RegionFileError,
        old_schema_hint=(" (an older cisopt's format, whose hash does not cover tau and "
                         "the header; retrain it with `cisopt train-region`)"))


def _file_layers(invalid: Any, header: dict[str, Any], arrays: dict[str, np.ndarray],
                 extra: set[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The layers of a region file, its arrays checked.

    Shared by :meth:`StabilityRegion.load` and :class:`GridAdaptiveRegion`:
    ``n_layers`` in range, exactly the arrays ``in_mean``, ``in_std``,
    ``W0..``, ``b0..`` (plus ``extra``), all float64. ``invalid(reason)``
    builds the error to raise.
    """
    n = header["n_layers"]
    if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= _MAX_LAYERS):
        raise invalid(f"n_layers must be an integer in [1, {_MAX_LAYERS}]; got {n!r}")
    wanted = {"in_mean", "in_std", *(f"{w}{k}" for k in range(n) for w in "Wb")}
    check_file_arrays(invalid, arrays, wanted, extra=extra, dtype=np.float64, what="region",
                      context=f"for n_layers = {n}")
    return [(arrays[f"W{k}"], arrays[f"b{k}"]) for k in range(n)]


def _file_domain(invalid: Any, header: dict[str, Any]) -> tuple[Any, ...]:
    """The (vd, id, iq) domain of a region file's header (a table with the three axes)."""
    dom = header["domain"]
    if not (isinstance(dom, dict) and sorted(dom) == sorted(_AXES)):
        raise invalid(f"domain must be a table with keys {list(_AXES)}; got {dom!r}")
    return tuple(dom[axis] for axis in _AXES)


def _check_fields(name: str, header: dict[str, Any], wanted: tuple[str, ...]) -> None:
    missing = [k for k in wanted if k not in header]
    extra = sorted(k for k in header if k not in wanted)
    if missing or extra:
        raise RegionFileError(f"{name} is invalid: header fields missing {missing}, "
                              f"unexpected {extra[:5]}")


@dataclass
class GridAdaptiveRegion:
    """DNN2 with the grid inductance as a fourth input: ``(vd, id, iq, Lg) -> logit``.

    The *adaptive* form of a region that holds over an uncertain grid
    (:func:`cisopt.region.train_adaptive_region`): trained on labels of the
    ground truth at each ``Lg`` of ``lg_range`` (robust over the grid
    resistance ``rg_range``), calibrated and falsified per ``Lg`` slice with
    one ``tau`` for all. A filter conditions it on its own estimate of the
    grid: :meth:`at` folds a fixed ``Lg`` into the first layer's bias and
    returns an ordinary 3-input :class:`StabilityRegion` (the same projectors,
    CasADi export and checks apply), at the cost of one small matrix product.

    Attributes:
        weights: Affine layers; the first maps the 4 standardized inputs.
        in_mean, in_std: Standardization of (vd, id, iq, Lg) (shape ``(4,)``).
        activation, tau, params, metadata: As :class:`StabilityRegion`;
            ``params`` is the nominal system (its ``Lg`` the default condition).
        domain: The (vd, id, iq) training box.
        lg_range: The grid inductances (H) the region was trained for;
            :meth:`at` refuses any other.
        rg_range: The grid resistances (Ohm) it holds for (robustly).

    Example:
        >>> from cisopt.region import default_region_path
        >>> a = GridAdaptiveRegion.load(default_region_path(kind="adaptive"))
        >>> a.at(25e-3).params.Lg
        0.025
    """

    weights: list[tuple[np.ndarray, np.ndarray]]
    in_mean: np.ndarray
    in_std: np.ndarray
    activation: str = "tanh"
    tau: float = 0.5
    params: VSCParams = field(default_factory=VSCParams)
    metadata: dict[str, Any] = field(default_factory=dict)
    domain: tuple[tuple[float, float], ...] = DEFAULT_DOMAIN
    lg_range: tuple[float, float] = (12e-3, 32e-3)
    rg_range: tuple[float, float] = (0.0, 0.5)

    def __post_init__(self) -> None:
        self.in_mean = _finite_float64("in_mean", self.in_mean, 1)
        self.in_std = _finite_float64("in_std", self.in_std, 1)
        if self.in_mean.shape != (4,) or self.in_std.shape != (4,):
            raise CisoptError(f"in_mean and in_std of a grid-adaptive region must have shape "
                              f"(4,); got {self.in_mean.shape} and {self.in_std.shape}")
        if not np.all(self.in_std > 0.0):
            raise CisoptError(f"in_std must be > 0 (a scale); got {self.in_std.tolist()}")
        layers = list(self.weights)
        if not layers or len(layers[0]) != 2:
            raise CisoptError("weights must hold at least one (W, b) layer")
        W0 = _finite_float64("W0", layers[0][0], 2)
        if W0.shape[1] != 4:
            raise CisoptError(f"W0 of a grid-adaptive region must map 4 inputs (vd, id, iq, Lg); "
                              f"got shape {W0.shape}")
        b0 = _finite_float64("b0", layers[0][1], 1)
        self.weights = [(W0, b0), *layers[1:]]
        lo, hi = (float(x) for x in self.lg_range)
        rlo, rhi = (float(x) for x in self.rg_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise CisoptError(f"lg_range must be (low, high) with 0 < low < high (H); got "
                              f"{self.lg_range!r}")
        if not (math.isfinite(rlo) and math.isfinite(rhi) and 0.0 <= rlo <= rhi):
            raise CisoptError(f"rg_range must be (low, high) with 0 <= low <= high (Ohm); got "
                              f"{self.rg_range!r}")
        self.lg_range, self.rg_range = (lo, hi), (rlo, rhi)
        # every other check (layers, tau, activation, domain, params) is StabilityRegion's
        mid = self._fold(0.5 * (lo + hi), {})
        self.tau = mid.tau
        self.weights = [(W0, b0), *mid.weights[1:]]
        self._sha = content_sha256(*self._content())

    def at(self, Lg: float) -> StabilityRegion:
        """The region for grid inductance ``Lg`` (H): a 3-input :class:`StabilityRegion`.

        Its ``params`` are the nominal system with this ``Lg``; its metadata
        says which adaptive region it came from. ``Lg`` outside
        :attr:`lg_range` raises :class:`CisoptError` (no statement is made
        for a grid the region was not trained for).
        """
        lg = float(Lg)
        lo, hi = self.lg_range
        if not (math.isfinite(lg) and lo <= lg <= hi):
            raise CisoptError(f"Lg must be within the adaptive region's range [{lo:g}, {hi:g}] H; "
                              f"got {Lg!r}")
        origin = {"Lg": lg, "lg_range": list(self.lg_range), "rg_range": list(self.rg_range),
                  "sha256": self._sha}
        return self._fold(lg, {**self.metadata, "adaptive": origin})

    def _fold(self, lg: float, metadata: dict[str, Any]) -> StabilityRegion:
        W0, b0 = self.weights[0]
        x4 = (lg - self.in_mean[3]) / self.in_std[3]
        folded = [(W0[:, :3].copy(), np.asarray(b0, dtype=np.float64) + W0[:, 3] * x4),
                  *self.weights[1:]]
        return StabilityRegion(
            weights=folded, in_mean=self.in_mean[:3].copy(), in_std=self.in_std[:3].copy(),
            activation=self.activation, tau=self.tau, params=self.params.replace(Lg=lg),
            metadata=metadata, domain=self.domain)

    def at_system(self, params: VSCParams | None) -> StabilityRegion:
        """:meth:`at` the ``Lg`` of ``params`` (default: the nominal system's).

        ``params`` must equal the nominal system except in ``Lg`` (and an
        ``Rg`` within :attr:`rg_range`); anything else raises
        :class:`RegionFileError`.
        """
        if params is None:
            return self.at(self.params.Lg)
        diff = [k for k, v in self.params.to_dict().items()
                if k not in ("Lg", "Rg") and getattr(params, k) != v]
        lo, hi = self.rg_range
        if diff or not lo <= params.Rg <= hi:
            detail = ", ".join(f"{k}: file {getattr(self.params, k)!r} vs requested "
                               f"{getattr(params, k)!r}" for k in (diff or ["Rg"]))
            raise RegionFileError(
                f"the grid-adaptive region was trained for other system parameters ({detail}); "
                f"it adapts to Lg in [{self.lg_range[0]:g}, {self.lg_range[1]:g}] H and Rg in "
                f"[{lo:g}, {hi:g}] Ohm only")
        return self.at(params.Lg)

    def logit(self, ops: object, lg: object) -> np.ndarray:
        """Raw logit at points ``(n, 3)`` with grid inductances ``lg`` ``(n,)`` (H)."""
        o = as_operating_points(ops)
        x = np.column_stack([o, np.broadcast_to(np.asarray(lg, dtype=float), (len(o),))])
        h = (x - self.in_mean) / self.in_std
        act, _ = _ACT[self.activation]
        for W, b in self.weights[:-1]:
            h = act(h @ W.T + b)
        W, b = self.weights[-1]
        return (h @ W.T + b)[:, 0]

    # ------------------------------------------------------ persistence
    def _content(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays: dict[str, np.ndarray] = {"in_mean": self.in_mean, "in_std": self.in_std}
        for k, (W, b) in enumerate(self.weights):
            arrays[f"W{k}"] = np.asarray(W, dtype=np.float64)
            arrays[f"b{k}"] = np.asarray(b, dtype=np.float64)
        header = {
            "schema": ADAPTIVE_SCHEMA,
            "n_layers": len(self.weights),
            "activation": self.activation,
            "tau": self.tau,
            "params": self.params.to_dict(),
            "domain": {axis: list(pair) for axis, pair in zip(_AXES, self.domain, strict=True)},
            "grid": {"input": "Lg", "lg_range": list(self.lg_range),
                     "rg_range": list(self.rg_range)},
            "metadata": self.metadata,
        }
        return header, arrays

    @property
    def sha256(self) -> str:
        """SHA-256 of the whole content (as :attr:`StabilityRegion.sha256`)."""
        return content_sha256(*self._content())

    def save(self, path: str | Path) -> Path:
        """Write one versioned ``.npz`` file (schema :data:`ADAPTIVE_SCHEMA`)."""
        path = Path(path)
        write_hashed_npz(path, "meta", *self._content())
        return path

    @classmethod
    def load(cls, path: str | Path) -> GridAdaptiveRegion:
        """Read a grid-adaptive region file (refusals as :meth:`StabilityRegion.load`)."""
        path = Path(path)
        header, arrays, sha = _read_region_file(path)
        if header["schema"] != ADAPTIVE_SCHEMA:
            raise RegionFileError(f"region model {str(path)!r} is not grid-adaptive (schema "
                                  f"{header['schema']!r}); train one with `cisopt train-region "
                                  f"--grid adaptive`")
        return cls._from_file(path, header, arrays, sha)

    @classmethod
    def _from_file(cls, path: Path, header: dict[str, Any], arrays: dict[str, np.ndarray],
                   sha: str) -> GridAdaptiveRegion:
        name = f"region model {str(path)!r}"
        _check_fields(name, header, _ADAPTIVE_FIELDS)

        def invalid(reason: str) -> RegionFileError:
            return RegionFileError(f"{name} is invalid: {reason}")

        weights = _file_layers(invalid, header, arrays, set())
        domain, grid = _file_domain(invalid, header), header["grid"]
        if not (isinstance(grid, dict) and grid.get("input") == "Lg"
                and sorted(grid) == ["input", "lg_range", "rg_range"]):
            raise invalid(f"grid must be a table {{input: 'Lg', lg_range, rg_range}}; got {grid!r}")
        try:
            region = cls(
                weights=weights,
                in_mean=arrays["in_mean"], in_std=arrays["in_std"],
                activation=header["activation"], tau=header["tau"],
                params=VSCParams.from_dict(header["params"]), metadata=header["metadata"],
                domain=domain,
                lg_range=tuple(grid["lg_range"]), rg_range=tuple(grid["rg_range"]))
        except Exception as exc:  # any refusal of the content
            raise invalid(" ".join(str(exc).split())) from None
        probe = region._fold(region.params.Lg if region.lg_range[0] <= region.params.Lg
                             <= region.lg_range[1] else region.lg_range[0], region.metadata)
        reason = probe._contradiction()
        if reason:
            raise invalid(reason)
        if region.sha256 != sha:
            raise invalid("header fields are not in the form cisopt writes")
        return region


def load_region(path: str | Path, params: VSCParams | None = None
                ) -> StabilityRegion | GridAdaptiveRegion:
    """Read any region file as what it is: a :class:`StabilityRegion` or grid-adaptive one.

    (:meth:`StabilityRegion.load` reads both too, conditioning an adaptive
    one on the ``Lg`` of ``params``.)
    """
    path = Path(path)
    header, arrays, sha = _read_region_file(path)
    if header["schema"] == ADAPTIVE_SCHEMA:
        return GridAdaptiveRegion._from_file(path, header, arrays, sha)
    return StabilityRegion.load(path, params)


def load_default_region(params: VSCParams | None = None) -> StabilityRegion:
    """The region model shipped with cisopt for the preset of ``params``."""
    return StabilityRegion.load(default_region_path(params), params)


def _label_dnn2(ops: np.ndarray, model: Any, *, region: StabilityRegion | None = None,
                tau: float | None = None) -> LabelResult:
    """Label method ``dnn2``: membership of the learned ``S_tau`` (margin in logit units).

    ``region`` defaults to the one shipped for the model's system, ``tau`` to
    the region's. Extra columns ``probability`` (DNN2's P(stable)) and
    ``in_domain`` (1 inside the region's training box, else 0). A point
    outside the domain is a status, not a guess: ``stable`` 0, ``margin``
    and ``probability`` NaN.
    """
    region = region if region is not None else load_default_region(model.params)
    inside = region.in_domain(ops)
    m = region.margin(ops, tau)
    prob = np.where(inside, region.probability(ops), np.nan)
    return LabelResult("dnn2", ops, inside & (m >= 0.0), np.where(inside, m, np.nan),
                       {"probability": prob, "in_domain": inside.astype(int)},
                       "(logit - logit tau)")


LABEL_METHODS.register("dnn2", _label_dnn2)
LABEL_METHODS.seal_builtins()  # dnn2 is a built-in too
