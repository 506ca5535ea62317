"""Rerun recording of a run: 3D scene, camera view, top-down plane view, time series, texts and events.

Everything is logged on the ``sim_time`` timeline (seconds, a duration timeline). Frames as in docs/design.rst; the
3D drawing is z up, the planar poses lifted to z = 0. Entity roots, and the module drawing each:

- ``world/...``                    the 3D scene: robot, estimate, reference, target, camera, trails (``scene``)
- ``world/robot/camera/image/...`` the camera image and the detected / predicted points, pixels (``camera_view``)
- ``plane/xy/...``                 the same paths in a 2D top-down view (y up), as in the paper's Fig. 3-5
  (bottom) (``scene``)
- ``timeseries/...``               ||g||, ||zhat||, eps_f, bounds; v1, v2, v_xi; xi, alpha; estimation error;
  signals (``timeseries``)
- ``docs/scenario``, ``docs/metrics``, ``checks``, ``events``  text documents, the coloured checks log and the
  events log (``documents``)

One application id per scenario, ``tfservo-<scenario name>`` (``common.application_id``), and a recording id per
run. Colours and names of what figure.png also draws come from :mod:`tfservo.apps.style` (the ``C_*`` names are its
colours).

``Recorder`` (``recorder``) owns the stream, its sinks, the batching and the file's lifecycle; ``blueprint``
holds the layout the recording opens with.
"""

from tfservo.apps.record.blueprint import default_blueprint
from tfservo.apps.record.common import (
    C_ACTUAL,
    C_BOUND,
    C_BOUND_CHECK,
    C_BOUND_G1,
    C_DETECTED,
    C_EPS,
    C_ESTIMATED,
    C_PREDICTED,
    C_REFERENCE,
    C_TRUE,
    POINT_COLORS,
    ROW_KEYS,
    TIMELINE,
    application_id,
)
from tfservo.apps.record.documents import metrics_markdown
from tfservo.apps.record.recorder import Recorder

__all__ = [
    "C_ACTUAL",
    "C_BOUND",
    "C_BOUND_CHECK",
    "C_BOUND_G1",
    "C_DETECTED",
    "C_EPS",
    "C_ESTIMATED",
    "C_PREDICTED",
    "C_REFERENCE",
    "C_TRUE",
    "POINT_COLORS",
    "ROW_KEYS",
    "TIMELINE",
    "Recorder",
    "application_id",
    "default_blueprint",
    "metrics_markdown",
]
