"""A PX4 SITL session with MAVSDK on the real processes (sim-bridge + fc --sitl over UDP), judged
by the simulator's ground truth (its truth CSV), not the fc's estimate:

* MAVSDK 4 (native API, mavlink_tools/mavsdk_session.py): offboard attitude, offboard body
  velocity, position-mode manual control (stick forward moves forward, centred stops and holds),
  return to launch;
* MAVSDK-Python's classic API (package mavsdk-grpc, ``from mavsdk_grpc import System``; PX4's docs
  use it): our scripts in mavlink_tools/classic/ (take-off and land, offboard position NED, body
  velocity, attitude, a mission, telemetry) one after another against one fc.

Each MAVSDK client runs in a subprocess under a hard timeout (a blocked C call can outlive asyncio).
"""
from __future__ import annotations

import bisect
import json
import math
import socket
import subprocess
import sys

import pytest
from conftest import ROOT, free_port

PY = sys.executable
pytestmark = pytest.mark.timeout(240)
SPEED = 2  # MAVSDK streams setpoints and sticks at 20 Hz of wall time: keep the loss timers (0.5 s simulated) safe


def _run(args, timeout, s):
    try:
        r = subprocess.run([PY, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                           start_new_session=True)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"MAVSDK run exceeded its hard timeout\n{exc.stdout}\n{s.describe()}")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("ok ", "FAIL ", "PHASE ", "SUMMARY "))]
    print("\n".join(lines))
    return r, lines


class Truth:
    """The simulator's truth CSV by simulated time."""

    def __init__(self, cols):
        self.c = cols
        self.t = cols["t"]

    def window(self, t0, t1):
        i, j = bisect.bisect_left(self.t, t0), bisect.bisect_right(self.t, t1)
        return range(i, j)

    def at(self, t):
        return min(bisect.bisect_left(self.t, t), len(self.t) - 1)

    def __getitem__(self, k):
        return self.c[k]


def test_mavsdk_session_attitude_velocity_manual_rtl(sitl):
    port = free_port()
    s = sitl(speed=SPEED, duration=300.0, fc_args=("--gcs", f"udp:127.0.0.1:{port}"))
    r, lines = _run(["mavlink_tools.mavsdk_session", "--url", f"udpin://127.0.0.1:{port}"], 200, s)
    assert r.returncode == 0, "\n".join(lines) + r.stderr[-3000:] + s.describe()
    ph = json.loads(next(ln for ln in lines if ln.startswith("SUMMARY "))[8:])["phases"]
    s.sim.stop()
    tr = Truth(s.truth())
    deg = math.degrees
    # 1. offboard attitude: the commanded pitch (8 deg nose down) is flown, and it accelerates forward
    t0, t1 = ph["attitude"]
    late = [k for k in tr.window(t0 + 0.6 * (t1 - t0), t1)]
    pitch = [deg(tr["pitch"][k]) for k in late]
    assert all(-9.5 < p < -6.5 for p in pitch), (min(pitch), max(pitch))
    assert max(abs(deg(tr["roll"][k])) for k in late) < 1.5
    k0, k1 = tr.at(t0), tr.at(t1)
    assert tr["vx"][k1] - tr["vx"][k0] > 0.8  # ~g tan(8 deg) = 1.4 m/s^2 over the phase
    assert max(abs(tr["vz"][k]) for k in tr.window(t0, t1)) < 0.5  # the vertical thrust was the hover thrust
    # 2. offboard body velocity (forward and right 0.5 m/s, heading north): north-east at 0.5 m/s each
    t0, t1 = ph["body_velocity"]
    late = list(tr.window(t1 - 1.0, t1))
    vx = sum(tr["vx"][k] for k in late) / len(late)
    vy = sum(tr["vy"][k] for k in late) / len(late)
    assert abs(vx - 0.5) < 0.12 and abs(vy - 0.5) < 0.12, (vx, vy)
    # 3. POSCTL: the forward stick moves forward (north), centred it stops and holds
    t0, t1 = ph["stick_forward"]
    k0, k1 = tr.at(t0), tr.at(t1)
    assert tr["x"][k1] - tr["x"][k0] > 1.0 and tr["vx"][k1] > 0.7
    assert abs(tr["y"][k1] - tr["y"][k0]) < 0.3
    t0, t1 = ph["centred"]
    hold = list(tr.window(t1 - 1.5, t1))
    assert max(math.hypot(tr["vx"][k], tr["vy"][k]) for k in hold) < 0.1
    xs, ys = [tr["x"][k] for k in hold], [tr["y"][k] for k in hold]
    assert max(xs) - min(xs) < 0.1 and max(ys) - min(ys) < 0.1
    z_hold = [tr["z"][k] for k in hold]
    assert max(z_hold) - min(z_hold) < 0.1
    # 4. RTL: back home (within 0.5 m of the take-off point), landed
    k_home = 0
    t0, t1 = ph["rtl"]
    k1 = tr.at(t1)
    assert math.hypot(tr["x"][k1] - tr["x"][k_home], tr["y"][k1] - tr["y"][k_home]) < 0.5
    assert abs(tr["z"][k1] - tr["z"][k_home]) < 0.1 and abs(tr["vz"][k1]) < 0.05


