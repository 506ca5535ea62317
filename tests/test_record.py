"""The Rerun recording, read back with Rerun's own reader (rerun.chunk.RrdReader), not by parsing bytes."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tfservo.apps import style
from tfservo.apps.record import ROW_KEYS, Recorder
from tfservo.apps.record.documents import metrics_markdown
from tfservo.core.types import Intrinsics
from tfservo.laws import se2
from tfservo.laws.sensor import Geometry, phi_s

ATOL = 1e-5  # transforms and positions are stored as float32
TIME_ATOL = 2e-9  # sim_time is stored in integer nanoseconds
N_STEPS = 150
DT = 1.0 / 30.0
IMAGE_EVERY = 4
GEOM = Geometry()
INTR = Intrinsics(width=160, height=120, fovx_deg=90.0)


def assert_close(actual, expected, atol: float = ATOL) -> None:
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert np.isfinite(actual).all(), "NaN/inf in recorded values"
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=atol)


def synthetic_rows(n: int = N_STEPS) -> list[dict[str, float]]:
    """A robot converging on a reference that moves on a circle, as trajectory.csv rows."""
    rows = []
    for i in range(n):
        t = i * DT
        g_or = se2.exp(np.array([0.2, 0.0, 0.1]) * t)
        k = np.exp(-t / 2.0)
        g = np.array([-1.0 * k, 0.6 * k, 0.3 * k])
        ghat = 1.1 * g
        xi = 0.1 * k
        g_om = se2.compose(g_or, g)
        s = phi_s(g, xi, GEOM)
        row = dict(zip(("g_x", "g_y", "g_theta"), g, strict=True))
        row |= dict(zip(("ghat_x", "ghat_y", "ghat_theta"), ghat, strict=True))
        row |= dict(zip(("zhat_x", "zhat_y", "zhat_theta"), 0.9 * ghat, strict=True))
        row |= dict(zip(("om_x", "om_y", "om_theta"), g_om, strict=True))
        row |= dict(zip(("or_x", "or_y", "or_theta"), g_or, strict=True))
        row |= dict(zip(("s_l", "s_m", "s_r"), s, strict=True))
        row |= dict(
            t=t,
            norm_g=float(se2.norm(g)),
            norm_zhat=float(se2.norm(0.9 * ghat)),
            alpha=2.0 * t,  # past 2 pi: alpha itself would wrap
            xi=xi,
            v1=0.3 * k,
            v2=0.1 * np.sin(t),
            v_xi=-0.1 * k,
            est_error=float(se2.norm(se2.compose(g, se2.inverse(ghat)))),
        )
        rows.append({k: float(v) for k, v in row.items()})
    return rows


def make_recorder(out: Path | None, **kw) -> Recorder:
    return Recorder(
        out,
        scenario_name="synthetic",
        scenario_text="name: synthetic\nduration: 5.0\n",
        geom=GEOM,
        intr=INTR,
        **(
            {"units": "metric", "eps_f": 0.3, "bound": 0.45, "duration": N_STEPS * DT, "bound_check": (0.6, 1.0)}
            | {"segment_starts": [0.0, 2.0]}
            | kw
        ),
    )


def feed(rec: Recorder, rows, *, with_images: bool) -> None:
    img = np.zeros((INTR.height, INTR.width, 3), np.uint8)
    img[: INTR.height // 2] = (120, 160, 200)
    for i, r in enumerate(rows):
        rec.log_step(r)
        u = INTR.to_pixels(np.array([r["s_l"], r["s_m"], r["s_r"]]))
        pred = np.stack([u, np.full(3, INTR.cy)], -1)
        valid = np.array([True, True, i % 10 != 0])  # R lost every 10th frame
        rec.log_camera(r["t"], img if with_images else None, pred + 0.5, pred, valid)
        if i == 20:
            rec.log_event(r["t"], "warn", "saturation of v1")


def read_rrd(path: Path) -> dict[str, list]:
    """Entity path -> its chunks' record batches, from Rerun's reader."""
    out: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        out[chunk.entity_path].append(chunk.to_record_batch())
    return out


def column(batches: list, name: str) -> tuple[np.ndarray, list]:
    """(sim_time [s], values) of component ``name`` over the chunks of one entity, sorted by time."""
    times, values = [], []
    for b in batches:
        if name not in b.schema.names:
            continue
        values += b.column(name).to_pylist()
        if "sim_time" in b.schema.names:
            times += [v.value / 1e9 for v in b.column("sim_time")]  # duration[ns]
        else:
            times += [-np.inf] * b.num_rows  # static
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, list[dict[str, float]], dict[str, list]]:
    out = tmp_path_factory.mktemp("rec") / "recording.rrd"
    rows = synthetic_rows()
    rec = make_recorder(out, image_every=IMAGE_EVERY, batch_rows=40)  # several column batches
    feed(rec, rows, with_images=True)
    written = rec.close(
        {
            "scenario": "synthetic",
            "final_norm_g": rows[-1]["norm_g"],
            "checks": [{"name": "final_norm_g", "value": 0.01, "bound": 0.02, "passed": True}],
        }
    )
    assert written == out
    return out, rows, read_rrd(out)


def test_file_is_renamed_and_has_one_recording_and_a_blueprint(recording):
    out, _, _ = recording
    assert out.is_file() and not out.with_name(out.name + ".tmp").exists()
    reader = RrdReader(out)
    assert [s.application_id for s in reader.recordings()] == ["tfservo-synthetic"]  # one per scenario
    # the default layout travels with the file: sent at the start, and again at the end (the run's bounds known)
    assert [b.application_id for b in reader.blueprints()] == ["tfservo-synthetic"] * 2


def test_each_run_has_its_own_recording_id(tmp_path):
    """Two runs of one scenario share the application id (one layout per scenario) but not the recording id;
    a recording id given is kept, and shown in the Metrics document."""
    ids = []
    for name, rid in (("a.rrd", None), ("b.rrd", None), ("c.rrd", "run-c")):
        rec = make_recorder(tmp_path / name, recording_id=rid)
        feed(rec, synthetic_rows(3), with_images=False)
        rec.close({})
        [entry] = RrdReader(tmp_path / name).recordings()
        assert entry.application_id == "tfservo-synthetic" and entry.recording_id == rec.recording_id
        _, text = column(read_rrd(tmp_path / name)["/docs/metrics"], "TextDocument:text")
        assert f"recording id: `{rec.recording_id}`" in text[-1][0]
        ids.append(entry.recording_id)
    assert ids[0] != ids[1] and ids[2] == "run-c"


def test_expected_entities_exist(recording):
    _, _, ents = recording
    expected = {
        "/world",
        "/world/robot",
        "/world/robot/body",
        "/world/robot/camera",
        "/world/robot/camera/image",
        "/world/robot/camera/image/detected",
        "/world/robot/camera/image/predicted",
        "/world/robot/camera/image/true",
        "/world/robot/camera/image/readout",
        "/world/robot/camera/image/legend/names",
        "/world/robot/camera/image/plane",
        "/world/robot_est",
        "/world/reference",
        "/world/target",
        "/world/target/points",
        "/world/trails/actual",
        "/world/trails/estimated",
        "/world/trails/reference",
        "/plane/xy/robot",
        "/plane/xy/paths/actual",
        "/plane/xy/paths/estimated",
        "/plane/xy/paths/reference",
        "/timeseries/norm/g",
        "/timeseries/norm/zhat",
        "/timeseries/norm/eps_f",
        "/timeseries/norm/bound_ideal",
        "/timeseries/norm/bound_check",
        "/timeseries/norm/segments",
        "/timeseries/inputs/v1",
        "/timeseries/inputs/v2",
        "/timeseries/inputs/v_xi",
        "/timeseries/pan/xi",
        "/timeseries/pan/s2",
        "/timeseries/alpha/sin",
        "/timeseries/alpha/cos",
        "/timeseries/est_error",
        "/plane/xy/start",
        "/plane/xy/end",
        "/plane/xy/grid/lines",
        "/plane/xy/legend/names",
        "/plane/xy/whole/actual",
        "/docs/scenario",
        "/docs/metrics",
        "/checks",
        "/events",
    }
    assert expected <= set(ents), sorted(expected - set(ents))


@pytest.mark.parametrize(
    "entity, key",
    [
        ("/timeseries/norm/g", "norm_g"),
        ("/timeseries/inputs/v2", "v2"),
        ("/timeseries/pan/xi", "xi"),
        ("/timeseries/pan/s2", "s_m"),
        ("/timeseries/est_error", "est_error"),
        ("/timeseries/alpha/sin", lambda r: np.sin(r["alpha"])),
        ("/timeseries/alpha/cos", lambda r: np.cos(r["alpha"])),
    ],
)
def test_time_series_match_the_rows(recording, entity, key):
    """Each line is its row value; alpha as sin / cos (no wrap-around teeth, alpha grows past 2 pi here)."""
    _, rows, ents = recording
    t, vals = column(ents[entity], "Scalars:scalars")
    temporal = np.isfinite(t)
    assert_close(t[temporal], [r["t"] for r in rows], atol=TIME_ATOL)
    want = [key(r) if callable(key) else r[key] for r in rows]
    assert_close([v[0] for v, ok in zip(vals, temporal, strict=True) if ok], want, atol=1e-12)


def test_s2_is_metric_for_a_pixel_signal(tmp_path):
    """s_2 in the pan plot is Y/X (metric) whatever the signal's units: (c_x - u) / f_x for pixels."""
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out, units="pixels")
    rows = synthetic_rows(5)
    for r in rows:
        rec.log_step(r | {"s_m": float(INTR.to_pixels(r["s_m"]))})
    rec.close({})
    _, vals = column(read_rrd(out)["/timeseries/pan/s2"], "Scalars:scalars")
    assert_close([v[0] for v in vals if v is not None], [r["s_m"] for r in rows], atol=1e-9)


