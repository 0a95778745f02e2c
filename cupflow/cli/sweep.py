"""``cupflow sweep``: run a study's designs into a results file, resumably."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
import h5py

from cupflow.cli import main
from cupflow.cli.common import EXIT_FAILED_CASES, friendly
from cupflow.errors import DesignError
from cupflow.fidelities.hyperelastic.options import DEFAULT_MU
from cupflow.model.design import Study, load_study
from cupflow.model.fidelity import FIDELITIES, SCREENING, Fidelity, parse_sizes
from cupflow.model.ids import PULLS, SCENARIOS, force_column, pressed_words
from cupflow.scenarios.envelope import DEFAULT_MAX_LOAD_KPA, DEFAULT_STEP_KPA
from cupflow.scenarios.pull import DEFAULT_MAX_MM, DEFAULT_STEP_MM
from cupflow.store.hdf5 import is_foreign
from cupflow.store.journal import journal_path
from cupflow.study.dispatch import SweepSummary, run_sweep
from cupflow.study.estimate import Estimate, estimate, format_duration
from cupflow.study.executors import EXECUTORS, default_workers
from cupflow.study.jobs import Solver
from cupflow.study.plan import Plan, make_plan
from cupflow.study.stages import (
    DEFAULT_REFINE_TOP,
    DEFAULT_SHORTLIST,
    Refinement,
    make_screening_plan,
    refine_plan,
    refinement_fidelity,
    run_stages,
    screening_fidelity,
    shortlist_fidelity,
    shortlist_plan,
)


def _fid_text(f: Fidelity) -> str:
    sizes = [f"mesh size {f.mesh_size:g} mm"]
    if f.channel_size is not None and f.channel_size != f.mesh_size:
        sizes.append(f"{f.channel_size:g} on the channel")
    if f.edge_size is not None:
        sizes.append(f"{f.edge_size:g} {'across' if f.edge_mesh == 'aniso' else 'on'} the edges")
    if f.rim_size is not None and f.rim_size != f.edge_size:
        sizes.append(f"{f.rim_size:g} across the rim")
    if f.rim_fallback is not None:
        sizes.append(f"rim fallback {f.rim_fallback:g}")
    if f.mesher == "layers":
        sizes.append("the layered mesh of the plan")
    elif not f.netgen:
        sizes.append("no Netgen pass")
    if f.quadrature != "default":
        sizes.append(f"{f.quadrature} quadrature")
    return f"{f.name}, {', '.join(sizes)}"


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
@click.option(
    "--fidelity",
    type=click.Choice(FIDELITIES),
    default=None,
    help="Solve every design at this fidelity [default: the spec's; a spec that names none runs the "
    f"designer's study: every design screened, the best {DEFAULT_SHORTLIST} shortlisted at the "
    f"hyperelastic fidelity on a uniform 2 mm mesh, their best {DEFAULT_REFINE_TOP} at its production mesh].",
)
@click.option(
    "--mesh-size",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="A uniform element size in mm (default: the fidelity's production mesh; with --refine-top, "
    "the screening's mesh).",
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
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --sample and --agreement-sample.")
@click.option(
    "--best-of",
    type=click.Path(dir_okay=False, exists=True),
    default=None,
    help="Only the designs ranked best (by F at the largest load) in this earlier results file.",
)
@click.option(
    "--best", type=click.IntRange(min=1), default=None, help="How many of --best-of's best designs [default: 5]."
)
@click.option(
    "--refine-top",
    type=click.IntRange(min=1),
    default=None,
    metavar="K",
    help="Two stages: screen every design at the screening fidelity "
    f"({_fid_text(SCREENING)}; --fidelity/--mesh-size override it), then solve the K best "
    "by F at the largest load at the hyperelastic fidelity, into the same file "
    f"[the designer's study: {DEFAULT_REFINE_TOP}].",
)
@click.option(
    "--agreement-sample",
    type=click.IntRange(min=0),
    default=None,
    metavar="N",
    help="With --refine-top: N more designs for stage 2, one from each of N equal-count strata of the "
    "screening ranking below the top K (drawn by --seed). Default 0.",
)
@click.option(
    "--shortlist",
    type=click.IntRange(min=0),
    default=None,
    metavar="M",
    help="With --refine-top: a middle stage, the screening's best M at the hyperelastic fidelity on a "
    f"uniform 2 mm mesh; the last stage refines the best K of those [default: 0, none; {DEFAULT_SHORTLIST} "
    "in the designer's study].",
)
@click.option(
    "--refine-sizes",
    default=None,
    metavar="MESH[:CHANNEL[:EDGE]]",
    help="With --refine-top: stage 2's mesh sizes in mm (default: the hyperelastic production mesh).",
)
@click.option(
    "--scenario",
    type=click.Choice(SCENARIOS),
    default="attachment",
    show_default=True,
    help="attachment: F at the spec's loads; envelope: each design walked from rest to ballooning "
    "(--max-load, --step) at the hyperelastic fidelity, its p_crit and limit point stored with each row; "
    "pull-normal, pull-shear: each design actuated to each load on the substrate, then its mount "
    "pulled straight off or sideways (--mu, --max-pull, --step) as `cupflow pull` does, the force it "
    "resisted and where it let go stored with each row.",
)
@click.option(
    "--max-load",
    type=float,
    default=None,
    help=f"With --scenario envelope: walk up to this many kPa [default: {DEFAULT_MAX_LOAD_KPA:g}].",
)
@click.option(
    "--step",
    type=float,
    default=None,
    help=f"With --scenario envelope: the walk's load step in kPa [default: {DEFAULT_STEP_KPA:g}]; with a pull "
    f"scenario: the mount's first displacement step in mm, as `cupflow pull --step` [default: {DEFAULT_STEP_MM:g}].",
)
@click.option(
    "--mu",
    type=float,
    default=None,
    help="With a pull scenario: the Coulomb friction coefficient of the lip on the substrate, as "
    f"`cupflow pull --mu` [default: {DEFAULT_MU:g}].",
)
@click.option(
    "--max-pull",
    type=float,
    default=None,
    help=f"With a pull scenario: the mount's largest displacement in mm [default: {DEFAULT_MAX_MM:g}].",
)
@click.option(
    "--press",
    type=float,
    default=None,
    help="With a pull scenario: push each design onto the substrate with this force in N before actuating it, as "
    "`cupflow pull --press` [default: 0, no press].",
)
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
@click.option(
    "--progress/--no-progress",
    default=True,
    show_default=True,
    help="A progress bar of the cases on stderr (--no-progress: none, e.g. in logs).",
)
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
    refine_top,
    agreement_sample,
    shortlist,
    refine_sizes,
    scenario,
    max_load,
    step,
    mu,
    max_pull,
    press,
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

    With --refine-top K the sweep runs in stages into the same file: stage 1
    solves every selected design at the screening fidelity; with --shortlist M
    a middle stage solves its best M by F at the largest load at the
    hyperelastic fidelity on a uniform 2 mm mesh; the last stage solves the K
    best of the stage before (plus the --agreement-sample N) at the
    hyperelastic fidelity with its production mesh.  A spec that names no
    fidelity, swept without --fidelity, runs this designer's study (its M
    and K in the help of --shortlist and --refine-top).  Rerunning resumes
    any stage.
    `cupflow results agreement` then measures how well the screening ranks
    the designs.

    \b
    Example:
        cupflow sweep workflows/paper.toml -o paper.h5 --sample 24 --seed 1 --dry-run
        cupflow sweep workflows/paper.toml -o paper.h5 -j 4 --timeout 900
        cupflow sweep workflows/paper.toml -o paper.h5 --retry-failed
        cupflow sweep workflows/paper.toml -o soft.h5 --substrate soft --best-of paper.h5 --best 5
        cupflow sweep workflows/paper.toml -o paper.h5 --scheduler tcp://head:8786
        cupflow sweep workflows/paper.toml -o paper.h5 --refine-top 20 --agreement-sample 20
        cupflow sweep workflows/paper.toml -o pulls.h5 --scenario pull-normal --mesh-size 3 --limit 4
    """
    designers = refine_top is None and fidelity is None and shortlist is None and scenario == "attachment"
    if scenario != "attachment" and (refine_top is not None or shortlist is not None):
        raise click.UsageError(
            f"--scenario {scenario} runs one fidelity for every design: drop --refine-top/--shortlist."
        )
    _check_combinations(
        limit=limit,
        sample=sample,
        best=best,
        best_of=best_of,
        refine_top=refine_top,
        agreement_sample=agreement_sample,
        shortlist=shortlist,
        refine_sizes=refine_sizes,
    )
    sizes = _parse_sizes(refine_sizes)
    _check_output(output)
    study = load_study(spec)
    if designers and study.fidelity is None:
        refine_top, shortlist = DEFAULT_REFINE_TOP, DEFAULT_SHORTLIST
    plan_options = {
        "fidelity": fidelity,
        "mesh_size": mesh_size,
        "limit": limit,
        "sample": sample,
        "seed": seed,
        "retry_failed": retry_failed,
        "timeout": timeout,
        "substrate": substrate,
        "best_of": best_of,
        "best": 5 if best is None else best,
    }
    walk = {"max_load": max_load, "step": step, "mu": mu, "max_pull": max_pull, "press": press}
    given = {key: value for key, value in walk.items() if value is not None}
    if scenario != "attachment" or given:
        plan_options.update(scenario=scenario, **given)
    workers = workers or default_workers()
    if refine_top is not None:
        _staged(
            study,
            output,
            counts={
                "refine_top": refine_top,
                "agreement_sample": agreement_sample or 0,
                "shortlist": shortlist or 0,
                "refine_sizes": sizes,
            },
            plan_options=plan_options,
            run={"workers": workers, "executor": executor, "scheduler": scheduler},
            dry_run=dry_run,
            calibrate=calibrate,
            progress=progress,
            as_json=as_json,
        )
        return
    plan = make_plan(study, output, **plan_options)
    if dry_run:
        _one_stage_dry_run(study, plan, output, workers, calibrate, timeout, as_json)
        return
    summary = run_sweep(
        plan, output, workers=workers, executor=executor, scheduler=scheduler, progress=progress, solver=_solver()
    )
    if as_json:
        _echo_json(summary.to_json())
    else:
        _echo_summary(f"{output}:", summary, output, scenario=plan.scenario)
    _exit_on_failures(summary.failed, output)


