"""Device emulators: the device side of each wire protocol, byte for byte.

* :mod:`.base`: ``DeviceEmulator`` (paced output at the device's baud), ``EmulatedLine``
  (baud mismatch garbling, faults, unplug), ``FaultSpec`` / ``FaultInjector``; how to add one.
* :mod:`.urlhandler`: every emulator as a pyserial URL (``lms200://…``); call
  :func:`~.urlhandler.register_url_handlers` first.
* :mod:`.pty`: ``PtyServer`` serves an emulator on a real pseudo-terminal.
* :mod:`.content`: what laser emulators see (``RangeSource``; the static box room).
* One module per device (``sick_lms200`` …) with ``DEVICE`` and ``make_emulator(options)``.
"""
