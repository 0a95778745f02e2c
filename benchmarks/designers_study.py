"""How the designer's study's stages hold the hyperelastic top 10, measured on stored results.

    PYTHONPATH=. python benchmarks/designers_study.py --screening screen.h5 --reference ref.h5 \\
        --production prod.h5 [--study study.h5] [--load 16] [--top 10]

Four results files of the same designs (workflows/paper.toml), each read by cupflow's own reader:

* ``--screening``: every design at the screening fidelity (linear, 4 / 1.5 mm);
* ``--reference``: every design at the shortlist's fidelity (hyperelastic, uniform 2 mm), the
  reference ranking;
* ``--production``: the reference's best designs at the hyperelastic production setting;
* ``--study`` (optional): a run of the designer's study (``cupflow sweep workflows/paper.toml``),
  whose production top 10 is checked against the true one;
* ``--floors FILE [FILE ...]`` alone: only each file's production designs against their floors;
* ``--compare A B`` alone: only two runs' production stages side by side (see ``compare_table``);
* ``--replay FILE`` (optional): copy the three inputs' cases into FILE (a new file) and run the
  designer's study (``cupflow.study.stages.run_stages`` with its defaults) on it with a solver
  that refuses to solve: the stages then pick their designs from the stored cases, and the run
  fails if it needs a case the inputs do not hold.  Its top 10 is checked as ``--study``'s.

Printed: how deep in the screening's ranking the reference's best lie (the M a shortlist needs),
how the reference ranks against production (the K the last stage needs), the bound that no
design below the production-solved ones can enter the production top 10, and for each (M, K)
whether a study with them would return the true top 10.  Figures go to docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

from cupflow.model.design import DESIGN_COLUMNS
from cupflow.store.results import read_results


def ranked(path: Path, load: float, *, fidelity: str, edge_mesh: str | None = None, mesh_size: float | None = None):
    """ok cases of one fidelity (and edge mesh / bulk size) at ``load``, best F first, one row a design."""
    df = read_results(path)
    sel = df[(df["status"] == "ok") & (df["fidelity"] == fidelity) & np.isclose(df["p_in_kPa"], load)]
    if edge_mesh is not None:
        sel = sel[sel["edge_mesh"] == edge_mesh]
    if mesh_size is not None:
        sel = sel[np.isclose(sel["mesh_size"], mesh_size)]
    sel = sel.sort_values(["F_N", "design"], ascending=[False, True], kind="mergesort")
    sel = sel.drop_duplicates("design")
    return sel.reset_index(drop=True).assign(rank=lambda d: np.arange(1, len(d) + 1))


def depth(order: list[str], wanted: list[str]) -> int:
    """The smallest M for which ``order[:M]`` holds every design of ``wanted``."""
    pos = {d: i + 1 for i, d in enumerate(order)}
    return max(pos.get(d, len(order) + 1) for d in wanted)


def production_rows(path: Path, load: float) -> pd.DataFrame:
    """One row a production design of ``path`` (hyperelastic, anisotropic mesh, at ``load``), with
    the counts and times of its FreeFEM run from its extras, and whether the rim fallback solved it."""
    df = read_results(path)
    sel = df[(df["fidelity"] == "hyperelastic") & (df["edge_mesh"] == "aniso") & np.isclose(df["p_in_kPa"], load)]
    sel = sel.drop_duplicates("design")
    extras = [json.loads(e) if e else {} for e in sel["extras"]]
    out = sel[["design", "wall_s", "mesh_s"]].reset_index(drop=True)
    for key in ("factorisations", "factorise_s", "precon_solves", "precon_s"):
        out[key] = [float(e.get(key, np.nan)) for e in extras]
    out["fallback"] = ["rim_fallback" in e for e in extras]
    return out.set_index("design")


def floor_table(paths: list[Path], load: float) -> None:
    """Each production design's wall time in its sweep against its floor: its meshing plus one
    factorisation of its mesh (the factorisations' own time over their count, from the extras)."""
    rows = []
    for path in paths:
        for d, r in production_rows(path, load).iterrows():
            if not r["factorisations"] > 0 or np.isnan(r["factorise_s"]):
                continue
            one = r["factorise_s"] / r["factorisations"]
            rows.append((d, r["wall_s"], r["mesh_s"], one, r["mesh_s"] + one, r["fallback"]))
    if not rows:
        print("no production result with its factorisation time (factorise_s) to set against its floor")
        return
    ratio = np.array([w / f for _, w, _, _, f, _ in rows])
    plain = np.array([w / f for _, w, _, _, f, fb in rows if not fb])
    print(f"per-design cost against its floor (meshing + one factorisation), {len(rows)} production designs:")
    for d, w, m, f1, fl, fb in sorted(rows, key=lambda r: -r[1] / r[4]):
        print(
            f"  {d:28s} wall {w:7.1f} s  mesh {m:5.1f} s  one factorisation {f1:5.1f} s  floor {fl:6.1f} s"
            f"  ratio {w / fl:4.2f}{'  (rim fallback)' if fb else ''}"
        )
    print(
        f"  ratio median {np.median(ratio):.2f}, mean {ratio.mean():.2f}; without the rim fallback "
        f"({len(plain)} designs) median {np.median(plain) if len(plain) else float('nan'):.2f}; "
        f"sum of walls over sum of floors {sum(r[1] for r in rows) / sum(r[4] for r in rows):.2f}"
    )


def compare_table(a: Path, b: Path, load: float) -> None:
    """The production designs of two runs side by side, in two groups: those whose number of
    factorisations is the same in both runs, and those where it differs.  For each group the sums
    of the walls, the meshing, the factorisations' and the preconditioner solves' time, and the
    mean time a preconditioner solve took: what tells a change of method from the machine's hour."""
    ra, rb = production_rows(a, load), production_rows(b, load)
    both = ra.merge(rb, left_index=True, right_index=True, suffixes=("_a", "_b"))
    if both.empty:
        print(f"no production design at {load:g} kPa in both {a.name} and {b.name}")
        return
    print(f"production designs at {load:g} kPa in both runs: {len(both)} (a = {a}, b = {b})")
    for d, r in both.iterrows():
        print(
            f"  {d:28s} wall {r['wall_s_a']:7.1f} / {r['wall_s_b']:7.1f} s  factorisations "
            f"{r['factorisations_a']:.0f} / {r['factorisations_b']:.0f}  preconditioner solves "
            f"{r['precon_solves_a']:.0f} / {r['precon_solves_b']:.0f}"
        )
    same = both["factorisations_a"] == both["factorisations_b"]
    for name, grp in (("the same factorisations", both[same]), ("other factorisations", both[~same])):
        if grp.empty:
            continue
        per_a = grp["precon_s_a"].sum() / grp["precon_solves_a"].sum()
        per_b = grp["precon_s_b"].sum() / grp["precon_solves_b"].sum()
        print(
            f"  {name} ({len(grp)} designs), a / b: wall {grp['wall_s_a'].sum():.0f} / "
            f"{grp['wall_s_b'].sum():.0f} s, meshing {grp['mesh_s_a'].sum():.0f} / "
            f"{grp['mesh_s_b'].sum():.0f} s, factorisations {grp['factorise_s_a'].sum():.0f} / "
            f"{grp['factorise_s_b'].sum():.0f} s, preconditioner solves {grp['precon_solves_a'].sum():.0f} / "
            f"{grp['precon_solves_b'].sum():.0f} in {grp['precon_s_a'].sum():.0f} / {grp['precon_s_b'].sum():.0f} s "
            f"({per_a:.2f} / {per_b:.2f} s a solve)"
        )


def refuse(design, loads, **kwargs):
    """The replay's solver: every case the designer's study needs must be stored already."""
    raise RuntimeError(f"the replay needed a case that is not stored: {design.label()} at {loads} kPa")


def replay(path: Path, sources: list[Path]) -> tuple[Path, set[str]]:
    """The designer's study of workflows/paper.toml on the stored cases of ``sources``."""
    from cupflow import load_study
    from cupflow.store.results import write_records
    from cupflow.study.stages import DEFAULT_REFINE_TOP, DEFAULT_SHORTLIST, run_stages

    if path.exists():
        raise SystemExit(f"{path} exists: give a new file to replay the study in.")
    for src in sources:
        write_records(path, read_results(src).to_dict(orient="records"))
    study = load_study(Path(__file__).resolve().parents[1] / "workflows" / "paper.toml")
    summary = run_stages(
        study,
        path,
        refine_top=DEFAULT_REFINE_TOP,
        shortlist=DEFAULT_SHORTLIST,
        workers=1,
        progress=False,
        processes=False,
        solver=refuse,
    )
    stages = [summary.screening, summary.shortlist.summary if summary.shortlist else None, summary.refined]
    print(
        f"replay in {path.name}: M {DEFAULT_SHORTLIST}, K {DEFAULT_REFINE_TOP}; cases solved per stage "
        + ", ".join(str(st.done + st.failed) for st in stages if st is not None)
        + " (0: every stage found its cases stored)"
    )
    return path, {d.label() for d in summary.refinement.designs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--screening", type=Path)
    ap.add_argument("--reference", type=Path)
    ap.add_argument("--production", type=Path, nargs="+")
    ap.add_argument("--study", type=Path, default=None)
    ap.add_argument("--replay", type=Path, default=None, help="a new file to replay the designer's study in")
    ap.add_argument("--load", type=float, default=16.0)
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument(
        "--floors", type=Path, nargs="+", default=None, help="only these files' production designs against their floors"
    )
    ap.add_argument(
        "--compare", type=Path, nargs=2, metavar=("A", "B"), help="only two runs' production stages side by side"
    )
    args = ap.parse_args(argv)
    top = args.top
    if args.floors or args.compare:
        if args.floors:
            floor_table(args.floors, args.load)
        if args.compare:
            compare_table(*args.compare, args.load)
        return 0
    if args.screening is None or args.reference is None or not args.production:
        ap.error("--screening, --reference and --production are needed (or --floors / --compare alone)")

    lin = ranked(args.screening, args.load, fidelity="linear")
    ref = ranked(args.reference, args.load, fidelity="hyperelastic", edge_mesh="iso", mesh_size=2.0)
    prod = pd.concat([ranked(p, args.load, fidelity="hyperelastic", edge_mesh="aniso") for p in args.production])
    prod = prod.sort_values(["F_N", "design"], ascending=[False, True]).drop_duplicates("design").reset_index(drop=True)
    lin_order, ref_order = list(lin["design"]), list(ref["design"])
    print(f"at {args.load:g} kPa: {len(lin)} screened, {len(ref)} in the reference, {len(prod)} at production")

    both = lin.merge(ref, on=["design", *DESIGN_COLUMNS], suffixes=("_lin", "_ref"))
    rho = spearmanr(both["F_N_lin"], both["F_N_ref"]).statistic
    print(f"screening against the reference over {len(both)} designs: Spearman rho {rho:.3f}")
    for n in (top, 2 * top, 24):
        m = depth(lin_order, ref_order[:n])
        print(f"  the reference's best {n} lie within the screening's top {m}")
    gain = both.assign(gain=both["F_N_ref"] / both["F_N_lin"])
    by_w = gain[gain["F_N_lin"] > 0].groupby("W")["gain"].median()
    print("  median F gain (reference / screening) by W: " + ", ".join(f"W {w:g}: {g:.2f}" for w, g in by_w.items()))

    pr = prod.merge(ref, on=["design", *DESIGN_COLUMNS], suffixes=("_prod", "_ref"))
    ratio = pr["F_N_prod"] / pr["F_N_ref"]
    rho2 = spearmanr(pr["F_N_prod"], pr["F_N_ref"]).statistic if len(pr) > 2 else float("nan")
    print(
        f"reference against production over {len(pr)} designs: Spearman rho {rho2:.3f}, "
        f"F_prod / F_ref {ratio.min():.4f} to {ratio.max():.4f} (median {ratio.median():.4f})"
    )
    true_top = list(prod["design"][:top])
    k = depth(ref_order, true_top)
    print(
        f"  production top {top}: "
        + ", ".join(f"{d} {f:.4f} N" for d, f in zip(prod["design"][:top], prod["F_N"][:top], strict=True))
    )
    print(f"  their reference ranks: {[ref_order.index(d) + 1 for d in true_top]}; K needed = {k}")
    # a design the production run did not solve ranks below every solved one in the reference
    # (the production file holds the reference's best); its production F is at most the
    # reference's F times the largest ratio seen
    solved = set(prod["design"])
    unsolved = ref[~ref["design"].isin(solved)]
    if len(unsolved) and len(prod) >= top:
        bound = float(unsolved["F_N"].iloc[0] * ratio.max())
        tenth = float(prod["F_N"].iloc[top - 1])
        holds = bound < tenth
        first = unsolved.iloc[0]
        print(
            f"  the best unsolved design ({first['design']}, reference rank {int(first['rank'])}, "
            f"F_ref {unsolved['F_N'].iloc[0]:.4f} N) can reach at most {bound:.4f} N at production "
            f"(largest ratio seen): {'below' if holds else 'NOT below'} the {top}th, {tenth:.4f} N"
        )
    print(f"which (M, K) would return the production top {top}:")
    prod_f = dict(zip(prod["design"], prod["F_N"], strict=True))
    for m in (50, 75, 100, 125, 150, 200):
        shortlisted = [d for d in ref_order if d in set(lin_order[:m])]
        row = []
        for kk in (10, 12, 15, 20):
            chosen = shortlisted[:kk]
            if any(d not in prod_f for d in chosen):
                row.append(f"K {kk}: ?")
                continue
            got = sorted(chosen, key=lambda d: -prod_f[d])[:top]
            row.append(f"K {kk}: {'yes' if set(got) == set(true_top) else f'{len(set(got) & set(true_top))}/{top}'}")
        print(f"  M {m}: " + ", ".join(row))
    floor_table(args.production, args.load)
    chosen = None
    if args.replay is not None:
        args.study, chosen = replay(args.replay, [args.screening, args.reference, *args.production])
    if args.study is not None:
        st = ranked(args.study, args.load, fidelity="hyperelastic", edge_mesh="aniso")
        if chosen is not None:  # the designs the study's last stage chose, not every stored one
            st = st[st["design"].isin(chosen)]
        got = list(st["design"][:top])
        print(
            f"the study in {args.study.name}: {len(st)} designs at production; its top {top} "
            f"{'is' if got == true_top else 'is NOT'} the true top {top} in order "
            f"({len(set(got) & set(true_top))}/{top} in common)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
