"""A sweep's summary: ``summary.png`` (each tabulated quantity against each numeric axis) and ``report.html``.

Panels: one per tabulated quantity (numeric or boolean; ``passed``, the fraction of runs that completed with every
``expect:`` check passed, last) and numeric axis (a vector axis gives one per component, ``key[i]``); the spec's
``plot.y`` and ``plot.x`` choose the quantities and the axes. On a grid axis each line is the median over the
other axes, repetitions and random draws, the band the 25-75 % range and the whiskers min-max; on a random axis
the points themselves and the median and 25-75 % of ten bins. Lines are split by the non-numeric axes (e.g.
``estimator.kind``). Statistics of a metric leave out the runs that failed (their metrics cover a partial run);
``passed`` counts them as not passed. Theory curves (``plot.curves``) are drawn over a ``controller.epsilon`` axis
(:func:`theory_curve`). A random vector axis adds a panel of its first two components, each run
coloured by its outcome (a convergence region).

The HTML page is self-contained (the PNG embedded), in the style of :mod:`tfservo.apps.report`. The theory drawn
on the panels (:func:`theory_curve`, :func:`cond19_radius`) is computed here from the sweep's base scenario.
"""

from __future__ import annotations

import base64
import contextlib
import html
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import yaml

from tfservo.apps.report import _CSS
from tfservo.apps.style import plain_text
from tfservo.apps.sweep.plan import point_scenario
from tfservo.apps.sweep.spec import CURVES, GridAxis, RandomAxis, Sweep
from tfservo.apps.sweep.table import SweepResult
from tfservo.runner import scenario as scenario_mod
from tfservo.runner.outputs import atomic_path, write_text_atomic

if TYPE_CHECKING:
    import pyarrow as pa
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: At most this many distinct values make an axis a grid in the plots (more: a scatter with a binned median).
GRID_MAX = 25
#: Line colours, one per group of the non-numeric axes.
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
PASSED = "passed"  #: the outcome column plotted in the last row


def cond19_radius(sweep: Sweep, params: dict[str, Any]) -> float | None:
    """:func:`tfservo.runner.theory.cond19_radius` of one point of the sweep (``params``: axis key -> value, the
    ``robot.initial_error`` irrelevant): the largest ||g(0)|| for which condition (19) holds, from the a-priori
    analysis of the point's built scenario (the model-free estimator calibrated with the sweep's first seed)."""
    from tfservo.runner.build import build
    from tfservo.runner.theory import cond19_radius as radius

    sim = build(point_scenario(sweep, params, sweep.spec.seed), log=lambda s: None)
    return radius(sim.prior)


def theory_curve(sweep: Sweep, name: str, x_key: str, x: np.ndarray) -> np.ndarray | None:
    """A theory curve (:data:`CURVES`) over ``x``, the values of ``x_key`` (``controller.epsilon`` or
    ``controller.eta``), the other quantities from the base scenario (eta or epsilon, K, the motion's ||c_r||max
    over its duration): ``eps_f`` = max ||f|| of :class:`tfservo.TransverseFunction`, ``eps_bar`` = eps_f +
    ||c_r||max / k (m and rad). None for another axis."""
    if name not in CURVES or x_key not in ("controller.epsilon", "controller.eta"):
        return None
    from tfservo.laws.transverse import NotTransverseError, TransverseFunction
    from tfservo.parts.control import decay_rate, gain_matrix
    from tfservo.runner.build import BuildContext, geometry, intrinsics
    from tfservo.runner.registry import REGISTRY

    scn = scenario_mod.from_dict(sweep.base, base_dir=sweep.base_dir, allow_paths=sweep.allow_paths)
    eps_f = np.full(len(x), np.nan)
    for i, v in enumerate(np.asarray(x, dtype=float)):
        eps, eta = (v, scn.controller.eta) if x_key == "controller.epsilon" else (scn.controller.epsilon, v)
        with contextlib.suppress(NotTransverseError):
            eps_f[i] = TransverseFunction(float(eps), float(eta)).eps_f
    if name == "eps_f":
        return eps_f
    ctx = BuildContext(scn, np.random.default_rng(0), geometry(scn), intrinsics(scn), log=lambda s: None)
    spec = scn.target.motion
    motion = REGISTRY.create("motion", spec.kind, ctx, **getattr(spec, "params", {}))
    return eps_f + motion.cr_max(scn.duration) / decay_rate(gain_matrix(scn.controller.K))


