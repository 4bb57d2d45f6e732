r"""`safety-layer`: Dalal et al.'s one-step linearized safety layer, as a projector.

Dalal, Dvijotham, Vecerik, Hester, Paduraru, Tassa, "Safe Exploration in
Continuous Action Spaces" (2018) correct a tentative action by the
closed-form solution of a QP whose one constraint is linearized at that
action. Here the action is the current ``i = (id, iq)`` at the measured vd,
and the constraint is the learned stability set S_tau with a logit margin
``m`` (:attr:`SafetyLayerProjector.step_margin`):

.. math::

    c(i) = \operatorname{logit}\tau + m - \operatorname{logit}(v_d, i_d, i_q) \le 0 .

Linearized at the tentative current ``i_u``,
``c(i) ≈ c(i_u) + g^T (i - i_u)`` with ``g = ∇c(i_u) = -∇ logit`` (DNN2's
analytic gradient, :class:`~cisopt.projection.rays.RayNet`), the nearest point
of the half-plane ``c(i_u) + g^T (i - i_u) <= 0`` is

.. math::

    i^* = i_u - \lambda^* g, \qquad \lambda^* = \max\!\left(0, \frac{c(i_u)}{g^T g}\right)

(Dalal et al.'s closed form with a single constraint). The operating limits A_op are then
enforced by the closed-form projection onto the box ∩ current disc
(:func:`~cisopt.projection.rays.nearest_in_bounds`; the box is the target
bounds intersected with DNN2's domain, outside which S_tau admits nothing).
There is no second step and no line search: that is the baseline's point.

**No guarantee of landing in S_tau.** The linearization is exact only for a
plane boundary. On a curved boundary the step undershoots (a boundary bent
away from ``i_u``) or lands inside by more than needed; far from the boundary
the tanh network saturates, its gradient is small and the step is long and
aimed by a poor local model; and the A_op step after it can move the point
back out of S_tau. The method itself certifies nothing.

**Guarantee and fallback.** The class declares :attr:`~Guarantee.STABILITY`:
the base class (:meth:`~cisopt.projection.base.Projector.project`) checks every
moved output against A_op (shrunk by ``CURRENT_MARGIN``) and
``DNN2 >= tau`` (by ``LOGIT_MARGIN``) and sends a failed point down the
documented fallback chain (the composed bisection, then the lattice, then zero
power). So the *filter's output* is in S_tau ∩ A_op or reported INFEASIBLE,
and what the one-step correction achieves by itself is visible: a point it
reached has status ``PROJECTED`` and an empty reason; a point it missed has
status ``FALLBACK`` (or ``INFEASIBLE``) and a reason starting
``"safety-layer: the one-step linearized correction missed"`` with the margin
it reached (the hook runs the target-set check itself so that the reason can
say by how much and whether the A_op step was to blame). Declaring
``LIMITS`` instead would have executed the misses, points outside S_tau,
behind a filter meant as a stability baseline; with ``STABILITY`` the base
class checks every output, so no miss is executed and none passes silently. A
tentative point where ``c(i_u) > 0`` and the gradient vanishes
(``|∇ logit| <= grad_tol``) gets no step (``λ*`` is undefined) and goes to
the fallback chain with a reason that says so. ``bench projection``'s
``fallbacks`` column therefore counts the misses (plus vanishing gradients).

**Measured** (``cisopt bench projection --methods safety-layer --n 2000 --no-c``,
shipped region, seed 0): of 664 actions that needed a projection, 343 violated
the DNN2 constraint and got a step; 6 of those (1.7 %) missed and fell back.
The tanh network is saturated far from its boundary (logits of about ±100,
small gradients), so the raw step is long (median 27 A; longer than the domain's
40 A width for 43 % of them) and the A_op stage clips it: the hits lie deep
inside S_tau, at a median 3.0 times the nearest distance (the other 321
actions were inside S_tau by the logit but outside A_op or DNN2's domain;
there the answer is the exact projection onto A_op ∩ domain). The paper's hardware point
(171.5 V, 18 A, -8.7 A) lands at (-13.9, 14.4) A, 39 A away (bisection: 4.4 A).

Args:
    region, limits, tau, fallback: See :class:`~cisopt.projection.base.Projector`.
    step_margin: ``m`` (logit units), the margin the linearized step aims
        for beyond ``logit tau``. It must exceed the output margin
        ``LOGIT_MARGIN`` (1e-3) that the final check demands of every moved
        point, else a step onto a plane boundary would be refused by
        round-off; the default ``2e-3`` leaves 1e-3 of headroom and is
        otherwise Dalal's plain step (no safety buffer tuned to the
        boundary's curvature). Larger values trade distance for fewer misses.
    grad_tol: ``|∇ logit|`` (logit units per A) at or below which the
        gradient counts as vanished (default 1e-8: a step of ``c / |g|``
        would exceed 1e8 A).

"""

