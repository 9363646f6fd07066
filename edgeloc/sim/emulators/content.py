"""What a simulated laser sees: range sources for the laser emulators.

A :data:`RangeSource` is any callable ``source(now, angles) -> ranges``: for the time
``now`` (seconds) and an array of beam angles (radians in the sensor frame: 0 straight
ahead, counter-clockwise positive), the ranges in metres, NaN where the beam has no
return. Emulators ask for the angles of their current variant, so a source never needs
to know the device. :mod:`edgeloc.sim` provides sources from its world; until one is
given, emulators use :func:`box_room_source`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

RangeSource = Callable[[float, np.ndarray], np.ndarray]

DEFAULT_ROOM = (8.0, 5.0)
DEFAULT_POSE = (1.0, 0.5, 0.3)


def box_room_ranges(
    angles: np.ndarray,
    pose: tuple[float, float, float] = DEFAULT_POSE,
    size: tuple[float, float] = DEFAULT_ROOM,
) -> np.ndarray:
    """Ranges from ``pose`` (x, y, yaw in the room frame) to the walls of a ``w × h`` room.

    The room is centred on the origin, axis-aligned; the sensor must be inside it.
    Vectorised ray–rectangle intersection, float64 metres.
    """
    x, y, yaw = pose
    half_w, half_h = size[0] / 2, size[1] / 2
    if not (abs(x) < half_w and abs(y) < half_h):
        raise ValueError(f"pose {pose} is outside the {size[0]} x {size[1]} m room")
    theta = yaw + np.asarray(angles, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (half_w - x) / c, np.where(c < 0, (-half_w - x) / c, np.inf))
        ty = np.where(s > 0, (half_h - y) / s, np.where(s < 0, (-half_h - y) / s, np.inf))
    return np.minimum(tx, ty)


def box_room_source(
    pose: tuple[float, float, float] = DEFAULT_POSE,
    size: tuple[float, float] = DEFAULT_ROOM,
    max_range: float = np.inf,
) -> RangeSource:
    """A static :data:`RangeSource`: the box room, NaN beyond ``max_range``."""
    box_room_ranges((0.0,), pose, size)  # fail now on a pose outside the room

    def source(now: float, angles: np.ndarray) -> np.ndarray:
        ranges = box_room_ranges(angles, pose, size)
        return np.where(ranges <= max_range, ranges, np.nan)

    return source
