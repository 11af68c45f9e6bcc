"""One ground-station UDP socket (:class:`GcsLink`), the peers that talk to it (:class:`Peer`) and
the receive-side limits (docs/ROBUSTNESS.md). No protocol logic here."""
from __future__ import annotations

import socket
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fc import signing as SG
from fc.ratelimit import TokenBucket

MAX_PEERS = 16
PEER_TIMEOUT_S = 5.0  # wall: a peer silent this long is forgotten (5 heartbeats; MAVSDK / QGC time a link out at 3 s)
MAX_DATAGRAM = 2048  # bytes parsed per datagram (a MAVLink 2 frame is at most 280); larger: dropped
POLL_MAX_DATAGRAMS = 64  # per poll() call, all sockets
POLL_BUDGET_S = 0.001  # wall time per poll() call
FLOOD_RATE = 400.0  # accepted messages per second and peer (token bucket) ...
FLOOD_BURST = 800.0  # ... with this burst (a parameter download or mission upload fits)
SOCKET_BUF = 1 << 20

# kind -> (what the first STATUSTEXT says, counts as a communication error)
RX_KINDS = {
    "garbage": ("bytes that are not MAVLink", True),
    "bad_crc": ("frame with a bad CRC", True),
    "bad_length": ("frame with a wrong length", True),
    "truncated": ("truncated frame", True),
    "bad_header": ("frame with unknown incompatibility flags", True),
    "unknown_id": ("unknown message id", True),
    "oversize": ("datagram too large", True),
    "flood": ("flood: messages over the rate limit dropped", True),
    "unsigned": ("unsigned message on a signed link (ignored)", True),
    "bad_signature": ("message with a bad signature", True),
    "replay": ("replayed or old signed message", True),
    "handler_error": ("message that could not be handled", True),
    "mavlink1": ("MAVLink 1 frame (accepted)", False),
    "foreign_target": ("message for another system (ignored)", False),
}
SIGNING_KINDS = ("unsigned", "bad_signature", "replay")
FLOOD_KINDS = ("flood", "oversize")


# PX4 multi-vehicle SITL ports (instance N): the GCS link (QGroundControl) and the API link
# (MAVSDK, MAVROS: PX4's "onboard" / offboard link)
GCS_LOCAL_PORT, GCS_REMOTE_PORT = 18570, 14550  # local 18570 + N -> 14550
API_LOCAL_PORT, API_REMOTE_PORT = 14580, 14540  # local 14580 + N -> 14540 + N


@dataclass(frozen=True)
class LinkConfig:
    """One ground-station socket: the local address it binds (port 0: ephemeral) and the address it
    sends to before anyone has talked to it. Every peer that sends to it is answered where it
    sent from."""

    remote: tuple[str, int]
    local: tuple[str, int] = ("127.0.0.1", 0)
    name: str = "gcs"
    signing: SG.LinkSigning | None = None

    def __str__(self) -> str:
        host, port = self.local
        how = f"udp:{host}:{port or '*'} -> udp:{self.remote[0]}:{self.remote[1]}"
        if self.signing is not None:
            how += " (signed)" if self.signing.enabled else " (accepts SETUP_SIGNING)"
        return f"{self.name} {how}"


def instance_links(instance: int, bind: str = "127.0.0.1", remote_host: str = "127.0.0.1") -> list[LinkConfig]:
    """PX4 SITL's two links of instance N: GCS on bind:18570+N -> 14550, API on bind:14580+N ->
    14540+N."""
    return [LinkConfig((remote_host, GCS_REMOTE_PORT), (bind, GCS_LOCAL_PORT + instance), "gcs"),
            LinkConfig((remote_host, API_REMOTE_PORT + instance), (bind, API_LOCAL_PORT + instance), "api")]


def link_config(ep, bind: str = "127.0.0.1") -> LinkConfig:
    """A LinkConfig as it is, or one for an endpoint to send to (a (host, port) tuple, an
    fc.links.hil.Endpoint, 'udp:HOST:PORT', a signing.SignedEndpoint) on an ephemeral local port."""
    if isinstance(ep, LinkConfig):
        return ep
    signing = ep.signing if isinstance(ep, SG.SignedEndpoint) else None
    return LinkConfig(sockaddr(ep), (bind, 0), "gcs", signing)


