"""`make robust`: the robustness campaign, one table per part, every figure measured in this run.

    python -m bench.robust [--packets 100000] [--seed 1] [--only fuzz,failsafes,...,soak]
                           [--soak-hours 2] [--lossy-seconds 60] [--out bench/robust.json]

1. **Hostile packets at a flying vehicle** (real `sim-bridge` + `fc --sitl`, lockstep over UDP, as
   fast as they go): take off to 1 m, hover, then ``--packets`` hostile datagrams spread evenly over
   every class of bench/fuzz.py: the ground-station socket, a second ground-station link signed with
   ``--signing-key`` (unsigned, badly signed, replayed), the HIL socket from another address, and (with
   CAP_NET_RAW) the HIL socket with the simulator's address forged. Then the commands that must still
   be answered, a data-link loss on the wall clock (NAV_DLL_ACT 3), landing. Reported: datagrams per
   class, the fc's own counters (stats file), crashes (a process that died or raised: must be 0),
   control steps missed (lockstep: every HIL_SENSOR answered exactly once -- the simulator's resends
   and the fc's step count against the simulator's), the worst altitude deviation (ground truth).
2. **Failsafes** (in-process, bench/rig.py: World + the fc's FlightCore and Commander stepped as the
   daemon steps them): each one triggered, its detection time and time to its safe state in
   simulated seconds, against the documented bound, with the worst tilt and drift (ground truth).
3. **Real-time sensor loss** (real `fc --sitl --realtime` against a real-time simulator in this
   process that stops sending HIL_SENSOR while it keeps integrating): the daemon's own path.
4. **Disturbance envelope** (in-process): mass -50 % / +60 %, force impulses, gusts, a motor at 70 %;
   recovered or landed under control, never flipped (tilt < 60 deg) or flown away (< 5 m).

Then the faults on the links and in the processes (bench/faults.py): 5. what each injectable failure
does in a hover; 6. lockstep over a lossy, duplicating link against the loss-free run of the same
seed; 7. simulator restarts and fc restarts mid-flight; 8. 16 ground stations against one; 9. the
two-hour soak (``--soak-hours``).
"""
from __future__ import annotations

import argparse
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
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")

from bench.fuzzsitl import FuzzTarget, fc_hil_address, fuzz, sim_done, udp_drops  # noqa: E402
from bench.rig import Event, Rig, hover_scenario  # noqa: E402
from fc.failsafe import BlindLanding  # noqa: E402
from fc.geometry import tilt_from_quat  # noqa: E402

FUZZ_SCENARIO = ROOT / "scenarios" / "robust_fuzz.toml"
HOVER_SCENARIO = str(ROOT / "scenarios" / "robust_hover.toml")
HOLD = (4 << 16) | (3 << 24)
NAN = math.nan


def log(text: str) -> None:
    print(text, flush=True)


# --- 1. hostile packets at a flying vehicle -------------------------------------------------------------
def _read_csv(path: Path) -> tuple[list, list]:
    t, alt = [], []
    with open(path) as f:
        head = f.readline().strip().split(",")
        it, iz = head.index("t"), head.index("z")
        for ln in f:
            p = ln.split(",")
            if len(p) > iz:
                t.append(float(p[it]))
                alt.append(-float(p[iz]))
    return t, alt


def _spawn(args: list[str], logf) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT,
                            start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _stop(p: subprocess.Popen, timeout: float = 10.0) -> int:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)
        except ProcessLookupError:
            pass
    return p.returncode


