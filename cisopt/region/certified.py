r"""The certified stability region: branch and bound over the operating box.

:func:`certify_region` covers the operating box (paper: vd 100-200 V, id and
iq -20...20 A) with cells and asks :class:`~cisopt.model.certify.CellCertifier`
for a verdict on each: *certified stable* (every point of the cell has every
pole at ``Re lambda < -sigma``, a Lyapunov/inertia proof checked in ball
arithmetic), *certified unstable*, or *unknown*. Unknown cells are cut in two
along the axis that costs them most slack, down to a minimum width
(``min_width``, default 1 V x 1/16 A x 1/16 A); a cell whose float64 slack
predicts that even the minimum width will not decide it is left unknown at
once (cells across the boundary included: splitting them all to the minimum
width cost more than twice the time on the paper system). The result is a
:class:`Certificate`: the cells, their verdicts, the parameters and ``sigma``
they hold for, written as one hashed ``.npz`` (schema :data:`CERTIFICATE_SCHEMA`).

The certified-stable cells are a union of boxes; at a measured ``vd`` they
are a union of rectangles in ``(id, iq)``, so membership and the nearest
certified point are exact and cheap (:meth:`Certificate.contains`,
:meth:`Certificate.rectangles`). For queries the stable cells are also
merged into fewer, larger boxes (a union of the same points; ``boxes`` in
the file).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import InputFileError, InvalidParameterError
from cisopt.manifest import content_sha256, read_hashed_npz, write_hashed_npz
from cisopt.model import CellCertifier, Verdict, VSCParams, system_of
from cisopt.parallel import map_cells
from cisopt.region.region import DEFAULT_DOMAIN

__all__ = ["Certificate", "CERTIFICATE_SCHEMA", "CertificateFileError", "certify_region",
           "sample_cells", "merge_boxes", "region_vs_certificate",
           "default_certificate_path", "load_default_certificate", "DEFAULT_MIN_WIDTH",
           "DEFAULT_GRID"]

CERTIFICATE_SCHEMA = "cisopt.certificate/1"
#: Smallest cell the branch and bound cuts to: (vd V, id A, iq A), full widths.
DEFAULT_MIN_WIDTH: tuple[float, float, float] = (1.0, 0.0625, 0.0625)
#: Cells per axis of the starting grid over the domain.
DEFAULT_GRID: tuple[int, int, int] = (10, 16, 16)
_KEY = "__certificate__"


class CertificateFileError(InputFileError):
    """A certificate file that cannot be read, is corrupt or does not match."""


@dataclass(frozen=True, eq=False)
class Certificate:
    """Verdicts on a cover of the operating box by cells.

    Attributes:
        lo, hi: Cell corners ``(m, 3)`` (vd V, id A, iq A).
        verdict: :class:`~cisopt.model.certify.Verdict` per cell (int8).
        params: The system the proof is for.
        sigma: The margin (1/s): stable means ``Re lambda < -sigma``.
        domain: The box the cells cover.
        metadata: How it was made (min width, grid, times, counts).
        boxes_lo, boxes_hi: The stable cells merged into fewer boxes (the
            same union), for queries.

    Example:
        >>> cert = load_default_certificate()
        >>> bool(cert.contains([(171.5, 10.0, -3.0)])[0])
        True
    """

    lo: np.ndarray
    hi: np.ndarray
    verdict: np.ndarray
    params: VSCParams
    sigma: float
    domain: tuple[tuple[float, float], ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    boxes_lo: np.ndarray | None = None
    boxes_hi: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.boxes_lo is None:
            s = self.verdict == Verdict.STABLE
            blo, bhi = merge_boxes(self.lo[s], self.hi[s])
            object.__setattr__(self, "boxes_lo", blo)
            object.__setattr__(self, "boxes_hi", bhi)
        object.__setattr__(self, "_index", _SliceIndex(self.boxes_lo, self.boxes_hi,
                                                        self.domain[0]))
        object.__setattr__(self, "_inner", {})

    # ------------------------------------------------------------ summary
    @property
    def n_cells(self) -> int:
        """Number of cells."""
        return int(self.verdict.size)

    def volume(self, verdict: Verdict | int) -> float:
        """Volume (V A^2) of the cells with this verdict."""
        sel = self.verdict == int(verdict)
        return float(np.prod(self.hi[sel] - self.lo[sel], axis=1).sum())

    def shares(self) -> dict[str, float]:
        """Share of the domain's volume that is certified stable, unstable, unknown."""
        tot = float(np.prod([b - a for a, b in self.domain]))
        return {v.name.lower(): self.volume(v) / tot for v in Verdict}

    # ------------------------------------------------------------ queries
    def contains(self, ops: object) -> np.ndarray:
        """Whether each operating point ``(n, 3)`` lies in a (closed) certified-stable cell."""
        o = np.atleast_2d(np.asarray(ops, dtype=float))
        return self._index.contains(o)  # type: ignore[attr-defined]

    def cells_at(self, vd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every cell (any verdict) at ``vd``: ``(lo, hi, verdict)`` in ``(id, iq)``."""
        sel = (self.lo[:, 0] <= vd) & (vd <= self.hi[:, 0])
        return self.lo[sel, 1:3], self.hi[sel, 1:3], self.verdict[sel]

    def rectangles(self, vd: float, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The certified-stable rectangles ``(lo, hi)`` in ``(id, iq)`` at ``vd``.

        ``margin`` (A) shrinks every merged box by that much in id and iq
        (boxes narrower than twice it drop out): a point inside lies at least
        ``margin`` inside a certified box. The last few answers are kept: one
        projection asks for the same vd up to three times.
        """
        if margin == 0.0:
            return self._index.at(float(vd))  # type: ignore[attr-defined]
        inner = self._inner.get(margin)  # type: ignore[attr-defined]
        if inner is None:
            d = np.array([0.0, margin, margin])
            lo, hi = self.boxes_lo + d, self.boxes_hi - d
            ok = np.all(hi[:, 1:] >= lo[:, 1:], axis=1)
            inner = _SliceIndex(lo[ok], hi[ok], self.domain[0])
            self._inner[margin] = inner  # type: ignore[attr-defined]
        return inner.at(float(vd))

    # ------------------------------------------------------------ file
    def _content(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        header = {
            "schema": CERTIFICATE_SCHEMA,
            "params": self.params.to_dict(),
            "system": system_of(self.params),
            "sigma": self.sigma,
            "domain": [list(d) for d in self.domain],
            "metadata": self.metadata,
        }
        arrays = {"lo": self.lo, "hi": self.hi, "verdict": self.verdict.astype(np.int8),
                  "boxes_lo": self.boxes_lo, "boxes_hi": self.boxes_hi}
        return header, arrays

    @property
    def sha256(self) -> str:
        """SHA-256 of the whole content (:func:`cisopt.manifest.content_sha256`)."""
        return content_sha256(*self._content())

    def save(self, path: str | Path) -> str:
        """Write the certificate to ``path`` (compressed ``.npz``); returns its hash."""
        header, arrays = self._content()
        return write_hashed_npz(path, _KEY, header, arrays, compressed=True)

    @classmethod
    def load(cls, path: str | Path) -> Certificate:
        """Read a certificate file; a corrupt, truncated or foreign file raises."""
        header, arrays, _ = read_hashed_npz(
            path, _KEY, schema=CERTIFICATE_SCHEMA, what="certificate file",
            error=CertificateFileError, missing_error=CertificateFileError,
            header_fields=("schema", "params", "system", "sigma", "domain", "metadata"))
        try:
            lo = np.asarray(arrays["lo"], dtype=float)
            hi = np.asarray(arrays["hi"], dtype=float)
            verdict = np.asarray(arrays["verdict"], dtype=np.int8)
            blo = np.asarray(arrays["boxes_lo"], dtype=float)
            bhi = np.asarray(arrays["boxes_hi"], dtype=float)
        except KeyError as exc:
            raise CertificateFileError(
                f"certificate file '{path}' lacks the array {exc.args[0]!r}") from None
        if not (lo.shape == hi.shape and lo.ndim == 2 and lo.shape[1] == 3
                and verdict.shape == (lo.shape[0],) and blo.shape == bhi.shape):
            raise CertificateFileError(
                f"certificate file '{path}' has inconsistent cell arrays: lo {lo.shape}, "
                f"hi {hi.shape}, verdict {verdict.shape}")
        return cls(lo=lo, hi=hi, verdict=verdict, params=VSCParams.from_dict(header["params"]),
                   sigma=float(header["sigma"]),
                   domain=tuple(tuple(float(x) for x in d) for d in header["domain"]),
                   metadata=dict(header["metadata"]), boxes_lo=blo, boxes_hi=bhi)


class _SliceIndex:
    """Boxes binned along vd so that the rectangles at one vd are found in O(bin)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, vd_range: tuple[float, float],
                 n_bins: int = 1000) -> None:
        self.lo, self.hi = lo, hi
        self.v0, self.v1 = float(vd_range[0]), float(vd_range[1])
        self.n_bins = n_bins
        self.w = (self.v1 - self.v0) / n_bins
        first = np.clip(np.floor((lo[:, 0] - self.v0) / self.w).astype(int), 0, n_bins - 1)
        last = np.clip(np.floor((hi[:, 0] - self.v0) / self.w).astype(int), 0, n_bins - 1)
        counts = np.zeros(n_bins + 1, dtype=int)
        np.add.at(counts, first, 1)
        np.add.at(counts, last + 1, -1)
        per_bin = np.cumsum(counts)[:n_bins]
        self.start = np.concatenate([[0], np.cumsum(per_bin)])
        idx = np.empty(int(self.start[-1]), dtype=np.int64)
        fill = self.start[:-1].copy()
        for k in range(lo.shape[0]):  # boxes span few bins
            for b in range(first[k], last[k] + 1):
                idx[fill[b]] = k
                fill[b] += 1
        self.idx = idx
        self.lo_i, self.hi_i = lo[:, 1:3].copy(), hi[:, 1:3].copy()
        self._empty = (np.zeros((0, 2)), np.zeros((0, 2)))
        # per bin: the rectangles of the boxes that cover the whole bin, prebuilt, and the
        # few boxes that start or end inside it (filtered at the query)
        self._full: list[tuple[np.ndarray, np.ndarray]] = []
        self._part: list[np.ndarray] = []
        for b in range(n_bins):
            cand = idx[self.start[b]:self.start[b + 1]]
            # a little wider than the bin: a vd the query maps here lies inside it, whatever
            # the rounding of (vd - v0) / w
            b0, b1 = self.v0 + b * self.w - 1e-6, self.v0 + (b + 1) * self.w + 1e-6
            full = (lo[cand, 0] <= b0) & (hi[cand, 0] >= b1)
            self._full.append((self.lo_i[cand[full]], self.hi_i[cand[full]]))
            self._part.append(cand[~full])
        self._recent: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def at(self, vd: float) -> tuple[np.ndarray, np.ndarray]:
        hit = self._recent.get(vd)
        if hit is not None:
            return hit
        out = self._at(vd)
        if len(self._recent) >= 8:
            self._recent.pop(next(iter(self._recent)))
        self._recent[vd] = out
        return out

    def contains(self, o: np.ndarray) -> np.ndarray:
        """Membership of points ``(n, 3)`` in the union of the boxes, vectorized per bin."""
        out = np.zeros(o.shape[0], dtype=bool)
        if self.lo.shape[0] == 0:
            return out
        if o.shape[0] <= 16:  # one action (or its stencil): the cached rectangles at its vd
            for k in range(o.shape[0]):
                lo, hi = self.at(float(o[k, 0]))
                p = o[k, 1:3]
                out[k] = bool(np.any((lo[:, 0] <= p[0]) & (p[0] <= hi[:, 0])
                                     & (lo[:, 1] <= p[1]) & (p[1] <= hi[:, 1])))
            return out
        inr = (o[:, 0] >= self.v0) & (o[:, 0] <= self.v1)
        b = np.minimum(((o[:, 0] - self.v0) / self.w).astype(int), self.n_bins - 1)
        for bb in np.unique(b[inr]):
            pts = np.flatnonzero(inr & (b == bb))
            cand = self.idx[self.start[bb]:self.start[bb + 1]]
            if cand.size == 0:
                continue
            for s in range(0, pts.size, 256):
                p = o[pts[s:s + 256]]
                hit = ((self.lo[cand][None] <= p[:, None]) & (p[:, None] <= self.hi[cand][None]))
                out[pts[s:s + 256]] = hit.all(axis=2).any(axis=1)
        return out

    def _at(self, vd: float) -> tuple[np.ndarray, np.ndarray]:
        if not (self.v0 <= vd <= self.v1) or self.lo.shape[0] == 0:
            return self._empty
        b = min(int((vd - self.v0) / self.w), self.n_bins - 1)
        part = self._part[b]
        full_lo, full_hi = self._full[b]
        if part.size == 0:
            return full_lo, full_hi
        sel = part[(self.lo[part, 0] <= vd) & (vd <= self.hi[part, 0])]
        if sel.size == 0:
            return full_lo, full_hi
        return (np.concatenate([full_lo, self.lo_i[sel]]),
                np.concatenate([full_hi, self.hi_i[sel]]))


def merge_boxes(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge boxes that share two ranges exactly and touch along the third.

    The union is unchanged (every output box is the union of input boxes);
    repeated over the axes until nothing merges.
    """
    lo, hi = lo.copy(), hi.copy()
    changed = True
    while changed and lo.shape[0] > 1:
        changed = False
        for ax in (2, 1, 0):
            others = [k for k in range(3) if k != ax]
            key = np.column_stack([lo[:, others], hi[:, others], lo[:, ax]])
            order = np.lexsort(key.T[::-1])
            lo, hi = lo[order], hi[order]
            keep = np.ones(lo.shape[0], dtype=bool)
            cur = 0
            for k in range(1, lo.shape[0]):
                same = (np.array_equal(lo[k, others], lo[cur, others])
                        and np.array_equal(hi[k, others], hi[cur, others]))
                if same and lo[k, ax] == hi[cur, ax]:
                    hi[cur, ax] = hi[k, ax]
                    keep[k] = False
                    changed = True
                else:
                    cur = k
            lo, hi = lo[keep], hi[keep]
    return lo, hi


# ----------------------------------------------------------------- branch and bound
@lru_cache(maxsize=4)
def _certifier(params_items: tuple, sigma: float, verify: bool) -> CellCertifier:
    return CellCertifier(VSCParams(**dict(params_items)), sigma=sigma, verify=verify)


def _certify_chunk(params_items: tuple, sigma: float, verify: bool, lo: np.ndarray,
                   hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = _certifier(params_items, sigma, verify).certify(lo, hi)
    return r.verdict, r.slack, r.split_axis


def region_vs_certificate(region: Any, cert: Certificate, *, n: int = 100_000,
                          seed: int = 0) -> dict[str, float]:
    """The learned set S_tau against the certificate, by ``n`` uniform points of the domain.

    Returns the shares of the domain's volume that are learned-safe
    (``learned``), certified stable (``certified``, exact) and truly stable
    (``true``, eigenvalues), and: the share of the learned set that is
    certified (``learned_certified``), the share of the certified volume the
    learned set leaves out (``certified_not_learned``) and the share of the
    learned set that is truly unstable (``learned_unstable``).
    """
    from cisopt.model import eigen_stability

    rng = np.random.default_rng(seed)
    dom = np.array(cert.domain)
    pts = dom[:, 0] + (dom[:, 1] - dom[:, 0]) * rng.random((n, 3))
    learned = region.is_safe(pts)
    certified = cert.contains(pts)
    true = eigen_stability(pts, cert.params).margin > cert.sigma
    return {
        "learned": float(learned.mean()),
        "certified": cert.shares()["stable"],
        "certified_mc": float(certified.mean()),
        "true": float(true.mean()),
        "learned_certified": float((learned & certified).sum() / max(learned.sum(), 1)),
        "certified_not_learned": float((certified & ~learned).sum() / max(certified.sum(), 1)),
        "learned_unstable": float((learned & ~true).sum() / max(learned.sum(), 1)),
        "certified_unstable": float((certified & ~true).sum()),
        "n": n,
        "seed": seed,
    }


def sample_cells(cert: Certificate, verdict: Verdict | int, n: int,
                 rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn uniformly from the union of the cells with ``verdict``.

    Cells are drawn in proportion to their volume, then a point uniformly in
    the cell: the soundness check of a certificate evaluates these points'
    eigenvalues (:func:`cisopt.model.eigen_stability`).
    """
    sel = np.flatnonzero(cert.verdict == int(verdict))
    if sel.size == 0:
        return np.zeros((0, 3))
    vol = np.prod(cert.hi[sel] - cert.lo[sel], axis=1)
    k = rng.choice(sel, size=n, p=vol / vol.sum())
    return cert.lo[k] + (cert.hi[k] - cert.lo[k]) * rng.random((n, 3))


def certify_region(
    params: VSCParams | None = None,
    *,
    sigma: float = 0.0,
    domain: tuple[tuple[float, float], ...] = DEFAULT_DOMAIN,
    grid: tuple[int, int, int] = DEFAULT_GRID,
    min_width: tuple[float, float, float] = DEFAULT_MIN_WIDTH,
    verify: bool = True,
    backend: str = "serial",
    n_jobs: int = -1,
    chunk: int = 512,
    progress: Callable[[int, int], None] | None = None,
    certifier: CellCertifier | None = None,
) -> Certificate:
    """Branch and bound: certify the operating box cell by cell.

    Args:
        params: System parameters (default: the paper's).
        sigma: Margin (1/s) the stable verdict proves.
        domain: The box ``((vd_lo, vd_hi), (id_lo, id_hi), (iq_lo, iq_hi))``.
        grid: Cells per axis of the starting grid.
        min_width: Smallest cell widths ``(vd, id, iq)``; an undecided cell
            this small (or predicted to stay undecided at it) is unknown.
        verify: Redo every decided cell in ball arithmetic (the proof);
            ``False`` keeps float64 verdicts (exploration only; recorded).
        backend, n_jobs: Execution backend of the cell batches
            (:func:`cisopt.parallel.map_cells`).
        chunk: Cells per task.
        progress: Called as ``progress(volume_decided_or_final, total)`` in
            units of 1/10000 of the domain's volume.
        certifier: A prebuilt :class:`~cisopt.model.certify.CellCertifier`
            (or subclass) to use instead of one built from ``params``,
            ``sigma`` and ``verify``; serial backend only.

    Returns:
        The :class:`Certificate`.
    """
    params = params if params is not None else VSCParams()
    dom = np.array(domain, dtype=float)
    if dom.shape != (3, 2) or not np.all(dom[:, 1] > dom[:, 0]):
        raise InvalidParameterError(f"domain must be three (lo, hi) ranges with hi > lo; "
                                    f"got {domain!r}")
    grid_a = np.asarray(grid, dtype=int)
    if grid_a.shape != (3,) or (grid_a < 1).any():
        raise InvalidParameterError(f"grid must be three integers >= 1; got {grid!r}")
    minw = np.asarray(min_width, dtype=float)
    if minw.shape != (3,) or not np.all(minw > 0):
        raise InvalidParameterError(f"min_width must be three widths > 0; got {min_width!r}")
    if certifier is not None:
        params, sigma, verify = certifier.params, certifier.sigma, certifier.verify
    else:
        CellCertifier(params, sigma=sigma, verify=False)  # refuse unsupported systems up front
    t0 = time.perf_counter()
    axes = [np.linspace(a, b, n + 1) for (a, b), n in zip(dom, grid_a, strict=True)]
    mesh = np.stack(np.meshgrid(*[np.arange(n) for n in grid_a], indexing="ij"), -1)
    mesh = mesh.reshape(-1, 3)
    lo = np.column_stack([axes[k][mesh[:, k]] for k in range(3)])
    hi = np.column_stack([axes[k][mesh[:, k] + 1] for k in range(3)])
    total_vol = float(np.prod(dom[:, 1] - dom[:, 0]))
    items = tuple(sorted(params.to_dict().items()))
    out_lo, out_hi, out_v = [], [], []
    done_vol, evaluated, levels = 0.0, 0, 0
    while lo.shape[0]:
        levels += 1
        if certifier is not None:
            r1 = certifier.certify(lo, hi)
            res = [(r1.verdict, r1.slack, r1.split_axis)]
        else:
            tasks = [(items, float(sigma), bool(verify), lo[s:s + chunk], hi[s:s + chunk])
                     for s in range(0, lo.shape[0], chunk)]
            res = map_cells(_certify_chunk, tasks, backend=backend, n_jobs=n_jobs)
        verdict = np.concatenate([r[0] for r in res])
        slack = np.concatenate([r[1] for r in res])
        axis = np.concatenate([r[2] for r in res])
        evaluated += lo.shape[0]
        w = hi - lo
        dec = verdict != Verdict.UNKNOWN
        # what the float slack predicts: Q's spread is linear in the cell size (a cell across
        # the boundary is given up too: splitting every such cell to the minimum width costs
        # more cells than the volume it would win, measured)
        shrink = np.where(np.isfinite(slack), 0.5 / np.maximum(1.0 - slack, 1e-12), 0.0)
        reachable = np.any(w[:, 1:] * np.minimum(shrink, 1.0)[:, None] >= minw[1:] * 0.999,
                           axis=1) | (slack > 0)
        splittable = w > minw * 1.0001
        ax = axis.copy()
        bad = ~splittable[np.arange(ax.size), ax]
        for k in np.flatnonzero(bad & ~dec):
            cand = np.flatnonzero(splittable[k])
            if cand.size:
                ax[k] = cand[np.argmax(w[k, cand] / minw[cand])]
        can = ~dec & splittable[np.arange(ax.size), ax] & reachable
        final = ~can
        out_lo.append(lo[final])
        out_hi.append(hi[final])
        out_v.append(np.where(dec, verdict, Verdict.UNKNOWN)[final].astype(np.int8))
        done_vol += float(np.prod(w[final], axis=1).sum())
        if progress is not None:
            progress(int(round(1e4 * done_vol / total_vol)), 10_000)
        lo, hi, ax = lo[can], hi[can], ax[can]
        r = np.arange(ax.size)
        mid = (lo[r, ax] + hi[r, ax]) / 2.0
        hi1, lo2 = hi.copy(), lo.copy()
        hi1[r, ax] = mid
        lo2[r, ax] = mid
        lo, hi = np.vstack([lo, lo2]), np.vstack([hi1, hi])
    LO, HI, V = np.vstack(out_lo), np.vstack(out_hi), np.concatenate(out_v)
    order = np.lexsort((LO[:, 2], LO[:, 1], LO[:, 0]))
    LO, HI, V = LO[order], HI[order], V[order]
    meta = {
        "method": "Lyapunov/inertia certificate at the cell vertices (multilinear enclosure "
                  "+ curvature remainder), ball-arithmetic check (cisopt.model.certify)",
        "verified": bool(verify),
        "balanced": bool((certifier or _certifier(items, float(sigma), bool(verify))).balance),
        "min_width": [float(x) for x in minw],
        "grid": [int(x) for x in grid_a],
        "levels": levels,
        "cells_evaluated": evaluated,
        "seconds": round(time.perf_counter() - t0, 1),
        "eval_rel_error": (certifier or _certifier(items, float(sigma), bool(verify))
                           ).eval_rel_error,
        "backend": backend,
    }
    cert = Certificate(lo=LO, hi=HI, verdict=V, params=params, sigma=float(sigma),
                       domain=tuple((float(a), float(b)) for a, b in dom), metadata=meta)
    meta["shares"] = {k: round(v, 6) for k, v in cert.shares().items()}
    meta["n_boxes"] = int(cert.boxes_lo.shape[0])
    return cert


# ----------------------------------------------------------------- shipped files
def default_certificate_path(params: VSCParams | None = None) -> Path:
    """The shipped certificate file of the preset of ``params`` (``cisopt/data``)."""
    name = system_of(params if params is not None else VSCParams())
    fname = "certificate_default.npz" if name == "paper" else f"certificate_{name}.npz"
    return Path(str(resources.files("cisopt.data") / fname))


@lru_cache(maxsize=8)
def _load_shipped(path: str, mtime_ns: int) -> Certificate:
    # a certificate is immutable: one read per file and version per process, shared by
    # every certified projector and gate (the query caches it holds are pure)
    return Certificate.load(path)


def load_default_certificate(params: VSCParams | None = None) -> Certificate:
    """The shipped certificate for ``params`` (it must be for exactly these parameters).

    Read once per process (and again if the file changes).
    """
    params = params if params is not None else VSCParams()
    path = default_certificate_path(params)
    if not path.is_file():
        raise CertificateFileError(
            f"no certificate is shipped for system {system_of(params)!r} ({path.name}); "
            "make one with: cisopt certify --system NAME --output FILE")
    cert = _load_shipped(str(path), path.stat().st_mtime_ns)
    if cert.params != params:
        raise CertificateFileError(
            f"the shipped certificate '{path.name}' is for other parameters than these; "
            "certify these with: cisopt certify --output FILE")
    return cert


