"""Ground-station link: UDP MAVLink 2 server for MAVSDK, MAVProxy, pymavlink and QGroundControl.

One socket per ``--gcs`` endpoint, bound to an ephemeral port on 127.0.0.1 (``bind_host``). It
sends to the endpoint and answers every peer that talks to it *from the same socket*. The daemon
calls :meth:`GcsServer.poll` when a socket is readable and :meth:`GcsServer.tick` once per control
step; both take ``now_us``, the simulated clock, which is the only time ever sent (time_boot_ms,
time_usec) and the time base of every stream rate. Protocol retries (mission upload) use the wall
clock, because the ground station lives in real time.

Nothing here raises on bad input: malformed datagrams, unknown messages and socket errors are
counted (``stats``, per kind in ``errors``) and show up in SYS_STATUS.errors_comm / drop_rate_comm,
with one STATUSTEXT on the first of each kind. Each datagram is parsed on its own (a truncated frame
cannot swallow the next datagram), at most MAX_DATAGRAM bytes of it, and ``poll`` stops after
POLL_MAX_DATAGRAMS datagrams or POLL_BUDGET_S of work (the rest waits in the socket): a flood can
slow the ground station's answers, never the control loop. Per peer, accepted messages are limited
to FLOOD_RATE a second (token bucket); a peer becomes a telemetry destination only after a message
that parsed (and, on a signed link, passed the signature check: fc/signing.py).
"""
from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from fc import commander as C
from fc import mission as M
from fc import signing as SG
from fc.params import ParamError

ML = mavlink
INT32_MAX = 2 ** 31 - 1

# streamed messages and their default rates (Hz, simulated time); 0 = only on request
DEFAULT_RATES_HZ = {
    ML.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ML.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    ML.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    ML.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    ML.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
    ML.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    ML.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    ML.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 10.0,  # MASS_EST
    ML.MAVLINK_MSG_ID_HOME_POSITION: 0.5,  # and at once on change and on request (PX4 streams it too)
    ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
}

