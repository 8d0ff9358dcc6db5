"""Space helpers shared by the environments."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

FLOAT32_MAX = float(np.finfo(np.float32).max)


def unbounded_box(shape: tuple[int, ...]) -> spaces.Box:
    """A float32 Box for quantities without natural bounds.

    Its bounds are the float32 extremes rather than infinities: every finite float32 value lies
    inside, and the Gymnasium, SB3 and PettingZoo checkers accept it without a warning.
    """
    return spaces.Box(-FLOAT32_MAX, FLOAT32_MAX, shape, np.float32)
