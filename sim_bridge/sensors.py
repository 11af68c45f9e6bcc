"""Simulated sensors: IMU, magnetometer, barometer (ISA), GPS, with white noise and constant bias.

All noise comes from one seeded ``numpy.random.Generator`` (PCG64), drawn in blocks of
:data:`NOISE_BLOCK` standard normals and then indexed as plain Python floats, so a step costs a few
list reads and the same seed gives the same samples. Draws happen only for sensors whose standard
deviation is > 0, in a fixed order (accel xyz, gyro xyz, mag xyz, baro, GPS pos NED, GPS vel NED).

Models (body FRD, SI):
  * accelerometer: specific force ``R^T (a - g)`` + ``accel_bias`` + N(0, accel^2) per axis (about
    (0, 0, -9.8) at rest);
  * gyroscope: body rates + ``gyro_bias`` + N(0, gyro^2) per axis;
  * magnetometer: a fixed Earth field :data:`MAG_NED_GAUSS` rotated into the body + N(0, mag^2);
  * barometer: true altitude AMSL ``home_alt - z`` + N(0, baro_alt^2) -> ISA pressure (hPa) ->
    ``pressure_alt`` computed back from that pressure; temperature the ISA temperature there;
  * GPS: lat/lon/alt AMSL of the NED position around home by :class:`fc.geometry.LocalFrame`
    (flat earth on the WGS84 equatorial radius; the fc's estimator undoes exactly this), NED
    velocity; position noise ``gps_pos`` (all three axes), velocity noise ``gps_vel``, fix 3.
    ``eph``/``epv`` report the configured standard deviation (at least 0.05 m).

Rates: the IMU every physics step; magnetometer, barometer and GPS on their own clocks in simulated
time (:class:`SensorRates`). ``fields_updated`` sets whole groups only (``fc.messages.FIELDS_*``).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from fc.airframe import ConfigError
from fc.geometry import DEFAULT_ORIGIN, EARTH_RADIUS_M, G0, G, LocalFrame  # noqa: F401 - EARTH_RADIUS_M: re-exported
from fc.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, GpsSample, SensorSample

NOISE_BLOCK = 4096  # normals drawn per refill
MAG_NED_GAUSS = (0.21, 0.0, 0.42)  # fixed Earth field N, E, D, gauss (mid-latitude, no declination)
ACCEL_RANGE = 16.0 * G0  # m/s^2: the IMU saturates at +-16 g (PX4's usual accelerometer range)
GYRO_RANGE = math.radians(2000.0)  # rad/s: +-2000 deg/s
# ISA troposphere
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXP = 5.255877  # g0 M / (R L)


def isa_pressure_hpa(alt_m: float) -> float:
    """ISA static pressure (hPa) at geopotential altitude alt_m AMSL (troposphere formula)."""
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_PER_M * alt_m / ISA_T0_K) ** ISA_EXP


def isa_altitude_m(p_hpa: float) -> float:
    """Pressure altitude (m AMSL) of a static pressure in hPa: the inverse of isa_pressure_hpa."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (p_hpa / ISA_P0_HPA) ** (1.0 / ISA_EXP))


def isa_temperature_c(alt_m: float) -> float:
    """ISA temperature at alt_m AMSL, degC."""
    return ISA_T0_K - ISA_LAPSE_K_PER_M * alt_m - 273.15


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """Sensor noise standard deviations (white, per axis) and constant biases (body FRD)."""

    accel: float = 0.0  # m/s^2
    gyro: float = 0.0  # rad/s
    mag: float = 0.0  # gauss
    baro_alt: float = 0.0  # m
    gps_pos: float = 0.0  # m
    gps_vel: float = 0.0  # m/s
    accel_bias: Vec3 = (0.0, 0.0, 0.0)  # m/s^2, added to every accel sample
    gyro_bias: Vec3 = (0.0, 0.0, 0.0)  # rad/s, added to every gyro sample


@dataclass(frozen=True, slots=True)
class SensorRates:
    """Output rates in simulated time, Hz (the IMU runs every physics step)."""

    mag_hz: float = 100.0
    baro_hz: float = 50.0
    gps_hz: float = 10.0
    imu_latency_ms: float = 0.0  # accel and gyro report the vehicle as it was this long ago
    gps_latency_ms: float = 0.0  # a fix reports the position and velocity of this long ago


