"""Where the actuation with the base in contact stops on meshes finer than 2 mm.

    PYTHONPATH=. python benchmarks/contact_crease.py [--preset design1] [--mesh-sizes 2,1.5]
        [--kn 10,100,1000] [--loads 9,13,14,16] [--mu 10] [--near 1.6]

For each mesh size and contact stiffness (``ContactOptions.kn``, the plane's pressure per mm of
penetration as a factor of E / h; ``kt`` the same), the preset is actuated with its base in
contact (the lip sticking, as a pull's actuation) at each load in turn, on the rigid plane.
Printed per load: F, the deepest penetration at the contact's points, the touching base nodes, the
lowest base vertex (how far below the plane, and where: the contact holds the faces' seven interior
points, not their vertices), the smallest det F and the undeformed position of its quadrature
point; a load that fails prints its reason (the last converged state's smallest det F and its
place are in it).  Then, for the last load that
converged, the base's vertices within ``--near`` mm of that point: where they were and how far
they moved (from the solve's VTU), which shows the lip's fold at the edge of the touching ring.
Figures go to docs/model.md (section 13, "Where this ends").
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import meshio
import numpy as np

from cupflow import PRESETS
from cupflow.fidelities.hyperelastic.options import ContactOptions
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.mesh import build_mesh
from cupflow.model.design import Substrate
from cupflow.model.fidelity import resolve_fidelity


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="design1")
    ap.add_argument("--mesh-sizes", default="2,1.5")
    ap.add_argument("--kn", default="10,100,1000", help="contact stiffness factors (kn = kt)")
    ap.add_argument("--loads", default="9,13,14,16")
    ap.add_argument("--mu", type=float, default=10.0)
    ap.add_argument("--near", type=float, default=1.6, help="mm around the smallest det F's point")
    args = ap.parse_args(argv)
    design = PRESETS[args.preset]
    loads = _floats(args.loads)
    for h in _floats(args.mesh_sizes):
        fid = resolve_fidelity("hyperelastic", mesh_size=h)
        for kn in _floats(args.kn):
            with tempfile.TemporaryDirectory() as tmp:
                msh = Path(tmp) / "mesh.msh"
                build_mesh(design, Substrate(), fid, msh, contact=True)
                t0 = time.perf_counter()
                rep = solve_hyperelastic_mesh(
                    msh,
                    loads,
                    design.V0,
                    design.A,
                    workdir=tmp,
                    fidelity=fid,
                    keep_vtu=True,
                    contact=ContactOptions(mu=args.mu, kn=kn, kt=kn),
                )
                wall = time.perf_counter() - t0
                print(f"{args.preset}, uniform {h:g} mm, kn = kt = {kn:g} E/h, mu {args.mu:g}: {wall:.1f} s")
                last = None
                for k, r in enumerate(rep.results):
                    if not r.ok:
                        print(f"  {r.p_in_kPa:5g} kPa  {r.status}: {r.reason}")
                        continue
                    c = rep.record.contact_loads.get(k, {})
                    x, y, z = r.extras["min_detF_at_mm"]
                    pen, touching = c.get("penetration", np.nan), int(c.get("touching", -1))
                    low, lx, ly = _lowest(Path(tmp) / f"u_load{k}.vtu")
                    print(
                        f"  {r.p_in_kPa:5g} kPa  F {r.F_N:.4f} N  penetration {pen:.4f} mm  touching {touching}  "
                        f"lowest vertex {low:.4f} mm at ({lx:.2f}, {ly:.2f})  "
                        f"min det F {r.min_detF:.3f} at ({x:.2f}, {y:.2f}, {z:.2f})"
                    )
                    last = (k, np.array([x, y, z]))
                if last is not None:
                    _near(Path(tmp) / f"u_load{last[0]}.vtu", last[1], args.near)
    return 0


def _base(vtu: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The solve's vertices, their displacements and the indices of the base's (z = 0)."""
    m = meshio.read(vtu)
    X, U = m.points, m.point_data["u"]
    return X, U, np.flatnonzero(np.abs(X[:, 2]) < 1e-9)


def _lowest(vtu: Path) -> tuple[float, float, float]:
    """The base's lowest vertex: its u_z (negative: below the plane) and where it was (x, y)."""
    X, U, base = _base(vtu)
    v = base[np.argmin(U[base, 2])]
    return float(U[v, 2]), float(X[v, 0]), float(X[v, 1])


def _near(vtu: Path, at: np.ndarray, radius: float) -> None:
    """The base's vertices within radius of the point: X, Y and their displacement."""
    X, U, base = _base(vtu)
    base = base[np.linalg.norm(X[base, :2] - at[:2], axis=1) < radius]
    print(f"    base vertices within {radius:g} mm of it ({vtu.name}): X Y -> ux uy uz (mm)")
    for v in base[np.argsort(X[base, 1])]:
        print(f"    {X[v, 0]:7.2f} {X[v, 1]:7.2f} -> {U[v, 0]:7.3f} {U[v, 1]:7.3f} {U[v, 2]:7.3f}")


if __name__ == "__main__":
    raise SystemExit(main())
