"""Why a target fix was refused (stable codes) and how wire text is quoted in messages.

Below :mod:`fix_topics` and :mod:`fix_schema`, which both refuse with these codes.
"""

from __future__ import annotations

from enum import StrEnum

QUOTE_CHARS = 40  # an id or topic quoted in a message is cut to this many characters


def quote(text: str, limit: int = QUOTE_CHARS) -> str:
    """``repr`` of ``text`` cut to ``limit`` characters (with its full length if cut).

    Messages, logs and the status quote ids and topics from the wire through this, so
    a 60 kB topic never becomes a 60 kB log line.

    >>> quote("alice")
    "'alice'"
    >>> quote("x" * 100, limit=4)
    "'xxxx'... (100 chars)"
    """
    if len(text) <= limit:
        return repr(text)
    return f"{text[:limit]!r}... ({len(text)} chars)"


class RejectReason(StrEnum):
    """Why a message was not accepted as a fix (stable codes, counted by the service)."""

    MALFORMED_JSON = "malformed_json"
    SCHEMA = "schema"
    NAN = "nan"
    OUT_OF_RANGE = "out_of_range"
    UNKNOWN_FIELD = "unknown_field"
    TOO_LARGE = "too_large"
    BAD_TOPIC = "bad_topic"
    IGNORED_TYPE = "ignored_type"  # OwnTracks message that is not a location
    FROM_FUTURE = "from_future"
    FROM_PAST = "from_past"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    TOO_MANY_TARGETS = "too_many_targets"
    ID_TOO_LONG = "id_too_long"  # longer than the configured max_id_chars
    NOT_ALLOWED = "not_allowed"  # not on the allow-list (targets.allow)
    UNCONFIRMED = "unconfirmed"  # first fix of an unlisted id, held until a second confirms it
    TOO_FAR = "too_far"  # farther than max_distance_m from the reference point
    IMPLAUSIBLE_SPEED = "implausible_speed"  # faster than its kind allows since its last fix
    KIND_CHANGED = "kind_changed"  # declares another kind than its first accepted fix
    CONFLICT = "conflict"  # the target is in conflict (two inconsistent streams)
