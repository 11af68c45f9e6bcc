"""The fc's state estimator: attitude filter + super-twisting observers + horizontal GPS/IMU filter.

What runs every HIL_SENSOR sample (``Estimator.update``, plain floats, no allocation; about 4 us):

1. **Attitude** -- Mahony complementary filter on the unit quaternion with gyro-bias integration,
   the structure of PX4's ``attitude_estimator_q`` (same parameter names and defaults):
   ``omega = (gyro - b) + corr``, ``q' = q (x) omega / 2``, ``b' = -ATT_W_GYRO_BIAS corr`` (only
   below 10 deg/s of rotation, clamped to ATT_BIAS_MAX). ``corr`` holds
     * tilt: ``ATT_W_ACC (k x a/|a|)`` with ``k = R^T e_down`` -- the accelerometer taken as
       gravity, fused only while ``|a|`` is within 10 % of g. Right on the ground and on average,
       but a quadrotor's specific force lies along its thrust axis, so in a sustained tilt the
       accelerometer alone pulls the estimate back to level. Hence, with ``ATT_ACC_COMP = 1`` and
       a valid GPS, the tilt correction comes instead from the horizontal filter's GPS velocity
       corrections (velocity-aided AHRS, :meth:`Estimator._tilt_from_velocity`): a tilt error
       delta makes the rotated accelerometer predict a horizontal acceleration g delta that GPS
       does not see;
     * yaw: ``-ATT_W_MAG wrap(heading(R m_b) - decl)`` about the world down axis: only the
       *horizontal* direction of the magnetic field is used (inclination and strength do not
       matter), fused on new magnetometer samples, scaled by their interval.
   Magnetic north is taken as true north plus ``ATT_MAG_DECL`` (default 0: the simulator's field
   (0.21, 0, 0.42) G has no declination), so yaw is the heading from true north.
   Initial alignment: the first ``EST_INIT_T`` seconds of samples are averaged; roll/pitch from
   the mean specific force, yaw from the tilt-compensated mean field, gyro bias = mean gyro and
   vertical accel bias = |mean f| - g if the vehicle was still. While it stays still (at most
   5 s) the gyro-bias, accel-bias and baro-zero means keep growing (:meth:`Estimator._still_check`).

2. **Super-twisting observers** (eq. 21-22, :mod:`fc.estimation.sto`):
     * altitude (z up) -- measurement: baro ``pressure_alt`` minus its mean on the ground (the
       baro zero); input f: the *measured* vertical acceleration, i.e. the specific force rotated
       to the world with the estimated attitude plus gravity (z up), minus a learnt accel bias
       (``STO_Z_BIAS_K``). This is "baro fused with accel inside the observer". The paper's model
       input ``f = cos(phi) cos(theta) U1 / m_hat - g`` (eq. 23, ``STO_Z_MODE = 1``) uses the
       *estimated* mass: during the mass-adaptation transient f is wrong by ``g m_tilde / m``
       (3 m/s^2 for a 0.2 kg payload), which forces f+ -- and with it alpha, beta and the noise
       let through -- to be large, and couples the observer to the adaptation it feeds (velocity
       error -> S -> m_hat -> f). The accelerometer measures the real acceleration whatever the
       mass, so f+ only has to cover sensor errors (0.05 m/s^2 once the bias is learnt).
       The baro comes at 50 Hz: injections are computed on each new sample and held over its
       interval (``SuperTwistingObserver.correct/predict``), the accelerometer drives every step.
     * roll, pitch, yaw -- measurement: the attitude filter's angle; input f: the rotational
       dynamics eq. (4)-(6) with the previous step's torques (through the motor lag) and the
       observers' own rates, ``(tau + inertial coupling + gyroscopic term) / I`` (FRD form of
       sim_bridge.dynamics; the rotor-speed sum from the yaw torque,
       ``Omega_bar ~ tau_z / (2 d w_bar)``). Their x2 are the paper's observed Euler rates
       (``Estimator.obs_rates``); p, q, r in the StateEstimate are the bias-corrected gyro rates.

3. **Horizontal** -- one 2-state (position, velocity) Kalman filter per NED axis, predicted every
   step with the rotated accelerometer, corrected at GPS rate with HIL_GPS position (lat/lon ->
   local NED around the origin, :func:`fc.geometry.ned_from_geodetic`, the simulator's
   projection) and velocity. Both axes share the same noise, hence the same covariance (three
   floats), propagated in closed form over the GPS interval. Innovations beyond EKF_GPS_P_GATE / EKF_GPS_V_GATE standard deviations are rejected;
   after 5 s of rejections the filter resets to GPS. The origin is the first fix, moved to the
   mean of the fixes taken while still on the ground. Vertical velocity comes from the altitude STO.

Frames at the boundary: NED / FRD (``z = -altitude``, ``vz = -dz_up``); z up exists only inside
the altitude observer. See docs/ESTIMATION.md.
"""
from __future__ import annotations

import math

from fc.airframe import Vehicle
from fc.estimation.sto import SuperTwistingObserver
from fc.geometry import (
    G,
    euler_from_quat,
    geodetic_from_ned,
    heading_from_mag,
    ned_from_geodetic,
    quat_from_euler,
    tilt_from_accel,
    wrap_pi,
)
from fc.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    GpsSample,
    SensorSample,
    StateEstimate,
    Wrench,
)
from fc.params import ParamDef, ParamStore

_sqrt = math.sqrt
_atan2 = math.atan2
_asin = math.asin
_PI = math.pi
_TWO_PI = 2.0 * math.pi

FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO

# plausibility limits of the inputs (a comparison chain also rejects NaN and inf)
ACC_LIM = 160.0  # m/s^2 (16 g)
GYRO_LIM = 35.0  # rad/s (2000 deg/s)
MAG_LIM = 10.0  # gauss
BARO_LO, BARO_HI = -1000.0, 20000.0  # m, pressure altitude
WRENCH_LIM = 1e4  # N, N m

