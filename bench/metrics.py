"""Flight-quality metrics, computed from ground truth (never from the fc's own estimate).

All metrics take a fc-side record and a truth record sampled at the same steps (the in-process
:class:`~sim_bridge.inprocess.Trace`, or a SITL log aligned with the simulator's CSV). "Events" are
the scenario's ``[[event]]`` entries (mass, force, wind, motor); the *steady window* starts 5 s after
take-off and leaves out the 5 s after each event (those transients are what ``dip_m``,
``tilt_recover_s`` and the ``mass_t2pct_*`` metrics measure). Setpoint changes stay in: tracking is
steady work. The same definitions apply to every controller.

- ``alt_rmse_m``: RMSE of true altitude minus the reference z_d over the steady window.
- ``att_rmse_deg``: RMSE of true roll and pitch minus the attitude set-point the controller's
  attitude loop receives, *before any filter* (the logged ``roll_d`` / ``pitch_d``: the ASMC's
  position-loop output ahead of its set-point filter, the PID's thrust-vector attitude), same window.
- ``xy_offset_m``: mean horizontal distance between the true position and the commanded (reference)
  one over the steady window; ``xy_max_m``: the worst such distance in that window.
- ``tilt_max_deg``: the largest true tilt (angle of the body z axis from the vertical) in flight.
- ``tilt_recover_s``: after each event, the time until the true (roll, pitch), through a 0.5 s moving
  mean (the GPS-driven attitude wander of the noisy scenarios is 0.5-1 deg rms sample to sample),
  stays within 2 deg of its trim for the rest of that segment (trim: the mean over the segment's
  last 2 s); the worst event. A value equal to the segment's length means it never did (listed in
  ``not_reached``).
- ``settle_s``: time from the take-off command until the true altitude stays within 2 cm of the
  commanded take-off altitude (the first setpoint, not the smoothed reference) until the next
  setpoint or event (None if never).
- ``takeoff_overshoot_pct``: the highest true altitude of that same take-off segment above the
  take-off altitude, in % of the climb (negative: the peak stayed below the target).
- ``dip_m``: worst altitude error (|true - reference|) in the 5 s after the first event.
- ``mass_t2pct_takeoff_s``: from take-off, the time until the mass estimate enters and stays within
  2 % of the true mass until the first mass change; ``mass_t2pct_change_s``: the same after each
  mass change, the worst change. The ``pid`` baseline has no estimate (None); ``px4_hte``'s is its
  hover thrust in mass units. A value equal to the segment's length means never (``not_reached``).
- ``mass_err_pct``: steady |m_hat - m| / m in %, mean over the last 2 s of each segment, worst segment.
- ``mass_err_force_pct``: the largest |m_hat - m| / m in % while an external force acts (a force
  should not be learnt as mass).
- ``u1_tv``: total variation of U1 per second, sum |dU1| / T over the steady window (the chattering
  measure; a recovery from a mass step is control action, not chattering).
- ``failsafes``: how many failsafes (fc/failsafe.py detectors, watched in-process) would have fired.
"""
from __future__ import annotations

import math

import numpy as np

SETTLE_BAND_M = 0.02
MASS_BAND = 0.02
TILT_BAND_DEG = 2.0
TILT_AVG_S = 0.5  # s: tilt_recover_s reads the tilt through a moving mean of this length
TRIM_S = 2.0  # s at a segment's end that define the trim attitude
TRANSIENT_S = 5.0  # s after an event left out of the steady window

KEYS = ("alt_rmse_m", "att_rmse_deg", "xy_offset_m", "xy_max_m", "tilt_max_deg", "tilt_recover_s",
        "settle_s", "takeoff_overshoot_pct", "dip_m", "mass_t2pct_takeoff_s", "mass_t2pct_change_s",
        "mass_err_pct", "mass_err_force_pct", "u1_tv", "failsafes")


def _nan() -> float:
    return float("nan")


def takeoff_time(fc: dict) -> float:
    idx = np.flatnonzero(fc["flying"] > 0.5)
    return float(fc["t"][idx[0]]) if idx.size else _nan()