@dataclass
class _X:
    """A numeric x axis of the panels: a scalar axis or one component of a vector axis."""

    label: str
    key: str
    values: np.ndarray  # (rows,) floats
    random: bool


def _numeric(col: pa.ChunkedArray) -> bool:
    import pyarrow as pa

    t = col.type
    return pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)


def _floats(col: pa.ChunkedArray) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in col.to_pylist()], dtype=float)


def _is_vector(col: pa.ChunkedArray) -> bool:
    import pyarrow as pa

    return pa.types.is_list(col.type) and pa.types.is_floating(col.type.value_type)


def _x_axes(table: pa.Table, sweep: Sweep) -> tuple[list[_X], list[tuple[str, np.ndarray]], list[str]]:
    """Numeric x axes, vector axes (key, (rows, k)) and the non-numeric axis keys."""
    xs: list[_X] = []
    vectors: list[tuple[str, np.ndarray]] = []
    cats: list[str] = []
    shown = sweep.spec.plot.x
    for a in sweep.spec.axes:
        col = table.column(a.key)
        if shown is not None and a.key not in shown:
            if not (_numeric(col) or _is_vector(col)):
                cats.append(a.key)  # a non-numeric axis still splits the lines
            continue
        rand = isinstance(a, RandomAxis)
        if _numeric(col) and not _is_bool(col):
            xs.append(_X(a.key, a.key, _floats(col), rand))
        elif _is_vector(col):
            vals = col.to_pylist()
            width = max((len(v) for v in vals if v is not None), default=0)
            arr = np.full((len(vals), width), np.nan)
            for i, v in enumerate(vals):
                if v is not None:
                    arr[i, : len(v)] = v
            for j in range(width):
                if np.unique(arr[:, j][np.isfinite(arr[:, j])]).size > 1:
                    xs.append(_X(f"{a.key}[{j}]", a.key, arr[:, j], rand))
            if width >= 2:
                vectors.append((a.key, arr))
        else:
            cats.append(a.key)
    return xs, vectors, cats


def _is_bool(col: pa.ChunkedArray) -> bool:
    import pyarrow as pa

    return pa.types.is_boolean(col.type)


def _groups(table: pa.Table, cats: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """Group labels over the non-numeric axes and each row's group index."""
    if not cats:
        return ["all runs"], np.zeros(table.num_rows, dtype=int)
    cols = [table.column(k).to_pylist() for k in cats]
    labels: list[str] = []
    idx = np.zeros(table.num_rows, dtype=int)
    for i in range(table.num_rows):
        lab = ", ".join(f"{k.rsplit('.', 1)[-1]}={_short(c[i])}" for k, c in zip(cats, cols, strict=True))
        if lab not in labels:
            labels.append(lab)
        idx[i] = labels.index(lab)
    return labels, idx


def _short(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)


def _quantities(table: pa.Table, sweep: Sweep) -> list[tuple[str, np.ndarray, bool]]:
    """(key, values, boolean) of each plottable tabulated metric, then ``passed``."""
    out = []
    for key in sweep.spec.plot.y or (*sweep.spec.metrics, PASSED):
        if key == PASSED:
            out.append((PASSED, np.array([bool(v) for v in table.column("passed").to_pylist()], dtype=float), True))
            continue
        col = table.column(key)
        if _numeric(col):
            out.append((key, _floats(col), _is_bool(col)))
    return out


def plot_summary(result: SweepResult, out_png: Path | str, *, dpi: int = 110) -> Path:
    """Write ``summary.png`` of a sweep's table (see the module docstring) to ``out_png`` and return the path."""
    out_png = Path(out_png)
    fig = summary_figure(result)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_png) as tmp:  # a fresh temporary file and a rename (never through a symlink)
        fig.savefig(tmp, dpi=dpi, format="png")
    return out_png


