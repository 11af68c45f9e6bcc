"""MAVLink FTP server (fc/links/ftp.py): the protocol rules on hand-made packets, then real clients
(MAVSDK's ftp plugin in a subprocess, pymavlink's mavftp, MAVProxy's ftp module) against a small
UDP autopilot (tests/mav_autopilot.py) that wires the server as the GCS link will."""
from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mav_autopilot import MiniAutopilot, free_udp_port, run_mavsdk

from fc.links.ftp import ERR, MAX_DATA, OP, PAYLOAD_LEN, FtpServer, VirtualFS, crc32_px4, decode_header, encode_payload


def req(seq, opcode, data=b"", session=0, offset=0, size=None):
    """A request payload; ``size`` overrides the data length field (burst / read sizes)."""
    p = bytearray(encode_payload(seq, session, opcode, 0, offset, data))
    if size is not None:
        p[4] = size
    return bytes(p)


def one(server, payload):
    r = server.handle(payload)
    assert len(r) == 1, r
    assert len(r[0]) == PAYLOAD_LEN
    return decode_header(r[0])


def px4_crc_table(data: bytes) -> int:
    """PX4's generate_crc.py / crc32part, written out: table CRC, init 0, no final xor."""
    table = []
    for i in range(256):
        k = i
        for _ in range(8):
            k = (k >> 1) ^ 0xEDB88320 if k & 1 else k >> 1
        table.append(k)
    crc = 0
    for b in data:
        crc = (crc >> 8) ^ table[(crc & 0xFF) ^ b]
    return crc


@pytest.fixture
def tree(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "sub").mkdir()
    rnd = random.Random(7)
    big = bytes(rnd.getrandbits(8) for _ in range(5000))
    (logs / "big.bin").write_bytes(big)
    (logs / "small.txt").write_bytes(b"hello\n")
    (tmp_path / "secret.txt").write_bytes(b"outside")
    vfs = VirtualFS()
    vfs.add_dir("log", logs)
    vfs.add_bytes("etc/extras/info.json", b'{"a": 1}')
    return vfs, logs, big


# -- protocol rules ------------------------------------------------------------------------------
def test_crc32_is_px4s():
    rnd = random.Random(3)
    for n in (0, 1, 7, 239, 4096):
        data = bytes(rnd.getrandbits(8) for _ in range(n))
        assert crc32_px4(data) == px4_crc_table(data)
        assert crc32_px4(data[n // 2:], crc32_px4(data[:n // 2])) == px4_crc_table(data)  # chained


def test_reply_sequence_opcode_and_none(tree):
    vfs, _, _ = tree
    s = FtpServer(vfs)
    h = one(s, req(41, OP.NONE))
    assert (h.seq, h.opcode, h.req_opcode) == (42, OP.ACK, OP.NONE)
    h = one(s, req(0xFFFF, OP.NONE))
    assert h.seq == 0  # wraps


def test_list_root_virtual_dirs_and_real_dir(tree):
    vfs, _, _ = tree
    s = FtpServer(vfs)
    h = one(s, req(1, OP.LIST_DIRECTORY, b"/"))
    assert h.opcode == OP.ACK and h.data.split(b"\0")[:-1] == [b"Detc", b"Dlog"]
    h = one(s, req(2, OP.LIST_DIRECTORY, b"log"))  # leading slash optional
    assert h.data.split(b"\0")[:-1] == [b"Fbig.bin\t5000", b"Fsmall.txt\t6", b"Dsub"]
    h = one(s, req(3, OP.LIST_DIRECTORY, b"/log", offset=3))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.EOF)  # past the last entry
    h = one(s, req(4, OP.LIST_DIRECTORY, b"/log/sub"))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.EOF)  # an empty directory ends at once
    for i, bad in enumerate((b"/nope", b"/log/small.txt", b"/log/../..", b"/etc/extras/info.json")):
        h = one(s, req(10 + i, OP.LIST_DIRECTORY, bad))
        assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FILE_NOT_FOUND), bad


