"""Time candidate screening fidelities and compare their ranking with a finer reference.

    python benchmarks/screening.py [--sample 16] [--seed 0] [--spec workflows/paper.toml]
        [--candidates "u2:h=2;h3c2n:h=3,hc=2,netgen=0"] [--reference "h=2,hc=1,he=0.5"]
        [--reference-cache out/screening_ref.json] [--repeat 1] [--per-design] [--json]

Draws ``--sample`` designs of the study with :func:`cupflow.study.stratified_sample`
(``--seed``), solves each at the reference fidelity (default: the graded mesh
2 / 1 / 0.5 mm) and at every candidate, through :func:`cupflow.solve.solve` at
the study's loads: what one sweep job pays in a worker, meshing, FreeFEM
start-up, assembly, factorisation and parsing included.  The candidates run one
after the other for each design (in a rotating order), so a change in the
machine's load hits them alike; one process at a time, no pool.

A candidate is ``name:key=value,...`` with the keys ``h`` (mesh_size), ``hc``
(channel_size), ``he`` (edge_size), ``netgen`` (0/1), ``quad`` (default/exact),
``solver`` (mumps/umfpack64), ``element`` (p2p1/p2), ``mesher`` (gmsh/layers); a key left out takes the
Fidelity's default for a mesh size given alone (uniform mesh, Netgen on,
FreeFEM's quadrature, MUMPS, P2/P1).

Printed per candidate: the mean wall time per design (s) and its split (gmsh,
FreeFEM, the rest: rendering, copying, parsing), the mean CPU time (this
process and its FreeFEM children: less sensitive to other jobs on the
machine), the projected wall time of the whole study on ``--workers``
workers, the mean unknowns, and against the reference at ``--load``: Spearman's
rho and Kendall's tau of F, the max and median |relative error| of F, the
median signed error (bias), the largest |F - F_ref| over the largest |F_ref|,
and the scatter that a bias cannot explain (rms of F - k F_ref over max |F_ref|,
k the least-squares ratio).  A design whose F_ref is near zero makes the max
relative error large without mattering to the ranking; the per-design table
(``--per-design``) shows it.

``--reference-cache FILE`` keeps the reference results (JSON) and reuses them
when the designs, loads and reference fidelity match.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import kendalltau, spearmanr

from cupflow.model.design import Design, load_study
from cupflow.model.fidelity import Fidelity
from cupflow.solve import solve
from cupflow.study.jobs import THREAD_ENV
from cupflow.study.plan import stratified_sample

DEFAULT_CANDIDATES = ";".join(
    [
        "u2:h=2",  # uniform 2 mm, as `cupflow solve --mesh-size 2` (Netgen on, FreeFEM's quadrature)
        "u2n:h=2,netgen=0",
        "u2nq:h=2,netgen=0,quad=exact",
        "u2nq-umf:h=2,netgen=0,quad=exact,solver=umfpack64",
        "u3nq:h=3,netgen=0,quad=exact",
        "h3c2nq:h=3,hc=2,netgen=0,quad=exact",
        "h3c1.5nq:h=3,hc=1.5,netgen=0,quad=exact",
        "h4c2nq:h=4,hc=2,netgen=0,quad=exact",
        "h4c1.5nq:h=4,hc=1.5,netgen=0,quad=exact",  # cupflow.model.fidelity.SCREENING
        "h4c1.5Nq:h=4,hc=1.5,quad=exact",
    ]
)
DEFAULT_REFERENCE = "h=2,hc=1,he=0.5"

_KEYS = {"h": "mesh_size", "hc": "channel_size", "he": "edge_size", "netgen": "netgen", "quad": "quadrature"}


def parse_fidelity(text: str) -> Fidelity:
    """``h=3,hc=2,netgen=0,quad=exact`` -> a linear Fidelity (sizes left out: uniform, no edge refinement)."""
    kw: dict[str, Any] = {"name": "linear", "channel_size": None, "edge_size": None}
    for item in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"candidate item {item!r} is not key=value")
        key = key.strip()
        value = value.strip()
        if key in ("h", "hc", "he"):
            kw[_KEYS[key]] = float(value)
        elif key == "netgen":
            kw["netgen"] = value.lower() not in ("0", "false", "no", "off")
        elif key == "quad":
            kw["quadrature"] = value
        elif key in ("solver", "element", "mesher"):
            kw[key] = value
        else:
            raise SystemExit(f"unknown candidate key {key!r} (h, hc, he, netgen, quad, solver, element, mesher)")
    if "mesh_size" not in kw:
        raise SystemExit(f"candidate {text!r} needs h=")
    return Fidelity(**kw)


def parse_candidates(text: str) -> list[tuple[str, Fidelity]]:
    out = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, sep, spec = part.partition(":")
        if not sep:
            name, spec = part, part
        out.append((name.strip(), parse_fidelity(spec)))
    return out


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_one(design: Design, loads: list[float], fid: Fidelity, load: float) -> dict[str, Any]:
    """One sweep job's solve, timed: wall, its split, CPU (this process + children)."""
    with tempfile.TemporaryDirectory(prefix="cupflow-screening-") as tmp:
        c0, p0, t0 = _child_cpu(), time.process_time(), time.perf_counter()
        rep = solve(design, loads, fidelity=fid, workdir=tmp)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - p0 + _child_cpu() - c0
    (res,) = [r for r in rep.results if r.p_in_kPa == load]
    if not res.ok:
        raise SystemExit(f"{design.label()} failed at {fid}: {res.reason}")
    t = rep.timings
    mesh_s, ff_s = float(t.get("mesh_s", 0.0)), float(t.get("freefem_s", 0.0))
    return {
        "wall": wall,
        "mesh": mesh_s,
        "freefem": ff_s,
        "other": wall - mesh_s - ff_s,
        "cpu": cpu,
        "assembly": float(t.get("assembly_s", 0.0)),
        "factor": float(t.get("factor_s", 0.0)),
        "unknowns": int(rep.mesh.get("unknowns", 0)),
        "F": res.F_N,
        "a": res.extras.get("a_mm3_per_kPa"),
        "b": res.extras.get("b_mm3_per_kPa"),
    }


