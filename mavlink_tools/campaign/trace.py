"""An in-process flight's trace as a table: a pandas DataFrame (pandas is an optional extra,
``pip install 'asmc-fc[pandas]'``) or a CSV file (no pandas needed).

Works on any trace with ``.fc`` (the flight log's keys, :data:`fc.flightlog.KEYS`) and ``.truth``
(the simulator's CSV columns, :data:`sim_bridge.inprocess.TRUTH_KEYS`) sampled at the same steps:
a campaign flight (:func:`mavlink_tools.campaign.flight.fly` with ``keep_trace=True``) or
``sim_bridge.inprocess.run``. Columns: ``t`` (s), the fc's keys as they are (its estimate, reference,
commands; NED, rad), then the truth's as ``true_<key>``.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class FlightTrace:
    fc: dict = field(default_factory=dict)  # key -> numpy array (fc.flightlog.KEYS)
    truth: dict = field(default_factory=dict)  # key -> numpy array (TRUTH_KEYS)
    name: str = ""
    controller: str = ""

    def columns(self) -> dict:
        return columns(self)

    def to_dataframe(self):
        return to_dataframe(self)

    def to_csv(self, path) -> Path:
        return to_csv(self, path)


def columns(trace) -> dict:
    """Ordered ``{column: array}`` of a trace (fc keys, then ``true_*``), all of equal length."""
    fc, truth = trace.fc or {}, trace.truth or {}
    n = min([len(v) for v in fc.values()] + [len(v) for v in truth.values()]) if (fc or truth) else 0
    out: dict = {}
    t = fc.get("t") if "t" in fc else truth.get("t")
    if t is not None:
        out["t"] = t[:n]
    for k, v in fc.items():
        if k != "t":
            out[k] = v[:n]
    for k, v in truth.items():
        if k != "t":
            out[f"true_{k}"] = v[:n]
    return out


def to_dataframe(trace):
    """The trace as a pandas DataFrame (one row per step). ImportError naming the extra without pandas."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("pandas is not installed: pip install 'asmc-fc[pandas]' (or write CSV with to_csv)") from None
    return pd.DataFrame(columns(trace))


def to_csv(trace, path) -> Path:
    """Write the trace as CSV with a header (floats in full precision). Returns the path."""
    cols = columns(trace)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    names = list(cols)
    data = [cols[k].tolist() for k in names]
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        w.writerows(zip(*data))
    return p
