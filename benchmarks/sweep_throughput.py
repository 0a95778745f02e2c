"""Sweep throughput: designs per hour with 1 and 2 workers, and the projected full-study time.

Runs real sweeps (FreeFEM) of a small stratified sample of the paper's study at
each fidelity that works on this machine, with 1 and then 2 workers, into
throw-away results files, and prints designs/hour and the projected wall time
of all 1008 designs.

    python benchmarks/sweep_throughput.py                 # 4 designs, mesh size 1.0 mm
    python benchmarks/sweep_throughput.py --sample 6 --mesh-size 2.0 --workers 1,2,4
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from cupflow import load_study
from cupflow.result import FIDELITIES
from cupflow.sweep import format_duration, make_plan, run_sweep

ROOT = Path(__file__).resolve().parents[1]


def measure(
    spec: Path, fidelity: str, workers: int, sample: int, seed: int, mesh_size: float | None, timeout: float | None
) -> dict[str, float | int | str]:
    study = load_study(spec)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        plan = make_plan(study, out, fidelity=fidelity, mesh_size=mesh_size, sample=sample, seed=seed, timeout=timeout)
        t0 = time.perf_counter()
        summary = run_sweep(plan, out, workers=workers, progress=False)
        wall = time.perf_counter() - t0
    designs = len(plan.designs)
    per_hour = designs / wall * 3600.0
    return {
        "fidelity": fidelity,
        "workers": workers,
        "designs": designs,
        "cases": plan.n_cases,
        "failed": summary.failed,
        "wall_s": wall,
        "designs_per_hour": per_hour,
        "full_study_s": len(study.designs) / per_hour * 3600.0,
        "full_designs": len(study.designs),
        "reason": summary.failures[0] if summary.failures else "",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", type=Path, default=ROOT / "workflows" / "paper.toml")
    ap.add_argument("--sample", type=int, default=4, help="designs per measurement (stratified over R, W)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--fidelities", default=",".join(FIDELITIES))
    ap.add_argument("--mesh-size", type=float, default=None, help="mm (default: Fidelity's, 1.0)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per design")
    args = ap.parse_args()
    rows = []
    for fid in args.fidelities.split(","):
        for j in (int(w) for w in args.workers.split(",")):
            r = measure(args.spec, fid, j, args.sample, args.seed, args.mesh_size, args.timeout)
            rows.append(r)
            if r["failed"] == r["cases"]:
                print(f"{fid:>12}  -j {j}: every case failed ({r['reason']}); fidelity unavailable here")
                break
            print(
                f"{fid:>12}  -j {j}: {r['designs']} designs in {r['wall_s']:.1f} s = "
                f"{r['designs_per_hour']:.0f} designs/h ({r['failed']} failed cases); "
                f"all {r['full_designs']} designs: {format_duration(float(r['full_study_s']))}",
                flush=True,
            )


if __name__ == "__main__":
    main()