def sockaddr(ep) -> tuple[str, int]:
    """(host, port) from a (host, port) tuple, an fc.links.hil.Endpoint or 'udp:HOST:PORT'."""
    if isinstance(ep, str):
        parts = ep.split(":")
        return socket.gethostbyname(parts[-2]), int(parts[-1])
    if isinstance(ep, tuple) and len(ep) == 2:
        return socket.gethostbyname(ep[0]), int(ep[1])
    return ep.sockaddr()  # hil.Endpoint, signing.SignedEndpoint


@dataclass
class Peer:
    """A ground station heard on a link (its address; ids from its last message)."""

    addr: tuple
    last_rx: float = 0.0  # wall clock
    sysid: int = 0
    compid: int = 0
    bucket: TokenBucket = field(default_factory=lambda: TokenBucket(FLOOD_RATE, FLOOD_BURST))
    ftp: Any = None  # its MAVLink FTP server (fc.links.ftp.FtpServer), made at its first request
    logs: Any = None  # its log-download server (fc.links.logdl.LogServer), likewise

    def close_services(self) -> None:
        """Close its FTP sessions and log transfer (the peer is dropped, or the fc restarts)."""
        for svc in (self.ftp, self.logs):
            if svc is not None:
                try:
                    svc.close()
                except Exception:  # noqa: BLE001 - closing must never fail the link
                    pass
        self.ftp = self.logs = None


class GcsLink:
    """One UDP socket: its peers, its encoder (sequence numbers), its message intervals."""

    def __init__(self, cfg: LinkConfig, sysid: int, compid: int, index: int = 0):
        self.cfg = cfg
        self.endpoint = cfg.remote
        self.index = index
        self.name = cfg.name
        self.sysid, self.compid = sysid, compid
        self.signing = cfg.signing  # MAVLink 2 signing of this link (None: unsigned, the default)
        self.parser = self.new_parser()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUF)
            except OSError:
                pass
        try:
            self.sock.bind(cfg.local)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"{cfg.name} link: cannot bind udp:{cfg.local[0]}:{cfg.local[1]}: "
                          f"{exc.strerror}") from None
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.peers: dict[tuple, Peer] = {}
        self.interval_us: dict[int, int] = {}  # SET_MESSAGE_INTERVAL overrides (msg id -> us; -1 off)
        self.next_due: dict[int, int] = {}  # msg id -> simulated time of its next send

    def new_parser(self) -> mavlink.MAVLink:
        p = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        p.robust_parsing = True  # no key here: signatures are checked by fc.signing
        return p

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def signed(self) -> bool:
        return self.signing is not None and self.signing.enabled

    def peer(self, addr: tuple, now: float) -> Peer:
        """The peer at ``addr`` (created, evicting the quietest beyond MAX_PEERS)."""
        p = self.peers.get(addr)
        if p is None:
            if len(self.peers) >= MAX_PEERS:
                oldest = min(self.peers.values(), key=lambda q: q.last_rx)
                del self.peers[oldest.addr]
                oldest.close_services()
            p = self.peers[addr] = Peer(addr)
            p.bucket.t = now
        p.last_rx = now
        return p

    def expire_peers(self, now: float, timeout_s: float | None = None) -> int:
        """Forget the peers silent for ``timeout_s`` (default PEER_TIMEOUT_S) of wall time: they get
        no more telemetry; a peer that speaks again is a new peer. Returns how many were forgotten."""
        if not self.peers:
            return 0
        if timeout_s is None:
            timeout_s = PEER_TIMEOUT_S
        gone = [a for a, p in self.peers.items() if now - p.last_rx > timeout_s]
        for a in gone:
            del self.peers[a]
        return len(gone)

    def destinations(self) -> list[tuple]:
        dests = [self.endpoint]
        for a in self.peers:
            if a != self.endpoint:
                dests.append(a)
        return dests

    def close(self) -> None:
        for p in self.peers.values():
            p.close_services()
        try:
            self.sock.close()
        except OSError:
            pass
