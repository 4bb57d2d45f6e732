r"""A deployable C safety filter: the ``bisection`` projector exported to C99.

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

**Design.** The network is CasADi-generated C (``cis_dnn2.c``, issue 16):
one function for the logit at ``o = (vd, id, iq)`` and one for the logit and
its gradient (:func:`casadi.gradient`). By default the graph is built as an
MX expression from :attr:`~cisopt.region.StabilityRegion.weights` - the same
arithmetic as :meth:`~cisopt.region.StabilityRegion.to_casadi`, checked
against it at export - so the weights stay constant arrays and the
generated file stays small (about 130 kB, compiled in under a second);
``network="sx"`` generates from :meth:`to_casadi` itself, which inlines
every weight as a scalar operation (about 0.9 MB of C, several seconds to
compile). The hand-written ``cis_filter.c`` calls the generated functions
with statically sized work arrays (``sz_arg``, ``sz_res``, ``sz_iw``,
``sz_w`` written as ``#define``\ s), so the filter is not reentrant: one call
at a time. Every constant (limits, tau, margins, tolerances, domain, fan,
lattice) is embedded with full precision (``repr`` of the float), and the
comparisons keep Python's order and semantics (``min``/``max`` of Python,
``numpy.argmax``'s first maximum). The network is evaluated at the point
``(vd, id, iq)`` rather than in the folded ``a + r B`` form of
:class:`~cisopt.projection.rays.RayNet`, so results agree with Python to
round-off (``1e-9`` A in the tests), not bit for bit. The lattice search
sorts the in-bounds lattice points by distance (ties by index, as
``numpy.argmin``) and stops at the first admissible one: the same point as
Python's filter-then-argmin with far fewer network evaluations.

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
from cisopt.projection.bisection import BisectionProjector
from cisopt.projection.rays import FEAS_TOL, KAPPA

__all__ = ["CFLAGS", "NATIVE_FLAGS", "CExport", "NETWORK_FORMS", "compile_c", "export_c",
           "find_c_compiler", "run_c", "time_c"]

#: Compiler flags of :func:`compile_c` and the written Makefile. ``-ffp-contract=off``
#: keeps ``a * b + c`` two roundings (as in Python) where the target has FMA.
CFLAGS = ("-O3", "-std=c99", "-ffp-contract=off")
#: Added by :func:`compile_c` with ``native=True`` (the default, for a harness run on the
#: machine that builds it): vectorizes the network's matrix products (about 1.6 × faster
#: here) without changing a bit of the results (no reassociation, no FMA contraction).
NATIVE_FLAGS = ("-march=native",)
#: How the network's C is generated: ``"mx"`` (constant weight arrays) or ``"sx"``
#: (:meth:`~cisopt.region.StabilityRegion.to_casadi` expanded to scalar operations).
NETWORK_FORMS = ("mx", "sx")
#: The settings the C filter implements: ``make_projector("bisection")``'s.
EXPORTABLE_SETTINGS: dict[str, Any] = {
    "search": "illinois", "refine": 2, "fan_rounds": 2, "n_directions": 16, "eps_r": 5e-3,
    "max_iter": 30, "update_anchors": False,
}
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
        network: The CasADi-generated network, ``(cis_dnn2.c, cis_dnn2.h)``.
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
def _check_exportable(projector: object) -> None:
    """Refuse anything but a default-mode :class:`BisectionProjector`, naming the setting."""
    if type(projector) is not BisectionProjector:
        raise InvalidParameterError(
            "export_c exports the 'bisection' projector (BisectionProjector, as "
            f"make_projector('bisection') builds it); got {type(projector).__name__}")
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
    if projector.guarantee is not Guarantee.STABILITY:
        raise InvalidParameterError(f"export_c needs guarantee STABILITY; got "
                                    f"{projector.guarantee}")
    region = projector.region
    if region.activation != "tanh":
        raise InvalidParameterError(f"export_c needs tanh hidden layers; got activation="
                                    f"{region.activation!r}")
    if projector._fan.shape != (projector.n_directions, 2):
        raise InvalidParameterError(f"the projector's fan has shape {projector._fan.shape}; "
                                    f"expected ({projector.n_directions}, 2)")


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


def export_c(projector: Projector, out_dir: str | Path, *, network: str = "mx") -> CExport:
    """Write the C safety filter of ``projector`` into ``out_dir`` (created if missing).

    ``projector`` must be the ``bisection`` projector in its default mode
    (``make_projector("bisection")``, any region, limits, tau and seed):
    other settings raise :class:`~cisopt.errors.InvalidParameterError` naming
    the setting. Writes ``cis_filter.h``, ``cis_filter.c``, the CasADi-generated
    ``cis_dnn2.c``/``cis_dnn2.h``, ``harness.c``, ``Makefile``, ``README.md``
    and ``manifest.json``.

    Args:
        projector: The projector to export.
        out_dir: Output directory.
        network: How CasADi generates the network (:data:`NETWORK_FORMS`).

    Returns:
        The written paths.
    """
    _check_exportable(projector)
    if network not in NETWORK_FORMS:
        raise InvalidParameterError(f"network must be one of {NETWORK_FORMS}; got "
                                    f"{network!r}{did_you_mean(str(network), NETWORK_FORMS)}")
    import casadi as ca

    import cisopt

    p: BisectionProjector = projector  # type: ignore[assignment]
    region, lim = p.region, p.limits
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f_logit, f_grad = _network_functions(region, network)
    cg = ca.CodeGenerator(f"{_NET}.c", {"with_header": True, "casadi_real": "double",
                                          "casadi_int": "long long"})
    cg.add(f_logit)
    cg.add(f_grad)
    cg.generate(str(out) + "/")
    sizes = {k: max(1, int(getattr(f_logit, f"sz_{k}")()), int(getattr(f_grad, f"sz_{k}")()))
             for k in ("arg", "res", "iw", "w")}
    sha = region.sha256
    dom = np.asarray(region.domain, dtype=float)
    lattice = np.asarray(p._fallback_lattice, dtype=float)
    settings = {name: getattr(p, name) for name in EXPORTABLE_SETTINGS} | {
        "seed": p.seed, "anchors": p.anchors.tolist(), "fallback": None}
    n_lat, m_it = lattice.shape[0], p.max_iter
    max_logit = (1 + 1 + 1 + m_it + p.refine * (1 + m_it)
                 + p.fan_rounds * (p.n_directions + m_it) + 1 + n_lat)
    subs = {
        "sha": sha, "tau": _c(p.tau), "logit_tau": _c(p.logit_tau),
        "version": cisopt.__version__, "casadi": ca.__version__, "network": network,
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
        "sz_arg": str(sizes["arg"]), "sz_res": str(sizes["res"]), "sz_iw": str(sizes["iw"]),
        "sz_w": str(sizes["w"]), "fan": _c_points(p._fan), "anchors": _c_points(p.anchors),
        "lattice": _c_points(lattice), "net": _NET, "max_logit": str(max_logit),
        "max_grad": str(p.refine), "cflags": " ".join(CFLAGS),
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
    from cisopt.manifest import build_manifest, json_default

    manifest = build_manifest(kind="c-filter", seed=p.seed, config={
        "method": p.name, "settings": settings, "tau": p.tau, "logit_tau": p.logit_tau,
        "region_sha256": sha, "domain": region.domain, "limits": asdict(lim),
        "current_margin": p.current_margin, "logit_margin": p.logit_margin,
        "exact_tol": EXACT_TOL, "check_tol": CHECK_TOL, "feas_tol": FEAS_TOL, "kappa": KAPPA,
        "network": network, "casadi_work": sizes, "cflags": list(CFLAGS),
        "max_network_evaluations": {"logit": max_logit, "gradient": p.refine},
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
 * as cisopt's Python projector make_projector("bisection").project() does for
 * one action (to round-off of the network evaluation).
 *
 * region sha256:  $sha
 * tau:            $tau  (logit tau $logit_tau)
 * projector:      bisection; $settings
 * limits:         $limits
 * network:        CasADi $casadi code generation ($network form), $net.c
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
#define CIS_FILTER_FALLBACK $st_fallback    /* search failed: nearest admissible lattice point */
#define CIS_FILTER_INFEASIBLE $st_infeasible  /* nothing admissible: zero power */
#define CIS_FILTER_BAD_INPUT (-1)  /* non-finite P, Q or vd, vd <= 0, or soc outside its limits */

#define CIS_FILTER_REGION_SHA256 "$sha"

/* Project the tentative action (P, Q) at the measured vd (V) and state of
 * charge soc (NAN: no SOC limit). Writes the executed action to out[0] (P, W)
 * and out[1] (Q, var) and returns a CIS_FILTER_* status; zero power on
 * CIS_FILTER_INFEASIBLE and CIS_FILTER_BAD_INPUT. */
int cis_filter_project(double P, double Q, double vd, double soc, double out[2]);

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

/* ---- work arrays of the CasADi functions (sz_arg, sz_res, sz_iw, sz_w) */
#define CIS_SZ_ARG $sz_arg
#define CIS_SZ_RES $sz_res
#define CIS_SZ_IW $sz_iw
#define CIS_SZ_W $sz_w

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

static const casadi_real *cis_arg[CIS_SZ_ARG];
static casadi_real *cis_res[CIS_SZ_RES];
static casadi_int cis_iw[CIS_SZ_IW];
static casadi_real cis_w[CIS_SZ_W];

/* Python's min and max (the first argument unless the second is strictly beyond it). */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* ---- the network */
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

/* StabilityRegion.margin: logit - logit tau in the domain, -inf outside. */
static double cis_region_margin(double vd, double x0, double x1)
{
    if (!(CIS_DOM_VD_LO <= vd && vd <= CIS_DOM_VD_HI && CIS_DOM_ID_LO <= x0
          && x0 <= CIS_DOM_ID_HI && CIS_DOM_IQ_LO <= x1 && x1 <= CIS_DOM_IQ_HI))
        return -INFINITY;
    return cis_logit(vd, x0, x1) - CIS_LOGIT_TAU;
}

/* RayNet's margin: logit - (logit tau + LOGIT_MARGIN), no domain test. */
static double cis_ray_margin(double vd, double x0, double x1)
{
    return cis_logit(vd, x0, x1) - CIS_RAY_OFFSET;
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

/* ---- rays (rays.py) */
typedef struct {
    double vd, u0, u1, d0, d1, t_in, t_out;
} cis_ray;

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

/* The score along a ray: the margin inside the bounds interval, outside_score else. */
static double cis_score(const cis_ray *ray, double t)
{
    if (ray->t_in <= t && t <= ray->t_out)
        return cis_ray_margin(ray->vd, ray->u0 + t * ray->d0, ray->u1 + t * ray->d1);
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
    return hi;
}

/* BisectionProjector._rays_one: the nearest bounds point, the anchor ray, refine gradient
 * rays, the fan.
 * Returns whether it succeeded (0: no admissible anchor, vd outside the domain). */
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
    inside_u = box[0] <= u0 && u0 <= box[1] && box[2] <= u1 && u1 <= box[3]
               && u0 * u0 + u1 * u1 <= R * R;
    if (inside_u) {
        mu = cis_ray_margin(vd, u0, u1);
        if (mu >= CIS_FEAS_TOL) return 1;
    } else {
        /* 0. the nearest point of the bounds: if admissible, the nearest admissible point */
        double q0, q1;
        if (!cis_nearest_in_bounds(u0, u1, box, R, &q0, &q1)) return 0;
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
        if (mp >= CIS_FEAS_TOL) {
            best = dist;
            ref0 = p0;
            ref1 = p1;
            m_ref = mp;
            has_ref = 1;
        }
    }
    if (!has_ref) return 0;
    if (best == 0.0) return 0; /* Python divides by zero here: the point falls back */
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
        gn = sqrt(g0 * g0 + g1 * g1);
        if (!(gn > 0.0)) break;
        d0 = g0 / gn;
        d1 = g1 / gn;
    }
    /* 3. the fan: any direction admissible just inside the present radius? */
    for (k = 0; k < (CIS_N_DIRECTIONS ? CIS_FAN_ROUNDS : 0); ++k) {
        double rho = r - 2.0 * eps, sc_best = -INFINITY;
        int j, k_best = 0;
        if (rho <= eps) break;
        for (j = 0; j < CIS_N_DIRECTIONS; ++j) { /* _fan_pick: numpy's argmax, first maximum */
            double p0 = u0 + rho * cis_fan[j][0], p1 = u1 + rho * cis_fan[j][1], sc = -INFINITY;
            if (box[0] <= p0 && p0 <= box[1] && box[2] <= p1 && p1 <= box[3]
                && p0 * p0 + p1 * p1 <= R * R)
                sc = cis_ray_margin(vd, p0, p1);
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
 * numpy.argmin): in-bounds points by distance, the first with the target margin. */
static int cis_fallback(const cis_bounds *b, double u0, double u1, double x[2])
{
    static cis_cand cand[CIS_N_LATTICE];
    int n = 0, j;
    for (j = 0; j < CIS_N_LATTICE; ++j) {
        double p0 = cis_lattice[j][0], p1 = cis_lattice[j][1];
        if (cis_contains(b, p0, p1, CIS_CHECK_TOL)) {
            cand[n].dist = hypot(p0 - u0, p1 - u1);
            cand[n].k = j;
            ++n;
        }
    }
    qsort(cand, (size_t)n, sizeof cand[0], cis_cand_cmp);
    for (j = 0; j < n; ++j) {
        double p0 = cis_lattice[cand[j].k][0], p1 = cis_lattice[cand[j].k][1];
        if (cis_region_margin(b->vd, p0, p1) - CIS_LOGIT_MARGIN >= 0.0) {
            x[0] = p0;
            x[1] = p1;
            return CIS_FILTER_FALLBACK;
        }
    }
    x[0] = 0.0;
    x[1] = 0.0;
    return CIS_FILTER_INFEASIBLE;
}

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
    box[0] = py_max(b.id_lo, CIS_DOM_ID_LO);
    box[1] = py_min(b.id_hi, CIS_DOM_ID_HI);
    box[2] = py_max(-b.iq_max, CIS_DOM_IQ_LO);
    box[3] = py_min(b.iq_max, CIS_DOM_IQ_HI);
    ok = cis_rays_one(u0, u1, vd, box, b.i_max, x);
    ok = ok && isfinite(x[0]) && isfinite(x[1]);
    /* 3. the hard guarantee: the final check, then the fallback lattice */
    if (ok && cis_contains(&b, x[0], x[1], CIS_CHECK_TOL)
        && cis_region_margin(vd, x[0], x[1]) - CIS_LOGIT_MARGIN >= 0.0) {
        out[0] = x[0] * vd;
        out[1] = x[1] * vd;
        return CIS_FILTER_PROJECTED;
    }
    st = cis_fallback(&b, u0, u1, x);
    out[0] = x[0] * vd;
    out[1] = x[1] * vd;
    return st;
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

Generated by cisopt $version from the `bisection` projector
(`make_projector("bisection")`) and the stability region with sha256
`$sha` (tau = $tau). Settings: $settings.

## What it guarantees

`int cis_filter_project(double P, double Q, double vd, double soc, double out[2])`
does for one action what cisopt's Python `projector.project([(P, Q)], vd, soc)`
does (the results agree to round-off of the network evaluation):

- `CIS_FILTER_UNCHANGED` (0): `out = (P, Q)` exactly; the action lies in A_op
  (to 1e-9 A) and DNN2 logit >= logit tau in the region's domain.
- `CIS_FILTER_PROJECTED` (1): the ray search's answer, checked: inside A_op
  shrunk by $current_margin A (to $check_tol A) and logit >= logit tau + $logit_margin.
- `CIS_FILTER_FALLBACK` (2): the search failed that check; the nearest point of
  the fixed polar lattice that passes it.
- `CIS_FILTER_INFEASIBLE` (3): zero power; vd outside [$v_min, $v_max] V, or
  nothing admissible found.
- `CIS_FILTER_BAD_INPUT` (-1): zero power; non-finite P, Q or vd, vd <= 0, or
  soc outside [$soc_min, $soc_max].

A_op: |P| <= $p_max W, |Q| <= $q_max var, sqrt(P^2 + Q^2) / vd <= $i_max A,
and with a SOC (`soc` not NAN) the charge and discharge power the SOC allows
over dt = $dt s. The stability statement is the learned one (DNN2 >= tau),
not an eigenvalue certificate.

Every call is bounded: at most $max_logit network (logit) evaluations and
$max_grad gradient evaluations, no dynamic allocation (C99 + libm; `qsort` from
the C library), no recursion. The network's work arrays are static: the filter
is **not reentrant** (one call at a time; guard it in a multi-threaded host).

## Build

    make              # the harness, with CFLAGS = $cflags
    make libcis_filter.a

or link `cis_filter.c` and `$net.c` (CasADi-generated network) into your
firmware and include `cis_filter.h`. Keep `-ffp-contract=off` (and no
`-ffast-math`) for results that match cisopt to round-off.

## Harness

    ./cis_harness < actions.txt        # lines "P Q vd" or "P Q vd soc" -> "P_out Q_out status"
    ./cis_harness --bench 100 < actions.txt   # mean ns per action

`manifest.json` records the provenance (cisopt and CasADi versions, region
hash, limits, settings).
"""