CAPABILITIES = (ML.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | ML.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT | ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | ML.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 release (PX4 encoding)

S = ML  # sensor bits
SENSOR_BITS = {"gyro": S.MAV_SYS_STATUS_SENSOR_3D_GYRO, "accel": S.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
               "mag": S.MAV_SYS_STATUS_SENSOR_3D_MAG, "baro": S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
               "gps": S.MAV_SYS_STATUS_SENSOR_GPS}
CONTROL_BITS = (S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
AHRS_BIT = S.MAV_SYS_STATUS_AHRS
GEOFENCE_BIT = S.MAV_SYS_STATUS_GEOFENCE
PREARM_BIT = S.MAV_SYS_STATUS_PREARM_CHECK

UPLOAD_RETRY_S = 0.5  # wall clock
UPLOAD_RETRIES = 6
MAX_PEERS = 16
STATUSTEXT_LEN = 50
# hostile input (docs/ROBUSTNESS.md)
MAX_DATAGRAM = 2048  # bytes parsed per datagram (a MAVLink 2 frame is at most 280); larger: dropped
POLL_MAX_DATAGRAMS = 64  # per poll() call, all sockets
POLL_BUDGET_S = 0.001  # wall time per poll() call
FLOOD_RATE = 400.0  # accepted messages per second and peer (token bucket) ...
FLOOD_BURST = 800.0  # ... with this burst (a parameter download or mission upload fits)
PARAM_LIST_MIN_S = 1.0  # PARAM_REQUEST_LIST answered at most this often per peer (it sends ~170)
SUMMARY_S = 10.0  # wall seconds between "N bad packets" summaries while errors keep coming
SLOW_TICK_US = 10_000  # the wall-clock timers above are looked at every 10 ms of simulated time
MSG_SETUP_SIGNING = 256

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
KNOWN_COMMANDS = frozenset((
    ML.MAV_CMD_COMPONENT_ARM_DISARM, ML.MAV_CMD_NAV_TAKEOFF, ML.MAV_CMD_NAV_LAND, ML.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    ML.MAV_CMD_DO_SET_MODE, ML.MAV_CMD_DO_REPOSITION, ML.MAV_CMD_MISSION_START, ML.MAV_CMD_DO_SET_MISSION_CURRENT,
    ML.MAV_CMD_DO_GRIPPER, ML.MAV_CMD_DO_CHANGE_SPEED, ML.MAV_CMD_SET_MESSAGE_INTERVAL,
    ML.MAV_CMD_GET_MESSAGE_INTERVAL, ML.MAV_CMD_REQUEST_MESSAGE, ML.MAV_CMD_GET_HOME_POSITION,
    ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES))
SIGNING_KINDS = ("unsigned", "bad_signature", "replay")
FLOOD_KINDS = ("flood", "oversize")


def _f(v: float) -> float:
    return float(v) if v is not None else math.nan


def _i32(v: float) -> int:
    return max(-(2 ** 31), min(2 ** 31 - 1, int(round(v))))


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _sockaddr(ep) -> tuple[str, int]:
    """(host, port) from a (host, port) tuple, an fc.links.hil.Endpoint or 'udp:HOST:PORT'."""
    if isinstance(ep, str):
        parts = ep.split(":")
        ep = (parts[-2], int(parts[-1]))
    if hasattr(ep, "sockaddr"):
        return ep.sockaddr()
    if hasattr(ep, "host") and hasattr(ep, "port"):
        host, port = ep.host, ep.port
    else:
        host, port = ep[0], ep[1]
    return socket.gethostbyname(host), int(port)


@dataclass
class _Peer:
    addr: tuple
    last_rx: float = 0.0
    sysid: int = 0
    compid: int = 0
    tokens: float = FLOOD_BURST
    t_tokens: float = 0.0
    last_param_list: float = -1e9


@dataclass
class _Upload:
    addr: tuple
    sysid: int
    compid: int
    count: int
    items: list = field(default_factory=list)
    last_tx: float = 0.0
    retries: int = 0


class _Link:
    """One UDP socket: its peers, its encoder (sequence numbers), its message intervals."""

    def __init__(self, endpoint, sysid: int, compid: int, bind_host: str, index: int = 0):
        self.endpoint = _sockaddr(endpoint)
        self.index = index
        # MAVLink 2 signing of this link (fc.signing.LinkSigning; None: unsigned, the default)
        self.signing: SG.LinkSigning | None = getattr(endpoint, "signing", None)
        self.parser = self._new_parser(sysid, compid)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, 1 << 20)
            except OSError:
                pass
        self.sock.bind((bind_host, 0))
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.peers: dict[tuple, _Peer] = {}
        self.interval_us: dict[int, int] = {}
        self.next_due: dict[int, int] = {}
        self.upload: _Upload | None = None

    @staticmethod
    def _new_parser(sysid: int, compid: int) -> mavlink.MAVLink:
        p = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        p.robust_parsing = True  # no key here: signatures are checked by fc.signing
        return p

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def signed(self) -> bool:
        return self.signing is not None and self.signing.enabled

    def destinations(self) -> list[tuple]:
        dests = [self.endpoint]
        for a in self.peers:
            if a != self.endpoint:
                dests.append(a)
        return dests


class GcsServer:
    def __init__(self, endpoints, commander, store, core, sysid: int = 1, compid: int = 1,
                 bind_host: str = "127.0.0.1"):
        self.commander = commander
        self.store = store
        self.core = core
        self.sysid = sysid
        self.compid = compid
        self.links = [_Link(ep, sysid, compid, bind_host, i) for i, ep in enumerate(endpoints)]
        self.stats = {"rx_packets": 0, "rx_errors": 0, "rx_dropped": 0, "tx_packets": 0, "tx_errors": 0}
        self.errors: dict[str, int] = {k: 0 for k in RX_KINDS}  # per kind (RX_KINDS)
        self.rx_datagrams = 0
        self._told: set[str] = set()
        self._summary_wall = 0.0
        self._summary_errors = 0
        self._drop_base = (0, 0)  # (packets, errors) at the last SYS_STATUS: drop_rate of the interval
        self._drop_rate = 0
        self.hil_errors = None  # host hook: () -> bad + foreign HIL datagrams (fc/daemon.py sets it)
        self.tx_errno: dict[int, int] = {}
        self.now_us = 0
        self._last_tick_us: int | None = None
        self._next_stream_us: int | None = None  # earliest next_due of any stream (None: rebuild, scan at once)
        self._schedules: list = []  # per link: (msg id, builder, interval us) of its enabled streams
        self._next_slow_us = 0  # next look at the wall-clock timers (simulated time)
        self._home_sent_version = -1
        self._mission_sent = (-1, -1)
        self._param_from_link: str | None = None
        self._param_broadcast: list[str] = []
        store.subscribe(self._on_param_changed)
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_ACK": self._on_mission_ack,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "TIMESYNC": self._on_timesync,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "REQUEST_DATA_STREAM": lambda link, peer, msg: None,  # MAVProxy: ignored, streams are on
            "SETUP_SIGNING": self._on_setup_signing,
        }
        self._builders = {
            ML.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            ML.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            ML.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            ML.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            ML.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            ML.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            ML.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            ML.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            ML.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            ML.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            ML.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._mass_est,
            ML.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        # PX4 starts with a heartbeat; so do we, as soon as the first tick comes
        self.commander.changed = True

    # --- sockets ------------------------------------------------------------------------------
    def fileno(self) -> list[int]:
        return [l.sock.fileno() for l in self.links]

    @property
    def ports(self) -> list[int]:
        return [l.local_port for l in self.links]

    def close(self) -> None:
        for l in self.links:
            try:
                l.sock.close()
            except OSError:
                pass

    def _send(self, link: _Link, msg, dest: tuple | None = None) -> None:
        if msg is None:
            return
        sg = link.signing
        if sg is not None:
            sg.prepare(link.enc)  # signed while the link has a key (telemetry keeps flowing, signed)
        try:
            buf = msg.pack(link.enc)
        except Exception:  # a value out of its field's range: a bug, but never fatal
            self.stats["tx_errors"] += 1
            return
        if sg is not None:
            sg.after_send(link.enc)
        link.enc.seq = (link.enc.seq + 1) % 256
        for d in ([dest] if dest is not None else link.destinations()):
            try:
                link.sock.sendto(buf, d)
                self.stats["tx_packets"] += 1
            except OSError as exc:
                self.stats["tx_errors"] += 1
                self.tx_errno[exc.errno] = self.tx_errno.get(exc.errno, 0) + 1

    def _send_all(self, builder) -> None:
        for link in self.links:
            self._send(link, builder(link))

    # --- receive ------------------------------------------------------------------------------
    def poll(self, now_us: int, budget_s: float = POLL_BUDGET_S) -> int:
        """Read pending datagrams (at most POLL_MAX_DATAGRAMS, at most ``budget_s`` of wall time:
        the rest stays queued for the next call) and handle them. Returns messages handled."""
        self.now_us = now_us
        n = 0
        count = 0
        pc = time.perf_counter
        end = pc() + budget_s
        for link in self.links:
            while count < POLL_MAX_DATAGRAMS:
                try:
                    data, addr = link.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP port unreachable from a closed peer, etc.
                    self.stats["rx_dropped"] += 1
                    count += 1
                    continue
                count += 1
                n += self._datagram(link, data, addr)
                if pc() > end:
                    count = POLL_MAX_DATAGRAMS
        self._flush(now_us)
        return n

    def _error(self, kind: str, addr=None, detail: str = "") -> None:
        """Count one rejected input of ``kind`` (RX_KINDS); a STATUSTEXT the first time."""
        self.errors[kind] = self.errors.get(kind, 0) + 1
        what, is_error = RX_KINDS.get(kind, (kind, True))
        if is_error:
            self.stats["rx_errors"] += 1
        if kind not in self._told:
            self._told.add(kind)
            src = f" from {addr[0]}:{addr[1]}" if addr else ""
            self.statustext(C.SEV_WARNING if is_error else C.SEV_INFO,
                            f"GCS link: {what}{src}{(' (' + detail + ')') if detail else ''}"
                            + ("; counted in SYS_STATUS errors" if is_error else ""))

    @staticmethod
    def _bad_kind(reason: str) -> str:
        r = reason.lower()
        if "crc" in r:
            return "bad_crc"
        if "length" in r:
            return "bad_length"
        if "incompat" in r:
            return "bad_header"
        return "garbage"

    def _admit(self, peer: _Peer, now: float) -> bool:
        """Token bucket per peer: FLOOD_RATE messages a second, FLOOD_BURST at once."""
        tk = peer.tokens + (now - peer.t_tokens) * FLOOD_RATE
        peer.t_tokens = now
        if tk > FLOOD_BURST:
            tk = FLOOD_BURST
        if tk < 1.0:
            peer.tokens = tk
            return False
        peer.tokens = tk - 1.0
        return True

    def _peer(self, link: _Link, addr: tuple, now: float) -> _Peer:
        peer = link.peers.get(addr)
        if peer is None:
            if len(link.peers) >= MAX_PEERS:
                oldest = min(link.peers.values(), key=lambda p: p.last_rx)
                del link.peers[oldest.addr]
            peer = link.peers[addr] = _Peer(addr, t_tokens=now)
        peer.last_rx = now
        return peer

    def _datagram(self, link: _Link, data: bytes, addr: tuple) -> int:
        self.rx_datagrams += 1
        if len(data) > MAX_DATAGRAM:
            self._error("oversize", addr, f"{len(data)} bytes")
            return 0
        parser = link.parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pragma: no cover - robust_parsing does not raise; never die on input
            msgs = []
            self._error("garbage", addr)
            link.parser = parser = link._new_parser(self.sysid, self.compid)
        if parser.buf_len() > 0:  # a frame cut off at the end of the datagram: never glue datagrams
            self._error("truncated", addr)
            link.parser = link._new_parser(self.sysid, self.compid)
        n = 0
        now = time.monotonic()
        peer = link.peers.get(addr)
        sg = link.signing if link.signed else None
        for msg in msgs:
            mid = msg.get_msgId()
            if mid < 0:  # MAVLink_bad_data (-1) or MAVLink_unknown (-2: an id not in the dialect)
                t = msg.get_type()
                if t.startswith("UNKNOWN"):
                    self._error("unknown_id", addr, t[8:] and f"id {t[8:]}")
                else:
                    self._error(self._bad_kind(getattr(msg, "reason", "")), addr)
                continue
            hdr = msg.get_header()
            if hdr.mlen > type(msg).unpacker.size:  # longer than the message: not what it claims to be
                self._error("bad_length", addr, f"{msg.get_type()} {hdr.mlen} bytes")
                continue
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                continue  # our own echo
            v1 = msg.get_msgbuf()[0] == 0xFE
            if sg is not None:
                r = sg.verify(msg)
                if r != SG.OK:
                    if r == SG.PRESENCE:  # an unsigned HEARTBEAT: telemetry to it, nothing more
                        if peer is None or peer.addr != addr:
                            peer = self._peer(link, addr, now)
                        peer.last_rx = now
                    elif r != SG.ALLOWED:
                        self._error(r, addr, msg.get_type())
                    continue
            if v1:
                self._error("mavlink1", addr, msg.get_type())
            if peer is None:
                peer = self._peer(link, addr, now)
            else:
                peer.last_rx = now
            if not self._admit(peer, now):
                self._error("flood", addr, f"more than {FLOOD_RATE:g} messages/s")
                continue
            self.stats["rx_packets"] += 1
            peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
            h = self._handlers.get(msg.get_type())
            if h is None:
                continue
            if not self._targets_us(msg):
                if mid != ML.MAVLINK_MSG_ID_HEARTBEAT:
                    self._error("foreign_target", addr, msg.get_type())
                continue
            try:
                h(link, peer, msg)
            except Exception:  # a handler bug must not take the vehicle down
                self._error("handler_error", addr, msg.get_type())
            n += 1
        return n

    def _targets_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, self.compid):
            return False
        return True

    # --- transmit -----------------------------------------------------------------------------
    def tick(self, now_us: int) -> None:
        """Send whatever is due at simulated time ``now_us``. Called after every control step:
        while nothing is due it is a few comparisons (docs/SITL.md, "Performance")."""
        last = self._last_tick_us
        if last is not None and now_us + 1_000_000 < last:
            for l in self.links:  # the clock restarted (a new simulation): restart the schedule
                l.next_due.clear()
            self._next_stream_us = None
            self._next_slow_us = 0
        self._last_tick_us = now_us
        self.now_us = now_us
        self._flush(now_us)
        nxt = self._next_stream_us
        if nxt is None or now_us >= nxt:  # O(1) per call while no stream is due
            if nxt is None:  # the intervals changed (or first tick): rebuild each link's schedule
                self._schedules = [[(mid, b, self._interval_us(link, mid)) for mid, b in self._builders.items()
                                    if self._interval_us(link, mid) > 0] for link in self.links]
            nxt = None
            for link, sched in zip(self.links, self._schedules):
                next_due = link.next_due
                for mid, builder, iv in sched:
                    due = next_due.get(mid)
                    if due is None or now_us >= due:
                        due = next_due[mid] = (now_us if due is None or now_us - due > iv else due) + iv
                        self._send(link, builder(link))
                    if nxt is None or due < nxt:
                        nxt = due
            self._next_stream_us = nxt if nxt is not None else now_us + 1_000_000
        if now_us >= self._next_slow_us:  # wall-clock timers (upload retries, error summary): 100 Hz sim time
            self._next_slow_us = now_us + SLOW_TICK_US
            self._upload_timeouts()

    def _interval_us(self, link: _Link, mid: int) -> int:
        iv = link.interval_us.get(mid)
        if iv is not None:
            return iv
        hz = DEFAULT_RATES_HZ.get(mid, 0.0)
        return int(1e6 / hz) if hz > 0 else -1

    def _flush(self, now_us: int) -> None:
        """Things that go out at once: heartbeat after a state change, STATUSTEXT, reached items,
        HOME_POSITION and MISSION_CURRENT on change, parameter changes. Every tick calls it: while
        nothing is pending it is one test."""
        c = self.commander
        mis = c.mission
        if not (c.changed or c.events or c.reached or self._param_broadcast
                or c.home_version != self._home_sent_version or mis.version != self._mission_sent[0]
                or mis.current != self._mission_sent[1]):
            return
        if c.changed:
            c.changed = False
            for link in self.links:
                self._send(link, self._heartbeat(link))
                link.next_due[ML.MAVLINK_MSG_ID_HEARTBEAT] = now_us + self._interval_us(link, ML.MAVLINK_MSG_ID_HEARTBEAT)
        while c.events:
            sev, text = c.events.popleft()
            self.statustext(sev, text)
        while c.reached:
            seq = c.reached.popleft()
            self._send_all(lambda l: l.enc.mission_item_reached_encode(seq))
        if c.home is not None and c.home_version != self._home_sent_version and math.isfinite(c.home.lat):
            self._home_sent_version = c.home_version
            self._send_all(self._home_position)
        ms = (c.mission.version, c.mission.current)
        if ms != self._mission_sent:
            self._mission_sent = ms
            self._send_all(self._mission_current)
        while self._param_broadcast:
            name = self._param_broadcast.pop(0)
            self._send_all(lambda l: self._param_value(l, name))

    def statustext(self, severity: int, text: str) -> None:
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self._send_all(lambda l: l.enc.statustext_encode(severity, data))
            return
        self._st_id = (getattr(self, "_st_id", 0) % 65535) + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        for k, ch in enumerate(chunks):
            self._send_all(lambda l: l.enc.statustext_encode(severity, ch, self._st_id, k))

    # --- message builders (state -> MAVLink) -----------------------------------------------------
    def _est(self):
        return self.commander.latest_estimate()

    def _tb_ms(self) -> int:
        return (self.now_us // 1000) & 0xFFFFFFFF

    def _heartbeat(self, link):
        c = self.commander
        base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.armed:
            base |= ML.MAV_MODE_FLAG_SAFETY_ARMED
        # PX4 also advertises what kind of mode it is in (auto / guided / stabilized)
        base |= ML.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.main_mode == C.MAIN_AUTO:
            base |= ML.MAV_MODE_FLAG_AUTO_ENABLED | ML.MAV_MODE_FLAG_GUIDED_ENABLED
        elif c.main_mode == C.MAIN_OFFBOARD:
            base |= ML.MAV_MODE_FLAG_GUIDED_ENABLED
        return link.enc.heartbeat_encode(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_PX4, base,
                                         c.custom_mode, c.system_status, 3)

    def _sys_status(self, link):
        c = self.commander
        e = self._est()
        health = C.sensor_health(self.core)
        fallback = {"gyro": e.attitude_valid, "accel": e.attitude_valid, "mag": e.attitude_valid,
                    "baro": e.alt_valid, "gps": e.pos_valid}
        present = enabled = healthy = 0
        for name, bit in SENSOR_BITS.items():
            present |= bit
            enabled |= bit
            ok = health.get(name)
            if ok is None:
                ok = fallback[name]
            if ok:
                healthy |= bit
        present |= CONTROL_BITS | AHRS_BIT | PREARM_BIT
        enabled |= AHRS_BIT | PREARM_BIT | (CONTROL_BITS if c.armed else 0)
        healthy |= CONTROL_BITS | GEOFENCE_BIT
        if e.attitude_valid:
            healthy |= AHRS_BIT
        if c.preflight_check()[0]:
            healthy |= PREARM_BIT
        # drop_rate_comm: errors among everything received since the previous SYS_STATUS (c%)
        ok, bad = self.stats["rx_packets"], self.stats["rx_errors"]
        if self.hil_errors is not None:  # the host's HIL link counts too ("dropped packets on all links")
            try:
                bad += int(self.hil_errors())
            except Exception:  # noqa: BLE001 - telemetry must not fail on a host hook
                pass
        d_ok, d_bad = ok - self._drop_base[0], bad - self._drop_base[1]
        if d_ok + d_bad > 0:
            self._drop_rate = min(10000, int(10000 * d_bad / (d_ok + d_bad)))
            self._drop_base = (ok, bad)
        e = self.errors
        sig = sum(e[k] for k in SIGNING_KINDS)  # errors_count1: signing rejects
        refused = getattr(c, "refused", 0)  # errors_count2: commands / setpoints / params refused for their values
        flood = sum(e[k] for k in FLOOD_KINDS)  # errors_count3: flood and oversize drops
        est = getattr(self.core, "estimator", None)
        sensor = getattr(est, "rejected", 0) + getattr(est, "gps_rejected", 0)  # errors_count4: sensor samples rejected
        u16 = lambda v: min(int(v), 65535)  # noqa: E731
        # load 0, battery unknown (voltage UINT16_MAX, current -1, remaining -1)
        return link.enc.sys_status_encode(present, enabled, healthy, 0, 65535, -1, -1, self._drop_rate,
                                          u16(bad), u16(sig), u16(refused), u16(flood), u16(sensor))

    def _gps_raw_int(self, link):
        g = C._get(self.core, "gps", "last_gps", default=None)
        if g is None:
            # the core keeps no raw fix: report the estimated global position (fix 3 while valid)
            e = self._est()
            frame = self.commander.frame
            if frame is None or not e.pos_valid:
                return link.enc.gps_raw_int_encode(self.now_us, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 255)
            lat, lon, alt = frame.to_global(e.x, e.y, e.z)
            vel = math.hypot(e.vx, e.vy)
            cog = int(round(math.degrees(math.atan2(e.vy, e.vx)) % 360.0 * 100)) % 36000 if vel > 0.2 else 65535
            return link.enc.gps_raw_int_encode(self.now_us, 3, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
                                               65535, 65535, min(65535, int(vel * 100)), cog, 255)
        vel = math.hypot(g.vn, g.ve)
        cog = int(round(math.degrees(math.atan2(g.ve, g.vn)) % 360.0 * 100)) % 36000 if vel > 0.2 else 65535
        return link.enc.gps_raw_int_encode(
            self.now_us, int(g.fix_type), _i32(g.lat_deg * 1e7), _i32(g.lon_deg * 1e7), _i32(g.alt_m * 1000),
            min(65535, int(g.eph_m * 100)), min(65535, int(g.epv_m * 100)), min(65535, int(vel * 100)),
            cog, min(255, int(getattr(g, "satellites", 10))))

    def _attitude(self, link):
        e = self._est()
        return link.enc.attitude_encode(self._tb_ms(), e.roll, e.pitch, e.yaw, e.p, e.q, e.r)

    def _attitude_quaternion(self, link):
        e = self._est()
        cr, sr = math.cos(e.roll / 2), math.sin(e.roll / 2)
        cp, sp = math.cos(e.pitch / 2), math.sin(e.pitch / 2)
        cy, sy = math.cos(e.yaw / 2), math.sin(e.yaw / 2)
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
             cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        return link.enc.attitude_quaternion_encode(self._tb_ms(), *q, e.p, e.q, e.r)

    def _local_position(self, link):
        e = self._est()
        return link.enc.local_position_ned_encode(self._tb_ms(), e.x, e.y, e.z, e.vx, e.vy, e.vz)

    def _rel_alt(self, e) -> float:
        h = self.commander.home
        return (h.z - e.z) if h is not None else -e.z

    def _global_position(self, link):
        frame = self.commander.frame
        e = self._est()
        if frame is None or not e.pos_valid:
            return None
        lat, lon, alt = frame.to_global(e.x, e.y, e.z)
        hdg = int(round(math.degrees(e.yaw) % 360.0 * 100)) % 36000
        return link.enc.global_position_int_encode(
            self._tb_ms(), _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000), _i32(self._rel_alt(e) * 1000),
            _i16(e.vx * 100), _i16(e.vy * 100), _i16(e.vz * 100), hdg)

    def _vfr_hud(self, link):
        e = self._est()
        frame = self.commander.frame
        alt = frame.alt0 - e.z if frame is not None else -e.z
        return link.enc.vfr_hud_encode(0.0, math.hypot(e.vx, e.vy), int(math.degrees(e.yaw) % 360.0) % 360,
                                       0, alt, -e.vz)

    def _altitude(self, link):
        e = self._est()
        frame = self.commander.frame
        amsl = frame.alt0 - e.z if frame is not None else math.nan
        rel = self._rel_alt(e)
        return link.enc.altitude_encode(self.now_us, amsl if math.isfinite(amsl) else -e.z, amsl, -e.z, rel,
                                        math.nan, rel)

    def _extended_sys_state(self, link):
        return link.enc.extended_sys_state_encode(ML.MAV_VTOL_STATE_UNDEFINED, self.commander.landed_state)

    def _mass_est(self, link):
        m = C._get(self.core, "mass_hat", default=None)
        if m is None:
            return None
        try:
            m = float(m)
        except (TypeError, ValueError):
            return None
        return link.enc.named_value_float_encode(self._tb_ms(), b"MASS_EST", m)

    def _home_position(self, link):
        h = self.commander.home
        if h is None or not math.isfinite(h.lat):
            return None
        q = (math.cos(h.yaw / 2), 0.0, 0.0, math.sin(h.yaw / 2))
        return link.enc.home_position_encode(_i32(h.lat * 1e7), _i32(h.lon * 1e7), _i32(h.alt * 1000),
                                             h.x, h.y, h.z, q, 0.0, 0.0, 0.0, self.now_us)

    def _autopilot_version(self, link):
        return link.enc.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, 0x41534D43 << 8 | self.sysid)

    def _mission_current(self, link):
        c = self.commander
        n = len(c.mission)
        if n == 0:
            state = ML.MISSION_STATE_NO_MISSION
        elif c.runner.finished:
            state = ML.MISSION_STATE_COMPLETE
        elif c.runner.active:
            state = ML.MISSION_STATE_ACTIVE
        elif c.mission.current > 0:
            state = ML.MISSION_STATE_PAUSED
        else:
            state = ML.MISSION_STATE_NOT_STARTED
        mode = 1 if c._is("MISSION") else 2
        return link.enc.mission_current_encode(c.mission.current if n else 0, n if n else 65535, state, mode)

    # --- handlers: system ---------------------------------------------------------------------
    def _on_heartbeat(self, link, peer, msg):
        if msg.type != ML.MAV_TYPE_GCS and msg.autopilot != ML.MAV_AUTOPILOT_INVALID:
            return  # another vehicle or component, not a ground station
        self.commander.gcs_heartbeat(self.now_us)

    def _on_setup_signing(self, link, peer, msg):
        """SETUP_SIGNING (256): honoured only on a link that is signed (this message passed its
        signature check to get here) or started with --signing-setup; a key of all zeros with
        timestamp 0 turns signing off (MAVLink). The new key is written back to the link's key file."""
        sg = link.signing
        if sg is None or not (sg.enabled or sg.accept_setup):
            self.statustext(C.SEV_WARNING, "SETUP_SIGNING refused: this link is not signed and was not "
                            "started with --signing-setup")
            return
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if len(key) != 32:
            self.statustext(C.SEV_WARNING, "SETUP_SIGNING refused: the key is not 32 bytes")
            return
        if not any(key) and msg.initial_timestamp != 0:
            self.statustext(C.SEV_WARNING, "SETUP_SIGNING refused: an all-zero key (with timestamp 0 it "
                            "turns signing off)")
            return
        if not any(key):
            sg.set_key(None)
            self.statustext(C.SEV_WARNING, f"Signing disabled on ground-station link {link.index}")
        else:
            sg.set_key(key, msg.initial_timestamp)
            saved = ""
            if sg.path:
                try:
                    SG.save_key(sg.path, key, sg.key_hex)
                    saved = f", saved to {sg.path}"
                except OSError as exc:
                    saved = f" (not saved: {exc.strerror})"
            self.statustext(C.SEV_NOTICE, f"Signing key set on ground-station link {link.index}{saved}")

    def _on_timesync(self, link, peer, msg):
        if msg.tc1 == 0:
            self._send(link, link.enc.timesync_encode(self.now_us * 1000, msg.ts1), peer.addr)

    def _on_ftp(self, link, peer, msg):
        """No MAVFTP here: answer every request with a NAK at once, so MAVProxy's parameter download
        falls back to PARAM_REQUEST_LIST without waiting for its FTP timeouts."""
        p = bytes(msg.payload)
        if len(p) < 12:
            return
        seq = p[0] | (p[1] << 8)
        session, opcode = p[2], p[3]
        if opcode in (1, 2):  # TerminateSession, ResetSessions: ACK
            reply = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, 128, 0, opcode, 0, 0, 0, 0, 0, 0])
        else:  # ListDirectory, OpenFileRO, ...: NAK FileNotFound / UnknownCommand
            err = 10 if opcode in (3, 4, 6, 10) else 7
            reply = bytes([(seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF, session, 129, 1, opcode, 0, 0, 0, 0, 0, 0, err])
        self._send(link, link.enc.file_transfer_protocol_encode(0, peer.sysid, peer.compid,
                                                                reply + bytes(251 - len(reply))), peer.addr)

    def _on_set_mode(self, link, peer, msg):
        # SET_MODE (11), as old QGC sends it: custom_mode in PX4 layout
        main = (msg.custom_mode >> 16) & 0xFF
        sub = (msg.custom_mode >> 24) & 0xFF
        self.commander.set_mode(main, sub, self.now_us)
        self._flush(self.now_us)

    def _on_set_position_target(self, link, peer, msg):
        self.commander.offboard_setpoint(self.now_us, msg.coordinate_frame, msg.type_mask, msg.x, msg.y, msg.z,
                                         msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate)

    # --- handlers: commands -------------------------------------------------------------------
    def _on_command_long(self, link, peer, msg):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, peer, msg.command, p, None)

    def _on_command_int(self, link, peer, msg):
        x = math.nan if msg.x == INT32_MAX else msg.x * 1e-7
        y = math.nan if msg.y == INT32_MAX else msg.y * 1e-7
        p = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(link, peer, msg.command, p, msg.frame)

    def _ack(self, link, peer, command, result, progress=0, param2=0):
        self._send(link, link.enc.command_ack_encode(command, result, progress, param2, peer.sysid, peer.compid),
                   peer.addr)

    def _command(self, link, peer, cmd, p, frame):
        try:
            result, after = self._do_command(link, peer, cmd, p, frame)
        except Exception as exc:  # never leave a command unanswered
            result, after = C.FAILED, None
            self.commander.event(C.SEV_ERROR, f"command {cmd} failed: {exc}"[:100])
        self._ack(link, peer, cmd, result)
        if after is not None:
            after()
        self._flush(self.now_us)

    def _do_command(self, link, peer, cmd, p, frame):
        c = self.commander
        now = self.now_us
        p1, p2, p3, p4, p5, p6, p7 = (_f(v) for v in p)
        if cmd in KNOWN_COMMANDS:
            for k, v in enumerate((p1, p2, p3, p4, p5, p6, p7), 1):
                if math.isinf(v):  # never meaningful in MAVLink (NaN means 'unset' in places; inf nowhere)
                    return c.refuse(f"Command {cmd}", f"param{k} is infinite")[0], None
        if cmd == ML.MAV_CMD_COMPONENT_ARM_DISARM:
            force = any(abs(p2 - f) < 0.5 for f in C.FORCE_MAGIC) if math.isfinite(p2) else False
            if p1 == 1.0:
                return c.arm(now, force)[0], None
            if p1 == 0.0:
                return c.disarm(now, force)[0], None
            return c.refuse("Arming", f"param1 {p1:g} (use 1 arm, 0 disarm)")[0], None
        if cmd == ML.MAV_CMD_NAV_TAKEOFF:
            alt = p7
            if frame in (M.FRAME_GLOBAL, M.FRAME_GLOBAL_INT) and math.isfinite(alt) and c.home is not None:
                alt = alt - c.home.alt  # COMMAND_INT with an AMSL altitude
            return c.takeoff(alt, now)[0], None
        if cmd == ML.MAV_CMD_NAV_LAND:
            return c.land(now)[0], None
        if cmd == ML.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.rtl(now)[0], None
        if cmd == ML.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p2) and math.isfinite(p3 if p3 == p3 else 0.0)):
                return c.refuse("Mode change", f"mode {p2:g}/{p3:g} is not a number")[0], None
            if not (0 <= p2 <= 255 and (p3 != p3 or 0 <= p3 <= 255)):
                return c.refuse("Mode change", f"mode {p2:g}/{p3:g} out of range")[0], None
            base = int(p1) if math.isfinite(p1) and 0 <= p1 <= 255 else 0
            if not (base & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and not (math.isfinite(p2) and p2 > 0):
                return c._deny("Mode change", "only PX4 custom modes are supported")[0], None
            # the armed bit of p1 is ignored: DO_SET_MODE never arms or disarms
            return c.set_mode(int(p2), int(p3) if math.isfinite(p3) else 0, now)[0], None
        if cmd == ML.MAV_CMD_DO_REPOSITION:
            alt = p7
            if frame in (M.FRAME_GLOBAL_RELATIVE_ALT, M.FRAME_GLOBAL_RELATIVE_ALT_INT, 10, 11) and math.isfinite(alt):
                if c.home is None:
                    return c._deny("Reposition", "no home position")[0], None
                alt = c.home.alt + alt
            speed = p1 if math.isfinite(p1) and p1 > 0 else math.nan
            return c.reposition(p5, p6, alt, p4, speed, now)[0], None
        if cmd == ML.MAV_CMD_MISSION_START:
            return c.mission_start(p1, now)[0], None
        if cmd == ML.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p1) or not c.set_mission_current(int(p1)):
                return c.refuse("Set mission item", f"no item {p1:g}")[0], None
            return C.ACCEPTED, None
        if cmd == ML.MAV_CMD_DO_GRIPPER:
            return c.set_gripper(int(p2) if math.isfinite(p2) else -1)[0], None
        if cmd == ML.MAV_CMD_DO_CHANGE_SPEED:
            return c.change_speed(p2)[0], None
        if cmd == ML.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p1) if math.isfinite(p1) else -1
            if mid not in self._builders:
                return C.UNSUPPORTED, None
            iv = int(p2) if math.isfinite(p2) else 0
            if iv == 0:
                link.interval_us.pop(mid, None)
            elif iv < 0:
                link.interval_us[mid] = -1
            else:
                link.interval_us[mid] = max(iv, 1000)  # at most 1 kHz
            link.next_due.pop(mid, None)
            self._next_stream_us = None  # the schedule changed: scan at the next tick
            return C.ACCEPTED, None
        if cmd == ML.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1) if math.isfinite(p1) else -1
            if mid not in self._builders:
                return C.UNSUPPORTED, None
            iv = self._interval_us(link, mid)
            return C.ACCEPTED, (lambda: self._send(link, link.enc.message_interval_encode(mid, iv if iv > 0 else -1),
                                                   peer.addr))
        if cmd == ML.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p1) if math.isfinite(p1) else -1
            b = self._builders.get(mid)
            if b is None:
                return C.UNSUPPORTED, None
            if mid == ML.MAVLINK_MSG_ID_HOME_POSITION and b(link) is None:
                return C.TEMPORARILY_REJECTED, None  # no home yet (MAVSDK asks again every 2 s)
            return C.ACCEPTED, (lambda: self._send(link, b(link), peer.addr))
        if cmd == ML.MAV_CMD_GET_HOME_POSITION:
            if self._home_position(link) is None:
                return C.TEMPORARILY_REJECTED, None
            return C.ACCEPTED, (lambda: self._send(link, self._home_position(link), peer.addr))
        if cmd == ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return C.ACCEPTED, (lambda: self._send(link, self._autopilot_version(link), peer.addr))
        return C.UNSUPPORTED, None

    # --- handlers: parameters -----------------------------------------------------------------
    def _param_value(self, link, name: str):
        s = self.store
        return link.enc.param_value_encode(name.encode(), float(s.get(name)), ML.MAV_PARAM_TYPE_REAL32,
                                           len(s), s.index(name))

    def _on_param_changed(self, name: str, value: float) -> None:
        if name != self._param_from_link:
            self._param_broadcast.append(name)

    def _param_error(self, link, peer, name: str, index: int, error: int):
        self._send(link, link.enc.param_error_encode(peer.sysid, peer.compid, name.encode()[:16], index, error),
                   peer.addr)

    def _on_param_request_list(self, link, peer, msg):
        now = time.monotonic()
        if now - peer.last_param_list < PARAM_LIST_MIN_S:
            self._error("flood", peer.addr, "PARAM_REQUEST_LIST repeated")
            return  # ~170 replies each: a repeat flood would be an amplifier
        peer.last_param_list = now
        for name in self.store.names():
            self._send(link, self._param_value(link, name), peer.addr)

    def _on_param_request_read(self, link, peer, msg):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        if msg.param_index >= 0:
            if msg.param_index < len(self.store):
                self._send(link, self._param_value(link, self.store.name_at(msg.param_index)), peer.addr)
            else:
                self._param_error(link, peer, name, msg.param_index, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        if name in self.store:
            self._send(link, self._param_value(link, name), peer.addr)
        else:
            self._param_error(link, peer, name, -1, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)

    def _on_param_set(self, link, peer, msg):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        if name not in self.store:
            self._param_error(link, peer, name, -1, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            self.statustext(C.SEV_ERROR, f"Param {name!r}: unknown"[:120])
            return
        self._param_from_link = name
        try:
            self.store.set(name, msg.param_value)
        except ParamError as exc:
            self.commander.refused = getattr(self.commander, "refused", 0) + 1
            # not applied: PARAM_ERROR (MAVSDK fails at once instead of retrying), then the old value
            self._param_error(link, peer, name, self.store.index(name), ML.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            self._send(link, self._param_value(link, name), peer.addr)
            self.statustext(C.SEV_ERROR, f"Param {exc}")
            return
        finally:
            self._param_from_link = None
        # echo to every ground station (PX4 broadcasts parameter changes)
        self._send_all(lambda l: self._param_value(l, name))

    # --- handlers: mission protocol -----------------------------------------------------------
    def _mission_ack(self, link, peer, result: int, mission_type: int = 0):
        self._send(link, link.enc.mission_ack_encode(peer.sysid, peer.compid, result, mission_type), peer.addr)

    def _request_item(self, link, up: _Upload):
        seq = len(up.items)
        self._send(link, link.enc.mission_request_int_encode(up.sysid, up.compid, seq, 0), up.addr)
        up.last_tx = time.monotonic()

    def _on_mission_count(self, link, peer, msg):
        mtype = getattr(msg, "mission_type", 0)
        if mtype != ML.MAV_MISSION_TYPE_MISSION:
            # no geofence / rally support: an empty one is fine (QGC uploads those with every plan)
            self._mission_ack(link, peer, M.MISSION_ACCEPTED if msg.count == 0 else M.MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            link.upload = None
            self.commander.mission.clear()
            self.commander.mission_changed()
            self._mission_ack(link, peer, M.MISSION_ACCEPTED)
            return
        if msg.count > M.MAX_ITEMS:
            self._mission_ack(link, peer, M.MISSION_NO_SPACE)
            return
        up = link.upload
        if up is not None and up.addr != peer.addr and time.monotonic() - up.last_tx < UPLOAD_RETRY_S * UPLOAD_RETRIES:
            self._mission_ack(link, peer, M.MISSION_DENIED)  # another GCS is uploading
            return
        link.upload = _Upload(peer.addr, peer.sysid, peer.compid, int(msg.count))
        self._request_item(link, link.upload)

    def _on_mission_item(self, link, peer, msg):
        mtype = getattr(msg, "mission_type", 0)
        up = link.upload
        if up is None or up.addr != peer.addr or mtype != 0:
            return  # not in an upload (a late duplicate): ignore, as PX4 does
        expected = len(up.items)
        if msg.seq != expected:
            if msg.seq > expected:  # out of order: ask again for the one we need (a bounded number of times)
                up.retries += 1
                if up.retries > UPLOAD_RETRIES:
                    link.upload = None
                    self._mission_ack(link, peer, M.MISSION_INVALID_SEQUENCE)
                    return
                self._request_item(link, up)
            return
        if msg.get_type() == "MISSION_ITEM":
            item = M.item_from_float(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                     msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        else:
            item = M.MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                 msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        result, why = M.validate_item(item)
        if result == M.MISSION_ACCEPTED:
            result, why = self._item_envelope(item)
        if result != M.MISSION_ACCEPTED:
            link.upload = None
            self._mission_ack(link, peer, result)
            self.statustext(C.SEV_CRITICAL, f"Mission rejected: {why}")
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(link, up)
            return
        link.upload = None
        self.commander.mission.replace(up.items)
        self.commander.mission_changed()
        self._mission_ack(link, peer, M.MISSION_ACCEPTED)
        self.statustext(C.SEV_INFO, f"Mission uploaded: {up.count} items")
        self._flush(self.now_us)

    def _item_envelope(self, item) -> tuple[int, str]:
        """Hostile values and the flight envelope (fc/envelope.py) for one uploaded mission item:
        an infinite parameter, a non-finite hold / acceptance radius, or a target outside
        GF_MAX_HOR_DIST / GF_MAX_VER_DIST of home (known once there is a GPS origin; otherwise the
        mission start checks it) -> the upload is refused with the reason."""
        c = self.commander
        for k, v in enumerate((item.param1, item.param2, item.param3, item.param4, item.z), 1):
            if math.isinf(v):
                c.refused = getattr(c, "refused", 0) + 1
                return M.MISSION_DENIED, f"item {item.seq}: {'altitude' if k == 5 else f'param{k}'} is infinite"
        if item.is_nav and abs(item.z) > 1e5:
            c.refused = getattr(c, "refused", 0) + 1
            return M.MISSION_DENIED, f"item {item.seq}: altitude {item.z:.3g} m is not plausible"
        frame = c.frame if hasattr(c, "item_outside") else None
        if frame is not None and item.is_nav and item.frame in M.GLOBAL_FRAMES:
            home_alt = c.home.alt if c.home and math.isfinite(c.home.alt) else frame.alt0
            why = c.item_outside(item, frame, home_alt)
            if why:
                return M.MISSION_DENIED, why
        if item.command == M.DO_CHANGE_SPEED and math.isfinite(item.param2) and hasattr(c, "env"):
            _, said = c.env.clamp_speed(item.param2)
            if said:
                self.statustext(C.SEV_WARNING, f"Mission item {item.seq}: {said} when flown")
        return M.MISSION_ACCEPTED, ""

    def _upload_timeouts(self):
        now = time.monotonic()
        if now - self._summary_wall >= SUMMARY_S:  # a summary while errors keep coming (wall clock)
            bad = self.stats["rx_errors"]
            if bad > self._summary_errors and self._summary_wall > 0:
                top = sorted(((v, k) for k, v in self.errors.items() if v and RX_KINDS[k][1]), reverse=True)[:3]
                self.statustext(C.SEV_WARNING, f"GCS link: {bad - self._summary_errors} bad packets in "
                                f"{now - self._summary_wall:.0f} s ("
                                + ", ".join(f"{k} {v}" for v, k in top) + " in total)")
            self._summary_wall = now
            self._summary_errors = bad
        for link in self.links:
            up = link.upload
            if up is None or now - up.last_tx < UPLOAD_RETRY_S:
                continue
            if up.retries >= UPLOAD_RETRIES:
                link.upload = None
                self._send(link, link.enc.mission_ack_encode(up.sysid, up.compid, M.MISSION_OPERATION_CANCELLED, 0),
                           up.addr)
                self.statustext(C.SEV_WARNING, "Mission upload timed out")
                continue
            up.retries += 1
            self._request_item(link, up)

    def _on_mission_request_list(self, link, peer, msg):
        mtype = getattr(msg, "mission_type", 0)
        n = len(self.commander.mission) if mtype == ML.MAV_MISSION_TYPE_MISSION else 0
        self._send(link, link.enc.mission_count_encode(peer.sysid, peer.compid, n, mtype), peer.addr)

    def _on_mission_request(self, link, peer, msg):
        mtype = getattr(msg, "mission_type", 0)
        items = self.commander.mission.items if mtype == 0 else []
        if not (0 <= msg.seq < len(items)):
            self._mission_ack(link, peer, M.MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        cur = 1 if msg.seq == self.commander.mission.current else 0
        if msg.get_type() == "MISSION_REQUEST":
            glob = it.frame in M.GLOBAL_FRAMES
            x = it.x * (1e-7 if glob else 1e-4)
            y = it.y * (1e-7 if glob else 1e-4)
            out = link.enc.mission_item_encode(peer.sysid, peer.compid, it.seq, it.frame, it.command, cur,
                                               it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y,
                                               it.z, mtype)
        else:
            out = link.enc.mission_item_int_encode(peer.sysid, peer.compid, it.seq, it.frame, it.command, cur,
                                                   it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                                   it.x, it.y, it.z, mtype)
        self._send(link, out, peer.addr)

    def _on_mission_ack(self, link, peer, msg):
        pass  # end of a download: nothing to do

    def _on_mission_clear_all(self, link, peer, msg):
        mtype = getattr(msg, "mission_type", 0)
        if mtype in (ML.MAV_MISSION_TYPE_MISSION, ML.MAV_MISSION_TYPE_ALL):
            link.upload = None
            self.commander.mission.clear()
            self.commander.mission_changed()
        self._mission_ack(link, peer, M.MISSION_ACCEPTED, mtype if mtype != ML.MAV_MISSION_TYPE_ALL else 0)
        self._flush(self.now_us)

    def _on_mission_set_current(self, link, peer, msg):
        if not self.commander.set_mission_current(int(msg.seq)):
            self.statustext(C.SEV_ERROR, f"Set mission item: no item {msg.seq}")
        self._send(link, self._mission_current(link))
        self._flush(self.now_us)
