"""One campaign flight: :func:`fly` is the only place that knows how a flight is flown.

A :class:`FlightSpec` holds everything a flight depends on as plain data (the scenario as the
TOML tables of a scenario file with the sampled keys already set, the fc's believed airframe
table, its parameters, the controller's name, the seed): it is small, picklable and exact, and
the same spec gives the same flight on any worker. :func:`build` turns it into the validated
objects (the scenario through :func:`sim_bridge.scenario.parse_scenario`, the airframe through
:func:`fc.airframe.vehicle_from_table`, the parameters through the registry's range checks), so a
sampled value gets exactly the checks a scenario file gets, with errors naming the key.

How the flight is flown (:func:`fly`): the simulator's World and the fc's own stack -- sensors,
estimator, commander and controller, stepped per sample as ``fc/daemon.py`` steps them
(``bench.rig.Rig`` today; the flight-stack issue's ``FlightStack`` later: swap :func:`_stack`)
-- and a ground station scripted like a MAVSDK client through the commander's API (what
fc/links/gcs.py calls): wait until armable, arm, at the first profile setpoint stream
SET_POSITION_TARGET_LOCAL_NED at 20 Hz and switch to OFFBOARD (the commander takes off on its
own), follow the profile's setpoints, at ``duration`` command LAND and wait for the land detector.
A GCS heartbeat goes out at 1 Hz. Every time is simulated time.

The verdict is judged from the simulator's ground truth, never from the fc's estimate (see
:class:`Envelope` and docs/CAMPAIGNS.md). The bench metrics (``bench.metrics.compute``) are taken on
the profile part of the flight, t <= duration (the landing is judged by the verdict only).
"""
from __future__ import annotations

import copy
import math
import os
import re
import time
from dataclasses import dataclass, field

from mavlink_tools.campaign.controllers import controller as controller_def

SETPOINT_PERIOD_US = 50_000  # 20 Hz: MAVSDK's offboard plugin resends the last setpoint at 20 Hz
HEARTBEAT_PERIOD_US = 1_000_000  # a ground station's 1 Hz HEARTBEAT
ARM_POLL_STEPS = 10  # how often (steps) the scripted GCS looks whether the vehicle is armable
ARM_TIMEOUT_S = 20.0  # simulated s to become armable
LAND_TIMEOUT_S = 30.0  # simulated s after LAND for the land detector to see the ground
FRAME_LOCAL_NED = 1
TYPE_MASK_POS = 3576  # position only (velocity, acceleration, yaw, yaw rate ignored)
TYPE_MASK_POS_YAW = 2552  # position + yaw: what MAVSDK's set_position_ned sends

# failure reasons, in the order the verdict names them (the first that applies)
REASONS = ("error", "no_arm", "offboard_refused", "crash:flip", "crash:impact", "failsafe", "envelope:xy",
           "envelope:z", "no_takeoff", "no_landing")


@dataclass(frozen=True)
class Envelope:
    """What a successful flight stays within, judged on the simulator's ground truth.

    Crash: the true tilt (angle of the body z axis from the vertical) ever above ``tilt_deg``, or
    a touchdown (the true vertical speed just before ground contact) faster than ``impact_m_s``.
    Envelope: while the controller is flying the profile (after take-off, t <= duration), the
    true position stays within ``xy_m`` horizontally and ``z_m`` vertically of the fc's reference.
    """

    xy_m: float = 2.0  # m
    z_m: float = 1.0  # m
    tilt_deg: float = 60.0  # deg (bench.robust's "flipped")
    impact_m_s: float = 1.0  # m/s (LAND descends at MPC_LAND_SPEED = 0.4 m/s)


@dataclass(frozen=True, eq=False)
class FlightSpec:
    """Everything one flight depends on, as plain data (picklable, exact)."""

    flight: int  # sample index in the campaign
    controller: str  # a name of mavlink_tools.campaign.controllers.CONTROLLERS
    seed: int  # the scenario's noise seed
    scenario: dict  # scenario-file tables with the sampled keys set (seed and duration included)
    airframe: dict = field(default_factory=dict)  # fc's believed airframe (a [vehicle] table)
    params: dict = field(default_factory=dict)  # fc parameters NAME -> value (fixed and sampled)
    duration_s: float = 20.0  # profile part, simulated s (then LAND)
    land: bool = True
    envelope: Envelope = field(default_factory=Envelope)
    sample: dict = field(default_factory=dict)  # the sampled values, by key as written (result columns)
    source: str = ""  # where the spec came from (error messages)


