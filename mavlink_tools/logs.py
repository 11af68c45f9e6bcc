"""Reading flight logs: our ULog files (via pyulog), the simulator's truth CSV, MAVLink .tlog files.

* :func:`load_flight` -> ``{key: numpy array}`` with the keys :data:`fc.flightlog.KEYS`
  (``t`` in seconds of simulated time, then every ``fc_step`` field); floats as float64.
* :func:`read_ulog` -> :class:`FlightLog` (data + events + parameters + info).
* :func:`load_truth_csv` -> ``{column: numpy array}`` of ``sim-bridge --log`` (SPEC header).
* :class:`TlogWriter` / :func:`iter_tlog`: MAVProxy-style telemetry logs.
* :func:`log_info` / :func:`format_log_info`: the ``mavtool log info`` summary.

Truncated files (a killed daemon, a copy in progress) are read up to the last complete ULog
message: the byte stream is cut at the last message boundary before pyulog sees it.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fc.flightlog import LOG_RECORD_SPEC, TOPIC

__all__ = [
    "LogError", "FlightLog", "read_ulog", "load_flight", "load_truth_csv", "TRUTH_COLUMNS",
    "TlogWriter", "iter_tlog", "log_info", "format_log_info", "info_command", "latest_log",
    "add_arguments", "run", "main",
]

TRUTH_COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
                 "mass", "w1", "w2", "w3", "w4")

_ULOG_MAGIC = b"\x55\x4c\x6f\x67\x01\x12\x35"


class LogError(ValueError):
    """A log that cannot be used; the message says which file and why (one line)."""


@dataclass
class FlightLog:
    path: Path
    data: dict[str, np.ndarray]
    events: list[tuple[float, int, str]] = field(default_factory=list)  # (t_s, severity 0..7, text)
    params: dict[str, float] = field(default_factory=dict)  # initial 'P' messages
    changed_params: list[tuple[float, str, float]] = field(default_factory=list)  # (t_s, name, value)
    info: dict[str, Any] = field(default_factory=dict)
    start_us: int = 0
    truncated: bool = False  # bytes after the last complete message were ignored
    size_bytes: int = 0


def _complete_prefix(data: bytes | memoryview) -> int:
    """Length of the longest prefix of a ULog byte string that ends on a message boundary."""
    n = len(data)
    pos = 16
    if n < pos:
        return n
    unpack = struct.Struct("<H").unpack_from
    while pos + 3 <= n:
        end = pos + 3 + unpack(data, pos)[0]
        if end > n:
            break
        pos = end
    return pos


def _empty_data() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"t": np.zeros(0)}
    for f in LOG_RECORD_SPEC:
        out[f.name] = np.zeros(0, dtype=np.float64 if f.ctype == "float" else f"{f.ctype[:-2]}")
    return out


def read_ulog(path: str | os.PathLike) -> FlightLog:
    """Read one of our ULog files (any ULog with an ``fc_step`` topic), tolerating truncation."""
    from pyulog import ULog
    from pyulog.exceptions import ULogException

    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) < 16:
        if _ULOG_MAGIC.startswith(raw[:7]):  # a file cut inside its header: no records yet
            return FlightLog(p, _empty_data(), truncated=True, size_bytes=len(raw))
        raise LogError(f"{p}: not a ULog file (too short)")
    if raw[:7] != _ULOG_MAGIC:
        raise LogError(f"{p}: not a ULog file (bad magic)")
    n = _complete_prefix(raw)
    truncated = n < len(raw)
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink):
            ulog = ULog(io.BytesIO(raw[:n]))
    except ULogException as exc:
        raise LogError(f"{p}: cannot parse ULog: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - pyulog on a damaged file: say so in one line
        raise LogError(f"{p}: damaged ULog ({type(exc).__name__}: {exc})") from None

    datasets = [d for d in ulog.data_list if d.name == TOPIC]
    if not datasets:
        if TOPIC not in ulog.message_formats and ulog.data_list:
            names = sorted({d.name for d in ulog.data_list})
            raise LogError(f"{p}: no '{TOPIC}' topic (topics: {', '.join(names[:8])})")
        data = _empty_data()
    else:
        src = datasets[0].data
        nrec = len(src["timestamp"])
        data = {"t": src["timestamp"].astype(np.float64) * 1e-6}
        for f in LOG_RECORD_SPEC:
            if f.name in src:
                a = src[f.name]
                data[f.name] = a.astype(np.float64) if a.dtype.kind == "f" else a.copy()
            else:  # a log from an older layout: the field is missing
                data[f.name] = np.full(nrec, np.nan)
        for k, a in src.items():  # fields this version does not know: keep them
            if k not in data:
                data[k] = a.astype(np.float64) if a.dtype.kind == "f" else a.copy()

    events = [(m.timestamp * 1e-6, max(0, m.log_level - ord("0")), m.message)
              for m in ulog.logged_messages]
    changed = [(ts * 1e-6, name, value) for ts, name, value in ulog.changed_parameters]
    return FlightLog(
        path=p, data=data, events=events, params=dict(ulog.initial_parameters),
        changed_params=changed, info=dict(ulog.msg_info_dict), start_us=int(ulog.start_timestamp),
        truncated=truncated, size_bytes=len(raw),
    )


def load_flight(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{key: array}`` for :data:`fc.flightlog.KEYS` (up to the last complete record)."""
    return read_ulog(path).data


