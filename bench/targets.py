"""The control-quality targets (issue 13), checked against one bench run.

``report(results)`` -> one line per target: the measured value, the bound (with the numbers it
comes from when it is relative to a baseline), and met / not met by how much. ``make bench`` prints
it and writes it into docs/BENCHMARKS.md, so the verdicts there always belong to the table above them.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

Row = dict  # {controller: {metric: value}}


@dataclass(frozen=True)
class Target:
    scenario: str
    metric: str
    what: str  # text
    bound: Callable[[Row], tuple[float | None, str]]  # (bound, how it is made)
    ctrl: str = "asmc"
    strict: bool = False  # "<" instead of "<="


def _const(x: float) -> Callable[[Row], tuple[float, str]]:
    return lambda row: (x, f"{x:g}")


def _rel(metric: str, other: str, factor: float = 1.0, cap: float | None = None):
    def f(row: Row):
        v = row.get(other, {}).get(metric)
        if v is None:
            return (cap, f"{cap:g} ({other}: -)") if cap is not None else (None, f"{other}: -")
        b = factor * v
        txt = f"{factor:g} x {other} {v:.4g} = {b:.4g}" if factor != 1.0 else f"{other} {v:.4g}"
        if cap is not None and cap < b:
            return cap, f"{cap:g} (< {txt})"
        return b, (f"min({cap:g}, {txt})" if cap is not None else txt)
    return f


def _min_of(metric: str, others: tuple[str, ...]):
    def f(row: Row):
        vals = [(row.get(o, {}).get(metric), o) for o in others]
        vals = [(v, o) for v, o in vals if v is not None]
        if not vals:
            return None, "-"
        v, o = min(vals)
        return v, " and ".join(f"{oo} {vv:.4g}" for vv, oo in vals)
    return f


TARGETS: list[Target] = [
    Target("mass_change", "dip_m", "ASMC dip at most 0.12 m and 0.5 x px4_hte's", _rel("dip_m", "px4_hte", 0.5, 0.12)),
    Target("mass_change", "mass_t2pct_change_s", "ASMC m_hat within 2 % at most 1.5 s after each change", _const(1.5)),
    Target("mass_change", "mass_t2pct_change_s", "px4_hte hover thrust within 2 % at most 3 s after each change",
           _const(3.0), ctrl="px4_hte"),
    Target("wind_steady", "xy_offset_m", "ASMC mean horizontal offset at most 0.05 m", _const(0.05)),
    Target("wind_steady", "xy_max_m", "ASMC worst horizontal offset at most 0.5 m", _const(0.5)),
    Target("wind_steady", "tilt_recover_s", "ASMC tilt back within 2 deg of trim in at most 3 s", _const(3.0)),
    Target("motor_weak", "xy_offset_m", "ASMC mean horizontal offset at most 0.05 m", _const(0.05)),
    Target("motor_weak", "xy_max_m", "ASMC worst horizontal offset at most 0.5 m", _const(0.5)),
    Target("motor_weak", "tilt_recover_s", "ASMC tilt back within 2 deg of trim in at most 3 s", _const(3.0)),
    Target("disturbance", "mass_err_force_pct", "ASMC m_hat error under 5 % throughout the force", _const(5.0),
           strict=True),
    Target("disturbance", "dip_m", "ASMC dip no worse than px4_hte's", _rel("dip_m", "px4_hte")),
    Target("noise_low", "alt_rmse_m", "ASMC altitude RMSE at most 1 cm", _const(0.01)),
    Target("noise_low", "u1_tv", "ASMC u1_tv below both baselines'", _min_of("u1_tv", ("pid", "px4_hte")), strict=True),
]
for _sc in ("model_mismatch", "cg_offset", "sensor_delay", "gusts"):
    TARGETS += [
        Target(_sc, "alt_rmse_m", "ASMC altitude RMSE no worse than px4_hte's", _rel("alt_rmse_m", "px4_hte")),
        Target(_sc, "xy_offset_m", "ASMC horizontal offset no worse than px4_hte's", _rel("xy_offset_m", "px4_hte")),
        Target(_sc, "failsafes", "ASMC: never a failsafe", _const(0)),
    ]
for _sc in ("takeoff_1m", "takeoff_2m5", "takeoff_10m"):
    TARGETS.append(Target(_sc, "takeoff_overshoot_pct", "ASMC take-off overshoot at most 3 % of the climb",
                          _const(3.0)))


def evaluate(results: dict) -> list[dict]:
    """One record per target present in ``results``: scenario, text, value, bound, met, by."""
    out = []
    for tg in TARGETS:
        row = results.get("scenarios", {}).get(tg.scenario)
        if row is None or tg.ctrl not in row:
            continue
        m = row[tg.ctrl]
        v = m.get(tg.metric)
        lower_bound = tg.metric in m.get("not_reached", ())
        b, how = tg.bound(row)
        rec = {"scenario": tg.scenario, "what": tg.what, "metric": tg.metric, "ctrl": tg.ctrl, "value": v,
               "bound": b, "how": how, "lower_bound": lower_bound}
        if v is None or b is None:
            rec["met"] = None
            rec["by"] = None
        else:
            met = (v < b) if tg.strict else (v <= b)
            rec["met"] = bool(met and not (lower_bound and v >= b))
            rec["by"] = v - b
        out.append(rec)
    return out


def _num(v) -> str:
    return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def report(results: dict, markdown: bool = False) -> list[str]:
    """Lines: ``scenario: what: value (metric) vs bound [how]: met / NOT met by x``."""
    lines = []
    recs = evaluate(results)
    n_met = sum(1 for r in recs if r["met"])
    head = f"Targets: {n_met} of {len(recs)} met in this run."
    lines.append(head if not markdown else f"**{head}**")
    if markdown:
        lines.append("")
    for r in recs:
        val = ("> " if r["lower_bound"] else "") + _num(r["value"])
        if r["met"] is None:
            verdict = "not measured"
        elif r["met"]:
            verdict = "met"
        else:
            verdict = f"NOT met, by {_num(abs(r['by']))}"
        txt = (f"{r['scenario']}: {r['what']}: {r['ctrl']} {r['metric']} = {val}, bound {r['how']}: {verdict}")
        lines.append(("- " + txt) if markdown else ("  " + txt))
    return lines
