"""fc.links.hil: HIL message conversions (units, flags, channels), the codec, endpoints and the
two transports on loopback. No processes here (see test_sitl.py for those)."""
from __future__ import annotations

import io
import math
import random
import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fc.links import hil
from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    GpsSample,
    SensorSample,
)
from mavlink_tools.launch import free_port as _free_port

F32 = 1e-6  # relative tolerance of a float32 round trip


def wire(msg, sysid=1, compid=51) -> bytes:
    return hil.Codec(sysid, compid).pack(msg)


def decode(buf: bytes):
    msgs = hil.Codec(0, 0).feed(buf, datagram=True)
    assert len(msgs) == 1, msgs
    return msgs[0]


def header(buf: bytes) -> tuple:
    """MAVLink 2 header: magic, len, incompat, compat, seq, sysid, compid, msgid."""
    magic, ln, inc, comp, seq, sysid, compid = struct.unpack_from("<BBBBBBB", buf)
    msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
    return magic, ln, inc, comp, seq, sysid, compid, msgid


# -- HIL_SENSOR --------------------------------------------------------------------------------
def _sample(**kw) -> SensorSample:
    s = SensorSample(time_us=123_456_789, ax=0.12, ay=-0.34, az=-9.81, gx=0.01, gy=-0.02, gz=0.03,
                     mx=0.21, my=-0.01, mz=0.42, abs_pressure_hpa=955.123, pressure_alt_m=490.25,
                     temperature_c=11.5,
                     fields_updated=FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO)
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def test_sensor_roundtrip_and_units():
    s = _sample()
    buf = wire(hil.sensor_to_msg(s))
    magic, _, _, _, _, sysid, compid, msgid = header(buf)
    assert (magic, sysid, compid, msgid) == (0xFD, 1, 51, 107)  # MAVLink 2, sim 1/51, HIL_SENSOR
    m = decode(buf)
    assert m.time_usec == s.time_us and m.id == 0
    assert m.zacc == pytest.approx(-9.81, rel=F32)  # specific force FRD: about -9.8 at rest
    assert m.abs_pressure == pytest.approx(955.123, rel=F32)  # hPa
    assert m.diff_pressure == 0.0
    out = hil.msg_to_sensor(m)
    for k in ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "abs_pressure_hpa", "pressure_alt_m",
              "temperature_c"):
        assert getattr(out, k) == pytest.approx(getattr(s, k), rel=F32, abs=1e-7), k
    assert out.time_us == s.time_us
    assert out.fields_updated == hil.FIELDS_ALL


def test_sensor_fields_updated_whole_groups_only():
    # SPEC: accel 0b111, gyro 0b111000, mag 0b111000000, baro bits 9, 11, 12 together
    assert hil.FIELDS_ALL == 0b1_1010_0000_0000 | 0b1_1111_1111
    assert FIELDS_BARO == (1 << 9) | (1 << 11) | (1 << 12)
    s = _sample(fields_updated=FIELDS_ACCEL | FIELDS_GYRO)  # IMU only (mag and baro not due)
    m = decode(wire(hil.sensor_to_msg(s)))
    assert m.fields_updated == FIELDS_ACCEL | FIELDS_GYRO
    # a partial group on the wire is not a group: dropped on decode
    raw = mavlink.MAVLink_hil_sensor_message(1, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1013, 0, 0, 15,
                                             FIELDS_ACCEL | FIELDS_GYRO | (1 << 9) | 0b11000000, 0)
    assert hil.msg_to_sensor(decode(wire(raw))).fields_updated == FIELDS_ACCEL | FIELDS_GYRO
    # an encoder never sends a partial group either
    s2 = _sample(fields_updated=FIELDS_ACCEL | (1 << 9))
    assert decode(wire(hil.sensor_to_msg(s2))).fields_updated == FIELDS_ACCEL
    # 0 = a complete sample
    assert decode(wire(hil.sensor_to_msg(_sample(fields_updated=0)))).fields_updated == hil.FIELDS_ALL


def test_sensor_decode_in_place_reuses_object():
    out = SensorSample()
    m = decode(wire(hil.sensor_to_msg(_sample())))
    assert hil.msg_to_sensor(m, out) is out
    assert out.time_us == 123_456_789


# -- HIL_GPS -----------------------------------------------------------------------------------
def test_gps_units():
    g = GpsSample(time_us=5_000_000, lat_deg=47.3977421, lon_deg=8.5455941, alt_m=490.123, vn=1.5,
                  ve=-2.0, vd=0.25, eph_m=0.3, epv_m=0.45, fix_type=3, satellites=12)
    m = decode(wire(hil.gps_to_msg(g)))
    assert m.get_msgId() == 113
    assert m.lat == 473977421 and m.lon == 85455941  # degE7
    assert m.alt == 490123  # mm AMSL
    assert (m.vn, m.ve, m.vd) == (150, -200, 25)  # cm/s
    assert m.vel == 250  # ground speed cm/s
    assert m.cog == round((math.degrees(math.atan2(-2.0, 1.5)) % 360) * 100)  # cdeg, 0..35999
    assert (m.eph, m.epv) == (30, 45)  # cm
    assert m.fix_type == 3 and m.satellites_visible == 12
    back = hil.msg_to_gps(m)
    assert back.lat_deg == pytest.approx(g.lat_deg, abs=1e-7)
    assert back.alt_m == pytest.approx(g.alt_m, abs=1e-3)
    assert (back.vn, back.ve, back.vd) == pytest.approx((1.5, -2.0, 0.25))
    assert back.eph_m == pytest.approx(0.3) and back.time_us == 5_000_000


def test_gps_cog_unknown_when_still_and_cardinal_directions():
    still = decode(wire(hil.gps_to_msg(GpsSample(vn=0.0, ve=0.0))))
    assert still.cog == 65535 and math.isnan(hil.gps_cog_deg(still))
    north = decode(wire(hil.gps_to_msg(GpsSample(vn=3.0, ve=0.0))))
    east = decode(wire(hil.gps_to_msg(GpsSample(vn=0.0, ve=3.0))))
    west = decode(wire(hil.gps_to_msg(GpsSample(vn=0.0, ve=-3.0))))
    assert (north.cog, east.cog, west.cog) == (0, 9000, 27000)


