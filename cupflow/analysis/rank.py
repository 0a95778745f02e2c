"""Ranking designs by F at one load, and matching designs across results."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from cupflow.analysis.groups import Group, Selection, choose, groups, mesh_labels, near_load
from cupflow.errors import SpecError
from cupflow.model.design import DESIGN_COLUMNS, PRESETS, Design
from cupflow.model.fidelity import DESCRIPTIONS
from cupflow.store.schema import pull_columns

#: The first columns of every ranking: the place, the design and its group.
_PLACE = ("rank", "design", *DESIGN_COLUMNS, "substrate", "fidelity", "mesh", "mesh_size")

#: Columns of a ranking, in order.
RANK_COLUMNS = (*_PLACE, "p_in_kPa", "F_N", "dP_kPa", "dV_mm3", "case_id")

#: Columns of a ranking of pulls, in order: by the force resisted, max_force_N.
PULL_RANK_COLUMNS = (
    *_PLACE,
    "scenario",
    "mu",
    "p_in_kPa",
    "max_force_N",
    "detached_at_mm",
    "pull_end",
    "F_N",
    "case_id",
)

#: What a pull's ranking is by, in a line (docs/model.md, "Contact, seal and pull-off").
PULL_FORCE = (
    "max_force_N: the largest force on the mount the cup resisted before it let go "
    "(pull_end max_displacement or pairing_limit: still attached where the walk stopped, a lower bound)."
)

#: What the sign of F means, in a line (docs/model.md, section 1).
F_SIGN = (
    "F > 0: the chamber grows, its air expands and suction holds the cup; "
    "F < 0: the chamber shrinks and the cup pushes itself off."
)


def one_of(df: pd.DataFrame, column: str, value: str | None, option: str) -> pd.DataFrame:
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


def selection(
    data: pd.DataFrame | Selection,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
    *,
    scenario: str | None = None,
    mu: float | None = None,
    press: float | None = None,
) -> Selection:
    """``data`` itself if it is a :class:`Selection`, else its group of that scenario (default:
    the attachment), substrate, fidelity and mesh (each left out: the most accurate present,
    :func:`cupflow.analysis.groups.choose`)."""
    if isinstance(data, Selection):
        given = {"substrate": substrate, "fidelity": fidelity, "mesh": mesh, "scenario": scenario}
        for name, value in given.items():
            if value is not None and value != getattr(data, name):
                raise SpecError(f"{name} {value!r} differs from the selection's, {getattr(data, name)!r}.")
        settings = None if data.pull is None else pull_columns(data.pull)
        for setting, wanted, unit, column in (("mu", mu, "", "mu"), ("press", press, " N", "press_N")):
            if wanted is None:
                continue
            if settings is None or abs(settings[column] - wanted) > 1e-9 * max(1.0, abs(wanted)):
                raise SpecError(f"{setting} {wanted:g}{unit} differs from the selection's pull settings, {settings!r}.")
        return data
    return choose(
        data, substrate=substrate, fidelity=fidelity, mesh=mesh, scenario=scenario or "attachment", mu=mu, press=press
    )


def header(sel: Selection, load_kPa: float | None = None, n_designs: int | None = None) -> str:
    """``1008 designs at 16 kPa: rigid substrate, linear fidelity, mesh 4 / 1.5 mm (...)``."""
    what = DESCRIPTIONS.get(sel.fidelity)
    count = f"{n_designs} designs" if n_designs is not None else "designs"
    at = f" at {load_kPa:g} kPa" if load_kPa is not None else ""
    return f"{count}{at}: {sel.describe()}" + (f" ({what})" if what else "")


def rank(
    data: pd.DataFrame | Selection,
    load: float | None = None,
    *,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
    top: int | None = 10,
) -> pd.DataFrame:
    """Designs ranked by F at one load, best first: one row per design, of one substrate,
    fidelity and mesh (:func:`selection`); pull cases by the force they resisted
    (``max_force_N``, :data:`PULL_RANK_COLUMNS`).  Ties are broken by ``case_id``."""
    if top is not None and top < 1:
        raise SpecError(f"--top {top}: give at least 1.")
    sel = selection(data, substrate, fidelity, mesh)
    at, _ = sel.at_load(load)
    at = at.sort_values([sel.force, "case_id"], ascending=[False, True], kind="mergesort")
    if top is not None:
        at = at.head(top)
    out = at.assign(mesh=mesh_labels(at)).reset_index(drop=True)
    out.insert(0, "rank", np.arange(1, len(out) + 1))
    return out[list(RANK_COLUMNS if sel.pull is None else PULL_RANK_COLUMNS)]


def unranked(sel: Selection, load: float) -> dict[str, int]:
    """The cases of ``sel`` at ``load`` that have no force to rank, by status (``not_attached``,
    ``failed``): what a ranking of pulls leaves out."""
    counts = sel.faults(load)["status"].value_counts()
    return {str(k): int(n) for k, n in sorted(counts.items())}


def rank_json(table: pd.DataFrame) -> list[dict[str, Any]]:
    """A ranking as JSON-ready rows (best first)."""
    rows = []
    for rec in table.to_dict(orient="records"):
        rows.append({k: (None if isinstance(v, float) and not np.isfinite(v) else plain(v)) for k, v in rec.items()})
    return rows


def plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if v is pd.NA:
        return None
    return v


def preset_name(row: pd.Series | dict[str, Any]) -> str | None:
    """The name of the preset whose parameters the row has, or None."""
    for name, d in PRESETS.items():
        if all(abs(float(row[k]) - v) <= 1e-9 * max(1.0, abs(v)) for k, v in d.params().items()):
            return name
    return None


def display_name(row: pd.Series | dict[str, Any]) -> str:
    """A design's label, with the preset it is when its label is not that preset's name."""
    label = str(row["design"])
    name = preset_name(row)
    return f"{name} ({label})" if name and name != label else label


def match_designs(df: pd.DataFrame, names: list[str]) -> dict[str, pd.DataFrame]:
    """Rows of each named design: by label, or by a preset's parameters."""
    out: dict[str, pd.DataFrame] = {}
    for name in names:
        rows = df[df["design"] == name]
        if rows.empty and name in PRESETS:
            rows = df[params_match(df, PRESETS[name])]
        if rows.empty:
            known = ", ".join(sorted(df["design"].unique())[:8])
            raise SpecError(
                f"design {name!r} is not in the results (by label or preset parameters); labels there include {known}."
            )
        out[name] = rows
    return out