def sitl_fuzz(n: int, seed: int) -> dict:
    from pymavlink.dialects.v20 import common as mavlink

    from fc.signing import now_timestamp, sign_frame
    from mavlink_tools.client import Vehicle
    from mavlink_tools.launch import free_port

    ML = mavlink
    tmp = Path(tempfile.mkdtemp(prefix="robust-"))
    key = os.urandom(32)
    keyfile = tmp / "signed-link.key"
    keyfile.write_text(key.hex() + "\n")
    hil_port, gcs_port, gcs2_port = free_port(), free_port(), free_port()
    csv, stats = tmp / "truth.csv", tmp / "fc-stats.json"
    sim_log, fc_log = open(tmp / "sim.log", "wb"), open(tmp / "fc.log", "wb")  # noqa: SIM115
    ep = f"udp:127.0.0.1:{hil_port}"
    signed_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    signed_rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    signed_rx.bind(("127.0.0.1", gcs2_port))
    signed_rx.setblocking(False)
    v = Vehicle(f"udpin:127.0.0.1:{gcs_port}", timeout=30.0)
    sim = _spawn(["sim_bridge.cli", "--listen", ep, "--scenario", str(FUZZ_SCENARIO), "--speed", "0",
                  "--duration", "0", "--log", str(csv), "--resend-ms", "1000"], sim_log)  # (a resend = 1 s unanswered)
    time.sleep(0.3)
    fc = _spawn(["fc.cli", "--sitl", "--sim", ep, "--gcs", f"udp:127.0.0.1:{gcs_port}",
                 "--gcs", f"udp:127.0.0.1:{gcs2_port}", "--signing-key", str(keyfile),
                 "--stats-file", str(stats), "--quiet", "--param-file", "none"], fc_log)
    out: dict = {"packets_requested": n}
    try:
        v.connect(30.0)
        v.wait(lambda: v.state.armable, 60.0, "pre-arm checks")
        v.arm()
        v.takeoff(1.0)
        v.wait(lambda: v.state.custom_mode == HOLD and v.state.armed
               and "LOCAL_POSITION_NED" in v.state.last and abs(-v.state.last["LOCAL_POSITION_NED"].z - 1.0) < 0.05,
               60.0, "hold at 1 m")
        t_hold = v.state.time_ms
        v.wait(lambda: v.state.time_ms > t_hold + 5000, 60.0, "5 s of hover")
        fc_gcs = next(iter(v.conn.clients))
        fc_signed = None
        end = time.monotonic() + 5.0
        while fc_signed is None and time.monotonic() < end:
            try:
                _, fc_signed = signed_rx.recvfrom(4096)
            except BlockingIOError:
                time.sleep(0.01)
        fc_hil = None
        end = time.monotonic() + 5.0
        while fc_hil is None and time.monotonic() < end:
            fc_hil = fc_hil_address((tmp / "sim.log").read_text(errors="replace"))
            time.sleep(0.05)
        if fc_hil is None:
            raise RuntimeError("sim-bridge did not say where the fc is")
        target = FuzzTarget(gcs=fc_gcs, hil=fc_hil, sim=("127.0.0.1", hil_port), signed_gcs=fc_signed,
                            signed_key=key)
        drops0 = {p: udp_drops(p[1]) or 0 for p in (fc_gcs, fc_hil, fc_signed)}
        t_a = v.state.time_ms

        def pump():
            for _ in range(200):
                m = v.conn.recv_match(blocking=False)
                if m is None:
                    break
                v._note(m)
            try:
                while True:
                    signed_rx.recvfrom(4096)
            except BlockingIOError:
                pass

        log(f"fuzzing: {n} hostile datagrams at a vehicle hovering at 1 m ...")
        res = fuzz(target, n, seed=seed, rate=8000.0, pump=pump)
        pump()
        v.drain(0.5)
        t_b = v.state.time_ms
        out["fuzz_wall_s"] = round(res.wall_s, 1)
        out["fuzz_sim_s"] = round((t_b - t_a) * 1e-3, 1)
        out["sent"] = res.sent
        out["forged_sim_address"] = res.spoofing
        out["kernel_drops"] = {f"{a[0]}:{a[1]}": (udp_drops(a[1]) or 0) - d for a, d in drops0.items()}
        # commands still answered (each must be ACCEPTED), from the unsigned link and the signed one
        answered = {}
        for name, cmd, p in (("REQUEST_MESSAGE", ML.MAV_CMD_REQUEST_MESSAGE, (148,)),
                             ("DO_GRIPPER", ML.MAV_CMD_DO_GRIPPER, (1, 0)),
                             ("SET_MESSAGE_INTERVAL", ML.MAV_CMD_SET_MESSAGE_INTERVAL, (30, 50000))):
            t0 = time.monotonic()
            r = v.command(cmd, *p, raise_on_refusal=False)
            answered[name] = {"result": r, "wall_s": round(time.monotonic() - t0, 3)}
        v.param_get("MIS_TAKEOFF_ALT")
        answered["PARAM_REQUEST_READ"] = {"result": 0}
        e = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        frame = bytes(e.command_long_encode(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(e))
        pump()  # empty the signed link's socket first: a full buffer would drop the answer
        signed_rx.sendto(sign_frame(frame, key, 0, now_timestamp() + 10 ** 6), fc_signed)
        got = None
        end = time.monotonic() + 3.0
        par = mavlink.MAVLink(None)
        par.robust_parsing = True
        while got is None and time.monotonic() < end:
            try:
                data, src = signed_rx.recvfrom(4096)
            except BlockingIOError:
                time.sleep(0.005)
                continue
            for m in par.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == ML.MAV_CMD_REQUEST_MESSAGE:
                    got = m.result
        answered["signed link: REQUEST_MESSAGE"] = {"result": got}
        out["answered"] = answered
        alive = sim.poll() is None and fc.poll() is None
        # data-link loss on the wall clock: no heartbeat from now on, NAV_DLL_ACT 3 (LAND)
        v.param_set("COM_DL_LOSS_T", 2.0)
        v.param_set("NAV_DLL_ACT", 3)
        v.command(ML.MAV_CMD_REQUEST_MESSAGE, 148)  # pumps (and so heartbeats) one last time
        t_last_hb = v._next_hb - 1.0  # when the client sent its last heartbeat (it sends them at 1 Hz)
        t_lost = t_disarm = None
        n_text = len(v.state.statustext)
        end = time.monotonic() + 60.0
        while time.monotonic() < end and t_disarm is None:
            m = v.conn.recv_match(blocking=True, timeout=0.05)  # reading without pump(): no heartbeats
            if m is None:
                continue
            v._note(m)
            if t_lost is None and any("Data link lost" in t for _, _, t in v.state.statustext[n_text:]):
                t_lost = time.monotonic()
            if t_lost is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 \
                    and not m.base_mode & 128:
                t_disarm = time.monotonic()
        out["data_link_loss"] = {
            "detected_after_wall_s": None if t_lost is None else round(t_lost - t_last_hb, 2),
            "disarmed_after_wall_s": None if t_disarm is None else round(t_disarm - t_last_hb, 2),
            "COM_DL_LOSS_T": 2.0}
        out["alive_after_fuzz"] = alive
    finally:
        v.close()
        signed_rx.close()
        rc_sim = _stop(sim)
        rc_fc = _stop(fc)
        sim_log.close()
        fc_log.close()
    sim_out = (tmp / "sim.log").read_text(errors="replace")
    fc_out = (tmp / "fc.log").read_text(errors="replace")
    done = sim_done(sim_out) or {}
    st = json.loads(stats.read_text()) if stats.exists() else {}
    t, alt = _read_csv(csv)
    ta, tb = t_a * 1e-3, t_b * 1e-3
    ref = statistics.fmean(a for tt, a in zip(t, alt) if ta - 2.0 <= tt < ta)  # the hover just before
    during = [a for tt, a in zip(t, alt) if ta <= tt <= tb]
    out.update({
        "sim": done, "fc": {**{k: st.get(k) for k in ("steps", "duplicates", "stale", "faults", "hil", "latency_us",
                                                      "steps_per_s", "failsafes")},
                            "gcs_rx_errors": (st.get("gcs") or {}).get("errors"),
                            "gcs_rx_packets": (st.get("gcs") or {}).get("rx_packets"),
                            "refused": (st.get("gcs") or {}).get("refused")},
        "exit_codes": {"sim-bridge": rc_sim, "fc": rc_fc},
        "tracebacks": ("Traceback" in sim_out) + ("Traceback" in fc_out),
        "alt_ref_m": round(ref, 4),
        "alt_dev_max_m": round(max(abs(a - ref) for a in during), 4) if during else None,
        "alt_dev_from_1m_max_m": round(max(abs(a - 1.0) for a in during), 4) if during else None,
        "logs": str(tmp),
    })
    crashes = int(not out.get("alive_after_fuzz", False)) + int(rc_sim not in (0, None)) + int(rc_fc not in (0, None))
    crashes += out["tracebacks"] + len(st.get("faults") or {})
    out["crashes"] = crashes
    steps_sim = done.get("steps")
    steps_fc = st.get("steps")
    if steps_sim is None or steps_fc is None:
        out["missed_steps"] = out["extra_steps"] = None
    else:  # lockstep: the simulator integrates a step only after its reply; the last one may be pending
        answered = steps_fc - st.get("duplicates", 0)
        out["missed_steps"] = done.get("resends", 0) + max(0, steps_sim - answered)
        out["extra_steps"] = max(0, answered - steps_sim - 1)  # stepped on a sample the simulator never sent
    return out


# --- 2. failsafes, in-process ------------------------------------------------------------------------------
def _first(r: Rig, name: str) -> dict | None:
    return next((h for h in r.c.fs.history if h["name"] == name), None)


def _fs_case(name, fs_name, setup, params=None, events=(), run_s=40.0, bound=None, safe="landed, disarmed"):
    r = Rig(hover_scenario(HOVER_SCENARIO, events=events), params=params)
    r.take_off(1.0)
    t0 = setup(r)
    r.run(run_s, lambda: not r.c.armed if safe != "HOLD" else bool(r.c.fs.history))
    if safe != "HOLD":
        r.run(0.5)
    rec = _first(r, fs_name)
    i0 = next(i for i, t in enumerate(r.track.t) if t >= t0)
    row = {"case": name, "failsafe": fs_name, "triggered": rec is not None, "safe_state": safe,
           "detect_s": None, "safe_s": None, "bound_s": bound(r) if bound else None,
           "tilt_max_deg": round(max(r.track.tilt_deg[i0:]), 1), "drift_max_m": round(max(r.track.dist[i0:]), 2)}
    if rec is not None:
        row["detect_s"] = round(rec["wall"] - t0, 2)
        if rec["safe_wall"] is not None:
            row["safe_s"] = round(rec["safe_wall"] - t0, 2)
    reached = (r.c.mode == "HOLD" and r.c.armed) if safe == "HOLD" else (not r.c.armed and r.alt < 0.05)
    row["reached"] = bool(reached and rec is not None)
    row["within_bound"] = bool(row["reached"] and row["bound_s"] is not None and row["safe_s"] is not None
                               and row["safe_s"] <= row["bound_s"])
    return row


def failsafes() -> list[dict]:
    # LAND at MPC_LAND_SPEED from 1 m, COM_DISARM_LAND, land detector (LNDMC_TRIG_TIME 0.5 s after
    # the descent stopped with the thrust below hover: about 0.6 s measured; 1 s allowed)
    land_from_1m = 1.0 / 0.4 + 2.0 + 1.0
    blind = BlindLanding(1.0, 0.0, 0.4).duration_s

    def dll(act):
        def setup(r):
            r.c.gcs_heartbeat(r.c.now_us)
            return r.t
        return setup

    def corrupt(fn):
        def setup(r):
            r.corrupt = fn
            return r.t
        return setup

    def nan_imu(s):
        s.ax, s.gy = NAN, math.inf
        return s

    def no_baro(s):
        s.pressure_alt_m = NAN
        return s

    def bias(s):
        s.az -= 2.5
        return s

    frozen_state = {}

    def frozen(s):
        if not frozen_state:
            frozen_state.update({k: getattr(s, k) for k in ("ax", "ay", "az", "gx", "gy", "gz")})
        for k, v in frozen_state.items():
            setattr(s, k, v)
        return s

    def gps_off(r):
        t0 = r.t
        r.gps_drop = lambda t: t >= t0
        return t0

    def offboard(r):
        c = r.c
        for k in range(20):
            c.offboard_setpoint(c.now_us, 1, 2552, 0.0, 0.0, -1.2, 0, 0, 0, 0, 0)
            if k == 3:
                c.set_mode_name("OFFBOARD")
            r.run(0.1)
        return r.t

    def realtime_gap(r):
        t0 = r.t
        r.drop = lambda t: t >= t0
        return t0

    def nonfinite(r):
        real = r.core.estimate

        def broken(s):
            e = real(s)
            e.z = NAN
            return e
        r.core.estimate = broken
        return r.t

    def at(t):
        def setup(r):
            return t
        return setup

    p = {"COM_DL_LOSS_T": 2.0, "COM_DLL_LAND_T": 3.0}
    cases = [
        ("data link lost, NAV_DLL_ACT 1", "data_link_lost", dll(1), dict(p, NAV_DLL_ACT=1), (),
         lambda r: 2.0 + 3.0 + land_from_1m),
        ("data link lost, NAV_DLL_ACT 3", "data_link_lost", dll(3), dict(p, NAV_DLL_ACT=3), (),
         lambda r: 2.0 + land_from_1m),
        ("offboard setpoints stop", "offboard_lost", offboard, None, (), lambda r: 0.5 + 0.01),
        ("IMU samples NaN / inf", "sensor_bad", corrupt(nan_imu), None, (), lambda r: 0.1 + blind + 0.05),
        ("IMU samples frozen", "sensor_frozen", corrupt(frozen), None, (), lambda r: 0.1 + blind + 0.05),
        ("no samples (--realtime gap)", "sensor_lost", realtime_gap, None, (), lambda r: 0.5 + blind + 0.05),
        ("state estimate NaN", "estimate_nonfinite", nonfinite, None, (), lambda r: blind + 0.05),
        ("baro NaN", "altitude_lost", corrupt(no_baro), None, (), lambda r: 0.5 + land_from_1m),
        ("GPS lost", "position_lost", gps_off, None, (), lambda r: 1.0 + 1.0 + land_from_1m),
        ("accel bias 2.5 m/s^2 (observer diverges)", "estimator_diverged", corrupt(bias), None, (),
         lambda r: 10.0 + land_from_1m),
        ("payload beyond ASMC_M_MAX", "mass_pinned", at(8.0), {"ASMC_M_MAX": 0.6}, (Event(t=8.0, mass=0.75),),
         lambda r: 2.0 + 3.0 + land_from_1m),
        ("payload heavier than the motors lift", "thrust_margin", at(8.0), None, (Event(t=8.0, mass=1.05),),
         lambda r: 2.0 * 1.0 + 1.0 + land_from_1m),
    ]
    rows = []
    for name, fs_name, setup, params, events, bound in cases:
        safe = "HOLD" if fs_name == "offboard_lost" else (
            "motors off" if fs_name in ("sensor_bad", "sensor_frozen", "sensor_lost", "estimate_nonfinite")
            else "landed, disarmed")
        rows.append(_fs_case(name, fs_name, setup, params, events, bound=bound, safe=safe))
        log(f"  failsafe: {name}: {rows[-1]['safe_s']} s")
    return rows


# --- 3. real-time sensor loss through the real daemon --------------------------------------------------------
def realtime_sensor_loss(rate_hz: float = 250.0, loss_after_s: float = 6.0) -> dict:
    """A real-time simulator in this process (World stepped on the wall clock with the last controls
    received, as `sim-bridge --realtime`) serving the real `fc --sitl --realtime`; it stops sending
    HIL_SENSOR (and GPS) at ``loss_after_s`` of flight and keeps integrating. Judged by its truth."""
    from pymavlink.dialects.v20 import common as mavlink

    from fc.links import hil
    from mavlink_tools.launch import free_port
    from sim_bridge.world import World

    ML = mavlink
    sc = hover_scenario(HOVER_SCENARIO)
    from dataclasses import replace

    sc = replace(sc, rate_hz=rate_hz)
    world = World(sc)
    hil_port, gcs_port = free_port(), free_port()
    sim = hil.open_sim_link(hil.parse_endpoint(f"udp:127.0.0.1:{hil_port}"))
    tmp = Path(tempfile.mkdtemp(prefix="robust-rt-"))
    fc_log = open(tmp / "fc.log", "wb")  # noqa: SIM115
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", gcs_port))
    gcs.setblocking(False)
    fc = _spawn(["fc.cli", "--sitl", "--realtime", "--rate", str(rate_hz), "--sim", f"udp:127.0.0.1:{hil_port}",
                 "--gcs", f"udp:127.0.0.1:{gcs_port}", "--quiet", "--param-file", "none"], fc_log)
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    par = mavlink.MAVLink(None)
    par.robust_parsing = True
    cmd = hil.msg_to_cmd(hil.cmd_to_msg(hil.ActuatorCommand()))
    texts: list[tuple[float, str]] = []
    fc_addr = None
    out = {"rate_hz": rate_hz}
    try:
        end = time.monotonic() + 20
        while sim.peer is None and time.monotonic() < end:
            sim.recv()
            time.sleep(0.01)
        if sim.peer is None:
            raise RuntimeError("no fc")
        dt = 1.0 / rate_hz
        sample = world.first_sample()
        t0 = time.perf_counter()
        k = 0
        state = "boot"
        t_takeoff = t_loss = t_lost_text = t_off = None
        alt_at_loss = None
        tilt_max = 0.0
        dist0 = None
        dist_max = 0.0
        while True:
            k += 1
            due = t0 + k * dt
            for _t, m in sim.recv():
                if m.get_msgId() == hil.MSG_HIL_ACTUATOR_CONTROLS:
                    hil.msg_to_cmd(m, cmd)
            while True:
                try:
                    data, addr = gcs.recvfrom(4096)
                except BlockingIOError:
                    break
                fc_addr = addr
                for m in par.parse_buffer(data) or []:
                    if m.get_type() == "STATUSTEXT":
                        texts.append((world.time_us * 1e-6, m.text))
                    elif m.get_type() == "SYS_STATUS" and state == "boot" and \
                            m.onboard_control_sensors_health & ML.MAV_SYS_STATUS_PREARM_CHECK:
                        state = "arming"
            if state == "arming" and fc_addr:
                gcs.sendto(enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc), fc_addr)
                gcs.sendto(enc.command_long_encode(1, 1, 22, 0, 0, 0, 0, NAN, NAN, NAN, 1.0).pack(enc), fc_addr)
                state = "flying"
                t_takeoff = world.time_us * 1e-6
            now = time.perf_counter()
            if due > now:
                time.sleep(due - now)
            sample = world.step(cmd.u if cmd.armed else [0.0] * 4, cmd.gripper)
            p = world.truth
            t_s = world.time_us * 1e-6
            if state == "flying" and t_s >= t_takeoff + loss_after_s:
                state = "lost"
                t_loss = t_s
                alt_at_loss = -p.z
                dist0 = (p.x, p.y)
            if state != "lost":
                gps = world.gps_due()
                if gps is not None:
                    sim.send(hil.gps_to_msg(gps))
                sim.send_bytes(sim.encode_sensor(sample))
            else:
                tilt_max = max(tilt_max, math.degrees(tilt_from_quat(p.qw, p.qx, p.qy, p.qz)))
                dist_max = max(dist_max, math.hypot(p.x - dist0[0], p.y - dist0[1]))
                if t_lost_text is None and any("Sensor data lost" in t for _, t in texts):
                    t_lost_text = t_s
                if t_off is None and not cmd.armed:
                    t_off = t_s
                if t_off is not None and t_s > t_off + 1.0 or t_s > t_loss + 30.0:
                    break
        out.update({
            "alt_at_loss_m": round(alt_at_loss, 3),
            "detect_s": None if t_lost_text is None else round(t_lost_text - t_loss, 2),
            "motors_off_s": None if t_off is None else round(t_off - t_loss, 2),
            "bound_s": round(0.5 + BlindLanding(alt_at_loss, 0.0, 0.4).duration_s + 0.2, 2),
            "alt_at_motors_off_m": round(-world.truth.z, 3),
            "tilt_max_deg": round(tilt_max, 1), "drift_max_m": round(dist_max, 2),
            "texts": [t for _, t in texts if "Sensor" in t or "Disarmed" in t],
        })
    finally:
        _stop(fc)
        fc_log.close()
        sim.close()
        gcs.close()
    return out


