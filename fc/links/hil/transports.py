"""The four HIL transports, both sides (all sockets non-blocking; every ``recv`` drains what is
there and returns at once):

* UDP, the default: :class:`SimUdpServer` binds HOST:PORT (127.0.0.1:4560); :class:`FcUdpLink`
  sends to it from its own ephemeral port, HEARTBEAT first. The simulator talks to the address of
  the first HEARTBEAT it hears (the fc), the fc accepts datagrams only from the simulator's address.
* TCP, as PX4's ``simulator_mavlink start -c``: :class:`SimTcpServer` listens, :class:`FcTcpLink`
  connects (and retries every 0.5 s like PX4); one connection at a time, TCP_NODELAY.

Each link owns a :class:`~fc.links.hil.fastpath.Codec`: MAVLink 2 is parsed with pymavlink's
``MAVLink`` object (``robust_parsing``), so garbage becomes counted ``bad`` packets, never an
exception, and the peer's per-step message takes the fast path. Each UDP datagram is parsed on its
own (a truncated datagram cannot swallow the next one).
"""
from __future__ import annotations

import errno
import socket
import struct
import time

from fc.messages import ActuatorCommand, SensorSample

from .constants import (
    FC_COMPID,
    FC_SYSID,
    MSG_HEARTBEAT,
    MSG_HIL_ACTUATOR_CONTROLS,
    MSG_HIL_GPS,
    MSG_HIL_SENSOR,
    MSG_HIL_STATE_QUATERNION,
    SIM_COMPID,
    SIM_SYSID,
)
from .endpoint import Endpoint, LinkError
from .fastpath import Codec

RCVBUF = 1 << 20  # bytes: SO_RCVBUF of the UDP sockets


class HilLink:
    """Common part of the four transports: one socket, a codec, counters."""

    side = "?"
    FAST_RX: tuple = ()  # message ids the codec decodes with the fast path (what the peer sends per step)
    blocking_wait = False  # (SimUdpServer: recv1(0) waits)

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int):
        self.endpoint = endpoint
        self.codec = Codec(sysid, compid, self.FAST_RX)
        self.sock: socket.socket | None = None
        self.peer: tuple | None = None  # who we are talking to (address)
        self.peer_sysid: int | None = None
        self.rx_packets = 0
        self.rx_foreign = 0  # datagrams / connections from someone else, ignored
        self.tx_packets = 0
        self.tx_errors = 0
        self.last_rx_wall = 0.0  # time.monotonic() of the last packet from the peer
        self.generation = 0  # +1 each time a (new) peer is adopted / connected
        self.events: list[str] = []  # human-readable link events for the host to print

    # the host selects on this; it may change (TCP reconnect)
    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    @property
    def connected(self) -> bool:
        return self.sock is not None and self.peer is not None

    @property
    def bad(self) -> int:
        return self.codec.bad

    def pack(self, msg) -> bytes:
        return self.codec.pack(msg)

    def encode_sensor(self, sample: SensorSample) -> bytes:
        """``pack(sensor_to_msg(sample))`` without the message object (same bytes)."""
        return self.codec.encode_sensor(sample)

    def encode_controls(self, cmd: ActuatorCommand, lockstep: bool = True) -> bytes:
        """``pack(cmd_to_msg(cmd, lockstep))`` without the message object (same bytes)."""
        return self.codec.encode_controls(cmd, lockstep)

    def send(self, msg) -> bool:
        return self.send_bytes(self.codec.pack(msg))

    def send_bytes(self, buf: bytes) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def recv(self, limit: int = 0) -> list:
        """Drain the socket: list of (perf_counter_ns at receipt, message). ``limit`` > 0 reads at
        most that many datagrams (TCP: chunks), for a host that polls first and knows one is there."""
        raise NotImplementedError  # pragma: no cover

    def recv1(self, flags: int = 0):  # noqa: ARG002 - the UDP links' hot path takes recvfrom flags
        """The lockstep hot path: at most one datagram (TCP: one chunk), as ``recv(1)``."""
        return self.recv(1)

    def service(self) -> None:
        """Periodic housekeeping (TCP connect / accept). Cheap; call every loop iteration."""

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
        self.sock = None

    def _event(self, text: str) -> None:
        self.events.append(text)

    def pop_events(self) -> list[str]:
        ev, self.events = self.events, []
        return ev


