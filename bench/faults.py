"""`make robust`, the faults on the links and in the processes (docs/ROBUSTNESS.md): real
`sim-bridge` + `fc --sitl` processes over UDP, a pymavlink ground station (mavlink_tools.client).

* :func:`lossy` -- lockstep over a link that loses and duplicates 1 % of the HIL datagrams both ways
  (``sim-bridge --link-loss 0.01 --link-dup 0.01``), against the loss-free run of the same seed: the
  same mission, judged on the simulator's ground truth against the fc's reference (flight log);
* :func:`sim_restarts` -- the simulator killed and started again mid-flight, five times, under one fc;
* :func:`fc_restarts` -- the fc stopped (SIGTERM) or killed (SIGKILL) mid-flight and started again,
  five times each, under one simulator;
* :func:`peers` -- 16 ground stations at once while flying, against one: the loop's latency, every
  peer served, a silent peer forgotten;
* :func:`soak` -- a two-hour simulated flight (missions in a loop, parameter sets, ground stations
  connecting and disconnecting) with RSS, descriptors and latency sampled every simulated minute.

Each returns a dict of plain values (bench/robust.json) with an ``ok`` verdict per target.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("MAVLINK20", "1")
HOVER = ROOT / "scenarios" / "robust_hover.toml"  # 250 Hz, seeded sensor noise
PREARM = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
STATE_CRITICAL = 5


def log(text: str) -> None:
    print(text, flush=True)


# --- processes -------------------------------------------------------------------------------------
class Proc:
    """A child process (``python -m ...``) in its own session, output in a file, stopped by PID."""

    def __init__(self, name: str, args: list[str], out: Path):
        self.name = name
        self.path = out
        self._f = open(out, "wb")  # noqa: SIM115 - closed in stop()
        self.p = subprocess.Popen([sys.executable, "-m", *args], stdout=self._f, stderr=subprocess.STDOUT, cwd=ROOT,
                                  start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.pid = self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def text(self) -> str:
        if not self._f.closed:
            self._f.flush()
        return self.path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        if self.p.poll() is None:
            try:
                os.kill(self.pid, sig)
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.p.wait(5)
            except ProcessLookupError:
                pass
        if not self._f.closed:
            self._f.close()
        return self.p.returncode

    def wait(self, timeout: float) -> int | None:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            return None


def sim_proc(tmp: Path, name: str, port: int, *args: str) -> Proc:
    return Proc(name, ["sim_bridge.cli", "--listen", f"udp:127.0.0.1:{port}", "--quiet", *args], tmp / f"{name}.log")


def fc_proc(tmp: Path, name: str, hil_port: int, gcs_port: int, *args: str) -> Proc:
    """An fc; its parameters persist in ``tmp`` (never in the checkout the bench runs from)."""
    if "--param-file" not in args:
        args = (*args, "--param-file", str(tmp / f"{name}-params.toml"))
    return Proc(name, ["fc.cli", "--sitl", "--sim", f"udp:127.0.0.1:{hil_port}", "--gcs", f"udp:127.0.0.1:{gcs_port}",
                       "--quiet", *args], tmp / f"{name}.log")


def free_port() -> int:
    from mavlink_tools.launch import free_port as fp

    return fp()


# --- reading what the processes left -----------------------------------------------------------------
def read_truth(path: Path) -> dict[str, list[float]]:
    with open(path) as f:
        head = f.readline().strip().split(",")
        cols: dict[str, list[float]] = {h: [] for h in head}
        for ln in f:
            p = ln.split(",")
            if len(p) == len(head):
                for h, v in zip(head, p):
                    cols[h].append(float(v))
    return cols


def step_errors(t: list[float], dt: float) -> dict:
    """Gaps and repeats in the simulator's per-step truth log (lockstep: every step once)."""
    d = [b - a for a, b in zip(t, t[1:])]
    return {"rows": len(t), "repeated": sum(1 for x in d if x < 0.5 * dt), "skipped": sum(1 for x in d if x > 1.5 * dt)}


def texts(v) -> str:
    """Every STATUSTEXT the client got, chunks joined (a text over 50 bytes comes in several)."""
    return "".join(t for _, _, t in v.state.statustext)


def wait_text(v, needle: str, timeout: float, since: int = 0) -> str | None:
    end = time.monotonic() + timeout
    while True:
        j = "".join(t for _, _, t in v.state.statustext[since:])
        k = j.find(needle)
        if k >= 0:
            v.drain(0.3)
            return "".join(t for _, _, t in v.state.statustext[since:])[k:k + 160]
        if time.monotonic() > end:
            return None
        v.pump(0.05)


def wait_armable(v, timeout: float = 60.0) -> None:
    v.state.armable = False
    v.wait(lambda: v.state.armable, timeout, "pre-arm checks")


def local_z(v) -> float:
    lp = v.state.last.get("LOCAL_POSITION_NED")
    return lp.z if lp is not None else math.nan


