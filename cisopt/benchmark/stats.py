"""Statistics over training seeds and evaluation episodes: bootstrap intervals, IQM, differences.

A controller's score on the benchmark is a table ``values[s, e]``: training
seed ``s`` (one row for a controller that is not trained) by evaluation
episode ``e``, NaN where that seed did not play that episode (the ``split``
design deals the episodes to the seeds in turn). Its figure is the mean
over the cells played.

The interval is a two-way percentile bootstrap (Davison & Hinkley 1997,
ch. 3.8): each replicate redraws the seeds and the episodes with replacement,
independently, and recomputes the mean of the played cells. The episodes
are redrawn **together** for every controller (they all play the same
seeded disturbances), and the seeds together for controllers that run the
same trained agents (``group``; the bisection agent behind the oracle is the
bisection agent), independently otherwise. A difference or a ratio between
two controllers is computed replicate by replicate, so the pairing by
episode is kept; it is called significant when its 95 % interval excludes
0 (a ratio: 1). The interquartile mean (IQM: the mean of the middle 50 % of
the cells, Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice") is reported beside the mean as a figure less moved by
outlying episodes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as sps

__all__ = ["Scores", "Bootstrap", "iqm", "cluster_differences", "CONFIDENCE", "N_BOOTSTRAP"]

#: Coverage of the reported intervals.
CONFIDENCE = 0.95
#: Bootstrap replicates.
N_BOOTSTRAP = 4000


@dataclass(frozen=True)
class Scores:
    """One controller's per-(training seed, episode) values and its seed group.

    Attributes:
        values: ``(seeds, episodes)``, NaN where not played.
        group: Controllers of one group share their training seeds (and are
            redrawn together); ``None``: a controller that is not trained.
    """

    values: np.ndarray
    group: str | None = None

    def __post_init__(self) -> None:
        v = np.asarray(self.values, dtype=float)
        if v.ndim != 2 or v.size == 0:
            raise ValueError(f"values must be a non-empty (seeds, episodes) table; got shape "
                             f"{v.shape}")
        if not np.isfinite(v).any():
            raise ValueError("values must hold at least one played (finite) cell")
        object.__setattr__(self, "values", v)

    @property
    def mean(self) -> float:
        """Mean over the played cells."""
        return float(np.nanmean(self.values))

    @property
    def iqm(self) -> float:
        """Interquartile mean of the played cells."""
        return iqm(self.values)

    @property
    def n_seeds(self) -> int:
        """Training seeds (rows)."""
        return int(self.values.shape[0])


def iqm(values: np.ndarray) -> float:
    """Interquartile mean of the finite entries: ``scipy.stats.trim_mean(x, 0.25)``."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(sps.trim_mean(x, 0.25)) if x.size else math.nan


