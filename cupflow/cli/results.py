"""Commands over a results file: ``rank``, ``trends``, ``export``, ``results agreement`` (``plot``: cli/plots.py)."""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Callable
from typing import Any, TypeVar

import click

from cupflow.cli import main
from cupflow.cli.common import friendly
from cupflow.model.fidelity import FIDELITIES
from cupflow.model.ids import SCENARIOS

F = TypeVar("F", bound=Callable[..., Any])

_RESULTS = click.argument("results", type=click.Path(dir_okay=False))

#: The ``--mesh`` help: what a mesh is named by.
MESH_HELP = (
    "Only this mesh: its label as printed in headers (e.g. '4 / 1.5 mm', '2 / 1 / 0.065 mm (aniso)') "
    "or its sizes in mm, MESH[:CHANNEL[:EDGE]] (default: the fidelity's most accurate, see docs/results.md)."
)


def selection_options(func):  # type: ignore[no-untyped-def]
    """--substrate, --fidelity and --mesh: the one group of cases a command works on."""
    func = click.option("--mesh", default=None, metavar="LABEL", help=MESH_HELP)(func)
    func = click.option(
        "--fidelity",
        type=click.Choice(FIDELITIES),
        default=None,
        help="Only this fidelity (default: the most accurate present, hyperelastic over linear).",
    )(func)
    func = click.option(
        "--substrate",
        type=click.Choice(["rigid", "soft"]),
        default=None,
        help="Only this substrate (default: rigid when the file holds it).",
    )(func)
    return func


_LOAD = click.option(
    "--load", type=float, default=None, metavar="KPA", help="Input pressure in kPa (default: the largest stored)."
)

#: ``--mu``: which pulls, when a file holds pulls at several friction coefficients.
MU = click.option(
    "--mu",
    type=float,
    default=None,
    help="With a pull scenario: only the pulls at this friction coefficient (needed when the file holds several).",
)

#: ``--press``: which pulls, when a file holds pulls pressed on with several forces.
PRESS = click.option(
    "--press",
    type=float,
    default=None,
    help="With a pull scenario: only the pulls pressed on with this force in N, 0 for none (needed when the file "
    "holds several).",
)


