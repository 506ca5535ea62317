"""The layout a recording opens with (a Rerun blueprint), over the entities the other parts log.

Made for the questions a user asks of a run, readable at 1920x1080 without maximising a view:

- *is ||g|| under its bound, when, and why not* -- the middle column: the norm plot near the bounds (an explicit
  y range, bounds dashed and named as in figure.png, c_r segment starts marked at 0) over most of the height;
  below it, tabs with the norm over its whole range, the inputs, the pan (xi and s_2), alpha as sin / cos, the
  estimation error and the signal;
- *what the camera sees versus what the estimator predicts* -- the left column, bottom: the camera view
  (detected rings, predicted dots, true-projection crosses, their legend and a per-frame readout);
- *where the robot went* -- the left column, top: the 3-D scene; the right column, top: the plane view (grid,
  legend, start / end markers, the whole paths faint under the paths so far); below it the Checks (one coloured
  line per check), Metrics (the checks first), Events and Scenario tabs.

In the 3-D and plane views the trails (``scene.TRAIL_ENTITIES``) are shown over the visible time range
(-inf, cursor], the path so far, everything else at the time cursor. The view titles carry no run-specific
numbers (the viewer keeps one layout per application id, i.e. per scenario): those are in the Metrics and
Scenario documents. The time panel opens paused, at t = 0.
"""

from __future__ import annotations

from typing import Literal

import rerun.blueprint as rrb

from tfservo.apps.record.common import CAMERA_IMAGE, CAMERA_MARGIN_PX, TIMELINE
from tfservo.apps.record.scene import TRAIL_ENTITIES
from tfservo.apps.record.timeseries import NORM

# The text logs' columns besides sim_time: the level (coloured) and the text; not the entity path (one per view).
_LEVEL_BODY: list[Literal["loglevel", "body"]] = ["loglevel", "body"]


def default_blueprint(
    *,
    norm_range: tuple[float, float],
    units: str = "metric",
    width: int = 640,
    height: int = 480,
    look_at: tuple[float, float] = (1.25, 0.0),
    distance: float = 6.0,
) -> rrb.Blueprint:
    """The layout a recording opens with: scene and camera left, the norm plot and other series in the middle,
    the plane view and the texts right.

    ``norm_range`` (low, high): the norm plot's y range (units of ||g||), chosen to show the bounds (the
    recorder: 0 to 1.25 x the largest bound drawn, sent again at the end); ``units``: of the signal, in the signal
    plot's title; ``width`` x ``height`` [px]: the camera image, shown whole with the legend strip above it.
    ``look_at`` (x, y) [m]: where the 3D view looks from ``distance`` [m] behind-left and above (world).
    """
    cx, cy = float(look_at[0]), float(look_at[1])
    eye = rrb.EyeControls3D(
        kind="Orbital",
        position=[cx - 0.55 * distance, cy - 0.6 * distance, 0.55 * distance],
        look_target=[cx, cy, 0.0],
        eye_up=[0.0, 0.0, 1.0],
    )
    # the trails, and only they, over the run so far: every other entity is drawn latest-at (current poses)
    so_far = rrb.VisibleTimeRanges(
        [
            rrb.VisibleTimeRange(
                TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
            )
        ]
    )
    whole_run = rrb.TimeAxis(
        view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()),
    )

    def plot(name: str, origin: str, y: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=name,
            origin=origin,
            axis_x=whole_run,
            axis_y=None if y is None else rrb.ScalarAxis(range=(float(y[0]), float(y[1])), zoom_lock=False),
            plot_legend=rrb.PlotLegend("RightTop"),
        )

    left = rrb.Vertical(
        rrb.Spatial3DView(
            name="Scene (3-D, m)",
            origin="world",
            line_grid=rrb.LineGrid3D(visible=True, spacing=0.5),
            eye_controls=eye,
            overrides={world: so_far for world, _ in TRAIL_ENTITIES},
        ),
        rrb.Spatial2DView(
            name="Camera: detected ○, predicted from ĝ ●, true projection +",
            origin=CAMERA_IMAGE,
            visual_bounds=rrb.VisualBounds2D(x_range=[0.0, width], y_range=[-CAMERA_MARGIN_PX, height]),
        ),
        row_shares=[1, 1],
    )
    middle = rrb.Vertical(
        plot("‖g‖ and its bounds", NORM, norm_range),
        rrb.Tabs(
            plot("‖g‖, ‖ẑ‖ whole range", NORM),
            plot("Inputs v1, v2, v_ξ", "timeseries/inputs"),
            plot("Pan ξ and s₂", "timeseries/pan"),
            plot("α as sin α, cos α", "timeseries/alpha", (-1.1, 1.1)),
            plot("Estimation error ‖g ĝ⁻¹‖", "timeseries/est_error"),
            plot(f"Signal s ({units})", "timeseries/signal"),
            active_tab=0,
        ),
        row_shares=[3, 2],
    )
    right = rrb.Vertical(
        rrb.Spatial2DView(
            name="Plane (top-down, m)", origin="plane", overrides={plane: so_far for _, plane in TRAIL_ENTITIES}
        ),
        rrb.Tabs(
            rrb.TextLogView(
                name="Checks",
                origin="checks",
                columns=rrb.TextLogColumns(text_log_columns=_LEVEL_BODY),
                format_options=rrb.TextLogFormat(monospace_body=True),
            ),
            rrb.TextDocumentView(name="Metrics", origin="docs/metrics"),
            rrb.TextLogView(name="Events", origin="events", columns=rrb.TextLogColumns(text_log_columns=_LEVEL_BODY)),
            rrb.TextDocumentView(name="Scenario", origin="docs/scenario"),
            active_tab=0,
        ),
        row_shares=[1, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, middle, right, column_shares=[1.05, 1.25, 1.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused"),
        auto_views=False,
    )
