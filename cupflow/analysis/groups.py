"""One substrate, one fidelity, one mesh: the group of cases an analysis works on.

A results file can hold the same designs on several substrates, at several fidelities and
on several meshes (a two-stage study, a convergence study, files of two sweeps read
together).  Their F are not comparable, so rankings, trends, figures and exports take one
*group* at a time: :func:`choose` picks it, by default the most accurate one present
(docs/results.md, "One group at a time"), and says what it left out.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import pandas as pd

from cupflow.errors import SpecError
from cupflow.model.design import DESIGN_COLUMNS
from cupflow.model.fidelity import SETTINGS, mesh_label
from cupflow.model.ids import PULLS, PullSettings, force_column, pressed_words

#: Fidelities, most accurate first.
FIDELITY_ORDER = ("hyperelastic", "linear")

#: Substrates in the order a default picks them: the paper's rigid substrate first.
SUBSTRATE_ORDER = ("rigid", "soft")

#: The columns that tell one mesh from another (with the fidelity and the substrate).
MESH_COLUMNS = ("mesh_size", "channel_size", "edge_size", "edge_mesh", "rim_size", "element", "mesher")

_TOL = 1e-9

_Loads = TypeVar("_Loads", pd.Series, np.ndarray)


def load_tolerance(load: float) -> float:
    """How far (kPa) a stored load may be from ``load`` and still be it: 1e-6 kPa, relative above 1 kPa."""
    return 1e-6 * max(1.0, abs(load))


def near_load(values: _Loads, load: float) -> _Loads:
    """Which of ``values`` (loads in kPa) are ``load``, within :func:`load_tolerance`."""
    return np.abs(values - load) <= load_tolerance(load)


def _finite(v: object) -> bool:
    return isinstance(v, (int, float, np.floating)) and math.isfinite(float(v))


def row_mesh_label(
    mesh_size: float,
    channel_size: float,
    edge_size: float,
    edge_mesh: str,
    rim_size: float,
    element: str,
    mesher: str = "gmsh",
) -> str:
    """The mesh of one row as headers and ``--mesh`` name it: ``2 / 1 / 0.065 mm (aniso)``, with
    the rim size when it differs from the edge size and the element when it is not ``p2p1``."""
    channel = channel_size if _finite(channel_size) else None
    edge = edge_size if _finite(edge_size) else None
    text = mesh_label(float(mesh_size), channel, edge, edge_mesh or "iso", mesher or "gmsh")
    if _finite(rim_size) and not (edge is not None and abs(float(rim_size) - edge) <= _TOL):
        text += f", rim {float(rim_size):g} mm"
    if element and element != "p2p1":
        text += f", {element}"
    return text


def mesh_labels(df: pd.DataFrame) -> pd.Series:
    """The mesh label of every row of a results table (:func:`row_mesh_label`)."""
    if df.empty:
        return pd.Series([], index=df.index, dtype=object)
    cols = df[list(MESH_COLUMNS)]
    keys = [tuple(r) for r in cols.itertuples(index=False, name=None)]
    cache: dict[tuple, str] = {}
    out = []
    for k in keys:
        norm = tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in k)
        if norm not in cache:
            cache[norm] = row_mesh_label(*k)
        out.append(cache[norm])
    return pd.Series(out, index=df.index, dtype=object)


@dataclass(frozen=True)
class Group:
    """The cases of one substrate, fidelity and mesh in a results table."""

    substrate: str
    fidelity: str
    mesh: str  # its label (row_mesh_label)
    sizes: tuple[float, float, float]  # mesh, channel (mesh when absent), edge (inf when absent) in mm
    edge_mesh: str
    production: bool  # the fidelity's production mesh (SETTINGS), or its isotropic one
    n_cases: int
    n_ok: int

    def accuracy(self) -> tuple:
        """Sort key, most accurate first: the fidelity (hyperelastic over linear), then the
        production mesh, then the finest size, the channel size, the bulk size."""
        fid = FIDELITY_ORDER.index(self.fidelity) if self.fidelity in FIDELITY_ORDER else len(FIDELITY_ORDER)
        mesh, channel, edge = self.sizes
        return (fid, not self.production, min(mesh, channel, edge), channel, mesh, self.mesh)

    def describe(self, substrate: bool = False) -> str:
        where = f", {self.substrate} substrate" if substrate else ""
        ok = "" if self.n_ok else ", none ok"
        return f"{self.fidelity} on {self.mesh}{where} ({self.n_cases} cases{ok})"


def _production(
    fidelity: str, mesh: float, channel: float, edge: float, edge_mesh: str, rim: float, element: str
) -> bool:
    settings = SETTINGS.get(fidelity)
    if settings is None or _finite(rim) or (element and element != "p2p1"):
        return False
    for sizes, kind in ((settings.production, settings.production_edge_mesh), (settings.production_iso, "iso")):
        want = (sizes.mesh_size, sizes.channel_size, sizes.edge_size)
        if (edge_mesh or "iso") == kind and all(
            abs(a - b) <= 1e-6 for a, b in zip((mesh, channel, edge), want, strict=True)
        ):
            return True
    return False


def groups(df: pd.DataFrame) -> list[Group]:
    """Every group of ``df``, most accurate first within each substrate (rigid first)."""
    if df.empty:
        return []
    labels = mesh_labels(df)
    keys = pd.DataFrame(
        {
            "substrate": df["substrate"].astype(str),
            "fidelity": df["fidelity"].astype(str),
            "mesh": labels,
            "ok": (df["status"] == "ok").to_numpy(),
        },
        index=df.index,
    )
    out = []
    for (sub, fid, label), rows in keys.groupby(["substrate", "fidelity", "mesh"], sort=False):
        first = df.loc[rows.index[0]]
        mesh = float(first["mesh_size"])
        channel = float(first["channel_size"]) if _finite(first["channel_size"]) else mesh
        edge = float(first["edge_size"]) if _finite(first["edge_size"]) else math.inf
        edge_mesh = str(first["edge_mesh"] or "iso")
        prod = _production(fid, mesh, channel, edge, edge_mesh, first["rim_size"], str(first["element"]))
        out.append(Group(sub, fid, label, (mesh, channel, edge), edge_mesh, prod, len(rows), int(rows["ok"].sum())))
    return sorted(out, key=lambda g: (_substrate_rank(g.substrate), g.substrate, g.accuracy()))


def _substrate_rank(s: str) -> int:
    return SUBSTRATE_ORDER.index(s) if s in SUBSTRATE_ORDER else len(SUBSTRATE_ORDER)


@dataclass(frozen=True)
class Selection:
    """The cases of one group and what else the table held.

    ``cases`` holds every row of the group (ok or failed, superseded records too when
    the table has them); :attr:`ok` the ok ones, one per design and load.
    """

    cases: pd.DataFrame
    group: Group
    others: tuple[Group, ...] = field(default_factory=tuple)
    scenario: str = "attachment"
    other_scenarios: dict[str, int] = field(default_factory=dict)  # cases of the scenarios left out
    pull: PullSettings | None = None  # a pull scenario's settings (one_pull_setting)
    other_pulls: tuple[str, ...] = ()  # notes on the pull settings left out

    @property
    def force(self) -> str:
        """The column the designs are ranked by: the force a pull resisted, else F."""
        return force_column(self.scenario)

    @property
    def substrate(self) -> str:
        return self.group.substrate

    @property
    def fidelity(self) -> str:
        return self.group.fidelity

    @property
    def mesh(self) -> str:
        return self.group.mesh

    @property
    def ok(self) -> pd.DataFrame:
        """The ok cases, one per design and load (the last record written, should a design
        have two, e.g. by two solvers of the same numbers)."""
        ok = self.cases[self.cases["status"] == "ok"]
        return ok.drop_duplicates([*DESIGN_COLUMNS, "p_in_kPa"], keep="last")

    def describe(self, pull: bool = True) -> str:
        """``rigid substrate, linear fidelity, mesh 4 / 1.5 mm``: what a header or title names,
        and (``pull``) a pull's :attr:`pulled`."""
        text = f"{self.substrate} substrate, {self.fidelity} fidelity, mesh {self.mesh}"
        return f"{text}, {self.pulled}" if pull and self.pulled else text

    @property
    def pulled(self) -> str:
        """``normal pull at mu 0.5 (to 5 mm, first step 0.1 mm)``: a pull's direction and settings
        ("" for the other scenarios)."""
        if self.pull is None:
            return ""
        return (
            f"{PULLS[self.scenario]} pull at mu {self.pull.mu:g}{pressed_words(self.pull.press_N)} "
            f"(to {self.pull.max_mm:g} mm, first step {self.pull.step_mm:g} mm)"
        )

    @property
    def note(self) -> str | None:
        """One line naming the groups and scenarios left out, or None when there were none."""
        notes = [left_out_note(self.others, self.group), *self.other_pulls]
        notes += [
            f"also in the file: {n} {name} case(s), left out"
            + (f"; {_how_to_rank(name)}" if _how_to_rank(name) else "")
            for name, n in self.other_scenarios.items()
        ]
        text = "; ".join(n for n in notes if n)
        return text or None

    def at_load(self, load: float | None = None) -> tuple[pd.DataFrame, float]:
        """The ok cases at one load (default: the largest stored), and that load."""
        ok = self.ok
        if ok.empty:
            raise SpecError(f"the results hold no ok cases for {self.describe()}.")
        loads = np.sort(ok["p_in_kPa"].unique())
        if load is None:
            load = float(loads[-1])
        hit = loads[near_load(loads, load)]
        if hit.size == 0:
            raise SpecError(
                f"no ok results at {load:g} kPa ({self.describe()}); stored loads are "
                f"{', '.join(f'{v:g}' for v in loads)} kPa."
            )
        return ok[np.abs(ok["p_in_kPa"] - hit[0]) <= load_tolerance(load)], float(hit[0])

    def faults(self, load: float) -> pd.DataFrame:
        """The cases at ``load`` that are not ok (failed, not attached), every record of them."""
        return self.cases[(self.cases["status"] != "ok") & near_load(self.cases["p_in_kPa"], load)]


