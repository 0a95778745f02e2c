"""Meshes of the cup and of the Lamé sphere octant, checked against closed forms.

Every mesh is read back from the written file (meshio, independent of gmsh's
CAD) and compared with :mod:`cupflow.model.geometry`'s closed forms; one mesh per
kind is loaded in FreeFEM to check that every label arrives.

The tolerances are relative errors ``c * h**2`` with ``c`` set from what was
measured over the 12 channel plans (R x W) and the extreme height tuples at
h = 2 and 1 mm (largest error seen, in units of h^2, in brackets):
volume 1e-3 (0.62e-3), base 1e-4 (0.5e-4), chamber 1.2e-3 (0.93e-3),
free 0.6e-3 (0.48e-3), channel against the prism of the shapely plan 2e-3
(1.6e-3 at h = 1; 1.3e-3 at h = 2, where the 1 mm walls and not h set the
element size).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import gmsh
import numpy as np
import pytest
from references import boundary_faces, read_msh22, references

from cupflow.errors import MeshError
from cupflow.mesh.cup import build_cup_mesh
from cupflow.mesh.gmsh import Gmsh, mesh_volume_and_areas
from cupflow.mesh.solids import _strays
from cupflow.mesh.sphere import build_sphere_octant_mesh
from cupflow.model import geometry
from cupflow.model.design import PRESETS, Design
from cupflow.model.labels import SURFACES, VOLUMES

DESIGNS = {
    **PRESETS,
    # the paper space's extremes: round and narrow, tall chamber / thinnest turns, tall chamber
    "R1_W1_H1114": Design(R=1, W=1, H1=1, H2=1, H3=1, H4=4),
    "R2.5_W1.3_H1114": Design(R=2.5, W=1.3, H1=1, H2=1, H3=1, H4=4),
    # a plan whose thinned outline loses a cap corner: one spline falls back to lines
    "R2_W1_H2.5-2-1-1.5": Design(R=2, W=1.0, H1=2.5, H2=2, H3=1, H4=1.5),
}
SIZES = (2.0, 1.0)
CUP_GROUPS = ("base", "chamber", "channel", "free")

#: Relative tolerance per quantity: c * h**2 (see the module docstring).
C_TOL = {"volume": 1.0e-3, "base": 1.0e-4, "chamber": 1.2e-3, "free": 0.6e-3, "channel": 2.0e-3}


@pytest.fixture(scope="module")
def cup_meshes(tmp_path_factory):
    """Build each (design, h) once for the module; a dict of (path, MeshInfo)."""
    root = tmp_path_factory.mktemp("cup meshes")  # a space in the path, on purpose
    cache = {}

    def get(name: str, h: float):
        if (name, h) not in cache:
            path = root / f"{name}_h{h:g}.msh"
            cache[name, h] = (path, build_cup_mesh(DESIGNS[name], path, h=h))
        return cache[name, h]

    return get


def relative_errors(path: Path, d: Design) -> dict[str, float]:
    volume, areas = mesh_volume_and_areas(path)
    ref = references(d)
    out = {"volume": (volume - ref["volume"]) / ref["volume"]}
    for g in CUP_GROUPS:
        out[g] = (areas[g] - ref[g]) / ref[g]
    return out


# The cup ------------------------------------------------------------------------------


@pytest.mark.parametrize("h", SIZES)
@pytest.mark.parametrize("name", list(DESIGNS))
def test_cup_volume_and_areas_match_closed_forms(cup_meshes, name, h):
    path, info = cup_meshes(name, h)
    errors = relative_errors(path, DESIGNS[name])
    for key, err in errors.items():
        assert abs(err) <= C_TOL[key] * h**2, f"{name} h={h}: {key} off by {err:+.2e}"
    assert info.tetrahedra > 0 and info.nodes > 0 and info.seconds > 0


@pytest.mark.parametrize("name", list(DESIGNS))
def test_cup_errors_shrink_with_h(cup_meshes, name):
    coarse = relative_errors(cup_meshes(name, SIZES[0])[0], DESIGNS[name])
    fine = relative_errors(cup_meshes(name, SIZES[1])[0], DESIGNS[name])
    for key in ("volume", "chamber", "free", "channel"):
        assert abs(fine[key]) < abs(coarse[key]), f"{name}: {key} error {coarse[key]:+.2e} -> {fine[key]:+.2e}"
    assert abs(fine["base"]) <= max(abs(coarse["base"]), 1e-4)


@pytest.mark.parametrize("name", ["design1", "R2_W1_H2.5-2-1-1.5"])
def test_cup_cad_matches_closed_forms(cup_meshes, name):
    """gmsh's own (CAD) areas and volume in MeshInfo: exact geometry up to the thinned outline."""
    d = DESIGNS[name]
    _, info = cup_meshes(name, SIZES[1])
    ref = references(d)
    assert set(info.group_areas) == set(CUP_GROUPS)
    for g in CUP_GROUPS:
        assert info.group_areas[g] == pytest.approx(ref[g], rel=2e-4)
    assert info.volume == pytest.approx(ref["volume"], rel=2e-5)


