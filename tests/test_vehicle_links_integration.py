"""The same tracking loop over TCP and over a serial line (two pseudo terminals joined
by a null modem), as over UDP in tests/test_demo_integration.py: ``gcs-tracker demo
--vehicle-link tcp|serial``, each part its own process, sim-vehicle speaking the
transport itself. Same scenario, seed, speed and camera as the UDP test, so the
metrics must agree with the demo's offline twin within the same margins."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_demo_integration import DURATION_S, FOV_DEG, PARTICLES, SEED, SPEED, _offline_metrics

from gcs_tracker.tools.demo import DemoOptions, run_demo

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.mark.parametrize("vehicle_link", ["tcp", "serial"])
def test_the_loop_tracks_over_tcp_and_serial(
    vehicle_link: str, mosquitto_broker: tuple[str, int], tmp_path: Path
) -> None:
    host, port = mosquitto_broker
    out = tmp_path / vehicle_link
    metrics = run_demo(
        DemoOptions(
            duration_s=DURATION_S, speed=SPEED, scenario="walk", camera="gimbaled",
            fov_deg=FOV_DEG, mqtt=f"mqtt://{host}:{port}", out=out, seed=SEED,
            particles=PARTICLES, vehicle_link=vehicle_link,
        )
    )  # fmt: skip
    tracker_log = (out / "tracker.log").read_text()
    expected = {"tcp": "found at tcp:127.0.0.1:", "serial": "found at serial:/dev/pts/"}
    assert expected[vehicle_link] in tracker_log  # it really flew over that transport
    assert metrics["tracker_exit_code"] == 0 and metrics["took_off"]
    assert metrics["duration_s"] > DURATION_S - 2.0  # tracked (OFFBOARD) all along
    assert metrics["final_mode"] == "AUTO.LOITER" and metrics["final_alt_m"] > 5.0
    status = [json.loads(line) for line in (out / "status.jsonl").read_text().splitlines()]
    assert status[-1]["service"]["step_errors"] == 0
    offline = _offline_metrics(out, float(metrics["duration_s"]))  # the demo's offline twin
    keys = ("out_of_frame_pct", "normalized_flight_time_pct", "mean_altitude_m", "mean_tilt_deg")
    print(vehicle_link, {k: round(metrics[k], 2) for k in keys})
    print("offline", {k: round(offline[k], 2) for k in keys})
    assert abs(metrics["out_of_frame_pct"] - offline["out_of_frame_pct"]) <= 3.0
    assert metrics["mean_altitude_m"] == pytest.approx(offline["mean_altitude_m"], rel=0.15)
    assert abs(metrics["normalized_flight_time_pct"] - offline["normalized_flight_time_pct"]) <= 2.0
    assert abs(metrics["from_tlog"]["out_of_frame_pct"] - metrics["out_of_frame_pct"]) <= 0.5
