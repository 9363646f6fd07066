"""The live view over real sockets: what it serves and pushes, who may see it and set the
pose, and what bad requests, slow clients and 50 clients at once get."""

from __future__ import annotations

import base64
import math
import os
import selectors
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from edgeloc.clock import SimClock
from edgeloc.core.amcl import AmclSettings
from edgeloc.core.map import OccupancyMap
from edgeloc.errors import ConfigError
from edgeloc.runtime import config
from edgeloc.runtime.localizer import LocalizationStack
from edgeloc.runtime.loop import Loop
from edgeloc.runtime.messages import OdomSample
from edgeloc.runtime.settings.runtime import LoopSettings
from edgeloc.runtime.supervisor import Supervised
from edgeloc.runtime.view import auth
from edgeloc.runtime.view.client import ViewClient
from edgeloc.runtime.view.http import HttpError, parse_head
from edgeloc.runtime.view.server import LiveView, parse_pose_body
from edgeloc.runtime.view.settings import ViewSettings
from edgeloc.runtime.view.snapshot import (
    FrameSnapshot,
    floats_b64,
    particle_subsample,
    thumbnail_message,
)

TOKEN = "correct-horse-battery-staple"
COV = np.diag([0.01, 0.01, 0.001])


class Odometry:
    name = "base"

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.x = 0.0

    def poll(self) -> list[OdomSample]:
        self.x += 0.01
        return [OdomSample(self.clock.now(), np.array([self.x, 0.0, 0.0]))]

    def close(self) -> None:
        pass


class Rig:
    """A loop on a 6 x 6 m room with the view as its observer (port chosen by the OS)."""

    def __init__(self, tmp_path: Path, particles: int = 200, **settings: object) -> None:
        occ = np.zeros((60, 60), dtype=np.int8)
        occ[[0, -1], :] = 100
        occ[:, [0, -1]] = 100
        self.grid = OccupancyMap(occ, 0.1)
        clock = SimClock()
        self.stack = LocalizationStack(
            self.grid,
            AmclSettings(min_particles=particles, max_particles=particles),
            np.random.default_rng(3),
        )
        self.stack.set_pose((2.0, 2.0, 0.0), COV)
        base = Supervised("base", lambda: Odometry(clock), clock, background=False)
        self.settings = ViewSettings(**{"enabled": True, "port": 0, **settings})  # type: ignore[arg-type]
        self.loop = Loop(clock, self.stack, LoopSettings(), base=base)
        self.view = LiveView(self.settings, self.grid, self.loop.pose_requests, state_dir=tmp_path)
        self.loop.observers.append(self.view)
        self.port = self.view.port
        self.poses: dict[float, list[float]] = {}  # every tick's pose, by its loop time

    def tick(self, n: int = 1, pause_s: float = 0.0) -> None:
        for _ in range(n):
            self.loop.tick()
            self.poses[self.loop.record["t"]] = list(self.loop.record["pose"])
            self.loop.rate.wait()
            if pause_s:
                time.sleep(pause_s)

    def close(self) -> None:
        self.loop.close()


@pytest.fixture
def rig(tmp_path):
    made: list[Rig] = []

    def make(**settings: object) -> Rig:
        made.append(Rig(tmp_path, **settings))  # type: ignore[arg-type]
        return made[-1]

    yield make
    for r in made:
        r.close()


