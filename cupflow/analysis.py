"""Ranking and trends over a results table (a DataFrame from :func:`cupflow.store.read_results`).

The figure of merit is the attachment force ``F_N``; the ranking is by ``F_N``
at one load, by default the largest stored (MODEL.md section 7).  Only ``ok``
cases count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from cupflow.design import DESIGN_COLUMNS, PRESETS, Design
from cupflow.errors import SpecError

#: Parameters whose main effects :func:`trends` reports (the swept ones of the paper).
TREND_PARAMETERS = ("R", "W", "H1", "H2", "H3", "H4")

#: Columns of a ranking, in order.
RANK_COLUMNS = (
    "rank",
    "design",
    *DESIGN_COLUMNS,
    "substrate",
    "fidelity",
    "mesh_size",
    "p_in_kPa",
    "F_N",
    "dP_kPa",
    "dV_mm3",
    "case_id",
)


def _one_of(df: pd.DataFrame, column: str, value: str | None, option: str) -> pd.DataFrame:
    present = sorted(str(v) for v in df[column].dropna().unique())
    if value is not None:
        out = df[df[column] == value]
        if out.empty:
            raise SpecError(f"no ok results with {column} {value!r}; the file holds {', '.join(present) or 'none'}.")
        return out
    if len(present) > 1:
        plural = {"fidelity": "fidelities", "substrate": "substrates"}.get(column, f"{column} values")
        raise SpecError(f"the results mix {plural} {', '.join(present)}; pick one with {option}.")
    return df


def select(
    df: pd.DataFrame,
    load: float | None = None,
    substrate: str | None = None,
    fidelity: str | None = None,
) -> tuple[pd.DataFrame, float]:
    """The ok cases at one load (default: the largest), one substrate and one fidelity."""
    ok = df[df["status"] == "ok"]
    if ok.empty:
        raise SpecError("the results hold no successful (ok) cases to analyse.")
    ok = _one_of(ok, "substrate", substrate, "--substrate")
    ok = _one_of(ok, "fidelity", fidelity, "--fidelity")
    loads = np.sort(ok["p_in_kPa"].unique())
    if load is None:
        load = float(loads[-1])
    hit = loads[np.abs(loads - load) <= 1e-6 * max(1.0, abs(load))]
    if hit.size == 0:
        raise SpecError(f"no ok results at {load:g} kPa; stored loads are {', '.join(f'{v:g}' for v in loads)} kPa.")
    at = ok[np.abs(ok["p_in_kPa"] - hit[0]) <= 1e-6 * max(1.0, abs(load))]
    return at, float(hit[0])


def rank(
    df: pd.DataFrame,
    load: float | None = None,
    *,
    substrate: str | None = None,
    fidelity: str | None = None,
    top: int | None = 10,
) -> pd.DataFrame:
    """Designs ranked by F at one load, best first (one row per design and mesh size)."""
    if top is not None and top < 1:
        raise SpecError(f"--top {top}: give at least 1.")
    at, _ = select(df, load, substrate, fidelity)
    at = at.sort_values(["F_N", "case_id"], ascending=[False, True], kind="mergesort")
    if top is not None:
        at = at.head(top)
    out = at.reset_index(drop=True)
    out.insert(0, "rank", np.arange(1, len(out) + 1))
    return out[list(RANK_COLUMNS)]


def rank_json(table: pd.DataFrame) -> list[dict[str, Any]]:
    """A ranking as JSON-ready rows (best first)."""
    rows = []
    for rec in table.to_dict(orient="records"):
        rows.append({k: (None if isinstance(v, float) and not np.isfinite(v) else _py(v)) for k, v in rec.items()})
    return rows


def _py(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if v is pd.NA:
        return None
    return v


@dataclass
class Trends:
    """How F moves with each parameter at one load."""

    load_kPa: float
    n_designs: int
    levels: pd.DataFrame  # parameter, level, n, mean_F_N, median_F_N, min_F_N, max_F_N
    effects: pd.DataFrame  # parameter, effect_N, best_level, worst_level, levels

    def to_json(self) -> dict[str, Any]:
        return {
            "load_kPa": self.load_kPa,
            "n_designs": self.n_designs,
            "effects": rank_json(self.effects),
            "levels": rank_json(self.levels),
        }


def trends(
    df: pd.DataFrame,
    load: float | None = None,
    *,
    substrate: str | None = None,
    fidelity: str | None = None,
    parameters: tuple[str, ...] = TREND_PARAMETERS,
) -> Trends:
    """Mean and median F per level of each parameter, and each parameter's main effect.

    The main effect of a parameter is the spread (max - min) of the mean F
    over its levels: how much F moves, on average over the other parameters,
    when that one changes.  Parameters with a single level get effect 0.
    """
    at, load_v = select(df, load, substrate, fidelity)
    rows = []
    effects = []
    for p in parameters:
        g = at.groupby(p)["F_N"]
        table = (
            pd.DataFrame(
                {
                    "n": g.size(),
                    "mean_F_N": g.mean(),
                    "median_F_N": g.median(),
                    "min_F_N": g.min(),
                    "max_F_N": g.max(),
                }
            )
            .reset_index()
            .rename(columns={p: "level"})
        )
        table.insert(0, "parameter", p)
        rows.append(table)
        means = table.set_index("level")["mean_F_N"]
        effects.append(
            {
                "parameter": p,
                "effect_N": float(means.max() - means.min()) if len(means) > 1 else 0.0,
                "best_level": float(means.idxmax()),
                "worst_level": float(means.idxmin()),
                "levels": len(means),
            }
        )
    levels = pd.concat(rows, ignore_index=True)
    eff = pd.DataFrame(effects).sort_values("effect_N", ascending=False, kind="mergesort").reset_index(drop=True)
    return Trends(load_v, len(at), levels, eff)


def match_designs(df: pd.DataFrame, names: list[str]) -> dict[str, pd.DataFrame]:
    """Rows of each named design: by label, or by a preset's parameters."""
    out: dict[str, pd.DataFrame] = {}
    for name in names:
        rows = df[df["design"] == name]
        if rows.empty and name in PRESETS:
            rows = df[_params_match(df, PRESETS[name])]
        if rows.empty:
            known = ", ".join(sorted(df["design"].unique())[:8])
            raise SpecError(
                f"design {name!r} is not in the results (by label or preset parameters); labels there include {known}."
            )
        out[name] = rows
    return out