def mission_items(v, legs=((0.0, 0.0, 2.0), (4.0, 0.0, 2.0), (4.0, 4.0, 3.0), (0.0, 4.0, 1.5), (0.0, 0.0, 2.5))):
    """Take-off, waypoints (north m, east m, altitude m above home), a 3 s loiter, land at home."""
    from fc import mission as M
    from fc.geometry import LocalFrame

    hp = v.state.last.get("HOME_POSITION")
    if hp is None:
        v.command(512, 242)  # REQUEST_MESSAGE HOME_POSITION
        v.wait(lambda: "HOME_POSITION" in v.state.last, 10.0, "HOME_POSITION")
        hp = v.state.last["HOME_POSITION"]
    frame = LocalFrame(hp.latitude * 1e-7, hp.longitude * 1e-7, hp.altitude * 1e-3)
    items = []
    for k, (n, e, alt) in enumerate(legs):
        lat, lon, _ = frame.to_global(n, e, 0.0)
        cmd = M.NAV_TAKEOFF if k == 0 else (M.NAV_LOITER_TIME if k == 3 else M.NAV_WAYPOINT)
        items.append(M.MissionItem(seq=k, frame=3, command=cmd, param1=3.0 if k == 3 else 0.0,
                                   x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt))
    lat, lon, _ = frame.to_global(0.0, 0.0, 0.0)
    items.append(M.MissionItem(seq=len(items), frame=3, command=M.NAV_LAND, x=int(round(lat * 1e7)),
                               y=int(round(lon * 1e7)), z=0.0))
    return items


def fly_mission(v, timeout: float = 120.0, alive=lambda: True) -> bool:
    """Upload the mission, arm, MISSION_START; return when it has landed and disarmed (True), or
    when ``alive()`` turns false (the simulator ended: False)."""
    v.wait(lambda: v.state.armable or not alive(), 60.0, "pre-arm checks")  # (home: after the first fix)
    if not alive():
        return False
    v.upload_mission(mission_items(v))
    v.arm()
    v.command(300, 0, 0)  # MISSION_START
    v.wait(lambda: not v.state.armed or not alive(), timeout, "the mission's landing and disarm")
    return alive()


# --- 1. lockstep over a lossy link -----------------------------------------------------------------------
def _lossy_run(tmp: Path, loss: float, dup: float, seed: int, duration: float, resend_ms: float) -> dict:
    from mavlink_tools.client import Vehicle
    from mavlink_tools.logs import load_flight

    tag = f"loss{loss:g}-dup{dup:g}"
    hil_port, gcs_port = free_port(), free_port()
    csv, sst, fst, logs = tmp / f"truth-{tag}.csv", tmp / f"sim-{tag}.json", tmp / f"fc-{tag}.json", tmp / f"logs-{tag}"
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    sim = sim_proc(tmp, f"sim-{tag}", hil_port, "--scenario", str(HOVER), "--seed", str(seed), "--speed", "0",
                   "--duration", str(duration), "--log", str(csv), "--stats-file", str(sst),
                   "--resend-ms", str(resend_ms), "--link-loss", str(loss), "--link-dup", str(dup))
    fc = fc_proc(tmp, f"fc-{tag}", hil_port, gcs_port, "--log-dir", str(logs), "--stats-file", str(fst))
    t0 = time.monotonic()
    try:
        v.connect(30.0)
        fly_mission(v, timeout=duration * 3 + 120, alive=sim.alive)
        rc_sim = sim.wait(duration * 3 + 120)
    finally:
        v.close()
        rc_sim = sim.stop() if sim.alive() else sim.p.returncode
        rc_fc = fc.stop()
    wall = time.monotonic() - t0
    ss, fs = json.loads(sst.read_text()), json.loads(fst.read_text())
    tr = read_truth(csv)
    dt = 1.0 / 250.0
    # altitude tracking: the simulator's truth against the fc's reference, in the air
    ref = {}
    for f in sorted(logs.glob("*.ulg")):
        d = load_flight(f)
        for t, zd, armed in zip(d["t"], d["z_d"], d["armed"]):
            if armed and zd < -0.3:
                ref[int(round(t * 1e6))] = -zd
    err = [(-z) - ref[k] for t, z in zip(tr["t"], tr["z"]) if (k := int(round(t * 1e6))) in ref]
    rmse = math.sqrt(sum(e * e for e in err) / len(err)) if err else math.nan
    return {
        "loss": loss, "dup": dup, "seed": seed, "duration_s": duration, "resend_ms": resend_ms, "wall_s": round(wall, 1),
        "exit_codes": [rc_sim, rc_fc], "faults": fs.get("faults"),
        "sim_steps": ss["steps"], "fc_steps": fs["steps"], "fc_steps_minus_sim": fs["steps"] - ss["steps"],
        "truth": step_errors(tr["t"], dt),
        "sim_hil": ss["hil"], "fc_hil": {k: fs["hil"][k] for k in ("resends", "dups", "late")},
        "link_faults": ss.get("link_faults"), "stall_max_ms": ss["stall_max_ms"],
        "stalls_over_2x_resend": ss["stalls_over_2x_resend"], "alt_rmse_m": round(rmse, 4), "alt_samples": len(err),
    }


def lossy(seed: int = 1, duration: float = 60.0, loss: float = 0.01, dup: float = 0.01, resend_ms: float = 50.0) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="robust-lossy-"))
    log(f"lossy link: {duration:g} s simulated, loss-free and {loss * 100:g} % loss + {dup * 100:g} % duplication ...")
    clean = _lossy_run(tmp, 0.0, 0.0, seed, duration, resend_ms)
    bad = _lossy_run(tmp, loss, dup, seed, duration, resend_ms)
    ratio = bad["alt_rmse_m"] / clean["alt_rmse_m"] if clean["alt_rmse_m"] > 0 else math.nan
    ok_steps = all(r["truth"]["repeated"] == 0 and r["truth"]["skipped"] == 0 and r["fc_steps_minus_sim"] in (0, 1)
                   for r in (clean, bad))
    out = {"clean": clean, "lossy": bad, "rmse_ratio": round(ratio, 3), "logs": str(tmp),
           "ok": {"no double steps": ok_steps,
                  "no stall over 2 x resend": bad["stalls_over_2x_resend"] == 0,
                  "altitude RMSE within 10 %": ratio <= 1.10}}
    log(f"  lossy link: RMSE {clean['alt_rmse_m']} -> {bad['alt_rmse_m']} m, longest wait {bad['stall_max_ms']} ms")
    return out


