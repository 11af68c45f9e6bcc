"""The GCS services wired into the real fc (issue 12), on the real processes (sim-bridge + fc --sitl,
free ports, stopped by PID; MAVSDK in a subprocess with a hard timeout):

* one flight that drains a battery made quick (SIM_BAT_DRAIN, SIM_BAT_MIN_PCT): MAVSDK's
  telemetry.battery reads sane, falling values and its component_metadata reads the parameter
  metadata over the fc's MAVLink FTP meanwhile; the low / critical / emergency warnings come as
  PX4's STATUSTEXT and COM_LOW_BAT_ACT 3 returns (RTL) at critical; the vehicle lands, and MAVSDK's
  log_files downloads that flight's ULog byte for byte (and pyulog reads PX4's topics in it);
* parameters that persist: a REAL32 and an INT32 parameter set over MAVLink survive a restart of
  the fc in the same working directory (its default fc-params-0.toml), a --param does not;
  MAV_CMD_PREFLIGHT_STORAGE 2 resets them (and the file); MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN 1
  restarts the flight software in place; MAVProxy's @PARAM/param.pck is FileNotFound at once.
"""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import threading
import time
import tomllib

from conftest import free_port, start_sim
from mav_autopilot import run_mavsdk
from pymavlink.dialects.v20 import common as ML

ARM, TAKEOFF, RTL_MAIN_SUB = 400, 22, (4, 5)