class Bootstrap:
    """Bootstrap replicates of the means of several controllers, paired as described above.

    Args:
        scores: ``{controller: Scores}``; every table has the same number of
            episode columns.
        n: Replicates.
        seed: Seed of the resampling (the run's seed: the intervals are
            reproducible).

    Example:
        >>> a = Scores(np.array([[1.0, 2.0, 3.0, 4.0]]))
        >>> b = Scores(np.array([[2.0, 3.0, 4.0, 5.0]]))
        >>> bs = Bootstrap({"a": a, "b": b}, n=500, seed=0)
        >>> d = bs.difference("b", "a")
        >>> d["difference"], d["ci_low"], d["ci_high"], d["significant"]
        (1.0, 1.0, 1.0, False)
    """

    def __init__(self, scores: Mapping[str, Scores], *, n: int = N_BOOTSTRAP,
                 seed: int = 0, blocks: np.ndarray | None = None) -> None:
        if not scores:
            raise ValueError("scores must name at least one controller")
        widths = {s.values.shape[1] for s in scores.values()}
        if len(widths) != 1:
            raise ValueError(f"every controller must have the same episodes; got "
                             f"{sorted(widths)} episode columns")
        (n_ep,) = widths
        rng = np.random.default_rng(seed)
        self.scores = dict(scores)
        self.replicates: dict[str, np.ndarray] = {}
        self.n = n
        self.blocks = None if blocks is None else np.asarray(blocks)
        if blocks is not None:
            self._split(np.asarray(blocks), rng)
            return
        # episode weights: one multinomial draw per replicate, shared by all controllers
        ep_w = rng.multinomial(n_ep, np.full(n_ep, 1.0 / n_ep), size=n).astype(float)
        seed_w: dict[tuple[str | None, int], np.ndarray] = {}
        for name, sc in self.scores.items():
            n_s = sc.n_seeds
            key = (sc.group if sc.group is not None else f"\0{name}", n_s)
            if key not in seed_w:
                seed_w[key] = rng.multinomial(n_s, np.full(n_s, 1.0 / n_s), size=n)\
                    .astype(float) if n_s > 1 else np.ones((n, 1))
            sw = seed_w[key]
            played = np.isfinite(sc.values)
            v0 = np.where(played, sc.values, 0.0)
            num = np.einsum("bs,se,be->b", sw, v0, ep_w)
            den = np.einsum("bs,se,be->b", sw, played.astype(float), ep_w)
            with np.errstate(invalid="ignore", divide="ignore"):
                rep = num / den
            # NaN: a replicate that drew no played cell (possible only with very few cells)
            self.replicates[name] = rep

    def _split(self, blocks: np.ndarray, rng: np.random.Generator) -> None:
        """Two-stage cluster bootstrap: blocks of episodes, then episodes within a block."""
        n_ep = next(iter(self.scores.values())).values.shape[1]
        if blocks.shape != (n_ep,):
            raise ValueError(f"blocks must give one block per episode ({n_ep}); got shape "
                             f"{blocks.shape}")
        ids = np.unique(blocks)
        members = [np.flatnonzero(blocks == k) for k in ids]
        ep_w = np.zeros((self.n, n_ep))
        # how often each block is drawn; c draws of a block of m episodes, each redrawing
        # its m episodes, are one multinomial of c * m over them
        times = rng.multinomial(len(ids), np.full(len(ids), 1.0 / len(ids)), size=self.n)
        for j, m in enumerate(members):
            ep_w[:, m] = rng.multinomial(times[:, j] * m.size, np.full(m.size, 1.0 / m.size))
        for name, sc in self.scores.items():
            played = np.isfinite(sc.values)
            if (played.sum(axis=0) > 1).any():
                raise ValueError(f"{name}: with blocks, every episode is played by one seed "
                                 "at most (the split design)")
            x = np.where(played, sc.values, 0.0).sum(axis=0)
            has = played.any(axis=0).astype(float)
            with np.errstate(invalid="ignore", divide="ignore"):
                self.replicates[name] = (ep_w @ x) / (ep_w @ has)

    def interval(self, name: str, confidence: float = CONFIDENCE) -> tuple[float, float]:
        """Percentile interval of the mean of ``name``."""
        rep = self.replicates[name]
        return _percentiles(rep[np.isfinite(rep)], confidence)

    def difference(self, a: str, b: str, confidence: float = CONFIDENCE) -> dict[str, Any]:
        """``mean(a) - mean(b)`` with a paired t interval, and ``mean(a) / mean(b)``.

        The difference is tested on the paired cluster differences
        (:func:`cluster_differences`) with Student's t on ``k - 1`` degrees of
        freedom: with five seeds the bootstrap's percentile interval of a
        difference is too narrow (its coverage was 86 % for a nominal 95 % in
        a simulation with seed-to-seed spread; see the tests), the t interval
        is not. ``significant``: ``p_value < 1 - confidence``. The ratio's
        interval is the difference's divided by ``mean(b)`` (held fixed), so
        it excludes 1 exactly when the difference is significant.
        """
        d = cluster_differences(self.scores[a], self.scores[b], self.blocks)
        k = d.size
        diff = self.scores[a].mean - self.scores[b].mean
        if k >= 2 and np.std(d) > 0:
            se = float(np.std(d, ddof=1) / math.sqrt(k))
            half = float(sps.t.ppf(0.5 + confidence / 2, k - 1)) * se
            p = float(sps.ttest_1samp(d, 0.0).pvalue)
            lo, hi = float(np.mean(d)) - half, float(np.mean(d)) + half
        else:  # identical differences in every cluster (or one cluster): no spread to test
            lo = hi = float(np.mean(d))
            p = 0.0 if (k >= 2 and lo != 0) else 1.0
        mb = self.scores[b].mean
        ratio = self.scores[a].mean / mb if mb != 0 else math.nan
        rlo, rhi = (1 + lo / mb, 1 + hi / mb) if mb > 0 else (math.nan, math.nan)
        return {"a": a, "b": b, "difference": diff, "ci_low": lo, "ci_high": hi,
                "clusters": k, "p_value": p, "significant": bool(p < 1 - confidence),
                "ratio": ratio, "ratio_ci_low": rlo, "ratio_ci_high": rhi}


def cluster_differences(a: Scores, b: Scores, blocks: np.ndarray | None = None) -> np.ndarray:
    """Per-cluster mean differences ``a - b``, paired by episode.

    With ``blocks`` (the split design), a cluster is a block of episodes:
    its value is the mean over the block's episodes of ``a_e - b_e``. Without
    (every seed plays every episode), a cluster is a training seed ``s``: the
    mean over episodes of ``a[s, e] - b[s, e]`` (a controller with one row
    uses it for every seed); the episodes are then held fixed. When both
    have one row (one seed each, or not trained), a cluster is an episode:
    the test is then conditional on the trained agents.
    """
    va, vb = a.values, b.values
    if blocks is None and va.shape[0] == vb.shape[0] == 1:
        d = va[0] - vb[0]
        return d[np.isfinite(d)]
    if blocks is not None:
        xa, xb = np.nanmean(va, axis=0), np.nanmean(vb, axis=0)
        out = [np.nanmean(xa[blocks == k] - xb[blocks == k]) for k in np.unique(blocks)]
        return np.array([x for x in out if np.isfinite(x)])
    k = max(va.shape[0], vb.shape[0])
    ra = va if va.shape[0] == k else np.repeat(va[:1], k, axis=0)
    rb = vb if vb.shape[0] == k else np.repeat(vb[:1], k, axis=0)
    out = np.nanmean(ra - rb, axis=1)
    return out[np.isfinite(out)]


def _percentiles(x: np.ndarray, confidence: float) -> tuple[float, float]:
    if x.size == 0:
        return math.nan, math.nan
    a = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(x, [a, 100 - a])
    return float(lo), float(hi)