def test_gps_unknown_accuracy_and_nonfinite_values():
    m = decode(wire(hil.gps_to_msg(GpsSample(eph_m=math.nan, epv_m=math.inf, vn=math.nan))))
    assert m.eph == 65535 and m.epv == 65535 and m.vn == 0
    back = hil.msg_to_gps(m)
    assert math.isnan(back.eph_m)


# -- HIL_ACTUATOR_CONTROLS ---------------------------------------------------------------------
def test_actuator_armed_channels_mode_flags():
    cmd = ActuatorCommand(time_us=987_654_321_012, u=[0.1, 0.2, 0.3, 0.4], gripper=1.0, armed=True)
    buf = wire(hil.cmd_to_msg(cmd, lockstep=True), 1, 1)
    assert header(buf)[5:] == (1, 1, 93)  # fc sysid 1 compid 1
    m = decode(buf)
    assert m.time_usec == 987_654_321_012  # echoes the sample
    assert m.mode == 129  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED
    assert m.flags == 1  # lockstep
    assert list(m.controls[:4]) == pytest.approx([0.1, 0.2, 0.3, 0.4], rel=F32)
    assert m.controls[8] == 1.0  # gripper release
    assert all(m.controls[i] == 0.0 for i in range(16) if i not in (0, 1, 2, 3, 8))
    back = hil.msg_to_cmd(m)
    assert back.armed and back.gripper == 1.0 and back.u == pytest.approx([0.1, 0.2, 0.3, 0.4], rel=F32)
    assert hil.is_lockstep(m)


def test_actuator_disarmed_is_all_zero_without_armed_bit():
    cmd = ActuatorCommand(time_us=42, u=[0.5, 0.5, 0.5, 0.5], gripper=-1.0, armed=False)
    m = decode(wire(hil.cmd_to_msg(cmd, lockstep=False), 1, 1))
    assert m.mode == 1 and not (m.mode & 128)
    assert m.flags == 0  # not lockstep
    assert list(m.controls) == [0.0] * 16
    assert m.time_usec == 42


def test_actuator_clamping_and_nan():
    cmd = ActuatorCommand(time_us=1, u=[math.nan, -0.5, 1.7, math.inf], gripper=-7.0, armed=True)
    m = decode(wire(hil.cmd_to_msg(cmd)))
    assert list(m.controls[:4]) == [0.0, 0.0, 1.0, 0.0]
    assert m.controls[8] == -1.0
    # decoding a hostile message clamps too; without the armed bit everything is 0 (as Gazebo does)
    raw = mavlink.MAVLink_hil_actuator_controls_message(7, [2.0, -1.0, math.nan, 0.5] + [0.0] * 4 + [0.3] + [0.0] * 7,
                                                        129, 1)
    c = hil.msg_to_cmd(decode(wire(raw)))
    assert c.u == [1.0, 0.0, 0.0, 0.5] and c.gripper == pytest.approx(0.3, rel=F32)
    raw_d = mavlink.MAVLink_hil_actuator_controls_message(7, [0.9] * 16, 1, 1)
    c = hil.msg_to_cmd(decode(wire(raw_d)))
    assert not c.armed and c.u == [0.0] * 4 and c.gripper == 0.0


# -- HIL_STATE_QUATERNION ----------------------------------------------------------------------
class _Truth:
    x, y, z = 12.34, -5.67, -2.5
    vx, vy, vz = 1.0, -0.5, -0.2
    qw, qx, qy, qz = math.cos(0.2), 0.0, 0.0, math.sin(0.2)  # yaw 0.4 rad
    p, q, r = 0.01, -0.02, 0.03


def test_truth_roundtrip():
    origin = (47.397742, 8.545594, 488.0)
    m = decode(wire(hil.truth_to_msg(3_000_000, _Truth, origin, (0.0, 0.0, -9.80665))))
    assert m.get_msgId() == 115 and m.time_usec == 3_000_000
    assert m.alt == 490500  # mm AMSL = 488 m + 2.5 m up
    assert (m.vx, m.vy, m.vz) == (100, -50, -20)  # cm/s
    assert m.zacc == -1000  # mG
    tr = hil.msg_to_truth(m, origin)
    assert (tr.x, tr.y, tr.z) == pytest.approx((12.34, -5.67, -2.5), abs=0.012)  # degE7 ~ 1.1 cm
    assert tr.altitude == pytest.approx(2.5, abs=1e-3)
    assert tr.euler[2] == pytest.approx(0.4, abs=1e-6)
    assert (tr.p, tr.q, tr.r) == pytest.approx((0.01, -0.02, 0.03), rel=F32)


def test_truth_projection_matches_the_simulated_gps():
    sensors = pytest.importorskip("sim_bridge.sensors")
    suite = sensors.SensorSuite()

    class P:
        x, y, z, vx, vy, vz = 100.0, -40.0, -10.0, 0.0, 0.0, 0.0

    g = suite.gps(P, 0)
    lat, lon, alt = hil.ned_to_geodetic(P.x, P.y, P.z, (suite.home_lat, suite.home_lon, suite.home_alt_m))
    assert lat == pytest.approx(g.lat_deg, abs=1e-9) and lon == pytest.approx(g.lon_deg, abs=1e-9)
    assert alt == pytest.approx(g.alt_m)


# -- codec: pymavlink byte identity, robustness ------------------------------------------------
def test_codec_is_pymavlink_byte_for_byte():
    """What Codec.pack emits is exactly pymavlink's MAVLink.send output."""
    f = io.BytesIO()
    ref = mavlink.MAVLink(f, 1, 51)
    ours = hil.Codec(1, 51)
    msgs = [hil.sensor_to_msg(_sample(time_us=i * 2000)) for i in range(300)]
    msgs += [hil.cmd_to_msg(ActuatorCommand(time_us=5, u=[0.5] * 4, armed=True))]
    out = bytearray()
    for m in msgs:
        ref.send(m)
        out += ours.pack(m)
    assert bytes(out) == f.getvalue()  # including sequence numbers wrapping at 256