# --- 2. the simulator restarted under a running fc ---------------------------------------------------------
def sim_restarts(n: int = 5, seed: int = 1) -> dict:
    """One fc; n + 1 simulations. In each: wait pre-arm, arm, take off to 1 m, hover; then kill the
    simulator (SIGKILL), wait until the ground station is told (heartbeats go on, CRITICAL), start
    a new one. Judged per restart: the fc alive, the transitions seen by the ground station, the
    estimate at the next arming against the truth, the flight log of the old simulation."""
    from mavlink_tools.client import Vehicle
    from mavlink_tools.logs import load_flight

    tmp = Path(tempfile.mkdtemp(prefix="robust-simrestart-"))
    hil_port, gcs_port = free_port(), free_port()
    logs = tmp / "logs"
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    fc = fc_proc(tmp, "fc", hil_port, gcs_port, "--log-dir", str(logs), "--stats-file", str(tmp / "fc.json"),
                 "--param", "MIS_TAKEOFF_ALT=1.0")
    rows = []
    sim = None
    n_text = 0
    log(f"simulator restarts: {n} ...")
    try:
        for k in range(n + 1):
            sim = sim_proc(tmp, f"sim{k}", hil_port, "--scenario", str(HOVER), "--seed", str(seed + k), "--speed", "0",
                           "--duration", "0", "--log", str(tmp / f"truth{k}.csv"))
            row = {"simulation": k}
            if k == 0:
                v.connect(30.0)
            else:
                got = wait_text(v, "Simulator restarted", 30.0, n_text)
                row["new_simulation_text"] = got is not None and "new simulation, disarmed" in got
                row["time_back"] = got[:60] if got else None
            wait_armable(v)
            row["z_est_at_arming_m"] = round(local_z(v), 3)
            v.arm()
            v.takeoff(1.0)
            v.wait(lambda: -local_z(v) > 0.95, 30.0, "1 m")
            v.drain(0.3)
            if k == n:
                rows.append(row)
                break
            n_text = len(v.state.statustext)
            sim.stop(signal.SIGKILL)
            row["lost_text"] = wait_text(v, "Simulator lost", 5.0, n_text) is not None
            hb = v.wait(lambda: v.state.system_status == STATE_CRITICAL, 5.0, "a CRITICAL heartbeat")
            row["critical_heartbeat"] = bool(hb)
            t_hb = v.state.heartbeat_wall
            v.drain(1.2)
            row["heartbeats_go_on"] = v.state.heartbeat_wall > t_hb
            row["fc_alive"] = fc.alive()
            rows.append(row)
    finally:
        v.close()
        if sim is not None:
            sim.stop()
        rc = fc.stop()
    st = json.loads((tmp / "fc.json").read_text())
    files = sorted(logs.glob("*.ulg"), key=lambda p: p.stat().st_mtime)
    # one log per simulation (an arming in the same simulation keeps its file: it armed once each);
    # the log of simulation k must end where the fc's last step in it was (said in the restart text)
    ends = []
    for k, f in enumerate(files[:-1]):
        d = load_flight(f)
        said = rows[k + 1].get("time_back") or ""
        try:
            t_said = float(said.split("(time ", 1)[1].split(" s", 1)[0])
        except (IndexError, ValueError):
            t_said = math.nan
        ends.append({"file": f.name, "last_record_s": round(float(d["t"][-1]), 3), "fc_last_step_s": t_said,
                     "lost_s": round(t_said - float(d["t"][-1]), 3)})
    text = "".join(t for _, _, t in v.state.statustext)
    out = {"restarts": n, "rows": rows, "logs": ends, "fc_exit": rc, "fc_stats": {k: st.get(k) for k in (
        "new_simulations", "sim_lost", "faults", "estimator_resets_at_rest")},
        "traceback": "Traceback" in fc.text(), "dir": str(tmp)}
    out["ok"] = {
        "fc never crashed": rc == 0 and not out["traceback"] and not st.get("faults") and all(r.get("fc_alive", True)
                                                                                            for r in rows),
        "new simulation seen each time": st.get("new_simulations") == n and all(r.get("new_simulation_text", True)
                                                                                for r in rows),
        "GCS saw lost / CRITICAL / heartbeats": all(r["lost_text"] and r["critical_heartbeat"] and r["heartbeats_go_on"]
                                                    for r in rows[:-1]),
        "estimate at rest on arming (z within 0.1 m of 0)": all(abs(r["z_est_at_arming_m"]) < 0.1 for r in rows),
        "each log complete up to the restart": len(ends) == n and all(abs(e["lost_s"]) <= 0.0045 for e in ends),
    }
    out["said"] = [s for s in ("Simulator lost", "Simulator restarted", "Vehicle at rest") if s in text]
    log(f"  simulator restarts: {sum(out['ok'].values())}/{len(out['ok'])} targets met")
    return out


