"""Log download over MAVLink: LOG_REQUEST_LIST / LOG_ENTRY / LOG_REQUEST_DATA / LOG_DATA /
LOG_REQUEST_END / LOG_ERASE over the ULog files of ``--log-dir`` (QGroundControl's Log Download page,
MAVSDK's ``log_files``, MAVProxy's ``log`` module).

Behaviour as PX4's ``mavlink_log_handler.cpp``, with the choices it leaves open written down here and
in docs/GCS-SERVICES.md:

- The listing is a snapshot taken at LOG_REQUEST_LIST: every ``*.ulg`` of the log directory and of
  its sub-directories one level down (PX4's ``log/<date>/<time>.ulg`` layout), sorted oldest first
  by (time_utc, name); ids are 0-based (PX4; MAVSDK detects 0- or 1-based from the smallest id),
  ``num_logs`` = count, ``last_log_num`` = the last id of the request range. No logs: one LOG_ENTRY
  with id 0, num_logs 0 (the MAVLink spec's answer). ``start`` / ``end`` are clamped to the list,
  as PX4 does.
- ``time_utc`` (s since 1970): from the file name -- the fc's ``YYYY-mm-dd_HH-MM-SS_flightN.ulg``
  (UTC, fc/flightlog.py) or PX4's ``<YYYY-mm-dd>/<HH_MM_SS>.ulg`` -- else the file's mtime.
- ``size`` is the size at listing time, also for the file being written (the current flight): it is
  listed like the others, and its download is the part written by then (``LOG_REQUEST_DATA`` is
  clamped to the listed size, so MAVSDK and QGC, which download exactly ``size`` bytes, get a
  consistent prefix; list again for more).
- LOG_DATA: 90 bytes each from ``ofs`` up to ``count`` bytes (clamped to the size); the stream ends
  with the first packet shorter than 90 bytes or when ``count`` is done; a request at or past the end
  gets one LOG_DATA with count 0 (PX4's end-of-file answer). A new LOG_REQUEST_DATA replaces the
  running stream; LOG_REQUEST_END stops it and closes the file. An unknown id is ignored (PX4).
- LOG_ERASE deletes the listed ``*.ulg`` files except the one being written (``active_file``),
  and only when ``erase_allowed()`` says so (the daemon passes "disarmed"); no reply exists for it.

Budget: :meth:`LogServer.handle` returns at most ``max_msgs`` replies; the rest of a listing or a
data stream comes from :meth:`LogServer.pump` (call it every GCS tick while ``busy``), so a download
never takes more than the caller's budget of one tick. Reads are ``os.pread`` of 90 bytes.
"""
from __future__ import annotations

import calendar
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["LogServer", "LogEntry", "scan_logs", "time_utc_of", "DATA_LEN"]

DATA_LEN = 90  # LOG_DATA.data
_FC_NAME = re.compile(r"(\d{4})-(\d\d)-(\d\d)_(\d\d)-(\d\d)-(\d\d)")
_PX4_DIR = re.compile(r"^(\d{4})-(\d\d)-(\d\d)$")
_PX4_FILE = re.compile(r"^(\d\d)_(\d\d)_(\d\d)")


@dataclass(frozen=True, slots=True)
class LogEntry:
    id: int
    path: Path
    size: int  # bytes, at listing time
    time_utc: int  # s since 1970 (UTC)


def _utc(y: str, mo: str, d: str, h: str, mi: str, s: str) -> int | None:
    try:
        t = calendar.timegm((int(y), int(mo), int(d), int(h), int(mi), int(s), 0, 0, 0))
    except (ValueError, OverflowError):
        return None
    return t if 0 < t < 2**32 else None


def time_utc_of(path: Path, mtime: float | None = None) -> int:
    """UTC start time of a log from its name (fc or PX4 layout), else its mtime (s since 1970)."""
    m = _FC_NAME.search(path.name)
    t = _utc(*m.groups()) if m else None
    if t is None:
        md, mf = _PX4_DIR.match(path.parent.name), _PX4_FILE.match(path.name)
        if md and mf:
            t = _utc(*md.groups(), *mf.groups())
    if t is None:
        try:
            t = int(mtime if mtime is not None else path.stat().st_mtime)
        except OSError:
            t = 0
    return max(0, min(t, 2**32 - 1))


def scan_logs(log_dir: str | os.PathLike) -> list[LogEntry]:
    """The ``*.ulg`` files of ``log_dir`` and its direct sub-directories, oldest first, ids 0.."""
    root = Path(log_dir)
    found: list[tuple[int, str, Path, int]] = []

    def add(p: Path) -> None:
        try:
            st = p.stat()
        except OSError:
            return
        if not p.is_file():
            return
        found.append((time_utc_of(p, st.st_mtime), str(p.relative_to(root)), p, min(st.st_size, 2**32 - 1)))

    try:
        children = list(root.iterdir())
    except OSError:
        return []
    for c in children:
        if c.suffix == ".ulg":
            add(c)
        elif c.is_dir() and not c.name.startswith("."):
            try:
                for g in c.iterdir():
                    if g.suffix == ".ulg":
                        add(g)
            except OSError:
                continue
    found.sort(key=lambda f: (f[0], f[1]))
    return [LogEntry(i, p, size, t) for i, (t, _rel, p, size) in enumerate(found)]


