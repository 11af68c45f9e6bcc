"""MAVLink FTP server (https://mavlink.io/en/services/ftp.html), read-only, over a virtual file system.

The subset QGroundControl, MAVSDK (``ftp``, ``component_metadata``) and pymavlink's ``mavftp``
(MAVProxy) use: ListDirectory, OpenFileRO, ReadFile, BurstReadFile, TerminateSession,
ResetSessions, CalcFileCRC32 and None. Everything that writes (CreateFile, WriteFile, RemoveFile,
CreateDirectory, RemoveDirectory, OpenFileWO, TruncateFile, Rename) is answered with a NAK
(FileProtected for those with a path, as on a read-only file system); an opcode the server does not
know (ListDirectoryWithTime, future ones) with UnknownCommand, so clients fall back at once.

Wire format (little endian, the 251-byte ``payload`` of FILE_TRANSFER_PROTOCOL, id 110)::

    0 seq_number u16 | 2 session u8 | 3 opcode u8 | 4 size u8 | 5 req_opcode u8
    6 burst_complete u8 | 7 padding u8 | 8 offset u32 | 12 data[239]

Behaviour follows PX4's ``mavlink_ftp.cpp`` where the spec is silent, with these decisions
(docs/GCS-SERVICES.md):

- A reply's seq_number is the request's + 1; a burst's packets count on from there.
- Retransmissions: a request identical to the previous one (header and data) gets the previous
  reply again, byte for byte, without doing the work twice (a retried TerminateSession must not NAK,
  a retried read is not read again). PX4 keeps only replies of <= 4 data bytes; we keep every reply
  (it is one bytes object). A repeated BurstReadFile restarts the burst at its offset (its replies
  are a stream, not one reply; pymavlink resends its burst request with the same seq and a new
  offset to resume a stalled burst), and ResetSessions is always executed (idempotent; a restarted
  client sends it first with seq 0 again).
- Sessions: the session number is the one the client puts in its OpenFileRO (ArduPilot's rule;
  MAVProxy picks a random number per transfer and routes replies by it, MAVSDK always uses 0,
  pymavlink adopts whatever the ACK says -- PX4's "always 0" breaks MAVProxy). An OpenFileRO for a
  session that is open replaces that session's file (a retried or restarted open: MAVSDK resends a
  lost open with a new seq and would otherwise lock itself out). At most ``max_sessions`` are open
  (default 4: PX4 and ArduPilot have 1; MAVProxy runs up to 5 transfers at once and waits on
  NoSessionsAvailable, so a few avoid its waits; each is one descriptor); one more gets NAK
  NoSessionsAvailable. A session idle for ``session_timeout_s`` (10 s, as PX4) is closed. The size
  of a file is taken when it is opened (a ULog being written is read up to that size, as PX4).
- ListDirectory: entries ``F<name>\\t<size>\\0`` and ``D<name>\\0`` sorted by name, ``offset`` = the
  number of entries to skip; no entries at or past the offset -> NAK EOF (also for an empty
  directory at offset 0, where PX4 sends an empty ACK: pymavlink's client would re-ask forever).
- Burst: packets of the request's ``size`` bytes (1..239; 0 or more = 239, as ArduPilot honours it,
  PX4 always sends 239: both clients accept either), ``burst_complete`` set after
  ``burst_chunk_bytes`` (35 000, PX4) so the client re-arms the next burst (flow control), and a
  NAK EOF after the last data packet, as PX4.
- Paths: the leading ``/`` is optional (MAVSDK sends ``etc/...`` from ``mftp://etc/...``, MAVProxy
  ``/...``); ``..`` never leaves a mapped directory (also not through symlinks); anything not mapped
  is FileNotFound at once -- so MAVProxy's ``@PARAM/param.pck`` (ArduPilot's packed parameters)
  fails immediately and MAVProxy falls back to PARAM_REQUEST_LIST.
- CRC32 (CalcFileCRC32, component metadata): PX4's ``crc32part`` -- reflected 0xEDB88320, initial
  value 0, no final xor (:func:`crc32_px4`).

Cost: :meth:`FtpServer.handle` and :meth:`FtpServer.pump` do no work beyond what they return:
``max_replies`` caps the packets of a call; a burst continues at the next ``pump``; a CRC32 of a big
file is computed ``crc_bytes_per_call`` (1 MiB, about 1 ms) at a time and answered when done. Reads
are ``os.pread`` of at most 239 bytes from a descriptor opened at OpenFileRO (a local file system;
call them from the GCS link's poll / tick, never from the control step itself). Measured: about
44 us per burst packet including pymavlink's encoding (docs/GCS-SERVICES.md).
"""
from __future__ import annotations