def _check_output(output: str) -> None:
    """-o must name a file in a folder that exists, absent or a cupflow results file (one whose
    HDF5 half is damaged still resumes from its journal): checked before any planning, dry run too."""
    path = Path(output)
    if not path.parent.is_dir():
        raise click.BadParameter(f"the folder {str(path.parent)!r} does not exist; create it first.", param_hint="-o")
    if not path.exists():
        return
    ours = path.is_file() and ((h5py.is_hdf5(path) and not is_foreign(path)) or journal_path(path).exists())
    if not ours:
        raise click.BadParameter(
            f"{output!r} exists and is not a cupflow results file; name a new file, or a results file to resume.",
            param_hint="-o",
        )


def _exit_on_failures(failed: int, output: str) -> None:
    """A sweep that finished with failed cases says so on stderr and exits with EXIT_FAILED_CASES."""
    if failed:
        click.echo(
            f"Error: {failed} case(s) failed; they are stored with their reasons "
            f"(cupflow export {output} -o cases.csv) and --retry-failed runs them again.",
            err=True,
        )
        click.get_current_context().exit(EXIT_FAILED_CASES)


def _check_combinations(
    *,
    limit: int | None,
    sample: int | None,
    best: int | None,
    best_of: str | None,
    refine_top: int | None,
    agreement_sample: int | None,
    shortlist: int | None,
    refine_sizes: str | None,
) -> None:
    """Refuse the options that only mean something with another one, or that exclude each other."""
    if limit is not None and sample is not None:
        raise click.UsageError("--limit and --sample exclude each other: give one of them.")
    if agreement_sample is not None and refine_top is None:
        raise click.UsageError("--agreement-sample needs --refine-top: it adds designs to the second stage.")
    if shortlist is not None and refine_top is None:
        raise click.UsageError("--shortlist needs --refine-top: it chooses the designs of the last stage.")
    if refine_sizes is not None and refine_top is None:
        raise click.UsageError("--refine-sizes needs --refine-top: it sets the second stage's mesh.")
    if best is not None and best_of is None:
        raise click.UsageError("--best needs --best-of: it counts the best designs of that earlier results file.")


