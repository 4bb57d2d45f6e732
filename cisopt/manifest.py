"""Provenance: manifests written beside every output file, and hashed model files.

A model file (a region ``.npz``, a ``policy.npz``) is one ``.npz`` archive of
named arrays plus one JSON header stored as a 0-d string array. Its SHA-256
(:func:`content_sha256`) covers the *whole* content in a canonical encoding:
every header field (sorted-key compact JSON) and every array with its name,
dtype and shape, the bytes in little-endian C order. :func:`write_hashed_npz`
stores that hash in the header (field ``sha256``, itself not hashed);
:func:`read_hashed_npz` recomputes it from what it read and refuses a file
whose content does not match, naming the file and the reason in one line.
The hash a loader returns is the one computed from the loaded content: that
is what a manifest records, never a field copied from the file.
"""

from __future__ import annotations

import datetime as _dt
import json
import platform
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

__all__ = ["build_manifest", "git_revision", "write_sidecar", "sidecar_path", "json_default",
           "sha256_arrays", "canonical_json", "content_sha256", "write_hashed_npz",
           "read_hashed_npz", "check_file_arrays", "CONTENT_HASH"]

_PACKAGES = ("cisopt", "numpy", "scipy", "control", "torch", "casadi", "osqp", "cvxpy",
             "gymnasium", "stable-baselines3")


def git_revision() -> str:
    """Git revision of the cisopt source tree (or of the working directory).

    Appends ``+dirty`` when the tree has uncommitted changes; ``"unknown"``
    outside a git checkout.
    """
    for where in (Path(__file__).resolve().parent, Path.cwd()):
        try:
            rev = subprocess.run(
                ["git", "-C", str(where), "rev-parse", "HEAD"],
                capture_output=True, text=True, timeout=5, check=True,
            ).stdout.strip()
            dirty = subprocess.run(
                ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True, text=True, timeout=5, check=True,
            ).stdout.strip()
            return rev + ("+dirty" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            continue
    return "unknown"


def _versions() -> dict[str, str]:
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def build_manifest(
    *, config: dict[str, Any], seed: int | None = None, kind: str = "output"
) -> dict[str, Any]:
    """Manifest: command line, config, seed, package versions, git revision, machine."""
    return {
        "kind": kind,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": sys.argv,
        "seed": seed,
        "config": config,
        "versions": _versions(),
        "python": sys.version.split()[0],
        "git_revision": git_revision(),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
        },
    }


def sidecar_path(path: str | Path) -> Path:
    """``out.csv`` -> ``out.csv.manifest.json``."""
    p = Path(path)
    return p.with_name(p.name + ".manifest.json")