def _arm_takeoff(c, alt: float, what: str, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    ack = None
    while time.monotonic() < end:
        ack = c.command_long(ARM, 1, timeout=1.0)
        if ack is not None and ack.result == 0:
            break
        time.sleep(0.05)
    assert ack is not None and ack.result == 0, f"arm refused: {ack} {c.statustext}\n{what}"
    ack = c.command_long(TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)  # MIS_TAKEOFF_ALT
    assert ack is not None and ack.result == 0, f"takeoff refused: {ack}\n{what}"


def _mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def test_battery_failsafe_metadata_and_log_download_with_mavsdk(sitl, tmp_path):
    logs = tmp_path / "logs"
    mav_port = free_port()
    s = sitl(duration=600.0, speed=3.0, fc_args=[
        "--gcs", f"udp:127.0.0.1:{mav_port}", "--log-dir", str(logs), "--status-interval", "0",
        "--param", "SIM_BAT_DRAIN=24", "--param", "SIM_BAT_MIN_PCT=2", "--param", "COM_LOW_BAT_ACT=3"])
    c = s.gcs
    # the battery before arming: full, 4 cells of BAT1_V_CHARGED, and in SYS_STATUS
    b0 = c.recv_match("BATTERY_STATUS", 5.0)
    assert b0 is not None and b0.battery_remaining == 100 and list(b0.voltages[:5]) == [4050] * 4 + [65535], b0
    assert b0.charge_state == ML.MAV_BATTERY_CHARGE_STATE_OK and b0.current_battery == -1
    ss = c.recv_match("SYS_STATUS", 5.0)
    bat = ML.MAV_SYS_STATUS_SENSOR_BATTERY
    assert ss.voltage_battery == 16200 and ss.battery_remaining == 100, ss
    assert ss.onboard_control_sensors_present & bat and ss.onboard_control_sensors_health & bat
    _arm_takeoff(c, 1.0, s.describe())
    # MAVSDK meanwhile: telemetry.battery twice (3 s of wall time = 9 s of drain apart), and the
    # parameter metadata (COMPONENT_METADATA -> FTP -> component_general.json.xz -> parameters.json.xz)
    got: dict = {}
    mavsdk = threading.Thread(target=lambda: got.update(
        run_mavsdk(mav_port, "battery-metadata", "3", timeout=60.0, home=tmp_path)), daemon=True)
    mavsdk.start()
    texts: list[tuple[int, str]] = []
    rtl_seen = landed = False
    end = time.monotonic() + 60.0
    while time.monotonic() < end:
        m = c.recv(0.1)
        if m is None:
            continue
        t = m.get_type()
        if t == "STATUSTEXT":
            texts.append((m.severity, m.text))
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
            rtl_seen |= _mode(m) == RTL_MAIN_SUB
            if rtl_seen and not m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED:
                landed = True
                break
    mavsdk.join(60.0)
    said = [x for _sev, x in texts]
    assert landed and rtl_seen, f"{said}\n" + s.describe()
    low = [x for x in texts if x[1].startswith("Low battery level")]
    crit = [x for x in texts if x[1].startswith("Critical battery level")]
    emerg = [x for x in texts if x[1].startswith("Emergency battery level")]
    assert low and low[0][0] == ML.MAV_SEVERITY_WARNING and "return advised" in low[0][1], said
    assert crit and crit[0][0] == ML.MAV_SEVERITY_CRITICAL and crit[0][1].endswith(": RTL"), said
    assert emerg and emerg[0][0] == ML.MAV_SEVERITY_EMERGENCY and "LAND" in emerg[0][1], said
    # MAVSDK's view of the battery: 4 cells, falling, in range
    assert got.get("ok"), got
    (v1, p1, _id1), (v2, p2, _id2) = got["battery"]
    assert 4 * 3.5 - 0.01 <= v2 < v1 <= 4 * 4.05 + 0.01, got["battery"]
    assert 0.0 <= p2 < p1 <= 100.0 and p1 - p2 > 20.0, got["battery"]
    # ... and the metadata of every parameter, as the fc's registry has it
    assert got["types"] and 1 in got["types"], got.get("types")
    pj = json.loads(got["parameter_json"])
    by_name = {p["name"]: p for p in pj["parameters"]}
    assert by_name["ASMC_GAMMA"]["shortDesc"] and by_name["ASMC_GAMMA"]["group"] == "Adaptive SMC"
    assert by_name["COM_LOW_BAT_ACT"]["type"] == "Int32" and by_name["SIM_BAT_DRAIN"]["units"] == "s"
    # arming again closes the first file (a new one per flight); MAVSDK downloads it byte for byte
    ack = None
    for _ in range(50):
        ack = c.command_long(ARM, 1, timeout=1.0)
        if ack is not None and ack.result == 0:
            break
        time.sleep(0.1)
    c.drain(0.5)  # a few armed steps (the logger rotates at the first one)
    assert ack is not None and ack.result == 0 and c.command_long(ARM, 0).result == 0, c.statustext
    end = time.monotonic() + 5.0
    while len(files := sorted(logs.glob("*.ulg"))) < 2 and time.monotonic() < end:
        time.sleep(0.1)
    assert len(files) == 2, files
    out = tmp_path / "dl.ulg"
    t0 = time.monotonic()
    r = run_mavsdk(mav_port, "log-get", "0", str(out), timeout=90.0, home=tmp_path)
    assert r.get("ok"), r
    print(f"MAVSDK log_files: {files[0].stat().st_size} bytes in {time.monotonic() - t0:.1f} s (with its connection)")
    assert out.read_bytes() == files[0].read_bytes() and r["size"] == files[0].stat().st_size
    # the download is a ULog PX4's tools read: PX4's topics, the battery falling, the RTL
    from pyulog import ULog

    u = ULog(str(out))
    names = {d.name for d in u.data_list}
    assert {"vehicle_local_position", "vehicle_attitude", "vehicle_attitude_setpoint", "actuator_motors",
            "vehicle_status", "battery_status", "sensor_combined", "vehicle_gps_position", "mass_estimate",
            "vehicle_local_position_setpoint", "vehicle_angular_velocity", "fc_step"} <= names, names
    rem = u.get_dataset("battery_status").data["remaining"]
    assert rem[0] > 0.99 and rem.min() < 0.07
    assert 5 in set(u.get_dataset("vehicle_status").data["nav_state"].tolist())  # AUTO_RTL
    assert u.initial_parameters["COM_LOW_BAT_ACT"] == 3 and isinstance(u.initial_parameters["COM_LOW_BAT_ACT"], int)
    assert any("Critical battery level" in m.message for m in u.logged_messages)


def _param(c, name: str, timeout: float = 3.0):
    for _ in range(3):
        c.mav.param_request_read_send(1, 1, name.encode(), -1)
        m = c.recv_match("PARAM_VALUE", timeout / 3, lambda m: m.param_id == name)
        if m is not None:
            return m
    return None


def _int32(m) -> int:
    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def _file_has(c, path, want: dict, timeout: float = 5.0) -> dict:
    """Wait (reading the link meanwhile) until the parameter file holds ``want`` (None: absent)."""
    end = time.monotonic() + timeout
    table: dict = {}
    while time.monotonic() < end:
        try:
            table = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError):
            table = {}
        if all((table.get(k) == v) if v is not None else k not in table for k, v in want.items()):
            return table
        c.drain(0.1)
    raise AssertionError(f"{path}: {table} lacks {want}")


