"""MAVLink 2 framing of a pymavlink message without pymavlink's per-message framing cost, byte for
byte what ``msg.pack(mav)`` returns on an unsigned link (the ground-station streams: docs/SITL.md,
"Performance").

pymavlink's generated ``pack`` builds the payload with the message's own ``struct`` (every field
in wire order, the extensions included) and hands it to ``MAVLink_message._pack``, which trims
the payload's trailing zero bytes (at least one kept), builds a header object, a bytearray and a
CRC object: 4.7 us warm, against 1.2 us for the same bytes here. :func:`pack` keeps the first part
(pymavlink's own payload) and does the framing itself: the message's ``_pack`` is replaced, on
that one message object, by a framer for its id. A signing link goes through pymavlink whole.
Like pymavlink's ``pack`` it uses ``mav.seq`` and does not advance it (the caller does, as
``MAVLink.send`` would). :func:`frame_v2` frames a payload packed by hand and advances the
sequence number (the HIL codec's messages, fc/links/hil/fastpath.py; LOG_DATA and FTP,
fc/links/gcs/services.py).

The message object is left without pymavlink's ``_header`` / ``_payload`` / ``_msgbuf`` / ``_crc``
of the new frame (nothing of ours reads them: a stream message is built, packed and dropped).
tests/test_gcs.py checks every streamed message against pymavlink's bytes.
"""
from __future__ import annotations

import binascii
import struct

from pymavlink.dialects.v20 import common as mavlink

_HDR_S = struct.Struct("<BBBBBB")  # len, incompat, compat, seq, sysid, compid (after the magic)
_CRC_S = struct.Struct("<H")
_MAGIC2 = b"\xfd"
_BIT_REVERSE = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_framers: dict[int, object] = {}


def _crc_binascii(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's x25) with the C CRC-CCITT of binascii: the reflected CRC of some
    bytes is the bit-reversed unreflected CRC of the bit-reversed bytes (init 0xFFFF either way)."""
    r = binascii.crc_hqx(data.translate(_BIT_REVERSE), _BIT_REVERSE[crc & 0xFF] << 8 | _BIT_REVERSE[crc >> 8])
    return _BIT_REVERSE[r & 0xFF] << 8 | _BIT_REVERSE[r >> 8]


crc16 = getattr(mavlink, "mcrf4xx", None) or _crc_binascii  # (data, init) -> MAVLink CRC


def id3(msg_id: int) -> bytes:
    """The 3-byte little-endian message id of a MAVLink 2 header."""
    return bytes((msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))


def frame_v2(enc, msg_id3: bytes, extra: bytes, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame from ``enc`` (a pymavlink MAVLink: its ids; its sequence number
    is used and advanced), as pymavlink's MAVLink_message._pack frames it: the payload's trailing
    zeros trimmed (one kept), the CRC over header[1:] + payload + crc_extra (``extra``, 1 byte)."""
    payload = payload.rstrip(b"\0") or b"\0"
    seq = enc.seq
    enc.seq = (seq + 1) & 0xFF
    body = _HDR_S.pack(len(payload), 0, 0, seq, enc.srcSystem, enc.srcComponent) + msg_id3 + payload
    return _MAGIC2 + body + _CRC_S.pack(crc16(body + extra, 0xFFFF))


def _framer(msg_id: int):
    """The ``_pack(mav, crc_extra, payload, force_mavlink1=False)`` of message ``msg_id``:
    pymavlink's MAVLink_message._pack for an unsigned MAVLink 2 frame (:func:`frame_v2`, with
    ``mav.seq`` left as it was, as pymavlink's ``pack`` leaves it)."""
    mid3 = id3(msg_id)

    def _pack(mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
        seq = mav.seq
        buf = frame_v2(mav, mid3, bytes((crc_extra,)), payload)
        mav.seq = seq
        return buf

    return _pack


def pack(msg, mav) -> bytes:
    """``msg.pack(mav)``, byte for byte (``mav.seq`` used, not advanced)."""
    if mav.signing.sign_outgoing:
        return msg.pack(mav)
    mid = msg.get_msgId()  # (not msg.id: STATUSTEXT and others have a field of that name)
    f = _framers.get(mid)
    if f is None:
        f = _framers[mid] = _framer(mid)
    msg._pack = f
    return msg.pack(mav)
