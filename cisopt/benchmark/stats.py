"""Statistics over training seeds and evaluation episodes: intervals, IQM, paired tests.

A controller's score on the benchmark is a table ``values[s, e]``: training
seed ``s`` (one row for a controller that is not trained) by evaluation
episode ``e``, NaN where that seed did not play that episode (the ``split``
design deals the episodes to the seeds in turn: seed ``e % S`` plays
episode ``e``). Its figure is the mean over the cells played.

**The interval of a mean.** Split design, a trained controller with
``S > 1`` seeds: Student's t on the means of its ``S`` blocks (block ``j``:
the episodes ``e % S == j``, all played by seed ``j``; the seeds are the
independent units). Otherwise a percentile bootstrap (Davison & Hinkley
1997): of the episodes (split design, no seed spread), or two-way over seeds
and episodes (crossed design: each replicate redraws both, the episodes
together for every controller, the seeds together for controllers that run
the same trained agents).

**A difference** between two controllers is tested on paired cluster
differences with Student's t; each cluster holds whole training seeds of
both sides (:meth:`Bootstrap.pair_blocks`), and a one-run agent makes the
test conditional on that run (said in ``note``). The ratio's interval is
Fieller's on the paired cluster means. The interquartile mean (IQM,
``scipy.stats.trim_mean(x, 0.25)``, Agarwal et al. 2021) is over the
(seed, episode) cells, i.e. over episodes, beside the mean as a figure less
moved by outlying episodes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as sps

__all__ = ["Scores", "Bootstrap", "iqm", "cluster_differences", "cluster_means", "CONFIDENCE",
           "N_BOOTSTRAP"]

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
    """Intervals of the means of several controllers, and paired tests between them.

    Args:
        scores: ``{controller: Scores}``; every table has the same number of
            episode columns.
        n: Bootstrap replicates.
        seed: Seed of the resampling (the run's seed: the intervals are
            reproducible).
        episodes: The split design: the episode number of each column
            (episode ``e`` of an agent with ``S`` seeds was played by its
            seed ``e % S``). Each controller's blocks are then
            ``episodes % S`` of its own ``S``, and each pair's clusters are
            chosen from both (:meth:`pair_blocks`).

    Example:
        >>> a = Scores(np.array([[1.0, 2.0, 3.0, 4.0]]))
        >>> b = Scores(np.array([[2.0, 3.0, 4.0, 5.0]]))
        >>> bs = Bootstrap({"a": a, "b": b}, n=500, seed=0)
        >>> d = bs.difference("b", "a")
        >>> d["difference"], d["ci_low"], d["ci_high"], d["significant"], d["note"]
        (1.0, 1.0, 1.0, False, 'not testable: the same difference in every cluster')
    """

    def __init__(self, scores: Mapping[str, Scores], *, n: int = N_BOOTSTRAP,
                 seed: int = 0, episodes: np.ndarray | None = None) -> None:
        if not scores:
            raise ValueError("scores must name at least one controller")
        widths = {s.values.shape[1] for s in scores.values()}
        if len(widths) != 1:
            raise ValueError(f"every controller must have the same episodes; got "
                             f"{sorted(widths)} episode columns")
        (n_ep,) = widths
        if episodes is not None and np.shape(episodes) != (n_ep,):
            raise ValueError(f"episodes must give one entry per episode ({n_ep}); got shape "
                             f"{np.shape(episodes)}")
        rng = np.random.default_rng(seed)
        self.scores = dict(scores)
        self.replicates: dict[str, np.ndarray] = {}
        self.n = n
        self.episodes = None if episodes is None else np.asarray(episodes)
        self.split = episodes is not None
        if self.split:
            for name, sc in self.scores.items():
                if (np.isfinite(sc.values).sum(axis=0) > 1).any():
                    raise ValueError(f"{name}: with blocks, every episode is played by one "
                                     "seed at most (the split design)")
            # the episodes alone: the interval of a controller without seed blocks
            x = np.ones(n_ep)
            self._ep_w = rng.multinomial(n_ep, x / n_ep, size=n).astype(float)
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

    # ------------------------------------------------------------ the split design's blocks
    def _seeds(self, name: str) -> int:
        """Training seeds whose spread the split design shows (0: none, or one run)."""
        sc = self.scores[name]
        return sc.n_seeds if sc.group is not None and sc.n_seeds > 1 else 0

    def _blocks_of(self, s: int) -> np.ndarray | None:
        """Blocks ``episode % s`` (None for ``s <= 1``: one cluster per episode)."""
        return self.episodes % s if s > 1 else None

    def controller_blocks(self, name: str) -> np.ndarray | None:
        """The clusters of one controller's interval: its seeds' blocks, else episodes."""
        return self._blocks_of(self._seeds(name))

    def pair_blocks(self, a: str, b: str) -> tuple[np.ndarray | None, bool]:
        """The clusters of a paired test of ``a`` against ``b`` in the split design.

        Returns ``(blocks, testable)``. Each cluster must hold whole training
        seeds of both sides, so the seed-to-seed spread of both is in the
        cluster differences: ``episode % S`` for one side with ``S > 1`` seeds
        against a controller without seed spread (not trained, or one
        training run: the test is then conditional on that run);
        ``episode % gcd(S_a, S_b)`` for two trained sides (the same agent:
        its ``S``); one cluster per episode when neither side has seed
        spread. Two trained sides with coprime seed counts cannot be paired
        (``testable`` False).
        """
        sa, sb = self._seeds(a), self._seeds(b)
        ga, gb = self.scores[a].group, self.scores[b].group
        if sa and sb:
            s = sa if (ga == gb and sa == sb) else math.gcd(sa, sb)
            if s <= 1:
                return None, False
        else:
            s = sa or sb
        return self._blocks_of(s), True

    # ------------------------------------------------------------ figures
    def interval(self, name: str, confidence: float = CONFIDENCE) -> tuple[float, float]:
        """The 95 % interval of the mean of ``name``.

        Split design, a controller with ``S > 1`` training seeds: Student's t
        on the means of its ``S`` blocks (each block is one seed's episodes;
        a percentile bootstrap of five blocks covered 90 %, of two 70 %, in
        simulation). Otherwise a percentile bootstrap: of the episodes (split
        design without seed spread), or of seeds and episodes (crossed).
        """
        if self.split:
            blocks = self.controller_blocks(name)
            sc = self.scores[name]
            x = np.nanmean(sc.values, axis=0)
            if blocks is not None:
                m = _block_means(x, blocks)
                return _t_interval(m[np.isfinite(m)], confidence)
            played = np.isfinite(x)
            w = self._ep_w[:, played]
            with np.errstate(invalid="ignore", divide="ignore"):
                rep = (w @ x[played]) / w.sum(axis=1)
            return _percentiles(rep[np.isfinite(rep)], confidence)
        rep = self.replicates[name]
        return _percentiles(rep[np.isfinite(rep)], confidence)

    def difference(self, a: str, b: str, confidence: float = CONFIDENCE) -> dict[str, Any]:
        """``mean(a) - mean(b)`` with a paired t interval, and ``mean(a) / mean(b)``.

        The difference is tested on the paired cluster differences
        (:func:`cluster_differences`, the clusters of :meth:`pair_blocks`)
        with Student's t on ``k - 1`` degrees of freedom: with five seeds the
        bootstrap's percentile interval of a difference is too narrow (its
        coverage was 86 % for a nominal 95 % in a simulation with
        seed-to-seed spread; see the tests), the t interval is not.
        ``significant``: ``p_value < 1 - confidence``. The ratio's interval is
        Fieller's on the paired cluster means (it allows for the uncertainty
        of ``mean(b)``; at ratio 1 it is the difference's test, so it
        excludes 1 exactly when the difference is significant; NaN where it
        is unbounded). ``note`` says when the test is conditional on one
        training run, or cannot be made (``testable`` False).
        """
        sa, sb = self.scores[a], self.scores[b]
        diff = sa.mean - sb.mean
        ratio = sa.mean / sb.mean if sb.mean != 0 else math.nan
        notes = [f"given {x}'s one training run" for x, sc in ((a, sa), (b, sb))
                 if sc.group is not None and sc.n_seeds == 1]
        if self.split:
            blocks, testable = self.pair_blocks(a, b)
        else:
            blocks = None
            testable = sa.n_seeds == sb.n_seeds or 1 in (sa.n_seeds, sb.n_seeds)
        out = {"a": a, "b": b, "difference": diff, "ci_low": math.nan, "ci_high": math.nan,
               "clusters": 0, "p_value": math.nan, "significant": False, "ratio": ratio,
               "ratio_ci_low": math.nan, "ratio_ci_high": math.nan, "testable": testable,
               "note": ""}
        if not testable:
            out["note"] = (f"not testable: {sa.n_seeds} and {sb.n_seeds} training seeds "
                           "cannot be paired")
            return out
        xa, xb = cluster_means(sa, sb, blocks, split=self.split)
        d = xa - xb
        k = d.size
        out["clusters"] = k
        if k >= 2 and np.std(d) > 0:
            p = float(sps.ttest_1samp(d, 0.0).pvalue)
            out["ci_low"], out["ci_high"] = _t_interval(d, confidence)
            out.update(p_value=p, significant=bool(p < 1 - confidence))
            out["ratio_ci_low"], out["ratio_ci_high"] = _fieller(xa, xb,
                                                                 _t_quantile(k, confidence))
        else:  # the same difference in every cluster (or one cluster): no spread to test
            mid = float(np.mean(d)) if k else math.nan
            out.update(ci_low=mid, ci_high=mid)
            if k >= 2 and mid == 0.0:
                out.update(p_value=1.0, ratio_ci_low=1.0, ratio_ci_high=1.0)
            else:
                out["testable"] = False
                notes.append("not testable: the same difference in every cluster" if k >= 2
                             else "not testable: one cluster")
        out["note"] = "; ".join(notes)
        return out


def cluster_means(a: Scores, b: Scores, blocks: np.ndarray | None = None, *,
                  split: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The paired cluster means ``(a_c, b_c)`` of :func:`cluster_differences`."""
    va, vb = a.values, b.values
    split = blocks is not None if split is None else split
    if split or (va.shape[0] == vb.shape[0] == 1):
        xa, xb = np.nanmean(va, axis=0), np.nanmean(vb, axis=0)
        if blocks is not None:
            xa, xb = _block_means(xa, blocks), _block_means(xb, blocks)
        ok = np.isfinite(xa) & np.isfinite(xb)
        return xa[ok], xb[ok]
    k = max(va.shape[0], vb.shape[0])
    if va.shape[0] not in (1, k) or vb.shape[0] not in (1, k):
        raise ValueError(f"crossed seeds cannot be paired: {va.shape[0]} and {vb.shape[0]} "
                         "training seeds")
    ra = va if va.shape[0] == k else np.repeat(va[:1], k, axis=0)
    rb = vb if vb.shape[0] == k else np.repeat(vb[:1], k, axis=0)
    both = np.isfinite(ra) & np.isfinite(rb)
    with np.errstate(invalid="ignore"):
        xa = np.nanmean(np.where(both, ra, np.nan), axis=1)
        xb = np.nanmean(np.where(both, rb, np.nan), axis=1)
    ok = np.isfinite(xa) & np.isfinite(xb)
    return xa[ok], xb[ok]


