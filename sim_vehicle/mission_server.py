"""The mission protocol of a vehicle that holds no mission, fence or rally points.

A ground station asks each list at connect (QGroundControl: mission, then fence, then
rally; MAVSDK's ``mission_raw`` and ``geofence`` plugins likewise) and waits for
MISSION_COUNT. PX4 answers every MISSION_REQUEST_LIST, of every ``mission_type``, with
MISSION_COUNT; here the count is always 0. Uploads are refused, since the simulator
flies no mission: MISSION_COUNT with items gets MISSION_ACK ``MAV_MISSION_UNSUPPORTED``,
an empty upload (count 0, how a ground station clears a list) and MISSION_CLEAR_ALL
``MAV_MISSION_ACCEPTED``. A MISSION_REQUEST(_INT) for an item of an empty list gets
``MAV_MISSION_INVALID_SEQUENCE``. Every reply echoes the request's ``mission_type``.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20.common import MAVLink_message as Message

MISSION_TYPES = {
    mavlink.MAV_MISSION_TYPE_MISSION: "mission",
    mavlink.MAV_MISSION_TYPE_FENCE: "fence",
    mavlink.MAV_MISSION_TYPE_RALLY: "rally",
    mavlink.MAV_MISSION_TYPE_ALL: "all",
}
MESSAGES = frozenset(
    {"MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_REQUEST_INT",
     "MISSION_REQUEST", "MISSION_ACK", "MISSION_SET_CURRENT"}
)  # fmt: skip


class EmptyMissionServer:
    """Replies to the mission protocol for one vehicle; ``counters`` updated in place."""

    def __init__(self, mav: mavlink.MAVLink, counters: dict[str, int]) -> None:
        self.mav = mav
        self.counters = counters

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def handle(self, msg: Any) -> list[Message]:
        """Replies to one mission-protocol message already addressed to us."""
        kind = msg.get_type()
        mission_type = int(getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION))
        name = MISSION_TYPES.get(mission_type)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_ACK":  # the end of a transfer we did not start: nothing to do
            self._count("rx_mission_ack")
            return []
        if name is None:
            self._count("mission_bad_type")
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if kind == "MISSION_REQUEST_LIST":
            if mission_type == mavlink.MAV_MISSION_TYPE_ALL:  # not a list one can download
                return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            self._count(f"mission_list_{name}")
            return [self.mav.mission_count_encode(*src, 0, mission_type)]
        if kind == "MISSION_CLEAR_ALL":
            self._count(f"mission_clear_{name}")
            return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        if kind == "MISSION_COUNT":
            if int(msg.count) == 0:
                self._count(f"mission_clear_{name}")
                return [self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
            self._count("mission_upload_refused")
            return [self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        if kind == "MISSION_SET_CURRENT":
            self._count("mission_set_current_refused")
            return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        self._count("mission_request_out_of_range")  # MISSION_REQUEST(_INT): no item
        return [self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)]

    def _ack(self, src: tuple[int, int], result: int, mission_type: int) -> Message:
        return self.mav.mission_ack_encode(src[0], src[1], result, mission_type)