# -- dotted keys ----------------------------------------------------------------------------------
_SEG = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def parse_path(key: str) -> list[tuple[str, int | None]]:
    """``"event[0].efficiency"`` -> ``[("event", 0), ("efficiency", None)]``; ValueError if malformed."""
    segs = []
    for part in key.split("."):
        m = _SEG.match(part)
        if not m:
            raise ValueError(f"malformed key segment {part!r} (use names and [index], e.g. event[0].t)")
        segs.append((m.group(1), None if m.group(2) is None else int(m.group(2))))
    return segs


def set_path(data: dict, key: str, value) -> None:
    """Set a dotted scenario key in nested TOML data (tables are created; ``name[i]`` must exist)."""
    segs = parse_path(key)
    d = data
    for i, (name, idx) in enumerate(segs):
        last = i == len(segs) - 1
        if idx is None:
            if last:
                d[name] = value
                return
            nxt = d.setdefault(name, {})
            if not isinstance(nxt, dict):
                raise ValueError(f"{'.'.join(s for s, _ in segs[:i + 1])}: is a value, not a table")
            d = nxt
        else:
            arr = d.get(name)
            if isinstance(arr, dict):
                arr = d[name] = [arr]
            if not isinstance(arr, list) or idx >= len(arr):
                n = len(arr) if isinstance(arr, list) else 0
                raise ValueError(f"{name}[{idx}]: the scenario has {n} {name} entr{'y' if n == 1 else 'ies'}"
                                 f" (indices from 0; add them under [scenario])")
            if last:
                arr[idx] = value
                return
            d = arr[idx]
            if not isinstance(d, dict):
                raise ValueError(f"{name}[{idx}]: is not a table")


# -- spec -> validated objects ----------------------------------------------------------------------
def build(spec: FlightSpec):
    """(Scenario, believed Vehicle, parameter dict incl. FC_CTRL) of a spec; ConfigError naming the key."""
    from fc.airframe import ConfigError, Vehicle, vehicle_from_table
    from fc.params import ParamError
    from fc.registry import default_store
    from sim_bridge.scenario import parse_scenario

    sc = parse_scenario(spec.scenario)
    believed = vehicle_from_table(spec.airframe, where="fc.airframe", base=Vehicle(geometry=sc.vehicle.geometry))
    try:
        ctrl = controller_def(spec.controller)
    except KeyError as exc:
        raise ConfigError(f"controller: {exc.args[0]}") from None
    store = default_store()
    params: dict[str, float] = {}
    preset = ctrl.params()
    for name, v in list(preset.items()) + list(spec.params.items()):
        try:
            params[name] = store.check(name, v)
        except ParamError as exc:
            raise ConfigError(f"fc.param.{name}: {exc}") from None
    params["FC_CTRL"] = float(preset["FC_CTRL"])  # (the controller is the spec's, not a sampled FC_CTRL)
    return sc, believed, params


def _stack(sc, believed, params):
    """The fc's flight stack on the simulated world, stepped as the daemon steps it.

    Returns an object with ``step()`` (one sensor sample through estimator, commander and
    controller, then one physics step), ``world``, ``core`` and ``c`` (the Commander). Today
    ``bench.rig.Rig``; the flight-stack issue replaces this function's body only."""
    from bench.rig import Rig

    return Rig(sc, params=params, believed=believed)


