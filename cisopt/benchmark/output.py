"""The result of a comparison run and the files it writes.

:class:`CompareResult` holds the tidy rows, the per-controller summary, the
within-step traces and the provenance; :meth:`CompareResult.save` writes
``results.csv``, ``summary.csv``, ``summary.json``, the figures
(:mod:`cisopt.benchmark.figures`) and ``manifest.json``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.benchmark.config import CompareConfig
from cisopt.benchmark.summary import (
    CSV_COLUMNS,
    cross_table,
    differences_table,
    fixed_width,
    markdown_table,
    text_cross_table,
    text_differences_table,
    text_table,
)
from cisopt.manifest import json_default

__all__ = ["CompareResult", "FORMATS", "json_safe", "write_csv", "write_json",
           "write_manifest"]

#: What :meth:`CompareResult.table` prints (``cisopt compare --format``).
FORMATS = ("table", "markdown", "csv", "json")


def write_csv(path: Path, rows: list[dict[str, Any]],
              columns: tuple[str, ...] | list[str] | None = None) -> Path:
    """Write ``rows`` as CSV with ``columns`` (default: the first row's keys); return ``path``."""
    with path.open("w", newline="") as fh:
        _write_rows(fh, rows, columns)
    return path


def _write_rows(fh: Any, rows: list[dict[str, Any]],
                columns: tuple[str, ...] | list[str] | None = None, **kw: Any) -> None:
    """A header and ``rows`` as CSV into ``fh`` (columns default: the first row's keys)."""
    w = csv.DictWriter(fh, fieldnames=list(columns or (rows[0] if rows else [])), **kw)
    w.writeheader()
    w.writerows(rows)


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy values as plain numbers); return ``path``."""
    path.write_text(json.dumps(obj, indent=2, default=json_default) + "\n")
    return path


def write_manifest(out: Path, manifest: dict[str, Any], written: list[Path]) -> Path:
    """Write ``out/manifest.json``: ``manifest`` plus the names of the ``written`` files."""
    return write_json(out / "manifest.json",
                      {**manifest, "files": [x.name for x in written]})


def json_safe(obj: Any) -> Any:
    """``obj`` with plain JSON types only: numbers as numbers, NaN and +-inf as None (null).

    JSON has no NaN or infinity; ``null`` stands for any non-finite number
    (a true margin of ``-inf``, a collapse, is counted in ``voltage_collapses``).
    Numpy scalars and arrays become Python numbers and lists, tuples lists.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return json_safe(json_default(obj))


@dataclass
class CompareResult:
    """What :func:`compare` returns.

    Attributes:
        config: The configuration run.
        rows: One dict per (controller, episode, step).
        summary: One dict per controller (:func:`summarize`).
        traces: ``{controller: [within-step df trajectory of each step]}``
            of episode 0 (Hz).
        controller_status: ``{controller: [status per episode]}`` where the
            controller reports one (the MPC's IPOPT status).
        wall_time: Seconds the run took.
        manifest: Provenance (written as ``manifest.json``).
        differences: Which differences between controllers are significant
            (:func:`~cisopt.benchmark.summary.differences`).
    """

    config: CompareConfig
    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    traces: dict[str, list[np.ndarray]]
    controller_status: dict[str, list[Any]]
    wall_time: float
    manifest: dict[str, Any]
    differences: list[dict[str, Any]] = field(default_factory=list)

    def summary_row(self, controller: str) -> dict[str, Any]:
        """The summary of one controller."""
        for s in self.summary:
            if s["controller"] == controller:
                return s
        raise KeyError(controller)

    def notes(self) -> list[str]:
        """One line per controller whose own solver failed on some episode (the MPC's IPOPT)."""
        out = []
        for name, st in self.controller_status.items():
            bad = [s for s in st if s != "Solve_Succeeded"]
            if bad:
                out.append(f"{name}: {len(bad)} of {len(st)} episodes not solved ({bad[0]})")
        return out

    def table(self, format: str = "markdown") -> str:
        """The summary as the CLI prints it: ``markdown`` (default), ``table``, ``csv``, ``json``.

        ``markdown`` is the README's table; with crossed controllers, an agents
        x filters table; with differences, their table; with a filter that
        estimates the grid, a table of the mean absolute error of its ``Lg``
        estimate and the share of steps whose interval held the true ``Lg``.
        ``table`` shows the same tables fixed-width with the key columns of
        the summary (:func:`~cisopt.benchmark.summary.text_table`). ``csv`` is
        the whole summary (``summary.csv``); ``json`` the summary, the
        differences and the notes, numbers as JSON numbers and non-finite
        numbers as ``null`` (:func:`json_safe`).
        """
        if format == "markdown":
            return self._markdown()
        if format == "table":
            return self._text()
        if format == "csv":
            fh = io.StringIO()
            _write_rows(fh, self.summary, lineterminator="\n")
            return fh.getvalue().rstrip("\n")
        if format == "json":
            return json.dumps(json_safe({"summary": self.summary,
                                         "differences": self.differences,
                                         "notes": self.notes()}), indent=2, allow_nan=False)
        raise ValueError(f"format must be one of {', '.join(FORMATS)}; got {format!r}")

    def _estimates(self) -> list[dict[str, Any]]:
        return [s for s in self.summary
                if math.isfinite(s.get("estimate_abs_err_mh", math.nan))]

    def _markdown(self) -> str:
        est = "\n".join(f"| {s['controller']} | {s['estimate_abs_err_mh']:.2f} | "
                        f"{100 * s['estimate_coverage']:.1f} % |" for s in self._estimates())
        return self._render(markdown_table, cross_table, differences_table,
                            "| controller | grid estimate: mean \\|Lg error\\| (mH) | steps "
                            "whose interval holds the true Lg |\n|---|---|---|\n" + est
                            if est else "")

    def _text(self) -> str:
        est = self._estimates()
        return self._render(text_table, text_cross_table, text_differences_table, fixed_width(
            ["controller", "grid estimate: mean |Lg error| (mH)",
             "steps whose interval holds the true Lg"],
            [[s["controller"], f"{s['estimate_abs_err_mh']:.2f}",
              f"{100 * s['estimate_coverage']:.1f} %"] for s in est], right={1, 2})
            if est else "")

    def _render(self, summary: Any, cross: Any, differences: Any, estimates: str) -> str:
        """The summary, then the crossed, differences and grid-estimate tables that exist."""
        text = summary(self.summary)
        crossed = cross(self.summary)
        if crossed:
            text += ("\n\nAgents x filters: mean max |df| (Hz) [95 % CI]; executed steps the "
                     "eigenvalues call unstable:\n\n" + crossed)
        diffs = differences(self.differences)
        if diffs:
            text += ("\n\nDifferences in max |df| (paired by episode; 95 % intervals over "
                     "training seeds and episodes):\n\n" + diffs)
        return text + ("\n\n" + estimates if estimates else "")

    def save(self, output: str | Path, *, figures: bool | None = None) -> list[Path]:
        """Write results, summary, manifest (and figures) to ``output``; return the paths."""
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        written = [write_csv(out / "results.csv", self.rows, CSV_COLUMNS),
                   write_csv(out / "summary.csv", self.summary),
                   write_json(out / "summary.json", {
                       "summary": self.summary, "differences": self.differences,
                       "controller_status": self.controller_status,
                       "wall_time_s": self.wall_time})]
        if self.config.figures if figures is None else figures:
            from cisopt.benchmark.figures import compare_figures

            written += compare_figures(self, out)
        written.append(write_manifest(out, self.manifest, written))
        return written