def _echo_json(doc: dict[str, Any]) -> None:
    click.echo(json.dumps(doc, indent=2))


def _one_stage_dry_run(
    study: Study, plan: Plan, output: str, workers: int, calibrate: bool, timeout: float | None, as_json: bool
) -> None:
    """Print the plan and its time estimate, or them as JSON; solve nothing."""
    est = estimate(plan, output, workers, calibrate=calibrate, timeout=timeout, solver=_solver())
    if as_json:
        _echo_json(
            {
                "study": study.name,
                **_plan_json(plan, est),
                "substrate": plan.study.substrate.params(),
                "loads_kPa": list(study.loads),
                "workers": workers,
                "scenario": plan.scenario,
                **({"pull": {"direction": PULLS[plan.scenario], **plan.pull.params()}} if plan.pull else {}),
            }
        )
        return
    click.echo(
        f"study {study.name}: {len(plan.designs)} designs x {len(study.loads)} loads "
        f"({', '.join(f'{p:g}' for p in study.loads)} kPa) = {plan.n_cases} cases, "
        f"{plan.study.substrate.kind} substrate, {plan.fidelity.name} fidelity, "
        f"mesh {plan.fidelity.mesh_label()}" + _scenario_text(plan)
    )
    click.echo(f"already stored: {plan.skipped} cases; {_to_run_text(plan)}")
    click.echo(_estimate_text(est, workers))


