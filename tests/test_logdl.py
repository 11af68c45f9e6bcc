"""Log download (fc/links/logdl.py): the LOG_* protocol on decoded messages, then MAVSDK's log_files
plugin against a small test autopilot downloading ULog files written by the fc's own FlightLogger,
byte for byte (also the file of a flight still being written, and over a lossy link)."""
from __future__ import annotations

import calendar
import os
import random
import time
from pathlib import Path

import pytest
from mav_autopilot import MiniAutopilot, free_udp_port, run_mavsdk
from pymavlink.dialects.v20 import common as mavlink
from pyulog import ULog

from fc.flightlog import FlightLogger
from fc.links.logdl import DATA_LEN, LogServer, scan_logs, time_utc_of

L = mavlink


def req_list(start=0, end=0xFFFF):
    return L.MAVLink_log_request_list_message(1, 1, start, end)


def req_data(log_id, ofs=0, count=0xFFFFFFFF):
    return L.MAVLink_log_request_data_message(1, 1, log_id, ofs, count)


def drain(server, first, budget=None):
    out = list(first)
    while server.busy:
        more = server.pump(budget)
        if budget is not None:
            assert len(more) <= budget
        out += more
    return out


def utc(y, mo, d, h, mi, s):
    return calendar.timegm((y, mo, d, h, mi, s, 0, 0, 0))


def write_ulog(log_dir: Path, n_events: int, *, stop: bool = True, seed: int = 0) -> tuple[FlightLogger, Path]:
    """A real ULog from the fc's logger: header, parameters, logged strings."""
    rnd = random.Random(seed)
    lg = FlightLogger(log_dir, params={"ASMC_GAMMA": 0.15, "MIS_TAKEOFF_ALT": 1.0})
    path = lg.start_flight(1_000_000)
    for i in range(n_events):
        lg.log_event(1_000_000 + i * 1000, f"event {i} " + "x" * rnd.randrange(0, 60), level=6)
        if i % 97 == 0:
            lg.log_param("ASMC_GAMMA", 0.15 + i * 1e-4, 1_000_000 + i * 1000)
    if stop:
        lg.stop()
    else:
        lg.flush()
        end = time.monotonic() + 10
        while time.monotonic() < end and (not path.exists() or path.stat().st_size < 1000):
            time.sleep(0.02)
    return lg, path


@pytest.fixture
def logs(tmp_path):
    d = tmp_path / "logs"
    d.mkdir()
    rnd = random.Random(1)
    files = {
        "2024-05-01_10-00-00_flight2.ulg": rnd.randbytes(1000),
        "2024-05-01_09-00-00_flight1.ulg": rnd.randbytes(90 * 7),  # an exact multiple of 90
        "notes.txt": b"not a log",
    }
    for n, b in files.items():
        (d / n).write_bytes(b)
    (d / "2024-06-02").mkdir()  # PX4's layout: <date>/<time>.ulg
    (d / "2024-06-02" / "12_30_05.ulg").write_bytes(rnd.randbytes(50))
    (d / "odd.ulg").write_bytes(b"abc")
    os.utime(d / "odd.ulg", (utc(2023, 1, 2, 3, 4, 5),) * 2)
    return d, files


# -- protocol rules ------------------------------------------------------------------------------
def test_listing_order_ids_times_and_sizes(logs):
    d, files = logs
    entries = scan_logs(d)
    assert [(e.id, e.path.name, e.size) for e in entries] == [
        (0, "odd.ulg", 3), (1, "2024-05-01_09-00-00_flight1.ulg", 630),
        (2, "2024-05-01_10-00-00_flight2.ulg", 1000), (3, "12_30_05.ulg", 50)]
    assert [e.time_utc for e in entries] == [utc(2023, 1, 2, 3, 4, 5), utc(2024, 5, 1, 9, 0, 0),
                                            utc(2024, 5, 1, 10, 0, 0), utc(2024, 6, 2, 12, 30, 5)]
    assert time_utc_of(Path("x/2024-13-45_99-00-00_flight1.ulg"), mtime=77.0) == 77  # a bad date: mtime