def latest_log(log_dir: str | os.PathLike) -> Path:
    """The newest ``*.ulg`` in a directory (by name, which starts with the UTC time)."""
    d = Path(log_dir)
    files = sorted(d.glob("*.ulg"), key=lambda q: (q.stat().st_mtime, q.name))
    if not files:
        raise LogError(f"{d}: no .ulg files")
    return files[-1]


# ------------------------------------------------------------------------------------------
def load_truth_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The simulator's ground-truth CSV (SPEC: ``t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,mass,
    w1,w2,w3,w4``, NED, rad, rad/s, kg) as ``{column: float64 array}``. A last line cut short
    (a killed simulator) is ignored."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from None
    lines = text.splitlines()
    if not lines:
        raise LogError(f"{p}: empty truth CSV")
    header = [h.strip() for h in lines[0].split(",")]
    if "t" not in header:
        raise LogError(f"{p}: not a truth CSV (no 't' column in the header)")
    body = lines[1:]
    if body and not text.endswith("\n"):
        body = body[:-1]  # last line possibly cut mid-number
    ncol = len(header)
    rows = [ln for ln in body if ln.strip() and ln.count(",") == ncol - 1]
    if rows:
        try:
            arr = np.loadtxt(io.StringIO("\n".join(rows)), delimiter=",", ndmin=2, dtype=np.float64)
        except ValueError as exc:
            raise LogError(f"{p}: bad number in truth CSV: {exc}") from None
    else:
        arr = np.zeros((0, ncol))
    return {h: arr[:, i].copy() for i, h in enumerate(header)}


