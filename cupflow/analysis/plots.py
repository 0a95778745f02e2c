"""Figures of a results table.  Each function takes ``ax=None`` and returns the axes.

Figures are made without pyplot (``matplotlib.figure.Figure`` on the Agg
canvas), so nothing here opens a window or needs a display; the library never
calls ``plt.show()``.  :func:`save` writes PNG, SVG or PDF by the suffix.

Every figure is of one substrate, one fidelity and one mesh (a :class:`Selection`,
by default the most accurate group of the table) and says which in its title.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import Colormap, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from cupflow.analysis.groups import Selection, pull_scenario
from cupflow.analysis.rank import (
    Pairing,
    display_name,
    match_designs,
    paired_substrates,
    rank,
    same_design,
    selection,
)
from cupflow.errors import SpecError
from cupflow.model.ids import PULL_HELD, PULLS

FORMATS = (".png", ".svg", ".pdf")

#: Axes of the parallel-coordinates plot, left to right.
PARALLEL_AXES = ("R", "W", "H1", "H2", "H3", "H4", "F_N")

#: Axis names with units.
AXIS_LABELS = {
    "R": "R",
    "W": "W (mm)",
    "H1": "H1 (mm)",
    "H2": "H2 (mm)",
    "H3": "H3 (mm)",
    "H4": "H4 (mm)",
    "F_N": "F (N)",
}

#: What each axis is, under its name.
AXIS_MEANINGS = {
    "R": "aspect ratio",
    "W": "channel width",
    "H1": "top wall",
    "H2": "channel height",
    "H3": "bottom wall",
    "H4": "chamber height",
    "F_N": "force",
}

#: How many of the best designs the parallel plot highlights by default.
PARALLEL_TOP = 5

#: The colours of the highlighted designs after the best (black): warm, away from viridis.
TOP_COLOURS = ("#d62728", "#ff7f0e", "#c51b7d", "#8c564b", "#e7298a", "#a6761d", "#7f0000", "#f781bf", "#b15928")


def colormap() -> Colormap:
    """Viridis without its lightest eighth: perceptually uniform, and its light end (a
    yellow-green) still stands out on white."""
    base = matplotlib.colormaps["viridis"]
    return ListedColormap(base(np.linspace(0.0, 0.88, 256)), name="cupflow_viridis")


def new_axes(figsize: tuple[float, float] = (7.0, 4.5)) -> Axes:
    """A fresh axes on its own Agg figure."""
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def check_format(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise SpecError(f"cannot tell the figure format of {str(path)!r}; end the name with {', '.join(FORMATS)}.")
    return path


def save(ax: Axes, path: str | Path, dpi: int = 150) -> Path:
    """Write the axes' figure to ``path`` (format from the suffix: PNG, SVG or PDF)."""
    path = check_format(path)
    fig = ax.get_figure()
    try:
        fig.savefig(path, dpi=dpi, format=path.suffix.lower()[1:])  # type: ignore[union-attr]
    except OSError as err:
        raise SpecError(f"cannot write {path}: {err.strerror or err}") from err
    return path


def _fidelity_words(sel: Selection | Pairing) -> str:
    return " (F: a small-strain screening estimate)" if sel.fidelity == "linear" else ""


# Parallel coordinates -----------------------------------------------------------------------


def parse_bands(text: str | Sequence[float] | None) -> list[float] | None:
    """``0.133,0.496`` -> [0.133, 0.496]: F band edges in N, increasing."""
    if text is None:
        return None
    try:
        edges = [float(v) for v in text.split(",")] if isinstance(text, str) else [float(v) for v in text]
    except ValueError:
        raise SpecError(f"--bands {text!r}: give F band edges in N, comma-separated, like 0.133,0.496.") from None
    if not edges or not all(np.isfinite(edges)) or any(b <= a for a, b in itertools.pairwise(edges)):
        raise SpecError(f"--bands {text!r}: give finite F band edges in N, increasing, like 0.133,0.496.")
    return edges


def _band_labels(edges: list[float], counts: list[int]) -> list[str]:
    labels = [f"F < {edges[0]:g} N"]
    labels += [f"{a:g} ≤ F < {b:g} N" for a, b in itertools.pairwise(edges)]
    labels.append(f"F ≥ {edges[-1]:g} N")
    return [f"{lab} ({n} design{'s' if n != 1 else ''})" for lab, n in zip(labels, counts, strict=True)]


