"""Paired speed comparison of two commits on this machine, in one command: the in-process loop and
the two-process lockstep of ``--base`` and of the working tree (or ``--head``), run alternately
(base, head, base, head, ...) so that the drift of a shared VM falls on both alike.

    python -m bench.paired --base REV [--head REV] [--rounds N] [--seconds S] [--lockstep-seconds S]
                           [--cpu auto|split|both] [--icount] [--out FILE.json]

- ``inprocess_steps_per_s``: ``sim_bridge.inprocess.run`` on scenarios/mass_change.toml (asmc, no
  recording), each tree's own code (since the flight stack: estimator, commander and controller;
  before it: the bare core loop);
- ``core_steps_per_s``: the bare core loop (plant, sensors, estimator, controller, mixer: no
  commander), ``sim_bridge.inprocess.core_steps_per_s`` (the in-process loop of a tree before it);
- ``lockstep_steps_per_s``: ``bench.sitl._lockstep_run`` (sim-bridge + fc --sitl pinned to one CPU),
  each tree's own processes; with ``--cpu split`` a CPU each, with ``--cpu both`` each placement
  (``lockstep_steps_per_s_cpu_each``, ``latency_p50_us_cpu_each`` for the second);
- ``--icount``: also the instructions per in-process step under valgrind (callgrind counts
  instructions, not seconds: the same every run, whatever else the machine does), from two runs of
  different length (start-up cancels out).

Every figure is the median over the rounds; the ratio head / base is of those medians. A commit
other than the working tree is checked out into a temporary git worktree (removed at the end).
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_INPROC = """
import json, sys
from sim_bridge.inprocess import run
from sim_bridge.scenario import load_scenario
sc = load_scenario("scenarios/mass_change.toml")
tr = run(sc, controller="asmc", duration_s=float(sys.argv[1]), record=False)
print(json.dumps({"steps_per_s": tr.steps_per_s}))
"""
_CORE = """
import json, sys
from sim_bridge.scenario import load_scenario
sc = load_scenario("scenarios/mass_change.toml")
try:
    from sim_bridge.inprocess import core_steps_per_s
except ImportError:  # before the flight stack: the in-process loop was the bare core loop
    from sim_bridge.inprocess import run
    print(json.dumps({"steps_per_s": run(sc, controller="asmc", duration_s=float(sys.argv[1]), record=False).steps_per_s}))
else:
    print(json.dumps({"steps_per_s": core_steps_per_s(sc, float(sys.argv[1]))}))
"""
_LOCKSTEP = """
import json, sys
from bench.sitl import _lockstep_run, pick_cpu
st = _lockstep_run(float(sys.argv[1]), False, pick_cpu(sys.argv[2]))
print(json.dumps({"steps_per_s": st["steps_per_s"], "latency_p50_us": st["latency_us"]["p50"]}))
"""


def _worktree(rev: str, tmp: Path) -> Path:
    d = tmp / rev.replace("/", "_")
    subprocess.run(["git", "worktree", "add", "--detach", "-q", str(d), rev], cwd=ROOT, check=True)
    return d


def _py(tree: Path, code: str, *args: str, timeout: float = 900.0) -> dict:
    r = subprocess.run([sys.executable, "-c", code, *args], cwd=tree, capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{tree}: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _icount(tree: Path, seconds: tuple[float, float] = (2.0, 6.0), rate_hz: float = 500.0) -> float:
    """Instructions per in-process step (callgrind), from two runs of different length."""
    counts = []
    for s in seconds:
        r = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, "-c",
                            _INPROC, str(s)], cwd=tree, capture_output=True, text=True, timeout=1800)
        line = next(ln for ln in r.stderr.splitlines() if "Collected" in ln)
        counts.append(int(line.split()[-1]))
    return (counts[1] - counts[0]) / ((seconds[1] - seconds[0]) * rate_hz)


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a measurement
    ap = argparse.ArgumentParser(prog="python -m bench.paired", description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare against")
    ap.add_argument("--head", default=None, help="the commit to measure (default: the working tree)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0, help="in-process flight, simulated s")
    ap.add_argument("--lockstep-seconds", type=float, default=30.0, help="lockstep flight, simulated s (0: skip)")
    ap.add_argument("--icount", action="store_true", help="also instructions per step under valgrind")
    ap.add_argument("--cpu", default="auto", choices=("auto", "split", "both"),
                    help="the lockstep pair: both on one CPU (auto), a CPU each (split), or both placements")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="paired-"))
    trees = {}
    try:
        trees["base"] = _worktree(a.base, tmp)
        trees["head"] = _worktree(a.head, tmp) if a.head else ROOT
        places = [("", a.cpu)] if a.cpu != "both" else [("", "auto"), ("_cpu_each", "split")]
        res: dict = {k: {"inprocess_steps_per_s": [], "core_steps_per_s": [],
                         **{f"{m}{sfx}": [] for sfx, _ in places for m in ("lockstep_steps_per_s", "latency_p50_us")}}
                     for k in trees}
        for k in range(a.rounds):
            for name, tree in trees.items():
                r = _py(tree, _INPROC, str(a.seconds))
                res[name]["inprocess_steps_per_s"].append(r["steps_per_s"])
                r = _py(tree, _CORE, str(a.seconds))
                res[name]["core_steps_per_s"].append(r["steps_per_s"])
                for sfx, cpu in places if a.lockstep_seconds > 0 else ():
                    r = _py(tree, _LOCKSTEP, str(a.lockstep_seconds), cpu)
                    res[name][f"lockstep_steps_per_s{sfx}"].append(r["steps_per_s"])
                    res[name][f"latency_p50_us{sfx}"].append(r["latency_p50_us"])
            print(f"round {k + 1}/{a.rounds}: " + "; ".join(
                f"{n} in-process {v['inprocess_steps_per_s'][-1]:.0f}, core {v['core_steps_per_s'][-1]:.0f}"
                + (f", lockstep {v['lockstep_steps_per_s'][-1]:.0f}" if v["lockstep_steps_per_s"] else "")
                for n, v in res.items()), flush=True)
        if a.icount:
            for name, tree in trees.items():
                res[name]["instructions_per_step"] = _icount(tree)
        summary = {"base": a.base, "head": a.head or "working tree", "rounds": a.rounds}
        print(f"\n{'':28}{'base':>12}{'head':>12}{'head/base':>11}")
        for key in ("inprocess_steps_per_s", "core_steps_per_s", "lockstep_steps_per_s", "latency_p50_us",
                    "lockstep_steps_per_s_cpu_each", "latency_p50_us_cpu_each", "instructions_per_step"):
            vals = {n: res[n].get(key) for n in trees}
            if not vals["base"] or not vals["head"]:
                continue
            b, h = (statistics.median(v) if isinstance(v, list) else v for v in (vals["base"], vals["head"]))
            summary[key] = {"base": b, "head": h, "ratio": h / b}
            print(f"{key:<28}{b:>12.0f}{h:>12.0f}{h / b:>11.3f}")
        summary["runs"] = res
        if a.out:
            Path(a.out).write_text(json.dumps(summary, indent=1))
    finally:
        for tree in trees.values():
            if tree != ROOT:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