def _how_to_rank(scenario: str) -> str:
    """The command that ranks a scenario's cases ("" for the attachment's)."""
    if scenario == "envelope":
        return "`cupflow rank FILE --margin F` ranks the envelopes"
    if scenario in PULLS:
        return f"`cupflow rank FILE --scenario {scenario}` ranks the pulls, `cupflow plot pulls` draws them"
    return ""


def left_out_note(others: tuple[Group, ...] | list[Group], chosen: Group, limit: int = 3) -> str | None:
    """``also in the file: linear on 4 / 1.5 mm (3024 cases); choose with --fidelity/--mesh``."""
    if not others:
        return None
    shown = [g.describe(substrate=g.substrate != chosen.substrate) for g in others[:limit]]
    if len(others) > limit:
        shown.append(f"and {len(others) - limit} more")
    options = []
    if any(g.substrate != chosen.substrate for g in others):
        options.append("--substrate")
    if any(g.fidelity != chosen.fidelity for g in others):
        options.append("--fidelity")
    if any(g.mesh != chosen.mesh for g in others):
        options.append("--mesh")
    return f"also in the file: {'; '.join(shown)}; choose with {'/'.join(options)}"


def _sizes_of(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in re.findall(r"\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+", text))


def match_mesh(candidates: list[Group], mesh: str) -> Group:
    """The group of ``candidates`` whose mesh is ``mesh``: its label as printed
    (``4 / 1.5 mm``, spaces optional) or its sizes ``MESH[:CHANNEL[:EDGE]]`` in mm, with
    ``aniso`` or ``iso`` to tell two refinements of the same sizes apart."""

    def squeeze(s: str) -> str:
        return re.sub(r"\s+", "", s).lower()

    exact = [g for g in candidates if squeeze(g.mesh) == squeeze(mesh)]
    if len(exact) == 1:
        return exact[0]
    want = _sizes_of(mesh.split(",")[0])
    kind = "aniso" if "aniso" in mesh.lower() else ("iso" if re.search(r"\biso\b", mesh.lower()) else None)
    hits = []
    for g in candidates:
        have = _sizes_of(g.mesh.split(",")[0])
        if len(have) == len(want) and all(abs(a - b) <= 1e-6 * max(1.0, b) for a, b in zip(have, want, strict=True)):
            if kind is None or g.edge_mesh == kind:
                hits.append(g)
    names = "; ".join(g.mesh for g in candidates)
    if not hits:
        raise SpecError(f"no ok results on the mesh {mesh!r}; the meshes there are: {names}.")
    if len(hits) > 1:
        raise SpecError(f"--mesh {mesh!r} names several meshes ({'; '.join(g.mesh for g in hits)}); give the label.")
    return hits[0]


