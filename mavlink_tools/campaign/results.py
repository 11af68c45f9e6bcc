"""Campaign results on disk: per-batch parquet parts as flights finish, merged at the end.

    DIR/parts/manifest.json      the spec's digest (a resumed run must be the same campaign)
    DIR/parts/part-000017.parquet  one finished batch, written atomically (tmp + rename)
    DIR/results.parquet          SPEC columns: sampled inputs (key as written, vectors key[i]),
                                 flight, seed, controller, every bench metric, success
    DIR/flights.parquet          per row: flight, controller and the verdict's details (failure reason,
                                 failsafes, worst tilt / errors, impact speed, sim s, steps, wall s)
    DIR/summary.json             {"controllers": {NAME: {"flights", "success_rate", "metrics":
                                 {METRIC: {"p50", "p95", "max"}}}}}
    DIR/campaign.json            the run: counts, timing, scheduling overhead, failure reasons

A part holds every column; a finished (flight, controller) is never flown again by a resumed run.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

from mavlink_tools.campaign.flight import DETAIL_COLUMNS

_INT_DETAILS = {"steps", "worker"}
_STR_DETAILS = {"failure", "failsafe_names", "not_reached", "error"}


class ResumeError(ValueError):
    """The output directory holds parts of another campaign."""


def flatten_sample(spec, values: dict) -> dict:
    """Sampled values by column: vectors become ``key[0]``, ``key[1]``, ..."""
    out = {}
    for d in spec.dists:
        v = values[d.key]
        if isinstance(v, list):
            for i, x in enumerate(v):
                out[f"{d.key}[{i}]"] = x
        else:
            out[d.key] = v
    return out


def schema(spec, metrics: tuple[str, ...]):
    """The part / results schema: sample columns, flight, seed, controller, metrics, success, details."""
    import pyarrow as pa

    fields = []
    for d in spec.dists:
        if d.kind in ("choice", "grid"):
            flat = [x for v in d.args for x in (v if isinstance(v, list) else [v])]
            t = pa.string() if all(isinstance(x, str) for x in flat) else \
                pa.bool_() if all(isinstance(x, bool) for x in flat) else \
                pa.int64() if all(isinstance(x, int) for x in flat) else pa.float64()
        else:
            t = pa.float64()
        fields += [pa.field(c, t) for c in d.columns()]
    fields += [pa.field("flight", pa.int64()), pa.field("seed", pa.int64()), pa.field("controller", pa.string())]
    fields += [pa.field(m, pa.float64()) for m in metrics]
    fields.append(pa.field("success", pa.bool_()))
    for c in DETAIL_COLUMNS:
        fields.append(pa.field(c, pa.int64() if c in _INT_DETAILS else pa.string() if c in _STR_DETAILS
                               else pa.float64()))
    return pa.schema(fields)


def result_columns(spec, metrics: tuple[str, ...]) -> list[str]:
    return spec.sample_columns() + ["flight", "seed", "controller"] + list(metrics) + ["success"]


class PartStore:
    """The parts directory of one campaign run (resumable)."""

    def __init__(self, out_dir: Path, digest: str, spec_path: str, fresh: bool = False):
        self.dir = Path(out_dir) / "parts"
        man = self.dir / "manifest.json"
        if fresh and self.dir.exists():
            shutil.rmtree(self.dir)
        if man.exists():
            try:
                old = json.loads(man.read_text())
            except (OSError, ValueError):
                old = {}
            if old.get("digest") != digest:
                raise ResumeError(f"{self.dir}: holds results of another campaign (spec {old.get('spec')!r}, "
                                  f"digest {old.get('digest')}); run with --fresh to discard them, or use another -o")
        self._manifest = {"digest": digest, "spec": spec_path}
        self._seq = max([int(p.stem.split("-")[1]) for p in self.parts()] + [-1]) + 1

    def parts(self) -> list[Path]:
        return sorted(self.dir.glob("part-*.parquet")) if self.dir.is_dir() else []

    def _open(self) -> None:
        """Create the directory and its manifest with the first part (nothing is written before)."""
        man = self.dir / "manifest.json"
        if not man.exists():
            self.dir.mkdir(parents=True, exist_ok=True)
            man.write_text(json.dumps(self._manifest) + "\n")

    def done_keys(self) -> set[tuple[int, str]]:
        import pyarrow.parquet as pq

        keys: set[tuple[int, str]] = set()
        for p in self.parts():
            t = pq.read_table(p, columns=["flight", "controller"])
            keys.update(zip(t.column("flight").to_pylist(), t.column("controller").to_pylist()))
        return keys

    def write(self, rows: list[dict], sch) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self._open()
        names = set(sch.names)
        table = pa.Table.from_pylist([{k: v for k, v in r.items() if k in names} for r in rows], schema=sch)
        path = self.dir / f"part-{self._seq:06d}.parquet"
        self._seq += 1
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        return path

    def read_all(self, sch):
        import pyarrow as pa
        import pyarrow.parquet as pq

        tables = [pq.read_table(p).cast(sch) if pq.read_schema(p) != sch else pq.read_table(p)
                  for p in self.parts()]
        return pa.concat_tables(tables) if tables else sch.empty_table()


def merge(spec, store: PartStore, out_dir: Path, metrics: tuple[str, ...]) -> tuple[list[dict], dict]:
    """Write results.parquet, flights.parquet and summary.json from the parts; returns (rows, summary).
    Rows are in plan order (flight, then the spec's controller order), one per (flight, controller)."""
    import pyarrow as pa

    sch = schema(spec, metrics)
    table = store.read_all(sch)
    order = {c: i for i, c in enumerate(spec.controllers)}
    seen = set()
    rows = []
    for r in table.to_pylist():
        k = (r["flight"], r["controller"])
        if k in seen or r["controller"] not in order:
            continue
        seen.add(k)
        rows.append(r)
    rows.sort(key=lambda r: (r["flight"], order[r["controller"]]))
    cols = result_columns(spec, metrics)
    res = pa.Table.from_pylist([{c: r[c] for c in cols} for r in rows], schema=pa.schema([sch.field(c) for c in cols]))
    _write(res, out_dir / "results.parquet")
    det_cols = ["flight", "controller"] + list(DETAIL_COLUMNS)
    det = pa.Table.from_pylist([{c: r[c] for c in det_cols} for r in rows],
                               schema=pa.schema([sch.field(c) for c in det_cols]))
    _write(det, out_dir / "flights.parquet")
    summ = summary(rows, spec.controllers, metrics)
    (out_dir / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    return rows, summ


def _write(table, path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def percentiles(values: list[float]) -> dict:
    """p50 / p95 / max (numpy's linear interpolation) of the values that exist; None if none."""
    import numpy as np

    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": round(float(np.percentile(v, 50)), 6), "p95": round(float(np.percentile(v, 95)), 6),
            "max": round(float(v.max()), 6)}


def summary(rows: list[dict], controllers, metrics: tuple[str, ...]) -> dict:
    """SPEC's summary.json: per controller the flights, the success rate and the metric percentiles
    over every flight that has the metric (failed flights included: their success is the verdict)."""
    out: dict = {"controllers": {}}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        n = len(rs)
        out["controllers"][c] = {
            "flights": n,
            "success_rate": round(sum(1 for r in rs if r["success"]) / n, 6) if n else None,
            "metrics": {m: percentiles([r.get(m) for r in rs]) for m in metrics},
        }
    return out


def failure_counts(rows: list[dict], controllers) -> dict:
    """{controller: {reason family: count}} (the reason up to its first ':' detail)."""
    out: dict = {}
    for c in controllers:
        cnt: dict = {}
        for r in rows:
            if r["controller"] == c and not r["success"]:
                f = r.get("failure") or "unknown"
                fam = f.split(": ")[0] if f.startswith(("no_arm", "error", "offboard_refused")) else f
                cnt[fam] = cnt.get(fam, 0) + 1
        out[c] = dict(sorted(cnt.items(), key=lambda kv: -kv[1]))
    return out
