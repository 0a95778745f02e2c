"""The fold forecast over a study's designs: which rims the screening says fold, and how close
the others come.

    python benchmarks/fold_forecast.py [--spec workflows/paper.toml] [--workers 2] [--load 16]
    python benchmarks/fold_forecast.py --designs R2.5_W1.3_H1-4-1-1,R2.5_W1.3_H1-2.5-2.5-1

Runs :func:`cupflow.fidelities.hyperelastic.fold.forecast` (the screening's linear solve and the
rim's mean smallest principal strain) for each design, one FreeFEM thread a worker, and prints the
designs forecast to fold, the closest that are not, the margin between the two groups and the
forecast's time.  ``--csv FILE`` writes every design's value.  Figures go to docs/performance.md,
"The fold forecast".
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from cupflow.fidelities.hyperelastic import fold
from cupflow.model.design import Design, Substrate, load_study


def _one(job: tuple[Design, float]) -> tuple[str, float, float]:
    design, load = job
    with tempfile.TemporaryDirectory(prefix="cupflow-fold-") as tmp:
        ahead = fold.forecast(design, Substrate(), load, Path(tmp), templates=None, timeout=None)
    return design.label(), ahead.rim_strain, ahead.seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="workflows/paper.toml")
    ap.add_argument("--designs", default=None, help="comma separated design labels of the spec (default: all)")
    ap.add_argument("--load", type=float, default=16.0, help="kPa, the largest load of the solve forecast")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--show", type=int, default=8, help="designs printed on each side of the threshold")
    ap.add_argument("--csv", default=None)
    args = ap.parse_args(argv)

    designs = load_study(args.spec).designs
    if args.designs:
        wanted = set(args.designs.split(","))
        designs = [d for d in designs if d.label() in wanted]
        missing = wanted - {d.label() for d in designs}
        if missing:
            ap.error(f"not designs of {args.spec}: {', '.join(sorted(missing))}")
    with ProcessPoolExecutor(args.workers) as pool:
        rows = sorted(pool.map(_one, [(d, args.load) for d in designs], chunksize=4), key=lambda r: r[1])
    folds = [r for r in rows if r[1] <= fold.FOLD_RIM_STRAIN]
    rest = [r for r in rows if r[1] > fold.FOLD_RIM_STRAIN]
    print(f"{len(rows)} designs of {args.spec} at {args.load:g} kPa, threshold {fold.FOLD_RIM_STRAIN:g}")
    print(f"forecast to fold: {len(folds)}")
    for label, strain, _ in folds[-args.show :] if len(folds) > 2 * args.show else folds:
        print(f"  {label:28s} {strain:9.5f}")
    print("closest not forecast to fold:")
    for label, strain, _ in rest[: args.show]:
        print(f"  {label:28s} {strain:9.5f}")
    if folds and rest:
        print(f"margin: the least-strained fold {folds[-1][1]:.5f}, the most-strained other {rest[0][1]:.5f}")
    seconds = [r[2] for r in rows]
    print(f"forecast time a design: median {statistics.median(seconds):.2f} s, max {max(seconds):.2f} s")
    if args.csv:
        with open(args.csv, "w") as out:
            out.write("design,rim_strain,seconds\n")
            out.writelines(f"{label},{strain!r},{s!r}\n" for label, strain, s in rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
