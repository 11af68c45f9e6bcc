"""Failsafes: detectors and the blind landing, run by the commander once per control step.

Each failsafe is one parameter (PX4-like names, fc/nav_params.py), one STATUSTEXT (severity
CRITICAL) when it triggers, and ends in a safe state within a bounded time:

| failsafe | detects | action -> safe state |
|---|---|---|
| data link lost | no ground-station HEARTBEAT for COM_DL_LOSS_T s of WALL time (after one was seen) | NAV_DLL_ACT: 0 nothing, 1 HOLD then LAND after COM_DLL_LAND_T, 2 RTL, 3 LAND -> landed, disarmed |
| offboard lost | no setpoint for COM_OF_LOSS_T | HOLD (commander, since the GCS work) |
| sensor stream lost | --realtime: no new sample for COM_SNS_LOSS_T | blind landing -> motors off |
| sensor data unusable | accel or gyro missing / non-finite / out of range for COM_SNS_BAD_T | blind landing -> motors off |
| sensor stream frozen | IMU samples bit-identical for COM_SNS_BAD_T, while clearly airborne (0.3 m above home, no ground contact) | blind landing -> motors off |
| state estimate not finite | NaN / inf in the estimate | blind landing -> motors off |
| altitude estimate lost | estimator's alt_valid false (no good baro for 0.5 s) | LAND (accelerometer dead reckoning, thrust-based touchdown) |
| position estimate lost | pos_valid false for COM_POS_FS_DELAY | LAND |
| estimator divergence | altitude observer in recovery mode for COM_EST_ZREC_T (leaky), 3 recoveries in 10 s, or its low-passed innovation > COM_EST_ALT_ERR for 1 s | LAND |
| mass estimate pinned | m_hat at ASMC_M_MIN or ASMC_M_MAX for COM_MHAT_BND_T | LAND |
| low thrust margin | collective saturated for COM_THR_SAT_T (leaky) | no climb until disarmed, LAND |
| battery low / critical / emergency | the simulated battery's warning (fc/battery.py: BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR) rises | COM_LOW_BAT_ACT, PX4's values (:func:`battery_action`): a STATUSTEXT, RTL or LAND |

The **blind landing** flies without the state estimate: the collective is open loop, a fraction of
the last learnt hover thrust ``m_hat g``; the torques hold the attitude level from the gyro and the
attitude filter while the gyro is still usable (the accelerometer or the stream was lost), else
they are zero (all four motors equal). The collective: first to change the vertical speed (from the
last estimate) to MPC_LAND_SPEED at BLIND_ACC, then hover thrust (constant descent) until the
predicted touchdown from the last estimated height above home, then SETTLE_RATIO for SETTLE_S,
then the motors stop (disarm). Its duration is known at its start (``BlindLanding.duration_s``).
A landing started blind stays blind even if samples return: the attitude estimate is stale by then.
"""
from __future__ import annotations

import math

from fc.geometry import G

BLIND_ACC = 0.5  # m/s^2, vertical acceleration used to reach the descent speed
SETTLE_RATIO = 0.85  # collective after the predicted touchdown (below the weight: stays down)
SETTLE_S = 1.0
ALT_ERR_HOLD_S = 1.0  # the innovation must exceed COM_EST_ALT_ERR this long
FRZ_MIN_ALT_M = 0.3  # frozen-sample detection only this high above home (see imu_step)
COAST_AFTER_S = 0.02  # --realtime: a gap this long -> dead-reckoned attitude hold until the samples return
ZREC_COUNT, ZREC_WINDOW_S = 3, 10.0  # this many altitude-observer recoveries within the window: diverged
# COM_LOW_BAT_ACT (PX4's LowBatteryAction, commander/failsafe/failsafe.h)
LOW_BAT_WARN, LOW_BAT_RETURN, LOW_BAT_LAND, LOW_BAT_RETURN_OR_LAND = 0, 1, 2, 3
BAT_LOW, BAT_CRITICAL, BAT_EMERGENCY = 1, 2, 3  # fc.battery.WARNING_* (PX4's battery_status.warning)
_SEV_EMERGENCY, _SEV_CRITICAL, _SEV_WARNING = 0, 2, 4  # MAV_SEVERITY
ACC_LIM = 160.0  # the estimator's plausibility limits (fc.estimation.estimator)
GYRO_LIM = 35.0
FIELDS_ACCEL, FIELDS_GYRO = 0b111, 0b111000