# --- 3. the fc restarted under a running simulator ---------------------------------------------------------
def fc_restarts(n: int = 5) -> dict:
    """One simulator; the fc is restarted mid-flight at 2 m, n times stopped (SIGTERM) and n times
    killed (SIGKILL). The new fc gets the lockstep when the simulator takes it over (3 s of silence
    from the old one), the vehicle falls with the new fc disarmed, the estimate must come from the
    vehicle at rest: z on the ground ~ 0, not the altitude it was started at."""
    from mavlink_tools.client import Vehicle
    from mavlink_tools.logs import load_flight

    tmp = Path(tempfile.mkdtemp(prefix="robust-fcrestart-"))
    hil_port, gcs_port = free_port(), free_port()
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    sim = sim_proc(tmp, "sim", hil_port, "--scenario", str(HOVER), "--speed", "0", "--duration", "0",
                   "--log", str(tmp / "truth.csv"), "--stats-file", str(tmp / "sim.json"))
    kinds = [signal.SIGTERM] * n + [signal.SIGKILL] * n
    rows = []
    fc = None
    log(f"fc restarts: {n} SIGTERM + {n} SIGKILL ...")
    try:
        for k in range(len(kinds) + 1):
            logs = tmp / f"logs{k}"
            fc = fc_proc(tmp, f"fc{k}", hil_port, gcs_port, "--log-dir", str(logs), "--stats-file",
                         str(tmp / f"fc{k}.json"), "--param", "MIS_TAKEOFF_ALT=2.0")
            row = {"fc": k, "started_by": None if k == 0 else signal.Signals(kinds[k - 1]).name}
            n_text = len(v.state.statustext)
            if k == 0:
                v.connect(30.0)
            wait_armable(v, 90.0)
            j = "".join(t for _, _, t in v.state.statustext[n_text:])
            row["realigned_at_rest"] = k == 0 or ("Vehicle moving before the estimator converged" in j
                                                  and "Vehicle at rest" in j)
            v.drain(0.3)
            row["z_est_armable_m"] = round(local_z(v), 3)
            v.arm()
            v.takeoff(2.0)
            v.wait(lambda: -local_z(v) > 1.9, 30.0, "2 m")
            v.drain(0.5)
            if k == len(kinds):
                rows.append(row)
                break
            t_hb = v.state.heartbeat_wall
            rc = fc.stop(kinds[k])
            row["exit"] = rc
            row["traceback"] = "Traceback" in fc.text()
            v.drain(1.5)
            row["gcs_saw_it_go"] = time.monotonic() - v.state.heartbeat_wall > 1.0 or v.state.heartbeat_wall == t_hb
            rows.append(row)
    finally:
        v.close()
        if fc is not None:
            fc.stop()
        sim.stop()
    tr = read_truth(tmp / "truth.csv")
    # each fc's log: its last record against the first sample the next fc got (the sample the old one
    # did not answer, resent to the new one); the difference is one step when nothing was lost
    ends = []
    for k in range(len(kinds)):
        a = sorted((tmp / f"logs{k}").glob("*.ulg"))
        b = sorted((tmp / f"logs{k + 1}").glob("*.ulg"))
        if not a or not b:
            ends.append({"fc": k, "lost_s": None})
            continue
        last = max(float(load_flight(f)["t"][-1]) for f in a)
        first_next = min(float(load_flight(f)["t"][0]) for f in b)
        ends.append({"fc": k, "signal": signal.Signals(kinds[k]).name, "last_record_s": round(last, 3),
                     "next_first_s": round(first_next, 3), "lost_s": round(first_next - last - 0.004, 3)})
    ss = json.loads((tmp / "sim.json").read_text())
    out = {"rows": rows, "logs": ends, "truth": step_errors(tr["t"], 0.004), "sim": {k: ss[k] for k in (
        "steps", "stall_max_ms")}, "sim_hil": ss["hil"], "dir": str(tmp)}
    term = [e for e in ends if e.get("signal") == "SIGTERM"]
    kill = [e for e in ends if e.get("signal") == "SIGKILL"]
    out["killed_log_lost_s"] = [e["lost_s"] for e in kill]
    out["ok"] = {
        "no crash: each stopped fc exits 0, no traceback": all(r.get("exit") == 0 and not r.get("traceback")
                                                               for r, s in zip(rows, kinds) if s == signal.SIGTERM),
        "estimate at rest before arming (z within 0.1 m of 0)": all(abs(r["z_est_armable_m"]) < 0.1 for r in rows),
        "realigned when it came to rest": all(r["realigned_at_rest"] for r in rows),
        "GCS saw each fc go and come": all(r.get("gcs_saw_it_go", True) for r in rows),
        "stopped fc's log complete": all(e["lost_s"] is not None and abs(e["lost_s"]) < 0.001 for e in term),
        "no step lost or doubled by the simulator": out["truth"]["repeated"] == 0 and out["truth"]["skipped"] == 0,
    }
    log(f"  fc restarts: {sum(out['ok'].values())}/{len(out['ok'])} targets met; killed fc's log lost "
        f"{out['killed_log_lost_s']} s")
    return out


# --- 4. sixteen ground stations --------------------------------------------------------------------------
class RawPeer:
    """A minimal ground station: its own socket, a 1 Hz heartbeat (wall), a parameter download."""

    def __init__(self, k: int, fc_addr: tuple):
        from pymavlink.dialects.v20 import common as ML

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.enc = ML.MAVLink(None, srcSystem=200 + k, srcComponent=190)
        self.par = ML.MAVLink(None)
        self.par.robust_parsing = True
        self.addr = fc_addr
        self.next_hb = 0.0
        self.silent = False
        self.seen: dict[str, int] = {}
        self.params: set[str] = set()
        self.last_rx = 0.0
        self.last_hb = 0.0  # when it last sent a heartbeat (wall)

    def heartbeat(self, now: float) -> None:
        if not self.silent and now >= self.next_hb:
            self.next_hb = now + 1.0
            self.last_hb = now
            self.sock.sendto(self.enc.heartbeat_encode(6, 8, 0, 0, 4).pack(self.enc), self.addr)

    def request_params(self) -> None:
        self.sock.sendto(self.enc.param_request_list_encode(1, 1).pack(self.enc), self.addr)

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            self.last_rx = time.monotonic()
            for m in self.par.parse_buffer(data) or []:
                t = m.get_type()
                self.seen[t] = self.seen.get(t, 0) + 1
                if t == "PARAM_VALUE":
                    self.params.add(m.param_id if isinstance(m.param_id, str) else m.param_id.decode())

    def close(self) -> None:
        self.sock.close()