def cluster_differences(a: Scores, b: Scores, blocks: np.ndarray | None = None) -> np.ndarray:
    """Per-cluster mean differences ``a - b``, paired by episode.

    With ``blocks`` (the split design), a cluster is a block of episodes:
    its value is the mean over the block's episodes of ``a_e - b_e``. Without
    (every seed plays every episode), a cluster is a training seed ``s``: the
    mean over episodes of ``a[s, e] - b[s, e]`` (a controller with one row
    uses it for every seed; two different seed counts above one cannot be
    paired: ValueError); the episodes are then held fixed. When both have
    one row (one seed each, or not trained), a cluster is an episode: the
    test is then conditional on the trained agents.
    """
    xa, xb = cluster_means(a, b, blocks)
    return xa - xb


def _block_means(x: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """The mean of ``x`` over each block (in the order of ``np.unique(blocks)``)."""
    return np.array([np.nanmean(x[blocks == k]) for k in np.unique(blocks)])


def _t_interval(m: np.ndarray, confidence: float) -> tuple[float, float]:
    """Student's t interval of the mean of the cluster means ``m``."""
    if m.size < 2:
        return (float(m[0]), float(m[0])) if m.size else (math.nan, math.nan)
    half = _t_quantile(m.size, confidence) * float(np.std(m, ddof=1)) / math.sqrt(m.size)
    return float(m.mean()) - half, float(m.mean()) + half


def _t_quantile(k: int, confidence: float) -> float:
    """The two-sided Student t quantile of ``confidence`` on ``k - 1`` degrees of freedom."""
    return float(sps.t.ppf(0.5 + confidence / 2, k - 1))


def _fieller(x: np.ndarray, y: np.ndarray, t: float) -> tuple[float, float]:
    """Fieller's interval of ``mean(x) / mean(y)`` for paired cluster means (NaN: unbounded).

    The ratios ``r`` with ``|mean(x - r y)| <= t se(x - r y)``: the roots of
    ``(my^2 - t^2 syy) r^2 - 2 (mx my - t^2 sxy) r + (mx^2 - t^2 sxx) <= 0``,
    ``s..`` the (co)variances of the cluster means divided by ``k``.
    """
    k = x.size
    mx, my = float(x.mean()), float(y.mean())
    c = np.cov(np.vstack([x, y]), ddof=1) / k
    t2 = t * t
    qa = my * my - t2 * c[1, 1]
    qb = mx * my - t2 * c[0, 1]
    qc = mx * mx - t2 * c[0, 0]
    disc = qb * qb - qa * qc
    if qa <= 0 or disc < 0:
        return math.nan, math.nan
    root = math.sqrt(disc)
    return (qb - root) / qa, (qb + root) / qa


def _percentiles(x: np.ndarray, confidence: float) -> tuple[float, float]:
    if x.size == 0:
        return math.nan, math.nan
    a = 100 * (1 - confidence) / 2
    lo, hi = np.percentile(x, [a, 100 - a])
    return float(lo), float(hi)