class LogServer:
    """One client's log-download server (one per ground-station peer, like the FTP server).

    ``handle(msg, max_msgs)`` takes a decoded LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_REQUEST_END /
    LOG_ERASE (pymavlink message or anything with the same fields) and returns pymavlink messages
    (LOG_ENTRY / LOG_DATA) to send to that peer (``msg.pack(link.enc)``); ``pump(max_msgs)`` continues
    a listing or stream. Never raises on any input.
    """

    def __init__(self, log_dir: str | os.PathLike | None, *,
                 active_file: Callable[[], Path | None] | None = None,
                 erase_allowed: Callable[[], bool] | None = None):
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.active_file = active_file or (lambda: None)
        self.erase_allowed = erase_allowed or (lambda: True)
        self.entries: list[LogEntry] | None = None  # the last listing
        self._list_next = -1  # next id to list, -1 = not listing
        self._list_last = -1
        self._fd: int | None = None
        self._fd_id = -1
        self._ofs = 0
        self._remaining = 0
        self._streaming = False
        self.stats = {"entries": 0, "data": 0, "bytes": 0, "erased": 0}

    @property
    def busy(self) -> bool:
        return self._list_next >= 0 or self._streaming

    # -- public --------------------------------------------------------------------------------
    def handle(self, msg: Any, max_msgs: int | None = None) -> list:
        try:
            t = msg.get_type()
            if t == "LOG_REQUEST_LIST":
                self._request_list(int(msg.start), int(msg.end))
            elif t == "LOG_REQUEST_DATA":
                self._request_data(int(msg.id), int(msg.ofs), int(msg.count))
            elif t == "LOG_REQUEST_END":
                self._end()
            elif t == "LOG_ERASE":
                self._erase()
                return []
            else:
                return []
            return self.pump(max_msgs)
        except Exception:  # noqa: BLE001 - bad input or a vanished file: stop quietly, never crash
            self._end()
            return []

    def pump(self, max_msgs: int | None = None) -> list:
        out: list = []
        try:
            while self._list_next >= 0 and (max_msgs is None or len(out) < max_msgs):
                out.append(self._entry_msg())
            while self._streaming and (max_msgs is None or len(out) < max_msgs):
                out.append(self._data_msg())
        except OSError:
            self._end()
        return out

    def close(self) -> None:
        self._end()
        self.entries = None

    # -- listing -------------------------------------------------------------------------------
    def _scan(self) -> list[LogEntry]:
        self.entries = scan_logs(self.log_dir) if self.log_dir is not None else []
        return self.entries

    def _request_list(self, start: int, end: int) -> None:
        self._close_file()
        self._streaming = False
        entries = self._scan() if start == 0 or self.entries is None else self.entries
        n = len(entries)
        if n == 0:
            self._list_next, self._list_last = 0, 0  # the one "no logs" entry
            return
        self._list_next = min(max(start, 0), n - 1)
        self._list_last = min(max(end, 0), n - 1)
        if self._list_last < self._list_next:
            self._list_last = self._list_next

    def _entry_msg(self):
        entries = self.entries or []
        i = self._list_next
        if not entries:
            self._list_next = -1
            self.stats["entries"] += 1
            return mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0)
        e = entries[i]
        self._list_next = -1 if i >= self._list_last else i + 1
        self.stats["entries"] += 1
        return mavlink.MAVLink_log_entry_message(e.id, len(entries), self._list_last, e.time_utc, e.size)

    # -- data ----------------------------------------------------------------------------------
    def _close_file(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
        self._fd = None
        self._fd_id = -1

    def _request_data(self, log_id: int, ofs: int, count: int) -> None:
        self._list_next = -1  # a data request stops a listing (PX4)
        if self.entries is None:
            self._scan()  # a client that kept ids from an earlier listing
        entries = self.entries or []
        if not 0 <= log_id < len(entries):
            self._streaming = False
            return
        e = entries[log_id]
        if self._fd_id != log_id:
            self._close_file()
            self._fd = os.open(e.path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
            self._fd_id = log_id
        self._ofs = max(0, ofs)
        self._remaining = max(0, min(count, e.size - self._ofs))
        self._streaming = True

    def _data_msg(self):
        e = (self.entries or [])[self._fd_id]
        n = min(DATA_LEN, self._remaining)
        data = os.pread(self._fd, n, self._ofs) if n > 0 else b""
        msg = mavlink.MAVLink_log_data_message(e.id, self._ofs, len(data), data.ljust(DATA_LEN, b"\0"))
        self._ofs += len(data)
        self._remaining -= len(data)
        self.stats["data"] += 1
        self.stats["bytes"] += len(data)
        if len(data) < DATA_LEN or self._remaining <= 0:
            self._streaming = False
        return msg

    def _end(self) -> None:
        self._list_next = -1
        self._streaming = False
        self._close_file()

    # -- erase ---------------------------------------------------------------------------------
    def _erase(self) -> None:
        self._end()
        if not self.erase_allowed():
            return
        active = self.active_file()
        active_real = os.path.realpath(active) if active else None
        for e in self._scan():
            if active_real and os.path.realpath(e.path) == active_real:
                continue
            try:
                os.unlink(e.path)
                self.stats["erased"] += 1
            except OSError:
                continue
        self.entries = None

