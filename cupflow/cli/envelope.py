"""``cupflow envelope``: the attachment force from rest to ballooning, and p_crit."""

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
from cupflow.model.loads import MAX_LOAD_KPA
from cupflow.scenarios.envelope import (
    DEFAULT_SLOPE_FACTOR,
    DEFAULT_STEP_KPA,
    Envelope,
    envelope,
    plot_envelope,
    read_measured,
)


@main.command(name="envelope")
@design_options
@click.option(
    "--max-load",
    type=float,
    default=MAX_LOAD_KPA,
    show_default=True,
    help="Walk the load up to this many kPa (at most 50), unless the limit point comes first.",
)
@click.option("--step", type=float, default=DEFAULT_STEP_KPA, show_default=True, help="Load step of the walk in kPa.")
@click.option(
    "--slope-factor",
    type=float,
    default=DEFAULT_SLOPE_FACTOR,
    show_default=True,
    help="p_crit is where dF/dp reaches this many times its small-load value (a factor above 1).",
)
@fidelity_options
@substrate_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object: p_crit_kPa, the limit point, the curve.")
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Draw F against the load to this file (PNG, SVG or PDF by the suffix), p_crit and the limit point marked.",
)
@click.option(
    "--measured",
    type=click.Path(dir_okay=False, exists=True),
    default=None,
    help="A CSV of measured points to overlay on --plot: a header, then one row per point with a load "
    "column (load_kPa) and a force column (force_N).",
)
@click.option("--dpi", type=click.IntRange(min=50, max=1200), default=150, show_default=True, help="PNG resolution.")
@click.option("--timeout", type=float, default=None, help="Give up on FreeFEM after this many seconds.")
@friendly
def envelope_command(  # type: ignore[no-untyped-def]
    preset_name,
    max_load,
    step,
    slope_factor,
    as_json,
    plot_path,
    measured,
    dpi,
    timeout,
    **options,
) -> None:
    """Walk a design's load from rest to ballooning: F against the load, p_crit and the limit point.

    p_crit is the load where the force stops growing about linearly: where
    dF/dp reaches --slope-factor times its small-load value (docs/model.md,
    "The ballooning envelope").  Past the limit point the channel balloons
    without bound; the walk stops there.  The hyperelastic fidelity only.

    \b
    Example:
        cupflow envelope --preset design1 --mesh-size 2 --plot design1_envelope.png
        cupflow envelope --preset design1 --max-load 30 --step 2 --json
        cupflow envelope --preset design3 --substrate soft --plot d3.png --measured bench.csv
    """
    design = design_from_kwargs(preset_name, options)
    sub = substrate_from_options(options)
    fid = fidelity_from_options(options, sub)
    points = read_measured(measured) if measured else []
    if measured and plot_path is None:
        raise click.UsageError("--measured needs --plot: the measured points are drawn on the envelope's figure.")
    env = envelope(design, fid, sub, max_load=max_load, step=step, slope_factor=slope_factor, timeout=timeout)
    label = {"design": design.label(), "substrate": sub.kind, "fidelity": fid.name, "mesh": fid.mesh_label()}
    if as_json:
        click.echo(json.dumps({**label, **env.to_json()}, indent=2))
    else:
        _echo(design.label(), fid.describe(), sub.kind, env)
    if plot_path is not None:
        title = f"{design.label()} on the {sub.kind} substrate: the ballooning envelope\n{fid.describe()}"
        out = plot_envelope(env, title, plot_path, measured=points, dpi=dpi)
        if not as_json:
            click.echo(f"figure: {out}")
    if env.stopped_kPa is not None and not env.stopped_at_limit_point:
        click.echo(f"Error: the walk stopped at {env.stopped_kPa:g} kPa: {env.stopped_reason}", err=True)
        click.get_current_context().exit(EXIT_FAILED_CASES)


def _echo(label: str, fid_text: str, substrate: str, env: Envelope) -> None:
    click.echo(f"{label} on the {substrate} substrate: {fid_text}")
    s0 = env.small_load_slope_N_per_kPa
    click.echo(f"{'p_in kPa':>9} {'F N':>10} {'dP kPa':>10} {'dF/dp / small-load':>19}  status")
    slopes = dict(env.slopes)
    prev = 0.0
    for r in env.curve:
        if r.ok:
            mid = (prev + r.p_in_kPa) / 2
            ratio = f"{slopes[mid] / s0:19.3g}" if s0 and mid in slopes else f"{'-':>19}"
            click.echo(f"{r.p_in_kPa:9g} {r.F_N:10.5g} {r.dP_kPa:10.5g} {ratio}  ok")
            prev = r.p_in_kPa
        elif r.p_in_kPa == env.stopped_kPa:
            click.echo(f"{r.p_in_kPa:9g} {'-':>10} {'-':>10} {'-':>19}  failed: {r.reason}")
    if s0 is not None:
        click.echo(f"small-load slope: {s0:.4g} N/kPa (F at the first load over that load)")
    if env.p_crit_kPa is not None:
        click.echo(
            f"p_crit = {env.p_crit_kPa:.3g} kPa: dF/dp reaches {env.slope_factor:g} x its small-load value there"
        )
    else:
        click.echo(f"p_crit: not found ({env.note})")
    if env.limit_kPa is not None:
        click.echo(
            f"limit point: the channel balloons past {env.limit_kPa:.4g} kPa "
            f"(the walk's last converged load; no load step above it converges)"
        )
    elif env.stopped_kPa is None:
        click.echo("limit point: not reached within the walk")