def test_codec_concatenated_and_split_stream():
    c = hil.Codec(1, 51)
    blob = b"".join(c.pack(hil.sensor_to_msg(_sample(time_us=i))) for i in range(5))
    rx = hil.Codec(0, 0)
    got = []
    for i in range(0, len(blob), 7):  # TCP: arbitrary splits
        got += rx.feed(blob[i:i + 7])
    assert [m.time_usec for m in got] == [0, 1, 2, 3, 4] and rx.bad == 0
    assert [m.time_usec for m in hil.Codec(0, 0).feed(blob, datagram=True)] == [0, 1, 2, 3, 4]


def test_codec_garbage_truncation_crc_never_raise():
    good = wire(hil.sensor_to_msg(_sample()))
    rx = hil.Codec(0, 0)
    assert rx.feed(b"\x00\x01garbage\xff" * 10, datagram=True) == []
    assert rx.feed(good[:20], datagram=True) == []  # truncated datagram: dropped, not carried over
    assert [m.get_msgId() for m in rx.feed(good, datagram=True)] == [107]
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert rx.feed(bytes(bad_crc), datagram=True) == []
    assert rx.bad >= 3
    rng = random.Random(1)
    for _ in range(2000):
        n = rng.randrange(0, 300)
        data = bytes(rng.randrange(256) for _ in range(n))
        if rng.random() < 0.3:
            data = b"\xfd" + data
        rx.feed(data, datagram=True)  # must not raise
    assert [m.get_msgId() for m in rx.feed(good, datagram=True)] == [107]


def test_codec_speed_is_fine():
    """pymavlink's pack + parse of a HIL_SENSOR, reported (the figures are the benchmarks'); the
    2000 round trips all parse."""
    c, rx = hil.Codec(1, 51), hil.Codec(0, 0)
    m = hil.sensor_to_msg(_sample())
    t = time.perf_counter()
    got = 0
    for _ in range(2000):
        got += len(rx.feed(c.pack(m), datagram=True) or ())
    print(f"pymavlink HIL_SENSOR pack + parse: {(time.perf_counter() - t) / 2000 * 1e6:.1f} us")
    assert got == 2000


# -- the fast path of the per-step pair (HIL_SENSOR, HIL_ACTUATOR_CONTROLS) --------------------
# Codec.encode_sensor / encode_controls and the ``fast`` decoders must be pymavlink exactly: the same
# bytes (sequence numbers included), the same field values, and pymavlink for anything else.
_SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, -1e-45, 3.4e38, -3.4e38, 1e-300, math.nan, math.inf, -math.inf,
            0.999999, 1.000001, -0.999999, -1.000001, 5e-324]


def _rand_float(rng: random.Random) -> float:
    r = rng.random()
    if r < 0.25:
        return rng.choice(_SPECIAL)
    if r < 0.5:  # any float32 bit pattern (NaN payloads, subnormals, infinities)
        return struct.unpack("<f", struct.pack("<I", rng.getrandbits(32)))[0]
    if r < 0.75:
        return rng.uniform(-2.0, 2.0)
    return rng.uniform(-1e4, 1e4)


def _bits(x: float) -> bytes:
    return struct.pack("<f", x)  # compare floats as float32 bit patterns (NaN == NaN, -0.0 != 0.0)


def _fields(m) -> tuple:
    """A pymavlink message's (or a fast tuple's) field values, floats as float32 bits."""
    out = []
    for k in m.fieldnames if hasattr(m, "fieldnames") else type(m)._fields[:-3]:
        v = getattr(m, k)
        if isinstance(v, float):
            v = _bits(v)
        elif isinstance(v, (list, tuple)):
            v = tuple(_bits(x) if isinstance(x, float) else x for x in v)
        out.append((k, v))
    return tuple(out)


def _rand_sample(rng: random.Random) -> SensorSample:
    s = SensorSample()
    for k in ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "abs_pressure_hpa", "pressure_alt_m",
              "temperature_c"):
        setattr(s, k, _rand_float(rng))
    s.time_us = rng.choice([0, 1, 2000, 2**32, 2**64 - 1, rng.getrandbits(64), rng.getrandbits(40)])
    s.fields_updated = rng.choice([0, hil.FIELDS_ALL, FIELDS_ACCEL | FIELDS_GYRO, FIELDS_ACCEL | (1 << 9),
                                   rng.getrandbits(13), rng.getrandbits(32)])
    return s


def test_fast_encode_sensor_is_pymavlink_byte_for_byte():
    rng = random.Random(7)
    f = io.BytesIO()
    ref = mavlink.MAVLink(f, 1, 51)  # pymavlink's own send(), the reference
    slow, fast = hil.Codec(1, 51), hil.Codec(1, 51)
    out = bytearray()
    n = 0
    for i in range(1500):  # sequence numbers wrap several times
        s = _rand_sample(rng)
        if rng.random() < 0.1:
            s.ax = 1e39  # out of float32 range: pymavlink raises; so must the fast path, seq untouched
        try:
            want = slow.pack(hil.sensor_to_msg(s))
        except (struct.error, OverflowError) as exc:
            with pytest.raises(type(exc)):
                fast.encode_sensor(s)
            assert fast.mav.seq == slow.mav.seq
            continue
        got = fast.encode_sensor(s)
        assert got == want, (i, s)
        ref.send(hil.sensor_to_msg(s))
        out += got
        n += 1
    assert n > 1000 and bytes(out) == f.getvalue()


