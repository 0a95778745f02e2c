"""``cupflow sweep``: run a study's designs into a results file, resumably."""

from __future__ import annotations

import json

import click

from cupflow.cli import main
from cupflow.cli.common import friendly
from cupflow.design import load_study
from cupflow.result import FIDELITIES
from cupflow.sweep import EXECUTORS, default_workers, estimate, format_duration, make_plan, run_sweep


@main.command()
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(dir_okay=False),
    help="Results file (HDF5); created, or resumed when it exists.",
)
@click.option(
    "-j",
    "--jobs",
    "workers",
    type=click.IntRange(min=1),
    default=None,
    help="Parallel workers (default: the number of cores).",
)
@click.option("--fidelity", type=click.Choice(FIDELITIES), default=None, help="Override the spec's fidelity.")
@click.option(
    "--mesh-size",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="A uniform element size in mm (default: the production sizes 1.19 / 0.595 / 0.297).",
)
@click.option(
    "--substrate",
    type=click.Choice(["rigid", "soft"]),
    default=None,
    help="Override the spec's substrate (soft: default slab).",
)
@click.option("--limit", type=click.IntRange(min=1), default=None, help="Only the first N designs of the spec.")
@click.option(
    "--sample", type=click.IntRange(min=1), default=None, help="A sample of N designs, stratified over R and W."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --sample.")
@click.option(
    "--best-of",
    type=click.Path(dir_okay=False, exists=True),
    default=None,
    help="Only the designs ranked best (by F at the largest load) in this earlier results file.",
)
@click.option("--best", type=click.IntRange(min=1), default=5, show_default=True, help="How many of --best-of.")
@click.option("--dry-run", is_flag=True, help="Print the plan and a time estimate; solve nothing.")
@click.option(
    "--calibrate/--no-calibrate",
    default=True,
    show_default=True,
    help="In a dry run without earlier results, time one solve to estimate.",
)
@click.option(
    "--timeout",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Seconds allowed for one design's solve (all its loads); then it fails.",
)
@click.option("--retry-failed", is_flag=True, help="Run the cases stored as failed again.")
@click.option(
    "--executor",
    type=click.Choice(EXECUTORS),
    default="process",
    show_default=True,
    help="Local process pool, or Dask (a LocalCluster of -j single-threaded workers).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="A running Dask scheduler, like tcp://host:8786 (implies --executor dask).",
)
@click.option("--progress/--no-progress", default=True, show_default=True, help="Progress bar on stderr.")
@click.option("--json", "as_json", is_flag=True, help="Print the plan (dry run) or the summary as JSON.")
@friendly
def sweep(  # type: ignore[no-untyped-def]
    spec,
    output,
    workers,
    fidelity,
    mesh_size,
    substrate,
    limit,
    sample,
    seed,
    best_of,
    best,
    dry_run,
    calibrate,
    timeout,
    retry_failed,
    executor,
    scheduler,
    progress,
    as_json,
) -> None:
    """Solve every design of SPEC (a sweep TOML) at its loads and store each case.

    One job per design walks all its loads in one solve.  Running the same
    command again resumes: cases already in the results file are skipped.
    A design that crashes, hangs past --timeout or returns non-finite numbers
    is stored as failed with its reason, and the sweep goes on.

    \b
    Example:
        cupflow sweep workflows/paper.toml -o paper.h5 --sample 24 --seed 1 --dry-run
        cupflow sweep workflows/paper.toml -o paper.h5 -j 4 --timeout 900
        cupflow sweep workflows/paper.toml -o paper.h5 --retry-failed
        cupflow sweep workflows/paper.toml -o soft.h5 --substrate soft --best-of paper.h5 --best 5
        cupflow sweep workflows/paper.toml -o paper.h5 --scheduler tcp://head:8786
    """
    if limit is not None and sample is not None:
        raise click.UsageError("--limit and --sample exclude each other: give one of them.")
    study = load_study(spec)
    plan = make_plan(
        study,
        output,
        fidelity=fidelity,
        mesh_size=mesh_size,
        limit=limit,
        sample=sample,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        substrate=substrate,
        best_of=best_of,
        best=best,
    )
    workers = workers or default_workers()
    if dry_run:
        est = estimate(plan, output, workers, calibrate=calibrate, timeout=timeout)
        if as_json:
            click.echo(
                json.dumps(
                    {
                        "study": study.name,
                        "designs": len(plan.designs),
                        "cases": plan.n_cases,
                        "skipped": plan.skipped,
                        "retried": plan.retried,
                        "jobs": len(plan.jobs),
                        "pending_cases": plan.pending_cases,
                        "fidelity": plan.fidelity.params(),
                        "substrate": plan.study.substrate.params(),
                        "loads_kPa": list(study.loads),
                        "workers": workers,
                        "seconds_per_case": est.seconds_per_case,
                        "estimate_source": est.source,
                        "estimate_wall_s": est.wall_s,
                    },
                    indent=2,
                )
            )
            return
        click.echo(
            f"study {study.name}: {len(plan.designs)} designs x {len(study.loads)} loads "
            f"({', '.join(f'{p:g}' for p in study.loads)} kPa) = {plan.n_cases} cases, "
            f"{plan.study.substrate.kind} substrate, {plan.fidelity.name} fidelity, "
            f"mesh size {plan.fidelity.mesh_size:g} mm"
        )
        click.echo(
            f"already stored: {plan.skipped} cases; to run: {plan.pending_cases} cases in {len(plan.jobs)} jobs"
            + (f" ({plan.retried} failed cases again)" if plan.retried else "")
        )
        click.echo(
            f"estimate: {format_duration(est.wall_s)} with {workers} worker(s), "
            f"{est.seconds_per_case:.3g} s per case ({est.source}: {est.detail})"
        )
        return
    summary = run_sweep(plan, output, workers=workers, executor=executor, scheduler=scheduler, progress=progress)
    if as_json:
        click.echo(json.dumps(summary.to_json(), indent=2))
        return
    click.echo(
        f"{output}: {summary.done} done, {summary.failed} failed, {summary.skipped} skipped "
        f"in {format_duration(summary.wall_s)}" + (f" ({summary.restarts} pool restart(s))" if summary.restarts else "")
    )
    for why in summary.failures[:5]:
        click.echo(f"  failed: {why}")
    if len(summary.failures) > 5:
        click.echo(f"  ... and {len(summary.failures) - 5} other reason(s); see `cupflow export {output} --csv`")
    if summary.best:
        b = summary.best
        click.echo(
            f"best at {b['p_in_kPa']:g} kPa: {b['design']} F = {b['F_N']:.4g} N "
            f"(R {b['R']:g}, W {b['W']:g}, H {b['H1']:g}/{b['H2']:g}/{b['H3']:g}/{b['H4']:g} mm)"
        )
