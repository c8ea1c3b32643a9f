"""Wire formats of target fixes: native v1 and OwnTracks, and every rejection reason."""

from __future__ import annotations

import base64
import calendar
import json
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_tracker.errors import FixRejectedError, InputError
from gcs_tracker.service.domain.fix_schema import (
    MAX_PAYLOAD_BYTES,
    RejectReason,
    TargetFix,
    encode_fix,
    parse_fix,
)
from gcs_tracker.service.domain.fix_topics import FixTopics

TOPIC = "gcs-tracker/targets/walker-1/fix"
OT_TOPIC = "owntracks/alice/phone"


def native(**fields: object) -> bytes:
    body: dict[str, object] = {"v": 1, "lat_deg": 47.37, "lon_deg": 8.54, "t_gps_s": 1.7e9}
    body.update(fields)
    return json.dumps({k: v for k, v in body.items() if v is not ...}).encode()


def owntracks(**fields: object) -> bytes:
    body: dict[str, object] = {
        "_type": "location",
        "lat": 47.37,
        "lon": 8.54,
        "tst": 1_700_000_000,
        "tid": "al",
        "batt": 80,
        "conn": "m",
    }
    body.update(fields)
    return json.dumps({k: v for k, v in body.items() if v is not ...}).encode()


def reason_of(topic: str, payload: bytes) -> str:
    with pytest.raises(FixRejectedError) as info:
        parse_fix(topic, payload)
    assert isinstance(info.value, InputError)
    assert str(info.value).startswith(info.value.reason + ": ")
    return info.value.reason


def test_native_fix_with_all_fields() -> None:
    fix = parse_fix(
        TOPIC,
        native(alt_m=410.5, speed_m_s=1.5, course_deg=270.0, accuracy_m=4.0),
    )
    assert fix == TargetFix("walker-1", 1.7e9, 47.37, 8.54, 410.5, 1.5, 1.5 * math.pi, 4.0)


def test_native_minimal_fix_defaults() -> None:
    fix = parse_fix(TOPIC, native(lat_deg=-33, lon_deg=151))  # integers are numbers
    assert (fix.lat_deg, fix.lon_deg, fix.alt_m) == (-33.0, 151.0, 0.0)
    assert fix.speed_m_s is None and fix.course_rad is None and fix.accuracy_m is None


def test_iso_time_is_converted_to_unix_seconds() -> None:
    expected = calendar.timegm((2024, 3, 1, 12, 30, 15)) + 0.25
    fix = parse_fix(TOPIC, native(t_gps_s=..., time="2024-03-01T14:30:15.25+02:00"))
    assert fix.t_s == pytest.approx(expected, abs=1e-6)


def test_course_360_wraps_to_zero() -> None:
    assert parse_fix(TOPIC, native(course_deg=360.0)).course_rad == 0.0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b'{"v": 1, "lat_deg": 47', RejectReason.MALFORMED_JSON),
        (b"\xff\xfe\x00garbage", RejectReason.MALFORMED_JSON),
        (b"", RejectReason.MALFORMED_JSON),
        (b"[1, 2, 3]", RejectReason.SCHEMA),
        (b"null", RejectReason.SCHEMA),
        (native(v=2), RejectReason.SCHEMA),
        (native(v=...), RejectReason.SCHEMA),
        (native(lat_deg="47.37"), RejectReason.SCHEMA),  # strict: strings are not numbers
        (native(lon_deg=True), RejectReason.SCHEMA),  # nor are booleans
        (native(lat_deg=...), RejectReason.SCHEMA),
        (native(t_gps_s=...), RejectReason.SCHEMA),  # no time at all
        (native(time="2024-03-01T12:00:00Z"), RejectReason.SCHEMA),  # both times
        (native(t_gps_s=..., time="2024-03-01T12:00:00"), RejectReason.SCHEMA),  # no zone
        (native(t_gps_s=..., time="yesterday"), RejectReason.SCHEMA),
        (b'{"v": 1, "lat_deg": NaN, "lon_deg": 8, "t_gps_s": 1}', RejectReason.NAN),
        (b'{"v": 1, "lat_deg": 1, "lon_deg": Infinity, "t_gps_s": 1}', RejectReason.NAN),
        (b'{"v": 1, "lat_deg": 1, "lon_deg": 2, "t_gps_s": 1e999}', RejectReason.NAN),
        (native(lat_deg=90.0001), RejectReason.OUT_OF_RANGE),
        (native(lon_deg=-180.5), RejectReason.OUT_OF_RANGE),
        (native(speed_m_s=-0.1), RejectReason.OUT_OF_RANGE),
        (native(speed_m_s=151.0), RejectReason.OUT_OF_RANGE),
        (native(course_deg=360.1), RejectReason.OUT_OF_RANGE),
        (native(accuracy_m=-1), RejectReason.OUT_OF_RANGE),
        (native(t_gps_s=-5), RejectReason.OUT_OF_RANGE),
        (native(heading=3), RejectReason.UNKNOWN_FIELD),
        (native(Lat_deg=3), RejectReason.UNKNOWN_FIELD),
    ],
)
def test_native_rejections(payload: bytes, reason: RejectReason) -> None:
    assert reason_of(TOPIC, payload) == reason


