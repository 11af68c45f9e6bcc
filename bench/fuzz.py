"""Hostile datagrams for the robustness campaign (`make robust`) and tests/test_robust_fuzz.py.

``Hostile(seed)`` makes one datagram of a named class at a time, deterministically from the seed.
Ground-station classes (``GCS_CLASSES``) go to the fc's GCS socket; HIL classes (``HIL_CLASSES``) to
its HIL socket, either from another address (the fc must drop them: it accepts HIL datagrams only
from the simulator's address) or, with ``RawSpoofer`` (root / CAP_NET_RAW), with the simulator's own
source address forged, for the classes the parser must survive *inside* the accepted stream.

Every hostile *value* class carries at least one value the fc must refuse (NaN where a number is
needed, +-Inf, an absurd number, a mode that does not exist, a foreign target): none of them may
change the flight. Random well-formed messages (``random_valid``) that could command the vehicle are
addressed to another system (7), so they test parsing and target filtering, not the pilot's rights.
"""
from __future__ import annotations

import math
import os
import random
import socket
import struct

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc.geometry import G  # noqa: E402

ML = mavlink
NAN, INF = math.nan, math.inf
FOREIGN_SYS = 7
GCS_SYS, GCS_COMP = 255, 190

GCS_CLASSES = ("garbage", "truncated", "bad_crc", "mavlink1", "wrong_length", "unknown_id", "oversize",
               "random_valid", "hostile_values", "foreign_target", "flood")
SIGNED_CLASSES = ("unsigned", "bad_signature", "replay")
HIL_CLASSES = ("hil_garbage", "hil_truncated", "hil_bad_crc", "hil_mavlink1", "hil_wrong_length",
               "hil_unknown_id", "hil_oversize", "hil_sensor_values", "hil_gps_values", "hil_flood")
# classes that may be sent with the simulator's forged source address (they must not be valid samples)
SPOOFABLE = ("hil_garbage", "hil_truncated", "hil_bad_crc", "hil_wrong_length", "hil_unknown_id",
             "hil_oversize", "hil_mavlink1", "hil_gps_values")

# messages that command the vehicle: random ones go to another system
COMMANDING = {ML.MAVLINK_MSG_ID_COMMAND_LONG, ML.MAVLINK_MSG_ID_COMMAND_INT, ML.MAVLINK_MSG_ID_SET_MODE,
              ML.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, ML.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
              ML.MAVLINK_MSG_ID_PARAM_SET, ML.MAVLINK_MSG_ID_SETUP_SIGNING, ML.MAVLINK_MSG_ID_MISSION_COUNT,
              ML.MAVLINK_MSG_ID_MISSION_ITEM, ML.MAVLINK_MSG_ID_MISSION_ITEM_INT,
              ML.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, ML.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
              ML.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, ML.MAVLINK_MSG_ID_MANUAL_CONTROL,
              ML.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE, ML.MAVLINK_MSG_ID_PARAM_EXT_SET}
BAD_FLOATS = (NAN, INF, -INF, 1e30, -1e30, 3.4e38, -3.4e38, 1e9)