def _params_match(df: pd.DataFrame, design: Design) -> pd.Series:
    mask = pd.Series(True, index=df.index)
    for k, v in design.params().items():
        mask &= np.abs(df[k] - v) <= 1e-9 * max(1.0, abs(v))
    return mask


def paired_substrates(
    df: pd.DataFrame, load: float | None = None, fidelity: str | None = None
) -> tuple[pd.DataFrame, float]:
    """Designs with ok results on both substrates at one load: columns design, F_rigid_N, F_soft_N."""
    ok = df[df["status"] == "ok"]
    ok = _one_of(ok, "fidelity", fidelity, "--fidelity") if not ok.empty else ok
    rigid, soft = ok[ok["substrate"] == "rigid"], ok[ok["substrate"] == "soft"]
    if rigid.empty or soft.empty:
        raise SpecError(
            "the results need ok cases on both the rigid and the soft substrate "
            f"(found {len(rigid)} rigid, {len(soft)} soft); run the soft study too."
        )
    keys = [*DESIGN_COLUMNS, "p_in_kPa", "mesh_size"]
    both = rigid.merge(soft, on=keys, suffixes=("_rigid", "_soft"))
    if both.empty:
        raise SpecError("no design has ok results on both substrates at the same load and mesh size.")
    loads = np.sort(both["p_in_kPa"].unique())
    if load is None:
        load = float(loads[-1])
    both = both[np.abs(both["p_in_kPa"] - load) <= 1e-6 * max(1.0, abs(load))]
    if both.empty:
        raise SpecError(
            f"no paired results at {load:g} kPa; paired loads are {', '.join(f'{v:g}' for v in loads)} kPa."
        )
    out = both[["design_rigid", *DESIGN_COLUMNS, "F_N_rigid", "F_N_soft"]].rename(
        columns={"design_rigid": "design", "F_N_rigid": "F_rigid_N", "F_N_soft": "F_soft_N"}
    )
    return out.sort_values("F_rigid_N", ascending=False).reset_index(drop=True), float(load)


