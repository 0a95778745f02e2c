"""What one solve asks for (:class:`Fidelity`) and what it returns.

:class:`LoadResult` is one case (design, substrate, load, fidelity); its
``to_json`` gives exactly the keys of ``cupflow solve --json``.
:class:`SolveReport` is one FreeFEM run over a design's loads.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from cupflow.errors import DesignError

FIDELITIES = ("linear", "hyperelastic")
ELEMENTS = ("p2p1", "p2")  # Taylor-Hood mixed u-p (default), plain P2 displacement
SOLVERS = ("mumps", "mumps-keep", "mumps-ooc", "mumps-single", "mumps-single-ooc", "umfpack64")
#: Volume quadrature of the linear stiffness: FreeFEM's default rule, or the
#: 4-point rule exact for degree 2 ("exact": the P2/P1 and P2 stiffness with
#: piecewise-constant moduli on straight tetrahedra is a degree-2 polynomial, so
#: the matrix is the same to rounding, and its assembly about 35 % cheaper).
QUADRATURES = ("default", "exact")
#: How the singular edges are refined (cupflow.mesh.EDGE_MESHES): "iso", gmsh's
#: size field (``edge_size`` along and across the edges), or "aniso", mmg3d's
#: anisotropic remeshing (``edge_size`` across at the edge, growing with the
#: distance; ``channel_size`` along).
EDGE_MESHES = ("iso", "aniso")

#: Ambient pressure (kPa), MODEL.md section 1.
P0_KPA = 101.325


#: Production mesh sizes per fidelity (mm), the defaults of :class:`Fidelity`:
#: the cheapest setting whose F is within 2 % of the converged reference on the
#: three presets at every load (docs/performance.md, "Production settings").
#: linear: the edge-graded convergence study's level 1.19 / 0.595 / 0.297 mm
#: (gmsh, isotropic).  hyperelastic: 2 mm in the bulk, 1 mm on the channel walls
#: and 0.065 mm across the singular edges, anisotropic (mmg3d, the channel size
#: along them, :data:`PRODUCTION_EDGE_MESH`), with the rim fallback of
#: :data:`PRODUCTION_RIM_FALLBACK`.
PRODUCTION: dict[str, dict[str, float | None]] = {
    "linear": {"mesh_size": 1.19, "channel_size": 0.595, "edge_size": 0.297},
    "hyperelastic": {"mesh_size": 2.0, "channel_size": 1.0, "edge_size": 0.065},
}

#: The revision of the anisotropic mesher (:func:`cupflow.edges.adapt_to_edges`), in the case
#: ids of ``edge_mesh="aniso"`` cases: its meshes, and so their F, change with it.  2: the
#: first mmg3d pass floors the across size (``EDGE_ANISO_FIRST_FLOOR_MM``; F moved by up to
#: 0.5 % on design3 at 0.08 mm); 1 (not in the ids): two passes to the full metric.
ANISO_MESHER_REVISION = 2

#: The production edge refinement per fidelity (``edge_mesh`` left out).
PRODUCTION_EDGE_MESH = {"linear": "iso", "hyperelastic": "aniso"}

#: The production rim fallback (mm; ``rim_fallback`` left out, aniso only): a load whose
#: Newton walk breaks down where the rim folds (design1 at 16 kPa) is solved again with the
#: rim this size across, the coarsest rim measured to change F by at most 1.5 %.
PRODUCTION_RIM_FALLBACK = {"hyperelastic": 0.25}

#: The isotropic production sizes (``edge_mesh="iso"`` with the sizes left out): the
#: hyperelastic fidelity on the soft substrate, which has no anisotropic path, and any
#: isotropic solve at production.  hyperelastic: the isotropic study's level with the
#: smallest worst error (3.6-4.2 % off on design3, docs/performance.md).
PRODUCTION_ISO: dict[str, dict[str, float | None]] = {
    "linear": PRODUCTION["linear"],
    "hyperelastic": {"mesh_size": 1.19, "channel_size": 0.595, "edge_size": 0.297},
}


#: The sparse solver each fidelity uses unless told otherwise, on a mesh the
#: caller sized.  Linear: FreeFEM's MUMPS_seq (one factorisation).
#: Hyperelastic: cupflow's plugins, the tangent kept in cupflow_yeoh with
#: single-precision factors refined in double (``mumps-single``; a stalled
#: refinement refactorises in double): as fast as ``mumps-keep`` on the
#: 2 / 1 / 0.5 mm mesh (40.2 s against 39.4 s on design1) in two thirds of its
#: memory (0.71 against 1.09 GB), faster at production (docs/performance.md).
DEFAULT_SOLVER = {"linear": "mumps", "hyperelastic": "mumps-single"}

#: The solver at the production mesh (the sizes left out): single-precision
#: factors out of core.  On design3's production mesh (531,309 unknowns) it
#: keeps a worker under 2 GB at about the in-core time: hyperelastic 293.6 s
#: and 1.43 GB (in core 289.5 s and 4.27 GB, ``mumps-keep`` 326.0 s and
#: 6.70 GB), linear 80.4 s and 1.88 GB (MUMPS_seq 126.8 s and 7.27 GB).  On the
#: coarse meshes out of core costs about 20 % more time, so it is not the
#: default there.  The factors (about 2.5 GB at production) go to files in
#: the work folder.
PRODUCTION_SOLVER = {"linear": "mumps-single-ooc", "hyperelastic": "mumps-single-ooc"}

#: Solvers whose answers are another's, so their cases share its id: the same
#: factorisation (``mumps-keep``, ``mumps-ooc``), or single-precision factors
#: refined in double to 1e-12 |b| (F within 1e-8 of MUMPS_seq's in the tests,
#: 1e-14 on design1 and design3; the Newton tolerance is 1e-7).
SAME_NUMBERS_AS = {
    "mumps-keep": "mumps",
    "mumps-ooc": "mumps",
    "mumps-single": "mumps",
    "mumps-single-ooc": "mumps",
}


@dataclass(frozen=True)
class Fidelity:
    """How a design is solved.  Sizes in mm."""

    name: str = "linear"
    # Sizes left out (mesh_size None) take the fidelity's PRODUCTION sizes; a
    # mesh_size given alone is a uniform mesh of that size.
    mesh_size: float = None  # type: ignore[assignment]  # element size away from the channel and the edges
    channel_size: float | None = None  # element size on the channel walls (None: mesh_size)
    element: str = "p2p1"
    # None: PRODUCTION_SOLVER of the fidelity at the production sizes, else DEFAULT_SOLVER
    solver: str = None  # type: ignore[assignment]
    edge_size: float | None = None  # element size along the singular edges (None: no edge refinement)
    netgen: bool = True  # optimise the tetrahedra with Netgen after gmsh's own pass (False: gmsh's only, faster)
    quadrature: str = "default"  # linear stiffness: "default" (FreeFEM's rule) or "exact" (degree 2, cheaper)
    # edge refinement: "iso" (gmsh) or "aniso" (mmg3d, edge_size across only); None: the
    # fidelity's PRODUCTION_EDGE_MESH at the production sizes, else "iso"
    edge_mesh: str = None  # type: ignore[assignment]
    # aniso only: the across size at the chamber's rim (None: edge_size).  Resolved finer than
    # about 0.2 mm, design1's compressed rim folds onto itself at 11-15 kPa (no self-contact in
    # the model) and Newton stalls (docs/performance.md, "design1 and the chamber's rim")
    rim_size: float | None = None
    # aniso, hyperelastic only: when a load's Newton walk breaks down (an inverted element,
    # divergence: what a folding rim gives), solve the loads not reached again on a mesh with
    # this rim size; those results say so in their extras (``rim_fallback``).  None: no retry
    rim_fallback: float | None = None

    def __post_init__(self) -> None:
        if self.name not in FIDELITIES:
            raise DesignError(f"fidelity {self.name!r} is unknown; pick one of {', '.join(FIDELITIES)}.")
        production = self.mesh_size is None
        if self.edge_mesh is None:
            object.__setattr__(self, "edge_mesh", PRODUCTION_EDGE_MESH[self.name] if production else "iso")
        if production:
            prod = (PRODUCTION if self.edge_mesh == PRODUCTION_EDGE_MESH[self.name] else PRODUCTION_ISO)[self.name]
            object.__setattr__(self, "mesh_size", prod["mesh_size"])
            if self.channel_size is None:
                object.__setattr__(self, "channel_size", prod["channel_size"])
            if self.edge_size is None:
                object.__setattr__(self, "edge_size", prod["edge_size"])
            fallback = PRODUCTION_RIM_FALLBACK.get(self.name)
            rim = self.rim_size or self.edge_size
            if self.edge_mesh == "aniso" and self.rim_fallback is None and fallback and rim and rim < fallback:
                object.__setattr__(self, "rim_fallback", fallback)
        if self.element not in ELEMENTS:
            raise DesignError(f"element {self.element!r} is unknown; pick one of {', '.join(ELEMENTS)}.")
        if self.solver is None:
            object.__setattr__(self, "solver", (PRODUCTION_SOLVER if production else DEFAULT_SOLVER)[self.name])
        if self.solver not in SOLVERS:
            raise DesignError(f"solver {self.solver!r} is unknown; pick one of {', '.join(SOLVERS)}.")
        if not isinstance(self.netgen, bool):
            raise DesignError(f"netgen = {self.netgen!r} must be True or False.")
        if self.quadrature not in QUADRATURES:
            raise DesignError(f"quadrature {self.quadrature!r} is unknown; pick one of {', '.join(QUADRATURES)}.")
        if self.edge_mesh not in EDGE_MESHES:
            raise DesignError(f"edge_mesh {self.edge_mesh!r} is unknown; pick one of {', '.join(EDGE_MESHES)}.")
        if self.edge_mesh == "aniso" and self.edge_size is None:
            raise DesignError("edge_mesh 'aniso' refines along the edges: give an edge_size too.")
        if self.rim_size is not None and self.edge_mesh != "aniso":
            raise DesignError(f"rim_size = {self.rim_size!r} applies to edge_mesh 'aniso' only.")
        if self.rim_fallback is not None and (self.edge_mesh != "aniso" or self.name != "hyperelastic"):
            raise DesignError(
                f"rim_fallback = {self.rim_fallback!r} applies to the hyperelastic fidelity with edge_mesh "
                "'aniso' only."
            )
        if self.quadrature != "default" and self.name != "linear":
            raise DesignError(f"quadrature {self.quadrature!r} applies to the linear fidelity only, not {self.name!r}.")
        for name in ("mesh_size", "channel_size", "edge_size", "rim_size", "rim_fallback"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise DesignError(f"{name} = {v!r} must be a positive number of mm.")
            # across the edges only, the anisotropic refinement affords smaller sizes
            low = 0.01 if name in ("edge_size", "rim_size", "rim_fallback") and self.edge_mesh == "aniso" else 0.05
            if v < low or v > 20:
                raise DesignError(f"{name} = {v:g} mm is outside the allowed range {low:g} to 20 mm.")
            object.__setattr__(self, name, float(v))

        if self.rim_fallback is not None and self.rim_fallback <= (self.rim_size or self.edge_size or 0.0):
            raise DesignError(
                f"rim_fallback = {self.rim_fallback:g} mm must be coarser than the rim's size, "
                f"{self.rim_size or self.edge_size:g} mm: a retry on the same or a finer rim folds again."
            )

    def for_substrate(self, kind: str) -> Fidelity:
        """The fidelity to solve on a ``kind`` substrate: the soft substrate has no anisotropic
        path, so the anisotropic production default becomes the isotropic one there
        (:data:`PRODUCTION_ISO`); any other fidelity is itself."""
        if kind == "rigid" or self.edge_mesh != "aniso":
            return self
        if self == Fidelity(name=self.name, element=self.element, solver=self.solver):
            return Fidelity(name=self.name, element=self.element, solver=self.solver, edge_mesh="iso")
        return self

    @property
    def h_channel(self) -> float:
        return self.mesh_size if self.channel_size is None else self.channel_size

    @property
    def h_edge(self) -> float | None:
        """Element size along the singular edges: chamber rim, base ring, channel edges (None: not refined)."""
        return self.edge_size

    def params(self) -> dict[str, Any]:
        """What decides the numbers; ``edge_size`` only when set, ``netgen`` only when off,
        ``quadrature``, ``edge_mesh``, ``rim_size`` and ``rim_fallback`` only when not the default (the ids of cases
        made before those options existed stay as they were); with ``edge_mesh="aniso"`` the
        mesher's revision (:data:`ANISO_MESHER_REVISION`); the solver by the numbers it
        gives (:data:`SAME_NUMBERS_AS`)."""
        d = asdict(self)
        d["solver"] = SAME_NUMBERS_AS.get(d["solver"], d["solver"])
        if d["edge_size"] is None:
            del d["edge_size"]
        if d["netgen"]:
            del d["netgen"]
        if d["quadrature"] == "default":
            del d["quadrature"]
        if d["edge_mesh"] == "iso":
            del d["edge_mesh"]
        else:
            d["aniso_mesher"] = ANISO_MESHER_REVISION
        if d["rim_size"] is None or d["rim_size"] == d.get("edge_size"):
            del d["rim_size"]
        if d["rim_fallback"] is None:
            del d["rim_fallback"]
        return d


#: The linear screening fidelity (issue 5): ranks the 1008 designs of
#: workflows/paper.toml cheaply.  A 4 mm mesh in the bulk and 1.5 mm on the
#: channel walls (no edge refinement), gmsh's optimiser only (no Netgen pass:
#: about 0.3 s less meshing) and the exact degree-2 quadrature (the same
#: matrix, about a third less assembly); P2/P1 elements, MUMPS (UMFPACK64 is
#: about 2x slower at this size), the same BCs and gas coupling as production.
#: Chosen with
#:     python benchmarks/screening.py --seed 0 --per-design    (and --seed 1)
#: as the best-ranking candidate at about 1.6 s per design or less: against the
#: graded mesh 2 / 1 / 0.5 mm on two stratified samples of 16 designs, Spearman's
#: rho of F(16 kPa) 0.997 and 0.974 (0.992 over the 32; the uniform 2 mm mesh
#: with Netgen: 0.986 at 1.6x the cost), median |F error| 6.5 % and 8.3 %; about
#: 18 k unknowns, 1.5-1.6 s CPU per design (gmsh + FreeFEM + parsing; 2.3-2.4 s
#: wall with other jobs holding the machine at load 3).  Its F is a ranking
#: estimate (up to about 17 % of the largest |F| off), not a value to quote.
SCREENING = Fidelity(name="linear", mesh_size=4.0, channel_size=1.5, netgen=False, quadrature="exact")


@dataclass
class LoadResult:
    """One case: a design at one input pressure."""

    p_in_kPa: float
    status: str  # "ok" or "failed"
    dV_mm3: float | None = None
    dP_kPa: float | None = None
    F_N: float | None = None
    V0_mm3: float | None = None
    reason: str = ""
    iterations: int = 0  # Newton iterations (0 for the linear fidelity)
    load_steps: int = 0
    residual: float | None = None  # final relative residual of the solve
    min_detF: float | None = None  # smallest det F seen (hyperelastic)
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "p_in_kPa": self.p_in_kPa,
            "dV_mm3": self.dV_mm3,
            "dP_kPa": self.dP_kPa,
            "F_N": self.F_N,
            "V0_mm3": self.V0_mm3,
            "status": self.status,
        }
        if self.status != "ok":
            d["reason"] = self.reason
        d["iterations"] = self.iterations
        d["load_steps"] = self.load_steps
        d["residual"] = self.residual
        if self.min_detF is not None:
            d["min_detF"] = self.min_detF
        d.update(self.extras)
        return d


@dataclass
class SolveReport:
    """One FreeFEM run over a design's loads, with the facts of the run."""

    results: list[LoadResult]
    mesh: dict[str, Any] = field(default_factory=dict)  # h, nodes, tets, triangles, unknowns
    timings: dict[str, float] = field(default_factory=dict)  # mesh_s, assembly_s, factor_s, solve_s, total_s
    peak_memory_MB: float | None = None
    freefem_version: str = ""
    log_path: str = ""
    workdir: str = ""


def boyle_dP(dV: float, V0: float, P0: float = P0_KPA) -> float:
    """Chamber gauge pressure after a volume change (isothermal ideal gas)."""
    return P0 * (V0 / (V0 + dV) - 1.0)


def attachment_force(dP: float, area_mm2: float) -> float:
    """Attachment force in N (kPa x mm^2 = mN): positive under suction."""
    return -dP * area_mm2 * 1e-3