def _peers_run(tmp: Path, n_extra: int, duration: float) -> dict:
    from mavlink_tools.client import Vehicle

    hil_port, gcs_port = free_port(), free_port()
    sst, fst = tmp / f"sim-{n_extra}.json", tmp / f"fc-{n_extra}.json"
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    sim = sim_proc(tmp, f"sim-peers{n_extra}", hil_port, "--scenario", str(HOVER), "--speed", "0", "--duration", "0",
                   "--stats-file", str(sst))
    fc = fc_proc(tmp, f"fc-peers{n_extra}", hil_port, gcs_port, "--stats-file", str(fst),
                 "--param", "MIS_TAKEOFF_ALT=1.5")
    peers: list[RawPeer] = []
    out: dict = {"peers": n_extra + 1}
    try:
        v.connect(30.0)
        peers = [RawPeer(k, ("127.0.0.1", fc_gcs_port(v))) for k in range(n_extra)]
        now = time.monotonic()
        for p in peers:
            p.heartbeat(now)
            p.request_params()
        wait_armable(v)
        v.arm()
        v.takeoff(1.5)
        v.wait(lambda: -local_z(v) > 1.4, 30.0, "1.5 m")
        t0 = v.state.time_ms
        silent_at = None
        while v.state.time_ms < t0 + duration * 1000:
            v.pump(0.01)
            now = time.monotonic()
            for p in peers:
                p.heartbeat(now)
                p.drain()
            if peers and silent_at is None and v.state.time_ms > t0 + 2000:
                peers[0].silent = True  # the first extra peer goes silent
                silent_at = now
        if peers:  # the silent one must be forgotten: no more datagrams to it after the timeout
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                v.pump(0.01)
                now = time.monotonic()
                for p in peers:
                    p.heartbeat(now)
                    p.drain()
            p0 = peers[0]
            out["silent_forgotten_after_s"] = round(p0.last_rx - p0.last_hb, 2) if p0.last_rx > silent_at else 0.0
            out["served"] = sum(1 for p in peers[1:] if p.seen.get("HEARTBEAT", 0) >= 3 and p.seen.get("ATTITUDE", 0) > 10)
            out["params_complete"] = sum(1 for p in peers if len(p.params) >= 100)
            out["param_count"] = min(len(p.params) for p in peers)
        out["texts"] = [t for _, _, t in v.state.statustext][-12:]
    finally:
        v.close()
        for p in peers:
            p.close()
        sim.stop()
        fc.stop()
    fs = json.loads(fst.read_text())
    ss = json.loads(sst.read_text())
    out.update({"latency_us": fs["latency_us"], "steps_per_s": round(ss["steps_per_s"]), "gcs_tx": fs["gcs"]["tx_packets"],
                "gcs_rx": fs["gcs"]["rx_packets"], "faults": fs["faults"]})
    return out


def peers(duration: float = 40.0, n: int = 16) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="robust-peers-"))
    log(f"ground stations: 1 then {n} at once, hovering {duration:g} s simulated ...")
    one = _peers_run(tmp, 0, duration)
    many = _peers_run(tmp, n - 1, duration)
    ratio = many["latency_us"]["p99"] / one["latency_us"]["p99"] if one["latency_us"]["p99"] else math.nan
    out = {"one": one, "many": many, "p99_ratio": round(ratio, 2), "dir": str(tmp)}
    out["ok"] = {"latency p99 within 2x of one peer": ratio <= 2.0,
                 "every peer served": many.get("served") == n - 2 and many.get("params_complete") == n - 1,
                 "a silent peer forgotten": 4.0 < many.get("silent_forgotten_after_s", 0) <= 7.0}
    log(f"  ground stations: latency p99 {one['latency_us']['p99']} -> {many['latency_us']['p99']} us (x{ratio:.2f})")
    return out