DT_MAX_S = 0.02  # a longer step is integrated as 0.02 s (PX4 attitude_estimator_q's dt_max)
SPIN_BIAS_MAX = 0.175  # rad/s: gyro-bias learning only below this rotation rate (PX4)
ACC_GATE = 0.1  # raw accel tilt correction only while | |a| - g | < 10 % g
STILL_GYRO_STD = 0.1  # rad/s: gyro spread below which the alignment window counts as "still"
GYRO_TIMEOUT_S = 0.1  # attitude invalid after this long without a good gyro sample
BARO_TIMEOUT_S = 0.5  # altitude invalid after this long without a good baro sample
GPS_TIMEOUT_S = 1.0  # position invalid after this long without an accepted GPS fix
GPS_RESET_S = 5.0  # rejected this long -> reset the horizontal filter to GPS
CONV_TIME_S = 0.3  # converged this long after alignment (still alignment) ...
CONV_TIME_MOVING_S = 10.0  # ... or after this long when the bias could not be initialised
STILL_TAU_S = 0.05  # low-pass of the vertical acceleration for the still test
STILL_ACC = 0.15  # m/s^2: filtered |a_up| above this = moving (5 sigma of 0.2 m/s^2 noise) ...
STILL_RATE2 = 0.03 ** 2  # (rad/s)^2: filtered |rate - bias| above this = moving (6 sigma at 0.02 rad/s) ...
STILL_SIGMAS = 6.0  # ... or above this many standard deviations of the filtered noise measured at alignment
STILL_ACC_MAX = 1.0  # m/s^2: (the noise-scaled threshold's cap)
STILL_CHUNK_S = 0.1  # s: still samples are committed in chunks, one chunk late
BARO_ZERO_MAX_S = 5.0  # the baro zero is refined at most this long after alignment
ZBIAS_MAX = 1.0  # m/s^2, clamp of the learnt vertical accel bias
Z_E_TAU_S = 0.3  # s, low-pass of the altitude innovation for the recovery monitor
MAG_MIN_H2 = 1e-6  # G^2: below this horizontal field the heading is undefined
AID_MIN_FIXES = 10  # GPS fixes after a (re)start of the horizontal filter before tilt aiding
ORIGIN_FIXES = 20  # the local origin is the mean of up to this many still fixes
ORIGIN_VMAX2 = 1.0  # (m/s)^2: filtered GPS speed above which the origin is no longer refined
P0_POS, P0_VEL = 4.0, 1.0  # initial horizontal covariance (m^2, m^2/s^2) on the first fix


def _f(name, default, lo, hi, unit, doc):
    return ParamDef(name, default, lo, hi, unit, doc)


# Levant gains alpha = 1.5 sqrt(f+), beta = 1.1 f+ (PAPER-NOTES), f+ per channel in the doc string.
PARAMS: list[ParamDef] = [
    _f("ATT_W_ACC", 0.2, 0.0, 1.0, "1/s",
       "Attitude filter tilt-correction weight (accelerometer, or GPS velocity when ATT_ACC_COMP): "
       "tilt errors decay with time constant 1/ATT_W_ACC"),
    _f("ATT_W_MAG", 0.1, 0.0, 1.0, "1/s", "Attitude filter heading-correction weight (magnetometer)"),
    _f("ATT_W_GYRO_BIAS", 0.1, 0.0, 1.0, "1/s", "Gyro bias learning weight (integral of the correction)"),
    _f("ATT_BIAS_MAX", 0.05, 0.0, 0.5, "rad/s", "Gyro bias limit (per axis)"),
    _f("ATT_MAG_DECL", 0.0, -180.0, 180.0, "deg",
       "Magnetic declination: true heading = magnetic heading + ATT_MAG_DECL"),
    _f("ATT_ACC_COMP", 1.0, 0.0, 1.0, "",
       "1 (>= 0.5): with a valid GPS, correct tilt from GPS velocity instead of taking the accelerometer "
       "as gravity; 0: accelerometer only"),
    _f("EST_INIT_T", 0.2, 0.02, 2.0, "s", "Initial alignment window: sensor averages for attitude, bias, baro zero"),
    _f("STO_Z_ALPHA", 0.212, 0.0, 20.0, "m^0.5/s",
       "Altitude super-twisting observer alpha (accel input: f+ = 0.02 m/s^2 -> 1.5 sqrt(f+))"),
    _f("STO_Z_BETA", 0.022, 0.0, 50.0, "m/s^2", "Altitude super-twisting observer beta (1.1 f+)"),
    _f("STO_Z_E_FAST", 0.3, 0.05, 10.0, "m",
       "Altitude observer recovery: low-passed innovation beyond this switches to the fast gains"),
    _f("STO_Z_F_FAST", 4.0, 0.1, 100.0, "m/s^2",
       "Altitude observer recovery gains: f+ of the fast mode (alpha 1.5 sqrt(f+), beta 1.1 f+)"),
    _f("STO_Z_BIAS_K", 0.1, 0.0, 2.0, "1/s",
       "Vertical accel bias learning rate (integral of the beta injection; 0 = off; accel input only)"),
    _f("STO_Z_MODE", 0.0, 0.0, 1.0, "",
       "Altitude observer input: 0 measured vertical acceleration (baro+accel), 1 (>= 0.5) the paper's "
       "eq. (23) model cos(phi)cos(theta) U1/m_hat - g with STO_ZM_* gains"),
    _f("STO_ZM_ALPHA", 3.0, 0.0, 20.0, "m^0.5/s",
       "Altitude observer alpha in model mode (f+ = 4 m/s^2 covers a 0.2 kg mass error)"),
    _f("STO_ZM_BETA", 4.4, 0.0, 50.0, "m/s^2", "Altitude observer beta in model mode (1.1 f+)"),
    _f("STO_A_ALPHA", 4.74, 0.0, 50.0, "rad^0.5/s",
       "Roll/pitch super-twisting observer alpha (f+ = 10 rad/s^2: lag/saturation residue, Euler vs body rates)"),
    _f("STO_A_BETA", 11.0, 0.0, 500.0, "rad/s^2", "Roll/pitch super-twisting observer beta (1.1 f+)"),
    _f("STO_Y_ALPHA", 3.35, 0.0, 50.0, "rad^0.5/s", "Yaw super-twisting observer alpha (f+ = 5 rad/s^2)"),
    _f("STO_Y_BETA", 5.5, 0.0, 500.0, "rad/s^2", "Yaw super-twisting observer beta (1.1 f+)"),
    _f("EKF_GPS_P_NOISE", 0.5, 0.01, 10.0, "m",
       "GPS horizontal position noise, standard deviation (lower bound: a larger eph of the fix is used)"),
    _f("EKF_GPS_V_NOISE", 0.3, 0.01, 5.0, "m/s", "GPS velocity noise (standard deviation)"),
    _f("EKF_ACC_NOISE", 0.35, 0.01, 5.0, "m/s^2/rtHz",
       "Horizontal acceleration process noise (accelerometer noise plus tilt error effects)"),
    _f("EKF_GPS_P_GATE", 5.0, 1.0, 100.0, "SD", "GPS position innovation gate"),
    _f("EKF_GPS_V_GATE", 5.0, 1.0, 100.0, "SD", "GPS velocity innovation gate"),
]
_NAMES = frozenset(p.name for p in PARAMS)
_DEFAULTS = {p.name: p.default for p in PARAMS}


