"""Time one solve of each preset: mesh counts, time split and peak memory.

    python benchmarks/solve_one.py [--fidelity linear,hyperelastic] [--mesh-size 1.0] [--loads 2,9,16]
    python benchmarks/solve_one.py --fidelity hyperelastic --limit-ratio --mesh-size 2 --channel-size 1 --edge-size 0.5
    python benchmarks/solve_one.py --fidelity screening --solver mumps,mumps-single --repeat 3 --presets design1,design3

Prints one row per preset, fidelity and solver (``--repeat`` rows of each).  ``--fidelity
screening`` is the designer's study's screening (cupflow.model.fidelity.SCREENING; the mesh
options do not apply to it), and ``--solver`` replaces each fidelity's solver.  ``--limit-ratio`` also times, for each
hyperelastic row, one linear solve on the same mesh (sizes, edge refinement and rim) with the
same solver (the linear P2/P1
system has the hyperelastic tangent's size and sparsity, so its factorisation
is "one factorisation of the mesh") and prints the limit ratio: the full
hyperelastic solve's wall time over (meshing + one factorisation).
Figures go to docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace

from cupflow import PRESETS
from cupflow.model.fidelity import SCREENING, Fidelity, resolve_fidelity
from cupflow.solve import solve


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fidelity", default="linear", help="comma separated: linear,hyperelastic")
    ap.add_argument("--mesh-size", type=float, default=None, help="mm (default: each fidelity's production size)")
    ap.add_argument("--channel-size", type=float, default=None, help="mm, with --mesh-size")
    ap.add_argument("--edge-size", type=float, default=None, help="mm, with --mesh-size")
    ap.add_argument("--loads", default="2,9,16")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--solver", default=None, help="comma separated solver names (default: each fidelity's own)")
    ap.add_argument("--repeat", type=int, default=1, help="timed solves of each row")
    ap.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    ap.add_argument(
        "--limit-ratio",
        action="store_true",
        help="for hyperelastic rows: time one factorisation of the same mesh and print the limit ratio",
    )
    args = ap.parse_args(argv)
    loads = [float(v) for v in args.loads.split(",")]
    rows = []
    solvers = args.solver.split(",") if args.solver else [None]
    runs = [
        (f, n, sv, k)
        for f in args.fidelity.split(",")
        for n in args.presets.split(",")
        for sv in solvers
        for k in range(args.repeat)
    ]
    for fid_name, name, solver_name, _ in runs:
        fid = _fidelity(fid_name, args)
        if solver_name is not None:
            fid = replace(fid, solver=solver_name)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rep = solve(PRESETS[name], loads, fidelity=fid, workdir=tmp)
            wall = time.perf_counter() - t0
        t = rep.timings
        rows.append(
            {
                "preset": name,
                "fidelity": fid_name,
                "solver": fid.solver,
                "h_mm": fid.mesh_size,
                "nodes": rep.mesh.get("nodes"),
                "tetrahedra": rep.mesh.get("tetrahedra"),
                "unknowns": rep.mesh.get("unknowns"),
                "mesh_s": t.get("mesh_s"),
                "assembly_s": t.get("assembly_s"),
                "factor_s": t.get("factor_s"),
                "solve_s": t.get("solve_s"),
                "total_s": wall,
                "peak_MB": rep.peak_memory_MB,
                "F_N": [r.F_N for r in rep.results],
                "status": [r.status for r in rep.results],
                # the loads the rim fallback solved, and what its mesh and run cost
                "fallback_loads": [r.p_in_kPa for r in rep.results if r.extras.get("rim_fallback")],
                "fallback": next((r.extras["rim_fallback"] for r in rep.results if r.extras.get("rim_fallback")), None),
            }
        )
        if args.limit_ratio and fid_name == "hyperelastic":
            # the same mesh (edge refinement and rim included) and the same solver
            lin = replace(fid, name="linear", rim_fallback=None)
            with tempfile.TemporaryDirectory() as tmp:
                lrep = solve(PRESETS[name], loads, fidelity=lin, workdir=tmp)
            one = (t.get("mesh_s") or 0.0) + (lrep.timings.get("factor_s") or 0.0)
            rows[-1].update(
                one_factor_s=lrep.timings.get("factor_s"),
                linear_unknowns=lrep.mesh.get("unknowns"),
                limit_ratio=wall / one if one > 0 else None,
                tangents=t.get("tangents"),
                broyden_steps=t.get("broyden_steps"),
                factorisations=t.get("factorisations"),
                precon_solves=t.get("precon_solves"),
            )
        if not args.json:
            r = rows[-1]
            print(
                f"{name:8s} {fid_name:12s} {r['solver']} h={r['h_mm']:<4g} nodes={r['nodes']} "
                f"tets={r['tetrahedra']} "
                f"unknowns={r['unknowns']} mesh={_s(r['mesh_s'])} assembly={_s(r['assembly_s'])} "
                f"factor={_s(r['factor_s'])} solves={_s(r['solve_s'])} total={_s(r['total_s'])} "
                f"peak={r['peak_MB'] or float('nan'):.0f} MB  F={', '.join(_f(v) for v in r['F_N'])} N",
                flush=True,
            )
            if r["fallback"]:
                fb = r["fallback"]
                print(
                    f"{'':8s} rim fallback at {', '.join(f'{p:g}' for p in r['fallback_loads'])} kPa: "
                    f"{fb['rim_size_mm']:g} mm rim, {fb['unknowns']} unknowns, mesh {_s(fb['mesh_s'])}, "
                    f"FreeFEM {_s(fb['freefem_s'])}; first run: {fb['first_reason']}",
                    flush=True,
                )
            if "limit_ratio" in r:
                print(
                    f"{'':8s} limit ratio {r['limit_ratio']:.2f} = total / (mesh {_s(r['mesh_s'])} + one "
                    f"factorisation {_s(r['one_factor_s'])}, linear on {r['linear_unknowns']} unknowns); "
                    f"tangents {r['tangents']:g} ({r['factorisations']:g} factorised), Broyden steps "
                    f"{r['broyden_steps']:g}, preconditioner solves {r['precon_solves']:g}",
                    flush=True,
                )
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
    return 0


def _fidelity(name: str, args: argparse.Namespace) -> Fidelity:
    if name == "screening":
        return SCREENING
    return resolve_fidelity(name, mesh_size=args.mesh_size, channel_size=args.channel_size, edge_size=args.edge_size)


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}s"


def _f(v: float | None) -> str:
    return "failed" if v is None else f"{v:.4f}"


if __name__ == "__main__":
    sys.exit(main())
