"""Shape of the stable set on (id, iq) slices (issue 7 item 4) for the paper's system.

Run:  python benchmarks/shape_report.py [--plot docs/figures/shape_paper.png]

Prints, for vd = 111.6, 151.5, 171.5 V: the stable fraction of the
[-20, 20]^2 A box, the non-convexity score (unstable share of the convex hull
of the stable set), the stable and unstable pieces and the share of the
unstable cells per critical-mode frequency band.
"""

from __future__ import annotations

import argparse

from cisopt.model.shape import plot_shapes, slice_shape


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", help="PNG of the slices coloured by the critical mode")
    ap.add_argument("--resolution", type=int, default=161)
    args = ap.parse_args()
    shapes = [slice_shape(v, resolution=args.resolution) for v in (111.6, 151.5, 171.5)]
    bands = list(shapes[0].mode_bands)
    print("| system | vd (V) | stable fraction | non-convexity | stable / unstable pieces | "
          + " | ".join(f"unstable: {b}" for b in bands) + " |")
    print("|---" * (5 + len(bands)) + "|")
    for s in shapes:
        print(f"| paper | {s.vd:g} | {100 * s.stable_fraction:.1f} % | {s.nonconvexity:.4f} | "
              f"{s.stable_pieces} / {s.unstable_pieces} | "
              + " | ".join(f"{100 * s.mode_bands[b]:.1f} %" for b in bands) + " |")
    if args.plot:
        plot_shapes(shapes, args.plot, "paper system: stable set (white), unstable cells "
                    "coloured by the critical mode")
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
