"""MAVLink 2 framing for one simulated vehicle, and its UDP endpoint.

Contract. ``MavlinkCodec`` is sans-I/O: ``encode(msg)`` packs a pymavlink message with the
vehicle's sysid/compid (MAVLink 2, signed when a key is set; sequence numbers wrap 255 -> 0);
``decode(datagram)`` returns the acceptable messages in it and never raises: random bytes, bad
CRC, unknown message ids, truncated frames, oversize garbage and (with signing) unsigned or badly
signed frames are counted in ``counters`` and dropped. Every datagram is parsed on its own (UDP
keeps frames whole), so a truncated frame can never swallow the start of the next datagram.
``SeqTracker`` estimates received-packet loss per sender from sequence gaps, modulo 256.

``UdpEndpoint`` is the only code here that touches sockets: it binds one UDP socket, sends each
outgoing datagram to the ``--gcs`` address and to every peer that has sent to it, and hands
received datagrams to a callback.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_harness.signing import SigningVerifier, TimestampStore

#: Receive buffer asked for on each vehicle's socket (the OS caps it at net.core.rmem_max).
RCVBUF_BYTES = 4 << 20

__all__ = ["MavlinkCodec", "SeqTracker", "UdpEndpoint"]

_log = logging.getLogger(__name__)

Address = tuple[str, int]


class _Sink:
    """File-like object pymavlink writes packed frames into."""

    __slots__ = ("last",)

    def __init__(self) -> None:
        self.last = b""

    def write(self, data: bytes) -> None:
        self.last = bytes(data)


@dataclass(slots=True)
class SeqTracker:
    """Per-sender (sysid, compid) packet loss estimate from 8-bit sequence numbers."""

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    reordered: int = 0
    _last: dict[tuple[int, int], int] = field(default_factory=dict)

    def observe(self, sysid: int, compid: int, seq: int) -> None:
        """Record one received packet."""
        key = (sysid, compid)
        self.received += 1
        last = self._last.get(key)
        if last is None:
            self._last[key] = seq
            return
        gap = (seq - last) & 0xFF  # modulo 256: 255 -> 0 is a gap of 1
        if gap == 0:
            self.duplicates += 1
        elif gap < 128:
            self.lost += gap - 1
            self._last[key] = seq
        else:
            # Behind the newest one: a late (reordered) packet we had counted as lost.
            self.reordered += 1
            if self.lost > 0:
                self.lost -= 1

    @property
    def loss_ratio(self) -> float:
        """Estimated fraction of packets lost (0 when nothing was received)."""
        total = self.received + self.lost
        return self.lost / total if total else 0.0


class MavlinkCodec:
    """Pack and parse MAVLink 2 for one vehicle (sysid, compid)."""

    def __init__(
        self,
        sysid: int,
        compid: int = 1,
        *,
        signing_key: bytes | None = None,
        timestamps: TimestampStore | None = None,
        link_id: int = 0,
    ) -> None:
        self._sink = _Sink()
        self._out = mavlink2.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
        self._in = mavlink2.MAVLink(None)
        self._in.robust_parsing = True
        self.verifier: SigningVerifier | None = None
        self._timestamps: TimestampStore | None = None
        if signing_key is not None:
            self._timestamps = timestamps if timestamps is not None else TimestampStore(None)
            self.verifier = SigningVerifier(signing_key, self._timestamps)
            self._out.signing.secret_key = signing_key
            self._out.signing.link_id = link_id
            self._out.signing.sign_outgoing = True
        self.rx = SeqTracker()
        self.counters: dict[str, int] = {
            "datagrams": 0,
            "frames_ok": 0,
            "bad_data": 0,
            "unknown_msgid": 0,
            "truncated": 0,
            "rejected_signing": 0,
            "mavlink1": 0,
            "parser_errors": 0,
            "sent": 0,
        }

    @property
    def tx_seq(self) -> int:
        """Sequence number of the next outgoing frame."""
        return int(self._out.seq)

    @tx_seq.setter
    def tx_seq(self, value: int) -> None:
        self._out.seq = value & 0xFF

    def encode(self, msg: Any) -> bytes:
        """Pack one message (MAVLink 2; signed when signing is on)."""
        if self._timestamps is not None:
            self._out.signing.timestamp = self._timestamps.next()
        self._out.send(msg)
        self.counters["sent"] += 1
        return self._sink.last

    def decode(self, datagram: bytes) -> list[Any]:
        """Messages in one datagram that pass every check. Never raises."""
        c = self.counters
        c["datagrams"] += 1
        parser = self._in
        # One datagram, one parse: forget any partial frame left by the previous one.
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False
        out: list[Any] = []
        try:
            msgs = parser.parse_buffer(datagram) or []
        except Exception as exc:  # robust_parsing should make this unreachable; stay safe
            c["parser_errors"] += 1
            _log.debug("parser error: %s", exc)
            return out
        for m in msgs:
            kind = m.get_type()
            if isinstance(m, mavlink2.MAVLink_bad_data) or kind == "BAD_DATA":
                c["bad_data"] += 1
                continue
            if isinstance(m, mavlink2.MAVLink_unknown) or m.get_msgId() < 0:
                c["unknown_msgid"] += 1
                continue
            buf = m.get_msgbuf()
            if self.verifier is not None and not self.verifier.verify(buf):
                c["rejected_signing"] += 1
                continue
            if buf and buf[0] == mavlink2.PROTOCOL_MARKER_V1:
                c["mavlink1"] += 1
            c["frames_ok"] += 1
            self.rx.observe(m.get_srcSystem(), m.get_srcComponent(), m.get_seq())
            out.append(m)
        if parser.buf_len() > 0:
            c["truncated"] += 1
        return out

    def flush(self) -> None:
        """Persist the signing timestamp (clean shutdown)."""
        if self._timestamps is not None:
            self._timestamps.flush()


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, Address], None]) -> None:
        self._on_datagram = on_datagram
        self.errors = 0

    def datagram_received(self, data: bytes, addr: Any) -> None:
        try:
            self._on_datagram(data, (str(addr[0]), int(addr[1])))
        except Exception:  # the receive loop must survive anything
            self.errors += 1
            _log.exception("datagram handler failed")

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable when no GCS listens yet: expected, not fatal.
        self.errors += 1


class UdpEndpoint:
    """One UDP socket: bound to ``listen``, streaming to ``gcs`` and to every peer seen."""

    MAX_PEERS = 8

    def __init__(
        self, listen: Address, gcs: Address | None, on_datagram: Callable[[bytes, Address], None]
    ) -> None:
        self.listen = listen
        self.gcs = gcs
        self._on_datagram = on_datagram
        self.peers: dict[Address, None] = {}  # insertion-ordered set of peer addresses
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _Protocol | None = None

    async def open(self) -> Address:
        """Bind the socket; returns the bound address (port 0 picks a free one)."""
        loop = asyncio.get_running_loop()
        transport, protocol = await loop.create_datagram_endpoint(
            lambda: _Protocol(self._received), local_addr=self.listen
        )
        self._transport = transport
        self._protocol = protocol
        # The default (~200 KB) holds a fraction of a second of a ground station's setpoints
        # at a high speed-up: a simulator starved of CPU for that long dropped commands.
        raw = transport.get_extra_info("socket")
        with contextlib.suppress(OSError):
            raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        sock = transport.get_extra_info("sockname")
        self.listen = (str(sock[0]), int(sock[1]))
        return self.listen

    def _received(self, data: bytes, addr: Address) -> None:
        if addr not in self.peers and addr != self.gcs:
            if len(self.peers) >= self.MAX_PEERS:
                self.peers.pop(next(iter(self.peers)))
            self.peers[addr] = None
            _log.info("%s:%d: new peer %s:%d", *self.listen, *addr)
        self._on_datagram(data, addr)

    def send(self, data: bytes) -> None:
        """Send one datagram to the GCS address and every known peer."""
        t = self._transport
        if t is None:
            return
        if self.gcs is not None:
            t.sendto(data, self.gcs)
        for peer in self.peers:
            t.sendto(data, peer)

    def close(self) -> None:
        """Close the socket."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None