def test_list_pages_long_directories(tmp_path):
    names = [f"flight_{i:03d}_with_a_long_name.ulg" for i in range(40)]
    for n in names:
        (tmp_path / n).write_bytes(b"x" * len(n))
    vfs = VirtualFS()
    vfs.add_dir("d", tmp_path)
    s = FtpServer(vfs)
    got, offset, seq = [], 0, 0
    while True:
        h = one(s, req(seq, OP.LIST_DIRECTORY, b"/d", offset=offset))
        seq += 1
        if h.opcode == OP.NAK:
            assert h.data[0] == ERR.EOF
            break
        assert len(h.data) <= MAX_DATA
        entries = [e for e in h.data.split(b"\0") if e]
        assert entries, "an ACK always carries entries"
        got += entries
        offset += len(entries)
    assert got == [f"F{n}\t{len(n)}".encode() for n in names]
    assert seq > 3  # it really took several pages


def test_open_read_terminate_and_eof(tree):
    vfs, _, big = tree
    s = FtpServer(vfs)
    h = one(s, req(1, OP.OPEN_FILE_RO, b"/log/big.bin", session=5))
    assert h.opcode == OP.ACK and h.session == 5 and struct.unpack("<I", h.data)[0] == 5000
    h = one(s, req(2, OP.READ_FILE, session=5, offset=4990, size=100))
    assert h.opcode == OP.ACK and h.offset == 4990 and h.data == big[4990:]
    h = one(s, req(3, OP.READ_FILE, session=5, offset=100, size=80))
    assert h.data == big[100:180]  # the requested size is honoured (pymavlink's gap reads rely on it)
    h = one(s, req(4, OP.READ_FILE, session=5, offset=5000, size=239))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.EOF)
    h = one(s, req(5, OP.READ_FILE, session=6, offset=0, size=10))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.INVALID_SESSION)
    assert one(s, req(6, OP.TERMINATE_SESSION, session=5)).opcode == OP.ACK
    h = one(s, req(7, OP.TERMINATE_SESSION, session=5))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.INVALID_SESSION)
    h = one(s, req(8, OP.OPEN_FILE_RO, b"/log/nothing.bin"))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FILE_NOT_FOUND)
    h = one(s, req(9, OP.OPEN_FILE_RO, b"/log/sub"))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FAIL_ERRNO)  # a directory (EISDIR)
    h = one(s, req(10, OP.OPEN_FILE_RO, b"/etc/extras/info.json"))
    assert h.opcode == OP.ACK and struct.unpack("<I", h.data)[0] == 8
    assert one(s, req(11, OP.READ_FILE, offset=0, size=239)).data == b'{"a": 1}'


def test_retransmission_gets_the_same_reply_without_redoing_it(tree):
    vfs, logs, big = tree
    s = FtpServer(vfs, max_sessions=1)
    open_req = req(1, OP.OPEN_FILE_RO, b"/log/big.bin")
    first = s.handle(open_req)
    assert s.handle(open_req) == first and len(s.sessions) == 1  # a lost ACK, the same open again
    read_req = req(2, OP.READ_FILE, offset=0, size=239)
    r1 = s.handle(read_req)
    (logs / "big.bin").write_bytes(b"\xff" * 5000)  # the file changes under the server ...
    assert s.handle(read_req) == r1  # ... the retried read is answered from the cache, not read again
    assert decode_header(r1[0]).data == big[:239]
    term = req(3, OP.TERMINATE_SESSION)
    t1 = s.handle(term)
    assert decode_header(t1[0]).opcode == OP.ACK
    assert s.handle(term) == t1  # a retried terminate is ACKed again, not NAKed
    assert s.stats["retransmissions"] == 3
    # the same request with a new seq is new work: now the session is gone
    assert decode_header(s.handle(req(4, OP.TERMINATE_SESSION))[0]).opcode == OP.NAK


