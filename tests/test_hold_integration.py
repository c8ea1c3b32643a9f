"""No flight without targets, and a hold when the broker is lost, with the real parts.

Authenticated Mosquitto, the real MQTT intake and status sink, the real core
:class:`Tracker`, the pymavlink link to the real sim-vehicle over UDP (its truth log at
50 Hz on the shared scaled clock). One flight:

1. broker up, no fix for 4 scaled s: the vehicle stays disarmed and receives no setpoint
   (counted at the vehicle), the status says ``waiting_for_fix``;
2. four walkers, 15 m east of home, start walking east at 1.5 m/s: at the first admitted
   fix it arms, takes off and tracks them (ends above their centre);
3. Mosquitto is stopped for 8 scaled s, then restarted on its port: from the moment it is
   stopped the vehicle holds where it is (drift <= 3 m in the truth log; following the
   predictions, as before, it flew on 7-8 m), the status says ``broker_lost``; after the
   restart the fixes flow again and it tracks on.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest
from conftest import MosquittoProcess
from sim_vehicle_process import sim_vehicle

from gcs_tracker.clock import ScaledClock
from gcs_tracker.core.geodesy import GeoOrigin, enu_to_geodetic, geodetic_to_enu
from gcs_tracker.core.params import EstimatorParams, TrackerParams
from gcs_tracker.core.tracker import Tracker
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mqtt.connection import MqttSecurity
from gcs_tracker.service.adapters.mqtt.fix_source import MqttConfig, MqttFixSource
from gcs_tracker.service.adapters.mqtt.status_sink import MqttStatusSink
from gcs_tracker.service.app.service import TrackerService
from gcs_tracker.service.app.service_config import ServiceConfig
from gcs_tracker.service.domain.exit_reasons import ExitReason
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind, encode_fix

SPEED = 2.0
HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # sim-vehicle's default home
OFFSETS_M = ((0.0, 0.0), (4.0, 0.0), (0.0, 4.0), (4.0, 4.0))
START_EAST_M, WALK_M_S = 15.0, 1.5
OUTAGE_S = 8.0
HOLD_DRIFT_M = 3.0


def _truth(path: Path) -> list[dict[str, Any]]:
    rows = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):  # the line being written
            rows.append(json.loads(line))
    return rows


def _en(row: dict[str, Any]) -> np.ndarray:
    east, north, _ = geodetic_to_enu(HOME, row["lat_deg"], row["lon_deg"])
    return np.array([east, north])


def _group_centre(t_s: float, t_walk_s: float) -> tuple[float, float]:
    east = START_EAST_M + WALK_M_S * max(0.0, t_s - t_walk_s)
    return east + 2.0, 2.0


async def walkers(b: MosquittoProcess, clock: ScaledClock, t_walk_s: float) -> None:
    """Four walkers, one fix each per GPS second, reconnecting while the broker is down."""
    while True:
        with contextlib.suppress(aiomqtt.MqttError, OSError):
            async with aiomqtt.Client(
                b.host, b.port, username="replay", password=b.passwords["replay"]
            ) as client:
                while True:
                    await clock.sleep(1.0 - clock.now_s() % 1.0 + 0.002)
                    t = math.floor(clock.now_s())
                    east = START_EAST_M + WALK_M_S * max(0.0, t - t_walk_s)
                    for i, (de, dn) in enumerate(OFFSETS_M):
                        lat, lon, _ = enu_to_geodetic(HOME, [east + de, dn, 0.0])
                        fix = TargetFix(f"walker-{i}", t, float(lat), float(lon),
                                        kind=TargetKind.WALK)  # fmt: skip
                        await client.publish(*encode_fix(fix))
        await asyncio.sleep(0.1)


@pytest.mark.integration
@pytest.mark.timeout(300)
async def test_no_flight_before_a_fix_and_a_hold_while_the_broker_is_lost(
    auth_mosquitto: MosquittoProcess, tmp_path: Path
) -> None:
    b = auth_mosquitto
    anchor = time.time()
    clock = ScaledClock(speed=SPEED, anchor_s=anchor)
    log = tmp_path / "truth.jsonl"
    security = MqttSecurity(username="tracker", password=b.passwords["tracker"])
    source = MqttFixSource(MqttConfig(b.host, b.port, security=security))
    tracker = Tracker(
        TrackerParams(estimator=EstimatorParams(n_particles=50)), np.random.default_rng(1)
    )
    config = ServiceConfig(start_alt_m=15.0, status_rate_hz=4.0)
    sink = MqttStatusSink(source)
    figures: dict[str, Any] = {}
    extra = ("--log", str(log), "--log-rate", "50", "--clock-anchor", repr(anchor))
    async with sim_vehicle(SPEED, *extra) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkLinkConfig(speed=SPEED))
        gate = FixGate(GateConfig(allow=("walker-*",)))
        svc = TrackerService(tracker, link, source, gate, sink, config, clock)
        run = asyncio.create_task(svc.run())
        feeder: asyncio.Task[None] | None = None
        try:
            # ---- 1. broker up, vehicle's home known, no fix: nothing armed or streamed
            async with asyncio.timeout(clock.wall_s(30.0)):
                while not (svc.state.broker_up.is_set() and svc.origin is not None):
                    assert not run.done(), run.result()
                    await asyncio.sleep(0.02)
            await clock.sleep(4.0)
            assert svc.status()["holding"] == "waiting_for_fix" and not svc.tracking
            waited = _truth(log)
            assert len(waited) > 100 and not any(r["armed"] for r in waited)
            assert waited[-1]["setpoints_rx"] == 0 and waited[-1]["alt_m"] < 0.5
            assert link.counters().setpoints_sent == 0

            # ---- 2. the walkers appear: arm, take off, track them
            t_walk_s = clock.now_s()
            feeder = asyncio.create_task(walkers(b, clock, t_walk_s))
            async with asyncio.timeout(clock.wall_s(60.0)):
                while not svc.tracking:
                    assert not run.done(), run.result()
                    await asyncio.sleep(0.02)
            await clock.sleep(20.0)
            row = _truth(log)[-1]
            centre = np.array(_group_centre(row["t_unix_s"], t_walk_s))
            figures["tracking_error_m"] = float(np.linalg.norm(_en(row) - centre))
            assert figures["tracking_error_m"] < 8.0, figures
            assert svc.status()["holding"] is None

            # ---- 3. the broker is lost for OUTAGE_S: hold where it is, then track on
            accepted = svc.intake.counters["accepted"]
            t_down = clock.now_s()
            b.stop()
            await clock.sleep(0.5 * OUTAGE_S)
            assert svc.status()["holding"] == "broker_lost"
            assert svc.tracking  # held in OFFBOARD by the tracker
            await clock.sleep(0.5 * OUTAGE_S)
            t_up = clock.now_s()
            b.start()
            async with asyncio.timeout(clock.wall_s(10.0)):
                while svc.intake.counters["accepted"] <= accepted:
                    await asyncio.sleep(0.02)
            figures["fixes_again_after_s"] = clock.now_s() - t_up
            await clock.sleep(10.0)
            assert svc.tracking and svc.status()["holding"] is None
        finally:
            if feeder is not None:
                feeder.cancel()
            svc.request_stop()
            reason = await asyncio.wait_for(run, 30.0)
            await link.close()
    assert reason is ExitReason.STOPPED
    rows = _truth(log)
    during = [r for r in rows if t_down <= r["t_unix_s"] <= t_up]
    assert len(during) > 0.8 * 50 * OUTAGE_S, len(during)
    p_down = _en(during[0])
    figures["drift_m"] = max(float(np.linalg.norm(_en(r) - p_down)) for r in during)
    print("hold figures:", figures)
    assert figures["drift_m"] <= HOLD_DRIFT_M, figures
