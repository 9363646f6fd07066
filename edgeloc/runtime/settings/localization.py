"""[amcl], [fusion], [kalman], [map]: the localizer's configuration.

The parameter classes live next to the code that uses them (``edgeloc.core``); this
module registers them with the loader and adds the map file.
"""

from __future__ import annotations

from dataclasses import dataclass

from edgeloc.core.amcl import AmclParams
from edgeloc.core.fusion import FusionParams
from edgeloc.core.kalman import KalmanParams
from edgeloc.schema import key, section


@section("map", "The occupancy map AMCL localizes in")
@dataclass(frozen=True)
class MapSettings:
    yaml: str = key(
        "/etc/edgeloc/map.yaml",
        "ROS map_server YAML (its image is resolved relative to it)",
    )


SECTIONS = (AmclParams, FusionParams, KalmanParams, MapSettings)
