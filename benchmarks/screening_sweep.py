"""The whole study at the screening fidelity (cupflow.model.fidelity.SCREENING), timed.

    PYTHONPATH=. python benchmarks/screening_sweep.py [--results screen.h5] [--workers 2] [--spec workflows/paper.toml]
        [--sample N [--seed S]] [--solver NAME]

Stage 1 of `cupflow sweep --refine-top` without stage 2, into a new results
file (a throw-away one unless --results names it; an existing file is
refused, since resuming would time only the rest).  ``--sample`` screens a
stratified sample of the spec's designs, ``--solver`` replaces the screening's
solver (the same designs with two solvers, one after the other, compare them
on the same day of the machine).  Figures go to docs/performance.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cupflow import load_study
from cupflow.model.fidelity import SCREENING
from cupflow.study.dispatch import run_sweep
from cupflow.study.estimate import format_duration
from cupflow.study.plan import make_plan

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", type=Path, default=ROOT / "workflows" / "paper.toml")
    ap.add_argument("--results", type=Path, default=None, help="the results file to write (must not exist)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sample", type=int, default=None, help="a stratified sample of this many designs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default=None, help="the screening's solver replaced by this one")
    args = ap.parse_args(argv)
    if args.results is not None and args.results.exists():
        print(f"{args.results} exists: give a new file, a resumed sweep would time only the rest.", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = args.results or Path(tmp) / "screen.h5"
        out.parent.mkdir(parents=True, exist_ok=True)
        fid = SCREENING if args.solver is None else replace(SCREENING, solver=args.solver)
        plan = make_plan(load_study(args.spec), out, fidelity=fid, sample=args.sample, seed=args.seed)
        t0 = time.perf_counter()
        s = run_sweep(plan, out, workers=args.workers, progress=False)
        w = time.perf_counter() - t0
    print(
        f"screening {len(plan.designs)} designs, {s.done} ok, {s.failed} failed in {format_duration(w)} "
        f"with {args.workers} workers, solver {fid.solver}; load {os.getloadavg()}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