def test_channel_closed_form_misses_the_fold():
    """The band closed form (2 L W + (2 L + 2 W) H2) is exact only without a fold."""
    for d, rel in ((PRESETS["design3"], 1e-4), (PRESETS["design1"], 3e-3)):
        plan = geometry.channel_polygon(d)
        prism = 2 * plan.area + plan.length * d.H2
        assert geometry.surface_areas_closed_form(d)["channel"] == pytest.approx(prism, rel=rel)


@pytest.mark.parametrize("name", ["design1", "design3", "R2.5_W1.3_H1114"])
def test_cup_file_is_labelled_conforming_msh22(cup_meshes, name):
    path, info = cup_meshes(name, SIZES[1])
    head = path.read_text().splitlines()[:3]
    assert head[0] == "$MeshFormat" and head[1].split()[:2] == ["2.2", "0"], "not ASCII MSH 2.2"
    names = set(re.findall(r'^(\d) (\d+) "(\w+)"$', path.read_text().split("$EndPhysicalNames")[0], re.M))
    assert names == {("2", str(SURFACES[g]), g) for g in CUP_GROUPS} | {("3", str(VOLUMES["body"]), "body")}
    xyz, tets, tris, tags = read_msh22(path)
    # every boundary face of the tetrahedra is a labelled triangle, and nothing else is
    assert boundary_faces(tets) == {tuple(t) for t in np.sort(tris, axis=1)}
    assert len(tris) == len(boundary_faces(tets))
    assert set(tags) == {SURFACES[g] for g in CUP_GROUPS}
    # positively oriented tetrahedra (readmesh3 aborts on the others), first order only
    p = xyz[tets]
    signed = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    assert (signed > 0).all()
    assert (info.nodes, info.tetrahedra, info.triangles) == (len(xyz), len(tets), len(tris))


def test_cup_h_channel_refines_the_channel(tmp_path):
    d = PRESETS["design3"]
    coarse = build_cup_mesh(d, tmp_path / "a.msh", h=2.0)
    fine = build_cup_mesh(d, tmp_path / "b.msh", h=2.0, h_channel=0.7)
    assert fine.triangles > 1.5 * coarse.triangles
    errors = relative_errors(tmp_path / "b.msh", d)
    assert abs(errors["channel"]) <= C_TOL["channel"] * 0.7**2