# --- 5. the soak ------------------------------------------------------------------------------------------
def soak(hours: float = 2.0, sample_s: float = 60.0) -> dict:
    """A two-hour simulated flight at --speed 0: missions in a loop, a parameter set every
    simulated minute, a second ground station connecting (parameter download) and going away every
    few minutes; the fc samples its RSS, descriptors and latency p99 every simulated minute."""
    from mavlink_tools.client import Vehicle

    tmp = Path(tempfile.mkdtemp(prefix="robust-soak-"))
    hil_port, gcs_port = free_port(), free_port()
    fst, sst = tmp / "fc.json", tmp / "sim.json"
    duration = hours * 3600.0
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    sim = sim_proc(tmp, "sim", hil_port, "--scenario", str(HOVER), "--speed", "0", "--duration", str(duration),
                   "--stats-file", str(sst))
    fc = fc_proc(tmp, "fc", hil_port, gcs_port, "--log-dir", str(tmp / "logs"), "--stats-file", str(fst),
                 "--sample-interval", str(sample_s))
    log(f"soak: {hours:g} h simulated ...")
    t_wall = time.monotonic()
    missions = params = connects = 0
    sim_rss = []
    try:
        v.connect(30.0)
        for mid, hz in ((30, 4), (32, 4), (33, 2), (74, 1), (245, 1)):  # ATTITUDE, LOCAL_POSITION_NED, ...
            v.command(511, mid, int(1e6 / hz))  # (the client reads slower streams; the fc still builds them)
        gammas = (0.03, 0.05)
        next_param = next_connect = 0
        while sim.alive():
            v.state.armable = False
            if not fly_mission(v, timeout=600.0, alive=sim.alive):
                break  # the simulation ended (in the middle of the last mission)
            missions += 1
            t_ms = v.state.time_ms
            if t_ms >= next_param:
                v.param_set("ASMC_GAMMA", gammas[params % 2])
                params += 1
                next_param = t_ms + 60_000
            if t_ms >= next_connect:
                g = Vehicle(f"udpout:127.0.0.1:{fc_gcs_port(v)}", timeout=20.0, source_system=254)
                try:
                    g.connect(20.0)
                    g.param_list(30.0)
                    connects += 1
                finally:
                    g.close()
                next_connect = t_ms + 300_000
            try:
                sim_rss.append((t_ms * 1e-3, proc_rss_kb(sim.pid)))
            except OSError:
                pass
            if missions % 10 == 0:
                log(f"  soak: {t_ms / 60000:.0f} simulated min, {missions} missions, {time.monotonic() - t_wall:.0f} s wall")
        sim.wait(60)
    finally:
        v.close()
        sim.stop()
        rc = fc.stop()
    fs = json.loads(fst.read_text())
    series = fs.get("series") or []
    logs = sorted((tmp / "logs").glob("*.ulg"))
    log_mb = sum(f.stat().st_size for f in logs) / 1e6
    for f in logs:  # (about 2 MB per mission: 0.4 GB for two hours)
        f.unlink()
    out = {"hours": hours, "flight_logs": len(logs), "flight_logs_mb": round(log_mb, 1), "wall_s": round(time.monotonic() - t_wall, 1), "missions": missions, "param_sets": params,
           "gcs_connects": connects, "series": series, "sim_rss": sim_rss, "fc_exit": rc, "faults": fs.get("faults"),
           "steps": fs["steps"], "dir": str(tmp)}
    out.update(trend(series))
    out["ok"] = {"RSS growth < 5 MB per simulated hour after 10 min": out["rss_mb_per_h"] is not None
                 and out["rss_mb_per_h"] < 5.0,
                 "descriptors constant after 10 min": out["fds_min"] is not None
                 and out["fds_floor_last"] == out["fds_floor_first"],
                 "fc alive to the end, no fault": rc == 0 and not fs.get("faults")}
    log(f"  soak: RSS {out['rss_mb_per_h']} MB/h, descriptors {out['fds_min']}..{out['fds_max']}, "
        f"latency p99 {out['p99_first_us']} -> {out['p99_last_us']} us")
    return out


def fc_gcs_port(v) -> int:
    """The fc's GCS socket (where the first client heard it from)."""
    a = next(iter(v.conn.clients)) if hasattr(v.conn, "clients") else v.conn.last_address
    return a[1]


def proc_rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


FD_WINDOW = 10  # samples: the descriptor floor is the fewest open over this many consecutive samples


def trend(series: list[dict], after_s: float = 600.0) -> dict:
    """RSS slope (least squares, MB per simulated hour) and descriptor range after ``after_s``; the
    descriptor floor (the fewest open over FD_WINDOW samples) at the start and at the end of that."""
    pts = [(s["t_s"], s["rss_kb"] / 1024.0) for s in series if s["t_s"] >= after_s and s.get("rss_kb")]
    fds = [s["fds"] for s in series if s["t_s"] >= after_s and s.get("fds") is not None]
    p99 = [s["latency_p99_us"] for s in series if s.get("latency_p99_us") is not None]
    out = {"rss_mb_per_h": None, "rss_first_mb": None, "rss_last_mb": None, "fds_min": None, "fds_max": None,
           "p99_first_us": p99[0] if p99 else None, "p99_last_us": p99[-1] if p99 else None,
           "p99_median_us": round(statistics.median(p99), 1) if p99 else None, "p99_max_us": max(p99) if p99 else None,
           "samples": len(series)}
    if len(pts) >= 3:
        tm = statistics.fmean(t for t, _ in pts)
        rm = statistics.fmean(r for _, r in pts)
        num = sum((t - tm) * (r - rm) for t, r in pts)
        den = sum((t - tm) ** 2 for t, _ in pts)
        out["rss_mb_per_h"] = round(num / den * 3600.0, 3) if den else None
        out["rss_first_mb"], out["rss_last_mb"] = round(pts[0][1], 1), round(pts[-1][1], 1)
    if fds:
        out["fds_min"], out["fds_max"] = min(fds), max(fds)
        # the floor: a leak raises it for good; a file the log writer or the parameter saver (threads)
        # has open at the instant of a sample does not (one sample of 9 among 8s: 2026-12-18)
        w = min(FD_WINDOW, len(fds))
        out["fds_floor_first"], out["fds_floor_last"] = min(fds[:w]), min(fds[-w:])
        out["fds_transient_samples"] = sum(1 for f in fds if f > out["fds_floor_first"])
    return out


# --- 6. what each injected failure does (in-process) ------------------------------------------------------
INJECTIONS = [  # (case, [(unit, type, instance)]); units / types: MAVLink FAILURE_UNIT / FAILURE_TYPE
    ("gyro off", [(0, 1, 0)]), ("accel off", [(1, 1, 0)]), ("gyro + accel stuck", [(0, 2, 0), (1, 2, 0)]),
    ("gyro stuck", [(0, 2, 0)]), ("accel stuck", [(1, 2, 0)]), ("mag off", [(2, 1, 0)]), ("mag stuck", [(2, 2, 0)]),
    ("baro off", [(3, 1, 0)]), ("baro stuck", [(3, 2, 0)]), ("gps off", [(4, 1, 0)]), ("gps stuck", [(4, 2, 0)]),
    ("motor 1 off", [(101, 1, 1)]),
]


