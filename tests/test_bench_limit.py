"""The speed limit's parts (bench/limit.py, bench/sitl.py) and the lockstep profiler's timers
(bench/profile_lockstep.py): the arithmetic, the exclusive-time accounting, a real (short) UDP
ping-pong between two processes, the CPU choice. No timed assertion: only that the figures exist
and add up."""
from __future__ import annotations

import os

import pytest

from bench import limit, sitl
from bench.profile_lockstep import Timers


def test_limit_is_one_round_trip_plus_one_core_step():
    assert limit.limit_of(40_000.0, 20_000.0) == pytest.approx(1.0 / (1 / 40_000 + 1 / 20_000))
    assert limit.limit_of(1e6, 1e6) == pytest.approx(5e5)
    out = {"lockstep_limit_steps_per_s": 10_000}
    r = sitl._ratios({**out, "core_steps_per_s": 20_000, "latency_us_p50": 50.0}, 6_000.0, 16_000.0)
    assert r == {"lockstep_vs_limit": 0.6, "lockstep_vs_inprocess": 0.375, "inprocess_vs_core": 0.8,
                 "latency_p50_vs_inprocess_step": 0.8}
    assert sitl._ratios(out, 5_000.0, None) == {"lockstep_vs_limit": 0.5}


def test_udp_pingpong_between_two_processes_runs():
    cpu = sitl.pick_cpu("auto")
    rate = limit.udp_pingpong(0.2, cpu)
    assert rate > 0  # round trips per second (the loop ran: at least 1000 after 2000 warm-up ones)
    res = limit.udp_pingpong(0.2, cpu, work=1, full=True)
    assert res["rt_per_s"] > 0 and res["work_warm_us"] > 0


def test_udp_pingpong_a_process_on_each_cpu_runs_pinned_there(monkeypatch):
    allowed = os.sched_getaffinity(0)
    if len(allowed) < 2:
        pytest.skip("one CPU")
    pins = []
    real = limit._pin
    monkeypatch.setattr(limit, "_pin", lambda c: pins.append(c) or real(c))
    a, b = sitl.pick_cpu("split")
    assert limit.udp_pingpong(0.2, (a, b)) > 0
    assert pins == [b, a]  # the echo (the fc's side) on the fc's CPU, the pinging side on the simulator's


def test_the_bench_reports_the_faster_placement_with_its_own_limit():
    pl = sitl.placements("best")
    assert pl[0] == ("one_cpu", sitl.pick_cpu("auto"))
    assert len(pl) == (2 if len(os.sched_getaffinity(0)) >= 2 else 1)
    assert sitl.placements("auto") == [("one_cpu", sitl.pick_cpu("auto"))]

    def run(sps, p50):
        return {"steps_per_s": sps, "latency_us": {"p50": p50, "p99": 2 * p50}, "latency_incl_sendto_us": {"p50": p50}}

    two = [("one_cpu", 0), ("cpu_each", (0, 1))]
    runs = {"one_cpu": [run(6000, 50.0), run(6200, 52.0), run(5000, 60.0)],
            "cpu_each": [run(8000, 40.0), run(7000, 45.0), run(9000, 38.0)]}
    pps = {"one_cpu": [40_000.0] * 3, "cpu_each": [30_000.0] * 3}
    out = sitl._placed(runs, pps, [20_000.0] * 3, two)
    assert out["lockstep_steps_per_s"] == 8000 and out["latency_us_p50"] == 40.0
    assert out["lockstep_cpu"].startswith("a CPU each") and out["udp_pingpong_rt_per_s"] == 30_000
    assert out["lockstep_limit_steps_per_s"] == round(limit.limit_of(30_000.0, 20_000.0))
    assert out["lockstep_vs_limit_one_cpu"] == round(6000 / limit.limit_of(40_000.0, 20_000.0), 3)
    assert out["lockstep_vs_limit_cpu_each"] == round(8000 / limit.limit_of(30_000.0, 20_000.0), 3)
    runs["cpu_each"] = [run(5000, 40.0)] * 3  # slower now: one CPU is reported, with its own ping-pong
    out = sitl._placed(runs, pps, [20_000.0] * 3, two)
    assert out["lockstep_steps_per_s"] == 6000 and out["udp_pingpong_rt_per_s"] == 40_000
    assert out["lockstep_cpu"] == "both on CPU 0"


