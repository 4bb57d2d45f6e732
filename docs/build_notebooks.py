"""Execute the notebooks into ``docs/notebooks/`` with their outputs, for the documentation site.

The notebooks under ``notebooks/`` are stored without outputs (CI runs them
through nbmake). This script runs each one top to bottom in a fresh kernel
and writes the executed copy, figures embedded, to
``docs/notebooks/<name>.ipynb``; mkdocs-jupyter renders those copies
(``execute: false``). Each copy starts with a note saying how it was run
(sizes, wall time, cisopt version, git revision), and the wall times are
also written to ``docs/notebooks/timings.json``.

By default the notebooks run with the quick sizes CI uses
(``CISOPT_QUICK=1``, see ``notebooks/conftest.py``); ``--full`` runs the
full sizes of a reader who opens them in Jupyter. Their files go to a
temporary folder (``CISOPT_NOTEBOOK_OUT``).

Usage::

    python docs/build_notebooks.py                  # every notebook, quick sizes
    python docs/build_notebooks.py 03_frequency_regulation --full
    python docs/build_notebooks.py --check          # the copies match the sources (CI)

``--check`` runs nothing: it fails when an executed copy is missing, has a
code cell that differs from its source notebook, or has a code cell without
its outputs - the copies are stale and this script must be rerun.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / "notebooks"
TARGET = ROOT / "docs" / "notebooks"
TIMINGS = TARGET / "timings.json"
#: Tag of the note cell this script puts first in every executed copy.
NOTE_TAG = "cisopt-executed-copy"


def _git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "cisopt", "envs",
                                "baselines", "notebooks"], cwd=ROOT, check=True,
                               capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out + ("+dirty" if dirty else "")


def _code_sources(nb) -> list[str]:
    return [c.source for c in nb.cells if c.cell_type == "code"]


def _note(name: str, seconds: float, quick: bool, load: float, version: str,
          revision: str) -> str:
    sizes = ("**quick sizes** (`CISOPT_QUICK=1`, the sizes CI runs; open the notebook "
             "without it for the full sizes)" if quick else "**full sizes**")
    return (
        f"*Executed copy.* `docs/build_notebooks.py` ran this notebook top to bottom with "
        f"{sizes} in **{seconds:.0f} s** on {os.cpu_count()} cores, load average "
        f"{load:.1f} at its start ({datetime.now(UTC):%Y-%m-%d}, cisopt {version}, git "
        f"{revision}). The source, "
        f"stored without outputs, is `notebooks/{name}.ipynb`: "
        "`pip install \"cisopt[notebooks]\"`, then `jupyter lab notebooks/`."
    )


def execute(name: str, *, quick: bool, timeout: int) -> tuple[float, float]:
    """Run ``notebooks/<name>.ipynb`` and write its executed copy.

    Returns the wall time (s) and the 1-minute load average at the start.
    """
    import nbformat
    from nbclient import NotebookClient

    from cisopt import __version__

    nb = nbformat.read(SOURCE / f"{name}.ipynb", as_version=4)
    env = {"CISOPT_QUICK": "1" if quick else "0", "MPLBACKEND": "Agg"}
    with tempfile.TemporaryDirectory(prefix="cisopt-notebook-") as out:
        env["CISOPT_NOTEBOOK_OUT"] = out
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)  # the kernel inherits this process's environment
        try:
            load = os.getloadavg()[0]
            client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                    record_timing=False, resources={"metadata": {"path": out}})
            t0 = time.perf_counter()
            client.execute()
            seconds = time.perf_counter() - t0
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    note = nbformat.v4.new_markdown_cell(_note(name, seconds, quick, load, __version__,
                                               _git_revision()))
    note.metadata["tags"] = [NOTE_TAG]
    nb.cells.insert(1 if nb.cells and nb.cells[0].cell_type == "markdown" else 0, note)
    for cell in nb.cells:
        cell.pop("id", None)  # nbformat 4.5 ids: stable diffs without them
    nb.nbformat_minor = min(nb.nbformat_minor, 4)
    TARGET.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, TARGET / f"{name}.ipynb")
    return seconds, load


def check(names: list[str]) -> list[str]:
    """Problems of the executed copies of ``names`` against their sources (empty: none)."""
    import nbformat

    problems = []
    for name in names:
        copy = TARGET / f"{name}.ipynb"
        if not copy.exists():
            problems.append(f"{copy.relative_to(ROOT)} is missing")
            continue
        src = nbformat.read(SOURCE / f"{name}.ipynb", as_version=4)
        nb = nbformat.read(copy, as_version=4)
        if _code_sources(nb) != _code_sources(src):
            problems.append(f"{copy.relative_to(ROOT)}: its code cells differ from "
                            f"notebooks/{name}.ipynb")
        if not any(NOTE_TAG in c.metadata.get("tags", []) for c in nb.cells):
            problems.append(f"{copy.relative_to(ROOT)}: no note of how it was executed")
        for k, cell in enumerate(c for c in nb.cells if c.cell_type == "code"):
            if cell.source.strip() and not cell.get("outputs") and cell.get("execution_count") \
                    is None:
                problems.append(f"{copy.relative_to(ROOT)}: code cell {k} was not executed")
    return problems


def main(argv: list[str] | None = None) -> int:
    """Command line: execute (default) or ``--check`` the executed copies."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="notebook names (default: every notebook)")
    ap.add_argument("--full", action="store_true", help="full sizes instead of CI's quick sizes")
    ap.add_argument("--check", action="store_true",
                    help="run nothing; fail if a copy is missing or stale")
    ap.add_argument("--timeout", type=int, default=3600, help="per-cell timeout (s)")
    args = ap.parse_args(argv)
    every = sorted(p.stem for p in SOURCE.glob("*.ipynb"))
    names = [n.removesuffix(".ipynb") for n in args.names] or every
    unknown = sorted(set(names) - set(every))
    if unknown:
        ap.error(f"no notebook named {', '.join(unknown)}; choose from {', '.join(every)}")
    if args.check:
        problems = check(every)
        stray = sorted(p.stem for p in TARGET.glob("*.ipynb") if p.stem not in every)
        problems += [f"docs/notebooks/{s}.ipynb has no source notebook" for s in stray]
        for p in problems:
            print(f"build_notebooks --check: {p}", file=sys.stderr)
        if problems:
            print("rerun: python docs/build_notebooks.py", file=sys.stderr)
            return 1
        print(f"build_notebooks --check: {len(every)} executed copies match their sources")
        return 0
    timings = json.loads(TIMINGS.read_text()) if TIMINGS.exists() else {}
    for name in names:
        print(f"{name}: running ({'full' if args.full else 'quick'} sizes) ...", flush=True)
        seconds, load = execute(name, quick=not args.full, timeout=args.timeout)
        size = (TARGET / f"{name}.ipynb").stat().st_size
        print(f"{name}: {seconds:.1f} s, {size / 1e6:.2f} MB", flush=True)
        timings[name] = {"seconds": round(seconds, 1), "sizes": "full" if args.full else "quick",
                         "date": f"{datetime.now(UTC):%Y-%m-%d}", "cores": os.cpu_count(),
                         "load_average_at_start": round(load, 1),
                         "python": platform.python_version(), "git": _git_revision()}
    TIMINGS.write_text(json.dumps(dict(sorted(timings.items())), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