# --- 4. disturbance envelope -----------------------------------------------------------------------------
ENVELOPE = [
    ("mass step", "mass -50 % (0.486 -> 0.243 kg)", (Event(t=8.0, mass=0.243),)),
    ("mass step", "mass +60 % (0.486 -> 0.778 kg)", (Event(t=8.0, mass=0.778),)),
    ("force impulse", "2 N down for 0.5 s", (Event(t=8.0, force_ned=(0.0, 0.0, 2.0), duration=0.5),)),
    ("force impulse", "3 N up for 0.3 s", (Event(t=8.0, force_ned=(0.0, 0.0, -3.0), duration=0.3),)),
    ("force impulse", "2 N sideways for 0.5 s", (Event(t=8.0, force_ned=(2.0, 0.0, 0.0), duration=0.5),)),
    ("force impulse", "4 N diagonal for 0.2 s", (Event(t=8.0, force_ned=(2.83, 2.83, 0.0), duration=0.2),)),
    ("gust", "3 m/s for 2 s", (Event(t=8.0, wind_ned=(3.0, 0.0, 0.0), duration=2.0),)),
    ("gust", "6 m/s for 2 s", (Event(t=8.0, wind_ned=(0.0, 6.0, 0.0), duration=2.0),)),
    ("gust", "steady 4 m/s wind", (Event(t=8.0, wind_ned=(4.0, 0.0, 0.0)),)),
    ("motor", "motor 1 at 70 %", (Event(t=8.0, motor=1, efficiency=0.7),)),
    ("motor", "motor 4 at 70 %", (Event(t=8.0, motor=4, efficiency=0.7),)),
    ("combined", "mass +60 % and motor 2 at 70 %", (Event(t=8.0, mass=0.778), Event(t=8.0, motor=2, efficiency=0.7))),
]


