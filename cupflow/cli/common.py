"""Helpers shared by the commands."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, TypeVar

import click

from cupflow.errors import CupflowError, DesignError, SolveError
from cupflow.model import geometry
from cupflow.model.design import DEFAULT_SLAB_EXTENT, PRESETS, Design, Substrate, preset
from cupflow.model.fidelity import EDGE_MESHES, ELEMENTS, FIDELITIES, Fidelity, resolve_fidelity
from cupflow.model.loads import check_loads
from cupflow.model.solvers import SOLVERS

F = TypeVar("F", bound=Callable[..., Any])

#: The exit code of a command that finished but has failed cases (a failed load of
#: ``solve``, failed cases in a ``sweep``): 1 is an error that stopped the command, 2 a usage error.
EXIT_FAILED_CASES = 3


def friendly(func: F) -> F:
    """Turn a CupflowError into a click error: one paragraph, exit code 1, no traceback."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except CupflowError as err:
            raise click.ClickException(str(err)) from err

    return wrapper  # type: ignore[return-value]


def parse_loads(text: str) -> tuple[float, ...]:
    """'2,9,16' -> (2.0, 9.0, 16.0), checked as every solve checks its loads (:func:`check_loads`)."""
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            out.append(float(part))
        except ValueError:
            raise click.BadParameter(
                f"{part!r} is not a number; give pressures in kPa like 2,9,16.", param_hint="'--loads'"
            ) from None
    try:
        return tuple(check_loads(out))
    except SolveError as err:
        raise click.BadParameter(str(err), param_hint="'--loads'") from None


_PARAM_OPTIONS = ("R", "W", "H1", "H2", "H3", "H4", "N", "A", "L")

_WALL = f"at least {geometry.MIN_WALL_MM:g} mm"
_CAVITY = f"at least {geometry.MIN_CAVITY_MM:g} mm"
_DEFAULT = {f.name: f.default for f in dataclasses.fields(Design)}

#: What each design option is, its unit and its limit (docs/model.md sections 2 and 3).
PARAM_HELP = {
    "R": "Aspect ratio of the chamber's ellipse: its major over its minor diameter (a ratio, at least 1).",
    "W": f"Width of the channel in mm, {_CAVITY}.",
    "H1": f"Thickness of the top wall, from the channel's roof to the top of the body, in mm, {_WALL}.",
    "H2": f"Height of the channel in mm, {_CAVITY}.",
    "H3": f"Thickness of the bottom wall, from the chamber's ceiling to the channel's floor, in mm, {_WALL}.",
    "H4": f"Height of the chamber (the seal wall's height) in mm, {_CAVITY}.",
    "N": f"Revolutions of the spiral channel (a number of turns) [default: {_DEFAULT['N']:g}].",
    "A": f"Base area of the chamber in mm^2 [default: {_DEFAULT['A']:g}, a 25 mm circle's].",
    "L": f"Width of the seal wall (the lip) around the chamber in mm, {_WALL} [default: {_DEFAULT['L']:g}].",
}


def design_options(func):  # type: ignore[no-untyped-def]
    """--preset plus one option per design parameter (overrides the preset)."""
    for name in reversed(_PARAM_OPTIONS):
        func = click.option(f"--{name}", name, type=float, default=None, help=PARAM_HELP[name])(func)
    func = click.option(
        "--preset",
        "preset_name",
        default=None,
        metavar="NAME",
        help=f"A named design: {', '.join(PRESETS)}; the options below override its parameters.",
    )(func)
    return func


def design_from_kwargs(preset_name: str | None, options: dict[str, Any]) -> Design:
    """The design of a command's options: takes the design parameters (design_options) out of
    ``options``, leaving the command's own."""
    return design_from_options(preset_name, {name: options.pop(name) for name in _PARAM_OPTIONS})


def design_from_options(preset_name: str | None, params: dict[str, float | None]) -> Design:
    given = {k: v for k, v in params.items() if v is not None}
    if preset_name is not None:
        base = preset(preset_name)
        return dataclasses.replace(base, **given, name=base.name if not given else "") if given else base
    missing = [k for k in ("R", "W", "H1", "H2", "H3", "H4") if k not in given]
    if missing:
        raise DesignError(
            f"give --preset NAME ({', '.join(PRESETS)}) or every design parameter; missing: "
            + ", ".join(f"--{m}" for m in missing)
            + "."
        )
    return Design(**given)  # type: ignore[arg-type]


def parse_extent(text: str) -> float | None:
    """``--slab-extent``: a number of mm, or ``full`` (None: the whole slab)."""
    if text.strip().lower() == "full":
        return None
    try:
        return float(text)
    except ValueError:
        raise DesignError(f"--slab-extent {text!r} is neither a number of mm nor 'full'.") from None


