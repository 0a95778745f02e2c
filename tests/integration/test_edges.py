"""The anisotropic edge refinement (cupflow.mesh.edges, ``edge_mesh="aniso"``) on real gmsh and mmg3d meshes.

The singular edges are checked against the closed-form geometry (the
chamber's rim and the base ring's ellipses, the channel's floor and roof),
the remeshed file against the closed-form volume and its own labels, the
anisotropy by the shape of the elements at the chamber's rim, and the whole
path by a FreeFEM solve that must find every label.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from references import boundary_faces, read_msh22, references
from scipy.spatial import cKDTree

from cupflow.errors import DesignError, MeshError
from cupflow.fidelities.hyperelastic.options import NewtonOptions
from cupflow.mesh import edges
from cupflow.mesh.cup import build_cup_mesh
from cupflow.mesh.gmsh import mesh_volume_and_areas
from cupflow.model import geometry
from cupflow.model.design import PRESETS
from cupflow.model.fidelity import ANISO_MESHER_REVISION, Fidelity
from cupflow.model.labels import BASE, SURFACES
from cupflow.solve import solve

DESIGN = PRESETS["design3"]
H, HC, HE = 2.5, 1.25, 0.2


def ellipse_perimeter(a: float, b: float) -> float:
    """Ramanujan's second approximation (relative error below 1e-9 here)."""
    h = ((a - b) / (a + b)) ** 2
    return math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    path = tmp_path_factory.mktemp("edges") / "plain.msh"
    build_cup_mesh(DESIGN, path, h=H, h_channel=HC)
    return path


@pytest.fixture(scope="module")
def aniso(tmp_path_factory):
    path = tmp_path_factory.mktemp("edges") / "aniso.msh"
    return path, build_cup_mesh(DESIGN, path, h=H, h_channel=HC, h_edge=HE, edge_mesh="aniso")


def test_singular_segments_are_the_rim_the_base_ellipses_and_the_channel_edges(plain):
    points, tets, _tref, tris, labels = edges.read_msh(plain)
    seg = edges.singular_segments(points, tets, tris, labels)
    dims = geometry.dimensions(DESIGN)
    a, b = points[seg[:, 0]], points[seg[:, 1]]
    mid, length = (a + b) / 2, np.linalg.norm(b - a, axis=1)
    flat = np.abs(b[:, 2] - a[:, 2]) < 1e-9
    z_floor, z_roof = DESIGN.H4 + DESIGN.H3, DESIGN.H4 + DESIGN.H3 + DESIGN.H2
    levels = np.array([0.0, DESIGN.H4, z_floor, z_roof])
    # every flat segment lies in one of the four planes; the top rim (z = H) is not singular
    assert np.all(np.min(np.abs(mid[flat, 2][:, None] - levels[None]), axis=1) < 1e-9)
    # the others are the channel's vertical corner edges, between its floor and roof
    assert np.all((mid[~flat, 2] > z_floor) & (mid[~flat, 2] < z_roof))
    assert np.sum(length[~flat]) < 0.1 * np.sum(length)

    def on_ellipse(z: float, ea: float, eb: float) -> float:
        sel = flat & (np.abs(mid[:, 2] - z) < 1e-9) & (np.abs(np.hypot(mid[:, 0] / ea, mid[:, 1] / eb) - 1) < 0.01)
        return float(np.sum(length[sel]))

    # the rim and both base ellipses, whole (the polygon's chords fall short by about (h / 2r)^2 / 6)
    for z, ea, eb in ((DESIGN.H4, dims.a, dims.b), (0.0, dims.a, dims.b), (0.0, dims.a_body, dims.b_body)):
        assert on_ellipse(z, ea, eb) == pytest.approx(ellipse_perimeter(ea, eb), rel=5e-3)
    # the channel's outline at its floor and its roof, each about the plan's perimeter
    plan = geometry.channel_polygon(DESIGN).length
    for z in (z_floor, z_roof):
        at = float(np.sum(length[flat & (np.abs(mid[:, 2] - z) < 1e-9)]))
        assert at == pytest.approx(plan, rel=0.02)
    # the base ellipses are found by the base's label, the others by their re-entrant angle
    assert np.any(labels == BASE)


