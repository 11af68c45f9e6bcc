"""Flight logger (fc.flightlog) and log readers (mavlink_tools.logs), checked against pyulog.

The control core is replaced here by a test double of its *attributes* (core.sample, .est, .ref,
.ctrl, .wrench, .cmd, .vehicle): the logger only reads those. ``synthetic_flight`` also yields
the matching ground truth (SPEC CSV columns) for the plot / report tests.
"""
from __future__ import annotations

import math
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from fc import flightlog as fl
from fc.flightlog import FIELDS, KEYS, RECORD_SIZE, FlightLogger, TraceRecorder
from fc.messages import ActuatorCommand, Reference, SensorSample, StateEstimate, Wrench
from mavlink_tools import logs

REPO = Path(__file__).resolve().parents[1]
HOLD = (4 << 16) | (3 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
W_MAX = 283.0


class FakeCtrl:
    __slots__ = ("s_z", "s_roll", "s_pitch", "s_yaw", "roll_d", "pitch_d", "yaw_d", "mass_hat")

    def __init__(self) -> None:
        for k in self.__slots__:
            setattr(self, k, 0.0)


class FakeVehicle:
    w_max = W_MAX


class FakeCore:
    """The attributes of fc.core.FlightCore that the logger reads, nothing else."""

    def __init__(self) -> None:
        self.sample = SensorSample()
        self.est = StateEstimate()
        self.ref = Reference()
        self.ctrl = FakeCtrl()
        self.wrench = Wrench()
        self.cmd = ActuatorCommand()
        self.vehicle = FakeVehicle()
        self.saturated = False
        self.flying = False


TRUTH_HEADER = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,mass,w1,w2,w3,w4"


def synthetic_flight(duration_s: float = 6.0, rate_hz: float = 250.0, *, m0: float = 0.40,
                     m_true: float = 0.486, tau_m: float = 0.5, mass_change: tuple[float, float] | None = None,
                     arm_at: float = 0.5, disarm_at: float | None = None, sat_steps: int = 10,
                     noise: float = 0.02, seed: int = 1):
    """Yields (core, mode, armed, now_us, truth_row) per control step of a made-up flight:
    take-off to 2 m, small roll/pitch manoeuvres, m_hat converging exponentially (tau_m) to the
    true mass, the first ``sat_steps`` armed steps with motor 1 saturated (u = 1)."""
    rng = random.Random(seed)
    core = FakeCore()
    n = int(duration_s * rate_hz)
    disarm_at = duration_s - 0.5 if disarm_at is None else disarm_at
    m_hat = m0
    armed_steps = 0
    mass = m_true
    for i in range(n):
        t = i / rate_hz
        now_us = int(round(t * 1e6))
        armed = arm_at <= t < disarm_at
        if mass_change and t >= mass_change[0]:
            mass = mass_change[1]
        ta = max(0.0, t - arm_at)
        h_d = 2.0 * min(1.0, ta / 2.0) if armed else 0.0
        h = h_d - 0.1 * math.exp(-ta) * math.sin(3 * ta) if armed else 0.0
        roll_d = 0.1 * math.sin(0.8 * ta) if armed else 0.0
        pitch_d = 0.05 * math.cos(0.5 * ta) if armed else 0.0
        roll = roll_d - 0.01 * math.sin(5 * ta)
        pitch = pitch_d + 0.008 * math.cos(4 * ta)
        yaw = 0.2
        if armed:
            m_hat += (mass - m_hat) * (1.0 - math.exp(-1.0 / (rate_hz * tau_m)))
        s, e, r, c, w, g = core.sample, core.est, core.ref, core.ctrl, core.wrench, core.cmd
        s.time_us = now_us
        s.ax, s.ay, s.az = 0.01 * rng.gauss(0, 1), 0.01 * rng.gauss(0, 1), -9.8 + 0.05 * rng.gauss(0, 1)
        s.gx, s.gy, s.gz = 0.01 * math.cos(ta), -0.01 * math.sin(ta), 0.0
        baro = 100.0 + h + noise * rng.gauss(0, 1)
        s.pressure_alt_m = baro
        e.time_us = now_us
        e.roll, e.pitch, e.yaw = roll + 0.001, pitch - 0.001, yaw
        e.p, e.q, e.r = s.gx, s.gy, s.gz
        e.x, e.y, e.z = 0.01 * ta, -0.02 * ta, -(h + 0.003 * math.sin(7 * ta))
        e.vx, e.vy, e.vz = 0.01, -0.02, -0.1
        e.alt_obs_err_m = (baro - 100.0) - (-e.z)
        e.att_obs_err = (0.001, -0.002, 0.0005)
        r.x, r.y, r.z = 0.0, 0.0, -h_d
        r.vx, r.vy, r.vz, r.az = 0.0, 0.0, -1.0 if ta < 2 else 0.0, 0.0
        r.yaw = yaw
        c.roll_d, c.pitch_d, c.yaw_d = roll_d, pitch_d, yaw
        c.s_z = (h - h_d) * 2.0
        c.s_roll, c.s_pitch, c.s_yaw = roll - roll_d, pitch - pitch_d, 0.0
        c.mass_hat = m_hat
        w.thrust = m_hat * 9.8 if armed else 0.0
        w.tx, w.ty, w.tz = 0.01 * roll_d, 0.01 * pitch_d, 0.0
        if armed:
            armed_steps += 1
            base = 0.7 + 0.01 * math.sin(ta)
            u = [1.0 if armed_steps <= sat_steps else base, base, base, base]
        else:
            u = [0.0, 0.0, 0.0, 0.0]
        g.u[:] = u
        core.saturated = max(u) >= 1.0
        core.flying = armed
        g.gripper = -1.0 if t < 3 else 0.0
        mode = TAKEOFF if ta < 2 else HOLD
        truth = (t, 0.01 * ta, -0.02 * ta, -h, 0.01, -0.02, -0.1, roll, pitch, yaw,
                 s.gx, s.gy, s.gz, mass, u[0] * W_MAX, -u[1] * W_MAX, u[2] * W_MAX, -u[3] * W_MAX)
        yield core, mode, armed, now_us, truth


def write_flight(log_dir: Path, truth_csv: Path | None = None, params: dict | None = None, **kw) -> tuple[Path, list]:
    """Log a synthetic flight with FlightLogger; returns (ulog path, the armed-or-kept value rows)."""
    lg = FlightLogger(log_dir, params or {"ALT_K": 2.0, "ALT_GAMMA": 5.0, "MIS_TAKEOFF_ALT": 2.5},
                      {"w_max": W_MAX, "scenario": "synthetic"})
    rows = []
    truth_lines = [TRUTH_HEADER]
    lg.log_event(0, "boot")
    was_armed = False
    for core, mode, armed, now_us, truth in synthetic_flight(**kw):
        lg.log_step(core, mode, armed, now_us)
        rows.append((fl.record_values(core, mode, armed, now_us), armed))
        truth_lines.append(",".join(repr(float(v)) for v in truth))
        if armed and not was_armed:
            lg.log_event(now_us, "Armed", 6)
        was_armed = armed
    lg.log_event(now_us, "Disarmed", 6)
    lg.log_event(now_us, "Failsafe: test event", 2)
    lg.stop()
    if truth_csv is not None:
        truth_csv.write_text("\n".join(truth_lines) + "\n")
    assert len(lg.files) == 1, lg.files
    return lg.files[0], rows


def _kept(rows: list, rate_hz: float = 250.0, disarmed_hz: float = 5.0) -> list[tuple]:
    """The records FlightLogger keeps: every armed step, the first disarmed step after a disarm,
    and one disarmed step per 1/disarmed_hz otherwise."""
    out, nxt, was_armed = [], 0, False
    period = int(1e6 / disarmed_hz)
    for vals, armed in rows:
        now = vals[0]
        if armed:
            out.append(vals)
            was_armed = True
        elif was_armed:
            was_armed = False
            nxt = now + period
            out.append(vals)
        elif now >= nxt:
            nxt = now + period
            out.append(vals)
    return out


# ------------------------------------------------------------------------------------------

def test_pyulog_reads_the_log(tmp_path: Path) -> None:
    path, rows = write_flight(tmp_path)
    assert path.name.endswith("_flight1.ulg") and len(path.name) == len("2024-01-01_00-00-00_flight1.ulg")
    u = ULog(str(path))
    assert not u.file_corruption
    ds = u.get_dataset("fc_step")
    assert [f.field_name for f in ds.field_data] == list(FIELDS)
    kept = _kept(rows)
    assert len(ds.data["timestamp"]) == len(kept)
    exp = np.array(kept, dtype=np.float64)
    for j, name in enumerate(FIELDS):
        got = ds.data[name].astype(np.float64)
        if name in ("timestamp", "mode", "armed"):
            np.testing.assert_array_equal(got, exp[:, j], err_msg=name)
        else:
            np.testing.assert_allclose(got, exp[:, j].astype(np.float32), rtol=0, atol=0, err_msg=name)
    assert ds.data["armed"].sum() == sum(1 for _, a in rows if a)
    assert np.all(np.diff(ds.data["timestamp"].astype(np.int64)) > 0)
    # header, info, parameters, strings
    assert u.start_timestamp == 0
    assert u.msg_info_dict["sys_name"] == "asmc-fc"
    assert u.msg_info_dict["scenario"] == "synthetic"
    assert u.msg_info_dict["w_max"] == pytest.approx(W_MAX)
    assert u.initial_parameters == pytest.approx({"ALT_K": 2.0, "ALT_GAMMA": 5.0, "MIS_TAKEOFF_ALT": 2.5})
    msgs = [(m.log_level_str(), m.message) for m in u.logged_messages]
    assert ("INFO", "boot") in msgs and ("CRITICAL", "Failsafe: test event") in msgs
    assert ("INFO", "Armed") in msgs
    # w = u * w_max
    np.testing.assert_allclose(ds.data["w1"], (ds.data["u1"].astype(np.float64) * W_MAX).astype(np.float32), rtol=1e-6)


def test_load_flight_keys_and_trace_recorder_match(tmp_path: Path) -> None:
    path, _ = write_flight(tmp_path)
    d = logs.load_flight(path)
    assert tuple(d) == KEYS
    rec = TraceRecorder()
    lg_kept = set(d["timestamp"].tolist())
    for core, mode, armed, now_us, _t in synthetic_flight():
        if now_us in lg_kept:
            rec.log_step(core, mode, armed, now_us)
    r = rec.to_dict()
    assert tuple(r) == KEYS
    for k in KEYS:
        np.testing.assert_array_equal(r[k], d[k], err_msg=k)
        assert r[k].dtype == d[k].dtype, k
    np.testing.assert_allclose(d["t"], d["timestamp"] * 1e-6)


def test_param_changes_and_log_info(tmp_path: Path) -> None:
    lg = FlightLogger(tmp_path, {"A": 1.0})
    gen = synthetic_flight(duration_s=2.0)
    for i, (core, mode, armed, now_us, _t) in enumerate(gen):
        lg.log_step(core, mode, armed, now_us)
        if i == 300:
            lg.log_param("A", 3.5, now_us)
            lg.log_event(now_us, "Mode change: HOLD", 5)
    lg.stop()
    fl_ = logs.read_ulog(lg.files[0])
    assert fl_.params == {"A": 1.0}
    assert fl_.changed_params and fl_.changed_params[0][1:] == ("A", 3.5)
    assert fl_.changed_params[0][0] == pytest.approx(300 / 250.0)
    assert fl_.events == [(pytest.approx(1.2), 5, "Mode change: HOLD")]
    s = logs.log_info(lg.files[0])
    assert s["steps"] == len(fl_.data["t"]) and s["armed_steps"] == int(fl_.data["armed"].sum())
    assert s["rate_hz"] == pytest.approx(250.0)
    assert s["fields"] == list(FIELDS)
    text = logs.info_command(tmp_path, verbose=True)  # a directory -> its newest log
    assert "Mode change: HOLD" in text and "param A -> 3.5" in text


def test_truncated_file_reads_up_to_last_complete_record(tmp_path: Path) -> None:
    path, rows = write_flight(tmp_path, duration_s=3.0)
    full = logs.load_flight(path)
    raw = path.read_bytes()
    n_full = len(full["t"])
    rng = random.Random(7)
    cuts = [rng.randrange(0, len(raw)) for _ in range(40)] + [len(raw) - 1, len(raw) - RECORD_SIZE // 2]
    # every byte of the header, the definitions and the first records
    first = raw.find(bytes([RECORD_SIZE - 3, 0, ord("D")]))
    assert first > 0
    cuts += list(range(0, first + 3 * RECORD_SIZE))
    for cut in cuts:
        q = tmp_path / f"cut_{cut}.ulg"
        q.write_bytes(raw[:cut])
        fl_ = logs.read_ulog(q)
        d = fl_.data
        k = len(d["t"])
        assert k <= n_full
        assert fl_.size_bytes == cut
        # what is there is an exact prefix of the full log
        for key in ("timestamp", "z", "m_hat", "u1", "armed"):
            np.testing.assert_array_equal(d[key], full[key][:k], err_msg=f"cut {cut} {key}")
        # and nothing complete was lost: the next record would not have fitted
        if 0 < k < n_full:
            # every kept record is whole, so the byte count covers k records
            assert cut >= k * RECORD_SIZE
    # a cut inside the last data record loses exactly that record
    q = tmp_path / "cut_last.ulg"
    last_rec = raw.rfind(bytes([RECORD_SIZE - 3, 0, ord("D")]))
    q.write_bytes(raw[: last_rec + RECORD_SIZE - 1])
    assert len(logs.load_flight(q)["t"]) == n_full - 1


def test_not_a_ulog_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "x.ulg"
    p.write_bytes(b"hello world, this is not a log")
    with pytest.raises(logs.LogError, match="not a ULog"):
        logs.load_flight(p)
    with pytest.raises(logs.LogError, match="cannot read"):
        logs.load_flight(tmp_path / "missing.ulg")


def test_rotation_one_file_per_flight(tmp_path: Path) -> None:
    lg = FlightLogger(tmp_path, {"P1": 1.0})
    core = FakeCore()
    t = 0
    plan = [(False, 100), (True, 300), (False, 200), (True, 250), (False, 50)]
    armed_counts = []
    for armed, n in plan:
        if armed:
            armed_counts.append(n)
        for _ in range(n):
            core.est.z = -t * 1e-6
            lg.log_step(core, HOLD, armed, t)
            t += 4000
    lg.stop()
    assert len(lg.files) == 2
    assert lg.files[0].name.endswith("_flight1.ulg") and lg.files[1].name.endswith("_flight2.ulg")
    got = []
    for f in lg.files:
        d = logs.load_flight(f)
        got.append(int(d["armed"].sum()))
        assert logs.read_ulog(f).params == {"P1": 1.0}
        assert logs.read_ulog(f).info["flight_number"] == len(got)
    assert got == armed_counts
    d2 = logs.load_flight(lg.files[1])
    assert d2["armed"][0] == 1  # flight 2 starts at its arming
    # explicit start_flight also rotates
    lg2 = FlightLogger(tmp_path / "b")
    lg2.start_flight(0)
    lg2.log_step(core, HOLD, True, 10)
    lg2.start_flight(20)
    lg2.log_step(core, HOLD, True, 30)
    lg2.stop()
    assert len(lg2.files) == 2 and all(len(logs.load_flight(f)["t"]) == 1 for f in lg2.files)


def test_disarmed_rate_is_low(tmp_path: Path) -> None:
    lg = FlightLogger(tmp_path, disarmed_rate_hz=5.0)
    core = FakeCore()
    for i in range(2500):  # 10 s at 250 Hz, disarmed
        lg.log_step(core, HOLD, False, i * 4000)
    lg.stop()
    d = logs.load_flight(lg.files[0])
    assert len(d["t"]) == 50
    assert np.allclose(np.diff(d["t"]), 0.2)


def test_core_without_some_attributes_logs_nan(tmp_path: Path) -> None:
    """e.g. the PID baseline controller has no sliding surfaces nor mass estimate."""
    class PidCtrl:
        roll_d = 0.1
        pitch_d = 0.2
        yaw_d = 0.3

    core = FakeCore()
    core.ctrl = PidCtrl()
    lg = FlightLogger(tmp_path)
    for i in range(10):
        lg.log_step(core, HOLD, True, i * 4000)
    lg.stop()
    d = logs.load_flight(lg.files[0])
    assert len(d["t"]) == 10
    assert np.isnan(d["s_z"]).all() and np.isnan(d["m_hat"]).all()
    assert d["roll_d"][0] == pytest.approx(0.1) and d["pitch_d"][0] == pytest.approx(0.2)
    assert (d["armed"] == 1).all()


_CHILD = textwrap.dedent(
    """
    import os, sys, time
    sys.path.insert(0, {repo!r}); sys.path.insert(0, {tests!r})
    from test_flightlog import FakeCore, HOLD
    from fc.flightlog import FlightLogger, RECORD_SIZE
    lg = FlightLogger({out!r}, {{"X": 1.0}}, flush_interval_s=0.5)
    core = FakeCore()
    mode = sys.argv[1]
    if mode == "exit":
        for i in range(1000):
            core.est.z = -i * 0.001
            lg.log_step(core, HOLD, True, i * 2000)
        lg.flush()
        deadline = time.time() + 10
        while time.time() < deadline:   # wait for the writer thread to have written it
            if lg.files and lg.files[0].exists() and lg.files[0].stat().st_size > 1000 * RECORD_SIZE:
                break
            time.sleep(0.01)
        for i in range(1000, 1200):      # not flushed
            lg.log_step(core, HOLD, True, i * 2000)
        os._exit(3)
    else:  # run paced until SIGKILLed: only the periodic wall-clock flush saves the data
        i = 0
        print("started", flush=True)
        while True:
            core.est.z = -i * 0.001
            lg.log_step(core, HOLD, True, i * 2000)
            i += 1
            time.sleep(0.002)
    """
)


def _child(tmp_path: Path, mode: str) -> subprocess.Popen:
    script = tmp_path / "child.py"
    script.write_text(_CHILD.format(repo=str(REPO), tests=str(REPO / "tests"), out=str(tmp_path / "logs")))
    return subprocess.Popen([sys.executable, str(script), mode], stdout=subprocess.PIPE, text=True)


def test_killed_logger_leaves_a_readable_file(tmp_path: Path) -> None:
    p = _child(tmp_path, "exit")
    assert p.wait(timeout=60) == 3
    files = sorted((tmp_path / "logs").glob("*.ulg"))
    assert len(files) == 1
    u = ULog(str(files[0]))  # pyulog directly, no help from our reader
    n = len(u.get_dataset("fc_step").data["timestamp"])
    assert 1000 <= n <= 1200
    d = logs.load_flight(files[0])
    assert len(d["t"]) == n
    np.testing.assert_array_equal(d["timestamp"], np.arange(n) * 2000)
    np.testing.assert_allclose(d["z"][:1000], (-np.arange(1000) * 0.001).astype(np.float32))


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="POSIX only")
def test_sigkill_mid_flight_periodic_flush(tmp_path: Path) -> None:
    p = _child(tmp_path, "paced")
    assert p.stdout.readline().strip() == "started"
    time.sleep(2.0)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    files = sorted((tmp_path / "logs").glob("*.ulg"))
    assert len(files) == 1
    d = logs.load_flight(files[0])
    n = len(d["t"])
    assert n > 100, n  # ~2 s at <= 500 Hz, flushed every 0.5 s wall
    np.testing.assert_array_equal(d["timestamp"], np.arange(n) * 2000)


def test_log_step_cost(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Measure (and print) the control-path cost of log_step; no timing assertion."""
    core = next(synthetic_flight(duration_s=1.0, arm_at=0.0))[0]
    lg = FlightLogger(tmp_path)
    n = 50_000
    step = lg.log_step
    t0 = time.perf_counter()
    for i in range(n):
        step(core, HOLD, True, i * 2000)
    dt = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        pass
    loop = (time.perf_counter() - t0) / n
    lg.stop()
    assert len(logs.load_flight(lg.files[0])["t"]) == n
    with capsys.disabled():
        print(f"\n[flightlog] log_step: {1e6 * (dt - loop):.2f} us per call "
              f"({RECORD_SIZE} B/record, {len(FIELDS)} fields)")


def test_tlog_writer_roundtrip(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "flight.tlog"
    t0 = 1_700_000_000_000_000
    with logs.TlogWriter(path) as tw:
        for i in range(5):
            hb = mavlink2.MAVLink_heartbeat_message(2, 12, 129, 4 << 16, 4, 3)
            hb.pack(mav)
            tw.write(hb, t_us=t0 + i * 100_000)
            att = mavlink2.MAVLink_attitude_message(i * 10, 0.1 * i, 0.0, 0.0, 0.0, 0.0, 0.0)
            att.pack(mav)
            tw.write(att, t_us=t0 + i * 100_000 + 50_000)
    raw = path.read_bytes()
    assert int.from_bytes(raw[:8], "big") == t0
    msgs = list(logs.iter_tlog(path))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE"] * 5
    assert msgs[3].roll == pytest.approx(0.1)
    assert msgs[2]._timestamp == pytest.approx((t0 + 100_000) * 1e-6)


def test_truth_csv(tmp_path: Path) -> None:
    csv = tmp_path / "truth.csv"
    write_flight(tmp_path / "l", csv, duration_s=1.0)
    tr = logs.load_truth_csv(csv)
    assert tuple(tr) == logs.TRUTH_COLUMNS
    assert len(tr["t"]) == 250
    # a truth file cut mid-line (killed simulator): the partial row is dropped
    text = csv.read_text()
    csv2 = tmp_path / "cut.csv"
    csv2.write_text(text[: len(text) - 7])
    tr2 = logs.load_truth_csv(csv2)
    assert len(tr2["t"]) == 249
    with pytest.raises(logs.LogError):
        logs.load_truth_csv(tmp_path / "nope.csv")


def test_docs_list_every_field() -> None:
    doc = (REPO / "docs" / "LOGS.md").read_text()
    assert fl.markdown_fields() in doc  # regenerate with `python -m fc.flightlog`


def test_small_buffers_events_and_long_strings(tmp_path: Path) -> None:
    """Buffer boundaries: events filling a buffer between records, a string longer than a buffer."""
    lg = FlightLogger(tmp_path, chunk_records=3)
    core = FakeCore()
    expected_events = []
    for i in range(200):
        lg.log_step(core, HOLD, True, i * 4000)
        for k in range(i % 4):
            text = f"event {i}.{k} " + "x" * (i % 50)
            lg.log_event(i * 4000, text, 4)
            expected_events.append(text)
    lg.log_event(200 * 4000, "L" * 5000)  # longer than a whole buffer
    expected_events.append("L" * 5000)
    lg.stop()
    assert lg.error is None
    f = logs.read_ulog(lg.files[0])
    np.testing.assert_array_equal(f.data["timestamp"], np.arange(200) * 4000)
    assert [e[2] for e in f.events] == expected_events
    assert not ULog(str(lg.files[0])).file_corruption
