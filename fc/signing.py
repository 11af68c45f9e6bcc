"""MAVLink 2 message signing for one ground-station link (the MAVLink signing guide, checked here).

Per link (``fc --gcs udp:H:P --signing-key FILE``): a 32-byte secret key, a link id, the outgoing
timestamp, and the last timestamp seen per stream ``(link id, sysid, compid)``.

Why not pymavlink's own check: ``MAVLink.check_signature`` stores a packet's timestamp for its
stream *before* it compares the signature, so one forged packet with a huge timestamp (anyone can
send it, no key needed) makes every later genuine packet of that stream "old" and rejected. Here the
parser decodes without a key (pymavlink then accepts signed frames unchecked) and :meth:`verify`
checks the signature first and the timestamp only for a genuine packet. The stream table is shared
by every peer of the link, so a captured packet replayed from another address is rejected too.

Rules (``verify``):
* signed, good signature, timestamp newer than the stream's last one (a new stream: not older than
  our timestamp minus one minute): accepted; our timestamp follows the newest accepted one;
* signed with a bad signature, or replayed / too old: rejected (counted);
* unsigned (MAVLink 1 frames are always unsigned): rejected, except RADIO_STATUS / RADIO (radios
  cannot sign; the MAVLink guide suggests accepting them) and HEARTBEAT, which is accepted for
  *presence only*: the sender gets telemetry (read-only monitoring, e.g. MAVSDK, which cannot sign)
  but is not a ground station for the data-link-loss failsafe and can command nothing.

Key files hold 32 raw bytes, or 64 hex digits (surrounding whitespace allowed).
"""
from __future__ import annotations

import hashlib
import os
import struct
import time

EPOCH_2015 = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01 00:00:00 UTC
NEW_STREAM_WINDOW = 6000 * 1000  # a new stream may be at most one minute behind (10 us units)
IFLAG_SIGNED = 0x01
SIG_LEN = 13

MSG_HEARTBEAT = 0
MSG_RADIO_STATUS = 109
MSG_RADIO = 166
UNSIGNED_ALLOWED = frozenset((MSG_RADIO_STATUS, MSG_RADIO))  # accepted and (here) ignored
UNSIGNED_PRESENCE = frozenset((MSG_HEARTBEAT,))  # accepted as presence only

# verify() results
OK, PRESENCE, ALLOWED, UNSIGNED, BAD_SIGNATURE, REPLAY = "ok", "presence", "allowed", "unsigned", "bad_signature", "replay"


class SigningError(ValueError):
    """A key file that cannot be used; the message says why (one line)."""


def parse_key(data: bytes, where: str = "key") -> tuple[bytes, bool]:
    """(32-byte key, was_hex) from a key file's bytes: 32 raw bytes or 64 hex digits."""
    stripped = data.strip()
    if len(stripped) == 64:
        try:
            return bytes.fromhex(stripped.decode("ascii")), True
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return bytes(data), False
    raise SigningError(f"{where}: a signing key is 32 raw bytes or 64 hex digits "
                       f"(got {len(data)} bytes)")


def load_key(path: str) -> tuple[bytes, bool]:
    try:
        with open(path, "rb") as f:
            data = f.read(4096)
    except FileNotFoundError:
        raise SigningError(f"{path}: signing key file not found") from None
    except OSError as exc:
        raise SigningError(f"{path}: cannot read the signing key: {exc.strerror}") from None
    return parse_key(data, path)


def save_key(path: str, key: bytes, as_hex: bool) -> None:
    """Write a key atomically (same directory, rename), readable by the owner only."""
    tmp = f"{path}.tmp{os.getpid()}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (key.hex() + "\n").encode() if as_hex else key)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def now_timestamp(t: float | None = None) -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01 UTC."""
    t = time.time() if t is None else t
    return int(max(0.0, t - EPOCH_2015) * 100_000)


