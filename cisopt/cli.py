"""The ``cisopt`` command line: a thin layer over the library.

Each verb parses its arguments, calls one library function and prints or
writes the result. Errors from bad input exit with status 2 and a message
that names the field and the accepted range.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import re
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from cisopt.errors import CisoptError, InputFileError, InvalidParameterError
from cisopt.progress import Progress, heartbeat
from cisopt.progress import configure as _configure_output
from cisopt.progress import info as _info
from cisopt.progress import logger as _log
from cisopt.validate import (
    finite_in_range,
    input_file,
    integer_in_range,
    n_jobs,
    output_dir,
    output_file,
    parse_float,
    parse_int,
    plain_text,
)

__all__ = ["main", "read_operating_points", "build_parser"]

#: The range of an operating point the command line accepts, ``field: (lo, lo excluded, hi,
#: unit)``: any physical point (the model labels points far outside the paper's box), but
#: finite and bounded, so that ``1e308`` is refused by name instead of overflowing.
POINT_RANGES: dict[str, tuple[float, bool, float, str]] = {
    "vd": (0.0, True, 1e6, "V"),
    "id": (-1e6, False, 1e6, "A"),
    "iq": (-1e6, False, 1e6, "A"),
}
#: Largest scan (operating points x frequencies) the command line starts.
MAX_SCAN_CELLS = 20_000_000
#: Largest count of tentative actions ``bench projection`` accepts (``--n``, ``--oracle-n``).
MAX_BENCH_N = 10_000_000
#: Seeds the command line accepts where the library takes any unsigned 32-bit seed.
SEED_RANGE = (0, 2**32 - 1)


# ------------------------------------------------------- refusals, one line each
class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line: ``cisopt VERB: error: ...``."""

    def error(self, message: str) -> NoReturn:
        # "argument --steps: must be ..." (from a type function) -> "--steps must be ..."
        m = re.fullmatch(r"argument ([^:]+): (must .*)", message, flags=re.S)
        if m:
            message = f"{m.group(1)} {m.group(2)}"
        print(f"{self.prog}: error: {_one_line(message)}", file=sys.stderr)
        raise SystemExit(2)


def _one_line(message: object) -> str:
    return re.sub(r"\s*\n\s*", " ", str(message)).strip()