def test_parameters_persist_reset_and_reboot(procs, gcs_client, tmp_path):
    """The fc in its own working directory, default parameter file; pymavlink as the GCS."""
    def start():
        hil, gport = free_port(), free_port()
        c = gcs_client(gport)
        sim = start_sim(procs, f"udp:127.0.0.1:{hil}", "--speed", "5", "--duration", "0")
        fc = procs("fc", "fc.cli", "--sitl", "--sim", f"udp:127.0.0.1:{hil}", "--gcs", f"udp:127.0.0.1:{gport}",
                   "--status-interval", "0", "--param", "ASMC_GAMMA=0.2", cwd=tmp_path)
        assert c.wait_heartbeat(20.0) is not None, fc.describe()
        return sim, fc, c

    pfile = tmp_path / "fc-params-0.toml"
    sim, fc, c = start()
    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 2.5, ML.MAV_PARAM_TYPE_REAL32)
    m = c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and m.param_value == 2.5
    c.mav.param_set_send(1, 1, b"COM_LOW_BAT_ACT", struct.unpack("<f", struct.pack("<i", 2))[0],
                         ML.MAV_PARAM_TYPE_INT32)
    assert c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id == "COM_LOW_BAT_ACT") is not None
    table = _file_has(c, pfile, {"MIS_TAKEOFF_ALT": 2.5, "COM_LOW_BAT_ACT": 2, "ASMC_GAMMA": None, "MAV_SYS_ID": None})
    assert isinstance(table["COM_LOW_BAT_ACT"], int)
    # AUTOPILOT_VERSION says FTP; MAVProxy's packed parameters are FileNotFound at once
    c.mav.command_long_send(1, 1, ML.MAV_CMD_REQUEST_MESSAGE, 0, ML.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    av = c.recv_match("AUTOPILOT_VERSION", 3.0)
    assert av is not None and av.capabilities & ML.MAV_PROTOCOL_CAPABILITY_FTP
    path = b"@PARAM/param.pck?withdefaults=1"
    req = struct.pack("<HBBBBBBI", 7, 3, 4, len(path), 0, 0, 0, 0) + path  # seq 7, session 3, OpenFileRO
    c.mav.file_transfer_protocol_send(0, 1, 1, list(req.ljust(251, b"\0")))
    r = c.recv_match("FILE_TRANSFER_PROTOCOL", 2.0, lambda m: m.target_system == 255)
    assert r is not None  # answered (at once: it is a table lookup)
    rp = bytes(r.payload)
    assert rp[0] | rp[1] << 8 == 8 and rp[3] == 129 and rp[5] == 4 and rp[12] == 10  # NAK FileNotFound
    # reboot: the flight software restarts in place; parameters stay, the link goes on
    ack = c.command_long(ML.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    assert ack is not None and ack.result == ML.MAV_RESULT_ACCEPTED
    assert c.recv_match("STATUSTEXT", 3.0, lambda m: m.text.startswith("Rebooting")) is not None
    assert _param(c, "MIS_TAKEOFF_ALT").param_value == 2.5
    ack = c.command_long(ARM, 1, timeout=1.0)  # the estimator starts again: armable once converged
    end = time.monotonic() + 20.0
    while (ack is None or ack.result != 0) and time.monotonic() < end:
        time.sleep(0.2)
        ack = c.command_long(ARM, 1, timeout=1.0)
    assert ack is not None and ack.result == 0, c.statustext
    assert c.command_long(ML.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == ML.MAV_RESULT_DENIED  # armed
    assert c.command_long(ML.MAV_CMD_PREFLIGHT_STORAGE, 2).result == ML.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.command_long(ARM, 0).result == 0
    # a restart of the process in the same directory: the MAVLink values are back, --param is not
    assert fc.stop(signal.SIGTERM) == 0
    sim.stop()
    sim, fc, c = start()
    assert _param(c, "MIS_TAKEOFF_ALT").param_value == 2.5
    m = _param(c, "COM_LOW_BAT_ACT")
    assert m.param_type == ML.MAV_PARAM_TYPE_INT32 and _int32(m) == 2
    assert abs(_param(c, "ASMC_GAMMA").param_value - 0.2) < 1e-6  # this run's --param again
    # PREFLIGHT_STORAGE 2: defaults (the identity kept), the file without them
    ack = c.command_long(ML.MAV_CMD_PREFLIGHT_STORAGE, 2)
    assert ack is not None and ack.result == ML.MAV_RESULT_ACCEPTED
    m = c.recv_match("PARAM_VALUE", 3.0, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m is not None and m.param_value == 1.0
    _file_has(c, pfile, {"MIS_TAKEOFF_ALT": None, "COM_LOW_BAT_ACT": None})
    assert _int32(_param(c, "MAV_SYS_ID")) == 1
    assert fc.stop(signal.SIGTERM) == 0
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".fc-params")]  # no temp file left


def test_a_bad_parameter_file_is_one_line_and_exit_2(procs, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("MIS_TAKEOFF_ALT = = 3\n")
    for arg, words in ((str(bad), "not a TOML parameter file"), (str(tmp_path / "no" / "x.toml"), "does not exist")):
        p = procs("fc", "fc.cli", "--sitl", "--sim", "udp:127.0.0.1:9", "--param-file", arg)
        assert p.wait(20) == 2
        err = p.err().strip().splitlines()
        assert len(err) == 1 and words in err[0] and "Traceback" not in p.err(), err
    good = tmp_path / "odd.toml"  # entries it cannot use: one warning each, and the fc starts
    good.write_text("NO_SUCH_PARAM = 1\nMIS_TAKEOFF_ALT = 999\nMPC_LAND_SPEED = 0.5\n")
    p = procs("fc", "fc.cli", "--sitl", "--sim", f"udp:127.0.0.1:{free_port()}", "--gcs",
              f"udp:127.0.0.1:{free_port()}", "--param-file", str(good))
    end = time.monotonic() + 15
    while "parameters persist" not in p.out() and time.monotonic() < end:
        time.sleep(0.1)
    assert p.alive() and "parameters persist in" in p.out() and "(1 loaded)" in p.out(), p.describe()
    warns = [ln for ln in p.err().splitlines() if "warning" in ln]
    assert len(warns) == 2 and "NO_SUCH_PARAM" in warns[0] + warns[1] and "MIS_TAKEOFF_ALT" in warns[0] + warns[1]
    assert p.stop() == 0
    assert tomllib.loads(good.read_text()) == {"NO_SUCH_PARAM": 1, "MIS_TAKEOFF_ALT": 999, "MPC_LAND_SPEED": 0.5}