def segments(t: np.ndarray, events: list[float], t_start: float) -> list[tuple[float, float]]:
    edges = [t_start] + [e for e in sorted(events) if e > t_start] + [float(t[-1])]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _moving_mean(t: np.ndarray, x: np.ndarray, span_s: float) -> np.ndarray:
    """Causal moving mean over the last ``span_s`` seconds (uniform sampling assumed)."""
    if t.size < 2:
        return x
    n = max(1, int(round(span_s / float(np.median(np.diff(t))))))
    c = np.cumsum(np.concatenate([[0.0], x]))
    out = np.empty_like(x, dtype=float)
    k = np.arange(1, x.size + 1)
    lo = np.maximum(k - n, 0)
    out[:] = (c[k] - c[lo]) / (k - lo)
    return out


def _time_to_band(t: np.ndarray, bad: np.ndarray, a: float, b: float) -> tuple[float, bool]:
    """(time from a until ``bad`` stays False within [a, b), reached). Not reached: (b - a, False)."""
    w = (t >= a) & (t < b)
    if not w.any():
        return _nan(), True
    tw, bw = t[w], bad[w]
    idx = np.flatnonzero(bw)
    if idx.size == 0:
        return 0.0, True
    if idx[-1] < tw.size - 1:
        return float(tw[idx[-1] + 1] - a), True
    return float(b - a), False


def compute(fc: dict, truth: dict, mass_events: list[float], force_events: list[float],
            setpoint_times: list[float], has_mass_estimate: bool = True,
            takeoff_alt_m: float | None = None, force_windows: list[tuple[float, float]] | None = None,
            failsafes: int | None = None) -> dict:
    """The metrics of one flight (see the module docstring). ``force_events``: every non-mass event
    (force, wind, motor); ``force_windows``: (start, end) of the external forces, for
    ``mass_err_force_pct``. The result also holds ``not_reached``: the metrics whose value is a
    lower bound (the band was not reached within the segment)."""
    t = fc["t"]
    t_to = takeoff_time(fc)
    out: dict = {k: None for k in KEYS}
    not_reached: list[str] = []
    out["failsafes"] = failsafes
    if not math.isfinite(t_to):
        out["not_reached"] = not_reached
        return out
    alt = -truth["z"]
    err = alt - (-fc["z_d"])  # both z up; the log's z_d is NED
    events = sorted(list(mass_events) + list(force_events))
    steady = t >= t_to + TRANSIENT_S
    for te in events:
        steady &= ~((t >= te) & (t < te + TRANSIENT_S))
    roll, pitch = truth["roll"], truth["pitch"]
    if steady.any():
        out["alt_rmse_m"] = float(np.sqrt(np.mean(err[steady] ** 2)))
        droll = np.degrees(roll - fc["roll_d"])[steady]
        dpitch = np.degrees(pitch - fc["pitch_d"])[steady]
        out["att_rmse_deg"] = float(np.sqrt(np.mean(np.concatenate([droll, dpitch]) ** 2)))
        dxy = np.hypot(truth["x"] - fc["x_d"], truth["y"] - fc["y_d"])[steady]
        out["xy_offset_m"] = float(np.mean(dxy))
        out["xy_max_m"] = float(np.max(dxy))
        # total variation inside the steady samples only (no jump across a left-out window)
        du = np.abs(np.diff(fc["U1"]))
        both = steady[1:] & steady[:-1]
        T = float(np.sum(np.diff(t)[both]))
        if T > 0:
            out["u1_tv"] = float(np.sum(du[both]) / T)
    flying = t >= t_to
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
    if flying.any():
        out["tilt_max_deg"] = float(np.max(tilt[flying]))
    # tilt recovery after each event, against the segment's own trim
    if events:
        rs, ps = _moving_mean(t, roll, TILT_AVG_S), _moving_mean(t, pitch, TILT_AVG_S)
        worst, reached_all = -1.0, True
        for a, b in segments(t, events, events[0]):
            w = (t >= a) & (t < b)
            tail = w & (t >= b - TRIM_S)
            if not tail.any():
                continue
            r0, p0 = float(np.mean(rs[tail])), float(np.mean(ps[tail]))
            bad = np.degrees(np.hypot(rs - r0, ps - p0)) > TILT_BAND_DEG
            dt_rec, ok = _time_to_band(t, bad, a, b)
            if math.isfinite(dt_rec) and dt_rec > worst:
                worst, reached_all = dt_rec, ok
            elif not ok:
                reached_all = False
        if worst >= 0.0:
            out["tilt_recover_s"] = worst
            if not reached_all:
                not_reached.append("tilt_recover_s")
    # take-off segment: until the next setpoint / event after it
    later = [x for x in list(setpoint_times) + events if x > t_to + 0.5]
    t_end = min(later) if later else float(t[-1])
    win = (t >= t_to) & (t < t_end)
    if win.any() and takeoff_alt_m is not None:
        bad = np.flatnonzero(np.abs(alt[win] - takeoff_alt_m) > SETTLE_BAND_M)
        tw = t[win]
        if bad.size == 0:
            out["settle_s"] = 0.0
        elif bad[-1] < tw.size - 1:
            out["settle_s"] = float(tw[bad[-1] + 1] - t_to)
        alt0 = float(alt[win][0])
        climb = takeoff_alt_m - alt0
        if climb > 1e-6:
            out["takeoff_overshoot_pct"] = float((np.max(alt[win]) - takeoff_alt_m) / climb * 100.0)
    if events:
        w = (t >= events[0]) & (t < events[0] + TRANSIENT_S)
        if w.any():
            out["dip_m"] = float(np.max(np.abs(err[w])))
    if has_mass_estimate:
        m = truth["mass"]
        rel = np.abs(fc["m_hat"] - m) / m
        segs = segments(t, mass_events, t_to)
        errs = []
        changes: list[tuple[float, bool]] = []
        for i, (a, b) in enumerate(segs):
            dt_m, ok = _time_to_band(t, rel > MASS_BAND, a, b)
            if not math.isfinite(dt_m):
                continue
            if i == 0:
                out["mass_t2pct_takeoff_s"] = dt_m
                if not ok:
                    not_reached.append("mass_t2pct_takeoff_s")
            else:
                changes.append((dt_m, ok))
            tail = (t >= a) & (t < b) & (t >= b - 2.0)
            if tail.any():
                errs.append(float(np.mean(rel[tail]) * 100.0))
        if changes:
            worst = max(changes)
            out["mass_t2pct_change_s"] = worst[0]
            if not all(ok for _, ok in changes):
                not_reached.append("mass_t2pct_change_s")
        if errs:
            out["mass_err_pct"] = float(max(errs))
        if force_windows:
            vals = [float(np.max(rel[(t >= a) & (t < b)])) * 100.0 for a, b in force_windows
                    if ((t >= a) & (t < b)).any()]
            if vals:
                out["mass_err_force_pct"] = max(vals)
    res = {k: (None if v is None or (isinstance(v, float) and not math.isfinite(v))
               else (round(v, 5) if isinstance(v, float) else v)) for k, v in out.items()}
    res["not_reached"] = not_reached
    return res