def test_cup_h_edge_refines_only_near_the_singular_edges(tmp_path):
    d = PRESETS["design3"]
    plain = build_cup_mesh(d, tmp_path / "a.msh", h=2.5, h_channel=1.25)
    same = build_cup_mesh(d, tmp_path / "s.msh", h=2.5, h_channel=1.25, h_edge=3.0)  # >= h: off
    fine = build_cup_mesh(d, tmp_path / "b.msh", h=2.5, h_channel=1.25, h_edge=0.6)
    assert (same.nodes, same.tetrahedra) == (plain.nodes, plain.tetrahedra)
    assert fine.tetrahedra > 1.3 * plain.tetrahedra
    errors = relative_errors(tmp_path / "b.msh", d)
    assert abs(errors["volume"]) <= C_TOL["volume"] * 2.5**2
    # the fine elements hug the edges: at the chamber's rim they shrink, at the ceiling's centre far less
    dims = geometry.dimensions(d)

    def medians(path: Path) -> tuple[float, float]:
        xyz, tets, _tris, _tags = read_msh22(path)
        edge_len = np.linalg.norm(xyz[tets[:, 0]] - xyz[tets[:, 1]], axis=1)
        centre = xyz[tets].mean(axis=1)
        r = np.hypot(centre[:, 0] / dims.a, centre[:, 1] / dims.b)
        near_rim = (np.abs(centre[:, 2] - d.H4) < 0.5) & (np.abs(r - 1) < 0.05)
        ceiling_centre = (np.abs(centre[:, 2] - d.H4) < 1.0) & (r < 0.3)
        return float(np.median(edge_len[near_rim])), float(np.median(edge_len[ceiling_centre]))

    rim_plain, centre_plain = medians(tmp_path / "a.msh")
    rim_fine, centre_fine = medians(tmp_path / "b.msh")
    assert rim_fine < 0.6 * rim_plain
    assert rim_fine / rim_plain < 0.8 * centre_fine / centre_plain


def test_cup_polyline_outline(tmp_path):
    d = PRESETS["design1"]
    info = build_cup_mesh(d, tmp_path / "p.msh", h=2.0, curves="polyline", netgen=False)
    errors = relative_errors(tmp_path / "p.msh", d)
    assert abs(errors["volume"]) <= C_TOL["volume"] * 4 and abs(errors["channel"]) < 2e-3
    assert info.tetrahedra > 0


def test_strays_flags_the_curves_past_the_limit_from_the_ring():
    """A curve along a long side of a square, 0.03 mm off it, stays within 0.05 mm although
    every vertex is 5 mm away; 0.08 mm off, it strays; on a side and across a corner, it does not."""
    ring = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    with Gmsh("strays", verbosity=0, threads=1, what="the strays' check"):
        occ = gmsh.model.occ

        def line(x0, y0, x1, y1):
            return occ.addLine(occ.addPoint(x0, y0, 0), occ.addPoint(x1, y1, 0))

        near = line(2.0, -0.03, 8.0, -0.03)
        far = line(2.0, -0.08, 8.0, -0.08)
        on = line(0.0, 3.0, 0.0, 7.0)
        corner = line(9.0, 0.0, 10.0, 0.0)
        assert _strays(occ, [near, far, on, corner], ring, 0.05) == {far}
        assert _strays(occ, [], ring, 0.05) == set()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"h": 0.0}, "h = 0.0"),
        ({"h": 1.0, "h_channel": -1.0}, "h_channel"),
        ({"curves": "bezier"}, "bezier"),
        ({"h_edge": 0.0}, "h_edge"),
    ],
)
def test_cup_bad_arguments_raise_mesh_error(tmp_path, kwargs, match):
    with pytest.raises(MeshError, match=match):
        build_cup_mesh(PRESETS["design3"], tmp_path / "x.msh", **kwargs)


# The sphere octant ----------------------------------------------------------------------


def sphere_references(r_in: float, r_out: float) -> dict[str, float]:
    quarter = math.pi * (r_out**2 - r_in**2) / 4
    return {
        "volume": math.pi / 6 * (r_out**3 - r_in**3),
        "chamber": math.pi * r_in**2 / 2,
        "free": math.pi * r_out**2 / 2,
        "sym_x": quarter,
        "sym_y": quarter,
        "sym_z": quarter,
    }


@pytest.fixture(scope="module")
def sphere_meshes(tmp_path_factory):
    root = tmp_path_factory.mktemp("sphere")
    return {h: (root / f"s{h:g}.msh", build_sphere_octant_mesh(root / f"s{h:g}.msh", 1.0, 2.0, h)) for h in (0.4, 0.2)}