def agreement(F: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    rel = (F - ref) / np.abs(ref)
    k = float(F @ ref / (ref @ ref))
    scale = float(np.max(np.abs(ref)))
    return {
        "rho": float(spearmanr(F, ref).statistic),
        "tau": float(kendalltau(F, ref).statistic),
        "rel_max": float(np.max(np.abs(rel))),
        "rel_median": float(np.median(np.abs(rel))),
        "bias": float(np.median(rel)),
        "dF_max": float(np.max(np.abs(F - ref)) / scale),
        "scatter": float(np.sqrt(np.mean((F - k * ref) ** 2)) / scale),
    }


def _reference(
    designs: list[Design], loads: list[float], fid: Fidelity, load: float, cache: Path | None
) -> list[dict[str, Any]]:
    key = {"designs": [d.params() for d in designs], "loads": loads, "load": load, "fidelity": fid.params()}
    if cache is not None and cache.is_file():
        stored = json.loads(cache.read_text())
        if stored.get("key") == key:
            print(f"# reference from {cache}", flush=True)
            return list(stored["rows"])
    rows = []
    for i, d in enumerate(designs):
        r = run_one(d, loads, fid, load)
        rows.append(r)
        print(f"# reference {i + 1}/{len(designs)} {d.label()}: F = {r['F']:.5f} N, {r['wall']:.1f} s", flush=True)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps({"key": key, "rows": rows}, indent=1))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="workflows/paper.toml", help="study TOML (default: the paper study)")
    ap.add_argument("--sample", type=int, default=16, help="designs drawn by stratified_sample")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--load", type=float, default=16.0, help="kPa at which F is compared")
    ap.add_argument("--candidates", default=DEFAULT_CANDIDATES, help="name:key=value,...;name:...")
    ap.add_argument("--reference", default=DEFAULT_REFERENCE, help="the reference fidelity, key=value,...")
    ap.add_argument("--reference-cache", type=Path, default=None, help="JSON file for the reference results")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per design and candidate")
    ap.add_argument("--workers", type=int, default=2, help="for the projected time of the whole study")
    ap.add_argument("--per-design", action="store_true", help="also print F per design")
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    args = ap.parse_args(argv)
    os.environ.update(THREAD_ENV)  # as in a sweep worker

    study = load_study(args.spec)
    all_designs = list(study.designs)
    designs = stratified_sample(all_designs, args.sample, seed=args.seed)
    loads = [float(p) for p in study.loads]
    if args.load not in loads:
        loads.append(args.load)
    cands = parse_candidates(args.candidates)
    ref_fid = parse_fidelity(args.reference)
    load0 = os.getloadavg()[0]
    started = time.strftime("%Y-%m-%d %H:%M")
    if not args.json:
        print(
            f"# {started}: {len(designs)} of {len(all_designs)} designs of {args.spec} (seed {args.seed}), "
            f"loads {', '.join(f'{p:g}' for p in loads)} kPa, F compared at {args.load:g} kPa; "
            f"reference {ref_fid.params()}",
            flush=True,
        )
    ref = _reference(designs, loads, ref_fid, args.load, args.reference_cache)

    runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in cands}
    for i, d in enumerate(designs):
        order = cands[i % len(cands) :] + cands[: i % len(cands)]
        for name, fid in order:
            for _ in range(max(1, args.repeat)):
                r = run_one(d, loads, fid, args.load)
                r["design"] = d.label()
                runs[name].append(r)
        if not args.json:
            print(f"# {i + 1}/{len(designs)} {d.label()} done, load average {os.getloadavg()[0]:.2f}", flush=True)
    load1 = os.getloadavg()[0]

    Fref = np.array([r["F"] for r in ref])
    table = []
    for name, fid in cands:
        rs = runs[name]
        per_design = [rs[k * max(1, args.repeat)] for k in range(len(designs))]
        F = np.array([r["F"] for r in per_design])
        row = {
            "candidate": name,
            "fidelity": fid.params(),
            **{k: float(np.mean([r[k] for r in rs])) for k in ("wall", "mesh", "freefem", "other", "cpu")},
            **{k: float(np.mean([r[k] for r in rs])) for k in ("assembly", "factor")},
            "unknowns": float(np.mean([r["unknowns"] for r in per_design])),
            "study_min": float(np.mean([r["wall"] for r in rs])) * len(all_designs) / args.workers / 60,
            **agreement(F, Fref),
            "F": F.tolist(),
        }
        table.append(row)
    ref_row = {
        "wall": float(np.mean([r["wall"] for r in ref])),
        "unknowns": float(np.mean([r["unknowns"] for r in ref])),
        "F": Fref.tolist(),
    }

    if args.json:
        out = {
            "started": started,
            "designs": [d.label() for d in designs],
            "reference": {"fidelity": ref_fid.params(), **ref_row},
            "load_average": [load0, load1],
            "candidates": table,
        }
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0

    print(f"# load average (1 min) {load0:.2f} at the start, {load1:.2f} at the end; 2 cores")
    print(
        f"# reference: mean {ref_row['unknowns']:,.0f} unknowns, {ref_row['wall']:.1f} s per design; "
        f"F_ref at {args.load:g} kPa from {Fref.min():.4f} to {Fref.max():.4f} N"
    )
    head = (
        f"{'candidate':12s} {'unknowns':>8s} {'wall s':>6s} {'gmsh':>5s} {'FreeFEM':>7s} {'(asm':>5s} {'fact)':>5s} "
        f"{'rest':>5s} {'cpu s':>6s} {'study':>6s} {'rho':>6s} {'tau':>6s} {'max|e|':>7s} {'med|e|':>7s} "
        f"{'bias':>7s} {'max dF':>7s} {'scatter':>7s}"
    )
    print(head)
    print("-" * len(head))
    for r in table:
        print(
            f"{r['candidate']:12s} {r['unknowns']:8,.0f} {r['wall']:6.2f} {r['mesh']:5.2f} {r['freefem']:7.2f} "
            f"{r['assembly']:5.2f} {r['factor']:5.2f} {r['other']:5.2f} {r['cpu']:6.2f} {r['study_min']:5.1f}m "
            f"{r['rho']:6.3f} {r['tau']:6.3f} {_pct(r['rel_max']):>7s} {_pct(r['rel_median']):>7s} "
            f"{_pct(r['bias'], sign=True):>7s} {_pct(r['dF_max']):>7s} {_pct(r['scatter']):>7s}"
        )
    print(
        "# wall s = gmsh + FreeFEM + rest, mean per design (asm, fact: FreeFEM's own CPU clock); study = 1008-design "
        f"wall time on {args.workers} workers at that mean; e = F/F_ref - 1; max dF = max|F - F_ref| / max|F_ref|; "
        "scatter = rms(F - k F_ref) / max|F_ref|"
    )
    for name, fid in cands:
        print(f"#   {name}: {fid.params()}")
    if args.per_design:
        print()
        names = [r["candidate"] for r in table]
        print(f"{'design':28s} {'F_ref N':>8s} " + " ".join(f"{n:>12s}" for n in names))
        for k, d in enumerate(designs):
            cells = " ".join(f"{r['F'][k]:7.4f} {_pct(r['F'][k] / Fref[k] - 1, sign=True):>4s}" for r in table)
            print(f"{d.label():28s} {Fref[k]:8.4f} {cells}")
    return 0


def _pct(v: float, sign: bool = False) -> str:
    if not math.isfinite(v):
        return "-"
    return f"{100 * v:+.0f}%" if sign else f"{100 * v:.1f}%"


if __name__ == "__main__":
    sys.exit(main())