def test_request_list_budget_and_fields(logs):
    d, _ = logs
    s = LogServer(d)
    first = s.handle(req_list(), max_msgs=2)
    assert len(first) == 2 and s.busy
    out = drain(s, first, budget=2)
    assert [m.get_type() for m in out] == ["LOG_ENTRY"] * 4
    assert [(m.id, m.num_logs, m.last_log_num) for m in out] == [(i, 4, 3) for i in range(4)]
    assert out[2].size == 1000 and out[2].time_utc == utc(2024, 5, 1, 10, 0, 0)
    part = drain(s, s.handle(req_list(1, 2)))  # a re-request of missing entries: the same snapshot
    assert [(m.id, m.last_log_num) for m in part] == [(1, 2), (2, 2)]
    clamped = drain(s, s.handle(req_list(9, 20)))
    assert [(m.id, m.num_logs) for m in clamped] == [(3, 4)]  # clamped to the list, as PX4


def test_no_logs_is_one_empty_entry(tmp_path):
    for server in (LogServer(tmp_path), LogServer(tmp_path / "missing"), LogServer(None)):
        (m,) = drain(server, server.handle(req_list()))
        assert (m.id, m.num_logs, m.last_log_num, m.size) == (0, 0, 0, 0)


def test_data_stream_chunks_and_end_of_file(logs):
    d, files = logs
    s = LogServer(d)
    drain(s, s.handle(req_list()))
    out = drain(s, s.handle(req_data(2), max_msgs=3), budget=3)
    assert [m.ofs for m in out] == list(range(0, 1000, DATA_LEN))
    assert all(m.count == DATA_LEN for m in out[:-1]) and out[-1].count == 1000 % DATA_LEN
    assert b"".join(bytes(m.data[:m.count]) for m in out) == files["2024-05-01_10-00-00_flight2.ulg"]
    # an exact multiple of 90 ends with the last full packet, no empty one
    out = drain(s, s.handle(req_data(1)))
    assert [m.count for m in out] == [DATA_LEN] * 7
    # a range; a request at or past the end: one LOG_DATA with count 0 (PX4's EOF answer)
    out = drain(s, s.handle(req_data(2, ofs=900, count=95)))
    assert [(m.ofs, m.count) for m in out] == [(900, 90), (990, 5)]
    for ofs in (1000, 5000):
        (m,) = drain(s, s.handle(req_data(2, ofs=ofs, count=90)))
        assert (m.id, m.ofs, m.count) == (2, ofs, 0)
    assert s.handle(req_data(7)) == [] and not s.busy  # unknown id: ignored, as PX4


def test_end_and_a_new_request_replace_the_stream(logs):
    d, files = logs
    s = LogServer(d)
    drain(s, s.handle(req_list()))
    s.handle(req_data(2), max_msgs=1)
    assert s.busy
    assert s.handle(L.MAVLink_log_request_end_message(1, 1)) == [] and not s.busy
    s.handle(req_data(2), max_msgs=1)
    out = drain(s, s.handle(req_data(3)))  # another log: the first stream is dropped
    assert {m.id for m in out} == {3} and b"".join(bytes(m.data[:m.count]) for m in out) == \
        (d / "2024-06-02" / "12_30_05.ulg").read_bytes()
    fresh = LogServer(d)  # no listing first: ids from an implicit one
    out = drain(fresh, fresh.handle(req_data(0)))
    assert b"".join(bytes(m.data[:m.count]) for m in out) == b"abc"


def test_a_file_being_written_is_served_up_to_its_listed_size(tmp_path):
    lg, path = write_ulog(tmp_path, 300, stop=False)
    try:
        s = LogServer(tmp_path, active_file=lambda: lg.path)
        (entry,) = drain(s, s.handle(req_list()))
        listed = entry.size
        assert listed == path.stat().st_size > 0
        for i in range(300):  # the flight goes on
            lg.log_event(2_000_000 + i, "more " * 10)
        lg.flush()
        end = time.monotonic() + 10
        while time.monotonic() < end and path.stat().st_size == listed:
            time.sleep(0.02)
        assert path.stat().st_size > listed
        out = drain(s, s.handle(req_data(0)))
        got = b"".join(bytes(m.data[:m.count]) for m in out)
        assert got == path.read_bytes()[:listed]  # a consistent prefix of the listed size
        (again,) = drain(s, s.handle(req_list()))
        assert again.size == path.stat().st_size  # a new listing sees the growth
    finally:
        lg.stop()