def dashes(ents, entity) -> tuple[np.ndarray, np.ndarray]:
    t, vals = column(ents[entity], "Scalars:scalars")
    temporal = np.isfinite(t)
    return t[temporal], np.array([v[0] for v, ok in zip(vals, temporal, strict=True) if ok], dtype=float)


@pytest.mark.parametrize(
    "entity, value, t0, st",
    [
        ("/timeseries/norm/eps_f", 0.3, 0.0, style.EPS_F),
        ("/timeseries/norm/bound_ideal", 0.45, 0.0, style.BOUND_IDEAL),
        ("/timeseries/norm/bound_check", 0.6, 1.0, style.BOUND_CHECK),  # from the check's start time
    ],
)
def test_bounds_are_dashed_lines_named_as_in_the_figure(recording, entity, value, t0, st):
    """A bound is its constant value from t0 to the end of the run, broken by NaNs into dashes (Rerun breaks a
    line at a NaN; SeriesLines has no dash style), with figure.png's name and colour (tfservo.apps.style)."""
    _, _, ents = recording
    t, v = dashes(ents, entity)
    on = np.isfinite(v)
    assert_close(v[on], np.full(on.sum(), value), atol=0.0)
    assert (~on).sum() >= 20 and on.sum() >= 2 * (~on).sum()  # many dashes: two ends, then a gap
    t_end = (N_STEPS - 1) * DT  # the run's last step: the line ends there, or in the dash gap just before it
    assert_close(t.min(), t0, atol=TIME_ATOL) and t_end - N_STEPS * DT / 90 < t.max() <= t_end + TIME_ATOL
    assert np.all(np.diff(t) >= 0)
    _, names = column(ents[entity], "SeriesLines:names")
    _, colors = column(ents[entity], "SeriesLines:colors")
    assert names[-1] == [st.label] and colors[-1] == [rgba(st.rgb)]


