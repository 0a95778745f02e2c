"""``cupflow plot``: figures of a results file, and the drawing of a design."""

from __future__ import annotations

import click

from cupflow.cli import main
from cupflow.cli.common import design_from_options, design_options, friendly
from cupflow.cli.results import MU, PRESS, library_messages, note, selection_options
from cupflow.model.fidelity import FIDELITIES
from cupflow.model.ids import PULLS

_RESULTS = click.argument("results", type=click.Path(dir_okay=False))

_OUT = click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(dir_okay=False),
    help="Figure file; its extension picks the format: .png, .svg or .pdf.",
)

_DPI = click.option(
    "--dpi",
    type=click.IntRange(min=50, max=1200),
    default=150,
    show_default=True,
    help="Resolution of a PNG in dots per inch (SVG and PDF are vector).",
)

_LOAD = click.option(
    "--load", type=float, default=None, metavar="KPA", help="Input pressure in kPa (default: the largest stored)."
)


@main.group()
def plot() -> None:
    """Figures of a results file, and drawings of designs (PNG, SVG or PDF by the -o suffix).

    Each figure is of one substrate, fidelity and mesh (by default the most
    accurate in the file) and names them in its title.

    \b
    Example:
        cupflow plot parallel paper.h5 -o figures/parallel.png
        cupflow plot design --preset design1 -o figures/design1.png
    """


@plot.command("parallel")
@_RESULTS
@_OUT
@_LOAD
@selection_options
@click.option(
    "--bands",
    default=None,
    metavar="F1,F2,...",
    help="Colour by F bands with these edges in N, comma-separated, e.g. 0.133,0.496 (default: a colour bar of F).",
)
@click.option(
    "--top",
    type=click.IntRange(min=0),
    default=5,
    show_default=True,
    help="How many of the best designs to highlight and name (the best in black).",
)
@_DPI
@friendly
@library_messages
def plot_parallel(results, output, dpi, load, substrate, fidelity, mesh, bands, top) -> None:  # type: ignore[no-untyped-def]
    """Parallel coordinates: a line per design through R, W, H1..H4 and F, coloured by F.

    \b
    Example:
        cupflow plot parallel paper.h5 -o parallel.png --load 16
        cupflow plot parallel paper.h5 -o parallel.pdf --bands 0.133,0.496 --top 3
    """
    from cupflow.analysis.groups import choose
    from cupflow.analysis.plots import plot_file
    from cupflow.store.results import read_results

    sel = choose(read_results(results), substrate=substrate, fidelity=fidelity, mesh=mesh)
    note(sel)
    click.echo(plot_file("parallel", sel, output, dpi=dpi, load=load, bands=bands, top=top))


@plot.command("loads")
@_RESULTS
@_OUT
@click.option("--designs", default=None, metavar="NAMES", help="Comma-separated design labels or preset names.")
@click.option(
    "--top",
    type=click.IntRange(min=1),
    default=None,
    help="Instead of --designs: the N best designs at the largest load.",
)
@selection_options
@_DPI
@friendly
@library_messages
def plot_loads(results, output, dpi, designs, top, substrate, fidelity, mesh) -> None:  # type: ignore[no-untyped-def]
    """F against input pressure for the named designs (labels or presets), or the --top N.

    \b
    Example:
        cupflow plot loads paper.h5 --designs design1,design2,design3 -o loads.svg
        cupflow plot loads paper.h5 --top 3 --substrate rigid -o loads.png
    """
    from cupflow.analysis.groups import choose
    from cupflow.analysis.plots import plot_file
    from cupflow.store.results import read_results

    names = _names(designs, top)
    sel = choose(read_results(results), substrate=substrate, fidelity=fidelity, mesh=mesh)
    note(sel)
    click.echo(plot_file("loads", sel, output, dpi=dpi, designs=names, top=top))


@plot.command("envelopes")
@_RESULTS
@_OUT
@click.option("--top", type=click.IntRange(min=1), default=5, show_default=True, help="How many designs to draw.")
@click.option(
    "--margin",
    type=float,
    default=0.8,
    show_default=True,
    metavar="FRACTION",
    help="Rank the designs by F at this fraction of their own p_crit, as `cupflow rank --margin`.",
)
@selection_options
@_DPI
@friendly
@library_messages
def plot_envelopes(results, output, top, margin, substrate, fidelity, mesh, dpi) -> None:  # type: ignore[no-untyped-def]
    """The walks to ballooning of the best envelopes (sweep --scenario envelope), p_crit marked.

    \b
    Example:
        cupflow plot envelopes envelopes.h5 --top 5 -o envelopes.png
    """
    from cupflow.analysis.groups import choose
    from cupflow.analysis.plots import plot_file
    from cupflow.store.results import read_results

    sel = choose(read_results(results), substrate=substrate, fidelity=fidelity, mesh=mesh, scenario="envelope")
    note(sel)
    click.echo(plot_file("envelopes", sel, output, dpi=dpi, top=top, margin=margin))