def choose(
    df: pd.DataFrame,
    *,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
    ok_only: bool = True,
    scenario: str = "attachment",
    mu: float | None = None,
    press: float | None = None,
) -> Selection:
    """The cases of one scenario, substrate, fidelity and mesh of ``df``.

    Only the cases of ``scenario`` take part (the attachment solves by default; an
    envelope's points are never ranked as attachment forces).  A pull scenario's cases
    are those of one setting (:func:`one_pull_setting`: the friction ``mu`` and the press
    ``press`` in N, each needed when the file holds several).

    Each left out (None) is the most accurate present among the groups with ok cases
    (all groups with ``ok_only=False`` when none has one): the rigid substrate over the
    soft one, the hyperelastic fidelity over the linear one, and for the mesh the
    fidelity's production mesh, else the finest (:meth:`Group.accuracy`).
    ``mesh`` is a label as :func:`row_mesh_label` prints it, or sizes in mm.
    """
    counts = df["scenario"].value_counts().to_dict() if "scenario" in df and len(df) else {}
    if counts and scenario not in counts:
        hints = [_how_to_rank(str(k)) for k in counts if _how_to_rank(str(k))]
        raise SpecError(
            f"the results hold no {scenario} cases; they hold {', '.join(f'{n} {k}' for k, n in counts.items())}"
            + (f" ({'; '.join(hints)})" if hints else "")
            + "."
        )
    if counts:
        df = df[df["scenario"] == scenario]
    elsewhere = {str(k): int(n) for k, n in counts.items() if k != scenario}
    pull: PullSettings | None = None
    other_pulls: tuple[str, ...] = ()
    if scenario in PULLS:
        df, pull, other_pulls = one_pull_setting(df, scenario, mu, press)
    else:
        for name, value, what in (("--mu", mu, "the friction"), ("--press", press, "the press")):
            if value is not None:
                raise SpecError(
                    f"{name} {value:g} picks {what} of pull cases: give it with --scenario {' or '.join(PULLS)} "
                    f"(the scenario is {scenario})."
                )
    every = groups(df)
    candidates = [g for g in every if g.n_ok] or ([] if ok_only else every)
    if not candidates:
        raise SpecError("the results hold no successful (ok) cases to analyse.")
    what = "ok results" if any(g.n_ok for g in candidates) else "results"
    if substrate is not None:
        present = sorted({g.substrate for g in candidates})
        candidates = [g for g in candidates if g.substrate == substrate]
        if not candidates:
            raise SpecError(f"no {what} on the {substrate} substrate; the file holds {', '.join(present)}.")
    sub = candidates[0].substrate  # sorted: rigid first
    candidates = [g for g in candidates if g.substrate == sub]
    if fidelity is not None:
        present = sorted({g.fidelity for g in candidates})
        candidates = [g for g in candidates if g.fidelity == fidelity]
        if not candidates:
            raise SpecError(
                f"no {what} with fidelity {fidelity!r} on the {sub} substrate; the file holds {', '.join(present)}."
            )
    fid = min(candidates, key=Group.accuracy).fidelity
    candidates = [g for g in candidates if g.fidelity == fid]
    chosen = match_mesh(candidates, mesh) if mesh is not None else min(candidates, key=Group.accuracy)
    labels = mesh_labels(df)
    mask = (df["substrate"] == chosen.substrate) & (df["fidelity"] == chosen.fidelity) & (labels == chosen.mesh)
    others = tuple(g for g in every if g != chosen)
    return Selection(df[mask], chosen, others, scenario, elsewhere, pull, other_pulls)


