"""[sim], [sim_base], [sim_odometry]: the simulator's run, robot base and odometry errors.

Declared in :mod:`edgeloc.sim.params` (no simulator imports, so a robot process's config
loader stays light); re-exported here so the config loader finds them.
"""

from __future__ import annotations

from edgeloc.sim.params import BaseParams, OdometryParams, SimParams

SECTIONS = (SimParams, BaseParams, OdometryParams)
