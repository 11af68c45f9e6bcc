"""Hostile bytes on the ground-station link, in-process: the real GcsServer + Commander (the kinematic
stand-in of tests/gcs_harness.py) over real UDP sockets. Every class of bad input is counted under its
kind, announced once by STATUSTEXT, shows in SYS_STATUS, and never stops the link from answering."""
from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from test_gcs import Bench  # noqa: E402

from bench.fuzz import GCS_CLASSES, Hostile  # noqa: E402
from fc.links.gcs import link as G  # noqa: E402

ML = mavutil.mavlink


@pytest.fixture
def bench():
    b = Bench()
    b.run(0.5)
    yield b
    b.close()


def blast(port: int, datagrams, sock=None):
    s = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for d in datagrams:
        s.sendto(d, ("127.0.0.1", port))
    if sock is None:
        s.close()


def texts(msgs):
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


EXPECTED_KIND = {"garbage": "garbage", "truncated": "truncated", "bad_crc": "bad_crc", "mavlink1": "mavlink1",
                 "wrong_length": "bad_length", "unknown_id": "unknown_id", "oversize": "oversize",
                 "foreign_target": "foreign_target"}


@pytest.mark.parametrize("cls", sorted(EXPECTED_KIND))
def test_each_kind_is_counted_and_told_once(bench, cls):
    h = Hostile(seed=11)
    port = bench.h.gcs.ports[0]
    blast(port, [h.make(cls) for _ in range(40)])
    msgs = bench.run(0.7)  # SYS_STATUS at 2 Hz: at least one after the burst
    g = bench.h.gcs
    kind = EXPECTED_KIND[cls]
    assert g.errors[kind] > 0, g.errors
    what = G.RX_KINDS[kind][0]
    told = [t for t in texts(msgs) if what in t]
    assert len(told) == 1, texts(msgs)  # the first of its kind only
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0).result == 0  # still answering
    if G.RX_KINDS[kind][1]:  # errors_comm counts them; drop_rate_comm is the share since the last SYS_STATUS
        st = [m for m in msgs if m.get_type() == "SYS_STATUS" and m.errors_comm > 0]
        assert st and st[-1].errors_comm >= g.errors[kind] and max(m.drop_rate_comm for m in st) > 0


def test_truncated_frame_does_not_swallow_the_next_datagram(bench):
    port = bench.h.gcs.ports[0]
    mav = bench.mav
    good = mav.command_long_encode(1, 1, ML.MAV_CMD_DO_GRIPPER, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        for _ in range(5):
            s.sendto(good[:9], ("127.0.0.1", port))  # a frame cut after its header
            s.sendto(good, ("127.0.0.1", port))  # the next datagram, whole
        bench.run(0.3)
    assert bench.h.gcs.errors["truncated"] >= 5
    # each whole datagram was a command on its own: five acks went back to that socket's address
    assert bench.h.gcs.stats["rx_packets"] >= 5


def test_flood_is_rate_limited_and_the_loop_bounded(bench):
    g = bench.h.gcs
    port = g.ports[0]
    h = Hostile(seed=2)
    blast(port, [h.flood() for _ in range(3000)])
    # one poll handles at most POLL_MAX_DATAGRAMS: the rest waits in the socket for the next call
    n_before = g.rx_datagrams
    g.poll(bench.h.now_us)
    assert 0 < g.rx_datagrams - n_before <= G.POLL_MAX_DATAGRAMS
    bench.run(3.0)
    assert g.errors["flood"] > 0  # over FLOOD_BURST at once: dropped and counted
    assert bench.command(ML.MAV_CMD_DO_GRIPPER, 1, 0).result == 0
    st = bench.wait("SYS_STATUS", lambda m: m.errors_count3 > 0, 2.0)
    assert st is not None


def test_param_list_from_the_same_address_after_the_last_one_is_served(bench):
    """A new client on the same address (back-to-back `mavtool param list` runs listen on the same
    port) asking after the previous list ended, and after LIST_HOLDOFF_S, gets the whole list."""
    import time

    from fc.links.gcs.params import LIST_HOLDOFF_S

    for _ in range(2):
        bench.mav.param_request_list_send(1, 1)
        msgs = bench.run(1.0)
        assert sum(1 for m in msgs if m.get_type() == "PARAM_VALUE") == len(bench.h.store)
        time.sleep(LIST_HOLDOFF_S + 0.05)


def test_param_list_requests_are_not_an_amplifier(bench):
    for _ in range(20):
        bench.mav.param_request_list_send(1, 1)
    msgs = bench.run(1.0)
    n = sum(1 for m in msgs if m.get_type() == "PARAM_VALUE")
    assert n == len(bench.h.store)  # answered once, not twenty times
    assert bench.h.gcs.errors["flood"] >= 19


def test_junk_senders_do_not_become_telemetry_peers(bench):
    g = bench.h.gcs
    port = g.ports[0]
    h = Hostile(seed=4)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(30)]
    try:
        for s in socks:
            blast(port, [h.garbage(), h.bad_crc(), h.truncated()], s)
        bench.run(0.3)
        link = g.links[0]
        junk = {s.getsockname() for s in socks}
        assert not junk & set(link.peers)  # only senders of messages that parsed are answered
    finally:
        for s in socks:
            s.close()


def test_every_class_together_then_a_command(bench):
    h = Hostile(seed=5)
    port = bench.h.gcs.ports[0]
    c = bench.c
    mode0, armed0 = c.mode, c.armed
    for _ in range(5):
        blast(port, [h.make(cls) for cls in GCS_CLASSES for _ in range(20)])
        bench.run(0.2)
    assert c.mode == mode0 and c.armed == armed0  # nothing hostile was obeyed
    assert bench.command(ML.MAV_CMD_REQUEST_MESSAGE, 148).result == 0
    assert sum(bench.h.gcs.errors.values()) > 100