def test_rim_segments_are_the_chamber_rim_alone(plain):
    points, tets, _tref, tris, labels = edges.read_msh(plain)
    seg = edges.singular_segments(points, tets, tris, labels)
    rim = edges.rim_segments(seg, tris, labels)
    dims = geometry.dimensions(DESIGN)
    a, b = points[seg[:, 0]], points[seg[:, 1]]
    mid, length = (a + b) / 2, np.linalg.norm(b - a, axis=1)
    assert np.allclose(mid[rim, 2], DESIGN.H4) and np.allclose(a[rim, 2], b[rim, 2])
    assert np.allclose(np.hypot(mid[rim, 0] / dims.a, mid[rim, 1] / dims.b), 1, atol=0.01)
    assert float(length[rim].sum()) == pytest.approx(ellipse_perimeter(dims.a, dims.b), rel=5e-3)
    # the base ring's inner ellipse lies under the rim but is not on it
    assert not np.any(rim & (np.abs(mid[:, 2]) < 1e-9))


def test_edge_metric_takes_the_smallest_of_the_nearby_edges_sizes():
    """Two parallel edges 1 mm apart with across sizes 0.05 and 0.4: the size at a point is the
    smaller of size + distance over both, and its tangent is that edge's."""
    x = np.linspace(0.0, 10.0, 101)
    pts = np.vstack([np.c_[x, 0 * x, 0 * x], np.c_[x, 0 * x, 0 * x + 1.0]])
    tang = np.vstack([np.tile([1.0, 0, 0], (101, 1)), np.tile([0, 1.0, 0], (101, 1))])
    samples = edges.EdgeSamples(pts, tang, np.r_[np.full(101, 0.05), np.full(101, 0.4)])
    q = np.array([[5.0, 0, 0.1], [5.0, 0, 0.7], [5.0, 0, 0.95]])
    bg = (cKDTree(np.array([[5.0, 0, 0.5]])), np.array([3.0]))
    m = edges.edge_metric(q, samples, bg, None, 2.0, grade=1.0)
    # across (z) sizes: 0.05 + 0.1 from the fine edge; min(0.05 + 0.7, 0.4 + 0.3) and 0.4 + 0.05 from the coarse
    hz = 1 / np.sqrt(m[:, 2, 2])
    assert np.allclose(hz, [0.15, 0.7, 0.45])
    # along each edge's own tangent: 2 mm (x for the fine edge's point, y for the coarse's)
    assert 1 / np.sqrt(m[0, 0, 0]) == pytest.approx(2.0) and 1 / np.sqrt(m[2, 1, 1]) == pytest.approx(2.0)
    # one size for all (the default) is the old metric
    same = edges.edge_metric(q, samples, bg, 0.05, 2.0, grade=1.0)
    assert np.allclose(1 / np.sqrt(same[:, 2, 2]), [0.15, 0.35, 0.1])  # the nearest edge, at 0.05


def test_sample_segments_spacing_and_tangents():
    points = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]])
    s = edges.sample_segments(points, np.array([[0, 1], [1, 2]]), 0.1)
    assert np.allclose(np.linalg.norm(s.tangents, axis=1), 1)
    corner = np.all(s.points == [1.0, 0, 0], axis=1)  # the shared vertex: sampled by both segments
    on_x = (s.points[:, 1] == 0) & ~corner
    on_y = (s.points[:, 0] == 1) & ~corner
    assert np.allclose(s.tangents[on_x], [1, 0, 0]) and np.allclose(s.tangents[on_y], [0, 1, 0])
    assert on_x.sum() + on_y.sum() + corner.sum() == len(s.points)
    gaps = np.diff(np.sort(s.points[on_x, 0]))
    assert gaps.max() <= 0.1 + 1e-12
    with pytest.raises(MeshError, match="no singular edge"):
        edges.sample_segments(points, np.zeros((0, 2), dtype=int), 0.1)


