"""``cupflow pull``: actuate a design, then pull its mount off or sideways until it lets go."""

from __future__ import annotations

import json

import click

from cupflow.cli import main
from cupflow.cli.common import (
    EXIT_FAILED_CASES,
    design_from_kwargs,
    design_options,
    fidelity_from_options,
    fidelity_options,
    friendly,
    substrate_from_options,
    substrate_options,
)
from cupflow.fidelities.hyperelastic.options import DEFAULT_MU
from cupflow.model.design import DEFAULT_LOADS
from cupflow.model.ids import PULL_HELD, pressed_words
from cupflow.scenarios.pull import (
    DEFAULT_MAX_MM,
    DEFAULT_STEP_MM,
    DIRECTIONS,
    MAX_PRESS_N,
    Pull,
    check_pull,
    plot_pull,
    pull,
)


@main.command(name="pull")
@design_options
@click.option(
    "--load",
    type=float,
    default=max(DEFAULT_LOADS),
    show_default=True,
    help="Actuation load in kPa before the pull (the study's largest by default).",
)
@click.option(
    "--direction",
    type=click.Choice(sorted(DIRECTIONS)),
    default="normal",
    show_default=True,
    help="normal: straight off the substrate (+z); shear: along the chamber's major axis (+x).",
)
@click.option(
    "--mu",
    type=float,
    default=DEFAULT_MU,
    show_default=True,
    help="Coulomb friction coefficient of the lip on the substrate (docs/model.md, 'Contact, seal and pull-off').",
)
@click.option(
    "--max-pull", type=float, default=DEFAULT_MAX_MM, show_default=True, help="Largest mount displacement in mm."
)
@click.option("--step", type=float, default=DEFAULT_STEP_MM, show_default=True, help="First displacement step in mm.")
@click.option(
    "--press",
    type=float,
    default=0.0,
    show_default=True,
    help=f"Push the cup's top onto the substrate with this force (N, at most {MAX_PRESS_N:g}) before actuating "
    "it, its chamber vented, and keep it on through the actuation: the surgeon's preload. 0: no press.",
)
@fidelity_options
@substrate_options
@click.option(
    "--json", "as_json", is_flag=True, help="Print one JSON object: max_force_N, detached_at_mm, reason, curve."
)
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Draw the force against the displacement to this file (PNG, SVG or PDF by the suffix), the detachment marked.",
)
@click.option("--dpi", type=click.IntRange(min=50, max=1200), default=150, show_default=True, help="PNG resolution.")
@click.option("--timeout", type=float, default=None, help="Give up on FreeFEM after this many seconds.")
@friendly
def pull_command(  # type: ignore[no-untyped-def]
    preset_name, load, direction, mu, max_pull, step, press, as_json, plot_path, dpi, timeout, **options
) -> None:
    """Actuate a design to --load, then pull its mount until the cup lets go.

    The base rests on the substrate in unilateral contact with Coulomb friction
    (--mu).  After the actuation the top (the tool's mount) is held rigid and
    moved along --direction in controlled steps; the walk stops at detachment:
    the seal opening (a gap from the chamber to the outside) or the lip sliding
    as a whole.  The hyperelastic fidelity, on the rigid plane or on the soft
    slab (--substrate soft), whose surface under the base is then split from it.

    A lip that slides open as the friction takes hold of it is not attached,
    with the friction it held at and slid open at (design1 needs about 2).

    A press (--press N) first pushes the cup onto the substrate, as a surgeon
    does, and keeps pushing while the channel is inflated: the lip, pressed
    on, can hold at a lower --mu.

    \b
    Example:
        cupflow pull --preset design1 --load 16 --mu 10 --direction normal --plot pull.png
        cupflow pull --R 2.5 --W 1.3 --H1 1 --H2 3 --H3 2 --H4 1 --press 0.5 --direction shear
        cupflow pull --preset design1 --direction shear --mu 10 --json
    """
    design = design_from_kwargs(preset_name, options)
    sub = substrate_from_options(options)
    # the fidelity the pull solves at (check_pull's: the pull's own mesh where the sizes are left out)
    _, fid = check_pull(sub, load, direction, mu, fidelity_from_options(options, sub), max_pull, step, press)
    result = pull(
        design, sub, load, direction, mu=mu, fidelity=fid, max_mm=max_pull, step_mm=step, press_N=press, timeout=timeout
    )
    label = {"design": design.label(), "fidelity": fid.name, "mesh": fid.mesh_label()}
    if as_json:
        click.echo(json.dumps({**label, **result.to_json()}, indent=2))
    else:
        _echo(design.label(), fid.describe(), result)
    if plot_path is not None:
        title = (
            f"{design.label()}: {direction} pull at {load:g} kPa, mu {mu:g}{pressed_words(press)}, "
            f"{sub.kind} substrate\n{fid.describe()}"
        )
        out = plot_pull(result, title, plot_path, dpi=dpi)
        if not as_json:
            click.echo(f"figure: {out}")
    if not result.detached and result.reason not in PULL_HELD | {"not_attached"}:
        click.echo(f"Error: the pull stopped before detachment: {result.reason_text}", err=True)
        click.get_current_context().exit(EXIT_FAILED_CASES)