def parallel(
    data: pd.DataFrame | Selection,
    ax: Axes | None = None,
    *,
    load: float | None = None,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
    bands: str | Sequence[float] | None = None,
    top: int = PARALLEL_TOP,
) -> Axes:
    """Parallel coordinates (the paper's Fig. 5): one line per design through R, W, H1..H4 and F
    at one load, a tick at each level of each parameter.

    Lines are coloured by F (a colour bar), or by the F bands ``bands`` (edges in N, a
    legend); drawn worst first so the best lie on top; the ``top`` best are highlighted and
    named, the best in black, drawn last.  A dashed mark shows F = 0 on the F axis.
    Returns the host axes; each vertical axis is a twin axes labelled ``parallel <name>``.
    """
    if isinstance(top, bool) or not isinstance(top, int) or top < 0:
        raise SpecError(f"--top {top}: give 0 or more designs to highlight.")
    edges = parse_bands(bands)
    sel = selection(data, substrate, fidelity, mesh)
    _not_pulls(sel, "parallel")
    at, load_v = sel.at_load(load)
    at = at.sort_values(["F_N", "case_id"], ascending=[True, False], kind="mergesort")  # worst first, best last
    n = len(at)
    if ax is None:
        ax = new_axes((7.4, 5.0))
    fig = ax.get_figure()
    values = at[list(PARALLEL_AXES)].to_numpy(dtype=float)
    F = values[:, -1]

    # each axis: its limits, ticks at the levels (nice ticks for F, whose range holds 0)
    limits, ticks = [], []
    for j, name in enumerate(PARALLEL_AXES):
        col = values[:, j]
        if name == "F_N":
            lo, hi = min(float(col.min()), 0.0), max(float(col.max()), 0.0)
            pad = 0.04 * (hi - lo or 1.0)
            lo, hi = lo - pad, hi + pad
            locs = MaxNLocator(nbins=7).tick_values(lo, hi)
            tick = [float(t) for t in locs if lo <= t <= hi]
        else:
            tick = sorted(float(v) for v in np.unique(col))
            span = tick[-1] - tick[0]
            pad = 0.06 * span if span > 0 else 0.5
            lo, hi = tick[0] - pad, tick[-1] + pad
        limits.append((lo, hi))
        ticks.append(tick)
    lo_v = np.array([a for a, _ in limits])
    hi_v = np.array([b for _, b in limits])
    norm = (values - lo_v) / (hi_v - lo_v)
    x = np.arange(len(PARALLEL_AXES), dtype=float)

    cmap = colormap()
    if edges is None:
        cnorm = Normalize(vmin=float(F.min()), vmax=float(F.max()) if F.max() > F.min() else float(F.min()) + 1.0)
        colours = cmap(cnorm(F))
        band_of = None
    else:
        band_of = np.searchsorted(np.asarray(edges), F, side="right")  # 0 .. len(edges)
        palette = cmap(np.linspace(0.0, 1.0, len(edges) + 1))
        colours = palette[band_of]

    k = min(top, n)
    rest = n - k  # at is worst first: the last k rows are the top k, the very last the best
    alpha = float(np.clip(10.0 / np.sqrt(max(n, 1)), 0.18, 0.85))
    lw = 0.7 if n > 200 else 1.1
    if rest > 0:
        segments = [np.column_stack((x, row)) for row in norm[:rest]]
        lines = LineCollection(segments, colors=colours[:rest], linewidths=lw, alpha=alpha)
        lines.set_zorder(2)
        lines.set_label("_designs")
        ax.add_collection(lines)

    outline = [patheffects.Stroke(linewidth=4.4, foreground="white"), patheffects.Normal()]

    labels = [display_name(r) for r in at.to_dict(orient="records")]
    highlighted = []
    for place, i in enumerate(range(n - 1, n - 1 - k, -1), start=1):  # best first, for the legend
        if place == 1:
            continue
        (line,) = ax.plot(
            x,
            norm[i],
            color=TOP_COLOURS[(place - 2) % len(TOP_COLOURS)],
            lw=2.0,
            zorder=4 + (k - place) * 0.01,
            path_effects=outline,
            label=f"{place}. {labels[i]}: F = {F[i]:.3g} N",
        )
        highlighted.append(line)
    if n:
        best = n - 1
        (best_line,) = ax.plot(
            x,
            norm[best],
            color="black",
            lw=2.6,
            zorder=6,
            path_effects=outline,
            label=f"1. {labels[best]}: F = {F[best]:.3g} N (best)",
        )
        highlighted.insert(0, best_line)

    # F = 0 on the F axis
    jF = len(PARALLEL_AXES) - 1
    y0 = (0.0 - lo_v[jF]) / (hi_v[jF] - lo_v[jF])
    ax.plot([x[jF] - 0.3, x[jF] + 0.04], [y0, y0], color="0.1", lw=1.3, ls=(0, (3, 1.5)), zorder=3.5, label="_zero")
    ax.annotate(
        "F = 0",
        (x[jF] - 0.3, y0),
        xytext=(-2, 0),
        textcoords="offset points",
        ha="right",
        va="center",
        fontsize=7.5,
        zorder=7,
        bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.8, "alpha": 0.85},
    )

    # the host: no y axis of its own; the parameter names below the axes
    ax.set_xlim(x[0] - 0.1, x[-1] + 0.1)
    ax.set_ylim(0.0, 1.0)
    ax.set_yticks([])
    for side in ("left", "right", "top", "bottom"):
        ax.spines[side].set_visible(False)
    ax.set_xticks(x, [f"{AXIS_LABELS[p]}\n{AXIS_MEANINGS[p]}" for p in PARALLEL_AXES], fontsize=8)
    ax.tick_params(axis="x", length=0, pad=6)
    for j, name in enumerate(PARALLEL_AXES):
        twin = ax.twinx()
        twin.set_label(f"parallel {name}")
        twin.set_ylim(*limits[j])
        for side in ("left", "top", "bottom"):
            twin.spines[side].set_visible(False)
        twin.spines["right"].set_position(("data", float(x[j])))
        twin.spines["right"].set_color("0.3")
        twin.set_yticks(ticks[j], [f"{t:g}" for t in ticks[j]])
        twin.tick_params(axis="y", labelsize=7.5, length=3, pad=1.5, colors="0.15")
        for text in twin.get_yticklabels():
            text.set_bbox({"facecolor": "white", "edgecolor": "none", "pad": 0.6, "alpha": 0.85})
        twin.set_zorder(ax.get_zorder() + 0.1 + 0.01 * j)  # the axes and their labels above the lines
        twin.patch.set_visible(False)

    what = "F bands" if edges is not None else "F"
    ax.set_title(
        f"Attachment force F of {n} designs at p_in = {load_v:g} kPa, coloured by {what}\n"
        f"{sel.describe()}{_fidelity_words(sel)}",
        fontsize=10,
    )
    banded = edges is not None and band_of is not None
    if edges is not None and band_of is not None:
        counts = [int(np.count_nonzero(band_of == b)) for b in range(len(edges) + 1)]
        band_handles = [
            Line2D([], [], color=palette[b], lw=2.5, label=lab)
            for b, lab in enumerate(_band_labels(edges, counts))
            if counts[b]
        ][::-1]
        bands_legend = ax.legend(
            handles=band_handles,
            loc="upper center",
            bbox_to_anchor=(0.22, -0.13),
            fontsize=7.5,
            frameon=False,
            title="F bands",
            title_fontsize=8,
        )
        ax.add_artist(bands_legend)
    else:
        sm = ScalarMappable(norm=cnorm, cmap=cmap)
        bar = fig.colorbar(sm, ax=ax, pad=0.025, fraction=0.03, aspect=30)  # type: ignore[union-attr]
        bar.set_label("F (N)", fontsize=9)
        bar.ax.tick_params(labelsize=7.5)
    if highlighted:
        ax.legend(
            handles=highlighted,
            loc="upper center",
            bbox_to_anchor=(0.68, -0.13) if banded else (0.5, -0.13),
            ncol=1 if banded or len(highlighted) <= 3 else 2,
            fontsize=7.5,
            frameon=False,
            title=f"the best {k} of {n}",
            title_fontsize=8,
        )
    return ax