CLASSIC_ALL = ("telemetry", "takeoff_and_land", "offboard_position_ned", "offboard_velocity_body",
               "offboard_attitude", "mission")
# make test: the scripts no other MAVSDK test covers (take-off and land, body velocity and attitude
# targets are flown by test_mavsdk_session_attitude_velocity_manual_rtl and tests/test_gcs.py); all
# six, 55 s with a mavsdk_server each, in make robust
CLASSIC_QUICK = ("telemetry", "offboard_position_ned", "mission")


def _classic_api_scripts(sitl, names: tuple[str, ...]) -> None:
    pytest.importorskip("mavsdk_grpc", reason="MAVSDK-Python's classic API (pip install mavsdk-grpc) is not installed")
    port = free_port()
    s = sitl(speed=SPEED, duration=400.0, fc_args=("--gcs", f"udp:127.0.0.1:{port}"))
    url = f"udpin://127.0.0.1:{port}"
    grpc = free_port(socket.SOCK_STREAM)
    results = {}
    for name in names:
        r, lines = _run([f"mavlink_tools.classic.{name}", "--url", url, "--grpc-port", str(grpc)], 150, s)
        assert r.returncode == 0, name + "\n" + "\n".join(lines) + r.stderr[-3000:] + s.describe()
        results[name] = json.loads(next(ln for ln in lines if ln.startswith("SUMMARY "))[8:])
    s.sim.stop()
    tr = Truth(s.truth())
    tel = results["telemetry"]
    assert tel["flight_mode"] == "HOLD" and tel["armed"] is False and tel["health_ok"]
    assert abs(tel["latitude_deg"] - 47.397742) < 1e-4  # the bundled scenario's home
    # every flight ended on the ground near home, judged by the truth
    for name in names:
        if name == "telemetry":
            continue
        t0, t1 = results[name]["t"]
        w = list(tr.window(t0, t1))
        top = max(-tr["z"][k] for k in w)
        assert top > 0.8, (name, top)
        k1 = tr.at(t1)
        assert -tr["z"][k1] < 0.1 and abs(tr["vz"][k1]) < 0.05, name
    # offboard position NED: the square's corners reached (truth within 0.25 m)
    t0, t1 = results["offboard_position_ned"]["t"]
    for n, e in results["offboard_position_ned"]["corners"]:
        assert min(math.hypot(tr["x"][k] - n, tr["y"][k] - e) for k in tr.window(t0, t1)) < 0.25, (n, e)
    if "offboard_attitude" in results:  # offboard attitude: the roll commanded was flown
        t0, t1 = results["offboard_attitude"]["roll_phase"]
        late = list(tr.window(t0 + 0.5 * (t1 - t0), t1))
        assert all(3.0 < math.degrees(tr["roll"][k]) < 7.0 for k in late)
    # the mission: every item reached
    assert results["mission"]["progress"][0] == results["mission"]["progress"][1] > 0


def test_mavsdk_classic_api_scripts(sitl):
    _classic_api_scripts(sitl, CLASSIC_QUICK)


@pytest.mark.robust
def test_mavsdk_classic_api_scripts_all_six(sitl):
    _classic_api_scripts(sitl, CLASSIC_ALL)
