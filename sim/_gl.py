"""Choosing MuJoCo's off-screen OpenGL backend: EGL first, OSMesa as a fallback, a clear error otherwise.

MuJoCo and PyOpenGL read ``MUJOCO_GL`` / ``PYOPENGL_PLATFORM`` once, when ``mujoco`` is first imported,
so the choice must be made before that. With ``MUJOCO_GL`` unset, each candidate is tried in a short
subprocess (a real 8x8 render) and the first that works is put into the environment; with
``MUJOCO_GL`` set, that backend is used as is. Either way a failing backend becomes a ``RuntimeError``
naming the Debian packages that provide it.
"""

from __future__ import annotations

import os
import subprocess
import sys

__all__ = ["select_backend", "import_mujoco", "make_renderer", "gl_error", "BACKEND_PACKAGES"]

#: Debian/Ubuntu packages that provide each backend's libraries.
BACKEND_PACKAGES = {
    "egl": "libegl1 libgl1-mesa-dri",
    "osmesa": "libosmesa6",
}

_PROBE = (
    "import mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8)\n"
    "d = mujoco.MjData(m)\n"
    "mujoco.mj_forward(m, d)\n"
    "r.update_scene(d)\n"
    "r.render()\n"
)

_chosen: str | None = None


def gl_error(tried, detail: str = "") -> RuntimeError:
    """The error raised when no OpenGL backend works (names the packages to install)."""
    pk = " ".join(BACKEND_PACKAGES.get(b, "") for b in tried).split()
    pk = " ".join(dict.fromkeys(pk)) or " ".join(BACKEND_PACKAGES.values())
    msg = (f"no working OpenGL backend for off-screen rendering (tried MUJOCO_GL={', '.join(tried)}); "
           f"install the system packages: sudo apt-get install {pk} "
           f"(or set MUJOCO_GL to a backend that works here)")
    if detail:
        msg += f"\n  last error: {detail.strip().splitlines()[-1] if detail.strip() else detail}"
    return RuntimeError(msg)


def _probe(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend if backend in ("egl", "osmesa") else "")
    if not env["PYOPENGL_PLATFORM"]:
        env.pop("PYOPENGL_PLATFORM")
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                           timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, str(exc)
    return p.returncode == 0, p.stderr


def select_backend(candidates=("egl", "osmesa")) -> str:
    """Make sure ``MUJOCO_GL`` names a backend that renders; return its name.

    Parameters
    ----------
    candidates : sequence of str
        Backends to try in order when ``MUJOCO_GL`` is not set.

    Returns
    -------
    str
        The backend in use.

    Raises
    ------
    RuntimeError
        When none of the candidates renders (the message names the Debian packages to install).

    Notes
    -----
    1. If ``MUJOCO_GL`` is set (the Makefile sets ``egl``), trust it: a broken backend then fails at
       the first ``mujoco.Renderer``, which :func:`make_renderer` turns into the same error.
    2. If ``mujoco``'s GL context module is already imported, the backend is fixed; nothing to do.
    3. Otherwise probe each candidate in a subprocess and export the first that works.
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    if env:
        _chosen = env
        return env
    if "mujoco.rendering.classic.gl_context" in sys.modules:
        _chosen = "default"
        return _chosen
    detail = ""
    for b in candidates:
        ok, detail = _probe(b)
        if ok:
            os.environ["MUJOCO_GL"] = b
            if b in ("egl", "osmesa"):
                os.environ.setdefault("PYOPENGL_PLATFORM", b)
            _chosen = b
            return b
    raise gl_error(list(candidates), detail)


def import_mujoco():
    """``import mujoco`` after :func:`select_backend`; a broken GL backend (``import mujoco`` itself
    fails then, inside PyOpenGL) becomes :func:`gl_error`."""
    select_backend()
    try:
        import mujoco
    except (ImportError, AttributeError, OSError) as exc:
        backend = os.environ.get("MUJOCO_GL", "egl") or "egl"
        raise gl_error([backend], f"{type(exc).__name__}: {exc}") from exc
    return mujoco


def make_renderer(model, height: int, width: int):
    """``mujoco.Renderer(model, height, width)``, with backend failures turned into :func:`gl_error`."""
    mujoco = import_mujoco()

    try:
        return mujoco.Renderer(model, height, width)
    except ValueError:
        raise
    except Exception as exc:  # ImportError, OSError, GLError, RuntimeError ... from the GL stack
        backend = os.environ.get("MUJOCO_GL", "egl") or "egl"
        raise gl_error([backend], f"{type(exc).__name__}: {exc}") from exc
