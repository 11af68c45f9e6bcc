"""Flight-quality metrics, computed from ground truth (never from the fc's own estimate).

All metrics take a fc-side record and a truth record sampled at the same steps (the in-process
:class:`~sim_bridge.inprocess.Trace`, or a SITL log aligned with the simulator's CSV):

- ``alt_rmse_m``: RMSE of true altitude minus the reference z_d over the *steady* window: from 5 s
  after take-off, leaving out the 5 s after each mass / force event (those transients are what
  ``dip_m`` and ``mass_t2pct_s`` measure). Setpoint changes stay in: tracking is steady work.
- ``att_rmse_deg``: RMSE of true roll and pitch minus the controller's roll_d / pitch_d, same window.
- ``settle_s``: time from the take-off command until the true altitude stays within 2 cm of the
  commanded take-off altitude (the first setpoint, not the smoothed reference) until the next setpoint
  or event (None if never).
- ``dip_m``: worst altitude error (|true - reference|) in the 5 s after the first mass or force event.
- ``mass_t2pct_s``: per mass change (and from take-off for the initial guess), the time until m_hat
  enters and stays within 2 % of the true mass for the rest of that segment; the worst is reported.
- ``mass_err_pct``: steady |m_hat - m| / m in %, mean over the last 2 s of each segment, worst segment.
- ``u1_tv``: total variation of U1 per second, sum |dU1| / T over the same steady window (the
  chattering measure; a recovery from a mass step is control action, not chattering).
"""
from __future__ import annotations

import math

import numpy as np

SETTLE_BAND_M = 0.02
MASS_BAND = 0.02
TRANSIENT_S = 5.0  # s after a mass / force event left out of the steady window


def _nan() -> float:
    return float("nan")


def takeoff_time(fc: dict) -> float:
    idx = np.flatnonzero(fc["flying"] > 0.5)
    return float(fc["t"][idx[0]]) if idx.size else _nan()


def segments(t: np.ndarray, events: list[float], t_start: float) -> list[tuple[float, float]]:
    edges = [t_start] + [e for e in sorted(events) if e > t_start] + [float(t[-1])]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def compute(fc: dict, truth: dict, mass_events: list[float], force_events: list[float],
            setpoint_times: list[float], has_mass_estimate: bool = True,
            takeoff_alt_m: float | None = None) -> dict:
    t = fc["t"]
    t_to = takeoff_time(fc)
    out = {k: None for k in ("alt_rmse_m", "att_rmse_deg", "settle_s", "dip_m", "mass_t2pct_s",
                             "mass_err_pct", "u1_tv")}
    if not math.isfinite(t_to):
        return out
    alt = -truth["z"]
    err = alt - (-fc["z_d"])  # both z up; the log's z_d is NED
    steady = t >= t_to + 5.0
    for te in list(mass_events) + list(force_events):
        steady &= ~((t >= te) & (t < te + TRANSIENT_S))
    if steady.any():
        out["alt_rmse_m"] = float(np.sqrt(np.mean(err[steady] ** 2)))
        droll = np.degrees(truth["roll"] - fc["roll_d"])[steady]
        dpitch = np.degrees(truth["pitch"] - fc["pitch_d"])[steady]
        out["att_rmse_deg"] = float(np.sqrt(np.mean(np.concatenate([droll, dpitch]) ** 2)))
        # total variation inside the steady samples only (no jump across a left-out window)
        du = np.abs(np.diff(fc["U1"]))
        both = steady[1:] & steady[:-1]
        T = float(np.sum(np.diff(t)[both]))
        if T > 0:
            out["u1_tv"] = float(np.sum(du[both]) / T)
    # settle: from take-off until the next setpoint / event after it
    later = [x for x in list(setpoint_times) + list(mass_events) + list(force_events) if x > t_to + 0.5]
    t_end = min(later) if later else float(t[-1])
    win = (t >= t_to) & (t < t_end)
    if win.any() and takeoff_alt_m is not None:
        bad = np.flatnonzero(np.abs(alt[win] - takeoff_alt_m) > SETTLE_BAND_M)
        tw = t[win]
        if bad.size == 0:
            out["settle_s"] = 0.0
        elif bad[-1] < tw.size - 1:
            out["settle_s"] = float(tw[bad[-1] + 1] - t_to)
    ev = sorted(list(mass_events) + list(force_events))
    if ev:
        w = (t >= ev[0]) & (t < ev[0] + 5.0)
        if w.any():
            out["dip_m"] = float(np.max(np.abs(err[w])))
    if has_mass_estimate:
        m = truth["mass"]
        mh = fc["m_hat"]
        rel = np.abs(mh - m) / m
        t2 = []
        errs = []
        for a, b in segments(t, mass_events, t_to):
            w = (t >= a) & (t < b)
            if not w.any():
                continue
            tw, rw = t[w], rel[w]
            bad = np.flatnonzero(rw > MASS_BAND)
            if bad.size == 0:
                t2.append(0.0)
            elif bad[-1] < tw.size - 1:
                t2.append(float(tw[bad[-1] + 1] - a))
            else:
                t2.append(_nan())
            tail = w & (t >= b - 2.0)
            errs.append(float(np.mean(rel[tail]) * 100.0))
        if t2:
            out["mass_t2pct_s"] = float(max(t2)) if all(math.isfinite(x) for x in t2) else None
            out["mass_err_pct"] = float(max(errs))
    return {k: (None if v is None or not math.isfinite(v) else round(v, 5)) for k, v in out.items()}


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