def battery_action(act: int, warning: int) -> str:
    """PX4's ``Failsafe::fromBatteryWarningActParam``: what COM_LOW_BAT_ACT ``act`` does at battery
    ``warning`` -- '' (a warning only), 'RTL' or 'LAND'. LOW only warns; CRITICAL: 1 (Return,
    deprecated in PX4 but honoured) and 3 (Return or Land) return, 2 lands; EMERGENCY: 1 returns, 2 and
    3 land; 0 (and anything else) only warns."""
    if warning == BAT_CRITICAL:
        return {LOW_BAT_RETURN: "RTL", LOW_BAT_RETURN_OR_LAND: "RTL", LOW_BAT_LAND: "LAND"}.get(act, "")
    if warning >= BAT_EMERGENCY:
        return {LOW_BAT_RETURN: "RTL", LOW_BAT_RETURN_OR_LAND: "LAND", LOW_BAT_LAND: "LAND"}.get(act, "")
    return ""


# PX4's texts for each level (commander failsafe events), and MAV_SEVERITY as PX4 logs them
_BAT_TEXT = {BAT_LOW: ("Low battery level", _SEV_WARNING, "return advised"),
             BAT_CRITICAL: ("Critical battery level", _SEV_CRITICAL, "land now"),
             BAT_EMERGENCY: ("Emergency battery level", _SEV_EMERGENCY, "land immediately")}


class BlindLanding:
    """Open-loop descent plan. ``ratio(t)`` -> collective as a fraction of the hover thrust."""

    def __init__(self, height_m: float, vz0: float, v_land: float, acc: float = BLIND_ACC):
        h = max(0.0, height_m if math.isfinite(height_m) else 0.0)
        v0 = vz0 if math.isfinite(vz0) else 0.0
        v0 = max(-2.0, min(3.0, v0))  # NED: positive = descending
        v = max(0.1, v_land)
        self.h0, self.v0, self.v, self.acc = h, v0, v, acc
        self.t1 = abs(v - v0) / acc  # speed change
        self.r1 = 1.0 - acc / G if v > v0 else 1.0 + acc / G
        d1 = 0.5 * (v0 + v) * self.t1  # height lost during the speed change
        self.t_td = self.t1 + max(0.0, h - d1) / v  # predicted touchdown
        self.duration_s = self.t_td + SETTLE_S
        self.t = 0.0

    def ratio(self) -> float:
        t = self.t
        if t < self.t1:
            return self.r1
        if t < self.t_td:
            return 1.0
        return SETTLE_RATIO

    @property
    def done(self) -> bool:
        return self.t >= self.duration_s


class AttitudeDR:
    """Attitude dead reckoning for flying without a gyro: the rigid body of eq. (4)-(6) near hover
    (body rates = Euler rates, no coupling), driven by the torques the mixer achieved, through the
    motor lag. Started from the last estimate taken on good samples; ``command()`` is a PD that
    levels it (the blind landing's torques), ``step()`` propagates it by one control step."""

    KP, KD = 16.0, 8.0  # 1/s^2, 1/s: 4 rad/s, critically damped

    def __init__(self, vehicle, roll: float, pitch: float, p: float, q: float, r: float,
                 torque: tuple = (0.0, 0.0, 0.0)):
        self.ixx, self.iyy, self.izz = vehicle.Ixx, vehicle.Iyy, vehicle.Izz
        self.tau = max(1e-3, vehicle.motor_tau)
        ok = all(math.isfinite(v) for v in (roll, pitch, p, q, r))
        self.roll, self.pitch = (roll, pitch) if ok else (0.0, 0.0)
        self.p, self.q, self.r = (p, q, r) if ok else (0.0, 0.0, 0.0)
        self.tx, self.ty, self.tz = (float(t) if math.isfinite(t) else 0.0 for t in torque)

    def command(self) -> tuple[float, float, float]:
        kp, kd = self.KP, self.KD
        return (-self.ixx * (kp * self.roll + kd * self.p), -self.iyy * (kp * self.pitch + kd * self.q),
                -self.izz * kd * self.r)

    def step(self, tx: float, ty: float, tz: float, dt: float) -> None:
        """Propagate dt with the commanded torques (N m) through the motor lag."""
        if not dt > 0.0:
            return
        k = dt / (self.tau + dt)
        self.tx += (tx - self.tx) * k
        self.ty += (ty - self.ty) * k
        self.tz += (tz - self.tz) * k
        self.p += self.tx / self.ixx * dt
        self.q += self.ty / self.iyy * dt
        self.r += self.tz / self.izz * dt
        self.roll += self.p * dt
        self.pitch += self.q * dt


def imu_usable(s) -> bool:
    """Accel and gyro present in the sample, finite and within the estimator's limits."""
    f = s.fields_updated or (FIELDS_ACCEL | FIELDS_GYRO)
    if f & FIELDS_ACCEL != FIELDS_ACCEL or f & FIELDS_GYRO != FIELDS_GYRO:
        return False
    return (-ACC_LIM < s.ax < ACC_LIM and -ACC_LIM < s.ay < ACC_LIM and -ACC_LIM < s.az < ACC_LIM
            and -GYRO_LIM < s.gx < GYRO_LIM and -GYRO_LIM < s.gy < GYRO_LIM and -GYRO_LIM < s.gz < GYRO_LIM)


