"""The layered mesh of the cup (cupflow.mesh.layers) against closed forms, and its solve against gmsh's.

Volume and areas are read back from the written file and compared with the closed forms of
:mod:`cupflow.model.geometry`.  The plan's ellipses and the channel's outline are chords of the
true curves, so every quantity is a little short of its closed form: the relative error is below
``c * h**2``, ``c`` set from what was measured over the designs below at h = 4 and 2 mm (the
largest seen, in units of h^2, in brackets): volume 1e-3 (0.78e-3), base 1e-4 (0.55e-4), chamber
1.2e-3 (0.94e-3), free 0.6e-3 (0.51e-3), channel 2e-3 (0.96e-3).
"""

from __future__ import annotations

import numpy as np
import pytest
from references import boundary_faces, read_msh22, references
from test_mesh import assert_freefem_reads

from cupflow.errors import DesignError
from cupflow.mesh import build_mesh
from cupflow.mesh.gmsh import mesh_volume_and_areas
from cupflow.mesh.layers import build_layered_cup_mesh
from cupflow.model.design import PRESETS, Design, Substrate
from cupflow.model.fidelity import Fidelity
from cupflow.model.labels import SURFACES, VOLUMES
from cupflow.solve import RIGID, solve

DESIGNS = {
    **PRESETS,
    "R1_W1_H1114": Design(R=1, W=1, H1=1, H2=1, H3=1, H4=4),
    "R2.5_W1.3_H1114": Design(R=2.5, W=1.3, H1=1, H2=1, H3=1, H4=4),
    "R2_W1_H2.5-2-1-1.5": Design(R=2, W=1.0, H1=2.5, H2=2, H3=1, H4=1.5),
}
GROUPS = ("base", "chamber", "channel", "free")
C_TOL = {"volume": 1e-3, "base": 1e-4, "chamber": 1.2e-3, "free": 0.6e-3, "channel": 2e-3}
SIZES = ((4.0, 3.0), (2.0, 1.0))


@pytest.fixture(scope="module")
def layered(tmp_path_factory):
    root = tmp_path_factory.mktemp("layered meshes")
    cache = {}

    def get(name: str, h: float, hc: float):
        if (name, h) not in cache:
            path = root / f"{name}_h{h:g}.msh"
            cache[name, h] = (path, build_layered_cup_mesh(DESIGNS[name], path, h=h, h_channel=hc))
        return cache[name, h]

    return get


@pytest.mark.parametrize("h, hc", SIZES)
@pytest.mark.parametrize("name", list(DESIGNS))
def test_layered_volume_and_areas_match_closed_forms(layered, name, h, hc):
    path, info = layered(name, h, hc)
    volume, areas = mesh_volume_and_areas(path)
    ref = references(DESIGNS[name])
    errors = {"volume": (volume - ref["volume"]) / ref["volume"]}
    errors.update({g: (areas[g] - ref[g]) / ref[g] for g in GROUPS})
    for key, err in errors.items():
        assert -C_TOL[key] * h**2 <= err <= 0.0, f"{name} h={h}: {key} off by {err:+.2e}"  # chords fall inside
    assert info.volume == pytest.approx(volume, rel=1e-12)
    for g in GROUPS:
        assert info.group_areas[g] == pytest.approx(areas[g], rel=1e-12)