def _echo(label: str, fid_text: str, r: Pull) -> None:
    click.echo(
        f"{label}, {r.direction} pull at {r.load_kPa:g} kPa on the {r.substrate} substrate, mu {r.mu:g}: {fid_text}"
    )
    a = r.attached
    if r.reason == "press_failed":
        left = f" (the chamber's height left: {r.pressed['height_left']:.0%})" if r.pressed else ""
        click.echo(f"not pressed: {r.reason_text}{left}")
        return
    if not a.ok:
        click.echo(f"actuation failed: {a.reason}")
        return
    if r.reason == "not_attached":
        where = f"; the gap starts at ({r.where[0]:.2f}, {r.where[1]:.2f}) mm" if r.where else ""
        why = r.detail or r.reason_text
        click.echo(f"not attached: {why}{where} (actuated with the lip sticking: dP {a.dP_kPa:.3g} kPa)")
        return
    click.echo(f"attached: F {a.F_N:.5g} N, dP {a.dP_kPa:.5g} kPa (base in contact)")
    if r.pressed:
        click.echo(
            f"pressed onto the substrate with {r.pressed['force_N']:.4g} N before the actuation, the chamber vented "
            f"(the top settled {-r.pressed['top_settlement_mm']:.3g} mm, the chamber's height left "
            f"{r.pressed['height_left']:.0%}), and through it; the held mount then takes the push over"
        )
    click.echo(f"{'mm':>8} {'force N':>10} {'dP kPa':>10} {'contact mm^2':>13} {'slipping mm^2':>14} {'slid mm':>9}")
    for p in r.curve:
        click.echo(
            f"{p.displacement_mm:8.4g} {p.force_N:10.5g} {p.dP_kPa:10.5g} {p.contact_area_mm2:13.4g} "
            f"{p.slip_area_mm2:14.4g} {p.slide_mm:9.3g}"
        )
    if r.max_force_N is not None:
        click.echo(
            f"largest force resisted: {r.max_force_N:.4g} N (the seal opens at the lip's nodes: on a lip about one "
            "element across, as on the uniform 2 mm mesh, this is about 30 % below finer meshes', docs/model.md, "
            "'Where this ends')"
        )
    if r.max_node_depth_mm is not None:
        surface = "the plane" if r.substrate == "rigid" else "the slab's surface"
        click.echo(
            f"the base's nodes went at most {r.max_node_depth_mm:.3g} mm below {surface} (the contact holds the "
            "base faces' interior points, and a node between them can sink, as the lip's outer edge does where the "
            "cup rocks: docs/model.md, 'Where this ends')"
        )
    if r.substrate == "soft" and r.max_slide_mm is not None:
        click.echo(
            f"the lip slid at most {r.max_slide_mm:.3g} mm along the slab: its faces stay paired with the "
            "slab's while that is small against the lip's elements (docs/model.md, 'Contact, seal and pull-off')"
        )
    if r.detached:
        where = f" at ({r.where[0]:.2f}, {r.where[1]:.2f}) mm on the chamber's rim" if r.where else ""
        click.echo(
            f"detached between {r.curve[-1].displacement_mm:.4g} and {r.detached_at_mm:.4g} mm{where}: {r.reason_text}"
        )
    else:
        click.echo(f"not detached: {r.reason_text}")
    _echo_cost(r.timings)


def _echo_cost(t: dict[str, float]) -> None:
    """What the pull cost, the actuation told from the walk (the script's own clock)."""
    if "actuation_s" not in t:
        return
    click.echo(
        f"cost: {t['total_s']:.0f} s in all (meshing {t['mesh_s']:.1f} s); the actuation {t['actuation_s']:.0f} s, "
        f"{t['actuation_factorisations']:.0f} of the {t['factorisations']:.0f} factorisations and "
        f"{t['actuation_tangents']:.0f} of the {t['tangents']:.0f} tangents"
    )
