"""MAVLink 2 signing per ground-station link: off by default; with a key, unsigned / badly signed /
replayed messages are ignored and counted while telemetry keeps flowing (signed); SETUP_SIGNING only
on a signed link or one started to accept it. In-process (the real GcsServer over UDP) and once
through the real `fc --sitl --gcs ... --signing-key FILE`."""
from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")
from conftest import free_port  # noqa: E402
from gcs_harness import Harness  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from test_gcs import Bench  # noqa: E402

from fc import signing as SG  # noqa: E402

ML = mavutil.mavlink
KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


class SignedBench(Bench):
    """Bench whose one GCS link has a LinkSigning (key None: unsigned but maybe accepting setup)."""

    def __init__(self, key=KEY, accept_setup=False, path=None, client_key=None):
        self.ports = [free_port()]
        self.clients = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.ports[0]}", source_system=255,
                                                   source_component=190, dialect="common")]
        if client_key is not None:
            self.clients[0].setup_signing(client_key, sign_outgoing=True)
        self.signing = SG.LinkSigning(key, link_id=0, path=path, accept_setup=accept_setup)
        self.h = Harness([SG.SignedEndpoint(("127.0.0.1", self.ports[0]), self.signing)])
        self.inbox = [[]]
        self.cursor = [0]


def sender(port):
    """A second pymavlink ground station that talks *to* the fc's socket (udpout), unsigned."""
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190,
                                   dialect="common")
    return c


def fc_port(b: Bench) -> int:
    return b.h.gcs.ports[0]


def raw_cmd(cmd=ML.MAV_CMD_DO_GRIPPER, *p, sysid=255):
    e = mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    q = [float(v) for v in p] + [0.0] * (7 - len(p))
    return bytes(e.command_long_encode(1, 1, cmd, 0, *q).pack(e))


def send(port, data, sock=None):
    s = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.sendto(data, ("127.0.0.1", port))
    return s


def acks(msgs, cmd):
    return [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]


# --- key files ------------------------------------------------------------------------------------------
def test_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hx = tmp_path / "hex.key"
    hx.write_text(KEY.hex().upper() + "\n")
    assert SG.load_key(str(raw)) == (KEY, False)
    assert SG.load_key(str(hx)) == (KEY, True)
    bad = tmp_path / "bad.key"
    bad.write_text("abc")
    with pytest.raises(SG.SigningError, match="32 raw bytes or 64 hex digits"):
        SG.load_key(str(bad))
    with pytest.raises(SG.SigningError, match="not found"):
        SG.load_key(str(tmp_path / "none.key"))


# --- off by default -------------------------------------------------------------------------------------
def test_signing_is_off_by_default_and_signed_messages_are_still_accepted():
    b = Bench()
    try:
        b.run(0.3)
        assert b.command(ML.MAV_CMD_DO_GRIPPER, 1, 0).result == 0  # unsigned: fine
        signed = SG.sign_frame(raw_cmd(ML.MAV_CMD_DO_GRIPPER, 1, 1), OTHER, 0, SG.now_timestamp())
        s = send(fc_port(b), signed)
        s.close()
        b.run(0.2)
        assert b.c.gripper == -1.0  # a signed command on an unsigned link is obeyed (MAVProxy after 'signing setup')
    finally:
        b.close()