# -- the flight -----------------------------------------------------------------------------------
def fly(spec: FlightSpec, keep_trace: bool = False) -> dict:
    """Fly one spec; returns the result row: ``flight``, ``seed``, ``controller``, every bench
    metric, ``success``, and the details (``failure`` reason or "", ``failsafe_names``, ``tilt_worst_deg``,
    ``xy_err_max_m``, ``z_err_max_m``, ``impact_m_s``, ``t_takeoff_s``, ``sim_s``, ``steps``,
    ``wall_s``). With ``keep_trace`` also ``trace``: a :class:`~mavlink_tools.campaign.trace.FlightTrace`."""
    t_wall = time.perf_counter()
    from fc.airframe import ConfigError

    try:
        sc, believed, params = build(spec)
    except ConfigError as exc:  # e.g. a sampled mass the motors cannot lift: a failed flight, said why
        from bench.metrics import KEYS

        return {"flight": spec.flight, "seed": spec.seed, "controller": spec.controller, "success": False,
                "failure": f"invalid: {exc}", **{k: None for k in KEYS}}
    ctrl = controller_def(spec.controller)
    rig = _stack(sc, believed, params)
    world, core, c = rig.world, rig.core, rig.c
    step = rig.step
    pl = world.plant
    full = keep_trace
    fc_rows: list = []
    truth_rows: list = []
    add_fc, add_truth = fc_rows.append, truth_rows.append
    values = _full_values if full else _light_values
    truth_row = world.truth_row

    rate = sc.rate_hz
    n_profile = int(round(spec.duration_s * rate))
    n_arm = int(round(ARM_TIMEOUT_S * rate))
    n_land = int(round(LAND_TIMEOUT_S * rate))
    sps = sorted(sc.setpoints, key=lambda s: s.t)
    t_first_us = int(round(sps[0].t * 1e6)) if sps else 0
    failure = ""
    phase = "arm"  # arm -> wait -> offboard -> landing
    next_sp_us = 0
    next_hb_us = 0
    i_sp = -1
    n = 0
    n_landing_end = 0
    flew = False
    while True:
        now = world.time_us  # the sample about to be processed
        if now >= next_hb_us:
            c.gcs_heartbeat(now)
            next_hb_us = now + HEARTBEAT_PERIOD_US
        if phase == "arm":
            if n % ARM_POLL_STEPS == 0 and c.armable:
                r, why = c.arm(c.now_us)
                if r != 0:
                    failure = f"no_arm: {why}"
                    break
                phase = "wait"
            elif n >= n_arm:
                failure = "no_arm: " + (c.preflight_check()[1] or "never armable")
                break
        if phase == "wait" and now >= t_first_us and sps:
            phase = "offboard"
        if phase == "offboard" and now >= next_sp_us:
            t_s = now * 1e-6
            while i_sp + 1 < len(sps) and sps[i_sp + 1].t <= t_s:
                i_sp += 1
            s = sps[max(i_sp, 0)]
            yaw = s.yaw_rad
            c.offboard_setpoint(now, FRAME_LOCAL_NED, TYPE_MASK_POS if yaw != yaw else TYPE_MASK_POS_YAW,
                                s.x, s.y, s.z, 0.0, 0.0, 0.0, 0.0 if yaw != yaw else yaw, 0.0)
            if next_sp_us == 0:
                r, why = c.set_mode_name("OFFBOARD", now)
                if r != 0:
                    failure = f"offboard_refused: {why}"
                    break
            next_sp_us = now + SETPOINT_PERIOD_US
        if n == n_profile and phase != "landing":
            if not spec.land or not c.armed:
                break
            c.land(now)
            phase = "landing"
            n_landing_end = n + n_land
        if full:
            add_truth(truth_row())
        else:
            add_truth((now, pl.x, pl.y, pl.z, pl.vz, pl.qw, pl.qx, pl.qy, pl.qz, pl.mass))
        step()
        add_fc(values(core, c.custom_mode, c.armed, now))
        n += 1
        if c.in_air:
            flew = True
        elif flew and (phase == "landing" or not c.armed):
            break  # touched down (land detector) after LAND, or disarmed by a failsafe landing
        if phase == "landing" and n >= n_landing_end:
            failure = "no_landing"
            break
        if phase in ("wait", "offboard") and not flew and not c.armed and n > n_arm:
            break  # auto-disarmed on the ground (never took off)

    fc = _fc_arrays(fc_rows, full)
    truth = _truth_arrays(truth_rows, full)
    row = {"flight": spec.flight, "seed": spec.seed, "controller": spec.controller}
    met = _metrics(fc, truth, sc, n_profile, ctrl.has_mass_estimate)
    met["not_reached"] = ";".join(met.get("not_reached") or ())  # the metrics that are lower bounds
    met["failsafes"] = len(c.fs.history)  # the bench metric: how many fired
    row.update(met)
    landed_ok = not spec.land or (phase == "landing" and not failure)
    verdict = judge(fc, truth, spec.envelope, n_profile, failure, [h["name"] for h in c.fs.history], flew,
                    landed_ok)
    row["success"] = verdict.pop("success")
    row.update(verdict)
    row["sim_s"] = round(n / rate, 6)
    row["steps"] = n
    row["wall_s"] = round(time.perf_counter() - t_wall, 4)
    if keep_trace:
        from mavlink_tools.campaign.trace import FlightTrace

        row["trace"] = FlightTrace(fc=fc, truth=truth, name=f"flight {spec.flight}", controller=spec.controller)
    return row


