"""The ``[follow_target]`` settings: target fixes over MAVLink FOLLOW_TARGET, beside MQTT.

Off by default. When on, the service listens on ``link`` (a connection string as
``mavlink.link``'s: ``udpin:127.0.0.1:14560`` by default, loopback) for FOLLOW_TARGET
(``service/adapters/mavlink/follow_target.py``) and admits what it decodes through the
same gate as the MQTT fixes (``[targets]``: allow-list, age, speed, conflict). Only the
senders listed in ``senders`` are trusted, each ``"SYSTEM/COMPONENT=TARGET_ID"``
(``"201/190=alice"``; on the command line ``--set follow_target.senders=201/190=a,202/190=b``,
in the environment a JSON list, ``GCS_TRACKER_FOLLOW_TARGET__SENDERS='["201/190=a"]'``);
any other sender is refused (``unknown_sender``). MAVSDK's follow-me sends from its ground
station identity, 245/190 unless configured otherwise, QGroundControl from 255/190.
``signing_key_file`` (32 raw bytes or 64 hex digits, as ``mavlink.signing_key_file``)
makes it accept only packets MAVLink 2-signed with that key. ``kind`` is what the
targets are (walk, bike, car: their speed limit in the gate; none:
``targets.max_speed_m_s``); ``max_rate_hz`` bounds each sender's rate (faster reports are
refused, ``too_frequent``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, field_validator, model_validator

from gcs_tracker.config.sections import Section
from gcs_tracker.service.domain.follow_target import parse_senders
from gcs_tracker.service.domain.link_address import UdpAddress, parse_link_address

if TYPE_CHECKING:
    from collections.abc import Callable

    from gcs_tracker.service.adapters.mavlink.follow_target import FollowTargetSource


class FollowTargetSection(Section):
    """FOLLOW_TARGET as a second fix source (see the module docstring)."""

    enabled: bool = False
    link: str = "udpin:127.0.0.1:14560"
    senders: tuple[str, ...] = ()
    kind: Literal["walk", "bike", "car"] | None = None
    max_rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 20.0
    signing_key_file: Path | None = None

    @field_validator("senders", mode="before")
    @classmethod
    def _comma_list(cls, value: object) -> object:
        if isinstance(value, str):  # --set / environment: "201/190=a,202/190=b"
            return tuple(p for p in (v.strip() for v in value.split(",")) if p)
        return value

    @field_validator("link")
    @classmethod
    def _link_listens(cls, value: str) -> str:
        address = parse_link_address(value)  # ConfigError (a ValueError) names what is wrong
        if isinstance(address, UdpAddress) and not address.listen:
            raise ValueError(f"{value!r} sends (udpout): listen with udpin:HOST:PORT")
        return value.strip()

    @model_validator(mode="after")
    def _senders_parse(self) -> FollowTargetSection:
        parse_senders(self.senders)
        if self.enabled and not self.senders:
            raise ValueError("follow_target.enabled needs senders (SYSTEM/COMPONENT=TARGET_ID)")
        return self


def make_follow_target(
    section: FollowTargetSection, now_s: Callable[[], float]
) -> FollowTargetSource | None:
    """The FOLLOW_TARGET source of the settings (not opened yet), or None when off."""
    if not section.enabled:
        return None
    from gcs_tracker.service.adapters.mavlink.follow_target import (
        FollowTargetConfig,
        FollowTargetSource,
    )
    from gcs_tracker.service.adapters.mavlink.signing import read_signing_key
    from gcs_tracker.service.domain.fix_schema import TargetKind
    from gcs_tracker.service.domain.follow_target import FollowTargetPolicy

    key = None if section.signing_key_file is None else read_signing_key(section.signing_key_file)
    policy = FollowTargetPolicy(
        senders=parse_senders(section.senders),
        max_rate_hz=section.max_rate_hz,
        kind=None if section.kind is None else TargetKind(section.kind),
    )
    return FollowTargetSource(FollowTargetConfig(section.link, policy, key), now_s)
