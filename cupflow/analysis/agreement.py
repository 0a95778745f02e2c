"""How well the linear screening ranks designs as the hyperelastic fidelity does."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from cupflow.analysis.groups import choose, load_tolerance, near_load
from cupflow.analysis.rank import one_of, rank_json
from cupflow.errors import SpecError
from cupflow.model.design import DESIGN_COLUMNS

#: The fidelity that screens and the one it is measured against.
SCREENING, REFERENCE = "linear", "hyperelastic"


#: How many of the best designs :func:`agreement` compares by default.
AGREEMENT_TOP = 10


@dataclass
class Agreement:
    """How well the linear fidelity ranks designs as the hyperelastic one does, at one load.

    Designs are paired by their parameters (the columns of ``DESIGN_COLUMNS``)
    when both fidelities have an ok result at the load; failed cases are left
    out and counted in ``failed``.  Each fidelity's cases are of one mesh
    (``linear_mesh``, ``hyperelastic_mesh``: by default its most accurate, as
    :func:`cupflow.analysis.groups.choose` picks it); ``note`` names the
    meshes left out.

    * ``spearman_rho``: Pearson correlation of the two F's average ranks over
      the pairs; ``kendall_tau``: Kendall's tau-b.  None with fewer than 2
      pairs or when one F is constant.
    * ``top_overlap``: how many designs the best ``top`` of the pairs by linear
      F and the best ``top`` by hyperelastic F have in common, with ``top =
      min(top asked, n_pairs)``.  With ``n_pairs <= top asked`` both sets are
      every pair, so the overlap is trivially complete (``top_trivial``).
    * ``k_needed``: the largest linear rank (1 = best, over every design with
      an ok linear result at the load, paired or not) among the hyperelastic
      best ``top`` of the pairs: the smallest K for which the linear top K
      holds all of them (``sweep --refine-top K``).
    """

    load_kPa: float
    substrate: str
    n_pairs: int
    n_screened: int  # designs with an ok linear F at the load: what linear ranks are over
    spearman_rho: float | None
    kendall_tau: float | None
    top_requested: int
    top: int
    top_overlap: int
    k_needed: int
    failed: dict[str, int]  # failed cases at the load, per fidelity
    pairs: pd.DataFrame  # design, parameters, F_linear_N, F_hyperelastic_N, rank_linear, rank_hyperelastic
    linear_mesh: str = ""
    hyperelastic_mesh: str = ""
    note: str | None = None

    @property
    def top_trivial(self) -> bool:
        return self.n_pairs <= self.top_requested

    def to_json(self) -> dict[str, Any]:
        return {
            "load_kPa": self.load_kPa,
            "substrate": self.substrate,
            "n_pairs": self.n_pairs,
            "n_screened": self.n_screened,
            "spearman_rho": self.spearman_rho,
            "kendall_tau": self.kendall_tau,
            "top_requested": self.top_requested,
            "top": self.top,
            "top_overlap": self.top_overlap,
            "top_trivial": self.top_trivial,
            "k_needed": self.k_needed,
            "failed": dict(self.failed),
            "meshes": {SCREENING: self.linear_mesh, REFERENCE: self.hyperelastic_mesh},
            "pairs": rank_json(self.pairs),
        }


def _coefficient(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def agreement(
    df: pd.DataFrame,
    load: float | None = None,
    *,
    substrate: str | None = None,
    top: int = AGREEMENT_TOP,
    linear_mesh: str | None = None,
    hyperelastic_mesh: str | None = None,
) -> Agreement:
    """Agreement between the linear (screening) and hyperelastic rankings by F at one load.

    ``load`` defaults to the largest load with ok results at both fidelities.
    See :class:`Agreement` for the fields.
    """
    if isinstance(top, bool) or not isinstance(top, int) or top < 1:
        raise SpecError(f"--top {top}: give at least 1.")
    ok = df[df["status"] == "ok"]
    if ok.empty:
        raise SpecError("the results hold no successful (ok) cases to analyse.")
    ok = one_of(ok, "substrate", substrate, "--substrate")
    sub = str(ok["substrate"].iloc[0])
    lin, hyp = ok[ok["fidelity"] == SCREENING], ok[ok["fidelity"] == REFERENCE]
    if not (lin.empty or hyp.empty):
        on_sub = df[df["substrate"] == sub]
        lin_sel = choose(on_sub, fidelity=SCREENING, mesh=linear_mesh)
        hyp_sel = choose(on_sub, fidelity=REFERENCE, mesh=hyperelastic_mesh)
        lin, hyp = lin_sel.ok, hyp_sel.ok
    if lin.empty or hyp.empty:
        raise SpecError(
            f"the agreement needs ok results at both fidelities, {SCREENING} and {REFERENCE} (found {len(lin)} "
            f"{SCREENING} and {len(hyp)} {REFERENCE} cases); run `cupflow sweep SPEC --refine-top K` first."
        )
    lin_loads, hyp_loads = np.sort(lin["p_in_kPa"].unique()), np.sort(hyp["p_in_kPa"].unique())
    common = [float(p) for p in hyp_loads if near_load(lin_loads, p).any()]
    if not common:
        raise SpecError(
            f"no load has ok results at both fidelities ({SCREENING}: {', '.join(f'{v:g}' for v in lin_loads)} kPa; "
            f"{REFERENCE}: {', '.join(f'{v:g}' for v in hyp_loads)} kPa)."
        )
    if load is None:
        load = common[-1]
    hit = [p for p in common if abs(p - load) <= load_tolerance(load)]
    if not hit:
        raise SpecError(
            f"no ok results at both fidelities at {load:g} kPa; "
            f"such loads are {', '.join(f'{v:g}' for v in common)} kPa."
        )
    load = hit[0]
    lin_at, hyp_at = lin[near_load(lin["p_in_kPa"], load)], hyp[near_load(hyp["p_in_kPa"], load)]
    keys = list(DESIGN_COLUMNS)
    # linear ranks over every screened design, ties as in rank()
    screened = lin_at.sort_values(["F_N", "case_id"], ascending=[False, True], kind="mergesort")
    screened = screened.assign(rank_linear=np.arange(1, len(screened) + 1))
    pairs = screened[["design", *keys, "F_N", "rank_linear"]].merge(
        hyp_at[[*keys, "F_N", "case_id"]], on=keys, suffixes=("_linear", "_hyperelastic")
    )
    pairs = pairs.rename(columns={"F_N_linear": "F_linear_N", "F_N_hyperelastic": "F_hyperelastic_N"})
    pairs = pairs.sort_values(["F_hyperelastic_N", "case_id"], ascending=[False, True], kind="mergesort")
    pairs = pairs.assign(rank_hyperelastic=np.arange(1, len(pairs) + 1)).drop(columns="case_id")
    pairs = pairs.reset_index(drop=True)
    n = len(pairs)
    if n == 0:
        raise SpecError(
            f"no design has ok results at both fidelities at {load:g} kPa ({len(lin_at)} {SCREENING}, "
            f"{len(hyp_at)} {REFERENCE}, none of the same design)."
        )
    rho = tau = None
    if n >= 2:
        x, y = pairs["F_linear_N"].rank(), pairs["F_hyperelastic_N"].rank()  # average ranks for ties
        if x.std() > 0 and y.std() > 0:
            rho = _coefficient(np.corrcoef(x, y)[0, 1])
            from scipy.stats import kendalltau

            tau = _coefficient(kendalltau(pairs["F_linear_N"], pairs["F_hyperelastic_N"]).statistic)
    k = min(top, n)
    best_lin = set(pairs.nsmallest(k, "rank_linear")["rank_linear"])
    best_hyp = pairs[pairs["rank_hyperelastic"] <= k]
    overlap = int(best_hyp["rank_linear"].isin(best_lin).sum())
    k_needed = int(best_hyp["rank_linear"].max())
    failed = {}
    for f, sel in ((SCREENING, lin_sel), (REFERENCE, hyp_sel)):
        failed[f] = int(sel.faults(load).drop_duplicates("case_id", keep="last").shape[0])
    columns = ["rank_hyperelastic", "rank_linear", "design", *keys, "F_linear_N", "F_hyperelastic_N"]
    others = [g for g in lin_sel.others if g.substrate == sub and g not in (lin_sel.group, hyp_sel.group)]
    note = None
    if others:
        shown = "; ".join(g.describe() for g in others[:3]) + (
            f"; and {len(others) - 3} more" if len(others) > 3 else ""
        )
        note = f"also in the file: {shown}; choose with --linear-mesh/--hyperelastic-mesh"
    return Agreement(
        load,
        sub,
        n,
        len(screened),
        rho,
        tau,
        top,
        k,
        overlap,
        k_needed,
        failed,
        pairs[columns],
        lin_sel.mesh,
        hyp_sel.mesh,
        note,
    )
