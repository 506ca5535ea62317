"""Static figure of one run in the layout of the paper's Fig. 3-5, ready for a caption.

Top: ||g|| and ||zhat|| versus time, with eps_f and the bounds as dashed lines (named and coloured as in the
recording, :mod:`tfservo.apps.style`) and the moving-target segments shaded. Middle (pan runs): the pan angle xi and
the middle marker's signal s_2 = s_m that eq. (23) drives to s_2*. Bottom: the motion of the robot origin in the
world plane: actual (plain), estimated g_or ghat (dashed), reference (dotted; a marker when the target is fixed),
with start/end markers on both paths, time ticks along them and heading arrows.

The title is the scenario's ``description`` (shortened), the caption line under the figure holds the parameters
(run name, backend, duration, estimator, eps, K, rates, pan law). A check that the run could not evaluate keeps its
line and says "not evaluated" in the legend; a bound the theory could not give is named in the legend as missing.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure  # no pyplot: no global backend chosen, safe in notebooks and threads
from matplotlib.lines import Line2D

from tfservo.apps import style
from tfservo.apps.style import Style
from tfservo.laws import se2

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario
    from tfservo.runner.simulation import Result

N_HEADINGS = 8
TITLE_MAX_CHARS = 120  #: longer descriptions are cut at a word boundary, with an ellipsis
SHADE = "#e3edf7"  #: the moving-target segments on the time axis


@dataclass(frozen=True)
class BoundLine:
    """A horizontal bound on the norm plot: drawn dashed in ``style`` from ``t0`` [s] at ``value``; ``note`` is
    appended to its legend label ("pass", "not evaluated: ..."). A None or NaN ``value`` draws no line but keeps
    the legend entry (with the note saying why)."""

    style: Style
    value: float | None
    t0: float = 0.0
    note: str = ""


def _col(traj: Mapping[str, np.ndarray], *keys: str) -> np.ndarray:
    """Columns of ``traj`` stacked as (n, len(keys)) floats (NaN where a column is missing)."""
    n = len(np.asarray(traj["t"]))
    return np.stack([np.asarray(traj[k], dtype=float) if k in traj else np.full(n, np.nan) for k in keys], -1)


def _fmt_cr(c_r: np.ndarray) -> str:
    return "c_r = (" + ", ".join(f"{float(c):g}" for c in c_r) + ")"


def short_title(text: str, limit: int = TITLE_MAX_CHARS, width: int = 72) -> str:
    """A title from a scenario description: its first sentence (an abbreviation such as "Fig." does not end one),
    cut at a word boundary to ``limit`` characters with an ellipsis, wrapped to lines of ``width``."""
    text = " ".join(text.split())
    text = re.split(r"(?<!\bFig)(?<!\bEq)(?<!\bSec)(?<!\bProp)(?<!\bvs)[.;]\s+(?=[A-Z])", text, maxsplit=1)[0]
    text = text.rstrip(".")
    if len(text) > limit:
        text = text[: limit - 1].rsplit(" ", 1)[0].rstrip(",;:- ") + "…"
    return "\n".join(textwrap.wrap(text, width)) if text else ""


def _tick_step(duration: float) -> float:
    """A round time-tick spacing [s] giving about 5-9 ticks over ``duration``."""
    for step in (1, 2, 5, 10, 15, 20, 30, 60, 120, 300, 600):
        if duration / step <= 9:
            return float(step)
    return float(10 ** math.ceil(math.log10(duration / 9)))


def plot_run(traj: Mapping[str, np.ndarray], out_png: Path | str, *, dpi: int = 120, **kwargs: Any) -> Path:
    """Write the run figure (:func:`render_run`, same keywords) to ``out_png`` and return its path."""
    out_png = Path(out_png)
    fig = render_run(traj, **kwargs)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)  # Agg canvas, chosen by the file type
    return out_png


def render_run(
    traj: Mapping[str, np.ndarray],
    *,
    title: str,
    eps_f: float,
    bound: float | None = None,
    segments: list[dict] | None = None,
    caption: str | None = None,
    lines: Sequence[BoundLine] = (),
    pan: bool = False,
    signal_units: str = "metric",
) -> Figure:
    """The run figure (a matplotlib Figure, no pyplot).

    ``traj``: trajectory.csv columns as arrays (t [s], norm_g, norm_zhat, om_*, or_*, ghat_*, and with ``pan`` xi
    [rad], s_m); ``eps_f``: the transverse-function bound (Proposition III.1); ``bound``: Proposition IV.1 with the
    gamma1 observed on the run (a consistency check, :data:`tfservo.apps.style.BOUND_OBSERVED_G1`) or None; ``lines``:
    further bounds (the checked one, the a-priori one); ``segments``: ``{t0, t1, c_r}`` dicts from metrics.json,
    those with c_r != 0 are shaded and labelled; ``caption``: the parameter line under the figure; ``pan``: add the
    xi / s_2 panel (``signal_units``: ``metric`` or ``pixels``, the unit of s_m).
    """
    t = np.asarray(traj["t"], dtype=float)
    n = len(t)
    g_om = _col(traj, "om_x", "om_y", "om_theta")
    g_or = _col(traj, "or_x", "or_y", "or_theta")
    g_est = se2.compose(g_or, _col(traj, "ghat_x", "ghat_y", "ghat_theta"))  # estimated robot in the world
    norm_g = np.asarray(traj["norm_g"], dtype=float)
    c_g, c_est, c_ref = style.NORM_G.hex, style.NORM_ZHAT.hex, style.REFERENCE.hex

    fig = Figure(figsize=(7.5, 11.0 if pan else 9.8), layout="constrained")  # no tight_layout warnings
    if pan:
        ax_n, ax_x, ax_p = fig.subplots(3, 1, gridspec_kw={"height_ratios": [1.05, 0.5, 1.55]})
    else:
        ax_n, ax_p = fig.subplots(2, 1, gridspec_kw={"height_ratios": [1, 1.55]})
        ax_x = None
    fig.suptitle(title, fontsize=11.5, fontweight="bold")
    t_end = float(t[-1]) if n else 1.0

    # --- top: norms versus time
    for seg in segments or []:
        c_r = np.asarray(seg.get("c_r") or (0, 0, 0), dtype=float)
        varying = seg.get("c_r") is None and bool(seg.get("label"))
        if (varying or np.any(c_r != 0.0)) and float(seg["t0"]) < t_end:
            t0, t1 = float(seg["t0"]), min(float(seg["t1"]), t_end)
            ax_n.axvspan(t0, t1, color=SHADE, zorder=0)
            ax_n.text(
                0.5 * (t0 + t1),
                0.97,
                seg["label"] if varying else _fmt_cr(c_r).replace("c_r = ", ""),
                transform=ax_n.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=7,
                color="#335",
            )
    ax_n.plot(t, norm_g, color=c_g, lw=1.4, label=style.NORM_G.label)
    if "norm_zhat" in traj:
        ax_n.plot(t, np.asarray(traj["norm_zhat"], dtype=float), color=c_est, lw=1.1, label=style.NORM_ZHAT.label)
    all_lines = [BoundLine(style.EPS_F, eps_f), *lines]
    if bound is not None:
        all_lines.append(BoundLine(style.BOUND_OBSERVED_G1, bound))
    levels = [float(np.nanmax(norm_g)) if n and np.isfinite(norm_g).any() else 1.0]
    for b in all_lines:
        value = b.value if b.value is not None and np.isfinite(b.value) else None
        label = b.style.label + (f" = {value:.3g}" if value is not None else "")
        if b.t0 > 0:
            label += f" (t ≥ {b.t0:g} s)"
        if b.note:
            label += f": {b.note}"
        ls = "--" if b.style.dashed else "-"
        if value is None:  # no value: a legend entry only, saying why
            ax_n.plot([], [], color=b.style.hex, ls=ls, lw=1.1, label=label)
            continue
        x0 = b.t0 if b.t0 < t_end else (t[0] if n else 0.0)  # a check that starts after the run: drawn over it all
        ax_n.hlines(value, x0, t_end, colors=b.style.hex, linestyles=ls, lw=1.1, label=label, zorder=2)
        levels.append(value)
    ax_n.set_xlabel("t [s]")
    ax_n.set_ylabel("‖g‖, ‖ẑ‖ [m, rad]")
    ax_n.set_xlim(t[0] if n else 0.0, t_end)
    ax_n.set_ylim(0.0, 1.12 * max(levels))  # headroom for the segment labels
    ax_n.grid(True, alpha=0.3)
    ax_n.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=2, frameon=False)

    # --- middle (pan runs): xi and s_2
    if ax_x is not None:
        xi = np.asarray(traj["xi"], dtype=float) if "xi" in traj else np.full(n, np.nan)
        s_m = np.asarray(traj["s_m"], dtype=float) if "s_m" in traj else np.full(n, np.nan)
        ax_x.plot(t, xi, color=style.XI.hex, lw=1.2, label=style.XI.label + " [rad]")
        ax_x.set_ylabel("ξ [rad]", color=style.XI.hex)
        ax_x.set_xlim(t[0] if n else 0.0, t_end)
        ax_x.set_xlabel("t [s]")
        ax_x.grid(True, alpha=0.3)
        ax_s = ax_x.twinx()
        unit = "px" if signal_units == "pixels" else "Y/X"
        ax_s.plot(t, s_m, color=style.S_M.hex, lw=1.0, label=f"{style.S_M.label} [{unit}]")
        ax_s.set_ylabel(f"s₂ [{unit}]", color=style.S_M.hex)
        ax_x.set_title(
            f"pan: {style.XI.label} (left) and {style.S_M.label} (right), driven to s₂* by eq. (23)",
            fontsize=8,
            loc="left",
        )

    # --- bottom: plane motion
    handles: list[Any] = []
    ax_p.plot(g_om[:, 0], g_om[:, 1], color=c_g, lw=1.4, ls="-", label="robot, actual (g_om)")
    est_ok = np.isfinite(g_est[:, :2]).all(axis=1)
    if est_ok.any():
        ax_p.plot(g_est[:, 0], g_est[:, 1], color=c_est, lw=1.0, ls="--", label="robot, estimated (g_or ĝ)")
    ref_moves = n > 1 and float(np.nanmax(np.ptp(g_or[:, :2], axis=0))) > 1e-9
    if ref_moves:
        ax_p.plot(g_or[:, 0], g_or[:, 1], color=c_ref, lw=1.2, ls=":", label=style.REFERENCE.label)
    if n:
        ax_p.plot(*g_om[0, :2], "o", color=c_g, ms=8, mfc="white", mew=1.6, zorder=4)
        ax_p.plot(*g_om[-1, :2], "s", color=c_g, ms=7, zorder=4)
        if est_ok.any():
            i0, i1 = np.flatnonzero(est_ok)[[0, -1]]
            ax_p.plot(*g_est[i0, :2], "o", color=c_est, ms=6, mfc="white", mew=1.4, zorder=4)
            ax_p.plot(*g_est[i1, :2], "s", color=c_est, ms=5, zorder=4)
        ax_p.plot(*g_or[0, :2], "o" if ref_moves else "^", color=c_ref, ms=7, mfc="white" if ref_moves else c_ref)
        if ref_moves:
            ax_p.plot(*g_or[-1, :2], "s", color=c_ref, ms=6)
        else:
            handles.append(Line2D([], [], color=c_ref, marker="^", ls="", label="reference F_r (fixed target)"))
        # Time ticks: a dot every round number of seconds on both paths, labelled on the actual one.
        step_s = _tick_step(t_end - float(t[0]))
        ticks = np.arange(math.ceil(t[0] / step_s) * step_s, t_end - 0.25 * step_s, step_s)[1:]
        idx_t = np.unique(np.searchsorted(t, ticks).clip(0, n - 1))
        ax_p.plot(g_om[idx_t, 0], g_om[idx_t, 1], "o", color=c_g, ms=3.2, zorder=4)
        span_xy = float(np.nanmax(np.ptp(g_om[:, :2], axis=0))) if n > 1 else 1.0
        labelled: list[np.ndarray] = []
        for i in idx_t:
            if any(np.hypot(*(g_om[i, :2] - p)) < 0.05 * span_xy for p in labelled):
                continue  # the robot barely moved since a labelled tick (at rest): one label for both
            labelled.append(g_om[i, :2])
            ax_p.annotate(
                f"{t[i]:g} s",
                g_om[i, :2],
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=6.5,
                color=c_g,
                zorder=5,
            )
        ok_t = idx_t[est_ok[idx_t]]
        ax_p.plot(g_est[ok_t, 0], g_est[ok_t, 1], "o", color=c_est, ms=2.6, zorder=4)
        handles.append(Line2D([], [], color="#444", marker="o", ms=3.2, ls="", label=f"time ticks every {step_s:g} s"))
        handles.append(Line2D([], [], color="#444", marker="o", ms=7, mfc="white", ls="", label="start"))
        handles.append(Line2D([], [], color="#444", marker="s", ms=6, ls="", label="end"))
        # Heading arrows evenly spaced along the path (arc length, not time: a robot at rest gets no pile-up).
        step = np.nan_to_num(np.hypot(*np.diff(g_om[:, :2], axis=0).T))
        arc = np.concatenate([[0.0], np.cumsum(step)])
        marks = np.linspace(0.0, arc[-1], N_HEADINGS + 2)[1:-1] if arc[-1] > 0 else np.array([])
        idx = np.unique(np.searchsorted(arc, marks).clip(0, n - 1))
        span = np.nanmax(np.ptp(np.concatenate([g_om[:, :2], g_or[:, :2]]), axis=0)) if n > 1 else 1.0
        length = 0.06 * max(float(span), 0.5)
        if len(idx):
            ax_p.quiver(
                g_om[idx, 0],
                g_om[idx, 1],
                length * np.cos(g_om[idx, 2]),
                length * np.sin(g_om[idx, 2]),
                color=c_g,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                width=0.004,
                zorder=3,
            )
            handles.append(
                Line2D([], [], color=c_g, marker=r"$\rightarrow$", ms=12, ls="", label="robot heading θ (arrows)")
            )
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_xlabel("x [m] (world)")
    ax_p.set_ylabel("y [m] (world)")
    ax_p.grid(True, alpha=0.3)
    path_handles = ax_p.get_legend_handles_labels()[0]
    ax_p.legend(
        handles=path_handles + handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),
        fontsize=8,
        ncol=3,
        frameon=False,
    )
    if caption:
        fig.supxlabel("\n".join(textwrap.wrap(caption, 120)), fontsize=8, color="#333")
    return style.plain_text(fig)  # the description, the name, a segment's label: drawn as written, never as TeX


def _check_note(c: Mapping[str, Any] | None) -> str:
    """The legend note of a check: its status, with the reason when it was not evaluated."""
    from tfservo.runner.metrics import NOT_EVALUATED, PASS, check_status

    if c is None:
        return ""
    status = check_status(c)
    if status == NOT_EVALUATED:
        return f"not evaluated ({c.get('reason') or 'no value'})"
    return "pass" if status == PASS else "FAIL"


def caption_of(scn: Scenario, metrics: Mapping[str, Any]) -> str:
    """The parameter line under the figure: run name, backend, duration, estimator, eps, K (with its rate k), the
    control and camera rates and the pan law."""
    K = np.asarray(scn.controller.K, dtype=float)
    if K.ndim == 1 and np.all(K == K[0]):
        k_text = f"K = {K[0]:g} I"
    elif K.ndim == 1:
        k_text = "K = diag(" + ", ".join(f"{v:g}" for v in K) + ")"
    else:
        k_text = "K full 3x3"
    k = (metrics.get("theory") or {}).get("k")
    if k is not None:
        k_text += f" (k = {k:.3g} 1/s)"
    pan = scn.camera.pan
    ks = metrics.get("k_s")
    ks_text = f"auto = {ks:.3g}" if pan.ks == "auto" and isinstance(ks, (int, float)) else f"{pan.ks}"
    pan_text = f"pan track, k_s = {ks_text}" if pan.mode == "track" else "pan fixed"
    cam = scn.camera
    sensor = [f"signal in {cam.units}"] if cam.units != "metric" else []
    sensor += [f"noise {cam.noise_px:g} px"] if cam.noise_px else []
    sensor += [f"low-pass {cam.lowpass_hz:g} Hz"] if cam.lowpass_hz else []
    sim_s = metrics.get("sim_s")
    dur = f"{scn.duration:g} s" + (f" (ran {sim_s:.3g} s)" if sim_s and sim_s < scn.duration - 0.5 else "")
    parts = [
        scn.name,
        scn.backend,
        dur,
        f"estimator {scn.estimator.kind}",
        f"ε = {scn.controller.epsilon:g}",
        k_text,
        f"control {scn.controller.rate_hz:g} Hz, camera {scn.camera.rate_hz:g} Hz",
        pan_text,
        *sensor,
    ]
    return " · ".join(parts)


def bound_lines(scn: Scenario, metrics: Mapping[str, Any]) -> list[BoundLine]:
    """The bounds of the norm plot besides eps_f: the scenario's checked bound on max ||g|| after the settle time
    (with its status), and for the true-pose estimator the a-priori ideal-case bound where it differs."""
    out = []
    checks = metrics.get("checks") or []
    check = next((c for c in checks if str(c.get("name", "")).startswith("max_norm_g_after")), None)
    settle = (metrics.get("max_norm_g_after") or {}).get("t")
    if scn.expect.max_norm_g_after is not None:
        settle = scn.expect.max_norm_g_after.t
        b = check.get("bound") if check else None
        b = float(b) if isinstance(b, (int, float)) else None
        out.append(BoundLine(style.BOUND_CHECK, b, float(settle), _check_note(check) or "no value"))
    ideal = (metrics.get("theory") or {}).get("bound_ideal")
    checked = out[0].value if out else None
    if scn.estimator.kind == "true" and ideal is not None and (checked is None or abs(ideal - checked) > 1e-3 * ideal):
        out.append(BoundLine(style.BOUND_IDEAL, float(ideal)))
    return out


def plot_result(result: Result, out_png: Path | str, *, dpi: int = 120, scenario: Scenario | None = None) -> Path:
    """figure.png of a :class:`tfservo.runner.simulation.Result`: :func:`plot_run` with the scenario's title, caption,
    bounds and (pan runs) the xi / s_2 panel; ``scenario`` defaults to ``result.scenario``."""
    scn = scenario if scenario is not None else result.scenario
    if scn is None:
        raise ValueError("plot_result: this result has no scenario; pass scenario=")
    return plot_run(result.trajectory, out_png, dpi=dpi, **figure_kwargs(scn, result.metrics))


def figure_kwargs(scn: Scenario, m: Mapping[str, Any]) -> dict[str, Any]:
    """The keywords of :func:`render_run` for a run of ``scn`` with metrics ``m``: title (the description,
    shortened), caption, eps_f, the bounds, the segments, the pan panel."""
    return dict(
        title=short_title(scn.description) or scn.name,
        eps_f=m["eps_f"],
        bound=m.get("predicted_bound"),
        segments=m.get("segments"),
        caption=caption_of(scn, m),
        lines=bound_lines(scn, m),
        pan=scn.camera.pan.mode == "track",
        signal_units=scn.camera.units,
    )