def _typed(check: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse ``type=``: ``check(text)``; a refusal names the option (see ``_Parser``)."""

    def parse(text: str) -> Any:
        try:
            return check(text)
        except InvalidParameterError as exc:
            raise argparse.ArgumentTypeError(str(exc).strip()) from None

    return parse


#: A number (its range is checked by the configuration it goes into).
_REAL = _typed(lambda t: parse_float("", t))
#: An integer (its range is checked by the configuration it goes into).
_INT = _typed(lambda t: parse_int("", t))
_SEED = _typed(lambda t: integer_in_range("", parse_int("", t), *SEED_RANGE))
_JOBS = _typed(lambda t: n_jobs("", parse_int("", t)))
_TAU = _typed(lambda t: finite_in_range("", parse_float("", t), 0.0, 1.0, lo_open=True,
                                        hi_open=True))


def _real_in(lo: float | None, hi: float | None, **kw: Any) -> Callable[[str], float]:
    return _typed(lambda t: finite_in_range("", parse_float("", t), lo, hi, **kw))


def _int_in(lo: int, hi: int) -> Callable[[str], int]:
    return _typed(lambda t: integer_in_range("", parse_int("", t), lo, hi))


def _check_point_value(field: str, value: Any, *, name: str | None = None,
                      where: str = "") -> float:
    """One coordinate of an operating point within :data:`POINT_RANGES` (named ``name``)."""
    lo, strict, hi, unit = POINT_RANGES[field]
    return finite_in_range(field if name is None else name, value, lo, hi, lo_open=strict,
                           unit=unit, where=where)


def _point(field: str) -> Callable[[str], float]:
    return _typed(lambda t: _check_point_value(field, parse_float("", t), name=""))


@contextlib.contextmanager
def _as_options(options: Mapping[str, str]) -> Iterator[None]:
    """Name a configuration field's refusal by the option that set it (``--noise``)."""
    try:
        yield
    except InvalidParameterError as exc:
        msg = str(exc)
        m = re.match(r"(\w+)(?: and (\w+))? ", msg)
        if m and m.group(1) in options and (m.group(2) is None or m.group(2) in options):
            head = options[m.group(1)]
            if m.group(2):
                head += f" and {options[m.group(2)]}"
            raise InvalidParameterError(head + msg[m.end() - 1:]) from None
        raise


def _image_file(name: str, path: str) -> Path:
    """An output image path with a suffix matplotlib can write."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffixes = tuple(f".{k}" for k in FigureCanvasBase.get_supported_filetypes())
    return output_file(name, path, suffixes=suffixes, sidecar=True)


# ---------------------------------------------------------------- helpers
def _add_system_option(p: argparse.ArgumentParser, *, default: str | None = "paper") -> None:
    from cisopt.model import SYSTEMS

    p.add_argument(
        "--system", default=default, choices=list(SYSTEMS), metavar="NAME",
        help=f"benchmark system preset: {', '.join(SYSTEMS)} (default "
        f"{default or 'the configured one, else paper'}; the README's Benchmark systems)",
    )


def _add_param_option(p: argparse.ArgumentParser) -> None:
    _add_system_option(p)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a system parameter of cisopt.model.VSCParams (after --system), e.g. "
        "Lg=0.01 (henries), kp_pll=5.63, feedforward=off, Rd=3; repeatable",
    )


def _add_model_option(p: argparse.ArgumentParser, what: str = "") -> None:
    p.add_argument("--model", help=f"region model file{what} (default: the one shipped for "
                   "--system)")


def _add_point_options(p: argparse.ArgumentParser, *, required: bool = False,
                       what: str = "of one point", measured: bool = False) -> None:
    vd_what = "measured " if measured else ""
    cur = "tentative " if measured else ""
    p.add_argument("--vd", type=_point("vd"), required=required,
                   help=f"{vd_what}PCC d-axis voltage (V, peak phase) {what}")
    p.add_argument("--id", type=_point("id"), required=required,
                   help=f"{cur}d-axis current (A) {what}")
    p.add_argument("--iq", type=_point("iq"), required=required,
                   help=f"{cur}q-axis current (A) {what}; write --iq=-8.7 when negative")


def _add_backend_options(p: argparse.ArgumentParser, *, default: str | None,
                         jobs_default: int | None) -> None:
    from cisopt.parallel import BACKENDS

    p.add_argument("--backend", choices=BACKENDS, default=default,
                   help="where the independent cells run: serial, joblib (one process per "
                   f"core) or ray (default {default or 'joblib'})")
    p.add_argument("--address", help="Ray cluster address (default: a local instance)")
    p.add_argument("--jobs", type=_JOBS, default=jobs_default,
                   help="joblib workers, a non-zero integer (default: all cores, -1)")


def _params(args: argparse.Namespace):
    from cisopt.model import system_params

    return system_params(getattr(args, "system", "paper"), args.param)


def read_operating_points(path: str | Path) -> tuple[list[dict[str, str]], list[str], np.ndarray]:
    """Read a CSV with columns ``vd,id,iq`` (others are kept).

    Returns ``(rows, fieldnames, ops)``. Refused with :class:`~cisopt.errors.InputFileError`
    naming the file and its line (1-based, the header is line 1): a missing
    or binary file, an empty file, a header without ``vd,id,iq``, with an
    empty or a duplicated column name, a row with more or fewer fields than
    the header, a header without rows, and a value that is not a plain
    decimal number (``1_50`` too, which Python's ``float()`` reads as 150) or
    outside :data:`POINT_RANGES`. Nothing is dropped.
    """
    path = input_file("--input", path)
    name = path.name
    data = path.read_bytes()
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputFileError(f"{name} must be a UTF-8 text CSV; got binary content "
                             f"(a NUL byte at offset {nul})")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{name} must be a UTF-8 text CSV; got binary content "
                             f"(byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    if not text.strip():
        raise InputFileError(f"{name} must start with a header line naming the columns "
                             "vd,id,iq (V, A, A); got an empty file")
    reader = csv.reader(io.StringIO(text, newline=""))
    rows: list[dict[str, str]] = []
    lines: list[int] = []
    try:
        fields = [f.strip() for f in next(reader)]
        for k, f in enumerate(fields):
            if not f:
                raise InputFileError(f"the header of {name} must name every column; got an "
                                     f"empty name for column {k + 1}")
            if f in fields[:k]:
                raise InputFileError(f"the header of {name} must name each column once; got "
                                     f"{f!r} twice")
        missing = [c for c in ("vd", "id", "iq") if c not in fields]
        if missing:
            raise InputFileError(
                f"the header of {name} must have the columns vd,id,iq (V, A, A); got "
                f"{','.join(fields)} (missing column(s) {', '.join(missing)})")
        for values in reader:
            if not values:  # a blank line
                continue
            if len(values) != len(fields):
                raise InputFileError(
                    f"line {reader.line_num} of {name} must have {len(fields)} fields "
                    f"({','.join(fields)}); got {len(values)}")
            rows.append(dict(zip(fields, values, strict=True)))
            lines.append(reader.line_num)
    except csv.Error as exc:
        raise InputFileError(f"{name} must be a valid CSV; got {exc} (line "
                             f"{reader.line_num})") from None
    if not rows:
        raise InputFileError(f"{name} must have at least one operating point after its header; "
                             "got none (no operating points, only a header)")
    ops = np.empty((len(rows), 3))
    for r, (row, line) in enumerate(zip(rows, lines, strict=True)):
        where = f"line {line} of {name}"
        for c, col in enumerate(("vd", "id", "iq")):
            raw = row[col]
            try:
                value = parse_float(col, raw)
            except InvalidParameterError:
                raise InputFileError(f"{col} must be a number ({where}); got {raw!r}") from None
            try:
                ops[r, c] = _check_point_value(col, value, where=where)
            except InvalidParameterError as exc:
                raise InputFileError(str(exc)) from None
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
    """Six significant digits: the human-readable print of a single point."""
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


def _exact(x: Any) -> str:
    """The shortest text that reads back as the identical float64 (files and JSON)."""
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    return str(x)


def _json_value(x: Any) -> Any:
    """:func:`_json_number` through dicts, lists and tuples (keys as text)."""
    if isinstance(x, dict):
        return {str(k): _json_value(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_value(v) for v in x]
    return None if x is None else _json_number(x)


def _json_number(x: Any) -> Any:
    """A JSON value: numbers as numbers (floats exactly, non-finite as null), text as text."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return str(x)


#: The progress callback of every verb (tqdm with ETA on a terminal, plain lines otherwise).
_Progress = Progress


# ------------------------------------------------------------------ verbs
def _load_region(args: argparse.Namespace, params):
    from cisopt.region import StabilityRegion, default_region_path

    path = args.model or default_region_path(params)
    return StabilityRegion.load(path, params)


def _check_model(args: argparse.Namespace) -> None:
    if getattr(args, "model", None) is not None:
        input_file("--model", args.model)


def _requirement_from_args(args: argparse.Namespace):
    """The :class:`~cisopt.model.StabilityRequirement` of ``--margin``/``--min-damping``.

    ``None`` when neither is given (plain stability); the values were range-checked by
    the parser.
    """
    from cisopt.model import StabilityRequirement

    sigma = getattr(args, "margin", None)
    zeta = getattr(args, "min_damping", None)
    if sigma is None and zeta is None:
        return None
    with _as_options({"sigma": "--margin", "zeta_min": "--min-damping"}):
        return StabilityRequirement(sigma=0.0 if sigma is None else sigma,
                                    zeta_min=0.0 if zeta is None else zeta)


def _requirement_flags(args: argparse.Namespace) -> str:
    """``"--margin"``, ``"--min-damping"`` or both, as given."""
    return " and ".join(o for o, v in (("--margin", getattr(args, "margin", None)),
                                       ("--min-damping", getattr(args, "min_damping", None)))
                        if v is not None)


def _label(ops, args, params):
    import inspect

    from cisopt.model import LABEL_METHODS, label

    # a method that takes a learned region (dnn2, or a plug-in's) gets --model and --tau
    takes = set(inspect.signature(LABEL_METHODS[args.method]).parameters)
    # a method that takes a requirement (eigen, or a plug-in's) gets --margin and --min-damping
    options: dict[str, Any] = {}
    requirement = _requirement_from_args(args)
    if requirement is not None:
        if "requirement" not in takes:
            raise InvalidParameterError(
                f"{_requirement_flags(args)} must come with a label method that takes a "
                f"stability requirement (eigen); got --method {args.method}, which cannot "
                f"express a decay-rate margin or a damping ratio")
        options["requirement"] = requirement
        if args.min_damping is not None and "damping" in takes:
            options["damping"] = True
    if "region" not in takes:
        if args.model is not None or args.tau is not None:
            opt = " and ".join(o for o, v in (("--model", args.model), ("--tau", args.tau))
                               if v is not None)
            raise InvalidParameterError(f"{opt} must come with a label method that takes a "
                                        f"region (dnn2); got --method {args.method}")
        return label(ops, args.method, params, **options)
    options["region"] = _load_region(args, params)
    if args.tau is not None:
        options["tau"] = args.tau
    return label(ops, args.method, params, **options)


def _check_points_args(args: argparse.Namespace) -> None:
    """``--input`` or all of ``--vd/--id/--iq``; ``--output`` only with ``--input``."""
    single = {"--vd": args.vd, "--id": args.id, "--iq": args.iq}
    if args.input is None:
        missing = [k for k, v in single.items() if v is None]
        if missing:
            raise InvalidParameterError(
                f"--input CSV or all of --vd, --id and --iq must be given; got neither "
                f"(missing {', '.join(missing)})")
        if args.output is not None:
            raise InvalidParameterError(
                f"--output must come with --input (a single point is printed); got "
                f"{args.output!r} without --input")
        return
    given = [k for k, v in single.items() if v is not None]
    if given:
        raise InvalidParameterError(f"--input must come alone, without --vd/--id/--iq; got "
                                    f"--input with {', '.join(given)}")
    input_file("--input", args.input)
    if args.output is not None:
        output_file("--output", args.output, sidecar=True)


def _points_from_args(args: argparse.Namespace):
    """``(rows, fields, ops)`` from ``--input`` or ``(None, None, ops)`` from --vd/--id/--iq."""
    if args.input is None:
        return None, None, np.array([[args.vd, args.id, args.iq]], dtype=float)
    return read_operating_points(args.input)


def _cmd_label(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar

    _check_points_args(args)
    if args.json and args.input is not None:
        raise InvalidParameterError("--json must come with a single point (--vd/--id/--iq); "
                                    "got --json with --input")
    _check_model(args)
    params = _params(args)
    requirement = _requirement_from_args(args)
    rows, fields, ops = _points_from_args(args)
    if rows is None:
        single = ops[0].tolist()
        res = _label(ops, args, params)
        cols = res.columns()
        if args.json:
            doc: dict[str, Any] = {k: _json_number(v[0]) for k, v in cols.items()}
            if requirement is not None:
                doc["requirement"] = requirement.to_dict()
            print(json.dumps(doc))
        else:
            out_of_domain = "in_domain" in cols and not cols["in_domain"][0]
            state = ("OUT OF DOMAIN (not admissible: the learned region was not trained "
                     "there)" if out_of_domain else "stable" if res.stable[0] else "UNSTABLE")
            if requirement is not None and not requirement.plain:
                state = ("stable with margin" if res.stable[0] else "NOT STABLE WITH MARGIN")
                state += f" (requirement: {requirement.describe()})"
            extra = ", ".join(
                f"{k} {_fmt(v[0])}" for k, v in cols.items()
                if k not in ("vd", "id", "iq", "stable", "margin")
            )
            unit = f" {res.margin_unit}" if res.margin_unit else ""
            print(
                f"vd={_fmt(single[0])} V id={_fmt(single[1])} A iq={_fmt(single[2])} A: "
                f"{state} by {args.method} (margin {_fmt(res.margin[0])}{unit}"
                + (f", {extra}" if extra else "")
                + ")"
            )
        return 0
    res = _label(ops, args, params)
    cols = res.columns()
    new = [k for k in cols if k not in ("vd", "id", "iq")]
    out_fields = fields + [k for k in new if k not in fields]
    for r, row in enumerate(rows):
        for k in new:
            row[k] = _exact(cols[k][r])
    out = Path(args.output) if args.output else None
    _write_csv(out, out_fields, rows)
    if out is not None:
        write_sidecar(
            out,
            build_manifest(
                kind="labels",
                config={"method": args.method, "input": str(args.input),
                        "model": str(args.model) if args.model else None,
                        "params": params.to_dict(),
                        "requirement": None if requirement is None else requirement.to_dict()},
            ),
        )
        n_st = int(res.stable.sum())
        by = args.method if requirement is None else f"{args.method} ({requirement.describe()})"
        _info(f"labelled {len(rows)} points by {by}: {n_st} stable, "
              f"{len(rows) - n_st} unstable -> {out}")
    return 0


def _check_grid(grid) -> None:
    """Refuse a scan grid outside :data:`POINT_RANGES`, at 0 Hz, or too large to run."""
    cells = 1.0
    for axis in ("vd", "id", "iq", "fp"):
        r = getattr(grid, axis)
        got = f"{r.start:g}:{r.stop:g}:{r.step:g}"
        if axis == "fp":
            lo, strict, hi, unit = 0.0, True, 1e6, "Hz"
        else:
            lo, strict, hi, unit = POINT_RANGES[axis]
        if not ((r.start > lo if strict else r.start >= lo) and r.stop <= hi):
            raise InvalidParameterError(
                f"--{axis} must be START:STOP:STEP with START {'>' if strict else '>='} {lo:g} "
                f"and STOP <= {hi:g} ({unit}); got {got}")
        cells *= math.floor((r.stop - r.start) / r.step + 1e-9) + 1
    if not cells <= MAX_SCAN_CELLS:
        raise InvalidParameterError(
            f"the scan grid (--grid, --vd, --id, --iq, --fp) must have at most "
            f"{MAX_SCAN_CELLS} operating points x frequencies; got {cells:.4g}")


def _cmd_scan(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest
    from cisopt.model import get_grid, run_scan, save_scan, scan_config

    output_file("--output", args.output, suffixes=(".npz", ".csv"),
                sidecar=Path(args.output).suffix.lower() == ".csv")
    params = _params(args)
    grid = get_grid(args.grid).with_axes(vd=args.vd, id=args.id, iq=args.iq, fp=args.fp)
    _check_grid(grid)
    ops = grid.operating_points()
    f = grid.frequencies()
    _info(f"scan: {ops.shape[0]} operating points x {f.size} frequencies "
          f"(grid {args.grid}: {grid.to_dict()})")
    requirement = _requirement_from_args(args)
    t0 = time.perf_counter()
    manifest = build_manifest(kind="scan", config=scan_config(grid, params, args.impedance,
                                                              requirement))
    res = run_scan(grid, params, impedance_method=args.impedance, requirement=requirement,
                   progress=_Progress("impedance"), manifest=manifest, backend=args.backend,
                   address=args.address, n_jobs=args.jobs)
    path = save_scan(res, args.output)
    n_st = int(res.stable_eigen.sum())
    # the GNC judges plain stability: compare it with the plain eigenvalue labels
    agree = float(((res.margin_eigen > 0.0) == res.stable_gnc).mean())
    by = "" if requirement is None else f" with {requirement.describe()}"
    _info(
        f"wrote {path}: {res.ops.shape[0]} points ({n_st} stable{by} by eigenvalues, "
        f"GNC agreement {100 * agree:.2f} %) in {time.perf_counter() - t0:.1f} s")
    return 0


def _cmd_train_region(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest
    from cisopt.region import RegionTrainConfig, train_region

    out = output_file("--output", args.output)
    if args.config:
        input_file("--config", args.config)
    params = _params(args)
    import dataclasses

    cfg = RegionTrainConfig.from_toml(args.config) if args.config else RegionTrainConfig()
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed)
    changes = {k: v for k, v in (("margin", args.margin), ("min_damping", args.min_damping),
                                 ("grid_uncertainty", args.grid)) if v is not None}
    if changes and not args.config:
        # margins and grid ranges are eigenvalue statements: the paper's DNN1-GNC labels
        # cannot express them, so its scan and DNN1 are skipped (a config may keep them)
        changes["train_dnn1"] = False
    cfg = RegionTrainConfig.from_dict({**cfg.to_dict(), **changes}) if changes else cfg
    t0 = time.perf_counter()
    if cfg.grid_uncertainty == "adaptive":
        from cisopt.region import train_adaptive_region

        train = train_adaptive_region
    else:
        train = train_region
    # the labels, the calibration of tau, the falsification and the evaluation report no
    # progress: a heartbeat says what runs and for how long between the bars
    with heartbeat("train-region", "labels" if not cfg.train_dnn1 else "scan") as hb:
        def bar(label: str) -> Progress:
            hb.phase = label
            return Progress(label, on_done=lambda: setattr(
                hb, "phase", _TRAIN_REGION_NEXT.get(label, f"after {label}")))

        region = train(cfg, params, log=_info, progress_factory=bar)
    region.metadata["manifest"] = build_manifest(kind="region", config=cfg.to_dict(),
                                                 seed=cfg.seed)
    region.save(out)
    _print_region_metrics(region)
    _info(f"wrote {out} in {time.perf_counter() - t0:.1f} s")
    return 0


#: What train-region runs after each of its progress bars (the heartbeat's text).
_TRAIN_REGION_NEXT = {"scan": "DNN1", "DNN1": "labels", "labels": "DNN2",
                      "DNN2": "calibration of tau, falsification and evaluation"}


def _print_region_metrics(region) -> None:
    from cisopt.region import metrics_lines

    for line in metrics_lines(region):
        print(line)


def _cmd_region(args: argparse.Namespace) -> int:
    _check_model(args)
    if args.plot:
        _image_file("--plot", args.plot)
    if args.roc:
        _image_file("--roc", args.roc)
    if args.grid_plot:
        _image_file("--grid-plot", args.grid_plot)
    if args.scan:
        input_file("--scan", args.scan)
    if args.cert_plot:
        _image_file("--cert-plot", args.cert_plot)
        if not args.certificate:
            raise InvalidParameterError("--cert-plot must come with --certificate; got "
                                        "--cert-plot without --certificate")
    if args.certificate and args.certificate != "shipped":
        input_file("--certificate", args.certificate)
    if not args.plot and (args.scan or args.projections is not None):
        opt = "--scan" if args.scan else "--projections"
        raise InvalidParameterError(f"{opt} must come with --plot (it draws on the slices); "
                                    f"got {opt} without --plot")
    params = _params(args)
    region = _load_region(args, params)
    _print_region_metrics(region)
    if args.plot:
        from cisopt.model import load_scan
        from cisopt.projection import slice_projections
        from cisopt.region.plot import plot_slices

        scan_ops = load_scan(args.scan).ops if args.scan else None
        projections = None
        if args.projections is not None:
            projections = slice_projections(region, args.vd, args.projections or None)
        path = plot_slices(region, args.plot, args.vd, scan_ops=scan_ops,
                           projections=projections)
        _info(f"wrote {path}")
    if args.margin is not None:
        from cisopt.model import GroundTruth, StabilityRequirement
        from cisopt.region import RegionTrainConfig, evaluation_set

        cfg = RegionTrainConfig.from_dict(region.metadata.get("config", {}))
        req = StabilityRequirement(args.margin)
        ops, truth = evaluation_set(cfg, region.params,
                                    truth=GroundTruth(region.params, req))
        admitted = region.is_safe(ops)
        missing = admitted & ~truth.ok
        print(f"against {req.describe()} ({len(ops)} held-out points, nominal grid): the "
              f"model admits {int(admitted.sum())}, of which {int(missing.sum())} "
              f"({100 * missing.sum() / max(admitted.sum(), 1):.2f} %) miss the margin; "
              f"smallest true margin of an admitted point "
              f"{float(truth.margin[admitted].min()) if admitted.any() else float('nan'):.4f} "
              "1/s")
    if args.grid_plot:
        from cisopt.region import default_region_path, load_region
        from cisopt.region.plot import plot_grid_dependence

        regions = {"this model": region}
        for kind in ("robust", "adaptive"):
            path = default_region_path(kind=kind)
            if path.is_file() and str(path) != str(args.model or ""):
                regions[kind] = load_region(path)
        path = plot_grid_dependence(args.grid_plot, region.params, regions=regions)
        _info(f"wrote {path}")
    if args.certificate:
        from cisopt.region import Certificate, load_default_certificate, region_vs_certificate

        cert = (load_default_certificate(region.params) if args.certificate == "shipped"
                else Certificate.load(args.certificate))
        c = region_vs_certificate(region, cert)
        print(f"certificate {cert.sha256[:12]} (margin {cert.sigma:g} 1/s), {c['n']} uniform "
              f"points (seed {c['seed']}): learned S_tau {100 * c['learned']:.2f} %, "
              f"certified {100 * c['certified']:.2f} %, truly stable {100 * c['true']:.2f} % of "
              f"the box; {100 * c['learned_certified']:.2f} % of S_tau is certified, "
              f"{100 * c['certified_not_learned']:.2f} % of the certified volume lies outside "
              f"S_tau; {100 * c['learned_unstable']:.3f} % of S_tau is truly unstable, "
              f"{int(c['certified_unstable'])} certified points are")
        if args.cert_plot:
            from cisopt.region.plot import plot_certificate_slices

            path = plot_certificate_slices(cert, args.cert_plot, args.vd, region=region)
            _info(f"wrote {path}")
    if args.roc:
        from cisopt.region import RegionTrainConfig, evaluation_set
        from cisopt.region.plot import plot_roc_pr

        cfg = RegionTrainConfig.from_dict(region.metadata.get("config", {}))
        ops, truth = evaluation_set(cfg, region.params)
        path = plot_roc_pr(truth.stable, region.probability(ops), args.roc, tau=region.tau)
        _info(f"wrote {path}")
    return 0


def _cmd_certify(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.model import eigen_stability
    from cisopt.region import certify_region

    output_file("--output", args.output, suffixes=(".npz",), sidecar=True)
    params = _params(args)
    dom = ((args.vd_range[0], args.vd_range[1]), (args.id_range[0], args.id_range[1]),
           (args.iq_range[0], args.iq_range[1]))
    for name, (lo, hi) in zip(("--vd-range", "--id-range", "--iq-range"), dom, strict=True):
        if not hi > lo:
            raise InvalidParameterError(f"{name} must be LO HI with HI > LO; got {lo} {hi}")
    if dom[0][0] <= 0:
        raise InvalidParameterError(f"--vd-range must lie above 0 V; got {dom[0][0]}")
    min_width = (args.min_width_vd, args.min_width, args.min_width)
    label = args.system + (f" {' '.join(args.param)}" if args.param else "")
    _info(f"certify: system {label}, margin {args.margin} 1/s over vd {dom[0]} V, "
          f"id {dom[1]} A, iq {dom[2]} A; cells down to {min_width[0]} V x {min_width[1]} A")
    t0 = time.perf_counter()
    cert = certify_region(params, sigma=args.margin, domain=dom, min_width=min_width,
                          verify=not args.no_verify, backend=args.backend,
                          n_jobs=args.jobs if args.jobs is not None else -1,
                          progress=_Progress("volume decided (1e-4)"))
    seconds = time.perf_counter() - t0
    sh = cert.shares()
    rng = np.random.default_rng(args.seed)
    n = args.truth_samples
    lo = np.array([d[0] for d in dom])
    hi = np.array([d[1] for d in dom])
    truth = None
    if n:
        pts = lo + (hi - lo) * rng.random((n, 3))
        truth = float((eigen_stability(pts, params).margin > args.margin).mean())
    cert.metadata["true_stable_share"] = truth
    cert.metadata["truth_samples"] = n
    sha = cert.save(args.output)
    write_sidecar(args.output, build_manifest(kind="certificate", seed=args.seed, config={
        "system": args.system, "params": params.to_dict(), "sigma": args.margin,
        "domain": dom, "min_width": min_width, "verified": not args.no_verify,
        "backend": args.backend, "sha256": sha, "shares": sh, "true_stable_share": truth}))
    size = Path(args.output).stat().st_size
    _info(f"wrote {args.output}: {cert.n_cells} cells ({cert.boxes_lo.shape[0]} merged stable "
          f"boxes), {size / 1e6:.1f} MB, in {seconds:.0f} s")
    print(f"certified stable {100 * sh['stable']:.2f} %, certified unstable "
          f"{100 * sh['unstable']:.2f} %, unknown {100 * sh['unknown']:.2f} % of the box")
    if truth is not None:
        print(f"true stable share (eigenvalues at {n} random points, seed {args.seed}) "
              f"{100 * truth:.2f} %: certified / true stable = "
              f"{100 * sh['stable'] / truth:.1f} %")
    if args.no_verify:
        _log.warning("--no-verify: float64 verdicts only, not a proof")
    return 0


def _cmd_project(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.projection import Status, make_projector

    _check_points_args(args)
    _check_model(args)
    params = _params(args)
    rows_in, _, ops = _points_from_args(args)
    region = _load_region(args, params)
    proj = make_projector(args.method, region=region, tau=args.tau)
    results = []
    for k in range(ops.shape[0]):
        t0 = time.perf_counter()
        r = proj.project_currents(ops[k : k + 1])
        results.append((r, time.perf_counter() - t0))
    if rows_in is None:
        r, dt = results[0]
        vd, id_raw, iq_raw = ops[0]
        reason = r.reason[0]
        print(f"{args.method}: ({_fmt(id_raw)}, {_fmt(iq_raw)}) A -> ({_fmt(r.op[0, 1])}, "
              f"{_fmt(r.op[0, 2])}) A at vd={_fmt(vd)} V: {Status(r.status[0]).name.lower()}, "
              f"moved {_fmt(r.distance[0])} A, {int(r.evals[0])} evaluations, "
              f"{dt * 1e6:.1f} us" + (f" ({reason})" if reason else ""))
        return 0
    out_rows = []
    for k, (r, dt) in enumerate(results):
        out_rows.append({
            "vd": _exact(ops[k, 0]), "id_raw": _exact(ops[k, 1]), "iq_raw": _exact(ops[k, 2]),
            "id": _exact(r.op[0, 1]), "iq": _exact(r.op[0, 2]),
            "status": Status(r.status[0]).name.lower(), "distance": _exact(r.distance[0]),
            "evals": str(int(r.evals[0])), "time_us": f"{dt * 1e6:.1f}",
            "reason": r.reason[0],
        })
    fields = ["vd", "id_raw", "iq_raw", "id", "iq", "status", "distance", "evals", "time_us",
              "reason"]
    out = Path(args.output) if args.output else None
    _write_csv(out, fields, out_rows)
    if out is not None:
        write_sidecar(out, build_manifest(kind="projection", config={
            "method": args.method, "tau": proj.tau, "input": str(args.input),
            "model": str(args.model) if args.model else None, "params": params.to_dict()}))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.model import OperatingLimits
    from cisopt.projection import bench_projection, format_table, rows_to_dicts

    out = output_file("--output", args.output, sidecar=True) if args.output else None
    _check_model(args)
    params = _params(args)
    region = _load_region(args, params)
    if args.methods is None:
        from cisopt.projection import PROJECTORS, Guarantee
        from cisopt.region import CertificateFileError, load_default_certificate

        try:
            load_default_certificate(region.params)
            shipped = True
        except CertificateFileError:
            shipped = False
        args.methods = [m for m in PROJECTORS
                        if shipped or PROJECTORS[m].guarantee is not Guarantee.CERTIFIED]
        if not shipped:
            _info("no certificate is shipped for these parameters: the certified projectors "
                  "are left out (cisopt certify makes one)")
    t0 = time.perf_counter()
    rows = bench_projection(n=args.n, seed=args.seed, methods=tuple(args.methods),
                            oracle_n=args.oracle_n, region=region,
                            progress=_Progress("methods"), multistart=args.multistart,
                            batch=args.batch)
    print(format_table(rows))
    c_rows = {}
    for m in ("bisection", "qp"):
        if m not in args.methods or args.no_c:
            continue
        from cisopt.projection import bench_c_filter, format_c_row, make_projector

        # the qp's C is the dense network's only (its SQP needs the Hessian)
        c_rows[m] = bench_c_filter(make_projector(m, region=region), n=args.n, seed=args.seed,
                                   **({"networks": ("dense",)} if m == "qp" else {}))
        print("\n" + format_c_row(c_rows[m], m))
    lim = OperatingLimits()
    print(f"\n{args.n} tentative actions over the action box, vd in [{lim.v_min:g}, "
          f"{lim.v_max:g}] V, seed "
          f"{args.seed}; the oracle on the first {min(args.n, args.oracle_n)}; "
          f"{time.perf_counter() - t0:.1f} s")
    if out is not None:
        doc = rows_to_dicts(rows)
        from dataclasses import asdict

        doc += [{"method": f"{m} (C filter)", **asdict(row)} for m, row in c_rows.items()
                if row is not None]
        out.write_text(json.dumps(doc, indent=2) + "\n")
        write_sidecar(out, build_manifest(kind="bench-projection", seed=args.seed, config={
            "n": args.n, "methods": list(args.methods), "oracle_n": args.oracle_n,
            "multistart": args.multistart, "batch": args.batch, "params": params.to_dict()}))
    return 0


def _cmd_bench_grid(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.projection import bench_grid, format_grid_table, grid_rows_as_dicts
    from cisopt.region import REGION_KINDS, default_region_path, load_region

    out = output_file("--output", args.output, sidecar=True) if args.output else None
    regions = {}
    for kind in REGION_KINDS:
        path = default_region_path(kind=kind)
        if path.is_file():
            regions[kind] = load_region(path)
    t0 = time.perf_counter()
    rows = bench_grid(regions, n=args.n, seed=args.seed, method=args.method)
    print(format_grid_table(rows))
    print(f"\n{args.n} uniform tentative points of the domain, projected by {args.method}, "
          f"labelled by eigenvalues of each grid (worst over Rg in {{0, 0.5}} Ohm): share "
          f"truly unstable; seed {args.seed}; {time.perf_counter() - t0:.1f} s")
    if out is not None:
        out.write_text(json.dumps(grid_rows_as_dicts(rows), indent=2) + "\n")
        write_sidecar(out, build_manifest(kind="bench-grid", seed=args.seed, config={
            "n": args.n, "method": args.method,
            "regions": {k: r.sha256 for k, r in regions.items()}}))
    return 0


#: AgentConfig fields and the train-agent options that set them.
_AGENT_OPTIONS = {"projector": "--projector", "steps": "--steps", "seed": "--seed",
                  "gamma": "--gamma", "noise_sigma0": "--noise",
                  "learning_rate": "--learning-rate", "region_penalty": "--region-penalty",
                  "system": "--system", "region": "--model", "p_only": "--p-only",
                  "scenario": "--scenario", "knowledge": "--knowledge",
                  "algorithm": "--algorithm", "cost_limit": "--cost-limit",
                  "lagrangian_lr": "--lagrangian-lr", "multiplier": "--multiplier",
                  "pid_gains": "--pid-gains", "recipe": "--recipe", "hidden": "--hidden",
                  "batch_size": "--batch-size", "train_freq": "--train-freq"}


def _cmd_train_agent(args: argparse.Namespace) -> int:
    output_dir("--output", args.output)
    _check_model(args)
    from cisopt.agents import AgentConfig, train_agent, train_seeds
    from cisopt.validate import parse_seeds

    seeds = parse_seeds("--seeds", args.seeds) if args.seeds is not None else None
    if seeds is not None and args.seed is not None:
        raise InvalidParameterError("--seed and --seeds: give one (--seeds 0-4 trains five "
                                    "runs, --seed 3 one)")
    with _as_options(_AGENT_OPTIONS):
        # the recipe's fields, then every option given explicitly over them
        cfg = AgentConfig.from_recipe(
            args.recipe, projector=args.projector, steps=args.steps,
            seed=args.seed if args.seed is not None else 0,
            p_only=args.p_only, gamma=args.gamma, noise_sigma0=args.noise,
            region_penalty=args.region_penalty, system=args.system,
            region=args.model, scenario=args.scenario,
            knowledge=args.knowledge, algorithm=args.algorithm,
            **{k: v for k, v in (("cost_limit", args.cost_limit),
                                 ("lagrangian_lr", args.lagrangian_lr),
                                 ("multiplier", args.multiplier),
                                 ("pid_gains", args.pid_gains),
                                 ("learning_rate", args.learning_rate),
                                 ("hidden", args.hidden),
                                 ("batch_size", args.batch_size),
                                 ("train_freq", args.train_freq))
               if v is not None})
    lagrangian = cfg.algorithm == "td3-lagrangian"
    for flag, value in (("--cost-limit", args.cost_limit),
                        ("--lagrangian-lr", args.lagrangian_lr),
                        ("--multiplier", args.multiplier), ("--pid-gains", args.pid_gains)):
        if value is not None and not lagrangian:
            raise InvalidParameterError(f"{flag} sets td3-lagrangian's multiplier; give it "
                                        "with --algorithm td3-lagrangian")
    for flag, value, rule in (("--pid-gains", args.pid_gains, "pid"),
                              ("--lagrangian-lr", args.lagrangian_lr, "dual-ascent")):
        if value is not None and lagrangian and cfg.multiplier != rule:
            raise InvalidParameterError(f"{flag} is the {rule} multiplier's; give it with "
                                        f"--multiplier {rule} (got {cfg.multiplier})")
    t0 = time.perf_counter()
    if seeds is not None:
        from cisopt.parallel import check_backend

        check_backend(args.backend)
        res = train_seeds(cfg, seeds, args.output, backend=args.backend,
                          n_jobs=-1 if args.jobs is None else args.jobs,
                          address=args.address, progress=_Progress("seeds"))
        extra = " last-10 cost | final lambda |" if lagrangian else ""
        print("| seed | episodes | train (s) | truly unstable steps | collapses | "
              "last-10 return | last-10 max abs df (Hz) |" + extra)
        print("|---|---|---|---|---|---|---|" + "---|" * (2 if lagrangian else 0))
        for r in res:
            tail = (f" {r['last10_cost']:.2f} | {r['lagrange_multiplier']:.4g} |"
                    if lagrangian else "")
            print(f"| {r['seed']} | {r['episodes']} | {r['train_seconds']:.0f} | "
                  f"{r['truly_unstable_steps']} | {r['collapses']} | "
                  f"{r['last10_return']:.3f} | {r['last10_max_abs_df']:.3f} |" + tail)
        _info(f"wrote {len(res)} runs to {args.output}/seed-<k>/ (policy.npz: what compare "
              f"loads; model.zip, training_log.csv, manifest.json) in "
              f"{time.perf_counter() - t0:.1f} s")
        return 0
    model, rows = train_agent(cfg, args.output, progress=_Progress("steps"))
    last = rows[-10:]
    if last:
        print(f"{len(rows)} episodes; last {len(last)}: return "
              f"{np.mean([r['return'] for r in last]):.3f}, max |df| "
              f"{np.mean([r['max_abs_df'] for r in last]):.3f} Hz, mean |df| "
              f"{np.mean([r['mean_abs_df'] for r in last]):.3f} Hz; truly unstable steps "
              f"{sum(r['truly_unstable_steps'] for r in rows)}, collapses "
              f"{sum(r['collapses'] for r in rows)}")
        if lagrangian:
            print(f"cost (own region model and limits): last {len(last)} episodes "
                  f"{np.mean([r['cost'] for r in last]):.2f} per episode (budget "
                  f"{cfg.cost_limit:g}); final lambda {model.lagrange_multiplier:.4g}")
    _info(f"wrote {args.output}/policy.npz (the actor: what compare loads), model.zip, "
          f"training_log.csv, manifest.json in {time.perf_counter() - t0:.1f} s")
    return 0


#: CompareConfig fields and the compare options that set them.
_COMPARE_OPTIONS = {"controllers": "--controllers", "episodes": "--episodes", "seed": "--seed",
                    "seed_design": "--seed-design", "agent_seeds": "--agent-seeds",
                    "backend": "--backend", "address": "--address", "n_jobs": "--jobs",
                    "system": "--system", "region": "--model", "scenario": "--scenario",
                    "margin": "--margin"}


def _cmd_compare(args: argparse.Namespace) -> int:
    from cisopt.benchmark import QUICK, CompareConfig, compare, with_overrides
    from cisopt.validate import parse_seeds

    output_dir("--output", args.output)
    if args.config:
        input_file("--config", args.config)
    _check_model(args)
    # the scenario is set when the config is built: it picks the default controllers
    first = {k: v for k, v in (("scenario", args.scenario), ("margin", args.margin))
             if v is not None}
    # (a TOML file's own errors name its fields; the flags are checked by argparse)
    base = (CompareConfig.from_toml(args.config, **first) if args.config
            else CompareConfig(**first))
    if args.quick:
        base = with_overrides(base, **QUICK)
    with _as_options(_COMPARE_OPTIONS):
        crossed = None
        if args.cross and not args.controllers:
            from cisopt.benchmark import crossed_controllers

            crossed = crossed_controllers()
        cfg = with_overrides(
            base, controllers=tuple(args.controllers) if args.controllers else crossed,
            episodes=args.episodes, seed=args.seed, backend=args.backend,
            address=args.address, n_jobs=args.jobs, system=args.system, region=args.model,
            seed_design=args.seed_design,
            agent_seeds=parse_seeds("--agent-seeds", args.agent_seeds)
            if args.agent_seeds is not None else None)
    if args.no_figures:
        cfg = with_overrides(cfg, figures=False)
    _info(f"compare: {len(cfg.controllers)} controllers x {cfg.episodes} episodes of "
          f"{cfg.episode_steps} steps (seeds {cfg.seed}-{cfg.seed + cfg.episodes - 1}), "
          f"scenario {cfg.scenario}, backend {cfg.backend}")
    t0 = time.perf_counter()
    res = compare(cfg, progress=Progress("episodes"))
    with heartbeat("compare", "writing the results" + (" and the figures" if cfg.figures
                                                       else "")):
        files = res.save(args.output)
    print(res.table(args.format))
    if args.format in ("table", "markdown"):
        for note in res.notes():
            print(f"note: {note}")
    else:  # csv and json stay parseable: the notes go to stderr (json has them too)
        for note in res.notes():
            _info(f"note: {note}")
    _info(f"wrote {len(files)} files to {args.output}/ ({', '.join(f.name for f in files)}); "
          f"wall time {time.perf_counter() - t0:.1f} s (episodes {res.wall_time:.1f} s)")
    return 0


#: The counterfactual run's keywords and the compare-projectors options that set them.
_COMPARE_PROJECTORS_OPTIONS = {"reference": "--reference", "controllers": "--reference",
                               "projectors": "--projectors", "episodes": "--episodes",
                               "episode_steps": "--steps", "seed": "--seed",
                               "backend": "--backend", "address": "--address",
                               "n_jobs": "--jobs", "system": "--system",
                               "scenario": "--scenario", "region": "--model", "tol": "--tol"}


def _cmd_compare_projectors(args: argparse.Namespace) -> int:
    from cisopt.benchmark import DEFAULT_PROJECTORS, QUICK_COUNTERFACTUAL, counterfactual

    output_dir("--output", args.output)
    _check_model(args)
    projectors = DEFAULT_PROJECTORS
    if args.projectors is not None:
        projectors = tuple(p.strip() for p in args.projectors.split(",") if p.strip())
    sizes = dict(QUICK_COUNTERFACTUAL) if args.quick else {}
    for key, value in (("episodes", args.episodes), ("episode_steps", args.steps)):
        if value is not None:
            sizes[key] = value
    kw = {k: v for k, v in (("seed", args.seed), ("backend", args.backend),
                            ("address", args.address), ("n_jobs", args.jobs),
                            ("system", args.system), ("scenario", args.scenario),
                            ("region", args.model), ("tol", args.tol)) if v is not None}
    n_ep = sizes.get("episodes", 20)
    _info(f"compare-projectors: {args.reference} decides what executes; "
          f"{', '.join(projectors)} project its raw actions counterfactually; {n_ep} episodes "
          f"of {sizes.get('episode_steps', 50)} steps (seeds from {kw.get('seed', 1000)})")
    t0 = time.perf_counter()
    with _as_options(_COMPARE_PROJECTORS_OPTIONS):
        res = counterfactual(args.reference, projectors, **sizes, **kw,
                             progress=Progress("episodes"))
    files = res.save(args.output)
    print(_counterfactual_text(res, args.format))
    _info(f"wrote {len(files)} files to {args.output}/ ({', '.join(f.name for f in files)}); "
          f"wall time {time.perf_counter() - t0:.1f} s (episodes {res.wall_time:.1f} s)")
    return 0


def _counterfactual_text(res, fmt: str) -> str:
    """compare-projectors' tables in ``--format`` (markdown: ``res.table()``)."""
    if fmt == "markdown":
        return res.table()
    if fmt == "table":
        return _markdown_to_text(res.table())
    if fmt == "json":
        return json.dumps(_json_value({"summary": res.summary,
                                       "disagreement": res.disagreement}),
                          indent=2, allow_nan=False)
    fh = io.StringIO()
    w = csv.DictWriter(fh, fieldnames=list(res.summary[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(res.summary)
    return fh.getvalue().rstrip("\n")


#: What ``--format`` prints (those of ``CompareResult.table``).
_FORMATS = ("table", "markdown", "csv", "json")


def _md_cells(line: str) -> list[str]:
    """The cells of one Markdown table row (a backslash-escaped pipe is a pipe in a cell)."""
    cells, cur, k, body = [], [], 0, line.strip()[1:]
    while k < len(body):
        if body.startswith("\\|", k):
            cur.append("|")
            k += 2
        elif body[k] == "|":
            cells.append("".join(cur).strip())
            cur = []
            k += 1
        else:
            cur.append(body[k])
            k += 1
    return cells


def _markdown_to_text(text: str) -> str:
    """Every Markdown table of ``text`` as a fixed-width table; other lines as they are.

    For a terminal: no escaped pipes, columns aligned. Wide tables stay wide
    (one column per Markdown column); ``compare``'s ``--format table`` picks
    the key columns of its summary instead.
    """
    out: list[str] = []
    block: list[str] = []

    def flush() -> None:
        if block:
            rows = [_md_cells(b) for b in block if not set(b.strip()) <= set("|-: ")]
            widths = [max(len(r[k]) if k < len(r) else 0 for r in rows)
                      for k in range(len(rows[0]))]
            for k, r in enumerate(rows):
                out.append("  ".join(x.ljust(w) for x, w in zip(r, widths, strict=False)).rstrip())
                if k == 0:
                    out.append("  ".join("-" * w for w in widths))
            block.clear()

    for line in text.splitlines():
        if line.lstrip().startswith("|"):
            block.append(line)
            continue
        flush()
        out.append(line)
    flush()
    return "\n".join(out)


def _add_format_option(p: argparse.ArgumentParser, what: str, *, default: str = "table",
                       table: str = "fixed-width, the key columns") -> None:
    p.add_argument("--format", choices=_FORMATS, default=default,
                   help=f"how {what} prints on stdout (default {default}): table ({table}), "
                   "markdown (every column, the README's tables), csv or json (the whole "
                   "summary; non-finite numbers as null)")


def _growth_text(rate: float, seconds: float) -> str:
    """The fitted growth rate, or why there is none."""
    if math.isfinite(rate):
        return f"fitted growth rate {rate:+.4f} 1/s over {seconds:g} s"
    if math.isnan(rate):
        return (f"no growth rate fitted over {seconds:g} s (the run is too short: the fit "
                "needs two 50 ms envelope windows in its second half, --seconds 0.2 or more)")
    return (f"no growth rate fitted over {seconds:g} s (the current deviation vanished: "
            "nothing to fit)")


def _cmd_simulate(args: argparse.Namespace) -> int:
    if args.plot:
        _image_file("--plot", args.plot)
    from cisopt.model import eigen_stability, simulate
    from cisopt.model.plot import plot_simulation

    params = _params(args)
    op = (args.vd, args.id, args.iq)
    with _as_options({"seconds": "--seconds", "kick": "--kick", "angle_kick": "--angle-kick"}):
        res = simulate(op, args.seconds, params, kick=args.kick, angle_kick=args.angle_kick)
    eig = eigen_stability([op], params)
    print(f"(vd, id, iq) = ({args.vd:g} V, {args.id:g} A, {args.iq:g} A): "
          f"{_growth_text(res.growth_rate, args.seconds)}; rightmost eigenvalue real part "
          f"{-eig.margin[0]:+.4f} 1/s ({eig.critical_hz[0]:.2f} Hz) -> "
          f"{'STABLE' if eig.stable[0] else 'UNSTABLE'}; peak modulation "
          f"{res.modulation_peak:.2f} of Vdc/sqrt(3)"
          + (" (a real converter would saturate)" if res.modulation_peak > 1 else ""))
    if args.plot:
        plot_simulation({"simulation": res}, args.plot, params=params)
        from cisopt.manifest import build_manifest, write_sidecar

        write_sidecar(args.plot, build_manifest(kind="simulation", config={
            "op": op, "seconds": args.seconds, "kick": args.kick, "angle_kick": args.angle_kick,
            "params": params.to_dict()}))
        _info(f"wrote {args.plot}")
    return 0


# ----------------------------------------------------------------- parser
def _parser_compare(sub) -> None:
    from cisopt.benchmark import CONTROLLERS, DEFAULT_CONTROLLERS
    from cisopt.envs import SCENARIOS

    p = sub.add_parser(
        "compare",
        help="the benchmark: every controller and safety filter on the same scenarios",
        description="Run every controller (no ESS, droop, droop + filter, TD3 without a "
        "stability filter, Safe-TD3 with each projector, the eigenvalue-oracle filter, the "
        "clairvoyant MPC bound, and any plug-in controller) over the seeded evaluation "
        "episodes; print the summary table and write results.csv, summary.csv, summary.json, "
        "manifest.json and the figures.",
    )
    p.add_argument("--controllers", nargs="+", choices=list(CONTROLLERS), metavar="NAME",
                   help=f"controllers to run, of: {', '.join(CONTROLLERS)} (default: the "
                   f"{len(DEFAULT_CONTROLLERS)} of the nominal table; with another --scenario, "
                   "the filters under an uncertain grid)")
    p.add_argument("--scenario", choices=list(SCENARIOS),
                   help="grid scenario: nominal (default), uncertain-grid (Lg, Rg drawn per "
                   "episode), line-trip (the grid weakens by a step), drift (slow change)")
    p.add_argument("--margin", type=_real_in(0.0, 1e4, hi_open=True, unit="1/s"),
                   metavar="SIGMA", help="count executed points whose true margin -max "
                   "Re(lambda) is below SIGMA 1/s (default 0: plain stability)")
    p.add_argument("--episodes", type=_INT, help="evaluation episodes (default 20)")
    p.add_argument("--seed", type=_INT, help="seed of episode 0 (default 1000)")
    p.add_argument("--seed-design", choices=("split", "crossed"), default=None,
                   help="how an agent's training seeds share the episodes: split (default: "
                   "episode k is played by seed number k %% S, the run's cost does not grow "
                   "with S) or crossed (every seed plays every episode, S times the cells)")
    p.add_argument("--cross", action="store_true",
                   help="the crossed comparison: every agent behind every filter "
                   "(td3-limits, safe-td3-bisection, -nlp, -qp x limits, bisection, nlp, qp, "
                   "safety-layer, oracle; names <agent>@<filter>), with an agents x filters "
                   "table; "
                   "--controllers NAME@FILTER ... picks others")
    p.add_argument("--agent-seeds", metavar="SEEDS",
                   help="training seeds of the agents to run, e.g. 0-2 (default: all shipped)")
    p.add_argument("--output", default="compare-results",
                   help="output folder (default ./compare-results)")
    p.add_argument("--config", help="TOML file with a [compare] table (CompareConfig fields)")
    p.add_argument("--quick", action="store_true", help="a small run: 2 episodes of 10 steps")
    _add_backend_options(p, default=None, jobs_default=None)
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    _add_format_option(p, "the summary")
    _add_system_option(p, default=None)
    _add_model_option(p)
    p.set_defaults(func=_cmd_compare)


def _parser_compare_projectors(sub) -> None:
    from cisopt.benchmark import CONTROLLERS, DEFAULT_PROJECTORS, DISAGREEMENT_TOL
    from cisopt.envs import SCENARIOS
    from cisopt.projection import PROJECTORS

    p = sub.add_parser(
        "compare-projectors",
        help="every projector on the SAME raw actions at the SAME states (counterfactual)",
        description="Run one reference controller behind its own safety filter over the "
        "seeded evaluation episodes (those of compare); at every step hand its tentative "
        "action, at the state its filter sees, to every listed projector's filter. Only the "
        "reference's filter decides what executes: the other outputs are counterfactual, "
        "judged by the true grid's eigenvalues but never fed back. Prints the per-projector "
        "table and the pairwise disagreement; writes results.csv, rollout.csv, summary.csv, "
        "disagreement.csv, summary.json and manifest.json.",
    )
    p.add_argument("--reference", default="safe-td3-bisection", choices=list(CONTROLLERS),
                   metavar="NAME", help="the controller whose rollout it is and whose filter "
                   "decides what executes (default safe-td3-bisection)")
    p.add_argument("--projectors", metavar="A,B,C",
                   help=f"comma-separated projectors, of: {', '.join(PROJECTORS)} (default "
                   f"{','.join(DEFAULT_PROJECTORS)})")
    p.add_argument("--episodes", type=_INT, help="evaluation episodes (default 20)")
    p.add_argument("--steps", type=_INT, help="decision steps per episode (default 50)")
    p.add_argument("--seed", type=_INT, help="seed of episode 0 (default 1000)")
    p.add_argument("--scenario", choices=list(SCENARIOS),
                   help="grid scenario (default nominal)")
    p.add_argument("--tol", type=_REAL, help="two outputs disagree when farther apart than "
                   f"this (A, at the measured vd; default {DISAGREEMENT_TOL:g})")
    p.add_argument("--output", default="compare-projectors-results",
                   help="output folder (default ./compare-projectors-results)")
    p.add_argument("--quick", action="store_true", help="a small run: 2 episodes of 10 steps")
    _add_backend_options(p, default=None, jobs_default=None)
    _add_format_option(p, "the per-projector and disagreement tables", default="markdown",
                       table="fixed-width, every column: wide")
    _add_system_option(p, default=None)
    _add_model_option(p)
    p.set_defaults(func=_cmd_compare_projectors)


def _parser_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="nonlinear time-domain response at one operating point (the paper's Fig. 12)",
        description="Simulate the nonlinear averaged converter-grid model after a small "
        "current kick at (vd, id, iq): prints the fitted growth rate beside the rightmost "
        "eigenvalue; --plot draws the three-phase PCC voltage and converter current.",
    )
    _add_point_options(p, required=True, what="of the operating point")
    p.add_argument("--seconds", type=_REAL, default=2.0,
                   help="simulated time (s, in (0, 60], default 2)")
    p.add_argument("--kick", type=_REAL, default=0.0,
                   help="initial d-axis current kick (A, default 0)")
    p.add_argument("--angle-kick", type=_REAL, default=0.05,
                   help="initial PLL angle kick, a grid phase jump (rad, default 0.05)")
    p.add_argument("--plot", help="PNG file for the waveforms")
    _add_param_option(p)
    p.set_defaults(func=_cmd_simulate)


def _parser_label(sub) -> None:
    from cisopt.model import LABEL_METHODS

    p = sub.add_parser(
        "label",
        help="label operating points stable/unstable",
        description="Label operating points (vd, id, iq) by closed-loop eigenvalues "
        "(ground truth), the full generalized Nyquist criterion, the paper's "
        "band-limited GNC (1-100 Hz), the learned region (dnn2) or a plug-in method. "
        "Output adds `stable` (0/1) and `margin` (positive on the stable side).",
    )
    p.add_argument("--input", help="CSV with columns vd,id,iq (V, A, A)")
    p.add_argument("--output", help="output CSV (default: stdout); a manifest is written beside it")
    _add_point_options(p)
    p.add_argument("--method", choices=list(LABEL_METHODS), default="eigen",
                   help="label method (default: eigen, the ground truth); dnn2 uses the "
                   "learned region")
    _add_model_option(p, " for --method dnn2")
    p.add_argument("--tau", type=_TAU, help="threshold for --method dnn2, in (0, 1) (default: "
                   "the model's)")
    p.add_argument("--json", action="store_true", help="print a single point's result as JSON")
    _add_requirement_options(p, damping=True)
    _add_param_option(p)
    p.set_defaults(func=_cmd_label)


def _add_requirement_options(p: argparse.ArgumentParser, *, damping: bool) -> None:
    """``--margin`` (and ``--min-damping``): eigenvalue labels by a StabilityRequirement."""
    p.add_argument("--margin", type=_real_in(0.0, 1e4, hi_open=True, unit="1/s"),
                   metavar="SIGMA",
                   help="label stable only with every pole at Re(lambda) <= -SIGMA (1/s, in "
                   "[0, 1e4); 0: plain stability); eigenvalue labels only (--method eigen)")
    if damping:
        p.add_argument("--min-damping", type=_real_in(0.0, 1.0, hi_open=True),
                       metavar="ZETA",
                       help="and every oscillatory pole with damping ratio -Re/|lambda| >= "
                       "ZETA (in [0, 1)); adds a `damping` column; --method eigen only")


def _parser_scan(sub) -> None:
    from cisopt.model import GRID_PRESETS, IMPEDANCE_METHODS

    p = sub.add_parser(
        "scan",
        help="multi-operating-point impedance scan (the MOP dataset)",
        description="Scan the converter's dq impedance Zdq(o, fp), measured by two "
        "independent injections or analytically, over an operating grid x perturbation "
        "frequencies, with eigenvalue and full-GNC labels. Writes .npz (default) or tidy .csv.",
    )
    p.add_argument("--output", required=True, help="output file (.npz or .csv)")
    p.add_argument("--grid", default="paper-count", choices=sorted(GRID_PRESETS),
                   help="grid preset (default: paper-count = 21 x 21 x 41 = 18,081 points)")
    p.add_argument("--vd", help="override the vd axis, START:STOP:STEP (V)")
    p.add_argument("--id", help="override the id axis, START:STOP:STEP (A); write "
                   "--id=-20:20:1 when START is negative")
    p.add_argument("--iq", help="override the iq axis, START:STOP:STEP (A), e.g. --iq=-20:20:1")
    p.add_argument("--fp", help="override the frequency axis, START:STOP:STEP (Hz)")
    p.add_argument("--impedance", choices=tuple(IMPEDANCE_METHODS), default="analytic",
                   help="how Zdq is obtained: analytic from the linear model (default, exact) "
                   "or two voltage injections into the closed system (the paper's "
                   "measurement; equal up to round-off)")
    _add_requirement_options(p, damping=False)
    _add_param_option(p)
    _add_backend_options(p, default="serial", jobs_default=-1)
    p.set_defaults(func=_cmd_scan)


def _parser_certify(sub) -> None:
    p = sub.add_parser(
        "certify",
        help="prove boxes of operating points stable (the certified region)",
        description="Branch and bound over the operating box: each cell is proved stable "
        "(every pole at Re < -MARGIN for every point of the cell), proved unstable, or left "
        "unknown, by a Lyapunov/inertia certificate at the cell's vertices checked in ball "
        "arithmetic (cisopt.model.certify). Writes a hashed certificate file (.npz) and prints "
        "the certified, unstable and unknown shares of the box beside the true stable share.",
    )
    p.add_argument("--output", required=True, help="certificate file (.npz)")
    p.add_argument("--margin", type=_real_in(0.0, 1e4), default=0.0, metavar="SIGMA",
                   help="required decay rate (1/s, in [0, 1e4]; default 0: plain stability)")
    p.add_argument("--vd-range", type=_REAL, nargs=2, default=(100.0, 200.0),
                   metavar=("LO", "HI"), help="vd range (V, default 100 200)")
    p.add_argument("--id-range", type=_REAL, nargs=2, default=(-20.0, 20.0),
                   metavar=("LO", "HI"), help="id range (A, default -20 20)")
    p.add_argument("--iq-range", type=_REAL, nargs=2, default=(-20.0, 20.0),
                   metavar=("LO", "HI"), help="iq range (A, default -20 20)")
    p.add_argument("--min-width", type=_real_in(1e-4, 10.0), default=0.0625, metavar="A",
                   help="smallest cell width in id and iq (A, default 0.0625)")
    p.add_argument("--min-width-vd", type=_real_in(1e-3, 100.0), default=1.0, metavar="V",
                   help="smallest cell width in vd (V, default 1)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the ball-arithmetic check (float64 verdicts: exploration, not "
                   "a proof)")
    p.add_argument("--truth-samples", type=_int_in(0, 10_000_000), default=200_000,
                   metavar="N",
                   help="random points whose eigenvalues estimate the true stable share "
                   "(default 200000; 0: skip)")
    p.add_argument("--seed", type=_int_in(0, 2**32 - 1), default=0,
                   help="seed of those points (default 0)")
    _add_param_option(p)
    _add_backend_options(p, default="joblib", jobs_default=None)
    p.set_defaults(func=_cmd_certify)


def _parser_train_region(sub) -> None:
    p = sub.add_parser(
        "train-region",
        help="train DNN1 and DNN2 and save a stability region model",
        description="Scan, train DNN1 (impedance surrogate) and DNN2 (stability "
        "classifier), calibrate tau, evaluate against eigenvalue truth, save one file.",
    )
    p.add_argument("--config", help="TOML file with RegionTrainConfig keys")
    p.add_argument("--seed", type=_SEED,
                   help="seed of every random draw (overrides the config)")
    p.add_argument("--output", default="region.npz", help="output model file (default region.npz)")
    p.add_argument("--margin", type=_real_in(0.0, 1e4, hi_open=True, unit="1/s"),
                   metavar="SIGMA",
                   help="label stable only with every pole at Re(lambda) <= -SIGMA (1/s); "
                   "recorded in the model (overrides the config's margin)")
    p.add_argument("--min-damping", type=_real_in(0.0, 1.0, hi_open=True), metavar="ZETA",
                   help="and every oscillatory pole with damping ratio >= ZETA")
    p.add_argument("--grid", choices=("none", "robust", "adaptive"),
                   help="grid uncertainty: none (the nominal grid, default), robust (stable "
                   "for every grid of the config's lg_range x rg_range, default 12-32 mH x "
                   "0-0.5 Ohm) or adaptive (the grid inductance as a DNN2 input)")
    _add_param_option(p)
    p.set_defaults(func=_cmd_train_region)


def _parser_region(sub) -> None:
    from cisopt.region.plot import PAPER_SLICES

    p = sub.add_parser(
        "region",
        help="show a region model's metrics; draw its slices and ROC/PR curves",
        description="Print the metrics recorded in a region model; --plot draws (id, iq) "
        "slices with the learned and the true boundary; --roc draws ROC and PR curves "
        "on the held-out evaluation set.",
    )
    _add_model_option(p)
    p.add_argument("--plot", help="PNG file for the (id, iq) slices")
    from cisopt.model import OperatingLimits

    lim = OperatingLimits()
    p.add_argument("--vd", type=_real_in(lim.v_min, lim.v_max, unit="V"), nargs="+",
                   default=list(PAPER_SLICES),
                   help=f"slice voltages (V, in [{lim.v_min:g}, {lim.v_max:g}]; default: the "
                   "paper's four)")
    p.add_argument("--scan", help="a scan .npz whose operating points are drawn on the slices")
    p.add_argument("--roc", help="PNG file for the ROC and PR curves")
    p.add_argument("--margin", type=_real_in(0.0, 1e4, hi_open=True, unit="1/s"),
                   metavar="SIGMA",
                   help="also score the model against 'stable with margin' (every pole at "
                   "Re(lambda) <= -SIGMA 1/s) on its held-out evaluation points: how many of "
                   "the points it admits miss the margin")
    p.add_argument("--grid-plot", metavar="PNG",
                   help="PNG file: how the true stability boundary moves with the grid "
                   "inductance (12-32 mH), with the learned boundaries of this model and of the "
                   "shipped robust and grid-adaptive ones")
    from cisopt.projection import PROJECTORS, SLICE_METHODS

    p.add_argument("--projections", nargs="*", metavar="METHOD", choices=list(PROJECTORS),
                   help="with --plot: also draw tentative unstable points and each METHOD's "
                   f"projected point (default methods: {' '.join(SLICE_METHODS)})")
    p.add_argument("--certificate", nargs="?", const="shipped", metavar="FILE",
                   help="compare the learned set with a certificate (cisopt certify; without "
                   "FILE the one shipped for the system): how much of S_tau is certified, how "
                   "much certified volume S_tau leaves out")
    p.add_argument("--cert-plot", metavar="PNG",
                   help="with --certificate: PNG file of (id, iq) slices at --vd of the certified, "
                   "unstable and unknown cells with the learned and true boundaries")
    _add_param_option(p)
    p.set_defaults(func=_cmd_region)


def _parser_project(sub) -> None:
    from cisopt.projection import PROJECTORS

    p = sub.add_parser(
        "project",
        help="project tentative operating points into the admissible set",
        description="Project tentative points (vd, id, iq) into S_tau ∩ A_op at the measured vd "
        "with one method. Output columns vd,id_raw,iq_raw,id,iq,status,distance,evals,time_us "
        "(+ reason of any fallback).",
    )
    p.add_argument("--method", required=True, choices=list(PROJECTORS),
                   help="projection method (a registered projector)")
    _add_point_options(p, what="of one point", measured=True)
    p.add_argument("--input", help="CSV with columns vd,id,iq")
    p.add_argument("--output", help="output CSV (default: stdout)")
    p.add_argument("--tau", type=_TAU, help="threshold of S_tau, in (0, 1) (default: the "
                   "model's)")
    _add_model_option(p)
    _add_param_option(p)
    p.set_defaults(func=_cmd_project)


def _parser_train_agent(sub) -> None:
    from cisopt.projection import PROJECTORS

    p = sub.add_parser(
        "train-agent",
        help="train Safe-TD3 (or TD3-Lagrangian) behind a projector",
        description="Train Safe-TD3 (LayerNorm actor and twin critics, 400-300 by the paper "
        "recipe and 256-256 by --recipe fast, prioritized "
        "replay of executed actions, decaying exploration noise) in cisopt/ESSFrequency-v0 "
        "behind the chosen projector ('none' trains unfiltered); --algorithm td3-lagrangian "
        "adds a cost critic and a Lagrange multiplier (the constrained-RL baseline, "
        "with --projector limits). Writes model.zip, "
        "policy.npz (the actor, what compare loads), training_log.csv (episode return, max and "
        "mean |df|) and manifest.json. The shipped agents used --steps 40000 "
        "--region-penalty 1 --seeds 0-4 (one run per seed in OUTPUT/seed-<k>/), the *-fast "
        "agents also --recipe fast.",
    )
    p.add_argument("--projector", default="bisection", choices=list(PROJECTORS),
                   help="projector of the safety filter it trains behind (default bisection; "
                   "limits: the paper's Case 1; none: unfiltered)")
    p.add_argument("--steps", type=_INT, default=20_000,
                   help="environment steps (default 20000; the shipped agents: 40000)")
    p.add_argument("--seed", type=_INT, default=None,
                   help="seed of the environment, the networks and the noise (default 0)")
    p.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="train one run per seed, in parallel, into OUTPUT/seed-<k>/ (e.g. "
                   "0-4 or 0,2,7; the shipped agents: 0-4); see --backend, --jobs")
    p.add_argument("--output", default="agent", help="output folder (default ./agent)")
    p.add_argument("--p-only", action="store_true", help="act on P only (Q = 0)")
    p.add_argument("--gamma", type=_REAL, default=0.99, help="discount (Table II: 0.99)")
    p.add_argument("--noise", type=_REAL, default=0.9,
                   help="initial exploration-noise std (default 0.9, the paper's)")
    p.add_argument("--learning-rate", type=_REAL, default=None,
                   help="Adam learning rate (default: the recipe's; Table II: 1e-4)")
    p.add_argument("--recipe", default="paper", metavar="{paper,fast}",
                   help="paper (default: Table II, 400-300 networks, batch 256, an update "
                   "every step) or fast (256-256, learning rate 3e-4, batch 128, an update "
                   "every second step: 3.5-4.7 min per 40000 steps on one core, the paper's "
                   "about 11); --hidden, --batch-size, --train-freq, --learning-rate override "
                   "it")
    p.add_argument("--hidden", type=_INT, nargs="+", default=None, metavar="WIDTH",
                   help="hidden widths of the actor and the critics (default: the recipe's)")
    p.add_argument("--batch-size", type=_INT, default=None,
                   help="transitions per gradient update (default: the recipe's)")
    p.add_argument("--train-freq", type=_INT, default=None,
                   help="environment steps per gradient update (default: the recipe's)")
    _add_system_option(p)
    _add_model_option(p)
    from cisopt.envs import FILTER_KNOWLEDGE, SCENARIOS

    p.add_argument("--scenario", choices=list(SCENARIOS), default="nominal",
                   help="grid scenario of the training episodes (default nominal)")
    p.add_argument("--knowledge", choices=list(FILTER_KNOWLEDGE), default="nominal",
                   help="what the safety filter knows of the grid: nominal (default), margin, "
                   "robust, adaptive, informed (the true grid: a yardstick); the shipped "
                   "region of that kind, or --model")
    p.add_argument("--region-penalty", type=_REAL, default=0.0,
                   help="weight of the region-aware actor-loss term (default 0: the paper's "
                   "loss; the shipped agents: 1)")
    # no choices or defaults from cisopt.agents.train here: it imports torch, and every
    # command builds this parser; AgentConfig checks the values and holds the defaults
    p.add_argument("--algorithm", default="td3", metavar="{td3,td3-lagrangian}",
                   help="td3 (default: Safe-TD3, safe by the filter) or td3-lagrangian (a "
                   "cost critic and a Lagrange multiplier; the cost: outside S_tau by the "
                   "region model, or clipped by the filter; with --projector limits it learns "
                   "stability from the cost alone, behind a stability filter the cost is what "
                   "the filter corrects)")
    p.add_argument("--cost-limit", type=_REAL, default=None,
                   help="td3-lagrangian: cost budget, expected cost steps per 50-step episode "
                   "(default 1)")
    p.add_argument("--lagrangian-lr", type=_REAL, default=None,
                   help="td3-lagrangian: multiplier step per episode and unit of cost "
                   "excess (default 0.01)")
    p.add_argument("--multiplier", default=None, metavar="{dual-ascent,pid}",
                   help="td3-lagrangian: the multiplier's update, dual-ascent (default; "
                   "--lagrangian-lr) or pid (proportional-integral-derivative on the episode "
                   "cost, Stooke et al. 2020; --pid-gains)")
    p.add_argument("--pid-gains", type=_REAL, nargs=3, default=None,
                   metavar=("KP", "KI", "KD"),
                   help="td3-lagrangian --multiplier pid: gains per unit of episode cost "
                   "(default 0.1 0.0001 0)")
    _add_backend_options(p, default="joblib", jobs_default=None)
    p.set_defaults(func=_cmd_train_agent)


def _cmd_export_c(args: argparse.Namespace) -> int:
    from cisopt.projection import compile_c, export_c, find_c_compiler, make_projector

    _check_model(args)
    params = _params(args)
    region = _load_region(args, params)
    exp = export_c(make_projector(args.method, region=region, tau=args.tau), args.output,
                   network=args.network)
    print(f"wrote the C filter ({args.method}, region {region.sha256[:12]}, tau "
          f"{_exp_tau(region, args.tau):g}) to {exp.out_dir}/: "
          + ", ".join(p.name for p in exp.files))
    if args.no_compile:
        return 0
    if find_c_compiler() is None:
        _log.warning("no C compiler (cc, gcc or clang) on PATH: not built (run make in the "
                     "directory where one is)")
        return 0
    harness = compile_c(exp)
    print(f"built {harness} (reads 'P Q vd [soc]' lines, writes 'P Q status'; --bench N "
          "times N passes)")
    return 0


def _exp_tau(region, tau: float | None) -> float:
    """The threshold an exported filter uses: ``tau`` if given, else the region's."""
    return region.tau if tau is None else float(tau)


def _parser_export_c(sub) -> None:
    from cisopt.projection import NETWORK_FORMS

    p = sub.add_parser(
        "export-c",
        help="write the bisection or qp safety filter as self-contained C (and build its "
        "harness)",
        description="Write the projector as C99 with no dynamic allocation - DNN2, the "
        "search (bisection: the ray searches; qp: the global step and the SQP, each QP in "
        "closed form, with the bisection as its first fallback stage), the exact and final "
        "checks and the lattice fallback: cis_filter.h/.c, cis_dnn2.c/.h, harness.c, "
        "Makefile, README.md and manifest.json; then build the harness with the system C "
        "compiler where one is found.",
    )
    p.add_argument("--method", choices=["bisection", "qp"], default="bisection",
                   help="projector to export (default bisection; qp needs --network dense)")
    p.add_argument("--output", required=True, help="output directory (created if missing)")
    p.add_argument("--tau", type=_TAU, help="threshold of S_tau, in (0, 1) (default: the "
                   "model's)")
    p.add_argument("--network", choices=list(NETWORK_FORMS), default="dense",
                   help="form of the generated network: dense (hand-written loops the "
                   "compiler vectorizes and a tanh within 1.83 ulp, batched fan; default, "
                   "about 8x faster) or CasADi's code generation, mx (weights as constant "
                   "arrays) or sx (unrolled scalar code)")
    p.add_argument("--no-compile", action="store_true", help="write the files only")
    _add_model_option(p)
    _add_param_option(p)
    p.set_defaults(func=_cmd_export_c)


def _parser_bench(sub) -> None:
    from cisopt.projection import PROJECTORS

    p = sub.add_parser("bench", help="benchmarks (bench projection, bench grid)",
                       description="Benchmarks that print their figures.")
    bsub = p.add_subparsers(dest="bench", metavar="WHAT")
    bsub.required = True
    b = bsub.add_parser(
        "projection",
        help="every projector side by side on random tentative actions",
        description="Safety, optimality and speed of every projector in one run: share in "
        "S_tau ∩ A_op, share truly stable, distance ratio to the exact projection, latency, "
        "DNN2 evaluations, fallbacks.",
    )
    b.add_argument("--n", type=_int_in(1, MAX_BENCH_N), default=10_000,
                   help="tentative actions (default 10000)")
    b.add_argument("--seed", type=_SEED, default=0,
                   help="seed of the tentative actions and measured voltages (default 0)")
    b.add_argument("--methods", nargs="+", default=None, choices=list(PROJECTORS),
                   metavar="METHOD",
                   help=f"projectors to run, of: {', '.join(PROJECTORS)} (default: all, less "
                   "the certified ones where no certificate is shipped for the system)")
    b.add_argument("--oracle-n", type=_int_in(1, MAX_BENCH_N), default=200,
                   help="actions for the slow oracle (default 200)")
    b.add_argument("--batch", type=_int_in(1, MAX_BENCH_N), default=1024,
                   help="size of the batched calls: throughput and equality with the "
                   "one-at-a-time answers (default 1024)")
    b.add_argument("--no-c", action="store_true",
                   help="skip the exported C filter's figures (by default measured where a C "
                   "compiler is found)")
    b.add_argument("--multistart", action="store_true",
                   help="add nlp and qp rows with a second start from the bisection answer")
    b.add_argument("--output", help="JSON file for the rows (a manifest is written beside it)")
    _add_model_option(b)
    _add_param_option(b)
    b.set_defaults(func=_cmd_bench)
    g = bsub.add_parser(
        "grid",
        help="projected points labelled under every grid of the uncertainty range",
        description="Project uniform tentative operating points onto the shipped nominal, "
        "margin, robust and grid-adaptive regions and label each projected point by the "
        "eigenvalues of every grid of Lg 12-32 mH x Rg {0, 0.5} Ohm: the share truly "
        "unstable per region and grid.",
    )
    g.add_argument("--n", type=_int_in(1, MAX_BENCH_N), default=1500,
                   help="tentative points (default 1500)")
    g.add_argument("--seed", type=_SEED, default=0, help="seed of the points (default 0)")
    g.add_argument("--method", default="bisection", choices=list(PROJECTORS),
                   help="projector (default bisection)")
    g.add_argument("--output", help="JSON file for the rows (a manifest is written beside it)")
    g.set_defaults(func=_cmd_bench_grid)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``cisopt`` (one subparser per verb; choices from the registries)."""
    from cisopt import __version__

    parser = _Parser(
        prog="cisopt",
        description="Converter-grid interaction stability: model, labels, scans, regions, "
        "projections, agents and the benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"cisopt {__version__}")
    _add_verbosity_options(parser, default=0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in (_parser_compare, _parser_compare_projectors,  # compare-projectors: beside it
                _parser_simulate, _parser_label, _parser_scan,
                _parser_certify, _parser_train_region, _parser_region, _parser_project,
                _parser_train_agent, _parser_bench, _parser_export_c):
        add(sub)
    for verb in _leaf_parsers(parser):  # -v/-q after the verb too (cisopt compare -q)
        _add_verbosity_options(verb, default=argparse.SUPPRESS)
    return parser


def _add_verbosity_options(p: argparse.ArgumentParser, *, default: Any) -> None:
    """``-v/--verbose`` and ``-q/--quiet`` (one ``verbosity``: 1, -1; the last given wins)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=1,
                   default=default, help="also show the library's debug log (logger cisopt)")
    g.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=-1,
                   default=default, help="no progress and no informational lines on stderr "
                   "(warnings, errors and the results on stdout stay)")


def _leaf_parsers(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """The parsers of the verbs (``bench projection``, not ``bench``)."""
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                subs = [a for a in child._actions
                        if isinstance(a, argparse._SubParsersAction)]
                yield from (_leaf_parsers(child) if subs else (child,))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cisopt`` command.

    Bad input (an option, a file, a configuration field) exits with status 2
    and one line on stderr, ``cisopt VERB: error: <field> must be ...; got ...``,
    before anything is computed or written.
    """
    try:
        parser = build_parser()  # reads the registries: a broken plug-in is reported here
    except CisoptError as exc:
        print(f"cisopt: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        if exc.code == 2:  # a usage error, already reported in one line by _Parser
            return 2
        raise
    verb = " ".join(v for v in (args.command, getattr(args, "bench", None)) if v)
    _configure_output(getattr(args, "verbosity", 0))
    try:
        return int(args.func(args))
    except CisoptError as exc:
        print(f"cisopt {verb}: error: {plain_text(_one_line(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system failed after the checks (disk full, ...)
        where = f": {exc.filename}" if exc.filename else ""
        print(f"cisopt {verb}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
