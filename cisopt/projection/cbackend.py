"""The compiled backend of the bisection projector: its C export as a cached shared library.

``BisectionProjector(backend="c")`` (or ``make_projector("bisection",
backend="c")``) answers its search hook with the C filter that
:func:`~cisopt.projection.export_c.export_c` writes, compiled once as a shared
library and loaded with :mod:`ctypes`; the base class's validation, final
check and fallback still run around it, so the results are the numpy
backend's (to round-off of the network evaluation, about 1e-14 A).

**Cache.** One library per :func:`cache_key`: the region's content hash, tau,
the limits, the projector's exported settings (seed, fan, anchors, margins),
the cisopt version, the C text templates, the compiler and flags and the CPU
(``-march=native``). It lives in ``<root>/c-filter/<key>/`` with the root
:func:`cache_root` (``$CISOPT_CACHE``, else ``$XDG_CACHE_HOME/cisopt``, else
``~/.cache/cisopt``). An entry is built in a temporary folder beside it and
renamed into place (atomic: parallel workers never see half an entry; a
worker that loses the race uses the winner's); ``build.json`` records the
key, the library's file name and its sha256, checked at every load, so a
corrupted or incomplete entry is rebuilt. Each build gets a fresh library file
name, since the dynamic loader keeps a library once loaded under its name.

The library is loaded with :class:`ctypes.PyDLL` (the GIL is held during a
call): the C filter's work arrays are static, so one call at a time.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import uuid
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import CisoptError, InvalidOperatingPointError, InvalidParameterError
from cisopt.projection.base import Status

__all__ = ["BACKENDS", "CBackend", "CFilterLibrary", "build_count", "cache_key", "cache_root",
           "load_library"]

#: Backends of a projector's search (``bisection``, ``qp``): numpy, the compiled C filter,
#: or C where a compiler is found and the settings are exportable.
BACKENDS = ("numpy", "c", "auto")

_LIB_STEM = "libcis_filter"
_BUILD_JSON = "build.json"
_BUILDS = 0  # libraries compiled by this process (see build_count)
_LOADED: dict[str, CFilterLibrary] = {}  # by key: one library per key and process
_STATUS = {int(s): s for s in Status}
_D = ctypes.c_double
_PD = ctypes.POINTER(ctypes.c_double)
_PI = ctypes.POINTER(ctypes.c_int)
_PL = ctypes.POINTER(ctypes.c_long)


def build_count() -> int:
    """How many libraries this process has compiled (the cache's reuse is visible here)."""
    return _BUILDS


def cache_root() -> Path:
    """``$CISOPT_CACHE``, else ``$XDG_CACHE_HOME/cisopt``, else ``~/.cache/cisopt``."""
    env = os.environ.get("CISOPT_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "cisopt"


def _cpu_id() -> str:
    """What ``-march=native`` depends on: the machine and its CPU's model and flags."""
    text = platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags", "Features", "CPU part")):
                text += "\n" + line
                if line.startswith(("flags", "Features")):
                    break
    except OSError:
        text += "\n" + platform.processor()
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _key_doc(projector: Any, compiler: str) -> dict[str, Any]:
    """Everything the compiled library depends on (:func:`cache_key` hashes it)."""
    import importlib

    import cisopt

    ex = importlib.import_module("cisopt.projection.export_c")  # the module, not the function
    qp = importlib.import_module("cisopt.projection.export_qp")

    templates = hashlib.sha256("\0".join(
        (ex._HEADER, ex._SOURCE, ex._GLUE_DENSE, ex._DENSE_C, ex._DENSE_H, ex._BISECTION_HOOK,
         qp.QP_SOURCE, qp.QP_API)).encode()).hexdigest()
    return {
        "region_sha256": projector.region.sha256,
        "limits": {k: repr(v) for k, v in asdict(projector.limits).items()},
        "settings": ex.export_settings(projector),
        "cisopt": cisopt.__version__, "templates": templates, "network": "dense",
        "compiler": compiler, "cflags": [*ex.CFLAGS, *ex.NATIVE_FLAGS, "-shared", "-fPIC"],
        "cpu": _cpu_id(),
    }


def cache_key(projector: Any, compiler: str) -> str:
    """The cache key of ``projector``'s library built by ``compiler`` (hex, 32 digits)."""
    doc = json.dumps(_key_doc(projector, compiler), sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:32]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _valid_entry(entry: Path, key: str) -> Path | None:
    """The library of a complete, intact cache entry for ``key``, else None."""
    try:
        info = json.loads((entry / _BUILD_JSON).read_text())
        lib = entry / info["library"]
        if info["key"] != key or _sha256(lib) != info["sha256"]:
            return None
        return lib
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _build(projector: Any, compiler: str, key: str, root: Path) -> Path:
    """Export, compile and publish the entry of ``key`` (atomically); returns its folder."""
    global _BUILDS
    from cisopt.projection.export_c import CFLAGS, NATIVE_FLAGS, export_c

    entry = root / key
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
    except OSError as exc:
        raise CisoptError(f"cannot write the C backend's cache folder {root} ({exc}); set "
                          "CISOPT_CACHE to a writable folder") from exc
    try:
        export_c(projector, tmp)
        lib_name = f"{_LIB_STEM}-{uuid.uuid4().hex[:12]}.so"
        cmd = [compiler, *CFLAGS, *NATIVE_FLAGS, "-shared", "-fPIC", "-o", lib_name,
               "cis_filter.c", "cis_dnn2.c", "-lm"]
        try:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
        except OSError as exc:
            raise CisoptError(f"could not run the C compiler {compiler!r}: {exc}") from exc
        if proc.returncode != 0 or not (tmp / lib_name).is_file():
            raise CisoptError(f"building the C backend failed ({' '.join(cmd)}, exit "
                              f"{proc.returncode}):\n{proc.stderr.strip()}")
        _BUILDS += 1
        info = {"key": key, "library": lib_name, "sha256": _sha256(tmp / lib_name),
                "command": cmd, "depends_on": _key_doc(projector, compiler)}
        (tmp / _BUILD_JSON).write_text(json.dumps(info, indent=2) + "\n")
        if entry.exists() and _valid_entry(entry, key) is None:
            # a corrupted or incomplete entry: move it aside, then remove it
            stale = root / f".{key}-stale-{uuid.uuid4().hex[:8]}"
            try:
                entry.rename(stale)
                shutil.rmtree(stale, ignore_errors=True)
            except OSError:
                pass  # another worker moved it first
        try:
            tmp.rename(entry)
        except OSError:
            # another worker published the entry first: use its (ours is removed below)
            if _valid_entry(entry, key) is None:
                raise CisoptError(f"could not publish the C backend's cache entry {entry}") \
                    from None
            return entry
        tmp = None
        return entry
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def load_library(projector: Any, compiler: str) -> CFilterLibrary:
    """The compiled filter of ``projector`` from the cache, built there first if needed."""
    key = cache_key(projector, compiler)
    lib = _LOADED.get(key)
    if lib is not None:
        return lib
    root = cache_root() / "c-filter"
    entry = root / key
    path = _valid_entry(entry, key)
    if path is None:
        entry = _build(projector, compiler, key, root)
        path = _valid_entry(entry, key)
        if path is None:
            raise CisoptError(f"the C backend's cache entry {entry} is not valid after a build")
    try:
        lib = CFilterLibrary(path, key)
    except OSError:  # intact by its hash yet not loadable (another machine's build): rebuild
        shutil.rmtree(entry, ignore_errors=True)
        entry = _build(projector, compiler, key, root)
        path = _valid_entry(entry, key)
        if path is None:
            raise CisoptError(f"the C backend's cache entry {entry} is not valid after a "
                              "build") from None
        lib = CFilterLibrary(path, key)
    _LOADED[key] = lib
    return lib


class CBackend:
    """The ``backend`` option of a projector whose search has a C export (a mixin).

    ``"numpy"`` (the default), ``"c"`` (the projector's C export, compiled once
    into the cache and loaded with ctypes; refused, with the reason, where its
    settings are not exportable or no compiler is found) or ``"auto"`` (``"c"``
    where it is available, else ``"numpy"``; :attr:`backend_reason` says why).
    The subclass calls :meth:`_set_backend` at the end of its ``__init__`` and
    answers its search with :attr:`_clib` where it is not None. Validation, the
    final check and the fallback chain stay the base class's in Python.
    """

    backend: str = "numpy"
    #: The backend that answers the search (``"numpy"`` or ``"c"``).
    backend_used: str = "numpy"
    #: Why ``auto`` chose numpy (empty otherwise).
    backend_reason: str = ""
    _clib: CFilterLibrary | None = None

    def _set_backend(self, backend: str) -> None:
        """Check ``backend`` and load the compiled library it asks for."""
        if backend not in BACKENDS:
            raise InvalidParameterError(f"backend must be one of {BACKENDS}; got {backend!r}")
        self.backend = backend
        self.backend_used = "numpy"
        self.backend_reason = ""
        self._clib = None
        if backend == "numpy":
            return
        from cisopt.projection.export_c import check_exportable, find_c_compiler

        why = ""
        try:
            target = self._c_target()  # built once: the nlp's is a qp projector
            check_exportable(target)
        except InvalidParameterError as exc:
            why = f"the compiled backend implements what export_c does: {exc}"
        cc = find_c_compiler()
        if not why and cc is None:
            why = "no C compiler found (looked for cc, gcc and clang on PATH)"
        if why:
            if backend == "c":
                raise InvalidParameterError(f"backend='c' is not available: {why}")
            self.backend_reason = why
            return
        self._compiler = cc
        self._clib = load_library(target, cc)
        self.backend_used = "c"

    def _c_target(self) -> Any:
        """The projector whose C export answers this one's search (itself by default).

        Raises :class:`~cisopt.errors.InvalidParameterError`, naming the setting,
        where this projector's settings have no C export.
        """
        return self

    def _region_changed(self) -> None:
        """A new region: the compiled backend loads (or builds) that region's library."""
        super()._region_changed()  # type: ignore[misc] - the projector's own hook
        if self._clib is not None:
            memo = self.__dict__.setdefault("_clib_memo", {})  # per region object
            hit = memo.get(id(self.region))
            if hit is None or hit[0] is not self.region:
                hit = memo[id(self.region)] = (self.region,
                                               load_library(self._c_target(), self._compiler))
            self._clib = hit[1]

    def __getstate__(self) -> dict:
        """Picklable (joblib workers): the loaded library is left out and reloaded."""
        state = self.__dict__.copy()
        state["_clib"] = None
        state.pop("_clib_memo", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("backend", "numpy")  # pickled before backends existed
        self.__dict__.setdefault("backend_used", "numpy")
        self.__dict__.setdefault("backend_reason", "")
        if self.backend_used == "c":
            self._clib = load_library(self._c_target(), self._compiler)


class CFilterLibrary:
    """A loaded C filter: the whole filter, and the search alone (the projector's hook).

    :meth:`project_one` and :meth:`project_many` run ``cis_filter_project`` (the
    whole filter, in C); :meth:`search_one` and :meth:`search_many` the ray search.

    Args:
        path: The shared library.
        key: Its cache key.
    """

    def __init__(self, path: Path, key: str) -> None:
        self.path = Path(path)
        self.key = key
        lib = ctypes.PyDLL(str(self.path))  # the GIL stays held: one call at a time
        f = lib.cis_filter_project
        f.argtypes = [_D, _D, _D, _D, _PD]
        f.restype = ctypes.c_int
        f = lib.cis_filter_project_many
        f.argtypes = [ctypes.c_int, _PD, _PD, _PD, _PD, _PI]
        f.restype = ctypes.c_int
        f = lib.cis_filter_search
        f.argtypes = [_D, _D, _D, _D, _D, _D, _D, _PD, _PL]
        f.restype = ctypes.c_int
        f = lib.cis_filter_search_many
        f.argtypes = [ctypes.c_int, _PD, _PD, _PD, _PD, _PD, _D, _PD, _PI, _PL]
        f.restype = None
        #: Whether the library has the qp search (a qp export).
        self.has_qp = hasattr(lib, "cis_filter_qp_search")
        if self.has_qp:
            f = lib.cis_filter_qp_search
            f.argtypes = [_D, _D, _D, _D, _D, _D, _D, _PD, _PD, _PL]
            f.restype = ctypes.c_int
            f = lib.cis_filter_qp_search_many
            f.argtypes = [ctypes.c_int, _PD, _PD, _PD, _PD, _PD, _D, _PD, _PD, _PI, _PL]
            f.restype = None
            self._qp_search = lib.cis_filter_qp_search
        self._lib = lib
        self._project = lib.cis_filter_project
        self._search = lib.cis_filter_search
        self._out = (ctypes.c_double * 2)()
        self._info = (ctypes.c_double * 3)()
        self._counts = (ctypes.c_long * 2)()

    def project_one(self, P: float, Q: float, vd: float,
                    soc: float | None = None) -> tuple[Status, float, float]:
        """``cis_filter_project``: ``(status, P, Q)`` of one action (soc None: no SOC limit).

        Raises:
            InvalidOperatingPointError: The filter rejected the input (non-finite
                P, Q or vd, vd <= 0, or soc outside the limits).
        """
        st = self._project(float(P), float(Q), float(vd), np.nan if soc is None else float(soc),
                           self._out)
        if st < 0:
            raise InvalidOperatingPointError(
                f"the C filter rejected the action: P={P!r}, Q={Q!r}, vd={vd!r}, soc={soc!r} "
                "(P, Q and vd must be finite, vd > 0, soc within the filter's limits)")
        return _STATUS[st], self._out[0], self._out[1]

    def project_many(self, actions: object, vd: object,
                     soc: object | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``cis_filter_project_many``: ``(actions (n, 2), status (n,) int8)``, looping in C.

        ``vd`` and ``soc`` are scalars or ``(n,)`` (soc None: no SOC limit). Statuses are
        :class:`~cisopt.projection.Status` values, as :func:`~cisopt.projection.export_c.run_c`
        returns them.
        """
        a = np.ascontiguousarray(np.asarray(actions, dtype=float).reshape(-1, 2))
        n = a.shape[0]
        v = np.ascontiguousarray(np.broadcast_to(np.asarray(vd, dtype=float), (n,)))
        s = (None if soc is None else
             np.ascontiguousarray(np.broadcast_to(np.asarray(soc, dtype=float), (n,))))
        out = np.empty((n, 2))
        st = np.empty(n, dtype=np.intc)
        bad = self._lib.cis_filter_project_many(
            n, a.ctypes.data_as(_PD), v.ctypes.data_as(_PD),
            None if s is None else s.ctypes.data_as(_PD), out.ctypes.data_as(_PD),
            st.ctypes.data_as(_PI))
        if bad:
            r = int(np.flatnonzero(st < 0)[0])
            raise InvalidOperatingPointError(
                f"the C filter rejected action {r}: P, Q and vd must be finite, vd > 0, soc "
                f"within the filter's limits; got {a[r].tolist()!r}, vd={float(v[r])!r}, "
                f"soc={None if s is None else float(s[r])!r}")
        return out, st.astype(np.int8)

    def search_one(self, u0: float, u1: float, vd: float, id_lo: float, id_hi: float,
                   iq_max: float, i_max: float) -> tuple[int, float, float, int, int]:
        """``cis_filter_search``: ``(ok, x0, x1, evaluations, iterations)``; ok 1, 0 or 2."""
        ok = self._search(u0, u1, vd, id_lo, id_hi, iq_max, i_max, self._out, self._counts)
        return ok, self._out[0], self._out[1], self._counts[0], self._counts[1]

    def qp_search_one(self, u0: float, u1: float, vd: float, id_lo: float, id_hi: float,
                      iq_max: float, i_max: float) -> tuple:
        """``cis_filter_qp_search``: ``(code, x0, x1, evaluations, QPs, info)``.

        Code 1: found; 3: admissible as given; 2: the Python search raises here;
        11-14: failed (:data:`~cisopt.projection.export_qp.QP_FAILURES`; ``x`` is
        then where the search would start again). ``info``: that start (two
        floats) and the winning local solve's DNN2 multiplier.
        """
        code = self._qp_search(u0, u1, vd, id_lo, id_hi, iq_max, i_max, self._out,
                               self._info, self._counts)
        return (code, self._out[0], self._out[1], self._counts[0], self._counts[1],
                tuple(self._info))

    def qp_search_many(self, u: np.ndarray, vd: np.ndarray, id_lo: np.ndarray,
                       id_hi: np.ndarray, iq_max: np.ndarray, i_max: float):
        """``cis_filter_qp_search_many``: ``(x (n, 2), code (n,), evals (n,), QPs (n,))``."""
        arrs = [np.ascontiguousarray(x, dtype=float) for x in (u, vd, id_lo, id_hi, iq_max)]
        n = arrs[1].size
        x = np.empty((n, 2))
        info = np.empty((n, 3))
        code = np.empty(n, dtype=np.intc)
        counts = np.empty((n, 2), dtype="l")  # C long
        self._lib.cis_filter_qp_search_many(n, *(a.ctypes.data_as(_PD) for a in arrs),
                                            float(i_max), x.ctypes.data_as(_PD),
                                            info.ctypes.data_as(_PD),
                                            code.ctypes.data_as(_PI),
                                            counts.ctypes.data_as(_PL))
        return x, code, counts[:, 0].astype(int), counts[:, 1].astype(int)

    def search_many(self, u: np.ndarray, vd: np.ndarray, id_lo: np.ndarray, id_hi: np.ndarray,
                    iq_max: np.ndarray, i_max: float):
        """``cis_filter_search_many``: ``(x (n, 2), ok (n,) int, evals (n,), iterations (n,))``."""
        arrs = [np.ascontiguousarray(x, dtype=float) for x in (u, vd, id_lo, id_hi, iq_max)]
        n = arrs[1].size
        x = np.empty((n, 2))
        ok = np.empty(n, dtype=np.intc)
        counts = np.empty((n, 2), dtype="l")  # C long
        self._lib.cis_filter_search_many(n, *(a.ctypes.data_as(_PD) for a in arrs),
                                         float(i_max), x.ctypes.data_as(_PD),
                                         ok.ctypes.data_as(_PI), counts.ctypes.data_as(_PL))
        return x, ok, counts[:, 0].astype(int), counts[:, 1].astype(int)