def gyro_usable(s) -> bool:
    f = s.fields_updated or FIELDS_GYRO
    return f & FIELDS_GYRO == FIELDS_GYRO and (-GYRO_LIM < s.gx < GYRO_LIM and -GYRO_LIM < s.gy < GYRO_LIM
                                               and -GYRO_LIM < s.gz < GYRO_LIM)


def thrust_saturated(st) -> bool:
    """The collective is at its limit (``st``: a ControllerStatus): the mixer achieves >= 97 % of
    the maximum thrust, or it cut the collective below the controller's demand."""
    tmax = st.thrust_max_n
    a = st.thrust_n
    if a >= 0.97 * tmax:
        return True
    return st.thrust_cut and st.demand_n > a + 0.02 * tmax


_PARAMS = ("COM_SNS_BAD_T", "COM_ARM_WO_GPS", "COM_POS_FS_DELAY", "COM_EST_ZREC_T", "COM_EST_ALT_ERR",
           "COM_MHAT_BND_T", "COM_THR_SAT_T", "ASMC_M_MIN", "ASMC_M_MAX")


class Failsafes:
    """Timers of the detectors (simulated seconds, except the data link: wall clock). Parameters are
    cached (store listener): the detectors run every control step."""

    def __init__(self, store):
        self.store = store
        self.history: list[dict] = []  # {"name", "t_us", "wall", "action", "safe_t_us", "safe_wall"}
        self._cache()
        store.subscribe(self._on_param)
        self.reset()

    def _on_param(self, name: str, value: float) -> None:
        if name in _PARAMS:
            self._cache()

    def _cache(self) -> None:
        st = self.store
        g = lambda n, d: st.get(n) if n in st else d  # noqa: E731
        self.bad_t = g("COM_SNS_BAD_T", 0.1)
        self.need_gps = g("COM_ARM_WO_GPS", 0.0) < 0.5
        self.pos_delay = g("COM_POS_FS_DELAY", 1.0)
        self.zrec_t = g("COM_EST_ZREC_T", 3.0)
        self.alt_err = g("COM_EST_ALT_ERR", 1.0)
        self.mhat_t = g("COM_MHAT_BND_T", 3.0)
        self.sat_t = g("COM_THR_SAT_T", 1.0)
        self.check_mass = "ASMC_M_MIN" in st
        lo, hi = sorted((g("ASMC_M_MIN", 0.0), g("ASMC_M_MAX", math.inf)))
        self.m_lo, self.m_hi = lo * (1.0 + 1e-6), hi * (1.0 - 1e-6)

    def reset(self) -> None:
        """A new flight (arming): detector timers to zero, latches off."""
        self.imu_bad_s = 0.0
        self.frozen_s = 0.0
        self.pos_bad_s = 0.0
        self.zrec_s = 0.0
        self.alt_err_s = 0.0
        self.mhat_s = 0.0
        self.sat_s = 0.0
        self.no_climb = False
        self.blind: BlindLanding | None = None
        self.coasting = False  # --realtime: a short sample gap, flying on dead reckoning
        self.dr: AttitudeDR | None = None  # attitude dead reckoning over a bad run of samples
        self.good = (0.0, 0.0, 0.0, 0.0, 0.0)  # roll, pitch, p, q, r when the bad run began
        self.active = ""  # name of the failsafe in charge ('' none)
        self.dll_land_at_us: int | None = None
        self._lx = self._ly = self._lz = self._gx = self._gy = self._gz = math.nan  # last IMU sample
        self._rec_n: int | None = None  # estimator.z_recoveries seen (entries of the recovery mode)
        self._rec_times: list[float] = []
        self._t = 0.0
        self.bat_warning = 0  # the battery warning level already acted on (PX4: above the one at arming)

    def p(self, name: str) -> float:
        return self.store.get(name)

    def note(self, name: str, now_us: int, wall: float, action: str) -> dict:
        rec = {"name": name, "t_us": now_us, "wall": wall, "action": action, "safe_t_us": None,
               "safe_wall": None}
        self.history.append(rec)
        return rec

    def safe(self, now_us: int, wall: float) -> None:
        """The safe state was reached: stamp every open record."""
        for r in self.history:
            if r["safe_t_us"] is None:
                r["safe_t_us"] = now_us
                r["safe_wall"] = wall

    def battery_step(self, warning: int, act: int, remaining: float, now_us: int, wall: float
                     ) -> tuple[int, str, str]:
        """The battery's warning rose to ``warning`` (PX4 acts once per level, on the way up):
        (MAV_SEVERITY, STATUSTEXT, action '' / 'RTL' / 'LAND') for COM_LOW_BAT_ACT ``act``;
        ``remaining`` is the charge (0..1) for the text. An action opens a failsafe record."""
        level = max(BAT_LOW, min(BAT_EMERGENCY, int(warning)))
        self.bat_warning = level
        what, sev, advice = _BAT_TEXT[level]
        action = battery_action(act, level)
        pct = f" ({remaining * 100.0:.0f} %)" if remaining == remaining else ""
        if not action:
            return sev, f"{what}{pct}, {advice}", ""
        name = ("battery_low", "battery_critical", "battery_emergency")[level - 1]
        self.note(name, now_us, wall, action)
        self.active = self.active or name
        return sev, f"{what}{pct}: {action}", action

    # -- per-step detectors (in the air; the hot path) -------------------------------------------
    def imu_step(self, s, dt: float, clearly_airborne: bool = True) -> str:
        """'' or the name of a sensor failsafe due now (unusable, frozen).

        Frozen data is judged only while ``clearly_airborne`` (estimated FRZ_MIN_ALT_M above home,
        no ground contact being confirmed): a noise-free simulated vehicle resting on the ground
        gives bit-identical samples too, and is not frozen."""
        f = s.fields_updated or 0b111111
        ax = s.ax; ay = s.ay; az = s.az; gx = s.gx; gy = s.gy; gz = s.gz  # noqa: E702
        if (f & 0b111111 == 0b111111 and -ACC_LIM < ax < ACC_LIM and -ACC_LIM < ay < ACC_LIM
                and -ACC_LIM < az < ACC_LIM and -GYRO_LIM < gx < GYRO_LIM and -GYRO_LIM < gy < GYRO_LIM
                and -GYRO_LIM < gz < GYRO_LIM):
            self.imu_bad_s = 0.0
            if (clearly_airborne and ax == self._lx and ay == self._ly and az == self._lz and gx == self._gx
                    and gy == self._gy and gz == self._gz):
                self.frozen_s += dt
                if self.frozen_s >= self.bad_t:
                    return "sensor_frozen"
            else:
                self.frozen_s = 0.0
            self._lx = ax; self._ly = ay; self._lz = az; self._gx = gx; self._gy = gy; self._gz = gz  # noqa: E702
            return ""
        self.imu_bad_s += dt
        return "sensor_bad" if self.imu_bad_s >= self.bad_t else ""

    def estimator_step(self, est, es, st, adapting: bool, dt: float) -> str:
        """'' or the name of an estimator / controller failsafe due now (its timer restarts, so it
        fires again after its full time if the condition persists after a pilot override).
        ``est`` StateEstimate, ``es`` EstimatorStatus, ``st`` ControllerStatus, ``adapting``: the
        mass adaptation is allowed (airborne)."""
        if not est.alt_valid:
            return "altitude_lost"
        if self.need_gps and not est.pos_valid:
            self.pos_bad_s += dt
            if self.pos_bad_s >= self.pos_delay:
                self.pos_bad_s = 0.0
                return "position_lost"
        elif self.pos_bad_s:
            self.pos_bad_s = 0.0
        e = es  # the altitude observer
        # recovery mode: leaky time (a limit cycle of short recoveries adds up) and entry count
        if e.z_fast:
            self.zrec_s += dt
        elif self.zrec_s > 0.0:
            self.zrec_s = max(0.0, self.zrec_s - 0.25 * dt)
        self._t += dt
        n = e.z_recoveries
        if n != self._rec_n:
            if self._rec_n is not None:
                self._rec_times.append(self._t)
            self._rec_n = n
        rt = self._rec_times
        if rt:
            while rt and self._t - rt[0] > ZREC_WINDOW_S:
                rt.pop(0)
        inn = e.z_innovation_lp
        if inn > self.alt_err or inn < -self.alt_err:
            self.alt_err_s += dt
        elif self.alt_err_s:
            self.alt_err_s = 0.0
        if self.zrec_s >= self.zrec_t or self.alt_err_s >= ALT_ERR_HOLD_S or len(rt) >= ZREC_COUNT:
            self.zrec_s = self.alt_err_s = 0.0
            rt.clear()
            return "estimator_diverged"
        if self.check_mass and adapting and st.has_mass_estimate:
            m = st.mass_hat
            if m <= self.m_lo or m >= self.m_hi:
                self.mhat_s += dt
                if self.mhat_s >= self.mhat_t:
                    self.mhat_s = 0.0
                    return "mass_pinned"
            elif self.mhat_s:
                self.mhat_s = 0.0
        if thrust_saturated(st):
            self.sat_s += dt
            if self.sat_s >= self.sat_t:
                self.sat_s = 0.0
                return "thrust_margin"
        elif self.sat_s > 0.0:
            self.sat_s = max(0.0, self.sat_s - 0.5 * dt)
        return ""
