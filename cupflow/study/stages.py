"""A staged study: every design screened at the linear fidelity, the best solved at the hyperelastic one.

Two stages (screening, refinement), or three with a shortlist between them: the screening's
best M at the hyperelastic fidelity on a coarse mesh (:data:`~cupflow.model.fidelity.SHORTLIST`),
whose best K go on to the production mesh.  Each stage is a plain sweep
(:func:`cupflow.study.dispatch.run_sweep`) into one results file, chosen from the stored
ranking of the stage before.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cupflow.errors import SpecError
from cupflow.model.design import Design, Study
from cupflow.model.fidelity import SCREENING, SHORTLIST, Fidelity, resolve_fidelity, sized
from cupflow.model.ids import case_id
from cupflow.store.results import read_results
from cupflow.study.dispatch import SweepSummary, run_sweep
from cupflow.study.jobs import Solver
from cupflow.study.plan import Plan, make_plan, plan_for, stored_status, stratified_sample

#: K of the designer's study (``cupflow sweep`` on a spec that names no fidelity): the shortlist's
#: top K go to the hyperelastic production mesh.  Measured on workflows/paper.toml at 16 kPa
#: (docs/performance.md, "The designer's study"): the production top 10 is the shortlist
#: fidelity's top 10, in another order, so K = 10 holds it; 12 leaves a margin of two.
DEFAULT_REFINE_TOP = 12

#: M of the designer's study: the screening's best M go to the shortlist
#: (:data:`~cupflow.model.fidelity.SHORTLIST`).  Measured: the shortlist fidelity's top 24 (so
#: the production top 10) lie within the layered screening's top 118, design1 at 118; 150 leaves a
#: margin of a quarter (docs/performance.md, "The designer's study").
DEFAULT_SHORTLIST = 150


def screening_fidelity(fidelity: str | Fidelity | None = None, mesh_size: float | None = None) -> Fidelity:
    """Stage 1's fidelity: :data:`~cupflow.model.fidelity.SCREENING`, unless ``fidelity`` (a name
    or a Fidelity) and ``mesh_size`` (a uniform mesh) override it, as they do a plain sweep's."""
    fid = SCREENING if fidelity is None else fidelity
    if not isinstance(fid, Fidelity):
        fid = resolve_fidelity(fid)
    if mesh_size is not None:  # a uniform mesh with the fidelity's other defaults, as in a plain sweep
        fid = resolve_fidelity(fid.name, mesh_size=mesh_size, element=fid.element)
    return fid


def refinement_fidelity(sizes: Sequence[float] | None = None) -> Fidelity:
    """Stage 2's fidelity: the hyperelastic one at its production defaults, or on the mesh
    ``sizes`` = (mesh_size[, channel_size[, edge_size]]) in mm."""
    if sizes and len(sizes) > 3:
        raise SpecError(f"--refine-sizes {sizes}: give mesh[:channel[:edge]] sizes in mm, at most three.")
    return sized("hyperelastic", [float(x) for x in sizes or ()]) if sizes else resolve_fidelity("hyperelastic")


def shortlist_fidelity() -> Fidelity:
    """The shortlist's fidelity: :data:`~cupflow.model.fidelity.SHORTLIST`."""
    return SHORTLIST


def _check_shortlist(shortlist: int, refine_top: int) -> None:
    if isinstance(shortlist, bool) or not isinstance(shortlist, int) or shortlist < 0:
        raise SpecError(f"--shortlist {shortlist}: give a number of designs, 0 (no shortlist) or more.")
    if shortlist and shortlist <= refine_top:
        raise SpecError(
            f"--shortlist {shortlist} must be more than --refine-top {refine_top}: the shortlist's best "
            f"{refine_top} go on to the production mesh (or give --shortlist 0 for none)."
        )


def _check_counts(refine_top: int, agreement_sample: int) -> None:
    if isinstance(refine_top, bool) or not isinstance(refine_top, int) or refine_top < 1:
        raise SpecError(f"--refine-top {refine_top}: give the number of designs to refine, at least 1.")
    if isinstance(agreement_sample, bool) or not isinstance(agreement_sample, int) or agreement_sample < 0:
        raise SpecError(f"--agreement-sample {agreement_sample}: give a number of designs, 0 or more.")


def make_screening_plan(
    study: Study,
    path: str | Path,
    *,
    refine_top: int,
    agreement_sample: int = 0,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    **selection: Any,
) -> Plan:
    """Stage 1 of a two-stage study: every selected design at :func:`screening_fidelity`.

    ``selection`` takes :func:`make_plan`'s other keywords (``limit``, ``sample``,
    ``seed``, ``retry_failed``, ``timeout``, ``substrate``, ``best_of``, ``best``).
    The spec's own fidelity is not used.  Refuses a hyperelastic stage 1: the
    two stages would then be one and the same.
    """
    _check_counts(refine_top, agreement_sample)
    fid = screening_fidelity(fidelity, mesh_size)
    if fid.name == refinement_fidelity().name:
        raise SpecError(
            f"--refine-top {refine_top} cannot go with --fidelity {fid.name}: stage 1 screens every design "
            f"at the linear fidelity and stage 2 solves the top {refine_top} at the {fid.name} one. "
            f"Drop --fidelity (or give --fidelity linear), or run a plain sweep with --fidelity {fid.name}."
        )
    return make_plan(study, path, fidelity=fid, **selection)


