"""Links the vehicle talks through: a UDP socket link (PX4 SITL style) and an in-memory link pair for tests.

A link moves whole datagrams. ``recv`` never blocks; ``send`` with no peer goes to every known peer (the
configured remote plus peers learned from incoming traffic, PX4's "partner" behaviour). Constructors never
open sockets: ``UdpLink.open()`` does, so the vehicle and the tests decide when I/O starts.
"""

from __future__ import annotations

import collections
import errno
import logging
import socket
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from px4mix.errors import ConfigError

log = logging.getLogger(__name__)

Peer = tuple[str, int]

MAX_DATAGRAM_BYTES = 65535
COALESCE_MAX_BYTES = 1400  # a coalesced datagram stays within one Ethernet MTU (MAVLink 2 frames <= 280 bytes)
LOOPBACK = "127.0.0.1"


@dataclass
class LinkStats:
    rx_packets: int = 0
    rx_bytes: int = 0
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    rx_dropped: int = 0  # datagrams refused: receive budget, peer limit or full in-memory queue
    peers_refused: int = 0


@runtime_checkable
class Link(Protocol):
    name: str
    stats: LinkStats

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        """Send one datagram to ``peer``, or to every known peer when None."""

    def recv(self, max_packets: int = 256) -> list[tuple[bytes, Peer]]:
        """Datagrams waiting now (never blocks), at most ``max_packets``."""

    def close(self) -> None: ...


@dataclass
class UdpLink:
    """UDP link bound to ``bind_addr:bind_port`` sending to ``remote`` and to learned peers.

    PX4 SITL binds 14580 and sends to 14540 (API/offboard link), binds 18570 and sends to 14550 (ground
    station). ``bind_port=0`` takes a free port. Only ``max_peers`` distinct senders are remembered, so a flood
    from many source ports cannot grow the peer table without bound.
    """

    name: str
    bind_addr: str = LOOPBACK
    bind_port: int = 0
    remote: Peer | None = None
    max_peers: int = 8
    stats: LinkStats = field(default_factory=LinkStats)
    # coalesce: frames sent between two flush() calls go out in as few datagrams as keep their order (one per
    # run of frames to the same target, <= COALESCE_MAX_BYTES each). MAVLink over UDP allows several frames in a
    # datagram and every client here parses them (MAVSDK, pymavlink/MAVProxy, QGC); the vehicle flushes once a
    # tick, which saves ~60 % of the sendto calls (each costs the sender the loopback delivery too).
    coalesce: bool = False
    _sock: socket.socket | None = field(default=None, init=False, repr=False)
    _peers: dict[Peer, None] = field(default_factory=dict, init=False, repr=False)
    _pending: bytearray = field(default_factory=bytearray, init=False, repr=False)
    _pending_peer: Peer | None = field(default=None, init=False, repr=False)

    def open(self) -> "UdpLink":
        if self._sock is not None:
            return self
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            sock.bind((self.bind_addr, self.bind_port))
        except OSError as e:
            sock.close()
            raise ConfigError(f"link {self.name}: cannot bind {self.bind_addr}:{self.bind_port}: {e.strerror}") from None
        sock.setblocking(False)
        self._sock = sock
        self.bind_port = sock.getsockname()[1]
        if self.remote is not None:
            self._peers[(self.remote[0], int(self.remote[1]))] = None
        return self

    @property
    def local_address(self) -> Peer:
        return (self.bind_addr, self.bind_port)

    @property
    def peers(self) -> list[Peer]:
        return list(self._peers)

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else -1

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._sock is None:
            return
        if not self.coalesce:
            self._sendto(data, peer)
            return
        pending = self._pending
        if pending and (peer != self._pending_peer or len(pending) + len(data) > COALESCE_MAX_BYTES):
            self.flush()
        self._pending_peer = peer
        pending += data

    def flush(self) -> None:
        """Send what ``coalesce`` holds back (no-op otherwise)."""
        if self._pending:
            data = bytes(self._pending)
            self._pending.clear()
            self._sendto(data, self._pending_peer)

    def _sendto(self, data: bytes, peer: Peer | None) -> None:
        targets = [peer] if peer is not None else list(self._peers)
        for target in targets:
            try:
                self._sock.sendto(data, target)
                self.stats.tx_packets += 1
                self.stats.tx_bytes += len(data)
            except OSError as e:  # nobody listening (ICMP refused), buffer full: telemetry is best effort
                self.stats.tx_errors += 1
                if e.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                    log.debug("link %s: send to %s failed: %s", self.name, target, e)

    def recv(self, max_packets: int = 256) -> list[tuple[bytes, Peer]]:
        out: list[tuple[bytes, Peer]] = []
        if self._sock is None:
            return out
        while len(out) < max_packets:
            try:
                data, peer = self._sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send; nothing to read
                continue
            except OSError as e:
                log.debug("link %s: recv failed: %s", self.name, e)
                break
            self.stats.rx_packets += 1
            self.stats.rx_bytes += len(data)
            if peer not in self._peers:
                if len(self._peers) >= self.max_peers:
                    self.stats.peers_refused += 1
                else:
                    self._peers[peer] = None
            out.append((data, peer))
        return out

    def close(self) -> None:
        if self._sock is not None:
            self.flush()
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "UdpLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class MemoryLink:
    """One end of an in-memory link pair; datagrams sent here appear in the other end's ``recv``."""

    name: str
    peer_name: Peer
    capacity: int = 4096
    stats: LinkStats = field(default_factory=LinkStats)
    _inbox: collections.deque = field(default_factory=collections.deque, init=False, repr=False)
    _other: "MemoryLink | None" = field(default=None, init=False, repr=False)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        other = self._other
        if other is None:
            return
        if len(other._inbox) >= other.capacity:
            other.stats.rx_dropped += 1
            return
        other._inbox.append((bytes(data), self.peer_name))
        self.stats.tx_packets += 1
        self.stats.tx_bytes += len(data)

    def recv(self, max_packets: int = 256) -> list[tuple[bytes, Peer]]:
        out = []
        while self._inbox and len(out) < max_packets:
            data, peer = self._inbox.popleft()
            self.stats.rx_packets += 1
            self.stats.rx_bytes += len(data)
            out.append((data, peer))
        return out

    def pending(self) -> int:
        return len(self._inbox)

    def close(self) -> None:
        self._other = None


def memory_link_pair(name: str = "mem", capacity: int = 4096) -> tuple[MemoryLink, MemoryLink]:
    """(vehicle end, client end) of a lossless in-memory link; each end bounded to ``capacity`` datagrams."""
    a = MemoryLink(f"{name}-vehicle", peer_name=("vehicle", 1), capacity=capacity)
    b = MemoryLink(f"{name}-client", peer_name=("client", 1), capacity=capacity)
    a._other, b._other = b, a
    return a, b