import errno as _errno
import os
import stat as _stat
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

__all__ = [
    "FtpServer", "VirtualFS", "crc32_px4", "encode_payload", "decode_header", "FtpHeader",
    "OP", "ERR", "PAYLOAD_LEN", "HEADER_LEN", "MAX_DATA",
]

PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload
HEADER_LEN = 12
MAX_DATA = PAYLOAD_LEN - HEADER_LEN  # 239
_HDR = struct.Struct("<HBBBBBBI")


class OP:
    """MAV_FTP_OPCODE (common.xml)."""
    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    LIST_DIRECTORY_WITH_TIME = 16  # newer; we answer UnknownCommand (MAVSDK falls back)
    ACK = 128
    NAK = 129


class ERR:
    """MAV_FTP_ERR (common.xml): data[0] of a NAK."""
    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2  # data[1] = errno
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


# executed again even when identical to the previous request: a burst restarts (its replies are a
# stream); ResetSessions is idempotent, and a client that restarts sends it first with seq 0 again
_ALWAYS_EXECUTE = frozenset((OP.BURST_READ_FILE, OP.RESET_SESSIONS))
_WRITE_OPS_WITH_PATH = frozenset((OP.CREATE_FILE, OP.REMOVE_FILE, OP.CREATE_DIRECTORY, OP.REMOVE_DIRECTORY,
                                  OP.OPEN_FILE_WO, OP.TRUNCATE_FILE, OP.RENAME))