def one_pull_setting(
    df: pd.DataFrame, scenario: str, mu: float | None = None, press: float | None = None
) -> tuple[pd.DataFrame, PullSettings | None, tuple[str, ...]]:
    """The pull cases of ``df`` pulled with one setting, the setting, and notes on the others.

    The friction is ``mu``, or the only one present, and the press ``press`` (N), or the only
    one present (several, and none given, are refused: no friction or press is more accurate
    than another; a file older than presses holds unpressed pulls).  Of that friction's and
    press's walks, the one with ok cases, the finest first step and then the longest travel is
    taken.
    """
    if df.empty or df["mu"].isna().all():
        return df, None, ()
    hit = _pick(
        df["mu"],
        mu,
        lambda v: f"{v:g}",
        lambda listed: f"the {scenario} cases were pulled at mu {listed}; choose one with --mu.",
        lambda m, listed: f"no {scenario} cases at mu {m:g}; they were pulled at mu {listed}.",
    )
    notes = []
    others = df[df["mu"] != hit]
    if len(others):
        notes.append(f"also in the file: {len(others)} {scenario} case(s) at another mu, left out; choose with --mu")
    rows = df[df["mu"] == hit]
    # a file older than presses holds unpressed pulls
    col = rows["press_N"].fillna(0.0) if "press_N" in rows else pd.Series(0.0, index=rows.index)
    pressed = _pick(
        col,
        press,
        lambda v: f"{v:g} N",
        lambda listed: f"the {scenario} cases at mu {hit:g} were pressed on with {listed}; choose one with --press.",
        lambda p, listed: (
            f"no {scenario} cases at mu {hit:g} pressed on with {p:g} N; they were pressed with {listed}."
        ),
    )
    keep = col == pressed
    if (~keep).any():
        notes.append(
            f"also in the file: {int((~keep).sum())} {scenario} case(s) at mu {hit:g} with another press, left out; "
            "choose with --press"
        )
    rows = rows[keep]
    walks = (
        rows.assign(ok=rows["status"] == "ok")
        .groupby(["pull_step_mm", "max_pull_mm"], dropna=False)["ok"]
        .agg(["size", "sum"])
        .reset_index()
    )
    walks = walks.assign(has_ok=walks["sum"] > 0).sort_values(
        ["has_ok", "pull_step_mm", "max_pull_mm"], ascending=[False, True, False], kind="mergesort"
    )
    step, travel = walks["pull_step_mm"].iloc[0], walks["max_pull_mm"].iloc[0]
    for _, w in walks.iloc[1:].iterrows():
        notes.append(
            f"also in the file: {int(w['size'])} {scenario} case(s) at mu {hit:g} pulled to "
            f"{w['max_pull_mm']:g} mm in first steps of {w['pull_step_mm']:g} mm, left out (the finest step, "
            "then the longest travel, is taken)"
        )
    chosen = rows[(rows["pull_step_mm"] == step) & (rows["max_pull_mm"] == travel)]
    return chosen, PullSettings(float(hit), float(travel), float(step), pressed), tuple(notes)