def test_aniso_mesh_is_labelled_conforming_and_keeps_the_volume(aniso):
    path, info = aniso
    xyz, tets, tris, tags = read_msh22(path)
    assert boundary_faces(tets) == {tuple(t) for t in np.sort(tris, axis=1)}
    assert set(tags) == {SURFACES[g] for g in ("base", "chamber", "channel", "free")}
    p = xyz[tets]
    signed = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    assert (signed > 0).all()
    assert (info.tetrahedra, info.triangles) == (len(tets), len(tris))
    volume, areas = mesh_volume_and_areas(path)
    ref = references(DESIGN)
    # mmg3d rebuilds the curved surfaces from the gmsh mesh's facets: the volume within the h^2
    # tolerance of the gmsh mesh, the base ring 1.4e-3 below its area here (gmsh's: within 1e-4 h^2)
    assert volume == pytest.approx(ref["volume"], rel=1e-3 * H**2)
    assert areas["base"] == pytest.approx(ref["base"], rel=2e-3)
    assert areas["chamber"] == pytest.approx(ref["chamber"], rel=1.2e-3 * H**2)


def rim_edge_lengths(path) -> tuple[np.ndarray, np.ndarray]:
    """Lengths of the mesh edges within HE of the chamber's rim: those along it, those across it."""
    dims = geometry.dimensions(DESIGN)
    xyz, tets, _tris, _tags = read_msh22(path)
    pairs = np.unique(np.sort(np.vstack([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]), 1), axis=0)
    a, b = xyz[pairs[:, 0]], xyz[pairs[:, 1]]
    mid, v = (a + b) / 2, b - a
    near = (np.abs(mid[:, 2] - DESIGN.H4) < HE) & (
        np.abs(np.hypot(mid[:, 0] / dims.a, mid[:, 1] / dims.b) - 1) < HE / dims.a
    )
    tangent = np.stack([-mid[:, 1] * dims.a / dims.b, mid[:, 0] * dims.b / dims.a, 0 * mid[:, 0]], axis=1)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    length = np.linalg.norm(v, axis=1)
    cos = np.abs(np.einsum("ij,ij->i", v, tangent)) / length
    return length[near & (cos > 0.9)], length[near & (cos < 0.3)]


def test_aniso_elements_are_thin_across_the_rim_and_long_along_it(aniso):
    """At the chamber's rim the edges across it are about h_edge, those along it about h_channel."""
    along, across = rim_edge_lengths(aniso[0])
    assert len(along) > 20 and len(across) > 20
    assert np.median(across) < 2.0 * HE
    assert np.median(along) > 0.5 * HC
    assert np.median(along) > 1.6 * np.median(across)  # 0.74 against 0.36 mm when written
    assert np.median(along) > 3 * HE  # the isotropic refinement's would be about HE


def test_aniso_rim_size_coarsens_the_rim_alone(aniso, tmp_path):
    """rim_size = 3 HE: the rim's elements grow, the channel's edges keep HE (fewer elements)."""
    path = tmp_path / "rim.msh"
    info = build_cup_mesh(DESIGN, path, h=H, h_channel=HC, h_edge=HE, edge_mesh="aniso", rim_size=3 * HE)
    along, across = rim_edge_lengths(path)
    along0, across0 = rim_edge_lengths(aniso[0])
    # far fewer (and longer) edges within HE of the rim
    assert len(along) + len(across) < 0.5 * (len(along0) + len(across0))
    assert info.tetrahedra < aniso[1].tetrahedra
    # the channel's edges are refined as before: edges this short near its floor outline
    xyz, tets, _tris, _tags = read_msh22(path)
    z_floor = DESIGN.H4 + DESIGN.H3
    pairs = np.unique(np.sort(np.vstack([tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]), 1), axis=0)
    mid = (xyz[pairs[:, 0]] + xyz[pairs[:, 1]]) / 2
    length = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1)
    assert np.percentile(length[np.abs(mid[:, 2] - z_floor) < HE], 5) < 1.5 * HE