def test_sessions_limit_reopen_reset_and_idle_timeout(tree):
    vfs, _, _ = tree
    now = [0.0]
    s = FtpServer(vfs, max_sessions=2, clock=lambda: now[0])
    assert one(s, req(1, OP.OPEN_FILE_RO, b"/log/big.bin", session=7)).session == 7
    assert one(s, req(2, OP.OPEN_FILE_RO, b"/log/small.txt", session=9)).session == 9
    h = one(s, req(3, OP.OPEN_FILE_RO, b"/log/small.txt", session=11))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.NO_SESSIONS_AVAILABLE)
    # a new open in an open session replaces its file (MAVSDK retries an open with a new seq)
    h = one(s, req(4, OP.OPEN_FILE_RO, b"/log/small.txt", session=7))
    assert h.opcode == OP.ACK and struct.unpack("<I", h.data)[0] == 6 and len(s.sessions) == 2
    assert one(s, req(5, OP.RESET_SESSIONS)).opcode == OP.ACK and not s.sessions
    assert one(s, req(6, OP.OPEN_FILE_RO, b"/log/big.bin", session=1)).opcode == OP.ACK
    now[0] = 9.0
    assert one(s, req(7, OP.READ_FILE, session=1, size=10)).opcode == OP.ACK  # activity keeps it
    now[0] = 19.5
    h = one(s, req(8, OP.READ_FILE, session=1, size=10))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.INVALID_SESSION)  # closed after 10 s idle (PX4)


def _burst_all(s, payload, budget):
    out = s.handle(payload, budget)
    assert len(out) <= budget
    calls = 1
    while s.busy:
        more = s.pump(budget)
        assert len(more) <= budget
        out += more
        calls += 1
    return out, calls


def test_burst_budget_sequence_and_eof(tree):
    vfs, _, big = tree
    s = FtpServer(vfs)
    one(s, req(10, OP.OPEN_FILE_RO, b"/log/big.bin"))
    out, calls = _burst_all(s, req(11, OP.BURST_READ_FILE, offset=0, size=MAX_DATA), budget=3)
    hs = [decode_header(p) for p in out]
    assert calls >= len(hs) // 3  # at most 3 packets per call
    assert [h.seq for h in hs] == list(range(12, 12 + len(hs)))
    data_pk, last = hs[:-1], hs[-1]
    assert all(h.opcode == OP.ACK and h.req_opcode == OP.BURST_READ_FILE for h in data_pk)
    assert b"".join(h.data for h in data_pk) == big
    assert [h.offset for h in data_pk] == list(range(0, 5000, MAX_DATA))
    assert (last.opcode, last.data[0], last.offset) == (OP.NAK, ERR.EOF, 5000)  # PX4's end of burst
    assert not any(h.burst_complete for h in hs)


def test_burst_honours_packet_size_chunks_and_restarts(tree):
    vfs, _, big = tree
    s = FtpServer(vfs, burst_chunk_bytes=1000)
    one(s, req(1, OP.OPEN_FILE_RO, b"/log/big.bin"))
    out, _ = _burst_all(s, req(2, OP.BURST_READ_FILE, offset=0, size=80), budget=100)
    hs = [decode_header(p) for p in out]
    assert all(len(h.data) == 80 for h in hs)
    assert hs[-1].burst_complete == 1 and sum(len(h.data) for h in hs) >= 1000  # chunk done: client re-arms
    # the same burst request again (pymavlink's stall recovery) restarts the stream
    again, _ = _burst_all(s, req(2, OP.BURST_READ_FILE, offset=4000, size=239), budget=100)
    hs2 = [decode_header(p) for p in again]
    assert hs2[0].offset == 4000 and b"".join(h.data for h in hs2[:-1]) == big[4000:]


def test_param_pck_and_unsupported_operations_answer_at_once(tree):
    vfs, _, _ = tree
    s = FtpServer(vfs)
    for i, path in enumerate((b"@PARAM/param.pck", b"@PARAM/param.pck?withdefaults=1", b"/@SYS/threads.txt")):
        h = one(s, req(i, OP.OPEN_FILE_RO, path))
        assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FILE_NOT_FOUND)
    for i, op in enumerate((OP.CREATE_FILE, OP.REMOVE_FILE, OP.CREATE_DIRECTORY, OP.REMOVE_DIRECTORY,
                            OP.OPEN_FILE_WO, OP.TRUNCATE_FILE, OP.RENAME)):
        h = one(s, req(20 + i, op, b"/log/small.txt"))
        assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FILE_PROTECTED)
    assert one(s, req(30, OP.WRITE_FILE, b"abc")).data[0] == ERR.INVALID_SESSION
    for i, op in enumerate((OP.LIST_DIRECTORY_WITH_TIME, 17, 99, OP.ACK)):
        h = one(s, req(40 + i, op, b"/"))
        assert (h.opcode, h.data[0]) == (OP.NAK, ERR.UNKNOWN_COMMAND)
    h = one(s, req(50, OP.READ_FILE, size=240))
    assert (h.opcode, h.data[0]) == (OP.NAK, ERR.INVALID_DATA_SIZE)