# --- a signed link ----------------------------------------------------------------------------------------
def test_unsigned_commands_ignored_telemetry_keeps_flowing_signed():
    b = SignedBench()
    try:
        msgs = b.run(1.2)
        hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert hb and all(m.get_msgbuf()[2] & 1 for m in hb)  # telemetry flows, signed
        b.mav.command_long_send(1, 1, ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        msgs = b.run(0.5)
        assert not acks(msgs, ML.MAV_CMD_COMPONENT_ARM_DISARM) and not b.c.armed  # ignored
        g = b.h.gcs
        assert g.errors["unsigned"] >= 1
        assert any("unsigned message on a signed link" in m.text for m in msgs if m.get_type() == "STATUSTEXT")
        st = [m for m in b.run(1.0) if m.get_type() == "SYS_STATUS"]
        assert st and st[-1].errors_count1 >= 1 and st[-1].errors_comm >= 1
    finally:
        b.close()


def test_signed_commands_are_accepted():
    b = SignedBench(client_key=KEY)
    try:
        b.run(0.5)
        ack = b.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == 0 and b.c.armed
        assert b.signing.counts["ok"] >= 1
    finally:
        b.close()


def test_wrong_key_and_replay_rejected():
    b = SignedBench()
    try:
        b.run(0.3)
        port = fc_port(b)
        s = send(port, SG.sign_frame(raw_cmd(ML.MAV_CMD_DO_GRIPPER, 1, 0), OTHER, 0, SG.now_timestamp()))
        b.run(0.2)
        assert b.h.gcs.errors["bad_signature"] == 1 and b.c.gripper == 0.0
        genuine = SG.sign_frame(raw_cmd(ML.MAV_CMD_DO_GRIPPER, 1, 0), KEY, 0, SG.now_timestamp())
        send(port, genuine, s)
        b.run(0.2)
        assert b.c.gripper == 1.0  # the genuine one
        b.c.gripper = 0.0
        send(port, genuine, s)  # replayed from the same address ...
        other = send(port, genuine)  # ... and from another one
        b.run(0.2)
        assert b.h.gcs.errors["replay"] == 2 and b.c.gripper == 0.0
        s.close()
        other.close()
    finally:
        b.close()


def test_forged_future_timestamp_does_not_lock_out_the_key_holder():
    """pymavlink's own check would store the forged timestamp before looking at the signature."""
    b = SignedBench()
    try:
        b.run(0.3)
        port = fc_port(b)
        forged = SG.sign_frame(raw_cmd(ML.MAV_CMD_DO_GRIPPER, 1, 1), OTHER, 0, SG.now_timestamp() + 10 ** 12)
        s = send(port, forged)
        genuine = SG.sign_frame(raw_cmd(ML.MAV_CMD_DO_GRIPPER, 1, 0), KEY, 0, SG.now_timestamp())
        send(port, genuine, s)
        b.run(0.2)
        assert b.c.gripper == 1.0
        s.close()
    finally:
        b.close()


def test_unsigned_heartbeat_is_presence_only_and_radio_status_allowed():
    b = SignedBench()
    try:
        b.run(0.3)
        watcher = sender(fc_port(b))  # e.g. MAVSDK, which cannot sign
        for _ in range(3):
            watcher.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            watcher.mav.radio_status_send(200, 180, 90, 10, 10, 0, 0)
            b.run(0.4)
        got = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end and len(got) < 5:
            b.run(0.1)
            m = watcher.recv_match(blocking=False)
            if m is not None and m.get_type() != "BAD_DATA":
                got.append(m.get_type())
        assert got  # it receives telemetry ...
        assert b.c._last_gcs_hb_wall is None  # ... but is no ground station for the link-loss failsafe
        assert b.signing.counts["presence"] >= 3 and b.signing.counts["allowed"] >= 3
        assert b.h.gcs.errors["unsigned"] == 0
        watcher.close()
    finally:
        b.close()


# --- SETUP_SIGNING ---------------------------------------------------------------------------------------
def setup_signing(b: Bench, key: bytes, ts: int = 0, sign_with: bytes | None = None):
    e = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytes(e.setup_signing_encode(1, 1, list(key), ts or SG.now_timestamp()).pack(e))
    if sign_with is not None:
        frame = SG.sign_frame(frame, sign_with, 0, SG.now_timestamp())
    send(fc_port(b), frame).close()
    return b.run(0.3)


def test_setup_signing_refused_on_a_plain_link():
    b = SignedBench(key=None)  # unsigned, not accepting setup
    try:
        b.run(0.3)
        msgs = setup_signing(b, OTHER)
        assert not b.signing.enabled
        assert any("SETUP_SIGNING refused" in m.text for m in msgs if m.get_type() == "STATUSTEXT")
    finally:
        b.close()


def test_setup_signing_on_a_provisioning_link_then_enforced_and_saved(tmp_path):
    path = tmp_path / "link.key"
    b = SignedBench(key=None, accept_setup=True, path=str(path))
    try:
        b.run(0.3)
        setup_signing(b, OTHER)
        assert b.signing.enabled and b.signing.key == OTHER
        assert SG.load_key(str(path))[0] == OTHER  # written back to the link's key file
        msgs = b.run(0.2)
        b.mav.command_long_send(1, 1, ML.MAV_CMD_DO_GRIPPER, 0, 1, 0, 0, 0, 0, 0, 0)
        msgs = b.run(0.3)
        assert not acks(msgs, ML.MAV_CMD_DO_GRIPPER)  # unsigned now ignored
        # an all-zero key with a timestamp is no key: refused
        setup_signing(b, bytes(32), ts=12345, sign_with=OTHER)
        assert b.signing.key == OTHER
        # a zero key with timestamp 0, signed with the current one, turns signing off again
        e = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        zero = bytes(e.setup_signing_encode(1, 1, [0] * 32, 0).pack(e))
        send(fc_port(b), SG.sign_frame(zero, OTHER, 0, SG.now_timestamp())).close()
        b.run(0.3)
        assert not b.signing.enabled
    finally:
        b.close()


def test_setup_signing_on_a_signed_link_must_be_signed():
    b = SignedBench()
    try:
        b.run(0.3)
        setup_signing(b, OTHER)  # unsigned: ignored (counted)
        assert b.signing.key == KEY and b.h.gcs.errors["unsigned"] >= 1
        setup_signing(b, OTHER, sign_with=KEY)
        assert b.signing.key == OTHER
    finally:
        b.close()


# --- the real daemon --------------------------------------------------------------------------------------
def test_fc_sitl_signing_key_option(sitl, tmp_path, gcs_client):
    keyfile = tmp_path / "gcs.key"
    keyfile.write_text(KEY.hex() + "\n")
    s = sitl(duration=60.0, fc_args=["--signing-key", str(keyfile), "--quiet"])
    c = s.gcs
    assert c.recv_match("ATTITUDE", timeout=5.0) is not None  # telemetry flows to a client without the key
    ack = c.command_long(ML.MAV_CMD_DO_GRIPPER, 1, 0, timeout=1.5)
    assert ack is None  # unsigned: not answered
    c.conn.setup_signing(KEY, sign_outgoing=True)
    ack = c.command_long(ML.MAV_CMD_DO_GRIPPER, 1, 0, timeout=3.0)
    assert ack is not None and ack.result == 0
    assert "unsigned message on a signed link" in " ".join(c.statustext)