class Estimator:
    """Attitude + super-twisting observers + horizontal filter. See the module docstring.

    ``update(sample, dt, wrench_prev, m_hat) -> StateEstimate`` once per HIL_SENSOR sample (fills and
    returns the one reused :attr:`state`), ``update_gps(gps)`` per HIL_GPS, ``reset()``.

    Attributes besides the StateEstimate: ``obs_rates`` ([droll, dpitch, dyaw], the angle STOs'
    Euler-rate estimates, rad/s; also written to StateEstimate.droll/dpitch/dyaw if those fields
    exist), ``origin_lat_deg / origin_lon_deg / origin_alt_m`` (local NED origin, NaN before the
    first fix; ``origin_fixed`` once it stops moving), ``gyro_bias`` (b with rate = gyro - b),
    ``accel_bias_z`` (learnt, m/s^2, z up), ``quaternion``, ``aligned``, ``gps_aided``,
    ``sto_z / sto_roll / sto_pitch / sto_yaw`` (the observers), ``global_position()``.
    Counters: ``rejected`` (sensor groups or wrenches out of range / non-finite, skipped),
    ``dt_skipped`` / ``dt_clamped`` (bad steps), ``gps_rejected`` (fixes outside the gates).
    """

    def __init__(self, vehicle: Vehicle, store: ParamStore | None = None):
        self.vehicle = vehicle
        self.store = store
        self.state = StateEstimate()
        self.state.att_obs_err = [0.0, 0.0, 0.0]  # reused list (a tuple would allocate each step)
        self.obs_rates = [0.0, 0.0, 0.0]
        # rotational model constants
        v = vehicle
        self._inv_ixx, self._inv_iyy, self._inv_izz = 1.0 / v.Ixx, 1.0 / v.Iyy, 1.0 / v.Izz
        self._iyy_izz, self._izz_ixx, self._ixx_iyy = v.Iyy - v.Izz, v.Izz - v.Ixx, v.Ixx - v.Iyy
        self._jr = v.Jr
        self._inv_4b = 1.0 / (4.0 * v.b)
        self._inv_2d = 1.0 / (2.0 * v.d)
        self._motor_tau = v.motor_tau
        self.sto_z = SuperTwistingObserver(0.0, 0.0)
        self.z_fast = False  # altitude observer in recovery (fast gains)
        self.z_recoveries = 0  # times the recovery mode was entered
        self._z_elp = 0.0  # low-passed altitude innovation, m
        self.sto_roll = SuperTwistingObserver(0.0, 0.0, wrap=True)
        self.sto_pitch = SuperTwistingObserver(0.0, 0.0)
        self.sto_yaw = SuperTwistingObserver(0.0, 0.0, wrap=True)
        self._params: dict[str, float] = dict(_DEFAULTS)
        if store is not None:
            for n in _NAMES:
                if n in store:
                    self._params[n] = store.get(n)
            store.subscribe(self._on_param)
        self._apply_params()
        self.reset()

    # -- parameters ---------------------------------------------------------------------------
    def _on_param(self, name: str, value: float) -> None:
        if name in _NAMES:
            self._params[name] = float(value)
            self._apply_params()

    def _apply_params(self) -> None:
        """Cache the parameters as attributes. Gains only: no state changes, so nothing jumps."""
        p = self._params
        self._w_acc = p["ATT_W_ACC"]
        self._w_mag = p["ATT_W_MAG"]
        self._w_bias = p["ATT_W_GYRO_BIAS"]
        self._bias_max = p["ATT_BIAS_MAX"]
        self._decl = math.radians(p["ATT_MAG_DECL"])
        self._acc_comp = p["ATT_ACC_COMP"] >= 0.5
        self._init_t = p["EST_INIT_T"]
        self._z_model = p["STO_Z_MODE"] >= 0.5
        if self._z_model:
            self.sto_z.set_gains(p["STO_ZM_ALPHA"], p["STO_ZM_BETA"])
            self._zb_k = 0.0  # the model error belongs to the mass adaptation, not to an accel bias
        else:
            self.sto_z.set_gains(p["STO_Z_ALPHA"], p["STO_Z_BETA"])
            self._zb_k = p["STO_Z_BIAS_K"]
        self._z_gains = (self.sto_z.alpha, self.sto_z.beta)
        ff = p["STO_Z_F_FAST"]
        self._z_gains_fast = (1.5 * math.sqrt(ff), 1.1 * ff)
        self._z_e_fast = p["STO_Z_E_FAST"]
        if self.z_fast:
            self.sto_z.set_gains(*self._z_gains_fast)
        self.sto_roll.set_gains(p["STO_A_ALPHA"], p["STO_A_BETA"])
        self.sto_pitch.set_gains(p["STO_A_ALPHA"], p["STO_A_BETA"])
        self.sto_yaw.set_gains(p["STO_Y_ALPHA"], p["STO_Y_BETA"])
        self._rp2 = p["EKF_GPS_P_NOISE"] ** 2
        self._rv2 = p["EKF_GPS_V_NOISE"] ** 2
        self._qacc = p["EKF_ACC_NOISE"] ** 2
        self._gate_p2 = p["EKF_GPS_P_GATE"] ** 2
        self._gate_v2 = p["EKF_GPS_V_GATE"] ** 2

    def param(self, name: str) -> float:
        """Current value of one of this module's parameters (as the estimator uses it)."""
        return self._params[name]

    # -- lifecycle ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the unaligned state: re-align, re-zero the baro and re-learn the GPS origin."""
        self._t = 0.0
        self._aligned = False
        self._yaw_init = False
        self._bias_init = False
        self._t_align = 0.0
        # alignment accumulators
        self._n_acc = self._n_gyro = self._n_mag = self._n_baro = 0
        self._sa = [0.0, 0.0, 0.0]
        self._sa2 = [0.0, 0.0, 0.0]
        self._sg = [0.0, 0.0, 0.0]
        self._sg2 = [0.0, 0.0, 0.0]
        self._still_acc = STILL_ACC
        self._still_rate2 = STILL_RATE2
        self._sm = [0.0, 0.0, 0.0]
        self._sb = 0.0
        # attitude
        self._q0, self._q1, self._q2, self._q3 = 1.0, 0.0, 0.0, 0.0
        self._bx = self._by = self._bz = 0.0
        self._ax, self._ay, self._az = 0.0, 0.0, -G  # last good accel / gyro (held over bad samples)
        self._gx = self._gy = self._gz = 0.0
        self._t_gyro = -1.0
        self._t_mag = self._t_baro = -1.0
        self._t_baro_ok = -1e9
        # altitude
        self._baro0 = math.nan
        self._refining = False
        self._a_still = 0.0
        self._wf = [0.0, 0.0, 0.0]
        self._chunk = [0.0] * 14
        self._pending = None
        self._chunk_end = 0.0
        self._zb = 0.0
        self._z_elp = 0.0
        if self.z_fast:
            self.z_fast = False
            self.sto_z.set_gains(*self._z_gains)
        self.sto_z.reset()
        self.sto_roll.reset()
        self.sto_pitch.reset()
        self.sto_yaw.reset()
        # wrench through the motor lag
        self._u1f = self._txf = self._tyf = self._tzf = 0.0
        # horizontal
        self._xn = self._xe = self._vn = self._ve = 0.0
        self._p11, self._p12, self._p22 = P0_POS, 0.0, P0_VEL
        self._gps_origin = False
        self._t_gps = -1e9  # last accepted fix (estimator clock)
        self._t_gps_prop = 0.0  # covariance propagated up to here
        self._t_gps_bad = -1.0  # start of the current run of rejected fixes, -1 = none
        self._n_fix = 0
        self._aided = False
        self._aid_hold = 0.0
        self._aid_cx = self._aid_cy = self._aid_cz = 0.0
        self._n_origin = 0
        self._on = self._oe = self._oa = 0.0
        self.origin_lat_deg = self.origin_lon_deg = self.origin_alt_m = math.nan
        # diagnostics
        self.rejected = 0
        self.dt_skipped = 0
        self.dt_clamped = 0
        self.gps_rejected = 0
        self.obs_rates[0] = self.obs_rates[1] = self.obs_rates[2] = 0.0
        st = self.state
        st.time_us = 0
        st.roll = st.pitch = st.yaw = st.p = st.q = st.r = 0.0
        st.x = st.y = st.z = st.vx = st.vy = st.vz = st.az_up = st.alt_obs_err_m = 0.0
        err = st.att_obs_err
        err[0] = err[1] = err[2] = 0.0
        st.attitude_valid = st.alt_valid = st.pos_valid = st.converged = False

    # -- read-only views ----------------------------------------------------------------------
    @property
    def aligned(self) -> bool:
        return self._aligned

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        return self._bx, self._by, self._bz

    @property
    def accel_bias_z(self) -> float:
        return self._zb

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return self._q0, self._q1, self._q2, self._q3

    @property
    def origin_fixed(self) -> bool:
        """True once the local origin no longer moves (set, and the still-on-the-ground averaging
        of the first fixes is over). Before that origin_* may shift by GPS noise / sqrt(n)."""
        return self._gps_origin and (self._n_origin >= ORIGIN_FIXES or not self._refining)

    @property
    def torque_lagged(self) -> tuple[float, float, float]:
        """The previous steps' torques through the motor lag (N m, FRD): what the rotors produce
        now (the angle observers' input; also the start of the failsafe's attitude dead reckoning)."""
        return self._txf, self._tyf, self._tzf

    @property
    def z_innovation_lp(self) -> float:
        """The low-passed baro innovation of the altitude observer (m) that drives the recovery
        mode; the divergence failsafe watches it too (fc.failsafe)."""
        return self._z_elp

    @property
    def gps_aided(self) -> bool:
        """True while the tilt correction comes from GPS velocity (ATT_ACC_COMP)."""
        return self._aided

    # -- alignment ----------------------------------------------------------------------------
    def _accumulate(self, s: SensorSample, fu: int, acc_ok: bool, gyro_ok: bool, dt: float) -> None:
        if acc_ok:
            a, a2 = self._sa, self._sa2
            ax, ay, az = self._ax, self._ay, self._az
            a[0] += ax; a[1] += ay; a[2] += az  # noqa: E702
            a2[0] += ax * ax; a2[1] += ay * ay; a2[2] += az * az  # noqa: E702
            self._n_acc += 1
        if gyro_ok:
            g, g2 = self._sg, self._sg2
            gx, gy, gz = self._gx, self._gy, self._gz
            g[0] += gx; g[1] += gy; g[2] += gz  # noqa: E702
            g2[0] += gx * gx; g2[1] += gy * gy; g2[2] += gz * gz  # noqa: E702
            self._n_gyro += 1
        if fu & FIELDS_MAG:
            mx, my, mz = s.mx, s.my, s.mz
            if -MAG_LIM < mx < MAG_LIM and -MAG_LIM < my < MAG_LIM and -MAG_LIM < mz < MAG_LIM:
                m = self._sm
                m[0] += mx; m[1] += my; m[2] += mz  # noqa: E702
                self._n_mag += 1
                self._t_mag = self._t
            else:
                self.rejected += 1
        if fu & FIELDS_BARO:
            pa = s.pressure_alt_m
            if BARO_LO < pa < BARO_HI:
                self._sb += pa
                self._n_baro += 1
                self._t_baro = self._t_baro_ok = self._t
            else:
                self.rejected += 1
        if self._t >= self._init_t and self._n_acc >= 3 and self._n_gyro >= 3:
            self._align()

    def _align(self) -> None:
        n = self._n_acc
        ax, ay, az = self._sa[0] / n, self._sa[1] / n, self._sa[2] / n
        if ax * ax + ay * ay + az * az < (0.5 * G) ** 2:  # free fall / garbage: not a gravity vector
            ax, ay, az = 0.0, 0.0, -G
        roll, pitch = tilt_from_accel(ax, ay, az)
        yaw = 0.0
        if self._n_mag:
            k = self._n_mag
            mx, my, mz = self._sm[0] / k, self._sm[1] / k, self._sm[2] / k
            yaw = self._yaw_from_mag(mx, my, mz, roll, pitch)
            self._yaw_init = not math.isnan(yaw)
            if not self._yaw_init:
                yaw = 0.0
        self._q0, self._q1, self._q2, self._q3 = quat_from_euler(roll, pitch, yaw)
        # gyro bias from a still window
        k = self._n_gyro
        mean = [self._sg[i] / k for i in range(3)]
        var = max(self._sg2[i] / k - mean[i] * mean[i] for i in range(3))
        bmax = self._bias_max
        if var < STILL_GYRO_STD ** 2 and all(abs(m) <= bmax for m in mean):
            self._bx, self._by, self._bz = mean
            self._bias_init = True
            # the motion tests of the refinement (_still_check) scale with the noise of this
            # still window: at 0.3 m/s^2 of accel noise the fixed 0.15 m/s^2 is 3.6 sigma of the
            # filtered noise, which ended the refinement at random within a second and left the
            # accel bias of the first 0.2 s (2 sigma: 0.05 m/s^2, more than the observer's beta)
            var_a = max(self._sa2[i] / n - (self._sa[i] / n) ** 2 for i in range(3))
            dt_w = self._t / max(n - 1, 1)  # the window's mean sample interval, s
            kf = dt_w / (STILL_TAU_S + dt_w)
            lp = math.sqrt(kf / (2.0 - kf))  # std of the first-order low-pass of white noise / its input's
            sa = STILL_SIGMAS * math.sqrt(max(var_a, 0.0)) * lp
            self._still_acc = min(STILL_ACC_MAX, max(STILL_ACC, sa))
            sg = STILL_SIGMAS * math.sqrt(max(var, 0.0)) * lp
            self._still_rate2 = max(STILL_RATE2, sg * sg)
            if self._zb_k > 0.0:  # still: the specific-force magnitude is g (+ the z accel bias)
                zb = math.sqrt(ax * ax + ay * ay + az * az) - G
                self._zb = ZBIAS_MAX if zb > ZBIAS_MAX else (-ZBIAS_MAX if zb < -ZBIAS_MAX else zb)
        # baro zero
        if self._n_baro:
            self._baro0 = self._sb / self._n_baro
        self._refining = self._bias_init  # keep refining bias and baro zero while still (_still_check)
        self._a_still = 0.0
        self._wf = [0.0, 0.0, 0.0]
        self._chunk = [0.0] * 14  # sums: gyro xyz, n gyro, baro, n baro, mag xyz, n mag, accel xyz, n accel
        self._pending = None
        self._chunk_end = self._t + STILL_CHUNK_S
        self.sto_z.reset(0.0, 0.0)
        self.sto_roll.reset(roll, 0.0)
        self.sto_pitch.reset(pitch, 0.0)
        self.sto_yaw.reset(yaw, 0.0)
        self._aligned = True
        self._t_align = self._t

    def _yaw_from_mag(self, mx: float, my: float, mz: float, roll: float, pitch: float) -> float:
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        hx = cp * mx + sp * (sr * my + cr * mz)
        hy = cr * my - sr * mz
        if hx * hx + hy * hy < MAG_MIN_H2:
            return math.nan
        return wrap_pi(heading_from_mag(mx, my, mz, roll, pitch) + self._decl)

    # -- the per-step update (hot path) -------------------------------------------------------
    def update(self, s: SensorSample, dt: float, wrench_prev: Wrench, m_hat: float) -> StateEstimate:
        """Fuse one HIL_SENSOR sample taken dt seconds after the previous one."""
        est = self.state
        est.time_us = s.time_us
        if not dt > 0.0:  # also NaN
            self.dt_skipped += 1
            return est
        if dt > DT_MAX_S:
            dt = DT_MAX_S
            self.dt_clamped += 1
        t = self._t + dt
        self._t = t
        fu = s.fields_updated or FIELDS_ALL  # a simulator that leaves it 0 sends everything

        # ---- inputs: accel and gyro (a bad group is skipped, the last good one is held) ----
        acc_ok = False
        if fu & FIELDS_ACCEL:
            ax, ay, az = s.ax, s.ay, s.az
            if -ACC_LIM < ax < ACC_LIM and -ACC_LIM < ay < ACC_LIM and -ACC_LIM < az < ACC_LIM:
                self._ax = ax; self._ay = ay; self._az = az  # noqa: E702
                acc_ok = True
            else:
                self.rejected += 1
                ax, ay, az = self._ax, self._ay, self._az
        else:
            ax, ay, az = self._ax, self._ay, self._az
        gyro_ok = False
        if fu & FIELDS_GYRO:
            gx, gy, gz = s.gx, s.gy, s.gz
            if -GYRO_LIM < gx < GYRO_LIM and -GYRO_LIM < gy < GYRO_LIM and -GYRO_LIM < gz < GYRO_LIM:
                self._gx = gx; self._gy = gy; self._gz = gz  # noqa: E702
                self._t_gyro = t
                gyro_ok = True
            else:
                self.rejected += 1
                gx, gy, gz = self._gx, self._gy, self._gz
        else:
            gx, gy, gz = self._gx, self._gy, self._gz

        if not self._aligned:
            self._accumulate(s, fu, acc_ok, gyro_ok, dt)
            if not self._aligned:
                return est

        # ---- attitude: Mahony / attitude_estimator_q -------------------------------------------
        q0 = self._q0; q1 = self._q1; q2 = self._q2; q3 = self._q3  # noqa: E702
        # k = R^T e_down: the world down axis seen in the body
        kx = 2.0 * (q1 * q3 - q0 * q2)
        ky = 2.0 * (q2 * q3 + q0 * q1)
        kz = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
        if self._aid_hold > 0.5 * dt:  # GPS-velocity tilt correction, held over the GPS interval
            self._aid_hold -= dt
            cx = self._aid_cx; cy = self._aid_cy; cz = self._aid_cz  # noqa: E702
        else:
            cx = cy = cz = 0.0
        if acc_ok and not self._aided:
            n2 = ax * ax + ay * ay + az * az
            if _ACC_LO2 < n2 < _ACC_HI2:
                w = self._w_acc / _sqrt(n2)
                cx = (ky * az - kz * ay) * w
                cy = (kz * ax - kx * az) * w
                cz = (kx * ay - ky * ax) * w
        if fu & FIELDS_MAG:
            mx = s.mx; my = s.my; mz = s.mz  # noqa: E702
            if -MAG_LIM < mx < MAG_LIM and -MAG_LIM < my < MAG_LIM and -MAG_LIM < mz < MAG_LIM:
                dtm = t - self._t_mag
                self._t_mag = t
                dtm = dt if dtm < dt else (0.1 if dtm > 0.1 else dtm)
                mwx = ((q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * mx + 2.0 * (q1 * q2 - q0 * q3) * my
                       + 2.0 * (q1 * q3 + q0 * q2) * mz)
                mwy = (2.0 * (q1 * q2 + q0 * q3) * mx + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * my
                       + 2.0 * (q2 * q3 - q0 * q1) * mz)
                if mwx * mwx + mwy * mwy > MAG_MIN_H2:
                    if self._yaw_init:
                        err = _atan2(mwy, mwx) - self._decl
                        if err > _PI:  # fc.geometry.wrap_pi, inlined: (-pi, pi]
                            err -= _TWO_PI
                        elif err <= -_PI:
                            err += _TWO_PI
                        w = -err * self._w_mag * dtm / dt
                        cx += kx * w
                        cy += ky * w
                        cz += kz * w
                    else:
                        self._snap_yaw(mx, my, mz)
                        q0 = self._q0; q1 = self._q1; q2 = self._q2; q3 = self._q3  # noqa: E702
                if self._refining:  # still on the ground: into the heading mean (_still_check)
                    c = self._chunk
                    c[6] += mx; c[7] += my; c[8] += mz; c[9] += 1.0  # noqa: E702
            else:
                self.rejected += 1
        bx = self._bx; by = self._by; bz = self._bz  # noqa: E702
        wx = gx - bx; wy = gy - by; wz = gz - bz  # noqa: E702
        # the bias is learnt on fresh gyro samples only: over a held one the rates stay bit-identical,
        # which tells the controllers' disturbance observers and integrals that nothing is new
        if gyro_ok and (cx != 0.0 or cy != 0.0 or cz != 0.0) and wx * wx + wy * wy + wz * wz < _SPIN2:
            kb = self._w_bias * dt
            bm = self._bias_max
            bx -= cx * kb; by -= cy * kb; bz -= cz * kb  # noqa: E702
            bx = bm if bx > bm else (-bm if bx < -bm else bx)
            by = bm if by > bm else (-bm if by < -bm else by)
            bz = bm if bz > bm else (-bm if bz < -bm else bz)
            self._bx = bx; self._by = by; self._bz = bz  # noqa: E702
            wx = gx - bx; wy = gy - by; wz = gz - bz  # noqa: E702
        ox = wx + cx; oy = wy + cy; oz = wz + cz  # noqa: E702
        h = 0.5 * dt
        n0 = q0 + (-q1 * ox - q2 * oy - q3 * oz) * h
        n1 = q1 + (q0 * ox + q2 * oz - q3 * oy) * h
        n2 = q2 + (q0 * oy - q1 * oz + q3 * ox) * h
        n3 = q3 + (q0 * oz + q1 * oy - q2 * ox) * h
        inv = 1.0 / _sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
        q0 = n0 * inv; q1 = n1 * inv; q2 = n2 * inv; q3 = n3 * inv  # noqa: E702
        self._q0 = q0; self._q1 = q1; self._q2 = q2; self._q3 = q3  # noqa: E702
        # rotation matrix body -> NED and the Euler angles (fc.geometry.body_to_ned and
        # euler_from_quat, inlined)
        a0 = q0 * q0; a1 = q1 * q1; a2 = q2 * q2; a3 = q3 * q3  # noqa: E702
        r00 = a0 + a1 - a2 - a3
        r01 = 2.0 * (q1 * q2 - q0 * q3)
        r02 = 2.0 * (q1 * q3 + q0 * q2)
        r10 = 2.0 * (q1 * q2 + q0 * q3)
        r11 = a0 - a1 + a2 - a3
        r12 = 2.0 * (q2 * q3 - q0 * q1)
        r20 = 2.0 * (q1 * q3 - q0 * q2)
        r21 = 2.0 * (q2 * q3 + q0 * q1)
        r22 = a0 - a1 - a2 + a3
        roll = _atan2(r21, r22)
        pitch = _asin(1.0 if r20 < -1.0 else (-1.0 if r20 > 1.0 else -r20))
        yaw = _atan2(r10, r00)
        est.roll = roll; est.pitch = pitch; est.yaw = yaw  # noqa: E702
        est.p = wx; est.q = wy; est.r = wz  # noqa: E702

        # ---- world acceleration (NED), from the rotated specific force ------------------------
        an = r00 * ax + r01 * ay + r02 * az
        ae = r10 * ax + r11 * ay + r12 * az
        a_up = -(r20 * ax + r21 * ay + r22 * az) - G - self._zb

        # ---- altitude super-twisting observer (z up) -------------------------------------------
        z = self.sto_z
        if fu & FIELDS_BARO:
            pa = s.pressure_alt_m
            if BARO_LO < pa < BARO_HI:
                if self._baro0 != self._baro0:  # no baro during alignment: zero on the first one
                    self._baro0 = pa - z.x1
                    self._sb, self._n_baro = pa, 1
                elif self._refining:  # still on the ground: into the baro-zero mean (_still_check)
                    c = self._chunk
                    c[4] += pa
                    c[5] += 1.0
                hold = t - self._t_baro
                self._t_baro = self._t_baro_ok = t
                hold = dt if hold < dt else (0.1 if hold > 0.1 else hold)
                e_z = z.correct(pa - self._baro0, hold)
                # recovery monitor: a low-passed innovation (tau Z_E_TAU_S, so baro noise alone
                # stays far below the threshold) beyond STO_Z_E_FAST means the observer has lost
                # the altitude (a clipped touchdown, a baro step, a false bias): with the noise
                # gains (beta ~ 0.02 m/s^2) it would need minutes to come back. Fast gains until
                # the error is small again; bias learning frozen meanwhile.
                el = self._z_elp = self._z_elp + (e_z - self._z_elp) * (hold / (Z_E_TAU_S + hold))
                ael = el if el > 0.0 else -el
                if not self.z_fast and ael > self._z_e_fast:
                    self.z_fast = True
                    self.z_recoveries += 1
                    z.set_gains(*self._z_gains_fast)
                    z.correct(pa - self._baro0, hold)
                elif self.z_fast and ael < 0.2 * self._z_e_fast:
                    self.z_fast = False
                    z.set_gains(*self._z_gains)
            else:
                self.rejected += 1
        # the previous wrench through the motor lag: what the rotors actually produce now
        u1 = wrench_prev.thrust; tx = wrench_prev.tx; ty = wrench_prev.ty; tz = wrench_prev.tz  # noqa: E702
        if -WRENCH_LIM < u1 < WRENCH_LIM and -WRENCH_LIM < tx < WRENCH_LIM and -WRENCH_LIM < ty < WRENCH_LIM \
                and -WRENCH_LIM < tz < WRENCH_LIM:
            k = dt / (self._motor_tau + dt)
            u1 = self._u1f = self._u1f + (u1 - self._u1f) * k
            tx = self._txf = self._txf + (tx - self._txf) * k
            ty = self._tyf = self._tyf + (ty - self._tyf) * k
            tz = self._tzf = self._tzf + (tz - self._tzf) * k
        else:  # a broken controller output must not poison the observers: hold the last good one
            self.rejected += 1
            u1 = self._u1f; tx = self._txf; ty = self._tyf; tz = self._tzf  # noqa: E702
        if self._z_model:
            f = (r22 * u1 / m_hat - G) if 1e-3 < m_hat < 1e3 else a_up
            # eq. (23) is a flight model: at or below the ground (the baro zero) the ground's
            # reaction holds the vehicle, so the model acceleration is never downward there (else,
            # with the motors off, the observer integrates a free fall that beta < g cannot stop)
            if f < 0.0 and z.x1 <= 0.0:
                f = 0.0
                if z.x2 < 0.0:
                    z.x2 = 0.0
        else:
            f = a_up
        if z.hold > 0.5 * dt:  # SuperTwistingObserver.predict, inlined, plus the bias integral
            z.hold -= dt
            z1 = z.x1 + (z.x2 + z.v1) * dt
            z.x2 += (f + z.v2) * dt
            if self._zb_k > 0.0 and not self.z_fast:
                zb = self._zb - self._zb_k * z.v2 * dt
                self._zb = ZBIAS_MAX if zb > ZBIAS_MAX else (-ZBIAS_MAX if zb < -ZBIAS_MAX else zb)
        else:
            z1 = z.x1 + z.x2 * dt
            z.x2 += f * dt
        z.x1 = z1
        est.z = -z1
        est.vz = -z.x2
        est.az_up = a_up
        est.alt_obs_err_m = z.e

        if self._refining:
            self._still_check(a_up, wx, wy, wz, t, dt, gyro_ok, acc_ok)

        # ---- angle super-twisting observers, eq. (4)-(6) from the previous torques -------------
        sr, sp, sy = self.sto_roll, self.sto_pitch, self.sto_yaw
        dphi, dth, dpsi = sr.x2, sp.x2, sy.x2
        jo = self._jr * tz * self._inv_2d / _sqrt(u1 * self._inv_4b) if u1 > 0.0 else 0.0
        er = sr.update(roll, (tx + self._iyy_izz * dth * dpsi + jo * dth) * self._inv_ixx, dt)
        ep = sp.update(pitch, (ty + self._izz_ixx * dphi * dpsi - jo * dphi) * self._inv_iyy, dt)
        ey = sy.update(yaw, (tz + self._ixx_iyy * dphi * dth) * self._inv_izz, dt)
        err = est.att_obs_err
        err[0] = er; err[1] = ep; err[2] = ey  # noqa: E702
        o = self.obs_rates
        o[0] = sr.x2; o[1] = sp.x2; o[2] = sy.x2  # noqa: E702
        est.droll = sr.x2; est.dpitch = sp.x2; est.dyaw = sy.x2  # noqa: E702

        # ---- horizontal prediction (both axes) ------------------------------------------------
        v = self._vn
        est.x = self._xn = self._xn + (v + 0.5 * an * dt) * dt
        est.vx = self._vn = v + an * dt
        v = self._ve
        est.y = self._xe = self._xe + (v + 0.5 * ae * dt) * dt
        est.vy = self._ve = v + ae * dt

        # ---- health ---------------------------------------------------------------------------
        av = t - self._t_gyro < GYRO_TIMEOUT_S
        est.attitude_valid = av
        zv = t - self._t_baro_ok < BARO_TIMEOUT_S
        est.alt_valid = zv
        pv = t - self._t_gps < GPS_TIMEOUT_S
        est.pos_valid = pv
        self._aided = pv and self._acc_comp and self._n_fix >= AID_MIN_FIXES
        if not est.converged:
            ta = t - self._t_align
            est.converged = av and zv and (ta >= CONV_TIME_S if self._bias_init else ta >= CONV_TIME_MOVING_S)
        elif not (av and zv):
            est.converged = False
        return est

    def _still_check(self, a_up: float, wx: float, wy: float, wz: float, t: float, dt: float,
                     gyro_ok: bool, acc_ok: bool = False) -> None:
        """Still on the ground after a still alignment: keep averaging the gyro (bias = mean rate;
        0.2 s of 0.02 rad/s noise leave 2 mrad/s, i.e. 0.6 deg of tilt and 1.2 deg of heading error
        through the correction gains), the baro (zero = mean altitude; 0.2 s of 5 cm noise leave
        1.6 cm) and the specific force (vertical accel bias = |mean f| - g, as at alignment: 0.2 s
        of 0.05 m/s^2 noise leave 5 mm/s^2, which the observer turns into about 1.5 cm of altitude
        error that the bias learning needs some 10 s to remove). Samples go into STILL_CHUNK_S
        chunks; a chunk is committed only once the chunk after it was still too, so the first
        moments of a take-off (the test below needs some tens of ms to see them) never enter the
        means. Stops at the first sign of motion -- low-passed bias-free rotation rate or vertical
        acceleration -- or BARO_ZERO_MAX_S after alignment. The observer is shifted with the baro
        zero, so the altitude estimate moves by the (mm-sized) correction once, without a
        transient; the accel bias moves by a few mm/s^2 at each commit, which the observer absorbs."""
        k = dt / (STILL_TAU_S + dt)
        a = self._a_still = self._a_still + (a_up - self._a_still) * k
        fx = self._wf[0] = self._wf[0] + (wx - self._wf[0]) * k
        fy = self._wf[1] = self._wf[1] + (wy - self._wf[1]) * k
        fz = self._wf[2] = self._wf[2] + (wz - self._wf[2]) * k
        lim = self._still_acc
        if (a > lim or a < -lim or fx * fx + fy * fy + fz * fz > self._still_rate2
                or t - self._t_align > BARO_ZERO_MAX_S):
            self._refining = False  # the pending and current chunks are dropped
            return
        c = self._chunk
        if gyro_ok:
            c[0] += self._gx; c[1] += self._gy; c[2] += self._gz; c[3] += 1.0  # noqa: E702
        if acc_ok:
            c[10] += self._ax; c[11] += self._ay; c[12] += self._az; c[13] += 1.0  # noqa: E702
        if t < self._chunk_end:
            return
        # commit the pending chunk (still, and followed by a still one), then rotate
        pc = self._pending
        if pc is not None:
            g = self._sg
            g[0] += pc[0]; g[1] += pc[1]; g[2] += pc[2]  # noqa: E702
            n = self._n_gyro = self._n_gyro + int(pc[3])
            if n:
                bm = self._bias_max
                self._bx = min(bm, max(-bm, g[0] / n))
                self._by = min(bm, max(-bm, g[1] / n))
                self._bz = min(bm, max(-bm, g[2] / n))
            if pc[5] > 0.0 and self._baro0 == self._baro0:
                self._sb += pc[4]
                self._n_baro += int(pc[5])
                b0 = self._sb / self._n_baro
                self.sto_z.x1 -= b0 - self._baro0
                self._baro0 = b0
            if pc[9] > 0.0 and self._yaw_init:
                m = self._sm
                m[0] += pc[6]; m[1] += pc[7]; m[2] += pc[8]  # noqa: E702
                self._n_mag += int(pc[9])
                self._snap_yaw(m[0], m[1], m[2])  # heading from the mean field (scale irrelevant)
            if pc[13] > 0.0 and self._zb_k > 0.0:  # vertical accel bias = |mean f| - g, as at alignment
                a = self._sa
                a[0] += pc[10]; a[1] += pc[11]; a[2] += pc[12]  # noqa: E702
                n = self._n_acc = self._n_acc + int(pc[13])
                ax, ay, az = a[0] / n, a[1] / n, a[2] / n
                zb = _sqrt(ax * ax + ay * ay + az * az) - G
                self._zb = ZBIAS_MAX if zb > ZBIAS_MAX else (-ZBIAS_MAX if zb < -ZBIAS_MAX else zb)
        self._pending = c
        self._chunk = [0.0] * 14
        self._chunk_end = t + STILL_CHUNK_S

    def _snap_yaw(self, mx: float, my: float, mz: float) -> None:
        """Set the heading from a (mean) field: the first magnetometer sample after an alignment
        without one, and the growing still-on-the-ground mean (0.2 s of 0.02 G noise leave 1.3 deg
        of heading error, decaying only with 1/ATT_W_MAG = 10 s)."""
        roll, pitch, _ = euler_from_quat(self._q0, self._q1, self._q2, self._q3)
        yaw = self._yaw_from_mag(mx, my, mz, roll, pitch)
        if yaw == yaw:
            self._q0, self._q1, self._q2, self._q3 = quat_from_euler(roll, pitch, yaw)
            self.sto_yaw.x1 = yaw
            self._yaw_init = True

    # -- GPS (10 Hz, off the hot path) ----------------------------------------------------------
    def update_gps(self, gps: GpsSample) -> bool:
        """Fuse one HIL_GPS fix (position and velocity). Returns True when it was used."""
        if gps.fix_type < 3:
            return False
        vals = (gps.lat_deg, gps.lon_deg, gps.alt_m, gps.vn, gps.ve)
        if not all(math.isfinite(x) for x in vals) or abs(gps.lat_deg) > 89.0 or abs(gps.lon_deg) > 180.0:
            self.rejected += 1
            return False
        if not self._aligned:
            return False  # no attitude yet to rotate the accelerometer: the origin waits too
        t = self._t
        if not self._gps_origin:
            self._set_origin(gps)
            return True
        n, e, _ = ned_from_geodetic(gps.lat_deg, gps.lon_deg, gps.alt_m,
                                    self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
        # covariance propagation over the interval (continuous white-noise acceleration, exact)
        T = t - self._t_gps_prop
        T = 0.0 if T < 0.0 else (1.0 if T > 1.0 else T)
        self._t_gps_prop = t
        qa = self._qacc
        p11, p12, p22 = self._p11, self._p12, self._p22
        p11 += 2.0 * T * p12 + T * T * p22 + qa * T * T * T / 3.0
        p12 += T * p22 + 0.5 * qa * T * T
        p22 += qa * T
        # gates (both axes); the position noise is the larger of the parameter and the fix's eph
        eph = gps.eph_m
        rp2 = eph * eph if eph * eph > self._rp2 and eph < 100.0 else self._rp2
        dn, de = n - self._xn, e - self._xe
        s_p = p11 + rp2
        dvn, dve = gps.vn - self._vn, gps.ve - self._ve
        s_v = p22 + self._rv2
        if (dn * dn + de * de) > self._gate_p2 * s_p or (dvn * dvn + dve * dve) > self._gate_v2 * s_v:
            self.gps_rejected += 1
            self._p11, self._p12, self._p22 = p11, p12, p22
            if self._t_gps_bad < 0.0:
                self._t_gps_bad = t
            elif t - self._t_gps_bad > GPS_RESET_S:
                self._reset_horizontal(n, e, gps.vn, gps.ve)
                return True
            return False
        self._t_gps_bad = -1.0
        vn0, ve0 = self._vn, self._ve
        # position update (scalar, same gain on both axes)
        k1, k2 = p11 / s_p, p12 / s_p
        xn = self._xn + k1 * dn; xe = self._xe + k1 * de  # noqa: E702
        vn = vn0 + k2 * dn; ve = ve0 + k2 * de  # noqa: E702
        p22 -= k2 * p12
        p12 *= 1.0 - k1
        p11 *= 1.0 - k1
        # velocity update
        s_v = p22 + self._rv2
        k1, k2 = p12 / s_v, p22 / s_v
        dvn, dve = gps.vn - vn, gps.ve - ve
        xn += k1 * dvn; xe += k1 * dve  # noqa: E702
        vn += k2 * dvn; ve += k2 * dve  # noqa: E702
        p11 -= k1 * p12
        p12 *= 1.0 - k2
        p22 *= 1.0 - k2
        self._xn, self._xe, self._vn, self._ve = xn, xe, vn, ve
        self._p11, self._p12, self._p22 = p11, p12, p22
        self._t_gps = t
        self._n_fix += 1
        if self._aided:
            self._tilt_from_velocity(vn - vn0, ve - ve0, T)
        if self._n_origin < ORIGIN_FIXES and self._refining:
            if vn * vn + ve * ve < ORIGIN_VMAX2:
                self._refine_origin(n, e, gps)
            else:  # moving at constant speed (the IMU cannot tell): this is no longer the origin
                self._n_origin = ORIGIN_FIXES
        st = self.state
        st.x, st.y, st.vx, st.vy = xn, xe, vn, ve
        st.pos_valid = True
        return True

    def _tilt_from_velocity(self, dvn: float, dve: float, interval: float) -> None:
        """Velocity-aided tilt correction from the GPS velocity correction (dvn, dve).

        A tilt error theta (world frame, small) rotates the measured specific force (0, 0, -g) by
        theta x f = (-g theta_y, g theta_x, 0): the filter predicts that horizontal acceleration and
        GPS corrects it. The Mahony step over the interval T is ATT_W_ACC T theta with
        theta = (c_e / g, -c_n / g, 0), c = dv / T the correction acceleration, i.e.
        ``dtheta = ATT_W_ACC (dve, -dvn, 0) / g`` -- independent of the GPS rate. It is handed to
        the per-step filter as a body-frame correction rate ``R^T dtheta / T`` held for T (like any
        other Mahony correction, so it also feeds the gyro-bias integral), not applied as a jump.
        """
        T = 0.02 if interval < 0.02 else (0.5 if interval > 0.5 else interval)
        w = self._w_acc / (G * T)
        tx, ty = w * dve, -w * dvn
        q0, q1, q2, q3 = self._q0, self._q1, self._q2, self._q3
        # body = R^T world: column i of R dotted with (tx, ty, 0)
        self._aid_cx = (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3) * tx + 2.0 * (q1 * q2 + q0 * q3) * ty
        self._aid_cy = 2.0 * (q1 * q2 - q0 * q3) * tx + (q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3) * ty
        self._aid_cz = 2.0 * (q1 * q3 + q0 * q2) * tx + 2.0 * (q2 * q3 - q0 * q1) * ty
        self._aid_hold = T

    def _set_origin(self, gps: GpsSample) -> None:
        self.origin_lat_deg = gps.lat_deg
        self.origin_lon_deg = gps.lon_deg
        # local z = 0 is the baro zero: the origin altitude is the fix's minus the current height
        self.origin_alt_m = gps.alt_m - self.sto_z.x1
        self._gps_origin = True
        self._reset_horizontal(0.0, 0.0, gps.vn, gps.ve)
        self._n_origin = 1
        self._on = self._oe = self._oa = 0.0
        self._lat00, self._lon00, self._alt00 = gps.lat_deg, gps.lon_deg, self.origin_alt_m

    def _refine_origin(self, n: float, e: float, gps: GpsSample) -> None:
        """While still on the ground, move the origin to the mean of the first ORIGIN_FIXES fixes.

        One fix puts the origin a GPS noise sample (0.3-1 m) away from where the vehicle stands; the
        mean of 20 still fixes is sqrt(20) times closer. The state is shifted with the origin, so
        the estimate moves by that small amount once, before take-off (only while the still test of
        the baro zero holds, see _still_check).
        """
        # fix relative to the *first* fix (n, e are relative to the current origin)
        n0, e0, _ = ned_from_geodetic(self.origin_lat_deg, self.origin_lon_deg, 0.0,
                                      self._lat00, self._lon00, 0.0)
        k = self._n_origin
        on = (self._on * k + n + n0) / (k + 1)
        oe = (self._oe * k + e + e0) / (k + 1)
        oa = (self._oa * k + (gps.alt_m - self.sto_z.x1 - self._alt00)) / (k + 1)
        self._on, self._oe, self._oa = on, oe, oa
        self._n_origin = k + 1
        lat, lon, _ = geodetic_from_ned(on, oe, 0.0, self._lat00, self._lon00, 0.0)
        self._xn -= on - n0
        self._xe -= oe - e0
        self.origin_lat_deg, self.origin_lon_deg = lat, lon
        self.origin_alt_m = self._alt00 + oa
        st = self.state
        st.x, st.y = self._xn, self._xe

    def _reset_horizontal(self, n: float, e: float, vn: float, ve: float) -> None:
        self._xn, self._xe, self._vn, self._ve = n, e, vn, ve
        self._p11, self._p12, self._p22 = self._rp2, 0.0, self._rv2
        self._t_gps = self._t_gps_prop = self._t
        self._t_gps_bad = -1.0
        self._n_fix = 0
        self._aided = False
        st = self.state
        st.x, st.y, st.vx, st.vy = n, e, vn, ve
        st.pos_valid = True

    # -- conveniences (not on the hot path) -----------------------------------------------------
    def global_position(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of the current estimate (NaN before the first fix)."""
        if not self._gps_origin:
            return math.nan, math.nan, math.nan
        st = self.state
        return geodetic_from_ned(st.x, st.y, st.z, self.origin_lat_deg, self.origin_lon_deg,
                                 self.origin_alt_m)


_ACC_LO2 = ((1.0 - ACC_GATE) * G) ** 2
_ACC_HI2 = ((1.0 + ACC_GATE) * G) ** 2
_SPIN2 = SPIN_BIAS_MAX ** 2
