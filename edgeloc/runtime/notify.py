"""systemd's notify protocol (sd_notify(3)) without a dependency.

One datagram per message on the AF_UNIX socket named by ``$NOTIFY_SOCKET`` (a leading ``@``
is the abstract namespace). Outside systemd the variable is unset and every call is a
cheap no-op, so the service code needs no special case.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    """Sends READY/WATCHDOG/STATUS/STOPPING to systemd; errors are logged, never raised.

    The watchdog must be pinged from the loop itself (not a helper thread), so a stalled
    loop really stops the pings and systemd restarts the service.
    """

    def __init__(self, address: str | None = None) -> None:
        self.address = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self._sock: socket.socket | None = None
        self.failures = 0
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        watchdog = bool(usec) and (not pid or pid == str(os.getpid()))
        self.watchdog_interval = int(usec) / 1e6 / 2.0 if watchdog and usec else None

    @property
    def enabled(self) -> bool:
        return bool(self.address)

    def send(self, *fields: str) -> bool:
        if not self.address:
            return False
        addr = self.address
        if addr.startswith("@"):
            addr = "\0" + addr[1:]
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(fields).encode(), addr)
        except OSError as exc:
            self.failures += 1
            log.warning("sd_notify to %s failed: %s", self.address, exc)
            return False
        return True

    def ready(self, status: str = "") -> bool:
        return self.send("READY=1", *(f"STATUS={status}",) if status else ())

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
