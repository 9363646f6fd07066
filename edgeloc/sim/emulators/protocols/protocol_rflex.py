"""``rflex://[name][?options]``: the emulated ATRV-Jr base (see :mod:`..atrv_base`)."""

from edgeloc.sim.emulators.atrv_base import make_emulator
from edgeloc.sim.emulators.urlhandler import emulator_serial_class

Serial = emulator_serial_class("rflex", make_emulator)
