"""The HIL fast path: a byte-identical MAVLink 2 codec for the messages of every lockstep step.

The two messages of every lockstep step (HIL_SENSOR sim -> fc, HIL_ACTUATOR_CONTROLS fc -> sim),
the ground truth (HIL_STATE_QUATERNION, 50 Hz, which the fc only counts) and HIL_GPS (10 Hz) are
encoded and decoded with ``struct`` on pymavlink's own payload layout (its ``unpacker``,
``crc_extra``) and pymavlink's own CRC function (fastcrc's mcrf4xx when pymavlink has it, else the
same CRC-16/MCRF4XX through binascii). tests/test_hil_codec.py proves it equal to pymavlink: the
same bytes (sequence numbers included) when encoding, the same field values when decoding, and
anything that is not exactly one valid, unsigned MAVLink 2 frame of those ids goes to pymavlink.

:class:`Codec` wraps pymavlink's ``MAVLink`` object (sequence numbers, signing, the robust parser)
with these fast encoders and decoders; the decoded tuples are in :mod:`fc.links.hil.fastmsg`.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

from fc.geometry import DEFAULT_ORIGIN
from fc.links.mavframe import _crc_binascii, crc16  # noqa: F401 (_crc_binascii: hil's tests)
from fc.links.mavframe import frame_v2 as _frame
from fc.links.mavframe import id3 as _id3
from fc.messages import ActuatorCommand, GpsSample, SensorSample

from .constants import (
    CH_GRIPPER,
    FIELDS_ALL,
    FLAG_LOCKSTEP,
    MODE_ARMED,
    MODE_CUSTOM,
    MSG_HIL_ACTUATOR_CONTROLS,
    MSG_HIL_GPS,
    MSG_HIL_SENSOR,
    MSG_HIL_STATE_QUATERNION,
)
from .convert import (
    _FMAX,
    _ZERO16,
    _whole_groups_get,
    cmd_to_msg,
    gps_fields,
    gps_to_msg,
    sensor_to_msg,
    truth_fields,
    truth_to_msg,
    whole_groups,
)
from .fastmsg import FastActuatorControls, FastGps, FastSensor, FastTruth

_SENSOR_CLS = mavlink.MAVLink_hil_sensor_message
_ACT_CLS = mavlink.MAVLink_hil_actuator_controls_message
_SENSOR_S = _SENSOR_CLS.unpacker  # "<QfffffffffffffIB", 65 bytes
_ACT_S = _ACT_CLS.unpacker  # "<QQ16fB", 81 bytes
_STATE_CLS = mavlink.MAVLink_hil_state_quaternion_message
_GPS_CLS = mavlink.MAVLink_hil_gps_message
_GPS_S = _GPS_CLS.unpacker  # "<QiiiHHHhhhHBBBH", 39 bytes (wire order; fieldnames order differs)
_STATE_S = _STATE_CLS.unpacker  # "<Q4ffffiiihhhHHhhh", 64 bytes
_CRC_S = struct.Struct("<H")
_MARKER_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD, the first byte of a MAVLink 2 frame
_HDR_LEN = mavlink.HEADER_LEN_V2  # 10: magic, len, incompat, compat, seq, sysid, compid, msgid[3]
_OVERHEAD = _HDR_LEN + _CRC_S.size  # 12: an unsigned frame is this much longer than its payload


# A frame qualifies for the fast path when it is exactly one unsigned MAVLink 2 frame (magic 0xFD,
# incompat and compat flags 0) of that id, no longer than the message's full payload, with a valid
# CRC; the payload is then zero-padded back to its full size (MAVLink 2 trims trailing zeros), as
# pymavlink's decode does.
_SENSOR_EXTRA = bytes((_SENSOR_CLS.crc_extra,))
_ACT_EXTRA = bytes((_ACT_CLS.crc_extra,))
_STATE_EXTRA = bytes((_STATE_CLS.crc_extra,))
_GPS_EXTRA = bytes((_GPS_CLS.crc_extra,))
_ZEROS = bytes(128)
_tuple_new = tuple.__new__


def _payload_decoder(msg_id: int, layout: struct.Struct, extra: bytes):
    """``payload(data) -> tuple | None``: the payload's values in wire order (``layout.unpack``,
    zero-padded as pymavlink pads it) when ``data`` is exactly one valid frame of ``msg_id`` (the
    acceptance above), else None. The lockstep loops' decoder: no message object at all."""
    if not 0 <= msg_id < 256:  # the id's upper two bytes (data[8], data[9]) must be 0
        raise ValueError(f"message id {msg_id}: the fast path takes ids below 256")
    over = _OVERHEAD
    hdr = _HDR_LEN
    marker = _MARKER_V2
    full = layout.size + over  # frame length with the full payload
    unpack = layout.unpack

    def payload(data: bytes):
        n = len(data)
        # header: [0] magic, [1] payload length, [2] incompat / [3] compat flags (0: unsigned),
        # [4] seq, [5] sysid, [6] compid, [7..9] message id (little endian)
        if n < over or n > full or data[0] != marker or data[1] + over != n or data[2] or data[3] \
                or data[7] != msg_id or data[8] or data[9]:
            return None
        end = n - 2
        if crc16(data[1:end] + extra, 0xFFFF) != data[end] | data[end + 1] << 8:
            return None
        return unpack(data[hdr:end] if n == full else data[hdr:end] + _ZEROS[:full - n])

    payload.__doc__ = (f"``data`` exactly one valid message {msg_id} frame -> its payload's values in wire "
                       "order (as pymavlink decodes them), else None.")
    return payload


