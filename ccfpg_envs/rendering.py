"""A tiny NumPy rasteriser for top-down frames: filled discs and thin rings on an RGB canvas.

Drawing with NumPy keeps ``render_mode="rgb_array"`` free of a windowing library (pygame), so
frames can be made on headless machines and in tests.
"""

from __future__ import annotations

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