# ------------------------------------------------------------------------------------------
class TlogWriter:
    """MAVProxy ``.tlog``: for each message, 8-byte big-endian microseconds since the Unix epoch,
    then the raw message bytes (``msg.get_msgbuf()``). Readable by MAVProxy, QGroundControl,
    ``mavlogdump.py`` and ``pymavlink.mavutil.mavlink_connection(path)``."""

    def __init__(self, path: str | os.PathLike, append: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab" if append else "wb")  # noqa: SIM115
        self.count = 0

    def write(self, msg: Any, t_us: int | None = None) -> None:
        """Append one received message (a pymavlink message, or raw bytes)."""
        buf = msg if isinstance(msg, (bytes, bytearray, memoryview)) else msg.get_msgbuf()
        if t_us is None:
            t_us = int(time.time() * 1e6)
        self._f.write(struct.pack(">Q", int(t_us)) + bytes(buf))
        self.count += 1

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_tlog(path: str | os.PathLike, types: list[str] | None = None) -> Iterator[Any]:
    """pymavlink messages of a .tlog, each with ``_timestamp`` (s since the epoch)."""
    from pymavlink import mavutil

    p = Path(path)
    if not p.is_file():
        raise LogError(f"{p}: no such file")
    conn = mavutil.mavlink_connection(str(p), notimestamps=False)  # current dialect: no global switch
    try:
        while True:
            m = conn.recv_match(type=types, blocking=False)
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            yield m
    finally:
        conn.close()


# ------------------------------------------------------------------------------------------
def log_info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary of one ULog: duration, steps, rate, fields, events, parameters."""
    fl = read_ulog(path)
    d = fl.data
    t = d["t"]
    armed = d["armed"].astype(bool) if len(t) else np.zeros(0, bool)
    n = len(t)
    ta = t[armed]
    rate = float(1.0 / np.median(np.diff(ta))) if len(ta) > 2 and np.median(np.diff(ta)) > 0 else math.nan
    return {
        "path": str(fl.path),
        "size_bytes": fl.size_bytes,
        "truncated": fl.truncated,
        "start_s": float(t[0]) if n else math.nan,
        "end_s": float(t[-1]) if n else math.nan,
        "duration_s": float(t[-1] - t[0]) if n else 0.0,
        "steps": n,
        "armed_steps": int(armed.sum()),
        "armed_duration_s": float(ta[-1] - ta[0]) if len(ta) else 0.0,
        "rate_hz": rate,
        "fields": [k for k in d if k != "t"],
        "events": fl.events,
        "params": fl.params,
        "changed_params": fl.changed_params,
        "info": fl.info,
    }


def format_log_info(s: dict[str, Any], verbose: bool = False) -> str:
    lines = [
        f"file        {s['path']} ({s['size_bytes'] / 1024:.1f} KiB)"
        + ("  [truncated: read up to the last complete record]" if s["truncated"] else ""),
        f"time        {s['start_s']:.3f} .. {s['end_s']:.3f} s (sim), duration {s['duration_s']:.3f} s",
        f"steps       {s['steps']} records, {s['armed_steps']} armed over {s['armed_duration_s']:.3f} s"
        + (f", {s['rate_hz']:.1f} Hz" if math.isfinite(s["rate_hz"]) else ""),
        f"fields      {len(s['fields'])}: {' '.join(s['fields'])}",
        f"parameters  {len(s['params'])} initial, {len(s['changed_params'])} changed in flight",
    ]
    for k in ("sys_name", "ver_sw", "flight_number", "log_start_utc"):
        if k in s["info"]:
            lines.append(f"{k:<11} {s['info'][k]}")
    lines.append(f"events      {len(s['events'])}")
    for t, lvl, text in s["events"]:
        lines.append(f"  {t:10.3f} s  [{_SEVERITY.get(lvl, lvl)}] {text}")
    if verbose:
        for k, v in s["params"].items():
            lines.append(f"  param {k} = {v:g}")
        for t, k, v in s["changed_params"]:
            lines.append(f"  {t:10.3f} s  param {k} -> {v:g}")
    return "\n".join(lines)


_SEVERITY = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE",
             6: "INFO", 7: "DEBUG"}


def info_command(path: str | os.PathLike, verbose: bool = False) -> str:
    """``mavtool log info FILE``: the text to print. ``path`` may be a directory (newest log)."""
    p = Path(path)
    if p.is_dir():
        p = latest_log(p)
    if not p.exists():
        raise LogError(f"{p}: no such file")
    return format_log_info(log_info(p), verbose=verbose)


def add_arguments(ap: Any) -> None:
    """Arguments of ``mavtool log info``."""
    ap.add_argument("log", help="a .ulg file, or a directory (its newest .ulg)")
    ap.add_argument("-v", "--verbose", action="store_true", help="also list the parameters")


def run(ns: Any) -> int:
    import sys

    try:
        print(info_command(ns.log, ns.verbose))
    except LogError as exc:
        print(f"mavtool log info: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m mavlink_tools.logs FILE.ulg [-v]`` (= ``mavtool log info``)."""
    import argparse

    ap = argparse.ArgumentParser(prog="mavtool log info", description="Summary of a flight log (ULog).")
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
