"""The replayer (gcs-tracker replay) against a real Mosquitto broker.

A subscriber on the broker collects what the replayer publishes; every message must
parse with the service's own parser, carry GPS times on the 1 Hz grid of the scaled
clock, arrive at the scaled pace, and sit where the truth log says the target was.
Positions are checked against an independent haversine distance from the origin.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import time
from pathlib import Path

import aiomqtt
import numpy as np
import pytest

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.domain.fix_schema import parse_fix
from gcs_tracker.tools.replay import (
    DEFAULT_ORIGIN,
    build_plan,
    main,
    parse_mqtt_url,
    parse_origin,
)

pytestmark = pytest.mark.integration

EARTH_R_M = 6_371_008.8


def _haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_R_M * math.asin(math.sqrt(a))


async def _collect(
    host: str, port: int, ready: asyncio.Event, out: list[tuple[float, str, bytes]]
) -> None:
    async with aiomqtt.Client(host, port) as client:
        await client.subscribe("gcs-tracker/targets/+/fix")
        ready.set()
        async for msg in client.messages:
            payload = msg.payload if isinstance(msg.payload, bytes) else str(msg.payload).encode()
            out.append((time.time(), msg.topic.value, payload))


async def test_replay_publishes_parseable_fixes_at_scaled_pace(
    mosquitto_broker: tuple[str, int], tmp_path: Path
) -> None:
    host, port = mosquitto_broker
    got: list[tuple[float, str, bytes]] = []
    ready = asyncio.Event()
    sub = asyncio.create_task(_collect(host, port, ready, got))
    await asyncio.wait_for(ready.wait(), 5)
    truth_path = tmp_path / "targets.jsonl"
    speed, duration = 20.0, 10.0
    anchor = time.time()
    argv = ["--scenario", "walk", "--seed", "3", "--speed", str(speed), "--clock-anchor-s",
            str(anchor), "--mqtt", f"mqtt://{host}:{port}", "--duration-s", str(duration),
            "--targets-log", str(truth_path), "--source", "synthetic"]  # fmt: skip
    code = await asyncio.to_thread(main, argv)
    deadline = time.monotonic() + 30.0  # a guard: the last fixes may still be in flight
    while len(got) < 5 * 11 and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    await asyncio.sleep(0.1)  # (and nothing more comes)
    sub.cancel()
    assert code == 0
    # 5 targets x 11 epochs (t = 0..10 s)
    assert len(got) == 5 * 11
    fixes = [parse_fix(topic, payload) for _, topic, payload in got]
    assert {f.target_id for f in fixes} == {f"t{i}" for i in range(5)}
    t_gps = np.array(sorted({f.t_s for f in fixes}))
    np.testing.assert_allclose(np.diff(t_gps), 1.0, atol=1e-6)  # 1 Hz in the scaled clock
    # published at the scaled pace: never before its GPS time on the scaled clock
    # (anchor + speed * (wall - anchor)); and not drifting behind it. The delivery
    # latency of one message is the machine's (a loaded broker can hold one back), so
    # the pace is judged on each epoch's first delivery, by medians over epochs: a
    # replay at a fraction of the speed falls further behind epoch after epoch (at half
    # speed the later epochs lag the earlier ones by about 5 scaled s).
    lag_s: dict[float, float] = {}
    for rx, _, payload in got:
        t_fix = json.loads(payload)["t_gps_s"]
        lag = anchor + speed * (rx - anchor) - t_fix
        assert lag >= -0.05 * speed
        lag_s[t_fix] = min(lag, lag_s.get(t_fix, math.inf))
    lags = np.array([lag_s[t] for t in sorted(lag_s)])
    assert np.median(lags) <= 0.25 * speed
    assert np.median(lags[6:]) - np.median(lags[:5]) <= 2.0
    # truth log: every target at every grid second, fixes exactly on it (no noise)
    lines = [json.loads(line) for line in truth_path.read_text().splitlines()]
    assert len(lines) == 5 * 11
    assert set(lines[0]) >= {"t_s", "id", "lat_deg", "lon_deg"}
    truth = {(row["id"], round(row["t_s"], 6)): row for row in lines}
    for f in fixes:
        row = truth[(f.target_id, round(f.t_s, 6))]
        assert _haversine_m(f.lat_deg, f.lon_deg, row["lat_deg"], row["lon_deg"]) < 0.01
        # east/north in the log agree with lat/lon by an independent distance
        d = _haversine_m(DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg, f.lat_deg, f.lon_deg)
        # (a sphere vs the WGS84 ellipsoid: within 0.5 %)
        assert d == pytest.approx(math.hypot(row["east_m"], row["north_m"]), rel=5e-3, abs=0.05)
    # recentred: the group starts around the origin (the vehicle's home)
    first = [row for row in lines if row["tau_s"] == 0.0]
    assert abs(np.mean([r["east_m"] for r in first])) < 1e-6
    assert abs(np.mean([r["north_m"] for r in first])) < 1e-6
    # walkers: consecutive fixes of a target at most a few metres apart
    for tid in {f.target_id for f in fixes}:
        mine = sorted((f for f in fixes if f.target_id == tid), key=lambda f: f.t_s)
        steps = [
            _haversine_m(a.lat_deg, a.lon_deg, b.lat_deg, b.lon_deg)
            for a, b in itertools.pairwise(mine)
        ]
        assert max(steps) < 4.0


def test_same_seed_same_targets_and_the_rogue_diverges() -> None:
    a = build_plan("walk", 11, duration_s=60, source="synthetic")
    b = build_plan("walk", 11, duration_s=60, source="synthetic")
    np.testing.assert_array_equal(a.fix_pos_m, b.fix_pos_m)
    r = build_plan("walk", 11, rogue=True, duration_s=60, source="synthetic")
    assert r.rogue is not None
    others = [i for i in range(len(r.ids)) if i != r.rogue]
    centroid = r.truth_pos_m[others].mean(axis=0)  # (n, 2)
    gap = np.linalg.norm(r.truth_pos_m[r.rogue] - centroid, axis=-1)
    assert gap[-1] > gap[0] + 40.0  # a 150-180 deg rogue walks away from the group


def test_bad_arguments_are_clear_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--mqtt", "http://x", "--duration-s", "5"]) == 2
    assert "mqtt://HOST" in capsys.readouterr().err
    assert main(["--origin", "95,8", "--duration-s", "5"]) == 2
    assert "latitude" in capsys.readouterr().err
    assert parse_mqtt_url("mqtt://broker:1884") == ("broker", 1884)
    assert parse_origin("47.1,8.2").lat_deg == 47.1
    with pytest.raises(ConfigError):
        parse_origin("47.1")


def test_unreachable_broker_fails_with_code_1(
    capsys: pytest.CaptureFixture[str], free_tcp_port: int
) -> None:
    port = free_tcp_port  # nothing listens there
    argv = ["--mqtt", f"mqtt://127.0.0.1:{port}", "--duration-s", "3", "--source", "synthetic"]
    code = main(argv)
    assert code == 1
    assert "MQTT broker" in capsys.readouterr().err


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(["walk", "bike", "car"]))
def test_plan_fixes_sit_on_the_truth_at_1_hz_and_start_around_the_origin(
    seed: int, kind: str
) -> None:
    plan = build_plan(kind, seed, duration_s=20.0, source="synthetic")
    np.testing.assert_allclose(plan.t_fix_s, np.arange(21.0))
    # without noise a fix is the truth at its time (the truth grid is 1 s too)
    np.testing.assert_allclose(plan.fix_pos_m, plan.truth_pos_m, atol=1e-9)
    np.testing.assert_allclose(plan.truth_pos_m[:, 0].mean(axis=0), 0.0, atol=1e-9)
    assert len(plan.ids) == len(set(plan.ids)) == plan.fix_pos_m.shape[0] == 5
    assert np.all((plan.cog_rad >= 0) & (plan.cog_rad < 2 * math.pi))
