"""An embedded MQTT broker (amqtt, pure Python) for the demo where Mosquitto is missing.

Tests and CI use the real Mosquitto; this is only the demo's fallback so that
``gcs-tracker demo`` runs on a machine without it. Run it as its own process::

    python -m gcs_tracker.tools.embedded_broker --port 1883

It listens on 127.0.0.1 only and allows anonymous clients (like the demo's Mosquitto
configuration). Once it accepts connections it prints one line to stdout,
``embedded-broker: listening 127.0.0.1:PORT``; SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
from typing import Any

from gcs_tracker.flags import add_flags, parser


def broker_config(host: str, port: int) -> dict[str, Any]:
    """amqtt configuration: one TCP listener, anonymous clients, no $SYS topics."""
    return {
        "listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    }


async def serve(host: str, port: int, stop: asyncio.Event) -> None:
    """Run the broker until ``stop`` is set."""
    from amqtt.broker import Broker

    broker = Broker(broker_config(host, port))
    await broker.start()
    print(f"embedded-broker: listening {host}:{port}", flush=True)
    try:
        await stop.wait()
    finally:
        await broker.shutdown()


def build_parser() -> argparse.ArgumentParser:
    """The options of the embedded broker."""
    p = parser("embedded-broker", __doc__.split("\n")[0])
    add_flags(p, ["--host", "--port"])
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        import amqtt  # noqa: F401
    except ImportError:
        print("embedded-broker: amqtt is not installed (pip install 'gcs-tracker[broker]')",
              file=sys.stderr)  # fmt: skip
        return 1

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(RuntimeError, ValueError):
                loop.add_signal_handler(sig, stop.set)
        await serve(args.host, args.port, stop)

    try:
        asyncio.run(run())
    except OSError as exc:
        print(f"embedded-broker: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