def test_nan_wins_over_other_errors_and_message_names_the_field() -> None:
    with pytest.raises(FixRejectedError) as info:
        parse_fix(TOPIC, b'{"v": 1, "lat_deg": NaN, "extra": 1}')
    assert info.value.reason == RejectReason.NAN
    assert "lat_deg" in str(info.value) and "walker-1" in str(info.value)


def test_size_cap_is_exact() -> None:
    base = native()
    at_cap = base + b" " * (MAX_PAYLOAD_BYTES - len(base))
    assert parse_fix(TOPIC, at_cap).lat_deg == 47.37
    assert reason_of(TOPIC, at_cap + b" ") == RejectReason.TOO_LARGE
    assert reason_of(TOPIC, b"{" * 10**6) == RejectReason.TOO_LARGE


@pytest.mark.parametrize(
    "topic",
    [
        "gcs-tracker/targets/fix",
        "gcs-tracker/targets/a/b/fix",
        "gcs-tracker/targets/a/pos",
        "gcs-tracker/targets//fix",
        "gcs-tracker/targets/bad id/fix",
        "owntracks/alice",
        "owntracks/alice/phone/event",
        "owntracks//phone",
        "other/topic",
    ],
)
def test_bad_topics(topic: str) -> None:
    assert reason_of(topic, native()) == RejectReason.BAD_TOPIC


@pytest.mark.parametrize(
    ("topic", "limit"),
    [
        ("gcs-tracker/targets/" + "x" * 65 + "/fix", 64),
        ("gcs-tracker/targets/" + "x" * 60_000 + "/fix", 64),
        ("gcs-tracker/targets/abcdef/fix", 5),
        ("owntracks/" + "u" * 40 + "/" + "d" * 30, 64),  # user/device: 71 characters
    ],
)
def test_ids_longer_than_the_limit_are_refused_with_their_own_reason(
    topic: str, limit: int
) -> None:
    with pytest.raises(FixRejectedError) as info:
        parse_fix(topic, native(), max_id_chars=limit)
    assert info.value.reason == RejectReason.ID_TOO_LONG
    assert len(str(info.value)) < 200  # the message quotes a bounded part of the id


def test_an_id_at_the_limit_is_accepted() -> None:
    fix = parse_fix("gcs-tracker/targets/" + "x" * 64 + "/fix", native())
    assert fix.target_id == "x" * 64
    assert parse_fix("gcs-tracker/targets/abcde/fix", native(), max_id_chars=5).target_id == "abcde"


@pytest.mark.parametrize("kind", ["walk", "bike", "car"])
def test_a_fix_declares_its_kind(kind: str) -> None:
    assert parse_fix(TOPIC, native(kind=kind)).kind == kind
    topic, payload = encode_fix(parse_fix(TOPIC, native(kind=kind)))
    assert parse_fix(topic, payload).kind == kind


@pytest.mark.parametrize("kind", ["jet", 1, "WALK"])
def test_an_unknown_kind_is_a_schema_error(kind: object) -> None:
    assert reason_of(TOPIC, native(kind=kind)) == RejectReason.SCHEMA
    assert parse_fix(TOPIC, native()).kind is None  # absent: undeclared


def test_topic_ids() -> None:
    assert FixTopics().match("gcs-tracker/targets/Car_2.b/fix") == ("Car_2.b", "native")
    assert FixTopics().match(OT_TOPIC) == ("alice/phone", "owntracks")


@pytest.mark.parametrize(
    ("topic", "target_id"),
    [
        ("owntracks/alice@example.org/phone", "alice@example.org/phone"),
        ("owntracks/alice/Alice's iPhone", "alice/Alice's iPhone"),
        (
            "owntracks/jean-luc.picard@example.fr/Pixel 8 Pro",
            "jean-luc.picard@example.fr/Pixel 8 Pro",
        ),
        ("owntracks/zoë/téléphone", "zoë/téléphone"),
    ],
)
def test_owntracks_names_with_at_signs_spaces_and_accents(topic: str, target_id: str) -> None:
    """The user is often the broker login, an e-mail address; the device a phone's name."""
    fix = parse_fix(topic, owntracks())
    assert fix.target_id == target_id
    assert TargetFix(target_id, 1.0, 1.0, 2.0).target_id == target_id


