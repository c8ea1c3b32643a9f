"""The service's ports: what it needs from the vehicle, the fix source and the status sink.

:class:`VehicleLink` (with its value types :class:`VehicleTelemetry`,
:class:`LinkCounters`; where the vehicle is: ``domain.link_address``) has three adapters:
``adapters.mavlink.link.MavlinkLink`` (pymavlink over UDP, TCP or serial),
``adapters.mavsdk.link.MavsdkLink`` (the native MAVSDK 4 binding) and
``adapters.fake.link.FakeLink`` (in memory, for unit tests).
:class:`FixSource` yields :class:`RawMessage` values (MQTT:
``adapters.mqtt.fix_source.MqttFixSource``; in memory: ``adapters.fake.fix_source``), or
:class:`DecodedFix` and :class:`SourceRefusal` values (MAVLink FOLLOW_TARGET:
``adapters.mavlink.follow_target.FollowTargetSource``);
:class:`StatusSink` receives the status document and the service events
(``adapters.mqtt.status_sink``; in memory: ``adapters.fake.status_sink``) and
:class:`Publisher` is the bytes-on-a-topic port it publishes through.
:class:`ViewSink` takes the operator page's snapshots (``adapters.web.server``).
:class:`GimbalControl` is the camera gimbal's manager (``adapters.mavlink.gimbal``).

Everything crossing this port is in MAVLink's conventions (NED, aerospace roll/pitch/yaw,
thrust normalised 0..1). The service converts to and from the paper's frame with
``gcs_tracker.frames``, the one place for such conversions.

The handshake the service runs (PX4's mode names; an ArduPilot Copter link follows the
same steps in its own conventions, ``domain/autopilot_conventions.py``)::

    await link.connect(timeout_s)          # HEARTBEAT from an autopilot
    await link.arm()                       # MAV_CMD_COMPONENT_ARM_DISARM, then armed flag seen
    await link.takeoff(alt_m)              # MAV_CMD_NAV_TAKEOFF, returns once alt_m is reached
    await link.start_attitude_control()    # stream setpoints, then switch to OFFBOARD
    while tracking:
        await link.send_attitude(roll_rad, pitch_rad, thrust01)
    await link.hold()  # or land()         # AUTO.LOITER / AUTO.LAND, then setpoints stop

Every wait has a timeout; every failure raises :class:`gcs_tracker.errors.LinkError`
with a message naming the step and the reason.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, Protocol, Self

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import InputError
from gcs_tracker.service.domain.gimbal_report import GimbalAttitude, GimbalManagerInfo
from gcs_tracker.service.domain.service_event import ServiceEvent
from gcs_tracker.service.domain.setpoint_checks import (
    TAKEOFF_TOLERANCE_FRAC as TAKEOFF_TOLERANCE_FRAC,
)
from gcs_tracker.service.domain.setpoint_checks import TAKEOFF_TOLERANCE_M as TAKEOFF_TOLERANCE_M
from gcs_tracker.service.domain.setpoint_checks import (
    check_attitude_setpoint as check_attitude_setpoint,
)
from gcs_tracker.service.domain.setpoint_checks import (
    check_takeoff_altitude as check_takeoff_altitude,
)
from gcs_tracker.service.domain.setpoint_checks import takeoff_tolerance_m as takeoff_tolerance_m
from gcs_tracker.service.domain.target_fix import TargetFix

# PX4 flight-mode names as the adapters report them in VehicleTelemetry.mode (another
# firmware's are in its AutopilotConventions).
MODE_OFFBOARD = "OFFBOARD"
MODE_HOLD = "AUTO.LOITER"
MODE_LAND = "AUTO.LAND"
MODE_TAKEOFF = "AUTO.TAKEOFF"
MODE_RTL = "AUTO.RTL"

# Default waits (s). A command's timeout covers all its retries and the confirmation
# (mode seen in HEARTBEAT, armed flag seen), not one attempt.
CONNECT_TIMEOUT_S = 10.0
COMMAND_TIMEOUT_S = 5.0
TAKEOFF_TIMEOUT_S = 60.0
TELEMETRY_TIMEOUT_S = 2.0


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise InputError(f"VehicleTelemetry.{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class VehicleTelemetry:
    """One snapshot of the vehicle's state, in MAVLink conventions.

    Parameters
    ----------
    t_s : float
        Vehicle time (s since the autopilot booted) of the newest message in the snapshot.
    pos_ned_m : tuple of 3 floats
        Local position north, east, down (m) from the autopilot's local origin.
    vel_ned_m_s : tuple of 3 floats
        Velocity north, east, down (m/s).
    roll_rad, pitch_rad, yaw_rad : float
        Aerospace attitude (roll right-wing-down positive, pitch nose-up positive,
        yaw 0 = north).
    lat_deg, lon_deg : float
        WGS84 position; NaN until the autopilot has reported one.
    alt_m : float
        Altitude above home (m); NaN until the autopilot has reported one.
    armed : bool
    mode : str
        The firmware's flight mode name, e.g. PX4's ``"OFFBOARD"``, ``"AUTO.LOITER"`` or
        ArduCopter's ``"GUIDED"``, ``"LOITER"``; ``"UNKNOWN"`` before the first HEARTBEAT
        or for a mode this package does not know.
    received_monotonic_s : float
        ``time.monotonic()`` on this host when the snapshot was made.
    battery_remaining_frac : float
        Battery state of charge 0..1; NaN when not reported.
    home : GeoOrigin or None
        The autopilot's home (HOME_POSITION; its altitude is AMSL as MAVLink gives it),
        or None until reported. The service may use it as the geodetic origin.
    autopilot : str
        Whose conventions ``mode`` follows: ``"px4"`` or ``"ardupilot"``
        (:mod:`gcs_tracker.service.domain.autopilot_conventions`).

    Raises
    ------
    InputError
        For a non-finite time, position, velocity or attitude, or a latitude/longitude
        out of range.
    """

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    armed: bool
    mode: str
    received_monotonic_s: float
    battery_remaining_frac: float = math.nan
    home: GeoOrigin | None = None
    autopilot: str = "px4"

    def __post_init__(self) -> None:
        if len(self.pos_ned_m) != 3 or len(self.vel_ned_m_s) != 3:
            raise InputError("VehicleTelemetry position and velocity need 3 components (NED)")
        for name in ("t_s", "roll_rad", "pitch_rad", "yaw_rad", "received_monotonic_s"):
            _finite(name, getattr(self, name))
        for i, v in enumerate(self.pos_ned_m):
            _finite(f"pos_ned_m[{i}]", v)
        for i, v in enumerate(self.vel_ned_m_s):
            _finite(f"vel_ned_m_s[{i}]", v)
        if not (math.isnan(self.lat_deg) or -90.0 <= self.lat_deg <= 90.0):
            raise InputError(f"VehicleTelemetry.lat_deg out of range: {self.lat_deg!r}")
        if not (math.isnan(self.lon_deg) or -180.0 <= self.lon_deg <= 180.0):
            raise InputError(f"VehicleTelemetry.lon_deg out of range: {self.lon_deg!r}")
        if math.isinf(self.alt_m):
            raise InputError("VehicleTelemetry.alt_m must be finite or NaN (unknown)")

    @property
    def height_m(self) -> float:
        """Height above home: ``alt_m`` when known, else minus the local down position."""
        return self.alt_m if math.isfinite(self.alt_m) else -self.pos_ned_m[2]


@dataclass(frozen=True)
class LinkCounters:
    """What a link has seen and done since it was created (a snapshot).

    ``bad_packets`` counts undecodable datagrams, bad CRCs and messages with
    impossible values: each was skipped and changed no state. ``setpoints_stale`` counts
    the times the keep-alive stream stopped because the caller stopped sending;
    ``setpoints_rejected`` the setpoints refused for non-finite or out-of-range values.
    ``setpoints_sent`` counts the setpoints handed to the link's library or socket, so it
    never goes down; one whose sending then failed is also in ``commands_failed``. With
    signing on, each refused packet is counted by reason (``*_refused``) and also in
    ``bad_packets``.
    """

    packets_received: int = 0
    bad_packets: int = 0
    heartbeats_received: int = 0
    telemetry_updates: int = 0
    commands_sent: int = 0
    command_retries: int = 0
    commands_failed: int = 0
    setpoints_sent: int = 0
    setpoints_stale: int = 0
    setpoints_rejected: int = 0
    heartbeats_sent: int = 0
    socket_errors: int = 0
    unsigned_refused: int = 0  # MAVLink 2 signing on: packets without a signature
    bad_signature_refused: int = 0  # ... signed with another key, or altered
    replayed_refused: int = 0  # ... a timestamp not newer than the stream's last

    def plus(self, **increments: int) -> LinkCounters:
        """These counters with ``increments`` added (``plus(bad_packets=1)``)."""
        return replace(self, **{k: getattr(self, k) + n for k, n in increments.items()})


class ClosingContext:
    """``async with`` for an adapter: ``__aexit__`` awaits its ``close()``."""

    async def close(self) -> None:
        raise NotImplementedError

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()


class VehicleLink(Protocol):
    """An asynchronous link to one autopilot (PX4 or ArduPilot Copter, each in its own
    conventions: ``domain/autopilot_conventions.py``).

    Commands return only once the vehicle has confirmed them (COMMAND_ACK accepted and
    the resulting state seen in telemetry); they raise ``LinkError`` on refusal or
    timeout. Use as ``async with link: ...`` to have it closed on the way out.
    """

    async def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Open the link and wait for an autopilot's HEARTBEAT; for a firmware that keeps
        flying its control mode when the setpoints stop (ArduCopter), fail
        (``FailsafeUncoveredError``) unless its GCS failsafe covers the tracker's death."""
        ...

    def latest_telemetry(self) -> VehicleTelemetry | None:
        """The newest snapshot, or None before attitude and position have arrived."""
        ...

    async def next_telemetry(self, timeout_s: float = TELEMETRY_TIMEOUT_S) -> VehicleTelemetry:
        """Wait for a snapshot newer than the one current at the call."""
        ...

    def telemetry(self) -> AsyncIterator[VehicleTelemetry]:
        """Every new snapshot, as an async iterator (never ends by itself).

        The iterator does not time out: wrap each ``anext`` in ``asyncio.timeout`` or
        use :meth:`next_telemetry` to bound the wait.
        """
        ...

    def counters(self) -> LinkCounters:
        """Counts of packets, bad packets, commands, retries and setpoints."""
        ...

    def round_trip_s(self) -> float | None:
        """The link's measured round-trip time (wall s), None if unmeasured or unsupported."""
        ...

    async def arm(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Arm the motors; returns once the HEARTBEAT shows the vehicle armed."""
        ...

    async def takeoff(self, alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> None:
        """Take off to ``alt_m`` above home; returns once within tolerance of it."""
        ...

    async def start_attitude_control(
        self,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        thrust01: float = 0.5,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> None:
        """Start streaming this attitude setpoint, then switch to attitude control
        (PX4 OFFBOARD, ArduCopter GUIDED)."""
        ...

    async def set_mode_attitude_control(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Switch to attitude control (OFFBOARD, GUIDED); setpoints must be streaming."""
        ...

    async def send_attitude(self, roll_rad: float, pitch_rad: float, thrust01: float) -> None:
        """Send one attitude setpoint (yaw 0) and make it the one that is kept streaming."""
        ...

    async def hold(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Switch to position hold (AUTO.LOITER; ArduCopter LOITER), then stop streaming."""
        ...

    async def land(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Command a landing (AUTO.LAND; ArduCopter LAND); returns once it is confirmed."""
        ...

    async def return_to_launch(self, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        """Hand the vehicle back with a return (AUTO.RTL; ArduCopter RTL: the autopilot
        flies home and lands); returns once the mode is confirmed, setpoints stopped."""
        ...

    async def close(self) -> None:
        """Stop background tasks and release the connection. Idempotent."""
        ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


# ------------------------------------------------------------- fixes in, status out


@dataclass(frozen=True)
class RawMessage:
    """One message as received: topic and undecoded payload."""

    topic: str
    payload: bytes


@dataclass(frozen=True)
class DecodedFix:
    """A fix its source decoded itself (MAVLink FOLLOW_TARGET), for the gate to judge.

    ``source`` names the source kind (``"mavlink"``), ``where`` the sender for logs and
    messages (``"FOLLOW_TARGET from 201/190"``).
    """

    fix: TargetFix
    source: str
    where: str


@dataclass(frozen=True)
class SourceRefusal:
    """A message its source refused before there was a fix (unknown sender, garbled
    packet, a flood): counted under ``reason`` like any refused fix, ``count`` times (a
    flood's dropped packets are reported at once)."""

    reason: str
    detail: str
    where: str
    count: int = 1


#: what a fix source yields: MQTT messages, or what a MAVLink source decoded or refused
FixItem = RawMessage | DecodedFix | SourceRefusal


class FixSource(Protocol):
    """Anything that yields fix items (the MQTT subscriber, the MAVLink FOLLOW_TARGET
    listener, or the in-memory fake)."""

    def messages(self) -> AsyncIterator[FixItem]:
        """Yield messages until the source is closed (or forever)."""
        ...

    async def wait_connected(self) -> None:
        """Return once the broker has accepted the connection (the credentials are good);
        while the connection is down, once it is back."""
        ...

    async def wait_disconnected(self) -> None:
        """Return once an accepted connection is lost (at once while it is down)."""
        ...


class Publisher(Protocol):
    """Publishes bytes on a topic; raises :class:`BrokerError` when it cannot.

    ``qos`` is the MQTT quality of service (0 at most once, 1 at least once: returns
    once the broker has acknowledged it).
    """

    async def publish(
        self, topic: str, payload: bytes, *, retain: bool = False, qos: int = 0
    ) -> None: ...


class StatusSink(Protocol):
    """Where status documents and service events go (MQTT ``gcs-tracker/status`` and
    ``gcs-tracker/events`` in the service).

    Both raise :class:`BrokerError` when the broker cannot be reached (the service
    carries on) and :class:`InputError` for a malformed document.
    """

    async def publish(self, status: dict[str, Any]) -> None: ...

    async def publish_event(self, event: ServiceEvent) -> None: ...


class ViewSink(Protocol):
    """Where the operator's page gets its snapshots (``adapters.web``).

    :meth:`offer` hands over the newest view document (JSON bytes) and never waits: a
    slow reader loses snapshots or its connection, the service never waits for it.
    :meth:`serve` runs the page's server until cancelled.
    """

    def offer(self, document: bytes) -> None: ...

    async def serve(self) -> None: ...


class GimbalControl(Protocol):
    """The camera gimbal through its gimbal manager (MAVLink gimbal protocol v2).

    ``adapters.mavlink.gimbal.MavlinkGimbal`` (pymavlink); the app's ``gimbal_pointing``
    task runs the sequence. Commands return once acknowledged and raise
    :class:`gcs_tracker.errors.LinkError` on refusal or timeout (wall seconds).
    """

    async def discover(self, timeout_s: float) -> GimbalManagerInfo | None:
        """Ask for GIMBAL_MANAGER_INFORMATION; None if no manager answers in time."""
        ...

    def primary_control(self) -> tuple[int, int] | None:
        """Who GIMBAL_MANAGER_STATUS says is in primary control (None before one arrived)."""
        ...

    @property
    def ours(self) -> tuple[int, int]:
        """Our own system and component id (to compare with :meth:`primary_control`)."""
        ...

    async def take_control(self, timeout_s: float) -> None:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: make us the primary controller."""
        ...

    async def point(self, pitch_deg: float, yaw_deg: float, timeout_s: float) -> float:
        """MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW (pitch from the horizon, yaw from the
        heading); returns the wall seconds from the first send to the ACCEPTED ACK."""
        ...

    async def release(self, timeout_s: float) -> None:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE releasing primary control (if we hold it)."""
        ...

    def attitude(self) -> GimbalAttitude | None:
        """The newest GIMBAL_DEVICE_ATTITUDE_STATUS (None before one arrived)."""
        ...

    async def next_attitude(self, timeout_s: float) -> GimbalAttitude:
        """Wait for a GIMBAL_DEVICE_ATTITUDE_STATUS newer than the current one."""
        ...