def test_fast_encode_controls_is_pymavlink_byte_for_byte():
    rng = random.Random(8)
    f = io.BytesIO()
    ref = mavlink.MAVLink(f, 1, 1)
    slow, fast = hil.Codec(1, 1), hil.Codec(1, 1)
    out = bytearray()
    for i in range(1500):
        cmd = ActuatorCommand(time_us=rng.choice([0, 5, 2**64 - 1, rng.getrandbits(64)]),
                              u=[_rand_float(rng) for _ in range(4)], gripper=_rand_float(rng),
                              armed=rng.random() < 0.7)
        lockstep = rng.random() < 0.8
        want = slow.pack(hil.cmd_to_msg(cmd, lockstep))
        got = fast.encode_controls(cmd, lockstep)
        assert got == want, (i, cmd, lockstep)
        ref.send(hil.cmd_to_msg(cmd, lockstep))
        out += got
    assert bytes(out) == f.getvalue()
    # the clamps the encoder writes out are the conversion's own
    for x in _SPECIAL + [rng.uniform(-3, 3) for _ in range(200)]:
        c = ActuatorCommand(time_us=1, u=[x] * 4, gripper=x, armed=True)
        m = decode(fast.encode_controls(c))
        ref_u = 0.0 if not math.isfinite(x) or x <= 0.0 else min(x, 1.0)
        ref_g = 0.0 if not math.isfinite(x) else max(-1.0, min(1.0, x))
        assert _bits(m.controls[0]) == _bits(ref_u) and _bits(m.controls[8]) == _bits(ref_g), x


class _RandTruth:
    """A ground-truth state with random (often hostile) values."""

    def __init__(self, rng: random.Random):
        for k in ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r"):
            r = rng.random()
            setattr(self, k, _rand_float(rng) if r < 0.3 else rng.uniform(-50.0, 50.0) if r < 0.9
                    else rng.choice([0.0, 1e9, -1e9, math.nan, math.inf]))


def test_fast_encode_truth_is_pymavlink_byte_for_byte():
    rng = random.Random(9)
    f = io.BytesIO()
    ref = mavlink.MAVLink(f, 1, 51)
    slow, fast = hil.Codec(1, 51), hil.Codec(1, 51)
    out = bytearray()
    n = 0
    for i in range(1500):
        tr = _RandTruth(rng)
        t_us = rng.choice([0, 2000, 2**64 - 1, rng.getrandbits(64)])
        origin = rng.choice([hil.DEFAULT_ORIGIN, (47.397742, 8.545594, 488.0), (-33.9, 151.2, 5.0)])
        acc = rng.choice([None, (0.0, 0.0, -9.80665), tuple(_rand_float(rng) for _ in range(3))])
        try:
            want = slow.pack(hil.truth_to_msg(t_us, tr, origin, acc))
        except (struct.error, OverflowError, ValueError) as exc:
            with pytest.raises(type(exc)):
                fast.encode_truth(t_us, tr, origin, acc)
            assert fast.mav.seq == slow.mav.seq
            continue
        got = fast.encode_truth(t_us, tr, origin, acc)
        assert got == want, i
        ref.send(hil.truth_to_msg(t_us, tr, origin, acc))
        out += got
        n += 1
    assert n > 1000 and bytes(out) == f.getvalue()


def _rand_gps(rng: random.Random) -> GpsSample:
    g = GpsSample()
    for k in ("lat_deg", "lon_deg", "alt_m", "vn", "ve", "vd", "eph_m", "epv_m"):
        r = rng.random()
        setattr(g, k, rng.choice([math.nan, math.inf, -math.inf, 0.0, 1e12, -1e12]) if r < 0.15
                else rng.uniform(-200.0, 200.0) if r < 0.9 else _rand_float(rng))
    g.time_us = rng.choice([0, 2000, rng.getrandbits(40), rng.getrandbits(64)])
    g.fix_type = rng.choice([0, 1, 2, 3, 3, 3])
    g.satellites = rng.choice([0, 10, 255, 300, -5])
    return g


def test_fast_encode_gps_is_pymavlink_byte_for_byte():
    rng = random.Random(11)
    f = io.BytesIO()
    ref = mavlink.MAVLink(f, 1, 51)
    slow, fast = hil.Codec(1, 51), hil.Codec(1, 51)
    out = bytearray()
    for i in range(1500):
        g = _rand_gps(rng)
        want = slow.pack(hil.gps_to_msg(g))
        got = fast.encode_gps(g)
        assert got == want, (i, vars(g) if hasattr(g, "__dict__") else g)
        ref.send(hil.gps_to_msg(g))
        out += got
    assert bytes(out) == f.getvalue()


def _rand_gps_msg(rng: random.Random):
    z = lambda v: v if rng.random() < 0.8 else 0  # noqa: E731 - trailing zeros MAVLink 2 trims
    return mavlink.MAVLink_hil_gps_message(
        rng.getrandbits(64), z(rng.randrange(256)), z(rng.randrange(-2**31, 2**31)), z(rng.randrange(-2**31, 2**31)),
        z(rng.randrange(-2**31, 2**31)), z(rng.randrange(65536)), z(rng.randrange(65536)), z(rng.randrange(65536)),
        z(rng.randrange(-32768, 32768)), z(rng.randrange(-32768, 32768)), z(rng.randrange(-32768, 32768)),
        z(rng.randrange(65536)), z(rng.randrange(256)), z(rng.randrange(256)), z(rng.randrange(65536)))


def _rand_truth_msg(rng: random.Random):
    return mavlink.MAVLink_hil_state_quaternion_message(
        rng.getrandbits(64), [_rand_float(rng) for _ in range(4)], *[_rand_float(rng) for _ in range(3)],
        *[rng.randrange(-2**31, 2**31) if rng.random() < 0.8 else 0 for _ in range(3)],
        *[rng.randrange(-32768, 32768) if rng.random() < 0.8 else 0 for _ in range(3)],
        *[rng.randrange(65536) if rng.random() < 0.8 else 0 for _ in range(2)],
        *[rng.randrange(-32768, 32768) if rng.random() < 0.5 else 0 for _ in range(3)])


def _rand_sensor_msg(rng: random.Random):
    return mavlink.MAVLink_hil_sensor_message(
        rng.getrandbits(64), *[_rand_float(rng) for _ in range(13)], rng.getrandbits(32),
        rng.choice([0, 0, 0, rng.getrandbits(8)]))


def _rand_actuator_msg(rng: random.Random):
    ctl = [_rand_float(rng) if rng.random() < 0.5 else 0.0 for _ in range(16)]
    return mavlink.MAVLink_hil_actuator_controls_message(rng.getrandbits(64), ctl, rng.getrandbits(8),
                                                          rng.choice([0, 1, rng.getrandbits(64)]))


