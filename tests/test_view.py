"""The operator's page without a browser: the view document, the board, the server, the settings.

* the view document (app/view.py) from a service state with a real Tracker output: the
  vehicle in the local plane, the camera footprint as core.camera computes it (the
  tilted quadrilateral of the fixed camera), the targets' fixes (bounded, forgotten with
  the target) and predictions, NaN-free JSON;
* the board (adapters/web/board.py): every page gets every document in order, a page
  that does not read is dropped, offering never waits, a full board refuses;
* the server (adapters/web/server.py) on a real socket: /view, the event stream, the
  credentials it requires, a stop that ends open streams and frees the port;
* the [ui] settings: off by default, loopback, credentials required elsewhere.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import socket

import numpy as np
import pytest

from gcs_tracker.clock import ScaledClock
from gcs_tracker.config.settings import load_settings
from gcs_tracker.config.ui_section import make_page, page_auth_parts
from gcs_tracker.core.camera import footprint_corners
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic
from gcs_tracker.core.params import CameraParams, EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.errors import ConfigError
from gcs_tracker.service.adapters.fake.fix_source import MemoryFixSource
from gcs_tracker.service.adapters.fake.link import FakeLink
from gcs_tracker.service.adapters.fake.status_sink import MemoryStatusSink
from gcs_tracker.service.adapters.web.board import BoardFullError, SnapshotBoard
from gcs_tracker.service.adapters.web.server import PageAuth, PageServer
from gcs_tracker.service.app.control import observation
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.app.view import ViewConfig
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix
from gcs_tracker.service.ports import VehicleTelemetry

HOME = GeoOrigin(47.397742, 8.545594, 488.0)
FIXED = CameraParams(gimbaled=False, fov_h_rad=math.radians(60), fov_v_rad=math.radians(40))


def _service(camera: CameraParams, fixes_per_target: int = 3) -> TrackerService:
    board = SnapshotBoard()

    class Sink:  # the ViewSink port over a bare board (no server needed here)
        def offer(self, document: bytes) -> None:
            board.offer(document)

        async def serve(self) -> None:
            await asyncio.sleep(3600)

    params = TrackerParams(camera=camera, estimator=EstimatorParams(n_particles=50))
    return TrackerService(
        Tracker(params, np.random.default_rng(0)),
        FakeLink(),
        MemoryFixSource(),
        FixGate(GateConfig()),
        MemoryStatusSink(),
        ServiceConfig(origin_mode="fixed", origin=HOME),
        ScaledClock(),
        view=Sink(),
        view_config=ViewConfig(camera=camera, fixes_per_target=fixes_per_target, z_max_m=150.0),
    )


def _telemetry(
    east_m: float, north_m: float, alt_m: float, roll: float, pitch: float
) -> VehicleTelemetry:
    lat, lon, _ = enu_to_geodetic(HOME, [east_m, north_m, 0.0])
    return VehicleTelemetry(
        t_s=1.0, pos_ned_m=(north_m, east_m, -alt_m), vel_ned_m_s=(0.0, 0.0, 0.0),
        roll_rad=roll, pitch_rad=pitch, yaw_rad=0.0, lat_deg=float(lat), lon_deg=float(lon),
        alt_m=alt_m, armed=True, mode="OFFBOARD", received_monotonic_s=0.0,
        battery_remaining_frac=0.8,
    )  # fmt: skip


def _fix(tid: str, t_s: float, east_m: float, north_m: float) -> TargetFix:
    lat, lon, _ = enu_to_geodetic(HOME, [east_m, north_m, 0.0])
    return TargetFix(tid, t_s, float(lat), float(lon))


def test_the_view_shows_the_vehicle_footprint_fixes_and_predictions() -> None:
    service = _service(FIXED)
    st, rec = service.state, service.view_recorder
    assert rec is not None
    st.telemetry = _telemetry(30.0, -20.0, 50.0, roll=0.2, pitch=-0.1)
    for k in range(5):  # two targets seen by the intake (the fix observer) and the tracker
        for tid, e, n in (("a", 10.0 + k, 5.0), ("b", -10.0, 5.0 - k)):
            fix = _fix(tid, float(k), e, n)
            for observer in st.fix_observers:
                observer(fix)
            st.targets.last_fix_t_s[tid] = float(k)
            st.targets.state[tid] = "active"
            assert service.tracker is not None
            service.tracker.add_fix(tid, float(k), np.array([e, n]))
    st.last_output = service.tracker.step(observation(st, st.telemetry, 5.0))
    doc = json.loads(rec.encode(5.0))  # NaN would not parse back as JSON numbers
    v = doc["vehicle"]
    assert (v["e_m"], v["n_m"], v["alt_m"]) == pytest.approx((30.0, -20.0, 50.0), abs=0.01)
    assert v["tilt_deg"] == pytest.approx(
        math.degrees(math.acos(math.cos(0.2) * math.cos(0.1))), abs=0.01
    )
    assert v["battery_frac"] == 0.8
    obs = observation(st, st.telemetry, 5.0)
    want = footprint_corners(obs.pos_m, obs.phi_rad, obs.theta_rad, FIXED)
    np.testing.assert_allclose(np.array(doc["footprint_m"]), want, atol=0.06)
    sides = np.linalg.norm(np.diff(np.vstack([want, want[:1]]), axis=0), axis=1)
    assert abs(sides[0] - sides[2]) > 1.0  # tilted: a trapezoid, not the nadir rectangle
    assert sorted(doc["targets"]) == ["a", "b"]
    a = doc["targets"]["a"]
    assert [f[:2] for f in a["fixes_m"]] == [[12.0, 5.0], [13.0, 5.0], [14.0, 5.0]]  # newest 3
    assert a["prediction"]["mean_m"][0] == pytest.approx(
        14.0 + 6.0, abs=0.5
    )  # 1 m/s east: t + H = 10 s, fix at 4 s
    assert doc["plan_m"][-1] == pytest.approx(
        [0.5 * (a["prediction"]["mean_m"][0] + doc["targets"]["b"]["prediction"]["mean_m"][0]),
         0.5 * (a["prediction"]["mean_m"][1] + doc["targets"]["b"]["prediction"]["mean_m"][1])],
        abs=0.1,
    )  # fmt: skip
    assert doc["limits"]["z_max_m"] == 150.0 and doc["limits"]["camera"] == "fixed"
    assert [t["id"] for t in doc["status"]["targets"]] == ["a", "b"]
    # a target the status forgets is forgotten by the view too
    for book in (st.targets.last_fix_t_s, st.targets.state):
        del book["b"]
    doc = json.loads(rec.encode(5.1))
    assert sorted(doc["targets"]) == ["a"] and "b" not in rec.fixes
    assert doc["seq"] == 2


def test_without_telemetry_or_origin_the_view_has_no_vehicle() -> None:
    service = _service(CameraParams())
    rec = service.view_recorder
    assert rec is not None
    doc = json.loads(rec.encode(1.0))
    assert doc["vehicle"] is None and doc["footprint_m"] == [] and doc["plan_m"] is None
    assert doc["exit_reason"] is None


@pytest.mark.timeout(30)  # a view task that never yields hangs the loop: fail soon
def test_the_view_task_shows_a_stop_at_once() -> None:
    from gcs_tracker.service.app.view import run_view

    service = _service(CameraParams())
    rec = service.view_recorder
    assert rec is not None
    got: list[dict[str, object]] = []

    class Sink:
        def offer(self, document: bytes) -> None:
            got.append(json.loads(document))

        async def serve(self) -> None:
            return None

    async def main() -> float:
        loop = asyncio.get_running_loop()
        task = asyncio.create_task(run_view(rec, Sink(), lambda: 0.0))
        await asyncio.sleep(0.05)
        t0 = loop.time()
        service.request_stop()
        while got[-1]["exit_reason"] is None:
            await asyncio.sleep(0.001)
        task.cancel()
        return loop.time() - t0

    from virtual_time import run_virtual

    delay = run_virtual(main())
    assert got[-1]["exit_reason"] == "STOPPED"
    assert delay < 0.05  # at once, not at the next 0.1 s tick
    assert len(got) == 2  # one at the start, one at the stop: no busy loop after it


def test_a_view_that_cannot_be_built_stops_nothing() -> None:
    from virtual_time import run_virtual

    from gcs_tracker.service.app.view import run_view

    service = _service(CameraParams())
    rec = service.view_recorder
    assert rec is not None

    def broken(now_s: float) -> bytes:
        raise ValueError("Out of range float values are not JSON compliant")

    rec.encode = broken  # type: ignore[method-assign]  # a bug of the page's own

    class Sink:
        def offer(self, document: bytes) -> None:
            raise AssertionError("nothing to offer")

        async def serve(self) -> None:
            return None

    async def main() -> bool:
        task = asyncio.create_task(run_view(rec, Sink(), lambda: 0.0))
        await asyncio.sleep(1.05)
        alive = not task.done()
        task.cancel()
        return alive

    assert run_virtual(main())  # the task (and so the service's task group) carries on
    assert rec.errors == 11  # a document every 0.1 s, each counted


# ------------------------------------------------------------------ the board


async def test_the_board_hands_every_page_every_document_and_drops_a_page_that_lags() -> None:
    board = SnapshotBoard(queue_docs=3)
    board.offer(b"0")
    keen, lazy = board.subscribe(), board.subscribe()
    got = [await keen.queue.get()]
    assert got == [b"0"]  # a new page starts from the newest document
    for k in range(1, 7):
        board.offer(str(k).encode())  # never waits
        got.append(await keen.queue.get())
    assert got == [str(k).encode() for k in range(7)]
    assert lazy.dropped and board.counters.dropped_slow == 1 and board.n_subscribers == 1
    assert await lazy.queue.get() is None  # its stream ends; the browser reconnects
    board.close()
    assert await keen.queue.get() is None


def test_a_full_board_refuses_a_page() -> None:
    board = SnapshotBoard(max_subscribers=2)
    board.subscribe()
    board.subscribe()
    with pytest.raises(BoardFullError):
        board.subscribe()
    assert board.counters.refused_full == 1


# ------------------------------------------------------------------ the server


async def _get(
    port: int, path: str, headers: dict[str, str] | None = None
) -> tuple[int, dict[str, str], bytes]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    lines = [f"GET {path} HTTP/1.1", "Host: 127.0.0.1", "Connection: close"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
    raw = await reader.read()
    writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    status_line, *header_lines = head.decode().split("\r\n")
    hdrs = {k.lower(): v.strip() for k, _, v in (h.partition(":") for h in header_lines)}
    return int(status_line.split()[1]), hdrs, body


async def _events(port: int, n: int, headers: dict[str, str] | None = None) -> list[bytes]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    lines = ["GET /events HTTP/1.1", "Host: 127.0.0.1"] + [
        f"{k}: {v}" for k, v in (headers or {}).items()
    ]
    writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
    docs: list[bytes] = []
    while len(docs) < n:
        line = await asyncio.wait_for(reader.readline(), 10.0)
        if not line:
            break
        if line.startswith(b"data: "):
            docs.append(line[6:].strip())
    writer.close()
    return docs


async def test_the_server_serves_the_page_the_snapshot_and_the_stream() -> None:
    server = PageServer("127.0.0.1", 0, PageAuth())
    server.bind()
    task = asyncio.create_task(server.serve())
    try:
        status, _, _ = await _get(server.port, "/view")
        assert status == 503  # nothing offered yet
        status, _, body = await _get(server.port, "/")
        assert status == 200 and b'<script type="module" src="/static/app.js">' in body
        for name in ("app.js", "map.js", "charts.js", "style.css"):
            assert (await _get(server.port, f"/static/{name}"))[0] == 200, name
        server.offer(b'{"seq":1}')
        assert (await _get(server.port, "/view"))[2] == b'{"seq":1}'
        stream = asyncio.create_task(_events(server.port, 3))
        while server.board.n_subscribers == 0:
            await asyncio.sleep(0.01)
        server.offer(b'{"seq":2}')
        server.offer(b'{"seq":3}')
        assert await stream == [b'{"seq":1}', b'{"seq":2}', b'{"seq":3}']
        # an open stream does not keep the server from stopping
        subscribed = server.board.counters.subscribed
        hanging = asyncio.create_task(_events(server.port, 99))
        while server.board.counters.subscribed == subscribed:
            await asyncio.sleep(0.01)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert await asyncio.wait_for(hanging, 10.0) == [b'{"seq":3}']  # ended, not hung
    with socket.socket() as s:  # nothing listens there any more
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", server.port))


TOKEN = "a-long-enough-test-token"


@pytest.mark.parametrize(
    ("headers", "path", "allowed"),
    [
        ({}, "/", False),
        ({}, "/events", False),
        ({}, "/static/app.js", False),
        ({"Authorization": f"Bearer {TOKEN}"}, "/view", True),
        ({"Authorization": "Bearer not-the-token-at-all"}, "/view", False),
        ({"Cookie": f"gcs_tracker_ui={TOKEN}"}, "/view", True),
        ({}, f"/view?token={TOKEN}", True),
        ({}, "/view?token=wrong", False),
        ({"Authorization": "Basic " + base64.b64encode(b"tracker:pw").decode()}, "/view", False),
    ],
)
async def test_a_token_server_refuses_requests_without_it(
    headers: dict[str, str], path: str, allowed: bool
) -> None:
    server = PageServer("127.0.0.1", 0, PageAuth(token=TOKEN))
    server.offer(b'{"seq":1}')
    task = asyncio.create_task(server.serve())
    try:
        while server._sock is None:
            await asyncio.sleep(0.01)
        status, hdrs, _ = await _get(server.port, path, headers)
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    assert (status == 200) == allowed, (status, path, headers)
    if not allowed:
        assert status == 401 and hdrs["www-authenticate"] == "Bearer"
        assert server.refused == 1
    if "token=" in path and allowed:  # the page's own requests then carry the cookie
        assert f"gcs_tracker_ui={TOKEN}" in hdrs["set-cookie"] and "HttpOnly" in hdrs["set-cookie"]


async def test_the_mqtt_credentials_open_the_page() -> None:
    server = PageServer("127.0.0.1", 0, PageAuth(basic=("tracker", "s3cret")))
    server.offer(b"{}")
    task = asyncio.create_task(server.serve())
    try:
        while server._sock is None:
            await asyncio.sleep(0.01)
        good = "Basic " + base64.b64encode(b"tracker:s3cret").decode()
        bad = "Basic " + base64.b64encode(b"tracker:guess").decode()
        assert (await _get(server.port, "/view", {"Authorization": good}))[0] == 200
        assert (await _get(server.port, "/view", {"Authorization": bad}))[0] == 401
        assert (await _get(server.port, "/view", {"Authorization": f"Bearer {TOKEN}"}))[0] == 401
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


def test_a_port_in_use_is_a_configuration_error() -> None:
    first = PageServer("127.0.0.1", 0, PageAuth())
    first.bind()
    with pytest.raises(ConfigError, match="cannot listen"):
        PageServer("127.0.0.1", first.port, PageAuth()).bind()


# ------------------------------------------------------------------ the settings


def test_the_page_is_off_by_default_and_on_loopback() -> None:
    settings = load_settings()
    assert settings.ui.enabled is False and settings.ui.host == "127.0.0.1"
    assert make_page(settings.ui, settings.mqtt, settings.to_tracker_params()) is None


def test_beyond_loopback_the_page_needs_credentials(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match="not loopback"):
        load_settings(overrides=["ui.enabled=true", "ui.host=0.0.0.0"])
    token = tmp_path / "ui.token"
    token.write_text(TOKEN + "\n")
    s = load_settings(overrides=["ui.host=0.0.0.0", f"ui.token_file={token}"])
    assert page_auth_parts(s.ui, s.mqtt) == (TOKEN, None)
    token.write_text("short\n")
    with pytest.raises(ConfigError, match="16 characters"):
        page_auth_parts(s.ui, s.mqtt)
    s = load_settings(overrides=["ui.host=0.0.0.0", "ui.auth=mqtt"])
    with pytest.raises(ConfigError, match=r"mqtt\.username"):
        page_auth_parts(s.ui, s.mqtt)
    password = tmp_path / "pw"
    password.write_text("s3cret\n")
    s = load_settings(
        overrides=[
            "ui.host=0.0.0.0",
            "ui.auth=mqtt",
            "mqtt.username=tracker",
            f"mqtt.password_file={password}",
        ]
    )
    assert page_auth_parts(s.ui, s.mqtt) == (None, ("tracker", "s3cret"))


def test_the_run_command_refuses_an_open_page_beyond_loopback(capsys) -> None:  # type: ignore[no-untyped-def]
    from gcs_tracker.config.run import CONFIG_ERROR_EXIT, main

    assert main(["--ui", "--set=ui.host=0.0.0.0"]) == CONFIG_ERROR_EXIT
    assert "not loopback" in capsys.readouterr().err
