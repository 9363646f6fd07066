"""[sim], [sim_base], [sim_odometry]: the simulator's run, robot base and odometry errors.

Declared next to the code that uses them in :mod:`edgeloc.sim`; re-exported here so the
config loader finds them.
"""

from __future__ import annotations

from edgeloc.sim.odometry import OdometryParams
from edgeloc.sim.robot import BaseParams
from edgeloc.sim.scenario import SimParams

SECTIONS = (SimParams, BaseParams, OdometryParams)