def same_design(df: pd.DataFrame, row: pd.Series | dict[str, Any]) -> pd.DataFrame:
    """The rows of ``df`` with the parameters of ``row``."""
    mask = pd.Series(True, index=df.index)
    for k in DESIGN_COLUMNS:
        v = float(row[k])
        mask &= np.abs(df[k] - v) <= 1e-9 * max(1.0, abs(v))
    return df[mask]


def params_match(df: pd.DataFrame, design: Design) -> pd.Series:
    mask = pd.Series(True, index=df.index)
    for k, v in design.params().items():
        mask &= np.abs(df[k] - v) <= 1e-9 * max(1.0, abs(v))
    return mask


@dataclass(frozen=True)
class Pairing:
    """The designs with ok results on both substrates at one load, each substrate's cases of
    its own group (the same fidelity; each substrate's mesh, by default its most accurate)."""

    pairs: pd.DataFrame  # design, parameters, F_rigid_N, F_soft_N; best rigid F first
    load_kPa: float
    rigid: Selection
    soft: Selection
    others: tuple[Group, ...]

    @property
    def fidelity(self) -> str:
        return self.rigid.fidelity

    def describe(self) -> str:
        """``linear fidelity, mesh 1.19 / 0.595 / 0.297 mm`` (each substrate's when they differ)."""
        if self.rigid.mesh == self.soft.mesh:
            return f"{self.fidelity} fidelity, mesh {self.rigid.mesh}"
        return f"{self.fidelity} fidelity, rigid mesh {self.rigid.mesh}, soft mesh {self.soft.mesh}"

    @property
    def note(self) -> str | None:
        if not self.others:
            return None
        shown = [g.describe(substrate=True) for g in self.others[:3]]
        if len(self.others) > 3:
            shown.append(f"and {len(self.others) - 3} more")
        return f"also in the files: {'; '.join(shown)}; choose with --fidelity/--rigid-mesh/--soft-mesh"