def _fast_decoder(cls, msg_id: int, layout: struct.Struct, extra: bytes, fields=None):
    """``decode(data) -> cls | None`` for one message id. ``fields`` maps the unpacked wire-order
    values to ``cls``'s field order (None: the same order)."""
    payload = _payload_decoder(msg_id, layout, extra)

    def decode(data: bytes):
        t = payload(data)
        if t is None:
            return None
        return _tuple_new(cls, (t if fields is None else fields(t)) + (data[4], data[5], data[6]))

    decode.__doc__ = (f"``data`` exactly one valid {cls.__name__} frame -> its fields (as pymavlink decodes "
                      "them), else None.")
    return decode


# The per-step messages' payloads without a message object (the lockstep loops, fc/daemon.py and
# sim_bridge/bridge.py): HIL_SENSOR's values are FastSensor's first 16 fields (time_usec .. id),
# HIL_ACTUATOR_CONTROLS's are in wire order (time_usec, flags, controls[16], mode).
sensor_payload = _payload_decoder(MSG_HIL_SENSOR, _SENSOR_S, _SENSOR_EXTRA)
actuator_payload = _payload_decoder(MSG_HIL_ACTUATOR_CONTROLS, _ACT_S, _ACT_EXTRA)
_CH_GRIPPER_W = 2 + CH_GRIPPER  # the gripper channel's index in actuator_payload's values


def payload_to_cmd(f: tuple, out: ActuatorCommand) -> ActuatorCommand:
    """``msg_to_cmd(fast_decode_actuator(data), out)`` from ``actuator_payload(data)``: the same
    values (the armed bit of ``mode``, motors clamped to 0..1, NaN -> 0, the gripper to -1..1)."""
    out.time_us = f[0]
    u = out.u
    if f[18] & MODE_ARMED:
        out.armed = True
        a, b, d, e, g = f[2], f[3], f[4], f[5], f[_CH_GRIPPER_W]
        u[0] = a if 0.0 < a < 1.0 else (1.0 if 1.0 <= a <= _FMAX else 0.0)
        u[1] = b if 0.0 < b < 1.0 else (1.0 if 1.0 <= b <= _FMAX else 0.0)
        u[2] = d if 0.0 < d < 1.0 else (1.0 if 1.0 <= d <= _FMAX else 0.0)
        u[3] = e if 0.0 < e < 1.0 else (1.0 if 1.0 <= e <= _FMAX else 0.0)
        out.gripper = g if -1.0 < g < 1.0 else (1.0 if 1.0 <= g <= _FMAX else (-1.0 if -_FMAX <= g <= -1.0 else 0.0))
    else:
        out.armed = False
        u[0] = u[1] = u[2] = u[3] = 0.0
        out.gripper = 0.0
    return out