def test_pick_cpu():
    allowed = os.sched_getaffinity(0)
    assert sitl.pick_cpu("auto") == min(allowed) and sitl.pick_cpu("none") is None and sitl.pick_cpu(None) is None
    if len(allowed) >= 2:
        a, b = sitl.pick_cpu("split")
        assert a != b and {a, b} <= allowed
    else:
        with pytest.raises(ValueError, match="two CPUs"):
            sitl.pick_cpu("split")
    with pytest.raises(ValueError, match="not one this process may use"):
        sitl.pick_cpu(str(max(allowed) + 1000))


def test_timers_exclusive_time_adds_up():
    """A part's exclusive time is its inclusive time without the timed parts inside it; the
    timed calls inside are counted (the profiler takes their cost off the caller)."""
    t = Timers()

    def inner():
        return sum(range(2000))

    def outer():
        return inner() + inner()

    class Obj:
        pass

    o = Obj()
    o.inner = inner
    t.patch(o, "inner", "inner")
    wrapped_outer = t.wrap("outer", lambda: o.inner() + o.inner())
    for _ in range(50):
        wrapped_outer()
    incl_o, excl_o, n_o, inside_o = t.acc["outer"]
    incl_i, excl_i, n_i, inside_i = t.acc["inner"]
    assert n_o == 50 and n_i == 100 and inside_o == 100 and inside_i == 0
    assert excl_i == incl_i  # nothing timed inside
    assert excl_o == incl_o - incl_i and 0 <= excl_o < incl_o
    t.patch(o, "no_such_attribute")  # an older tree without the part: skipped
    assert "no_such_attribute" not in t.acc and outer() == 2 * sum(range(2000))


def test_the_lockstep_profiler_times_both_processes(tmp_path):
    """``python -m bench.profile_lockstep`` (docs/BENCHMARKS.md's breakdown) runs end to end: both
    processes started through it, the parts of the step timed, the two split parts of the fc's
    step among them."""
    import json
    import subprocess
    import sys

    out = tmp_path / "p.json"
    r = subprocess.run([sys.executable, "-m", "bench.profile_lockstep", "--duration", "10", "--json", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=limit.ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(out.read_text())
    assert d["steps"] > 0 and d["steps_per_s"] > 0
    fc, sim = d["fc"]["parts_us"], d["sim"]["parts_us"]
    for part in ("core.estimate", "core.control", "commander.update", "stack.control_step (battery check, glue)"):
        assert fc.get(part, 0) > 0, (part, sorted(fc))
    assert sim.get("plant.step (dynamics)", 0) > 0, sorted(sim)


def test_soak_descriptor_target_sees_a_leak_not_a_file_open_at_a_sample():
    """bench/faults.py's soak (make robust): a descriptor leak raises the floor (the fewest open
    over FD_WINDOW samples) and fails the target; one sample taken while a writer thread had a file
    open does not."""
    from bench import faults

    def series(fds):
        return [{"t_s": 600.0 + 60.0 * i, "rss_kb": 1000, "fds": f, "latency_p99_us": 1.0} for i, f in enumerate(fds)]

    flat = [8] * 60
    flat[30] = 9
    r = faults.trend(series(flat))
    assert (r["fds_floor_first"], r["fds_floor_last"], r["fds_transient_samples"]) == (8, 8, 1)
    leak = [8 + i // 20 for i in range(60)]  # one more every 20 samples
    r = faults.trend(series(leak))
    assert r["fds_floor_last"] > r["fds_floor_first"]
