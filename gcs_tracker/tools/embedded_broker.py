"""An embedded MQTT broker (amqtt, pure Python) for the demo where Mosquitto is missing.

Tests and CI use the real Mosquitto; this is only the demo's fallback so that
``gcs-tracker demo`` runs on a machine without it. Run it as its own process::

    python -m gcs_tracker.tools.embedded_broker --port 1883 --password-dir DIR

It listens on a loopback address only (another ``--host`` is refused) and lets in only
the clients whose username has a ``DIR/<user>.password`` file and who give that password
(the files :func:`gcs_tracker.tools.broker_auth.write_credentials` writes for the demo);
anonymous clients and wrong passwords are refused. Once it accepts connections it prints
one line to stdout, ``embedded-broker: listening 127.0.0.1:PORT``; SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hmac
import ipaddress
import logging
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amqtt.plugins.base import BaseAuthPlugin
from amqtt.session import Session

from gcs_tracker.errors import ConfigError
from gcs_tracker.flags import add_flags, parser


def read_passwords(folder: Path) -> dict[str, str]:
    """``{user: password}`` from ``folder/<user>.password`` (first line); ConfigError if none."""
    users = {
        f.name.removesuffix(".password"): f.read_text(encoding="utf-8").splitlines()[0]
        for f in sorted(folder.glob("*.password"))
        if f.is_file() and f.read_text(encoding="utf-8").strip()
    }
    if not users:
        raise ConfigError(f"no USER.password file in {folder}: nobody could connect")
    return users


class PasswordFilesAuth(BaseAuthPlugin):  # type: ignore[misc]  # amqtt is untyped
    """amqtt authentication: a username with a password file, and its password."""

    @dataclass
    class Config:
        password_dir: str = ""

    def __init__(self, context: Any) -> None:
        super().__init__(context)
        self._users = read_passwords(Path(self._get_config_option("password-dir", "")))

    async def authenticate(self, *, session: Session) -> bool | None:
        expected = self._users.get(session.username or "")
        given = (session.password or "").encode()
        return expected is not None and hmac.compare_digest(given, expected.encode())


def loopback_host(host: str) -> str:
    """``host`` if it is a loopback address (``localhost`` included); else ConfigError."""
    if host == "localhost":
        return host
    try:
        if ipaddress.ip_address(host).is_loopback:
            return host
    except ValueError:
        pass
    raise ConfigError(f"the embedded broker listens on loopback only, not {host!r}")


def broker_config(host: str, port: int, password_dir: Path) -> dict[str, Any]:
    """amqtt configuration: one TCP listener, the password-file clients only, no $SYS."""
    return {
        "listeners": {"default": {"type": "tcp", "bind": f"{loopback_host(host)}:{port}"}},
        "plugins": {
            f"{__name__}.PasswordFilesAuth": {"password_dir": str(password_dir)},
        },
    }


async def serve(host: str, port: int, password_dir: Path, stop: asyncio.Event) -> None:
    """Run the broker until ``stop`` is set."""
    from amqtt.broker import Broker

    broker = Broker(broker_config(host, port, password_dir))
    await broker.start()
    print(f"embedded-broker: listening {host}:{port}", flush=True)
    try:
        await stop.wait()
    finally:
        await broker.shutdown()


def build_parser() -> argparse.ArgumentParser:
    """The options of the embedded broker."""
    p = parser("embedded-broker", __doc__.split("\n")[0])
    add_flags(p, ["--host", "--port", "--password-dir"], required=["--password-dir"])
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        loopback_host(args.host)
        read_passwords(args.password_dir)
    except (ConfigError, OSError) as exc:
        print(f"embedded-broker: {exc}", file=sys.stderr)
        return 2

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(RuntimeError, ValueError):
                loop.add_signal_handler(sig, stop.set)
        await serve(args.host, args.port, args.password_dir, stop)

    try:
        asyncio.run(run())
    except OSError as exc:
        print(f"embedded-broker: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