def test_paths_never_leave_a_mapped_directory(tree, tmp_path):
    vfs, logs, _ = tree
    os.symlink(tmp_path / "secret.txt", logs / "link.txt")
    s = FtpServer(vfs)
    for i, p in enumerate((b"/log/../secret.txt", b"log/sub/../../secret.txt", b"/log/link.txt",
                           b"/log/./../../../../etc/passwd")):
        h = one(s, req(i, OP.OPEN_FILE_RO, p))
        assert (h.opcode, h.data[0]) == (OP.NAK, ERR.FILE_NOT_FOUND), p
    entries = one(s, req(9, OP.LIST_DIRECTORY, b"/log")).data
    assert b"link.txt" not in entries and b"big.bin" in entries


def test_crc_of_a_file(tree):
    vfs, _, big = tree
    s = FtpServer(vfs)
    h = one(s, req(1, OP.CALC_FILE_CRC32, b"/log/big.bin"))
    assert h.opcode == OP.ACK and struct.unpack("<I", h.data)[0] == px4_crc_table(big)
    assert one(s, req(2, OP.CALC_FILE_CRC32, b"/log/none")).data[0] == ERR.FILE_NOT_FOUND


def test_crc_of_a_big_file_is_spread_over_pump_calls(tmp_path):
    data = random.Random(8).randbytes(300_000)
    (tmp_path / "big.ulg").write_bytes(data)
    vfs = VirtualFS()
    vfs.add_dir("log", tmp_path)
    s = FtpServer(vfs, crc_bytes_per_call=65536)
    r = req(1, OP.CALC_FILE_CRC32, b"/log/big.ulg")
    assert s.handle(r) == [] and s.busy  # 64 kB done, the rest later
    assert s.handle(r) == []  # the client's retry while it works: nothing new
    out, calls = [], 0
    while s.busy:
        out += s.pump(8)
        calls += 1
    assert calls == 4  # 300 kB in 64 kB steps after the first
    (h,) = [decode_header(p) for p in out]
    assert h.seq == 2 and h.opcode == OP.ACK and struct.unpack("<I", h.data)[0] == px4_crc_table(data)
    assert s.handle(r) == out  # a retry after the answer: the same answer
    s.handle(req(2, OP.CALC_FILE_CRC32, b"/log/big.ulg"))
    assert s.busy
    one(s, req(3, OP.NONE))  # the client moved on: the job is dropped
    assert not s.busy


def test_producers_are_called_at_open_and_a_failing_one_is_contained():
    calls = []

    def produce():
        calls.append(1)
        return b"x" * (len(calls) * 10)

    vfs = VirtualFS()
    vfs.add_bytes("gen.txt", produce)
    vfs.add_bytes("bad.txt", lambda: 1 / 0)
    s = FtpServer(vfs)
    assert struct.unpack("<I", one(s, req(1, OP.OPEN_FILE_RO, b"gen.txt")).data)[0] == 10
    assert len(one(s, req(2, OP.READ_FILE, size=239)).data) == 10  # frozen for the session
    assert one(s, req(3, OP.OPEN_FILE_RO, b"bad.txt", session=1)).data[0] == ERR.FAIL
    listing = one(s, req(4, OP.LIST_DIRECTORY, b"/")).data
    assert b"gen.txt" in listing and b"bad.txt" not in listing