@dataclass
class Refinement:
    """Stage 2's choice of designs: the top K of stage 1's ranking plus a rank-stratified sample.

    The ranking is by stage 1's F at the study's largest load, best first (ties
    by case id, as :func:`cupflow.analysis.rank.rank`).  The sample of N is drawn with
    :func:`stratified_sample` from the designs ranked below the top K, split
    into N strata of equal count (contiguous in rank: the best, the next, ...,
    the worst), one design drawn at random (by the seed) in each.
    """

    load_kPa: float
    refine_top: int  # K asked for
    agreement_sample: int  # N asked for
    ranked: list[Design]  # designs with an ok stage-1 F at load_kPa, best first
    top: list[Design]
    sample: list[Design]
    unranked: int = 0  # selected designs without an ok stage-1 F at load_kPa
    provisional: bool = False  # stage 1 not stored yet: ``top`` holds placeholders, for counting only
    notes: list[str] = field(default_factory=list)

    @property
    def designs(self) -> list[Design]:
        return [*self.top, *self.sample]

    def rank_of(self, design: Design) -> int | None:
        """Stage-1 rank (1 = best) of a design, None if unranked."""
        for i, d in enumerate(self.ranked, start=1):
            if d == design:
                return i
        return None

    def to_json(self) -> dict[str, Any]:
        def rows(designs: list[Design]) -> list[dict[str, Any]]:
            return [{"design": d.label(), "screening_rank": self.rank_of(d)} for d in designs]

        return {
            "load_kPa": self.load_kPa,
            "refine_top": self.refine_top,
            "agreement_sample": self.agreement_sample,
            "ranked": len(self.ranked),
            "unranked": self.unranked,
            "provisional": self.provisional,
            "top": rows(self.top),
            "sample": rows(self.sample),
            "notes": self.notes,
        }


def refine_plan(
    screening: Plan,
    path: str | Path,
    refine_top: int,
    agreement_sample: int = 0,
    *,
    seed: int = 0,
    retry_failed: bool = False,
    timeout: float | None = None,
    fidelity: Fidelity | None = None,
    option: str = "--refine-top",
) -> tuple[Plan, Refinement]:
    """The next stage of a staged study, chosen from the results of the stage ``screening``
    (the plan before it) stored in ``path``.

    The top ``refine_top`` designs by that stage's F at the study's largest load,
    plus ``agreement_sample`` more drawn across the rest of the ranking (see
    :class:`Refinement`), at ``fidelity`` (default :func:`refinement_fidelity`, the
    production mesh).  Both counts are clamped to the designs there are, with a
    note.  While the stage before is not stored at that load the choice cannot be
    made: the plan is then provisional (its designs stand in for counting and
    estimates only).  ``option`` names the count in the notes (``--shortlist`` for
    the middle stage).
    """
    _check_counts(refine_top, agreement_sample)
    study, fid = screening.study, fidelity or refinement_fidelity()
    load = float(max(study.loads))
    stored = stored_status(path)
    at_load = {case_id(d, study.substrate, load, screening.fidelity): d for d in screening.designs}
    waiting = sum(1 for cid in at_load if cid not in stored)
    if waiting:
        n = min(refine_top + agreement_sample, len(screening.designs))
        ref = Refinement(
            load,
            refine_top,
            agreement_sample,
            [],
            list(screening.designs[:n]),
            [],
            provisional=True,
            notes=[
                f"the stage before has {waiting} design(s) still to solve at {load:g} kPa: this stage's "
                f"{n} designs are chosen once it is stored"
            ],
        )
        return plan_for(study, ref.top, fid, stored, retry_failed, timeout), ref
    df = read_results(path)
    ok = df[df["case_id"].isin(set(at_load)) & (df["status"] == "ok")]
    ok = ok.sort_values(["F_N", "case_id"], ascending=[False, True], kind="mergesort")
    ranked = [at_load[c] for c in ok["case_id"]]
    notes: list[str] = []
    unranked = len(at_load) - len(ranked)
    if unranked:
        notes.append(
            f"{unranked} design(s) have no ok result at {load:g} kPa in the stage before (failed) and are not ranked"
        )
    k = min(refine_top, len(ranked))
    if k < refine_top:
        notes.append(f"{option} {refine_top} is more than the {len(ranked)} ranked design(s): taking all {len(ranked)}")
    top, rest = ranked[:k], ranked[k:]
    sample: list[Design] = []
    n = min(agreement_sample, len(rest))
    if n < agreement_sample:
        notes.append(
            f"--agreement-sample {agreement_sample} is more than the {len(rest)} design(s) ranked below the "
            f"top {k}: " + (f"taking all {len(rest)}" if rest else "no sample")
        )
    if n:
        strata = [i * n // len(rest) for i in range(len(rest))]  # n equal-count strata over the ranking
        sample = stratified_sample(rest, n, seed, strata=strata)
    ref = Refinement(load, refine_top, agreement_sample, ranked, top, sample, unranked, False, notes)
    return plan_for(study, ref.designs, fid, stored, retry_failed, timeout), ref


def shortlist_plan(
    screening: Plan,
    path: str | Path,
    shortlist: int,
    *,
    seed: int = 0,
    retry_failed: bool = False,
    timeout: float | None = None,
) -> tuple[Plan, Refinement]:
    """The shortlist: the screening's best ``shortlist`` at :func:`shortlist_fidelity`
    (:func:`refine_plan`, its notes naming ``--shortlist``)."""
    return refine_plan(
        screening,
        path,
        shortlist,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        fidelity=shortlist_fidelity(),
        option="--shortlist",
    )


@dataclass
class StageRun:
    """One stage after the first: how its designs were chosen, its fidelity, its sweep."""

    choice: Refinement
    fidelity: Fidelity
    summary: SweepSummary

    def to_json(self) -> dict[str, Any]:
        return {"selection": self.choice.to_json(), "fidelity": self.fidelity.params(), **self.summary.to_json()}


@dataclass
class StagedSummary:
    """What a staged study did: stage 1 (screening), the shortlist if any, the refinement."""

    screening_fidelity: Fidelity
    screening: SweepSummary
    refinement: Refinement
    refined_fidelity: Fidelity
    refined: SweepSummary
    shortlist: StageRun | None = None

    @property
    def failed(self) -> int:
        return self.screening.failed + self.refined.failed + (self.shortlist.summary.failed if self.shortlist else 0)

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"screening": {"fidelity": self.screening_fidelity.params(), **self.screening.to_json()}}
        if self.shortlist is not None:
            doc["shortlist"] = self.shortlist.to_json()
        doc["selection"] = self.refinement.to_json()
        doc["refinement"] = {"fidelity": self.refined_fidelity.params(), **self.refined.to_json()}
        return doc