@pytest.mark.parametrize("stop", ["close", "abort"])
def test_a_run_stopped_early_ends_its_lines_where_it_stopped(tmp_path, stop):
    """Bounds and segment markers are known for the whole scenario (100 s here) but sent as the run reaches
    them: a run stopped after 10 steps ends every line at its last step (the viewer's time axis ends there)."""
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out, duration=100.0, segment_starts=[0.0, 0.2, 50.0])
    feed(rec, synthetic_rows(10), with_images=False)
    rec.close({}) if stop == "close" else rec.abort()
    ents = read_rrd(out if stop == "close" else out.with_name(out.name + ".tmp"))
    for entity in ("/timeseries/norm/eps_f", "/timeseries/norm/bound_ideal"):
        t, v = dashes(ents, entity)
        # the first dash (100 s / 179 long) runs past the last step (0.3 s): it is cut there
        assert_close([t.max(), v[-1]], [9 * DT, v[0]], atol=TIME_ATOL) and len(t) == 2
    t, _ = dashes(ents, "/timeseries/norm/segments")
    assert_close(t, [0.0, 0.2], atol=TIME_ATOL)
    if stop == "close":  # the checked bound (from t = 1 s) is not drawn: the final range leaves it out
        assert_close(blueprint(out)[0]["‖g‖ and its bounds"]["y_range"], [0.0, 1.25 * 0.45])
    assert "/timeseries/norm/bound_check" not in ents or not dashes(ents, "/timeseries/norm/bound_check")[0].size


def test_segment_starts_are_marked_on_the_norm_plot(recording):
    _, _, ents = recording
    t, v = dashes(ents, "/timeseries/norm/segments")
    assert_close(t, [0.0, 2.0], atol=TIME_ATOL) and assert_close(v, [0.0, 0.0], atol=0.0)
    _, markers = column(ents["/timeseries/norm/segments"], "SeriesPoints:markers")
    assert markers[-1]  # drawn as points (markers), not a line


def test_poses_match_the_rows(recording):
    _, rows, ents = recording
    last = rows[-1]
    _, tr = column(ents["/world/robot"], "Transform3D:translation")
    assert_close(tr[-1][0], [last["om_x"], last["om_y"], 0.0])
    _, q = column(ents["/world/robot"], "Transform3D:quaternion")
    assert_close(q[-1][0], [0.0, 0.0, np.sin(last["om_theta"] / 2), np.cos(last["om_theta"] / 2)])
    g_est = se2.compose(
        [last["or_x"], last["or_y"], last["or_theta"]], [last["ghat_x"], last["ghat_y"], last["ghat_theta"]]
    )
    _, tr_est = column(ents["/world/robot_est"], "Transform3D:translation")
    assert_close(tr_est[-1][0], [g_est[0], g_est[1], 0.0])
    _, cam = column(ents["/world/robot/camera"], "Transform3D:translation")
    assert_close(cam[-1][0], [GEOM.d, GEOM.lateral, 0.3])


@pytest.mark.parametrize(
    "entity, component, z",
    [("/plane/xy/paths/actual", "LineStrips2D:strips", None), ("/world/trails/actual", "LineStrips3D:strips", 0.01)],
)
def test_trail_sends_each_point_once_and_ends_at_the_robot(recording, entity, component, z):
    """Step i logs the segment from the robot at step i - 1 to the robot at step i (step 0: a point), at its own
    time: each point is sent once as a segment's end, and the segments chain into the path."""
    _, rows, ents = recording
    t, strips = column(ents[entity], component)
    assert_close(t, [r["t"] for r in rows], atol=TIME_ATOL)
    segs = np.array([s[0] for s in strips], dtype=float)  # (steps, 2 ends, 2 or 3)
    path = np.array([[r["om_x"], r["om_y"]] + ([z] if z is not None else []) for r in rows])
    assert_close(segs[:, 1], path)  # ends: every point once, in order
    assert_close(segs[1:, 0], path[:-1])  # starts: the previous point, so the path has no gaps
    assert_close(segs[0, 0], path[0])
    assert_close(strips[-1][0][-1], path[-1])  # the trail ends at the robot


