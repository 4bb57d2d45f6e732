r"""Online estimation of the grid impedance from the converter's own measurements.

A grid-following converter behind an unknown Thevenin impedance
``Z = Rg + j w0 Lg`` measures, at each decision step ``t``, the PCC d-axis
voltage ``vd_t`` while it injects its own action ``(p_t, q_t)``. The grid
source amplitude ``vg_t`` is unknown too and moves (a slow swing plus
step-to-step noise). :class:`GridEstimator` turns this stream into an
estimate of ``(Lg, Rg)`` with a confidence interval that a safety filter can
rely on: it covers the truth with high probability and stays the prior box
(:class:`~cisopt.model.GridSet`) when the data do not identify the grid.

**The model.** The exact circuit (:meth:`Thevenin.source_from_measurement`)
gives the source that a grid ``theta = (Rg, X = w0 Lg)`` implies for one
measurement, ``g_t(theta) = |vd_t - Z (p_t + j q_t) / vd_t|``. At the true
grid that is the source itself, so

.. math::

    g_t(\theta) = s_t + w_t, \qquad s_{t+1} = s_t + \dot s_t, \qquad
    \dot s_{t+1} = \dot s_t + a_t,

a local linear trend ``s`` of the source (slope walk ``a_t``, std
``source_walk``) plus white noise ``w_t`` (std estimated online, at least
``noise_floor``). The state ``x = (Rg, X, s, s_dot)`` is tracked by an
iterated extended Kalman filter (Gauss-Newton on ``g``, ``iterations``
relinearizations per step, so the curvature of the exact circuit does not
bias the estimate). What identifies the grid is the converter's own
excitation: a step of ``q`` moves ``vd`` by about ``-X Δq / vd`` and a step of
``p`` by about ``Rg Δp / vd`` (the linearization
``vd ≈ vg + Rg p / vd - X q / vd``), while the source's slow swing is
absorbed by the trend. Without excitation (``p = q = 0``)
``dg / dtheta = 0``: nothing is learned and the interval stays the box.

**The prior and the box.** ``(Rg, X)`` starts Gaussian at the centre of the
box with std the half-width; the mean is kept inside the box (projected
after every step) and the variance never exceeds the prior's. The interval
is ``mean ± confidence · std`` cut to the box.

**Drift and jumps.** Between steps the grid may drift: a random walk
(std ``lg_drift``, ``rg_drift`` per step) and exponential forgetting
(``P_theta <- P_theta / forgetting``) keep the filter open. It may also jump
(a line trip): a change is declared when the normalized innovations
``nu = y / sqrt(S)`` of the last ``j <= window`` steps together exceed
``detect`` sigma (``sum nu^2 > detect^2``; ``j = 1``: one innovation beyond
``detect`` sigma). Then the change time is chosen among the last
``lookback`` steps by likelihood (a generalized likelihood ratio: for each
candidate the filter is restarted there with the prior of ``(Rg, X)`` and
the source's state of that time, which a grid change leaves valid, and the
measurements since are filtered again; of the plausible times the latest is
taken, and the measurements filtered again count with doubled noise std, as
the detector picked them for their large innovations). So after a trip the
interval widens at once and re-forms around the new grid within a few steps
of excitation. A second detection within ``window`` steps (or one right
after the start) distrusts the source's state too: the filter starts afresh
from that measurement.

**The noise.** The source's white noise is estimated from the innovations by
covariance matching (``r <- average of r nu^2``, each term capped at 2.5
sigma so that a change does not inflate it), with a prior weight of five
steps at ``noise`` and a floor ``noise_floor``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.model.circuit import Thevenin
from cisopt.model.params import VSCParams
from cisopt.model.uncertainty import DEFAULT_GRID_SET, GridSet
from cisopt.types import FloatArray
from cisopt.validate import finite_in_range, integer_in_range

__all__ = ["GridEstimate", "GridEstimator"]

#: Weight (in steps) of the prior noise level ``noise`` in the noise estimate.
_NOISE_PRIOR_STEPS = 5.0
#: Memory of the noise estimate: each step's weight decays by this factor.
_NOISE_MEMORY = 0.95
#: Each innovation's contribution to the noise estimate is capped at this many sigma.
_NOISE_CAP = 2.5
#: ``E[min(Z^2, c^2)]`` for a standard normal ``Z``, ``c = _NOISE_CAP``: corrects the cap's bias.
_CAPPED_MEAN = (math.erf(_NOISE_CAP / math.sqrt(2.0))
                - 2.0 * _NOISE_CAP * math.exp(-0.5 * _NOISE_CAP**2) / math.sqrt(2.0 * math.pi)
                + _NOISE_CAP**2 * math.erfc(_NOISE_CAP / math.sqrt(2.0)))
#: Change times whose log-likelihood is within this of the best are plausible (a ratio of 20).
_GLR_MARGIN = 3.0
#: Noise variance factor for the measurements filtered again after a detection: the
#: detector picked them for their large innovations, so their noise is taken as twice
#: the estimate (std), which keeps an outlier taken for a change from biasing the restart.
_RESTART_INFLATE = 4.0
#: Prior std of the source's slope (V per step) at the first measurement.
_SLOPE_PRIOR = 3.0
#: Step of the central differences of ``g`` (Ohm).
_DIFF_STEP = 1e-4
#: Largest |vd| (V) and |p|, |q| (W, var) an update accepts.
_VD_MAX = 1e5
_PQ_MAX = 1e8


@dataclass(frozen=True)
class GridEstimate:
    """The grid impedance estimated from the measurements so far.

    Attributes:
        Lg: Point estimate of the grid inductance (H), inside the box.
        Rg: Point estimate of the grid resistance (Ohm), inside the box.
        lg_low, lg_high: Confidence interval of ``Lg`` (H), inside the box.
        rg_low, rg_high: Confidence interval of ``Rg`` (Ohm), inside the box.
        lg_std: Posterior std of ``Lg`` (H).
        n: Measurements used since the start or the last detected change.
        changed: A change of the grid was detected at this update.
        rg_std: Posterior std of ``Rg`` (Ohm).
        vg: Estimate of the grid source amplitude at this step (V; ``nan``
            before the first measurement).
        noise: Estimated std of the source's step-to-step noise (V).

    Example:
        >>> est = GridEstimator(VSCParams()).estimate  # no data yet: the prior box
        >>> round(est.lg_low * 1e3, 6), round(est.lg_high * 1e3, 6), est.n
        (12.0, 32.0, 0)
        >>> est.contains(20e-3, 0.1)
        True
    """

    Lg: float
    Rg: float
    lg_low: float
    lg_high: float
    rg_low: float
    rg_high: float
    lg_std: float
    n: int
    changed: bool
    rg_std: float = math.nan
    vg: float = math.nan
    noise: float = math.nan

    def contains(self, Lg: float, Rg: float | None = None) -> bool:
        """``Lg`` (and ``Rg`` if given) lie in the confidence interval."""
        ok = self.lg_low <= Lg <= self.lg_high
        if Rg is not None:
            ok = ok and self.rg_low <= Rg <= self.rg_high
        return bool(ok)

    def grid_set(self, base: GridSet = DEFAULT_GRID_SET) -> GridSet:
        """The confidence box as a :class:`GridSet` (lattice sizes from ``base``).

        What a robust check over "every grid still plausible" takes, e.g.
        ``GroundTruth(params, grids=estimate.grid_set())``.
        """
        return GridSet(self.lg_low, self.lg_high, self.rg_low, self.rg_high,
                       n_lg=base.n_lg, n_rg=base.n_rg)


@dataclass
class _Step:
    """One processed measurement: the filter state before it, and its innovation."""

    x: FloatArray | None  # state before the step (None: the first measurement)
    P: FloatArray | None
    meas: tuple[float, float, float]
    loglik: float
    nu2: float


@dataclass
class _Filter:
    """The filter's running state: mean, covariance and the recent steps."""

    x: FloatArray
    P: FloatArray
    steps: list[_Step] = field(default_factory=list)  # the last ``lookback`` steps
    n: int = 0  # measurements since the start or the last change


