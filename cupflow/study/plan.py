"""What a sweep will do: the designs of a study, their cases, and the jobs still to run."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cupflow.errors import CupflowError, SpecError
from cupflow.model.design import Design, Study, Substrate
from cupflow.model.fidelity import Fidelity, resolve_fidelity
from cupflow.model.ids import PULLS, SCENARIOS, PullSettings, case_id
from cupflow.store.results import ResultsStore, read_results
from cupflow.study.jobs import Job


@dataclass
class Plan:
    """What a sweep will do: the selected designs and the jobs still to run."""

    study: Study
    fidelity: Fidelity
    designs: list[Design]
    jobs: list[Job]
    case_ids: list[str]  # every selected case, done or not
    skipped: int  # cases already stored (ok, or failed without retry_failed)
    retried: int  # failed cases being run again
    scenario: str = "attachment"
    pull: PullSettings | None = None  # a pull scenario's settings

    @property
    def n_cases(self) -> int:
        return len(self.case_ids)

    @property
    def pending_cases(self) -> int:
        return sum(len(j.loads) for j in self.jobs)


def study_fidelity(study: Study, fidelity: str | Fidelity | None = None, mesh_size: float | None = None) -> Fidelity:
    """The study's fidelity, overridden by ``fidelity`` (a name or a Fidelity) and ``mesh_size``
    (a uniform mesh), resolved as every command resolves them (:func:`resolve_fidelity`); a study
    that names no fidelity is solved at the hyperelastic one."""
    if isinstance(fidelity, Fidelity):
        if mesh_size is None:
            return fidelity
        return resolve_fidelity(fidelity.name, mesh_size=mesh_size, element=fidelity.element)
    return resolve_fidelity(fidelity or study.fidelity or "hyperelastic", mesh_size=mesh_size)


def stratified_sample(
    designs: Sequence[Design],
    n: int,
    seed: int = 0,
    keys: Sequence[str] = ("R", "W"),
    *,
    strata: Sequence[int] | None = None,
) -> list[Design]:
    """``n`` designs drawn without replacement, stratified over ``keys``.

    Each stratum (one combination of the ``keys``' values, or, when ``strata``
    is given, one value of ``strata[i]``, the stratum of ``designs[i]``) gets a
    share of ``n`` proportional to its size (largest remainders, ties broken by
    the seed), and its designs are drawn at random within it.  Deterministic
    for a given seed; returned in the input order.
    """
    if n <= 0:
        raise SpecError(f"--sample {n}: the sample size must be at least 1.")
    if strata is not None and len(strata) != len(designs):
        raise SpecError(f"{len(strata)} strata labels given for {len(designs)} designs.")
    if n >= len(designs):
        return list(designs)
    rng = random.Random(seed)
    cells: dict[Any, list[int]] = {}
    for i, d in enumerate(designs):
        label = (strata[i],) if strata is not None else tuple(getattr(d, k) for k in keys)
        cells.setdefault(label, []).append(i)
    total = len(designs)
    shares = {k: n * len(v) / total for k, v in sorted(cells.items())}
    alloc = {k: math.floor(s) for k, s in shares.items()}
    left = n - sum(alloc.values())
    order = sorted(shares, key=lambda k: (-(shares[k] - alloc[k]), rng.random()))
    for k in order[:left]:
        alloc[k] += 1
    chosen: list[int] = []
    for k in sorted(cells):
        chosen.extend(rng.sample(cells[k], alloc[k]))
    return [designs[i] for i in sorted(chosen)]


def make_plan(
    study: Study,
    path: str | Path,
    *,
    fidelity: str | Fidelity | None = None,
    mesh_size: float | None = None,
    limit: int | None = None,
    sample: int | None = None,
    seed: int = 0,
    retry_failed: bool = False,
    timeout: float | None = None,
    substrate: str | Substrate | None = None,
    best_of: str | Path | None = None,
    best: int = 5,
    scenario: str = "attachment",
    max_load: float | None = None,
    step: float | None = None,
    mu: float | None = None,
    max_pull: float | None = None,
    press: float | None = None,
) -> Plan:
    """Select the designs and list the jobs still to run against the results file at ``path``.

    ``fidelity``, ``mesh_size`` and ``substrate`` (a kind or a Substrate) override the study's.
    ``best_of`` (an earlier results file) keeps only the study's designs among
    the ``best`` ranked by F at that file's largest load (e.g. to solve the
    top designs of a rigid sweep on the soft substrate).  ``scenario="envelope"``
    walks each design from rest to ``max_load`` in steps of ``step`` kPa
    (:func:`cupflow.scenarios.envelope.walk_loads`) instead of the study's loads,
    at the hyperelastic fidelity.  ``scenario="pull-normal"`` or ``"pull-shear"`` actuates
    each design to each of the study's loads and pulls its mount (friction ``mu``, up to
    ``max_pull`` mm, first step ``step`` mm, pressed on by ``press`` N first;
    :func:`cupflow.scenarios.pull.pull`), one
    job per design and load; what the pull cannot take is refused here, before any job runs.
    """
    if limit is not None and sample is not None:
        raise SpecError("give either a limit or a sample size, not both.")
    if limit is not None and limit < 1:
        raise SpecError(f"--limit {limit}: the number of designs must be at least 1.")
    if timeout is not None and not (timeout > 0):
        raise SpecError(f"--timeout {timeout}: give a positive number of seconds.")
    fid = study_fidelity(study, fidelity, mesh_size)
    if scenario not in SCENARIOS:
        raise SpecError(f"--scenario {scenario!r} is unknown; pick one of {', '.join(SCENARIOS)}.")
    if scenario == "envelope":
        from cupflow.scenarios.envelope import DEFAULT_MAX_LOAD_KPA, DEFAULT_STEP_KPA, walk_loads

        if fid.name != "hyperelastic":
            raise SpecError(
                f"--scenario envelope needs the hyperelastic fidelity (given {fid.name}): the linear F grows "
                "linearly with the load by construction, so it has no p_crit."
            )
        walk = walk_loads(
            DEFAULT_MAX_LOAD_KPA if max_load is None else max_load, DEFAULT_STEP_KPA if step is None else step
        )
        study = replace(study, loads=tuple(walk))
    elif max_load is not None:
        raise SpecError(f"--max-load {max_load:g} sets an envelope's walk (kPa): give it with --scenario envelope.")
    elif step is not None and scenario not in PULLS:
        raise SpecError(
            f"--step {step:g} sets the step of an envelope's walk (kPa) or of a pull (mm): give it with "
            f"--scenario envelope, {' or '.join(PULLS)}."
        )
    if scenario not in PULLS:
        for name, value in (("--mu", mu), ("--max-pull", max_pull), ("--press", press)):
            if value is not None:
                raise SpecError(
                    f"{name} {value:g} sets a pull: give it with --scenario {' or '.join(PULLS)} "
                    f"(the scenario is {scenario})."
                )
    if substrate is not None:
        sub = substrate if isinstance(substrate, Substrate) else Substrate(kind=substrate)
        study = replace(study, substrate=sub)
    fid = fid.for_substrate(study.substrate.kind)
    if scenario in PULLS:
        fid = fid.for_contact()
    pull = _pull_settings(study, fid, scenario, mu, max_pull, step, press) if scenario in PULLS else None
    designs = list(study.designs)
    if best_of is not None:
        designs = best_designs(best_of, designs, best)
    if limit is not None:
        designs = designs[:limit]
    elif sample is not None:
        designs = stratified_sample(designs, sample, seed)
    return plan_for(study, designs, fid, stored_status(path), retry_failed, timeout, scenario, pull)


def _pull_settings(
    study: Study,
    fid: Fidelity,
    scenario: str,
    mu: float | None,
    max_pull: float | None,
    step: float | None,
    press: float | None = None,
) -> PullSettings:
    """A pull scenario's settings (the pull's defaults where None), checked at every load as
    :func:`cupflow.scenarios.pull.pull` checks them."""
    from cupflow.fidelities.hyperelastic.options import DEFAULT_MU
    from cupflow.scenarios.pull import DEFAULT_MAX_MM, DEFAULT_STEP_MM, check_pull

    settings = PullSettings(
        mu=DEFAULT_MU if mu is None else mu,
        max_mm=DEFAULT_MAX_MM if max_pull is None else max_pull,
        step_mm=DEFAULT_STEP_MM if step is None else step,
        press_N=0.0 if press is None else press,
    )
    for p in study.loads:
        check_pull(
            study.substrate, p, PULLS[scenario], settings.mu, fid, settings.max_mm, settings.step_mm, settings.press_N
        )
    return settings


def plan_for(
    study: Study,
    designs: list[Design],
    fid: Fidelity,
    stored: dict[str, str],
    retry_failed: bool,
    timeout: float | None,
    scenario: str = "attachment",
    pull: PullSettings | None = None,
) -> Plan:
    """The plan of ``designs`` at the study's loads and ``fid``, against the stored statuses.

    An envelope's job is the design's whole walk whenever any of its loads is to run: its
    p_crit is measured on the whole curve.  A pull's job is one design at one load."""
    jobs: list[Job] = []
    ids: list[str] = []
    skipped = retried = 0
    for d in designs:
        pending = []
        for p in study.loads:
            cid = case_id(d, study.substrate, p, fid, scenario, pull)
            ids.append(cid)
            status = stored.get(cid)
            if status is None:
                pending.append(p)
            elif status == "failed" and retry_failed:
                pending.append(p)
                retried += 1
            else:
                skipped += 1
        if pending and scenario == "envelope" and len(pending) < len(study.loads):
            skipped -= len(study.loads) - len(pending)
            pending = list(study.loads)
        if pull is not None:
            jobs.extend(Job(d, (p,), study.substrate, fid, timeout, scenario, pull) for p in pending)
        elif pending:
            jobs.append(Job(d, tuple(pending), study.substrate, fid, timeout, scenario))
    return Plan(study, fid, designs, jobs, ids, skipped, retried, scenario, pull)