def blueprint(path: Path, which: int = -1) -> tuple[dict[str, dict], dict[str, dict]]:
    """The recording's blueprint (default: the last one, which the viewer opens with), read back: (views by
    display name: class, origin, y range; other entities by path: their last value of each component)."""
    reader = RrdReader(path)
    # in the order they were sent: chunk ids are TUIDs (time first), their hex strings sort by time
    stores = sorted(reader.blueprints(), key=lambda e: min(c.id for c in reader.stream(store=e).to_chunks()))
    parts: dict[str, dict] = defaultdict(dict)
    for chunk in reader.stream(store=stores[which]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                parts[chunk.entity_path][name] = batch.column(name).to_pylist()[-1]
    views = {}
    for path, comps in parts.items():
        if "ViewBlueprint:display_name" in comps:
            views[comps["ViewBlueprint:display_name"][0]] = {
                "class": comps["ViewBlueprint:class_identifier"][0],
                "origin": comps["ViewBlueprint:space_origin"][0],
                "y_range": (parts.get(f"{path}/ScalarAxis") or {}).get("ScalarAxis:range", [None])[0],
            }
    return views, parts


def test_blueprint_answers_the_users_questions(recording):
    """The default layout: the norm plot near its bounds (y from 0 to 1.25 x the largest bound drawn: 0.6 here),
    the camera view with the legend strip, the plane and 3-D views, the other series in tabs,
    checks / metrics / events / scenario; opening paused (at t = 0), on sim_time."""
    out, _, _ = recording
    views, parts = blueprint(out)
    want = {
        "‖g‖ and its bounds": ("TimeSeries", "timeseries/norm"),
        "‖g‖, ‖ẑ‖ whole range": ("TimeSeries", "timeseries/norm"),
        "Inputs v1, v2, v_ξ": ("TimeSeries", "timeseries/inputs"),
        "Pan ξ and s₂": ("TimeSeries", "timeseries/pan"),
        "α as sin α, cos α": ("TimeSeries", "timeseries/alpha"),
        "Estimation error ‖g ĝ⁻¹‖": ("TimeSeries", "timeseries/est_error"),
        "Signal s (metric)": ("TimeSeries", "timeseries/signal"),
        "Scene (3-D, m)": ("3D", "world"),
        "Camera: detected ○, predicted from ĝ ●, true projection +": ("2D", "world/robot/camera/image"),
        "Plane (top-down, m)": ("2D", "plane"),
        "Checks": ("TextLog", "checks"),
        "Metrics": ("TextDocument", "docs/metrics"),
        "Events": ("TextLog", "events"),
        "Scenario": ("TextDocument", "docs/scenario"),
    }
    assert {k: (v["class"], v["origin"]) for k, v in views.items()} == want
    assert_close(views["‖g‖ and its bounds"]["y_range"], [0.0, 1.25 * 0.6])
    assert views["‖g‖, ‖ẑ‖ whole range"]["y_range"] is None
    assert_close(views["α as sin α, cos α"]["y_range"], [-1.1, 1.1])
    bounds = next(c["VisualBounds2D:range"][0] for p, c in parts.items() if "VisualBounds2D:range" in c)
    assert bounds == {"x_range": [0.0, INTR.width], "y_range": [-80.0, INTR.height]}  # the image and the strip
    logs = [c["TextLogColumns:text_log_columns"] for c in parts.values() if "TextLogColumns:text_log_columns" in c]
    assert len(logs) == 2 and all([x["kind"] for x in cols] == [2, 3] for cols in logs)  # level, text; no path
    panel = parts["/time_panel"]
    assert panel["TimePanelBlueprint:timeline"] == ["sim_time"] and panel["TimePanelBlueprint:play_state"] == [1]


def test_view_titles_carry_no_run_numbers(recording, tmp_path):
    """The viewer keeps one layout per application id (scenario): another run's different eps_f, bounds or image
    size must not show in the titles, only in the y range."""
    out = tmp_path / "other.rrd"
    intr = Intrinsics(width=320, height=240, fovx_deg=60.0)
    rec = Recorder(
        out, scenario_name="synthetic", scenario_text="", geom=GEOM, intr=intr, units="metric", eps_f=0.1,
        bound=None, duration=1.0,
    )  # fmt: skip
    rec.close({})
    views, _ = blueprint(out)
    first, _ = blueprint(recording[0])
    assert set(views) == set(first)
    assert_close(views["‖g‖ and its bounds"]["y_range"], [0.0, 1.25 * 0.1])


def test_timeline_starts_at_zero(recording):
    """Every temporal row is at sim_time >= 0, and the first at 0: the paused time panel opens there."""
    out, _, _ = recording
    first = min(
        v.value
        for chunk in RrdReader(out).stream().to_chunks()
        for b in [chunk.to_record_batch()]
        if "sim_time" in b.schema.names
        for v in b.column("sim_time")
    )
    assert first == 0


def test_plane_view_markers_grid_and_legend(recording):
    """Start / end markers at the robot's first / last position, a grid covering the run, a legend naming the
    three paths in their colours, and the whole paths (static) under the paths so far."""
    _, rows, ents = recording
    _, start = column(ents["/plane/xy/start"], "LineStrips2D:strips")
    _, end = column(ents["/plane/xy/end"], "LineStrips2D:strips")
    assert_close(centres(start[-1]), [[rows[0]["om_x"], rows[0]["om_y"]]], atol=1e-3)
    assert_close(centres(end[-1]), [[rows[-1]["om_x"], rows[-1]["om_y"]]], atol=1e-3)
    _, grid = column(ents["/plane/xy/grid/lines"], "LineStrips2D:strips")
    g = np.concatenate([np.asarray(s, dtype=float) for s in grid[-1]])
    path = np.array([[r["om_x"], r["om_y"]] for r in rows] + [[r["or_x"], r["or_y"]] for r in rows])
    assert np.all(g.min(0) < path.min(0)) and np.all(g.max(0) > path.max(0))
    _, names = column(ents["/plane/xy/legend/names"], "Points2D:labels")
    _, colors = column(ents["/plane/xy/legend/names"], "Points2D:colors")
    assert names[-1] == ["robot (actual)", "robot (estimated, g_or ĝ)", "reference F_r"]
    assert colors[-1] == [rgba(s.rgb) for s in (style.NORM_G, style.NORM_ZHAT, style.REFERENCE)]
    t, whole = column(ents["/plane/xy/whole/actual"], "LineStrips2D:strips")
    assert np.isinf(t).all() and len(whole[-1][0]) == N_STEPS


def test_the_layout_shows_the_trails_up_to_the_time_cursor(recording):
    """The trails, and only they, are drawn over the visible time range (-inf, cursor] in the 3-D and plane views
    (the rest latest-at): the paths so far, with each point sent once."""
    out, _, _ = recording
    reader = RrdReader(out)
    ranges = {}
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "VisibleTimeRanges:ranges" in batch.schema.names:
            path = chunk.entity_path.split("/overrides/", 1)[1].removesuffix("/visualizers")
            ranges[path] = batch.column("VisibleTimeRanges:ranges").to_pylist()[-1]
    trails = {
        f"{root}/{name}" for root in ("world/trails", "plane/xy/paths") for name in ("actual", "estimated", "reference")
    }
    assert set(ranges) == trails
    for r in ranges.values():
        assert r == [{"timeline": "sim_time", "range": {"start": None, "end": 0}}]  # (-inf, cursor + 0]


def test_images_are_jpeg_and_decimated(recording):
    _, _, ents = recording
    t, media = column(ents["/world/robot/camera/image"], "EncodedImage:media_type")
    assert len(t) == -(-N_STEPS // IMAGE_EVERY)
    assert {m[0] for m in media} == {"image/jpeg"}
    _, blobs = column(ents["/world/robot/camera/image"], "EncodedImage:blob")
    assert bytes(blobs[-1][0][:2]) == b"\xff\xd8"  # JPEG SOI marker


def rgba(rgb) -> int:
    """Rerun's packed colour 0xRRGGBBAA of an opaque RGB."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


def centres(strips) -> np.ndarray:
    """The centre of each ring (a closed polyline) of one frame, shape (n, 2)."""
    return np.array([np.asarray(s, dtype=float)[:-1].mean(0) for s in strips]).reshape(-1, 2)


def test_detections_are_rings_skipping_invalid_points(recording):
    """One ring per valid detection, centred on it, labelled L / M / R (labels hidden by default)."""
    _, rows, ents = recording
    _, det = column(ents["/world/robot/camera/image/detected"], "LineStrips2D:strips")
    assert len(det) == N_STEPS  # one row per frame (the colour, width and draw order are static)
    assert [len(d) for d in det[:11]] == [2] + [3] * 9 + [2]
    u = INTR.to_pixels(np.array([rows[1]["s_l"], rows[1]["s_m"], rows[1]["s_r"]]))
    assert_close(centres(det[1]), np.stack([u, np.full(3, INTR.cy)], -1) + 0.5, atol=1e-3)
    radius = np.linalg.norm(np.asarray(det[1][0], dtype=float) - centres(det[1])[0], axis=-1)
    assert_close(radius, np.full(len(radius), 9.0 * INTR.width / 640), atol=1e-4)
    _, labels = column(ents["/world/robot/camera/image/detected"], "LineStrips2D:labels")
    assert labels[0] == ["L", "M"] and labels[1] == ["L", "M", "R"]
    _, show = column(ents["/world/robot/camera/image/detected"], "LineStrips2D:show_labels")
    assert show[0] == [False]


def test_predicted_points_are_the_projection_of_the_estimate(recording):
    """Predicted dots: u = c_x - f_x phi_s(ghat, xi) (section IV-A), v = c_y, at each step; computed here from
    the rows' ghat (1.1 g in the synthetic run), not from g or the detections."""
    _, rows, ents = recording
    t, pred = column(ents["/world/robot/camera/image/predicted"], "Points2D:positions")
    temporal = np.isfinite(t)
    assert_close(t[temporal], [r["t"] for r in rows], atol=TIME_ATOL)
    pred = [p for p, ok in zip(pred, temporal, strict=True) if ok]
    for i in (0, 40, N_STEPS - 1):
        r = rows[i]
        s = phi_s([r["ghat_x"], r["ghat_y"], r["ghat_theta"]], r["xi"], GEOM)
        want = np.stack([INTR.to_pixels(s), np.full(3, INTR.cy)], -1)
        assert_close(pred[i], want, atol=1e-3)
    s_true = phi_s([rows[0]["g_x"], rows[0]["g_y"], rows[0]["g_theta"]], rows[0]["xi"], GEOM)
    assert np.abs(np.asarray(pred[0])[:, 0] - INTR.to_pixels(s_true)).max() > 1.0  # the estimate's, not g's


def test_true_projection_crosses_and_readout(recording):
    """Crosses (four arms, a hole in the middle) around the true projection; the readout counts the valid
    points and gives the mean detection error (0.5 px in u and v here: 0.71 px)."""
    _, rows, ents = recording
    _, arms = column(ents["/world/robot/camera/image/true"], "LineStrips2D:strips")
    frame = np.asarray(arms[0], dtype=float)  # (3 points x 4 arms, 2 ends, 2)
    assert frame.shape == (12, 2, 2)
    u = INTR.to_pixels(np.array([rows[0]["s_l"], rows[0]["s_m"], rows[0]["s_r"]]))
    assert_close(frame.reshape(3, 4, 2, 2).mean((1, 2)), np.stack([u, np.full(3, INTR.cy)], -1), atol=1e-3)
    assert np.linalg.norm(frame[0, 0] - frame.reshape(3, 4, 2, 2).mean((1, 2))[0]) > 9.0 * INTR.width / 640
    _, text = column(ents["/world/robot/camera/image/readout"], "Points2D:labels")
    off = []  # the mean distance of the valid detections to the estimate's points (from ghat), frames 0 and 1
    for i, n_valid in ((0, 2), (1, 3)):
        r = rows[i]
        est = INTR.to_pixels(phi_s([r["ghat_x"], r["ghat_y"], r["ghat_theta"]], r["xi"], GEOM))
        det = np.stack([INTR.to_pixels(np.array([r["s_l"], r["s_m"], r["s_r"]])), np.full(3, INTR.cy)], -1) + 0.5
        off.append(np.linalg.norm(det[:n_valid] - np.stack([est, np.full(3, INTR.cy)], -1)[:n_valid], axis=-1).mean())
    assert off[0] > 1.0  # the estimate is off, unlike the detections
    assert text[0] == [f"2/3 valid, detection error 0.71 px, estimate off by {off[0]:.2f} px"]
    assert text[1] == [f"3/3 valid, detection error 0.71 px, estimate off by {off[1]:.2f} px"]


def test_overlay_colours_and_draw_order(recording):
    """The overlay's colours are tfservo.apps.style's (the legend names them), and the predicted dots are drawn
    above the detected rings, above the true-projection crosses."""
    _, _, ents = recording
    root = "/world/robot/camera/image"
    order = {}
    for name, comp, st in (
        ("detected", "LineStrips2D", style.DETECTED),
        ("predicted", "Points2D", style.PREDICTED),
        ("true", "LineStrips2D", style.TRUE_PROJECTION),
    ):
        _, colors = column(ents[f"{root}/{name}"], f"{comp}:colors")
        assert colors[0] == [rgba(st.rgb)], name
        _, draw = column(ents[f"{root}/{name}"], f"{comp}:draw_order")
        order[name] = draw[0][0]
    assert order["predicted"] > order["detected"] > order["true"]
    _, labels = column(ents[f"{root}/legend/names"], "Points2D:labels")
    _, colors = column(ents[f"{root}/legend/names"], "Points2D:colors")
    assert labels[-1] == [style.DETECTED.label, style.PREDICTED.label, style.TRUE_PROJECTION.label]
    assert colors[-1] == [rgba(s.rgb) for s in (style.DETECTED, style.PREDICTED, style.TRUE_PROJECTION)]


def test_texts_events_and_checks(recording):
    _, _, ents = recording
    _, text = column(ents["/docs/metrics"], "TextDocument:text")
    assert text[-1][0].startswith("# Checks: pass\n") and "✔ pass" in text[-1][0]
    _, scen = column(ents["/docs/scenario"], "TextDocument:text")
    assert "duration: 5.0" in scen[-1][0] and f"{style.BOUND_CHECK.label} = 0.6" in scen[-1][0]
    t, level = column(ents["/events"], "TextLog:level")
    _, events = column(ents["/events"], "TextLog:text")
    assert level[0] == ["WARN"] and events[0] == ["saturation of v1"]
    assert_close(t[0], 20 * DT, atol=TIME_ATOL)
    assert events[-1] == ["run finished: 1 pass, 0 FAIL, 0 not evaluated -- checks pass"] and level[-1] == ["INFO"]
    t, level = column(ents["/checks"], "TextLog:level")
    _, lines = column(ents["/checks"], "TextLog:text")
    assert level == [["INFO"]] and lines[0][0].split() == ["pass", "final_norm_g", "=", "0.01", "<=", "0.02"]


def test_checks_log_colours_each_status(tmp_path):
    """pass INFO (green), FAIL ERROR (red), not evaluated WARN (yellow), from ``status`` where a check has one,
    else ``passed``; the final event gives the counts."""
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    feed(rec, synthetic_rows(3), with_images=False)
    checks = [
        {"name": "a", "value": 0.1, "bound": 0.2, "passed": True},
        {"name": "b", "value": 0.3, "bound": 0.2, "passed": False},
        {"name": "c", "value": None, "bound": 0.2, "passed": False, "status": "not_evaluated"},
    ]
    rec.close({"checks": checks, "sim_s": 2 * DT})
    ents = read_rrd(out)
    _, level = column(ents["/checks"], "TextLog:level")
    assert [x[0] for x in level] == ["INFO", "ERROR", "WARN"]
    _, events = column(ents["/events"], "TextLog:text")
    assert events[-1] == ["run finished: 1 pass, 1 FAIL, 1 not evaluated -- checks FAIL"]


def test_metrics_document_leads_with_the_checks_and_reads_plainly():
    m = {
        "scenario": "s",
        "at_rest": True,
        "error": None,
        "max_norm_g_after": {"t": 20.0, "value": 1.0231490783547157},
        "simulator_warnings": {},
        "segments": [
            {"t0": 0.0, "t1": 15.0, "label": "c_r = (0, 0, 0)", "max_norm_g": 1.3, "max_norm_g_after_settle": None}
        ],
        "checks": [
            {"name": "final_norm_g", "value": 0.01, "bound": 0.02, "op": "<=", "passed": True},
            {"name": "at_rest", "value": False, "bound": True, "op": "==", "passed": False},
            {
                "name": "late",
                "value": None,
                "bound": float("nan"),
                "op": "<=",
                "passed": None,
                "status": "not_evaluated",
                "reason": "the run ended before t = 20 s",
            },
        ],
    }
    text = metrics_markdown(m)
    assert text.startswith("# Checks: FAIL\n\n1 pass, 1 FAIL, 1 not evaluated\n")
    assert text.index("✖ **FAIL**") < text.index("## Run") and "○ not evaluated" in text
    assert "| ○ not evaluated | `late` | — | <= | — (the run ended before t = 20 s) |" in text
    assert "True" not in text and "False" not in text and "None" not in text and "{" not in text
    assert "| at_rest | yes |" in text and "| error | — |" in text and "| simulator_warnings | none |" in text
    assert "| max_norm_g_after | t: 20; value: 1.023 |" in text
    assert "| 0 | 15 | c_r = (0, 0, 0) | 1.3 | — |" in text


def test_kinematic_camera_draws_the_image_plane(tmp_path):
    """No image (kinematic): no canvas, but the drawn image plane (border, centre line, principal point) and a
    note; the detections are drawn as for a rendered camera."""
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    feed(rec, synthetic_rows(30), with_images=False)
    rec.close({})
    ents = read_rrd(out)
    assert (
        "/world/robot/camera/image" in ents
        and not column(ents["/world/robot/camera/image"], "EncodedImage:blob")[0].size
    )
    _, plane = column(ents["/world/robot/camera/image/plane"], "LineStrips2D:strips")
    w, h = INTR.width, INTR.height
    assert_close(plane[-1][0], [[0, 0], [w, 0], [w, h], [0, h], [0, 0]], atol=0.0)
    assert_close(plane[-1][1], [[INTR.cx, 0], [INTR.cx, h]], atol=0.0)
    _, note = column(ents["/world/robot/camera/image/note"], "Points2D:labels")
    assert "kinematic" in note[-1][0]
    _, det = column(ents["/world/robot/camera/image/detected"], "LineStrips2D:strips")
    assert len(det) == 30


def test_interrupted_run_leaves_no_recording(tmp_path):
    out = tmp_path / "recording.rrd"
    with pytest.raises(RuntimeError, match="boom"), make_recorder(out) as rec:
        feed(rec, synthetic_rows(20), with_images=True)
        raise RuntimeError("boom")
    assert not out.exists()
    tmp = out.with_name(out.name + ".tmp")
    assert tmp.is_file()  # the partial data is kept for inspection, under a name nothing mistakes for a result
    assert "/timeseries/norm/g" in read_rrd(tmp)


def test_exception_without_close_leaves_no_recording(tmp_path):
    out = tmp_path / "recording.rrd"

    def run():
        rec = make_recorder(out)
        feed(rec, synthetic_rows(10), with_images=False)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run()
    assert not out.exists()


def test_close_replaces_an_old_recording_atomically(tmp_path):
    out = tmp_path / "recording.rrd"
    out.write_bytes(b"old")
    rec = make_recorder(out)
    feed(rec, synthetic_rows(10), with_images=False)
    assert out.read_bytes() == b"old"  # until close, the previous result stays whole
    assert rec.close({}) == out
    assert rec.close({}) is None  # idempotent
    assert not out.with_name(out.name + ".tmp").exists()
    assert "/timeseries/norm/g" in read_rrd(out)


def test_disabled_recorder_is_a_noop(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rec = make_recorder(None)
    assert not rec.enabled
    feed(rec, synthetic_rows(5), with_images=True)
    assert rec.close({}) is None
    assert list(tmp_path.iterdir()) == []


def test_missing_row_keys_are_nan_not_errors(tmp_path):
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    row = {k: 0.0 for k in ROW_KEYS if k != "est_error"}
    rec.log_step(row)
    rec.close({})
    _, vals = column(read_rrd(out)["/timeseries/est_error"], "Scalars:scalars")
    assert np.isnan(vals[-1][0])


def test_camera_without_prediction_or_detections(tmp_path):
    """The simulation passes predicted=None when no true projection exists, and a frame may lose every point."""
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    rec.log_camera(0.0, None, np.full((3, 2), np.nan), None, np.zeros(3, bool))
    rec.log_camera(DT, None, np.array([[10.0, 60.0], [80.0, 60.0], [150.0, 60.0]]), None, np.ones(3, bool))
    rec.close({"calibration": {"J": [[1.0, 2.0], [3.0, 4.0]]}, "error": None, "detection_error_px": None})
    ents = read_rrd(out)
    _, det = column(ents["/world/robot/camera/image/detected"], "LineStrips2D:strips")
    assert [len(d) for d in det] == [0, 3]
    _, text = column(ents["/docs/metrics"], "TextDocument:text")
    assert "| J | ((1, 2), (3, 4)) |" in text[-1][0]


def test_static_glyphs_exist(recording):
    _, _, ents = recording
    static = {
        "/world/robot/heading",
        "/world/robot_est/body",
        "/world/robot_est/heading",
        "/world/reference/axes",
        "/world/target/frame",
        "/world/robot/camera/image/plane",
        "/plane/xy",
    }
    assert static <= set(ents), sorted(static - set(ents))
    _, res = column(ents["/world/robot/camera/image"], "Pinhole:resolution")
    assert_close(res[-1][0], [INTR.width, INTR.height])


def test_gamma1_bound_is_a_line_over_the_run(tmp_path):
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    feed(rec, synthetic_rows(10), with_images=False)
    rec.close({"predicted_bound": 0.9, "sim_s": 2.0})
    ents = read_rrd(out)
    # the layout the file opens with (the last) makes room for it; the one sent at the start could not
    assert_close(blueprint(out)[0]["‖g‖ and its bounds"]["y_range"], [0.0, 1.25 * 0.9])
    assert_close(blueprint(out, 0)[0]["‖g‖ and its bounds"]["y_range"], [0.0, 1.25 * 0.6])
    t, v = dashes(ents, "/timeseries/norm/bound_gamma1")
    assert_close([t.min(), t.max()], [0.0, 2.0], atol=TIME_ATOL)
    assert_close(v[np.isfinite(v)], np.full(np.isfinite(v).sum(), 0.9), atol=0.0) and np.isnan(v).any()


def test_abort_says_so_in_the_metrics_document(tmp_path):
    out = tmp_path / "recording.rrd"
    rec = make_recorder(out)
    feed(rec, synthetic_rows(5), with_images=False)
    rec.abort("stopped")
    rec.abort("again")  # a second call does nothing
    _, text = column(read_rrd(out.with_name(out.name + ".tmp"))["/docs/metrics"], "TextDocument:text")
    assert text[-1][0] == "# Run stopped\n"


def test_record_package_ships_in_wheels():
    """setuptools' package list is explicit: the tfservo.apps.record package must be in it."""
    import tomllib

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "tfservo.apps.record" in pyproject["tool"]["setuptools"]["packages"]


def test_row_keys_are_the_trajectory_columns():
    """The recorder reads rows by the one column list of tfservo.runner.trajectory."""
    from tfservo.runner.trajectory import COLUMNS

    assert ROW_KEYS is COLUMNS


class BlinkingCamera:
    """The scenario's camera, with R hidden for frames in [t_off, t_on) (the target partly lost, then found)."""

    def __init__(self, camera, t_off: float, t_on: float) -> None:
        self.camera, self.intr, self.units = camera, camera.intr, camera.units
        self.t, self.dt, self.window = 0.0, None, (t_off, t_on)

    def measure(self, world):
        m = self.camera.measure(world)
        if self.window[0] <= self.t < self.window[1]:
            m.valid = m.valid.copy()
            m.valid[2] = False
            m.px = m.px.copy()
            m.px[2] = np.nan
        self.t += 1.0 / 30.0
        return m


def test_a_kinematic_run_records_what_happened(tmp_path):
    """A real (short, kinematic) Fig. 5 run: Events holds the calibration result, the c_r segment change, the
    saturation starts / ends (v1_max small), the target lost and found, and the verdict, in time order; the norm
    plot holds the scenario's checked bound from its start time; the application id names the scenario."""
    from conftest import SCENARIOS

    import tfservo
    from tfservo.apps.observers import RerunRecorder

    scn = tfservo.load_scenario(
        SCENARIOS / "fig5_pan_moving_target.yaml",
        ["duration=16", "controller.v1_max=0.8", "expect.max_norm_g_after.t=10", "recording.figure=false"],
    )
    sim = tfservo.build(scn, log=lambda s: None)
    sim.camera = BlinkingCamera(sim.camera, 2.0, 2.5)
    out = tmp_path / "recording.rrd"
    sim.run(observers=[RerunRecorder(out)])
    [entry] = RrdReader(out).recordings()
    assert entry.application_id == "tfservo-fig5_pan_moving_target"
    ents = read_rrd(out)
    t, text = column(ents["/events"], "TextLog:text")
    text = [x[0] for x in text]
    assert text[0].startswith("calibration (teleport, ") and "eq. (18)" in text[0] and t[0] == 0
    assert "c_r segment from t = 15 s: c_r = (0.2, 0, 0)" in text
    assert_close(t[text.index("c_r segment from t = 15 s: c_r = (0.2, 0, 0)")], 15.0, atol=TIME_ATOL)
    sat = [x for x in text if x.startswith("velocity saturation")]
    assert sat[:2] == ["velocity saturation starts", "velocity saturation ends"]
    assert sat == [["velocity saturation starts", "velocity saturation ends"][i % 2] for i in range(len(sat))]
    i_lost = text.index("target lost (2/3 points valid)")
    assert_close(t[i_lost], 2.0, atol=1e-6)
    found = [x for x in text if x.startswith("target found again")]
    assert found == ["target found again (3/3 points valid) after 0.50 s"]  # once: lost and found once
    assert [x for x in text if x.startswith("target lost")] == ["target lost (2/3 points valid)"]
    assert text[-1].startswith("run finished: ") and np.all(np.diff(t) >= 0)
    tc, v = dashes(ents, "/timeseries/norm/bound_check")
    assert_close([tc.min(), tc.max()], [10.0, 16.0], atol=TIME_ATOL)
    assert_close(np.unique(v[np.isfinite(v)]), [1.12], atol=0.0)  # the scenario's max_norm_g_after bound


class FlickeringCamera(BlinkingCamera):
    """R hidden in every other frame of [t_off, t_on): the target lost and found again and again (drop-outs)."""

    def measure(self, world):
        frame = round(self.t * 30.0)
        m = self.camera.measure(world)
        self.t += 1.0 / 30.0
        if self.window[0] <= frame / 30.0 < self.window[1] and frame % 2:
            m.valid = m.valid.copy()
            m.valid[2] = False
        return m


def test_target_loss_events_are_capped():
    """Drop-outs lose and find the target every other frame: the first MAX_LOSS_EVENTS changes are events, then
    one line says the rest are not logged (the counts stay in metrics.json's detections_lost)."""
    from conftest import SCENARIOS

    import tfservo
    from tfservo.runner.simulation import MAX_LOSS_EVENTS

    scn = tfservo.load_scenario(SCENARIOS / "fig5_pan_moving_target.yaml", ["duration=4", "recording.figure=false"])
    sim = tfservo.build(scn, log=lambda s: None)
    sim.camera = FlickeringCamera(sim.camera, 1.0, 3.0)
    res = sim.run()
    texts = [e["text"] for e in res.metrics["events"]]
    changes = [x for x in texts if x.startswith(("target lost", "target found again"))]
    assert len(changes) == MAX_LOSS_EVENTS
    assert all(x.startswith("target lost" if i % 2 == 0 else "target found again") for i, x in enumerate(changes))
    assert texts.count("target keeps being lost and found: further changes not logged (detections_lost)") == 1
    assert res.metrics["detections_lost"] > MAX_LOSS_EVENTS
