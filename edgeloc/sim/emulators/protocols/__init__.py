"""pyserial URL handler modules (``protocol_<scheme>.py``), one per emulated device.

Listed in ``serial.protocol_handler_packages`` by
:func:`edgeloc.sim.emulators.urlhandler.register_url_handlers`.
"""