# -- recording ------------------------------------------------------------------------------------
# The fc-side keys the metrics and the verdict read (bench.metrics.compute, judge): recorded every
# step with the flight log's own definitions (fc.flightlog.LOG_RECORD_SPEC), so a value is the same
# as in a full trace. A metric that needs another key: add it here.
METRIC_FIELDS = ("timestamp", "x_d", "y_d", "z_d", "roll_d", "pitch_d", "m_hat", "U1", "flying", "saturated",
                 "mode", "armed")
_TRUTH_LIGHT = ("time_us", "x", "y", "z", "vz", "qw", "qx", "qy", "qz", "mass")


def _compile_values(names: tuple[str, ...]):
    """A function (core, mode, armed, now_us) -> tuple of the named log fields, generated from the
    flight log's field definitions as fc.flightlog generates its own packer."""
    from fc.flightlog import LOG_RECORD_SPEC

    spec = {f.name: f for f in LOG_RECORD_SPEC}
    missing = [n for n in names if n not in spec]
    if missing:
        raise KeyError(f"flight-log fields {missing} not in fc.flightlog.LOG_RECORD_SPEC")
    src = ("def values(core, m, a, t):\n"
           "    s = core.sample; e = core.est; r = core.ref; c = core.ctrl; w = core.wrench\n"
           "    g = core.cmd; u = g.u; o = e.att_obs_err; wm = core.vehicle.w_max\n"
           f"    return ({', '.join(spec[n].src for n in names)},)\n")
    ns: dict = {}
    exec(compile(src, "<campaign recorder>", "exec"), ns)  # noqa: S102 - code from the log's own spec
    return ns["values"]


def _light_values(core, m, a, t):
    global _light_values
    _light_values = _compile_values(METRIC_FIELDS)
    return _light_values(core, m, a, t)


def _full_values(core, m, a, t):
    from fc.flightlog import record_values

    return record_values(core, m, a, t)


def _fc_arrays(rows: list, full: bool) -> dict:
    """Rows -> {key: array} with the flight log's dtypes and float32 round trip (as rows_to_dict)."""
    import numpy as np

    from fc.flightlog import FIELDS, LOG_RECORD_SPEC, rows_to_dict

    if full:
        return rows_to_dict(rows) if rows else {}
    if not rows:
        return {}
    types = {f.name: f.ctype for f in LOG_RECORD_SPEC}
    a = np.array(rows, dtype=np.float64)
    out: dict = {}
    for i, name in enumerate(METRIC_FIELDS):
        col = a[:, i]
        if types[name] == "float":
            out[name] = col.astype(np.float32).astype(np.float64)
        elif name == "timestamp":
            out[name] = np.asarray([r[i] for r in rows], dtype=np.uint64)
        else:
            out[name] = col.astype(np.uint32 if types[name] == "uint32_t" else np.uint8)
    out["t"] = out["timestamp"].astype(np.float64) * 1e-6
    assert set(METRIC_FIELDS) <= set(FIELDS)
    return out


def _truth_arrays(rows: list, full: bool) -> dict:
    import numpy as np

    from sim_bridge.inprocess import TRUTH_KEYS

    if full:
        b = np.asarray(rows, dtype=float).reshape(-1, len(TRUTH_KEYS))
        return {k: b[:, i] for i, k in enumerate(TRUTH_KEYS)}
    b = np.asarray(rows, dtype=float).reshape(-1, len(_TRUTH_LIGHT))
    t_us, x, y, z, vz, qw, qx, qy, qz, mass = (b[:, i] for i in range(len(_TRUTH_LIGHT)))
    sp = np.clip(2.0 * (qw * qy - qx * qz), -1.0, 1.0)  # sim_bridge.dynamics.euler_from_quat, vectorised
    roll = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    return {"t": t_us * 1e-6, "x": x, "y": y, "z": z, "vz": vz,
            "roll": roll, "pitch": np.arcsin(sp), "mass": mass}


def _metrics(fc: dict, truth: dict, sc, n_profile: int, has_mass: bool) -> dict:
    """bench.metrics.compute on the profile part (the first ``n_profile`` steps)."""
    import warnings

    from bench import metrics

    cut = {k: v[:n_profile] for k, v in fc.items()} if fc else {"t": truth["t"][:0], "flying": truth["t"][:0]}
    tcut = {k: v[:n_profile] for k, v in truth.items()}
    mass_ev, force_ev, sp_t = metrics.scenario_events(sc)
    if len(cut["t"]) == 0:
        import numpy as np

        cut = {"t": np.zeros(1), "flying": np.zeros(1)}
    with warnings.catch_warnings():  # a short flight has empty windows (mean of nothing -> None)
        warnings.simplefilter("ignore", RuntimeWarning)
        return metrics.compute(cut, tcut, mass_ev, force_ev, sp_t, has_mass_estimate=has_mass,
                               takeoff_alt_m=metrics.takeoff_altitude(sc))


