"""The small services of the link: ground-station heartbeats (data-link loss), SET_MODE (old QGC),
offboard setpoints (local, global, attitude and body-rate targets), MANUAL_CONTROL, TIMESYNC, SETUP_SIGNING, and the FTP stub (answers at once, so MAVProxy's
parameter download falls back to PARAM_REQUEST_LIST without waiting for FTP time-outs)."""
from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc import signing as SG
from fc.modes import SEV_NOTICE, SEV_WARNING, mode_of_custom

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

# MAVLink FTP (mavlink.io/en/services/ftp.html): header offsets, opcodes, NAK errors
FTP_PAYLOAD_LEN = 251
FTP_HEADER_LEN = 12
FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS = 1, 2
FTP_OP_LIST_DIRECTORY, FTP_OP_OPEN_FILE_RO, FTP_OP_OPEN_FILE_WO, FTP_OP_CALC_CRC32 = 3, 4, 11, 14
FTP_OP_READ_FILE = 5
FTP_OP_ACK, FTP_OP_NAK = 128, 129
FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 7, 10
FTP_FILE_OPS = (FTP_OP_LIST_DIRECTORY, FTP_OP_OPEN_FILE_RO, 6, 10)  # 6 CreateFile, 10 RemoveDirectory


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

    def on_ftp(self, link, peer, msg) -> None:
        """No MAVFTP server here: an ACK for session ends, NAK FileNotFound / UnknownCommand for
        everything else, at once."""
        p = bytes(msg.payload)
        if len(p) < FTP_HEADER_LEN:
            return
        seq = p[0] | (p[1] << 8)
        session, opcode = p[2], p[3]
        nxt = ((seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF)
        if opcode in (FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS):
            reply = bytes([*nxt, session, FTP_OP_ACK, 0, opcode, 0, 0, 0, 0, 0, 0])
        else:
            err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPS else FTP_ERR_UNKNOWN_COMMAND
            reply = bytes([*nxt, session, FTP_OP_NAK, 1, opcode, 0, 0, 0, 0, 0, 0, err])
        self.s.send(link, link.enc.file_transfer_protocol_encode(0, peer.sysid, peer.compid,
                                                                 reply + bytes(FTP_PAYLOAD_LEN - len(reply))),
                    peer.addr)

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
