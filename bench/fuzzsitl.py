"""The hostile-packet campaign against a FLYING `fc --sitl` (real `sim-bridge` + real `fc`, lockstep
over UDP), shared by `make robust` (bench/robust.py, 100 000 packets) and tests/test_robust_fuzz.py
(a few thousand, through the conftest fixtures).

``FuzzTarget`` knows where to send: the fc's ground-station socket (learnt from the telemetry it
sends), its HIL socket (from sim-bridge's "fc connected from" line), the simulator's own address (to
forge it with ``bench.fuzz.RawSpoofer`` when the process may), and optionally a second, signed
ground-station link. ``fuzz()`` sends ``n`` datagrams spread evenly over the classes, paced, while a
callback keeps the ground-station client reading; it returns what was sent per class.
"""
from __future__ import annotations

import re
import socket
import time
from dataclasses import dataclass, field

from bench.fuzz import GCS_CLASSES, HIL_CLASSES, SIGNED_CLASSES, SPOOFABLE, Hostile, RawSpoofer, raw_spoofing_available

POOL = 12  # fuzzing peers (the fc keeps 16 per link)
FLOOD_BURST = 32  # the flood classes send bursts from one peer (far over the fc's per-peer limit)
FC_CONNECTED = re.compile(r"fc connected from udp:([\d.]+):(\d+)")
SIM_DONE = re.compile(r"done: t=([\d.]+) s, (\d+) steps .*resends (\d+), stale replies (\d+), ignored packets (\d+), "
                      r"bad packets (\d+)")


@dataclass
class FuzzTarget:
    gcs: tuple  # the fc's ground-station socket (host, port)
    hil: tuple  # the fc's HIL socket
    sim: tuple  # the simulator's HIL address (what the fc accepts HIL datagrams from)
    signed_gcs: tuple | None = None  # the fc's socket of a --signing-key link, if any
    signed_key: bytes | None = None


@dataclass
class FuzzResult:
    sent: dict = field(default_factory=dict)  # class -> datagrams sent
    wall_s: float = 0.0
    spoofing: bool = False

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def fc_hil_address(sim_stdout: str) -> tuple | None:
    m = FC_CONNECTED.search(sim_stdout)
    return (m.group(1), int(m.group(2))) if m else None


def sim_done(sim_stdout: str) -> dict | None:
    m = SIM_DONE.search(sim_stdout)
    if not m:
        return None
    return {"t": float(m.group(1)), "steps": int(m.group(2)), "resends": int(m.group(3)),
            "stale": int(m.group(4)), "ignored": int(m.group(5)), "bad": int(m.group(6))}


def udp_drops(port: int) -> int | None:
    """The kernel's drop counter of the UDP socket bound to ``port`` (Linux /proc/net/udp)."""
    try:
        with open("/proc/net/udp") as f:
            lines = f.read().splitlines()[1:]
    except OSError:
        return None
    total = None
    for ln in lines:
        parts = ln.split()
        if len(parts) > 12 and int(parts[1].split(":")[1], 16) == port:
            total = (total or 0) + int(parts[-1])
    return total


def classes(target: FuzzTarget, spoof: bool) -> list[tuple[str, str]]:
    """(class, route) pairs: route 'gcs', 'hil' (from this process's address), 'spoof' (forged
    simulator address) or 'signed'."""
    out = [(c, "gcs") for c in GCS_CLASSES] + [(c, "hil") for c in HIL_CLASSES]
    if spoof:
        out += [(c, "spoof") for c in SPOOFABLE]
    if target.signed_gcs is not None:
        out += [(c, "signed") for c in SIGNED_CLASSES]
    return out


def fuzz(target: FuzzTarget, n: int, seed: int = 1, rate: float = 8000.0, pump=None, spoof: bool | None = None,
         batch: int = 100) -> FuzzResult:
    """Send ``n`` hostile datagrams, spread evenly over the classes, at about ``rate`` a second;
    ``pump()`` is called between batches (keep the ground-station client reading)."""
    h = Hostile(seed)
    res = FuzzResult()
    spoofer = None
    if spoof is None:
        spoof = raw_spoofing_available()
    if spoof:
        try:
            spoofer = RawSpoofer(target.sim, target.hil)
        except OSError:
            spoofer = None
    res.spoofing = spoofer is not None
    routes = classes(target, spoofer is not None)
    # the classes that must reach the handlers come from a pool of peers, each under the fc's
    # per-peer rate limit (FLOOD_RATE); only the flood class comes from one peer, far over it
    pool = []
    for _ in range(POOL):
        p = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        p.bind(("127.0.0.1", 0))
        pool.append(p)
    sock = pool[0]
    flood_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # floods come from one peer
    flood_sock.bind(("127.0.0.1", 0))
    captured = None
    if target.signed_gcs is not None and target.signed_key is not None:
        from pymavlink.dialects.v20 import common as mavlink

        from fc.signing import now_timestamp, sign_frame

        e = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        frame = bytes(e.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(e))
        captured = sign_frame(frame, target.signed_key, 0, now_timestamp())
        sock.sendto(captured, target.signed_gcs)  # once genuinely (answered); every later copy is a replay
    t0 = time.perf_counter()
    k = j = 0
    turns: dict = {}
    try:
        while k < n:
            for _ in range(batch):
                if k >= n:
                    break
                cls, route = routes[j % len(routes)]
                j += 1
                burst = 1
                if cls in ("flood", "hil_flood"):  # its share, in bursts: every FLOOD_BURST-th turn
                    turns[cls] = turns.get(cls, 0) + 1
                    if turns[cls] % FLOOD_BURST:
                        continue
                    burst = min(FLOOD_BURST, n - k)
                sock = pool[j % POOL]
                for _ in range(burst):
                    data = h.replay(captured) if cls == "replay" else h.make(cls)
                    try:
                        if route == "gcs":
                            (flood_sock if cls == "flood" else sock).sendto(data, target.gcs)
                        elif route == "hil":
                            (flood_sock if cls == "hil_flood" else sock).sendto(data, target.hil)
                        elif route == "spoof":
                            spoofer.send(data)
                        else:
                            sock.sendto(data, target.signed_gcs)
                    except OSError:
                        pass  # e.g. EMSGSIZE: never mind, next one
                    key = f"{route}:{cls}"
                    res.sent[key] = res.sent.get(key, 0) + 1
                    k += 1
            if pump is not None:
                pump()
            ahead = k / rate - (time.perf_counter() - t0)
            if ahead > 0:
                time.sleep(ahead)
    finally:
        for p in pool:
            p.close()
        flood_sock.close()
        if spoofer is not None:
            spoofer.close()
    res.wall_s = time.perf_counter() - t0
    return res
