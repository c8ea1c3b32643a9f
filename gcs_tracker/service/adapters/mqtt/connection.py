"""How a client reaches the broker: credentials, TLS, and the broker's refusal.

:class:`MqttSecurity` is what every MQTT client of gcs-tracker (the tracker's
subscriber, ``replay``, the latency bench's publisher) passes to ``aiomqtt.Client``:
username and password, and for ``mqtts://`` a TLS context that verifies the broker
against a CA file (the system's CAs without one) and may present a client certificate.
The password never appears in a repr, a log line or an error message.

:func:`is_refusal` tells a broker that refused the credentials (CONNACK "bad username or
password" or "not authorised", MQTT 3.1.1 codes 4 and 5, MQTT 5 reason codes 134 and
135) from one that is merely unreachable: the first is not retried.
"""

from __future__ import annotations

import ssl
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiomqtt.exceptions import MqttConnectError

from gcs_tracker.errors import ConfigError

DEFAULT_PORT = 1883
DEFAULT_TLS_PORT = 8883

#: CONNACK return codes that mean "your credentials are refused" (3.1.1, then 5)
REFUSAL_CODES = frozenset({4, 5, 134, 135})


@dataclass(frozen=True)
class MqttSecurity:
    """Credentials and TLS of one MQTT client.

    Attributes
    ----------
    username : str or None
    password : str or None
        Never shown by ``repr``.
    tls : bool
        Connect over TLS (``mqtts://``).
    ca_file, cert_file, key_file : Path or None
        The CA bundle the broker's certificate is checked against (None: the system's),
        and the client's own certificate and key (the key may be in ``cert_file``).
    """

    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None

    def __post_init__(self) -> None:
        if self.password is not None and self.username is None:
            raise ConfigError("an MQTT password needs a username")
        if not self.tls and (self.ca_file or self.cert_file or self.key_file):
            raise ConfigError("a CA, certificate or key file needs an mqtts:// broker URL")
        if self.key_file is not None and self.cert_file is None:
            raise ConfigError("an MQTT client key file needs its certificate file")
        for name in ("ca_file", "cert_file", "key_file"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ConfigError(f"MQTT {name} {str(path)!r} is not a readable file")

    def tls_context(self) -> ssl.SSLContext | None:
        """The client's TLS context (hostname checked), or None without TLS."""
        if not self.tls:
            return None
        try:
            context = ssl.create_default_context(
                cafile=None if self.ca_file is None else str(self.ca_file)
            )
            if self.cert_file is not None:
                context.load_cert_chain(
                    str(self.cert_file), None if self.key_file is None else str(self.key_file)
                )
        except (ssl.SSLError, OSError) as exc:
            raise ConfigError(f"MQTT TLS files: {exc}") from None
        return context

    def client_options(self) -> dict[str, Any]:
        """Keyword arguments of ``aiomqtt.Client`` for these credentials and TLS."""
        return {
            "username": self.username,
            "password": self.password,
            "tls_context": self.tls_context(),
        }


def is_refusal(exc: BaseException) -> bool:
    """True when ``exc`` is the broker refusing this client's credentials."""
    if not isinstance(exc, MqttConnectError):  # CONNACK, not a publish's rc
        return False
    rc = exc.rc
    value = getattr(rc, "value", rc)
    return isinstance(value, int) and value in REFUSAL_CODES


def read_password_file(path: Path) -> str:
    """The password in ``path`` (its first line); ConfigError if unreadable or empty."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"MQTT password file {str(path)!r}: {exc.__class__.__name__}") from None
    if not lines or not lines[0]:
        raise ConfigError(f"MQTT password file {str(path)!r} is empty")
    return lines[0]