def _scenario_text(plan: Plan) -> str:
    """What the dry run says of a scenario other than the attachment."""
    if plan.pull is not None:
        s = plan.pull
        return (
            f", {plan.scenario} scenario: each design actuated to each load, then its mount pulled "
            f"{PULLS[plan.scenario]} until it lets go or has moved {s.max_mm:g} mm (first step {s.step_mm:g} mm, "
            f"mu {s.mu:g}{pressed_words(s.press_N)}), one job per design and load"
        )
    return f", {plan.scenario} scenario" if plan.scenario != "attachment" else ""


def _to_run_text(plan: Plan) -> str:
    return f"to run: {plan.pending_cases} cases in {len(plan.jobs)} jobs" + (
        f" ({plan.retried} failed cases again)" if plan.retried else ""
    )


def _estimate_text(est: Estimate, workers: int) -> str:
    return (
        f"estimate: {format_duration(est.wall_s)} with {workers} worker(s), "
        f"{est.seconds_per_case:.3g} s per case ({est.source}: {est.detail})"
    )


def _echo_summary(
    head: str, summary: SweepSummary, output: str, indent: str = "", scenario: str = "attachment"
) -> None:
    click.echo(
        f"{head} {summary.done} done, {summary.failed} failed, {summary.skipped} skipped "
        f"in {format_duration(summary.wall_s)}" + (f" ({summary.restarts} pool restart(s))" if summary.restarts else "")
    )
    for why in summary.failures[:5]:
        click.echo(f"  failed: {why}")
    if len(summary.failures) > 5:
        click.echo(f"  ... and {len(summary.failures) - 5} other reason(s); see `cupflow export {output} -o cases.csv`")
    if summary.best:
        b = summary.best
        force = b[force_column(scenario)]
        said = f"resisted {force:.4g} N" if scenario in PULLS else f"F = {force:.4g} N"
        click.echo(
            f"{indent}best at {b['p_in_kPa']:g} kPa: {b['design']} {said} "
            f"(R {b['R']:g}, W {b['W']:g}, H {b['H1']:g}/{b['H2']:g}/{b['H3']:g}/{b['H4']:g} mm)"
        )


def _solver() -> Solver | None:
    """The solver a caller passed in the click context (``main(obj={"solver": f})``: the
    orchestration tests' fake); None, the real one, otherwise."""
    obj = click.get_current_context().obj
    return obj.get("solver") if isinstance(obj, dict) else None


def _parse_sizes(text: str | None) -> tuple[float, ...] | None:
    try:
        return parse_sizes(text, "--refine-sizes")
    except DesignError as err:
        raise click.BadParameter(str(err), param_hint="--refine-sizes") from None


def _stage_head(stage: int, name: str, fid: Fidelity) -> str:
    return f"stage {stage} ({name}, {_fid_text(fid)}):"


def _echo_choice(choice: Refinement, stage: int) -> None:
    if choice.provisional:
        click.echo(f"stage {stage} choice: {'; '.join(choice.notes)}")
        return
    ranks = ", ".join(str(choice.rank_of(d)) for d in choice.sample)
    click.echo(
        f"stage {stage} choice: the top {len(choice.top)} of {len(choice.ranked)} "
        f"ranked by F at {choice.load_kPa:g} kPa"
        + (f" + {len(choice.sample)} rank-stratified (screening ranks {ranks})" if choice.sample else "")
    )
    for note in choice.notes:
        click.echo(f"  note: {note}")