def summary_figure(result: SweepResult) -> Figure:
    """The figure of ``summary.png`` (a matplotlib Figure, not drawn to a file)."""
    from matplotlib.figure import Figure  # on first use: a sweep's workers never draw

    table, sweep = result.table, result.sweep
    xs, vectors, cats = _x_axes(table, sweep)
    labels, grp = _groups(table, cats)
    if not xs:  # only non-numeric axes (or none): the groups themselves are the x axis
        xs = [_X("group", "", grp.astype(float), False)]
        labels_x: list[str] | None = labels
        labels, grp = ["all runs"], np.zeros(table.num_rows, dtype=int)
    else:
        labels_x = None
    ok = np.array([e is None for e in table.column("error").to_pylist()], dtype=bool)
    quantities = _quantities(table, sweep)
    region_groups = labels[:4] if vectors else []
    mark = sweep.spec.plot.region_mark
    panels = [(q, x) for q in quantities for x in xs]
    # one column per x axis; with a single x axis, the quantities side by side (three a row)
    width = len(xs) if len(xs) > 1 else min(3, len(panels))
    n_cols = max(width, (len(region_groups) + (1 if mark else 0)) * len(vectors), 1)
    n_plot_rows = math.ceil(len(panels) / width)
    n_rows = n_plot_rows + (1 if vectors else 0)
    fig = Figure(figsize=(4.3 * n_cols, 3.1 * n_rows))
    axes = np.atleast_2d(fig.subplots(n_rows, n_cols, squeeze=False))
    fig.suptitle(
        f"sweep {sweep.spec.name}: {table.num_rows} runs" + (f" of {result.total}" if not result.complete else "")
        + f", {int((~ok).sum())} failed",
        fontsize=12,
    )  # fmt: skip
    for k, ((qkey, y, is_bool), x) in enumerate(panels):
        ax = axes[k // width, k % width]
        use = np.ones_like(ok) if qkey == PASSED else ok
        _panel(ax, x, y, use, grp, labels, is_bool, qkey in sweep.spec.plot.logy)
        if labels_x is not None:
            ax.set_xticks(range(len(labels_x)), labels_x, rotation=20, ha="right", fontsize=7)
        _holds(ax, table, sweep, x, first=k == 0)
        bounds = sweep.spec.plot.bounds.get(qkey, ())
        for b in bounds:
            _bound_lines(ax, x, _floats(table.column(b)), ok, grp, labels, b)
        curves = sweep.spec.plot.curves.get(qkey, ())
        if bounds and not curves:
            _legend(ax, "best")
        if curves and x.key in ("controller.epsilon", "controller.eta"):
            xd = np.linspace(np.nanmin(x.values), np.nanmax(x.values), 60)
            for name, style in zip(curves, ("--", "-."), strict=False):
                yd = theory_curve(sweep, name, x.key, xd)
                if yd is not None:
                    lab = "ε_f (TransverseFunction)" if name == "eps_f" else "ε_f + ‖c_r‖max / k"
                    ax.plot(xd, yd, style, color="k", lw=1.3, label=lab)
            _legend(ax, "lower right")  # the eps_f curve rises from the lower left; the data sit above it
        elif k == 0 and (len(labels) > 1 or sweep.spec.plot.holds is not None):
            _legend(ax, "best")
        if x.key in sweep.spec.plot.logx and np.nanmin(x.values) > 0:
            ax.set_xscale("log")
        ax.set_xlabel(x.label, fontsize=8)
        ax.set_ylabel(qkey + (" (fraction)" if is_bool else ""), fontsize=8)
        left_out = int((~use).sum())
        if left_out:
            what = "failed run" + ("s" if left_out > 1 else "")
            ax.set_title(f"{left_out} {what} left out", fontsize=7, loc="right", color="#c0392b")
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for r in range(n_plot_rows):
        for c in range(n_cols):
            if c >= width or r * width + c >= len(panels):
                axes[r, c].set_axis_off()
    if vectors:
        marked = None if mark is None else np.array([v is True for v in table.column(mark).to_pylist()])
        radii = _radii(result, grp, len(region_groups)) if sweep.spec.plot.region_radius else None
        _regions(axes[-1], vectors, table, grp, region_groups, marked, sweep.spec.plot.region_mark_label, radii)
    plain_text(fig)  # the spec's names and labels, the axes' values: drawn as written, never as TeX (nor measured)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))  # room for the title
    return fig


def _legend(ax: Axes, loc: Literal["best", "upper left", "lower right"]) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6.5, loc=loc, framealpha=0.75)