@pytest.mark.parametrize("msg_id, make", [(107, _rand_sensor_msg), (93, _rand_actuator_msg),
                                          (115, _rand_truth_msg), (113, _rand_gps_msg)])
def test_fast_decode_equals_pymavlink(msg_id, make):
    rng = random.Random(msg_id)
    fast = hil.Codec(0, 0, fast=(msg_id,))
    slow = hil.Codec(0, 0)
    for i in range(1500):
        tx = hil.Codec(rng.randrange(256), rng.randrange(256))
        tx.mav.seq = rng.randrange(256)
        buf = tx.pack(make(rng))  # includes payloads whose trailing zeros MAVLink 2 trims
        (a,), (b,) = fast.feed(buf, datagram=True), slow.feed(buf, datagram=True)
        assert type(a) is not type(b)  # the fast path did decode it ...
        assert _fields(a) == _fields(b), i  # ... to exactly pymavlink's values
        assert (a.get_msgId(), a.get_srcSystem(), a.get_srcComponent(), a.get_seq(), a.get_type()) == \
            (b.get_msgId(), b.get_srcSystem(), b.get_srcComponent(), b.get_seq(), b.get_type())
        if msg_id == 107:
            sa, sb = hil.msg_to_sensor(a), hil.msg_to_sensor(b)
            assert [_bits(getattr(sa, k)) if isinstance(getattr(sa, k), float) else getattr(sa, k)
                    for k in SensorSample.__slots__] == \
                [_bits(getattr(sb, k)) if isinstance(getattr(sb, k), float) else getattr(sb, k)
                 for k in SensorSample.__slots__]
        elif msg_id == 113:
            ga, gb = hil.msg_to_gps(a), hil.msg_to_gps(b)
            assert [struct.pack("<d", getattr(ga, k)) if isinstance(getattr(ga, k), float) else getattr(ga, k)
                    for k in GpsSample.__slots__] == \
                [struct.pack("<d", getattr(gb, k)) if isinstance(getattr(gb, k), float) else getattr(gb, k)
                 for k in GpsSample.__slots__]
        elif msg_id == 115:
            ta, tb = hil.msg_to_truth(a), hil.msg_to_truth(b)
            assert [struct.pack("<d", v) for v in ta[1:]] == [struct.pack("<d", v) for v in tb[1:]]
            assert ta.time_us == tb.time_us
        else:
            ca, cb = hil.msg_to_cmd(a), hil.msg_to_cmd(b)
            assert (ca.time_us, ca.armed, [_bits(x) for x in ca.u], _bits(ca.gripper)) == \
                (cb.time_us, cb.armed, [_bits(x) for x in cb.u], _bits(cb.gripper))
    assert fast.fast_rx == 1500 and fast.bad == slow.bad == 0


def _outcome(codec, data, datagram=True) -> tuple:
    return tuple((m.get_msgId(), _fields(m)) for m in codec.feed(data, datagram=datagram))


def test_fast_decode_anything_else_goes_to_pymavlink():
    """Only exactly one valid, unsigned MAVLink 2 frame of the id takes the fast path; for every
    other input the result (messages and bad count) is pymavlink's."""
    rng = random.Random(3)
    good = hil.Codec(1, 51).encode_sensor(_sample())
    other = hil.Codec(1, 51).pack(hil.heartbeat_msg())
    v1 = mavlink.MAVLink(None, 1, 51)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    v1_frame = hil.sensor_to_msg(_sample()).pack(v1, force_mavlink1=True)  # the same message as MAVLink 1

    def reflag(incompat: int, compat: int) -> bytes:  # the same frame with other flags and a valid CRC
        c = bytearray(good[:-2])
        c[2], c[3] = incompat, compat
        return bytes(c) + struct.pack("<H", hil.crc16(bytes(c[1:]) + bytes((mavlink.MAVLink_hil_sensor_message.crc_extra,)), 0xFFFF))

    cases = [good + good, good + other, other, v1_frame, good[:-1], good + b"\x00", b"", b"\xfd", good[:10]]
    for incompat, compat in ((1, 0), (2, 0), (0x80, 0), (0, 1), (0, 0x80), (1, 1)):
        f = reflag(incompat, compat)
        cases += [f, f + bytes(13), f + bytes(12)]  # signed: with and without a signature block
    assert reflag(0, 0) == good
    for i in range(len(good)):  # every single-byte corruption
        for bit in (0x01, 0x80):
            c = bytearray(good)
            c[i] ^= bit
            cases.append(bytes(c))
    for _ in range(3000):  # random mutations and random garbage
        c = bytearray(good)
        for _ in range(rng.randrange(1, 4)):
            c[rng.randrange(len(c))] = rng.randrange(256)
        cases.append(bytes(c))
        cases.append(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 90))))
        cases.append(b"\xfd" + bytes([rng.randrange(70)]) + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80))))
    fast = hil.Codec(0, 0, fast=(107, 93))
    slow = hil.Codec(0, 0)
    for c in cases:
        n0 = fast.fast_rx
        a, b = _outcome(fast, c), _outcome(slow, c)
        assert a == b, c.hex()
        if fast.fast_rx != n0:  # taken by the fast path: then it was exactly one valid frame
            assert len(b) == 1 and b[0][0] in (107, 93) and slow.bad == fast.bad
    assert fast.bad == slow.bad > 1000
    assert _outcome(fast, good) == _outcome(slow, good)  # and the parser state is still clean


