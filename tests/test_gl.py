"""Both off-screen GL back-ends render the same detections, and scripts/setup-gl falls back to OSMesa.

MuJoCo binds its GL back-end when it is imported (``MUJOCO_GL``, parts/worlds/gl.py), so each back-end renders in its
own subprocess. EGL is made to fail the way a machine without a working EGL driver does: libglvnd finds no
vendor library (``__EGL_VENDOR_LIBRARY_FILENAMES`` naming a missing file), so eglGetDisplay has no device.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

from tfservo.core.types import Intrinsics
from tfservo.laws import sensor
from tfservo.parts.worlds import gl

NO_EGL = {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/tfservo-no-egl-vendor.json"}

#: Poses (g = g_rm, xi) whose frames both back-ends render: the reference, the Fig. 4 start, and three more,
#: markers 2.3 to 4.3 m away.
POSES = [(0, 0, 0, 0), (-1.0, 0.6, 0.3, 0.0), (-0.5, -0.4, -0.2, 0.15), (0.8, 0.3, 0.1, -0.2), (-1.5, 0.0, 0.0, 0.6)]

RENDER = """
import json, os, sys
import numpy as np
from tfservo.core.types import Intrinsics
from tfservo.laws import sensor
from tfservo.parts.motion import SegmentsMotion
from tfservo.parts.vision import detect_markers
from tfservo.parts.worlds.mujoco_world import MujocoWorld
geom, intr = sensor.Geometry(), Intrinsics(640, 480, 90.0)
w = MujocoWorld(geom, intr, SegmentsMotion(()), {"settle_s": 0.1})
frames = []
for gx, gy, th, xi in json.loads(sys.argv[1]):
    w.reset(np.zeros(3), np.array([gx, gy, th]), xi)
    image = w.render()
    det = detect_markers(image, fx=intr.fx)
    frames.append({"uv": np.where(det.valid[:, None], det.uv, -1.0).tolist(), "valid": det.valid.tolist(),
                   "marker_px": int((image.max(-1) > 0).sum())})
from OpenGL import GL
renderer = GL.glGetString(GL.GL_RENDERER).decode()
w.close()
print(json.dumps({"backend": os.environ["MUJOCO_GL"], "renderer": renderer, "frames": frames}))
"""


def _env(backend: str | None, extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    if backend is not None:
        env["MUJOCO_GL"] = env["PYOPENGL_PLATFORM"] = backend
    return env | (extra or {})


def _require(backend: str) -> None:
    why = gl.probe_backend(backend)
    if why is not None:
        pytest.skip(f"{backend.upper()} unavailable here ({why}); install {gl.SYSTEM_LIBRARIES[backend]}")


def _render(backend: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", RENDER, json.dumps(POSES)],
        env=_env(backend),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_egl_and_osmesa_detect_the_same_markers():
    """The same frames through EGL and OSMesa give the same valid markers, centroids within 1 / (pi r) px.

    Both rasterise by the same OpenGL rules (pixel centres at +0.5, no multisampling, self-lit markers of pure
    colour), so they may differ only on pixels whose centre lies on a marker's edge; each such pixel moves the
    weighted centroid of a disk of radius r [px] (area pi r^2, the pixel at most r from the centroid) by at most
    1 / (pi r) px. r is the smallest marker image of the frames (3 cm at 4.3 m, f_x = 320 px: 2.2 px, bound
    0.14 px). Mesa's llvmpipe behind both (a machine without a GPU) gives identical images.
    """
    _require("egl")
    _require("osmesa")
    egl, osm = _render("egl"), _render("osmesa")
    assert (egl["backend"], osm["backend"]) == ("egl", "osmesa")
    geom, intr = sensor.Geometry(), Intrinsics(640, 480, 90.0)
    r_min = math.inf
    for g in POSES:
        cam = geom.g_ts(np.array(g[:3], dtype=float), g[3])[:2]
        far = float(np.max(np.linalg.norm(geom.points_t - cam, axis=1)))
        r_min = min(r_min, intr.fx * sensor.DEFAULT_MARKER_RADIUS_M / math.sqrt(far**2 - 0.03**2))
    bound = 1.0 / (math.pi * r_min)
    assert 0.1 < bound < 0.2
    worst = 0.0
    for k, (a, b) in enumerate(zip(egl["frames"], osm["frames"], strict=True)):
        assert a["valid"] == b["valid"] == [True, True, True], f"frame {k}: {a['valid']} vs {b['valid']}"
        assert a["marker_px"] > 0 and abs(a["marker_px"] - b["marker_px"]) <= 0.02 * a["marker_px"], k
        worst = max(worst, float(np.max(np.abs(np.array(a["uv"]) - np.array(b["uv"])))))
    assert worst <= bound, f"EGL ({egl['renderer']}) and OSMesa ({osm['renderer']}) differ by {worst:.3f} px"


def _setup_gl(extra: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(ROOT / "scripts" / "setup-gl"), sys.executable],
        env=_env(None, {"TFSERVO_SETUP_APT": "0"} | extra),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_setup_falls_back_to_osmesa_when_egl_fails():
    """scripts/setup-gl (run by scripts/setup) with EGL failing: it reports the OSMesa fallback, exit 0; and the
    run-time selection of tfservo.parts.worlds.gl makes the same choice with the real probes."""
    _require("osmesa")
    env = _env(None, NO_EGL)
    proc = _setup_gl(NO_EGL)
    assert proc.returncode == 0, proc.stderr
    assert "off-screen rendering OK (OSMesa fallback; EGL unavailable)" in proc.stdout, proc.stdout
    chosen = subprocess.run(
        [sys.executable, "-c", "from tfservo.parts.worlds.gl import select_backend; print(select_backend())"],
        env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert chosen.stdout.strip().splitlines()[-1] == "osmesa", chosen.stderr


def test_setup_uses_egl_when_it_works():
    _require("egl")
    proc = _setup_gl({})
    assert proc.returncode == 0, proc.stderr
    assert "off-screen rendering OK (EGL" in proc.stdout