def _names(designs: str | None, top: int | None) -> list[str] | None:
    """--designs as a list of names, or None for --top; one of them is needed."""
    if designs and top:
        raise click.UsageError("give --designs or --top, not both.")
    if not designs and not top:
        raise click.UsageError("give --designs NAME,NAME,... or --top N.")
    return [d.strip() for d in designs.split(",") if d.strip()] if designs else None


@plot.command("pulls")
@_RESULTS
@_OUT
@click.option(
    "--scenario",
    type=click.Choice(sorted(PULLS)),
    default=None,
    help="The pulls to draw (default: the file's one pull direction).",
)
@MU
@PRESS
@click.option("--designs", default=None, metavar="NAMES", help="Comma-separated design labels or preset names.")
@click.option(
    "--top",
    type=click.IntRange(min=1),
    default=None,
    help="Instead of --designs: the N best designs by the force resisted at the largest load.",
)
@selection_options
@_DPI
@friendly
@library_messages
def plot_pulls(results, output, scenario, mu, press, designs, top, substrate, fidelity, mesh, dpi) -> None:  # type: ignore[no-untyped-def]
    """The largest force each design resisted in its pull (sweep --scenario pull-normal or
    pull-shear) against the actuation load, for the named designs or the --top N.

    An open marker is a load where the cup was still attached when the mount
    had moved --max-pull: the force it resisted is a lower bound.

    \b
    Example:
        cupflow plot pulls pulls.h5 --top 3 -o pulls.png
        cupflow plot pulls pulls.h5 --scenario pull-shear --mu 0.8 --designs design1,design2 -o shear.svg
    """
    from cupflow.analysis.groups import choose, pull_scenario
    from cupflow.analysis.plots import plot_file
    from cupflow.store.results import read_results

    names = _names(designs, top)
    df = read_results(results)
    sel = choose(
        df,
        substrate=substrate,
        fidelity=fidelity,
        mesh=mesh,
        scenario=scenario or pull_scenario(df),
        mu=mu,
        press=press,
    )
    note(sel)
    click.echo(plot_file("pulls", sel, output, dpi=dpi, designs=names, top=top))


@plot.command("substrates")
@click.argument("results", nargs=-1, required=True, type=click.Path(dir_okay=False))
@_OUT
@click.option(
    "--load", type=float, default=None, metavar="KPA", help="Input pressure in kPa (default: the largest paired)."
)
@click.option(
    "--fidelity",
    type=click.Choice(FIDELITIES),
    default=None,
    help="Only this fidelity (default: the most accurate on both substrates).",
)
@click.option(
    "--rigid-mesh", default=None, metavar="LABEL", help="The rigid substrate's mesh, as --mesh of `cupflow rank`."
)
@click.option(
    "--soft-mesh", default=None, metavar="LABEL", help="The soft substrate's mesh, as --mesh of `cupflow rank`."
)
@_DPI
@friendly
@library_messages
def plot_substrates(results, output, dpi, load, fidelity, rigid_mesh, soft_mesh) -> None:  # type: ignore[no-untyped-def]
    """Soft against rigid substrate F for the designs stored on both (in one or more RESULTS files).

    Each substrate's cases are of one fidelity and mesh: by default its most
    accurate (the hyperelastic production mesh is anisotropic on the rigid
    substrate and isotropic on the soft one); the title names both.

    \b
    Example:
        cupflow plot substrates paper.h5 -o substrates.png
        cupflow plot substrates paper-rigid.h5 paper-soft.h5 -o substrates.png
    """
    import pandas as pd

    from cupflow.analysis.plots import plot_file
    from cupflow.analysis.rank import paired_substrates
    from cupflow.store.results import read_results

    frames = [read_results(r) for r in results]
    df = pd.concat(frames, ignore_index=True).drop_duplicates("case_id", keep="last") if len(frames) > 1 else frames[0]
    pairing = paired_substrates(df, load, fidelity, rigid_mesh=rigid_mesh, soft_mesh=soft_mesh)
    note(pairing)
    click.echo(plot_file("substrates", pairing, output, dpi=dpi))


@plot.command("design")
@design_options
@_OUT
@_DPI
@friendly
def plot_design(preset_name, output, dpi, **params) -> None:  # type: ignore[no-untyped-def]
    """A drawing of one design: its top view (chamber, spiral channel, outline) and its section.

    The design is a preset or its parameters, as `cupflow solve` takes them
    (lengths in mm); R, W, H1..H4 and L are marked on the drawing.

    \b
    Example:
        cupflow plot design --preset design1 -o design1.png
        cupflow plot design --R 2 --W 1.15 --H1 1.5 --H2 3 --H3 1 --H4 1.5 -o mine.pdf
    """
    from cupflow.analysis.drawing import draw_file

    click.echo(draw_file(design_from_options(preset_name, params), output, dpi=dpi))