def test_fast_decode_of_truth_frames_anything_else_goes_to_pymavlink():
    """The fc's codec (HIL_SENSOR and HIL_STATE_QUATERNION fast): mutated truth frames decode
    exactly as pymavlink decodes them (or are counted bad alike)."""
    rng = random.Random(5)
    good = hil.Codec(1, 51).encode_truth(2000, _RandTruth(random.Random(1)), hil.DEFAULT_ORIGIN, (0.0, 0.0, -9.8))
    sensor = hil.Codec(1, 51).encode_sensor(_sample())
    cases = [good, good + good, good + sensor, sensor + good, good[:-1], good + b"\x00", good[:12]]
    for i in range(len(good)):
        c = bytearray(good)
        c[i] ^= 0x01
        cases.append(bytes(c))
    for _ in range(2000):
        c = bytearray(good)
        for _ in range(rng.randrange(1, 4)):
            c[rng.randrange(len(c))] = rng.randrange(256)
        cases.append(bytes(c))
    fast = hil.Codec(0, 0, fast=hil.FcUdpLink.FAST_RX)
    slow = hil.Codec(0, 0)
    for c in cases:
        assert _outcome(fast, c) == _outcome(slow, c), c.hex()
    assert fast.bad == slow.bad > 1000 and fast.fast_rx >= 1
    (m,) = fast.feed(good, datagram=True)
    assert isinstance(m, hil.FastTruth) and m.get_msgId() == hil.MSG_HIL_STATE_QUATERNION


@pytest.mark.parametrize("msg_id, make", [(107, _rand_sensor_msg), (93, _rand_actuator_msg)])
def test_payload_decoders_equal_pymavlink(msg_id, make):
    """The lockstep loops' message-free decoders (sensor_payload, actuator_payload + payload_to_cmd):
    for random frames of pymavlink's, the values pymavlink decodes, bit for bit, and what the
    conversions make of them (msg_to_sensor's fields, msg_to_cmd's command)."""
    rng = random.Random(100 + msg_id)
    dec = hil.sensor_payload if msg_id == 107 else hil.actuator_payload
    slow = hil.Codec(0, 0)
    for i in range(1500):
        tx = hil.Codec(rng.randrange(256), rng.randrange(256))
        tx.mav.seq = rng.randrange(256)
        buf = tx.pack(make(rng))
        f = dec(buf)
        (b,) = slow.feed(buf, datagram=True)
        assert f is not None, i
        if msg_id == 107:
            assert [_bits(x) if isinstance(x, float) else x for x in f] == \
                [_bits(v) if isinstance(v, float) else v for v in (getattr(b, k) for k in b.fieldnames)], i
            sa, sb = SensorSample(), hil.msg_to_sensor(b)  # what the fc's loop fills in from the values
            (sa.time_us, sa.ax, sa.ay, sa.az, sa.gx, sa.gy, sa.gz, sa.mx, sa.my, sa.mz, sa.abs_pressure_hpa, _,
             sa.pressure_alt_m, sa.temperature_c, fu, _) = f
            sa.fields_updated = hil.whole_groups(fu)
            assert [_bits(getattr(sa, k)) if isinstance(getattr(sa, k), float) else getattr(sa, k)
                    for k in SensorSample.__slots__] == \
                [_bits(getattr(sb, k)) if isinstance(getattr(sb, k), float) else getattr(sb, k)
                 for k in SensorSample.__slots__], i
        else:
            # wire order: time_usec, flags, controls[16], mode; pymavlink: time_usec, controls, mode, flags
            assert (f[0], [_bits(x) for x in f[2:18]], f[18], f[1]) == \
                (b.time_usec, [_bits(x) for x in b.controls], b.mode, b.flags), i
            out = ActuatorCommand(time_us=7, u=[0.9, 0.9, 0.9, 0.9], armed=True, gripper=0.5)
            ca, cb = hil.payload_to_cmd(f, out), hil.msg_to_cmd(b)
            assert ca is out
            assert (ca.time_us, ca.armed, [_bits(x) for x in ca.u], _bits(ca.gripper)) == \
                (cb.time_us, cb.armed, [_bits(x) for x in cb.u], _bits(cb.gripper)), i


def test_payload_decoders_take_exactly_what_the_fast_path_takes():
    """sensor_payload / actuator_payload accept exactly the frames fast_decode_sensor /
    fast_decode_actuator accept (one valid unsigned MAVLink 2 frame of the id; everything else is
    None and goes to the general path): the same mutations and garbage as above."""
    rng = random.Random(11)
    cmd = ActuatorCommand(time_us=4000, u=[0.1, 0.2, 0.3, 0.4], armed=True, gripper=-1.0)
    for good, payload, fast in ((hil.Codec(1, 51).encode_sensor(_sample()), hil.sensor_payload, hil.fast_decode_sensor),
                                (hil.Codec(1, 1).encode_controls(cmd), hil.actuator_payload, hil.fast_decode_actuator)):
        other = hil.Codec(1, 51).pack(hil.heartbeat_msg())
        cases = [good, good + good, good + other, other, good[:-1], good + b"\x00", b"", b"\xfd", good[:10]]
        for i in range(len(good)):
            for bit in (0x01, 0x80):
                c = bytearray(good)
                c[i] ^= bit
                cases.append(bytes(c))
        for _ in range(3000):
            c = bytearray(good)
            for _ in range(rng.randrange(1, 4)):
                c[rng.randrange(len(c))] = rng.randrange(256)
            cases.append(bytes(c))
            cases.append(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 100))))
        taken = 0
        for c in cases:
            a, b = payload(c), fast(c)
            assert (a is None) == (b is None), c.hex()
            if a is not None:
                taken += 1
                vals = b[:16] if fast is hil.fast_decode_sensor else (b.time_usec, b.flags, *b.controls, b.mode)
                assert [_bits(x) if isinstance(x, float) else x for x in a] == \
                    [_bits(x) if isinstance(x, float) else x for x in vals], c.hex()
        assert taken >= 1 and payload(good) is not None


