"""Faults on the links and in the processes (docs/ROBUSTNESS.md, SPEC "HIL link faults"):

* unit: the failure injector (fc/failure.py), the lossy link (fc/links/hil/faults.py), a new
  simulation and the rest detector in the flight stack (in-process, World + FlightStack);
* real processes: lockstep over a lossy, duplicating link; a simulator restarted under a running
  fc; an fc restarted under a running simulator (it must not start from a wrong state); the GCS
  link while the simulator is lost; ``sim-bridge`` without a duration;
* failure injection through MAVSDK's failure plugin (a subprocess with a hard timeout), one
  subprocess per group of failsafes;
* 16 ground stations at once on the real GCS link: every one served, a silent one forgotten.

The long runs (60 s of lossy lockstep against a loss-free one, five restarts of each process, the
two-hour soak, 16 peers against 1 for the loop latency) are in ``make robust``.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, GcsClient, start_fc, start_sim

from fc.failure import MOTOR, OFF, OK, STUCK, FailureInjector
from fc.links import hil
from fc.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ActuatorCommand, GpsSample, SensorSample
from fc.modes import ACCEPTED, DENIED, UNSUPPORTED
from fc.registry import default_store
from mavlink_tools.launch import free_port

HOVER = ROOT / "scenarios" / "robust_hover.toml"
ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
GYRO, ACCEL, MAG, BARO, GPS = 0, 1, 2, 3, 4


def _sample(t: int, k: float = 1.0) -> SensorSample:
    return SensorSample(time_us=t, ax=0.1 * k, ay=0.2 * k, az=-9.8, gx=0.01 * k, gy=0.02 * k, gz=0.03 * k,
                        mx=0.21, my=0.0, mz=0.42, abs_pressure_hpa=955.0 + k, pressure_alt_m=488.0 + k,
                        temperature_c=15.0, fields_updated=ALL)


# -- the failure injector ------------------------------------------------------------------------
def test_failure_injector_off_stuck_ok_as_px4_sitl():
    store = default_store()
    assert store.definition("SYS_FAILURE_EN").type == "INT32" and store.get("SYS_FAILURE_EN") == 0
    f = FailureInjector(store)
    # PX4's default: refused until SYS_FAILURE_EN is 1; what we do not have is UNSUPPORTED either way
    assert f.inject(GYRO, OFF, 0)[0] == DENIED and not f.active
    assert f.inject(GYRO, 3, 0)[0] == UNSUPPORTED  # garbage
    store.set("SYS_FAILURE_EN", 1)
    for unit, ftype in ((GYRO, 3), (BARO, 4), (5, OFF), (8, OFF), (100, OFF), (MOTOR, STUCK), (99, OFF)):
        assert f.inject(unit, ftype, 0)[0] == UNSUPPORTED, (unit, ftype)
    assert f.inject(GYRO, OFF, 2)[0] == DENIED  # one gyro only
    assert f.inject(MOTOR, OFF, 5)[0] == DENIED  # four motors
    assert not f.active
    last = _sample(1000, 1.0)
    assert f.inject(GYRO, OFF, 0, last)[0] == ACCEPTED
    assert f.inject(BARO, STUCK, 1, last)[0] == ACCEPTED
    assert f.describe() == "gyro off, baro stuck" and f.sensors_failed and not f.motors_failed
    out = f.sample(_sample(2000, 2.0))
    assert out.fields_updated & FIELDS_GYRO == 0 and math.isnan(out.gx)  # OFF: not updated, no value
    assert out.fields_updated & FIELDS_BARO == FIELDS_BARO  # STUCK: updated, with the value before the failure
    assert (out.abs_pressure_hpa, out.pressure_alt_m) == (956.0, 489.0)
    assert (out.ax, out.mx, out.time_us) == (0.2, 0.21, 2000)  # the rest passes through
    assert f.inject(GYRO, STUCK, 0, out)[0] == ACCEPTED  # stuck after off: the value before the off
    out = f.sample(_sample(3000, 3.0))
    assert (out.gx, out.gy) == (0.01, 0.02) and out.fields_updated & FIELDS_GYRO == FIELDS_GYRO
    assert f.inject(GYRO, OK, 0)[0] == ACCEPTED and f.inject(BARO, OK, 0)[0] == ACCEPTED and not f.active
    # GPS: OFF drops every fix, STUCK repeats the last one before the failure (stamped now)
    fix = GpsSample(time_us=1, lat_deg=47.1, lon_deg=8.5, alt_m=488.0)
    assert f.inject(GPS, STUCK, 0, None, fix)[0] == ACCEPTED
    g = f.gps(GpsSample(time_us=2, lat_deg=47.2, lon_deg=8.6, alt_m=500.0))
    assert (g.time_us, g.lat_deg, g.alt_m) == (2, 47.1, 488.0)
    assert f.inject(GPS, OFF, 0)[0] == ACCEPTED and f.gps(fix) is None
    # a motor: 0 sent for it, the controller's own command untouched
    assert f.inject(MOTOR, OFF, 2)[0] == ACCEPTED and f.motors_failed
    cmd = ActuatorCommand(time_us=5, u=[0.5, 0.6, 0.7, 0.8], gripper=1.0, armed=True)
    out = f.motors(cmd)
    assert out.u == [0.5, 0.0, 0.7, 0.8] and cmd.u == [0.5, 0.6, 0.7, 0.8] and out.gripper == 1.0 and out.armed
    # SYS_FAILURE_EN 0 clears everything in force, and says so
    said = []
    f.say = said.append
    store.set("SYS_FAILURE_EN", 0)
    assert not f.active and f.describe() == "" and said and "cleared" in said[0]


def test_lossy_link_is_seeded_and_counts_both_ways():
    class Fake:
        codec = None

        def __init__(self):
            self.sent = []

        def send_bytes(self, b):
            self.sent.append(b)
            return True

        def recv(self, limit=0):
            return [(0, k) for k in range(100)]

    def run(seed):
        fl = hil.FaultyLink(Fake(), 0.1, 0.2, seed=seed)
        for k in range(2000):
            fl.send_bytes(bytes([k % 256]))
        got = fl.recv()
        return fl, fl.link.sent, got

    a, sent_a, got_a = run(7)
    b, sent_b, got_b = run(7)
    c, sent_c, _ = run(8)
    assert sent_a == sent_b and got_a == got_b and sent_a != sent_c  # the same seed, the same faults
    assert 130 <= a.tx_dropped <= 270 and 250 <= a.tx_duplicated <= 470  # about 10 % and 20 % of 90 %
    assert len(sent_a) == 2000 - a.tx_dropped + a.tx_duplicated
    assert len(got_a) == 100 - a.rx_dropped + a.rx_duplicated
    assert a.stats()["rx_dropped"] == a.rx_dropped
    with pytest.raises(ValueError):
        hil.FaultyLink(Fake(), 1.0, 0.0)


# -- the flight stack: a new simulation, an fc started on a vehicle in the air -------------------------
def test_new_simulation_resets_the_stack_and_keeps_parameters_and_mission():
    from bench.rig import Rig, hover_scenario
    from fc import mission as M
    from sim_bridge.world import World

    r = Rig(hover_scenario(str(HOVER)))
    r.store.set("MIS_TAKEOFF_ALT", 2.5)
    item = M.MissionItem(seq=0, frame=3, command=M.NAV_WAYPOINT, x=int(47.3977e7), y=int(8.5456e7), z=2.0)
    r.c.replace_mission([item])
    r.take_off(2.5)
    m_flight = r.core.mass_hat
    assert r.c.armed and r.c.in_air
    r.stack.new_simulation("new simulation (test)")
    assert not r.c.armed and not r.c.in_air and r.c.home is None
    assert not r.core.est.converged and not r.core.est.alt_valid  # back to the unaligned estimator
    assert r.store.get("MIS_TAKEOFF_ALT") == 2.5 and len(r.c.mission) == 1  # kept
    assert any("Disarmed: new simulation" in t for t in r.texts())
    # the new simulation: time starts again at 0, the estimate converges on the ground, then it flies
    r.world = World(r.scenario)
    r.sample = r.world.first_sample()
    assert r.run(20.0, lambda: r.c.armable) and abs(r.core.est.z) < 0.05
    assert r.core.mass_hat != m_flight or r.core.mass_hat == r.store.get("ASMC_M0")  # the initial guess again
    r.take_off(2.5)
    assert abs(r.alt - 2.5) < 0.1  # (MIS_TAKEOFF_ALT, kept: a take-off goes at least that high)


def test_fc_started_on_a_vehicle_in_the_air_aligns_once_it_is_at_rest():
    """An fc restarted under a running simulator mid-flight: its first samples are of a vehicle
    hovering at 3 m that falls once the new fc answers with its motors off. The estimator must not
    keep the baro zero and GPS origin of the air (seen: z = +3.00 m reported on the ground)."""
    from bench.rig import Rig, hover_scenario
    from fc.stack import FlightStack

    r = Rig(hover_scenario(str(HOVER)))
    r.take_off(3.0)
    assert abs(r.alt - 3.0) < 0.1
    # a new fc process: a new stack on the same world, from the next sample on
    r.stack = FlightStack(r.vehicle, default_store(), clock=lambda: r.world.time_us * 1e-6)
    r.core, r.c = r.stack.core, r.stack.commander
    r.run(0.6)  # falling (the new fc is disarmed): no converged estimate, arming refused
    assert r.alt > 0.5 and not r.core.est.converged and r.c.arm(r.c.now_us)[0] == DENIED
    assert r.run(20.0, lambda: r.c.armable), r.texts()
    assert r.alt < 0.05  # it fell and lies on the ground
    e = r.core.est
    assert abs(e.z) < 0.1 and e.converged, e.z  # (the bug: +2.95)
    assert r.stack.estimator_resets >= 2 and not r.stack.settling
    assert any("at rest" in t for t in r.texts())
    r.take_off(1.0)
    assert abs(r.alt - 1.0) < 0.1  # and it flies from there


def test_a_vehicle_at_rest_from_the_start_is_not_realigned():
    from bench.rig import Rig, hover_scenario

    for path in (HOVER, ROOT / "scenarios" / "noise_high.toml"):
        r = Rig(hover_scenario(str(path)))
        r.take_off(1.0)
        assert r.stack.estimator_resets == 0 and not r.stack.settling, path


# -- real processes -----------------------------------------------------------------------------
def _stats(path: Path) -> dict:
    return json.loads(path.read_text())


def _truth_t(csv: Path) -> list[float]:
    return [float(ln.split(",", 1)[0]) for ln in csv.read_text().splitlines()[1:] if ln]


def _fly_to(c: GcsClient, alt: float, timeout: float = 40.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = c.recv_match("SYS_STATUS", timeout=1.0)
        if st is not None and st.onboard_control_sensors_health & 0x10000000:  # pre-arm checks pass
            break
    ack = c.command_long(400, 1)
    assert ack is not None and ack.result == 0, (ack, c.statustext[-5:])
    ack = c.command_long(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)  # NaN alt: MIS_TAKEOFF_ALT
    assert ack is not None and ack.result == 0, (ack, c.statustext[-5:])
    m = c.recv_match("LOCAL_POSITION_NED", timeout, lambda m: -m.z > alt - 0.1)
    assert m is not None, c.statustext[-8:]


def test_lossy_link_lockstep_never_double_steps(sitl, tmp_path):
    """2 % loss and 2 % duplication of every HIL datagram both ways (seeded), resend after 10 ms:
    the simulator integrates every step exactly once, the fc steps once per new sample."""
    sim_stats = tmp_path / "sim-stats.json"
    s = sitl(scenario=HOVER, duration=8.0, sim_args=["--link-loss", "0.02", "--link-dup", "0.02",
                                                      "--resend-ms", "10", "--status-interval", "0",
                                                      "--stats-file", str(sim_stats)],
             fc_args=["--param", "MIS_TAKEOFF_ALT=1.0", "--quiet"])
    _fly_to(s.gcs, 1.0)
    assert s.sim.wait(60) == 0, s.describe()  # it reached its duration: no stall it could not recover
    assert s.fc.stop(signal.SIGTERM) == 0
    assert "Traceback" not in s.sim.err() + s.fc.err()
    st, ss = _stats(s.stats), _stats(sim_stats)
    t = _truth_t(s.truth_csv)
    dt = 1.0 / 250.0
    assert len(t) == ss["steps"] + 1 or len(t) == ss["steps"], (len(t), ss["steps"])
    assert all(abs(b - a - dt) < 1e-6 for a, b in zip(t, t[1:])), "a step integrated twice or skipped"
    lf = ss["link_faults"]
    assert lf["tx_dropped"] > 10 and lf["rx_dropped"] > 10 and lf["tx_duplicated"] > 10 and lf["rx_duplicated"] > 10
    # the fc stepped once per new sample: every other sample it got was a repeat, answered again
    assert st["steps"] - ss["steps"] in (0, 1), (st["steps"], ss["steps"])
    assert st["hil"]["dups"] > 0 and st["hil"]["resends"] == st["hil"]["dups"] and st["faults"] == {}
    # the simulator resent what was lost, and took each repeated reply for what it was
    assert ss["hil"]["resends"] > 0 and ss["hil"]["dups"] > 0 and ss["hil"]["late"] > 0
    assert ss["hil"]["stale"] == 0


def _sim_args(csv: Path, stats: Path | None = None) -> list[str]:
    out = ["--scenario", str(HOVER), "--speed", "0", "--duration", "0", "--log", str(csv), "--status-interval", "0"]
    return out + (["--stats-file", str(stats)] if stats else [])


def _wait_text(c: GcsClient, needle: str, timeout: float) -> str | None:
    """The STATUSTEXT (chunks joined: a text over 50 bytes comes in several) from ``needle`` on."""
    end = time.monotonic() + timeout
    while True:
        joined = "".join(c.statustext)
        k = joined.find(needle)
        if k >= 0:
            c.drain(0.3)  # (the text's later chunks)
            return "".join(c.statustext)[k:k + 200]
        if time.monotonic() > end:
            return None
        c.recv(0.1)


def test_simulator_restart_is_a_new_simulation(procs, gcs_client, tmp_path):
    """The simulator is killed mid-flight and started again: the fc's GCS link stays up (on the
    wall clock, CRITICAL, while the simulator is lost), the new simulation disarms and resets the
    estimator, starts a new flight log, and the vehicle flies again in the new simulation."""
    hil_port, gcs_port = free_port(), free_port()
    ep = f"udp:127.0.0.1:{hil_port}"
    c = gcs_client(gcs_port)
    logs = tmp_path / "logs"
    sim = start_sim(procs, ep, *_sim_args(tmp_path / "truth1.csv"))
    fc = start_fc(procs, ep, gcs_port, "--log-dir", str(logs), "--stats-file", str(tmp_path / "fc.json"),
                  "--param", "MIS_TAKEOFF_ALT=1.0", "--quiet")
    assert c.wait_heartbeat(20) is not None, fc.describe()
    _fly_to(c, 1.0)
    assert sim.stop(signal.SIGTERM) == 0  # (its truth CSV is then whole: the fc's log is checked against it)
    # lost: heartbeats go on, CRITICAL, with a STATUSTEXT naming the simulator
    assert _wait_text(c, f"Simulator lost: no HIL_SENSOR from {ep}", 5.0), c.statustext[-5:]
    hb = c.recv_match("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1 and m.system_status == 5)
    assert hb is not None, "no CRITICAL heartbeat while the simulator is lost"
    hb2 = c.recv_match("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb2 is not None  # (still 1 Hz)
    sim2 = start_sim(procs, ep, *_sim_args(tmp_path / "truth2.csv"))
    text = _wait_text(c, "Simulator restarted", 20.0)
    assert text and "new simulation, disarmed, estimator and controller reset" in text, c.statustext[-8:]
    hb = c.recv_match("HEARTBEAT", 5.0, lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128
                      and m.system_status != 5)
    assert hb is not None, c.statustext[-5:]
    assert "-> 0.000 s)" in text  # simulated time restarted with the simulation
    _fly_to(c, 1.0)  # the estimate converged at rest in the new simulation, and it flies
    assert sim2.alive() and fc.alive()
    assert sim2.stop() == 0 and fc.stop() == 0 and "Traceback" not in fc.err()
    t2 = _truth_t(tmp_path / "truth2.csv")
    assert t2 and t2[0] == 0.0
    st = _stats(tmp_path / "fc.json")
    assert st["new_simulations"] == 1 and st["sim_lost"] >= 1 and st["faults"] == {}
    files = sorted(logs.glob("*.ulg"))
    assert len(files) >= 2, files  # the first simulation's log, and the new one's
    from mavlink_tools.logs import load_flight

    first = load_flight(files[0])
    t1 = _truth_t(tmp_path / "truth1.csv")
    # the first flight's log is complete up to the simulator's death (its last answered sample)
    assert abs(first["t"][-1] - t1[-1]) < 0.01, (first["t"][-1], t1[-1])
    second = load_flight(files[1])
    assert second["t"][0] < 0.1  # the new simulation's log, from its start


def test_fc_restart_under_a_running_simulator(procs, gcs_client, tmp_path):
    """The fc is killed at 3 m and started again: the simulator hands the lockstep to the new fc,
    the vehicle falls (the new fc is disarmed), and the new fc's estimate on the ground reads
    z = 0, not the +3 m of a baro zero taken in the air."""
    hil_port, gcs_port = free_port(), free_port()
    ep = f"udp:127.0.0.1:{hil_port}"
    c = gcs_client(gcs_port)
    sim = start_sim(procs, ep, *_sim_args(tmp_path / "truth.csv", tmp_path / "sim.json"))
    fc = start_fc(procs, ep, gcs_port, "--param", "MIS_TAKEOFF_ALT=3.0", "--quiet")
    assert c.wait_heartbeat(20) is not None, fc.describe()
    _fly_to(c, 3.0)
    fc.stop(signal.SIGKILL)
    fc2 = start_fc(procs, ep, gcs_port, "--stats-file", str(tmp_path / "fc2.json"), "--quiet")
    n0 = len(c.statustext)
    end = time.monotonic() + 40
    armable_z = None
    while time.monotonic() < end and armable_z is None:
        st = c.recv_match("SYS_STATUS", 1.0)
        if st is not None and st.onboard_control_sensors_health & 0x10000000 and "Vehicle at rest" in "".join(
                c.statustext[n0:]):
            lp = c.recv_match("LOCAL_POSITION_NED", 2.0)
            armable_z = lp.z if lp is not None else None
    assert armable_z is not None, c.statustext[n0:]
    assert abs(armable_z) < 0.15, armable_z  # (the bug: +2.95 m)
    assert "Vehicle moving before the estimator converged" in "".join(c.statustext[n0:])
    assert sim.alive() and fc2.alive()
    assert fc2.stop() == 0 and "Traceback" not in fc2.err()
    st = _stats(tmp_path / "fc2.json")
    assert st["estimator_resets_at_rest"] >= 2 and st["faults"] == {}


def test_sim_bridge_runs_until_stopped_without_a_duration(procs, tmp_path):
    from sim_bridge.cli import scenario_has_duration

    assert scenario_has_duration(str(HOVER)) and not scenario_has_duration(None)
    bare = tmp_path / "bare.toml"
    bare.write_text("seed = 3\n")
    assert not scenario_has_duration(str(bare))
    lines = {}
    for name, args in (("bundled", ["--scenario", str(HOVER)]), ("bare", ["--scenario", str(bare)]), ("none", [])):
        port = free_port()
        p = start_sim(procs, f"udp:127.0.0.1:{port}", "--speed", "0", *args)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        enc = hil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        end = time.monotonic() + 15
        while time.monotonic() < end and "lockstep," not in p.out():
            peer.sendto(hil.heartbeat_msg().pack(enc), ("127.0.0.1", port))
            time.sleep(0.2)
        peer.close()
        lines[name] = next((ln for ln in p.out().splitlines() if "lockstep," in ln), "")
        p.stop()
    assert "until t=30" in lines["bundled"], lines
    assert lines["bare"] and "until" not in lines["bare"], lines
    assert lines["none"] and "until" not in lines["none"], lines


def test_sim_bridge_link_fault_options_are_checked(procs, tmp_path):
    for args, what in ((["--link-loss", "1.0"], "--link-loss"), (["--link-dup", "-0.1"], "--link-dup"),
                       (["--resend-ms", "0"], "--resend-ms"),
                       (["--listen", "tcp:127.0.0.1:1", "--link-loss", "0.1"], "UDP"),
                       (["--stats-file", str(tmp_path / "no" / "such" / "dir.json")], "--stats-file")):
        r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", *args], capture_output=True, text=True,
                           timeout=30, cwd=ROOT)
        assert r.returncode == 2 and what in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


# -- failure injection through MAVSDK (docs/ROBUSTNESS.md, "Failure injection") ----------------------
def _truth_summary(csv: Path) -> str:
    """What the simulator saw (for a failure's message): per 10 s of sim time, the highest truth
    altitude, m, and the mean motor speed, rad/s."""
    try:
        rows = csv.read_text().splitlines()[1:]
    except OSError as exc:
        return f"(no truth log: {exc})"
    spans: dict[int, list[float]] = {}
    for ln in rows:
        f = ln.split(",")
        if len(f) < 18:
            continue
        s = spans.setdefault(int(float(f[0]) // 10), [0.0, 0.0, 0])
        s[0] = max(s[0], -float(f[3]))
        s[1] += sum(float(w) for w in f[14:18]) / 4
        s[2] += 1
    return "truth per 10 s (t0: max alt m, mean w rad/s): " + ", ".join(
        f"{k * 10}: {v[0]:.2f}, {v[1] / max(v[2], 1):.0f}" for k, v in sorted(spans.items()))


def _mavsdk(job: str, procs, tmp_path, fc_args=(), timeout: float = 120.0):
    hil_port, gcs_port = free_port(), free_port()
    ep = f"udp:127.0.0.1:{hil_port}"
    csv = tmp_path / f"truth-{job}.csv"
    start_sim(procs, ep, *_sim_args(csv))
    fc = start_fc(procs, ep, gcs_port, "--quiet", *fc_args)
    script = Path(__file__).with_name("mavsdk_failure_client.py")
    try:
        r = subprocess.run([sys.executable, str(script), str(gcs_port), job], capture_output=True, text=True,
                           timeout=timeout, start_new_session=True, env=dict(os.environ))
    except subprocess.TimeoutExpired:  # run() has killed it
        pytest.fail(f"MAVSDK client timed out after {timeout} s\n" + fc.describe())
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert lines, r.stderr[-3000:]
    out = json.loads(lines[-1])
    if not out["ok"]:  # the client's error first: a long assertion repr gets cut in the middle
        pytest.fail(f"{out.get('error')}\n{_truth_summary(csv)}\n{out.get('trace', '')}\n{fc.describe()}")
    return out, csv


@pytest.mark.parametrize("job,expect", [
    ("imu", {"gyro off": "Sensor data unusable: blind landing", "accel off": "Sensor data unusable: blind landing",
             "imu stuck": "Sensor data frozen: blind landing"}),
    ("nav", {"baro off": "Altitude estimate lost (no baro): LAND", "gps off": "Position estimate lost (no GPS): LAND"}),
])
def test_mavsdk_failure_injection_reaches_each_sensor_failsafe(job, expect, procs, tmp_path):
    """In a hover, each injected failure ends in its failsafe's safe state (disarmed on the
    ground) with its STATUSTEXT; OK clears it and the vehicle flies again."""
    out, _ = _mavsdk(job, procs, tmp_path)
    got = {c["case"]: c for c in out["cases"]}
    assert set(got) == set(expect)
    for name, text in expect.items():
        c = got[name]
        assert all(r == "SUCCESS" for r in c["inject"] + c["clear"]), c
        assert any(text in t for t in c["said"]), c


def test_mavsdk_failure_injection_on_the_ground(procs, tmp_path):
    """mag OFF: arming refused (mag unhealthy); motor 1 OFF: the simulator's motor 1 stops while the
    other three idle; an unsupported unit / type: UNSUPPORTED."""
    out, csv = _mavsdk("ground", procs, tmp_path)
    got = {c["case"]: c for c in out["cases"]}
    assert got["mag off"]["inject"] == ["SUCCESS"] and got["mag off"]["arm"] == "COMMAND_DENIED"
    assert any("mag unhealthy" in t for t in got["mag off"]["said"]), got["mag off"]
    assert got["motor 1 off"]["inject"] == ["SUCCESS", "SUCCESS"]
    assert got["unsupported"]["inject"] == ["UNSUPPORTED", "UNSUPPORTED"]
    rows = [ln.split(",") for ln in csv.read_text().splitlines()[1:] if ln]
    stopped = [r for r in rows if float(r[15]) > 10.0 and float(r[14]) < 0.05 * float(r[15])]
    idle = [r for r in rows if float(r[14]) > 10.0 and float(r[15]) > 10.0]
    assert len(stopped) > 10 and idle, (len(stopped), len(idle))  # w1 stopped, w2 idling; and all four idling


def test_failure_injection_disabled_by_default_is_refused(procs, tmp_path):
    out, _ = _mavsdk("disabled", procs, tmp_path)
    # MAVSDK refuses by itself when its read of SYS_FAILURE_EN (INT32) is back in time (DISABLED),
    # else it sends the command and the fc refuses it (DENIED; tested exactly with pymavlink below)
    assert out["cases"][0]["inject"][0] in ("DISABLED", "DENIED"), out


def test_inject_failure_refusals_with_pymavlink(sitl):
    s = sitl(scenario=HOVER, duration=0, fc_args=["--quiet"])
    c = s.gcs
    ack = c.command_long(420, GPS, OFF, 0)
    assert ack is not None and ack.result == DENIED
    assert _wait_text(c, "Failure injection denied: disabled (SYS_FAILURE_EN is 0)", 2.0), c.statustext
    from fc.links.gcs.params import int32_as_float

    c.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", int32_as_float(1), 6)  # INT32, PX4's bytewise encoding
    c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id.rstrip("\x00") == "SYS_FAILURE_EN")
    ack = c.command_long(420, GYRO, OFF, 3)
    assert ack is not None and ack.result == DENIED and _wait_text(c, "no gyro 3", 2.0), c.statustext[-3:]
    ack = c.command_long(420, GYRO, 7, 0)  # intermittent
    assert ack is not None and ack.result == UNSUPPORTED
    ack = c.command_long(420, GYRO, OFF, 0)
    assert ack is not None and ack.result == ACCEPTED and _wait_text(c, "Failure injected: gyro off", 2.0)
    st = c.recv_match("SYS_STATUS", 3.0, lambda m: not m.onboard_control_sensors_health & 0b1)
    assert st is not None  # the gyro is unhealthy in SYS_STATUS (MAV_SYS_STATUS_SENSOR_3D_GYRO)


# -- many ground stations ---------------------------------------------------------------------------
def test_sixteen_ground_stations_each_served_and_a_silent_one_forgotten(monkeypatch):
    """16 peers on one GCS link, each with its own heartbeat and parameter download: every one gets
    telemetry, heartbeats and its whole parameter list; one that goes silent is forgotten after the
    timeout (no more telemetry to it) and served again when it speaks again."""
    from gcs_harness import Harness
    from pymavlink.dialects.v20 import common as ML

    import fc.links.gcs.link as L

    monkeypatch.setattr(L, "PEER_TIMEOUT_S", 1.0)
    home = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    home.bind(("127.0.0.1", 0))
    h = Harness([home.getsockname()])
    port = h.gcs.ports[0]
    peers = []
    for k in range(16):
        sk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sk.bind(("127.0.0.1", 0))
        sk.setblocking(False)
        sk.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        peers.append((sk, ML.MAVLink(None, srcSystem=200 + k, srcComponent=190), ML.MAVLink(None)))
    seen = [dict() for _ in peers]

    def pump(send_hb: bool, silent: int = -1):
        for k, (sk, enc, par) in enumerate(peers):
            if send_hb and k != silent:
                sk.sendto(enc.heartbeat_encode(6, 8, 0, 0, 4).pack(enc), ("127.0.0.1", port))
            while True:
                try:
                    data = sk.recv(4096)
                except BlockingIOError:
                    break
                for m in par.parse_buffer(data) or []:
                    seen[k][m.get_type()] = seen[k].get(m.get_type(), 0) + 1

    try:
        pump(True)
        for sk, enc, _ in peers:
            sk.sendto(enc.param_request_list_encode(1, 1).pack(enc), ("127.0.0.1", port))
        t_hb = time.monotonic()
        for _ in range(300):  # 1.2 s of simulated time (the heartbeat is 1 Hz)
            h.run_for(0.004)
            due = time.monotonic() - t_hb > 0.3  # each peer's heartbeat (3 Hz of wall time)
            if due:
                t_hb = time.monotonic()
            pump(due)
        n_params = len(h.store)
        for k in range(16):
            assert seen[k].get("HEARTBEAT", 0) >= 1 and seen[k].get("ATTITUDE", 0) >= 5, (k, seen[k])
            assert seen[k].get("PARAM_VALUE", 0) >= n_params, (k, seen[k].get("PARAM_VALUE"), n_params)
        assert len(h.gcs.links[0].peers) == 16
        # peer 3 goes silent: forgotten after the timeout, no more telemetry to it
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(h.gcs.links[0].peers) == 16:
            h.run_for(0.02)
            due = time.monotonic() - t_hb > 0.3
            if due:
                t_hb = time.monotonic()
            pump(due, silent=3)
        assert len(h.gcs.links[0].peers) == 15 and peers[3][0].getsockname() not in h.gcs.links[0].peers
        before = dict(seen[3])
        other = dict(seen[4])
        h.run_for(0.5)
        pump(False, silent=3)
        assert seen[3].get("ATTITUDE", 0) == before.get("ATTITUDE", 0)  # nothing more to the forgotten peer
        assert seen[4].get("ATTITUDE", 0) > other.get("ATTITUDE", 0)
        pump(True)  # it speaks again: a peer again
        h.run_for(0.2)
        pump(False)
        assert len(h.gcs.links[0].peers) == 16 and seen[3]["ATTITUDE"] > before.get("ATTITUDE", 0)
    finally:
        for sk, _, _ in peers:
            sk.close()
        home.close()
        h.close()


def test_hil_counters_summed_up_in_a_statustext():
    """Every 10 s of wall time, while the link repeats or loses samples, one STATUSTEXT sums it up
    (and nothing when nothing happened)."""
    from fc.airframe import Vehicle
    from fc.daemon import HIL_SUMMARY_S, Daemon, DaemonConfig

    cfg = DaemonConfig(sim=hil.parse_endpoint(f"udp:127.0.0.1:{free_port()}"),
                       gcs=[hil.parse_endpoint(f"udp:127.0.0.1:{free_port()}")], quiet=True)
    d = Daemon(Vehicle(), default_store(), cfg)
    try:
        d.commander.events.clear()
        d._hil_summary(100.0)
        assert not d.commander.events  # nothing repeated, nothing said
        d.duplicates, d.stale = 7, 2
        d._hil_summary(100.0 + HIL_SUMMARY_S)
        texts = [t for _, t in d.commander.events]
        assert texts == [f"HIL link: 7 repeated samples answered again, 2 late ones ignored in {HIL_SUMMARY_S:g} s"]
        d._hil_summary(100.0 + 2 * HIL_SUMMARY_S)
        assert len(d.commander.events) == 1  # no change since: no second text
    finally:
        d._close_io()