def write_sidecar(path: str | Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest`` next to ``path`` and return the sidecar's path."""
    side = sidecar_path(path)
    side.write_text(json.dumps(manifest, indent=2, default=json_default) + "\n")
    return side


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars and arrays, tuples and paths."""
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (np.ndarray, tuple)):
        return list(obj) if isinstance(obj, tuple) else obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def sha256_arrays(arrays: dict[str, Any]) -> str:
    """SHA-256 over named arrays (names sorted; each name, then the array's bytes).

    The hash of the first model-file schemas (``cisopt.region/1``,
    ``cisopt.policy/1``): it covers neither dtypes, shapes nor the header, so
    files are now hashed with :func:`content_sha256` instead. Kept for data
    hashes, where the arrays' layout is fixed by the code that writes them.
    """
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for key in sorted(arrays):
        h.update(key.encode())
        h.update(np.ascontiguousarray(arrays[key]).tobytes())
    return h.hexdigest()


#: Name of the canonical encoding hashed by :func:`content_sha256` (its first bytes).
CONTENT_HASH = "cisopt.content-sha256/1"


def canonical_json(obj: Any) -> str:
    """Sorted-key, compact, ASCII JSON of ``obj``: one text for one content.

    ``NaN`` and infinities are written as JSON's ``NaN``/``Infinity`` tokens
    (as :mod:`json` reads them back); numpy scalars, arrays, tuples and paths
    go through :func:`json_default`.
    """
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=True, default=json_default)


def _plain(header: dict[str, Any]) -> dict[str, Any]:
    """``header`` as JSON reads it back (tuples -> lists, numpy -> Python, keys -> str)."""
    return json.loads(json.dumps(header, default=json_default))


def content_sha256(header: dict[str, Any], arrays: dict[str, Any]) -> str:
    """SHA-256 of a model file's content in the canonical encoding.

    The hashed byte stream is, with ``u64(n)`` an 8-byte little-endian length:
    the tag :data:`CONTENT_HASH` and a newline; ``u64(len(H)) H`` with ``H``
    the :func:`canonical_json` of ``header`` as JSON reads it back (tuples as
    lists, numpy scalars as numbers); ``u64(number of arrays)``; then
    for each array in sorted name order ``u64(len(D)) D u64(len(B)) B``, where
    ``D`` is the canonical JSON of ``{"name", "dtype", "shape"}`` (dtype as
    numpy's little-endian type string, e.g. ``"<f8"``) and ``B`` the array's
    values in that dtype, C order. Reinterpreting an array's bytes as another
    dtype, reshaping it, renaming, adding or dropping an array, or editing any
    header field therefore changes the hash.

    Raises:
        TypeError: An array of Python objects (no fixed byte encoding).
    """
    import hashlib

    import numpy as np

    def chunk(data: bytes) -> None:
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)

    h = hashlib.sha256()
    h.update(CONTENT_HASH.encode() + b"\n")
    chunk(canonical_json(_plain(header)).encode())
    h.update(len(arrays).to_bytes(8, "little"))
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        if a.dtype.hasobject:
            raise TypeError(f"array {name!r} holds Python objects; it has no byte encoding")
        dt = a.dtype.newbyteorder("<")
        chunk(canonical_json({"name": str(name), "dtype": dt.str,
                              "shape": [int(n) for n in a.shape]}).encode())
        chunk(np.ascontiguousarray(a, dtype=dt).tobytes())
    return h.hexdigest()


def write_hashed_npz(path: str | Path, header_key: str, header: dict[str, Any],
                     arrays: dict[str, Any], *, compressed: bool = False) -> str:
    """Write ``arrays`` and the JSON ``header`` (plus its ``sha256``) to exactly ``path``.

    The header is stored as JSON reads it back, and the hash is computed over
    that form (:func:`content_sha256`), so that reading the file gives the same
    hash. The file is written next to ``path`` and renamed into place, so an
    interrupted write leaves no partial file. Returns the hash.
    """
    import os

    import numpy as np

    if header_key in arrays:
        raise ValueError(f"an array may not be named {header_key!r} (the header's key)")
    plain = _plain(header)
    plain.pop("sha256", None)
    sha = content_sha256(plain, arrays)
    text = json.dumps({**plain, "sha256": sha}, default=json_default)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    save = np.savez_compressed if compressed else np.savez
    try:
        with tmp.open("wb") as fh:
            save(fh, **{header_key: np.array(text)}, **arrays)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return sha


def _one_line(text: str, limit: int = 200) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate JSON key {k!r}")
        out[k] = v
    return out


def check_file_arrays(invalid: Any, arrays: dict[str, Any], wanted: set[str], *, dtype: Any,
                      what: str, context: str, extra: set[str] = frozenset()) -> None:
    """A model file holds exactly the ``wanted`` arrays (plus ``extra``), all of ``dtype``.

    ``invalid(reason)`` builds the error to raise; ``what`` names the kind of
    file (``"region"``, ``"policy"``), ``context`` ends the array-set message.
    """
    import numpy as np

    lacking = sorted(set(wanted) - set(arrays))
    unexpected = sorted(set(arrays) - set(wanted) - set(extra))
    if lacking or unexpected:
        raise invalid(f"arrays missing {lacking}, unexpected {unexpected[:5]} ({context})")
    for k, a in arrays.items():
        if a.dtype != dtype:
            raise invalid(f"array {k} has dtype {a.dtype.str}; {what} files store "
                          f"{np.dtype(dtype).name}")


def read_hashed_npz(path: str | Path, header_key: str, *, schema: str | tuple[str, ...],
                    what: str,
                    error: type[Exception], missing_error: type[Exception] | None = None,
                    old_schema_hint: str = "",
                    header_fields: tuple[str, ...] | None = None,
                    ) -> tuple[dict[str, Any], dict[str, Any], str]:
    """Read a file written by :func:`write_hashed_npz` and check its hash.

    Returns ``(header, arrays, sha256)``: the header without its ``sha256``
    field, the arrays by name and the hash computed from them (equal to the
    recorded one). Every failure raises ``error`` (``missing_error`` for a
    path that does not exist) with a one-line message ``"<what> '<path>' ..."``
    naming the reason: not a file, not a readable ``.npz`` (truncated, flipped
    bytes, garbage, a member that is not an array, pickled data), a header
    that is not one JSON object, another ``schema`` (with ``old_schema_hint``,
    what to do; ``schema`` may be a tuple of the accepted ones), content that
    does not match the recorded SHA-256, or (with
    ``header_fields``) a header without exactly those fields.
    """
    import numpy as np

    path = Path(path)
    name = f"{what} {str(path)!r}"
    if not path.exists():
        raise (missing_error or error)(f"{name} does not exist")
    if path.is_dir():
        raise error(f"{name} is a directory, not a {what} file")
    if not path.is_file():
        raise error(f"{name} is not a regular file")
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ValueError("not a .npz archive (a single .npy array)")
        with loaded as d:
            files = list(d.files)
            if len(set(files)) != len(files):
                raise ValueError("the archive holds a member twice")
            members = {k: d[k] for k in files}
    except Exception as exc:  # zipfile, zlib, numpy format, EOF, OS: all mean unreadable
        raise error(f"{name} is corrupted or not a cisopt {what} file "
                    f"({type(exc).__name__}: {_one_line(exc)})") from None
    for k, v in members.items():
        if not isinstance(v, np.ndarray):
            raise error(f"{name} is corrupted: member {_one_line(k, 60)!r} is not an array")
    raw = members.pop(header_key, None)
    if raw is None:
        raise error(f"{name} is corrupted or not a cisopt {what} file (no {header_key!r} header)")
    if raw.shape != () or raw.dtype.kind != "U":
        raise error(f"{name} is corrupted: its {header_key!r} header is not one JSON string")
    try:
        header = json.loads(str(raw[()]), object_pairs_hook=_no_duplicates)
    except ValueError as exc:
        raise error(f"{name} is corrupted: its header is not valid JSON "
                    f"({_one_line(exc)})") from None
    if not isinstance(header, dict):
        raise error(f"{name} is corrupted: its header is not a JSON object")
    found = header.get("schema")
    schemas = (schema,) if isinstance(schema, str) else tuple(schema)
    if not isinstance(found, str) or found not in schemas:
        wanted = " or ".join(repr(x) for x in schemas)
        raise error(f"{name} has schema {_one_line(repr(found), 60)}; this cisopt reads "
                    f"{wanted}{old_schema_hint}")
    recorded = header.pop("sha256", None)
    if not isinstance(recorded, str):
        raise error(f"{name} is corrupted: its header records no SHA-256")
    sha = content_sha256(header, members)
    if sha != recorded:
        raise error(f"{name} is corrupted or was edited: its content does not match its "
                    f"recorded SHA-256 (recorded {_one_line(recorded[:12])}..., computed "
                    f"{sha[:12]}...)")
    if header_fields is not None:
        missing = [k for k in header_fields if k not in header]
        extra = sorted(k for k in header if k not in header_fields)
        if missing or extra:
            raise error(f"{name} is invalid: header fields missing {missing}, "
                        f"unexpected {extra[:5]}")
    return header, members, sha
