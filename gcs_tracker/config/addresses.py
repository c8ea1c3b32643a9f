"""Addresses given on the command line: the MQTT broker URL and a geodetic origin."""

from __future__ import annotations

from urllib.parse import urlsplit

from gcs_tracker.core.geodesy import GeoOrigin
from gcs_tracker.errors import ConfigError


def parse_mqtt_url(url: str) -> tuple[str, int]:
    """``mqtt://HOST[:PORT]`` -> (host, port); ConfigError otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "tcp") or not parts.hostname:
        raise ConfigError(f"MQTT URL {url!r} is not mqtt://HOST[:PORT]")
    try:
        port = parts.port or 1883
    except ValueError as exc:
        raise ConfigError(f"MQTT URL {url!r}: {exc}") from None
    return parts.hostname, port


def parse_origin(text: str) -> GeoOrigin:
    """``LAT,LON[,ALT]`` in degrees (and metres) -> GeoOrigin; ConfigError otherwise."""
    try:
        values = [float(v) for v in text.split(",")]
        if len(values) not in (2, 3):
            raise ValueError("need LAT,LON or LAT,LON,ALT")
        return GeoOrigin(*values)
    except ValueError as exc:
        raise ConfigError(f"origin {text!r}: {exc}") from None
