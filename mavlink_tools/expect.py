"""Mission expectations: a small schema of checks and their evaluation on a recorded flight.

A check is an object with a ``type`` and its keys (all times are *simulated* seconds, taken from
the vehicle's time_boot_ms, so a check means the same at any ``sim-bridge --speed``):

| type | keys | passes when |
|---|---|---|
| ``altitude_reached`` | ``min_m``, optional ``max_m`` | the highest altitude above home (GLOBAL_POSITION_INT.relative_alt) is in [min_m, max_m] |
| ``item_reached`` | ``seq`` | MISSION_ITEM_REACHED for that item was received |
| ``mission_finished`` | - | every item was reached |
| ``mass_estimate`` | ``kg``, ``tol_pct``, ``at_item``, optional ``window_s`` (1.0) | the median MASS_EST over the ``window_s`` before item ``at_item`` was reached is within ``tol_pct`` % of ``kg`` |
| ``landed_disarmed`` | - | the vehicle ends on the ground and disarmed |
| ``max_duration`` | ``s`` | arming to disarming took at most ``s`` |
| ``no_errors`` | optional ``severity`` (3) | no STATUSTEXT of that severity or worse (lower number) arrived |

Every check may have a ``name`` (shown in the table).
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

CHECKS = {  # type -> (required keys, optional keys)
    "altitude_reached": ({"min_m"}, {"max_m"}),
    "item_reached": ({"seq"}, set()),
    "mission_finished": (set(), set()),
    "mass_estimate": ({"kg", "tol_pct", "at_item"}, {"window_s"}),
    "landed_disarmed": (set(), set()),
    "max_duration": ({"s"}, set()),
    "no_errors": (set(), {"severity"}),
}


def validate_checks(checks: list[dict]) -> None:
    """Raise ValueError naming the first bad check."""
    for i, c in enumerate(checks):
        t = c.get("type")
        if t not in CHECKS:
            raise ValueError(f"[{i}]: unknown check type {t!r} (known: {', '.join(sorted(CHECKS))})")
        req, opt = CHECKS[t]
        for k in req:
            if k not in c:
                raise ValueError(f"[{i}] {t}: missing {k!r}")
        for k, v in c.items():
            if k in ("type", "name"):
                continue
            if k not in req and k not in opt:
                raise ValueError(f"[{i}] {t}: unknown key {k!r}")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"[{i}] {t}.{k}: expected a number, got {v!r}")


@dataclass
class FlightRecord:
    """What ``mavtool mission run`` saw, on the vehicle's clock (ms of simulated time)."""

    count: int = 0
    rel_alt: list = field(default_factory=list)  # (t_ms, m)
    mass: list = field(default_factory=list)  # (t_ms, kg)
    reached: dict = field(default_factory=dict)  # seq -> t_ms
    statustext: list = field(default_factory=list)  # (t_ms, severity, text)
    t_arm_ms: int | None = None
    t_disarm_ms: int | None = None
    armed: bool = False
    landed_state: int = 0
    last_ms: int = 0


@dataclass
class Result:
    name: str
    passed: bool
    detail: str


def evaluate(checks: list[dict], rec: FlightRecord) -> list[Result]:
    out = []
    for c in checks:
        t = c["type"]
        name = c.get("name", t)
        try:
            ok, detail = _EVAL[t](c, rec)
        except Exception as exc:  # a check that cannot be computed fails, saying why
            ok, detail = False, f"cannot evaluate: {exc}"
        out.append(Result(name, ok, detail))
    return out


def _altitude(c, r):
    if not r.rel_alt:
        return False, "no altitude received"
    top = max(a for _, a in r.rel_alt)
    lo, hi = c["min_m"], c.get("max_m", math.inf)
    rng = f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
    return lo <= top <= hi, f"max {top:.2f} m, want {rng}"


def _item(c, r):
    s = int(c["seq"])
    if s in r.reached:
        return True, f"item {s} reached at t={r.reached[s] / 1000:.1f} s"
    return False, f"item {s} not reached"


def _finished(c, r):
    missing = [s for s in range(r.count) if s not in r.reached]
    if r.count and not missing:
        return True, f"all {r.count} items reached"
    return False, f"not reached: {missing[:10]}" if r.count else "no mission"


def _mass(c, r):
    s = int(c["at_item"])
    if s not in r.reached:
        return False, f"item {s} never reached"
    t1 = r.reached[s]
    w = float(c.get("window_s", 1.0)) * 1000
    vals = [m for t, m in r.mass if t1 - w <= t <= t1 and math.isfinite(m)]
    if not vals:
        return False, f"no MASS_EST in the {w / 1000:g} s before item {s}"
    m = statistics.median(vals)
    err = 100.0 * (m - c["kg"]) / c["kg"]
    return abs(err) <= c["tol_pct"], f"{m:.3f} kg vs {c['kg']:g} kg ({err:+.1f} %, tol {c['tol_pct']:g} %)"


def _landed(c, r):
    ok = (not r.armed) and r.landed_state == 1
    return ok, f"armed={int(r.armed)} landed_state={r.landed_state}"


def _duration(c, r):
    if r.t_arm_ms is None:
        return False, "never armed"
    end = r.t_disarm_ms if r.t_disarm_ms is not None else r.last_ms
    d = (end - r.t_arm_ms) / 1000
    return d <= c["s"], f"{d:.1f} s (max {c['s']:g} s)" + ("" if r.t_disarm_ms is not None else ", still armed")


def _no_errors(c, r):
    sev = int(c.get("severity", 3))
    bad = [txt for _, s, txt in r.statustext if s <= sev]
    return not bad, ("none" if not bad else "; ".join(bad[:3]))


_EVAL = {"altitude_reached": _altitude, "item_reached": _item, "mission_finished": _finished,
         "mass_estimate": _mass, "landed_disarmed": _landed, "max_duration": _duration, "no_errors": _no_errors}


def table(results: list[Result]) -> str:
    w = max([len(r.name) for r in results] + [5])
    lines = [f"{'check':<{w}}  result  detail", f"{'-' * w}  ------  ------"]
    for r in results:
        lines.append(f"{r.name:<{w}}  {'PASS' if r.passed else 'FAIL':<6}  {r.detail}")
    n = sum(r.passed for r in results)
    lines.append(f"{n} of {len(results)} checks passed" + ("" if n == len(results) else f"; {len(results) - n} FAILED"))
    return "\n".join(lines)