def test_any_input_never_raises(tree):
    vfs, _, _ = tree
    s = FtpServer(vfs)
    rnd = random.Random(11)
    assert s.handle(b"") == [] and s.handle(b"\x01\x02") == []
    for _i in range(3000):
        n = rnd.choice((12, 20, 251, rnd.randrange(0, 300)))
        p = bytearray(rnd.getrandbits(8) for _ in range(n))
        if n >= 4 and rnd.random() < 0.7:
            p[3] = rnd.choice((0, 1, 2, 3, 4, 5, 14, 15, 16))
        out = s.handle(bytes(p), max_replies=5) + s.pump(5)
        for r in out:
            assert len(r) == PAYLOAD_LEN
        if n >= 12 and out:
            assert decode_header(out[0]).seq == (struct.unpack_from("<H", p)[0] + 1) & 0xFFFF


# -- real clients --------------------------------------------------------------------------------
@pytest.fixture
def served(tmp_path):
    data = random.Random(5).randbytes(100_000)
    d = tmp_path / "served"
    d.mkdir()
    (d / "flight.ulg").write_bytes(data)
    (d / "short.txt").write_bytes(b"short\n")
    vfs = VirtualFS()
    vfs.add_dir("log", d)
    vfs.add_bytes("etc/extras/hello.json", b'{"hello": true}\n')
    return vfs, d, data


def test_mavsdk_ftp_plugin_lists_downloads_and_compares(served, tmp_path):
    vfs, d, data = served
    port = free_udp_port()
    with MiniAutopilot(port, vfs=vfs) as ap:
        r = run_mavsdk(port, "ftp-list", "/")
        assert r["ok"], r
        assert sorted(r["entries"]) == [["etc", 2, 0], ["log", 2, 0]]
        r = run_mavsdk(port, "ftp-list", "log")
        assert r["ok"] and sorted(r["entries"]) == [["flight.ulg", 1, 100_000], ["short.txt", 1, 6]], r
        for mode in ("burst", "plain"):
            out = tmp_path / mode
            out.mkdir()  # MAVSDK's burst download does not create it
            r = run_mavsdk(port, "ftp-get", "log/flight.ulg", out, mode)
            assert r["ok"], r
            assert (out / "flight.ulg").read_bytes() == data, mode
        r = run_mavsdk(port, "ftp-same", d / "flight.ulg", "log/flight.ulg")
        assert r["ok"] and r["identical"] is True, r  # MAVSDK's own CRC32 agrees with ours
        other = tmp_path / "other.ulg"
        other.write_bytes(data[:-1] + b"\0")
        r = run_mavsdk(port, "ftp-same", other, "log/flight.ulg")
        assert r["ok"] and r["identical"] is False, r
        (tmp_path / "p").mkdir()
        opens_before = ap.stats_opens()
        r = run_mavsdk(port, "ftp-get", "@PARAM/param.pck", tmp_path / "p", "burst")
        assert not r["ok"] and "FILE_DOES_NOT_EXIST" in r["error"], r
        assert ap.stats_opens() == opens_before + 1  # one NAK, no retries after a timeout
    assert not ap.errors


def test_mavsdk_burst_download_survives_packet_loss(served, tmp_path):
    vfs, _, data = served
    port = free_udp_port()
    with MiniAutopilot(port, vfs=vfs, drop=0.1, seed=3) as ap:
        r = run_mavsdk(port, "ftp-get", "log/flight.ulg", tmp_path, "burst", timeout=120)
        assert r["ok"], r
        assert (tmp_path / "flight.ulg").read_bytes() == data
    assert ap.dropped > 10  # the loss really happened; the client filled the gaps
    assert not ap.errors


