"""Why the service stopped: each reason is the process exit code."""

from __future__ import annotations

import enum


class ExitReason(enum.IntEnum):
    """Why the service stopped; the value is the process exit code.

    Code 2 (a configuration error, before the service starts) is the command line's:
    :data:`gcs_tracker.config.run.CONFIG_ERROR_EXIT`.
    """

    STOPPED = 0  # signal or requested stop: vehicle left hovering or landing
    HANDSHAKE_FAILED = 3  # no heartbeat, arm / take-off / mode switch refused, GCS failsafe unset
    TELEMETRY_LOST = 4  # no telemetry for telemetry_timeout_s
    LINK_FAILED = 5  # the vehicle link raised while flying
    INTAKE_FAILED = 6  # the fix source ended or failed
    TRACKER_STALLED = 7  # no fresh command for max_command_age_s: setpoints stopped, held
    COMMAND_LOST = 8  # the vehicle left OFFBOARD or disarmed: setpoints stopped, nothing sent
    LINK_DEGRADED = 9  # link delay or telemetry age beyond its limit: stopped, held
    BROKER_REFUSED = 10  # the MQTT broker refused the credentials (before arming, if at start)
    BATTERY_LOW = 11  # battery below mavlink.return_below_battery_share: handed back with RTL