def test_aniso_first_passes_floor_the_across_size_and_the_last_takes_the_metric(plain, tmp_path, monkeypatch):
    """Every pass but the last floors the across size at EDGE_ANISO_FIRST_FLOOR_MM (above HE
    here), the last asks for HE; a floor below HE changes nothing.  (mmg3d leaves the mesh as
    it is here: the other tests remesh for real with the floor.)"""
    import mmgpy

    monkeypatch.setattr(mmgpy.MmgMesh3D, "remesh", lambda self, **kwargs: None)
    seen: list[float] = []
    metric = edges.edge_metric

    def spy(points, samples, background, h_edge, *args, **kwargs):
        seen.append(h_edge if h_edge is not None else float(samples.sizes.min()))
        return metric(points, samples, background, h_edge, *args, **kwargs)

    monkeypatch.setattr(edges, "edge_metric", spy)
    floor = edges.EDGE_ANISO_FIRST_FLOOR_MM
    assert floor is not None and floor > HE
    path = tmp_path / "m.msh"
    path.write_bytes(plain.read_bytes())
    edges.adapt_to_edges(path, 0.4, HC, passes=3, first_floor=floor)
    assert seen == [floor, floor, 0.4]
    seen.clear()
    path.write_bytes(plain.read_bytes())
    edges.adapt_to_edges(path, 0.4, HC, passes=2, rim_size=0.8, first_floor=floor)
    assert seen == [floor, 0.4]  # the per-sample sizes (rim 0.8, the rest 0.4) floored, then not
    seen.clear()
    path.write_bytes(plain.read_bytes())
    edges.adapt_to_edges(path, 0.4, HC, passes=2, first_floor=0.1)
    assert seen == [0.4, 0.4]


def test_aniso_mesh_solves_with_every_label(tmp_path):
    """FreeFEM reads the remeshed file: its volume and labelled areas equal meshio's of the same file
    (edges at 0.4 mm: 105 k unknowns, half the time of HE's mesh)."""
    fid = Fidelity(name="linear", mesh_size=H, channel_size=HC, edge_size=0.4, edge_mesh="aniso")
    report = solve(DESIGN, [2.0, 16.0], fidelity=fid, keep=tmp_path / "keep")
    assert all(r.ok for r in report.results), [r.reason for r in report.results]
    volume, areas = mesh_volume_and_areas(tmp_path / "keep" / "mesh.msh")
    assert report.mesh["body_volume_mesh"] == pytest.approx(volume, rel=1e-9)
    for name in ("base", "chamber", "channel", "free"):  # FreeFEM's areas by label number
        assert report.mesh["areas"][str(SURFACES[name])] == pytest.approx(areas[name], rel=1e-9)
    # linear: F in proportion to the load, of one sign
    f2, f16 = (r.F_N for r in report.results)
    assert f16 / f2 == pytest.approx(8.0, rel=0.02)