def parallel_axes(ax: Axes) -> dict[str, Axes]:
    """The vertical axes of a :func:`parallel` plot, by parameter."""
    fig = ax.get_figure()
    return {a.get_label().split(" ", 1)[1]: a for a in fig.axes if a.get_label().startswith("parallel ")}  # type: ignore[union-attr]


# F against load ------------------------------------------------------------------------------

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")


def loads(
    data: pd.DataFrame | Selection,
    designs: list[str] | None = None,
    ax: Axes | None = None,
    *,
    top: int | None = None,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
) -> Axes:
    """F against input pressure, one line per named design (label or preset), or the ``top`` best
    at the largest load; one substrate, fidelity and mesh.  The legend names every design,
    best (at the largest load) first."""
    sel = selection(data, substrate, fidelity, mesh)
    _not_pulls(sel, "loads")
    ax = ax or new_axes((7.0, 4.6))
    _load_lines(ax, sel, _series(sel, designs, top))
    ax.axhline(0.0, color="0.35", lw=0.9, zorder=2)
    ax.annotate(
        "F > 0: suction holds",
        (1.0, 0.0),
        xycoords=("axes fraction", "data"),
        xytext=(-4, 3),
        textcoords="offset points",
        ha="right",
        va="bottom",
        fontsize=7.5,
        color="0.3",
    )
    ax.annotate(
        "F < 0: pushes itself off",
        (1.0, 0.0),
        xycoords=("axes fraction", "data"),
        xytext=(-4, -3),
        textcoords="offset points",
        ha="right",
        va="top",
        fontsize=7.5,
        color="0.3",
    )
    ax.set_xlabel("input (channel) pressure p_in (kPa)")
    ax.set_ylabel("attachment force F (N)")
    ax.set_title(f"Attachment force F against input pressure\n{sel.describe()}{_fidelity_words(sel)}", fontsize=10)
    ax.legend(fontsize=8, loc="best", title="design (best first)", title_fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def _not_pulls(sel: Selection, kind: str) -> None:
    if sel.pull is not None:
        raise SpecError(
            f"plot {kind} draws attachment forces F; these are {sel.scenario} cases: `cupflow plot pulls` draws "
            "the force they resisted."
        )


def _series(sel: Selection, designs: list[str] | None, top: int | None) -> dict[str, pd.DataFrame]:
    """The ok rows of each named design (label or preset), or of the ``top`` best at the
    largest load (:func:`rank`), by legend label."""
    if not designs:
        if not top:
            raise SpecError("name the designs (like design1,design2) or ask for the best ones (--top 3).")
        table = rank(sel, top=top)
        return {f"{int(r['rank'])}. {display_name(r)}": same_design(sel.ok, r) for r in table.to_dict(orient="records")}
    ok = sel.ok
    if ok.empty:
        raise SpecError(f"the results hold no ok cases for {sel.describe()}.")
    series = {}
    for name, rows in match_designs(ok, designs).items():
        first = rows.iloc[0].to_dict()
        shown = display_name(first)
        series[shown if name == str(first["design"]) or name in shown else f"{name} ({shown})"] = rows
    return series


def _load_lines(ax: Axes, sel: Selection, series: dict[str, pd.DataFrame]) -> list[tuple[str, Any]]:
    """One line per design of ``series``: the selection's force against the load, best at the
    largest load first; the stored loads as ticks when there are few.  Returns each line's
    label and colour, in that order."""
    force = sel.force
    top_load = float(sel.ok["p_in_kPa"].max())

    def at_top(rows: pd.DataFrame) -> float:
        hit = rows[np.abs(rows["p_in_kPa"] - top_load) <= 1e-6 * top_load][force]
        return float(hit.iloc[0]) if len(hit) else -np.inf

    order = sorted(series, key=lambda s: -at_top(series[s]))
    tab10 = matplotlib.colormaps["tab10"]
    drawn = []
    for i, name in enumerate(order):
        grp = series[name].sort_values("p_in_kPa")
        colour = tab10(i % 10)
        ax.plot(
            grp["p_in_kPa"],
            grp[force],
            marker=_MARKERS[i % len(_MARKERS)],
            color=colour,
            lw=1.6,
            ms=5,
            label=name,
            zorder=3,
        )
        drawn.append((name, colour))
    stored = np.sort(sel.ok["p_in_kPa"].unique())
    if len(stored) <= 12:
        ax.set_xticks(stored, [f"{v:g}" for v in stored])
    return drawn


def pulls(
    data: pd.DataFrame | Selection,
    designs: list[str] | None = None,
    ax: Axes | None = None,
    *,
    top: int | None = None,
    scenario: str | None = None,
    mu: float | None = None,
    press: float | None = None,
    substrate: str | None = None,
    fidelity: str | None = None,
    mesh: str | None = None,
) -> Axes:
    """The largest force each design resisted in its pull against the actuation load, one line
    per named design (label or preset), or the ``top`` best at the largest load; one pull
    scenario and setting (``scenario``: default the table's one pull direction).  A load where
    the cup was still attached at the largest displacement (a lower bound) has an open marker."""
    if isinstance(data, pd.DataFrame):
        scenario = scenario or pull_scenario(data)
    sel = selection(data, substrate, fidelity, mesh, scenario=scenario, mu=mu, press=press)
    if sel.pull is None:
        raise SpecError(
            f"plot pulls draws pull cases (sweep --scenario pull-normal or pull-shear); these are {sel.scenario} cases."
        )
    ax = ax or new_axes((7.0, 4.6))
    series = _series(sel, designs, top)
    held = 0
    for name, colour in _load_lines(ax, sel, series):
        rows = series[name][series[name]["pull_end"].isin(PULL_HELD)]
        ax.plot(rows["p_in_kPa"], rows["max_force_N"], "o", mfc="white", mec=colour, ms=7, zorder=4, label="_held")
        held += len(rows)
    ax.axhline(0.0, color="0.35", lw=0.9, zorder=2)
    ax.set_xlabel("actuation load p_in (kPa)")
    ax.set_ylabel(f"largest {PULLS[sel.scenario]} force resisted (N)")
    ax.set_title(
        f"Pull-off: the force resisted against the actuation load\n{sel.describe(pull=False)}\n{sel.pulled}",
        fontsize=9,
    )
    handles, _ = ax.get_legend_handles_labels()
    if held:
        label = "still attached where the walk stopped (a lower bound)"
        handles.append(Line2D([], [], color="0.4", ls="none", marker="o", mfc="white", ms=7, label=label))
    ax.legend(handles=handles, fontsize=8, loc="best", title="design (best first)", title_fontsize=8)
    ax.grid(alpha=0.3)
    return ax


# Envelopes ----------------------------------------------------------------------------------


def envelopes(sel: Selection, ax: Axes | None = None, *, top: int = 5, margin: float = 0.8) -> Axes:
    """The stored walks of the ``top`` designs by F at ``margin`` times their own p_crit
    (:func:`cupflow.analysis.rank.rank_at_margin`), each with its p_crit (diamond), its force at
    the margin (circle) and the end of its walk (a cross at the limit point)."""
    from cupflow.analysis.rank import rank_at_margin, walk_points

    table = rank_at_margin(sel, margin, top=top)
    if table.empty:
        raise SpecError(f"no envelope with a p_crit to draw ({sel.describe()}).")
    ax = ax or new_axes((7.0, 4.6))
    tab10 = matplotlib.colormaps["tab10"]
    ok = sel.ok
    for i, r in enumerate(table.to_dict(orient="records")):
        loads_, forces = walk_points(ok[ok["design"] == r["design"]])
        colour = tab10(i % 10)
        label = f"{int(r['rank'])}. {display_name(r)}: p_crit {r['p_crit_kPa']:.3g} kPa"
        ax.plot(loads_, forces, color=colour, lw=1.6, label=label, zorder=3)
        ax.plot([r["p_crit_kPa"]], [np.interp(r["p_crit_kPa"], loads_, forces)], "D", color=colour, ms=6, zorder=4)
        ax.plot([r["load_kPa"]], [r["F_N"]], "o", mfc="white", mec=colour, ms=6, zorder=4)
        if math.isfinite(r["limit_kPa"]):
            ax.plot([loads_[-1]], [forces[-1]], "X", color=colour, ms=8, zorder=4)
    ax.axhline(0.0, color="0.35", lw=0.9, zorder=2)
    ax.set_xlim(left=0)
    ax.set_xlabel("actuation load p_in (kPa)")
    ax.set_ylabel("attachment force F (N)")
    ax.set_title(
        f"Ballooning envelopes: the best {len(table)} by F at {margin:g} x p_crit\n"
        f"{sel.describe()}{_fidelity_words(sel)}",
        fontsize=9,
    )
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Line2D([], [], color="0.4", ls="none", marker="D", ms=6, label="p_crit"),
        Line2D([], [], color="0.4", ls="none", marker="o", mfc="white", ms=6, label=f"F at {margin:g} x p_crit"),
        Line2D([], [], color="0.4", ls="none", marker="X", ms=8, label="limit point (the walk's end)"),
    ]
    ax.legend(handles=handles, fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    return ax


# Rigid against soft --------------------------------------------------------------------------

#: Up to this many paired designs, each gets its own marker and legend entry.
NAMED_PAIRS = 12


def substrates(
    data: pd.DataFrame | Pairing,
    ax: Axes | None = None,
    *,
    load: float | None = None,
    fidelity: str | None = None,
    rigid_mesh: str | None = None,
    soft_mesh: str | None = None,
) -> Axes:
    """F on the soft against F on the rigid substrate, one point per design stored on both
    (:func:`cupflow.analysis.rank.paired_substrates`).  Up to :data:`NAMED_PAIRS` designs each
    have a marker and a legend entry; beyond that the best five are named on the plot."""
    if isinstance(data, Pairing):
        pairing = data
    else:
        pairing = paired_substrates(data, load, fidelity, rigid_mesh=rigid_mesh, soft_mesh=soft_mesh)
    pairs = pairing.pairs
    ax = ax or new_axes((6.4, 5.6))
    lo = float(min(pairs["F_rigid_N"].min(), pairs["F_soft_N"].min(), 0.0))
    hi = float(max(pairs["F_rigid_N"].max(), pairs["F_soft_N"].max(), 0.0))
    pad = 0.06 * (hi - lo or 1.0)
    ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.5", lw=0.9, ls="--", label="soft = rigid", zorder=1)
    ax.axhline(0.0, color="0.75", lw=0.7, zorder=0)
    ax.axvline(0.0, color="0.75", lw=0.7, zorder=0)
    names = [display_name(r) for r in pairs.to_dict(orient="records")]
    if len(pairs) <= NAMED_PAIRS:
        tab10 = matplotlib.colormaps["tab10"]
        for i, (name, r) in enumerate(zip(names, pairs.itertuples(index=False), strict=True)):
            ax.scatter(
                [r.F_rigid_N],
                [r.F_soft_N],
                s=42,
                marker=_MARKERS[i % len(_MARKERS)],
                color=tab10(i % 10),
                edgecolors="0.15",
                linewidths=0.5,
                zorder=3,
                label=f"{i + 1}. {name}",
            )
        ax.legend(fontsize=7.5, loc="upper left", title="design (best rigid F first)", title_fontsize=8)
    else:
        ax.scatter(pairs["F_rigid_N"], pairs["F_soft_N"], s=14, color="#3b528b", alpha=0.7, zorder=3)
        for i in range(min(5, len(pairs))):
            ax.annotate(
                f"{i + 1}. {names[i]}",
                (pairs["F_rigid_N"].iloc[i], pairs["F_soft_N"].iloc[i]),
                xytext=(4, -9),
                textcoords="offset points",
                fontsize=7,
            )
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xlim(lo - pad, hi + pad)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("F on the rigid substrate (N)")
    ax.set_ylabel("F on the soft substrate (N)")
    ax.set_title(
        f"{len(pairs)} designs on both substrates at p_in = {pairing.load_kPa:g} kPa\n{pairing.describe()}",
        fontsize=9.5,
    )
    ax.grid(alpha=0.3)
    return ax


def plot_file(kind: str, data: Any, out: str | Path, *, dpi: int = 150, **options: Any) -> Path:
    """Draw one of the named figures of ``data`` (a results table, or a :class:`Selection` /
    :class:`Pairing`) and save it to ``out`` (PNG, SVG or PDF by the suffix; ``dpi``: a
    PNG's resolution)."""
    funcs: dict[str, Callable[..., Axes]] = {
        "parallel": parallel,
        "loads": loads,
        "substrates": substrates,
        "envelopes": envelopes,
        "pulls": pulls,
    }
    try:
        func = funcs[kind]
    except KeyError:
        raise SpecError(f"plot {kind!r} is unknown; pick one of {', '.join(funcs)}.") from None
    check_format(out)
    ax = func(data, **options)
    return save(ax, out, dpi=dpi)
