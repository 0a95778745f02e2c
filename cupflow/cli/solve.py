"""``cupflow solve``: one design, its loads, one FreeFEM run."""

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
    parse_loads,
    substrate_from_options,
    substrate_options,
)
from cupflow.model.design import Design
from cupflow.model.fidelity import Fidelity
from cupflow.model.result import SolveReport


@main.command()
@design_options
@click.option(
    "--loads",
    default="2,9,16",
    show_default=True,
    help="Input pressures p_in in kPa, comma separated, each above 0 and at most 50 kPa.",
)
@fidelity_options
@substrate_options
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list, one object per load.")
@click.option(
    "--keep",
    type=click.Path(file_okay=False),
    default=None,
    help="Keep the .edp, mesh, log and VTU displacement fields in this folder.",
)
@click.option(
    "--templates",
    type=click.Path(file_okay=False, exists=True),
    default=None,
    help="Folder of .edp templates overriding the packaged ones.",
)
@click.option("--timeout", type=float, default=None, help="Give up on FreeFEM after this many seconds.")
@friendly
def solve(  # type: ignore[no-untyped-def]
    preset_name,
    loads,
    as_json,
    keep,
    templates,
    timeout,
    **options,
) -> None:
    """Solve one design at its loads and print p_in, dV, dP and F.

    \b
    Example:
        cupflow solve --preset design1 --loads 2,9,16
        cupflow solve --R 2.5 --W 1.3 --H1 1 --H2 4 --H3 1 --H4 1 --json
        cupflow solve --preset design3 --fidelity linear --keep out/design3
        cupflow solve --preset design1 --substrate soft --slab-extent full
    """
    design = design_from_kwargs(preset_name, options)
    load_values = parse_loads(loads)
    sub = substrate_from_options(options)
    fid = fidelity_from_options(options, sub)
    from cupflow.solve import solve as run_solve

    report = run_solve(
        design,
        load_values,
        fidelity=fid,
        substrate=sub,
        keep=keep,
        templates=templates,
        timeout=timeout,
    )
    label = {"fidelity": fid.name, "mesh": fid.mesh_label()}
    if as_json:
        click.echo(json.dumps([{**r.to_json(), **label} for r in report.results], indent=2))
    else:
        _echo_table(design, fid, report, soft=sub.kind == "soft")
    failed = [r for r in report.results if not r.ok]
    if failed:
        loads_text = ", ".join(f"{r.p_in_kPa:g}" for r in failed)
        click.echo(f"Error: {len(failed)} of {len(report.results)} loads failed ({loads_text} kPa).", err=True)
        click.get_current_context().exit(EXIT_FAILED_CASES)


def _echo_table(design: Design, fid: Fidelity, report: SolveReport, soft: bool) -> None:
    """The header names the fidelity and its mesh; the F column says which F it is."""
    m = report.mesh
    click.echo(
        f"{design.label()}: {fid.describe()}; {m.get('unknowns', '?')} unknowns, "
        f"{report.timings.get('total_s', float('nan')):.1f} s"
    )
    lift_head = f" {'lift mm':>10}" if soft else ""
    f_head = "F N" if fid.name == "hyperelastic" else "F N (est.)"
    click.echo(f"{'p_in kPa':>9} {'dV mm^3':>12} {'dP kPa':>12} {f_head:>10}{lift_head}  status")
    for r in report.results:
        if r.ok:
            lift = f" {r.extras.get('lift_mm', float('nan')):10.4g}" if soft else ""
            fell_back = r.extras.get("rim_fallback")
            how = f" (the rim at {fell_back['rim_size_mm']:g} mm)" if fell_back else ""
            click.echo(f"{r.p_in_kPa:9g} {r.dV_mm3:12.5g} {r.dP_kPa:12.5g} {r.F_N:10.5g}{lift}  ok{how}")
        else:
            click.echo(f"{r.p_in_kPa:9g} {'-':>12} {'-':>12} {'-':>10}  failed: {r.reason}")
    fell = [r.extras["rim_fallback"] for r in report.results if "rim_fallback" in r.extras]
    ahead = next((f for f in fell if "forecast" in f), None)
    if ahead is not None:
        f = ahead["forecast"]
        click.echo(
            f"The rim was forecast to fold (the coarse linear rim strain at {f['load_kPa']:g} kPa is "
            f"{f['rim_strain']:.3f}, at or below {f['threshold']:g}): every load was solved on the "
            f"{ahead['rim_size_mm']:g} mm rim."
        )
    if fid.name == "linear":
        click.echo("F is the small-strain estimate: drop --fidelity linear for the large-deformation answer.")
    click.echo("F > 0: suction holds the cup on; F < 0: the chamber shrinks and the cup pushes itself off.")