class _EchoHandler(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        click.echo(record.getMessage(), err=True)


def library_messages(func: F) -> F:
    """Print what the library says of its own (``cupflow`` warnings: a file read back from its
    journal) as one line each on standard error, for the length of the command."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        logger = logging.getLogger("cupflow")
        handler = _EchoHandler(logging.WARNING)
        logger.addHandler(handler)
        try:
            return func(*args, **kwargs)
        finally:
            logger.removeHandler(handler)

    return wrapper  # type: ignore[return-value]


def note(sel: Any) -> None:
    """The selection's one-line note (the groups it left out) on standard error."""
    if sel.note:
        click.echo(sel.note, err=True)


def _fmt(v: object) -> str:
    if v is None:  # missing: NaN in the file, null in --json
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _table(rows: list[dict], columns: list[str]) -> str:
    cells = [[_fmt(r[c]) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


@main.command()
@_RESULTS
@_LOAD
@selection_options
@click.option("--top", type=click.IntRange(min=1), default=10, show_default=True, help="How many designs to list.")
@click.option(
    "--scenario",
    type=click.Choice(SCENARIOS),
    default=None,
    help="The cases to rank: attachment (the default) by F at --load; envelope, with --margin; pull-normal "
    "or pull-shear (sweep --scenario pull-...) by the force the cup resisted, max_force_N, at --load.",
)
@MU
@PRESS
@click.option(
    "--margin",
    type=float,
    default=None,
    metavar="FRACTION",
    help="Rank the envelope cases (sweep --scenario envelope) by F at this fraction of each design's own "
    "p_crit (0.8: a 20 % margin below it), instead of the attachment cases by F at --load.",
)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list of rows, best first (no header).")
@friendly
@library_messages
def rank(results, load, substrate, fidelity, mesh, top, scenario, mu, press, margin, as_json) -> None:  # type: ignore[no-untyped-def]
    """Rank the designs in RESULTS by attachment force F at one load.

    One substrate, fidelity and mesh at a time: by default the most accurate
    present (a note on standard error names the others; choose with
    --substrate, --fidelity, --mesh).  With --margin, the designs' envelopes
    are ranked by F at that fraction of their own p_crit: the force a design
    gives with a margin below the load where its channel starts to balloon.
    With --scenario pull-normal or pull-shear, the pulls are ranked by the
    largest force the cup resisted before it let go; designs not attached,
    or whose pull failed, are left out and counted.

    \b
    Example:
        cupflow rank paper.h5 --load 16 --top 10
        cupflow rank paper.h5 --fidelity linear --mesh '4 / 1.5 mm' --json
        cupflow rank envelopes.h5 --margin 0.8
        cupflow rank pulls.h5 --scenario pull-normal --load 9
    """
    from cupflow.analysis.groups import choose
    from cupflow.analysis.rank import F_SIGN, PULL_FORCE, header, rank_json, unranked
    from cupflow.analysis.rank import rank as rank_designs
    from cupflow.store.results import read_results

    if margin is not None or scenario == "envelope":
        if scenario not in (None, "envelope"):
            raise click.UsageError(f"--margin ranks envelopes: drop --scenario {scenario}.")
        if margin is None:
            raise click.UsageError("--scenario envelope ranks with --margin FRACTION, a fraction of each p_crit.")
        if load is not None:
            raise click.UsageError("--margin ranks at each design's own load below its p_crit: drop --load.")
        _rank_at_margin(results, margin, substrate, fidelity, mesh, top, mu, press, as_json)
        return
    sel = choose(
        read_results(results),
        substrate=substrate,
        fidelity=fidelity,
        mesh=mesh,
        scenario=scenario or "attachment",
        mu=mu,
        press=press,
    )
    note(sel)
    at, load_v = sel.at_load(load)
    table = rank_designs(sel, load_v, top=top)
    rows = rank_json(table)
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    place = ["rank", "design", "R", "W", "H1", "H2", "H3", "H4", "p_in_kPa"]
    if sel.pull is None:
        legend, columns, gone = F_SIGN, [*place, "F_N", "dP_kPa", "dV_mm3"], ""
    else:
        left = unranked(sel, load_v)
        legend, columns = PULL_FORCE, [*place, "max_force_N", "detached_at_mm", "pull_end"]
        gone = f" ({', '.join(f'{n} {status}' for status, n in left.items())}: left out)" if left else ""
    click.echo(f"top {len(rows)} of {header(sel, load_v, len(at))}{gone}")
    click.echo(legend)
    click.echo("")
    click.echo(_table(rows, columns))


def _rank_at_margin(results, margin, substrate, fidelity, mesh, top, mu, press, as_json) -> None:  # type: ignore[no-untyped-def]
    from cupflow.analysis.groups import choose
    from cupflow.analysis.rank import F_SIGN, rank_at_margin, rank_json
    from cupflow.store.results import read_results

    df = read_results(results)
    sel = choose(df, substrate=substrate, fidelity=fidelity, mesh=mesh, scenario="envelope", mu=mu, press=press)
    note(sel)
    table = rank_at_margin(sel, margin, top=top)
    rows = rank_json(table)
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    n = sel.ok["design"].nunique()
    click.echo(
        f"top {len(rows)} of {n} envelopes by F at {margin:g} x their own p_crit: {sel.describe()}"
        + (f" ({table.attrs['no_p_crit']} without a p_crit left out)" if table.attrs["no_p_crit"] else "")
    )
    click.echo(F_SIGN)
    click.echo("")
    click.echo(_table(rows, ["rank", "design", "p_crit_kPa", "load_kPa", "F_N", "limit_kPa"]))


@main.command()
@_RESULTS
@_LOAD
@selection_options
@click.option("--json", "as_json", is_flag=True, help="Print the effects and per-level table as JSON.")
@friendly
@library_messages
def trends(results, load, substrate, fidelity, mesh, as_json) -> None:  # type: ignore[no-untyped-def]
    """How F moves with each of R, W, H1..H4: mean and median F per level, and main effects.

    The main effect of a parameter is the spread of the mean F over its
    levels.  One substrate, fidelity and mesh at a time, as `cupflow rank`.

    \b
    Example:
        cupflow trends paper.h5
        cupflow trends paper.h5 --load 9 --json
    """
    from cupflow.analysis.groups import choose
    from cupflow.analysis.rank import F_SIGN, header, rank_json
    from cupflow.analysis.trends import trends as compute
    from cupflow.store.results import read_results

    sel = choose(read_results(results), substrate=substrate, fidelity=fidelity, mesh=mesh)
    note(sel)
    t = compute(sel, load)
    if as_json:
        click.echo(json.dumps(t.to_json(), indent=2))
        return
    click.echo(header(sel, t.load_kPa, t.n_designs))
    click.echo(F_SIGN + "\n")
    click.echo("main effects (spread of mean F over the levels, N):")
    click.echo(_table(rank_json(t.effects), ["parameter", "effect_N", "best_level", "worst_level", "levels"]))
    click.echo("\nF per level (N):")
    click.echo(_table(rank_json(t.levels), ["parameter", "level", "n", "mean_F_N", "median_F_N", "min_F_N", "max_F_N"]))


@main.command()
@_RESULTS
@click.option(
    "-o",
    "--output",
    "output",
    type=click.Path(dir_okay=False),
    default=None,
    help="Output file, CSV: .csv, or compressed .csv.gz, .csv.bz2, .csv.xz, .csv.zip (default: standard output).",
)
@selection_options
@click.option(
    "--all-groups",
    is_flag=True,
    help="Every substrate, fidelity and mesh in the file, not one (each row names its own in its columns).",
)
@click.option("--all-records", is_flag=True, help="Keep superseded records of re-run cases too.")
@click.option(
    "--scenario",
    type=click.Choice(SCENARIOS),
    default="attachment",
    show_default=True,
    help="The cases of this scenario: the attachment solves, the envelopes' walks (sweep --scenario envelope), "
    "or the pulls (sweep --scenario pull-normal or pull-shear).",
)
@MU
@PRESS
@friendly
@library_messages
def export(results, output, substrate, fidelity, mesh, all_groups, all_records, scenario, mu, press) -> None:  # type: ignore[no-untyped-def]
    """Export the cases of RESULTS (one row per case, every column) as CSV.

    One substrate, fidelity and mesh at a time, as `cupflow rank` (failed
    cases too), unless --all-groups.

    \b
    Example:
        cupflow export paper.h5 -o paper.csv
        cupflow export paper.h5 --fidelity linear --all-records | head
        cupflow export paper.h5 --all-groups -o everything.csv.gz
        cupflow export envelopes.h5 --scenario envelope -o walks.csv
    """
    from cupflow.analysis.groups import choose
    from cupflow.store.results import read_results, write_table

    df = read_results(results, superseded=all_records)
    if all_groups:
        if substrate or fidelity or mesh or mu is not None:
            raise click.UsageError(
                "--all-groups exports every group: leave out --substrate, --fidelity, --mesh and --mu."
            )
        rows = df
    else:
        sel = choose(
            df, substrate=substrate, fidelity=fidelity, mesh=mesh, ok_only=False, scenario=scenario, mu=mu, press=press
        )
        note(sel)
        rows = sel.cases
    text = write_table(rows, output)
    if output is None:
        click.echo(text, nl=False)
    else:
        if all_groups:
            what = "every group"
        else:  # a pull's description names its scenario
            named = scenario == "attachment" or sel.pull is not None
            what = sel.describe() + ("" if named else f", {scenario}")
        click.echo(f"{output}: {len(rows)} cases ({what})")


@main.group("results")
def results_group() -> None:
    """Measurements across the fidelities of a results file.

    \b
    Example:
        cupflow results agreement paper.h5
    """


@results_group.command("agreement")
@_RESULTS
@click.option(
    "--load", type=float, default=None, help="Input pressure in kPa (default: the largest at both fidelities)."
)
@click.option(
    "--substrate",
    type=click.Choice(["rigid", "soft"]),
    default=None,
    help="Only this substrate (needed when the file holds both).",
)
@click.option(
    "--top",
    type=click.IntRange(min=1),
    default=10,
    show_default=True,
    help="Size of the top sets compared (top overlap, K_needed).",
)
@click.option(
    "--linear-mesh", default=None, metavar="LABEL", help="The linear fidelity's mesh, as --mesh of `cupflow rank`."
)
@click.option(
    "--hyperelastic-mesh",
    default=None,
    metavar="LABEL",
    help="The hyperelastic fidelity's mesh, as --mesh of `cupflow rank`.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the statistics and the paired designs as JSON.")
@friendly
@library_messages
def results_agreement(results, load, substrate, top, linear_mesh, hyperelastic_mesh, as_json) -> None:  # type: ignore[no-untyped-def]
    """How well the linear fidelity ranks the designs of RESULTS as the hyperelastic one does.

    Pairs the designs with ok results at both fidelities at one load and
    reports Spearman's rho and Kendall's tau of their F, the overlap of the
    two top-10s among the pairs, and K_needed: the largest linear rank (over
    every screened design) among the hyperelastic top 10, i.e. the smallest
    `cupflow sweep --refine-top K` that would have refined all of them.
    Failed cases are left out and counted.  Each fidelity's cases are of one
    mesh, by default its most accurate (a note names the others).

    \b
    Example:
        cupflow sweep workflows/paper.toml -o paper.h5 --refine-top 20 --agreement-sample 20
        cupflow results agreement paper.h5
        cupflow results agreement paper.h5 --load 9 --json
    """
    from cupflow.analysis.agreement import agreement
    from cupflow.analysis.rank import rank_json
    from cupflow.store.results import read_results

    a = agreement(
        read_results(results),
        load,
        substrate=substrate,
        top=top,
        linear_mesh=linear_mesh,
        hyperelastic_mesh=hyperelastic_mesh,
    )
    if a.note:
        click.echo(a.note, err=True)
    if as_json:
        click.echo(json.dumps(a.to_json(), indent=2))
        return

    def coefficient(v: float | None) -> str:
        return "n/a (fewer than 2 pairs or a constant F)" if v is None else f"{v:.4f}"

    trivial = f" (trivial: {a.n_pairs} pairs, all in both)" if a.top_trivial else ""
    click.echo(
        f"at {a.load_kPa:g} kPa, {a.substrate} substrate: {a.n_pairs} designs at both fidelities, "
        f"of {a.n_screened} screened (linear)"
    )
    click.echo(f"  linear on {a.linear_mesh}, hyperelastic on {a.hyperelastic_mesh}")
    click.echo(f"  Spearman rho     {coefficient(a.spearman_rho)}")
    click.echo(f"  Kendall tau      {coefficient(a.kendall_tau)}")
    click.echo(f"  top-{a.top} overlap   {a.top_overlap} of {a.top}{trivial}")
    click.echo(
        f"  K_needed         {a.k_needed} (the linear top {a.k_needed} holds the hyperelastic top {a.top} of the pairs)"
    )
    click.echo(f"  failed, left out linear {a.failed['linear']}, hyperelastic {a.failed['hyperelastic']} cases")
    click.echo("")
    click.echo(
        _table(
            rank_json(a.pairs),
            ["rank_hyperelastic", "rank_linear", "design", "F_hyperelastic_N", "F_linear_N"],
        )
    )