def paired_substrates(
    df: pd.DataFrame,
    load: float | None = None,
    fidelity: str | None = None,
    *,
    rigid_mesh: str | None = None,
    soft_mesh: str | None = None,
) -> Pairing:
    """Designs with ok results on both substrates at one load (default: the largest paired).

    The fidelity is ``fidelity`` or the most accurate one with ok results on both substrates;
    each substrate's mesh is the one given or its most accurate at that fidelity (the
    hyperelastic production mesh is anisotropic on the rigid substrate, isotropic on the
    soft one, so the meshes of a pair may differ: :meth:`Pairing.describe` names both).
    """
    every = groups(df)
    ok = [g for g in every if g.n_ok]
    rigid_n = sum(g.n_ok for g in ok if g.substrate == "rigid")
    soft_n = sum(g.n_ok for g in ok if g.substrate == "soft")
    if not rigid_n or not soft_n:
        raise SpecError(
            "the results need ok cases on both the rigid and the soft substrate "
            f"(found {rigid_n} rigid, {soft_n} soft); run the soft study too."
        )
    both = sorted(
        {g.fidelity for g in ok if g.substrate == "rigid"} & {g.fidelity for g in ok if g.substrate == "soft"}
    )
    if fidelity is None:
        if not both:
            raise SpecError(
                "no fidelity has ok results on both substrates (rigid: "
                + ", ".join(sorted({g.fidelity for g in ok if g.substrate == "rigid"}))
                + "; soft: "
                + ", ".join(sorted({g.fidelity for g in ok if g.substrate == "soft"}))
                + ")."
            )
        fidelity = min((g for g in ok if g.fidelity in both), key=Group.accuracy).fidelity
    rigid = choose(df, substrate="rigid", fidelity=fidelity, mesh=rigid_mesh)
    soft = choose(df, substrate="soft", fidelity=fidelity, mesh=soft_mesh)
    keys = [*DESIGN_COLUMNS, "p_in_kPa"]
    paired = rigid.ok.merge(soft.ok, on=keys, suffixes=("_rigid", "_soft"))
    if paired.empty:
        raise SpecError(
            f"no design has ok results on both substrates at the same load ({fidelity} fidelity, "
            f"rigid mesh {rigid.mesh}, soft mesh {soft.mesh})."
        )
    loads = np.sort(paired["p_in_kPa"].unique())
    if load is None:
        load = float(loads[-1])
    paired = paired[near_load(paired["p_in_kPa"], load)]
    if paired.empty:
        raise SpecError(
            f"no paired results at {load:g} kPa; paired loads are {', '.join(f'{v:g}' for v in loads)} kPa."
        )
    out = paired[["design_rigid", *DESIGN_COLUMNS, "F_N_rigid", "F_N_soft"]].rename(
        columns={"design_rigid": "design", "F_N_rigid": "F_rigid_N", "F_N_soft": "F_soft_N"}
    )
    out = out.sort_values("F_rigid_N", ascending=False, kind="mergesort").reset_index(drop=True)
    others = tuple(g for g in every if g not in (rigid.group, soft.group))
    return Pairing(out, float(load), rigid, soft, others)


#: Columns of a ranking by the force at a margin below each design's p_crit.
MARGIN_COLUMNS = (
    "rank",
    "design",
    *DESIGN_COLUMNS,
    "substrate",
    "fidelity",
    "mesh",
    "p_crit_kPa",
    "p_crit_fraction",
    "load_kPa",
    "F_N",
    "limit_kPa",
)


def walk_points(walk: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """A stored envelope walk's ok rows as its curve from rest: loads and F, from (0, 0), ascending."""
    walk = walk.sort_values("p_in_kPa")
    return (
        np.concatenate([[0.0], walk["p_in_kPa"].to_numpy(float)]),
        np.concatenate([[0.0], walk["F_N"].to_numpy(float)]),
    )


def rank_at_margin(sel: Selection, margin: float, top: int | None = None) -> pd.DataFrame:
    """Designs of an envelope selection ranked by F at ``margin`` times their own p_crit.

    Each design's F there is interpolated linearly between its walk's converged loads
    (from F = 0 at rest).  Designs without a p_crit (the slope never reached the factor)
    are left out and counted in ``attrs["no_p_crit"]``.
    """
    if sel.scenario != "envelope":
        raise SpecError("a ranking at a margin below p_crit needs envelope cases (sweep --scenario envelope).")
    if not (isinstance(margin, int | float) and 0 < margin <= 1):
        raise SpecError(f"--margin {margin}: give the fraction of p_crit to rank at, above 0 and at most 1.")
    ok = sel.ok
    rows, missing = [], 0
    for _, walk in ok.groupby("design", sort=False):
        walk = walk.sort_values("p_in_kPa")
        crit = walk["p_crit_kPa"].dropna()
        if crit.empty:
            missing += 1
            continue
        p = float(margin * crit.iloc[0])
        loads, forces = walk_points(walk)
        first = walk.iloc[0]
        rows.append(
            {
                "design": first["design"],
                **{c: float(first[c]) for c in DESIGN_COLUMNS},
                "substrate": sel.substrate,
                "fidelity": sel.fidelity,
                "mesh": sel.mesh,
                "p_crit_kPa": float(crit.iloc[0]),
                "p_crit_fraction": float(margin),
                "load_kPa": p,
                "F_N": float(np.interp(p, loads, forces)),
                "limit_kPa": float(first["limit_kPa"]),
            }
        )
    table = pd.DataFrame(rows, columns=[c for c in MARGIN_COLUMNS if c != "rank"])
    table = table.sort_values(["F_N", "design"], ascending=[False, True], kind="mergesort").reset_index(drop=True)
    table.insert(0, "rank", np.arange(1, len(table) + 1))
    if top is not None:
        table = table.head(top)
    table.attrs["no_p_crit"] = missing
    return table