def test_take_is_recv1_of_a_received_datagram():
    """UDP links' take(data, addr, t) is recv1 after its recvfrom: the same messages and counters
    (the lockstep loops call recvfrom themselves and hand over what they do not take)."""
    ep = hil.Endpoint("udp", "127.0.0.1", _free_port())
    sim = hil.SimUdpServer(ep)
    fc = hil.FcUdpLink(ep)
    fc2 = hil.FcUdpLink(ep)
    try:
        fc.send(hil.heartbeat_msg())
        _recv_until(sim)
        frames = [sim.encode_sensor(_sample(time_us=2000)), b"\xfd\x05garbage",
                  sim.codec.encode_truth(6000, _RandTruth(random.Random(2)))]
        for f in frames:
            sim.send_bytes(f)
        time.sleep(0.05)
        got = []
        for _ in frames:
            data, addr = fc.sock.recvfrom(65535)
            got.append([(type(m).__name__, m.get_msgId()) for _, m in fc2.take(data, addr, 5)])
        assert got == [[("FastSensor", 107)], [], [("FastTruth", 115)]]
        assert (fc2.rx_packets, fc2.bad, fc2.codec.fast_rx, fc2.rx_foreign) == (2, 1, 2, 0)
        assert list(fc2.take(frames[0], ("127.0.0.1", 1), 5)) == [] and fc2.rx_foreign == 1  # not the simulator
    finally:
        sim.close()
        fc.close()
        fc2.close()


def test_fast_decode_not_with_bytes_pending_in_the_stream_parser():
    """A TCP stream: while pymavlink holds a partial frame, the next chunk belongs to it."""
    c = hil.Codec(1, 51)
    blob = b"".join(c.encode_sensor(_sample(time_us=i)) for i in range(6))
    fast, slow = hil.Codec(0, 0, fast=(107,)), hil.Codec(0, 0)
    frame = len(blob) // 6
    cuts = [0, 5, frame, frame + 3, 2 * frame, 3 * frame, 3 * frame + 1, 4 * frame, 5 * frame, len(blob)]
    got_f, got_s = [], []
    for a, b in zip(cuts, cuts[1:]):
        got_f += [m.time_usec for m in fast.feed(blob[a:b])]
        got_s += [m.time_usec for m in slow.feed(blob[a:b])]
    assert got_f == got_s == [0, 1, 2, 3, 4, 5] and fast.fast_rx >= 1 and fast.bad == 0


def test_links_use_the_fast_path_each_way_and_encode_like_pymavlink():
    assert hil.FcUdpLink.FAST_RX == hil.FcTcpLink.FAST_RX == (hil.MSG_HIL_SENSOR, hil.MSG_HIL_STATE_QUATERNION,
                                                            hil.MSG_HIL_GPS)
    assert hil.SimUdpServer.FAST_RX == hil.SimTcpServer.FAST_RX == (hil.MSG_HIL_ACTUATOR_CONTROLS,)
    ep = hil.Endpoint("udp", "127.0.0.1", _free_port())
    sim = hil.SimUdpServer(ep)
    fc = hil.FcUdpLink(ep)
    try:
        fc.send(hil.heartbeat_msg())
        assert [m.get_msgId() for _, m in _recv_until(sim)] == [0]
        ref_sim, ref_fc = hil.Codec(1, 51), hil.Codec(1, 1)
        ref_fc.pack(hil.heartbeat_msg())
        for i in range(300):
            s = _sample(time_us=i * 2000)
            buf = sim.encode_sensor(s)
            assert buf == ref_sim.pack(hil.sensor_to_msg(s))
            sim.send_bytes(buf)
            (_, m), = _recv_until(fc)
            assert isinstance(m, hil.FastSensor) and m.time_usec == i * 2000
            cmd = ActuatorCommand(time_us=m.time_usec, u=[0.1, 0.2, 0.3, 0.4], armed=i % 2 == 0)
            buf = fc.encode_controls(cmd)
            assert buf == ref_fc.pack(hil.cmd_to_msg(cmd))
            fc.send_bytes(buf)
            (_, r), = _recv_until(sim)
            assert isinstance(r, hil.FastActuatorControls) and r.time_usec == i * 2000
        assert fc.codec.fast_rx == sim.codec.fast_rx == 300 and fc.bad == sim.bad == 0
    finally:
        sim.close()
        fc.close()


def test_codec_reset_after_a_truncated_datagram_keeps_the_sequence_number():
    c = hil.Codec(1, 51)
    for _ in range(3):
        c.pack(hil.heartbeat_msg())
    good = hil.Codec(1, 51).pack(hil.heartbeat_msg())
    assert c.feed(good[:7], datagram=True) == [] and c.bad == 1  # the parser is reset ...
    assert header(c.pack(hil.heartbeat_msg()))[4] == 3  # ... but our outgoing sequence goes on


def test_whole_groups_and_clamps_match_their_definitions():
    for f in list(range(1 << 13)) + [random.Random(1).getrandbits(32) for _ in range(2000)]:
        want = 0
        for g in hil.FIELD_GROUPS:
            if f & g == g:
                want |= g
        assert hil.whole_groups(f) == want and type(hil.whole_groups(f)) is int
    for x in _SPECIAL + [random.Random(2).uniform(-3, 3) for _ in range(500)]:
        assert _bits(hil._unit(x)) == _bits(0.0 if not math.isfinite(x) or x <= 0.0 else (1.0 if x >= 1.0 else x))
        assert _bits(hil._sym(x)) == _bits(0.0 if not math.isfinite(x) else (-1.0 if x <= -1.0 else (1.0 if x >= 1.0 else x)))


def test_crc_fallback_is_mavlinks_x25():
    rng = random.Random(4)
    for n in range(0, 300, 3):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert hil._crc_binascii(data) == mavlink.x25crc(data).crc == hil.crc16(data, 0xFFFF)


# -- endpoints ---------------------------------------------------------------------------------
def test_parse_endpoint():
    assert hil.parse_endpoint("udp:127.0.0.1:4560") == hil.Endpoint("udp", "127.0.0.1", 4560)
    assert str(hil.parse_endpoint("TCP:localhost:1")) == "tcp:localhost:1"
    for bad in ("udp:127.0.0.1", "serial:/dev/tty:1", "udp::4560", "udp:h:x", "udp:h:0", "udp:h:70000"):
        with pytest.raises(ValueError):
            hil.parse_endpoint(bad)
    with pytest.raises(ValueError, match="udp"):
        hil.parse_endpoint("tcp:h:1", protos=("udp",))


# -- transports on loopback --------------------------------------------------------------------
def _recv_until(link, n=1, timeout=2.0, service=()):
    out = []
    end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        for x in service:
            x.service()
        out += link.recv()
        time.sleep(0.001)
    return out