def run_stages(
    study: Study,
    path: str | Path,
    *,
    refine_top: int,
    agreement_sample: int = 0,
    shortlist: int = 0,
    seed: int = 0,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    retry_failed: bool = False,
    timeout: float | None = None,
    refine_sizes: Sequence[float] | None = None,
    workers: int | None = None,
    executor: str = "process",
    scheduler: str | None = None,
    processes: bool = True,
    progress: bool = True,
    on_stage: Callable[[str, Any], None] | None = None,
    solver: Solver | None = None,
    **selection: Any,
) -> StagedSummary:
    """Screen every design at the linear fidelity, then solve the best at the hyperelastic one.

    Stage 1 is :func:`make_screening_plan` run by :func:`run_sweep`.  With
    ``shortlist`` M > 0 a middle stage solves the screening's best M at
    :data:`~cupflow.model.fidelity.SHORTLIST`; the last stage is :func:`refine_plan`
    on the stage before (the top ``refine_top`` by its F at the largest load, plus
    ``agreement_sample`` rank-stratified others) at :func:`refinement_fidelity`
    (``refine_sizes``), run the same way, into the same results file.  Every stage
    skips what is stored, so running it again resumes (a kill in a later stage keeps
    every earlier case).  ``on_stage(name, value)`` is called after each step:
    ``("screening", SweepSummary)``, with a shortlist ``("shortlist-selection",
    Refinement)`` and ``("shortlist", SweepSummary)``, then ``("selection",
    Refinement)``, ``("refinement", SweepSummary)``.  ``selection`` takes
    :func:`make_plan`'s ``limit``, ``sample``, ``substrate``, ``best_of`` and ``best``.
    """
    _check_shortlist(shortlist, refine_top)
    run: dict[str, Any] = {
        "workers": workers,
        "executor": executor,
        "scheduler": scheduler,
        "processes": processes,
        "solver": solver,
    }

    def step(name: str, value: Any) -> None:
        if on_stage is not None:
            on_stage(name, value)

    screening = make_screening_plan(
        study,
        path,
        refine_top=refine_top,
        agreement_sample=agreement_sample,
        fidelity=fidelity,
        mesh_size=mesh_size,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        **selection,
    )
    first = run_sweep(screening, path, progress=progress, desc="stage 1", **run)
    step("screening", first)
    before, middle = screening, None
    if shortlist:
        short, short_choice = shortlist_plan(
            screening, path, shortlist, seed=seed, retry_failed=retry_failed, timeout=timeout
        )
        step("shortlist-selection", short_choice)
        swept = run_sweep(short, path, progress=progress, desc="shortlist", **run)
        middle = StageRun(short_choice, short.fidelity, swept)
        step("shortlist", swept)
        before = short
    refine, choice = refine_plan(
        before,
        path,
        refine_top,
        agreement_sample,
        seed=seed,
        retry_failed=retry_failed,
        timeout=timeout,
        fidelity=refinement_fidelity(refine_sizes),
    )
    step("selection", choice)
    second = run_sweep(refine, path, progress=progress, desc="refinement", **run)
    step("refinement", second)
    return StagedSummary(screening.fidelity, first, choice, refine.fidelity, second, middle)