_perf_ns = time.perf_counter_ns
_monotonic = time.monotonic


_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)  # a non-blocking call on a blocking socket
WAIT_S = 0.1  # SimUdpServer.recv1(0): the longest blocking wait (a signal is seen within it)


class _UdpMixin:
    def recv(self, limit: int = 0) -> list:
        out = []
        sock = self.sock
        if sock is None:
            return out
        n = 0
        while True:
            if limit and n >= limit:
                break
            n += 1
            try:
                data, addr = sock.recvfrom(65535, _DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send; harmless on UDP
                continue
            except OSError:
                break
            t = _perf_ns()
            if addr != self.peer and not self._accept(addr, data):
                self.rx_foreign += 1
                continue
            codec = self.codec  # (after _accept: a new peer gets a new codec)
            fast = codec._fast
            if fast is not None and len(codec.mav.buf) == codec.mav.buf_index and (m := fast(data)) is not None:
                codec.fast_rx += 1  # the per-step message: Codec.feed's fast path, one call less
                self.last_rx_wall = _monotonic()
                self.rx_packets += 1
                out.append((t, m))
                continue
            msgs = codec.feed(data, True)
            if msgs:
                self.last_rx_wall = _monotonic()
                self.rx_packets += len(msgs)
                for m in msgs:
                    out.append((t, m))
        return out

    def recv1(self, flags: int = _DONTWAIT):
        """The lockstep hot path: at most one datagram, the same outcome as ``recv(1)`` (a
        sequence of (perf_counter_ns at receipt, message); empty when nothing was waiting), with
        the per-step message of the peer written out: one ``recvfrom``, the address check and the
        fast decoder. Datagrams are parsed one by one (``feed(data, True)`` resets a partial
        frame), so pymavlink's parser never holds bytes here and the fast path needs no check.
        ``flags`` 0 on a link with ``blocking_wait``: wait for the datagram (up to WAIT_S)."""
        try:
            data, addr = self.sock.recvfrom(65535, flags)
        except (OSError, AttributeError):  # nothing waiting, an ICMP error, no socket (as recv(1))
            return ()
        return self.take(data, addr, _perf_ns())

    def take(self, data: bytes, addr, t: int):
        """What ``recv1`` makes of one datagram ``data`` from ``addr`` received at ``t``
        (perf_counter_ns), for a host that called ``recvfrom`` itself (the lockstep loops' own
        fast paths hand every datagram they do not take to this)."""
        if addr == self.peer:
            codec = self.codec
            fast = codec._fast
            if fast is not None:
                m = fast(data)
                if m is not None:
                    codec.fast_rx += 1
                    self.last_rx_wall = _monotonic()
                    self.rx_packets += 1
                    return ((t, m),)
        elif not self._accept(addr, data):
            self.rx_foreign += 1
            return ()
        msgs = self.codec.feed(data, True)
        if not msgs:
            return ()
        self.last_rx_wall = _monotonic()
        self.rx_packets += len(msgs)
        return [(t, m) for m in msgs]

    def _accept(self, addr, data) -> bool:  # noqa: ARG002
        """A datagram from an address that is not the peer's: True to take it (and that sender)."""
        return False


class FcUdpLink(_UdpMixin, HilLink):
    """fc side of the UDP link: an ephemeral socket that sends to the simulator's HOST:PORT and
    accepts datagrams only from that address."""

    side = "fc"
    FAST_RX = (MSG_HIL_SENSOR, MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS)

    def __init__(self, endpoint: Endpoint, sysid: int = FC_SYSID, compid: int = FC_COMPID):
        super().__init__(endpoint, sysid, compid)
        self.addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            s.bind(("127.0.0.1" if self.addr[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as exc:
            s.close()
            raise LinkError(f"cannot open a UDP socket for {endpoint}: {exc.strerror}") from None
        s.setblocking(False)
        self.sock = s
        self.peer = self.addr  # UDP: the simulator's address is known from the start

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1] if self.sock else 0

    def send_bytes(self, buf: bytes) -> bool:
        try:
            self.sock.sendto(buf, self.addr)
            self.tx_packets += 1
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError, OSError):
            self.tx_errors += 1
            return False


class SimUdpServer(_UdpMixin, HilLink):
    """Simulator side of the UDP link: binds HOST:PORT (no SO_REUSEADDR: a busy port is an
    error) and talks to the address of the first HEARTBEAT it hears. A different sender is
    ignored while the current fc is alive; after ``peer_timeout_s`` of silence a new fc's
    HEARTBEAT takes over (an fc restarted on another port)."""

    side = "sim"
    FAST_RX = (MSG_HIL_ACTUATOR_CONTROLS,)

    def __init__(self, endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID,
                 peer_timeout_s: float = 3.0):
        super().__init__(endpoint, sysid, compid)
        addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            s.bind(addr)
        except OSError as exc:
            s.close()
            why = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise LinkError(f"cannot listen on {endpoint}: {why}") from None
        # A blocking socket with a receive timeout: the lockstep wait for the reply is then one
        # recvfrom (recv1(0)) instead of a poll and a recvfrom; every other call passes
        # MSG_DONTWAIT. Without MSG_DONTWAIT / SO_RCVTIMEO: non-blocking, the host polls first.
        s.setblocking(False)
        if _DONTWAIT:
            try:
                us = int(WAIT_S * 1e6)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", us // 1_000_000, us % 1_000_000))
                s.setblocking(True)
                self.blocking_wait = True
            except (OSError, struct.error):
                s.setblocking(False)
        self.sock = s
        self.peer_timeout_s = peer_timeout_s

    def set_wait(self, seconds: float) -> None:
        """The longest blocking wait of ``recv1(0)`` (SO_RCVTIMEO; default WAIT_S)."""
        if self.blocking_wait and self.sock is not None:
            us = max(1000, int(seconds * 1e6))
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", us // 1_000_000, us % 1_000_000))

    def _accept(self, addr, data) -> bool:
        if addr == self.peer:
            return True
        # a HEARTBEAT from a new address: adopt it if we have no (live) peer
        alive = self.peer is not None and time.monotonic() - self.last_rx_wall < self.peer_timeout_s
        if alive:
            return False
        msgs = Codec(0, 0).feed(data, datagram=True)
        for m in msgs:
            if m.get_msgId() == MSG_HEARTBEAT:
                old = self.peer
                self.peer = addr
                self.peer_sysid = m.get_srcSystem()
                self.codec = Codec(self.codec.sysid, self.codec.compid, self.FAST_RX)
                self.generation += 1
                self._event(f"fc {'re' if old else ''}connected from udp:{addr[0]}:{addr[1]} "
                            f"(sysid {self.peer_sysid} compid {m.get_srcComponent()})")
                return True
        return False

    def send_bytes(self, buf: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(buf, _DONTWAIT, self.peer)
            self.tx_packets += 1
            return True
        except (BlockingIOError, InterruptedError, ConnectionRefusedError, OSError):
            self.tx_errors += 1
            return False


class _TcpStream(HilLink):
    """A connected TCP stream: non-blocking sends with a small backlog buffer."""

    MAX_BACKLOG = 1 << 20

    def __init__(self, endpoint: Endpoint, sysid: int, compid: int):
        super().__init__(endpoint, sysid, compid)
        self.conn: socket.socket | None = None
        self._out = bytearray()

    def fileno(self) -> int:
        return self.conn.fileno() if self.conn is not None else -1

    @property
    def connected(self) -> bool:
        return self.conn is not None

    def _set_conn(self, c: socket.socket, peer) -> None:
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = c
        self.peer = peer
        self._out = bytearray()
        self.codec = Codec(self.codec.sysid, self.codec.compid, self.FAST_RX)
        self.last_rx_wall = time.monotonic()
        self.generation += 1

    def _drop(self, why: str) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
            self._event(f"TCP connection {self.peer[0]}:{self.peer[1]} closed ({why})" if self.peer
                        else f"TCP connection closed ({why})")
        self.conn = None
        self.peer = None

    def send_bytes(self, buf: bytes) -> bool:
        c = self.conn
        if c is None:
            return False
        if self._out:
            self._out += buf
            self._flush()
            return True
        try:
            n = c.send(buf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self.tx_errors += 1
            self._drop(exc.strerror or "send failed")
            return False
        self.tx_packets += 1
        if n < len(buf):
            self._out += buf[n:]
            if len(self._out) > self.MAX_BACKLOG:
                self._drop("peer not reading")
        return True

    def _flush(self) -> None:
        c = self.conn
        if c is None or not self._out:
            return
        try:
            n = c.send(self._out)
            del self._out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            self._drop(exc.strerror or "send failed")

    def recv(self, limit: int = 0) -> list:
        out = []
        c = self.conn
        if c is None:
            return out
        if self._out:
            self._flush()
        pc = time.perf_counter_ns
        n = 0
        while self.conn is not None:
            if limit and n >= limit:
                break
            n += 1
            try:
                data = c.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._drop(exc.strerror or "recv failed")
                break
            if not data:
                self._drop("closed by peer")
                break
            t = pc()
            msgs = self.codec.feed(data)
            if msgs:
                self.last_rx_wall = time.monotonic()
                self.rx_packets += len(msgs)
                for m in msgs:
                    out.append((t, m))
        return out

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self.conn = None
        super().close()


class FcTcpLink(_TcpStream):
    """fc side of the TCP link: connects to the simulator, retrying every ``retry_s`` (PX4 does
    the same) until it answers, and again after the connection drops."""

    side = "fc"
    FAST_RX = (MSG_HIL_SENSOR, MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS)

    def __init__(self, endpoint: Endpoint, sysid: int = FC_SYSID, compid: int = FC_COMPID,
                 retry_s: float = 0.5):
        super().__init__(endpoint, sysid, compid)
        self.addr = endpoint.sockaddr()
        self.retry_s = retry_s
        self._pending: socket.socket | None = None
        self._next_try = 0.0
        self.service()

    def fileno(self) -> int:
        if self.conn is not None:
            return self.conn.fileno()
        return -1

    def service(self) -> None:
        if self.conn is not None:
            return
        now = time.monotonic()
        p = self._pending
        if p is not None:
            err = p.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    peer = p.getpeername()
                except OSError:  # still connecting
                    if now < self._next_try + 2.0:
                        return
                    peer = None
                if peer is not None:
                    self._pending = None
                    self._set_conn(p, peer)
                    self._event(f"connected to simulator at {self.endpoint}")
                    return
            p.close()
            self._pending = None
            self._next_try = now + self.retry_s
            return
        if now < self._next_try:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setblocking(False)
        rc = s.connect_ex(self.addr)
        if rc in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
            self._pending = s
            self._next_try = now
            if rc == 0:
                self.service()
        else:
            s.close()
            self._next_try = now + self.retry_s

    def close(self) -> None:
        if self._pending is not None:
            self._pending.close()
            self._pending = None
        super().close()


class SimTcpServer(_TcpStream):
    """Simulator side of the TCP link: listens on HOST:PORT and serves one fc at a time (a second
    connection is refused while one is open)."""

    side = "sim"
    FAST_RX = (MSG_HIL_ACTUATOR_CONTROLS,)

    def __init__(self, endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID):
        super().__init__(endpoint, sysid, compid)
        addr = endpoint.sockaddr()
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT only; a listener still conflicts
            s.bind(addr)
            s.listen(2)
        except OSError as exc:
            s.close()
            why = "address already in use" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise LinkError(f"cannot listen on {endpoint}: {why}") from None
        s.setblocking(False)
        self.sock = s  # the listener

    def listen_fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def service(self) -> None:
        if self.sock is None:
            return
        while True:
            try:
                c, addr = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.conn is not None:
                self.rx_foreign += 1
                c.close()
                continue
            self._set_conn(c, addr)
            self._event(f"fc connected from tcp:{addr[0]}:{addr[1]}")


def open_fc_link(endpoint: Endpoint, sysid: int = FC_SYSID) -> HilLink:
    """The fc's side, as system ``sysid`` (MAV_SYS_ID: PX4 uses its own id on the simulator link too)."""
    return FcUdpLink(endpoint, sysid) if endpoint.proto == "udp" else FcTcpLink(endpoint, sysid)


def open_sim_link(endpoint: Endpoint, sysid: int = SIM_SYSID, compid: int = SIM_COMPID) -> HilLink:
    if endpoint.proto == "udp":
        return SimUdpServer(endpoint, sysid, compid)
    return SimTcpServer(endpoint, sysid, compid)
