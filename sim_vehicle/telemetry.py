"""MAVLink telemetry the simulated autopilot emits, built from the autopilot's state.

Default stream rates are in *simulated* time and PX4-like (Hz):

=====================  =====  =================================================
message                rate   note
=====================  =====  =================================================
HEARTBEAT              1      MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4
SYS_STATUS             1      sensors present/enabled/healthy, pre-arm check ok,
                              geofence present and healthy (none loaded), battery
EXTENDED_SYS_STATE     2      landed state
ATTITUDE               50     one per physics tick
LOCAL_POSITION_NED     25
GLOBAL_POSITION_INT    10
GPS_RAW_INT            5      3D fix, 12 satellites
HOME_POSITION          0.5
BATTERY_STATUS         0.5    the battery model (battery.py); PX4's rate
VFR_HUD                4      ground speed, heading, throttle, AMSL altitude, climb
ALTITUDE               1      monotonic/AMSL/local/relative altitude, clearance
ATTITUDE_QUATERNION    off    on request (SET_MESSAGE_INTERVAL)
=====================  =====  =================================================

SET_MESSAGE_INTERVAL changes any of them; REQUEST_MESSAGE additionally serves
AUTOPILOT_VERSION and PROTOCOL_VERSION (300). BATTERY_STATUS, VFR_HUD and ALTITUDE come
at the rates of PX4's "normal" MAVLink mode (``mavlink_main.cpp``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sim_vehicle.attitude_math import euler_rates_to_body_rates, euler_to_quaternion
from sim_vehicle.autopilot import Autopilot
from sim_vehicle.geo import Home
from sim_vehicle.protocol_version import MSG_ID_PROTOCOL_VERSION, protocol_version

Builder = Callable[[mavlink.MAVLink, Autopilot, Home], mavlink.MAVLink_message]

MAV_TYPE_HEXAROTOR = 13
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

# MAV_SYS_STATUS_SENSOR bits reported present, enabled and healthy.
_SENSORS = (
    1  # 3D gyro
    | 2  # 3D accel
    | 4  # 3D mag
    | 8  # absolute pressure
    | 32  # GPS
    | 1024  # angular rate control
    | 2048  # attitude stabilisation
    | 4096  # yaw position
    | 8192  # z/altitude control
    | 16384  # x/y position control
    | 32768  # motor outputs
    | 0x10000000  # pre-arm check
)
# Geofence: present and healthy (no breach), not enabled (no fence loaded), so a ground
# station that reads a missing health bit as a breach (MAVProxy) stays quiet.
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY

# PX4 1.15.0 release: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL.
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # the (empty) mission protocol
)
MAV_BATTERY_FUNCTION_ALL = 1
MAV_BATTERY_TYPE_LIPO = 1
UINT16_MAX = 65535
INT16_MAX = 32767


def _ms(ap: Autopilot) -> int:
    return round(ap.t_s * 1000.0) & 0xFFFFFFFF


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


def heartbeat(
    mav: mavlink.MAVLink, ap: Autopilot, home: Home, autopilot: int = MAV_AUTOPILOT_PX4
) -> mavlink.MAVLink_message:
    if ap.failsafe_active:
        status = MAV_STATE_CRITICAL
    else:
        status = MAV_STATE_ACTIVE if ap.armed else MAV_STATE_STANDBY
    base_mode, custom_mode = ap.heartbeat_mode()
    return mav.heartbeat_encode(MAV_TYPE_HEXAROTOR, autopilot, base_mode, custom_mode, status, 3)


def sys_status(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    bat = ap.battery
    healthy = _SENSORS | _GEOFENCE | (_BATTERY if bat.charge_state <= 2 else 0)
    return mav.sys_status_encode(
        _SENSORS | _GEOFENCE | _BATTERY,
        _SENSORS | _BATTERY,
        healthy,
        100,
        round(bat.voltage_v * 1000.0),
        round(bat.current_a * 100.0),
        round(100.0 * bat.remaining_share),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def battery_status(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    bat = ap.battery
    cell_mv = round(1000.0 * bat.voltage_v / bat.params.cells)
    cells = [cell_mv] * bat.params.cells + [UINT16_MAX] * (10 - bat.params.cells)
    remaining_s = bat.time_remaining_s
    return mav.battery_status_encode(
        0,
        MAV_BATTERY_FUNCTION_ALL,
        MAV_BATTERY_TYPE_LIPO,
        INT16_MAX,  # temperature unknown
        cells,
        round(bat.current_a * 100.0),
        round(bat.consumed_mah),
        round(bat.energy_consumed_j / 100.0),  # hJ
        round(100.0 * bat.remaining_share),
        min(round(remaining_s), 2**31 - 1) if math.isfinite(remaining_s) else 0,
        int(bat.charge_state),
    )


def vfr_hud(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    vn, ve, vd = (float(v) for v in ap.state.vel_ned_m_s[0])
    heading = round(math.degrees(float(ap.state.yaw_rad[0]))) % 360
    throttle = round(100.0 * float(ap.state.thrust01[0])) if ap.armed else 0
    ground = math.hypot(vn, ve)
    return mav.vfr_hud_encode(
        ground, ground, heading, throttle, home.alt_amsl_m + ap.alt_m, -vd
    )  # airspeed: no sensor, the ground speed (as PX4 without one)


def altitude(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    alt = ap.alt_m
    amsl = home.alt_amsl_m + alt
    # the world is flat at the home altitude: terrain clearance is the height above home
    return mav.altitude_encode(round(ap.t_s * 1e6), amsl, amsl, alt, alt, alt, alt)


def extended_sys_state(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    return mav.extended_sys_state_encode(0, int(ap.landed_state))


def attitude(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    s = ap.state
    roll, pitch, yaw = float(s.roll_rad[0]), float(s.pitch_rad[0]), float(s.yaw_rad[0])
    p, q, r = euler_rates_to_body_rates(roll, pitch, *ap.euler_rates_rad_s)
    return mav.attitude_encode(_ms(ap), roll, pitch, yaw, p, q, r)


def attitude_quaternion(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    s = ap.state
    roll, pitch, yaw = float(s.roll_rad[0]), float(s.pitch_rad[0]), float(s.yaw_rad[0])
    w, x, y, z = euler_to_quaternion(roll, pitch, yaw)
    p, q, r = euler_rates_to_body_rates(roll, pitch, *ap.euler_rates_rad_s)
    return mav.attitude_quaternion_encode(_ms(ap), w, x, y, z, p, q, r)


def local_position_ned(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    n, e, d = (float(v) for v in ap.state.pos_ned_m[0])
    vn, ve, vd = (float(v) for v in ap.state.vel_ned_m_s[0])
    return mav.local_position_ned_encode(_ms(ap), n, e, d, vn, ve, vd)


def global_position_int(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    n, e, d = (float(v) for v in ap.state.pos_ned_m[0])
    vn, ve, vd = (float(v) for v in ap.state.vel_ned_m_s[0])
    lat, lon, alt_amsl = home.to_geodetic(n, e, d)
    hdg_cdeg = round(math.degrees(float(ap.state.yaw_rad[0])) * 100.0) % 36000
    return mav.global_position_int_encode(
        _ms(ap),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt_amsl * 1000.0),
        round(-d * 1000.0),
        _i16(vn * 100.0),
        _i16(ve * 100.0),
        _i16(vd * 100.0),
        hdg_cdeg,
    )


def gps_raw_int(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    n, e, d = (float(v) for v in ap.state.pos_ned_m[0])
    vn, ve = (float(v) for v in ap.state.vel_ned_m_s[0, :2])
    lat, lon, alt_amsl = home.to_geodetic(n, e, d)
    speed = math.hypot(vn, ve)
    cog_cdeg = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if speed > 0.1 else 65535
    return mav.gps_raw_int_encode(
        round(ap.t_s * 1e6),
        3,  # GPS_FIX_TYPE_3D_FIX
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt_amsl * 1000.0),
        80,  # eph: HDOP 0.8
        120,  # epv
        min(round(speed * 100.0), 65534),
        cog_cdeg,
        12,
    )


def home_position(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    return mav.home_position_encode(
        round(home.lat_deg * 1e7),
        round(home.lon_deg * 1e7),
        round(home.alt_amsl_m * 1000.0),
        0.0,
        0.0,
        0.0,
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        round(ap.t_s * 1e6),
    )


def autopilot_version(mav: mavlink.MAVLink, ap: Autopilot, home: Home) -> mavlink.MAVLink_message:
    zeros8 = (0,) * 8
    return mav.autopilot_version_encode(
        _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, zeros8, zeros8, zeros8, 0, 0, mav.srcSystem
    )


# Streamable messages: id -> (builder, default interval in simulated s; None = off).
STREAMS: dict[int, tuple[Builder, float | None]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: (heartbeat, 1.0),
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: (sys_status, 1.0),
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (extended_sys_state, 0.5),
    mavlink.MAVLINK_MSG_ID_ATTITUDE: (attitude, 0.02),
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (local_position_ned, 0.04),
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (global_position_int, 0.1),
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: (gps_raw_int, 0.2),
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: (home_position, 2.0),
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: (battery_status, 2.0),
    mavlink.MAVLINK_MSG_ID_VFR_HUD: (vfr_hud, 0.25),
    mavlink.MAVLINK_MSG_ID_ALTITUDE: (altitude, 1.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (attitude_quaternion, None),
}

# Messages served by MAV_CMD_REQUEST_MESSAGE (streams plus one-shots).
REQUESTABLE: dict[int, Builder] = {
    **{msg_id: builder for msg_id, (builder, _) in STREAMS.items()},
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    MSG_ID_PROTOCOL_VERSION: protocol_version,
}
