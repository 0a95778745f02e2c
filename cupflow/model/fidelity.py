"""How a design is solved: :class:`Fidelity`, its production settings, and the one
function that turns a user's options into one (:func:`resolve_fidelity`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from cupflow.errors import DesignError
from cupflow.model.solvers import SOLVER_TABLE, SOLVERS

FIDELITIES = ("linear", "hyperelastic")


ELEMENTS = ("p2p1", "p2")  # Taylor-Hood mixed u-p (default), plain P2 displacement


#: Volume quadrature of the linear stiffness: FreeFEM's default rule, or the
#: 4-point rule exact for degree 2 ("exact": the P2/P1 and P2 stiffness with
#: piecewise-constant moduli on straight tetrahedra is a degree-2 polynomial, so
#: the matrix is the same to rounding, and its assembly about 35 % cheaper).
QUADRATURES = ("default", "exact")


#: How the singular edges are refined (cupflow.model.fidelity.EDGE_MESHES): "iso", gmsh's
#: size field (``edge_size`` along and across the edges), or "aniso", mmg3d's
#: anisotropic remeshing (``edge_size`` across at the edge, growing with the
#: distance; ``channel_size`` along).
EDGE_MESHES = ("iso", "aniso")


#: Who meshes the body: "gmsh", its 3D boolean and mesh (every substrate, every edge
#: refinement), or "layers", the rigid-substrate cup as layers of its plan, unrefined
#: (:mod:`cupflow.mesh.layers`: no 3D boolean, about a third of gmsh's meshing time).
MESHERS = ("gmsh", "layers")


#: The revision of the anisotropic mesher (:func:`cupflow.mesh.edges.adapt_to_edges`), in the case
#: ids of ``edge_mesh="aniso"`` cases: its meshes, and so their F, change with it.  2: the
#: first mmg3d pass floors the across size (``EDGE_ANISO_FIRST_FLOOR_MM``; F moved by up to
#: 0.5 % on design3 at 0.08 mm); 1 (not in the ids): two passes to the full metric.
ANISO_MESHER_REVISION = 2


@dataclass(frozen=True)
class Sizes:
    """Element sizes in mm: the bulk, the channel walls, the singular edges."""

    mesh_size: float
    channel_size: float
    edge_size: float


@dataclass(frozen=True)
class Settings:
    """What a fidelity takes for the options a user leaves out (docs/performance.md,
    "Production settings")."""

    #: The production sizes: the cheapest setting whose F is within 2 % of the converged
    #: reference on the three presets at every load.
    production: Sizes
    #: The edge refinement at the production sizes.
    production_edge_mesh: str
    #: The isotropic production sizes: ``edge_mesh="iso"`` with the sizes left out (the soft
    #: substrate, which has no anisotropic path, and any isotropic solve at production).
    production_iso: Sizes
    #: The solver at the production sizes.
    production_solver: str
    #: The solver at the isotropic production sizes, where the larger mesh's low-rank factors,
    #: held in core, would take a worker past 2 GB.
    production_iso_solver: str
    #: The solver on a mesh the caller sized.
    sized_solver: str
    #: The rim fallback at the production sizes (mm; aniso only), None for none.
    rim_fallback: float | None = None
    #: A pull's uniform mesh (mm) with the sizes left out, None for the production sizes: the
    #: base in contact multiplies a solve's cost by the active set's passes, and at the
    #: production sizes (0.065 mm across the base's edges) a pull runs for hours.
    contact_mesh: float | None = None


#: Every fidelity's settings, the one table :class:`Fidelity` fills its defaults from.
#:
#: linear: the edge-graded convergence study's level 1.19 / 0.595 / 0.297 mm (gmsh,
#: isotropic); MUMPS_seq on a sized mesh (one factorisation).
#:
#: hyperelastic: 2 mm in the bulk, 1 mm on the channel walls and 0.065 mm across the
#: singular edges, anisotropic (mmg3d, the channel size along them); a load whose Newton
#: walk breaks down where the rim folds (design1 at 16 kPa) is solved again with the rim
#: 0.25 mm across, the coarsest rim measured to change F by at most 1.5 %.  Isotropic: the
#: isotropic study's level with the smallest worst error (3.6-4.2 % off on design3).  On a
#: sized mesh, cupflow's plugins with the tangent kept in cupflow_yeoh and single-precision
#: factors refined in double (``mumps-single``): as fast as ``mumps-keep`` on the
#: 2 / 1 / 0.5 mm mesh (40.2 s against 39.4 s on design1) in two thirds of its memory
#: (0.71 against 1.09 GB).
#:
#: At the hyperelastic production sizes (anisotropic): single-precision factors compressed by
#: block low-rank at 1e-3 (``mumps-blr-ooc``), Newton-Krylov's preconditioner.  Half the
#: factors' entries, so each preconditioner solve takes half the time: design1 168.3 s against
#: 213.1 s, design3 105.0 s against 143.9 s, at most 1.59 GB (the compressed factors stay in
#: core), the same F to 1e-9.  On the isotropic production mesh it would take design3 to 2.35 GB.
#:
#: Everywhere else at production: single-precision factors out of core (``mumps-single-ooc``).  On
#: design3's isotropic production mesh (531,309 unknowns) it keeps a worker under 2 GB at about the
#: in-core time: hyperelastic 293.6 s and 1.43 GB (in core 289.5 s and 4.27 GB,
#: ``mumps-keep`` 326.0 s and 6.70 GB), linear 80.4 s and 1.88 GB (MUMPS_seq 126.8 s and
#: 7.27 GB).  On the coarse meshes out of core costs about 20 % more time, so it is not
#: the sized-mesh default.  The factors (about 2.5 GB at production) go to files in the
#: work folder.
SETTINGS: dict[str, Settings] = {
    "linear": Settings(
        production=Sizes(1.19, 0.595, 0.297),
        production_edge_mesh="iso",
        production_iso=Sizes(1.19, 0.595, 0.297),
        production_solver="mumps-single-ooc",
        production_iso_solver="mumps-single-ooc",
        sized_solver="mumps",
    ),
    "hyperelastic": Settings(
        production=Sizes(2.0, 1.0, 0.065),
        production_edge_mesh="aniso",
        production_iso=Sizes(1.19, 0.595, 0.297),
        production_solver="mumps-blr-ooc",
        production_iso_solver="mumps-single-ooc",
        sized_solver="mumps-single",
        rim_fallback=0.25,
        # the uniform 2 mm mesh of the pull figures (docs/model.md, "Contact, seal and pull-off")
        contact_mesh=2.0,
    ),
}

#: What each fidelity's F is, in the words of a table's header.
DESCRIPTIONS = {
    "linear": "small strain: F is a screening estimate for ranking, not the large-deformation answer",
    "hyperelastic": "large deformation, Yeoh",
}

if set(SETTINGS) != set(FIDELITIES) or set(DESCRIPTIONS) != set(FIDELITIES):
    raise ImportError(f"fidelity settings {sorted(SETTINGS)} do not match FIDELITIES {sorted(FIDELITIES)}")


@dataclass(frozen=True)
class Fidelity:
    """How a design is solved.  Sizes in mm."""

    # the large-deformation answer unless the linear screening estimate is asked for
    name: str = "hyperelastic"
    # Sizes left out (mesh_size None) take the fidelity's production sizes (SETTINGS); a
    # mesh_size given alone is a uniform mesh of that size.
    mesh_size: float = None  # type: ignore[assignment]  # element size away from the channel and the edges
    channel_size: float | None = None  # element size on the channel walls (None: mesh_size)
    element: str = "p2p1"
    # None: the fidelity's production solver at the production sizes, else its sized_solver
    solver: str = None  # type: ignore[assignment]
    edge_size: float | None = None  # element size along the singular edges (None: no edge refinement)
    netgen: bool = True  # optimise the tetrahedra with Netgen after gmsh's own pass (False: gmsh's only, faster)
    quadrature: str = "default"  # linear stiffness: "default" (FreeFEM's rule) or "exact" (degree 2, cheaper)
    # edge refinement: "iso" (gmsh) or "aniso" (mmg3d, edge_size across only); None: the
    # fidelity's production_edge_mesh at the production sizes, else "iso"
    edge_mesh: str = None  # type: ignore[assignment]
    # aniso only: the across size at the chamber's rim (None: edge_size).  Resolved finer than
    # about 0.2 mm, design1's compressed rim folds onto itself at 11-15 kPa (no self-contact in
    # the model) and Newton stalls (docs/performance.md, "design1 and the chamber's rim")
    rim_size: float | None = None
    # aniso, hyperelastic only: when a load's Newton walk breaks down (an inverted element,
    # divergence: what a folding rim gives), solve the loads not reached again on a mesh with
    # this rim size; those results say so in their extras (``rim_fallback``).  None: no retry
    rim_fallback: float | None = None
    # "gmsh" or "layers" (MESHERS): a layered mesh has no edge refinement, no Netgen pass and
    # no slab
    mesher: str = "gmsh"

    def __post_init__(self) -> None:
        if self.name not in FIDELITIES:
            raise DesignError(f"fidelity {self.name!r} is unknown; pick one of {', '.join(FIDELITIES)}.")
        if self.mesher not in MESHERS:
            raise DesignError(f"mesher {self.mesher!r} is unknown; pick one of {', '.join(MESHERS)}.")
        if self.mesher == "layers":
            if self.mesh_size is None or self.edge_size is not None or self.edge_mesh not in (None, "iso"):
                raise DesignError(
                    "mesher 'layers' meshes the plan at the sizes given, without edge refinement: give a "
                    "mesh_size (and a channel_size), no edge_size or edge_mesh."
                )
            object.__setattr__(self, "netgen", False)  # no tetrahedra of its own to optimise
        production = self.mesh_size is None
        settings = SETTINGS[self.name]
        if self.edge_mesh is None:
            object.__setattr__(self, "edge_mesh", settings.production_edge_mesh if production else "iso")
        # at the production sizes, the default edge mesh's settings or the isotropic ones
        default_mesh = self.edge_mesh == settings.production_edge_mesh
        if production:
            prod = settings.production if default_mesh else settings.production_iso
            object.__setattr__(self, "mesh_size", prod.mesh_size)
            if self.channel_size is None:
                object.__setattr__(self, "channel_size", prod.channel_size)
            if self.edge_size is None:
                object.__setattr__(self, "edge_size", prod.edge_size)
            fallback = settings.rim_fallback
            rim = self.rim_size or self.edge_size
            if self.edge_mesh == "aniso" and self.rim_fallback is None and fallback and rim and rim < fallback:
                object.__setattr__(self, "rim_fallback", fallback)
        if self.element not in ELEMENTS:
            raise DesignError(f"element {self.element!r} is unknown; pick one of {', '.join(ELEMENTS)}.")
        if self.solver is None:
            if not production:
                solver = settings.sized_solver
            else:
                solver = settings.production_solver if default_mesh else settings.production_iso_solver
            object.__setattr__(self, "solver", solver)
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
        (``production_iso`` of :data:`SETTINGS`, with its solver unless another was asked for);
        any other fidelity is itself."""
        if kind == "rigid" or self.edge_mesh != "aniso":
            return self
        if self.sizes_left_out():
            return Fidelity(name=self.name, element=self.element, solver=self._asked_solver(), edge_mesh="iso")  # type: ignore[arg-type]
        return self

    def _asked_solver(self) -> str | None:
        """The solver, or None when it is a production default (so that another mesh takes its
        own default)."""
        settings = SETTINGS[self.name]
        return None if self.solver in (settings.production_solver, settings.production_iso_solver) else self.solver

    def sizes_left_out(self) -> bool:
        """Whether this is its edge mesh's production default: every size, and all but the
        element and the solver, as :data:`SETTINGS` fills them in."""
        return self == Fidelity(name=self.name, element=self.element, solver=self.solver, edge_mesh=self.edge_mesh)

    def for_contact(self) -> Fidelity:
        """The fidelity a pull solves at: with the sizes left out (the production default on
        either substrate), the uniform ``contact_mesh`` of :data:`SETTINGS` with the sized
        solver, unless another solver was asked for; any other fidelity is itself."""
        settings = SETTINGS[self.name]
        size = settings.contact_mesh
        if size is None or not self.sizes_left_out():
            return self
        return Fidelity(name=self.name, element=self.element, solver=self._asked_solver(), mesh_size=size)  # type: ignore[arg-type]

    def mesh_label(self) -> str:
        """The mesh in a few words, for headers and titles (:func:`mesh_label`)."""
        return mesh_label(self.mesh_size, self.channel_size, self.edge_size, self.edge_mesh, self.mesher)

    def describe(self) -> str:
        """The fidelity and its mesh in a line: what a header names."""
        what = DESCRIPTIONS[self.name]
        fallback = f", rim fallback {self.rim_fallback:g} mm" if self.rim_fallback is not None else ""
        return f"{self.name} fidelity ({what}), mesh {self.mesh_label()}{fallback}, {self.element}, {self.solver}"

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
        gives (:attr:`cupflow.model.solvers.Solver.same_numbers_as`)."""
        d = asdict(self)
        d["solver"] = SOLVER_TABLE[d["solver"]].same_numbers_as or d["solver"]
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
        if d["mesher"] == "gmsh":
            del d["mesher"]
        return d


#: The linear screening fidelity: ranks the 1008 designs of workflows/paper.toml cheaply.  The
#: layered mesh (:mod:`cupflow.mesh.layers`): the plan at 4 mm, 3 mm along the channel's
#: outline, the channel's height in layers of at most 1.5 mm, the walls' and the chamber's of
#: at most 4 mm; no edge refinement; the exact degree-2 quadrature (the same matrix, about a
#: third less assembly); P2/P1 elements, the same BCs and gas coupling as production, and
#: single-precision factors refined in double (``mumps-single``).  About 16-17 k unknowns.
#: Chosen with
#:     python benchmarks/screening.py --seed 0 --per-design    (and --seed 1)
#: against the graded mesh 2 / 1 / 0.5 mm on two stratified samples of 16 designs, each
#: candidate solved in turn on each design: 0.96-0.98 s a design against 1.45-1.51 s for gmsh's
#: 4 / 1.5 mm mesh (its meshing 0.15-0.16 s against 0.51-0.52 s), Spearman's rho of F(16 kPa)
#: 0.997 and 0.915 (gmsh's 0.997 and 0.974: the layers under-predict the designs with a 1 mm
#: channel), the largest error 7.3 % and 9.4 % of the largest |F| (gmsh's 9.5 % and 16.7 %).
#: Over all 1008 designs the true top 10 lie within its best 118 (gmsh's: 100); docs/performance.md,
#: "Screening and its agreement".
#: Its F is a ranking estimate, not a value to quote.
SCREENING = Fidelity(
    name="linear", mesh_size=4.0, channel_size=3.0, mesher="layers", quadrature="exact", solver="mumps-single"
)

#: The shortlist of the designer's study (``cupflow sweep --shortlist M``): the screening's best
#: M at the hyperelastic fidelity on a uniform 2 mm mesh, to choose the designs the production
#: mesh solves.  The linear screening misses the large-deformation gain, which differs by design
#: (it grows with W); this mesh sees it at about 3.5 s a design in a 2-worker sweep, and ranks
#: as the production mesh does (docs/performance.md, "The designer's study").
SHORTLIST = Fidelity(name="hyperelastic", mesh_size=2.0)


def resolve_fidelity(
    name: str = "hyperelastic",
    *,
    mesh_size: float | None = None,
    channel_size: float | None = None,
    edge_size: float | None = None,
    edge_mesh: str | None = None,
    rim_size: float | None = None,
    rim_fallback: float | None = None,
    element: str = "p2p1",
    solver: str | None = None,
    substrate: str = "rigid",
) -> Fidelity:
    """The one way a user's options become a :class:`Fidelity`, for every command.

    An option left out (None) takes the fidelity's setting (:data:`SETTINGS`): sizes left
    out are the production ones; a ``mesh_size`` given alone is a uniform mesh of that
    size; the channel and edge sizes refine it; the solver left out is the one for the
    mesh that results (production or sized), never a solver chosen for another mesh.
    The result is the one to solve on ``substrate`` (:meth:`Fidelity.for_substrate`).
    """
    given = {
        "mesh_size": mesh_size,
        "channel_size": channel_size,
        "edge_size": edge_size,
        "edge_mesh": edge_mesh,
        "rim_size": rim_size,
        "rim_fallback": rim_fallback,
        "solver": solver,
    }
    kw: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    return Fidelity(name=name, element=element, **kw).for_substrate(substrate)


def parse_sizes(text: str | None, option: str = "--sizes") -> tuple[float, ...] | None:
    """``MESH[:CHANNEL[:EDGE]]`` in mm (e.g. ``2:1:0.5``), as the sweep and the benchmarks take it."""
    if text is None:
        return None
    try:
        sizes = tuple(float(v) for v in text.split(":"))
        if not 1 <= len(sizes) <= 3 or not all(math.isfinite(v) and v > 0 for v in sizes):
            raise ValueError
    except ValueError:
        raise DesignError(
            f"{option} {text!r}: give the sizes in mm as mesh[:channel[:edge]], positive numbers (2:1:0.5)."
        ) from None
    return sizes


def sized(name: str, sizes: tuple[float, ...] | list[float], **options: Any) -> Fidelity:
    """:func:`resolve_fidelity` on the mesh ``sizes`` = (mesh[, channel[, edge]]) in mm."""
    keys = ("mesh_size", "channel_size", "edge_size")
    given: dict[str, Any] = dict(zip(keys, sizes, strict=False))
    return resolve_fidelity(name, **given, **options)


def mesh_label(
    mesh_size: float,
    channel_size: float | None = None,
    edge_size: float | None = None,
    edge_mesh: str | None = "iso",
    mesher: str | None = "gmsh",
) -> str:
    """``2 / 1 / 0.065 mm (aniso)``: the bulk, channel-wall and edge sizes, as the results' columns
    hold them; ``4 / 3 mm (layers)`` for a layered mesh."""
    sizes = [mesh_size]
    if channel_size is not None and channel_size == channel_size and (channel_size != mesh_size or edge_size):
        sizes.append(channel_size)
    if edge_size is not None and edge_size == edge_size:  # NaN: no edge refinement (a results file's column)
        sizes.append(edge_size)
    text = " / ".join(f"{v:g}" for v in sizes) + " mm"
    if mesher == "layers":
        return f"{text} (layers)"
    if len(sizes) == 1:
        return f"uniform {text}"
    return f"{text} (aniso)" if edge_mesh == "aniso" else text