def test_recv1_is_recv_of_one_datagram():
    """The lockstep hot path (UDP links' recv1) gives what recv(1) gives, datagram by datagram:
    the fast-path sample, other messages through pymavlink, nothing for a foreign sender, bad
    data counted, an empty result when nothing is waiting; the same counters."""
    def drive(use_recv1: bool):
        ep = hil.Endpoint("udp", "127.0.0.1", _free_port())
        sim = hil.SimUdpServer(ep)
        fc = hil.FcUdpLink(ep)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            fc.send(hil.heartbeat_msg())
            _recv_until(sim)
            assert list(fc.recv1() if use_recv1 else fc.recv(1)) == []  # nothing waiting
            frames = [sim.encode_sensor(_sample(time_us=2000)), sim.pack(hil.gps_to_msg(GpsSample(time_us=3, lat_deg=47.0,
                      lon_deg=8.0, alt_m=500.0))), b"\xfd\x05garbage", sim.encode_sensor(_sample(time_us=4000)),
                      sim.codec.encode_truth(6000, _RandTruth(random.Random(2)))]
            for i, f in enumerate(frames):
                sim.send_bytes(f)
                if i == 2:
                    stranger.sendto(f, ("127.0.0.1", fc.local_port))  # a foreign sender too
            time.sleep(0.05)
            seen = []
            for _ in range(len(frames) + 2):  # one datagram per call (and the stranger's)
                got = list(fc.recv1() if use_recv1 else fc.recv(1))
                assert len(got) <= 1
                seen.append([(type(m).__name__, m.get_msgId(), getattr(m, "time_usec", None)) for _, m in got])
            assert seen[-1] == []  # all read: one call per datagram
            return seen, (fc.rx_packets, fc.rx_foreign, fc.bad, fc.codec.fast_rx)
        finally:
            stranger.close()
            sim.close()
            fc.close()

    a, ca = drive(True)
    b, cb = drive(False)
    flat = lambda seen: [x for g in seen for x in g]  # noqa: E731
    assert flat(a) == flat(b) and ca == cb
    assert [x[0] for x in flat(a)] == ["FastSensor", "FastGps", "FastSensor", "FastTruth"]
    assert ca[1] == 1 and ca[2] == 1 and ca[3] == 4  # one foreign, one bad, four fast


def test_udp_link_pair_heartbeat_first_and_peer_filtering():
    ep = hil.Endpoint("udp", "127.0.0.1", _free_port())
    sim = hil.SimUdpServer(ep)
    fc = hil.FcUdpLink(ep)
    try:
        assert sim.peer is None
        # a sensor sample before any HEARTBEAT is not from a peer: ignored
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.sendto(wire(hil.cmd_to_msg(ActuatorCommand())), ep.sockaddr())
        fc.send(hil.heartbeat_msg())
        got = _recv_until(sim)
        assert [m.get_msgId() for _, m in got] == [0] and sim.peer == ("127.0.0.1", fc.local_port)
        assert sim.rx_foreign == 1
        assert sim.pop_events() and sim.generation == 1
        # the live peer keeps the link: another address is ignored, even with a HEARTBEAT
        stranger.sendto(wire(hil.heartbeat_msg()), ep.sockaddr())
        sim.send(hil.sensor_to_msg(_sample(time_us=10)))
        (t_rx, m), = _recv_until(fc)
        assert m.get_msgId() == 107 and m.get_srcComponent() == 51 and isinstance(t_rx, int)
        time.sleep(0.05)
        assert sim.recv() == [] and sim.rx_foreign == 2 and sim.peer[1] == fc.local_port
        # the fc ignores datagrams that do not come from the simulator's address
        stranger.sendto(wire(hil.sensor_to_msg(_sample(time_us=99))), ("127.0.0.1", fc.local_port))
        time.sleep(0.05)
        assert fc.recv() == [] and fc.rx_foreign == 1
        stranger.close()
    finally:
        sim.close()
        fc.close()


def test_udp_busy_port_is_a_clear_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        with pytest.raises(hil.LinkError, match=f"udp:127.0.0.1:{port}: address already in use"):
            hil.SimUdpServer(hil.Endpoint("udp", "127.0.0.1", port))
    finally:
        s.close()


def test_tcp_link_pair_connect_exchange_reconnect():
    ep = hil.Endpoint("tcp", "127.0.0.1", _free_port(socket.SOCK_STREAM))
    fc = hil.FcTcpLink(ep, retry_s=0.05)  # nobody listening yet: keeps retrying, never raises
    time.sleep(0.1)
    fc.service()
    assert not fc.connected
    sim = hil.SimTcpServer(ep)
    try:
        end = time.monotonic() + 3
        while not (fc.connected and sim.connected) and time.monotonic() < end:
            fc.service()
            sim.service()
            time.sleep(0.01)
        assert fc.connected and sim.connected
        fc.send(hil.heartbeat_msg())
        assert [m.get_msgId() for _, m in _recv_until(sim)] == [0]
        for i in range(50):
            sim.send(hil.sensor_to_msg(_sample(time_us=i)))
        got = _recv_until(fc, 50)
        assert [m.time_usec for _, m in got] == list(range(50))
        # a second fc is refused while one is connected
        other = socket.create_connection(ep.sockaddr())
        time.sleep(0.05)
        sim.service()
        assert sim.rx_foreign == 1
        other.close()
        # the fc goes away -> the simulator notices and accepts the next one
        gen = sim.generation
        fc.close()
        _recv_until(sim, 1, timeout=0.3)
        assert not sim.connected
        fc2 = hil.FcTcpLink(ep)
        end = time.monotonic() + 3
        while not (fc2.connected and sim.connected) and time.monotonic() < end:
            fc2.service()
            sim.service()
            time.sleep(0.01)
        assert sim.connected and sim.generation == gen + 1
        fc2.close()
    finally:
        sim.close()
        fc.close()


def test_tcp_busy_port_is_a_clear_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        with pytest.raises(hil.LinkError, match="address already in use"):
            hil.SimTcpServer(hil.Endpoint("tcp", "127.0.0.1", port))
    finally:
        s.close()
