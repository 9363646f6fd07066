"""``urg04lx://[name][?options]``: the Hokuyo URG-04LX emulator as a pyserial port.

Options: see :func:`edgeloc.sim.emulators.hokuyo_urg.make_emulator`, plus the fault keys of
:class:`edgeloc.sim.emulators.base.FaultSpec` (``garble``, ``drop``, ``unplug_after`` …).
"""

from edgeloc.sim.emulators.hokuyo_urg import make_emulator
from edgeloc.sim.emulators.urlhandler import emulator_serial_class

Serial = emulator_serial_class("urg04lx", make_emulator)
