"""`cisopt train-region`: from the impedance scan to a saved stability region.

Pipeline (paper Sec. III-C-1, with the choices documented in the README):

1. **Scan** the converter's impedance over the operating grid
   (:func:`cisopt.model.scan.run_scan`, default grid ``charging``: id in
   [-20, 20] A so that charging actions lie inside the learned domain).
2. **DNN1** learns Zdq(o, fp) from the scan (log-magnitude targets by default).
3. **Labels** for DNN2 on operating points *denser than the scan*: uniform
   random points plus points concentrated at the boundary (pairs of nearby
   points with different labels are bisected). The label source is
   ``label_source``: ``"dnn1-gnc"`` (the paper's way, GNC on DNN1's
   impedance) or ``"eigen"`` (closed-loop eigenvalues of the simulator, the
   ground truth). The default is ``"eigen"`` because the paper's labels are
   measured to miss the accuracy target (README); ``dnn1-gnc`` labels are
   always computed on the evaluation set and their agreement reported.
4. **DNN2** learns P(stable | o) by binary cross-entropy.
5. **Calibrate tau** on a separate calibration set labelled by eigenvalues -
   uniform points *and* points within ~0.05 A of the true boundary (found by
   bisection on the eigenvalue labels), because projected actions land on
   the learned boundary and a uniform set almost never samples there: tau is
   the smallest probability above every truly unstable calibration point
   (never below 0.5); the stable share given up is reported on the uniform
   part. Then :func:`falsify_tau` samples the learned boundary itself, where
   projectors land, and raises tau until none of its points is truly
   unstable.
6. **Evaluate** on >= 20,000 held-out uniform points labelled by eigenvalues:
   accuracy, ROC AUC, AP, false-safe rate, overall and in the band
   ``|margin| < band_margin`` around the true boundary.

Every point of the pipeline is drawn from the box ``vd_range x id_range x
iq_range``; the trained region stores that box as its domain
(:attr:`~cisopt.region.StabilityRegion.domain`), outside which the learned
set admits nothing.

Every random draw comes from ``seed``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import InvalidParameterError, did_you_mean
from cisopt.model import (
    GridSet,
    GroundTruth,
    StabilityRequirement,
    VSCParams,
    get_grid,
    run_scan,
)
from cisopt.region.dnn1 import DNN1Config, dnn1_gnc_labels, train_dnn1
from cisopt.region.dnn2 import DNN2Config, net_arrays, region_from_net, train_dnn2
from cisopt.region.metrics import classification_report
from cisopt.region.region import DEFAULT_DOMAIN, StabilityRegion, logit_of
from cisopt.validate import boolean, finite_in_range, integer_in_range, string

__all__ = ["RegionTrainConfig", "train_region", "sample_domain", "boundary_samples", "falsify_tau",
           "ground_truth", "grid_set", "GRID_UNCERTAINTY",
           "evaluation_set", "LABEL_SOURCES"]

LABEL_SOURCES = ("eigen", "dnn1-gnc")
#: How a region treats the grid impedance: the nominal grid only, every grid of
#: the range (robust), or the grid inductance as an input (adaptive).
GRID_UNCERTAINTY = ("none", "robust", "adaptive")


@dataclass(frozen=True)
class RegionTrainConfig:
    """Configuration of :func:`train_region` (TOML: the same keys).

    Attributes:
        seed: Seed of every random draw (splits, samples, weight init).
        scan_grid: Scan grid preset for DNN1.
        scan_axes: Axis overrides of the scan grid, e.g. ``{"fp": "1:100:3"}``.
        train_dnn1: Train DNN1 (needed for ``label_source = "dnn1-gnc"``).
        dnn1: DNN1 configuration.
        label_source: ``"eigen"`` or ``"dnn1-gnc"``.
        vd_range, id_range, iq_range: The operating domain (V, A, A): every
            training, calibration and evaluation point is drawn from this box,
            and the trained region stores it as its
            :attr:`~cisopt.region.StabilityRegion.domain` (outside it the
            learned set admits nothing).
        n_uniform: Uniform random labelled points.
        n_boundary_seeds: Jittered pairs tried for boundary points.
        dnn2: DNN2 configuration.
        n_calibration: Uniform calibration points for tau.
        n_calibration_boundary_seeds: Jittered pairs tried for calibration
            points at the *true* boundary, where projected actions land.
        n_evaluation: Held-out evaluation points (>= 20,000 by the spec).
        band_margin: Half-width (1/s) of the boundary band of the evaluation.
        dnn1_eval_points: Evaluation points on which DNN1-GNC labels are scored.
        falsify: After calibration, raise tau until sampled points of the
            learned boundary hold no truly unstable one (:func:`falsify_tau`).
        falsify_points: Level-set points per falsification round.
        margin: Required stability margin ``sigma`` (1/s): a point is labelled
            stable only where ``max Re lambda <= -margin``
            (:class:`~cisopt.model.StabilityRequirement`); 0: plain stability.
        min_damping: Required damping ratio of every oscillatory pole (0: none).
        grid_uncertainty: ``"none"`` (the nominal grid of the system),
            ``"robust"`` (stable for every grid of the ``lg_range`` x
            ``rg_range`` lattice of ``n_lg`` x ``n_rg`` grids: the worst case)
            or ``"adaptive"`` (the grid inductance as a fourth input of DNN2,
            :func:`cisopt.region.train_adaptive_region`).
        lg_range: Grid inductance range (H) of ``robust`` / ``adaptive``.
        rg_range: Grid resistance range (Ohm) of ``robust`` / ``adaptive``.
        n_lg, n_rg: Lattice of the range the robust labels are checked on
            (``adaptive``: ``n_lg`` inductance slices for the labels).

    Labels, calibration, falsification and evaluation all use one
    :class:`~cisopt.model.GroundTruth` (:func:`ground_truth`): the margin, the
    damping and the grid range above.
    """

    seed: int = 0
    scan_grid: str = "charging"
    scan_axes: dict[str, str] = field(default_factory=dict)
    train_dnn1: bool = True
    dnn1: DNN1Config = field(default_factory=DNN1Config)
    label_source: str = "eigen"
    vd_range: tuple[float, float] = DEFAULT_DOMAIN[0]
    id_range: tuple[float, float] = DEFAULT_DOMAIN[1]
    iq_range: tuple[float, float] = DEFAULT_DOMAIN[2]
    n_uniform: int = 200_000
    n_boundary_seeds: int = 600_000
    dnn2: DNN2Config = field(default_factory=DNN2Config)
    n_calibration: int = 20_000
    n_calibration_boundary_seeds: int = 100_000
    n_evaluation: int = 20_000
    band_margin: float = 0.5
    dnn1_eval_points: int = 5_000
    falsify: bool = True
    falsify_points: int = 100_000
    margin: float = 0.0
    min_damping: float = 0.0
    grid_uncertainty: str = "none"
    lg_range: tuple[float, float] = (12e-3, 32e-3)
    rg_range: tuple[float, float] = (0.0, 0.5)
    n_lg: int = 5
    n_rg: int = 2

    def __post_init__(self) -> None:
        # types first, so that a wrong-typed setting never reaches the training
        integer_in_range("seed", self.seed, 0, 2**32 - 1)
        for name in ("n_uniform", "n_boundary_seeds", "n_calibration",
                     "n_calibration_boundary_seeds", "n_evaluation", "dnn1_eval_points",
                     "falsify_points"):
            integer_in_range(name, getattr(self, name), 0, 100_000_000)
        for name in ("train_dnn1", "falsify"):
            boolean(name, getattr(self, name))
        string("scan_grid", self.scan_grid)
        string("label_source", self.label_source)
        finite_in_range("band_margin", self.band_margin, 0.0, 1e6, lo_open=True, unit="1/s")
        finite_in_range("margin", self.margin, 0.0, 1e4, unit="1/s")
        finite_in_range("min_damping", self.min_damping, 0.0, 1.0, hi_open=True)
        string("grid_uncertainty", self.grid_uncertainty)
        if self.grid_uncertainty not in GRID_UNCERTAINTY:
            raise InvalidParameterError(
                f"grid_uncertainty must be one of {GRID_UNCERTAINTY}; got "
                f"{self.grid_uncertainty!r}" + did_you_mean(self.grid_uncertainty,
                                                             GRID_UNCERTAINTY))
        integer_in_range("n_lg", self.n_lg, 1, 200)
        integer_in_range("n_rg", self.n_rg, 1, 200)
        for name, hi, unit in (("lg_range", 10.0, "H"), ("rg_range", 1e3, "Ohm")):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and len(v) == 2):
                raise InvalidParameterError(f"{name} must be [low, high]; got {v!r}")
            for x in v:
                finite_in_range(name, x, 0.0, hi, unit=unit)
            if not v[0] <= v[1]:
                raise InvalidParameterError(f"{name} must be [low, high] with low <= high; "
                                            f"got {list(v)!r}")
        if self.lg_range[0] <= 0.0:
            raise InvalidParameterError(f"lg_range must lie above 0 H; got {list(self.lg_range)!r}")
        needs_eigen = (self.margin > 0 or self.min_damping > 0
                       or self.grid_uncertainty != "none")
        if needs_eigen and self.label_source != "eigen":
            raise InvalidParameterError(
                "margin, min_damping and grid_uncertainty need label_source = 'eigen' (the "
                "GNC labels of DNN1 state stability of one grid, without a decay-rate margin); "
                f"got label_source = {self.label_source!r}")
        if not (isinstance(self.scan_axes, dict)
                and all(isinstance(k, str) and isinstance(v, str)
                        for k, v in self.scan_axes.items())):
            raise InvalidParameterError(
                f"scan_axes must be a table of axis = \"START:STOP:STEP\" strings; got "
                f"{self.scan_axes!r}")
        for name in ("vd_range", "id_range", "iq_range"):
            v = getattr(self, name)
            if not (isinstance(v, (tuple, list)) and len(v) == 2):
                raise InvalidParameterError(f"{name} must be [low, high]; got {v!r}")
            for x in v:
                finite_in_range(name, x, -1e6, 1e6)
        if self.label_source not in LABEL_SOURCES:
            raise InvalidParameterError(
                f"label_source must be one of {LABEL_SOURCES}; got {self.label_source!r}"
                + did_you_mean(self.label_source, LABEL_SOURCES)
            )
        if self.label_source == "dnn1-gnc" and not self.train_dnn1:
            raise InvalidParameterError("label_source = 'dnn1-gnc' needs train_dnn1 = true")
        for name in ("vd_range", "id_range", "iq_range"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise InvalidParameterError(f"{name} must be [low, high] with low < high")
        if self.vd_range[0] <= 0:
            raise InvalidParameterError("vd_range must lie above 0 V")
        for name in ("n_uniform", "n_calibration", "n_evaluation", "falsify_points"):
            if getattr(self, name) < 1:
                raise InvalidParameterError(f"{name} must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dictionary (nested dataclasses as tables)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RegionTrainConfig:
        """Build from a dictionary (a parsed TOML file); unknown keys raise."""
        data = dict(data)
        names = [f.name for f in dataclasses.fields(cls)]
        for key in data:
            if key not in names:
                raise InvalidParameterError(
                    f"unknown train-region setting {key!r}{did_you_mean(key, names)}"
                )
        if "dnn1" in data:
            data["dnn1"] = _sub(DNN1Config, data["dnn1"], "dnn1")
        if "dnn2" in data:
            data["dnn2"] = _sub(DNN2Config, data["dnn2"], "dnn2")
        for key in ("vd_range", "id_range", "iq_range", "lg_range", "rg_range"):
            if key in data:
                v = data[key]
                if not (isinstance(v, (list, tuple)) and len(v) == 2):
                    raise InvalidParameterError(f"{key} must be [low, high]; got {v!r}")
                data[key] = tuple(finite_in_range(key, x, -1e6, 1e6) for x in v)
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> RegionTrainConfig:
        """Read a TOML file with the keys of this class (top level or ``[train_region]``).

        Raises :class:`~cisopt.errors.InputFileError` naming the file for a
        missing, unreadable or invalid file, and
        :class:`~cisopt.errors.InvalidParameterError` for a setting that is
        unknown or of the wrong type or range.
        """
        from cisopt.errors import CisoptError, InputFileError

        path = Path(path)
        name = f"config file {str(path)!r}"
        if not path.exists():
            raise InputFileError(f"{name} does not exist")
        if not path.is_file():
            raise InputFileError(f"{name} is not a regular file")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(f"{name} cannot be read as UTF-8 text "
                                 f"({type(exc).__name__})") from None
        except tomllib.TOMLDecodeError as exc:
            raise InputFileError(f"{name}: invalid TOML: {exc}") from None
        table = data.get("train_region", data)
        if not isinstance(table, dict):
            raise InvalidParameterError(f"{name}: [train_region] must be a table")
        try:
            return cls.from_dict(table)
        except CisoptError as exc:
            raise InvalidParameterError(f"{name}: {exc}") from None
        except (TypeError, ValueError) as exc:  # a value of the wrong type or shape
            raise InvalidParameterError(f"{name}: a setting has the wrong type or shape "
                                        f"({' '.join(str(exc).split())})") from None


def _sub(cls, data: dict[str, Any], prefix: str):
    """A DNN1/DNN2 sub-table: unknown keys and values of another type than the default's refused."""
    if not isinstance(data, dict):
        raise InvalidParameterError(f"[{prefix}] must be a table; got {data!r}")
    fields_ = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in data.items():
        if key not in fields_:
            raise InvalidParameterError(
                f"unknown setting {prefix}.{key}{did_you_mean(key, list(fields_))}"
            )
        f = fields_[key]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        name = f"{prefix}.{key}"
        if isinstance(default, bool):
            out[key] = boolean(name, value)
        elif isinstance(default, int):
            out[key] = integer_in_range(name, value, 0, 100_000_000)
        elif isinstance(default, float):
            out[key] = finite_in_range(name, value, 0.0, 1e9)
        elif isinstance(default, str):
            out[key] = string(name, value)
        elif isinstance(default, tuple):
            if not isinstance(value, (list, tuple)) or not value:
                raise InvalidParameterError(f"{name} must be a non-empty list; got {value!r}")
            out[key] = tuple(integer_in_range(name, v, 1, 100_000) for v in value)
        else:
            out[key] = value
    return cls(**out)


