"""The small services of the link: ground-station heartbeats (data-link loss), SET_MODE (old QGC),
offboard setpoints (local, global, attitude and body-rate targets),
MANUAL_CONTROL, TIMESYNC, SETUP_SIGNING, and the file services: MAVLink FTP
(fc/links/ftp.py: the log directory and the component metadata) and log download
(fc/links/logdl.py), one server of each per peer, created at the peer's first request.

Budgets (docs/GCS-SERVICES.md, "Wiring"): a request is answered with at most FTP_BUDGET /
LOG_BUDGET packets at once; the rest of a burst or a log stream goes out from :meth:`Services.pump`,
which the server calls every tick while a transfer runs, with the same packet budget per peer
and at most TICK_BUDGET_S of wall time per tick and SHARE of the wall clock overall. A download
therefore never runs inside the control step (ticks come after the step's reply) and never takes
more than a tenth of the process's time, at any --speed; its rate is then set by the wall clock
(about 0.6 MB/s of LOG_DATA against the real fc on this machine), as the ground station's is.
"""
from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ML

from fc import signing as SG
from fc.links.ftp import FtpServer, VirtualFS
from fc.links.logdl import LogServer
from fc.links.mavframe import frame_v2
from fc.modes import SEV_NOTICE, SEV_WARNING, mode_of_custom

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

FTP_BUDGET = 8  # FILE_TRANSFER_PROTOCOL packets per peer per call (about 4 us each + sendto)
LOG_BUDGET = 16  # LOG_ENTRY / LOG_DATA per peer per call (likewise)
TICK_BUDGET_S = 0.0005  # wall time the transfers may take in one tick
SHARE = 0.1  # ... and over time: at most this share of the wall clock
LOG_MESSAGES = ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE")

# The bulk of a transfer, LOG_DATA and FILE_TRANSFER_PROTOCOL, is framed here (MAVLink 2, unsigned,
# byte for byte what pymavlink's pack gives: tests/test_gcs_services.py) in about 2.3 us instead of
# pymavlink's 21 us (fc.links.mavframe.frame_v2); a signed link takes pymavlink's path (the signature)
_LOG_DATA = struct.Struct("<IHB90s")  # wire order: ofs, id, count, data
_FTP = struct.Struct("<BBB251s")  # target_network, target_system, target_component, payload
_LOG_DATA_ID = bytes((ML.MAVLINK_MSG_ID_LOG_DATA & 0xFF, ML.MAVLINK_MSG_ID_LOG_DATA >> 8, 0))
_FTP_ID = bytes((ML.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL & 0xFF, ML.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL >> 8, 0))
_LOG_DATA_EXTRA = bytes((ML.MAVLink_log_data_message.crc_extra,))
_FTP_EXTRA = bytes((ML.MAVLink_file_transfer_protocol_message.crc_extra,))


@dataclass
class GcsHost:
    """What the host gives the link besides the commander and the core (all optional).

    ``vfs``: the MAVLink FTP root (the daemon maps /log and /etc/extras); ``metadata``: the
    component metadata (fc.param_metadata.ComponentMetadata: COMPONENT_METADATA 397);
    ``log_dir`` / ``active_log``: the ULog directory served by LOG_* and the file being written;
    ``param_saver``: fc.paramfile.ParamSaver (MAV_CMD_PREFLIGHT_STORAGE); ``battery``: the
    BatteryStatus (BATTERY_STATUS, SYS_STATUS); ``on_reboot``: the restart of the flight software
    (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN p1 1), called after the command's ACK."""

    vfs: VirtualFS | None = None
    metadata: Any = None
    log_dir: Any = None
    active_log: Callable[[], Any] | None = None
    param_saver: Any = None
    battery: Any = None
    on_reboot: Callable[[], None] | None = None


SET_ATTITUDE_TARGET_BASE_LEN = 39  # bytes before the MAVLink 2 extension thrust_body (float[3])


def _thrust_body(msg) -> tuple[float, float, float]:
    """SET_ATTITUDE_TARGET.thrust_body, a MAVLink 2 extension that pymavlink 2.4.50's common dialect
    does not declare: read from the raw payload (MAVLink 2 trims trailing zero bytes: padded back).
    Zeros when absent (a MAVLink 1 frame, or an older sender)."""
    buf = bytes(msg.get_msgbuf() or b"")
    if len(buf) < 12 or buf[0] != 0xFD:  # MAVLink 1 has no extensions
        return (0.0, 0.0, 0.0)
    p = buf[10:10 + buf[1]]  # MAVLink 2: 10 header bytes, then the (trimmed) payload of length buf[1]
    base = SET_ATTITUDE_TARGET_BASE_LEN
    if len(p) <= base:
        return (0.0, 0.0, 0.0)
    ext = (p[base:base + 12] + bytes(12))[:12]
    return struct.unpack("<3f", ext)


