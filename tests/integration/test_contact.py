"""Contact of the base with the rigid plane, and pulls, on real FreeFEM solves of small meshes.

Each check has a closed form or an independent calculation: a laterally free block pressed
by a uniform pressure carries it uniformly on the plane; a rubber column pulled out of a rigid
cylinder over a gas layer follows Boyle's law; a pressed block sheared sticks until its
tangential force reaches mu times its normal force; a ring held down by a chamber at a fixed
suction carries, with the mount, exactly that suction's force; design1's tangent in contact
matches the residual's finite differences.  On the soft slab, split from
the block at their interface: pressed without friction, the pressure is uniform again; stuck, the
solve is the bonded mesh's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from references import read_msh22

from cupflow.fidelities.hyperelastic.options import PULL_NEWTON, ContactOptions, NewtonOptions, PullPath
from cupflow.fidelities.hyperelastic.solve import solve_hyperelastic_mesh
from cupflow.mesh import build_mesh
from cupflow.mesh.blocks import build_block_mesh, build_piston_mesh, build_ring_mesh, build_stack_mesh
from cupflow.model.design import PRESETS, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.labels import BASE
from cupflow.model.material import P0_KPA, Material

pytestmark = pytest.mark.freefem

PULL_OPTIONS = PULL_NEWTON  # what run_pull solves with by default: the symmetric storage


def _fid(h: float) -> Fidelity:
    return Fidelity(name="hyperelastic", mesh_size=h)


#: A laterally free base on a frictionless support, its Coulomb slip on from the first load.
FRICTIONLESS = ContactOptions(mu=0.0, write_nodes=True, actuation_friction=True)


def _pressed(msh, loads, wd, probes, fidelity, contact, slab_factor=1.0, area=25.0, pull=None):
    """A block pressed by each load on its top (the mesh's ``channel``), no gas; then pulled
    along ``pull``, given one (with the pull's Newton options)."""
    return solve_hyperelastic_mesh(
        msh,
        loads,
        V0=1.0,
        area=area,
        workdir=wd,
        fidelity=fidelity,
        gas="none",
        probes=probes,
        slab_factor=slab_factor,
        contact=contact,
        **({"options": PULL_OPTIONS, "pull": pull} if pull is not None else {}),
    )


def test_a_pressed_block_carries_its_pressure_uniformly_on_the_plane(tmp_path):
    """A quarter block, free laterally, frictionless on the plane, pressed by p on its top: a
    uniform uniaxial state.  Every base node penetrates alike (the contact pressure is uniform)
    and the plane's resultant is p times the deformed top area."""
    msh = tmp_path / "block.msh"
    build_block_mesh(msh, side=10.0, height=10.0, h=2.5, quarter=True)
    loads = [1.0, 2.0]
    rep = _pressed(msh, loads, tmp_path, [(5.0, 5.0, 10.0)], _fid(2.5), FRICTIONLESS)
    rec = rep.record
    assert all(r.ok for r in rep.results)
    for li, p in enumerate(loads):
        assert all(row[5] == 1 for row in rec.contact_nodes if row[0] == li)  # every node touches
        c = rec.contact_loads[li]
        ux, uy, _ = rec.probes[li][0]
        top = (5.0 + ux) * (5.0 + uy)  # the top's deformed area (laterally uniform stretch)
        assert c["normal"] == pytest.approx(p * top, rel=1e-6)
        # the same pressure at every point of the base: the resultant over the undeformed base
        assert c["p_min"] == pytest.approx(c["p_max"], rel=1e-6)
        assert c["p_max"] == pytest.approx(c["normal"] / 25.0, rel=1e-6)
        assert abs(c["tangential_x"]) < 1e-9 * p * top
        # uniform: every node of the base sits as deep as the contact's points
        assert c["node_depth"] == pytest.approx(c["penetration"], rel=1e-6) and c["penetration"] > 0


def test_a_block_pressed_on_a_frictionless_soft_slab_carries_its_pressure_uniformly(tmp_path):
    """A quarter block on a slab block of the same footprint and a third of its stiffness,
    split at their interface, the slab on a frictionless plate, pressed by p on the block's top:
    with no friction between them each is in a uniform uniaxial state, the slab spreading more.
    So every point of the interface carries the same pressure (to 1e-6), their resultant is p
    times the deformed top area, and the lip slides along the slab (bonded, neither would hold)."""
    msh = tmp_path / "stack.msh"
    build_stack_mesh(msh, side=10.0, height=5.0, slab_height=5.0, h=2.5)
    loads = [1.0, 2.0]
    rep = _pressed(msh, loads, tmp_path, [(5.0, 5.0, 5.0), (5.0, 5.0, -5.0)], _fid(2.5), FRICTIONLESS, 1 / 3)
    rec = rep.record
    assert all(r.ok for r in rep.results)
    for li, p in enumerate(loads):
        assert all(row[5] == 1 for row in rec.contact_nodes if row[0] == li)
        c = rec.contact_loads[li]
        (ux, uy, _), (sx, _, _) = rec.probes[li]
        assert c["normal"] == pytest.approx(p * (5.0 + ux) * (5.0 + uy), rel=1e-6)
        assert c["p_min"] == pytest.approx(c["p_max"], rel=1e-6)
        # the softer slab's corner spreads farther than the block's: the lip has slid on it
        assert sx > 2 * ux > 0 and 0.5 * (sx - ux) < c["slide"] <= math.sqrt(2) * (sx - ux) * (1 + 1e-6)


def test_a_lip_slid_past_the_soft_slab_s_pairing_is_not_pulled(tmp_path):
    """The same frictionless stack, to be pulled off: the press has slid the block along the slab
    farther than a tenth of the base's mean element edge, so a pull with that limit ends
    ``pairing_limit`` before its first step, and reports no state.  The limit is that share of
    the edge of an equilateral triangle of the base faces' mean area, from the mesh's own faces."""
    msh = tmp_path / "stack.msh"
    build_stack_mesh(msh, side=10.0, height=5.0, slab_height=5.0, h=2.5)
    pull = PullPath(max_mm=0.5, step_mm=0.1, step_max_mm=0.2, pair_share=0.1)
    rep = _pressed(msh, [2.0], tmp_path, [], _fid(2.5), FRICTIONLESS, 1 / 3, pull=pull)
    rec = rep.record
    xyz, _, tris, tags = read_msh22(msh)
    base = tris[tags == BASE]
    a, b, c = (xyz[base[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    assert area == pytest.approx(25.0, rel=1e-9)
    edge = math.sqrt(4 * area / (math.sqrt(3) * len(base)))
    assert rec.pull_end["slide_limit"] == pytest.approx(0.1 * edge, rel=1e-6)
    assert rec.contact_loads[0]["slide"] > rec.pull_end["slide_limit"]
    assert rec.pull_end["reason"] == "pairing_limit" and rec.pull == []


def test_a_stuck_interface_with_the_soft_slab_is_the_bond(tmp_path):
    """The same stack with its interface sticking (no slip): the penalty ties the block's trace
    to the slab's at every face point, so the solve is the shared-node (bonded) mesh's, to the
    penalty's compliance (1e-3; element p2, whose unknowns are the displacements alone: P2/P1's
    pressure is continuous across a bonded interface and free across a split one)."""
    fid = Fidelity(name="hyperelastic", mesh_size=2.5, element="p2")
    probes = [(5.0, 5.0, 5.0), (2.5, 2.5, 5.0), (5.0, 5.0, -5.0)]
    got = {}
    for split in (False, True):
        wd = tmp_path / ("split" if split else "bonded")
        wd.mkdir()
        build_stack_mesh(wd / "stack.msh", side=10.0, height=5.0, slab_height=5.0, h=2.5, split=split)
        rep = _pressed(wd / "stack.msh", [2.0], wd, probes, fid, ContactOptions(mu=0.5) if split else None, 1 / 3)
        assert all(r.ok for r in rep.results)
        got[split] = rep.record.probes[0]
    for bonded, stuck in zip(got[False], got[True], strict=True):
        scale = max(abs(v) for v in bonded)
        for b, s in zip(bonded, stuck, strict=True):
            assert abs(s - b) < 1e-3 * scale


def _piston_closed_form(delta: float, side: float, height: float, gap: float, material: Material) -> float:
    """The suction (kPa) of a rubber column pulled by ``delta`` out of a rigid frictionless
    cylinder over a gas layer ``gap`` thick: Boyle's law on dV = A (delta - H s / M), the column
    in uniaxial strain with the confined modulus M = K + 4/3 mu (small strain)."""
    area = side * side
    v0 = area * gap
    m = material.kappa + 4.0 / 3.0 * material.mu
    s = 0.0
    for _ in range(200):
        dv = area * (delta - height * s / m)
        s = P0_KPA * (1.0 - v0 / (v0 + dv))
    return s


def test_a_column_pulled_out_of_a_rigid_cylinder_follows_boyles_law(tmp_path):
    msh = tmp_path / "piston.msh"
    side, height, gap = 10.0, 10.0, 2.0
    build_piston_mesh(msh, side=side, height=height, gap=gap, h=2.5)
    material = Material(nu=0.499)
    rep = solve_hyperelastic_mesh(
        msh,
        [1.0],
        V0=side * side * gap,
        area=side * side,
        workdir=tmp_path,
        fidelity=_fid(2.5),
        material=material,
        options=PULL_OPTIONS,
        pull=PullPath(max_mm=0.5, step_mm=0.1, step_max_mm=0.2),
    )
    rec = rep.record
    assert rec.pull_end["reason"] == "max_displacement"
    assert rec.pull[-1]["s"] == pytest.approx(0.5)
    for row in rec.pull[1:]:
        suction = -row["dP"]
        assert row["force"] == pytest.approx(suction * side * side, rel=1e-6)  # the mount carries the gas
        assert suction == pytest.approx(_piston_closed_form(row["s"], side, height, gap, material), rel=5e-3)


def test_a_pressed_block_sheared_sticks_until_mu_times_its_normal_force(tmp_path):
    """Pressed by p on its top, its mount moved sideways (the normal direction left free): the
    tangential force stays below mu N while any of the base sticks, and the lip slides near mu N."""
    msh = tmp_path / "block.msh"
    build_block_mesh(msh, side=10.0, height=5.0, h=2.5)
    mu = 0.4
    pull = PullPath(direction=(1.0, 0.0, 0.0), held=(True, True, False), max_mm=2.0, step_mm=0.05, step_max_mm=0.2)
    rep = _pressed(msh, [2.0], tmp_path, [], _fid(2.5), ContactOptions(mu=mu), area=100.0, pull=pull)
    rec = rep.record
    assert rec.pull_end["reason"] == "sliding"
    forces = [row["force"] for row in rec.pull]
    # the press's locked-in shear, released where it exceeds mu pn, balances over the base
    assert abs(forces[0]) < 1e-3 * mu * rec.pull[0]["normal"] and forces[-1] > 0.5 * mu * rec.pull[-1]["normal"]
    for row in rec.pull:
        assert row["force"] <= mu * row["normal"] * (1 + 1e-6)
    # at gross sliding the force is mu N but for the slipping points' directions, some of which
    # still carry the press's radial expansion
    slid = rec.pull_detach[-1]
    assert slid["reason"] == "sliding"
    assert 0.9 * mu * slid["normal"] < slid["force"] <= mu * slid["normal"] * (1 + 1e-6)


def test_a_ring_held_by_a_fixed_suction_shares_it_with_the_mount(tmp_path):
    """Hard case: a pull that unloads the lip to a thin ring.  A ring on the plane, its chamber
    held at a fixed suction s, pulled off: at every converged state the mount and the plane
    together carry the gas's resultant: s times the chamber's opening, and at most s times the wet
    gap under the lifted lip more; the walk ends at the seal opening, once the mount has taken the
    suction's pull off the lip."""
    msh = tmp_path / "ring.msh"
    inner = 5.0
    build_ring_mesh(msh, outer=8.0, inner=inner, height=6.0, cavity_height=2.0, h=1.5)
    suction = 2.0
    area = math.pi * inner**2
    rep = solve_hyperelastic_mesh(
        msh,
        [1.0],
        V0=area * 2.0,
        area=area,
        workdir=tmp_path,
        fidelity=_fid(1.5),
        gas="none",
        chamber_pressure=-suction,
        options=PULL_OPTIONS,
        contact=ContactOptions(mu=10.0, kn=10.0, kt=10.0),
        pull=PullPath(max_mm=1.0, step_mm=0.01, step_max_mm=0.05, tol_mm=1e-3),
    )
    rec = rep.record
    # the lip unloads to a thin ring whose last points open: the walk closes the bracket on it
    assert rec.pull_end["reason"] == "seal_open"
    assert 0.0 < rec.pull_end["broken_s"] - rec.pull_end["last_s"] <= 1e-3 * (1 + 1e-9)
    for row in rec.pull:
        # the gas's resultant: s times the chamber's opening, plus the projection of the wet
        # gap under the lifted lip (at most its undeformed area)
        carried = row["force"] + row["normal"]
        assert suction * area * (1 - 3e-2) < carried < suction * (area + row["wet_area"]) * (1 + 3e-2)
    held = suction * area
    assert max(row["force"] for row in rec.pull) > 0.9 * held
    # it opens at the load where the mount has taken the gas's pull off the lip: the plane
    # carries under a sixth of what it carried before the pull (all of the suction's resultant)
    first, last = rec.pull[0], rec.pull[-1]
    assert first["normal"] > 0.95 * held
    assert last["normal"] < first["normal"] / 6


def test_the_cup_s_tangent_in_contact_matches_finite_differences_stored_whole(tmp_path):
    """design1 actuated with its base in contact (3 mm, 2 kPa): the tangent stored whole
    matches the residual's directional derivative to O(eps), the contact's penalty and the
    chamber's follower pressure at the base's free rim included.  In the symmetric storage the
    pulls use, the follower pressure's non-symmetric part at that rim is left out: its error
    stops falling with eps (run_pull says why it stays the default)."""
    design = PRESETS["design1"]
    msh = tmp_path / "cup.msh"
    build_mesh(design, Substrate(), _fid(3.0), msh, contact=True)
    errs = {}
    for symmetric in (False, True):
        rep = solve_hyperelastic_mesh(
            msh,
            [2.0],
            V0=design.V0,
            area=design.A,
            workdir=tmp_path / str(symmetric),
            fidelity=_fid(3.0),
            contact=ContactOptions(mu=10.0),
            options=NewtonOptions(symmetric=symmetric),
            fd_check=True,
        )
        assert rep.results[0].ok
        errs[symmetric] = [err for _eps, err, *_ in rep.record.fdcheck]  # eps = 1e-2 ... 1e-7
    whole, half = errs[False], errs[True]
    assert whole[4] < 1e-5  # eps = 1e-6
    for k in (1, 2, 3):
        assert whole[k] / whole[k + 1] == pytest.approx(10.0, rel=0.05)
    # the half matrix's error has a floor: the same at eps = 1e-6 and 1e-7, a hundred times the
    # whole matrix's there
    assert half[5] > 100 * whole[5] and half[5] == pytest.approx(half[4], rel=0.1)


@pytest.mark.slow  # about 2 minutes: the 1.5 mm mesh's actuation up to the lip's crease
def test_the_lip_creases_at_its_outer_edge_on_a_finer_mesh(tmp_path):
    """design1 actuated with its base in contact on the uniform 1.5 mm mesh (mu 10): the walk
    stops short of 16 kPa with a named reason and no number, and the last converged state's
    smallest det F sits on the base near the end of the chamber's minor axis, in the lip
    between the chamber (|y| about 7.8 mm there) and the outer edge (about 9.9 mm), where the
    ballooning channel rolls the lip over its outer edge (docs/model.md, "Where this ends")."""
    design = PRESETS["design1"]
    msh = tmp_path / "cup.msh"
    build_mesh(design, Substrate(), _fid(1.5), msh, contact=True)
    rep = solve_hyperelastic_mesh(
        msh, [9.0, 16.0], V0=design.V0, area=design.A, workdir=tmp_path / "run", fidelity=_fid(1.5),
        contact=ContactOptions(mu=10.0),
    )  # fmt: skip
    at9, at16 = rep.results
    assert at9.ok and at16.status == "failed" and at16.F_N is None and at16.dP_kPa is None
    assert at16.extras["reason_code"] in ("diverged", "inversion", "maxit", "contact"), at16.reason
    assert 9.0 < at16.extras["last_converged_p_in_kPa"] < 16.0
    x, y, z = at16.extras["min_detF_at_mm"]
    assert abs(z) < 0.3 and 8.0 < abs(y) < 9.9 and abs(x) < 6.0, (x, y, z)
    # crushed: a volume lost that a nearly incompressible solid only gives up where it folds
    assert at16.min_detF is not None and at16.min_detF < 0.5 < at9.min_detF