def ground_truth(config: RegionTrainConfig, params: VSCParams | None = None, *,
                 robust: bool | None = None) -> GroundTruth:
    """The :class:`~cisopt.model.GroundTruth` of ``config`` for the system ``params``.

    The margin and damping of the config; for ``grid_uncertainty = "robust"``
    every grid of the ``lg_range`` x ``rg_range`` lattice (``robust=False``:
    the grid of ``params`` only, as for one slice of an adaptive region).
    """
    params = params or VSCParams()
    req = StabilityRequirement(config.margin, config.min_damping)
    robust = config.grid_uncertainty == "robust" if robust is None else robust
    grids = grid_set(config) if robust else None
    return GroundTruth(params, req, grids)


def grid_set(config: RegionTrainConfig) -> GridSet:
    """The grid range of ``config`` as a :class:`~cisopt.model.GridSet`."""
    return GridSet(config.lg_range[0], config.lg_range[1], config.rg_range[0],
                   config.rg_range[1], config.n_lg, config.n_rg)


def sample_domain(config: RegionTrainConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniform random operating points of the configured domain."""
    lo = np.array([config.vd_range[0], config.id_range[0], config.iq_range[0]])
    hi = np.array([config.vd_range[1], config.id_range[1], config.iq_range[1]])
    return lo + (hi - lo) * rng.random((n, 3))


def boundary_samples(
    label_fn: Callable[[np.ndarray], np.ndarray],
    config: RegionTrainConfig,
    rng: np.random.Generator,
    *,
    n_seeds: int,
    scale: tuple[float, float, float] = (4.0, 1.5, 1.5),
    n_bisect: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Points near the boundary of ``label_fn``, found by black-box bisection.

    Pairs ``(x, x + noise)`` whose labels differ straddle the boundary; each
    pair is bisected ``n_bisect`` times and every evaluated point is kept with
    its label. Points outside the domain are clipped onto it.
    """
    lo = np.array([config.vd_range[0], config.id_range[0], config.iq_range[0]])
    hi = np.array([config.vd_range[1], config.id_range[1], config.iq_range[1]])
    a = sample_domain(config, n_seeds, rng)
    b = np.clip(a + rng.normal(size=a.shape) * np.asarray(scale), lo, hi)
    la, lb = label_fn(a), label_fn(b)
    keep = la != lb
    a, b, la = a[keep], b[keep], la[keep]
    pts, labs = [a, b], [la, ~la]
    for _ in range(n_bisect):
        m = 0.5 * (a + b)
        lm = label_fn(m)
        pts.append(m)
        labs.append(lm)
        same = lm == la
        a = np.where(same[:, None], m, a)
        b = np.where(same[:, None], b, m)
    return np.concatenate(pts), np.concatenate(labs)


def falsify_tau(
    region: StabilityRegion,
    config: RegionTrainConfig,
    *,
    n_points: int = 100_000,
    rounds: int = 8,
    seed: int | None = None,
    truth: GroundTruth | None = None,
) -> tuple[float, dict[str, Any]]:
    """Raise ``tau`` until no sampled point of the learned boundary is truly unstable.

    Projectors land *on* the learned boundary ``{p = tau}``, so that level
    set is where a false-safe point costs most, and a calibration set drawn
    uniformly or around the true boundary can miss a sliver of it (a box
    face, a corner where two boundary pieces meet). Each round samples
    ``n_points`` points of the level set on the safe side (random segments
    from a point of ``S_tau`` to one outside at the same vd, bisected on the
    DNN2 logit to 1e-9 of the segment), labels them by eigenvalues and, for every truly
    unstable one, walks the segment back into ``S_tau`` (bisection on the
    eigenvalue truth) to the last unstable point; ``tau`` becomes just above
    the largest probability found there. Stops at the first round without a
    counterexample (or after ``rounds``). Returns ``(tau, report)``. ``truth``
    (default: :func:`ground_truth` of ``config`` for ``region.params``) says
    what "truly unstable" means: margin, damping and grid range.
    """
    truth = truth if truth is not None else ground_truth(config, region.params)
    rng = np.random.default_rng([config.seed if seed is None else seed, 7919, 5])
    tau = float(region.tau)
    history = []
    for _ in range(rounds):
        lt = logit_of(tau)
        pool = sample_domain(config, 4 * n_points, rng)
        z = region.logit(pool)
        inside, outside = pool[z >= lt], pool[z < lt]
        if len(inside) == 0 or len(outside) == 0:
            history.append({"tau": tau, "n": 0, "unstable": 0})
            break
        # segments inside one vd slice, as a projector searches at the measured vd
        a = inside[rng.integers(len(inside), size=n_points)]
        b = outside[rng.integers(len(outside), size=n_points)].copy()
        b[:, 0] = a[:, 0]
        for _ in range(32):  # bisection on the logit: a stays inside
            m = 0.5 * (a + b)
            ins = region.logit(m) >= lt
            a = np.where(ins[:, None], m, a)
            b = np.where(ins[:, None], b, m)
        bad = ~truth.stable(a)
        history.append({"tau": tau, "n": int(n_points), "unstable": int(bad.sum())})
        if not bad.any():
            break
        # walk each counterexample back towards a deep inside point
        deep = inside[rng.integers(len(inside), size=int(bad.sum()))]
        u, s_ = a[bad], deep
        s_ok = truth.stable(s_)
        u, s_ = u[s_ok], s_[s_ok]
        p_max = float(region.probability(a[bad]).max())
        for _ in range(24):  # bisection on the truth: u stays unstable
            m = 0.5 * (u + s_)
            st = truth.stable(m)
            u = np.where(st[:, None], u, m)
            s_ = np.where(st[:, None], m, s_)
        if len(u):
            p_max = max(p_max, float(region.probability(u).max()))
        tau = float(min(np.nextafter(p_max, 1.0), 1.0 - 1e-12))
    report = {"rounds": history, "tau_in": float(region.tau), "tau_out": tau,
              "n_points_per_round": int(n_points)}
    return tau, report


def evaluation_set(
    config: RegionTrainConfig, params: VSCParams | None = None, *, salt: int = 1,
    truth: GroundTruth | None = None,
) -> tuple[np.ndarray, Any]:
    """Held-out uniform points and their truth (seeded by ``seed``, ``salt``).

    The truth is :func:`ground_truth` of ``config`` (margin, damping, grid
    range) unless ``truth`` is given; its result has ``stable`` and ``margin``.
    """
    rng = np.random.default_rng([config.seed, 7919, salt])
    n = config.n_evaluation if salt == 1 else config.n_calibration
    ops = sample_domain(config, n, rng)
    truth = truth if truth is not None else ground_truth(config, params)
    return ops, truth.evaluate(ops)


def _domain(config: RegionTrainConfig) -> tuple[tuple[float, float], ...]:
    """The sampling box of ``config``: the trained region's domain."""
    return (tuple(config.vd_range), tuple(config.id_range), tuple(config.iq_range))


def _hash(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _dnn1_arrays(net) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for k, lin in enumerate(net.linear_layers()):
        out[f"W{k}"] = lin.weight.detach().double().numpy().copy()
        out[f"b{k}"] = lin.bias.detach().double().numpy().copy()
    for name in ("in_mean", "in_std", "out_mean", "out_std"):
        out[name] = getattr(net, name).double().numpy().copy()
    return out


def train_region(
    config: RegionTrainConfig | None = None,
    params: VSCParams | None = None,
    *,
    log: Callable[[str], None] | None = None,
    progress_factory: Callable[[str], Callable[[int, int], None]] | None = None,
) -> StabilityRegion:
    """Run the whole pipeline and return the trained region (not yet saved)."""
    import torch

    cfg = config or RegionTrainConfig()
    params = params or VSCParams()
    if cfg.grid_uncertainty == "adaptive":
        raise InvalidParameterError(
            "grid_uncertainty = 'adaptive' trains a grid-adaptive region: call "
            "cisopt.region.train_adaptive_region (the CLI does)")
    truth = ground_truth(cfg, params)
    say = log or (lambda _msg: None)
    bar = progress_factory or (lambda _label: None)
    torch.manual_seed(cfg.seed)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    metrics: dict[str, Any] = {}
    dnn1_net = None

    def eig_label(o: np.ndarray) -> np.ndarray:
        return truth.stable(o)

    scan_hash = None
    if cfg.train_dnn1:
        t0 = time.perf_counter()
        grid = get_grid(cfg.scan_grid).with_axes(**cfg.scan_axes)
        say(f"scan: grid {cfg.scan_grid}, {grid.operating_points().shape[0]} points x "
            f"{grid.frequencies().size} frequencies")
        scan = run_scan(grid, params, gnc_labels=False, progress=bar("scan"))
        scan_hash = _hash(scan.ops, scan.freqs, scan.Z)
        timings["scan_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        say(f"DNN1: {cfg.dnn1.hidden} sigmoid, {cfg.dnn1.magnitude} magnitudes, "
            f"{cfg.dnn1.epochs} epochs")
        fit = train_dnn1(scan.ops, scan.freqs, scan.Z, cfg.dnn1, seed=cfg.seed,
                         progress=bar("DNN1"))
        dnn1_net = fit.net
        metrics["dnn1"] = fit.metrics
        timings["dnn1_s"] = time.perf_counter() - t0

    def dnn1_label(o: np.ndarray) -> np.ndarray:
        return dnn1_gnc_labels(dnn1_net, o, magnitude=cfg.dnn1.magnitude, params=params)

    label_fn = eig_label if cfg.label_source == "eigen" else dnn1_label
    t0 = time.perf_counter()
    rng = np.random.default_rng([cfg.seed, 104729])
    uni = sample_domain(cfg, cfg.n_uniform, rng)
    ops_b, lab_b = boundary_samples(label_fn, cfg, rng, n_seeds=cfg.n_boundary_seeds)
    ops_tr = np.concatenate([uni, ops_b])
    lab_tr = np.concatenate([label_fn(uni), lab_b])
    timings["labels_s"] = time.perf_counter() - t0
    say(f"labels ({cfg.label_source}): {len(uni)} uniform + {len(ops_b)} boundary points, "
        f"{100 * lab_tr.mean():.1f} % stable")
    t0 = time.perf_counter()
    net, stats = train_dnn2(ops_tr, lab_tr, cfg.dnn2, seed=cfg.seed, progress=bar("DNN2"))
    timings["dnn2_s"] = time.perf_counter() - t0
    region = region_from_net(net, params=params, domain=_domain(cfg))

    # --- calibrate tau on eigenvalue truth
    cal_ops, cal_truth = evaluation_set(cfg, params, salt=2, truth=truth)
    p_cal = region.probability(cal_ops)
    unstable = ~cal_truth.stable
    rng_cal = np.random.default_rng([cfg.seed, 7919, 3])
    cb_ops, cb_lab = boundary_samples(eig_label, cfg, rng_cal,
                                      n_seeds=cfg.n_calibration_boundary_seeds)
    p_cb = region.probability(cb_ops) if len(cb_ops) else np.zeros(0)
    p_unstable = np.concatenate([p_cal[unstable], p_cb[~cb_lab]])
    p_max_unstable = float(p_unstable.max()) if p_unstable.size else 0.0
    tau = float(min(max(0.5, np.nextafter(p_max_unstable, 1.0)), 1.0 - 1e-12))
    stable_cal = cal_truth.stable
    calibration = {
        "n": int(cal_ops.shape[0]),
        "n_boundary": int(len(cb_ops)),
        "max_p_truly_unstable_uniform": float(p_cal[unstable].max()) if unstable.any() else 0.0,
        "tau": tau,
        "max_p_truly_unstable": p_max_unstable,
        "stable_share_given_up": float((p_cal[stable_cal] < tau).mean()),
        "stable_share_given_up_at_0.5": float((p_cal[stable_cal] < 0.5).mean()),
    }
    region.tau = tau
    if cfg.falsify:
        tau, calibration["falsification"] = falsify_tau(region, cfg, truth=truth,
                                                        n_points=cfg.falsify_points)
        region.tau = tau
        calibration["tau"] = tau
        calibration["stable_share_given_up"] = float((p_cal[stable_cal] < tau).mean())

    # --- evaluate on held-out eigenvalue truth
    ev_ops, ev_truth = evaluation_set(cfg, params, salt=1, truth=truth)
    p_ev = region.probability(ev_ops)
    band = np.abs(ev_truth.margin - cfg.margin) < cfg.band_margin
    rng_ev = np.random.default_rng([cfg.seed, 7919, 4])
    eb_ops, eb_lab = boundary_samples(eig_label, cfg, rng_ev,
                                      n_seeds=cfg.n_calibration_boundary_seeds)
    p_eb = region.probability(eb_ops)
    metrics["boundary_evaluation"] = {
        "n": int(len(eb_ops)),
        "n_unstable": int((~eb_lab).sum()),
        "false_safe_rate_at_tau": float((p_eb[~eb_lab] >= tau).mean()) if (~eb_lab).any()
        else 0.0,
        "false_safe_rate_at_0.5": float((p_eb[~eb_lab] >= 0.5).mean()) if (~eb_lab).any()
        else 0.0,
        "accuracy_at_tau": float(((p_eb >= tau) == eb_lab).mean()),
    }
    metrics["evaluation"] = {
        "at_tau": classification_report(ev_truth.stable, p_ev, tau, band),
        "at_0.5": classification_report(ev_truth.stable, p_ev, 0.5, band),
        "band_margin_per_s": cfg.band_margin,
    }
    metrics["calibration"] = calibration
    if dnn1_net is not None:
        sub = ev_ops[: cfg.dnn1_eval_points]
        lab = dnn1_label(sub)
        ev_stable = ev_truth.stable[: cfg.dnn1_eval_points]
        metrics["dnn1_gnc_labels"] = {
            "n": int(sub.shape[0]),
            "agreement": float((lab == ev_stable).mean()),
            "false_safe_share": float((lab & ~ev_stable).mean()),
            "false_unsafe_share": float((~lab & ev_stable).mean()),
        }
    metrics["dnn2_train"] = stats
    timings["total_s"] = time.perf_counter() - t_start
    if truth.grids is not None:
        metrics["worst_case"] = truth.worst_case_report(ev_ops[:5000])
    region.metadata = {
        "config": cfg.to_dict(),
        "ground_truth": truth.to_dict(),
        "train_data_sha256": _hash(ops_tr, lab_tr.astype(np.uint8)),
        "scan_sha256": scan_hash,
        "n_train": int(len(ops_tr)),
        "metrics": metrics,
        "timings": timings,
    }
    region.dnn1 = _dnn1_arrays(dnn1_net) if dnn1_net is not None else None
    return region


def _slice_truth(cfg: RegionTrainConfig, params: VSCParams, lg: float) -> GroundTruth:
    """The truth of one ``Lg`` slice: the requirement, robust over the ``rg_range`` lattice."""
    req = StabilityRequirement(cfg.margin, cfg.min_damping)
    grids = GridSet(lg, lg, cfg.rg_range[0], cfg.rg_range[1], 1, cfg.n_rg)
    return GroundTruth(params, req, grids)


def train_adaptive_region(
    config: RegionTrainConfig,
    params: VSCParams | None = None,
    *,
    log: Callable[[str], None] | None = None,
    progress_factory: Callable[[str], Callable[[int, int], None]] | None = None,
):
    """Train a :class:`~cisopt.region.GridAdaptiveRegion`: DNN2 on ``(vd, id, iq, Lg)``.

    The same steps as :func:`train_region`, per grid-inductance slice:

    1. **Labels** on ``n_lg`` slices spanning ``lg_range`` (ends included):
       uniform and boundary points of each slice, labelled by the ground
       truth of that ``Lg`` (margin, damping) *robust over* the grid
       resistance lattice of ``rg_range``.
    2. **DNN2** learns ``P(stable | vd, id, iq, Lg)`` on all slices at once.
    3. **Calibrate tau** on ``2 n_lg - 1`` slices — the training slices and the
       midpoints between them, where the network interpolates — with uniform
       and true-boundary points of each: one ``tau`` for all.
    4. **Falsify** the learned boundary (:func:`falsify_tau`) on every
       calibration slice, raising ``tau`` until a whole pass over the slices
       finds no truly unstable point.
    5. **Evaluate** on held-out points at grid inductances drawn uniformly
       (continuous, not on the lattice).
    """
    import torch

    from cisopt.region.region import GridAdaptiveRegion

    cfg = config
    if cfg.grid_uncertainty != "adaptive":
        raise InvalidParameterError("train_adaptive_region needs grid_uncertainty = 'adaptive'; "
                                    f"got {cfg.grid_uncertainty!r}")
    params = params or VSCParams()
    if params.lcl:
        raise InvalidParameterError("a grid-adaptive region models a series R-L grid; the LCL "
                                    "system is not supported")
    say = log or (lambda _msg: None)
    bar = progress_factory or (lambda _label: None)
    torch.manual_seed(cfg.seed)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    lo, hi = cfg.lg_range
    if not lo < hi:
        raise InvalidParameterError(f"lg_range of an adaptive region must have low < high; got "
                                    f"{list(cfg.lg_range)!r}")
    n_slices = max(cfg.n_lg, 2)
    lgs = np.linspace(lo, hi, n_slices)
    truths = {float(lg): _slice_truth(cfg, params.replace(Lg=float(lg)), float(lg)) for lg in lgs}

    t0 = time.perf_counter()
    rng = np.random.default_rng([cfg.seed, 104729, 4])
    xs, ys = [], []
    tick = bar("labels")
    for k, lg in enumerate(lgs):
        truth = truths[float(lg)]
        uni = sample_domain(cfg, max(cfg.n_uniform // n_slices, 1), rng)
        ob, lb = boundary_samples(truth.stable, cfg, rng,
                                  n_seeds=max(cfg.n_boundary_seeds // n_slices, 1))
        o = np.concatenate([uni, ob])
        xs.append(np.column_stack([o, np.full(len(o), lg)]))
        ys.append(np.concatenate([truth.stable(uni), lb]))
        if tick is not None:
            tick(k + 1, n_slices)
    x_tr, y_tr = np.concatenate(xs), np.concatenate(ys)
    timings["labels_s"] = time.perf_counter() - t0
    req_text = StabilityRequirement(cfg.margin, cfg.min_damping).describe()
    say(f"labels: {n_slices} Lg slices in [{lo * 1e3:g}, {hi * 1e3:g}] mH, {len(x_tr)} points, "
        f"{100 * y_tr.mean():.1f} % stable ({req_text}, "
        f"robust over Rg in [{cfg.rg_range[0]:g}, {cfg.rg_range[1]:g}] Ohm)")
    t0 = time.perf_counter()
    net, stats = train_dnn2(x_tr, y_tr, cfg.dnn2, seed=cfg.seed, progress=bar("DNN2"))
    timings["dnn2_s"] = time.perf_counter() - t0
    base = dict(**net_arrays(net), params=params, domain=_domain(cfg),
                lg_range=(float(lo), float(hi)),
                rg_range=(float(cfg.rg_range[0]), float(cfg.rg_range[1])))
    adaptive = GridAdaptiveRegion(tau=0.5, **base)

    # --- calibrate one tau over the training slices and the midpoints between them
    t0 = time.perf_counter()
    cal_lgs = np.linspace(lo, hi, 2 * n_slices - 1)
    cal_truth = {float(lg): truths.get(float(lg)) or _slice_truth(cfg, params.replace(
        Lg=float(lg)), float(lg)) for lg in cal_lgs}
    p_unstable = [np.zeros(0)]
    per_slice = []
    rng_cal = np.random.default_rng([cfg.seed, 7919, 3, 4])
    n_cal = max(cfg.n_calibration // len(cal_lgs), 1)
    n_cal_b = max(cfg.n_calibration_boundary_seeds // len(cal_lgs), 1)
    stable_probs = []
    for lg in cal_lgs:
        truth = cal_truth[float(lg)]
        reg = adaptive.at(float(lg))
        u = sample_domain(cfg, n_cal, rng_cal)
        su = truth.stable(u)
        bo, bl = boundary_samples(truth.stable, cfg, rng_cal, n_seeds=n_cal_b)
        pu, pb = reg.probability(u), reg.probability(bo) if len(bo) else np.zeros(0)
        bad = np.concatenate([pu[~su], pb[~bl]])
        p_unstable.append(bad)
        stable_probs.append(pu[su])
        per_slice.append({"Lg": float(lg), "max_p_truly_unstable": float(bad.max())
                          if bad.size else 0.0})
    p_max_unstable = float(np.concatenate(p_unstable).max()) if any(
        a.size for a in p_unstable) else 0.0
    tau = float(min(max(0.5, np.nextafter(p_max_unstable, 1.0)), 1.0 - 1e-12))
    falsification = []
    if cfg.falsify:
        for _ in range(4):  # passes: a raised tau moves the level set of every slice
            raised = False
            for lg in cal_lgs:
                reg = adaptive.at(float(lg))
                reg.tau = tau
                t_new, rep_ = falsify_tau(reg, cfg, truth=cal_truth[float(lg)],
                                          n_points=max(cfg.falsify_points // len(cal_lgs), 1),
                                          seed=cfg.seed + int(round(lg * 1e6)))
                falsification.append({"Lg": float(lg), **rep_})
                if t_new > tau:
                    tau, raised = t_new, True
            if not raised:
                break
    timings["calibration_s"] = time.perf_counter() - t0
    sp = np.concatenate(stable_probs)
    calibration = {"tau": tau, "max_p_truly_unstable": p_max_unstable, "slices": per_slice,
                   "n_slices": int(len(cal_lgs)),
                   "stable_share_given_up": float((sp < tau).mean()) if sp.size else 0.0,
                   "falsification": falsification}

    # --- evaluate at grid inductances off the lattice
    rng_ev = np.random.default_rng([cfg.seed, 7919, 1, 4])
    ev_lgs = rng_ev.uniform(lo, hi, 20)
    truth_all, p_all, band_all = [], [], []
    for lg in ev_lgs:
        truth = _slice_truth(cfg, params.replace(Lg=float(lg)), float(lg))
        o = sample_domain(cfg, max(cfg.n_evaluation // len(ev_lgs), 1), rng_ev)
        r = truth.evaluate(o)
        truth_all.append(r.ok)
        band_all.append(np.abs(r.margin - cfg.margin) < cfg.band_margin)
        p_all.append(adaptive.at(float(lg)).probability(o))
    st, pr, bd = np.concatenate(truth_all), np.concatenate(p_all), np.concatenate(band_all)
    metrics = {
        "evaluation": {"at_tau": classification_report(st, pr, tau, bd),
                       "at_0.5": classification_report(st, pr, 0.5, bd),
                       "band_margin_per_s": cfg.band_margin,
                       "lg_values": [float(v) for v in ev_lgs]},
        "calibration": calibration,
        "dnn2_train": stats,
    }
    timings["total_s"] = time.perf_counter() - t_start
    metadata = {
        "config": cfg.to_dict(),
        "ground_truth": {"requirement": StabilityRequirement(cfg.margin,
                                                             cfg.min_damping).to_dict(),
                         "grids": {"input": "Lg", "lg_slices": [float(v) for v in lgs],
                                   "rg_range": list(cfg.rg_range), "n_rg": cfg.n_rg}},
        "train_data_sha256": _hash(x_tr, y_tr.astype(np.uint8)),
        "n_train": int(len(x_tr)),
        "metrics": metrics,
        "timings": timings,
    }
    return GridAdaptiveRegion(tau=tau, metadata=metadata, **base)