def envelope() -> list[dict]:
    rows = []
    for family, name, evs in ENVELOPE:
        r = Rig(hover_scenario(HOVER_SCENARIO, events=evs))
        r.take_off(1.0, settle_s=0.0)
        r.run(max(0.0, 8.0 - r.t))
        r.run(25.0, lambda r=r: not r.c.armed)
        r.run(0.5)
        tr = r.track
        i0 = next(i for i, t in enumerate(tr.t) if t >= 8.0)
        alts, t = tr.alt[i0:], tr.t[i0:]
        recovered_at = None
        if r.c.armed:
            for i in range(len(alts)):
                if all(abs(a - 1.0) < 0.05 for a in alts[i:]):
                    recovered_at = t[i] - 8.0
                    break
        fs = list(dict.fromkeys(h["name"] for h in r.c.fs.history))  # in firing order
        tilt, dist = max(tr.tilt_deg[i0:]), max(tr.dist[i0:])
        outcome = ("recovered" if r.c.armed and recovered_at is not None
                   else "landed (" + ", ".join(fs) + ")" if not r.c.armed and r.alt < 0.05 else "NOT RECOVERED")
        rows.append({"family": family, "case": name, "outcome": outcome,
                     "alt_dev_max_m": round(max(abs(a - 1.0) for a in alts), 3) if r.c.armed else None,
                     "recovery_s": None if recovered_at is None else round(recovered_at, 2),
                     "tilt_max_deg": round(tilt, 1), "drift_max_m": round(dist, 2),
                     "flipped": tilt > 60.0, "flew_away": dist > 5.0, "failsafes": fs})
        log(f"  envelope: {name}: {outcome}")
    return rows