def test_edge_mesh_option_is_checked():
    with pytest.raises(DesignError, match="edge_mesh 'hex' is unknown"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.1, edge_mesh="hex")
    with pytest.raises(DesignError, match="give an edge_size"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_mesh="aniso")
    iso = Fidelity(name="hyperelastic", mesh_size=2, channel_size=1, edge_size=0.1)
    assert "edge_mesh" not in iso.params()  # the ids of cases made before the option stay
    assert "aniso_mesher" not in iso.params()
    aniso = Fidelity(name="hyperelastic", mesh_size=2, channel_size=1, edge_size=0.1, edge_mesh="aniso").params()
    assert aniso["edge_mesh"] == "aniso"
    assert aniso["aniso_mesher"] == ANISO_MESHER_REVISION == 2  # the floored first pass changed its meshes
    # across the edges only, sizes down to 0.01 mm are allowed (0.05 mm for the isotropic refinement)
    assert Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.025, edge_mesh="aniso").edge_size == 0.025
    with pytest.raises(DesignError, match=r"edge_size = 0\.025 mm is outside the allowed range 0\.05"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.025)
    with pytest.raises(DesignError, match=r"edge_size = 0\.005 mm is outside the allowed range 0\.01"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.005, edge_mesh="aniso")
    # the rim's own size: aniso only, in the ids only when it differs from edge_size
    kw = dict(name="hyperelastic", mesh_size=2, channel_size=1, edge_size=0.05, edge_mesh="aniso")
    assert Fidelity(**kw, rim_size=0.25).params()["rim_size"] == 0.25
    assert "rim_size" not in Fidelity(**kw, rim_size=0.05).params()
    with pytest.raises(DesignError, match="applies to edge_mesh 'aniso' only"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.1, rim_size=0.25)
    with pytest.raises(DesignError, match=r"rim_size = 0\.001 mm is outside the allowed range 0\.01"):
        Fidelity(**kw, rim_size=0.001)
    with pytest.raises(MeshError, match="edge_mesh 'hex'"):
        build_cup_mesh(DESIGN, "/nonexistent/x.msh", h=2.0, h_edge=0.5, edge_mesh="hex")
    # the rim fallback: hyperelastic aniso only, coarser than the rim, in the ids when set
    assert Fidelity(**kw, rim_fallback=0.25).params()["rim_fallback"] == 0.25
    assert "rim_fallback" not in Fidelity(**kw).params()
    with pytest.raises(DesignError, match="applies to the hyperelastic fidelity with edge_mesh 'aniso' only"):
        Fidelity(**{**kw, "name": "linear"}, rim_fallback=0.25)
    with pytest.raises(DesignError, match="applies to the hyperelastic fidelity with edge_mesh 'aniso' only"):
        Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.1, rim_fallback=0.25)
    with pytest.raises(DesignError, match=r"rim_fallback = 0\.2 mm must be coarser than the rim's size, 0\.25 mm"):
        Fidelity(**kw, rim_size=0.25, rim_fallback=0.2)
    with pytest.raises(DesignError, match=r"rim_fallback = 0\.05 mm must be coarser than the rim's size, 0\.05 mm"):
        Fidelity(**kw, rim_fallback=0.05)
    with pytest.raises(DesignError, match=r"rim_fallback = 30 mm is outside the allowed range"):
        Fidelity(**kw, rim_fallback=30)


def test_hyperelastic_production_is_anisotropic_on_the_rigid_substrate_only():
    from dataclasses import astuple

    from cupflow.model.fidelity import SETTINGS

    settings = SETTINGS["hyperelastic"]
    prod = Fidelity(name="hyperelastic")
    assert prod.edge_mesh == "aniso" and prod.rim_fallback == settings.rim_fallback
    assert (prod.mesh_size, prod.channel_size, prod.edge_size) == astuple(settings.production)
    assert prod.solver == "mumps-blr-ooc"
    assert prod.for_substrate("rigid") is prod
    soft = prod.for_substrate("soft")  # no anisotropic path there: the isotropic production sizes
    assert soft.edge_mesh == "iso" and soft.rim_fallback is None
    assert (soft.mesh_size, soft.channel_size, soft.edge_size) == astuple(settings.production_iso)
    # whose low-rank factors would not fit in 2 GB: its own solver, unless one was asked for
    assert soft.solver == Fidelity(name="hyperelastic", edge_mesh="iso").solver == "mumps-single-ooc"
    asked = Fidelity(name="hyperelastic", solver="mumps-ooc").for_substrate("soft")
    assert asked.solver == "mumps-ooc" and asked.edge_mesh == "iso"
    # sizes of one's own are isotropic unless asked; the linear production stays isotropic
    assert Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.5).edge_mesh == "iso"
    assert Fidelity(name="linear").edge_mesh == "iso"
    assert Fidelity(name="hyperelastic", edge_mesh="iso") == soft
    # a fallback no coarser than the rim asked for is not added
    assert Fidelity(name="hyperelastic", edge_size=0.3).rim_fallback is None
    # an anisotropic fidelity of one's own is not swapped on the soft substrate: solve refuses it by name
    own = Fidelity(name="hyperelastic", mesh_size=2, edge_size=0.1, edge_mesh="aniso")
    assert own.for_substrate("soft") is own