def _panel(
    ax: Axes, x: _X, y: np.ndarray, use: np.ndarray, grp: np.ndarray, labels: list[str], is_bool: bool, logy: bool
) -> None:
    finite = use & np.isfinite(x.values) & np.isfinite(y)
    distinct = np.unique(x.values[finite])
    grid = distinct.size <= GRID_MAX and not x.random
    span = (distinct.max() - distinct.min()) if distinct.size > 1 else 1.0
    for g, lab in enumerate(labels):
        c = COLOURS[g % len(COLOURS)]
        sel = finite & (grp == g)
        if not sel.any():
            continue
        if grid:
            dodge = (g - (len(labels) - 1) / 2) * 0.012 * span
            xv = np.unique(x.values[sel])
            stats = [y[sel & (x.values == v)] for v in xv]
            if is_bool:
                ax.plot(xv + dodge, [s.mean() for s in stats], "o-", color=c, ms=3.5, lw=1.2, label=lab)
                continue
            q = np.array([np.percentile(s, [0, 25, 50, 75, 100]) for s in stats])
            ax.fill_between(xv + dodge, q[:, 1], q[:, 3], color=c, alpha=0.18, lw=0)
            ax.vlines(xv + dodge, q[:, 0], q[:, 4], color=c, lw=0.7, alpha=0.6)
            ax.plot(xv + dodge, q[:, 2], "o-", color=c, ms=3.5, lw=1.3, label=lab)
        else:  # a random axis: the points, then the median and 25-75 % of ten bins of equal counts
            xs, ys = x.values[sel], y[sel]
            if not is_bool:
                ax.plot(xs, ys, ".", color=c, ms=2.5, alpha=0.3)
            edges = np.unique(np.quantile(xs, np.linspace(0, 1, 11)))
            if edges.size < 3:
                continue
            which = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, edges.size - 2)
            centres: list[float] = []
            bins: list[np.ndarray] = []
            for b in range(edges.size - 1):
                m = which == b
                if m.any():
                    centres.append(0.5 * (edges[b] + edges[b + 1]))
                    bins.append(np.full(3, ys[m].mean()) if is_bool else np.percentile(ys[m], [25, 50, 75]))
            qa = np.array(bins)
            if not is_bool:
                ax.fill_between(centres, qa[:, 0], qa[:, 2], color=c, alpha=0.18, lw=0)
            ax.plot(centres, qa[:, 1], "o-" if is_bool else "-", color=c, ms=3, lw=1.6, label=lab)
    if logy and np.any(y[finite] > 0):
        ax.set_yscale("log")
    else:
        ax.ticklabel_format(axis="y", useOffset=False)
    if is_bool:
        ax.set_ylim(-0.08, 1.08)


def _holds(ax: Axes, table: pa.Table, sweep: Sweep, x: _X, *, first: bool) -> None:
    """Shade the x range of a grid axis where ``plot.holds`` holds (median of its metric per x value below its
    threshold), from midpoint to midpoint between the sampled values."""
    h = sweep.spec.plot.holds
    if h is None or x.random:
        return
    spans = condition_spans(x.values, _floats(table.column(h.key)), h.below, log=x.key in sweep.spec.plot.logx)
    if spans is None:
        return
    for i, (lo, hi) in enumerate(spans):
        ax.axvspan(lo, hi, color="#2ecc71", alpha=0.12, lw=0, label=h.label if first and i == 0 else None)
    if first and not spans:
        ax.plot([], [], " ", label=f"{h.label}: nowhere")


def condition_spans(
    x: np.ndarray, v: np.ndarray, below: float, *, log: bool = False
) -> list[tuple[float, float]] | None:
    """The x intervals of a grid where the median of ``v`` over the runs at each x value is below ``below``: one
    interval per such value, from the midpoint to its left neighbour to the one to its right (geometric midpoints
    with ``log``; the ends mirrored), adjacent ones merged. None for a grid of fewer than 2 or more than
    :data:`GRID_MAX` values."""
    xv = np.unique(x[np.isfinite(x)])
    if xv.size < 2 or xv.size > GRID_MAX:
        return None
    med = np.array([np.nanmedian(v[x == u]) if np.isfinite(v[x == u]).any() else np.nan for u in xv])
    holds = med < below
    log = log and xv[0] > 0
    u = np.log(xv) if log else xv  # midpoints on the scale the axis is drawn with
    edges = np.concatenate([[u[0] - 0.5 * (u[1] - u[0])], 0.5 * (u[1:] + u[:-1]), [u[-1] + 0.5 * (u[-1] - u[-2])]])
    edges = np.exp(edges) if log else edges
    spans: list[tuple[float, float]] = []
    for i in np.nonzero(holds)[0].tolist():
        if spans and i > 0 and holds[i - 1]:
            spans[-1] = (spans[-1][0], float(edges[i + 1]))
        else:
            spans.append((float(edges[i]), float(edges[i + 1])))
    return spans