def _plan_json(plan: Plan, est: Estimate) -> dict[str, Any]:
    return {
        "designs": len(plan.designs),
        "cases": plan.n_cases,
        "skipped": plan.skipped,
        "retried": plan.retried,
        "jobs": len(plan.jobs),
        "pending_cases": plan.pending_cases,
        "fidelity": plan.fidelity.params(),
        "seconds_per_case": est.seconds_per_case,
        "estimate_source": est.source,
        "estimate_wall_s": est.wall_s,
    }


def _staged(  # type: ignore[no-untyped-def]
    study,
    output,
    *,
    counts,
    plan_options,
    run,
    dry_run,
    calibrate,
    progress,
    as_json,
) -> None:
    """``sweep --refine-top``: the dry run, or every stage with a summary after each."""
    if dry_run:
        _staged_dry_run(study, output, counts, plan_options, run["workers"], calibrate, as_json)
        return
    last = 3 if counts["shortlist"] else 2
    heads = {
        "screening": (1, "screening", screening_fidelity(plan_options["fidelity"], plan_options["mesh_size"])),
        "shortlist": (2, "shortlist", shortlist_fidelity()),
        "refinement": (last, "refinement", refinement_fidelity(counts["refine_sizes"])),
    }

    def report(step: str, value: Any) -> None:
        if as_json:
            return
        if step in ("shortlist-selection", "selection"):
            _echo_choice(value, 2 if step == "shortlist-selection" else last)
        else:
            _echo_summary(_stage_head(*heads[step]), value, output, "  ")

    summary = run_stages(
        study, output, **counts, **plan_options, **run, progress=progress, on_stage=report, solver=_solver()
    )
    if as_json:
        _echo_json(summary.to_json())
    _exit_on_failures(summary.failed, output)


def _staged_dry_run(
    study: Study,
    output: str,
    counts: dict[str, Any],
    plan_options: dict[str, Any],
    workers: int,
    calibrate: bool,
    as_json: bool,
) -> None:
    """Print every stage's plan and time estimate, or them as JSON; solve nothing."""
    first = make_screening_plan(
        study, output, refine_top=counts["refine_top"], agreement_sample=counts["agreement_sample"], **plan_options
    )
    again = {key: plan_options[key] for key in ("seed", "retry_failed", "timeout")}
    est1 = estimate(first, output, workers, calibrate=calibrate, timeout=plan_options["timeout"], solver=_solver())
    stages: list[tuple[str, Plan, Estimate, Refinement | None]] = [("screening", first, est1, None)]
    before = first
    if counts["shortlist"]:
        short, short_choice = shortlist_plan(first, output, counts["shortlist"], **again)
        stages.append(("shortlist", short, estimate(short, output, workers, calibrate=False), short_choice))
        before = short
    last, choice = refine_plan(
        before,
        output,
        counts["refine_top"],
        counts["agreement_sample"],
        **again,
        fidelity=refinement_fidelity(counts["refine_sizes"]),
    )
    # no hyperelastic solve just to estimate
    stages.append(("refinement", last, estimate(last, output, workers, calibrate=False), choice))
    if as_json:
        doc: dict[str, Any] = {
            "study": study.name,
            "loads_kPa": list(study.loads),
            "substrate": first.study.substrate.params(),
            "workers": workers,
            "screening": _plan_json(first, est1),
        }
        if counts["shortlist"]:
            doc["shortlist"] = {"selection": stages[1][3].to_json(), **_plan_json(stages[1][1], stages[1][2])}  # type: ignore[union-attr]
        doc["selection"] = choice.to_json()
        doc["refinement"] = _plan_json(last, stages[-1][2])
        doc["estimate_wall_s"] = sum(est.wall_s for _, _, est, _ in stages)
        _echo_json(doc)
        return
    click.echo(
        f"study {study.name}: {len(study.loads)} loads ({', '.join(f'{p:g}' for p in study.loads)} kPa), "
        f"{first.study.substrate.kind} substrate"
    )
    for stage, (name, plan, est, picked) in enumerate(stages, start=1):
        if picked is not None:
            _echo_choice(picked, stage)
        click.echo(
            f"{_stage_head(stage, name, plan.fidelity)} {len(plan.designs)} designs = {plan.n_cases} cases; "
            f"already stored: {plan.skipped}; {_to_run_text(plan)}"
        )
        click.echo(f"  {_estimate_text(est, workers)}")
    if len(stages) > 1:
        click.echo(f"estimate, every stage: {format_duration(sum(est.wall_s for _, _, est, _ in stages))}")
