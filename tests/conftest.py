"""Suite-wide fixtures: a leak check after every test, and a PTY device helper.

The leak check fails the test that leaves behind a thread it started (daemon or not), a
file descriptor, a :class:`~edgeloc.sim.emulators.pty.PtyServer` or an emulator port still
open, and then cleans up so later tests are not blamed. Mark a test
``@pytest.mark.leaks_ok`` if it must create something that outlives it on purpose.
"""

from __future__ import annotations

import gc
import os
import threading
import time
from collections.abc import Callable, Iterator

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "leaks_ok: skip the thread/fd/port leak check for this test")


def _open_fds() -> dict[int, str]:
    fds = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            fds[int(name)] = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            continue  # the fd listdir itself used, already closed
    return fds


def _open_emulators() -> list[object]:
    from edgeloc.sim.emulators import urlhandler
    from edgeloc.sim.emulators.pty import PtyServer

    return [*PtyServer.open_servers(), *urlhandler.open_ports()]


@pytest.fixture(autouse=True)
def _leak_check(request: pytest.FixtureRequest) -> Iterator[None]:
    if request.node.get_closest_marker("leaks_ok"):
        yield
        return
    threads_before = set(threading.enumerate())
    fds_before = _open_fds()
    emulators_before = {id(e) for e in _open_emulators()}
    yield
    problems = []
    leaked = [e for e in _open_emulators() if id(e) not in emulators_before]
    for item in leaked:
        problems.append(f"left open: {item!r}")
        item.close()  # type: ignore[attr-defined]
    deadline = time.monotonic() + 1.0
    while True:
        new_threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        if not new_threads or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    problems += [f"thread still running: {t.name}" for t in new_threads]

    def new_fds_now() -> dict[int, str]:
        return {
            fd: target
            for fd, target in _open_fds().items()
            if fds_before.get(fd) != target and not target.startswith("/proc/")
        }

    new_fds = new_fds_now()
    if new_fds:  # unreferenced files close on collection: only then is a full gc worth it
        gc.collect()
        new_fds = new_fds_now()
    problems += [f"fd {fd} left open -> {target}" for fd, target in sorted(new_fds.items())]
    from edgeloc.sim.emulators import urlhandler

    urlhandler.forget_devices()
    if problems:
        pytest.fail("resource leak: " + "; ".join(problems), pytrace=False)


@pytest.fixture
def pty_device(tmp_path: object) -> Iterator[Callable[..., object]]:
    """``pty_device(emulator, faults=None, link=False)`` → a running PtyServer, closed after.

    With ``link=True`` the server keeps a symlink in ``tmp_path``; open ``server.port``.
    """
    from pathlib import Path

    from edgeloc.sim.emulators.pty import PtyServer

    servers: list[PtyServer] = []

    def start(emulator: object, faults: object = None, link: bool = False) -> PtyServer:
        link_path = Path(str(tmp_path)) / f"tty{len(servers)}" if link else None
        server = PtyServer(emulator, "test", faults=faults, link=link_path)  # type: ignore[arg-type]
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.close()