fast_decode_sensor = _fast_decoder(FastSensor, MSG_HIL_SENSOR, _SENSOR_S, _SENSOR_EXTRA)
fast_decode_actuator = _fast_decoder(FastActuatorControls, MSG_HIL_ACTUATOR_CONTROLS, _ACT_S, _ACT_EXTRA,
                                     lambda t: (t[0], t[2:18], t[18], t[1]))
fast_decode_truth = _fast_decoder(FastTruth, MSG_HIL_STATE_QUATERNION, _STATE_S, _STATE_EXTRA,
                                  lambda t: (t[0], t[1:5]) + t[5:])
# HIL_GPS wire order: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type, sats, id, yaw
fast_decode_gps = _fast_decoder(FastGps, MSG_HIL_GPS, _GPS_S, _GPS_EXTRA,
                                lambda w: (w[0], w[11]) + w[1:11] + w[12:])

_FAST_DECODERS = {MSG_HIL_SENSOR: fast_decode_sensor, MSG_HIL_ACTUATOR_CONTROLS: fast_decode_actuator,
                  MSG_HIL_STATE_QUATERNION: fast_decode_truth, MSG_HIL_GPS: fast_decode_gps}


_SENSOR_ID3, _ACT_ID3, _STATE_ID3, _GPS_ID3 = (_id3(i) for i in (MSG_HIL_SENSOR, MSG_HIL_ACTUATOR_CONTROLS,
                                                                 MSG_HIL_STATE_QUATERNION, MSG_HIL_GPS))


