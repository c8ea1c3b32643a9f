"""Configured fix topics and real OwnTracks payloads, from the settings through a real
Mosquitto to the intake the service runs (``app.intake.IntakeTask``)."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import json
import random
import time
from pathlib import Path

import aiomqtt
import pytest

from gcs_tracker.clock import ScaledClock
from gcs_tracker.config.run import service_config
from gcs_tracker.config.settings import load_settings
from gcs_tracker.errors import ConfigError
from gcs_tracker.service.adapters.mqtt.fix_source import MqttFixSource
from gcs_tracker.service.app.intake import IntakeTask
from gcs_tracker.service.app.state import ServiceState
from gcs_tracker.service.domain.fix_gate import FixGate

pytestmark = pytest.mark.integration


def ios_location(tst: int, image_bytes: int = 0) -> bytes:
    """An iOS OwnTracks location; with ``image_bytes`` a POI photo thumbnail (base64)."""
    body: dict[str, object] = {
        "_type": "location", "acc": 5, "alt": 410, "batt": 78, "bs": 1, "conn": "w",
        "lat": 47.3701, "lon": 8.5401, "m": 2, "t": "u", "tid": "al", "tst": tst, "vel": 4,
    }  # fmt: skip
    if image_bytes:
        rng = random.Random(7)
        jpeg = b"\xff\xd8\xff\xe0" + bytes(rng.randrange(256) for _ in range(image_bytes - 4))
        body.update(poi="Lunch", imagename="IMG_0042.jpeg", image=base64.b64encode(jpeg).decode())
    return json.dumps(body).encode()


async def _wait(cond: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def test_configured_topics_names_and_poi_images_over_a_real_broker(
    mosquitto_broker: tuple[str, int], tmp_path: Path
) -> None:
    host, port = mosquitto_broker
    toml = tmp_path / "topics.toml"
    toml.write_text(
        f'[mqtt]\nurl = "mqtt://{host}:{port}"\nfix_topic = "fleet/7/+/position"\n'
        'owntracks_topic = "phones/+/+"\n[targets]\nallow = ["*"]\n[origin]\nmode = "first_fix"\n'
    )
    settings = load_settings(toml)
    config = service_config(settings, None)
    state = ServiceState(config)
    source = MqttFixSource(dataclasses.replace(settings.to_mqtt_config(), connect_timeout_s=2.0))
    assert source.config.topics == ("fleet/7/+/position", "phones/+/+")
    task = IntakeTask(state, source, FixGate(settings.to_gate_config()), ScaledClock())
    runner = asyncio.create_task(task.run())
    now = int(time.time())
    native = {"v": 1, "lat_deg": 47.37, "lon_deg": 8.54, "t_gps_s": now - 1.0}
    messages = [
        ("fleet/7/walker-1/position", json.dumps(native).encode()),
        ("phones/alice@example.org/Alice's iPhone", ios_location(now - 2, image_bytes=4600)),
        ("phones/bob/Pixel 8", ios_location(now - 2)),
        ("gcs-tracker/targets/walker-2/fix", json.dumps(native).encode()),  # not subscribed
        ("phones/carol/phone", ios_location(now - 2, image_bytes=60_000)),  # ~80 kB
    ]
    try:
        await _wait(lambda: source.connected)
        async with aiomqtt.Client(host, port, timeout=2.0) as pub:
            for topic, payload in messages:
                await pub.publish(topic, payload, qos=1)
        await _wait(lambda: task.intake.counters["received"] == 4)
    finally:
        runner.cancel()
        with pytest.raises(asyncio.CancelledError):
            await runner
    assert len(messages[1][1]) > 6000
    assert set(state.targets.state) == {
        "walker-1",
        "alice@example.org/Alice's iPhone",
        "bob/Pixel 8",
    }
    assert task.intake.rejections == {"too_large": 1}  # the 80 kB one, over 64 KiB
    assert task.intake.last_rejection is not None
    assert "owntracks payload of" in task.intake.last_rejection[1]


@pytest.mark.parametrize(
    "override",
    ["mqtt.fix_topic=gcs-tracker/targets/fix", "mqtt.owntracks_topic=owntracks/#"],
)
def test_a_topic_filter_without_its_name_levels_is_refused_at_load(override: str) -> None:
    with pytest.raises(ConfigError, match="'\\+' level"):
        load_settings(None, [override])


def test_the_settings_limits_reach_the_intake() -> None:
    config = service_config(
        load_settings(
            None, ["mqtt.max_payload_bytes=512", "mqtt.max_owntracks_payload_bytes=9000"]
        ),
        None,
    )
    assert (config.max_payload_bytes, config.max_owntracks_payload_bytes) == (512, 9000)