class _FakeRuns:
    """Stands in for the mesher and FreeFEM in ``solve``'s rim fallback (orchestration only):
    the first run fails at ``fold_at`` kPa and above with ``code``; the fallback run (its
    fidelity's rim at the fallback size) solves every load unless ``fallback_fails``."""

    def __init__(self, code: str = "inversion", fold_at: float = 16.0, fallback_fails: bool = False):
        self.code, self.fold_at, self.fallback_fails = code, fold_at, fallback_fails
        self.calls: list[tuple[float | None, list[float]]] = []
        self.meshes: list[float | None] = []
        self.dp_min: list[float | None] = []
        self.forecasts: list[float] = []
        self.dp2_max: list[float | None] = []

    def mesh(self, design, path, **kw):
        from cupflow.mesh.gmsh import MeshInfo

        self.meshes.append(kw.get("rim_size"))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("")
        return MeshInfo(path=str(path), h=kw["h"], nodes=10, tetrahedra=20, triangles=30, seconds=1.0)

    def run(self, design, substrate, loads, fidelity, wd, info, keep, templates, timeout, t0, options=None):
        from cupflow.model.result import LoadResult, SolveReport

        self.calls.append((fidelity.rim_size, list(loads)))
        self.dp_min.append(None if options is None else options.dp_min)
        self.dp2_max.append(None if options is None else options.dp2_max)
        fallback = fidelity.rim_fallback is None
        out = []
        for p in loads:
            if (fallback and not self.fallback_fails) or p < self.fold_at:
                out.append(LoadResult(p_in_kPa=p, status="ok", dV_mm3=p, dP_kPa=-p, F_N=p * (2 if fallback else 1)))
            elif p == self.fold_at:
                why = "an element inverted" if not fallback else "Newton diverged"
                out.append(LoadResult(p_in_kPa=p, status="failed", reason=why, extras={"reason_code": self.code}))
            else:
                out.append(LoadResult(p_in_kPa=p, status="failed", reason="an earlier load was not reached"))
        rep = SolveReport(results=out, mesh={"unknowns": 500 if fallback else 1000, "tetrahedra": 7})
        rep.timings = {"mesh_s": 1.0, "freefem_s": 10.0, "total_s": 11.0}
        rep.peak_memory_MB = 300.0 if fallback else 200.0
        return rep


@pytest.fixture
def fake_runs(monkeypatch):
    """Installs :class:`_FakeRuns`; ``rim_strain`` is the fold forecast the fake screening gives
    (None: the screening fails), -0.01 by default, a rim that does not fold."""
    import cupflow.mesh
    from cupflow.errors import SolveError
    from cupflow.fidelities.hyperelastic import fold
    from cupflow.fidelities.hyperelastic import solve as hyperelastic

    def install(rim_strain: float | None = -0.01, **kw):
        fake = _FakeRuns(**kw)
        monkeypatch.setattr(cupflow.mesh, "build_cup_mesh", fake.mesh)
        monkeypatch.setattr(hyperelastic, "_run_mesh", fake.run)

        def forecast(design, substrate, load, wd, *, templates, timeout):
            fake.forecasts.append(load)
            if rim_strain is None:
                raise SolveError("the screening failed")
            return fold.Forecast(rim_strain=rim_strain, load_kPa=load, tetrahedra=400, seconds=2.0)

        monkeypatch.setattr(fold, "forecast", forecast)
        return fake

    return install


FALLBACK = Fidelity(
    name="hyperelastic", mesh_size=2, channel_size=1, edge_size=0.1, edge_mesh="aniso", rim_fallback=0.25
)