@pytest.mark.parametrize(
    "topic", ["owntracks/ /phone", "owntracks/alice/\tphone\x07", "owntracks/alice/\x00"]
)
def test_owntracks_names_of_blanks_or_control_characters_are_refused(topic: str) -> None:
    assert reason_of(topic, owntracks()) == RejectReason.BAD_TOPIC


def test_configured_topics_are_honoured() -> None:
    topics = FixTopics("fleet/42/+/position", "phones/tracks/+/+")
    fix = parse_fix("fleet/42/walker-1/position", native(), topics=topics)
    assert fix.target_id == "walker-1"
    ot = parse_fix("phones/tracks/bob@example.org/bob phone", owntracks(), topics=topics)
    assert ot.target_id == "bob@example.org/bob phone"
    for default_topic in (TOPIC, OT_TOPIC, "fleet/41/walker-1/position"):
        with pytest.raises(FixRejectedError, match=r"bad_topic.*fleet/42/"):
            parse_fix(default_topic, native(), topics=topics)
    assert topics.native_topic("walker-1") == "fleet/42/walker-1/position"
    no_ot = FixTopics("fleet/+/fix", None)
    assert no_ot.filters() == ("fleet/+/fix",)
    with pytest.raises(FixRejectedError, match="bad_topic"):
        parse_fix(OT_TOPIC, owntracks(), topics=no_ot)


@pytest.mark.parametrize(
    ("native_filter", "ot_filter"),
    [
        ("gcs-tracker/targets/fix", "owntracks/+/+"),  # no '+' for the id
        ("gcs-tracker/+/+/fix", "owntracks/+/+"),  # two
        ("gcs-tracker/targets/#", "owntracks/+/+"),
        ("gcs-tracker/targets/+/fix", "owntracks/+"),  # user only
        ("gcs-tracker/targets/+/fix", "owntracks/#"),
        ("gcs-tracker/targets/id+/fix", "owntracks/+/+"),  # '+' not a whole level
        ("gcs-tracker//+/fix", "owntracks/+/+"),
    ],
)
def test_topic_filters_of_the_wrong_shape_are_configuration_errors(
    native_filter: str, ot_filter: str
) -> None:
    with pytest.raises(ValueError, match="topic"):
        FixTopics(native_filter, ot_filter)


def ios_location_with_poi_image(image_bytes: int) -> bytes:
    """What the iOS app publishes when the user attaches a photo to a POI: the usual
    location keys, ``poi``, ``imagename`` and a base64 JPEG thumbnail ``image``."""
    rng = random.Random(4)
    jpeg = b"\xff\xd8\xff\xe0" + bytes(rng.randrange(256) for _ in range(image_bytes - 4))
    body = {
        "_type": "location", "BSSID": "a4:2b:b0:11:22:33", "SSID": "cafe", "acc": 5,
        "alt": 410, "batt": 78, "bs": 1, "conn": "w", "created_at": 1_700_000_003,
        "image": base64.b64encode(jpeg).decode(), "imagename": "IMG_0042.jpeg",
        "inregions": ["home"], "lat": 47.37, "lon": 8.54, "m": 2, "poi": "Lunch",
        "t": "u", "tid": "al", "topic": "owntracks/alice/phone", "tst": 1_700_000_000,
        "vac": 3, "vel": 4,
    }  # fmt: skip
    return json.dumps(body).encode()


def test_a_location_with_a_poi_image_is_accepted_and_the_image_ignored() -> None:
    payload = ios_location_with_poi_image(4600)
    assert 6000 < len(payload) < 7000  # the 6 kB message a real phone sent
    fix = parse_fix(OT_TOPIC, payload)
    assert (fix.lat_deg, fix.t_s, fix.accuracy_m) == (47.37, 1_700_000_000.0, 5.0)
    assert fix.speed_m_s == pytest.approx(4 / 3.6)


def test_the_owntracks_size_limit_still_protects() -> None:
    payload = ios_location_with_poi_image(60_000)  # about 80 kB
    with pytest.raises(FixRejectedError, match="too_large: owntracks payload of"):
        parse_fix(OT_TOPIC, payload)
    assert parse_fix(OT_TOPIC, payload, max_owntracks_payload_bytes=len(payload)).lat_deg == 47.37
    with pytest.raises(FixRejectedError, match="too_large"):  # the native limit is its own
        parse_fix(TOPIC, native() + b" " * 5000)


