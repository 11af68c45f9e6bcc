"""Ground-station link: UDP MAVLink 2 server for MAVSDK, MAVProxy, pymavlink and QGroundControl
(PX4's mavlink module: this file is its ``mavlink_main`` + ``mavlink_receiver`` dispatch; the
protocols live beside it: streams.py, commands.py, params.py, mission.py, services.py).

One socket per ``--gcs`` endpoint (:class:`~fc.links.gcs.link.GcsLink`), bound to an ephemeral port
on ``bind_host``. It sends to the endpoint and answers every peer that talks to it *from the same
socket*. The host calls :meth:`GcsServer.poll` when a socket is readable and :meth:`GcsServer.tick`
after control steps; both take ``now_us``, the simulated clock, which is the only time ever sent
(time_boot_ms, time_usec) and the time base of every stream rate. Protocol retries (mission upload)
use the wall clock, because the ground station lives in real time.

What it reads and calls (typed doors only): the commander's public methods and
:meth:`~fc.commander.Commander.vehicle_status`; the core's ``est``, ``gps``,
``controller_status()`` and ``estimator_status()`` (:class:`Telemetry`).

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

import time
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import common as ML

from fc import signing as SG
from fc.commander import Commander
from fc.links.mavframe import pack as _pack
from fc.messages import ControllerStatus, EstimatorStatus, GpsSample, StateEstimate
from fc.modes import SEV_INFO, SEV_WARNING

from .commands import Commands
from .link import FLOOD_RATE, MAX_DATAGRAM, POLL_BUDGET_S, POLL_MAX_DATAGRAMS, RX_KINDS, GcsLink, link_config
from .mission import MissionProtocol
from .params import ParamProtocol
from .services import LOG_MESSAGES, GcsHost, Services
from .streams import DEFAULT_RATES_HZ, Streams

STATUSTEXT_LEN = 50
SUMMARY_S = 10.0  # wall seconds between "N bad packets" summaries while errors keep coming
SLOW_TICK_US = 10_000  # the wall-clock timers (upload retries, summaries): every 10 ms of simulated time
NEW_CLOCK_US = 1_000_000  # a tick this far behind the last one: a new simulation, restart the schedule


class Telemetry(Protocol):
    """What the link reads from the core (fc.core.FlightCore)."""

    est: StateEstimate
    gps: GpsSample | None

    def controller_status(self) -> ControllerStatus: ...

    def estimator_status(self) -> EstimatorStatus: ...


def _bad_kind(reason: str) -> str:
    r = reason.lower()
    if "crc" in r:
        return "bad_crc"
    if "length" in r:
        return "bad_length"
    if "incompat" in r:
        return "bad_header"
    return "garbage"


class GcsServer:
    """The ground-station side of the fc (see the module docstring).

    ``on_text(severity, text)`` is called for every STATUSTEXT sent (the flight log records them);
    ``comm_errors()`` returns bad datagrams on the host's other links (the HIL link), counted in
    SYS_STATUS.errors_comm.
    """

    def __init__(self, links, commander: Commander, store, core: Telemetry, sysid: int = 1, compid: int = 1,
                 bind_host: str = "127.0.0.1", on_text: Callable[[int, str], None] | None = None,
                 comm_errors: Callable[[], int] | None = None,
                 inject_failure: Callable[[float, float, float], tuple[int, str]] | None = None,
                 host: GcsHost | None = None):
        """``links``: LinkConfig (fc.links.gcs.link) or endpoints to send to, each then on an
        ephemeral port of ``bind_host``; ``inject_failure``: MAV_CMD_INJECT_FAILURE's handler
        (fc.stack.FlightStack.inject_failure; None: UNSUPPORTED). ``host``: FTP root, metadata,
        log directory, parameter file, battery, reboot hook (fc.links.gcs.services.GcsHost)."""
        self.host = host if host is not None else GcsHost()
        self.commander = commander
        self.inject_failure = inject_failure  # MAV_CMD_INJECT_FAILURE (fc.stack.FlightStack.inject_failure)
        self.store = store
        self.core = core
        self.sysid = sysid
        self.compid = compid
        self.on_text = on_text
        self._comm_errors = comm_errors
        self.links: list[GcsLink] = []
        try:
            for i, ep in enumerate(links):
                self.links.append(GcsLink(link_config(ep, bind_host), sysid, compid, i))
        except BaseException:
            self.close()
            raise
        self.stats = {"rx_packets": 0, "rx_errors": 0, "rx_dropped": 0, "tx_packets": 0, "tx_errors": 0}
        self.errors: dict[str, int] = {k: 0 for k in RX_KINDS}  # per kind (RX_KINDS)
        self.rx_datagrams = 0
        self.tx_errno: dict[int, int] = {}
        self.now_us = 0
        self._told: set[str] = set()
        self._summary_wall = 0.0
        self._summary_errors = 0
        self._st_id = 0  # STATUSTEXT chunk id (MAVLink 2 id / chunk_seq)
        self._last_tick_us: int | None = None
        self._next_stream_us: int | None = None  # earliest next_due of any stream (None: rebuild, scan at once)
        self._schedules: list = []  # per link: (msg id, builder, interval us) of its enabled streams
        self._next_slow_us = 0  # next look at the wall-clock timers (simulated time)
        self._expire_wall = 0.0  # next look for silent peers (wall clock)
        self._home_sent_version = -1
        self._mission_sent = (-1, -1)
        self.streams = Streams(self)
        self.commands = Commands(self)
        self.params = ParamProtocol(self)
        self.missions = MissionProtocol(self)
        self.services = sv = Services(self)
        m, p = self.missions, self.params
        self._handlers: dict[str, Callable] = {  # message type -> handler(link, peer, msg)
            "HEARTBEAT": sv.on_heartbeat,
            "COMMAND_LONG": self.commands.on_command_long,
            "COMMAND_INT": self.commands.on_command_int,
            "SET_MODE": sv.on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": sv.on_set_position_target,
            "PARAM_REQUEST_LIST": p.on_request_list,
            "PARAM_REQUEST_READ": p.on_request_read,
            "PARAM_SET": p.on_set,
            "MISSION_COUNT": m.on_count,
            "MISSION_ITEM_INT": m.on_item,
            "MISSION_ITEM": m.on_item,
            "MISSION_REQUEST_LIST": m.on_request_list,
            "MISSION_REQUEST_INT": m.on_request,
            "MISSION_REQUEST": m.on_request,
            "MISSION_ACK": m.on_ack,
            "MISSION_CLEAR_ALL": m.on_clear_all,
            "MISSION_SET_CURRENT": m.on_set_current,
            "TIMESYNC": sv.on_timesync,
            "FILE_TRANSFER_PROTOCOL": sv.on_ftp,
            "REQUEST_DATA_STREAM": sv.on_request_data_stream,
            "SETUP_SIGNING": sv.on_setup_signing,
            **sv.handlers(),  # setpoints and sticks (services.py)
            **{name: sv.on_log for name in LOG_MESSAGES},
        }
        commander.changed = True  # PX4 starts with a heartbeat; so do we, at the first tick

    # --- sockets ------------------------------------------------------------------------------
    def fileno(self) -> list[int]:
        return [link.sock.fileno() for link in self.links]

    @property
    def ports(self) -> list[int]:
        return [link.local_port for link in self.links]

    def close(self) -> None:
        for link in self.links:
            link.close()

    def rebind(self, commander: Commander, core: Telemetry) -> None:
        """The host restarted its flight software (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN): talk to the
        new commander and core; file transfers end (as a rebooting PX4's), a HEARTBEAT goes out."""
        self.commander = commander
        self.core = core
        self.services.reset()
        self._home_sent_version = -1
        self._mission_sent = (-1, -1)
        commander.changed = True

    def extra_comm_errors(self) -> int:
        """Bad datagrams counted by the host on its other links (0 without a hook)."""
        if self._comm_errors is None:
            return 0
        try:
            return int(self._comm_errors())
        except Exception:  # noqa: BLE001 - telemetry must not fail on a host hook
            return 0

    def send(self, link: GcsLink, msg, dest: tuple | None = None) -> None:
        """Pack ``msg`` on ``link`` (signed if the link is) and send it to ``dest`` or to every
        destination of the link. None is nothing to send."""
        if msg is None:
            return
        sg = link.signing
        if sg is not None:
            sg.prepare(link.enc)  # signed while the link has a key (telemetry keeps flowing, signed)
        try:
            buf = _pack(msg, link.enc)  # == msg.pack(link.enc), byte for byte (fc/links/mavframe.py)
        except Exception:  # a value out of its field's range: a bug, but never fatal
            self.stats["tx_errors"] += 1
            return
        if sg is not None:
            sg.after_send(link.enc)
        link.enc.seq = (link.enc.seq + 1) % 256
        self.send_frame(link, buf, dest)

    def send_frame(self, link: GcsLink, buf: bytes, dest: tuple | None = None) -> None:
        """Send a packed frame (``link.enc``'s sequence number already used) to ``dest`` or to every
        destination of the link."""
        for d in ([dest] if dest is not None else link.destinations()):
            try:
                link.sock.sendto(buf, d)
                self.stats["tx_packets"] += 1
            except OSError as exc:
                self.stats["tx_errors"] += 1
                self.tx_errno[exc.errno] = self.tx_errno.get(exc.errno, 0) + 1

    def send_all(self, builder: Callable) -> None:
        """``builder(link)`` on every link, sent to its destinations."""
        for link in self.links:
            self.send(link, builder(link))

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
        self.flush()
        if self.params.busy:
            self.params.pump()
        return n

    def rx_error(self, kind: str, addr=None, detail: str = "") -> None:
        """Count one rejected input of ``kind`` (RX_KINDS); a STATUSTEXT the first time."""
        self.errors[kind] = self.errors.get(kind, 0) + 1
        what, is_error = RX_KINDS.get(kind, (kind, True))
        if is_error:
            self.stats["rx_errors"] += 1
        if kind not in self._told:
            self._told.add(kind)
            src = f" from {addr[0]}:{addr[1]}" if addr else ""
            self.statustext(SEV_WARNING if is_error else SEV_INFO,
                            f"GCS link: {what}{src}{(' (' + detail + ')') if detail else ''}"
                            + ("; counted in SYS_STATUS errors" if is_error else ""))

    def _datagram(self, link: GcsLink, data: bytes, addr: tuple) -> int:
        self.rx_datagrams += 1
        if len(data) > MAX_DATAGRAM:
            self.rx_error("oversize", addr, f"{len(data)} bytes")
            return 0
        parser = link.parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pragma: no cover - robust_parsing does not raise; never die on input
            msgs = []
            self.rx_error("garbage", addr)
            link.parser = parser = link.new_parser()
        if parser.buf_len() > 0:  # a frame cut off at the end of the datagram: never glue datagrams
            self.rx_error("truncated", addr)
            link.parser = link.new_parser()
        n = 0
        now = time.monotonic()
        peer = link.peers.get(addr)
        sg = link.signing if link.signed else None
        for msg in msgs:
            mid = msg.get_msgId()
            if mid < 0:  # MAVLink_bad_data (-1) or MAVLink_unknown (-2: an id not in the dialect)
                t = msg.get_type()
                if t.startswith("UNKNOWN"):
                    self.rx_error("unknown_id", addr, t[8:] and f"id {t[8:]}")
                else:
                    self.rx_error(_bad_kind(msg.reason if isinstance(msg, ML.MAVLink_bad_data) else ""), addr)
                continue
            hdr = msg.get_header()
            if hdr.mlen > type(msg).unpacker.size:  # longer than the message: not what it claims to be
                self.rx_error("bad_length", addr, f"{msg.get_type()} {hdr.mlen} bytes")
                continue
            if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
                continue  # our own echo
            v1 = msg.get_msgbuf()[0] == 0xFE
            if sg is not None:
                r = sg.verify(msg)
                if r != SG.OK:
                    if r == SG.PRESENCE:  # an unsigned HEARTBEAT: telemetry to it, nothing more
                        peer = link.peer(addr, now)
                    elif r != SG.ALLOWED:
                        self.rx_error(r, addr, msg.get_type())
                    continue
            if v1:
                self.rx_error("mavlink1", addr, msg.get_type())
            if peer is None or peer.addr != addr:
                peer = link.peer(addr, now)
            else:
                peer.last_rx = now
            if not peer.bucket.take(now):
                self.rx_error("flood", addr, f"more than {FLOOD_RATE:g} messages/s")
                continue
            self.stats["rx_packets"] += 1
            peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
            h = self._handlers.get(msg.get_type())
            if h is None:
                continue
            if not self._targets_us(msg):
                if mid != ML.MAVLINK_MSG_ID_HEARTBEAT:
                    self.rx_error("foreign_target", addr, msg.get_type())
                continue
            try:
                h(link, peer, msg)
            except Exception:  # a handler bug must not take the vehicle down
                self.rx_error("handler_error", addr, msg.get_type())
            n += 1
        return n

    def _targets_us(self, msg) -> bool:
        """The message is for this system (target 0 or ours) and component (0 or ours); messages
        without target fields are for everyone."""
        fields = msg.fieldnames
        if "target_system" in fields and msg.target_system not in (0, self.sysid):
            return False
        if "target_component" in fields and msg.target_component not in (0, self.compid):
            return False
        return True

    # --- transmit -----------------------------------------------------------------------------
    def interval_us(self, link: GcsLink, mid: int) -> int:
        """The stream interval of ``mid`` on ``link``, us of simulated time (-1: off)."""
        iv = link.interval_us.get(mid)
        if iv is not None:
            return iv
        hz = DEFAULT_RATES_HZ.get(mid, 0.0)
        return int(1e6 / hz) if hz > 0 else -1

    def schedule_changed(self) -> None:
        """A stream interval changed: rebuild the schedule at the next tick."""
        self._next_stream_us = None

    def tick(self, now_us: int) -> None:
        """Send whatever is due at simulated time ``now_us``. While nothing is due it is a few
        comparisons (docs/SITL.md, "Performance")."""
        last = self._last_tick_us
        if last is not None and now_us + NEW_CLOCK_US < last:
            for link in self.links:  # the clock restarted (a new simulation): restart the schedule
                link.next_due.clear()
            self._next_stream_us = None
            self._next_slow_us = 0
        self._last_tick_us = now_us
        self.now_us = now_us
        self.flush()
        if self.params.busy:
            self.params.pump()
        nxt = self._next_stream_us
        if nxt is None or now_us >= nxt:  # O(1) per call while no stream is due
            if nxt is None:  # the intervals changed (or first tick): rebuild each link's schedule
                b = self.streams.builders
                self._schedules = [[(mid, b[mid], self.interval_us(link, mid)) for mid in b
                                    if self.interval_us(link, mid) > 0] for link in self.links]
            nxt = None
            for link, sched in zip(self.links, self._schedules):
                next_due = link.next_due
                for mid, builder, iv in sched:
                    due = next_due.get(mid)
                    if due is None or now_us >= due:
                        due = next_due[mid] = (now_us if due is None or now_us - due > iv else due) + iv
                        try:
                            msg = builder(link)
                        except Exception:  # noqa: BLE001 - one bad value must not stop the other streams
                            self.stats["tx_errors"] += 1
                            msg = None
                        self.send(link, msg)
                    if nxt is None or due < nxt:
                        nxt = due
            self._next_stream_us = nxt if nxt is not None else now_us + NEW_CLOCK_US
        if self.services.active:  # file transfers, within their budgets (services.py)
            self.services.pump()
        if now_us >= self._next_slow_us:
            self._next_slow_us = now_us + SLOW_TICK_US
            self._slow_timers()

    def restart_clock(self) -> None:
        """The simulated clock restarted or jumped (a new simulation, or the host's wall-clock
        ticks while the simulator was lost): every stream is due from the next tick on."""
        for link in self.links:
            link.next_due.clear()
        self._next_stream_us = None
        self._next_slow_us = 0
        self._last_tick_us = None

    def _slow_timers(self) -> None:
        """Wall-clock timers: the error summary, mission upload retries, silent peers."""
        now = time.monotonic()
        if now >= self._expire_wall:  # silent peers: once a second (wall)
            self._expire_wall = now + 1.0
            for link in self.links:
                link.expire_peers(now)
        if now - self._summary_wall >= SUMMARY_S:  # a summary while errors keep coming (wall clock)
            bad = self.stats["rx_errors"]
            if bad > self._summary_errors and self._summary_wall > 0:
                top = sorted(((v, k) for k, v in self.errors.items() if v and RX_KINDS[k][1]), reverse=True)[:3]
                self.statustext(SEV_WARNING, f"GCS link: {bad - self._summary_errors} bad packets in "
                                f"{now - self._summary_wall:.0f} s ("
                                + ", ".join(f"{k} {v}" for v, k in top) + " in total)")
            self._summary_wall = now
            self._summary_errors = bad
        self.missions.timeouts()

    def flush(self) -> None:
        """Things that go out at once: heartbeat after a state change, STATUSTEXT, reached items,
        HOME_POSITION and MISSION_CURRENT on change, parameter changes. While nothing is pending
        it is one test."""
        c = self.commander
        mis = c.mission
        home = c.home
        if not (c.changed or c.events or c.reached or self.params.pending
                or c.home_version != self._home_sent_version or mis.version != self._mission_sent[0]
                or mis.current != self._mission_sent[1]):
            return
        now_us = self.now_us
        if c.changed:
            c.changed = False
            hb = ML.MAVLINK_MSG_ID_HEARTBEAT
            for link in self.links:
                self.send(link, self.streams.heartbeat(link))
                link.next_due[hb] = now_us + self.interval_us(link, hb)
        while c.events:
            sev, text = c.events.popleft()
            self.statustext(sev, text)
        while c.reached:
            seq = c.reached.popleft()
            self.send_all(lambda link, seq=seq: link.enc.mission_item_reached_encode(seq))
        if home is not None and c.home_version != self._home_sent_version and home.lat == home.lat:
            self._home_sent_version = c.home_version
            self.send_all(self.streams.home_position)
        ms = (mis.version, mis.current)
        if ms != self._mission_sent:
            self._mission_sent = ms
            self.send_all(self.streams.mission_current)
        self.params.flush()

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (MAVLink 2 chunks with an id beyond 50 bytes)."""
        if self.on_text is not None:
            try:
                self.on_text(severity, text)
            except Exception:  # noqa: BLE001 - a host hook (the flight log) must not stop the text
                pass
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.send_all(lambda link: link.enc.statustext_encode(severity, data))
            return
        self._st_id = (self._st_id % 65535) + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        for k, ch in enumerate(chunks):
            self.send_all(lambda link, ch=ch, k=k: link.enc.statustext_encode(severity, ch, self._st_id, k))