def injections(alt: float = 1.5, run_s: float = 30.0) -> list[dict]:
    """Each failure injected in a hover at ``alt`` (bench/rig.py: World + the fc's FlightStack, the
    injection applied where the daemon applies it); the outcome judged on ground truth within
    ``run_s``: the failsafes that fired, disarmed on the ground or not, the worst tilt."""
    from bench.rig import Rig, hover_scenario
    from fc.geometry import tilt_from_quat

    rows = []
    for name, inj in INJECTIONS:
        r = Rig(hover_scenario(str(HOVER)), params={"SYS_FAILURE_EN": 1})
        r.take_off(alt)
        t0 = r.t
        results = [r.stack.inject_failure(*i)[0] for i in inj]
        worst = [0.0]

        def done(r=r, worst=worst) -> bool:
            p = r.world.truth
            worst[0] = max(worst[0], math.degrees(tilt_from_quat(p.qw, p.qx, p.qy, p.qz)))
            return not r.c.armed

        r.run(run_s, done)
        fs = list(dict.fromkeys(h["name"] for h in r.c.fs.history))
        disarmed = not r.c.armed
        crashed = worst[0] > 60.0
        outcome = ("crashed (tilt > 60 deg)" if crashed else "landed, disarmed" if disarmed and r.alt < 0.05
                   else "on the ground, still armed" if r.alt < 0.05 else "flying on")
        rows.append({"case": name, "accepted": all(x == 0 for x in results), "failsafes": fs, "outcome": outcome,
                     "safe_after_s": round(r.t - t0, 2) if disarmed else None, "tilt_max_deg": round(worst[0], 1),
                     "alt_m": round(r.alt, 2)})
        log(f"  injection: {name}: {outcome} ({', '.join(fs) or 'no failsafe'})")
    return rows


# --- tables (docs/ROBUSTNESS.md) -------------------------------------------------------------------------
def _v(x, unit: str = "") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    if isinstance(x, float):
        x = 0.0 if abs(x) < 5e-4 else x  # (no "-0")
        return f"{x:.3g}{unit}" if abs(x) < 1000 else f"{x:.0f}{unit}"
    return f"{x}{unit}"


def _table(rows: list[list], head: list[str]) -> str:
    w = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(head)]
    line = lambda r: "| " + " | ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows])


def _verdicts(ok: dict) -> list[list]:
    return [[k, "met" if v else "NOT MET"] for k, v in ok.items()]