def test_rim_fallback_solves_the_loads_not_reached_again_on_a_coarser_rim(fake_runs, tmp_path):
    fake = fake_runs(fold_at=9.0)
    report = solve(DESIGN, [2.0, 9.0, 16.0], fidelity=FALLBACK, workdir=tmp_path)
    assert fake.meshes == [None, 0.25]  # the first mesh keeps the edge size at the rim
    assert fake.calls == [(None, [2.0, 9.0, 16.0]), (0.25, [9.0, 16.0])]
    # the first run gives up at a coarse step (the fold), the fallback walks as far as it must
    from cupflow.fidelities.hyperelastic.solve import FOLD_DP_KPA

    assert fake.dp_min == [FOLD_DP_KPA, None] and FOLD_DP_KPA > NewtonOptions().dp_min
    r2, r9, r16 = report.results
    assert [r.status for r in report.results] == ["ok", "ok", "ok"]
    assert r2.F_N == 2.0 and "rim_fallback" not in r2.extras  # the first run's number stays
    assert (r9.F_N, r16.F_N) == (18.0, 32.0)  # the fallback's
    facts = r9.extras["rim_fallback"]
    assert facts["rim_size_mm"] == 0.25 and facts["unknowns"] == 500
    assert facts["first_reason"] == "an element inverted"
    assert report.mesh["unknowns"] == 1000  # the first mesh's facts stay the report's
    assert report.timings["freefem_s"] == 20.0 and report.timings["mesh_s"] == 2.0
    assert report.peak_memory_MB == 300.0
    assert (tmp_path / "rim_fallback").is_dir()
    assert fake.forecasts == [16.0]  # the forecast looks at the largest load
    assert report.timings["forecast_s"] == 2.0


@pytest.mark.parametrize("rim_strain", [-0.2, -0.086])
def test_a_rim_forecast_to_fold_goes_to_the_coarser_rim_at_once(fake_runs, tmp_path, rim_strain):
    fake = fake_runs(rim_strain=rim_strain, fold_at=9.0)
    report = solve(DESIGN, [2.0, 9.0, 16.0], fidelity=FALLBACK, workdir=tmp_path)
    assert fake.meshes == [0.25]  # no first mesh: one mesh, one walk
    assert fake.calls == [(0.25, [2.0, 9.0, 16.0])]
    # the walk's own smallest step (no first run to give up early), its steps capped in p^2
    from cupflow.fidelities.hyperelastic.solve import FORECAST_DP2_MAX

    assert fake.dp_min == [NewtonOptions().dp_min] and fake.dp2_max == [FORECAST_DP2_MAX]
    assert [r.F_N for r in report.results] == [4.0, 18.0, 32.0]
    for r in report.results:
        facts = r.extras["rim_fallback"]
        assert facts["rim_size_mm"] == 0.25 and facts["forecast"]["rim_strain"] == rim_strain
        assert facts["first_reason"].startswith("fold forecast: the rim's mean smallest principal strain at 16 kPa")
    assert report.mesh["unknowns"] == 500  # the facts of the mesh solved
    assert report.timings["forecast_s"] == 2.0


def test_a_failed_forecast_leaves_the_first_mesh_to_find_the_fold(fake_runs):
    fake = fake_runs(rim_strain=None, fold_at=9.0)
    report = solve(DESIGN, [2.0, 9.0, 16.0], fidelity=FALLBACK)
    assert fake.meshes == [None, 0.25] and len(fake.calls) == 2
    assert all(r.ok for r in report.results) and "forecast_s" not in report.timings


def test_the_forecast_reads_the_strain_of_a_known_field():
    """The smallest principal strain of an affine displacement is that of its gradient's
    symmetric part, on any tetrahedron (numpy's eigenvalues of the matrix written out)."""
    from cupflow.fidelities.hyperelastic.fold import smallest_principal_strain

    rng = np.random.default_rng(3)
    points = rng.normal(size=(40, 3))
    tets = np.array([rng.choice(40, 4, replace=False) for _ in range(25)])
    grad = np.array([[0.01, 0.03, -0.02], [0.0, -0.05, 0.01], [0.04, 0.0, 0.02]])
    got = smallest_principal_strain(points, tets, points @ grad.T + 0.7)
    want = np.linalg.eigvalsh(0.5 * (grad + grad.T))[0]
    assert np.allclose(got, want, rtol=0, atol=1e-12)