class Codec:
    """pymavlink's MAVLink object as a pure encoder / decoder (no file): ``pack`` keeps the
    sequence number, ``feed`` returns the messages in some bytes (bad data counted, not raised).

    ``fast``: message ids (HIL_SENSOR and / or HIL_ACTUATOR_CONTROLS) that ``feed`` decodes with
    the fast path when the bytes are exactly one valid frame of that id (a :class:`FastSensor` /
    :class:`FastActuatorControls` then, with pymavlink's field values). ``encode_sensor`` and
    ``encode_controls`` are ``pack(sensor_to_msg(s))`` / ``pack(cmd_to_msg(cmd, lockstep))``
    without building the message object: the same bytes, the same sequence numbers."""

    def __init__(self, sysid: int, compid: int, fast: tuple = ()):
        self.sysid = sysid
        self.compid = compid
        self.mav = self._new()
        self.bad = 0
        self.fast_rx = 0  # messages decoded by the fast path
        decs = [_FAST_DECODERS[i] for i in fast]
        self._fast = decs[0] if len(decs) == 1 else (self._fast_any(decs) if decs else None)

    @staticmethod
    def _fast_any(decs):
        def dec(data):
            for d in decs:
                m = d(data)
                if m is not None:
                    return m
            return None
        return dec

    def _new(self) -> mavlink.MAVLink:
        m = mavlink.MAVLink(None, self.sysid, self.compid)
        m.robust_parsing = True
        return m

    def pack(self, msg) -> bytes:
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return buf

    # -- fast encoders (byte-identical to pack(); pymavlink does it when signing) ----------------
    # The payload framed by _frame (fc.links.mavframe.frame_v2: trailing zero bytes trimmed, one kept).
    def encode_sensor(self, s: SensorSample) -> bytes:
        """``pack(sensor_to_msg(s))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(sensor_to_msg(s))
        fu = s.fields_updated
        if fu:
            fu = _whole_groups_get(fu) or whole_groups(fu)
        else:
            fu = FIELDS_ALL
        payload = _SENSOR_S.pack(int(s.time_us), s.ax, s.ay, s.az, s.gx, s.gy, s.gz, s.mx, s.my, s.mz,
                                 s.abs_pressure_hpa, 0.0, s.pressure_alt_m, s.temperature_c, fu, 0)
        return _frame(mav, _SENSOR_ID3, _SENSOR_EXTRA, payload)  # (trims: the id byte is 0)

    def encode_controls(self, cmd: ActuatorCommand, lockstep: bool = True) -> bytes:
        """``pack(cmd_to_msg(cmd, lockstep))``, byte for byte (the last byte, ``mode``, is never 0:
        nothing to trim)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(cmd_to_msg(cmd, lockstep))
        if cmd.armed:
            u = cmd.u
            a, b, c, d, g = u[0], u[1], u[2], u[3], cmd.gripper
            payload = _ACT_S.pack(
                int(cmd.time_us), FLAG_LOCKSTEP if lockstep else 0,
                a if 0.0 < a < 1.0 else (1.0 if 1.0 <= a <= _FMAX else 0.0),
                b if 0.0 < b < 1.0 else (1.0 if 1.0 <= b <= _FMAX else 0.0),
                c if 0.0 < c < 1.0 else (1.0 if 1.0 <= c <= _FMAX else 0.0),
                d if 0.0 < d < 1.0 else (1.0 if 1.0 <= d <= _FMAX else 0.0),
                0.0, 0.0, 0.0, 0.0,
                g if -1.0 < g < 1.0 else (1.0 if 1.0 <= g <= _FMAX else (-1.0 if -_FMAX <= g <= -1.0 else 0.0)),
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, MODE_CUSTOM | MODE_ARMED)
        else:
            payload = _ACT_S.pack(int(cmd.time_us), FLAG_LOCKSTEP if lockstep else 0, *_ZERO16, MODE_CUSTOM)
        return _frame(mav, _ACT_ID3, _ACT_EXTRA, payload)

    def encode_truth(self, time_us: int, truth, origin=DEFAULT_ORIGIN,
                     accel_frd: tuple[float, float, float] | None = None) -> bytes:
        """``pack(truth_to_msg(time_us, truth, origin, accel_frd))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(truth_to_msg(time_us, truth, origin, accel_frd))
        return _frame(mav, _STATE_ID3, _STATE_EXTRA, _STATE_S.pack(*truth_fields(time_us, truth, origin, accel_frd)))

    def encode_gps(self, g: GpsSample) -> bytes:
        """``pack(gps_to_msg(g))``, byte for byte."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return self.pack(gps_to_msg(g))
        f = gps_fields(g)
        payload = _GPS_S.pack(f[0], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], f[10], f[11], f[1],
                              f[12], f[13], f[14])
        return _frame(mav, _GPS_ID3, _GPS_EXTRA, payload)

    def feed(self, data: bytes, datagram: bool = False) -> list:
        """Parse bytes; ``datagram`` drops a trailing partial packet (one UDP datagram each)."""
        fast = self._fast
        if fast is not None:
            mav = self.mav
            if len(mav.buf) == mav.buf_index:  # nothing pending in pymavlink's parser
                m = fast(data)
                if m is not None:
                    self.fast_rx += 1
                    return [m]
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:  # pragma: no cover - robust_parsing should not raise; never die on input
            self.bad += 1
            self._reset()
            return []
        if datagram and self.mav.buf_len() > 0:
            self.bad += 1
            self._reset()  # reset the parser state; keep the sequence number
        if not msgs:
            return []
        out = []
        for m in msgs:
            if m.get_msgId() < 0:  # MAVLink_bad_data
                self.bad += 1
            else:
                out.append(m)
        return out

    def _reset(self) -> None:
        seq = self.mav.seq
        self.mav = self._new()
        self.mav.seq = seq
