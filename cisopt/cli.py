"""The ``cisopt`` command line: a thin layer over the library.

Each verb parses its arguments, calls one library function and prints or
writes the result. Errors from bad input exit with status 2 and a message
that names the field and the accepted range.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cisopt.errors import CisoptError, InputFileError

__all__ = ["main", "read_operating_points"]


# ---------------------------------------------------------------- helpers
def _add_param_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a system parameter of cisopt.model.VSCParams, e.g. Lg=0.01 "
        "(henries), kp_pll=5.63, feedforward=off; repeatable",
    )


def _params(args: argparse.Namespace):
    from cisopt.model.params import VSCParams

    return VSCParams().with_overrides(args.param)


def read_operating_points(path: str | Path) -> tuple[list[dict[str, str]], list[str], np.ndarray]:
    """Read a CSV with columns ``vd,id,iq`` (others are kept).

    Returns ``(rows, fieldnames, ops)``. A missing file or column, or a value
    that is not a finite number, raises :class:`~cisopt.errors.InputFileError`
    naming the file, the row and the column; nothing is dropped.
    """
    from cisopt.model.vsc import as_operating_points

    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"input file {str(path)!r} does not exist")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        fields = [f.strip() for f in (reader.fieldnames or [])]
        reader.fieldnames = fields
        missing = [c for c in ("vd", "id", "iq") if c not in fields]
        if missing:
            raise InputFileError(
                f"{path.name}: missing column(s) {', '.join(missing)}; "
                f"expected columns vd,id,iq (V, A, A), got {','.join(fields) or 'none'}"
            )
        rows = list(reader)
    if not rows:
        raise InputFileError(f"{path.name}: no operating points (only a header)")
    ops = np.empty((len(rows), 3))
    for r, row in enumerate(rows):
        for c, name in enumerate(("vd", "id", "iq")):
            raw = (row.get(name) or "").strip()
            try:
                ops[r, c] = float(raw)
            except ValueError:
                raise InputFileError(
                    f"{path.name}: row {r + 2} column {name} must be a number; got {raw!r}"
                ) from None
    try:
        as_operating_points(ops)
    except CisoptError as exc:
        # Re-raise with the file name and the 1-based CSV line number.
        msg = str(exc)
        if "(row " in msg:
            k = int(msg.split("(row ")[1].split(")")[0])
            msg = msg.replace(f"(row {k})", f"(line {k + 2} of {path.name})")
        raise InputFileError(msg) from None
    return rows, fields, ops


def _write_csv(path: Path | None, fields: list[str], rows: list[dict[str, Any]]) -> None:
    fh = sys.stdout if path is None else path.open("w", newline="")
    try:
        w = csv.DictWriter(fh, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    finally:
        if path is not None:
            fh.close()


def _fmt(x: Any) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


class _Progress:
    """A minimal progress bar on stderr (silent when stderr is not a terminal)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        line = f"\r{self.label} [{bar:<30}] {done}/{total} {time.perf_counter() - self.t0:.1f}s"
        if self.tty:
            sys.stderr.write(line)
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif done >= total:
            sys.stderr.write(line.lstrip("\r") + "\n")