def exchange(port: int, data: bytes, *, half_close: bool = True, timeout: float = 5.0) -> bytes:
    """Send ``data``, read the whole answer (the view closes after each response)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(data)
        if half_close:
            s.shutdown(socket.SHUT_WR)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


def request(
    port: int,
    method: str = "GET",
    path: str = "/",
    *,
    body: bytes | None = None,
    headers: dict[str, str] | None = None,
    host: str | None = None,
) -> tuple[int, dict[str, str], bytes]:
    lines = [f"{method} {path} HTTP/1.1", f"Host: {host or f'127.0.0.1:{port}'}"]
    if body is not None:
        lines += ["Content-Type: application/json", f"Content-Length: {len(body)}"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    raw = exchange(port, ("\r\n".join(lines) + "\r\n\r\n").encode() + (body or b""))
    return split(raw)


def split(raw: bytes) -> tuple[int, dict[str, str], bytes]:
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode().split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:])
    return int(lines[0].split(" ")[1]), {k.lower(): v for k, v in headers.items()}, body


def pose_body(x: float = 3.0, y: float = 2.5, yaw: float = 1.0) -> bytes:
    return f'{{"x": {x}, "y": {y}, "yaw": {yaw}}}'.encode()


# ------------------------------------------------------------------ serving


def test_page_map_and_stream_on_loopback(rig):
    import cv2

    r = rig()
    status, headers, page = request(r.port)
    assert status == 200 and headers["content-type"].startswith("text/html")
    assert b"edgeloc live view" in page
    csp = headers["content-security-policy"]
    assert "script-src 'sha256-" in csp and "unsafe-inline" not in csp
    assert headers["cache-control"] == "no-store" and headers["referrer-policy"] == "no-referrer"
    status, headers, png = request(r.port, path="/map.png")
    assert status == 200 and headers["content-type"] == "image/png"
    drawn = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(drawn, r.grid.to_image())  # sent once, as map_server draws it
    r.tick(3)
    assert r.view.counts["state_messages"] == 0  # nobody watching: nothing copied
    client = ViewClient(r.port)
    try:
        assert client.wait("map")
        hello = client.message("map")
        assert hello["width"] == 60 and hello["resolution"] == 0.1 and hello["rate_hz"] == 5.0
        t0 = time.monotonic()
        for _ in range(40):
            r.tick(pause_s=0.02)
        assert client.wait("state", 2)
        elapsed = time.monotonic() - t0
        state = client.message("state")
        assert state["t"] <= r.loop.record["t"] and state["status"]
        # the pose of the tick it was taken at (on a loaded host that may be several ticks
        # back, and the robot drives 1 cm a tick)
        at = min(r.poses, key=lambda t: abs(t - state["t"]))  # the record rounds its time
        assert at == pytest.approx(state["t"], abs=1e-3)
        assert state["pose"] == pytest.approx(r.poses[at], abs=1e-3)
        cloud = np.frombuffer(base64.b64decode(state["particles"]["xy"]), "<f4").reshape(-1, 2)
        assert state["particles"]["n"] == 200 and cloud.shape == (200, 2)
        assert np.abs(cloud - state["pose"][:2]).max() < 0.5
        assert state["devices"] == {"base": "up"} and "pose_resets" in state["counters"]
        # rate_hz of wall time, whatever the loop's rate (40 ticks in about a second)
        assert 2 <= client.counts["state"] <= 5.0 * elapsed + 2
    finally:
        client.close()
    assert r.view.cpu_s() > 0


def test_a_good_pose_resets_the_loop_with_the_start_sigmas(rig):
    r = rig()
    r.tick()
    status, headers, body = request(r.port, "POST", "/pose", body=pose_body(3.0, 2.5, 1.0))
    assert status == 202 and headers["content-type"] == "application/json"
    assert b'"accepted":true' in body
    assert r.loop.counters.pose_resets == 0  # at the next tick, not in the request
    r.tick()
    assert r.loop.record["counters"]["pose_resets"] == 1
    pose, cov = r.stack.pose()
    assert pose[:2] == pytest.approx([3.0, 2.5], abs=0.1) and pose[2] == pytest.approx(1.0, abs=0.1)
    assert math.sqrt(cov[0, 0]) == pytest.approx(0.25, rel=0.3)  # [start] initial_sigma
    assert r.view.counts["poses_accepted"] == 1


def test_the_view_is_off_by_default_and_make_observers_adds_it(tmp_path):
    from edgeloc.runtime.factory import make_observers
    from edgeloc.runtime.telemetry import PoseRequests

    grid = OccupancyMap(np.zeros((20, 20), dtype=np.int8), 0.1)
    assert not config.defaults().view.enabled
    assert make_observers(config.defaults(), grid, PoseRequests()) == []
    overrides = {"view": {"enabled": True, "port": 0}, "state": {"directory": str(tmp_path)}}
    cfg = config.load(None, environ={}, system_path=None, overrides=overrides)
    (view,) = make_observers(cfg, grid, PoseRequests())
    try:
        assert isinstance(view, LiveView) and view.url == f"http://127.0.0.1:{view.port}/"
    finally:
        view.close()
        view.close()  # idempotent


def test_a_busy_port_fails_naming_it(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        grid = OccupancyMap(np.zeros((20, 20), dtype=np.int8), 0.1)
        from edgeloc.runtime.telemetry import PoseRequests

        with pytest.raises(ConfigError, match=rf"\[view\] cannot listen on 127.0.0.1:{port}"):
            LiveView(ViewSettings(port=port), grid, PoseRequests(), state_dir=tmp_path)


# ------------------------------------------------------------------ who may


def test_without_a_token_only_the_loopback_host_is_answered(rig):
    r = rig()
    assert request(r.port, host=f"localhost:{r.port}")[0] == 200
    status, _, body = request(r.port, host="attacker.example")  # DNS rebinding
    assert status == 403 and b"Host" in body
    status, _, _ = request(r.port, "POST", "/pose", body=pose_body(), host="attacker.example")
    assert status == 403 and r.loop.pose_requests.counts()["accepted"] == 0
    cross = {"Origin": "http://attacker.example"}
    assert request(r.port, "POST", "/pose", body=pose_body(), headers=cross)[0] == 403
    assert r.loop.pose_requests.counts()["accepted"] == 0


def test_with_a_token_viewing_and_setting_the_pose_need_it(rig):
    r = rig(token=TOKEN)
    assert r.view.url.endswith(f"/?token={TOKEN}")
    for path in ("/", "/map.png", "/events"):
        status, headers, body = request(r.port, path=path)
        assert status == 401 and headers["www-authenticate"] == "Bearer", path
        assert body == b"401 token required\n"
        assert request(r.port, path=path + "?token=wrong-token-wrong-token")[0] == 403
    assert request(r.port, path=f"/?token={TOKEN}")[0] == 200
    assert request(r.port, headers={"Authorization": f"Bearer {TOKEN}"})[0] == 200
    assert request(r.port, headers={"X-Edgeloc-Token": TOKEN})[0] == 200
    assert request(r.port, headers={"Authorization": f"Basic {TOKEN}"})[0] == 401
    assert request(r.port, host="anything.example", path=f"/?token={TOKEN}")[0] == 200
    assert request(r.port, "POST", "/pose", body=pose_body())[0] == 401
    bad = {"Authorization": "Bearer nope-nope-nope-nope"}
    assert request(r.port, "POST", "/pose", body=pose_body(), headers=bad)[0] == 403
    assert r.loop.pose_requests.counts()["accepted"] == 0
    ok = {"Authorization": f"Bearer {TOKEN}"}
    assert request(r.port, "POST", "/pose", body=pose_body(), headers=ok)[0] == 202
    stranger = ViewClient(r.port, token="wrong-token-wrong-token")
    friend = ViewClient(r.port, token=TOKEN)
    try:
        for _ in range(20):
            r.tick(pause_s=0.02)
        assert friend.wait("state")
        assert stranger.status == 403 and not stranger.counts
    finally:
        stranger.close()
        friend.close()


def test_any_other_bind_address_gets_a_generated_token_in_the_state_directory(tmp_path):
    assert auth.resolve_token(ViewSettings(), tmp_path) is None  # loopback
    assert auth.resolve_token(ViewSettings(token=TOKEN), tmp_path) == TOKEN
    state = tmp_path / "state"
    token = auth.resolve_token(ViewSettings(bind="0.0.0.0"), state)
    path = state / auth.TOKEN_FILE
    assert token and len(token) >= 32 and path.stat().st_mode & 0o777 == 0o600
    assert auth.resolve_token(ViewSettings(bind="::"), state) == token  # reused
    assert auth.resolve_token(ViewSettings(bind="0.0.0.0", token=TOKEN), state) == TOKEN
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        auth.resolve_token(ViewSettings(bind="0.0.0.0"), state)
    path.write_text("short\n")
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match="does not hold a token"):
        auth.resolve_token(ViewSettings(bind="0.0.0.0"), state)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"bind": "example.com"}, "not an IP address"),
        ({"token": "short"}, "16-128"),
        ({"token": "has spaces in it, sixteen+"}, "16-128"),
        ({"port": 70000}, "maximum"),
        ({"rate_hz": 100.0}, "maximum"),
    ],
)
def test_bad_view_settings_are_config_errors(values, message):
    with pytest.raises(ConfigError, match=message):
        config.load(None, environ={}, system_path=None, overrides={"view": values})


# ------------------------------------------------------------------ bad requests


def head(path: str, port_line: str = "Host: 127.0.0.1:{port}", *extra: str) -> str:
    return "\r\n".join([path, port_line, *extra, "", ""])


BAD_REQUESTS = [
    (head("GET /nope HTTP/1.1"), 404),
    (head("GET /../../etc/passwd HTTP/1.1"), 404),
    (head("DELETE / HTTP/1.1"), 405),
    (head("GET /pose HTTP/1.1"), 405),
    (head("POST /events HTTP/1.1", "Host: 127.0.0.1:{port}", "Content-Length: 0"), 405),
    (head("GET http://example.com/ HTTP/1.1"), 400),
    (head("GET / HTTP/2.0"), 400),
    (head("get / HTTP/1.1"), 400),
    (head("GET /"), 400),
    ("\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03\r\n\r\n", 400),  # a TLS hello
    (head("GET / HTTP/1.1", "Host: 127.0.0.1:{port}", "X-Big: " + "a" * 9000), 431),
    (head("GET / HTTP/1.1", "Host: 127.0.0.1:{port}", "Host: 127.0.0.1:{port}"), 400),
    (head("GET / HTTP/1.1", "Host: 127.0.0.1:{port}", " folded: header"), 400),
    (head("GET / HTTP/1.1", "Host: 127.0.0.1:{port}", "Content-Length: 3") + "abc", 400),
    (head("GET /?" + "&".join(f"k{i}=1" for i in range(40)) + " HTTP/1.1"), 400),
    (head("GET /?token=a&token=b HTTP/1.1"), 400),
    ("GET / HTTP/1.1\r\nHost: caf\xe9\r\n\r\n", 400),
]


def post(body: bytes | str, *headers: str, content_type: str = "application/json") -> str:
    data = body.encode() if isinstance(body, str) else body
    lines = ["POST /pose HTTP/1.1", "Host: 127.0.0.1:{port}", *headers]
    if content_type:
        lines.append(f"Content-Type: {content_type}")
    return "\r\n".join([*lines, f"Content-Length: {len(data)}", "", ""]) + data.decode("latin-1")


BAD_POSES = [
    (post('{"x": 1, "y": 1, "yaw": 0}', content_type=""), 415),
    (post('{"x": 1, "y": 1, "yaw": 0}', content_type="text/plain"), 415),
    (
        "POST /pose HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n\r\n",
        411,
    ),
    (post("{}", "Transfer-Encoding: chunked"), 411),
    (
        "POST /pose HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
        "Content-Length: 5000\r\n\r\n" + "x" * 5000,
        413,
    ),
    (
        "POST /pose HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
        "Content-Length: -1\r\n\r\n",
        400,
    ),
    (post("{"), 400),
    (post("\xff\xfe"), 400),
    (post("[" * 100000), 413),
    (post("[1, 2, 3]"), 400),
    (post('{"x": 1, "y": 2}'), 400),
    (post('{"x": 1, "y": 2, "yaw": 0, "sigma": 9}'), 400),
    (post('{"x": "1", "y": 2, "yaw": 0}'), 400),
    (post('{"x": true, "y": 2, "yaw": 0}'), 400),
    (post('{"x": NaN, "y": 2, "yaw": 0}'), 400),
    (post('{"x": Infinity, "y": 2, "yaw": 0}'), 400),
    (post('{"x": 1e999, "y": 2, "yaw": 0}'), 400),
    (post('{"x": 1' + "0" * 400 + ', "y": 2, "yaw": 0}'), 400),
    (post('{"x": 100.0, "y": 2, "yaw": 0}'), 422),  # off the map
    (post('{"x": -0.5, "y": 2, "yaw": 0}'), 422),
    (post('{"x": 1, "y": 1, "yaw": 0}', "Origin: http://attacker.example"), 403),
]


@pytest.mark.parametrize(("raw", "status"), BAD_REQUESTS + BAD_POSES)
def test_bad_requests_get_a_4xx_status_a_one_line_reason_and_nothing_else(rig, raw, status):
    r = rig()
    r.tick()
    before = r.stack.pose()[0].copy()
    answer = exchange(r.port, raw.replace("{port}", str(r.port)).encode("latin-1"))
    got, headers, body = split(answer)
    assert got == status, body
    assert headers["content-type"] == "text/plain; charset=utf-8"
    assert body.startswith(f"{status} ".encode()) and body.endswith(b"\n")
    assert body.count(b"\n") == 1 and b"Traceback" not in body and len(body) < 120
    assert r.loop.pose_requests.counts() == {"accepted": 0, "refused": 0, "superseded": 0}
    r.tick()
    assert r.loop.counters.pose_resets == 0
    assert r.stack.pose()[0][:2] == pytest.approx(before[:2] + np.array([0.01, 0.0]), abs=0.02)
    assert request(r.port)[0] == 200  # and the view still serves


def test_a_request_that_never_finishes_gets_408(rig):
    r = rig(request_timeout_s=0.3)
    for raw in (
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n",  # no blank line
        f"POST /pose HTTP/1.1\r\nHost: 127.0.0.1:{r.port}\r\nContent-Type: application/json"
        "\r\nContent-Length: 40\r\n\r\n{".encode(),  # a body that stops
    ):
        t0 = time.monotonic()
        status, _, body = split(exchange(r.port, raw, half_close=False))
        assert status == 408 and time.monotonic() - t0 < 3.0, body
    # a body cut short by the client closing
    cut = f"POST /pose HTTP/1.1\r\nHost: 127.0.0.1:{r.port}\r\nContent-Type: application/json"
    assert split(exchange(r.port, (cut + "\r\nContent-Length: 40\r\n\r\n{").encode()))[0] == 400
    assert r.loop.pose_requests.counts()["accepted"] == 0


def test_pose_bodies_and_heads_parse_strictly():
    assert parse_pose_body(b'{"x": 1, "y": -2.5, "yaw": 3}') == (1.0, -2.5, 3.0)
    for body in (b"", b"null", b'{"x": 1, "y": 2, "yaw": null}', b'{"x": 1, "x": 2}'):
        with pytest.raises(HttpError) as err:
            parse_pose_body(body)
        assert err.value.status == 400
    req = parse_head(b"GET /events?token=abc HTTP/1.1\r\nHost: h\r\nX-A: b\r\n\r\n")
    assert (req.method, req.path, req.query, req.header("x-a")) == (
        "GET",
        "/events",
        {"token": "abc"},
        "b",
    )


# ------------------------------------------------------------------ many and slow clients


def open_streams(port: int, n: int) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        s.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
        s.setblocking(False)
        socks.append(s)
    return socks


@pytest.mark.parametrize("max_clients", [16, 50])
def test_fifty_clients_at_once_get_updates_or_a_clean_503(rig, max_clients):
    r = rig(max_clients=max_clients)
    threads = threading.active_count()
    socks = open_streams(r.port, 50)
    received = {s: b"" for s in socks}
    sel = selectors.DefaultSelector()
    for s in socks:
        sel.register(s, selectors.EVENT_READ)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            r.tick()
            for key, _ in sel.select(timeout=0.02):
                try:
                    chunk = key.fileobj.recv(65536)
                except BlockingIOError:
                    continue
                received[key.fileobj] += chunk
                if not chunk:
                    sel.unregister(key.fileobj)
            streaming = [d for d in received.values() if d.startswith(b"HTTP/1.1 200")]
            if len(streaming) == min(50, max_clients) and all(
                d.count(b"event: state") >= 2 for d in streaming
            ):
                break
            assert threading.active_count() == threads  # one thread serves them all
        answers = list(received.values())
        ok = [d for d in answers if d.startswith(b"HTTP/1.1 200")]
        busy = [d for d in answers if d.startswith(b"HTTP/1.1 503")]
        assert len(ok) == min(50, max_clients) and len(ok) + len(busy) == 50
        assert all(d.count(b"event: state") >= 2 for d in ok)
        for d in busy:
            _, headers, body = split(d)
            assert headers["retry-after"] == "5" and body.startswith(b"503 too many")
        assert r.view.viewers == len(ok)
    finally:
        sel.close()
        for s in socks:
            s.close()
    deadline = time.monotonic() + 5.0
    while r.view.viewers and time.monotonic() < deadline:
        time.sleep(0.01)
    assert r.view.viewers == 0


def test_a_slow_client_misses_frames_and_a_stalled_one_is_dropped(rig):
    # 5000 particles at 20 Hz: about 1 MB/s that the stalled client does not take
    r = rig(particles=5000, rate_hz=20.0, client_timeout_s=0.5, max_particles=20000)
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # never reads either
    stalled.connect(("127.0.0.1", r.port))
    stalled.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{r.port}\r\n\r\n".encode())
    healthy = ViewClient(r.port)
    try:
        deadline = time.monotonic() + 15.0
        while r.view.counts["streams_stalled"] == 0 and time.monotonic() < deadline:
            r.tick(pause_s=0.01)
        assert r.view.counts["streams_stalled"] == 1  # dropped after client_timeout_s
        assert r.view.counts["frames_dropped"] > 0  # while it stalled, only the newest waited
        before = healthy.counts["state"]
        r.tick(5, pause_s=0.06)
        assert healthy.wait("state", before + 2)  # the other browser was never held back
        assert r.view.viewers == 1
    finally:
        healthy.close()
        stalled.close()


# ------------------------------------------------------------------ a real run's messages


def test_a_simulated_run_pushes_scans_fixes_and_thumbnails(tmp_path):
    import cv2
    from fakes.worlds import SMALL_WORLD

    from edgeloc.core.geometry import se2_apply
    from edgeloc.core.sensor_model import RangeScan, beam_endpoints
    from edgeloc.evaluation.simjob import SimOptions, build

    world = tmp_path / "small.toml"
    world.write_text(SMALL_WORLD)
    overrides = {"view": {"enabled": True, "port": 0, "thumbnail_hz": 10.0}}
    cfg = config.load(None, environ={}, system_path=None, overrides=overrides)
    run = build(cfg, SimOptions(world=str(world)))
    (view,) = run.loop.observers
    grid = run.stack.amcl.grid
    client = ViewClient(view.port)
    try:
        while not (client.counts["thumb"] and (client.message("state") or {}).get("fixes")):
            assert run.scenario.now < 10.0, client.counts
            run.loop.tick()
            run.loop.rate.wait()
            time.sleep(0.01)
        state = client.message("state")
        pose = np.array(state["pose"])
        for scan in state["scans"]:
            ranges = np.frombuffer(base64.b64decode(scan["ranges"]), "<f4").astype(float)
            assert len(ranges) == {"sick": 361, "urg": 682}[scan["device"]]
            rs = RangeScan(ranges, scan["angle_min"], scan["angle_increment"],
                           scan["range_max"], tuple(scan["mount"]), scan["range_min"])  # fmt: skip
            points = se2_apply(pose, beam_endpoints(rs, len(ranges)))
            assert np.median(grid.distance_at(points)) < 0.05  # on the walls, in the map
        _, x, y, _, decision = state["fixes"][-1]
        assert decision in ("confirm", "fuse", "reset") and math.dist((x, y), pose[:2]) < 0.3
        thumb = client.message("thumb")
        assert (thumb["width"], thumb["height"]) == (160, 120)
        jpeg = base64.b64decode(thumb["jpeg"].partition(",")[2])
        assert cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape == (120, 160, 3)
        if thumb["codes"]:
            corners = np.array(thumb["codes"][0]["corners"])
            assert (
                corners.shape == (4, 2) and (corners >= -1).all() and (corners[:, 0] <= 161).all()
            )
    finally:
        client.close()
        run.loop.close()


# ------------------------------------------------------------------ pure parts


def test_message_helpers():
    poses = np.arange(3000 * 3, dtype=float).reshape(3000, 3)
    assert len(particle_subsample(poses, 1000)) == 1000
    assert len(particle_subsample(poses, 5000)) == 3000 and len(particle_subsample(poses, 0)) == 0
    xy = np.array([[1.5, -2.25], [np.nan, 3.0]])
    back = np.frombuffer(base64.b64decode(floats_b64(xy)), "<f4").reshape(2, 2)
    assert back[0].tolist() == [1.5, -2.25] and np.isnan(back[1, 0])
    frame = FrameSnapshot(
        1.0,
        np.zeros((480, 640, 3), np.uint8),
        (("A", np.array([[100.0, 40.0], [200, 40], [200, 140], [100, 140]])),),
        "fuse",
    )
    thumb = thumbnail_message(frame, 160)
    assert (thumb["width"], thumb["height"]) == (160, 120)
    assert thumb["codes"][0]["corners"][0] == [25.0, 10.0] and thumb["decision"] == "fuse"