class _Clock:
    """A due-time in integer microseconds that keeps its average rate (no drift)."""

    __slots__ = ("period_us", "next_us")

    def __init__(self, rate_hz: float):
        if not rate_hz > 0.0:
            raise ConfigError(f"sensor rate must be > 0 Hz, got {rate_hz!r}")
        self.period_us = 1e6 / rate_hz
        self.next_us = 0.0

    def due(self, time_us: int) -> bool:
        if time_us < self.next_us:
            return False
        self.next_us += self.period_us
        if self.next_us <= time_us:  # fell behind (rate above the step rate): restart
            self.next_us = time_us + self.period_us
        return True


class SensorSuite:
    """IMU, mag, baro and GPS models reading a :class:`~sim_bridge.dynamics.Plant`."""

    def __init__(self, noise: NoiseConfig | None = None, seed: int = 1, home_lat: float = DEFAULT_ORIGIN[0],
                 home_lon: float = DEFAULT_ORIGIN[1], home_alt_m: float = DEFAULT_ORIGIN[2],
                 rates: SensorRates | None = None):
        self.noise = noise or NoiseConfig()
        self.rates = rates or SensorRates()
        self.home_lat, self.home_lon, self.home_alt_m = float(home_lat), float(home_lon), float(home_alt_m)
        self._rng = np.random.default_rng(seed)
        self._buf: list[float] = []
        self._i = 0
        n = self.noise
        self._sa, self._sg, self._sm, self._sb = n.accel, n.gyro, n.mag, n.baro_alt
        self._bax, self._bay, self._baz = (float(v) for v in n.accel_bias)
        self._bgx, self._bgy, self._bgz = (float(v) for v in n.gyro_bias)
        self._mag_clock = _Clock(self.rates.mag_hz)
        self._baro_clock = _Clock(self.rates.baro_hz)
        self._gps_clock = _Clock(self.rates.gps_hz)
        self.frame = LocalFrame(self.home_lat, self.home_lon, self.home_alt_m)  # home = NED origin
        # latency (simulated time): a history of IMU readings / plant positions, read back delayed
        self._imu_lat_us = self.rates.imu_latency_ms * 1000.0
        self._gps_lat_us = self.rates.gps_latency_ms * 1000.0
        self._imu_hist: deque = deque()
        self._pos_hist: deque = deque()

    def _normals(self, k: int) -> int:
        """Index of k fresh standard normals in self._buf (refills the block when short)."""
        i = self._i
        if i + k > len(self._buf):
            self._buf = self._rng.standard_normal(NOISE_BLOCK).tolist()
            i = 0
        self._i = i + k
        return i

    def sample(self, plant, time_us: int, out: SensorSample) -> SensorSample:
        """Fill ``out`` (HIL_SENSOR contents) from the plant state at time_us; returns it."""
        qw, qx, qy, qz = plant.qw, plant.qx, plant.qy, plant.qz
        # R^T rows (NED -> body)
        r11, r12, r13 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy + qw * qz), 2.0 * (qx * qz - qw * qy)
        r21, r22, r23 = 2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz + qw * qx)
        r31, r32, r33 = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        a = plant.accel_ned
        ax, ay, az = a[0], a[1], a[2] - G
        fx = r11 * ax + r12 * ay + r13 * az + self._bax
        fy = r21 * ax + r22 * ay + r23 * az + self._bay
        fz = r31 * ax + r32 * ay + r33 * az + self._baz
        gx, gy, gz = plant.p + self._bgx, plant.q + self._bgy, plant.r + self._bgz
        s = self._sa
        if s > 0.0:
            i = self._normals(3)
            b = self._buf
            fx += s * b[i]; fy += s * b[i + 1]; fz += s * b[i + 2]  # noqa: E702
        s = self._sg
        if s > 0.0:
            i = self._normals(3)
            b = self._buf
            gx += s * b[i]; gy += s * b[i + 1]; gz += s * b[i + 2]  # noqa: E702
        # the sensor's range: a touchdown's one-step deceleration (the plant stops the vertical
        # speed within a step) reads as a clipped 16 g, as a real IMU would report it
        ar, gr = ACCEL_RANGE, GYRO_RANGE
        fx = ar if fx > ar else (-ar if fx < -ar else fx)
        fy = ar if fy > ar else (-ar if fy < -ar else fy)
        fz = ar if fz > ar else (-ar if fz < -ar else fz)
        gx = gr if gx > gr else (-gr if gx < -gr else gx)
        gy = gr if gy > gr else (-gr if gy < -gr else gy)
        gz = gr if gz > gr else (-gr if gz < -gr else gz)
        if self._imu_lat_us > 0.0:  # report the reading of imu_latency_ms ago
            fx, fy, fz, gx, gy, gz = self._delayed(self._imu_hist, time_us, self._imu_lat_us,
                                                   (fx, fy, fz, gx, gy, gz))
        if self._gps_lat_us > 0.0:
            self._pos_hist.append((time_us, (plant.x, plant.y, plant.z, plant.vx, plant.vy, plant.vz)))
        out.time_us = time_us
        out.ax, out.ay, out.az = fx, fy, fz
        out.gx, out.gy, out.gz = gx, gy, gz
        fields = FIELDS_ACCEL | FIELDS_GYRO

        if self._mag_clock.due(time_us):
            mn, me, md = MAG_NED_GAUSS
            mx = r11 * mn + r12 * me + r13 * md
            my = r21 * mn + r22 * me + r23 * md
            mz = r31 * mn + r32 * me + r33 * md
            s = self._sm
            if s > 0.0:
                i = self._normals(3)
                b = self._buf
                mx += s * b[i]; my += s * b[i + 1]; mz += s * b[i + 2]  # noqa: E702
            out.mx, out.my, out.mz = mx, my, mz
            fields |= FIELDS_MAG

        if self._baro_clock.due(time_us):
            alt = self.home_alt_m - plant.z
            s = self._sb
            if s > 0.0:
                alt += s * self._buf[self._normals(1)]
            p_hpa = isa_pressure_hpa(alt)
            out.abs_pressure_hpa = p_hpa
            out.pressure_alt_m = isa_altitude_m(p_hpa)
            out.temperature_c = isa_temperature_c(self.home_alt_m - plant.z)
            fields |= FIELDS_BARO

        out.fields_updated = fields
        return out

    @staticmethod
    def _delayed(hist: deque, time_us: int, lat_us: float, now: tuple, push: bool = True) -> tuple:
        """The newest entry of ``hist`` at least ``lat_us`` old (the oldest one before that much
        history exists); ``push`` appends ``now`` first. Older entries are dropped."""
        if push:
            hist.append((time_us, now))
        t_want = time_us - lat_us + 0.5
        while len(hist) > 1 and hist[1][0] <= t_want:
            hist.popleft()
        return hist[0][1] if hist else now

    def gps(self, plant, time_us: int) -> GpsSample | None:
        """A HIL_GPS fix when one is due at time_us (10 Hz by default), else None."""
        if not self._gps_clock.due(time_us):
            return None
        n = self.noise
        x, y, z = plant.x, plant.y, plant.z
        vn, ve, vd = plant.vx, plant.vy, plant.vz
        if self._gps_lat_us > 0.0:  # the position and velocity of gps_latency_ms ago
            x, y, z, vn, ve, vd = self._delayed(self._pos_hist, time_us, self._gps_lat_us,
                                                (x, y, z, vn, ve, vd), push=False)
        if n.gps_pos > 0.0:
            i = self._normals(3)
            b = self._buf
            x += n.gps_pos * b[i]; y += n.gps_pos * b[i + 1]; z += n.gps_pos * b[i + 2]  # noqa: E702
        if n.gps_vel > 0.0:
            i = self._normals(3)
            b = self._buf
            vn += n.gps_vel * b[i]; ve += n.gps_vel * b[i + 1]; vd += n.gps_vel * b[i + 2]  # noqa: E702
        acc = max(n.gps_pos, 0.05)
        lat, lon, alt = self.frame.to_global(x, y, z)
        return GpsSample(time_us=time_us, lat_deg=lat, lon_deg=lon, alt_m=alt, vn=vn, ve=ve, vd=vd,
                         eph_m=acc, epv_m=acc, fix_type=3, satellites=10)
