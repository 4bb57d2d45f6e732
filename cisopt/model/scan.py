"""Multi-operating-point (MOP) impedance scans: operating grid x frequencies.

The paper (Sec. IV-A) scans "vd 100-200 V step 10, id 0-20 A step 1, iq
-20...20 A step 10, fp 1-100 Hz step 1" and reports 18,081 samples. That
count is 21 x 21 x 41, which fits vd step 5 V and iq step 1 A, not the steps
stated (11 x 21 x 5 = 1,155 points). Both are offered:

* ``paper-count`` (default): vd 100:200:5, id 0:20:1, iq -20:20:1 - the
  18,081 operating points the paper's sample count implies, and an iq
  resolution (1 A) that can resolve the boundary;
* ``paper-text``: vd 100:200:10, id 0:20:1, iq -20:20:10 - the steps as
  written (1,155 points; only five iq levels);
* ``charging``: like ``paper-count`` with id -20:20:1 (35,301 points), the
  domain the ESS actually visits when it charges (P < 0).

Every preset uses fp 1:100:1 Hz. Each axis can be overridden with a
``start:stop:step`` range (both ends included).

The eigenvalue labels are plain stability (``max Re lambda < 0``) unless the scan
is run with a :class:`~cisopt.model.uncertainty.StabilityRequirement`: then
``stable_eigen`` means the requirement holds (``margin_eigen`` stays
``-max Re lambda``) and the requirement is recorded in the file's metadata
(``"requirement"``; a file without it, as every file written before, is plain).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import InputFileError, InvalidParameterError, did_you_mean
from cisopt.model.gnc import gnc_full
from cisopt.model.impedance import impedance_analytic, impedance_by_injection
from cisopt.model.params import VSCParams
from cisopt.model.stability import eigen_stability
from cisopt.model.uncertainty import StabilityRequirement, min_damping
from cisopt.model.vsc import GridFollowingVSC
from cisopt.types import FloatArray

__all__ = [
    "AxisRange",
    "ScanGrid",
    "GRID_PRESETS",
    "ScanResult",
    "run_scan",
    "save_scan",
    "load_scan",
    "SCAN_SCHEMA",
    "IMPEDANCE_METHODS",
    "get_grid",
    "scan_config",
]

SCAN_SCHEMA = "cisopt.scan/1"


@dataclass(frozen=True)
class AxisRange:
    """An inclusive range ``start:stop:step``."""

    start: float
    stop: float
    step: float

    def values(self) -> FloatArray:
        """The grid values, both ends included."""
        n = int(np.floor((self.stop - self.start) / self.step + 1e-9)) + 1
        return self.start + self.step * np.arange(n)

    @classmethod
    def parse(cls, text: str, name: str) -> AxisRange:
        """Parse ``"start:stop:step"``; errors name the axis."""
        parts = text.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            start, stop, step = (float(x) for x in parts)
        except ValueError:
            raise InvalidParameterError(
                f"{name} must be START:STOP:STEP (e.g. 100:200:5); got {text!r}"
            ) from None
        rng = cls(start, stop, step)
        rng.check(name)
        return rng

    def check(self, name: str) -> None:
        """Raise unless finite with ``step > 0`` and ``stop >= start``."""
        vals = (self.start, self.stop, self.step)
        if not all(np.isfinite(vals)) or self.step <= 0 or self.stop < self.start:
            raise InvalidParameterError(
                f"{name} needs finite START <= STOP and STEP > 0; got "
                f"{self.start:g}:{self.stop:g}:{self.step:g}"
            )

    def __str__(self) -> str:
        return f"{self.start:g}:{self.stop:g}:{self.step:g}"


@dataclass(frozen=True)
class ScanGrid:
    """Operating grid and perturbation frequencies of a scan."""

    vd: AxisRange
    id: AxisRange
    iq: AxisRange
    fp: AxisRange

    def __post_init__(self) -> None:
        for name in ("vd", "id", "iq", "fp"):
            getattr(self, name).check(name)
        if self.vd.start <= 0:
            raise InvalidParameterError(f"vd must be > 0 V; got start {self.vd.start:g}")
        if self.fp.start <= 0:
            raise InvalidParameterError(f"fp must be > 0 Hz; got start {self.fp.start:g}")

    def operating_points(self) -> FloatArray:
        """All (vd, id, iq) of the grid, vd slowest, ``(n, 3)``."""
        g = np.meshgrid(self.vd.values(), self.id.values(), self.iq.values(), indexing="ij")
        return np.stack([a.ravel() for a in g], axis=1)

    def frequencies(self) -> FloatArray:
        """Perturbation frequencies (Hz)."""
        return self.fp.values()

    def with_axes(self, **axes: str | None) -> ScanGrid:
        """Override axes from ``start:stop:step`` strings (``None`` keeps)."""
        changes = {k: AxisRange.parse(v, k) for k, v in axes.items() if v is not None}
        return replace(self, **changes)

    def to_dict(self) -> dict[str, str]:
        """Axis ranges as strings."""
        return {k: str(getattr(self, k)) for k in ("vd", "id", "iq", "fp")}


def _grid(vd: str, id_: str, iq: str, fp: str = "1:100:1") -> ScanGrid:
    return ScanGrid(
        AxisRange.parse(vd, "vd"),
        AxisRange.parse(id_, "id"),
        AxisRange.parse(iq, "iq"),
        AxisRange.parse(fp, "fp"),
    )


#: Named scan grids (see the module docstring).
GRID_PRESETS: dict[str, ScanGrid] = {
    "paper-count": _grid("100:200:5", "0:20:1", "-20:20:1"),
    "paper-text": _grid("100:200:10", "0:20:1", "-20:20:10"),
    "charging": _grid("100:200:5", "-20:20:1", "-20:20:1"),
}


def get_grid(name: str) -> ScanGrid:
    """Preset by name; unknown names suggest the nearest."""
    try:
        return GRID_PRESETS[name]
    except KeyError:
        raise InvalidParameterError(
            f"unknown grid {name!r}{did_you_mean(name, GRID_PRESETS)}; "
            f"choose one of {', '.join(GRID_PRESETS)}"
        ) from None


@dataclass(frozen=True)
class ScanResult:
    """A MOP dataset.

    Attributes:
        ops: ``(n, 3)`` operating points (vd, id, iq).
        freqs: ``(F,)`` perturbation frequencies (Hz).
        Z: ``(n, F, 2, 2)`` complex converter impedance (Ohm), by
            ``impedance_method``: ``"analytic"`` (default, exact) or
            ``"injection"`` (two voltage injections as the paper measures;
            equal to the analytic one up to round-off amplified by the
            condition number of Zdq, ~1e4-1e7 at 1 Hz where the converter is
            a near-ideal current source).
        stable_eigen, margin_eigen, critical_hz: Ground-truth labels:
            ``stable_eigen`` is the requirement (plain stability when
            ``requirement`` is ``None``), ``margin_eigen`` is ``-max Re lambda``
            (1/s) either way.
        stable_gnc, margin_gnc: Full-GNC labels (``None`` when the scan was
            run with ``gnc_labels=False``).
        params: The system parameters.
        grid: The grid, as strings.
        manifest: Provenance.
        requirement: The requirement ``stable_eigen`` stands for; ``None``:
            plain stability (and every scan file without the record).
    """

    ops: FloatArray
    freqs: FloatArray
    Z: np.ndarray
    stable_eigen: np.ndarray
    margin_eigen: FloatArray
    critical_hz: FloatArray
    stable_gnc: np.ndarray | None
    margin_gnc: FloatArray | None
    params: VSCParams
    grid: dict[str, str]
    manifest: dict[str, Any]
    requirement: StabilityRequirement | None = None


IMPEDANCE_METHODS = ("analytic", "injection")


def _scan_chunk(ops: np.ndarray, freqs: np.ndarray, params: VSCParams, impedance_method: str,
                gnc_labels: bool,
                requirement: StabilityRequirement | None = None) -> dict[str, Any]:
    """Impedance and labels of one chunk of operating points (a backend cell)."""
    zfun = impedance_analytic if impedance_method == "analytic" else impedance_by_injection
    model = GridFollowingVSC(params)
    need_poles = requirement is not None and requirement.zeta_min > 0.0
    eig = eigen_stability(ops, model=model, return_poles=need_poles)
    if requirement is None:
        stable = eig.stable
    else:
        stable = requirement.holds(eig.margin, min_damping(eig.poles) if need_poles else None)
    gnc = gnc_full(ops, model=model) if gnc_labels else None
    return {"Z": zfun(ops, freqs, model=model), "stable": stable, "margin": eig.margin,
            "critical_hz": eig.critical_hz,
            "gnc_stable": None if gnc is None else gnc.stable,
            "gnc_margin": None if gnc is None else gnc.margin}


def run_scan(
    grid: ScanGrid,
    params: VSCParams | None = None,
    *,
    impedance_method: str = "analytic",
    gnc_labels: bool = True,
    requirement: StabilityRequirement | None = None,
    chunk: int = 2000,
    progress: Any = None,
    manifest: dict[str, Any] | None = None,
    backend: str = "serial",
    address: str | None = None,
    n_jobs: int = -1,
) -> ScanResult:
    """Scan the impedance and labels over ``grid``.

    ``progress`` is an optional callable ``progress(done, total)``;
    ``gnc_labels=False`` skips the full-GNC labels (about 1 ms per point).
    ``requirement`` sets what ``stable_eigen`` means (default: plain
    stability); the GNC labels stay plain stability (they cannot express a
    decay-rate margin).
    The points are cut into chunks of ``chunk`` that run on ``backend``
    (``serial``, ``joblib`` or ``ray`` at ``address``, see
    :func:`cisopt.parallel.map_cells`); the result does not depend on the
    backend or the chunk size.
    """
    from cisopt.parallel import map_cells

    if impedance_method not in IMPEDANCE_METHODS:
        raise InvalidParameterError(
            f"impedance_method must be one of {IMPEDANCE_METHODS}; got {impedance_method!r}"
            + did_you_mean(impedance_method, IMPEDANCE_METHODS)
        )
    if not (isinstance(chunk, int) and chunk >= 1):
        raise InvalidParameterError(f"chunk must be an integer >= 1; got {chunk!r}")
    if requirement is not None and not isinstance(requirement, StabilityRequirement):
        raise InvalidParameterError(
            f"requirement must be a StabilityRequirement or None; got {requirement!r}")
    model = GridFollowingVSC(params)
    ops = grid.operating_points()
    f = grid.frequencies()
    n = ops.shape[0]
    starts = list(range(0, n, chunk))
    cells = [(ops[s:s + chunk], f, model.params, impedance_method, gnc_labels, requirement)
             for s in starts]

    def tick(k: int, total: int) -> None:
        if progress is not None:
            progress(min(n, k * chunk), n)

    parts = map_cells(_scan_chunk, cells, backend=backend, address=address, n_jobs=n_jobs,
                      progress=tick)

    def cat(key: str) -> np.ndarray | None:
        if parts[0][key] is None:
            return None
        return np.concatenate([p[key] for p in parts])

    return ScanResult(
        ops=ops,
        freqs=f,
        Z=cat("Z"),
        stable_eigen=cat("stable"),
        margin_eigen=cat("margin"),
        critical_hz=cat("critical_hz"),
        stable_gnc=cat("gnc_stable"),
        margin_gnc=cat("gnc_margin"),
        params=model.params,
        grid=grid.to_dict(),
        manifest=manifest or {},
        requirement=requirement,
    )


def save_scan(result: ScanResult, path: str | Path) -> Path:
    """Write a scan as ``.npz`` (arrays + manifest) or tidy ``.csv`` (+ sidecar).

    The CSV has one row per (operating point, frequency) with the real and
    imaginary parts of ``Zdd, Zdq, Zqd, Zqq`` and the labels of the point.
    """
    from cisopt.manifest import write_sidecar

    path = Path(path)
    meta = dict(result.manifest)
    meta.update(schema=SCAN_SCHEMA, params=result.params.to_dict(), grid=result.grid,
                requirement=None if result.requirement is None else result.requirement.to_dict())
    if path.suffix == ".npz":
        arrays = {
            "ops": result.ops,
            "freqs": result.freqs,
            "Z": result.Z,
            "stable_eigen": result.stable_eigen,
            "margin_eigen": result.margin_eigen,
            "critical_hz": result.critical_hz,
        }
        if result.stable_gnc is not None:
            arrays.update(stable_gnc=result.stable_gnc, margin_gnc=result.margin_gnc)
        np.savez(path, manifest=np.array(json.dumps(meta, default=str)), **arrays)
        return path
    if path.suffix != ".csv":
        raise InvalidParameterError(f"scan output must end in .npz or .csv; got {path.name!r}")
    n, F = result.Z.shape[:2]
    rep = np.repeat(np.arange(n), F)
    cols = {
        "vd": result.ops[rep, 0],
        "id": result.ops[rep, 1],
        "iq": result.ops[rep, 2],
        "fp": np.tile(result.freqs, n),
    }
    for a, b, name in ((0, 0, "dd"), (0, 1, "dq"), (1, 0, "qd"), (1, 1, "qq")):
        z = result.Z[:, :, a, b].ravel()
        cols[f"Z{name}_re"] = z.real
        cols[f"Z{name}_im"] = z.imag
    cols["stable_eigen"] = result.stable_eigen[rep].astype(int)
    cols["margin_eigen"] = result.margin_eigen[rep]
    fmt = ["%.6g"] * 4 + ["%.10g"] * 8 + ["%d", "%.6g"]
    if result.stable_gnc is not None:
        cols["stable_gnc"] = result.stable_gnc[rep].astype(int)
        fmt.append("%d")
    data = np.column_stack(list(cols.values()))
    np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="", fmt=fmt)
    write_sidecar(path, meta)
    return path


def load_scan(path: str | Path) -> ScanResult:
    """Read a ``.npz`` scan written by :func:`save_scan`; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"scan file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as d:
            meta = json.loads(str(d["manifest"]))
            arrays = {k: d[k] for k in d.files if k != "manifest"}
    except (OSError, ValueError, KeyError) as exc:
        raise InputFileError(f"{str(path)!r} is not a cisopt scan (.npz): {exc}") from None
    if meta.get("schema") != SCAN_SCHEMA:
        raise InputFileError(
            f"{str(path)!r} has schema {meta.get('schema')!r}; expected {SCAN_SCHEMA!r}"
        )
    arrays.setdefault("stable_gnc", None)
    arrays.setdefault("margin_gnc", None)
    return ScanResult(
        params=VSCParams.from_dict(meta["params"]),
        grid=meta["grid"],
        manifest=meta,
        requirement=_requirement_of(meta, path),
        **arrays,
    )


def _requirement_of(meta: dict[str, Any], path: Path) -> StabilityRequirement | None:
    """The recorded requirement (``None`` where absent: plain, as every older file)."""
    req = meta.get("requirement")
    if req is None:
        return None
    try:
        return StabilityRequirement(sigma=req["sigma"], zeta_min=req["zeta_min"])
    except (TypeError, KeyError, InvalidParameterError) as exc:
        raise InputFileError(
            f"{str(path)!r} records a bad requirement {req!r}: {exc}") from None


def scan_config(
    grid: ScanGrid, params: VSCParams, impedance_method: str = "analytic",
    requirement: StabilityRequirement | None = None,
) -> dict[str, Any]:
    """The configuration recorded in a scan's manifest."""
    return {"grid": grid.to_dict(), "params": asdict(params), "impedance": impedance_method,
            "requirement": None if requirement is None else requirement.to_dict()}