# Screening agreement -----------------------------------------------------------------

#: The fidelity that screens and the one it is measured against.
SCREENING, REFERENCE = "linear", "hyperelastic"

#: How many of the best designs :func:`agreement` compares by default.
AGREEMENT_TOP = 10


@dataclass
class Agreement:
    """How well the linear fidelity ranks designs as the hyperelastic one does, at one load.

    Designs are paired by their parameters (the columns of ``DESIGN_COLUMNS``)
    when both fidelities have an ok result at the load; failed cases are left
    out and counted in ``failed``.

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
            "pairs": rank_json(self.pairs),
        }


def _near(values: pd.Series, load: float) -> pd.Series:
    return np.abs(values - load) <= 1e-6 * max(1.0, abs(load))


def _coefficient(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def agreement(
    df: pd.DataFrame, load: float | None = None, *, substrate: str | None = None, top: int = AGREEMENT_TOP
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
    ok = _one_of(ok, "substrate", substrate, "--substrate")
    sub = str(ok["substrate"].iloc[0])
    lin, hyp = ok[ok["fidelity"] == SCREENING], ok[ok["fidelity"] == REFERENCE]
    if lin.empty or hyp.empty:
        raise SpecError(
            f"the agreement needs ok results at both fidelities, {SCREENING} and {REFERENCE} (found {len(lin)} "
            f"{SCREENING} and {len(hyp)} {REFERENCE} cases); run `cupflow sweep SPEC --refine-top K` first."
        )
    lin_loads, hyp_loads = np.sort(lin["p_in_kPa"].unique()), np.sort(hyp["p_in_kPa"].unique())
    common = [float(p) for p in hyp_loads if _near(pd.Series(lin_loads), p).any()]
    if not common:
        raise SpecError(
            f"no load has ok results at both fidelities ({SCREENING}: {', '.join(f'{v:g}' for v in lin_loads)} kPa; "
            f"{REFERENCE}: {', '.join(f'{v:g}' for v in hyp_loads)} kPa)."
        )
    if load is None:
        load = common[-1]
    hit = [p for p in common if abs(p - load) <= 1e-6 * max(1.0, abs(load))]
    if not hit:
        raise SpecError(
            f"no ok results at both fidelities at {load:g} kPa; "
            f"such loads are {', '.join(f'{v:g}' for v in common)} kPa."
        )
    load = hit[0]
    lin_at, hyp_at = lin[_near(lin["p_in_kPa"], load)], hyp[_near(hyp["p_in_kPa"], load)]
    keys = list(DESIGN_COLUMNS)
    for name, frame in ((SCREENING, lin_at), (REFERENCE, hyp_at)):
        if frame.duplicated(keys).any():
            sizes = ", ".join(f"{v:g}" for v in sorted(frame["mesh_size"].unique()))
            raise SpecError(
                f"some designs have several ok {name} results at {load:g} kPa (mesh sizes {sizes} mm); "
                f"the agreement needs one per design and fidelity: keep one {name} mesh per results file."
            )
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
    rest = df[(df["status"] != "ok") & (df["substrate"] == sub) & _near(df["p_in_kPa"], load)]
    failed = {f: int((rest["fidelity"] == f).sum()) for f in (SCREENING, REFERENCE)}
    columns = ["rank_hyperelastic", "rank_linear", "design", *keys, "F_linear_N", "F_hyperelastic_N"]
    return Agreement(load, sub, n, len(screened), rho, tau, top, k, overlap, k_needed, failed, pairs[columns])