def takeoff_altitude(scenario) -> float | None:
    """The first setpoint's altitude (z up, m): what take-off is commanded to."""
    return -scenario.setpoints[0].z if scenario.setpoints else None


def scenario_events(scenario) -> tuple[list[float], list[float], list[float]]:
    """(mass event times, force/wind/motor event times, setpoint times) of a Scenario."""
    mass_ev, force_ev = [], []
    for e in scenario.events:
        if getattr(e, "mass", None) is not None:
            mass_ev.append(e.t)
        elif any(getattr(e, k, None) is not None for k in ("force_ned", "wind_ned", "motor_efficiency", "efficiency")):
            force_ev.append(e.t)
    return mass_ev, force_ev, [s.t for s in scenario.setpoints]


def force_windows(scenario) -> list[tuple[float, float]]:
    """(start, end) s of every external force of a Scenario (steady ones until the next force
    event or the end of the run)."""
    evs = [e for e in scenario.events if getattr(e, "force_ned", None) is not None]
    out = []
    for i, e in enumerate(evs):
        if e.duration is not None:
            out.append((e.t, e.t + e.duration))
        elif any(abs(f) > 0.0 for f in e.force_ned):
            nxt = [x.t for x in evs[i + 1:] if x.duration is None]
            out.append((e.t, nxt[0] if nxt else math.inf))
    return out


def flight_metrics(scenario, trace, controller: str) -> dict:
    """Every metric of one in-process flight of ``scenario`` (a Trace of sim_bridge.inprocess)."""
    mass_ev, force_ev, sp_t = scenario_events(scenario)
    return compute(trace.fc, trace.truth, mass_ev, force_ev, sp_t,
                   has_mass_estimate=(controller != "pid"), takeoff_alt_m=takeoff_altitude(scenario),
                   force_windows=force_windows(scenario), failsafes=len(trace.failsafes))