# --- tables -------------------------------------------------------------------------------------------------
def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        v = 0.0 if abs(v) < 5e-4 else v  # no "-0"
        return f"{v:.3g}{unit}" if abs(v) < 1000 else f"{v:.0f}{unit}"
    return f"{v}{unit}"


def table(rows: list[list], head: list[str]) -> str:
    w = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(head)]
    line = lambda r: "| " + " | ".join(str(c).ljust(w[i]) for i, c in enumerate(r)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (x + 2) for x in w) + "|"] + [line(r) for r in rows])


def report(res: dict) -> str:
    out = []
    if "fuzz" in res:
        f = res["fuzz"]
        out.append(f"## 1. Hostile packets at a flying vehicle (lockstep, UDP): {sum(f['sent'].values())} datagrams")
        rows = [[k.split(":")[0], k.split(":")[1], v] for k, v in sorted(f["sent"].items())]
        out.append(table(rows, ["route", "class", "datagrams"]))
        hilc = f["fc"].get("hil") or {}
        out.append("")
        out.append(table([
            ["datagrams sent", sum(f["sent"].values())],
            ["fuzzing took", f"{f['fuzz_wall_s']} s wall, {f['fuzz_sim_s']} s simulated"],
            ["simulator address forged (raw socket)", _fmt(f["forged_sim_address"])],
            ["crashes (process died, exit != 0, traceback, fault caught in the fc)", f["crashes"]],
            ["control steps missed (sim resends + samples not answered)", f["missed_steps"]],
            ["extra control steps (a sample the simulator never sent)", f["extra_steps"]],
            ["sim steps / fc steps / fc duplicates / sim resends",
             f"{f['sim'].get('steps')} / {f['fc'].get('steps')} / {f['fc'].get('duplicates')} / {f['sim'].get('resends')}"],
            ["fc HIL: foreign dropped / bad parsed", f"{hilc.get('foreign')} / {hilc.get('bad')}"],
            ["fc GCS rx errors by kind", ", ".join(f"{k} {v}" for k, v in sorted((f['fc'].get('gcs_rx_errors') or {}).items()) if v) or "-"],
            ["fc GCS messages handled / hostile values refused (DENIED, ignored, not applied)",
             f"{f['fc'].get('gcs_rx_packets')} / {f['fc'].get('refused')}"],
            ["kernel drops at the fc's sockets", ", ".join(f"{k} {v}" for k, v in f["kernel_drops"].items())],
            ["worst altitude deviation (from the pre-fuzz hover / from 1 m)",
             f"{_fmt(f['alt_dev_max_m'] * 100, ' cm')} / {_fmt(f['alt_dev_from_1m_max_m'] * 100, ' cm')}"],
            ["fc latency p50 / p99 (all steps)", f"{(f['fc'].get('latency_us') or {}).get('p50')} / "
                                                  f"{(f['fc'].get('latency_us') or {}).get('p99')} us"],
            ["commands after the fuzzing", ", ".join(f"{k} {'ACCEPTED' if a['result'] == 0 else a['result']}"
                                                     for k, a in f["answered"].items())],
            ["data-link loss (COM_DL_LOSS_T 2 s, wall): detected / disarmed after",
             f"{f['data_link_loss']['detected_after_wall_s']} s / {f['data_link_loss']['disarmed_after_wall_s']} s"],
        ], ["measure", "result"]))
    if "failsafes" in res:
        out.append("\n## 2. Failsafes (in-process, simulated time from the fault)")
        rows = [[r["case"], r["failsafe"], _fmt(r["detect_s"], " s"), r["safe_state"], _fmt(r["safe_s"], " s"),
                 _fmt(r["bound_s"], " s"), "yes" if r["reached"] and r["within_bound"] else "NO",
                 _fmt(r["tilt_max_deg"], " deg"), _fmt(r["drift_max_m"], " m")] for r in res["failsafes"]]
        out.append(table(rows, ["fault", "failsafe", "detected", "safe state", "reached after", "bound", "ok",
                                "max tilt", "max drift"]))
    if "realtime" in res:
        r = res["realtime"]
        out.append("\n## 3. Sensor stream lost, real `fc --sitl --realtime` (simulated = wall time)")
        out.append(table([[f"{r['rate_hz']:g} Hz", _fmt(r["alt_at_loss_m"], " m"), _fmt(r["detect_s"], " s"),
                           _fmt(r["motors_off_s"], " s"), _fmt(r["bound_s"], " s"), _fmt(r["alt_at_motors_off_m"], " m"),
                           _fmt(r["tilt_max_deg"], " deg"), _fmt(r["drift_max_m"], " m")]],
                         ["rate", "height at loss", "detected", "motors off after", "bound", "height then",
                          "max tilt", "max drift"]))
    if "envelope" in res:
        out.append("\n## 4. Disturbance envelope (in-process, hover at 1 m, event at t = 8 s)")
        rows = [[r["family"], r["case"], r["outcome"], _fmt(r["alt_dev_max_m"], " m"),
                 "never left" if r["recovery_s"] == 0 else _fmt(r["recovery_s"], " s"),
                 _fmt(r["tilt_max_deg"], " deg"), _fmt(r["drift_max_m"], " m")] for r in res["envelope"]]
        out.append(table(rows, ["family", "case", "outcome", "max alt dev", "back within 5 cm", "max tilt",
                                "max drift"]))
        worst = {}
        for r in res["envelope"]:
            w = worst.setdefault(r["family"], r)
            if (r["tilt_max_deg"], r["alt_dev_max_m"] or 9) > (w["tilt_max_deg"], w["alt_dev_max_m"] or 9):
                worst[r["family"]] = r
        out.append("\nWorst case per family: " + "; ".join(
            f"{k}: {w['case']} ({w['outcome']}, tilt {w['tilt_max_deg']} deg, alt dev {_fmt(w['alt_dev_max_m'], ' m')})"
            for k, w in worst.items()))
        out.append("Flipped: " + str(sum(r["flipped"] for r in res["envelope"])) + "; flew away: "
                   + str(sum(r["flew_away"] for r in res["envelope"])) + f" (of {len(res['envelope'])}).")
    from bench import faults

    more = faults.report(res)
    if more:
        out.append("\n" + more)
    return "\n".join(out)