def test_owntracks_location_converts_units() -> None:
    fix = parse_fix(OT_TOPIC, owntracks(vel=36, cog=180, acc=12, alt=420))
    assert fix.target_id == "alice/phone"
    assert fix.t_s == 1_700_000_000.0
    assert fix.speed_m_s == pytest.approx(10.0)  # 36 km/h
    assert fix.course_rad == pytest.approx(math.pi)
    assert (fix.accuracy_m, fix.alt_m) == (12.0, 420.0)


def test_owntracks_unknown_speed_and_course_are_none() -> None:
    fix = parse_fix(OT_TOPIC, owntracks(vel=-1, cog=-1))
    assert fix.speed_m_s is None and fix.course_rad is None


@pytest.mark.parametrize("kind", ["lwt", "transition", "waypoint", "card", "status", "cmd"])
def test_owntracks_other_types_are_ignored_with_reason(kind: str) -> None:
    assert reason_of(OT_TOPIC, json.dumps({"_type": kind, "tst": 1}).encode()) == "ignored_type"


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (owntracks(_type=...), RejectReason.SCHEMA),
        (owntracks(tst=...), RejectReason.SCHEMA),
        (owntracks(tst=1.7e9), RejectReason.SCHEMA),  # tst is an integer
        (owntracks(lat=91), RejectReason.OUT_OF_RANGE),
        (owntracks(acc=-3), RejectReason.OUT_OF_RANGE),
        (owntracks(vel=1000), RejectReason.OUT_OF_RANGE),
        (b'{"_type": "location", "lat": NaN, "lon": 1, "tst": 1}', RejectReason.NAN),
        (b'{"_type": "location"', RejectReason.MALFORMED_JSON),
    ],
)
def test_owntracks_rejections(payload: bytes, reason: RejectReason) -> None:
    assert reason_of(OT_TOPIC, payload) == reason


def test_target_fix_validates_itself() -> None:
    with pytest.raises(FixRejectedError, match="nan"):
        TargetFix("a", math.nan, 1.0, 2.0)
    with pytest.raises(FixRejectedError, match="out_of_range"):
        TargetFix("a", 1.0, 1.0, 2.0, course_rad=7.0)
    with pytest.raises(FixRejectedError, match="bad_topic"):
        TargetFix("a b", 1.0, 1.0, 2.0)


fixes = st.builds(
    TargetFix,
    target_id=st.from_regex(r"[A-Za-z0-9_.\-]{1,64}", fullmatch=True),
    t_s=st.floats(0.0, 4e9),
    lat_deg=st.floats(-90.0, 90.0),
    lon_deg=st.floats(-180.0, 180.0),
    alt_m=st.floats(-1000.0, 9000.0),
    speed_m_s=st.none() | st.floats(0.0, 150.0),
    course_rad=st.none() | st.floats(0.0, 2 * math.pi, exclude_max=True),
    accuracy_m=st.none() | st.floats(0.0, 1000.0),
)


@given(fixes)
@settings(max_examples=200, deadline=None)
def test_encode_parse_round_trip(fix: TargetFix) -> None:
    topic, payload = encode_fix(fix)
    back = parse_fix(topic, payload)
    assert back.target_id == fix.target_id
    assert (back.t_s, back.lat_deg, back.lon_deg, back.alt_m) == (
        fix.t_s,
        fix.lat_deg,
        fix.lon_deg,
        fix.alt_m,
    )
    assert (back.speed_m_s, back.accuracy_m) == (fix.speed_m_s, fix.accuracy_m)
    if fix.course_rad is None:
        assert back.course_rad is None
    else:
        assert back.course_rad is not None
        d = (back.course_rad - fix.course_rad + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 1e-9


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=12,
)
field_names = st.sampled_from(
    ["v", "lat_deg", "lon_deg", "alt_m", "t_gps_s", "time", "speed_m_s", "course_deg",
     "_type", "lat", "lon", "tst", "vel", "cog", "acc", "alt", "x"]
)  # fmt: skip


@given(
    topic=st.sampled_from([TOPIC, OT_TOPIC, "junk/topic"]),
    body=st.dictionaries(field_names, json_values, max_size=10),
)
@settings(max_examples=300, deadline=None)
def test_arbitrary_json_gives_a_fix_or_a_coded_rejection(
    topic: str, body: dict[str, object]
) -> None:
    payload = json.dumps(body).encode()  # may contain NaN/Infinity tokens
    try:
        fix = parse_fix(topic, payload)
    except FixRejectedError as exc:
        assert exc.reason in set(RejectReason)
    else:
        assert math.isfinite(fix.t_s) and -90 <= fix.lat_deg <= 90


@given(st.binary(max_size=200))
@settings(max_examples=200, deadline=None)
def test_arbitrary_bytes_never_crash(payload: bytes) -> None:
    try:
        parse_fix(TOPIC, payload)
    except FixRejectedError as exc:
        assert exc.reason in set(RejectReason)