@pytest.mark.parametrize("name", ["design1", "design3", "R2.5_W1.3_H1114"])
def test_layered_file_is_labelled_conforming_and_outward(layered, name):
    path, info = layered(name, *SIZES[0])
    xyz, tets, tris, tags = read_msh22(path)
    assert boundary_faces(tets) == {tuple(t) for t in np.sort(tris, axis=1)}
    assert len(tris) == len(boundary_faces(tets))
    assert set(tags) == {SURFACES[g] for g in GROUPS}
    p = xyz[tets]
    signed = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    assert (signed > 0).all()
    # every boundary triangle faces out: the divergence theorem, sum of x . n dA over the
    # closed surface = 3 V, fails by twice a triangle's share for each one turned in
    q = xyz[tris]
    n_area = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]) / 2
    flux = np.einsum("ij,ij->i", q.mean(axis=1), n_area)
    assert flux.sum() / 3 == pytest.approx(signed.sum(), rel=1e-10)
    centre = xyz[tets].mean(axis=1)
    sides = ([0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3])
    owner = {tuple(sorted(t[s])): k for k, t in enumerate(tets) for s in sides}
    inward = [
        i for i, t in enumerate(tris) if np.dot(n_area[i], q[i].mean(axis=0) - centre[owner[tuple(sorted(t))]]) <= 0
    ]
    assert not inward, f"{len(inward)} boundary triangles face into the body"
    # the base is the ring at z = 0, the top at z = H is free
    d = DESIGNS[name]
    assert np.allclose(q[tags == SURFACES["base"]][:, :, 2], 0.0)
    top = np.all(np.isclose(q[:, :, 2], d.H1 + d.H2 + d.H3 + d.H4), axis=1)
    assert top.any() and (tags[top] == SURFACES["free"]).all()
    assert (info.nodes, info.tetrahedra, info.triangles) == (len(xyz), len(tets), len(tris))
    assert f'3 {VOLUMES["body"]} "body"' in path.read_text().split("$EndPhysicalNames")[0]


def test_freefem_reads_every_layered_label(layered, tmp_path):
    assert_freefem_reads(layered("design1", *SIZES[0])[0], tmp_path, GROUPS)


def test_layered_and_gmsh_meshes_converge_to_one_answer():
    """The linear F of design3 on the layered mesh and on gmsh's at 2 / 1 mm lie within 4 % of
    each other, closer than either coarse mesh to them: two discretisations of one problem."""
    d = PRESETS["design3"]
    F = {}
    for mesher, h, hc in (("layers", 2.0, 1.0), ("gmsh", 2.0, 1.0), ("layers", 4.0, 3.0)):
        fid = Fidelity(name="linear", mesh_size=h, channel_size=hc, mesher=mesher, quadrature="exact")
        (row,) = solve(d, loads=[16.0], fidelity=fid).results
        assert row.status == "ok", row.reason
        F[mesher, h] = row.F_N
    fine = (F["layers", 2.0] + F["gmsh", 2.0]) / 2
    assert F["layers", 2.0] == pytest.approx(F["gmsh", 2.0], rel=0.04)
    assert abs(F["layers", 4.0] - fine) > abs(F["layers", 2.0] - fine)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mesher": "tetgen", "mesh_size": 4.0}, "mesher 'tetgen' is unknown"),
        ({"mesher": "layers"}, "give a mesh_size"),
        ({"mesher": "layers", "mesh_size": 4.0, "edge_size": 0.5}, "no edge_size"),
        ({"mesher": "layers", "mesh_size": 4.0, "edge_mesh": "aniso"}, "no edge_size or edge_mesh"),
    ],
)
def test_layered_fidelity_refuses_what_it_cannot_mesh(kwargs, match):
    with pytest.raises(DesignError, match=match):
        Fidelity(name="linear", **kwargs)


def test_layered_mesh_is_for_the_rigid_substrate_only(tmp_path):
    fid = Fidelity(name="linear", mesh_size=4.0, channel_size=3.0, mesher="layers")
    assert not fid.netgen and fid.params()["mesher"] == "layers"
    assert "mesher" not in Fidelity(name="linear", mesh_size=4.0).params()  # gmsh's ids unchanged
    with pytest.raises(DesignError, match="rigid substrate only"):
        build_mesh(PRESETS["design3"], Substrate(kind="soft"), fid, tmp_path / "x.msh")
    assert build_mesh(PRESETS["design3"], RIGID, fid, tmp_path / "y.msh").tetrahedra > 0