def _bound_lines(ax: Axes, x: _X, b: np.ndarray, ok: np.ndarray, grp: np.ndarray, labels: list[str], key: str) -> None:
    """A tabulated bound's median per group and grid x value, dashed in the group's colour (absent where the
    theory gives none, e.g. condition (19) fails)."""
    if x.random:
        return
    for g in range(len(labels)):
        sel = ok & (grp == g) & np.isfinite(x.values)
        xv = np.unique(x.values[sel])
        med = np.array([np.nanmedian(b[sel & (x.values == u)]) if np.isfinite(b[sel & (x.values == u)]).any()
                        else np.nan for u in xv])  # fmt: skip
        if np.isfinite(med).any():
            ax.plot(xv, med, "--", color=COLOURS[g % len(COLOURS)], lw=1.1, marker="v", ms=3,
                    label=f"{key} ({labels[g]})" if len(labels) > 1 else key)  # fmt: skip


def _norms(key: str, arr: np.ndarray) -> tuple[np.ndarray, str]:
    """||v|| of each row: the SE(2) norm (theta wrapped) for ``robot.initial_error``, else Euclidean."""
    if key == "robot.initial_error" and arr.shape[1] == 3:
        th = (arr[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return np.sqrt(arr[:, 0] ** 2 + arr[:, 1] ** 2 + th**2), "‖g(0)‖"
    return np.sqrt(np.nansum(arr**2, axis=1)), f"‖{key}‖"


def _radii(result: SweepResult, grp: np.ndarray, n: int) -> list[float | None]:
    """``plot.region_radius`` for each of the first ``n`` groups: from the point of the group's first run (its
    axis values but ``robot.initial_error``)."""
    sweep, table = result.sweep, result.table
    out: list[float | None] = []
    for g in range(n):
        i = int(np.nonzero(grp == g)[0][0])
        params = {a.key: table.column(a.key)[i].as_py() for a in sweep.spec.axes if a.key != "robot.initial_error"}
        out.append(cond19_radius(sweep, params))
    return out


#: The error of a run whose target was not in view at t = 0 (outside the sensor's domain, not a divergence).
NOT_VISIBLE = "target not fully visible in the first camera frame"


def _regions(
    row: Sequence[Axes],
    vectors: list[tuple[str, np.ndarray]],
    table: pa.Table,
    grp: np.ndarray,
    labels: list[str],
    marked: np.ndarray | None = None,
    mark_label: str = "",
    radii: list[float | None] | None = None,
) -> None:
    """The first two components of each vector axis, each run coloured by its outcome, one panel per group; with
    ``marked`` (a boolean per run), those runs ringed, and a panel of the fraction passed and marked against the
    vector's norm (ten bins of equal counts, runs not in view at t = 0 left out)."""
    error_col = table.column("error").to_pylist()
    errors = np.array([e is not None for e in error_col])
    unseen = np.array([e is not None and e.startswith(NOT_VISIBLE) for e in error_col])
    passed = np.array([bool(v) for v in table.column("passed").to_pylist()])
    k = 0
    for key, arr in vectors:
        for g, lab in enumerate(labels):
            ax = row[k]
            k += 1
            sel = grp == g
            for mask, colour, marker, name in (
                (sel & passed, "#1a7f37", "o", "passed"),
                (sel & ~passed & ~errors, "#e67e22", "s", "checks failed"),
                (sel & errors & ~unseen, "#c0392b", "x", "run failed"),
                (sel & unseen, "#b0b0b0", ".", "not in view at t = 0"),
            ):
                if mask.any():
                    ax.scatter(arr[mask, 0], arr[mask, 1], s=9, c=colour, marker=marker, label=f"{name} ({mask.sum()})")
            if marked is not None:
                m = sel & marked
                ax.scatter(arr[m, 0], arr[m, 1], s=34, facecolors="none", edgecolors="k", lw=0.7,
                           label=f"{mark_label} ({m.sum()})")  # fmt: skip
            r = radii[g] if radii is not None else None
            if r is not None:  # the ball ||g(0)|| < r, at theta = 0
                t = np.linspace(0, 2 * np.pi, 200)
                ax.plot(r * np.cos(t), r * np.sin(t), "k--", lw=1.0, label=f"‖g(0)‖ = {r:.3g}: (19) below")
            elif radii is not None:
                ax.plot([], [], " ", label="(19) holds from no g(0)")
            ax.set_xlabel(f"{key}[0]", fontsize=8)
            ax.set_ylabel(f"{key}[1]", fontsize=8)
            ax.set_title(lab if len(labels) > 1 else f"outcome over {key}", fontsize=8)
            _legend(ax, "best")
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        if marked is not None:
            ax = row[k]
            k += 1
            norm, name = _norms(key, arr)
            for g, lab in enumerate(labels):
                sel = (grp == g) & ~unseen & np.isfinite(norm)
                if sel.sum() < 3:
                    continue
                c = COLOURS[g % len(COLOURS)]
                edges = np.unique(np.quantile(norm[sel], np.linspace(0, 1, 11)))
                which = np.clip(np.searchsorted(edges, norm[sel], side="right") - 1, 0, edges.size - 2)
                centres = 0.5 * (edges[1:] + edges[:-1])
                bins = [which == b for b in range(edges.size - 1)]
                has = np.array([b.any() for b in bins])
                f_pass = np.array([passed[sel][b].mean() if b.any() else np.nan for b in bins])
                f_mark = np.array([marked[sel][b].mean() if b.any() else np.nan for b in bins])
                tag = f" ({lab})" if len(labels) > 1 else ""
                ax.plot(centres[has], f_pass[has], "o-", color=c, ms=3, lw=1.4, label=f"passed{tag}")
                ax.plot(centres[has], f_mark[has], "v--", color=c, ms=3, lw=1.1, label=f"{mark_label}{tag}")
                r = radii[g] if radii is not None else None
                if r is not None:
                    ax.axvline(r, color=c, ls=":", lw=1.2, label=f"(19) radius {r:.3g}{tag}")
            ax.set_xlabel(f"{name} (runs in view at t = 0)", fontsize=8)
            ax.set_ylabel("fraction of runs", fontsize=8)
            ax.set_ylim(-0.08, 1.6)  # room for the legend above the curves
            ax.set_title(f"passed vs {mark_label}", fontsize=8)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6.5, loc="upper center", ncol=2)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    for ax in row[k:]:
        ax.set_axis_off()


# ---------------------------------------------------------------------------------------------------- HTML
def _fmt(v: float) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _group_rows(table: pa.Table, sweep: Sweep, limit: int = 300) -> tuple[list[str], list[list[str]]]:
    """One row per combination of the grid axes: runs, failed, passed and each numeric metric's median [IQR]."""
    keys = [a.key for a in sweep.spec.axes if isinstance(a, GridAxis)]
    cols = {k: table.column(k).to_pylist() for k in keys}
    errors = table.column("error").to_pylist()
    passed = table.column("passed").to_pylist()
    metrics = [(k, _floats(table.column(k))) for k in sweep.spec.metrics if _numeric(table.column(k))]
    combos: dict[str, list[int]] = {}
    for i in range(table.num_rows):
        combos.setdefault(json.dumps([cols[k][i] for k in keys]), []).append(i)
    head = [*keys, "runs", "failed", "passed"] + [f"{k} median [25–75 %]" for k, _ in metrics]
    rows = []
    for combo, idx in list(combos.items())[:limit]:
        ok = [i for i in idx if errors[i] is None]
        cells = [_short(v) for v in json.loads(combo)]
        cells += [str(len(idx)), str(len(idx) - len(ok)), f"{sum(bool(passed[i]) for i in idx)}/{len(idx)}"]
        for _, v in metrics:
            s = v[ok][np.isfinite(v[ok])]
            lo, med, hi = (_fmt(q) for q in np.percentile(s, [25, 50, 75])) if s.size else ("", "–", "")
            cells.append(med if lo == hi else f"{med} [{lo}, {hi}]")
        rows.append(cells)
    return head, rows


def _error_rows(table: pa.Table) -> list[list[str]]:
    """Distinct errors (numbers masked), how many runs had each, and one example."""
    seen: dict[str, list[str]] = {}
    for e in table.column("error").to_pylist():
        if e is not None:
            seen.setdefault(re.sub(r"-?\d+(\.\d+)?(e-?\d+)?", "#", e), []).append(e)
    return [[str(len(v)), v[0]] for _, v in sorted(seen.items(), key=lambda kv: -len(kv[1]))]


def _table(head: list[str] | None, rows: list[list[str]]) -> str:
    e = html.escape
    thead = "<thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in head) + "</tr></thead>" if head else ""
    body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table>{thead}<tbody>{body}</tbody></table>"


def write_html(result: SweepResult, png: Path | None, out: Path | str) -> Path:
    """Write ``report.html`` (summary counts, ``summary.png`` embedded, axes, one row per grid point, errors, the
    spec) and return its path."""
    out = Path(out)
    e = html.escape
    table, sweep = result.table, result.sweep
    spec = sweep.spec
    wall = table.column("wall_s").to_pylist()
    passed = sum(bool(v) for v in table.column("passed").to_pylist())
    counts = [
        ["runs in the spec", str(result.total)],
        ["runs in the table", str(table.num_rows)],
        ["failed runs", str(result.errors)],
        ["passed (no error, every check passed)", f"{passed}/{table.num_rows}"],
        ["run time, summed [s]", f"{sum(wall):.1f}"],
        ["this call: ran / resumed", f"{result.ran} / {result.skipped}"],
        ["this call's wall time [s]", f"{result.wall_s:.1f}"],
    ]
    if result.duplicates:
        counts.append(["points dropped as duplicates", str(result.duplicates)])
    if result.missing_metrics:
        counts.append(["metrics no completed run had", ", ".join(result.missing_metrics)])
    axes = []
    for a in spec.axes:
        if isinstance(a, GridAxis):
            axes.append([a.key, "grid", ", ".join(_short(v) for v in a.values)])
        else:
            axes.append([a.key, f"random, n = {a.n}", json.dumps(a.random.model_dump(exclude_none=True))])
    img = ""
    if png is not None and png.is_file():
        img = f'<img alt="summary" src="data:image/png;base64,{base64.b64encode(png.read_bytes()).decode()}">'
    head, rows = _group_rows(table, sweep)
    errs = _error_rows(table)
    body = [
        f"<h1>tfservo sweep {e(spec.name)}</h1>",
        f"<p>{e(spec.description)}</p>" if spec.description else "",
        f"<p>base scenario <code>{e(spec.scenario)}</code>, results in <code>results.parquet</code>"
        + (" (CI form)" if sweep.ci else "")
        + "</p>",
        _table(None, counts),
        f'<div class="figs"><figure style="max-width: none">{img}</figure></div>' if img else "",
        "<h2>Axes</h2>",
        _table(["key", "kind", "values"], axes) if axes else "<p>none</p>",
        f"<p>repetitions: {spec.repetitions} (seeds {spec.seed}..{spec.seed + spec.repetitions - 1})</p>",
        "<h2>Grid points</h2>",
        _table(head, rows),
        "<h2>Errors</h2>",
        _table(["runs", "example"], errs) if errs else "<p>none</p>",
        "<h2>Spec</h2>",
        f"<pre>{e(yaml.safe_dump(spec.model_dump(mode='json', exclude_none=True), sort_keys=False))}</pre>",
    ]
    text = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>tfservo sweep {e(spec.name)}</title><style>{_CSS}</style></head><body>"
        + "".join(body)
        + "</body></html>\n"
    )
    return write_text_atomic(out, text)


def write_report(result: SweepResult) -> tuple[Path, Path]:
    """``summary.png`` and ``report.html`` in the sweep's output folder; returns their paths."""
    png = plot_summary(result, result.out_dir / "summary.png")
    page = write_html(result, png, result.out_dir / "report.html")
    return png, page
