"""One design's solve with each sparse solver (and hyperelastic assembly) on one mesh: time,
factorisations, peak memory, F.

    PYTHONPATH=. python benchmarks/solvers.py [--preset design1] [--fidelity hyperelastic]
        [--sizes 2:1:0.5] [--edge-mesh iso|aniso] [--solvers mumps,mumps-keep,mumps-ooc]
        [--assemblies compiled,interpreted] [--storages plugin,freefem]
        [--krylov 30] [--krylov-refactor 12,25] [--krylov-side left,right]
        [--krylov-eta-max 1e-2]

The mesh is built once and every solver solves it, so the rows differ only
in the solver (and the assembly: ``compiled`` is cupflow's plugin
cupflow_yeoh, ``interpreted`` the FreeFEM varfs over quadrature-point
fields; and, compiled, where the tangent lives: ``plugin`` kept and factorised
by cupflow_yeoh, ``freefem`` handed to FreeFEM's matrix and solver).
``max |dF/F|`` is against the first row's F.  Figures go to
docs/performance.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from cupflow import PRESETS
from cupflow.fidelities.hyperelastic.options import (
    ASSEMBLIES,
    KRYLOV_FORCINGS,
    KRYLOV_SIDES,
    TANGENT_STORAGES,
    NewtonOptions,
)
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.fidelities.linear import solve_mesh
from cupflow.mesh.cup import build_cup_mesh
from cupflow.model.fidelity import Fidelity
from cupflow.model.solvers import SOLVERS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="design1", choices=sorted(PRESETS))
    ap.add_argument("--fidelity", default="hyperelastic", choices=["linear", "hyperelastic"])
    ap.add_argument("--sizes", default="2:1:0.5", metavar="MESH:CHANNEL:EDGE", help="the graded mesh, mm")
    ap.add_argument("--solvers", default="mumps,mumps-keep,mumps-ooc")
    ap.add_argument("--loads", default="2,9,16")
    ap.add_argument("--assemblies", default="compiled", help="hyperelastic assemblies, comma-separated")
    ap.add_argument("--storages", default="plugin", help="where the compiled tangent lives, comma-separated")
    ap.add_argument(
        "--krylov",
        default="0",
        help="hyperelastic Newton-Krylov GMRES limits, comma-separated (0: Broyden on each factorisation)",
    )
    ap.add_argument(
        "--krylov-refactor",
        default=str(NewtonOptions.krylov_refactor),
        help="GMRES iterations above which the next Newton iteration factorises, comma-separated",
    )
    ap.add_argument("--edge-mesh", default="iso", choices=["iso", "aniso"], help="the edge refinement of the mesh")
    ap.add_argument("--krylov-eta", type=float, default=NewtonOptions.krylov_eta)
    ap.add_argument(
        "--krylov-eta-max",
        type=float,
        default=NewtonOptions.krylov_eta_max,
        help="GMRES's tolerance at a load step's first iteration (the forcing's ceiling)",
    )
    ap.add_argument(
        "--krylov-forcing",
        default=NewtonOptions.krylov_forcing,
        help=f"GMRES tolerances per Newton iteration, comma-separated ({', '.join(KRYLOV_FORCINGS)})",
    )
    ap.add_argument(
        "--krylov-side",
        default=NewtonOptions.krylov_side,
        help=f"the residual GMRES's tolerance bounds, comma-separated ({', '.join(KRYLOV_SIDES)})",
    )
    args = ap.parse_args(argv)
    sides = _choices(ap, args.krylov_side, KRYLOV_SIDES, "side")
    krylovs = [int(v) for v in args.krylov.split(",")]
    refactors = [int(v) for v in args.krylov_refactor.split(",")]
    forcings = _choices(ap, args.krylov_forcing, KRYLOV_FORCINGS, "forcing")
    solvers = _choices(ap, args.solvers, SOLVERS, "solver")
    assemblies = _choices(ap, args.assemblies, ASSEMBLIES, "assembly")
    storages = _choices(ap, args.storages, TANGENT_STORAGES, "tangent storage")
    variants = [
        (a, st, k, f, rf, sd)
        for a in assemblies
        for st in (storages if a == "compiled" else storages[:1])
        for k in krylovs
        for f in (forcings if k else forcings[:1])
        for rf in (refactors if k else refactors[:1])
        for sd in (sides if k else sides[:1])
    ]
    if args.fidelity == "linear":
        variants = variants[:1]
    h, hc, he = (float(v) for v in args.sizes.split(":"))
    loads = [float(v) for v in args.loads.split(",")]
    design = PRESETS[args.preset]
    with tempfile.TemporaryDirectory() as tmp:
        mesh = Path(tmp) / "cup.msh"
        info = build_cup_mesh(design, mesh, h=h, h_channel=hc, h_edge=he, edge_mesh=args.edge_mesh)
        print(
            f"{args.preset}, {args.fidelity}, mesh {args.sizes} mm ({args.edge_mesh} edges): {info.nodes} nodes, "
            f"{info.tetrahedra} tetrahedra, meshed in {info.seconds:.1f} s"
        )
        ref: list[float] | None = None
        for s, (asm, st, kry, forcing, refactor, side) in ((s, v) for s in solvers for v in variants):
            fid = Fidelity(
                name=args.fidelity, mesh_size=h, channel_size=hc, edge_size=he, edge_mesh=args.edge_mesh, solver=s
            )
            t0 = time.perf_counter()
            if args.fidelity == "hyperelastic":
                rep = solve_hyperelastic_mesh(
                    mesh,
                    loads,
                    design.V0,
                    design.A,
                    workdir=Path(tmp) / f"{s}-{asm}-{st}-{kry}-{forcing}-{refactor}-{side}",
                    fidelity=fid,
                    options=NewtonOptions(
                        assembly=asm,
                        tangent_storage=st,
                        krylov=kry,
                        krylov_refactor=refactor,
                        krylov_eta=args.krylov_eta,
                        krylov_forcing=forcing,
                        krylov_side=side,
                        krylov_eta_max=args.krylov_eta_max,
                    ),
                )
            else:
                rep = solve_mesh(mesh, loads, V0=design.V0, area=design.A, fidelity=fid, workdir=Path(tmp) / s)
            wall = time.perf_counter() - t0
            F = [r.F_N if r.ok and r.F_N is not None else float("nan") for r in rep.results]
            ref = ref or F
            dev = max(abs(a - b) / abs(b) for a, b in zip(F, ref, strict=True))
            t = rep.timings
            factor = t.get("factor_s", float("nan"))
            extra = f", {t['tangents']:.0f} tangents, {t['broyden_steps']:.0f} Broyden steps" if "tangents" in t else ""
            if t.get("precon_solves"):
                extra += f", {t['factorisations']:.0f} factorisations, {t['precon_solves']:.0f} preconditioner solves"
            if t.get("solver_fallbacks"):
                extra += f", {t['solver_fallbacks']:.0f} double fallbacks"
            label = s if args.fidelity == "linear" else f"{s} {asm}" + (f" {st}" if asm == "compiled" else "")
            if kry:
                label += f" krylov {kry} {forcing}" + (f" refactor {refactor}" if len(refactors) > 1 else "")
                label += f" {side}" if len(sides) > 1 else ""

            asm_s = f"assembly {t['assembly_s'] + t.get('qfields_s', 0.0):6.1f} s  " if "assembly_s" in t else ""
            print(
                f"  {label:32s} {rep.mesh.get('unknowns', 0):>8} unknowns  wall {wall:7.1f} s  {asm_s}"
                f"factor+solves {factor:6.1f} s  peak {(rep.peak_memory_MB or 0) / 1024:5.2f} GB{extra}  "
                f"F = {', '.join(f'{v:.6f}' for v in F)} N  max |dF/F| {dev:.1e}",
                flush=True,
            )
    print(f"load {os.getloadavg()[0]:.2f}")
    return 0


def _choices(ap: argparse.ArgumentParser, text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    """The comma-separated names of ``text``; an unknown one stops the script with the known ones."""
    names = text.split(",")
    for name in names:
        if name not in allowed:
            ap.error(f"{what} {name!r} is unknown; pick from {', '.join(allowed)}")
    return names


if __name__ == "__main__":
    sys.exit(main())
