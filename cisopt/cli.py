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
    p.add_argument("--vd", type=float, required=required,
                   help=f"{vd_what}PCC d-axis voltage (V, peak phase) {what}")
    p.add_argument("--id", type=float, required=required,
                   help=f"{cur}d-axis current (A) {what}")
    p.add_argument("--iq", type=float, required=required,
                   help=f"{cur}q-axis current (A) {what}; write --iq=-8.7 when negative")


def _add_backend_options(p: argparse.ArgumentParser, *, default: str | None,
                         jobs_default: int | None) -> None:
    from cisopt.parallel import BACKENDS

    p.add_argument("--backend", choices=BACKENDS, default=default,
                   help="where the independent cells run: serial, joblib (one process per "
                   f"core) or ray (default {default or 'joblib'})")
    p.add_argument("--address", help="Ray cluster address (default: a local instance)")
    p.add_argument("--jobs", type=int, default=jobs_default,
                   help="joblib workers (default: all cores)")


def _params(args: argparse.Namespace):
    from cisopt.model import system_params

    return system_params(getattr(args, "system", "paper"), args.param)


def read_operating_points(path: str | Path) -> tuple[list[dict[str, str]], list[str], np.ndarray]:
    """Read a CSV with columns ``vd,id,iq`` (others are kept).

    Returns ``(rows, fieldnames, ops)``. A missing file or column, or a value
    that is not a finite number, raises :class:`~cisopt.errors.InputFileError`
    naming the file, the row and the column; nothing is dropped.
    """
    from cisopt.model import as_operating_points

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
def _load_region(args: argparse.Namespace, params):
    from cisopt.region import StabilityRegion, default_region_path

    path = args.model or default_region_path(params)
    return StabilityRegion.load(path, params)


def _label(ops, args, params):
    import inspect

    from cisopt.model import LABEL_METHODS, label

    # a method that takes a learned region (dnn2, or a plug-in's) gets --model and --tau
    takes = set(inspect.signature(LABEL_METHODS[args.method]).parameters)
    if "region" not in takes:
        if args.model is not None or args.tau is not None:
            raise InputFileError(f"--model and --tau apply to label methods that take a "
                                 f"region (dnn2); {args.method!r} does not")
        return label(ops, args.method, params)
    options = {"region": _load_region(args, params)}
    if args.tau is not None:
        options["tau"] = args.tau
    return label(ops, args.method, params, **options)


def _points_from_args(args: argparse.Namespace):
    """``(rows, fields, ops)`` from ``--input`` or ``(None, None, ops)`` from --vd/--id/--iq."""
    single = [args.vd, args.id, args.iq]
    if args.input is None:
        if any(v is None for v in single):
            raise InputFileError("give either --input CSV or all of --vd, --id and --iq")
        return None, None, np.array([single], dtype=float)
    if any(v is not None for v in single):
        raise InputFileError("--input cannot be combined with --vd/--id/--iq")
    return read_operating_points(args.input)


