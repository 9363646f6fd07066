"""``lms200://[name][?options]``: an emulated SICK LMS200 (options: see its make_emulator)."""

from edgeloc.sim.emulators.sick_lms200 import make_emulator
from edgeloc.sim.emulators.urlhandler import emulator_serial_class

Serial = emulator_serial_class("lms200", make_emulator)
