"""Provenance manifests written beside every output file."""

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
           "sha256_arrays"]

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
    """SHA-256 over named arrays (names sorted; each name, then the array's bytes)."""
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for key in sorted(arrays):
        h.update(key.encode())
        h.update(np.ascontiguousarray(arrays[key]).tobytes())
    return h.hexdigest()