BEGIN, END = "<!-- robust:begin -->", "<!-- robust:end -->"
ALL_PARTS = ("fuzz", "failsafes", "realtime", "envelope", "injection", "lossy", "restarts", "peers", "soak")


def write_doc(path: Path, res: dict) -> None:
    """Replace the generated section of docs/ROBUSTNESS.md with this run's tables."""
    meta = res["meta"]
    body = (f"Generated by `make robust` (`{meta['command'].strip()}`) on {meta['date']}, Python "
            f"{meta['python']}, {meta['wall_s']} s; machine: {os.cpu_count()} CPUs.\n\n" + report(res).replace("## ", "### "))
    text = path.read_text() if path.exists() else f"# Robustness\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text += f"\n{BEGIN}\n{END}\n"
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    path.write_text(text[:a] + "\n" + body + "\n" + text[b:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.robust", description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=100_000, help="hostile datagrams at the flying vehicle")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", default=",".join(ALL_PARTS))
    ap.add_argument("--soak-hours", type=float, default=2.0, help="soak: simulated hours")
    ap.add_argument("--lossy-seconds", type=float, default=60.0, help="lossy lockstep: simulated seconds")
    ap.add_argument("--out", default=str(ROOT / "bench" / "robust.json"))
    ap.add_argument("--doc", default=str(ROOT / "docs" / "ROBUSTNESS.md"),
                    help="rewrite the generated section of this file from this run (full runs only; '' to skip)")
    a = ap.parse_args(argv)
    parts = [p.strip() for p in a.only.split(",") if p.strip()]
    res: dict = {"meta": {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "python": sys.version.split()[0],
                          "command": "python -m bench.robust " + " ".join(argv if argv is not None else sys.argv[1:])}}
    t0 = time.time()
    if "fuzz" in parts:
        res["fuzz"] = sitl_fuzz(a.packets, a.seed)
    if "failsafes" in parts:
        res["failsafes"] = failsafes()
    if "realtime" in parts:
        res["realtime"] = realtime_sensor_loss()
    if "envelope" in parts:
        res["envelope"] = envelope()
    from bench import faults  # the faults on the links and in the processes (issue 15)

    if "injection" in parts:
        res["injection"] = faults.injections()
    if "lossy" in parts:
        res["lossy"] = faults.lossy(a.seed, a.lossy_seconds)
    if "restarts" in parts:
        res["restarts"] = {"sim": faults.sim_restarts(5, a.seed), "fc": faults.fc_restarts(5)}
    if "peers" in parts:
        res["peers"] = faults.peers()
    if "soak" in parts:
        res["soak"] = faults.soak(a.soak_hours)
    res["meta"]["wall_s"] = round(time.time() - t0, 1)
    Path(a.out).write_text(json.dumps(res, indent=1, default=str) + "\n")
    print()
    print(report(res))
    print(f"\nwrote {a.out} ({res['meta']['wall_s']} s)")
    if a.doc and set(parts) == set(ALL_PARTS):
        write_doc(Path(a.doc), res)
        print(f"updated {a.doc}")
    ok = True
    if "fuzz" in res:
        ok &= res["fuzz"]["crashes"] == 0 and res["fuzz"]["missed_steps"] == 0 and res["fuzz"]["extra_steps"] == 0
    if "failsafes" in res:
        ok &= all(r["reached"] and r["within_bound"] for r in res["failsafes"])
    if "envelope" in res:
        ok &= not any(r["flipped"] or r["flew_away"] or r["outcome"] == "NOT RECOVERED" for r in res["envelope"])
    ok &= faults.ok(res)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