# ------------------------------------------------------------------ verbs
def _cmd_label(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.model.labels import label

    params = _params(args)
    single = [args.vd, args.id, args.iq]
    if args.input is None:
        if any(v is None for v in single):
            raise InputFileError("give either --input CSV or all of --vd, --id and --iq")
        res = label([single], args.method, params)
        cols = res.columns()
        if args.json:
            print(json.dumps({k: _fmt(v[0]) for k, v in cols.items()}))
        else:
            state = "stable" if res.stable[0] else "UNSTABLE"
            extra = ", ".join(
                f"{k} {_fmt(v[0])}" for k, v in cols.items()
                if k not in ("vd", "id", "iq", "stable", "margin")
            )
            unit = " 1/s" if args.method == "eigen" else ""
            print(
                f"vd={_fmt(single[0])} V id={_fmt(single[1])} A iq={_fmt(single[2])} A: "
                f"{state} by {args.method} (margin {_fmt(res.margin[0])}{unit}"
                + (f", {extra}" if extra else "")
                + ")"
            )
        return 0
    if any(v is not None for v in single):
        raise InputFileError("--input cannot be combined with --vd/--id/--iq")
    rows, fields, ops = read_operating_points(args.input)
    res = label(ops, args.method, params)
    cols = res.columns()
    new = [k for k in cols if k not in ("vd", "id", "iq")]
    out_fields = fields + [k for k in new if k not in fields]
    for r, row in enumerate(rows):
        for k in new:
            row[k] = _fmt(cols[k][r])
    out = Path(args.output) if args.output else None
    _write_csv(out, out_fields, rows)
    if out is not None:
        write_sidecar(
            out,
            build_manifest(
                kind="labels",
                config={"method": args.method, "input": str(args.input),
                        "params": params.to_dict()},
            ),
        )
        n_st = int(res.stable.sum())
        print(f"labelled {len(rows)} points by {args.method}: {n_st} stable, "
              f"{len(rows) - n_st} unstable -> {out}", file=sys.stderr)
    return 0


def _cmd_scan(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest
    from cisopt.model.scan import get_grid, run_scan, save_scan, scan_config

    params = _params(args)
    grid = get_grid(args.grid).with_axes(vd=args.vd, id=args.id, iq=args.iq, fp=args.fp)
    ops = grid.operating_points()
    f = grid.frequencies()
    print(f"scan: {ops.shape[0]} operating points x {f.size} frequencies "
          f"(grid {args.grid}: {grid.to_dict()})", file=sys.stderr)
    t0 = time.perf_counter()
    manifest = build_manifest(kind="scan", config=scan_config(grid, params, args.impedance))
    res = run_scan(grid, params, impedance_method=args.impedance,
                   progress=_Progress("impedance"), manifest=manifest)
    path = save_scan(res, args.output)
    n_st = int(res.stable_eigen.sum())
    agree = float((res.stable_eigen == res.stable_gnc).mean())
    print(
        f"wrote {path}: {res.ops.shape[0]} points ({n_st} stable by eigenvalues, "
        f"GNC agreement {100 * agree:.2f} %) in {time.perf_counter() - t0:.1f} s",
        file=sys.stderr,
    )
    return 0


# ----------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``cisopt`` (one subparser per verb)."""
    from cisopt.model.labels import LABEL_METHODS
    from cisopt.model.scan import GRID_PRESETS

    parser = argparse.ArgumentParser(
        prog="cisopt",
        description="Converter-grid interaction stability: model, labels, scans.",
    )
    from cisopt import __version__

    parser.add_argument("--version", action="version", version=f"cisopt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser(
        "label",
        help="label operating points stable/unstable",
        description="Label operating points (vd, id, iq) by closed-loop eigenvalues "
        "(ground truth), the full generalized Nyquist criterion, or the paper's "
        "band-limited GNC (1-100 Hz). Output adds `stable` (0/1) and `margin` "
        "(positive on the stable side).",
    )
    p.add_argument("--input", help="CSV with columns vd,id,iq (V, A, A)")
    p.add_argument("--output", help="output CSV (default: stdout); a manifest is written beside it")
    p.add_argument("--vd", type=float, help="PCC d-axis voltage (V, peak phase) of one point")
    p.add_argument("--id", type=float, help="d-axis current (A) of one point")
    p.add_argument("--iq", type=float, help="q-axis current (A) of one point")
    p.add_argument("--method", choices=LABEL_METHODS, default="eigen",
                   help="label method (default: eigen)")
    p.add_argument("--json", action="store_true", help="print a single point's result as JSON")
    _add_param_option(p)
    p.set_defaults(func=_cmd_label)

    p = sub.add_parser(
        "scan",
        help="multi-operating-point impedance scan (the MOP dataset)",
        description="Scan the converter's dq impedance Zdq(o, fp), measured by two "
        "independent injections or analytically, over an operating grid x perturbation "
        "frequencies, "
        "with eigenvalue and full-GNC labels. Writes .npz (default) or tidy .csv.",
    )
    p.add_argument("--output", required=True, help="output file (.npz or .csv)")
    p.add_argument("--grid", default="paper-count", choices=sorted(GRID_PRESETS),
                   help="grid preset (default: paper-count = 21 x 21 x 41 = 18,081 points)")
    p.add_argument("--vd", help="override the vd axis, START:STOP:STEP (V)")
    p.add_argument("--id", help="override the id axis, START:STOP:STEP (A); write "
                   "--id=-20:20:1 when START is negative")
    p.add_argument("--iq", help="override the iq axis, START:STOP:STEP (A), e.g. --iq=-20:20:1")
    p.add_argument("--fp", help="override the frequency axis, START:STOP:STEP (Hz)")
    p.add_argument("--impedance", choices=("analytic", "injection"), default="analytic",
                   help="how Zdq is obtained: analytic from the linear model (default, exact) "
                   "or two voltage injections into the closed system (the paper's "
                   "measurement; equal up to round-off)")
    _add_param_option(p)
    p.set_defaults(func=_cmd_scan)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cisopt`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CisoptError as exc:
        print(f"cisopt {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
