"""MAVLink 2 signing on the tracker's side (``adapters/mavlink/signing.py``), its settings,
and the link against sim-vehicle with and without the key (real UDP)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sim_vehicle_process import sim_vehicle

from gcs_tracker.config.run import make_link
from gcs_tracker.config.settings import load_settings
from gcs_tracker.errors import ConfigError, LinkError
from gcs_tracker.service.adapters.mavlink.config import MavlinkLinkConfig
from gcs_tracker.service.adapters.mavlink.link import MavlinkLink
from gcs_tracker.service.adapters.mavlink.signing import SignedMavlink, read_signing_key

KEY = bytes(range(1, 33))


def _parse(rx: SignedMavlink, *bufs: bytes) -> list[str]:
    """Message types that got through (refused ones come back as BAD_DATA)."""
    rx.robust_parsing = True
    out = []
    for buf in bufs:
        out += [m.get_type() for m in rx.parse_buffer(buf) or [] if m.get_type() != "BAD_DATA"]
    return out


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    return bytes(mav.heartbeat_encode(13, 12, 0, 0, 4).pack(mav))


def test_unsigned_wrong_key_and_replayed_are_refused_and_counted() -> None:
    rx = SignedMavlink(1, 191, KEY)
    vehicle = SignedMavlink(1, 1, KEY)
    good = _heartbeat(vehicle)
    assert _parse(rx, good) == ["HEARTBEAT"]
    assert _parse(rx, good) == []  # the same packet again
    assert _parse(rx, _heartbeat(mavlink2.MAVLink(None, 1, 1))) == []
    assert _parse(rx, _heartbeat(SignedMavlink(1, 1, bytes(32)))) == []
    altered = bytearray(_heartbeat(vehicle))
    altered[12] ^= 0x01  # one payload bit: fails its CRC, never reaches the caller
    assert _parse(rx, bytes(altered)) == []
    assert _parse(rx, _heartbeat(vehicle)) == ["HEARTBEAT"]  # the stream goes on
    assert rx.refused["unsigned"] == 1
    assert rx.refused["bad_signature"] == 1
    assert rx.refused["replayed"] == 1


def test_a_forged_packet_with_a_future_timestamp_cannot_block_the_genuine_stream() -> None:
    """pymavlink records a stream's timestamp before checking the signature: one forged
    packet stamped far ahead would make every genuine one look replayed. Not here."""
    rx = SignedMavlink(1, 191, KEY)
    vehicle = SignedMavlink(1, 1, KEY)
    assert _parse(rx, _heartbeat(vehicle)) == ["HEARTBEAT"]
    forger = SignedMavlink(1, 1, bytes(32))  # same stream ids, wrong key
    forger.signing.link_id = vehicle.signing.link_id
    forger.signing.timestamp = vehicle.signing.timestamp + 10**9  # hours ahead
    assert _parse(rx, _heartbeat(forger)) == []
    assert _parse(rx, _heartbeat(vehicle)) == ["HEARTBEAT"]


def test_an_old_new_stream_is_a_replay() -> None:
    rx = SignedMavlink(1, 191, KEY)
    old = SignedMavlink(5, 1, KEY)
    old.signing.timestamp -= 2 * 60 * 100_000  # two minutes behind our clock
    assert _parse(rx, _heartbeat(old)) == []
    assert rx.refused["replayed"] == 1


def test_key_files_and_errors_never_show_the_key(tmp_path: Path) -> None:
    raw, hexed, bad = tmp_path / "raw", tmp_path / "hex", tmp_path / "bad"
    raw.write_bytes(KEY)
    hexed.write_text(KEY.hex() + "\n")
    bad.write_text("s3cret-but-short")
    assert read_signing_key(raw) == KEY == read_signing_key(hexed)
    with pytest.raises(ConfigError) as err:
        read_signing_key(bad)
    assert "s3cret" not in str(err.value)
    with pytest.raises(ConfigError, match="No such file"):
        read_signing_key(tmp_path / "missing")
    assert KEY.hex() not in repr(MavlinkLinkConfig(signing_key=KEY))
    with pytest.raises(ConfigError, match="32 bytes"):
        MavlinkLinkConfig(signing_key=b"short")


def test_settings_identity_signing_and_the_mavsdk_refusal(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = load_settings()
    assert (s.mavlink.system_id, s.mavlink.component_id) == (1, 191)  # a companion
    key = tmp_path / "k"
    key.write_bytes(KEY)
    monkeypatch.setenv("GCS_TRACKER_MAVLINK__SIGNING_KEY_FILE", str(key))
    s = load_settings(overrides=["mavlink.system_id=7", "mavlink.component_id=192"])
    link = make_link(s, 1.0)
    assert isinstance(link, MavlinkLink)
    assert link.config.signing_key == KEY
    assert (link.config.source_system, link.config.source_component) == (7, 192)
    with pytest.raises(ConfigError, match="mavsdk backend cannot sign"):
        load_settings(overrides=["mavlink.backend=mavsdk"])
    with pytest.raises(ConfigError):
        load_settings(overrides=["mavlink.system_id=0"])


async def test_the_link_signs_and_refuses_an_unsigned_vehicle(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    key_file = tmp_path / "k"
    key_file.write_bytes(KEY)
    cfg = MavlinkLinkConfig(speed=10.0, signing_key=KEY)
    async with sim_vehicle(10.0, "--signing-key", str(key_file)) as port:
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", cfg)
        await link.connect(timeout_s=10.0)
        await link.arm(timeout_s=5.0)  # signed both ways: the vehicle obeys
        assert link.counters().bad_signature_refused == 0
        await link.close()
    async with sim_vehicle(10.0) as port:  # a vehicle that does not sign
        link = MavlinkLink(f"udpout:127.0.0.1:{port}", cfg)
        with pytest.raises(LinkError, match="no HEARTBEAT"):
            await link.connect(timeout_s=1.0)
        assert link.counters().unsigned_refused > 0
        await link.close()
    assert KEY.hex() not in caplog.text and repr(KEY) not in caplog.text