class GridEstimator:
    """Online estimate of the grid impedance ``(Lg, Rg)`` with an honest interval.

    An iterated extended Kalman filter on the exact circuit (module doc): the
    state is ``(Rg, w0 Lg)`` and the source's level and slope; the prior is
    the box ``grids``; drift is tracked by a random walk and forgetting;
    jumps are detected from the innovations and answered by a restart from
    the prior at the most likely change time.

    Args:
        nominal: The nominal system: gives ``w0``. Its network must be the
            series R-L grid (``lcl=False``).
        grids: The box of grids the truth lies in (the prior).
        confidence: Half-width of the interval in posterior stds, in (0, 10].
        forgetting: Exponential forgetting factor of ``(Rg, X)``, in (0, 1]
            (1: none).
        lg_drift: Std of the random walk of ``Lg`` per step (H), in [0, 1].
        rg_drift: Std of the random walk of ``Rg`` per step (Ohm), in [0, 1000].
        noise: Prior std of the source's step-to-step noise (V), in (0, 1000].
        noise_floor: Smallest noise std the estimate may take (V), in (0, noise].
        source_walk: Std of the change of the source's slope per step
            (V per step^2), in [0, 1000].
        detect: Change-detection threshold in sigma, in [1, 100].
        window: Steps the change detector sums innovations over, in [1, 50].
        lookback: Steps searched for the change time after a detection, in [1, 200].
        iterations: Relinearizations of the circuit per step, in [1, 50].

    Example:
        >>> import math
        >>> th = Thevenin(complex(0.2, 2 * math.pi * 50 * 25e-3))  # the unknown grid
        >>> est = GridEstimator(VSCParams())
        >>> for t, (p, q) in enumerate([(0, 0), (600, -900), (-400, 300), (-900, -1500),
        ...                             (800, 200), (-500, -600)] * 3):
        ...     vg = 155.6 * (1 + 0.05 * math.sin(t / 6))  # the unknown source
        ...     e = est.update(th.pcc_voltage(vg, p, q), p, q)
        >>> e.contains(25e-3, 0.2), round(e.Lg * 1e3, 1), e.lg_high - e.lg_low < 6e-3
        (True, 25.0, True)
    """

    def __init__(self, nominal: VSCParams, grids: GridSet = DEFAULT_GRID_SET, *,
                 confidence: float = 3.0, forgetting: float = 0.98, lg_drift: float = 0.5e-3,
                 rg_drift: float = 0.01, noise: float = 2.0, noise_floor: float = 1.0,
                 source_walk: float = 1.5, detect: float = 4.0, window: int = 3,
                 lookback: int = 10, iterations: int = 3) -> None:
        if not isinstance(nominal, VSCParams):
            raise InvalidParameterError(
                f"nominal must be a VSCParams; got {type(nominal).__name__}")
        if nominal.lcl:
            raise InvalidParameterError(
                "nominal must have lcl=False: GridEstimator models a series R-L grid "
                "(Z = Rg + j w0 Lg), not the LCL filter's Thevenin equivalent; got lcl=True")
        if not isinstance(grids, GridSet):
            raise InvalidParameterError(f"grids must be a GridSet; got {type(grids).__name__}")
        self.nominal = nominal
        self.grids = grids
        self.confidence = finite_in_range("confidence", confidence, 0.0, 10.0, lo_open=True)
        self.forgetting = finite_in_range("forgetting", forgetting, 0.0, 1.0, lo_open=True)
        self.lg_drift = finite_in_range("lg_drift", lg_drift, 0.0, 1.0, unit="H per step")
        self.rg_drift = finite_in_range("rg_drift", rg_drift, 0.0, 1e3, unit="Ohm per step")
        self.noise = finite_in_range("noise", noise, 0.0, 1e3, lo_open=True, unit="V")
        self.noise_floor = finite_in_range("noise_floor", noise_floor, 0.0, self.noise,
                                           lo_open=True, unit="V, at most noise")
        self.source_walk = finite_in_range("source_walk", source_walk, 0.0, 1e3,
                                           unit="V per step^2")
        self.detect = finite_in_range("detect", detect, 1.0, 100.0, unit="sigma")
        self.window = integer_in_range("window", window, 1, 50)
        self.lookback = integer_in_range("lookback", lookback, 1, 200)
        self.iterations = integer_in_range("iterations", iterations, 1, 50)
        w0 = nominal.w0
        self._w0 = w0
        self._lo = np.array([grids.rg_min, w0 * grids.lg_min])
        self._hi = np.array([grids.rg_max, w0 * grids.lg_max])
        self._m0 = 0.5 * (self._lo + self._hi)
        self._v0 = (0.5 * (self._hi - self._lo)) ** 2
        self._q = np.array([min(self.rg_drift**2, self._v0[0]),
                            min((w0 * self.lg_drift) ** 2, self._v0[1]), 0.0, self.source_walk**2])
        self.reset()

    # ------------------------------------------------------------------ API
    def reset(self) -> None:
        """Forget every measurement: back to the prior box."""
        self._f: _Filter | None = None
        self._rs = _NOISE_PRIOR_STEPS * self.noise**2
        self._rw = _NOISE_PRIOR_STEPS
        self._changed = False
        self._since_change = 0

    @property
    def estimate(self) -> GridEstimate:
        """The estimate after the measurements so far (the prior box before any)."""
        if self._f is None:
            x, P, vg = np.concatenate([self._m0, [0.0, 0.0]]), np.diag(
                np.concatenate([self._v0, [0.0, 0.0]])), math.nan
        else:
            x, P, vg = self._f.x, self._f.P, float(self._f.x[2])
        k, w0 = self.confidence, self._w0
        sd = np.sqrt(np.maximum(np.diag(P)[:2], 0.0))
        lo = np.maximum(self._lo, x[:2] - k * sd)
        hi = np.minimum(self._hi, x[:2] + k * sd)
        return GridEstimate(
            Lg=float(x[1] / w0), Rg=float(x[0]),
            lg_low=float(lo[1] / w0), lg_high=float(hi[1] / w0),
            rg_low=float(lo[0]), rg_high=float(hi[0]),
            lg_std=float(sd[1] / w0), n=0 if self._f is None else self._f.n,
            changed=self._changed, rg_std=float(sd[0]), vg=vg, noise=math.sqrt(self._r()))

    def update(self, vd: float, p: float, q: float) -> GridEstimate:
        """Take one measurement: ``vd`` (V) measured while injecting ``p`` (W), ``q`` (var).

        A step without a measurement (a voltage collapse: no ``vd``) is
        skipped by the caller: the next update treats the gap as one step.

        Raises:
            InvalidParameterError: ``vd`` is not a finite number in (0, 1e5] V,
                or ``p``, ``q`` not finite numbers of magnitude <= 1e8.
        """
        meas = (finite_in_range("vd", vd, 0.0, _VD_MAX, lo_open=True, unit="V"),
                finite_in_range("p", p, -_PQ_MAX, _PQ_MAX, unit="W"),
                finite_in_range("q", q, -_PQ_MAX, _PQ_MAX, unit="var"))
        self._changed = False
        self._since_change += 1
        if self._f is None:
            self._f = self._start(meas)
            return self.estimate
        f = self._f
        x, P, ll, nu2 = self._step(f.x, f.P, meas)
        f.steps.append(_Step(f.x, f.P, meas, ll, nu2))
        recent = [s.nu2 for s in f.steps[-self.window:]]
        if any(sum(recent[-j:]) > self.detect**2 for j in range(1, len(recent) + 1)):
            # a change within `window` steps of the start or of the last change: the
            # source's state is suspect too, so start afresh from this measurement
            self._f = self._start(meas) if self._since_change <= self.window else self._restart(f)
            self._changed = True
            self._since_change = 0
        else:
            f.x, f.P = x, P
            self._learn_noise(nu2)
            f.n += 1
            del f.steps[:-self.lookback]
        return self.estimate

    # ------------------------------------------------------------ internals
    def _r(self) -> float:
        return max(self._rs / self._rw, self.noise_floor**2)

    def _learn_noise(self, nu2: float) -> None:
        """Covariance matching: ``r nu^2`` (capped) is an unbiased sample of ``r``."""
        sample = self._r() * min(nu2, _NOISE_CAP**2) / _CAPPED_MEAN
        self._rs = _NOISE_MEMORY * self._rs + sample
        self._rw = _NOISE_MEMORY * self._rw + 1.0

    def _source(self, theta: FloatArray, meas: tuple[float, float, float]) -> tuple[float,
                                                                                   FloatArray]:
        """``g(theta)`` and its gradient in ``(Rg, X)`` (central differences of the circuit)."""
        vd, p, q = meas

        def g(r: float, x: float) -> float:
            return Thevenin(complex(r, x)).source_from_measurement(vd, p, q)

        r, x, h = float(theta[0]), float(theta[1]), _DIFF_STEP
        grad = np.array([(g(r + h, x) - g(r - h, x)) / (2 * h),
                         (g(r, x + h) - g(r, x - h)) / (2 * h)])
        return g(r, x), grad

    def _prior_theta(self, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(Rg, X)`` back to the prior, the source's state (and its variance) kept."""
        x, P = x.copy(), P.copy()
        x[:2] = self._m0
        P[:2, :] = 0.0
        P[:, :2] = 0.0
        P[0, 0], P[1, 1] = self._v0
        return x, P

    def _start(self, meas: tuple[float, float, float]) -> _Filter:
        """The first measurement: the prior box, the source from ``g`` at the prior mean.

        With no prior on the source, ``s = g(theta) - w``: the joint is that of
        the linearization at the prior mean (nothing is learned of the grid).
        """
        g0, grad = self._source(self._m0, meas)
        P = np.zeros((4, 4))
        P[0, 0], P[1, 1] = self._v0
        cross = P[:2, :2] @ grad
        P[2, :2] = P[:2, 2] = cross
        P[2, 2] = grad @ cross + self._r()
        P[3, 3] = _SLOPE_PRIOR**2
        x = np.array([self._m0[0], self._m0[1], g0, 0.0])
        return _Filter(x, P, [_Step(None, None, meas, 0.0, 0.0)], 1)

    def _predict(self, x: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
        """One step of the trend, the grid's random walk and forgetting (capped at the prior)."""
        F = np.eye(4)
        F[2, 3] = 1.0
        x = F @ x
        P = F @ P @ F.T + np.diag(self._q)
        d = np.ones(4)
        d[:2] = 1.0 / math.sqrt(self.forgetting)
        P = P * np.outer(d, d)
        for i in (0, 1):
            if P[i, i] > self._v0[i]:
                s = math.sqrt(self._v0[i] / P[i, i])
                P[i, :] *= s
                P[:, i] *= s
        return x, P

    def _correct(self, x: FloatArray, P: FloatArray, meas: tuple[float, float, float],
                 inflate: float = 1.0) -> tuple[FloatArray, FloatArray, float, float]:
        """Iterated EKF update with the pseudo-measurement ``0 = g(theta) - s - w``.

        Returns the posterior and the predicted innovation's log-likelihood and ``nu^2``.
        """
        r = self._r() * inflate
        xi = x
        ll = nu2 = 0.0
        for it in range(self.iterations):
            lin = xi.copy()
            lin[:2] = np.clip(xi[:2], self._lo, self._hi)
            g, grad = self._source(lin[:2], meas)
            H = np.array([grad[0], grad[1], -1.0, 0.0])
            y = -(g - lin[2]) - H @ (x - lin)
            PH = P @ H
            S = float(H @ PH) + r
            K = PH / S
            if it == 0:
                nu2 = y * y / S
                ll = -0.5 * (math.log(2.0 * math.pi * S) + nu2)
            xi = x + K * y
        A = np.eye(4) - np.outer(K, H)
        Pn = A @ P @ A.T + r * np.outer(K, K)  # Joseph form
        Pn = 0.5 * (Pn + Pn.T)
        xi = xi.copy()
        xi[:2] = np.clip(xi[:2], self._lo, self._hi)
        return xi, Pn, ll, nu2

    def _step(self, x: FloatArray, P: FloatArray, meas: tuple[float, float, float],
              inflate: float = 1.0) -> tuple[FloatArray, FloatArray, float, float]:
        return self._correct(*self._predict(x, P), meas, inflate)

    def _refilter(self, steps: list[_Step], inflate: float = 1.0) -> _Filter:
        """Restart at ``steps[0]`` with the prior of the grid, filter ``steps`` again.

        ``inflate`` multiplies the noise variance of these measurements.
        """
        first = steps[0]
        if first.x is None:
            f = self._start(first.meas)
        else:
            x, P = self._prior_theta(first.x, first.P)
            f = _Filter(x, P, [])
            xn, Pn, ll, nu2 = self._step(x, P, first.meas, inflate)
            f.steps.append(_Step(x, P, first.meas, ll, nu2))
            f.x, f.P = xn, Pn
        for s in steps[1:]:
            xn, Pn, ll, nu2 = self._step(f.x, f.P, s.meas, inflate)
            f.steps.append(_Step(f.x, f.P, s.meas, ll, nu2))
            f.x, f.P = xn, Pn
        f.n = len(steps)
        return f

    def _restart(self, f: _Filter) -> _Filter:
        """A change was detected: restart at the latest plausible change time in the lookback.

        Each candidate ``j`` (the change came just before the ``j``-th last
        measurement) is scored by the log-likelihood of the lookback's data:
        the running filter's before it, the restarted filter's from it on.
        Of the candidates within ``_GLR_MARGIN`` of the best, the latest wins:
        restarting too late only drops data, too early mixes two grids. The
        winner is filtered once more with the noise of its measurements
        inflated by ``_RESTART_INFLATE``.
        """
        steps = f.steps[-self.lookback:]
        scores = []
        for j in range(1, len(steps) + 1):
            cand = self._refilter(steps[-j:])
            scores.append(sum(s.loglik for s in steps[:-j]) + sum(s.loglik for s in cand.steps))
        top = max(scores)
        j = next(j for j, ll in enumerate(scores, start=1) if ll >= top - _GLR_MARGIN)
        return self._refilter(steps[-j:], _RESTART_INFLATE)
