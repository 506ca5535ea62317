"""Off-screen OpenGL backend selection for MuJoCo rendering.

MuJoCo's Python bindings read ``MUJOCO_GL`` once, when ``import mujoco`` runs, and bind the rendering context
class then; a wrong or missing value cannot be fixed later in the same process. So :func:`configure` must run
before the first ``import mujoco``: ``tfservo.parts.worlds.mujoco_world.load_mujoco()`` calls it (not strict) just
before
importing mujoco lazily, the first time a world or model is built (importing that module does neither), and
``MujocoWorld.render`` calls it again, strict. It

1. respects a ``MUJOCO_GL`` the user set (no probing);
2. otherwise tries ``egl`` then ``osmesa``, each in a short subprocess that imports mujoco with that
   backend and creates a 16x16 context plus an ``MjrContext`` (a crash or hang there cannot take this process
   down), and exports the first that works as ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for child processes;
3. raises :class:`GLBackendError` naming the missing system libraries if neither works.

This module does not import mujoco itself.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterable, MutableMapping

#: Backends tried in order when MUJOCO_GL is unset: EGL (GPU or Mesa software), then OSMesa (software).
DEFAULT_BACKENDS: tuple[str, ...] = ("egl", "osmesa")

#: The Debian/Ubuntu packages each backend needs.
SYSTEM_LIBRARIES: dict[str, str] = {
    "egl": "libegl1 + libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}

_PROBE_TIMEOUT_S = 60.0

_PROBE_SCRIPT = """
import os, sys
backend = sys.argv[1]
os.environ["MUJOCO_GL"] = backend
os.environ["PYOPENGL_PLATFORM"] = backend
import mujoco
ctx = mujoco.GLContext(16, 16)
ctx.make_current()
model = mujoco.MjModel.from_xml_string("<mujoco/>")
mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
ctx.free()
"""


class GLBackendError(RuntimeError):
    """No off-screen OpenGL backend works for MuJoCo rendering."""


def probe_backend(backend: str, timeout_s: float = _PROBE_TIMEOUT_S) -> str | None:
    """Try ``backend`` in a subprocess; return None if it renders, else a one-line reason."""
    env = dict(os.environ)
    env.pop("MUJOCO_GL", None)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT, backend],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return f"context creation did not finish within {timeout_s:.0f} s"
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in (proc.stderr or proc.stdout).splitlines() if ln.strip()]
    return lines[-1] if lines else f"probe exited with status {proc.returncode}"


def error_message(failures: dict[str, str]) -> str:
    """The message raised when every backend failed; ``failures`` maps backend -> reason."""
    tried = "; ".join(f"{b}: {why}" for b, why in failures.items()) or "none tried"
    needs = ", or ".join(f"{SYSTEM_LIBRARIES.get(b, '?')} for {b.upper()}" for b in failures)
    return (
        "No off-screen OpenGL backend works for MuJoCo rendering (" + tried + "). "
        f"Install the system libraries ({needs}; e.g. `apt-get install libegl1 libgl1-mesa-dri` "
        "or `apt-get install libosmesa6`), or set MUJOCO_GL to a backend that works here."
    )


def select_backend(
    candidates: Iterable[str] = DEFAULT_BACKENDS,
    probe: Callable[[str], str | None] = probe_backend,
    environ: MutableMapping[str, str] | None = None,
) -> str:
    """Choose the MuJoCo GL backend, export it to ``environ`` and return its name (see module docstring).

    ``probe(backend)`` returns None when the backend works, else the reason; ``environ`` defaults to
    os.environ.
    """
    env = os.environ if environ is None else environ
    user = env.get("MUJOCO_GL", "").strip()
    if user:
        return user
    failures: dict[str, str] = {}
    for backend in candidates:
        reason = probe(backend)
        if reason is None:
            env["MUJOCO_GL"] = backend
            env.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
        failures[backend] = reason
    raise GLBackendError(error_message(failures))


def configure(strict: bool = True) -> str | None:
    """Make sure MUJOCO_GL is set before mujoco is imported; return the backend in effect.

    Cheap once MUJOCO_GL is set (it is exported after the first successful probe). With ``strict`` False,
    failures return None instead of raising (physics without rendering needs no GL); with ``strict`` True, no
    working backend, or mujoco imported earlier without MUJOCO_GL (its bindings then bound GLFW, which needs a
    display), raise :class:`GLBackendError`.
    """
    if os.environ.get("MUJOCO_GL", "").strip():
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        if not strict:
            return None
        raise GLBackendError(
            "mujoco was imported before tfservo.parts.worlds.gl.configure() chose an off-screen backend; import "
            "it through tfservo.parts.worlds.mujoco_world.load_mujoco() (or call "
            "tfservo.parts.worlds.gl.configure() first), or set MUJOCO_GL=egl (or osmesa) in the environment."
        )
    try:
        return select_backend()
    except GLBackendError:
        if strict:
            raise
        return None
