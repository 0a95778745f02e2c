"""Contact at the base and pull-off: the contact model's F against the bonded F, and pulls.

    PYTHONPATH=. python benchmarks/pull.py [--mesh-size 2] [--load 16] [--presets design1,design2,design3]
        [--pulls normal,shear] [--mu 0.5] [--substrate rigid|soft] [--nonsymmetric]
        [--krylov-side left|right]

For each preset: the attachment F with the base bonded (today's model) and with the base in
unilateral contact (the pull's actuation, the lip sticking), their difference, the share of the
base left touching, and each solve's wall time (on the soft slab the contact solve's mesh is the
bonded one split at the base); then, for each preset and direction, one pull:
its largest force, where and how it detached, its wall time over the bonded solve's, and the
actuation's share of it (seconds on the script's clock; factorisations, the actuation's of all).
``--nonsymmetric`` stores the pulls' tangents whole (the exact tangent; run_pull's note says why
it is not the default).
Figures go to docs/performance.md and docs/model.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace

from cupflow import PRESETS
from cupflow.fidelities.hyperelastic.options import KRYLOV_SIDES, PULL_NEWTON, ContactOptions, NewtonOptions
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.mesh import build_mesh
from cupflow.model.design import Substrate
from cupflow.model.fidelity import resolve_fidelity
from cupflow.scenarios.pull import pull


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh-size", type=float, default=2.0)
    ap.add_argument("--load", type=float, default=16.0)
    ap.add_argument("--presets", default="design1,design2,design3")
    ap.add_argument("--pulls", default="normal,shear")
    ap.add_argument("--mu", type=float, default=0.5)
    ap.add_argument("--substrate", choices=("rigid", "soft"), default="rigid")
    ap.add_argument("--nonsymmetric", action="store_true", help="the pulls' tangents stored whole")
    ap.add_argument(
        "--krylov-side",
        choices=KRYLOV_SIDES,
        default=NewtonOptions.krylov_side,
        help="the residual GMRES's tolerance bounds",
    )
    args = ap.parse_args(argv)
    fid = resolve_fidelity("hyperelastic", mesh_size=args.mesh_size, substrate=args.substrate)
    sub = Substrate(kind=args.substrate)
    newton = replace(PULL_NEWTON, symmetric=False if args.nonsymmetric else None, krylov_side=args.krylov_side)
    bonded_s: dict[str, float] = {}
    print(f"uniform {args.mesh_size:g} mm, {args.load:g} kPa, {args.substrate} substrate")
    print(
        f"{'preset':8} {'F bonded N':>11} {'F contact N':>12} {'diff %':>7} {'touching %':>10} "
        f"{'bonded s':>9} {'contact s':>10}"
    )
    for name in args.presets.split(","):
        d = PRESETS[name]
        with tempfile.TemporaryDirectory() as tmp:
            row = []
            for contact in (None, ContactOptions(mu=args.mu)):
                msh = f"{tmp}/mesh_{contact is not None}.msh"
                build_mesh(d, sub, fid, msh, contact=contact is not None)
                t0 = time.perf_counter()
                rep = solve_hyperelastic_mesh(
                    msh,
                    [args.load],
                    d.V0,
                    d.A,
                    workdir=tmp,
                    fidelity=fid,
                    contact=contact,
                    slab_factor=sub.slab_factor,
                )
                row.append((rep.results[0], time.perf_counter() - t0, rep))
        (rb, tb, _), (rc, tc, repc) = row
        bonded_s[name] = tb
        c = repc.record.contact_loads.get(0, {})
        base = repc.record.header.get(f"area_{1}", float("nan"))
        touching = 100 * c.get("area", float("nan")) / base if base else float("nan")
        fb = rb.F_N if rb.ok else float("nan")
        fc = rc.F_N if rc.ok else float("nan")
        print(f"{name:8} {fb:11.5g} {fc:12.5g} {100 * (fc / fb - 1):7.2f} {touching:10.1f} {tb:9.1f} {tc:10.1f}")
    if not args.pulls:
        return 0
    print(
        f"{'preset':8} {'pull':7} {'mu':>4} {'max force N':>12} {'ends':>10} {'at mm':>8} {'steps':>6} "
        f"{'s':>7} {'x bonded':>9} {'actuation s':>12} {'factorisations':>15}"
    )
    for name in args.presets.split(","):
        for direction in args.pulls.split(","):
            t0 = time.perf_counter()
            r = pull(PRESETS[name], sub, args.load, direction, mu=args.mu, fidelity=fid, step_mm=0.01, newton=newton)
            wall = time.perf_counter() - t0
            mf = r.max_force_N if r.max_force_N is not None else float("nan")
            at = r.detached_at_mm if r.detached_at_mm is not None else float("nan")
            t = {
                k: r.timings.get(k, float("nan")) for k in ("actuation_s", "actuation_factorisations", "factorisations")
            }
            print(
                f"{name:8} {direction:7} {args.mu:4g} {mf:12.4g} {r.reason:>10} {at:8.4g} {len(r.curve):6d} "
                f"{wall:7.1f} {wall / bonded_s[name]:9.2f} {t['actuation_s']:12.1f} "
                f"{t['actuation_factorisations']:6.0f} / {t['factorisations']:<6.0f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