class Services:
    def __init__(self, server: GcsServer):
        self.s = server
        self.vfs = server.host.vfs if server.host.vfs is not None else VirtualFS()
        self.active: dict[int, tuple] = {}  # id(peer) -> (link, peer) with a transfer running
        self.clock: Callable[[], float] = time.perf_counter  # wall clock, s (a test's may be its own)
        self._credit = TICK_BUDGET_S  # wall seconds the transfers may still take (SHARE refills it)
        self._last = self.clock()
        self.pump_s = 0.0  # wall time spent sending transfers from pump() (stats)

    def on_heartbeat(self, link, peer, msg) -> None:
        if msg.type != ML.MAV_TYPE_GCS and msg.autopilot != ML.MAV_AUTOPILOT_INVALID:
            return  # another vehicle or component, not a ground station
        self.s.commander.gcs_heartbeat(self.s.now_us)

    def on_set_mode(self, link, peer, msg) -> None:
        # SET_MODE (11), as old QGC sends it: custom_mode in PX4 layout
        main, sub = mode_of_custom(msg.custom_mode)
        self.s.commander.set_mode(main, sub, self.s.now_us)
        self.s.flush()

    # -- setpoints and sticks (the commander validates, resolves and refuses with a STATUSTEXT) ---
    def on_set_position_target(self, link, peer, msg) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (84): position, velocity, acceleration, yaw, yaw rate."""
        self.s.commander.offboard_setpoint(self.s.now_us, msg.coordinate_frame, msg.type_mask, msg.x, msg.y, msg.z,
                                           msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate, msg.afx, msg.afy, msg.afz)

    def on_set_position_target_global(self, link, peer, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (86): lat / lon degE7, alt m (frame AMSL or relative)."""
        self.s.commander.offboard_global(self.s.now_us, msg.coordinate_frame, msg.type_mask, msg.lat_int,
                                         msg.lon_int, msg.alt, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz,
                                         msg.yaw, msg.yaw_rate)

    def on_set_attitude_target(self, link, peer, msg) -> None:
        """SET_ATTITUDE_TARGET (82): quaternion or body rates, normalised thrust (or thrust_body)."""
        self.s.commander.attitude_target(self.s.now_us, msg.type_mask, tuple(msg.q), msg.body_roll_rate,
                                         msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust, _thrust_body(msg))

    def on_manual_control(self, link, peer, msg) -> None:
        """MANUAL_CONTROL (69): x, y, z, r sticks (its target field is ``target``, 0 for everyone)."""
        if msg.target not in (0, self.s.sysid):
            return
        self.s.commander.manual_control(self.s.now_us, int(msg.x), int(msg.y), int(msg.z), int(msg.r),
                                        int(msg.buttons), (peer.sysid, peer.compid))

    def handlers(self) -> dict:
        """The setpoint and stick messages this module handles (message type -> handler)."""
        return {
            "SET_POSITION_TARGET_LOCAL_NED": self.on_set_position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_set_position_target_global,
            "SET_ATTITUDE_TARGET": self.on_set_attitude_target,
            "MANUAL_CONTROL": self.on_manual_control,
        }

    def on_timesync(self, link, peer, msg) -> None:
        if msg.tc1 == 0:
            self.s.send(link, link.enc.timesync_encode(self.s.now_us * 1000, msg.ts1), peer.addr)

    def on_request_data_stream(self, link, peer, msg) -> None:
        pass  # MAVProxy asks for streams: ignored, they are on by default

    # -- file services: MAVLink FTP and log download, one server per peer --------------------------
    def on_ftp(self, link, peer, msg) -> None:
        """FILE_TRANSFER_PROTOCOL -> the peer's FtpServer; replies to the peer, addressed to it
        (MAVSDK, QGC and MAVProxy drop replies with other target ids)."""
        ftp = peer.ftp
        if ftp is None:
            ftp = peer.ftp = FtpServer(self.vfs)
        self._send_ftp(link, peer, ftp.handle(bytes(msg.payload), FTP_BUDGET))
        if ftp.busy:
            self.active[id(peer)] = (link, peer)

    def on_log(self, link, peer, msg) -> None:
        """LOG_REQUEST_LIST / _DATA / _END / LOG_ERASE -> the peer's LogServer."""
        logs = peer.logs
        if logs is None:
            h = self.s.host
            logs = peer.logs = LogServer(h.log_dir, active_file=h.active_log or (lambda: None),
                                         erase_allowed=lambda: not self.s.commander.armed)
        self._send_logs(link, peer, logs.handle(msg, LOG_BUDGET))
        if logs.busy:
            self.active[id(peer)] = (link, peer)

    def _send_ftp(self, link, peer, payloads) -> None:
        s, enc, addr = self.s, link.enc, peer.addr
        if link.signing is not None:
            for pl in payloads:
                s.send(link, enc.file_transfer_protocol_encode(0, peer.sysid, peer.compid, pl), addr)
            return
        for pl in payloads:
            s.send_frame(link, frame_v2(enc, _FTP_ID, _FTP_EXTRA, _FTP.pack(0, peer.sysid, peer.compid, pl)), addr)

    def _send_logs(self, link, peer, msgs) -> None:
        s, enc, addr = self.s, link.enc, peer.addr
        for m in msgs:
            if link.signing is None and type(m) is ML.MAVLink_log_data_message:
                s.send_frame(link, frame_v2(enc, _LOG_DATA_ID, _LOG_DATA_EXTRA,
                                            _LOG_DATA.pack(m.ofs, m.id, m.count, bytes(m.data))), addr)
            else:
                s.send(link, m, addr)

    @property
    def busy(self) -> bool:
        return bool(self.active)

    def pump(self) -> None:
        """Continue the running transfers (bursts, log streams, listings), within the budgets."""
        pc = self.clock
        t0 = pc()
        credit = min(self._credit + (t0 - self._last) * SHARE, TICK_BUDGET_S)
        self._last = t0
        if credit <= 0.0:
            self._credit = credit
            return
        end = t0 + credit
        for key, (link, peer) in list(self.active.items()):
            ftp, logs = peer.ftp, peer.logs
            if ftp is not None and ftp.busy:
                self._send_ftp(link, peer, ftp.pump(FTP_BUDGET))
            if logs is not None and logs.busy:
                self._send_logs(link, peer, logs.pump(LOG_BUDGET))
            if not ((ftp is not None and ftp.busy) or (logs is not None and logs.busy)) \
                    or link.peers.get(peer.addr) is not peer:  # done, or the peer was dropped
                del self.active[key]
            if pc() > end:
                break
        took = pc() - t0
        self._credit = credit - took
        self.pump_s += took

    def reset(self) -> None:
        """Close every peer's FTP sessions and log transfers (a restart of the flight software)."""
        for link in self.s.links:
            for peer in link.peers.values():
                peer.close_services()
        self.active.clear()

    def on_setup_signing(self, link, peer, msg) -> None:
        """SETUP_SIGNING (256): honoured only on a link that is signed (this message passed its
        signature check to get here) or started with --signing-setup; a key of all zeros with
        timestamp 0 turns signing off (MAVLink). The new key is written back to the link's key file."""
        say = self.s.statustext
        sg = link.signing
        if sg is None or not (sg.enabled or sg.accept_setup):
            say(SEV_WARNING, "SETUP_SIGNING refused: this link is not signed and was not started with --signing-setup")
            return
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if len(key) != 32:
            say(SEV_WARNING, "SETUP_SIGNING refused: the key is not 32 bytes")
            return
        if not any(key) and msg.initial_timestamp != 0:
            say(SEV_WARNING, "SETUP_SIGNING refused: an all-zero key (with timestamp 0 it turns signing off)")
            return
        if not any(key):
            sg.set_key(None)
            say(SEV_WARNING, f"Signing disabled on ground-station link {link.index}")
            return
        sg.set_key(key, msg.initial_timestamp)
        saved = ""
        if sg.path:
            try:
                SG.save_key(sg.path, key, sg.key_hex)
                saved = f", saved to {sg.path}"
            except OSError as exc:
                saved = f" (not saved: {exc.strerror})"
        say(SEV_NOTICE, f"Signing key set on ground-station link {link.index}{saved}")