#: The options that choose a fidelity and its mesh (``solve``, ``envelope``): the one place
#: a user's sizes, solver and element become a Fidelity is :func:`fidelity_from_options`.
_FIDELITY_OPTIONS = [
    click.option(
        "--fidelity",
        type=click.Choice(FIDELITIES),
        default="hyperelastic",
        show_default=True,
        help="hyperelastic: the large-deformation answer (Yeoh, Newton); linear: the small-strain estimate the "
        "screening ranks with, seconds instead of minutes.",
    ),
    click.option(
        "--mesh-size",
        type=float,
        default=None,
        help="Element size in mm (default: the production sizes; alone, a uniform mesh of this size).",
    ),
    click.option("--channel-size", type=float, default=None, help="Element size on the channel walls in mm."),
    click.option(
        "--edge-size",
        type=float,
        default=None,
        help="Element size in mm along the singular edges: the chamber's rim, the base ring's "
        "and the channel's edges (default: the production size).",
    ),
    click.option(
        "--edge-mesh",
        type=click.Choice(EDGE_MESHES),
        default=None,
        help="iso: the edge size along and across the edges (gmsh); aniso: the edge size across them only, "
        "growing with the distance, the channel size along them (mmg3d; rigid substrate) "
        "[default: aniso at the hyperelastic production sizes on the rigid substrate, else iso].",
    ),
    click.option(
        "--rim-size",
        type=float,
        default=None,
        help="With --edge-mesh aniso: the size across the chamber's rim in mm (default: the edge size). "
        "0.25 lets a design whose rim folds at high loads (design1 at 16 kPa) solve.",
    ),
    click.option(
        "--rim-fallback",
        type=float,
        default=None,
        help="Hyperelastic with --edge-mesh aniso: solve the loads a first run cannot reach (an element "
        "inverts or Newton diverges: the rim folds) again with the rim this many mm across.",
    ),
    click.option(
        "--element",
        type=click.Choice(ELEMENTS),
        default="p2p1",
        show_default=True,
        help="p2p1: Taylor-Hood mixed displacement-pressure; p2: plain P2 displacement.",
    ),
    click.option(
        "--solver",
        type=click.Choice(SOLVERS),
        default=None,
        help="Sparse direct solver [default at the production mesh: mumps-single-ooc for linear, "
        "mumps-blr-ooc for hyperelastic; on a mesh you size, mumps for linear, mumps-single for hyperelastic].",
    ),
]

#: The options that choose the substrate and its slab.
_SUBSTRATE_OPTIONS = [
    click.option(
        "--substrate",
        type=click.Choice(["rigid", "soft"]),
        default="rigid",
        show_default=True,
        help="What the cup's base is bonded to: a rigid plane, or a soft Ecoflex slab (the --slab-* options).",
    ),
    click.option(
        "--slab-size", type=float, default=120.0, show_default=True, help="Soft slab's side in mm (a square slab)."
    ),
    click.option("--slab-thickness", type=float, default=5.0, show_default=True, help="Soft slab's thickness in mm."),
    click.option(
        "--slab-stiffness",
        type=float,
        default=1.0,
        show_default=True,
        help="Soft slab's modulus over the body's (Ecoflex 00-30 = 1).",
    ),
    click.option(
        "--slab-extent",
        default=str(DEFAULT_SLAB_EXTENT),
        show_default=True,
        metavar="MM|full",
        help="Model the slab this far beyond the body's outline, or the full slab.",
    ),
]


def fidelity_options(func: F) -> F:
    """--fidelity, the mesh sizes, --element and --solver."""
    for option in reversed(_FIDELITY_OPTIONS):
        func = option(func)
    return func


def substrate_options(func: F) -> F:
    """--substrate and the --slab-* options."""
    for option in reversed(_SUBSTRATE_OPTIONS):
        func = option(func)
    return func


def substrate_from_options(options: dict[str, Any]) -> Substrate:
    """The Substrate of :func:`substrate_options`' values (popped from ``options``)."""
    kind = options.pop("substrate")
    size, thickness = options.pop("slab_size"), options.pop("slab_thickness")
    stiffness, extent = options.pop("slab_stiffness"), options.pop("slab_extent")
    if kind != "soft":
        return Substrate(kind=kind)
    return Substrate(
        kind="soft",
        slab_size=size,
        slab_thickness=thickness,
        stiffness_factor=stiffness,
        extent=parse_extent(extent),
    )


def fidelity_from_options(options: dict[str, Any], substrate: Substrate) -> Fidelity:
    """The Fidelity of :func:`fidelity_options`' values (popped from ``options``) on ``substrate``."""
    keys = ("mesh_size", "channel_size", "edge_size", "edge_mesh", "rim_size", "rim_fallback", "solver")
    given = {k: options.pop(k) for k in keys}
    return resolve_fidelity(options.pop("fidelity"), element=options.pop("element"), substrate=substrate.kind, **given)
