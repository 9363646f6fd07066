"""[kinect]: the upward Kinect's capture settings (declared next to the driver).

Camera geometry and the disparity model live in ``[camera]``
(:mod:`edgeloc.runtime.settings.robot`); this section only says how to capture.
"""

from __future__ import annotations

from edgeloc.drivers.kinect import KinectSettings

SECTIONS = (KinectSettings,)
