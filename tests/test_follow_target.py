"""FOLLOW_TARGET as a fix source: the reader (senders, time, fields), the decoder, the intake.

No sockets here: the reader is pure, the source's ``decode`` takes bytes packed by
pymavlink, and the intake is driven item by item. Over real UDP:
tests/test_follow_target_integration.py.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.adapters.mavlink.follow_target import (
    FollowTargetConfig,
    FollowTargetSource,
)
from gcs_tracker.service.adapters.mavlink.signing import signing_timestamp_now
from gcs_tracker.service.app.fix_intake import FixIntake
from gcs_tracker.service.domain.fix_gate import FixGate, GateConfig
from gcs_tracker.service.domain.fix_schema import TargetFix, TargetKind
from gcs_tracker.service.domain.follow_target import (
    EST_POS,
    EST_VEL,
    FollowTargetPolicy,
    FollowTargetReader,
    FollowTargetReport,
    SenderClock,
    parse_senders,
)
from gcs_tracker.service.ports import DecodedFix, FixItem, SourceRefusal

ALICE = (201, 190)
T0_S = 1_700_000_000.0
LAT_E7, LON_E7 = 473_977_420, 85_455_940  # PX4 SITL's home


def _report(
    stamp_ms: int = 10_000, sender: tuple[int, int] = ALICE, caps: int = EST_POS | EST_VEL,
    lat_e7: int = LAT_E7, vel: tuple[float, float, float] = (1.0, 0.0, 0.0),
    alt_m: float = 488.0,
) -> FollowTargetReport:  # fmt: skip
    return FollowTargetReport(sender, stamp_ms, caps, lat_e7, LON_E7, alt_m, vel, eph_m=3.0)


def _at(t_s: float) -> object:
    """Equal to ``t_s`` within a microsecond (a relative tolerance of Unix times is 30 min)."""
    return pytest.approx(t_s, rel=0.0, abs=1e-6)


def _reader(**kw: object) -> FollowTargetReader:
    return FollowTargetReader(FollowTargetPolicy({ALICE: "alice"}, **kw))  # type: ignore[arg-type]


def _reason(call: object) -> str:
    with pytest.raises(FixRejectedError) as exc:
        call()  # type: ignore[operator]
    return exc.value.reason


# ------------------------------------------------------------------ settings


def test_senders_parse_and_bad_entries_are_refused_saying_why() -> None:
    assert parse_senders(["201/190=alice", " 7 / 1 = bob "]) == {(201, 190): "alice", (7, 1): "bob"}
    for bad, words in [("201=alice", "SYSTEM/COMPONENT"), ("0/190=a", "system 1..255"),
                       ("1/256=a", "component 0..255"), ("1/1=a b", "SYSTEM/COMPONENT"),
                       ("1/1=a/b/c", "not a valid target id")]:  # fmt: skip
        with pytest.raises(ConfigError, match=words):
            parse_senders([bad])
    with pytest.raises(ConfigError, match="twice"):
        parse_senders(["1/1=a", "1/1=b"])
    with pytest.raises(ConfigError, match="twice"):
        parse_senders(["1/1=a", "2/1=a"])


def test_settings_section_is_off_by_default_and_needs_senders_when_on() -> None:
    from gcs_tracker.config.settings import load_settings

    assert not load_settings().follow_target.enabled
    s = load_settings(overrides=["follow_target.enabled=true", "follow_target.kind=walk",
                                 "follow_target.senders=201/190=t0,202/190=t1"])  # fmt: skip
    assert s.follow_target.senders == ("201/190=t0", "202/190=t1")
    with pytest.raises(ConfigError, match="needs senders"):
        load_settings(overrides=["follow_target.enabled=true"])
    with pytest.raises(ConfigError, match="udpout"):
        load_settings(overrides=["follow_target.link=udpout:127.0.0.1:14560"])


# ------------------------------------------------------------------ the sender clock


def test_clock_keeps_the_senders_intervals_and_learns_a_shorter_delay_by_bounded_steps() -> None:
    clock = SenderClock(max_step_s=0.5)
    assert clock.fix_time_s(ALICE, 10_000, T0_S) == _at(T0_S)  # anchored on arrival
    assert clock.fix_time_s(ALICE, 11_000, T0_S + 1.2) == _at(T0_S + 1.0)
    # arrived 0.3 s sooner than the first one implied: that was the delay, learnt
    assert clock.fix_time_s(ALICE, 12_000, T0_S + 1.7) == _at(T0_S + 1.7)
    # a report 2.7 s sooner than the clock implies (T0 + 6.4) moves it by 0.5 s only
    assert clock.fix_time_s(ALICE, 16_700, T0_S + 3.7) == _at(T0_S + 5.9)


def test_an_old_stamp_stays_old_and_a_restart_after_silence_anchors_anew() -> None:
    clock = SenderClock(restart_silence_s=2.0)
    clock.fix_time_s(ALICE, 100_000, T0_S)
    assert clock.fix_time_s(ALICE, 40_000, T0_S + 0.5) == _at(T0_S - 60.0)  # replayed
    assert clock.restarts == 0
    # the sender restarted (its stamps start again near 0) after 5 s of silence: the
    # first report is a candidate, still timed on the old offset (in the past) ...
    assert clock.fix_time_s(ALICE, 1_000, T0_S + 5.5) == _at(T0_S - 99.0)
    assert clock.restarts == 0
    # ... the next one, 1 s on both clocks, confirms it
    assert clock.fix_time_s(ALICE, 2_000, T0_S + 6.5) == _at(T0_S + 6.5)
    assert clock.restarts == 1
    assert clock.fix_time_s(ALICE, 3_000, T0_S + 7.5) == _at(T0_S + 7.5)


def test_a_replayed_old_stamp_after_a_silence_is_refused_and_leaves_the_stream_alone() -> None:
    """A replayed (or router-delayed) packet after 3 s of silence is not a restart."""
    reader = _reader()
    gate = FixGate(GateConfig(allow=("alice",)))
    for k in range(5):  # the genuine stream, 1 Hz, stamps 10..14 s since boot
        gate.admit(reader.read(_report(10_000 + 1000 * k), T0_S + k), T0_S + k)
    # silent 3 s, then a replay of the stamp 11 s: refused as from the past
    with pytest.raises(FixRejectedError) as exc:
        gate.admit(reader.read(_report(11_000), T0_S + 7.0), T0_S + 7.0)
    assert exc.value.reason in {"from_past", "out_of_order"}
    # the next replayed stamp, 1 s on both clocks, is refused too (too large for a boot)
    with pytest.raises(FixRejectedError):
        gate.admit(reader.read(_report(12_000), T0_S + 8.0), T0_S + 8.0)
    # a replayed early stamp (0.5 s since boot, small enough for a fresh boot) is a
    # candidate only, never admitted
    with pytest.raises(FixRejectedError):
        gate.admit(reader.read(_report(500), T0_S + 8.5), T0_S + 8.5)
    # the genuine stream resumes: its times are its own, not in the future
    for k in range(9, 12):
        fix = reader.read(_report(10_000 + 1000 * k), T0_S + k)
        assert fix.t_s == _at(T0_S + k)
        gate.admit(fix, T0_S + k)
    assert reader.clock.restarts == 0


def test_a_restart_needs_a_second_consistent_report() -> None:
    clock = SenderClock(restart_silence_s=2.0, restart_margin_s=1.0)
    clock.fix_time_s(ALICE, 100_000, T0_S)
    clock.fix_time_s(ALICE, 1_000, T0_S + 5.0)  # a candidate
    # the next report disagrees with it (its offset is 3 s off): no restart
    assert clock.fix_time_s(ALICE, 5_000, T0_S + 6.0) == _at(T0_S - 95.0)
    assert clock.restarts == 0


# ------------------------------------------------------------------ the reader


def test_a_report_becomes_a_fix_in_si_units() -> None:
    fix = _reader(kind=TargetKind.WALK).read(_report(vel=(0.0, 2.0, 0.5)), T0_S)
    assert fix.target_id == "alice" and fix.t_s == _at(T0_S)
    assert (fix.lat_deg, fix.lon_deg) == pytest.approx((47.397742, 8.545594), rel=0, abs=1e-9)
    assert fix.speed_m_s == pytest.approx(2.0)  # the horizontal part only
    assert fix.course_rad == pytest.approx(math.pi / 2)  # east
    assert (fix.alt_m, fix.accuracy_m, fix.kind) == (488.0, 3.0, TargetKind.WALK)
    north = _reader().read(_report(vel=(1.0, 0.0, 0.0)), T0_S)
    assert north.course_rad == pytest.approx(0.0)


def test_unflagged_velocity_and_unknown_altitude_are_unknown_not_refused() -> None:
    """MAVSDK sends NaN for what the application did not set and flags only the position."""
    nan3 = (math.nan, math.nan, math.nan)
    fix = _reader().read(_report(caps=EST_POS, vel=nan3, alt_m=math.nan), T0_S)
    assert (fix.speed_m_s, fix.course_rad, fix.alt_m) == (None, None, 0.0)


def test_bad_reports_are_refused_each_with_its_reason() -> None:
    reader = _reader()
    cases = [
        (_report(sender=(66, 1)), "unknown_sender"),
        (_report(caps=EST_VEL), "no_position"),
        (_report(vel=(math.nan, 0.0, 0.0)), "nan"),
        (_report(lat_e7=950_000_000), "out_of_range"),
        (_report(alt_m=math.inf), "nan"),
    ]
    for k, (report, reason) in enumerate(cases):  # 1 s apart: never too frequent
        assert _reason(lambda r=report, k=k: reader.read(r, T0_S + k)) == reason, reason


def test_a_refused_report_does_not_use_up_the_senders_rate_slot() -> None:
    reader = _reader(max_rate_hz=10.0)
    assert _reason(lambda: reader.read(_report(10_000, caps=EST_VEL), T0_S)) == "no_position"
    bad_vel = _report(10_020, vel=(math.nan, 0.0, 0.0))
    assert _reason(lambda: reader.read(bad_vel, T0_S + 0.02)) == "nan"
    # 0.05 s after the refused ones, within 1 / max_rate_hz: still admitted
    assert reader.read(_report(10_050), T0_S + 0.05).t_s == _at(T0_S + 0.05)


def test_a_sender_faster_than_the_limit_is_refused_until_the_gap_has_passed() -> None:
    reader = _reader(max_rate_hz=10.0)
    reader.read(_report(10_000), T0_S)
    assert _reason(lambda: reader.read(_report(10_050), T0_S + 0.05)) == "too_frequent"
    assert reader.read(_report(10_120), T0_S + 0.12).t_s == _at(T0_S + 0.12)


# ------------------------------------------------------------------ the decoder


def _source(key: bytes | None = None, senders: dict[tuple[int, int], str] | None = None):  # type: ignore[no-untyped-def]
    policy = FollowTargetPolicy(senders or {ALICE: "alice"})
    return FollowTargetSource(FollowTargetConfig("udpin:127.0.0.1:9", policy, key), lambda: T0_S)


def _packet(sender: tuple[int, int] = ALICE, stamp_ms: int = 1000, key: bytes | None = None,
            vel: list[float] | None = None) -> bytes:  # fmt: skip
    mav = mavlink2.MAVLink(None, *sender)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = signing_timestamp_now()
    nan3 = [math.nan] * 3
    vel = vel or [1.0, 0.0, 0.0]
    msg = mav.follow_target_encode(stamp_ms, EST_POS | EST_VEL, LAT_E7, LON_E7, 488.0, vel,
                                   nan3, [1.0, *nan3], nan3, nan3, 0)  # fmt: skip
    return bytes(msg.pack(mav))


def test_decode_yields_a_fix_counts_other_messages_and_refuses_garbled_bytes() -> None:
    src = _source()
    hb = (
        mavlink2.MAVLink(None, *ALICE)
        .heartbeat_encode(6, 8, 0, 0, 4)
        .pack(mavlink2.MAVLink(None, *ALICE))
    )
    items = src.decode(_packet() + bytes(hb), T0_S)
    assert len(items) == 1 and isinstance(items[0], DecodedFix)
    assert items[0].fix.target_id == "alice" and items[0].source == "mavlink"
    assert src.counters["ignored"] == 1 and src.counters["follow_target"] == 1
    bad = bytearray(_packet(stamp_ms=2000))
    bad[20] ^= 0xFF  # a flipped bit: the CRC fails
    (refusal,) = src.decode(bytes(bad), T0_S + 1)
    assert isinstance(refusal, SourceRefusal) and refusal.reason == "garbled"
    (noise,) = src.decode(b"\xfd\x01garbage", T0_S + 2)
    assert isinstance(noise, SourceRefusal) and noise.reason == "garbled"
    (stranger,) = src.decode(_packet(sender=(66, 1)), T0_S + 3)
    assert isinstance(stranger, SourceRefusal) and stranger.reason == "unknown_sender"


def test_with_a_key_only_packets_signed_with_it_are_accepted() -> None:
    key, other = bytes(range(32)), bytes(32)
    src = _source(key)
    (unsigned,) = src.decode(_packet(), T0_S)
    assert isinstance(unsigned, SourceRefusal) and unsigned.reason == "unsigned"
    (forged,) = src.decode(_packet(key=other), T0_S + 1)
    assert isinstance(forged, SourceRefusal) and forged.reason == "bad_signature"
    signed = _packet(key=key)
    (good,) = src.decode(signed, T0_S + 2)
    assert isinstance(good, DecodedFix)
    (again,) = src.decode(signed, T0_S + 3)  # the same bytes once more
    assert isinstance(again, SourceRefusal) and again.reason == "replayed"


def test_a_sending_link_is_refused() -> None:
    with pytest.raises(ConfigError, match="must listen"):
        FollowTargetConfig("udpout:127.0.0.1:14560", FollowTargetPolicy({}))


# ------------------------------------------------------------------ the intake


def _intake(allow: tuple[str, ...] = ()) -> tuple[FixIntake, list[TargetFix]]:
    fixes: list[TargetFix] = []
    gate = FixGate(GateConfig(allow=allow))
    return FixIntake(_NoSource(), gate, fixes.append, clock=lambda: T0_S + 2.0), fixes


class _NoSource:
    async def wait_connected(self) -> None: ...

    async def wait_disconnected(self) -> None: ...

    async def messages(self):  # type: ignore[no-untyped-def]
        return
        yield


def _decoded(t_s: float, tid: str = "alice", lat: float = 47.3977) -> DecodedFix:
    return DecodedFix(TargetFix(tid, t_s, lat, 8.5456), "mavlink", "FOLLOW_TARGET from 201/190")


def test_decoded_fixes_pass_the_same_gate_and_the_intake_knows_their_source() -> None:
    intake, fixes = _intake()
    assert intake.handle(_decoded(T0_S + 1.0)) is None  # unconfirmed: held, as over MQTT
    assert intake.handle(_decoded(T0_S + 2.0)) is not None
    assert [f.t_s for f in fixes] == [T0_S + 1.0, T0_S + 2.0]  # the held one first
    assert intake.sources == {"alice": "mavlink"}
    assert intake.handle(_decoded(T0_S - 60.0)) is None
    assert intake.rejections["from_past"] == 1 and intake.rejections["unconfirmed"] == 1


def test_source_refusals_are_counted_and_change_nothing_else() -> None:
    intake, fixes = _intake(allow=("alice",))
    items: list[FixItem] = [SourceRefusal("garbled", "bad CRC", "udpin:x"),
                            SourceRefusal("flood", "queue full", "udpin:x", count=7)]  # fmt: skip
    for item in items:
        assert intake.handle(item) is None
    assert dict(intake.rejections) == {"garbled": 1, "flood": 7}
    assert intake.counters["received"] == 8 and intake.counters["rejected"] == 8
    assert fixes == [] and intake.gate.targets == {} and intake.sources == {}
    assert intake.handle(_decoded(T0_S + 1.0, tid="mallory")) is None  # the allow-list holds
    assert intake.rejections["not_allowed"] == 1


def test_decode_never_raises_on_mutated_or_random_bytes() -> None:
    """Every cut, flipped or random datagram is refused or decoded, never an exception."""
    import random

    rng = random.Random(5)
    src = _source()
    good = _packet()
    for k in range(2000):
        data = bytearray(good)
        if k % 3 == 0:
            data = bytearray(rng.randbytes(rng.randrange(0, 120)))
        elif k % 3 == 1:
            data = data[: rng.randrange(0, len(data))]
        else:
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
        for item in src.decode(bytes(data), T0_S + k):
            assert isinstance(item, DecodedFix | SourceRefusal)
    assert src.counters["datagrams"] == 2000


def test_a_mavlink1_packet_is_read_too() -> None:
    """A ground station capped at MAVLink 1 (QGC before PROTOCOL_VERSION) still counts."""
    mav = mavlink2.MAVLink(None, *ALICE)
    nan3 = [math.nan] * 3
    msg = mav.follow_target_encode(1000, EST_POS, LAT_E7, LON_E7, 488.0, nan3, nan3,
                                   [1.0, *nan3], nan3, nan3, 0)  # fmt: skip
    v1 = bytes(msg.pack(mav, force_mavlink1=True))
    assert v1[0] == 0xFE
    (item,) = _source().decode(v1, T0_S)
    assert isinstance(item, DecodedFix) and item.fix.speed_m_s is None