def test_the_forecast_sees_the_rim_of_the_screening_mesh(tmp_path):
    """The tetrahedra at the rim have a vertex on the chamber's ellipse at z = H4 and ring it in plan."""
    from cupflow.fidelities.hyperelastic.fold import rim_tetrahedra
    from cupflow.mesh import build_mesh
    from cupflow.model.design import Substrate
    from cupflow.model.fidelity import SCREENING

    info = build_mesh(DESIGN, Substrate(), SCREENING, tmp_path / "mesh.msh")
    points, tets, _, _, _ = edges.read_msh(info.path)
    at = rim_tetrahedra(DESIGN, points, tets)
    assert 0 < at.sum() < len(tets) / 4
    dims = geometry.dimensions(DESIGN)
    on_rim = np.unique(tets[at])
    radius = np.hypot(points[on_rim, 0] / dims.a, points[on_rim, 1] / dims.b)
    near = (np.abs(radius - 1) < 1e-6) & (np.abs(points[on_rim, 2] - DESIGN.H4) < 1e-6)
    angles = np.arctan2(points[on_rim[near], 1] / dims.b, points[on_rim[near], 0] / dims.a)
    assert np.ptp(angles) > 0.9 * np.pi / 2  # the quarter ring, from one symmetry plane to the other


@pytest.mark.parametrize("code", ["limit_point", "solver_error"])
def test_rim_fallback_leaves_other_failures_alone(fake_runs, code):
    fake = fake_runs(code=code)
    report = solve(DESIGN, [2.0, 16.0], fidelity=FALLBACK)
    assert len(fake.calls) == 1
    assert [r.status for r in report.results] == ["ok", "failed"]


def test_rim_fallback_that_fails_too_keeps_both_reasons(fake_runs):
    fake = fake_runs(fold_at=9.0, fallback_fails=True)
    report = solve(DESIGN, [2.0, 9.0, 16.0], fidelity=FALLBACK)
    assert len(fake.calls) == 2
    r2, r9, r16 = report.results
    assert r2.ok and not r9.ok and not r16.ok
    assert r9.reason == "an element inverted; with the rim at 0.25 mm: Newton diverged"
    assert r9.F_N is None and "rim_fallback" not in r9.extras


@pytest.mark.slow
@pytest.mark.parametrize("forecast", [True, False], ids=["forecast", "found-by-the-first-mesh"])
def test_design1_rim_folds_and_the_fallback_reaches_16_kpa(tmp_path, monkeypatch, forecast):
    """design1 at the production default (0.065 mm across the edges, the 0.25 mm rim fallback):
    its sharp rim folds before 16 kPa.  The screening forecasts the fold and every load is
    solved on the 0.25 mm rim at once (about 4 minutes).  With the forecast turned off, the
    first mesh finds the fold (an element inverts or Newton diverges near 14 kPa), the fallback's
    0.25 mm rim reaches 16 kPa and 2 and 9 kPa stay the first mesh's (about 8-10 minutes).  Both
    paths solve 16 kPa on the same coarser rim.  (The fold depends on the load path: with
    loads 9 and 16 alone the 0.1 mm mesh passed 14.8 kPa.)"""
    from cupflow.fidelities.hyperelastic import fold

    if not forecast:
        monkeypatch.setattr(fold, "FOLD_RIM_STRAIN", -math.inf)
    fid = Fidelity(name="hyperelastic")
    assert fid.rim_fallback == 0.25
    report = solve(PRESETS["design1"], [2.0, 9.0, 16.0], fidelity=fid, workdir=tmp_path)
    r2, r9, r16 = report.results
    assert all(r.ok for r in report.results), [r.reason for r in report.results]
    facts = r16.extras["rim_fallback"]
    assert facts["rim_size_mm"] == 0.25
    if forecast:
        assert all("rim_fallback" in r.extras for r in report.results)
        assert facts["forecast"]["rim_strain"] <= fold.FOLD_RIM_STRAIN
    else:
        assert "rim_fallback" not in r2.extras and "rim_fallback" not in r9.extras
        assert facts["first_reason"].startswith(("an element inverted", "Newton diverged")), facts["first_reason"]
        assert facts["unknowns"] < report.mesh["unknowns"]  # the coarser rim has fewer elements
    # suction grows faster than the load as the wall bends (design1 bends away from the substrate)
    assert 0 < r2.F_N and r9.F_N / r2.F_N > 9 / 2 and r16.F_N / r9.F_N > 16 / 9