def judge(fc: dict, truth: dict, env: Envelope, n_profile: int, failure: str, failsafes: list[str],
          flew: bool, landed_ok: bool) -> dict:
    """The success verdict on ground truth (see :class:`Envelope`); also the figures it used."""
    import numpy as np

    out = {"failure": "", "failsafe_names": ";".join(dict.fromkeys(failsafes)), "tilt_worst_deg": None,
           "xy_err_max_m": None, "z_err_max_m": None, "impact_m_s": None, "t_takeoff_s": None}
    reasons: list[str] = []
    if failure:
        reasons.append(failure)
    if len(truth["t"]):
        cr = np.cos(truth["roll"]) * np.cos(truth["pitch"])
        tilt = float(np.degrees(np.arccos(np.clip(cr, -1.0, 1.0))).max())
        out["tilt_worst_deg"] = round(tilt, 4)
        if tilt > env.tilt_deg:
            reasons.append("crash:flip")
        z = truth["z"]
        touch = np.flatnonzero((z[1:] >= 0.0) & (z[:-1] < 0.0)) + 1  # rows that reached the ground
        if touch.size:
            impact = float(truth["vz"][touch - 1].max())
            out["impact_m_s"] = round(impact, 4)
            if impact > env.impact_m_s:
                reasons.append("crash:impact")
    if failsafes:
        reasons.append("failsafe:" + failsafes[0])
    if fc and len(fc["t"]):
        k = min(n_profile, len(fc["t"]), len(truth["t"]))
        fly_ = fc["flying"][:k] > 0.5
        if fly_.any():
            out["t_takeoff_s"] = round(float(fc["t"][:k][fly_][0]), 6)
            dx = truth["x"][:k][fly_] - fc["x_d"][:k][fly_]
            dy = truth["y"][:k][fly_] - fc["y_d"][:k][fly_]
            dz = truth["z"][:k][fly_] - fc["z_d"][:k][fly_]
            xy = float(np.sqrt(dx * dx + dy * dy).max())
            zz = float(np.abs(dz).max())
            out["xy_err_max_m"], out["z_err_max_m"] = round(xy, 5), round(zz, 5)
            if not math.isfinite(xy) or xy > env.xy_m:
                reasons.append("envelope:xy")
            if not math.isfinite(zz) or zz > env.z_m:
                reasons.append("envelope:z")
    if not flew and not failure:
        reasons.append("no_takeoff")
    if flew and not failure and not landed_ok and not failsafes and not reasons:
        reasons.append("no_landing")
    out["failure"] = reasons[0] if reasons else ""
    out["success"] = not reasons
    return out


def fly_batch(specs: list[FlightSpec]) -> dict:
    """A Dask task: fly each spec; an exception becomes a failed row (``failure`` = "error: ...")
    instead of losing the batch. Returns the rows and the worker-side compute time (s)."""
    import traceback

    t0 = time.perf_counter()
    rows = []
    for s in specs:
        try:
            rows.append(fly(s))
        except Exception as exc:  # noqa: BLE001 - one broken flight must not lose the others
            rows.append({"flight": s.flight, "seed": s.seed, "controller": s.controller, "success": False,
                         "failure": f"error: {type(exc).__name__}: {exc}",
                         "error": traceback.format_exc(limit=8)})
    return {"rows": rows, "compute_s": time.perf_counter() - t0, "pid": os.getpid()}


def copy_data(d: dict) -> dict:
    """A deep copy of TOML data (the base scenario is shared between samples)."""
    return copy.deepcopy(d)


def metric_names() -> tuple[str, ...]:
    """The bench metrics' names, numeric, in bench.metrics.KEYS order (the result columns).

    ``not_reached`` (which of them were never reached) is a string detail column, not a metric.
    """
    from bench import metrics

    return tuple(metrics.KEYS)


DETAIL_COLUMNS = ("failure", "failsafe_names", "not_reached", "tilt_worst_deg", "xy_err_max_m", "z_err_max_m", "impact_m_s",
                  "t_takeoff_s", "sim_s", "steps", "wall_s", "error", "worker")
