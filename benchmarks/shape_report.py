"""Shape of the stable set on (id, iq) slices (issue 7 item 4), per system preset.

Run:  python benchmarks/shape_report.py [--systems paper lcl ...] [--plot-dir docs/figures]

Writes ``shape_<system>.png`` per system into ``--plot-dir`` when given.
Prints, for vd = 111.6, 151.5, 171.5 V: the stable fraction of the
[-20, 20]^2 A box, the non-convexity score (unstable share of the convex hull
of the stable set), the stable and unstable pieces and the share of the
unstable cells per critical-mode frequency band.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cisopt.model import SYSTEMS, slice_shape, system_params
from cisopt.model.plot import plot_shapes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--plot-dir", help="folder for shape_<system>.png (slices coloured by "
                    "the critical mode)")
    ap.add_argument("--resolution", type=int, default=161)
    args = ap.parse_args()
    header = True
    for name in args.systems:
        params = system_params(name)
        shapes = [slice_shape(v, params, resolution=args.resolution)
                  for v in (111.6, 151.5, 171.5)]
        bands = list(shapes[0].mode_bands)
        if header:
            print("| system | vd (V) | stable fraction | non-convexity | stable / unstable "
                  "pieces | " + " | ".join(f"unstable: {b}" for b in bands) + " |")
            print("|---" * (5 + len(bands)) + "|")
            header = False
        for s in shapes:
            print(f"| {name} | {s.vd:g} | {100 * s.stable_fraction:.1f} % | "
                  f"{s.nonconvexity:.4f} | {s.stable_pieces} / {s.unstable_pieces} | "
                  + " | ".join(f"{100 * s.mode_bands[b]:.1f} %" for b in bands) + " |",
                  flush=True)
        if args.plot_dir:
            path = Path(args.plot_dir) / f"shape_{name}.png"
            plot_shapes(shapes, str(path), f"{name}: stable set (white), unstable cells "
                        "coloured by the critical mode")
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
