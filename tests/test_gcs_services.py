"""The file services as wired into the GCS link (fc/links/gcs/services.py), in-process: the real
GcsServer + Commander on the kinematic stand-in (tests/gcs_harness.py), a pymavlink client over real
UDP. Per peer FTP and log servers, their budgets, COMPONENT_METADATA, the fast framing of the bulk
messages. The real processes with MAVSDK: tests/test_services_sitl.py."""
from __future__ import annotations

import os
import select
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from conftest import free_port  # noqa: E402
from gcs_harness import KinematicCore, make_store  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from fc.commander import Commander  # noqa: E402
from fc.links.ftp import VirtualFS  # noqa: E402
from fc.links.gcs import GcsServer  # noqa: E402
from fc.links.gcs import services as S  # noqa: E402
from fc.param_metadata import ComponentMetadata, register_component_metadata_decoder  # noqa: E402

ML = mavutil.mavlink


class Bench:
    def __init__(self, tmp_path, log_bytes: int = 20_000):
        self.logs = tmp_path / "logs"
        self.logs.mkdir()
        self.data = os.urandom(log_bytes)
        (self.logs / "2024-05-01_10-00-00_flight1.ulg").write_bytes(self.data)
        store = make_store()
        self.core = KinematicCore(store)
        self.commander = Commander(store, self.core)
        vfs = VirtualFS()
        vfs.add_dir("log", self.logs)
        self.meta = ComponentMetadata([store.definition(n) for n in store.names()])
        self.meta.install(vfs)
        port = free_port()
        self.client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                                 source_component=190, dialect="common")
        host = S.GcsHost(vfs=vfs, metadata=self.meta, log_dir=self.logs)
        self.gcs = GcsServer([("127.0.0.1", port)], self.commander, store, self.core, host=host)
        self.now_us = 0
        self.tick()  # the first heartbeat: the client learns our address
        assert self.recv("HEARTBEAT") is not None

    def tick(self) -> None:
        self.now_us += 4000
        self.gcs.tick(self.now_us)

    def poll(self) -> None:
        r, _, _ = select.select(self.gcs.fileno(), [], [], 0.2)
        if r:
            self.gcs.poll(self.now_us)

    def recv(self, mtype=None, timeout: float = 1.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.client.recv_match(type=mtype, blocking=True, timeout=0.05)
            if m is not None and m.get_type() != "BAD_DATA":
                return m
        return None

    def drain(self, mtype) -> list:
        out = []
        while (m := self.recv(mtype, 0.05)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        self.gcs.close()
        self.client.close()


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    yield b
    b.close()


def test_bulk_frames_are_pymavlinks_byte_for_byte():
    a, b = ML.MAVLink(None, 7, 1), ML.MAVLink(None, 7, 1)
    for k in range(200):
        d = os.urandom(90) if k % 3 else bytes(90)
        m = ML.MAVLink_log_data_message(3, k * 90, k % 91, d)
        want = m.pack(a)
        a.seq = (a.seq + 1) % 256
        assert S.frame_v2(b, S._LOG_DATA_ID, S._LOG_DATA_EXTRA, S._LOG_DATA.pack(m.ofs, m.id, m.count, d)) == want
        pl = os.urandom(251) if k % 2 else bytes(251)
        want = ML.MAVLink_file_transfer_protocol_message(0, 255, 190, pl).pack(a)
        a.seq = (a.seq + 1) % 256
        assert S.frame_v2(b, S._FTP_ID, S._FTP_EXTRA, S._FTP.pack(0, 255, 190, pl)) == want
    assert a.seq == b.seq


def test_log_download_is_budgeted_per_call_and_whole(bench):
    b = bench
    b.client.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    b.poll()
    e = b.recv("LOG_ENTRY")
    assert e is not None and (e.id, e.num_logs, e.size) == (0, 1, len(b.data))
    b.client.mav.log_request_data_send(1, 1, 0, 0, 0xFFFFFFFF)
    b.poll()
    first = b.drain("LOG_DATA")
    assert len(first) == S.LOG_BUDGET  # the answer to the request: one budget, the rest from the ticks
    got = {m.ofs: bytes(m.data[:m.count]) for m in first}
    per_tick = []
    for _ in range(2000):
        if not b.gcs.services.active:
            break
        b.tick()
        got_now = b.drain("LOG_DATA")
        per_tick.append(len(got_now))
        got.update({m.ofs: bytes(m.data[:m.count]) for m in got_now})
        time.sleep(0.002)  # wall time: the 10 % share refills
    assert not b.gcs.services.active
    assert max(per_tick) <= S.LOG_BUDGET
    assert b"".join(got[k] for k in sorted(got)) == b.data


def test_component_metadata_ftp_and_mavproxys_param_pck(bench):
    b = bench
    register_component_metadata_decoder()
    b.client.mav.command_long_send(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, 397, 0, 0, 0, 0, 0, 0)
    b.poll()
    ack = b.recv("COMMAND_ACK")
    meta = b.recv("COMPONENT_METADATA")
    assert ack.result == ML.MAV_RESULT_ACCEPTED and meta is not None
    assert meta.uri.rstrip(b"\0").decode() == b.meta.uri and meta.file_crc == b.meta.file_crc

    def ftp(seq: int, session: int, op: int, path: bytes = b"", offset: int = 0):
        req = struct.pack("<HBBBBBBI", seq, session, op, len(path), 0, 0, 0, offset) + path
        b.client.mav.file_transfer_protocol_send(0, 1, 1, req.ljust(251, b"\0"))
        b.poll()
        m = b.recv("FILE_TRANSFER_PROTOCOL")
        assert m is not None and (m.target_system, m.target_component) == (255, 190)
        return bytes(m.payload)

    r = ftp(1, 0, 4, b"/etc/extras/parameters.json")  # OpenFileRO
    assert r[3] == 128 and struct.unpack("<I", r[12:16])[0] == len(b.meta.parameters_json)
    r = ftp(2, 0, 5, offset=0)  # ReadFile: the JSON's first bytes
    assert r[3] == 128 and r[12:12 + r[4]] == b.meta.parameters_json[:r[4]]
    t0 = time.monotonic()
    r = ftp(3, 1, 4, b"@PARAM/param.pck")
    assert r[3] == 129 and r[12] == 10 and time.monotonic() - t0 < 0.3  # NAK FileNotFound, at once
    r = ftp(4, 0, 3, b"/log")  # ListDirectory: the --log-dir files
    assert b"2024-05-01_10-00-00_flight1.ulg" in r[12:12 + r[4]]
    caps = b.gcs.streams.autopilot_version(b.gcs.links[0]).capabilities
    assert caps & ML.MAV_PROTOCOL_CAPABILITY_FTP


def test_a_dropped_peer_and_a_reboot_close_the_transfers(bench):
    b = bench
    b.client.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    b.poll()
    b.client.mav.log_request_data_send(1, 1, 0, 0, 0xFFFFFFFF)
    b.poll()
    link = b.gcs.links[0]
    peer = next(iter(link.peers.values()))
    assert peer.logs is not None and peer.logs.busy and b.gcs.services.active
    b.gcs.rebind(b.commander, b.core)  # what the daemon does after MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
    assert peer.logs is None and not b.gcs.services.active
    b.client.mav.log_request_list_send(1, 1, 0, 0xFFFF)
    b.poll()
    assert peer.logs is not None
    now = time.monotonic()
    for k in range(16):  # MAX_PEERS others: the quietest (ours) is dropped, its services closed
        link.peer(("127.0.0.9", 1000 + k), now + 1 + k)
    assert peer.addr not in link.peers and peer.logs is None


def test_the_transfers_take_at_most_their_share_of_the_wall_clock(tmp_path):
    """The pacing's accounting on its own clock (wall-time figures belong to python -m bench.services):
    every packet a transfer sends costs PKT_S of this clock, every tick outside the transfers STEP_S;
    the transfers then take at most SHARE of it, plus one tick's budget and one call's overrun, and
    they do take their share (the share, not the file, sets the pace)."""
    PKT_S, STEP_S = 25e-6, 100e-6
    b = Bench(tmp_path, log_bytes=4 << 20)
    try:
        b.client.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        b.poll()
        b.client.mav.log_request_data_send(1, 1, 0, 0, 0xFFFFFFFF)
        b.poll()
        sv, stats, outside = b.gcs.services, b.gcs.stats, [0.0]
        sv.clock = lambda: outside[0] + PKT_S * stats["tx_packets"]
        sv._last, sv._credit, sv.pump_s = sv.clock(), 0.0, 0.0
        t0, longest = sv.clock(), 0.0
        for _ in range(5000):
            outside[0] += STEP_S
            before = sv.pump_s
            b.tick()
            longest = max(longest, sv.pump_s - before)
        wall = sv.clock() - t0
        assert sv.active, "the download ended: the file, not the share, set the pace"
        assert longest <= S.LOG_BUDGET * PKT_S + 1e-12, longest  # one call: at most its packet budget
        assert sv.pump_s <= S.SHARE * wall + S.TICK_BUDGET_S + longest, (sv.pump_s, wall, longest)
        assert sv.pump_s >= 0.9 * S.SHARE * wall - S.TICK_BUDGET_S, (sv.pump_s, wall)  # ... and used it
    finally:
        b.close()