def crc32_px4(data: bytes, crc: int = 0) -> int:
    """PX4's / MAVLink's CRC32 (``crc32part``): reflected polynomial 0xEDB88320, initial value 0,
    no final inversion. Chain calls by passing the previous result. zlib's crc32 inverts at both
    ends, so invert around it."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass(slots=True)
class FtpHeader:
    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes  # data[:size]


def decode_header(payload: bytes) -> FtpHeader | None:
    """Parse an FTP payload (None if shorter than the 12-byte header). ``data`` holds the first
    ``min(size, available)`` data bytes."""
    if len(payload) < HEADER_LEN:
        return None
    seq, session, opcode, size, req, burst, _pad, offset = _HDR.unpack_from(payload, 0)
    return FtpHeader(seq, session, opcode, size, req, burst, offset, bytes(payload[HEADER_LEN:HEADER_LEN + size]))


def encode_payload(seq: int, session: int, opcode: int, req_opcode: int, offset: int, data: bytes = b"",
                   burst_complete: int = 0) -> bytes:
    """A whole 251-byte payload (zero padded; MAVLink 2 trims the zeros on the wire)."""
    n = len(data)
    if n > MAX_DATA:
        raise ValueError(f"FTP data of {n} bytes (max {MAX_DATA})")
    out = bytearray(PAYLOAD_LEN)
    _HDR.pack_into(out, 0, seq & 0xFFFF, session & 0xFF, opcode, n, req_opcode, burst_complete, 0,
                   offset & 0xFFFFFFFF)
    out[HEADER_LEN:HEADER_LEN + n] = data
    return bytes(out)


# -- the virtual file system ---------------------------------------------------------------------
Producer = Callable[[], bytes]
Node = Union["_Dir", "_RealFile", "_RealDir", "_Bytes"]


@dataclass(slots=True)
class _Dir:
    children: dict[str, Node] = field(default_factory=dict)


@dataclass(slots=True)
class _RealFile:
    path: Path


@dataclass(slots=True)
class _RealDir:
    path: Path


@dataclass(slots=True)
class _Bytes:
    data: bytes | None = None
    producer: Producer | None = None

    def get(self) -> bytes:
        if self.data is not None:
            return self.data
        assert self.producer is not None
        return bytes(self.producer())


class FsError(Exception):
    """A file-system answer for a NAK: ``code`` (ERR.*) and ``errno`` for FAIL_ERRNO."""

    def __init__(self, code: int, err: int = 0):
        super().__init__(code, err)
        self.code = code
        self.errno = err


def _split(vpath: str) -> list[str]:
    """Virtual path -> components; '' and '.' dropped; '..' refused (FileNotFound)."""
    parts = []
    for p in vpath.replace("\\", "/").split("/"):
        if p in ("", "."):
            continue
        if p == "..":
            raise FsError(ERR.FILE_NOT_FOUND)
        parts.append(p)
    return parts


@dataclass(slots=True)
class _Entry:
    name: str
    is_dir: bool
    size: int


class _Opened:
    """An open file of a session: a descriptor (real file) or bytes, with the size at open."""

    __slots__ = ("fd", "data", "size")

    def __init__(self, fd: int | None, data: bytes | None, size: int):
        self.fd = fd
        self.data = data
        self.size = size

    def read(self, offset: int, n: int) -> bytes:
        n = max(0, min(n, self.size - offset))
        if n == 0:
            return b""
        if self.data is not None:
            return self.data[offset:offset + n]
        return os.pread(self.fd, n, offset)

    def close(self) -> None:
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None


class VirtualFS:
    """What the FTP server shows: virtual paths mapped to real files, real directories (read-only,
    recursively) or bytes (fixed, or produced on demand at each open / listing).

        vfs = VirtualFS()
        vfs.add_dir("log", "/path/to/logs")                    # /log/... -> files of that directory
        vfs.add_bytes("etc/extras/component_general.json.xz", data)
        vfs.add_bytes("status.txt", lambda: b"made at open")   # producer
    Intermediate directories (``etc``, ``etc/extras``) appear in listings by themselves.
    """

    def __init__(self) -> None:
        self._root = _Dir()

    # -- building
    def _place(self, vpath: str, node: Node) -> None:
        parts = _split(vpath)
        if not parts:
            raise ValueError("cannot map the root itself")
        d = self._root
        for p in parts[:-1]:
            nxt = d.children.get(p)
            if nxt is None:
                nxt = d.children[p] = _Dir()
            if not isinstance(nxt, _Dir):
                raise ValueError(f"{vpath!r}: {p!r} is already mapped to a file or real directory")
            d = nxt
        if isinstance(d.children.get(parts[-1]), _Dir) and d.children[parts[-1]].children:
            raise ValueError(f"{vpath!r} is already a virtual directory")
        d.children[parts[-1]] = node

    def add_file(self, vpath: str, real_path: str | os.PathLike) -> None:
        self._place(vpath, _RealFile(Path(real_path)))

    def add_dir(self, vpath: str, real_dir: str | os.PathLike) -> None:
        self._place(vpath, _RealDir(Path(real_dir)))

    def add_bytes(self, vpath: str, data: bytes | Producer) -> None:
        self._place(vpath, _Bytes(producer=data) if callable(data) else _Bytes(data=bytes(data)))

    def remove(self, vpath: str) -> None:
        parts = _split(vpath)
        d = self._root
        for p in parts[:-1]:
            d = d.children.get(p)
            if not isinstance(d, _Dir):
                return
        d.children.pop(parts[-1], None)

    # -- lookup
    def _resolve(self, vpath: str) -> tuple[Node, list[str]]:
        """The mapped node and the components below it (inside a real directory)."""
        parts = _split(vpath)
        node: Node = self._root
        for i, p in enumerate(parts):
            if isinstance(node, _Dir):
                nxt = node.children.get(p)
                if nxt is None:
                    raise FsError(ERR.FILE_NOT_FOUND)
                node = nxt
            elif isinstance(node, _RealDir):
                return node, parts[i:]
            else:  # a file has no children
                raise FsError(ERR.FILE_NOT_FOUND)
        return node, []

    @staticmethod
    def _real_below(base: Path, rest: list[str]) -> Path:
        """base/rest, refusing anything that resolves outside base (symlinks included)."""
        root = os.path.realpath(base)
        p = os.path.realpath(os.path.join(root, *rest)) if rest else root
        if p != root and not p.startswith(root.rstrip(os.sep) + os.sep):
            raise FsError(ERR.FILE_NOT_FOUND)
        return Path(p)

    def listdir(self, vpath: str) -> list[_Entry]:
        """Entries of a directory, sorted by name. FsError(FILE_NOT_FOUND) if it is not one."""
        node, rest = self._resolve(vpath)
        if isinstance(node, _Dir):
            out = []
            for name, child in node.children.items():
                if isinstance(child, (_Dir, _RealDir)):
                    out.append(_Entry(name, True, 0))
                elif isinstance(child, _RealFile):
                    try:
                        st = os.stat(child.path)
                    except OSError:
                        continue  # a mapped file that is gone: not listed
                    out.append(_Entry(name, _stat.S_ISDIR(st.st_mode), 0 if _stat.S_ISDIR(st.st_mode) else st.st_size))
                else:
                    try:
                        out.append(_Entry(name, False, len(child.get())))
                    except Exception:  # noqa: BLE001 - a failing producer hides its file, never the listing
                        continue
            return sorted(out, key=lambda e: e.name)
        if isinstance(node, _RealDir):
            real = self._real_below(node.path, rest)
            try:
                names = os.listdir(real)
            except NotADirectoryError:
                raise FsError(ERR.FILE_NOT_FOUND) from None
            except FileNotFoundError:
                raise FsError(ERR.FILE_NOT_FOUND) from None
            except OSError as exc:
                raise FsError(ERR.FAIL_ERRNO, exc.errno or 0) from None
            out = []
            root = os.path.realpath(node.path)
            for name in names:
                full = os.path.realpath(real / name)
                if not full.startswith(root.rstrip(os.sep) + os.sep):
                    continue  # a symlink out of the mapped directory: neither listed nor readable
                try:
                    st = os.stat(full)
                except OSError:
                    continue
                if _stat.S_ISDIR(st.st_mode):
                    out.append(_Entry(name, True, 0))
                elif _stat.S_ISREG(st.st_mode):
                    out.append(_Entry(name, False, st.st_size))
            return sorted(out, key=lambda e: e.name)
        raise FsError(ERR.FILE_NOT_FOUND)

    def open(self, vpath: str) -> _Opened:
        node, rest = self._resolve(vpath)
        if isinstance(node, _Bytes):
            try:
                data = node.get()
            except Exception:  # noqa: BLE001 - a failing producer is a failed open, not a crash
                raise FsError(ERR.FAIL) from None
            return _Opened(None, data, len(data))
        if isinstance(node, _Dir):
            raise FsError(ERR.FAIL_ERRNO, _errno.EISDIR)
        real = node.path if isinstance(node, _RealFile) else self._real_below(node.path, rest)
        try:
            fd = os.open(real, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        except FileNotFoundError:
            raise FsError(ERR.FILE_NOT_FOUND) from None
        except OSError as exc:
            raise FsError(ERR.FAIL_ERRNO, exc.errno or 0) from None
        try:
            st = os.fstat(fd)
        except OSError as exc:
            os.close(fd)
            raise FsError(ERR.FAIL_ERRNO, exc.errno or 0) from None
        if not _stat.S_ISREG(st.st_mode):
            os.close(fd)
            raise FsError(ERR.FAIL_ERRNO, _errno.EISDIR if _stat.S_ISDIR(st.st_mode) else _errno.EINVAL)
        return _Opened(fd, None, st.st_size)


# -- the server ----------------------------------------------------------------------------------
class _Session:
    __slots__ = ("file", "last_used", "burst_offset", "burst_seq", "burst_sent", "burst_size", "bursting")

    def __init__(self, file: _Opened, now: float):
        self.file = file
        self.last_used = now
        self.bursting = False
        self.burst_offset = 0
        self.burst_seq = 0
        self.burst_sent = 0
        self.burst_size = MAX_DATA


class FtpServer:
    """One client's FTP server (make one per ground-station peer: sessions, sequence numbers and the
    retransmission cache belong to one client; the :class:`VirtualFS` may be shared).

    ``handle(payload, max_replies)`` -> reply payloads (251 bytes each) to send to that peer, in
    FILE_TRANSFER_PROTOCOL with target_system / target_component = the requester's ids. A burst
    returns its first ``max_replies`` packets; the rest come from ``pump(max_replies)``, which the
    GCS link calls every tick while ``busy``. Never raises on any input.
    """

    def __init__(self, vfs: VirtualFS, *, max_sessions: int = 4, session_timeout_s: float = 10.0,
                 burst_chunk_bytes: int = 35_000, crc_bytes_per_call: int = 1 << 20,
                 clock: Callable[[], float] = time.monotonic):
        self.vfs = vfs
        self.crc_bytes_per_call = max(65536, int(crc_bytes_per_call))
        self._crc_job: _CrcJob | None = None
        self.max_sessions = max(1, int(max_sessions))
        self.session_timeout_s = float(session_timeout_s)
        self.burst_chunk_bytes = max(MAX_DATA, int(burst_chunk_bytes))
        self.clock = clock
        self.sessions: dict[int, _Session] = {}
        self._last_request: bytes | None = None  # header + data of the last handled request
        self._last_replies: list[bytes] = []
        self.stats = {"requests": 0, "retransmissions": 0, "replies": 0, "naks": 0, "bytes": 0, "opens": 0}

    # -- public --------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        """True while a burst has packets left to send or a CRC is being computed (call :meth:`pump`)."""
        return self._crc_job is not None or any(s.bursting for s in self.sessions.values())

    def handle(self, payload: bytes, max_replies: int | None = None) -> list[bytes]:
        """Answer one request payload (FILE_TRANSFER_PROTOCOL.payload, any length)."""
        try:
            return self._handle(bytes(payload), max_replies)
        except Exception:  # noqa: BLE001 - the daemon never dies from input; answer FAIL
            h = decode_header(bytes(payload))
            if h is None:
                return []
            return [self._nak(h, ERR.FAIL)]

    def pump(self, max_replies: int | None = None) -> list[bytes]:
        """Continue the running burst(s): at most ``max_replies`` packets (None: to the end of the
        current burst chunk)."""
        out: list[bytes] = []
        self._expire()
        if self._crc_job is not None and (max_replies is None or max_replies > 0):
            done = self._crc_step(self._crc_job)
            if done is not None:
                out.append(done)
        for sid, s in list(self.sessions.items()):
            if s.bursting:
                room = None if max_replies is None else max_replies - len(out)
                if room is not None and room <= 0:
                    break
                out += self._burst_packets(sid, s, room)
        self.stats["replies"] += len(out)
        return out

    def reset(self) -> None:
        """Close every session (also what ResetSessions does)."""
        for s in self.sessions.values():
            s.file.close()
        self.sessions.clear()
        self._cancel_crc()

    def _cancel_crc(self) -> None:
        if self._crc_job is not None:
            self._crc_job.file.close()
            self._crc_job = None

    close = reset

    # -- internals -----------------------------------------------------------------------------
    def _expire(self) -> None:
        if not self.sessions:
            return
        now = self.clock()
        for sid, s in list(self.sessions.items()):
            if now - s.last_used > self.session_timeout_s:
                s.file.close()
                del self.sessions[sid]

    def _reply(self, h: FtpHeader, data: bytes = b"", session: int | None = None, offset: int | None = None) -> bytes:
        return encode_payload(h.seq + 1, h.session if session is None else session, OP.ACK, h.opcode,
                              h.offset if offset is None else offset, data)

    def _nak(self, h: FtpHeader, code: int, err: int = 0) -> bytes:
        self.stats["naks"] += 1
        data = bytes([code, err & 0xFF]) if code == ERR.FAIL_ERRNO else bytes([code])
        return encode_payload(h.seq + 1, h.session, OP.NAK, h.opcode, h.offset, data)

    @staticmethod
    def _path(h: FtpHeader) -> str:
        raw = h.data.split(b"\0", 1)[0]
        return raw.decode("utf-8", "replace")

    def _handle(self, payload: bytes, max_replies: int | None) -> list[bytes]:
        h = decode_header(payload)
        if h is None:
            return []  # not even a header: nothing to answer to
        self.stats["requests"] += 1
        self._expire()
        key = payload[:HEADER_LEN] + h.data
        if self._crc_job is not None:
            if key == self._crc_job.key:
                self.stats["retransmissions"] += 1
                return []  # still computing: the answer comes from pump()
            self._cancel_crc()  # the client moved on
        if key == self._last_request and h.opcode not in _ALWAYS_EXECUTE and self._last_replies:
            self.stats["retransmissions"] += 1
            self.stats["replies"] += len(self._last_replies)
            return list(self._last_replies)
        if h.size > MAX_DATA:
            replies = [self._nak(h, ERR.INVALID_DATA_SIZE)]
        else:
            replies = self._dispatch(h, max_replies, key)
        self._last_request = key
        self._last_replies = list(replies) if h.opcode not in _ALWAYS_EXECUTE else []
        self.stats["replies"] += len(replies)
        return replies

    def _dispatch(self, h: FtpHeader, max_replies: int | None, key: bytes = b"") -> list[bytes]:
        op = h.opcode
        try:
            if op == OP.NONE:
                return [self._reply(h)]
            if op == OP.TERMINATE_SESSION:
                s = self.sessions.pop(h.session, None)
                if s is None:
                    return [self._nak(h, ERR.INVALID_SESSION)]
                s.file.close()
                return [self._reply(h)]
            if op == OP.RESET_SESSIONS:
                self.reset()
                return [self._reply(h)]
            if op == OP.LIST_DIRECTORY:
                return [self._list(h)]
            if op == OP.OPEN_FILE_RO:
                return [self._open(h)]
            if op == OP.READ_FILE:
                return [self._read(h)]
            if op == OP.BURST_READ_FILE:
                return self._burst_start(h, max_replies)
            if op == OP.CALC_FILE_CRC32:
                return self._crc_start(h, key)
            if op == OP.WRITE_FILE:  # needs a write session, which never exists here
                return [self._nak(h, ERR.INVALID_SESSION)]
            if op in _WRITE_OPS_WITH_PATH:
                return [self._nak(h, ERR.FILE_PROTECTED)]
            return [self._nak(h, ERR.UNKNOWN_COMMAND)]
        except FsError as exc:
            return [self._nak(h, exc.code, exc.errno)]

    def _list(self, h: FtpHeader) -> bytes:
        entries = self.vfs.listdir(self._path(h))
        out = bytearray()
        for e in entries[h.offset:]:
            text = f"D{e.name}" if e.is_dir else f"F{e.name}\t{e.size}"
            b = text.encode("utf-8", "replace") + b"\0"
            if len(b) > MAX_DATA:
                continue  # a name that can never fit: PX4 would stall on it; skip it
            if len(out) + len(b) > MAX_DATA:
                break
            out += b
        if not out:
            raise FsError(ERR.EOF)
        return self._reply(h, bytes(out))

    def _open(self, h: FtpHeader) -> bytes:
        self.stats["opens"] += 1
        path = self._path(h)
        now = self.clock()
        sid = h.session  # the client names its session (ArduPilot; MAVProxy routes replies by it)
        if sid in self.sessions:  # reopen in the same session (a retried or restarted open)
            self.sessions.pop(sid).file.close()
        elif len(self.sessions) >= self.max_sessions:
            raise FsError(ERR.NO_SESSIONS_AVAILABLE)
        f = self.vfs.open(path)
        self.sessions[sid] = _Session(f, now)
        return self._reply(h, struct.pack("<I", f.size & 0xFFFFFFFF), session=sid)

    def _session(self, h: FtpHeader) -> _Session:
        s = self.sessions.get(h.session)
        if s is None:
            raise FsError(ERR.INVALID_SESSION)
        s.last_used = self.clock()
        return s

    def _read(self, h: FtpHeader) -> bytes:
        s = self._session(h)
        if h.offset >= s.file.size:
            raise FsError(ERR.EOF)
        n = h.size if 0 < h.size <= MAX_DATA else MAX_DATA
        try:
            data = s.file.read(h.offset, n)
        except OSError as exc:
            raise FsError(ERR.FAIL_ERRNO, exc.errno or 0) from None
        self.stats["bytes"] += len(data)
        return self._reply(h, data)

    def _burst_start(self, h: FtpHeader, max_replies: int | None) -> list[bytes]:
        s = self._session(h)
        s.bursting = True
        s.burst_offset = h.offset
        s.burst_seq = (h.seq + 1) & 0xFFFF
        s.burst_sent = 0
        s.burst_size = h.size if 0 < h.size <= MAX_DATA else MAX_DATA
        return self._burst_packets(h.session, s, max_replies)

    def _burst_packets(self, sid: int, s: _Session, max_replies: int | None) -> list[bytes]:
        out: list[bytes] = []
        s.last_used = self.clock()
        while s.bursting and (max_replies is None or len(out) < max_replies):
            seq = s.burst_seq
            s.burst_seq = (seq + 1) & 0xFFFF
            off = s.burst_offset
            if off >= s.file.size:
                s.bursting = False
                self.stats["naks"] += 1
                out.append(encode_payload(seq, sid, OP.NAK, OP.BURST_READ_FILE, off, bytes([ERR.EOF])))
                break
            try:
                data = s.file.read(off, s.burst_size)
            except OSError as exc:
                s.bursting = False
                self.stats["naks"] += 1
                out.append(encode_payload(seq, sid, OP.NAK, OP.BURST_READ_FILE, off,
                                          bytes([ERR.FAIL_ERRNO, (exc.errno or 0) & 0xFF])))
                break
            s.burst_offset = off + len(data)
            s.burst_sent += len(data)
            self.stats["bytes"] += len(data)
            complete = 0
            if s.burst_sent >= self.burst_chunk_bytes and s.burst_offset < s.file.size:
                complete = 1  # end of this burst: the client asks for the next one
                s.bursting = False
            out.append(encode_payload(seq, sid, OP.ACK, OP.BURST_READ_FILE, off, data, complete))
        return out

    def _crc_start(self, h: FtpHeader, key: bytes) -> list[bytes]:
        """CalcFileCRC32: at most ``crc_bytes_per_call`` bytes per call; a big file is finished by
        :meth:`pump` (the reply is sent when done, so the loop never waits for a whole log)."""
        job = _CrcJob(h, key, self.vfs.open(self._path(h)))
        done = self._crc_step(job)
        if done is None:
            self._crc_job = job
            return []
        return [done]

    def _crc_step(self, job: _CrcJob) -> bytes | None:
        """Advance a CRC job; the reply payload when finished (the job is then closed)."""
        f = job.file
        budget = self.crc_bytes_per_call
        try:
            while job.off < f.size and budget > 0:
                chunk = f.read(job.off, min(65536, budget))
                if not chunk:
                    break
                job.crc = crc32_px4(chunk, job.crc)
                job.off += len(chunk)
                budget -= len(chunk)
        except OSError as exc:
            reply = self._nak(job.h, ERR.FAIL_ERRNO, exc.errno or 0)
        else:
            if job.off < f.size:
                return None
            reply = self._reply(job.h, struct.pack("<I", job.crc))
        f.close()
        if self._crc_job is job:
            self._crc_job = None
            self._last_request, self._last_replies = job.key, [reply]
        return reply


class _CrcJob:
    __slots__ = ("h", "key", "file", "off", "crc")

    def __init__(self, h: FtpHeader, key: bytes, file: _Opened):
        self.h, self.key, self.file = h, key, file
        self.off = 0
        self.crc = 0