def test_erase_keeps_the_active_file_and_obeys_the_gate(logs):
    d, _ = logs
    active = d / "2024-05-01_10-00-00_flight2.ulg"
    allowed = [False]
    s = LogServer(d, active_file=lambda: active, erase_allowed=lambda: allowed[0])
    assert s.handle(L.MAVLink_log_erase_message(1, 1)) == []
    assert len(scan_logs(d)) == 4  # refused (e.g. armed)
    allowed[0] = True
    s.handle(L.MAVLink_log_erase_message(1, 1))
    assert [e.path for e in scan_logs(d)] == [active] and (d / "notes.txt").exists()


def test_any_input_never_raises(logs):
    d, _ = logs
    s = LogServer(d)
    rnd = random.Random(4)
    for _ in range(2000):
        k = rnd.randrange(4)
        if k == 0:
            m = req_list(rnd.randrange(0, 0x10000), rnd.randrange(0, 0x10000))
        elif k == 1:
            m = req_data(rnd.randrange(0, 8), rnd.randrange(0, 2**32), rnd.randrange(0, 2**32))
        elif k == 2:
            m = L.MAVLink_log_request_end_message(1, 1)
        else:
            m = L.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
        for r in s.handle(m, max_msgs=5) + s.pump(5):
            r.pack(L.MAVLink(None))  # every reply encodes


# -- MAVSDK's log_files --------------------------------------------------------------------------
def test_mavsdk_lists_and_downloads_a_flight_log_byte_for_byte(tmp_path):
    log_dir = tmp_path / "logs"
    _, first = write_ulog(log_dir, 2000, seed=1)
    time.sleep(1.1)  # the next file name has the next second
    _, second = write_ulog(log_dir, 50, seed=2)
    port = free_udp_port()
    with MiniAutopilot(port, log_dir=log_dir) as ap:
        r = run_mavsdk(port, "log-entries")
        assert r["ok"], r
        sizes = [e[2] for e in r["entries"]]
        assert [e[0] for e in r["entries"]] == [0, 1] and sizes == [first.stat().st_size, second.stat().st_size]
        assert r["entries"][0][1].endswith("Z") and r["entries"][0][1][:10] == first.name[:10]  # UTC date
        out = tmp_path / "got.ulg"
        r = run_mavsdk(port, "log-get", 0, out)
        assert r["ok"] and r["progress"] == 1.0, r
    assert out.read_bytes() == first.read_bytes()
    ulog = ULog(str(out))  # and PX4's own reader opens the download
    assert len(ulog.logged_messages) == 2000 and ulog.logged_messages[0].message.startswith("event 0 ")
    assert ulog.initial_parameters["ASMC_GAMMA"] == pytest.approx(0.15)
    assert not ap.errors


@pytest.mark.robust  # 25 s of lossy download: `make robust` (the lossless download above is in `make test`)
def test_mavsdk_downloads_the_current_flight_and_survives_loss(tmp_path):
    log_dir = tmp_path / "logs"
    lg, path = write_ulog(log_dir, 3000, stop=False, seed=3)
    try:
        port = free_udp_port()
        with MiniAutopilot(port, log_dir=log_dir, drop=0.1, seed=5, active_log=lambda: lg.path) as ap:
            listed = path.stat().st_size
            out = tmp_path / "current.ulg"
            r = run_mavsdk(port, "log-get", 0, out, timeout=120)
            assert r["ok"] and r["size"] == listed, r
            assert out.read_bytes() == path.read_bytes()[:listed]
            assert ap.dropped > 5  # LOG_DATA packets were lost and asked for again
            r = run_mavsdk(port, "log-erase")
            assert r["ok"], r
            assert path.exists()  # the file being written is never erased
    finally:
        lg.stop()
    assert not ap.errors
