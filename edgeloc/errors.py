"""The one exception tree of edgeloc.

Every error edgeloc raises on purpose is an :class:`EdgelocError`, so a caller can
catch the whole family in one place (the CLI does, to print one clear line)::

    EdgelocError
    ├── ConfigError(ValueError)        bad or contradictory configuration / world file
    ├── LandmarkError(ValueError)      malformed, forged or implausible landmark payload
    ├── MapError(ValueError)           malformed occupancy map
    ├── LogFormatError(ValueError)     malformed recorded log (CARMEN, …)
    └── DeviceError                    anything a device did wrong; carries ``device``
        ├── DeviceUnavailable          missing port, binding, permission, no answer at all
        ├── DeviceTimeout(TimeoutError) the device stopped talking within a deadline
        ├── Disconnected               the device vanished mid-stream (USB unplug, EIO)
        ├── FrameError                 a frame could not be decoded
        │   └── ChecksumError          … because its checksum/CRC is wrong
        └── ProtocolError              the device answered, but not what the protocol says

Raise with ``raise … from exc`` so the root cause stays in the traceback.
"""

from __future__ import annotations


class EdgelocError(Exception):
    """Base of every error edgeloc raises deliberately."""


class ConfigError(EdgelocError, ValueError):
    """Invalid configuration: the message starts with the source and the key path."""


class LandmarkError(EdgelocError, ValueError):
    """A landmark payload or detection that must not move the robot."""


class MapError(EdgelocError, ValueError):
    """An occupancy map that cannot be loaded; the message names the file and key."""


class LogFormatError(EdgelocError, ValueError):
    """A recorded log line that cannot be parsed; the message names file and line."""


class DeviceError(EdgelocError):
    """A device failed. ``device`` names it (e.g. ``"sick /dev/ttyUSB0"``)."""

    def __init__(self, device: str, cause: str) -> None:
        super().__init__(f"{device}: {cause}")
        self.device = device
        self.cause = cause

    def __reduce__(self):  # keep pickling (multiprocessing) working with two args
        return (type(self), (self.device, self.cause))


class DeviceUnavailable(DeviceError):
    """The device cannot be opened or never answered."""


class DeviceTimeout(DeviceError, TimeoutError):
    """The device did not deliver within its deadline."""


class Disconnected(DeviceError):
    """The device went away while in use (unplugged, powered off, port closed)."""


class FrameError(DeviceError):
    """Bytes from the device could not be decoded into a message."""


class ChecksumError(FrameError):
    """A frame arrived whole but its checksum or CRC does not match."""


class ProtocolError(DeviceError):
    """The device answered something the protocol does not allow here."""