def report(res: dict, n0: int = 5) -> str:
    """The generated sections of docs/ROBUSTNESS.md for these parts (numbered from ``n0``)."""
    out = []
    n = n0
    if "injection" in res:
        out.append(f"## {n}. Failure injection in a hover at 1.5 m (MAV_CMD_INJECT_FAILURE, in-process, 30 s)")
        out.append(_table([[r["case"], ", ".join(r["failsafes"]) or "-", r["outcome"], _v(r["safe_after_s"], " s"),
                            _v(r["tilt_max_deg"], " deg")] for r in res["injection"]],
                          ["injected", "failsafes that fired", "outcome", "disarmed after", "max tilt"]))
        n += 1
    if "lossy" in res:
        r = res["lossy"]
        if out:
            out.append("")
        c, b = r["clean"], r["lossy"]
        lf = b["link_faults"] or {}
        out.append(f"## {n}. Lockstep over a lossy link ({b['duration_s']:g} s simulated, a mission, seed {b['seed']}, "
                   f"`--resend-ms {b['resend_ms']:g}`)")
        out.append(_table([
            ["HIL datagrams dropped / duplicated (sim sent; sim received)", "0 / 0",
             f"{lf.get('tx_dropped')} / {lf.get('tx_duplicated')}; {lf.get('rx_dropped')} / {lf.get('rx_duplicated')}"],
            ["sim steps / fc steps", f"{c['sim_steps']} / {c['fc_steps']}", f"{b['sim_steps']} / {b['fc_steps']}"],
            ["steps integrated twice / skipped (truth log)", f"{c['truth']['repeated']} / {c['truth']['skipped']}",
             f"{b['truth']['repeated']} / {b['truth']['skipped']}"],
            ["sim hil.resends / dups / late", "{resends} / {dups} / {late}".format(**c["sim_hil"]),
             "{resends} / {dups} / {late}".format(**b["sim_hil"])],
            ["fc hil.resends / dups / late", "{resends} / {dups} / {late}".format(**c["fc_hil"]),
             "{resends} / {dups} / {late}".format(**b["fc_hil"])],
            ["longest wait for a reply", _v(c["stall_max_ms"], " ms"), _v(b["stall_max_ms"], " ms")],
            [f"waits over 2 x --resend-ms ({2 * b['resend_ms']:g} ms)", c["stalls_over_2x_resend"],
             b["stalls_over_2x_resend"]],
            ["altitude RMSE, truth against the fc's reference, in the air", _v(c["alt_rmse_m"], " m"),
             _v(b["alt_rmse_m"], " m") + f" (x{r['rmse_ratio']})"],
            ["wall time", _v(c["wall_s"], " s"), _v(b["wall_s"], " s")],
        ], ["measure", "loss-free", f"{b['loss'] * 100:g} % loss + {b['dup'] * 100:g} % duplication"]))
        out.append("")
        out.append(_table(_verdicts(r["ok"]), ["target", "result"]))
        n += 1
    if "restarts" in res:
        r = res["restarts"]
        s, f = r["sim"], r["fc"]
        out.append(f"\n## {n}. Process restarts mid-flight")
        rows = []
        for row in s["rows"]:
            k = row["simulation"]
            lg = s["logs"][k] if k < len(s["logs"]) else {}
            rows.append([f"simulation {k}", _v(row["z_est_at_arming_m"], " m"),
                         _v(row.get("lost_text")) + " / " + _v(row.get("critical_heartbeat")) if "lost_text" in row else "-",
                         _v(row.get("new_simulation_text")) if k else "-", _v(lg.get("lost_s"), " s") if lg else "-"])
        out.append(f"Simulator killed (SIGKILL) at 1 m and started again, {s['restarts']} times, under one fc "
                   f"(new simulations counted by the fc: {s['fc_stats']['new_simulations']}):\n")
        out.append(_table(rows, ["", "fc's z at the next arming", "GCS: 'Simulator lost' / CRITICAL heartbeat",
                                 "'new simulation, disarmed'", "its flight log short of its last step by"]))
        out.append("")
        out.append(_table(_verdicts(s["ok"]), ["target (simulator restarts)", "result"]))
        rows = []
        for k, row in enumerate(f["rows"]):
            lg = f["logs"][k] if k < len(f["logs"]) else {}
            rows.append([f"fc {k}", row["started_by"] or "first", _v(row["z_est_armable_m"], " m"),
                         _v(row["realigned_at_rest"]), lg.get("signal", "-"),
                         _v(lg.get("lost_s"), " s") if lg else "-"])
        out.append("\nfc stopped (SIGTERM) or killed (SIGKILL) at 2 m and started again under one simulator:\n")
        out.append(_table(rows, ["", "started after", "z at pre-arm ok (on the ground)", "realigned at rest",
                                 "then stopped by", "its log short of its last step by"]))
        out.append("")
        out.append(_table(_verdicts(f["ok"]), ["target (fc restarts)", "result"]))
        n += 1
    if "peers" in res:
        r = res["peers"]
        o, m = r["one"], r["many"]
        out.append(f"\n## {n}. Ground stations: 1 against {m['peers']} at once, hovering")
        out.append(_table([
            ["fc step latency p50 / p99 / max", f"{o['latency_us']['p50']} / {o['latency_us']['p99']} / "
             f"{o['latency_us']['max']} us", f"{m['latency_us']['p50']} / {m['latency_us']['p99']} / "
             f"{m['latency_us']['max']} us (p99 x{r['p99_ratio']})"],
            ["lockstep steps/s", o["steps_per_s"], m["steps_per_s"]],
            ["GCS datagrams sent / messages received", f"{o['gcs_tx']} / {o['gcs_rx']}", f"{m['gcs_tx']} / {m['gcs_rx']}"],
            ["peers served (heartbeats, telemetry) / whole parameter list", "-",
             f"{m.get('served')} of {m['peers'] - 2} still talking / {m.get('params_complete')} of {m['peers'] - 1} "
             f"({m.get('param_count')} parameters)"],
            ["a peer gone silent: its last datagram came after its last heartbeat by", "-",
             _v(m.get("silent_forgotten_after_s"), " s (timeout 5 s, looked at once a second)")],
        ], ["measure", "1 peer", f"{m['peers']} peers"]))
        out.append("")
        out.append(_table(_verdicts(r["ok"]), ["target", "result"]))
        n += 1
    if "soak" in res:
        r = res["soak"]
        out.append(f"\n## {n}. Soak: {r['hours']:g} h simulated at `--speed 0` ({r['wall_s']:.0f} s wall)")
        out.append(f"{r['missions']} missions, {r['param_sets']} parameter sets, {r['gcs_connects']} ground-station "
                   f"connects (parameter download) and disconnects, {r['steps']} steps, {r['flight_logs']} flight logs "
                   f"({r['flight_logs_mb']} MB). Sampled by the fc every simulated minute (`--sample-interval 60`):\n")
        ser = r["series"]
        pick = [s for s in ser if int(round(s["t_s"])) % 900 < 60] or ser
        out.append(_table([[f"{s['t_s'] / 60:.0f} min", _v(s["rss_kb"] / 1024.0 if s.get("rss_kb") else None, " MB"),
                            s.get("fds"), _v(s.get("latency_p99_us"), " us")] for s in pick],
                          ["simulated", "fc RSS", "open descriptors", "step latency p99 (last 16384 steps)"]))
        out.append(f"\nAfter the first 10 minutes: RSS {r['rss_first_mb']} -> {r['rss_last_mb']} MB, least-squares slope "
                   f"{r['rss_mb_per_h']} MB per simulated hour; descriptors {r['fds_min']}..{r['fds_max']} (the "
                   f"floor, the fewest over {FD_WINDOW} samples, {r.get('fds_floor_first')} at the start and "
                   f"{r.get('fds_floor_last')} at the end; {r.get('fds_transient_samples')} samples above it: a file "
                   "the log writer or the parameter saver had open then); latency p99 "
                   f"median {r['p99_median_us']} us, max {r['p99_max_us']} us over {r['samples']} samples.\n")
        out.append(_table(_verdicts(r["ok"]), ["target", "result"]))
    return "\n".join(out)


def ok(res: dict) -> bool:
    """Every target of these parts met."""
    good = True
    for k in ("lossy", "peers", "soak"):
        if k in res:
            good &= all(res[k]["ok"].values())
    if "restarts" in res:
        good &= all(res["restarts"]["sim"]["ok"].values()) and all(res["restarts"]["fc"]["ok"].values())
    return good


__all__ = ["lossy", "sim_restarts", "fc_restarts", "peers", "soak", "trend", "report", "ok"]