from __future__ import annotations

import math

import numpy as np

from cisopt.errors import InvalidParameterError
from cisopt.projection.base import (
    CHECK_TOL,
    Bounds,
    Guarantee,
    HookResult,
    Projector,
)
from cisopt.projection.rays import RayNet, nearest_in_bounds

__all__ = ["DEFAULT_STEP_MARGIN", "MISS", "SafetyLayerProjector"]

#: Default ``m`` (logit units): twice ``LOGIT_MARGIN``, the final check's output margin.
DEFAULT_STEP_MARGIN = 2e-3

#: Start of the reason of a point the one-step correction did not bring into the target set.
MISS = "safety-layer: the one-step linearized correction missed"


class SafetyLayerProjector(Projector):
    """``safety-layer``: Dalal et al.'s one linearized step, then A_op in closed form.

    ``i* = nearest_A_op(i_u - lambda* g)``, ``lambda* = max(0, c(i_u) / g.g)``,
    ``c(i) = logit tau + m - logit(vd, i)``, ``g = grad c(i_u)``; one DNN2 value
    and gradient per point, no iteration. It guarantees nothing by itself: the
    base class's final check catches a miss, which runs the fallback chain and
    is reported (status FALLBACK, a reason starting with :data:`MISS`). See
    :mod:`cisopt.projection.safety_layer` for the method and this choice.

    Args:
        region, limits, tau, fallback: See :class:`~cisopt.projection.base.Projector`.
        step_margin: ``m`` (logit units), the margin the step aims for beyond
            ``logit tau``; must exceed ``LOGIT_MARGIN`` (default
            :data:`DEFAULT_STEP_MARGIN`).
        grad_tol: ``|grad logit|`` (logit units per A) at or below which the
            gradient counts as vanished and no step is taken (default 1e-8).

    Example:
        >>> from cisopt.projection import Status
        >>> p = SafetyLayerProjector(fallback=None)
        >>> r = p.project_currents([(171.5, 18.0, -8.7)])
        >>> Status(r.status[0]).name, bool(p.region.is_safe(r.op)[0]), r.reason[0]
        ('PROJECTED', True, '')
        >>> round(float(r.distance[0]), 1)  # a saturated logit: one long step, then A_op
        39.4
    """

    name = "safety-layer"
    guarantee = Guarantee.STABILITY
    fallback_method = "bisection"

    def __init__(self, *args, step_margin: float = DEFAULT_STEP_MARGIN,
                 grad_tol: float = 1e-8, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.region.activation != "tanh":
            raise InvalidParameterError(
                f"the safety-layer projector needs a tanh DNN2; got activation "
                f"{self.region.activation!r}")
        m = float(step_margin)
        if not (math.isfinite(m) and m > self.logit_margin):
            raise InvalidParameterError(
                f"step_margin must be a finite logit margin > LOGIT_MARGIN "
                f"({self.logit_margin:g}), the output margin the final check demands; got "
                f"{step_margin!r}")
        tol = float(grad_tol)
        if not (math.isfinite(tol) and tol >= 0.0):
            raise InvalidParameterError(f"grad_tol must be a finite number >= 0; got "
                                        f"{grad_tol!r}")
        self.step_margin = m
        self.grad_tol = tol

    # ------------------------------------------------------------ network
    def _net(self) -> RayNet:
        """DNN2 folded for value and gradient; its margin is ``-c(i)`` (rebuilt per region)."""
        offset = self.logit_tau + self.step_margin
        layers = self.region.folded_layers()
        cached = self.__dict__.get("_ray_net")
        if (cached is None or cached[0] is not self.region or cached[1] is not layers
                or cached[2] != offset):
            cached = self.__dict__["_ray_net"] = (self.region, layers, offset,
                                                  RayNet(self.region, offset))
        return cached[3]

    def constraint(self, vd: object, i: object) -> tuple[np.ndarray, np.ndarray]:
        """``c(i) = logit tau + m - logit(vd, i)`` and its gradient ``(n, 2)`` in (id, iq).

        The raw network (no domain test), as the correction linearizes it.
        """
        i = np.atleast_2d(np.asarray(i, dtype=float))
        v = np.broadcast_to(np.asarray(vd, dtype=float), (i.shape[0],))
        net = self._net()
        pre = (v[:, None] * net.w_vd + net.b0) + i @ net.W_i
        mg, grad = net.grads(pre)
        return -mg, -grad

    # --------------------------------------------------------------- hook
    def _project(self, i_u: np.ndarray, b: Bounds) -> HookResult:
        net = self._net()
        if i_u.shape[0] == 1:
            return self._step_one(net, i_u, b)
        n = i_u.shape[0]
        lo0, hi0, lo1, hi1 = net.dom
        box = np.column_stack([np.maximum(b.id_lo, lo0), np.minimum(b.id_hi, hi0),
                               np.maximum(-b.iq_max, lo1), np.minimum(b.iq_max, hi1)])
        # c(i_u) and grad logit(i_u) of every point in one batched evaluation
        pre = (b.vd[:, None] * net.w_vd + net.b0) + i_u @ net.W_i
        mg, gl = net.grads(pre)
        c = -mg
        gg = np.einsum("ij,ij->i", gl, gl)
        need = c > 0.0  # NaN: no step (the check below then refuses the point)
        flat = need & ~(gg > self.grad_tol * self.grad_tol)
        step = need & ~flat
        lam = np.zeros(n)
        lam[step] = c[step] / gg[step]
        x = i_u + lam[:, None] * gl  # i_u - lam g, with g = grad c = -grad logit
        out = np.empty((n, 2))
        for k in range(n):
            out[k] = nearest_in_bounds(float(x[k, 0]), float(x[k, 1]),
                                       tuple(box[k].tolist()), b.i_max)
        # the base class's target-set check, here too so that a miss says by how much
        marg = self.margin(b.vd, out)
        hit = b.contains(out, CHECK_TOL) & (marg >= 0.0) & ~flat
        reason = [""] * n
        for k in np.flatnonzero(~hit):
            reason[k] = self._why(bool(flat[k]), float(c[k]), float(gg[k]), float(lam[k]),
                                  float(marg[k]), math.hypot(*(out[k] - x[k])))
        evals = np.full(n, 2, dtype=int)  # value and gradient at i_u, the check at i*
        return HookResult(out, hit, evals, step.astype(int), reason)

    def _step_one(self, net: RayNet, i_u: np.ndarray, b: Bounds) -> HookResult:
        """:meth:`_project` of one point with Python floats (the control loop's case)."""
        u0, u1 = i_u[0].tolist()
        vd = float(b.vd[0])
        mg, g0, g1 = net.grad(net.pre(net.const(vd), u0, u1))
        c = -mg
        gg = g0 * g0 + g1 * g1
        flat = c > 0.0 and not gg > self.grad_tol * self.grad_tol
        lam = c / gg if c > 0.0 and not flat else 0.0
        x0, x1 = u0 + lam * g0, u1 + lam * g1
        lo0, hi0, lo1, hi1 = net.dom
        q = float(b.iq_max[0])
        box = (max(float(b.id_lo[0]), lo0), min(float(b.id_hi[0]), hi0), max(-q, lo1),
               min(q, hi1))
        o0, o1 = nearest_in_bounds(x0, x1, box, b.i_max)
        out = np.array([[o0, o1]])
        marg = float(self.margin(b.vd, out)[0])
        hit = bool(b.contains(out, CHECK_TOL)[0]) and marg >= 0.0 and not flat
        why = "" if hit else self._why(flat, c, gg, lam, marg, math.hypot(o0 - x0, o1 - x1))
        return HookResult(out, np.array([hit]), np.array([2]), np.array([int(lam > 0.0)]),
                          [why])

    def _why(self, flat: bool, c: float, gg: float, lam: float, marg: float,
             clip: float) -> str:
        """The reason of a point the correction did not bring into the target set."""
        if flat:
            return (f"safety-layer: DNN2 gradient vanishes at the tentative point "
                    f"(|grad logit| = {math.sqrt(gg):.3g} <= grad_tol {self.grad_tol:g} per A) "
                    f"with c(i_u) = {c:.4g} > 0: no linearized correction")
        after = f"; the A_op step then moved it {clip:.3g} A" if clip > 0.0 else ""
        return (f"{MISS} S_tau (c(i_u) = {c:.4g}, step {lam * math.sqrt(gg):.4g} A; DNN2 "
                f"margin {marg:.4g} logit units at the corrected point, needs >= 0{after})")
