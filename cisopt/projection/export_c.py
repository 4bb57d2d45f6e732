r"""A deployable C safety filter: the ``bisection`` (and the ``qp``) projector exported to C99.

(A ``qp`` projector exports the same filter around another hook: its global
step and SQP, :mod:`cisopt.projection.export_qp`, with the composed bisection
as the first fallback stage. What follows describes the bisection's.)

:func:`export_c` writes a self-contained C99 program (libm and ``qsort`` from
the C library; no dynamic allocation, no Python) whose
``cis_filter_project(P, Q, vd, soc, out)`` does for *one* action exactly what
``projector.project([(P, Q)], vd, soc)`` does for the default
:class:`~cisopt.projection.BisectionProjector` (``make_projector("bisection")``),
step by step:

1. a measured ``vd`` outside ``[v_min, v_max]``: ``INFEASIBLE``, zero power
   (paper eq. 10);
2. A_op in currents (:meth:`~cisopt.projection.Projector.bounds`: the power
   box tightened by the SOC's deliverable power, ``|iq| <= Qmax / vd``, the
   current disc);
3. the raw check (A_op to ``EXACT_TOL`` and ``DNN2 logit - logit tau >= 0``
   in the region's domain): ``UNCHANGED``, the action returned as given;
4. the ray searches of ``BisectionProjector._rays_one`` on the bounds shrunk
   by ``CURRENT_MARGIN`` and intersected with the domain box: the nearest
   point of the bounds, the ray to the anchor (the origin), ``refine``
   gradient rays, ``fan_rounds`` fan checks with the projector's fixed fan -
   the Illinois root finder (:func:`cisopt.projection.rays.root`), the ray
   interval (:func:`~cisopt.projection.rays.interval`) and
   :func:`~cisopt.projection.rays.nearest_in_bounds` ported line by line;
5. the final check (shrunk bounds to ``CHECK_TOL``, margin beyond
   ``LOGIT_MARGIN``): ``PROJECTED``;
6. otherwise the fallback lattice of the base class (the origin, then 20
   rings of 48 points), embedded point by point: the admissible point nearest
   the tentative current, ``FALLBACK``; none: ``INFEASIBLE``, zero power.

**Design.** The network (``cis_dnn2.c``/``.h``) comes in three forms
(:data:`NETWORK_FORMS`). The default, ``network="dense"``, is written by
cisopt itself (no CasADi): the weights of
:meth:`~cisopt.region.StabilityRegion.folded_layers` as ``static const double``
arrays (``W.T`` for the values, ``W`` for the gradient: contiguous inner
loops), the affine layers and the gradient as plain loops that ``-O3``
vectorizes without reassociating a sum (so a batched evaluation equals the
one-point one bit for bit), a batched call for the fan's 16 directions (and
the lattice, 16 points a call) where Python makes one call, and a branch-free
tanh (Cephes' rational approximations of tanh and exp, one division; max
error :data:`TANH_MAX_ULP` ulp against a correctly rounded tanh), since libm's
tanh - 128 calls per evaluation - cost most of a CasADi-form evaluation. It
evaluates in :class:`~cisopt.projection.rays.RayNet`'s arithmetic: per action
the vd part of the first layer and the pre-activation at the tentative point,
per ray ``B = d0 w_id + d1 w_iq``, along it ``tanh(a + t B)``, and the
region's checks as :meth:`~cisopt.region.StabilityRegion.logit` sums its
first layer. ``network="mx"`` and ``"sx"`` are CasADi-generated C (issue 16):
one function for the logit at ``o = (vd, id, iq)`` and one for the logit and
its gradient (:func:`casadi.gradient`); ``"mx"`` builds the graph as an MX
expression from :attr:`~cisopt.region.StabilityRegion.weights` - the same
arithmetic as :meth:`~cisopt.region.StabilityRegion.to_casadi`, checked
against it at export - so the weights stay constant arrays and the
generated file stays small (about 130 kB, compiled in under a second);
``"sx"`` generates from :meth:`to_casadi` itself, which inlines every weight
as a scalar operation (about 0.9 MB of C, several seconds to compile); the
filter calls them point by point, with statically sized work arrays
(``sz_arg``, ``sz_res``, ``sz_iw``, ``sz_w`` written as ``#define``\ s). In
every form the work arrays are static, so the filter is not reentrant: one
call at a time. Every constant (limits, tau, margins, tolerances, domain, fan,
lattice, weights) is embedded with full precision (``repr`` of the float),
and the comparisons keep Python's order and semantics (``min``/``max`` of
Python, ``numpy.argmax``'s first maximum). The sums differ from numpy's BLAS
in order (and the tanh in its last bits), so results agree with Python to
round-off (``1e-9`` A in the tests), not bit for bit. The lattice search
sorts the in-bounds lattice points by distance (ties by index, as
``numpy.argmin``) and stops at the first admissible one (checking 16 a call
in the dense form): the same point as Python's filter-then-argmin with far
fewer network evaluations.

Build with the written ``Makefile`` or :func:`compile_c`; :func:`run_c` and
:func:`time_c` drive the written ``harness.c`` (``P Q vd [soc]`` per line on
stdin).

Example:
    >>> from cisopt.projection import make_projector
    >>> exp = export_c(make_projector("bisection"), "c_filter")  # doctest: +SKIP
    >>> harness = compile_c(exp)  # doctest: +SKIP
    >>> actions, status = run_c(harness, [(3087.0, -1492.0)], 171.5)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import shutil
import string
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import (
    CisoptError,
    InvalidOperatingPointError,
    InvalidParameterError,
    did_you_mean,
)
from cisopt.projection.base import CHECK_TOL, EXACT_TOL, Guarantee, Projector, Status, _batch_values
from cisopt.projection.rays import FEAS_TOL, KAPPA

__all__ = ["CFLAGS", "NATIVE_FLAGS", "CExport", "NETWORK_FORMS", "QP_EXPORTABLE_SETTINGS",
           "TANH_MAX_ULP", "check_exportable", "compile_c", "export_c", "export_settings",
           "find_c_compiler", "run_c", "time_c"]

#: Compiler flags of :func:`compile_c` and the written Makefile. ``-ffp-contract=off``
#: keeps ``a * b + c`` two roundings (as in Python) where the target has FMA.
CFLAGS = ("-O3", "-std=c99", "-ffp-contract=off")
#: Added by :func:`compile_c` with ``native=True`` (the default, for a harness run on the
#: machine that builds it): vectorizes the network's loops (AVX2 here: the dense form about
#: 3.5 × faster, CasADi's mx about 1.6 ×) without changing a bit of the results (no
#: reassociation, no FMA contraction).
NATIVE_FLAGS = ("-march=native",)
#: How the network's C is written: ``"dense"`` (the default: hand-written loops over
#: ``static const double`` weight arrays, a vectorizable tanh, batched evaluations; no
#: CasADi), or by CasADi code generation: ``"mx"`` (constant weight arrays) or ``"sx"``
#: (:meth:`~cisopt.region.StabilityRegion.to_casadi` expanded to scalar operations).
NETWORK_FORMS = ("dense", "mx", "sx")
#: Largest error (ulp) of the dense form's tanh measured against a correctly rounded tanh
#: (``tanhl``; 2e7 points over [-21, 21], [-4, 4], [-1, 1] and tiny arguments; mpmath on
#: 2.3e4 of them agrees), at x = -0.6304...; libm's tanh measures 2.0-2.2, numpy's 1.15.
TANH_MAX_ULP = 1.83
_BATCH = 16  # points per batched network call of the dense form (the fan's 16 directions)
#: The settings the C filter implements: ``make_projector("bisection")``'s.
EXPORTABLE_SETTINGS: dict[str, Any] = {
    "search": "illinois", "refine": 2, "fan_rounds": 2, "n_directions": 16, "eps_r": 5e-3,
    "max_iter": 30, "update_anchors": False,
}
#: The settings of an exportable ``qp`` projector (the others may take any value).
QP_EXPORTABLE_SETTINGS: dict[str, Any] = {"global_step": True, "multistart": False}
#: The ``qp`` settings the exported C embeds.
QP_SETTINGS = ("max_sqp", "delta", "tol", "trust_radius", "n_rays", "n_radii", "n_segment",
               "n_verify", "global_step", "multistart")
_NET = "cis_dnn2"  # basename of the CasADi-generated network
_HARNESS = "cis_harness"  # the compiled harness executable
_SOURCES = ("harness.c", "cis_filter.c", f"{_NET}.c")


@dataclass(frozen=True)
class CExport:
    """Paths of an exported C filter (all inside :attr:`out_dir`).

    Attributes:
        out_dir: The output directory.
        header: ``cis_filter.h``, the API.
        source: ``cis_filter.c``, the filter.
        network: The network, ``(cis_dnn2.c, cis_dnn2.h)`` (dense loops or CasADi's).
        harness: ``harness.c``, the stdin/stdout and benchmark driver.
        makefile: ``Makefile``.
        readme: ``README.md``.
        manifest: ``manifest.json`` (provenance, kind ``c-filter``).
    """

    out_dir: Path
    header: Path
    source: Path
    network: tuple[Path, Path]
    harness: Path
    makefile: Path
    readme: Path
    manifest: Path

    @property
    def files(self) -> tuple[Path, ...]:
        """Every written file."""
        return (self.header, self.source, *self.network, self.harness, self.makefile,
                self.readme, self.manifest)


# ------------------------------------------------------------------ export
def _is_qp(projector: object) -> bool:
    from cisopt.projection.registry import PROJECTORS

    return type(projector) is PROJECTORS["qp"]


def check_exportable(projector: object) -> None:
    """Refuse anything but a default-mode ``bisection`` or ``qp`` projector, naming the setting.

    ``bisection``: :data:`EXPORTABLE_SETTINGS`, the origin as the only anchor,
    no fallback projector. ``qp``: :data:`QP_EXPORTABLE_SETTINGS` (the global
    step without the multi-start; any sizes, verification ring and
    tolerances), and a fallback projector that is an exportable ``bisection``
    on the same region, limits and tau, or none.
    """
    from cisopt.projection.registry import PROJECTORS

    # the classes registered as 'bisection' and 'qp' (built-ins; not imported here, which
    # would make bisection -> export_c -> bisection a cycle: backend="c" builds this export)
    if _is_qp(projector):
        _check_qp_exportable(projector)
        return
    if type(projector) is not PROJECTORS["bisection"]:
        raise InvalidParameterError(
            "export_c exports the 'bisection' and 'qp' projectors (BisectionProjector, "
            "QPProjector, as make_projector builds them); got "
            f"{type(projector).__name__}")
    for name, want in EXPORTABLE_SETTINGS.items():
        got = getattr(projector, name)
        if got != want:
            raise InvalidParameterError(
                f"export_c implements the bisection projector in its default mode only: "
                f"{name}={want!r}; got {name}={got!r}")
    origin = np.zeros((1, 2))
    for what in ("anchors", "_initial_anchors"):
        anc = np.asarray(getattr(projector, what), dtype=float)
        if anc.shape != (1, 2) or not np.array_equal(anc, origin):
            raise InvalidParameterError(
                "export_c implements the default anchors only (the origin); got anchors="
                f"{anc.tolist()!r}")
    if projector.fallback is not None:
        raise InvalidParameterError(
            "export_c implements the bisection projector without a fallback projector "
            f"(fallback=None, the lattice only); got fallback={projector.fallback.name!r}")
    _check_guarantee_and_network(projector)
    if projector._fan.shape != (projector.n_directions, 2):
        raise InvalidParameterError(f"the projector's fan has shape {projector._fan.shape}; "
                                    f"expected ({projector.n_directions}, 2)")


def _check_guarantee_and_network(p: Any) -> None:
    """What every export needs: the stability guarantee and a tanh DNN2."""
    if p.guarantee is not Guarantee.STABILITY:
        raise InvalidParameterError(f"export_c needs guarantee STABILITY; got {p.guarantee}")
    if p.region.activation != "tanh":
        raise InvalidParameterError(f"export_c needs tanh hidden layers; got activation="
                                    f"{p.region.activation!r}")


def _check_qp_exportable(p: Any) -> None:
    for name, want in QP_EXPORTABLE_SETTINGS.items():
        got = getattr(p, name)
        if got != want:
            raise InvalidParameterError(
                f"export_c implements the qp projector with {name}={want!r} only; got "
                f"{name}={got!r}")
    _check_guarantee_and_network(p)
    fb = p.fallback
    if fb is None:
        return
    try:
        check_exportable(fb)
    except InvalidParameterError as exc:
        raise InvalidParameterError(f"the qp projector's fallback projector: {exc}") from None
    if _is_qp(fb) or fb.region is not p.region or fb.tau != p.tau or fb.limits != p.limits:
        raise InvalidParameterError(
            "export_c needs the qp projector's fallback to be a bisection projector on the same "
            "region, limits and tau (as make_projector('qp') composes it), or none")


def export_settings(projector: Any) -> dict[str, Any]:
    """What the exported C of ``projector`` depends on beyond the region and the limits.

    Exact (``repr`` of every float): the compiled backend's cache key hashes it.
    """
    p = projector

    def bisection(b: Any) -> dict[str, Any]:
        return {"settings": {k: repr(getattr(b, k)) for k in EXPORTABLE_SETTINGS},
                "seed": repr(b.seed), "fan": np.asarray(b._fan, float).tobytes().hex(),
                "anchors": repr(np.asarray(b.anchors, float).tolist())}

    doc: dict[str, Any] = {"method": p.name, "tau": repr(p.tau),
                           "margins": [repr(p.current_margin), repr(p.logit_margin)]}
    if _is_qp(p):
        doc["qp"] = {k: repr(getattr(p, k)) for k in QP_SETTINGS}
        doc["fallback"] = None if p.fallback is None else bisection(p.fallback)
    else:
        doc.update(bisection(p))
    return doc


def _network_functions(region: Any, network: str):
    """CasADi functions ``cis_dnn2_logit(o) -> logit``, ``cis_dnn2_grad(o) -> (logit, grad)``."""
    import casadi as ca

    ref = region.to_casadi()
    if network == "sx":
        o = ca.SX.sym("o", 3)
        z = ref(o)
    else:  # the recipe of to_casadi as an MX graph: the weights stay constant arrays
        o = ca.MX.sym("o", 3)
        z = region.casadi_logit(o)
    g = ca.gradient(z, o)
    f_logit = ca.Function(f"{_NET}_logit", [o], [z], ["o"], ["logit"])
    f_grad = ca.Function(f"{_NET}_grad", [o], [z, g], ["o"], ["logit", "grad"])
    # the generated network must be the region's: compare with to_casadi and the numpy net
    dom = np.asarray(region.domain, dtype=float)
    pts = dom[:, 0] + np.random.default_rng(0).uniform(0, 1, (16, 3)) * (dom[:, 1] - dom[:, 0])
    want = region.logit(pts)
    for k, x in enumerate(pts):
        z_ref = float(ref(x))
        z_new = float(f_logit(x))
        z_grad = float(f_grad(x)[0])
        scale = 1e-9 * (1.0 + abs(z_ref))
        if not (abs(z_new - z_ref) <= scale and abs(z_grad - z_ref) <= scale
                and abs(z_ref - want[k]) <= scale):
            raise CisoptError(f"the generated network disagrees with the region at {x.tolist()}: "
                              f"{z_new!r} vs to_casadi {z_ref!r} vs numpy {want[k]!r}")
    return f_logit, f_grad


def _c(x: float) -> str:
    """A C double literal that reads back as exactly ``x``."""
    v = float(x)
    if not math.isfinite(v):
        raise CisoptError(f"cannot embed the non-finite constant {v!r} in the C filter")
    return repr(v)


def _c_points(a: np.ndarray) -> str:
    return ",\n    ".join(f"{{{_c(p)}, {_c(q)}}}" for p, q in np.asarray(a, float).tolist())


def _comment(text: str) -> str:
    """Text safe inside a C block comment."""
    return text.replace("*/", "* /")


def export_c(projector: Projector, out_dir: str | Path, *, network: str = "dense") -> CExport:
    """Write the C safety filter of ``projector`` into ``out_dir`` (created if missing).

    ``projector`` must be the ``bisection`` projector in its default mode
    (``make_projector("bisection")``, any region, limits, tau and seed) or the
    ``qp`` projector with the global step and no multi-start
    (``make_projector("qp")``, any sizes and tolerances; the dense network
    only): other settings raise
    :class:`~cisopt.errors.InvalidParameterError` naming the setting. Writes
    ``cis_filter.h``, ``cis_filter.c``, the network
    ``cis_dnn2.c``/``cis_dnn2.h`` (dense C loops, or CasADi-generated),
    ``harness.c``, ``Makefile``, ``README.md`` and ``manifest.json``.

    Args:
        projector: The projector to export.
        out_dir: Output directory.
        network: The network's C (:data:`NETWORK_FORMS`): ``"dense"`` (the default,
            hand-written loops, no CasADi), ``"mx"`` or ``"sx"`` (CasADi code generation).

    Returns:
        The written paths.
    """
    check_exportable(projector)
    if network not in NETWORK_FORMS:
        raise InvalidParameterError(f"network must be one of {NETWORK_FORMS}; got "
                                    f"{network!r}{did_you_mean(str(network), NETWORK_FORMS)}")
    import cisopt

    qp: Any = projector if _is_qp(projector) else None
    if qp is not None and network != "dense":
        raise InvalidParameterError(
            "export_c of the qp projector needs network='dense' (its SQP uses the dense "
            f"network's Hessian, cis_dnn2_hess); got network={network!r}")
    # the bisection: the projector itself, or the qp's fallback stage (the settings of the
    # ray search compiled beside the qp; without a fallback the search is not called)
    p: Any = projector
    if qp is not None:
        from cisopt.projection.registry import PROJECTORS

        p = qp.fallback or PROJECTORS["bisection"](qp.region, qp.limits, tau=qp.tau)
    region, lim = p.region, p.limits
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sha = region.sha256
    sizes: dict[str, int] | None = None
    if network == "dense":
        dense = _dense_network(region, p)
        glue = string.Template(_GLUE_DENSE).substitute(ray_bias=_c(p._net().b_out),
                                                         batch=str(_BATCH))
        net_desc = (f"dense C loops written by cisopt ({_NET}.c; vectorizable tanh, max "
                    f"error {TANH_MAX_ULP} ulp)")
        net_readme = string.Template(_DENSE_README).substitute(
            batch=_BATCH, tanh_ulp=TANH_MAX_ULP, widths=dense["subs"]["widths"]).rstrip()
        net_info: dict[str, Any] = {"form": "dense", "batch": _BATCH,
                                    "tanh_max_error_ulp": TANH_MAX_ULP,
                                    "widths": dense["widths"]}
    else:
        import casadi as ca

        f_logit, f_grad = _network_functions(region, network)
        cg = ca.CodeGenerator(f"{_NET}.c", {"with_header": True, "casadi_real": "double",
                                              "casadi_int": "long long"})
        cg.add(f_logit)
        cg.add(f_grad)
        cg.generate(str(out) + "/")
        sizes = {k: max(1, int(getattr(f_logit, f"sz_{k}")()),
                        int(getattr(f_grad, f"sz_{k}")()))
                 for k in ("arg", "res", "iw", "w")}
        glue = string.Template(_GLUE_CASADI).substitute(
            net=_NET, **{f"sz_{k}": str(v) for k, v in sizes.items()})
        net_desc = f"CasADi {ca.__version__} code generation ({network} form), {_NET}.c"
        net_readme = (f"generated by CasADi {ca.__version__} ({network} form: "
                      + ("the weights as constant arrays" if network == "mx" else
                         "every weight inlined as a scalar operation")
                      + "), with libm's tanh; one call per point.")
        net_info = {"form": network, "casadi": ca.__version__, "casadi_work": sizes}
    dom = np.asarray(region.domain, dtype=float)
    lattice = np.asarray(p._fallback_lattice, dtype=float)
    settings = {name: getattr(p, name) for name in EXPORTABLE_SETTINGS} | {
        "seed": p.seed, "anchors": p.anchors.tolist(), "fallback": None}
    n_lat, m_it = lattice.shape[0], p.max_iter
    max_rays = 1 + 1 + m_it + p.refine * (1 + m_it) + p.fan_rounds * (p.n_directions + m_it)
    max_logit, max_grad = 1 + max_rays + 1 + n_lat, p.refine
    hook, hook_api = _BISECTION_HOOK, ""
    method, search_desc = "bisection", "the ray search's answer"
    if qp is not None:
        from cisopt.projection.export_qp import QP_API, QP_SOURCE, qp_substitutions

        hook = string.Template(QP_SOURCE).substitute(qp_substitutions(qp, _c))
        hook_api, method = QP_API, "qp"
        search_desc = ("the SQP's answer (the global step's screens, then the local solves, "
                       "each QP in closed form)")
        # the screens, two local solves (a start, one step, a check per SQP iteration, the
        # backtracking), then the fallback bisection
        local = 1 + 2 * qp.max_sqp + 1 + 24
        max_logit += (qp.n_segment + 1 + qp.n_rays * qp.n_radii + 2 * local
                      + (max_rays if qp.fallback is not None else 0))
        max_grad += 2 * (1 + qp.max_sqp)
        settings = {name: getattr(qp, name) for name in QP_SETTINGS} | {
            "fallback": None if qp.fallback is None else settings}
    subs = {
        "sha": sha, "tau": _c(p.tau), "logit_tau": _c(p.logit_tau),
        "version": cisopt.__version__, "network": network, "net_desc": _comment(net_desc),
        "net_glue": glue, "net_readme": net_readme,
        "settings": _comment(", ".join(f"{k}={v!r}" for k, v in settings.items())),
        "limits": _comment(", ".join(f"{k}={v!r}" for k, v in asdict(lim).items())),
        "p_max": _c(lim.p_max), "q_max": _c(lim.q_max), "i_max": _c(lim.i_max),
        "v_min": _c(lim.v_min), "v_max": _c(lim.v_max), "soc_min": _c(lim.soc_min),
        "soc_max": _c(lim.soc_max), "energy": _c(lim.energy), "eta_c": _c(lim.eta_c),
        "eta_d": _c(lim.eta_d), "dt": _c(lim.dt),
        "ray_offset": _c(p.logit_tau + p.logit_margin), "logit_margin": _c(p.logit_margin),
        "current_margin": _c(p.current_margin), "exact_tol": _c(EXACT_TOL),
        "check_tol": _c(CHECK_TOL), "feas_tol": _c(FEAS_TOL), "kappa": _c(KAPPA),
        "eps_r": _c(p.eps_r), "max_iter": str(p.max_iter), "refine": str(p.refine),
        "fan_rounds": str(p.fan_rounds), "n_dir": str(p.n_directions),
        "n_anchors": str(p.anchors.shape[0]), "n_lat": str(n_lat),
        "dom_vd_lo": _c(dom[0, 0]), "dom_vd_hi": _c(dom[0, 1]), "dom_id_lo": _c(dom[1, 0]),
        "dom_id_hi": _c(dom[1, 1]), "dom_iq_lo": _c(dom[2, 0]), "dom_iq_hi": _c(dom[2, 1]),
        "fan": _c_points(p._fan), "anchors": _c_points(p.anchors),
        "lattice": _c_points(lattice), "net": _NET, "max_logit": str(max_logit),
        "max_grad": str(max_grad), "cflags": " ".join(CFLAGS), "hook": hook,
        "hook_api": hook_api, "method": method, "search_desc": search_desc,
        "st_unchanged": str(int(Status.UNCHANGED)), "st_projected": str(int(Status.PROJECTED)),
        "st_fallback": str(int(Status.FALLBACK)), "st_infeasible": str(int(Status.INFEASIBLE)),
    }
    paths = {
        "header": out / "cis_filter.h", "source": out / "cis_filter.c",
        "harness": out / "harness.c", "makefile": out / "Makefile", "readme": out / "README.md",
    }
    texts = {"header": _HEADER, "source": _SOURCE, "harness": _HARNESS_C,
             "makefile": _MAKEFILE, "readme": _README}
    for key, path in paths.items():
        path.write_text(string.Template(texts[key]).substitute(subs))
    if network == "dense":
        for name, text in ((f"{_NET}.c", _DENSE_C), (f"{_NET}.h", _DENSE_H)):
            (out / name).write_text(string.Template(text).substitute(subs, **dense["subs"]))
    from cisopt.manifest import build_manifest, json_default

    manifest = build_manifest(kind="c-filter", seed=p.seed, config={
        "method": method, "settings": settings, "tau": p.tau, "logit_tau": p.logit_tau,
        "region_sha256": sha, "domain": region.domain, "limits": asdict(lim),
        "current_margin": p.current_margin, "logit_margin": p.logit_margin,
        "exact_tol": EXACT_TOL, "check_tol": CHECK_TOL, "feas_tol": FEAS_TOL, "kappa": KAPPA,
        "network": network, "network_c": net_info, "casadi_work": sizes,
        "cflags": list(CFLAGS),
        "max_network_evaluations": {"logit": max_logit, "gradient": max_grad},
        "files": [path.name for path in (*paths.values(), out / f"{_NET}.c",
                                         out / f"{_NET}.h")],
    })
    man = out / "manifest.json"
    man.write_text(json.dumps(manifest, indent=2, default=json_default) + "\n")
    return CExport(out_dir=out, header=paths["header"], source=paths["source"],
                   network=(out / f"{_NET}.c", out / f"{_NET}.h"), harness=paths["harness"],
                   makefile=paths["makefile"], readme=paths["readme"], manifest=man)


# ------------------------------------------------------------- compile, run
def find_c_compiler() -> str | None:
    """Path of a C compiler on ``PATH`` (``cc``, ``gcc`` or ``clang``, first found), or None."""
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


def compile_c(export_or_dir: CExport | str | Path, compiler: str | None = None, *,
              native: bool = True) -> Path:
    """Build the harness executable of an exported filter; returns its path (in the export dir).

    Runs ``compiler -O3 -std=c99 -ffp-contract=off [-march=native] -o cis_harness
    harness.c cis_filter.c cis_dnn2.c -lm`` in the directory (:data:`CFLAGS`,
    :data:`NATIVE_FLAGS`).

    Args:
        export_or_dir: A :class:`CExport` or the directory :func:`export_c` wrote.
        compiler: The C compiler (default: :func:`find_c_compiler`).
        native: Build for this machine's CPU (``-march=native``; the written
            Makefile stays portable).

    Raises:
        CisoptError: No compiler found, a source file missing, or the build
            failed (with the compiler's stderr).
    """
    d = export_or_dir.out_dir if isinstance(export_or_dir, CExport) else Path(export_or_dir)
    missing = [s for s in (*_SOURCES, "cis_filter.h", f"{_NET}.h") if not (d / s).is_file()]
    if missing:
        raise CisoptError(f"{d} is not an exported C filter: missing {', '.join(missing)} "
                          "(write it with export_c)")
    cc = compiler or find_c_compiler()
    if cc is None:
        raise CisoptError("no C compiler found: looked for cc, gcc and clang on PATH")
    exe = d / _HARNESS
    cmd = [cc, *CFLAGS, *(NATIVE_FLAGS if native else ()), "-o", _HARNESS, *_SOURCES, "-lm"]
    try:
        proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    except OSError as exc:
        raise CisoptError(f"could not run the C compiler {cc!r}: {exc}") from exc
    if proc.returncode != 0 or not exe.is_file():
        raise CisoptError(f"building the C filter failed ({' '.join(cmd)}, exit "
                          f"{proc.returncode}):\n{proc.stderr.strip()}")
    return exe


def _inputs(actions: object, vd: object, soc: object | None) -> tuple[np.ndarray, str]:
    """Validated inputs as the harness's stdin text (``%.17g``-exact floats)."""
    a = np.asarray(actions, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] == 0:
        raise InvalidOperatingPointError(
            "actions must have shape (n, 2) with columns P (W), Q (var) and n >= 1; "
            f"got {np.shape(actions)}")
    if not np.isfinite(a).all():
        r, c = np.argwhere(~np.isfinite(a))[0]
        raise InvalidOperatingPointError(
            f"{('P', 'Q')[c]} must be a finite number (row {r}); got {float(a[r, c])!r}")
    n = a.shape[0]
    cols = [a[:, 0], a[:, 1], _batch_values("vd", vd, n, 0.0, np.inf, " V", strict_lo=True)]
    if soc is not None:
        cols.append(_batch_values("soc", soc, n, 0.0, 1.0, ""))
    rows = np.column_stack(cols).tolist()
    return a, "".join(" ".join(map(repr, row)) + "\n" for row in rows)


def _run(harness: str | Path, args: list[str], text: str) -> str:
    exe = Path(harness)
    if not exe.is_file():
        raise CisoptError(f"no C harness at {exe} (build it with compile_c)")
    try:
        proc = subprocess.run([str(exe), *args], input=text, capture_output=True, text=True)
    except OSError as exc:
        raise CisoptError(f"could not run the C harness {exe}: {exc}") from exc
    if proc.returncode != 0:
        raise CisoptError(f"the C harness {exe} failed (exit {proc.returncode}):\n"
                          f"{proc.stderr.strip()}")
    return proc.stdout


def _soc_range(harness: Path) -> str:
    """``[soc_min, soc_max]`` from the manifest beside the harness ('' if there is none)."""
    try:
        lim = json.loads((harness.parent / "manifest.json").read_text())["config"]["limits"]
        return f" in [{lim['soc_min']:g}, {lim['soc_max']:g}]"
    except (OSError, ValueError, KeyError, TypeError):
        return " within the filter's SOC limits"


def run_c(harness: str | Path, actions: object, vd: object,
          soc: object | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project actions one by one with the compiled C filter.

    Args:
        harness: The executable :func:`compile_c` built.
        actions: Tentative actions ``(n, 2)`` (or ``(2,)``): P (W), Q (var).
        vd: Measured vd (V), a scalar or ``(n,)``.
        soc: Optional SOC, a scalar or ``(n,)`` (None: no SOC limit).

    Returns:
        ``(actions_out (n, 2), status (n,) int8)``, the status a
        :class:`~cisopt.projection.Status` value.

    Raises:
        InvalidOperatingPointError: Non-finite or wrongly shaped input, naming
            the field (a SOC outside the filter's limits too).
        CisoptError: The harness is missing or failed.
    """
    a, text = _inputs(actions, vd, soc)
    n = a.shape[0]
    out = _run(harness, [], text).split()
    if len(out) != 3 * n:
        raise CisoptError(f"the C harness returned {len(out)} values for {n} actions "
                          f"(expected {3 * n})")
    vals = np.array(out, dtype=float).reshape(n, 3)
    status = vals[:, 2].astype(np.int8)
    bad = np.flatnonzero(status < 0)
    if bad.size:
        r = int(bad[0])
        s = np.broadcast_to(np.asarray(soc, dtype=float), (n,))[r]
        raise InvalidOperatingPointError(
            f"soc must be a finite float{_soc_range(Path(harness))} (row {r}); got {float(s)!r}")
    return vals[:, :2].copy(), status


def time_c(harness: str | Path, actions: object, vd: object, soc: object | None = None, *,
           repeat: int = 20) -> float:
    """Mean wall time per action (ns) of the C filter on these actions, ``repeat`` passes.

    The harness projects every action once untimed, then times ``repeat``
    passes over all of them with ``clock_gettime(CLOCK_MONOTONIC)`` around the
    projection loop only (no I/O).

    Raises:
        InvalidOperatingPointError: Bad input (see :func:`run_c`); a bad
            ``repeat`` raises :class:`~cisopt.errors.InvalidParameterError`.
    """
    if isinstance(repeat, bool) or not isinstance(repeat, (int, np.integer)) or repeat < 1:
        raise InvalidParameterError(f"repeat must be an integer >= 1; got {repeat!r}")
    a, text = _inputs(actions, vd, soc)
    out = _run(harness, ["--bench", str(int(repeat))], text).split()
    try:
        ns = float(out[-1])
    except (IndexError, ValueError):
        raise CisoptError(f"the C harness printed no timing: {' '.join(out)!r}") from None
    if ns < 0:
        raise InvalidOperatingPointError(
            f"soc must be a finite float{_soc_range(Path(harness))}: the C filter rejected an "
            "action while timing")
    return ns


# ------------------------------------------------------------------ C text
_HEADER = r"""/* cis_filter.h - deployable CIS safety filter (cisopt $version; do not edit).
 *
 * cis_filter_project() maps a tentative action (P in W, Q in var) at the
 * measured d-axis voltage vd (V) into the admissible set A_op and S_tau, exactly
 * as cisopt's Python projector make_projector("$method").project() does for
 * one action (to round-off of the network evaluation).
 *
 * region sha256:  $sha
 * tau:            $tau  (logit tau $logit_tau)
 * projector:      $method; $settings
 * limits:         $limits
 * network:        $net_desc
 * cisopt version: $version
 *
 * Not reentrant: the network's work arrays are static (one call at a time).
 */
#ifndef CIS_FILTER_H
#define CIS_FILTER_H

#ifdef __cplusplus
extern "C" {
#endif

/* Status codes (cisopt.projection.Status). */
#define CIS_FILTER_UNCHANGED $st_unchanged  /* admissible: returned exactly as given */
#define CIS_FILTER_PROJECTED $st_projected  /* moved into the admissible set (with margins) */
#define CIS_FILTER_FALLBACK $st_fallback    /* search failed: the fallback projector or lattice */
#define CIS_FILTER_INFEASIBLE $st_infeasible  /* nothing admissible: zero power */
#define CIS_FILTER_BAD_INPUT (-1)  /* non-finite P, Q or vd, vd <= 0, or soc outside its limits */

#define CIS_FILTER_REGION_SHA256 "$sha"

/* Project the tentative action (P, Q) at the measured vd (V) and state of
 * charge soc (NAN: no SOC limit). Writes the executed action to out[0] (P, W)
 * and out[1] (Q, var) and returns a CIS_FILTER_* status; zero power on
 * CIS_FILTER_INFEASIBLE and CIS_FILTER_BAD_INPUT. */
int cis_filter_project(double P, double Q, double vd, double soc, double out[2]);

/* cis_filter_project of n actions (in[2k], in[2k+1]) at vd[k] and soc[k] (soc NULL: no SOC
 * limit) into out[2k], out[2k+1] and status[k]; returns how many were CIS_FILTER_BAD_INPUT. */
int cis_filter_project_many(int n, const double *in, const double *vd, const double *soc,
                            double *out, int *status);

/* The ray search alone (BisectionProjector._rays_one, the hook cisopt's compiled backend
 * calls) for the tentative current (u0, u1) at vd, on the target bounds id in [id_lo, id_hi],
 * |iq| <= iq_max, |i| <= i_max (already shrunk by the output margin): the answer in x, the
 * network evaluations and root-finder iterations in counts[0], counts[1]. Returns 1 (found),
 * 0 (failed: no admissible anchor at this vd) or 2 (cisopt's search raises here). No final
 * check: the caller checks the answer. */
int cis_filter_search(double u0, double u1, double vd, double id_lo, double id_hi,
                      double iq_max, double i_max, double x[2], long counts[2]);
/* cis_filter_search of n points (u[2k], u[2k+1]) into x[2k..], ok[k], counts[2k..]. */
void cis_filter_search_many(int n, const double *u, const double *vd, const double *id_lo,
                            const double *id_hi, const double *iq_max, double i_max, double *x,
                            int *ok, long *counts);
$hook_api
#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* CIS_FILTER_H */
"""

_SOURCE = r"""/* cis_filter.c - deployable CIS safety filter (cisopt $version; do not edit).
 *
 * A port of cisopt.projection: Projector._project_in_range (base.py), the hook
 * BisectionProjector._rays_one (bisection.py) and rays.root, rays.interval and
 * rays.nearest_in_bounds (rays.py), for one action. C99 + libm; no dynamic allocation.
 * Network: $net_desc.
 * region sha256 $sha
 */
#include <math.h>
#include <stdlib.h> /* qsort */

#include "cis_filter.h"
#include "$net.h"

/* ---- operating limits (cisopt.model.OperatingLimits) */
#define CIS_P_MAX $p_max
#define CIS_Q_MAX $q_max
#define CIS_I_MAX $i_max
#define CIS_V_MIN $v_min
#define CIS_V_MAX $v_max
#define CIS_SOC_MIN $soc_min
#define CIS_SOC_MAX $soc_max
#define CIS_ENERGY $energy
#define CIS_ETA_C $eta_c
#define CIS_ETA_D $eta_d
#define CIS_DT $dt

/* ---- the learned set, margins and tolerances */
#define CIS_LOGIT_TAU $logit_tau        /* logit of tau = $tau */
#define CIS_RAY_OFFSET $ray_offset       /* logit tau + LOGIT_MARGIN (RayNet's offset) */
#define CIS_LOGIT_MARGIN $logit_margin
#define CIS_CURRENT_MARGIN $current_margin
#define CIS_EXACT_TOL $exact_tol
#define CIS_CHECK_TOL $check_tol
#define CIS_FEAS_TOL $feas_tol
#define CIS_KAPPA $kappa

/* ---- the region's domain (V, A, A) */
#define CIS_DOM_VD_LO $dom_vd_lo
#define CIS_DOM_VD_HI $dom_vd_hi
#define CIS_DOM_ID_LO $dom_id_lo
#define CIS_DOM_ID_HI $dom_id_hi
#define CIS_DOM_IQ_LO $dom_iq_lo
#define CIS_DOM_IQ_HI $dom_iq_hi

/* ---- the projector's settings */
#define CIS_EPS_R $eps_r
#define CIS_MAX_ITER $max_iter
#define CIS_REFINE $refine
#define CIS_FAN_ROUNDS $fan_rounds
#define CIS_N_DIRECTIONS $n_dir
#define CIS_N_ANCHORS $n_anchors
#define CIS_N_LATTICE $n_lat

/* The fixed fan of the ray searches (BisectionProjector._fan). */
static const double cis_fan[CIS_N_DIRECTIONS][2] = {
    $fan
};
/* The anchors (the origin). */
static const double cis_anchors[CIS_N_ANCHORS][2] = {
    $anchors
};
/* The fallback lattice (Projector._fallback_lattice: origin, 20 rings x 48). */
static const double cis_lattice[CIS_N_LATTICE][2] = {
    $lattice
};

/* Python's min and max (the first argument unless the second is strictly beyond it). */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

$net_glue
/* The region's domain (StabilityRegion.margin's test). */
static int cis_in_domain(double vd, double x0, double x1)
{
    return CIS_DOM_VD_LO <= vd && vd <= CIS_DOM_VD_HI && CIS_DOM_ID_LO <= x0
           && x0 <= CIS_DOM_ID_HI && CIS_DOM_IQ_LO <= x1 && x1 <= CIS_DOM_IQ_HI;
}

/* StabilityRegion.margin: logit - logit tau in the domain, -inf outside. */
static double cis_region_margin(double vd, double x0, double x1)
{
    if (!cis_in_domain(vd, x0, x1)) return -INFINITY;
    return cis_logit(vd, x0, x1) - CIS_LOGIT_TAU;
}

/* ---- A_op in currents (Bounds) */
typedef struct {
    double vd, id_lo, id_hi, iq_max, i_max;
} cis_bounds;

/* Bounds.contains for one point. */
static int cis_contains(const cis_bounds *b, double x, double y, double tol)
{
    return b->id_lo - tol <= x && x <= b->id_hi + tol && fabs(y) <= b->iq_max + tol
           && hypot(x, y) <= b->i_max + tol;
}

/* The box of the bounds intersected with the domain: (id_lo, id_hi, iq_lo, iq_hi). */
static void cis_domain_box(double id_lo, double id_hi, double iq_max, double box[4])
{
    box[0] = py_max(id_lo, CIS_DOM_ID_LO);
    box[1] = py_min(id_hi, CIS_DOM_ID_HI);
    box[2] = py_max(-iq_max, CIS_DOM_IQ_LO);
    box[3] = py_min(iq_max, CIS_DOM_IQ_HI);
}

/* ---- rays (rays.py; the ray type cis_ray is the network's, above) */
/* rays.interval: [t_in, t_out] of u + t d in box (lo0, hi0, lo1, hi1) and |p| <= R. */
static void cis_interval(double u0, double u1, double d0, double d1, const double box[4],
                         double R, double *t_in, double *t_out)
{
    double ti = -INFINITY, to = INFINITY, ud, disc, q;
    double u[2], d[2];
    int k;
    u[0] = u0;
    u[1] = u1;
    d[0] = d0;
    d[1] = d1;
    for (k = 0; k < 2; ++k) {
        double lo = box[2 * k], hi = box[2 * k + 1], t1, t2;
        if (d[k] == 0.0) {
            if (!(lo <= u[k] && u[k] <= hi)) {
                *t_in = INFINITY;
                *t_out = -INFINITY;
                return;
            }
            continue;
        }
        t1 = (lo - u[k]) / d[k];
        t2 = (hi - u[k]) / d[k];
        if (t1 > t2) {
            double t = t1;
            t1 = t2;
            t2 = t;
        }
        ti = py_max(ti, t1);
        to = py_min(to, t2);
    }
    ud = u0 * d0 + u1 * d1;
    disc = ud * ud - (u0 * u0 + u1 * u1) + R * R;
    if (disc < 0.0) {
        *t_in = INFINITY;
        *t_out = -INFINITY;
        return;
    }
    q = sqrt(disc);
    *t_in = py_max(ti, -ud - q);
    *t_out = py_min(to, -ud + q);
}

/* rays.nearest_in_bounds: the point of box and {|p| <= R} nearest u (0: Python raises). */
static int cis_nearest_in_bounds(double u0, double u1, const double box[4], double R,
                                 double *q0, double *q1)
{
    double c0 = py_min(py_max(u0, box[0]), box[1]), c1 = py_min(py_max(u1, box[2]), box[3]);
    double nu, r0, r1, best = INFINITY, o0 = 0.0, o1 = 0.0, edges[4];
    int k, s;
    if (c0 * c0 + c1 * c1 <= R * R) {
        *q0 = c0;
        *q1 = c1;
        return 1;
    }
    nu = sqrt(u0 * u0 + u1 * u1);
    if (nu == 0.0) return 0; /* Python divides by zero here: the point falls back */
    r0 = R * u0 / nu;
    r1 = R * u1 / nu;
    if (box[0] <= r0 && r0 <= box[1] && box[2] <= r1 && r1 <= box[3]) {
        *q0 = r0;
        *q1 = r1;
        return 1;
    }
    edges[0] = box[0];
    edges[1] = box[1];
    edges[2] = box[2];
    edges[3] = box[3];
    for (k = 0; k < 4; ++k) { /* (id, box[0]), (id, box[1]), (iq, box[2]), (iq, box[3]) */
        double edge = edges[k], h;
        if (fabs(edge) > R) continue;
        h = sqrt(R * R - edge * edge);
        for (s = 0; s < 2; ++s) {
            double other = s == 0 ? -h : h, p0, p1, dist;
            p0 = k < 2 ? edge : other;
            p1 = k < 2 ? other : edge;
            if (!(box[0] <= p0 && p0 <= box[1] && box[2] <= p1 && p1 <= box[3])) continue;
            dist = (p0 - u0) * (p0 - u0) + (p1 - u1) * (p1 - u1);
            if (dist < best) {
                best = dist;
                o0 = p0;
                o1 = p1;
            }
        }
    }
    *q0 = o0;
    *q1 = o1;
    return 1;
}

/* rays.outside_score */
static double cis_outside(double r, double t_in, double t_out)
{
    return CIS_KAPPA * py_min(r - t_in, t_out - r);
}

/* Network evaluations and root-finder iterations of the present search, counted where
 * BisectionProjector._rays_one counts them (its evals and iterations). */
static long cis_ev, cis_it;

/* The score along a ray: the margin inside the bounds interval, outside_score else. */
static double cis_score(const cis_ray *ray, double t)
{
    if (ray->t_in <= t && t <= ray->t_out) {
        ++cis_ev;
        return cis_ray_value(ray, t);
    }
    return cis_outside(t, ray->t_in, ray->t_out);
}

/* rays._trial */
static double cis_trial(double lo, double hi, double flo, double fhi, double eps, int bisect)
{
    double w = hi - lo, r, d;
    if (bisect || !(isfinite(flo) && fhi > flo)) return lo + 0.5 * w;
    r = lo - flo * w / (fhi - flo);
    d = py_min(0.4 * eps, 0.25 * w);
    return py_min(py_max(r, lo + d), hi - d);
}

/* rays.root (Illinois, halving=False): the admissible end of the final bracket. */
static double cis_root(const cis_ray *ray, double lo, double hi, double flo, double fhi,
                       double entry, int *moved_out)
{
    const double eps = CIS_EPS_R;
    int moved = 0, n_it = 0, kept = 0, stall = 0;
    double w0;
    if (lo < entry && entry < hi && hi - lo >= eps) {
        double s = cis_score(ray, entry);
        n_it = 1;
        if (s >= CIS_FEAS_TOL) {
            *moved_out = 1;
            cis_it += n_it;
            return entry;
        }
        lo = entry;
        flo = s;
    }
    w0 = hi - lo;
    while (hi - lo >= eps && n_it < CIS_MAX_ITER) {
        int bis = stall >= 3 || !(isfinite(flo) && fhi > flo);
        double r = cis_trial(lo, hi, flo, fhi, eps, bis), s;
        s = cis_score(ray, r);
        n_it += 1;
        if (s >= CIS_FEAS_TOL) {
            hi = r;
            moved = 1;
            fhi = s;
            kept = kept > 0 ? kept + 1 : 1;
            if (kept >= 2) flo *= 0.5;
        } else {
            lo = r;
            flo = s;
            kept = kept < 0 ? kept - 1 : -1;
            if (kept <= -2) fhi *= 0.5;
        }
        if (!bis && hi - lo > 0.5 * w0)
            stall += 1;
        else {
            stall = 0;
            w0 = hi - lo;
        }
    }
    *moved_out = moved;
    cis_it += n_it;
    return hi;
}

/* BisectionProjector._rays_one: the nearest bounds point, the anchor ray, refine gradient
 * rays, the fan; adds its evaluations and iterations to cis_ev and cis_it.
 * Returns 1 where it succeeded, 0 where it failed (no admissible anchor, vd outside the
 * domain), 2 where the Python search raises (a division by zero; the point falls back). */
static int cis_rays_one(double u0, double u1, double vd, const double box[4], double R,
                        double x[2])
{
    const double eps = CIS_EPS_R;
    double mu = -INFINITY, best = INFINITY, m_ref = 0.0, ref0 = 0.0, ref1 = 0.0;
    double r, d0, d1, f_hi, f_lo, r2;
    int inside_u, has_ref = 0, step, k, moved;
    cis_ray ray;
    x[0] = u0;
    x[1] = u1;
    if (!(CIS_DOM_VD_LO <= vd && vd <= CIS_DOM_VD_HI)) return 0;
    cis_net_begin(vd, u0, u1);
    inside_u = box[0] <= u0 && u0 <= box[1] && box[2] <= u1 && u1 <= box[3]
               && u0 * u0 + u1 * u1 <= R * R;
    if (inside_u) {
        mu = cis_ray_margin(vd, u0, u1);
        ++cis_ev;
        if (mu >= CIS_FEAS_TOL) return 1;
    } else {
        /* 0. the nearest point of the bounds: if admissible, the nearest admissible point */
        double q0, q1;
        if (!cis_nearest_in_bounds(u0, u1, box, R, &q0, &q1)) return 2;
        ++cis_ev;
        if (cis_ray_margin(vd, q0, q1) >= CIS_FEAS_TOL) {
            x[0] = q0;
            x[1] = q1;
            return 1;
        }
    }
    /* 1. the nearest anchor admissible at this vd */
    for (k = 0; k < CIS_N_ANCHORS; ++k) {
        double p0 = cis_anchors[k][0], p1 = cis_anchors[k][1], dist, mp;
        dist = sqrt((p0 - u0) * (p0 - u0) + (p1 - u1) * (p1 - u1));
        if (dist >= best || !(box[0] <= p0 && p0 <= box[1] && box[2] <= p1 && p1 <= box[3]
                              && p0 * p0 + p1 * p1 <= R * R))
            continue;
        mp = cis_ray_margin(vd, p0, p1);
        ++cis_ev;
        if (mp >= CIS_FEAS_TOL) {
            best = dist;
            ref0 = p0;
            ref1 = p1;
            m_ref = mp;
            has_ref = 1;
        }
    }
    if (!has_ref) return 0;
    if (best == 0.0) return 2; /* Python divides by zero here: the point falls back */
    r = best;
    d0 = (ref0 - u0) / r;
    d1 = (ref1 - u1) / r;
    x[0] = ref0;
    x[1] = ref1;
    f_hi = m_ref;
    ray.vd = vd;
    ray.u0 = u0;
    ray.u1 = u1;
    for (step = 0; step <= CIS_REFINE; ++step) {
        double g0, g1, gn;
        ray.d0 = d0;
        ray.d1 = d1;
        cis_ray_dir(&ray);
        cis_interval(u0, u1, d0, d1, box, R, &ray.t_in, &ray.t_out);
        if (step > 0) { /* the normal ray must be admissible at the present radius */
            f_hi = cis_score(&ray, r);
            if (f_hi < CIS_FEAS_TOL) break;
        }
        f_lo = inside_u ? mu : cis_outside(0.0, ray.t_in, ray.t_out);
        r2 = cis_root(&ray, 0.0, r, f_lo, f_hi, ray.t_in, &moved);
        if (step == 0) {
            if (moved) {
                x[0] = u0 + r2 * d0;
                x[1] = u1 + r2 * d1;
                r = r2;
            }
        } else if (moved && r2 < r - eps) {
            x[0] = u0 + r2 * d0;
            x[1] = u1 + r2 * d1;
            r = r2;
        } else
            break;
        if (step == CIS_REFINE) break;
        /* the next ray: along the gradient at the present answer */
        cis_ray_grad(vd, x[0], x[1], &g0, &g1);
        ++cis_ev;
        gn = sqrt(g0 * g0 + g1 * g1);
        if (!(gn > 0.0)) break;
        d0 = g0 / gn;
        d1 = g1 / gn;
    }
    /* 3. the fan: any direction admissible just inside the present radius? */
    for (k = 0; k < (CIS_N_DIRECTIONS ? CIS_FAN_ROUNDS : 0); ++k) {
        double rho = r - 2.0 * eps, sc_best = -INFINITY;
        double f0[CIS_N_DIRECTIONS], f1[CIS_N_DIRECTIONS], fm[CIS_N_DIRECTIONS];
        int j, k_best = 0, fj[CIS_N_DIRECTIONS], n_in = 0, q = 0;
        if (rho <= eps) break;
        cis_ev += CIS_N_DIRECTIONS;
        for (j = 0; j < CIS_N_DIRECTIONS; ++j) { /* the fan's points in the bounds: one batch */
            double p0 = u0 + rho * cis_fan[j][0], p1 = u1 + rho * cis_fan[j][1];
            if (box[0] <= p0 && p0 <= box[1] && box[2] <= p1 && p1 <= box[3]
                && p0 * p0 + p1 * p1 <= R * R) {
                f0[n_in] = p0;
                f1[n_in] = p1;
                fj[n_in] = j;
                ++n_in;
            }
        }
        if (n_in > 0) cis_ray_margins(n_in, vd, f0, f1, fm);
        for (j = 0; j < CIS_N_DIRECTIONS; ++j) { /* _fan_pick: numpy's argmax, first maximum */
            double sc = -INFINITY; /* outside the bounds */
            if (q < n_in && fj[q] == j) sc = fm[q++];
            if (sc > sc_best) {
                sc_best = sc;
                k_best = j;
            }
        }
        if (!(sc_best >= CIS_FEAS_TOL)) break;
        d0 = cis_fan[k_best][0];
        d1 = cis_fan[k_best][1];
        ray.d0 = d0;
        ray.d1 = d1;
        cis_ray_dir(&ray);
        cis_interval(u0, u1, d0, d1, box, R, &ray.t_in, &ray.t_out);
        f_lo = inside_u ? mu : cis_outside(0.0, ray.t_in, ray.t_out);
        r2 = cis_root(&ray, 0.0, rho, f_lo, sc_best, ray.t_in, &moved);
        x[0] = u0 + r2 * d0;
        x[1] = u1 + r2 * d1;
        r = r2;
    }
    return 1;
}

/* ---- the fallback lattice (Projector._fallback, no fallback projector) */
typedef struct {
    double dist;
    int k;
} cis_cand;

static int cis_cand_cmp(const void *pa, const void *pb)
{
    const cis_cand *a = (const cis_cand *)pa, *b = (const cis_cand *)pb;
    if (a->dist < b->dist) return -1;
    if (a->dist > b->dist) return 1;
    return (a->k > b->k) - (a->k < b->k);
}

/* The admissible lattice point nearest (u0, u1) (first by index among equals, as
 * numpy.argmin): in-bounds points by distance, the first with the target margin (checked
 * CIS_LAT_CHUNK points per network call, in order). */
static int cis_fallback(const cis_bounds *b, double u0, double u1, double x[2])
{
    static cis_cand cand[CIS_N_LATTICE];
    int n = 0, j, s;
    for (j = 0; j < CIS_N_LATTICE; ++j) {
        double p0 = cis_lattice[j][0], p1 = cis_lattice[j][1];
        if (cis_contains(b, p0, p1, CIS_CHECK_TOL)) {
            cand[n].dist = hypot(p0 - u0, p1 - u1);
            cand[n].k = j;
            ++n;
        }
    }
    qsort(cand, (size_t)n, sizeof cand[0], cis_cand_cmp);
    for (s = 0; s < n; s += CIS_LAT_CHUNK) {
        double p0[CIS_LAT_CHUNK], p1[CIS_LAT_CHUNK], z[CIS_LAT_CHUNK];
        int at[CIS_LAT_CHUNK], m = 0, q = 0, e = n - s < CIS_LAT_CHUNK ? n : s + CIS_LAT_CHUNK;
        for (j = s; j < e; ++j) { /* the chunk's points in the domain: one network call */
            const double *p = cis_lattice[cand[j].k];
            if (cis_in_domain(b->vd, p[0], p[1])) {
                p0[m] = p[0];
                p1[m] = p[1];
                at[m] = j;
                ++m;
            }
        }
        if (m > 0) cis_logits(m, b->vd, p0, p1, z);
        for (j = s; j < e; ++j) { /* cis_region_margin(...) - CIS_LOGIT_MARGIN >= 0, in order */
            double mg = -INFINITY;
            if (q < m && at[q] == j) mg = z[q++] - CIS_LOGIT_TAU;
            if (mg - CIS_LOGIT_MARGIN >= 0.0) {
                x[0] = cis_lattice[cand[j].k][0];
                x[1] = cis_lattice[cand[j].k][1];
                return CIS_FILTER_FALLBACK;
            }
        }
    }
    x[0] = 0.0;
    x[1] = 0.0;
    return CIS_FILTER_INFEASIBLE;
}

$hook
/* ---- Projector.project for one action */
int cis_filter_project(double P, double Q, double vd, double soc, double out[2])
{
    cis_bounds ex, b;
    double p_hi, p_lo, u0, u1, box[4], x[2];
    int ok, st;
    if (out == 0) return CIS_FILTER_BAD_INPUT;
    out[0] = 0.0;
    out[1] = 0.0;
    if (!(isfinite(P) && isfinite(Q) && isfinite(vd) && vd > 0.0)) return CIS_FILTER_BAD_INPUT;
    if (!isnan(soc) && !(CIS_SOC_MIN <= soc && soc <= CIS_SOC_MAX)) return CIS_FILTER_BAD_INPUT;
    /* vd outside [v_min, v_max]: no admissible action (paper eq. 10) */
    if (!(CIS_V_MIN <= vd && vd <= CIS_V_MAX)) return CIS_FILTER_INFEASIBLE;
    /* Projector.bounds: A_op in currents, OperatingLimits.deliverable_power */
    p_hi = CIS_P_MAX;
    p_lo = -p_hi;
    if (!isnan(soc)) {
        double p_dis = (soc - CIS_SOC_MIN) * CIS_ENERGY * CIS_ETA_D / CIS_DT;
        double p_ch = (CIS_SOC_MAX - soc) * CIS_ENERGY / (CIS_ETA_C * CIS_DT);
        p_ch = py_max(p_ch, 0.0);
        p_dis = py_max(p_dis, 0.0);
        p_hi = py_min(p_hi, p_dis);
        p_lo = py_max(p_lo, -p_ch);
    }
    ex.vd = vd;
    ex.id_lo = p_lo / vd;
    ex.id_hi = p_hi / vd;
    ex.iq_max = CIS_Q_MAX / vd;
    ex.i_max = CIS_I_MAX;
    u0 = P / vd;
    u1 = Q / vd;
    /* 1. a tentative action already admissible (exactly) is executed as given */
    if (cis_contains(&ex, u0, u1, CIS_EXACT_TOL) && cis_region_margin(vd, u0, u1) >= 0.0) {
        out[0] = P;
        out[1] = Q;
        return CIS_FILTER_UNCHANGED;
    }
    /* 2. the hook on the target set: bounds shrunk by CURRENT_MARGIN, in the domain box */
    b.vd = vd;
    b.id_lo = ex.id_lo + CIS_CURRENT_MARGIN;
    b.id_hi = ex.id_hi - CIS_CURRENT_MARGIN;
    b.iq_max = ex.iq_max - CIS_CURRENT_MARGIN;
    b.i_max = ex.i_max - CIS_CURRENT_MARGIN;
    cis_domain_box(b.id_lo, b.id_hi, b.iq_max, box);
    ok = cis_hook(u0, u1, vd, &b, box, x);
    ok = ok && isfinite(x[0]) && isfinite(x[1]);
    /* 3. the hard guarantee: the final check, then the fallback chain (the fallback
     * projector where one is composed, then the lattice) */
    if (ok && cis_contains(&b, x[0], x[1], CIS_CHECK_TOL)
        && cis_region_margin(vd, x[0], x[1]) - CIS_LOGIT_MARGIN >= 0.0) {
        out[0] = x[0] * vd;
        out[1] = x[1] * vd;
        return CIS_FILTER_PROJECTED;
    }
    if (cis_hook_fallback(u0, u1, vd, &b, box, x)) {
        out[0] = x[0] * vd;
        out[1] = x[1] * vd;
        return CIS_FILTER_FALLBACK;
    }
    st = cis_fallback(&b, u0, u1, x);
    out[0] = x[0] * vd;
    out[1] = x[1] * vd;
    return st;
}

/* ---- batches and the search alone (cisopt's compiled backend, BisectionProjector(backend="c")) */
int cis_filter_project_many(int n, const double *in, const double *vd, const double *soc,
                            double *out, int *status)
{
    int k, bad = 0;
    for (k = 0; k < n; ++k) {
        status[k] = cis_filter_project(in[2 * k], in[2 * k + 1], vd[k], soc ? soc[k] : NAN,
                                       out + 2 * k);
        bad += status[k] == CIS_FILTER_BAD_INPUT;
    }
    return bad;
}

int cis_filter_search(double u0, double u1, double vd, double id_lo, double id_hi,
                      double iq_max, double i_max, double x[2], long counts[2])
{
    double box[4];
    int ok;
    cis_domain_box(id_lo, id_hi, iq_max, box);
    cis_ev = 0;
    cis_it = 0;
    ok = cis_rays_one(u0, u1, vd, box, i_max, x);
    counts[0] = cis_ev;
    counts[1] = cis_it;
    return ok;
}

void cis_filter_search_many(int n, const double *u, const double *vd, const double *id_lo,
                            const double *id_hi, const double *iq_max, double i_max, double *x,
                            int *ok, long *counts)
{
    int k;
    for (k = 0; k < n; ++k)
        ok[k] = cis_filter_search(u[2 * k], u[2 * k + 1], vd[k], id_lo[k], id_hi[k], iq_max[k],
                                  i_max, x + 2 * k, counts + 2 * k);
}
"""

_HARNESS_C = r"""/* harness.c - drive the C safety filter (generated by cisopt $version).
 *
 *   ./cis_harness < actions.txt          one line "P Q vd" or "P Q vd soc" in,
 *                                        one line "P_out Q_out status" out (%.17g)
 *   ./cis_harness --bench REPEAT < ...   mean ns per action over REPEAT passes
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "cis_filter.h"

#define HARNESS_MAX 200000

static double hP[HARNESS_MAX], hQ[HARNESS_MAX], hV[HARNESS_MAX], hS[HARNESS_MAX];

/* One input line: 1 read, 0 blank, -1 malformed. */
static int parse(const char *line, double v[4])
{
    int c = sscanf(line, "%lf %lf %lf %lf", &v[0], &v[1], &v[2], &v[3]);
    if (c == EOF) return 0;
    if (c < 3) return -1;
    if (c == 3) v[3] = NAN;
    return 1;
}

int main(int argc, char **argv)
{
    char line[1024];
    double v[4], out[2];
    long repeat = 0, n = 0, lineno = 0, k, rep;
    if (argc == 3 && strcmp(argv[1], "--bench") == 0) {
        char *end;
        repeat = strtol(argv[2], &end, 10);
        if (*end != '\0' || repeat < 1) {
            fprintf(stderr, "--bench needs an integer REPEAT >= 1; got %s\n", argv[2]);
            return 2;
        }
    } else if (argc != 1) {
        fprintf(stderr, "usage: %s [--bench REPEAT] < lines 'P Q vd [soc]'\n", argv[0]);
        return 2;
    }
    while (fgets(line, sizeof line, stdin)) {
        int r = parse(line, v);
        ++lineno;
        if (r == 0) continue;
        if (r < 0) {
            fprintf(stderr, "line %ld: expected 'P Q vd' or 'P Q vd soc'\n", lineno);
            return 2;
        }
        if (repeat == 0) {
            int st = cis_filter_project(v[0], v[1], v[2], v[3], out);
            printf("%.17g %.17g %d\n", out[0], out[1], st);
            continue;
        }
        if (n >= HARNESS_MAX) {
            fprintf(stderr, "--bench reads at most %d actions\n", HARNESS_MAX);
            return 2;
        }
        hP[n] = v[0];
        hQ[n] = v[1];
        hV[n] = v[2];
        hS[n] = v[3];
        ++n;
    }
    if (repeat > 0) {
        struct timespec t0, t1;
        volatile double sink = 0.0;
        double ns;
        int bad = 0;
        if (n == 0) {
            fprintf(stderr, "--bench read no actions\n");
            return 2;
        }
        for (k = 0; k < n; ++k) /* one untimed pass */
            if (cis_filter_project(hP[k], hQ[k], hV[k], hS[k], out) == CIS_FILTER_BAD_INPUT)
                bad = 1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (rep = 0; rep < repeat; ++rep)
            for (k = 0; k < n; ++k) {
                int st = cis_filter_project(hP[k], hQ[k], hV[k], hS[k], out);
                sink += out[0] + out[1] + st;
            }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec))
             / ((double)repeat * (double)n);
        printf("%.6f\n", bad ? -1.0 : ns);
    }
    return 0;
}
"""

_MAKEFILE = """# Makefile of the C safety filter (generated by cisopt $version).
CC ?= cc
CFLAGS ?= $cflags
LDLIBS = -lm
OBJ = cis_filter.o $net.o

cis_harness: harness.o $$(OBJ)
\t$$(CC) $$(CFLAGS) -o $$@ harness.o $$(OBJ) $$(LDLIBS)

libcis_filter.a: $$(OBJ)
\tar rcs $$@ $$(OBJ)

harness.o: harness.c cis_filter.h
cis_filter.o: cis_filter.c cis_filter.h $net.h
$net.o: $net.c $net.h

clean:
\trm -f cis_harness libcis_filter.a *.o

.PHONY: clean
"""

_README = """# CIS safety filter in C

Generated by cisopt $version from the `$method` projector
(`make_projector("$method")`) and the stability region with sha256
`$sha` (tau = $tau). Settings: $settings.

## What it guarantees

`int cis_filter_project(double P, double Q, double vd, double soc, double out[2])`
does for one action what cisopt's Python `projector.project([(P, Q)], vd, soc)`
does (the results agree to round-off of the network evaluation):

- `CIS_FILTER_UNCHANGED` (0): `out = (P, Q)` exactly; the action lies in A_op
  (to 1e-9 A) and DNN2 logit >= logit tau in the region's domain.
- `CIS_FILTER_PROJECTED` (1): $search_desc, checked: inside A_op
  shrunk by $current_margin A (to $check_tol A) and logit >= logit tau + $logit_margin.
- `CIS_FILTER_FALLBACK` (2): the search failed that check; the composed fallback
  projector's answer where there is one and it passes the check, else the nearest
  point of the fixed polar lattice that passes it.
- `CIS_FILTER_INFEASIBLE` (3): zero power; vd outside [$v_min, $v_max] V, or
  nothing admissible found.
- `CIS_FILTER_BAD_INPUT` (-1): zero power; non-finite P, Q or vd, vd <= 0, or
  soc outside [$soc_min, $soc_max].

A_op: |P| <= $p_max W, |Q| <= $q_max var, sqrt(P^2 + Q^2) / vd <= $i_max A,
and with a SOC (`soc` not NAN) the charge and discharge power the SOC allows
over dt = $dt s. The stability statement is the learned one (DNN2 >= tau),
not an eigenvalue certificate.

Every call is bounded: at most $max_logit network (logit) evaluations (points) and
$max_grad gradient (and, for qp, Hessian) evaluations, no dynamic allocation (C99 +
libm; `qsort` from the C library), no recursion. The network's work arrays are static: the filter
is **not reentrant** (one call at a time; guard it in a multi-threaded host).

## Build

    make              # the harness, with CFLAGS = $cflags
    make libcis_filter.a

or link `cis_filter.c` and `$net.c` (the network) into your
firmware and include `cis_filter.h`. Keep `-ffp-contract=off` (and no
`-ffast-math`) for results that match cisopt to round-off.

## Harness

    ./cis_harness < actions.txt        # lines "P Q vd" or "P Q vd soc" -> "P_out Q_out status"
    ./cis_harness --bench 100 < actions.txt   # mean ns per action

## The network

`$net.c` ($network form) is $net_readme

`manifest.json` records the provenance (cisopt version, the network's form and,
for a CasADi form, CasADi's version; region hash, limits, settings).
"""


# The hook of a bisection export (``$hook`` of _SOURCE); a qp export's is export_qp.QP_SOURCE.
_BISECTION_HOOK = r"""/* ---- the hook: BisectionProjector._project (the ray search), no fallback */
static int cis_hook(double u0, double u1, double vd, const cis_bounds *b, const double box[4],
                    double x[2])
{
    return cis_rays_one(u0, u1, vd, box, b->i_max, x) == 1;
}

static int cis_hook_fallback(double u0, double u1, double vd, const cis_bounds *b,
                             const double box[4], double x[2])
{
    (void)u0, (void)u1, (void)vd, (void)b, (void)box, (void)x;
    return 0;
}
"""

# The network glue of cis_filter.c: the functions the filter calls, per network form.
_GLUE_CASADI = r"""/* ---- the network: CasADi-generated (${net}.c), one call per point */
#define CIS_SZ_ARG $sz_arg /* work arrays of the CasADi functions */
#define CIS_SZ_RES $sz_res
#define CIS_SZ_IW $sz_iw
#define CIS_SZ_W $sz_w
#define CIS_LAT_CHUNK 1 /* lattice points per network call */

static const casadi_real *cis_arg[CIS_SZ_ARG];
static casadi_real *cis_res[CIS_SZ_RES];
static casadi_int cis_iw[CIS_SZ_IW];
static casadi_real cis_w[CIS_SZ_W];

/* The DNN2 logit at o = (vd, x0, x1). */
static double cis_logit(double vd, double x0, double x1)
{
    casadi_real o[3], z = NAN;
    o[0] = vd;
    o[1] = x0;
    o[2] = x1;
    cis_arg[0] = o;
    cis_res[0] = &z;
    if (${net}_logit(cis_arg, cis_res, cis_iw, cis_w, 0) != 0) return NAN;
    return z;
}

/* cis_logit of k points at one vd. */
static void cis_logits(int k, double vd, const double *x0, const double *x1, double *z)
{
    int j;
    for (j = 0; j < k; ++j) z[j] = cis_logit(vd, x0[j], x1[j]);
}

/* Before the ray searches of one action: nothing to prepare (the network takes points). */
static void cis_net_begin(double vd, double u0, double u1)
{
    (void)vd;
    (void)u0;
    (void)u1;
}

/* RayNet's margin: logit - (logit tau + LOGIT_MARGIN), no domain test. */
static double cis_ray_margin(double vd, double x0, double x1)
{
    return cis_logit(vd, x0, x1) - CIS_RAY_OFFSET;
}

/* cis_ray_margin of k points at one vd. */
static void cis_ray_margins(int k, double vd, const double *x0, const double *x1, double *m)
{
    int j;
    for (j = 0; j < k; ++j) m[j] = cis_ray_margin(vd, x0[j], x1[j]);
}

/* RayNet.grad: the gradient of the margin with respect to (id, iq). */
static void cis_ray_grad(double vd, double x0, double x1, double *g0, double *g1)
{
    casadi_real o[3], z = NAN, g[3] = {NAN, NAN, NAN};
    o[0] = vd;
    o[1] = x0;
    o[2] = x1;
    cis_arg[0] = o;
    cis_res[0] = &z;
    cis_res[1] = g;
    if (${net}_grad(cis_arg, cis_res, cis_iw, cis_w, 0) != 0) g[1] = g[2] = NAN;
    *g0 = g[1];
    *g1 = g[2];
}

/* A ray u + t d (rays.py) with its bounds interval [t_in, t_out]. */
typedef struct {
    double vd, u0, u1, d0, d1, t_in, t_out;
} cis_ray;

/* After the ray's direction is set: nothing to prepare. */
static void cis_ray_dir(cis_ray *ray) { (void)ray; }

/* The margin at u + t d. */
static double cis_ray_value(const cis_ray *ray, double t)
{
    return cis_ray_margin(ray->vd, ray->u0 + t * ray->d0, ray->u1 + t * ray->d1);
}
"""

_GLUE_DENSE = r"""/* ---- the network: dense loops (cis_dnn2.c) in RayNet's arithmetic (rays.py).
 * Per action c = vd w_vd + b0 and the pre-activation at u, a = (c + u0 w_id) + u1 w_iq; per
 * ray B = d0 w_id + d1 w_iq, and tanh(a + t B) along it; the fan's points in one batch. */
#define CIS_RAY_BIAS $ray_bias /* RayNet.b_out: output bias - (logit tau + LOGIT_MARGIN) */
#define CIS_LAT_CHUNK $batch /* lattice points per network call */

static double cis_c[CIS_DNN2_N0], cis_a[CIS_DNN2_N0]; /* of the present action */

/* The DNN2 logit at o = (vd, x0, x1) (StabilityRegion.logit). */
static double cis_logit(double vd, double x0, double x1) { return cis_dnn2_logit(vd, x0, x1); }

/* cis_logit of k points at one vd (batched). */
static void cis_logits(int k, double vd, const double *x0, const double *x1, double *z)
{
    cis_dnn2_logits(k, vd, x0, x1, z);
}

/* Before the ray searches of one action (RayNet.const and RayNet.pre at u). */
static void cis_net_begin(double vd, double u0, double u1)
{
    cis_dnn2_const(vd, cis_c);
    cis_dnn2_pre(cis_c, u0, u1, cis_a);
}

/* RayNet.at(RayNet.pre(c, x0, x1)): logit - (logit tau + LOGIT_MARGIN) at the vd of
 * cis_net_begin (the vd argument is that one), no domain test. */
static double cis_ray_margin(double vd, double x0, double x1)
{
    double a[CIS_DNN2_N0];
    (void)vd;
    cis_dnn2_pre(cis_c, x0, x1, a);
    return cis_dnn2_at(a) + CIS_RAY_BIAS;
}

/* cis_ray_margin of k points (batched). */
static void cis_ray_margins(int k, double vd, const double *x0, const double *x1, double *m)
{
    int j;
    (void)vd;
    cis_dnn2_at_many(k, cis_c, x0, x1, m);
    for (j = 0; j < k; ++j) m[j] = m[j] + CIS_RAY_BIAS;
}

/* RayNet.grad at RayNet.pre(c, x0, x1): the gradient of the margin w.r.t. (id, iq). */
static void cis_ray_grad(double vd, double x0, double x1, double *g0, double *g1)
{
    double a[CIS_DNN2_N0], g[2];
    (void)vd;
    cis_dnn2_pre(cis_c, x0, x1, a);
    cis_dnn2_grad(a, g);
    *g0 = g[0];
    *g1 = g[1];
}

/* A ray u + t d (rays.py) with its bounds interval [t_in, t_out] and B = d0 w_id + d1 w_iq. */
typedef struct {
    double vd, u0, u1, d0, d1, t_in, t_out;
    double B[CIS_DNN2_N0];
} cis_ray;

/* After the ray's direction is set: B (RayNet's first layer along the ray). */
static void cis_ray_dir(cis_ray *ray) { cis_dnn2_dir(ray->d0, ray->d1, ray->B); }

/* RayNet.value: the margin at u + t d, from tanh(a + t B). */
static double cis_ray_value(const cis_ray *ray, double t)
{
    return cis_dnn2_ray(cis_a, ray->B, t) + CIS_RAY_BIAS;
}
"""

_DENSE_README = """dense C loops written by cisopt (3 -> $widths -> 1, no CasADi):

- the weights as `static const double` arrays, row-major: `W.T` (in x out) for the
  values and `W` for the gradient, so that every inner loop is contiguous;
- the affine layers sum row by row in one fixed order, in plain loops that `-O3`
  vectorizes (AVX2 with `-march=native`) without reassociating or contracting
  anything; a batched evaluation ($batch points: the fan's directions, the lattice)
  equals the one-point evaluation bit for bit;
- tanh: `cis_dnn2_tanh`, branch-free so that it vectorizes - Cephes' rational
  approximation of tanh for |x| < 0.625 and of exp (Cody-Waite reduction) beyond, one
  division per value; max error $tanh_ulp ulp, measured against a correctly rounded
  tanh on 2e7 points (libm's tanh measures about 2 ulp there, numpy's 1.15).

The results agree with cisopt's numpy arithmetic to round-off (its BLAS sums in another
order).
"""

_DENSE_H = r"""/* $net.h - DNN2 as dense C loops (cisopt $version; do not edit).
 *
 * region sha256 $sha
 * 3 -> $widths -> 1, tanh hidden layers, the input standardization folded into the first
 * layer (StabilityRegion.folded_layers). Not reentrant: the batched calls use static work
 * arrays (one call at a time).
 */
#ifndef CIS_DNN2_H
#define CIS_DNN2_H

#ifdef __cplusplus
extern "C" {
#endif

#define CIS_DNN2_N0 $n0 /* width of the first hidden layer */
#define CIS_DNN2_BATCH $batch /* points per pass of the batched calls (any k is taken) */
#define CIS_DNN2_B_OUT $b_out /* bias of the output layer */

/* StabilityRegion.logit at o = (vd, id, iq). */
double cis_dnn2_logit(double vd, double id, double iq);
/* cis_dnn2_logit of k points (id[j], iq[j]) at one vd into out[j]. */
void cis_dnn2_logits(int k, double vd, const double *id, const double *iq, double *out);

/* RayNet (cisopt/projection/rays.py): c = vd w_vd + b0, a = (c + x0 w_id) + x1 w_iq, and
 * along a ray B = d0 w_id + d1 w_iq. */
void cis_dnn2_const(double vd, double c[CIS_DNN2_N0]);
void cis_dnn2_pre(const double c[CIS_DNN2_N0], double x0, double x1, double a[CIS_DNN2_N0]);
void cis_dnn2_dir(double d0, double d1, double B[CIS_DNN2_N0]);
/* The last hidden layer times the output weights (the logit less CIS_DNN2_B_OUT): at the
 * pre-activation a; at a + r B; at k points (c + x0[j] w_id) + x1[j] w_iq into out[j]. */
double cis_dnn2_at(const double a[CIS_DNN2_N0]);
double cis_dnn2_ray(const double a[CIS_DNN2_N0], const double B[CIS_DNN2_N0], double r);
void cis_dnn2_at_many(int k, const double c[CIS_DNN2_N0], const double *x0, const double *x1,
                      double *out);
/* cis_dnn2_at(a), and the gradient of the logit w.r.t. (id, iq) into g. */
double cis_dnn2_grad(const double a[CIS_DNN2_N0], double g[2]);
/* cis_dnn2_at(a), its gradient w.r.t. (id, iq) into g and its Hessian into H (h00, h01,
 * h11), as LeanDNN2.margin_grad_hess (qp.py). */
double cis_dnn2_hess(const double a[CIS_DNN2_N0], double g[2], double H[3]);

/* The network's tanh, in place on x[0 .. n-1] (max error $tanh_ulp ulp; see $net.c). */
void cis_dnn2_tanh(double *x, int n);

#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* CIS_DNN2_H */
"""

_DENSE_C = r"""/* $net.c - DNN2 as dense C loops (cisopt $version; do not edit).
 *
 * The network of the region with sha256
 * $sha:
 * 3 -> $widths -> 1, tanh hidden layers, the input standardization folded into the first
 * layer (StabilityRegion.folded_layers). Every weight is a static const double written with
 * Python's repr (it reads back exactly). The affine layers sum row by row in a fixed order,
 * z = ((b + h0 W[0]) + h1 W[1]) + ..., so a batched evaluation equals the one-point
 * evaluation bit for bit; the inner loops are contiguous and branch-free, and -O3
 * vectorizes them (AVX2 with -march=native) without reassociating a sum or contracting a
 * product (-ffp-contract=off): the results do not depend on the target's vector width.
 *
 * C99 + libm (fabs, copysign); no dynamic allocation. The batched calls use static work
 * arrays: not reentrant.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "$net.h"

#define CIS_NL $n_layers /* hidden-to-hidden affine layers */
#define CIS_NMAX $nmax /* widest hidden layer */
#define CIS_NLAST $nlast /* width of the last hidden layer */
#define CIS_BATCH CIS_DNN2_BATCH

/* ---- the weights */
/* The first layer by input (the rows of W0f.T: vd, id, iq) and its bias. */
$first_layer
$hidden_layers
/* The output layer's weights (its bias: CIS_DNN2_B_OUT). */
static const double cis_w_out[CIS_NLAST] = {
$w_out
};

/* The hidden-to-hidden layers: widths, W.T (in x out) for the values, W (out x in) for the
 * gradient, biases. */
static const int cis_nin[$nl_arr] = {$nin_list}, cis_nout[$nl_arr] = {$nout_list};
static const double *const cis_wt[$nl_arr] = {$wt_list};
static const double *const cis_wg[$nl_arr] = {$wg_list};
static const double *const cis_bl[$nl_arr] = {$bl_list};

/* ---- tanh
 * Branch-free, so that the loop vectorizes (selects are bit masks, the argument's range is
 * clamped with an integer compare). With y = |x|:
 *   y < 0.625: tanh y = y + y z P(z) / Q(z), z = y^2 (Cephes tanh, S. L. Moshier);
 *   else: 1 - 2 / (exp(2y) + 1), with exp(2y) = 2^n (Q(g^2) + g P(g^2)) / (Q(g^2) - g P(g^2)),
 *   2y = n ln 2 + g (Cephes exp: Cody-Waite reduction, its rational), i.e.
 *   tanh y = 1 - 2 (Q - gP) / ((2^n + 1) Q + (2^n - 1) gP); y clamped to 20 (tanh = 1 in
 *   doubles beyond 19.1); 2^n built from the bits of y log2(e) + 1.5 2^52.
 * One division per value. Max error $tanh_ulp ulp (the largest measured against a correctly
 * rounded tanh on 2e7 points over [-21, 21], [-4, 4], [-1, 1] and tiny arguments; libm's
 * tanh measures about 2 ulp there); odd exactly (tanh(-x) = -tanh(x)); tanh(+-0) = +-0;
 * NaN in, NaN out. */
#define CIS_TP0 -9.64399179425052238628E-1
#define CIS_TP1 -9.92877231001918586564E1
#define CIS_TP2 -1.61468768441708447952E3
#define CIS_TQ0 1.12811678491632931402E2
#define CIS_TQ1 2.23548839060100448583E3
#define CIS_TQ2 4.84406305325125486048E3
#define CIS_EP0 1.26177193074810590878E-4
#define CIS_EP1 3.02994407707441961300E-2
#define CIS_EP2 9.99999999999999999910E-1
#define CIS_EQ0 3.00198505138664455042E-6
#define CIS_EQ1 2.52448340349684104192E-3
#define CIS_EQ2 2.27265548208155028766E-1
#define CIS_EQ3 2.00000000000000000009E0
#define CIS_LN2_HI 6.93145751953125E-1
#define CIS_LN2_LO 1.42860682030941723212E-6
#define CIS_LOG2E 1.4426950408889634073599
#define CIS_SHIFT 6755399441055744.0 /* 1.5 * 2^52 */
#define CIS_BITS_SMALL INT64_C(0x3fe4000000000000) /* 0.625 */
#define CIS_BITS_CLAMP INT64_C(0x4034000000000000) /* 20.0 */
#define CIS_BITS_INF INT64_C(0x7ff0000000000000)
#define CIS_BITS_ONE UINT64_C(0x3ff0000000000000)

/* a where m is all ones, b where m is zero */
static double cis_sel(uint64_t m, double a, double b)
{
    uint64_t ua, ub;
    memcpy(&ua, &a, sizeof ua);
    memcpy(&ub, &b, sizeof ub);
    ua = (ua & m) | (ub & ~m);
    memcpy(&a, &ua, sizeof a);
    return a;
}

void cis_dnn2_tanh(double *x, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        double v = x[i], y, w, kk, nd, g, gg, px, q, s, z, ps, qs, r;
        int64_t ab; /* the bits of |x|: ordered as |x| (sign bit clear) */
        uint64_t kb, small, nan;
        y = fabs(v);
        memcpy(&ab, &y, sizeof ab);
        small = 0 - (uint64_t)(ab < CIS_BITS_SMALL);
        nan = 0 - (uint64_t)(ab > CIS_BITS_INF);
        ab = ab > CIS_BITS_CLAMP ? CIS_BITS_CLAMP : ab;
        memcpy(&y, &ab, sizeof y);
        w = 2.0 * y;
        kk = w * CIS_LOG2E + CIS_SHIFT; /* n = round(w log2 e) in the low bits */
        nd = kk - CIS_SHIFT;
        g = (w - nd * CIS_LN2_HI) - nd * CIS_LN2_LO;
        gg = g * g;
        px = g * ((CIS_EP0 * gg + CIS_EP1) * gg + CIS_EP2);
        q = ((CIS_EQ0 * gg + CIS_EQ1) * gg + CIS_EQ2) * gg + CIS_EQ3;
        memcpy(&kb, &kk, sizeof kb);
        kb = (kb << 52) + CIS_BITS_ONE; /* 2^n */
        memcpy(&s, &kb, sizeof s);
        z = y * y;
        ps = (CIS_TP0 * z + CIS_TP1) * z + CIS_TP2;
        qs = ((z + CIS_TQ0) * z + CIS_TQ1) * z + CIS_TQ2;
        r = cis_sel(small, y * z * ps, 2.0 * (q - px))
            / cis_sel(small, qs, (s + 1.0) * q + (s - 1.0) * px);
        x[i] = cis_sel(nan, v, copysign(cis_sel(small, y + r, 1.0 - r), v));
    }
}

/* ---- the loops
 * An affine layer sums row by row, z[c] = (((b[c] + v[0] M[0][c]) + v[1] M[1][c]) + ...),
 * four rows per pass over z (contiguous inner loops, vectorized); the batched form runs two
 * points through each pass (each of M's rows loaded once for both), in the same order. */
static void cis_vecmat(int nr, int nc, const double *restrict v, const double *restrict M,
                       const double *restrict b, double *restrict z)
{
    int r, c;
    for (c = 0; c < nc; ++c) z[c] = b[c];
    for (r = 0; r + 4 <= nr; r += 4) {
        const double *m0 = M + (size_t)r * (size_t)nc, *m1 = m0 + nc, *m2 = m1 + nc;
        const double *m3 = m2 + nc, v0 = v[r], v1 = v[r + 1], v2 = v[r + 2], v3 = v[r + 3];
        for (c = 0; c < nc; ++c)
            z[c] = (((z[c] + v0 * m0[c]) + v1 * m1[c]) + v2 * m2[c]) + v3 * m3[c];
    }
    for (; r < nr; ++r) {
        const double *m = M + (size_t)r * (size_t)nc, vr = v[r];
        for (c = 0; c < nc; ++c) z[c] = z[c] + vr * m[c];
    }
}

/* cis_vecmat of two points (va -> za, vb -> zb), bit for bit. */
static void cis_vecmat2(int nr, int nc, const double *restrict va, const double *restrict vb,
                        const double *restrict M, const double *restrict b,
                        double *restrict za, double *restrict zb)
{
    int r, c;
    for (c = 0; c < nc; ++c) za[c] = zb[c] = b[c];
    for (r = 0; r + 4 <= nr; r += 4) {
        const double *m0 = M + (size_t)r * (size_t)nc, *m1 = m0 + nc, *m2 = m1 + nc;
        const double *m3 = m2 + nc, a0 = va[r], a1 = va[r + 1], a2 = va[r + 2];
        const double a3 = va[r + 3], b0 = vb[r], b1 = vb[r + 1], b2 = vb[r + 2], b3 = vb[r + 3];
        for (c = 0; c < nc; ++c) {
            za[c] = (((za[c] + a0 * m0[c]) + a1 * m1[c]) + a2 * m2[c]) + a3 * m3[c];
            zb[c] = (((zb[c] + b0 * m0[c]) + b1 * m1[c]) + b2 * m2[c]) + b3 * m3[c];
        }
    }
    for (; r < nr; ++r) {
        const double *m = M + (size_t)r * (size_t)nc, ar = va[r], br = vb[r];
        for (c = 0; c < nc; ++c) {
            za[c] = za[c] + ar * m[c];
            zb[c] = zb[c] + br * m[c];
        }
    }
}

/* sum_i x[i] y[i] in a fixed order that vectorizes: 16 strided partial sums, then a tree. */
static double cis_dot(int n, const double *restrict x, const double *restrict y)
{
    double t[16], s;
    int i, c, n16 = n - n % 16;
    for (c = 0; c < 16; ++c) t[c] = 0.0;
    for (i = 0; i < n16; i += 16)
        for (c = 0; c < 16; ++c) t[c] = t[c] + x[i + c] * y[i + c];
    for (c = 0; c < 4; ++c) t[c] = (t[c] + t[c + 4]) + (t[c + 8] + t[c + 12]);
    s = (t[0] + t[1]) + (t[2] + t[3]);
    for (i = n16; i < n; ++i) s = s + x[i] * y[i];
    return s;
}

static const double cis_zeros[CIS_NMAX]; /* the gradient's layers have no bias */

/* The hidden layers from the first layer's pre-activation in h (overwritten; h and z hold
 * CIS_NMAX values), and the last layer times the output weights. */
static double cis_forward(double *h, double *z)
{
    int l;
    cis_dnn2_tanh(h, CIS_DNN2_N0);
    for (l = 0; l < CIS_NL; ++l) {
        double *t;
        cis_vecmat(cis_nin[l], cis_nout[l], h, cis_wt[l], cis_bl[l], z);
        cis_dnn2_tanh(z, cis_nout[l]);
        t = h;
        h = z;
        z = t;
    }
    return cis_dot(CIS_NLAST, h, cis_w_out);
}

/* Work arrays of the batched calls: CIS_BATCH rows of CIS_NMAX. */
static double cis_bh[CIS_BATCH * CIS_NMAX], cis_bz[CIS_BATCH * CIS_NMAX];

/* cis_forward of the k <= CIS_BATCH rows of cis_bh (bit for bit), into out. */
static void cis_forward_many(int k, double *out)
{
    double *h = cis_bh, *z = cis_bz, *t;
    int l, j;
    if (CIS_DNN2_N0 == CIS_NMAX) /* the rows are contiguous: one call */
        cis_dnn2_tanh(h, k * CIS_NMAX);
    else
        for (j = 0; j < k; ++j) cis_dnn2_tanh(h + j * CIS_NMAX, CIS_DNN2_N0);
    for (l = 0; l < CIS_NL; ++l) {
        const int ni = cis_nin[l], no = cis_nout[l];
        for (j = 0; j + 2 <= k; j += 2)
            cis_vecmat2(ni, no, h + j * CIS_NMAX, h + (j + 1) * CIS_NMAX, cis_wt[l], cis_bl[l],
                        z + j * CIS_NMAX, z + (j + 1) * CIS_NMAX);
        if (j < k) cis_vecmat(ni, no, h + j * CIS_NMAX, cis_wt[l], cis_bl[l], z + j * CIS_NMAX);
        if (no == CIS_NMAX)
            cis_dnn2_tanh(z, k * CIS_NMAX);
        else
            for (j = 0; j < k; ++j) cis_dnn2_tanh(z + j * CIS_NMAX, no);
        t = h;
        h = z;
        z = t;
    }
    for (j = 0; j < k; ++j) out[j] = cis_dot(CIS_NLAST, h + j * CIS_NMAX, cis_w_out);
}

/* ---- the API (see $net.h) */
double cis_dnn2_logit(double vd, double id, double iq)
{
    double h[CIS_NMAX], z[CIS_NMAX];
    int i;
    for (i = 0; i < CIS_DNN2_N0; ++i)
        h[i] = ((vd * cis_w_vd[i] + id * cis_w_id[i]) + iq * cis_w_iq[i]) + cis_b0[i];
    return cis_forward(h, z) + CIS_DNN2_B_OUT;
}

void cis_dnn2_logits(int k, double vd, const double *id, const double *iq, double *out)
{
    int i, j, m;
    for (; k > 0; k -= m, id += m, iq += m, out += m) {
        m = k < CIS_BATCH ? k : CIS_BATCH;
        for (j = 0; j < m; ++j) {
            double *h = cis_bh + j * CIS_NMAX;
            for (i = 0; i < CIS_DNN2_N0; ++i)
                h[i] = ((vd * cis_w_vd[i] + id[j] * cis_w_id[i]) + iq[j] * cis_w_iq[i])
                       + cis_b0[i];
        }
        cis_forward_many(m, out);
        for (j = 0; j < m; ++j) out[j] = out[j] + CIS_DNN2_B_OUT;
    }
}

void cis_dnn2_const(double vd, double c[CIS_DNN2_N0])
{
    int i;
    for (i = 0; i < CIS_DNN2_N0; ++i) c[i] = vd * cis_w_vd[i] + cis_b0[i];
}

void cis_dnn2_pre(const double c[CIS_DNN2_N0], double x0, double x1, double a[CIS_DNN2_N0])
{
    int i;
    for (i = 0; i < CIS_DNN2_N0; ++i) a[i] = (c[i] + x0 * cis_w_id[i]) + x1 * cis_w_iq[i];
}

void cis_dnn2_dir(double d0, double d1, double B[CIS_DNN2_N0])
{
    int i;
    for (i = 0; i < CIS_DNN2_N0; ++i) B[i] = d0 * cis_w_id[i] + d1 * cis_w_iq[i];
}

double cis_dnn2_at(const double a[CIS_DNN2_N0])
{
    double h[CIS_NMAX], z[CIS_NMAX];
    memcpy(h, a, sizeof(double) * CIS_DNN2_N0);
    return cis_forward(h, z);
}

double cis_dnn2_ray(const double a[CIS_DNN2_N0], const double B[CIS_DNN2_N0], double r)
{
    double h[CIS_NMAX], z[CIS_NMAX];
    int i;
    for (i = 0; i < CIS_DNN2_N0; ++i) h[i] = a[i] + r * B[i];
    return cis_forward(h, z);
}

void cis_dnn2_at_many(int k, const double c[CIS_DNN2_N0], const double *x0, const double *x1,
                      double *out)
{
    int i, j, m;
    for (; k > 0; k -= m, x0 += m, x1 += m, out += m) {
        m = k < CIS_BATCH ? k : CIS_BATCH;
        for (j = 0; j < m; ++j) {
            double *h = cis_bh + j * CIS_NMAX;
            for (i = 0; i < CIS_DNN2_N0; ++i)
                h[i] = (c[i] + x0[j] * cis_w_id[i]) + x1[j] * cis_w_iq[i];
        }
        cis_forward_many(m, out);
    }
}

double cis_dnn2_grad(const double a[CIS_DNN2_N0], double g[2])
{
    double hs[CIS_NL + 1][CIS_NMAX], gb[CIS_NMAX], gz[CIS_NMAX], val;
    int l, c;
    memcpy(hs[0], a, sizeof(double) * CIS_DNN2_N0);
    cis_dnn2_tanh(hs[0], CIS_DNN2_N0);
    for (l = 0; l < CIS_NL; ++l) {
        cis_vecmat(cis_nin[l], cis_nout[l], hs[l], cis_wt[l], cis_bl[l], hs[l + 1]);
        cis_dnn2_tanh(hs[l + 1], cis_nout[l]);
    }
    val = cis_dot(CIS_NLAST, hs[CIS_NL], cis_w_out);
    /* RayNet.grad: g = w_out (1 - h^2), then g = (W.T g) (1 - h^2) layer by layer */
    for (c = 0; c < CIS_NLAST; ++c) gb[c] = cis_w_out[c] * (1.0 - hs[CIS_NL][c] * hs[CIS_NL][c]);
    for (l = CIS_NL - 1; l >= 0; --l) {
        const int ni = cis_nin[l];
        cis_vecmat(cis_nout[l], ni, gb, cis_wg[l], cis_zeros, gz);
        for (c = 0; c < ni; ++c) gb[c] = gz[c] * (1.0 - hs[l][c] * hs[l][c]);
    }
    g[0] = cis_dot(CIS_DNN2_N0, gb, cis_w_id);
    g[1] = cis_dot(CIS_DNN2_N0, gb, cis_w_iq);
    return val;
}

/* LeanDNN2.margin_grad_hess: forward with the Jacobians J_l = dz_l / d(id, iq) (the first
 * layer's: (w_id, w_iq)), the adjoints backward, and the Hessian of the tanh network
 * sum_l J_l^T diag(adj_l tanh''(z_l)) J_l, tanh'' = -2 tanh (1 - tanh^2). */
double cis_dnn2_hess(const double a[CIS_DNN2_N0], double g[2], double H[3])
{
    double hs[CIS_NL + 1][CIS_NMAX], ds[CIS_NL + 1][CIS_NMAX];
    double jx[CIS_NL + 1][CIS_NMAX], jy[CIS_NL + 1][CIS_NMAX];
    double vx[CIS_NMAX], vy[CIS_NMAX], az[CIS_NMAX], adj[CIS_NMAX], val, k;
    double h00 = 0.0, h01 = 0.0, h11 = 0.0;
    int l, c, n;
    memcpy(hs[0], a, sizeof(double) * CIS_DNN2_N0);
    cis_dnn2_tanh(hs[0], CIS_DNN2_N0);
    for (c = 0; c < CIS_DNN2_N0; ++c) {
        ds[0][c] = 1.0 - hs[0][c] * hs[0][c];
        jx[0][c] = cis_w_id[c];
        jy[0][c] = cis_w_iq[c];
    }
    for (l = 0; l < CIS_NL; ++l) {
        const int ni = cis_nin[l], no = cis_nout[l];
        for (c = 0; c < ni; ++c) {
            vx[c] = ds[l][c] * jx[l][c];
            vy[c] = ds[l][c] * jy[l][c];
        }
        cis_vecmat(ni, no, vx, cis_wt[l], cis_zeros, jx[l + 1]);
        cis_vecmat(ni, no, vy, cis_wt[l], cis_zeros, jy[l + 1]);
        cis_vecmat(ni, no, hs[l], cis_wt[l], cis_bl[l], hs[l + 1]);
        cis_dnn2_tanh(hs[l + 1], no);
        for (c = 0; c < no; ++c) ds[l + 1][c] = 1.0 - hs[l + 1][c] * hs[l + 1][c];
    }
    val = cis_dot(CIS_NLAST, hs[CIS_NL], cis_w_out);
    for (c = 0; c < CIS_NLAST; ++c) {
        az[c] = cis_w_out[c] * ds[CIS_NL][c];
        k = (-2.0 * cis_w_out[c]) * hs[CIS_NL][c] * ds[CIS_NL][c];
        h00 += k * jx[CIS_NL][c] * jx[CIS_NL][c];
        h01 += k * jx[CIS_NL][c] * jy[CIS_NL][c];
        h11 += k * jy[CIS_NL][c] * jy[CIS_NL][c];
    }
    for (l = CIS_NL - 1; l >= 0; --l) {
        n = cis_nin[l];
        cis_vecmat(cis_nout[l], n, az, cis_wg[l], cis_zeros, adj);
        for (c = 0; c < n; ++c) {
            k = -2.0 * adj[c] * hs[l][c] * ds[l][c];
            h00 += k * jx[l][c] * jx[l][c];
            h01 += k * jx[l][c] * jy[l][c];
            h11 += k * jy[l][c] * jy[l][c];
            az[c] = adj[c] * ds[l][c];
        }
    }
    g[0] = cis_dot(CIS_DNN2_N0, az, cis_w_id);
    g[1] = cis_dot(CIS_DNN2_N0, az, cis_w_iq);
    H[0] = h00;
    H[1] = h01;
    H[2] = h11;
    return val;
}
"""


def _c_array(values: np.ndarray, indent: str = "    ", per_line: int = 4) -> str:
    """Doubles as the body of a C initializer, ``per_line`` a line, exact (``repr``)."""
    v = [_c(x) for x in np.asarray(values, dtype=float).ravel().tolist()]
    return ",\n".join(indent + ", ".join(v[k:k + per_line]) for k in range(0, len(v), per_line))


def _c_matrix(name: str, m: np.ndarray) -> str:
    """``static const double name[rows][cols]``, row by row."""
    rows = ",\n".join("    {\n" + _c_array(r, "        ") + "\n    }" for r in np.asarray(m))
    return f"static const double {name}[{m.shape[0]}][{m.shape[1]}] = {{\n{rows}\n}};"


def _dense_network(region: Any, p: Any) -> dict[str, Any]:
    """The substitutions of the dense network's C (:data:`_DENSE_C`, :data:`_DENSE_H`)."""
    (W0T, b0), *rest = region.folded_layers()
    hidden, (WoT, bo) = rest[:-1], rest[-1]
    widths = [int(W0T.shape[1])] + [int(WT.shape[1]) for WT, _ in hidden]
    first = "\n".join(
        f"static const double {name}[CIS_DNN2_N0] = {{\n{_c_array(v)}\n}};"
        for name, v in (("cis_w_vd", W0T[0]), ("cis_w_id", W0T[1]), ("cis_w_iq", W0T[2]),
                        ("cis_b0", b0)))
    layers = []
    for k, (WT, b) in enumerate(hidden, start=1):
        layers += [f"/* Hidden layer {k}: W.T ({WT.shape[0]} x {WT.shape[1]}), W, bias. */",
                   _c_matrix(f"cis_wt{k}", WT), _c_matrix(f"cis_w{k}", WT.T),
                   f"static const double cis_b{k}[{b.size}] = {{\n{_c_array(b)}\n}};"]
    n = len(hidden)
    ks = range(1, n + 1)

    def lst(fmt: str, empty: str) -> str:
        return ", ".join(fmt.format(k=k) for k in ks) if n else empty

    subs = {
        "widths": " -> ".join(map(str, widths)), "n0": str(widths[0]), "batch": str(_BATCH),
        "b_out": _c(bo[0]), "tanh_ulp": str(TANH_MAX_ULP), "n_layers": str(n),
        "nmax": str(max(widths)), "nlast": str(widths[-1]), "first_layer": first,
        "hidden_layers": "\n".join(layers), "w_out": _c_array(WoT[:, 0]),
        "nl_arr": str(max(n, 1)),
        "nin_list": ", ".join(str(int(WT.shape[0])) for WT, _ in hidden) if n else "0",
        "nout_list": ", ".join(str(int(WT.shape[1])) for WT, _ in hidden) if n else "0",
        "wt_list": lst("&cis_wt{k}[0][0]", "0"), "wg_list": lst("&cis_w{k}[0][0]", "0"),
        "bl_list": lst("cis_b{k}", "0"),
    }
    return {"subs": subs, "widths": widths}
