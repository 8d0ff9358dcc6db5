"""Frames on headless machines: a tiny NumPy rasteriser, and MuJoCo's offscreen OpenGL backend.

Drawing with NumPy keeps predator-prey's ``render_mode="rgb_array"`` free of a windowing library
(pygame), so frames can be made on headless machines and in tests. MuJoCo needs OpenGL;
:func:`choose_offscreen_gl` picks a backend that works without a display.
"""

from __future__ import annotations

import ctypes
import os
import sys

import numpy as np

BACKGROUND = np.array([255, 255, 255], dtype=np.uint8)


class Canvas:
    """An RGB frame mapping world coordinates in ``[-extent, extent]^2`` to pixels (y up).

    :param size: width and height of the frame in pixels
    :param extent: half-width of the square world window shown
    """

    def __init__(self, size: int, extent: float) -> None:
        self.size = size
        self.scale = size / (2.0 * extent)
        self.extent = extent
        self.frame = np.empty((size, size, 3), dtype=np.uint8)
        self.frame[:] = BACKGROUND
        self._rows, self._cols = np.mgrid[0:size, 0:size]

    def _pixel_distance(self, x: float, y: float) -> np.ndarray:
        col = (x + self.extent) * self.scale
        row = (self.extent - y) * self.scale
        return np.hypot(self._rows + 0.5 - row, self._cols + 0.5 - col)

    def disc(self, x: float, y: float, radius: float, color: tuple[int, int, int]) -> None:
        """Fill a disc of world radius ``radius`` centred at ``(x, y)``."""
        inside = self._pixel_distance(x, y) <= max(radius * self.scale, 1.0)
        self.frame[inside] = color

    def ring(self, x: float, y: float, radius: float, color: tuple[int, int, int], width_px: float = 1.0) -> None:
        """Draw a circle outline of world radius ``radius`` centred at ``(x, y)``."""
        on_ring = np.abs(self._pixel_distance(x, y) - radius * self.scale) <= width_px / 2.0
        self.frame[on_ring] = color


def display_available() -> bool:
    """Whether a window can be opened (a display server on Linux; always assumed elsewhere)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class HumanWindow:
    """Shows RGB frames in a matplotlib window, for ``render_mode="human"``."""

    def __init__(self, title: str) -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        self._figure, axes = plt.subplots(num=title)
        axes.set_axis_off()
        self._image = None
        self._axes = axes

    def show(self, frame: np.ndarray, fps: float) -> None:
        if self._image is None:
            self._image = self._axes.imshow(frame)
            self._plt.show(block=False)
        else:
            self._image.set_data(frame)
        self._plt.pause(1.0 / fps)

    def close(self) -> None:
        self._plt.close(self._figure)


#: Debian (and Ubuntu) packages of each offscreen OpenGL backend MuJoCo can render with on the CPU.
#: EGL: glvnd's ``libEGL.so.1``, Mesa's EGL vendor library and software rasteriser (llvmpipe), and
#: ``libOpenGL.so.0``, the library PyOpenGL binds GL through. OSMesa: Mesa's ``libOSMesa``.
OFFSCREEN_GL_PACKAGES: dict[str, tuple[str, ...]] = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}
# Per backend, the libraries PyOpenGL loads for it (``lib<name>.so``): every group needs one of its names.
_BACKEND_LIBRARIES: dict[str, tuple[tuple[str, ...], ...]] = {
    "egl": (("EGL",), ("OpenGL", "GL")),
    "osmesa": (("OSMesa",),),
}
_chosen_backend: str | None = None


def _loadable(name: str) -> bool:
    """Whether ``lib<name>.so`` loads under one of the file names PyOpenGL tries for it."""
    # the same names, in the same order, as PyOpenGL's loader: a probe that agrees with it
    for filename in [f"lib{name}.so", *(f"lib{name}.so.{version}" for version in range(9, -1, -1))]:
        try:
            ctypes.CDLL(filename)
        except OSError:
            continue
        return True
    return False


def offscreen_gl_available(backend: str) -> bool:
    """Whether the libraries of MuJoCo's ``backend`` (``"egl"`` or ``"osmesa"``) load on this machine."""
    return all(any(_loadable(name) for name in group) for group in _BACKEND_LIBRARIES[backend])


def offscreen_gl_install_hint() -> str:
    """The Debian packages that provide each offscreen backend, as one sentence."""
    egl, osmesa = (" ".join(OFFSCREEN_GL_PACKAGES[backend]) for backend in ("egl", "osmesa"))
    return f"on Debian or Ubuntu, install EGL with `apt-get install {egl}` or OSMesa with `apt-get install {osmesa}`"


def choose_offscreen_gl() -> str | None:
    """Choose MuJoCo's offscreen OpenGL backend, ``MUJOCO_GL``, where nobody else has.

    Left without ``MUJOCO_GL``, Gymnasium's MuJoCo renderer tries GLFW first, which needs a
    display: on a headless machine GLFW prints errors but raises none, so Gymnasium never moves on
    to EGL, and the render fails for want of a GL context.
    On Linux with no display (``DISPLAY``, ``WAYLAND_DISPLAY``) and no ``MUJOCO_GL``, this sets
    ``MUJOCO_GL`` to ``"egl"``, else ``"osmesa"``, whichever's libraries load; a
    ``PYOPENGL_PLATFORM`` of ``egl`` or ``osmesa`` (which MuJoCo's context must match) restricts
    the choice to it. The variable is process-wide, so subprocess workers inherit the choice.

    Gymnasium reads ``MUJOCO_GL`` when it creates its renderer, on an env's first ``render()``, and
    PyOpenGL (whose platform MuJoCo's EGL and OSMesa contexts set) is first imported then; calling
    this before the env is made is early enough. Only ``mujoco.GLContext``, which Gymnasium does not
    use, is fixed earlier, at ``import mujoco``.

    :return: the backend ``ccfpg_envs`` chose (in this call or an earlier one), or ``None`` where the
        choice is the user's, the display's or the platform's
    :raise RuntimeError: no display, and neither backend's libraries installed; the message names
        the packages to install
    """
    global _chosen_backend
    if os.environ.get("MUJOCO_GL"):
        return _chosen_backend if os.environ["MUJOCO_GL"] == _chosen_backend else None
    if display_available():
        return None
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform and platform not in OFFSCREEN_GL_PACKAGES:
        return None  # PyOpenGL set up for another platform by the user: their choice to complete
    for backend in [platform] if platform else OFFSCREEN_GL_PACKAGES:
        if offscreen_gl_available(backend):
            os.environ["MUJOCO_GL"] = _chosen_backend = backend
            return backend
    if platform:
        missing = f"PYOPENGL_PLATFORM={platform} asks for {platform}, whose libraries do not load"
    else:
        missing = "neither EGL (libEGL with libOpenGL or libGL) nor OSMesa (libOSMesa) loads"
    raise RuntimeError(
        f"MuJoCo cannot render offscreen: no display is set (DISPLAY, WAYLAND_DISPLAY) and {missing}; "
        f"{offscreen_gl_install_hint()}, or set MUJOCO_GL to a backend that works here"
    )


def offscreen_gl_failure(backend: str, error: BaseException) -> str:
    """Why a render with the automatically chosen ``backend`` failed, and which packages supply it."""
    reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    packages = " ".join(OFFSCREEN_GL_PACKAGES[backend])
    return (
        f"MuJoCo could not render offscreen with MUJOCO_GL={backend} ({reason}); on Debian or Ubuntu, "
        f"`apt-get install {packages}` provides it, or set MUJOCO_GL to a backend that works here"
    )
