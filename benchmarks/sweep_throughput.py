"""Sweep throughput: designs per hour with 1 and 2 workers, and the projected full-study time.

Runs real sweeps (FreeFEM) of a small stratified sample of the paper's study at
each fidelity that works on this machine, with 1 and then 2 workers, into
throw-away results files, and prints designs/hour and the projected wall time
of all 1008 designs.

    python benchmarks/sweep_throughput.py                 # 4 designs, mesh size 1.0 mm
    python benchmarks/sweep_throughput.py --sample 6 --mesh-size 2.0 --workers 1,2,4
    python benchmarks/sweep_throughput.py --fidelities hyperelastic --sizes 2:1:0.5 --sample 24 --workers 2

The floor of a study: ``--mesh-of hyperelastic --fidelities linear`` solves the
linear fidelity on the hyperelastic production mesh with the same solver, i.e.
meshing plus one analysis and factorisation a design (and a few back-substitutions),
what no Newton method on that mesh can go below:

    python benchmarks/sweep_throughput.py --fidelities linear --mesh-of hyperelastic --sample 24 --workers 2

Two-stage mode: the real ``cupflow sweep --refine-top K --agreement-sample N``
study of the whole spec with one worker count, kept in --results, and the
throughput of each stage (stage 1: the linear screening of every design, a
measurement, not a projection; stage 2: the hyperelastic designs), then the
screening agreement of the file (``cupflow results agreement``):

    python benchmarks/sweep_throughput.py --two-stage 10,48 --refine-sizes 2:1:0.5 --workers 2 --results out/two.h5
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cupflow import load_study
from cupflow.analysis.agreement import agreement
from cupflow.model.fidelity import FIDELITIES, SETTINGS, Fidelity, resolve_fidelity, sized
from cupflow.model.solvers import SOLVERS
from cupflow.store.results import read_results
from cupflow.study.dispatch import run_sweep
from cupflow.study.estimate import format_duration
from cupflow.study.plan import make_plan
from cupflow.study.stages import run_stages

ROOT = Path(__file__).resolve().parents[1]


def measure(
    spec: Path,
    fidelity: str,
    workers: int,
    sample: int,
    seed: int,
    mesh_size: float | None,
    timeout: float | None,
    sizes: tuple[float, float, float] | None = None,
    solver: str | None = None,
    results: Path | None = None,
    mesh_of: str | None = None,
) -> dict[str, float | int | str]:
    study = load_study(spec)
    fid: str | Fidelity = fidelity
    if mesh_of is not None:  # another fidelity's production mesh and solver (no rim fallback: one mesh)
        fid = replace(Fidelity(name=mesh_of), name=fidelity, rim_fallback=None)
    elif sizes is not None:  # a graded mesh: bulk, channel walls, singular edges
        fid = sized(fidelity, sizes, solver=solver)
    elif solver is not None:
        fid = resolve_fidelity(fidelity, mesh_size=mesh_size, solver=solver)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.h5"
        if results is not None:  # kept, one file per fidelity and worker count (a fresh sweep each)
            out = results.with_name(f"{results.stem}_{fidelity}_j{workers}{results.suffix}")
            out.parent.mkdir(parents=True, exist_ok=True)
            out.unlink(missing_ok=True)
        plan = make_plan(study, out, fidelity=fid, mesh_size=mesh_size, sample=sample, seed=seed, timeout=timeout)
        t0 = time.perf_counter()
        summary = run_sweep(plan, out, workers=workers, progress=False)
        wall = time.perf_counter() - t0
        df = read_results(out)
    designs = len(plan.designs)
    # loads solved on the coarser rim after the first mesh's rim folded (Fidelity.rim_fallback)
    fell_back = df[df["extras"].str.contains('"rim_fallback"', regex=False)]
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
        "fallback_cases": len(fell_back),
        "fallback_designs": fell_back["design"].nunique(),
        "peak_GB": float(df["peak_memory_MB"].max()) / 1024.0 if df["peak_memory_MB"].notna().any() else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", type=Path, default=ROOT / "workflows" / "paper.toml")
    ap.add_argument("--sample", type=int, default=4, help="designs per measurement (stratified over R, W)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--fidelities", default=",".join(FIDELITIES))
    ap.add_argument("--mesh-size", type=float, default=None, help="mm, a uniform mesh (default: the production mesh)")
    ap.add_argument("--sizes", default=None, metavar="MESH:CHANNEL:EDGE", help="a graded mesh's sizes in mm")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per design")
    ap.add_argument("--solver", default=None, choices=SOLVERS, help="sparse solver (default: the fidelity's)")
    ap.add_argument(
        "--mesh-of",
        default=None,
        choices=sorted(SETTINGS),
        help="solve on this fidelity's production mesh with its solver (e.g. linear on the hyperelastic mesh)",
    )
    ap.add_argument("--two-stage", default=None, metavar="K,N", help="run the two-stage study: top K plus N sample")
    ap.add_argument("--refine-sizes", default=None, metavar="MESH:CHANNEL:EDGE", help="two-stage: stage 2's mesh")
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="the results file to keep: two-stage, resumed; otherwise one fresh file per fidelity and worker count",
    )
    args = ap.parse_args()
    if args.mesh_of and (args.sizes or args.solver or args.mesh_size is not None):
        ap.error("--mesh-of takes that fidelity's production mesh and solver: leave out --sizes, --solver, --mesh-size")
    if args.two_stage:
        two_stage(args)
        return
    rows = []
    for fid in args.fidelities.split(","):
        for j in (int(w) for w in args.workers.split(",")):
            sizes = tuple(float(v) for v in args.sizes.split(":")) if args.sizes else None
            r = measure(
                args.spec,
                fid,
                j,
                args.sample,
                args.seed,
                args.mesh_size,
                args.timeout,
                sizes,  # type: ignore[arg-type]
                args.solver,
                args.results,
                args.mesh_of,
            )
            rows.append(r)
            if r["failed"] == r["cases"]:
                print(f"{fid:>12}  -j {j}: every case failed ({r['reason']}); fidelity unavailable here")
                break
            print(
                f"{fid:>12}  -j {j}: {r['designs']} designs in {r['wall_s']:.1f} s = "
                f"{r['designs_per_hour']:.0f} designs/h ({r['failed']} failed cases, "
                f"{r['fallback_cases']} on the fallback rim in {r['fallback_designs']} designs, "
                f"peak {r['peak_GB']:.2f} GB a worker); "
                f"all {r['full_designs']} designs: {format_duration(float(r['full_study_s']))}",
                flush=True,
            )


def two_stage(args: argparse.Namespace) -> None:
    k, n = (int(v) for v in args.two_stage.split(","))
    sizes = tuple(float(v) for v in args.refine_sizes.split(":")) if args.refine_sizes else None
    workers = int(args.workers.split(",")[0])
    study = load_study(args.spec)
    out = args.results or Path(tempfile.mkdtemp()) / "two_stage.h5"
    out.parent.mkdir(parents=True, exist_ok=True)

    def report(step: str, value: object) -> None:
        if step == "selection":
            print(f"  stage 2 designs: {len(value.designs)} (top {len(value.top)} + sample {len(value.sample)})")  # type: ignore[attr-defined]
            return
        summ = value
        solved = summ.done + summ.failed  # type: ignore[attr-defined]
        designs = solved / max(len(study.loads), 1)
        wall = summ.wall_s  # type: ignore[attr-defined]
        rate = designs / wall * 3600.0 if wall > 0 and designs else float("nan")
        full = len(study.designs) / rate * 3600.0 if rate == rate else float("nan")
        print(
            f"  {step}: {solved} cases ({designs:.0f} designs) in {format_duration(wall)} with -j {workers} = "
            f"{rate:.0f} designs/h, {summ.failed} failed, {summ.skipped} already stored; "  # type: ignore[attr-defined]
            f"all {len(study.designs)} designs at this fidelity: "
            + (format_duration(full) if full == full else "- (nothing solved in this run)"),
            flush=True,
        )

    print(f"two-stage study of {args.spec.name}: top {k} + sample {n}, stage 2 sizes {sizes or 'production'}")
    run_stages(
        study,
        out,
        refine_top=k,
        agreement_sample=n,
        seed=args.seed,
        refine_sizes=sizes,
        timeout=args.timeout,
        workers=workers,
        progress=False,
        on_stage=report,
    )
    a = agreement(read_results(out))

    def f3(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    print(
        f"  agreement at {a.load_kPa:g} kPa over {a.n_pairs} designs: Spearman rho {f3(a.spearman_rho)}, "
        f"Kendall tau {f3(a.kendall_tau)}, top-{a.top} overlap {a.top_overlap}/{a.top}, "
        f"K needed {a.k_needed} of {a.n_screened} screened  (results: {out})"
    )


if __name__ == "__main__":
    main()
