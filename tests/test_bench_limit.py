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
