"""Addresses given on the command line: the MQTT broker (URL, credentials, TLS) and a
geodetic origin, for the tools that do not load the settings (``replay``, the latency
bench's publisher)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from urllib.parse import urlsplit

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import ConfigError
from gcs_tracker.service.adapters.mqtt.connection import (
    DEFAULT_PORT,
    DEFAULT_TLS_PORT,
    MqttSecurity,
    read_password_file,
)

#: the environment variable holding the MQTT password (the settings' mqtt.password)
PASSWORD_ENV = "GCS_TRACKER_MQTT__PASSWORD"


def parse_mqtt_url(url: str) -> tuple[str, int]:
    """``mqtt://HOST[:PORT]`` or ``mqtts://HOST[:PORT]`` -> (host, port); else ConfigError."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "tcp", "mqtts") or not parts.hostname:
        raise ConfigError(f"url {url!r} must look like mqtt://HOST[:PORT] or mqtts://HOST[:PORT]")
    try:
        port = parts.port or (DEFAULT_TLS_PORT if parts.scheme == "mqtts" else DEFAULT_PORT)
    except ValueError as exc:
        raise ConfigError(f"url {url!r}: {exc}") from None
    return parts.hostname, port


def mqtt_security(args: argparse.Namespace) -> MqttSecurity:
    """Credentials and TLS from the ``--mqtt*`` flags (:data:`flags.MQTT_SECURITY_FLAGS`).

    The password is the first line of ``--mqtt-password-file``, else ``$``
    :data:`PASSWORD_ENV`; TLS is on for an ``mqtts://`` URL. ConfigError for bad files.
    """
    password_file: Path | None = args.mqtt_password_file
    password = os.environ.get(PASSWORD_ENV) or None
    if password_file is not None:
        password = read_password_file(password_file)
    return MqttSecurity(
        username=args.mqtt_username,
        password=password,
        tls=urlsplit(args.mqtt).scheme == "mqtts",
        ca_file=args.mqtt_ca_file,
        cert_file=args.mqtt_cert_file,
        key_file=args.mqtt_key_file,
    )


def parse_origin(text: str) -> GeoOrigin:
    """``LAT,LON[,ALT]`` in degrees (and metres) -> GeoOrigin; ConfigError otherwise."""
    try:
        values = [float(v) for v in text.split(",")]
        if len(values) not in (2, 3):
            raise ValueError("need LAT,LON or LAT,LON,ALT")
        return GeoOrigin(*values)
    except ValueError as exc:
        raise ConfigError(f"origin {text!r}: {exc}") from None