@pytest.mark.parametrize("drop", [0.0, pytest.param(0.05, marks=pytest.mark.robust)])
def test_pymavlink_mavftp_lists_gets_and_crcs(served, tmp_path, drop):
    """pymavlink's mavftp (tests/mavftp_client.py, its own process as a ground station is) lists,
    gets the 100 kB file byte for byte (through 5 % loss: make robust), reads a part, CRCs it, and
    gets @PARAM/param.pck answered FileNotFound the first time."""
    import json
    import zlib

    vfs, _, data = served
    port = free_udp_port()
    out = tmp_path / "got.ulg"
    with MiniAutopilot(port, vfs=vfs, drop=drop, seed=9) as ap:
        err = open(tmp_path / "client.err", "w")  # noqa: SIM115 - closed below
        p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("mavftp_client.py")), str(port), str(out)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
                             start_new_session=True)
        try:
            line = p.stdout.readline()
            assert line.startswith("{"), line + (tmp_path / "client.err").read_text()
            r = json.loads(line)
            assert r["list"] == "Success" and r["listing"] == [["flight.ulg", False, 100_000], ["short.txt", False, 6]], r
            assert r["get"] == "Success" and out.read_bytes() == data, r
            assert r["part_crc"] == zlib.crc32(data[50_000:51_000]), r
            ap.drop = 0.0  # single-shot requests (pymavlink does not retry a CRC or a failed open)
            opens_before = ap.stats_opens()
            p.stdin.write("go\n")
            p.stdin.flush()
            r = json.loads(p.stdout.readline())
            want = f"crc: /log/flight.ulg 0x{crc32_px4(data):08x}"
            assert r["crc"] == "Success" and any(want in ln for ln in r["crc_lines"]), r
            assert r["param_pck"] == "FileNotFound", r
            assert ap.stats_opens() == opens_before + 1  # answered the first time: no retried open
            assert p.wait(20) == 0, (tmp_path / "client.err").read_text()
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(5)
            err.close()
    assert not ap.errors


def test_mavproxy_falls_back_from_param_pck_at_once_and_uses_ftp(served, tmp_path):
    vfs, d, data = served
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy not installed")
    port = free_udp_port()
    seen: list[tuple[float, str, bytes]] = []
    ap = MiniAutopilot(port, vfs=vfs)
    orig = ap._on

    def on(m, addr):
        t = m.get_type()
        if t == "FILE_TRANSFER_PROTOCOL":
            p = bytes(m.payload)
            seen.append((time.monotonic(), f"FTP{p[3]}", p[12:12 + p[4]]))
        elif t == "PARAM_REQUEST_LIST":
            seen.append((time.monotonic(), t, b""))
        return orig(m, addr)

    ap._on = on
    out_path = tmp_path / "mavproxy.out"
    with ap, open(out_path, "wb") as out:
        p = subprocess.Popen([sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{port}",
                              f"--state-basedir={tmp_path}"], stdin=subprocess.PIPE, stdout=out,
                             stderr=subprocess.STDOUT, cwd=tmp_path, start_new_session=True)

        def wait_for(text, timeout=20.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if text in out_path.read_text(errors="replace"):
                    return True
                time.sleep(0.1)
            return False

        try:
            assert wait_for("online system 1"), out_path.read_text()
            end = time.monotonic() + 15
            while time.monotonic() < end and not any(s[1] == "PARAM_REQUEST_LIST" for s in seen):
                time.sleep(0.1)
            opens = [s for s in seen if s[1] == "FTP4" and s[2].startswith(b"@PARAM/param.pck")]
            lists = [s for s in seen if s[1] == "PARAM_REQUEST_LIST"]
            assert opens and lists, seen
            # MAVProxy asked once, got FileNotFound and fell back to the PARAM protocol; a server that
            # does not answer makes it retry the open before it gives up
            assert len(opens) == 1 and lists[0][0] > opens[0][0], seen
            p.stdin.write(b"ftp list /log\n")
            p.stdin.flush()
            assert wait_for("flight.ulg\t100000"), out_path.read_text()
            p.stdin.write(b"ftp get /log/flight.ulg got.ulg\n")
            p.stdin.flush()
            assert wait_for("Wrote 100000 bytes to got.ulg", 30), out_path.read_text()
            assert (tmp_path / "got.ulg").read_bytes() == data
            p.stdin.write(b"ftp crc /log/flight.ulg\n")
            p.stdin.flush()
            assert wait_for(f"crc: /log/flight.ulg 0x{crc32_px4(data):08x}"), out_path.read_text()
        finally:
            try:
                p.stdin.close()
            except OSError:
                pass
            p.kill()
            p.wait(5)
    assert not ap.errors