def _cmd_label(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar

    params = _params(args)
    rows, fields, ops = _points_from_args(args)
    if rows is None:
        single = ops[0].tolist()
        res = _label(ops, args, params)
        cols = res.columns()
        if args.json:
            print(json.dumps({k: _fmt(v[0]) for k, v in cols.items()}))
        else:
            state = "stable" if res.stable[0] else "UNSTABLE"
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
            row[k] = _fmt(cols[k][r])
    out = Path(args.output) if args.output else None
    _write_csv(out, out_fields, rows)
    if out is not None:
        write_sidecar(
            out,
            build_manifest(
                kind="labels",
                config={"method": args.method, "input": str(args.input),
                        "model": str(args.model) if args.model else None,
                        "params": params.to_dict()},
            ),
        )
        n_st = int(res.stable.sum())
        print(f"labelled {len(rows)} points by {args.method}: {n_st} stable, "
              f"{len(rows) - n_st} unstable -> {out}", file=sys.stderr)
    return 0


def _cmd_scan(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest
    from cisopt.model import get_grid, run_scan, save_scan, scan_config

    params = _params(args)
    grid = get_grid(args.grid).with_axes(vd=args.vd, id=args.id, iq=args.iq, fp=args.fp)
    ops = grid.operating_points()
    f = grid.frequencies()
    print(f"scan: {ops.shape[0]} operating points x {f.size} frequencies "
          f"(grid {args.grid}: {grid.to_dict()})", file=sys.stderr)
    t0 = time.perf_counter()
    manifest = build_manifest(kind="scan", config=scan_config(grid, params, args.impedance))
    res = run_scan(grid, params, impedance_method=args.impedance,
                   progress=_Progress("impedance"), manifest=manifest, backend=args.backend,
                   address=args.address, n_jobs=args.jobs)
    path = save_scan(res, args.output)
    n_st = int(res.stable_eigen.sum())
    agree = float((res.stable_eigen == res.stable_gnc).mean())
    print(
        f"wrote {path}: {res.ops.shape[0]} points ({n_st} stable by eigenvalues, "
        f"GNC agreement {100 * agree:.2f} %) in {time.perf_counter() - t0:.1f} s",
        file=sys.stderr,
    )
    return 0


def _cmd_train_region(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest
    from cisopt.region import RegionTrainConfig, train_region

    params = _params(args)
    cfg = RegionTrainConfig.from_toml(args.config) if args.config else RegionTrainConfig()
    if args.seed is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, seed=args.seed)
    t0 = time.perf_counter()
    region = train_region(
        cfg, params,
        log=lambda m: print(m, file=sys.stderr),
        progress_factory=_Progress,
    )
    region.metadata["manifest"] = build_manifest(kind="region", config=cfg.to_dict(),
                                                 seed=cfg.seed)
    out = Path(args.output)
    region.save(out)
    _print_region_metrics(region)
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _print_region_metrics(region) -> None:
    from cisopt.region import metrics_lines

    for line in metrics_lines(region):
        print(line)


def _cmd_region(args: argparse.Namespace) -> int:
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
        print(f"wrote {path}", file=sys.stderr)
    if args.roc:
        from cisopt.region import RegionTrainConfig, evaluation_set
        from cisopt.region.plot import plot_roc_pr

        cfg = RegionTrainConfig.from_dict(region.metadata.get("config", {}))
        ops, truth = evaluation_set(cfg, region.params)
        path = plot_roc_pr(truth.stable, region.probability(ops), args.roc)
        print(f"wrote {path}", file=sys.stderr)
    return 0


def _cmd_project(args: argparse.Namespace) -> int:
    from cisopt.manifest import build_manifest, write_sidecar
    from cisopt.projection import Status, make_projector

    params = _params(args)
    region = _load_region(args, params)
    proj = make_projector(args.method, region=region, tau=args.tau)
    rows_in, _, ops = _points_from_args(args)
    out_rows = []
    for k in range(ops.shape[0]):
        t0 = time.perf_counter()
        r = proj.project_currents(ops[k : k + 1])
        dt = time.perf_counter() - t0
        out_rows.append({
            "vd": _fmt(ops[k, 0]), "id_raw": _fmt(ops[k, 1]), "iq_raw": _fmt(ops[k, 2]),
            "id": _fmt(r.op[0, 1]), "iq": _fmt(r.op[0, 2]),
            "status": Status(r.status[0]).name.lower(), "distance": _fmt(r.distance[0]),
            "evals": str(int(r.evals[0])), "time_us": f"{dt * 1e6:.1f}",
            "reason": r.reason[0],
        })
    fields = ["vd", "id_raw", "iq_raw", "id", "iq", "status", "distance", "evals", "time_us",
              "reason"]
    if rows_in is None:
        row = out_rows[0]
        print(f"{args.method}: ({row['id_raw']}, {row['iq_raw']}) A -> ({row['id']}, {row['iq']}) "
              f"A at vd={row['vd']} V: {row['status']}, moved {row['distance']} A, "
              f"{row['evals']} evaluations, {row['time_us']} us"
              + (f" ({row['reason']})" if row["reason"] else ""))
        return 0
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

    params = _params(args)
    region = _load_region(args, params)
    t0 = time.perf_counter()
    rows = bench_projection(n=args.n, seed=args.seed, methods=tuple(args.methods),
                            oracle_n=args.oracle_n, region=region,
                            progress=_Progress("methods"), multistart=args.multistart)
    print(format_table(rows))
    lim = OperatingLimits()
    print(f"\n{args.n} tentative actions over the action box, vd in [{lim.v_min:g}, "
          f"{lim.v_max:g}] V, seed "
          f"{args.seed}; the oracle on the first {min(args.n, args.oracle_n)}; "
          f"{time.perf_counter() - t0:.1f} s")
    if args.output:
        out = Path(args.output)
        out.write_text(json.dumps(rows_to_dicts(rows), indent=2) + "\n")
        write_sidecar(out, build_manifest(kind="bench-projection", seed=args.seed, config={
            "n": args.n, "methods": list(args.methods), "oracle_n": args.oracle_n,
            "multistart": args.multistart, "params": params.to_dict()}))
    return 0


def _cmd_train_agent(args: argparse.Namespace) -> int:
    from cisopt.agents import AgentConfig, train_agent

    cfg = AgentConfig(projector=args.projector, steps=args.steps, seed=args.seed,
                      p_only=args.p_only, gamma=args.gamma, noise_sigma0=args.noise,
                      learning_rate=args.learning_rate, region_penalty=args.region_penalty,
                      system=args.system, region=args.model)
    t0 = time.perf_counter()
    _, rows = train_agent(cfg, args.output, progress=_Progress("steps"))
    last = rows[-10:]
    if last:
        print(f"{len(rows)} episodes; last {len(last)}: return "
              f"{np.mean([r['return'] for r in last]):.3f}, max |df| "
              f"{np.mean([r['max_abs_df'] for r in last]):.3f} Hz, mean |df| "
              f"{np.mean([r['mean_abs_df'] for r in last]):.3f} Hz")
    print(f"wrote {args.output}/model.zip, training_log.csv, manifest.json in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from cisopt.benchmark import QUICK, CompareConfig, compare, with_overrides

    base = CompareConfig.from_toml(args.config) if args.config else CompareConfig()
    if args.quick:
        base = with_overrides(base, **QUICK)
    cfg = with_overrides(
        base, controllers=tuple(args.controllers) if args.controllers else None,
        episodes=args.episodes, seed=args.seed, backend=args.backend, address=args.address,
        n_jobs=args.jobs, system=args.system, region=args.model)
    if args.no_figures:
        cfg = with_overrides(cfg, figures=False)
    print(f"compare: {len(cfg.controllers)} controllers x {cfg.episodes} episodes of "
          f"{cfg.episode_steps} steps (seeds {cfg.seed}-{cfg.seed + cfg.episodes - 1}), "
          f"backend {cfg.backend}", file=sys.stderr)
    t0 = time.perf_counter()
    res = compare(cfg, progress=_Progress("episodes"))
    files = res.save(args.output)
    print(res.table())
    for note in res.notes():
        print(f"note: {note}")
    print(f"wrote {len(files)} files to {args.output}/ ({', '.join(f.name for f in files)}); "
          f"wall time {time.perf_counter() - t0:.1f} s (episodes {res.wall_time:.1f} s)",
          file=sys.stderr)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cisopt.model import eigen_stability, simulate
    from cisopt.model.plot import plot_simulation

    params = _params(args)
    op = (args.vd, args.id, args.iq)
    res = simulate(op, args.seconds, params, kick=args.kick, angle_kick=args.angle_kick)
    eig = eigen_stability([op], params)
    print(f"(vd, id, iq) = ({args.vd:g} V, {args.id:g} A, {args.iq:g} A): fitted growth rate "
          f"{res.growth_rate:+.4f} 1/s over {args.seconds:g} s; rightmost eigenvalue real part "
          f"{-eig.margin[0]:+.4f} 1/s ({eig.critical_hz[0]:.2f} Hz) -> "
          f"{'STABLE' if eig.stable[0] else 'UNSTABLE'}; peak modulation "
          f"{res.modulation_peak:.2f} of Vdc/sqrt(3)"
          + (" (a real converter would saturate)" if res.modulation_peak > 1 else ""))
    if args.plot:
        plot_simulation({"simulation": res}, args.plot)
        from cisopt.manifest import build_manifest, write_sidecar

        write_sidecar(args.plot, build_manifest(kind="simulation", config={
            "op": op, "seconds": args.seconds, "kick": args.kick, "angle_kick": args.angle_kick,
            "params": params.to_dict()}))
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------- parser
def _parser_compare(sub) -> None:
    from cisopt.benchmark import CONTROLLERS, DEFAULT_CONTROLLERS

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
                   f"{len(DEFAULT_CONTROLLERS)} built-ins)")
    p.add_argument("--episodes", type=int, help="evaluation episodes (default 20)")
    p.add_argument("--seed", type=int, help="seed of episode 0 (default 1000)")
    p.add_argument("--output", default="compare-results",
                   help="output folder (default ./compare-results)")
    p.add_argument("--config", help="TOML file with a [compare] table (CompareConfig fields)")
    p.add_argument("--quick", action="store_true", help="a small run: 2 episodes of 10 steps")
    _add_backend_options(p, default=None, jobs_default=None)
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    _add_system_option(p, default=None)
    _add_model_option(p)
    p.set_defaults(func=_cmd_compare)


def _parser_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="nonlinear time-domain response at one operating point (the paper's Fig. 12)",
        description="Simulate the nonlinear averaged converter-grid model after a small "
        "current kick at (vd, id, iq): prints the fitted growth rate beside the rightmost "
        "eigenvalue; --plot draws the three-phase PCC voltage and converter current.",
    )
    _add_point_options(p, required=True, what="of the operating point")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time (s, default 2)")
    p.add_argument("--kick", type=float, default=0.0,
                   help="initial d-axis current kick (A, default 0)")
    p.add_argument("--angle-kick", type=float, default=0.05,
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
    p.add_argument("--tau", type=float, help="threshold for --method dnn2 (default: the model's)")
    p.add_argument("--json", action="store_true", help="print a single point's result as JSON")
    _add_param_option(p)
    p.set_defaults(func=_cmd_label)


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
    _add_param_option(p)
    _add_backend_options(p, default="serial", jobs_default=-1)
    p.set_defaults(func=_cmd_scan)


def _parser_train_region(sub) -> None:
    p = sub.add_parser(
        "train-region",
        help="train DNN1 and DNN2 and save a stability region model",
        description="Scan, train DNN1 (impedance surrogate) and DNN2 (stability "
        "classifier), calibrate tau, evaluate against eigenvalue truth, save one file.",
    )
    p.add_argument("--config", help="TOML file with RegionTrainConfig keys")
    p.add_argument("--seed", type=int, help="seed of every random draw (overrides the config)")
    p.add_argument("--output", default="region.npz", help="output model file (default region.npz)")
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
    p.add_argument("--vd", type=float, nargs="+", default=list(PAPER_SLICES),
                   help="slice voltages (V; default: the paper's four)")
    p.add_argument("--scan", help="a scan .npz whose operating points are drawn on the slices")
    p.add_argument("--roc", help="PNG file for the ROC and PR curves")
    from cisopt.projection import PROJECTORS, SLICE_METHODS

    p.add_argument("--projections", nargs="*", metavar="METHOD", choices=list(PROJECTORS),
                   help="with --plot: also draw tentative unstable points and each METHOD's "
                   f"projected point (default methods: {' '.join(SLICE_METHODS)})")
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
    p.add_argument("--tau", type=float, help="threshold of S_tau (default: the model's)")
    _add_model_option(p)
    _add_param_option(p)
    p.set_defaults(func=_cmd_project)


def _parser_train_agent(sub) -> None:
    from cisopt.projection import PROJECTORS

    p = sub.add_parser(
        "train-agent",
        help="train Safe-TD3 behind a projector",
        description="Train Safe-TD3 (LayerNorm 400-300 actor and twin critics, prioritized "
        "replay of executed actions, decaying exploration noise) in cisopt/ESSFrequency-v0 "
        "behind the chosen projector ('none' trains unfiltered). Writes model.zip, "
        "policy.npz (the actor, what compare loads), training_log.csv (episode return, max and "
        "mean |df|) and manifest.json. The shipped agents used --steps 40000 "
        "--region-penalty 1.",
    )
    p.add_argument("--projector", default="bisection", choices=list(PROJECTORS),
                   help="projector of the safety filter it trains behind (default bisection; "
                   "limits: the paper's Case 1; none: unfiltered)")
    p.add_argument("--steps", type=int, default=20_000,
                   help="environment steps (default 20000; the shipped agents: 40000)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the environment, the networks and the noise (default 0)")
    p.add_argument("--output", default="agent", help="output folder (default ./agent)")
    p.add_argument("--p-only", action="store_true", help="act on P only (Q = 0)")
    p.add_argument("--gamma", type=float, default=0.99, help="discount (Table II: 0.99)")
    p.add_argument("--noise", type=float, default=0.9,
                   help="initial exploration-noise std (default 0.9, the paper's)")
    p.add_argument("--learning-rate", type=float, default=1e-4,
                   help="Adam learning rate (Table II: 1e-4)")
    _add_system_option(p)
    _add_model_option(p)
    p.add_argument("--region-penalty", type=float, default=0.0,
                   help="weight of the region-aware actor-loss term (default 0: the paper's "
                   "loss; the shipped agents: 1)")
    p.set_defaults(func=_cmd_train_agent)


def _parser_bench(sub) -> None:
    from cisopt.projection import PROJECTORS

    p = sub.add_parser("bench", help="benchmarks (bench projection)",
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
    b.add_argument("--n", type=int, default=10_000, help="tentative actions (default 10000)")
    b.add_argument("--seed", type=int, default=0,
                   help="seed of the tentative actions and measured voltages (default 0)")
    b.add_argument("--methods", nargs="+", default=list(PROJECTORS), choices=list(PROJECTORS),
                   metavar="METHOD",
                   help=f"projectors to run, of: {', '.join(PROJECTORS)} (default: all)")
    b.add_argument("--oracle-n", type=int, default=200,
                   help="actions for the slow oracle (default 200)")
    b.add_argument("--multistart", action="store_true",
                   help="add nlp and qp rows with a second start from the bisection answer")
    b.add_argument("--output", help="JSON file for the rows (a manifest is written beside it)")
    _add_model_option(b)
    _add_param_option(b)
    b.set_defaults(func=_cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``cisopt`` (one subparser per verb; choices from the registries)."""
    from cisopt import __version__

    parser = argparse.ArgumentParser(
        prog="cisopt",
        description="Converter-grid interaction stability: model, labels, scans, regions, "
        "projections, agents and the benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"cisopt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for add in (_parser_compare, _parser_simulate, _parser_label, _parser_scan,
                _parser_train_region, _parser_region, _parser_project, _parser_train_agent,
                _parser_bench):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cisopt`` command."""
    try:
        parser = build_parser()  # reads the registries: a broken plug-in is reported here
    except CisoptError as exc:
        print(f"cisopt: error: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CisoptError as exc:
        print(f"cisopt {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