class LinkSigning:
    """The signing state of one ground-station link (see the module docstring)."""

    def __init__(self, key: bytes | None = None, link_id: int = 0, path: str | None = None,
                 key_hex: bool = True, accept_setup: bool = False, clock=time.time):
        if key is not None and len(key) != 32:
            raise SigningError("a signing key has 32 bytes")
        self.key = key
        self.link_id = link_id & 0xFF
        self.path = path  # where the key lives (SETUP_SIGNING writes a new key back)
        self.key_hex = key_hex
        self.accept_setup = accept_setup  # honour an unsigned SETUP_SIGNING (provisioning link)
        self.clock = clock
        self.timestamp = now_timestamp(clock())
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts = {OK: 0, PRESENCE: 0, ALLOWED: 0, UNSIGNED: 0, BAD_SIGNATURE: 0, REPLAY: 0}

    @property
    def enabled(self) -> bool:
        return self.key is not None

    # -- keys ----------------------------------------------------------------------------------
    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Install a new key (None: signing off). Streams restart; the timestamp never goes back."""
        self.key = key
        self.streams.clear()
        self.timestamp = max(self.timestamp, int(initial_timestamp), now_timestamp(self.clock()))

    # -- incoming ------------------------------------------------------------------------------
    def verify(self, msg) -> str:
        """Classify one decoded pymavlink message (its ``_msgbuf`` is the whole frame)."""
        buf = msg.get_msgbuf()
        mid = msg.get_msgId()
        signed = len(buf) > SIG_LEN + 12 and buf[0] == 0xFD and buf[2] & IFLAG_SIGNED
        if not signed:
            if mid in UNSIGNED_ALLOWED:
                r = ALLOWED
            elif mid in UNSIGNED_PRESENCE:
                r = PRESENCE
            else:
                r = UNSIGNED
            self.counts[r] += 1
            return r
        buf = bytes(buf)
        if hashlib.sha256(self.key + buf[:-6]).digest()[:6] != buf[-6:]:
            self.counts[BAD_SIGNATURE] += 1
            return BAD_SIGNATURE
        link_id = buf[-SIG_LEN]
        ts = int.from_bytes(buf[-12:-6], "little")
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if (last is not None and ts <= last) or (last is None and ts + NEW_STREAM_WINDOW < self.timestamp):
            self.counts[REPLAY] += 1
            return REPLAY
        self.streams[stream] = ts
        if ts > self.timestamp:
            self.timestamp = ts
        self.counts[OK] += 1
        return OK

    # -- outgoing ------------------------------------------------------------------------------
    def prepare(self, enc) -> None:
        """Point a pymavlink encoder at this state before packing (sign or not, timestamp)."""
        s = enc.signing
        if self.key is None:
            s.secret_key = None
            s.sign_outgoing = False
            return
        s.secret_key = self.key
        s.link_id = self.link_id
        s.sign_outgoing = True
        ts = now_timestamp(self.clock())
        if ts > self.timestamp:
            self.timestamp = ts
        if s.timestamp < self.timestamp:
            s.timestamp = self.timestamp

    def after_send(self, enc) -> None:
        """pymavlink bumped its timestamp by one per signed packet: keep ours ahead of it."""
        if enc.signing.timestamp > self.timestamp:
            self.timestamp = enc.signing.timestamp


def sign_frame(frame: bytes, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign an unsigned MAVLink 2 frame (tests, the fuzzer): set the signed flag, recompute the CRC
    (it covers the header flags), append link id, timestamp and signature."""
    from pymavlink.dialects.v20 import common as mavlink

    if frame[0] != 0xFD:
        raise ValueError("only MAVLink 2 frames can be signed")
    hdr = bytearray(frame[:10])
    hdr[2] |= IFLAG_SIGNED
    payload = frame[10:-2]
    msg_id = hdr[7] | hdr[8] << 8 | hdr[9] << 16
    crc_extra = mavlink.mavlink_map[msg_id].crc_extra if msg_id in mavlink.mavlink_map else 0
    crc = mavlink.x25crc(bytes(hdr[1:]) + payload)
    crc.accumulate(struct.pack("B", crc_extra))
    body = bytes(hdr) + payload + struct.pack("<H", crc.crc)
    sig_head = struct.pack("<B", link_id & 0xFF) + struct.pack("<Q", timestamp)[:6]
    sig = hashlib.sha256(key + body + sig_head).digest()[:6]
    return body + sig_head + sig


class SignedEndpoint:
    """A ground-station endpoint (fc.links.hil.Endpoint) with the signing state of its link; the GCS
    server reads ``.signing`` (fc --gcs udp:H:P --signing-key FILE [--signing-setup])."""

    def __init__(self, endpoint, signing: LinkSigning):
        self.endpoint = endpoint
        self.signing = signing

    def sockaddr(self) -> tuple[str, int]:
        ep = self.endpoint
        return (ep[0], int(ep[1])) if isinstance(ep, tuple) and len(ep) == 2 else ep.sockaddr()

    def __str__(self) -> str:
        s = self.signing
        how = "signed" if s.enabled else "unsigned"
        if s.accept_setup:
            how += ", accepts SETUP_SIGNING"
        return f"{self.endpoint} ({how})"
