"""A tiny UDP MAVLink 2 autopilot for testing the GCS service modules against real clients (MAVSDK,
pymavlink's mavftp) without the whole fc: HEARTBEAT (PX4, quadrotor) at 1 Hz, COMMAND_ACK for every
command, AUTOPILOT_VERSION and COMPONENT_METADATA on REQUEST_MESSAGE, and the services under test:

- FILE_TRANSFER_PROTOCOL -> ``fc.links.ftp.FtpServer`` (one per peer), bursts pumped every loop
- LOG_* -> ``fc.links.logdl.LogServer`` (one per peer), streams pumped every loop
- REQUEST_MESSAGE 397 -> ``fc.param_metadata.ComponentMetadata.message``

It wires them exactly as the GCS server is meant to (docs/GCS-SERVICES.md, "Wiring"): per-peer
service objects, replies addressed to the requester, ``max_replies`` per call. ``drop`` drops that
share of outgoing FTP / LOG_DATA packets (seeded) to exercise the clients' retries.
"""
from __future__ import annotations

import os
import random
import select
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc.links.ftp import FtpServer, VirtualFS  # noqa: E402
from fc.links.logdl import LogServer  # noqa: E402


class MiniAutopilot:
    def __init__(self, client_port: int, *, vfs: VirtualFS | None = None, log_dir=None, metadata=None,
                 sysid: int = 1, compid: int = 1, budget: int = 20, drop: float = 0.0, seed: int = 1,
                 active_log=None, ftp_kwargs: dict | None = None):
        self.client = ("127.0.0.1", client_port)
        self.vfs = vfs or VirtualFS()
        self.log_dir = log_dir
        self.metadata = metadata
        self.sysid, self.compid = sysid, compid
        self.budget = budget
        self.drop = drop
        self.rng = random.Random(seed)
        self.active_log = active_log
        self.ftp_kwargs = ftp_kwargs or {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.peers: dict[tuple, dict] = {}  # addr -> {"sysid", "compid", "ftp", "log", "parser"}
        self.seen: list[str] = []  # message types received
        self.commands: list[tuple[int, float]] = []
        self.dropped = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-autopilot", daemon=True)

    # -- lifecycle
    def start(self) -> MiniAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for p in self.peers.values():
            p["ftp"].close()
            p["log"].close()
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def stats_opens(self) -> int:
        """OpenFileRO requests handled so far (all peers; the FTP servers' own count)."""
        return sum(p["ftp"].stats.get("opens", 0) for p in self.peers.values())

    # -- sending
    def _send(self, msg, addr, droppable: bool = False) -> None:
        if droppable and self.drop > 0 and self.rng.random() < self.drop:
            self.dropped += 1
            return
        try:
            self.sock.sendto(msg.pack(self.enc), addr)
        except OSError as exc:
            self.errors.append(repr(exc))

    def _heartbeat(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4 << 16 | 3 << 24,
                                               mavlink.MAV_STATE_STANDBY, 3)
        dests = {self.client, *self.peers}
        for a in dests:
            self._send(hb, a)

    def _peer(self, addr, msg) -> dict:
        p = self.peers.get(addr)
        if p is None:
            p = self.peers[addr] = {
                "ftp": FtpServer(self.vfs, **self.ftp_kwargs),
                "log": LogServer(self.log_dir, active_file=self.active_log),
                "parser": mavlink.MAVLink(None),
            }
        p["sysid"], p["compid"] = msg.get_srcSystem(), msg.get_srcComponent()
        return p

    # -- the loop
    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._heartbeat()
                next_hb = now + 1.0
            r, _, _ = select.select([self.sock], [], [], 0.002)
            if r:
                try:
                    data, addr = self.sock.recvfrom(4096)
                except OSError:
                    continue
                parser = self.peers[addr]["parser"] if addr in self.peers else mavlink.MAVLink(None)
                try:
                    msgs = parser.parse_buffer(data) or []
                except mavlink.MAVError as exc:
                    self.errors.append(repr(exc))
                    msgs = []
                for m in msgs:
                    try:
                        self._on(m, addr)
                    except Exception as exc:  # noqa: BLE001 - recorded for the test to assert on
                        self.errors.append(f"{m.get_type()}: {exc!r}")
            for addr, p in list(self.peers.items()):
                if p["ftp"].busy:
                    for pl in p["ftp"].pump(self.budget):
                        self._send(mavlink.MAVLink_file_transfer_protocol_message(0, p["sysid"], p["compid"], pl),
                                   addr, droppable=True)
                if p["log"].busy:
                    for m in p["log"].pump(self.budget):
                        self._send(m, addr, droppable=m.get_type() == "LOG_DATA")

    def _on(self, m, addr) -> None:
        t = m.get_type()
        self.seen.append(t)
        if t == "BAD_DATA":
            return
        p = self._peer(addr, m)
        if t == "FILE_TRANSFER_PROTOCOL":
            if m.target_system not in (0, self.sysid):
                return
            for pl in p["ftp"].handle(bytes(m.payload), self.budget):
                self._send(mavlink.MAVLink_file_transfer_protocol_message(0, p["sysid"], p["compid"], pl),
                           addr, droppable=True)
        elif t in ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE"):
            for r in p["log"].handle(m, self.budget):
                self._send(r, addr, droppable=r.get_type() == "LOG_DATA")
        elif t == "COMMAND_LONG":
            if m.target_system not in (0, self.sysid) or m.target_component not in (0, self.compid):
                return
            self.commands.append((m.command, m.param1))
            self._command(m, p, addr)

    def _ack(self, m, p, addr, result) -> None:
        self._send(mavlink.MAVLink_command_ack_message(m.command, result, 0, 0, p["sysid"], p["compid"]), addr)

    def _command(self, m, p, addr) -> None:
        A = mavlink
        if m.command == A.MAV_CMD_REQUEST_MESSAGE:
            mid = int(m.param1)
            if mid == 397 and self.metadata is not None:
                self._ack(m, p, addr, A.MAV_RESULT_ACCEPTED)
                self._send(self.metadata.message(int(time.monotonic() * 1000) & 0xFFFFFFFF), addr)
                return
            if mid == A.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(m, p, addr, A.MAV_RESULT_ACCEPTED)
                self._send(self._autopilot_version(), addr)
                return
            self._ack(m, p, addr, A.MAV_RESULT_UNSUPPORTED)
            return
        if m.command == A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(m, p, addr, A.MAV_RESULT_ACCEPTED)
            self._send(self._autopilot_version(), addr)
            return
        self._ack(m, p, addr, A.MAV_RESULT_UNSUPPORTED)

    @staticmethod
    def _autopilot_version():
        A = mavlink
        caps = (A.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | A.MAV_PROTOCOL_CAPABILITY_FTP
                | A.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | A.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        return A.MAVLink_autopilot_version_message(caps, (1 << 24) | (15 << 16) | 255, 0, 0, 0,
                                                   [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18)


# -- running the MAVSDK client ---------------------------------------------------------------------
def run_mavsdk(port: int, job: str, *args: str, timeout: float = 90.0, home=None) -> dict:
    """Run tests/mavsdk_services_client.py JOB in a subprocess with a hard timeout; its JSON result.
    ``home``: a directory for HOME / XDG_CACHE_HOME (MAVSDK caches component metadata there)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).with_name("mavsdk_services_client.py")
    env = dict(os.environ)
    if home is not None:
        env["HOME"] = str(home)
        env["XDG_CACHE_HOME"] = str(Path(home) / ".cache")
    try:
        r = subprocess.run([sys.executable, str(script), str(port), job, *map(str, args)], capture_output=True,
                           text=True, timeout=timeout, env=env, start_new_session=True)
    except subprocess.TimeoutExpired as exc:  # run() has killed it
        return {"ok": False, "error": f"MAVSDK client timed out after {timeout} s", "stderr": str(exc.stderr)[-2000:]}
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        return {"ok": False, "error": f"no result (rc {r.returncode})", "stderr": r.stderr[-3000:]}
    out = json.loads(lines[-1])
    out["stderr"] = r.stderr[-3000:]
    return out


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