def best_designs(results: str | Path, designs: list[Design], k: int) -> list[Design]:
    """The designs among ``designs`` that rank in the top ``k`` of an earlier results file."""
    from cupflow.analysis.rank import rank
    from cupflow.model.design import DESIGN_COLUMNS

    if k < 1:
        raise SpecError(f"--best {k}: give at least 1.")
    df = read_results(results)
    # a file of several substrates or fidelities: rank by the rigid, most faithful results
    if df["substrate"].nunique() > 1 and (df["substrate"] == "rigid").any():
        df = df[df["substrate"] == "rigid"]
    if df["fidelity"].nunique() > 1 and (df["fidelity"] == "hyperelastic").any():
        df = df[df["fidelity"] == "hyperelastic"]
    table = rank(df, top=k)
    wanted = {tuple(round(float(row[c]), 9) for c in DESIGN_COLUMNS) for _, row in table.iterrows()}
    chosen = [d for d in designs if tuple(round(d.params()[c], 9) for c in DESIGN_COLUMNS) in wanted]
    if not chosen:
        raise SpecError(f"none of the top {k} designs of {results} is in this study's design space.")
    return chosen


def stored_status(path: str | Path) -> dict[str, str]:
    path = Path(path)
    store = ResultsStore(path)
    if not path.exists() and not store.journal.exists():
        return {}
    try:
        return store.case_status()
    except CupflowError:
        raise
    except Exception:  # damaged file: the journal holds the truth (the sweep rebuilds the file)
        from cupflow.store.journal import read_journal

        return {r["case_id"]: r.get("status", "") for r in read_journal(store.journal)}
