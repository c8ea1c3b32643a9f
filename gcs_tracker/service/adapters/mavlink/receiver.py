"""The receive path of the MAVLink link: bytes in, everything they mean applied.

A datagram is decoded (``DatagramDecoder``; with signing, refusals are counted by
reason), its COMMAND_ACKs are handed to the command exchange (only ACKs addressed to
our system and component, or broadcast), the rest folded into the vehicle state, and
after a HEARTBEAT the command authority is checked. Nothing here raises: a bad piece is
counted in ``bad_packets`` and skipped.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from gcs_tracker.errors import InputError
from gcs_tracker.service.adapters.mavlink.commands import CommandExchange
from gcs_tracker.service.adapters.mavlink.messages import (
    COMMAND_NAMES,
    DatagramDecoder,
    VehicleState,
)
from gcs_tracker.service.adapters.mavlink.signing import SignedMavlink
from gcs_tracker.service.adapters.mavlink.tlog import TlogWriter
from gcs_tracker.service.domain.command_authority import CommandAuthority

log = logging.getLogger(__name__)


class Receiver:
    """Applies received datagrams to the link's state (see module doc).

    Parameters
    ----------
    decoder, state, commands, authority : the link's parts
    signed : SignedMavlink or None
        The codec when signing is on (its refusal counts are read after each datagram).
    ours : (int, int)
        Our system and component id.
    count : callable
        Adds to the link's counters.
    """

    def __init__(
        self, decoder: DatagramDecoder, state: VehicleState, commands: CommandExchange,
        authority: CommandAuthority, signed: SignedMavlink | None, ours: tuple[int, int],
        count: Callable[..., None],
    ) -> None:  # fmt: skip
        self._decoder = decoder
        self._state = state
        self._commands = commands
        self._authority = authority
        self._signed = signed
        self._ours = ours
        self._count = count
        self.tlog: TlogWriter | None = None  # every good message is recorded when set

    def on_datagram(self, data: bytes) -> bool:
        """Decode received bytes and apply them; True if the vehicle's state used any."""
        signed = self._signed
        before = dict(signed.refused) if signed is not None else {}
        msgs, bad = self._decoder.decode(data)
        for reason in bad:
            self._bad(reason)
        if self.tlog is not None:
            for msg in msgs:
                self.tlog.write(msg.get_msgbuf())
        if signed is not None:
            now = signed.refused
            self._count(**{f"{k}_refused": now[k] - before[k] for k in now if now[k] != before[k]})
        state = self._state
        seq, beats = state.seq, state.heartbeats
        used = False
        for msg in msgs:
            if msg.get_type() == "COMMAND_ACK":
                if not self._commands.on_ack(msg, self._ours):
                    log.debug("unexpected COMMAND_ACK for %s", COMMAND_NAMES.get(msg.command))
                continue
            try:
                handled = state.handle(msg)
            except InputError as exc:
                self._bad(str(exc))
                continue
            used = used or handled
            if handled and msg.get_type() == "STATUSTEXT":
                log.info("vehicle: %s", msg.text)
        self._count(telemetry_updates=state.seq - seq, heartbeats_received=state.heartbeats - beats)
        if state.heartbeats != beats:
            self._authority.check(state.armed, state.mode)
        return used

    def _bad(self, reason: str) -> None:
        self._count(bad_packets=1)
        log.debug("bad packet: %s", reason)