def test_sphere_octant_volume_and_areas(sphere_meshes):
    ref = sphere_references(1.0, 2.0)
    previous = None
    for h, (path, info) in sorted(sphere_meshes.items(), reverse=True):
        volume, areas = mesh_volume_and_areas(path)
        assert set(areas) == {"chamber", "free", "sym_x", "sym_y", "sym_z"}
        errors = {"volume": (volume - ref["volume"]) / ref["volume"]}
        errors.update({g: (areas[g] - ref[g]) / ref[g] for g in areas})
        for key, err in errors.items():
            # chords of radius-1 circles: about h^2 / 6 relative on the inner sphere
            assert -0.2 * h**2 <= err <= 1e-12, f"h={h}: {key} off by {err:+.2e}"
        for g in areas:
            assert info.group_areas[g] == pytest.approx(ref[g], rel=1e-9)
        assert info.volume == pytest.approx(ref["volume"], rel=1e-9)
        if previous:
            assert all(abs(errors[k]) < abs(previous[k]) for k in errors)
        previous = errors


def test_sphere_octant_bad_radii():
    with pytest.raises(MeshError, match="r_in"):
        build_sphere_octant_mesh("never.msh", 2.0, 1.0, 0.3)


# FreeFEM receives every label -------------------------------------------------------------


def freefem_env() -> dict[str, str] | None:
    exe = shutil.which("FreeFem++")
    loadpath = os.environ.get("FF_LOADPATH") or "/usr/lib/freefem++"
    if exe is None or not (Path(loadpath) / "gmsh.so").exists():
        return None
    return {**os.environ, "FF_LOADPATH": loadpath}


def freefem_measures(path: Path, labels: dict[str, int], workdir: Path) -> tuple[float, float, dict[str, float]]:
    """int3d(Th)(1.), Th.measure and int2d(Th, label)(1.) per label, from FreeFEM."""
    env = freefem_env()
    if env is None:
        pytest.skip("FreeFem++ or its gmsh plugin (FF_LOADPATH) is not installed")
    lines = [
        'load "gmsh"',
        f'mesh3 Th = gmshload3("{path.as_posix()}");',
        "cout.precision(17);",
        'cout << "volume " << int3d(Th)(1.) << endl;',
        'cout << "measure " << Th.measure << endl;',
        *(f'cout << "area {g} " << int2d(Th, {n})(1.) << endl;' for g, n in labels.items()),
    ]
    script = workdir / "labels.edp"
    script.write_text("\n".join(lines) + "\n")
    run = subprocess.run(
        ["FreeFem++", "-nw", "-v", "0", str(script)], capture_output=True, text=True, env=env, timeout=120
    )
    assert run.returncode == 0, f"FreeFem++ exit {run.returncode}: {run.stdout[-2000:]}{run.stderr[-2000:]}"
    out = dict(re.findall(r"^(volume|measure) (\S+)$", run.stdout, re.M))
    areas = {g: float(v) for g, v in re.findall(r"^area (\w+) (\S+)$", run.stdout, re.M)}
    return float(out["volume"]), float(out["measure"]), areas


def assert_freefem_reads(path: Path, workdir: Path, groups: tuple[str, ...]) -> None:
    """FreeFEM's volume and every label's area are the file's own, and ``groups`` are not empty."""
    volume, areas = mesh_volume_and_areas(path)
    ff_volume, ff_measure, ff_areas = freefem_measures(path, SURFACES, workdir)
    assert ff_volume == pytest.approx(volume, rel=1e-8)
    assert ff_measure == pytest.approx(volume, rel=1e-8)
    for g in SURFACES:
        assert ff_areas[g] == pytest.approx(areas.get(g, 0.0), rel=1e-8, abs=1e-12), g
    assert all(ff_areas[g] > 0 for g in groups)


def test_freefem_reads_every_cup_label(cup_meshes, tmp_path):
    assert_freefem_reads(cup_meshes("design1", SIZES[0])[0], tmp_path, CUP_GROUPS)


def test_freefem_reads_every_sphere_label(sphere_meshes, tmp_path):
    assert_freefem_reads(sphere_meshes[0.4][0], tmp_path, ("chamber", "free", "sym_x", "sym_y", "sym_z"))