class Hostile:
    def __init__(self, seed: int = 1, sysid: int = GCS_SYS, compid: int = GCS_COMP):
        self.rng = random.Random(seed)
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.sim = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)  # what a forged simulator claims
        self.ids = sorted(mavlink.mavlink_map)
        self.t_us = 10 ** 12  # far in the future: a spoofed sample never looks like the next one

    # -- helpers ---------------------------------------------------------------------------------
    def _pack(self, msg, enc=None) -> bytes:
        enc = enc or self.enc
        b = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        return bytes(b)

    def _valid_harmless(self, enc=None) -> bytes:
        e = enc or self.enc
        k = self.rng.randrange(4)
        if k == 0:
            return self._pack(e.heartbeat_encode(6, 8, 0, 0, 4), e)
        if k == 1:
            return self._pack(e.command_long_encode(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0), e)
        if k == 2:
            return self._pack(e.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1), e)
        return self._pack(e.timesync_encode(0, self.rng.randrange(1 << 40)), e)

    def _random_value(self, ftype: str):
        r = self.rng
        if ftype == "float":
            return r.choice(BAD_FLOATS) if r.random() < 0.3 else struct.unpack("<f", r.randbytes(4))[0]
        if ftype == "double":
            return struct.unpack("<d", r.randbytes(8))[0]
        if ftype == "char":
            return r.randbytes(1)
        bits = int("".join(c for c in ftype if c.isdigit()) or 8)
        if ftype.startswith("u"):
            return r.randrange(1 << bits)
        return r.randrange(-(1 << (bits - 1)), 1 << (bits - 1))

    def _random_msg(self, mid: int):
        cls = mavlink.mavlink_map[mid]
        args = []
        for _name, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths):
            if alen and ftype == "char":
                args.append(self.rng.randbytes(alen))
            elif alen:
                args.append([self._random_value(ftype) for _ in range(alen)])
            else:
                args.append(self._random_value(ftype))
        msg = cls(*args)
        if mid in COMMANDING or hasattr(msg, "target_system"):
            if mid in COMMANDING:
                msg.target_system = FOREIGN_SYS
        return msg

    # -- ground-station classes -------------------------------------------------------------------
    def garbage(self) -> bytes:
        r = self.rng
        data = bytearray(r.randbytes(r.randrange(1, 300)))
        if r.random() < 0.5:
            data[0] = r.choice((0xFD, 0xFE))
        return bytes(data)

    def truncated(self) -> bytes:
        f = self._valid_harmless()
        return f[: self.rng.randrange(1, len(f))]

    def bad_crc(self) -> bytes:
        f = bytearray(self._valid_harmless())
        i = self.rng.choice((len(f) - 1, len(f) - 2, self.rng.randrange(10, len(f) - 2)))
        f[i] ^= 1 << self.rng.randrange(8)
        return bytes(f)

    def mavlink1(self) -> bytes:
        """Valid MAVLink 1 frames: harmless ones, and commands with refused values."""
        e = mavlink.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        r = self.rng
        k = r.randrange(3)
        if k == 0:
            m = e.heartbeat_encode(6, 8, 0, 0, 4)
        elif k == 1:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, r.choice((NAN, INF, 7.0)), 0, 0, 0, 0, 0, 0)
        else:
            m = e.param_set_encode(1, 1, b"MPC_XY_VEL_MAX", r.choice((NAN, INF, 1e9)), 9)
        b = bytes(m.pack(e, force_mavlink1=True))
        return b

    def wrong_length(self) -> bytes:
        r = self.rng
        f = bytearray(self._valid_harmless())
        if r.random() < 0.5:  # the length byte lies (the CRC then fails or the frame is cut)
            f[1] = (f[1] + r.randrange(1, 255)) & 0xFF
            return bytes(f)
        # a payload longer than the message, with a CRC that matches it (claims to be what it is not)
        mid = f[7] | f[8] << 8 | f[9] << 16
        cls = mavlink.mavlink_map[mid]
        payload = bytes(f[10:-2]) + r.randbytes(r.randrange(1, 40))
        payload = payload[:255]
        hdr = bytes((0xFD, len(payload), 0, 0, f[4], f[5], f[6], f[7], f[8], f[9]))
        crc = mavlink.x25crc(hdr[1:] + payload)
        crc.accumulate(bytes((cls.crc_extra,)))
        return hdr + payload + struct.pack("<H", crc.crc)

    def unknown_id(self) -> bytes:
        r = self.rng
        while True:
            mid = r.randrange(1, 1 << 24)
            if mid not in mavlink.mavlink_map:
                break
        payload = r.randbytes(r.randrange(1, 60))
        hdr = bytes((0xFD, len(payload), 0, 0, r.randrange(256), GCS_SYS, GCS_COMP, mid & 0xFF, (mid >> 8) & 0xFF,
                     mid >> 16))
        crc = mavlink.x25crc(hdr[1:] + payload)
        return hdr + payload + struct.pack("<H", crc.crc)

    def oversize(self) -> bytes:
        r = self.rng
        if r.random() < 0.5:
            return r.randbytes(r.randrange(2049, 9000))
        return b"".join(self._valid_harmless() for _ in range(60))  # many frames: too many for one datagram

    def random_valid(self) -> bytes:
        mid = self.rng.choice(self.ids)
        try:
            return self._pack(self._random_msg(mid))
        except Exception:  # noqa: BLE001 - a value pymavlink cannot pack: try a harmless one
            return self._valid_harmless()

    def hostile_values(self) -> bytes:
        """Well-formed messages to the vehicle with at least one value it must refuse."""
        r, e = self.rng, self.enc
        bad = r.choice(BAD_FLOATS)
        inf = r.choice((INF, -INF))
        k = r.randrange(16)
        if k == 0:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, r.choice((NAN, INF, -INF, 1e30, 7.0)),
                                      r.choice((0.0, 21196.0, NAN)), 0, 0, 0, 0, 0)
        elif k == 1:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, NAN, NAN, NAN,
                                      r.choice((INF, -INF, 1e30, -1e30, 1e9, 1.0e4)))  # p7 AMSL: 10 km is beyond GF_MAX_VER_DIST (a low p7 is raised to home + MIS_TAKEOFF_ALT and accepted, as PX4)
        elif k == 2:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, NAN, inf, NAN, NAN)
        elif k == 3:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_DO_SET_MODE, 0, 129, r.choice((NAN, INF, 1e9, -3.0, 99.0)),
                                      r.choice((NAN, 0.0, 3.0)), 0, 0, 0, 0)
        elif k == 4:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_DO_REPOSITION, 0, -1, 0, 0, NAN,
                                      r.choice((1e30, -1e30, 123.0, inf)), 8.5, r.choice((NAN, 1e9, inf)))
        elif k == 5:
            m = e.command_int_encode(1, 1, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ML.MAV_CMD_DO_REPOSITION, 0, 0,
                                     -1, 0, 0, NAN, r.randrange(-2 ** 31, 2 ** 31), r.randrange(-2 ** 31, 2 ** 31),
                                     r.choice((1e9, 1e30, inf, -1e30)))
        elif k == 6:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_DO_CHANGE_SPEED, 0, 1, inf, -1, 0, 0, 0, 0)
        elif k == 7:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_MISSION_START, 0, inf, 0, 0, 0, 0, 0, 0)
        elif k == 8:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, inf, 0, 0, 0, 0, 0, 0)
        elif k == 9:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_DO_GRIPPER, 0, 1, r.choice((NAN, inf, 5.0)), 0, 0, 0, 0, 0)
        elif k == 10:
            m = e.command_long_encode(1, 1, ML.MAV_CMD_SET_MESSAGE_INTERVAL, 0, r.choice((inf, NAN)), bad, 0, 0, 0, 0, 0)
        elif k == 11:  # offboard setpoints: a used field NaN / inf / absurd
            vals = [r.uniform(-2, 2) for _ in range(6)]
            vals[r.randrange(6)] = r.choice((NAN, INF, -INF, 1e30, -1e30, 1e7))
            m = e.set_position_target_local_ned_encode(0, 1, 1, ML.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000, *vals,
                                                       0, 0, 0, r.choice((0.0, NAN)), 0)
        elif k == 12:
            name = r.choice((b"MPC_XY_VEL_MAX", b"ASMC_GAMMA", b"MIS_TAKEOFF_ALT", b"NAV_DLL_ACT", b"SMC_RP_K",
                             b"COM_DL_LOSS_T", b"GF_MAX_VER_DIST"))
            m = e.param_set_encode(1, 1, name, r.choice((NAN, INF, -INF, 1e30, -1e30, 3.4e38)), 9)
        elif k == 13:  # a mission upload start with an absurd count
            m = e.mission_count_encode(1, 1, r.choice((65535, 60000, 5000)), 0)
        elif k == 14:  # mission items outside any upload, with absurd values (ignored as PX4 does)
            m = e.mission_item_int_encode(1, 1, r.randrange(3), 3, 16, 0, 1, NAN, inf, 0, NAN,
                                          r.randrange(-2 ** 31, 2 ** 31), r.randrange(-2 ** 31, 2 ** 31), bad, 0)
        else:  # SET_MODE with a mode that does not exist
            m = e.set_mode_encode(1, 1, (r.choice((99, 200, 0)) << 16) | (r.randrange(256) << 24))
        return self._pack(m)

    def foreign_target(self) -> bytes:
        """Commands that would be obeyed, but for another system or component."""
        r, e = self.rng, self.enc
        ts, tc = r.choice(((FOREIGN_SYS, 1), (1, 99), (FOREIGN_SYS, 0)))
        k = r.randrange(3)
        if k == 0:
            m = e.command_long_encode(ts, tc, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, NAN, NAN, NAN, NAN)
        elif k == 1:
            m = e.command_long_encode(ts, tc, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        else:  # SET_MODE has no target component: another system
            m = e.set_mode_encode(FOREIGN_SYS, 1, (4 << 16) | (6 << 24))
        return self._pack(m)

    def flood(self) -> bytes:
        return self._valid_harmless()

    # -- signed links ------------------------------------------------------------------------------
    def unsigned(self) -> bytes:
        """A well-formed unsigned command that would be obeyed: a signed link must ignore it."""
        return self._pack(self.enc.command_long_encode(1, 1, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, NAN, NAN, NAN, NAN))

    def bad_signature(self) -> bytes:
        from fc.signing import now_timestamp, sign_frame

        f = self.unsigned()
        return sign_frame(f, self.rng.randbytes(32), 0, now_timestamp() + self.rng.randrange(-10 ** 6, 10 ** 9))

    def replay(self, captured: bytes | None = None) -> bytes:
        """A genuine signed frame sent again (the caller passes one it captured)."""
        return captured if captured is not None else self.bad_signature()

    # -- HIL classes (to the fc's HIL socket) --------------------------------------------------------
    def _sensor(self, enc=None) -> bytes:
        r = self.rng
        vals = [r.uniform(-1, 1) for _ in range(13)]
        vals[2] = -G  # az at rest, FRD
        for _ in range(r.randrange(1, 4)):
            vals[r.randrange(13)] = r.choice(BAD_FLOATS)
        self.t_us += r.randrange(1, 10 ** 9)
        m = mavlink.MAVLink_hil_sensor_message(self.t_us, *vals[:9], vals[9], vals[10], vals[11], vals[12],
                                               r.choice((0x1FFF, 0x7, 0x38, 0x1E00, 0)), 0)
        return self._pack(m, enc or self.sim)

    def hil_sensor_values(self) -> bytes:
        """A HIL_SENSOR claiming to be the simulator (sysid 1, compid 51), with NaN / inf / absurd
        fields and a time far ahead: the fc must never step on it (it comes from another address)."""
        return self._sensor()

    def hil_gps_values(self) -> bytes:
        """HIL_GPS with impossible values (latitude beyond 90 degrees, or no fix): rejected by the
        estimator even when it does come from the simulator's address (spoofed)."""
        r = self.rng
        m = mavlink.MAVLink_hil_gps_message(self.t_us, r.choice((3, 0, 1)), r.choice((2 ** 31 - 1, -2 ** 31, 950000000)),
                                            r.randrange(-2 ** 31, 2 ** 31), r.randrange(-2 ** 31, 2 ** 31),
                                            r.randrange(65536), r.randrange(65536), r.randrange(65536),
                                            r.randrange(-32768, 32768), r.randrange(-32768, 32768),
                                            r.randrange(-32768, 32768), r.randrange(65536), r.randrange(256))
        return self._pack(m, self.sim)

    def hil_garbage(self) -> bytes:
        return self.garbage()

    def hil_truncated(self) -> bytes:
        f = self._sensor()
        return f[: self.rng.randrange(1, len(f))]

    def hil_bad_crc(self) -> bytes:
        f = bytearray(self._sensor())
        f[-1 - self.rng.randrange(2)] ^= 0x5A
        return bytes(f)

    def hil_mavlink1(self) -> bytes:
        e = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
        return bytes(e.heartbeat_encode(12, 0, 0, 0, 4).pack(e, force_mavlink1=True))

    def hil_wrong_length(self) -> bytes:
        f = bytearray(self._sensor())
        f[1] = (f[1] + self.rng.randrange(1, 200)) & 0xFF
        return bytes(f)

    def hil_unknown_id(self) -> bytes:
        return self.unknown_id()

    def hil_oversize(self) -> bytes:
        return self.rng.randbytes(self.rng.randrange(2049, 9000))

    def hil_flood(self) -> bytes:
        return self._sensor()

    def make(self, cls: str) -> bytes:
        return getattr(self, cls)()


# --- a forged source address (raw IPv4 + UDP; root or CAP_NET_RAW) -------------------------------------
def _csum(data: bytes) -> int:
    if len(data) % 2:
        data += b"\0"
    s = sum(struct.unpack(f"!{len(data) // 2}H", data))
    s = (s >> 16) + (s & 0xFFFF)
    s += s >> 16
    return ~s & 0xFFFF


class RawSpoofer:
    """Sends UDP datagrams with a forged source address (the simulator's), so that they pass the
    fc's address check. Raises PermissionError without CAP_NET_RAW (then only foreign-address
    datagrams can be sent, which the fc drops before parsing)."""

    def __init__(self, src: tuple[str, int], dst: tuple[str, int]):
        self.src, self.dst = src, dst
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_HDRINCL, 1)
        self._id = 0

    def send(self, payload: bytes) -> None:
        payload = payload[:65000]
        src_ip, dst_ip = socket.inet_aton(self.src[0]), socket.inet_aton(self.dst[0])
        ulen = 8 + len(payload)
        pseudo = src_ip + dst_ip + struct.pack("!BBH", 0, socket.IPPROTO_UDP, ulen)
        udp = struct.pack("!HHHH", self.src[1], self.dst[1], ulen, 0)
        c = _csum(pseudo + udp + payload) or 0xFFFF
        udp = struct.pack("!HHHH", self.src[1], self.dst[1], ulen, c)
        self._id = (self._id + 1) & 0xFFFF
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + ulen, self._id, 0, 64, socket.IPPROTO_UDP, 0, src_ip, dst_ip)
        ip = ip[:10] + struct.pack("!H", _csum(ip)) + ip[12:]
        self.sock.sendto(ip + udp + payload, (self.dst[0], 0))

    def close(self) -> None:
        self.sock.close()


def raw_spoofing_available() -> bool:
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    except OSError:
        return False
    s.close()
    return True