def _pick(
    col: pd.Series,
    wanted: float | None,
    name: Callable[[float], str],
    several: Callable[[str], str],
    missing: Callable[[float, str], str],
) -> float:
    """The value of ``col`` a pull setting takes: ``wanted`` (to 1e-9 relative), or the only one
    present.  Several present and none wanted, or the wanted one absent, are refused with
    ``several(listed)`` and ``missing(wanted, listed)``, ``listed`` the present values by ``name``."""
    present = sorted(float(v) for v in col.dropna().unique())
    listed = ", ".join(name(v) for v in present)
    if wanted is None:
        if len(present) > 1:
            raise SpecError(several(listed))
        wanted = present[0]
    hits = [v for v in present if abs(v - wanted) <= 1e-9 * max(1.0, abs(wanted))]
    if not hits:
        raise SpecError(missing(wanted, listed))
    return hits[0]


def pull_scenario(df: pd.DataFrame) -> str:
    """The one pull scenario of ``df`` (a file of pulls in one direction); refused when it holds
    none or both."""
    present = [s for s in PULLS if "scenario" in df and (df["scenario"] == s).any()]
    if len(present) != 1:
        held = ", ".join(f"{n} {k}" for k, n in df["scenario"].value_counts().items()) if len(df) else "no cases"
        raise SpecError(
            f"the results hold {'both pull directions' if present else 'no pull cases'} ({held}); "
            + ("choose one with --scenario." if present else "sweep them with --scenario pull-normal or pull-shear.")
        )
    return present[0]
