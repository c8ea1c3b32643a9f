"""Which MQTT topics carry target fixes, and the target id each topic names.

Two topic filters are configured (``[mqtt] fix_topic`` and ``owntracks_topic``):

* the native filter has exactly one ``+`` level, the target id
  (default ``gcs-tracker/targets/+/fix``); ids match ``[A-Za-z0-9_.-]+``, since the
  tracker builds topics and broker ACL entries from them;
* the OwnTracks filter has exactly two ``+`` levels, the user and the device
  (default ``owntracks/+/+``); the target id is ``"{user}/{device}"``. OwnTracks names
  come from people: the user is often an e-mail address (the broker login) and the
  device a phone's name, so each may hold any printable character, ``@`` and spaces
  included, except ``/`` (MQTT never delivers ``+`` or ``#`` inside a topic name).

A topic that matches the native filter is native even if the OwnTracks filter matches
it too. :meth:`FixTopics.match` is the one place a topic becomes an id.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from gcs_tracker.errors import ConfigError, FixRejectedError
from gcs_tracker.service.domain.reject_reason import RejectReason, quote

FIX_TOPIC_PREFIX = "gcs-tracker/targets"
FIX_TOPIC_FILTER = f"{FIX_TOPIC_PREFIX}/+/fix"
OWNTRACKS_TOPIC_FILTER = "owntracks/+/+"
MAX_ID_CHARS = 64  # default limit of a target id's length (configurable up to ID_CHARS_LIMIT)
ID_CHARS_LIMIT = 256  # no configuration admits a longer id

NATIVE_ID = re.compile(r"[A-Za-z0-9_.\-]+")
# printable, no "/" (the separator), no MQTT wildcard, no control character; not blank
OWNTRACKS_NAME = re.compile(r"(?=.*[^\s])[^/+#\x00-\x1f\x7f-\x9f]+")

TopicKind = Literal["native", "owntracks"]


def is_owntracks_id(target_id: str) -> bool:
    """``"{user}/{device}"`` with two valid OwnTracks names.

    >>> is_owntracks_id("alice@example.org/Alice's phone")
    True
    >>> is_owntracks_id("alice/")
    False
    """
    user, sep, device = target_id.partition("/")
    return bool(sep) and all(OWNTRACKS_NAME.fullmatch(n) for n in (user, device))


def is_target_id(target_id: str) -> bool:
    """A native id or an OwnTracks ``user/device`` id."""
    return bool(NATIVE_ID.fullmatch(target_id)) or is_owntracks_id(target_id)


def _levels(topic_filter: str, name: str, wildcards: int) -> tuple[str, ...]:
    levels = tuple(topic_filter.split("/"))
    if "#" in topic_filter or levels.count("+") != wildcards:
        raise ConfigError(
            f"{name} {topic_filter!r} must have exactly {wildcards} '+' level(s) "
            f"and no '#' (the '+' levels are the target's name)"
        )
    if any(("+" in level and level != "+") or not level for level in levels):
        raise ConfigError(f"{name} {topic_filter!r}: '+' must be a whole level, none empty")
    return levels


@dataclass(frozen=True)
class FixTopics:
    """The native and (optionally) the OwnTracks topic filter; validated when built.

    Raises ConfigError (a ValueError) for a filter of the wrong shape.
    """

    native: str = FIX_TOPIC_FILTER
    owntracks: str | None = OWNTRACKS_TOPIC_FILTER
    _native: tuple[str, ...] = field(init=False, repr=False, compare=False, default=())
    _owntracks: tuple[str, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "_native", _levels(self.native, "fix_topic", 1))
        if self.owntracks is not None:
            object.__setattr__(self, "_owntracks", _levels(self.owntracks, "owntracks_topic", 2))

    def filters(self) -> tuple[str, ...]:
        """The filters to subscribe to."""
        return (self.native,) if self.owntracks is None else (self.native, self.owntracks)

    def match(self, topic: str, max_id_chars: int = MAX_ID_CHARS) -> tuple[str, TopicKind]:
        """Target id and wire format of a topic; raises ``FixRejectedError``.

        ``bad_topic`` for a topic of neither filter or a bad name; ``id_too_long`` for
        an id (``user/device`` for OwnTracks) longer than ``max_id_chars``.

        >>> FixTopics().match("gcs-tracker/targets/t1/fix")
        ('t1', 'native')
        >>> FixTopics().match("owntracks/bob@example.org/bob phone")
        ('bob@example.org/bob phone', 'owntracks')
        """
        levels = topic.split("/")
        native = _captured(self._native, levels)
        if native is not None:
            (target_id,) = native
            _check_id_length(target_id, max_id_chars)
            if NATIVE_ID.fullmatch(target_id):
                return target_id, "native"
            raise FixRejectedError(
                RejectReason.BAD_TOPIC,
                f"target id {quote(target_id)} in {quote(topic)} must match [A-Za-z0-9_.-]+",
            )
        owntracks = None if self.owntracks is None else _captured(self._owntracks, levels)
        if owntracks is not None:
            target_id = "/".join(owntracks)
            _check_id_length(target_id, max_id_chars)
            if is_owntracks_id(target_id):
                return target_id, "owntracks"
            raise FixRejectedError(
                RejectReason.BAD_TOPIC, f"invalid OwnTracks user/device in {quote(topic)}"
            )
        raise FixRejectedError(
            RejectReason.BAD_TOPIC,
            f"topic {quote(topic)} matches neither {', '.join(map(repr, self.filters()))}",
        )

    def native_topic(self, target_id: str) -> str:
        """The native topic of a target (the filter with its ``+`` replaced)."""
        if not NATIVE_ID.fullmatch(target_id):
            raise FixRejectedError(RejectReason.BAD_TOPIC, f"invalid target id {quote(target_id)}")
        return self.native.replace("+", target_id)


def _captured(filter_levels: tuple[str, ...], levels: list[str]) -> tuple[str, ...] | None:
    """The ``+`` levels of a topic that matches the filter, or None."""
    if len(filter_levels) != len(levels):
        return None
    if any(f != "+" and f != level for f, level in zip(filter_levels, levels, strict=True)):
        return None
    return tuple(level for f, level in zip(filter_levels, levels, strict=True) if f == "+")


def _check_id_length(target_id: str, max_id_chars: int) -> None:
    if len(target_id) > max_id_chars:
        raise FixRejectedError(
            RejectReason.ID_TOO_LONG,
            f"target id {quote(target_id)} is longer than {max_id_chars} characters",
        )


DEFAULT_TOPICS = FixTopics()
