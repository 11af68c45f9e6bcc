"""Battery simulator (fc/battery.py): PX4 SITL's drain and floor, voltages, the latched warning
levels, and the optional sag from the commanded thrust."""
from __future__ import annotations

import math

import pytest

from fc.battery import (
    PARAM_TYPES,
    PARAMS,
    WARNING_CRITICAL,
    WARNING_EMERGENCY,
    WARNING_LOW,
    WARNING_NONE,
    BatteryParams,
    BatterySimulator,
    charge_state,
)
from fc.params import ParamStore

DT = 0.004  # 250 Hz


def store(**values) -> ParamStore:
    s = ParamStore(PARAMS)
    for k, v in values.items():
        s.set(k, v)
    return s


def run(sim, seconds, thrust=0.5, armed=True, dt=DT):
    st = None
    for _ in range(int(round(seconds / dt))):
        st = sim.update(dt, thrust, armed)
    return st


def test_params_are_px4s():
    by = {d.name: d for d in PARAMS}
    assert by["SIM_BAT_DRAIN"].default == 60.0 and by["SIM_BAT_MIN_PCT"].default == 50.0
    assert (by["BAT1_V_CHARGED"].default, by["BAT1_V_EMPTY"].default) == (4.05, 3.5)
    assert (by["BAT_LOW_THR"].default, by["BAT_CRIT_THR"].default, by["BAT_EMERGEN_THR"].default) == (0.15, 0.07, 0.05)
    assert (by["BAT_LOW_THR"].min, by["BAT_CRIT_THR"].min, by["BAT_EMERGEN_THR"].min) == (0.12, 0.05, 0.03)
    assert by["BAT1_N_CELLS"].default == 4 and PARAM_TYPES == {"BAT1_N_CELLS": "INT32"}
    assert all(d.doc and len(d.name) <= 16 for d in PARAMS)


def test_full_at_start_and_voltage_from_the_cells():
    sim = BatterySimulator(store())
    st = sim.status
    assert st.remaining == 1.0 and st.voltage_v == pytest.approx(4 * 4.05) and st.cell_count == 4
    assert st.current_a == -1.0 and st.discharged_mah == -1.0  # PX4 SITL: no current sensor
    assert st.warning == WARNING_NONE and st.charge_state == 1 and math.isnan(st.time_remaining_s)


def test_drains_linearly_over_sim_bat_drain_to_the_floor():
    sim = BatterySimulator(store(SIM_BAT_DRAIN=100.0, SIM_BAT_MIN_PCT=0.0, BAT1_N_CELLS=3))
    st = run(sim, 25.0)
    assert st.remaining == pytest.approx(0.75, abs=1e-9)
    assert st.voltage_v == pytest.approx(3 * (3.5 + 0.75 * 0.55), abs=1e-9)
    assert st.cell_voltage_v == pytest.approx(3.5 + 0.75 * 0.55, abs=1e-9)
    st = run(sim, 80.0)
    assert st.remaining == 0.0 and st.voltage_v == pytest.approx(3 * 3.5)
    floor = BatterySimulator(store(SIM_BAT_DRAIN=10.0))  # PX4's default floor: 50 %
    assert run(floor, 30.0).remaining == pytest.approx(0.5) and floor.status.warning == WARNING_NONE


def test_the_drain_does_not_depend_on_the_step_rate_or_the_thrust():
    a = BatterySimulator(store(SIM_BAT_DRAIN=50.0, SIM_BAT_MIN_PCT=0.0))
    b = BatterySimulator(store(SIM_BAT_DRAIN=50.0, SIM_BAT_MIN_PCT=0.0))
    run(a, 20.0, thrust=0.2, dt=0.001)
    run(b, 20.0, thrust=0.9, dt=0.02)
    assert a.status.remaining == pytest.approx(b.status.remaining, abs=1e-9) == pytest.approx(0.6)


def test_disarmed_the_pack_is_full_again():
    sim = BatterySimulator(store(SIM_BAT_DRAIN=10.0, SIM_BAT_MIN_PCT=0.0))
    assert run(sim, 9.6).warning == WARNING_EMERGENCY
    st = sim.update(DT, 0.0, armed=False)
    assert st.remaining == 1.0 and st.warning == WARNING_NONE and st.voltage_v == pytest.approx(4 * 4.05)
    assert run(sim, 1.0, armed=False).remaining == 1.0  # no drain while disarmed


def test_warning_levels_cross_at_the_thresholds():
    sim = BatterySimulator(store(SIM_BAT_DRAIN=100.0, SIM_BAT_MIN_PCT=0.0))
    seen = {}
    t = 0.0
    while t < 99.0:
        st = sim.update(0.01, 0.5)
        t += 0.01
        seen.setdefault(st.warning, t)
    assert seen[WARNING_LOW] == pytest.approx(85.0, abs=0.02)  # remaining < BAT_LOW_THR 0.15
    assert seen[WARNING_CRITICAL] == pytest.approx(93.0, abs=0.02)  # < 0.07
    assert seen[WARNING_EMERGENCY] == pytest.approx(95.0, abs=0.02)  # < 0.05
    assert [charge_state(w) for w in (0, 1, 2, 3)] == [1, 2, 3, 4]  # MAV_BATTERY_CHARGE_STATE_*


def test_warning_is_latched_upward_as_px4():
    s = store(SIM_BAT_DRAIN=100.0, SIM_BAT_MIN_PCT=0.0)
    sim = BatterySimulator(s)
    run(sim, 60.0)  # remaining 0.4
    s.set("BAT_LOW_THR", 0.5)
    assert sim.update(DT, 0.5).warning == WARNING_LOW
    s.set("BAT_LOW_THR", 0.15)  # lowered again: PX4 keeps the warning while connected
    assert sim.update(DT, 0.5).warning == WARNING_LOW
    s.set("BAT_CRIT_THR", 0.45)
    assert sim.update(DT, 0.5).warning == WARNING_CRITICAL
    s.set("BAT_CRIT_THR", 0.07)
    assert sim.update(DT, 0.5).warning == WARNING_CRITICAL


def test_parameter_changes_take_effect_at_once():
    s = store(SIM_BAT_DRAIN=100.0, SIM_BAT_MIN_PCT=0.0)
    sim = BatterySimulator(s)
    run(sim, 10.0)
    s.set("SIM_BAT_DRAIN", 10.0)
    assert run(sim, 2.0).remaining == pytest.approx(0.9 - 0.2, abs=1e-9)
    s.set("BAT1_N_CELLS", 6)
    assert sim.update(DT, 0.0).cell_count == 6 and sim.status.voltage_v == pytest.approx(6 * sim.status.cell_voltage_v)


def test_sag_with_internal_resistance_and_current_from_thrust():
    sim = BatterySimulator(store(SIM_BAT_I_MAX=40.0, BAT1_R_INTERNAL=0.01, SIM_BAT_DRAIN=1000.0))
    idle = sim.update(DT, 0.0)
    v_oc = idle.voltage_v
    assert idle.current_a == 0.0
    full = sim.update(DT, 1.0)
    assert full.current_a == pytest.approx(40.0)
    assert v_oc - full.voltage_v == pytest.approx(4 * 0.01 * 40.0, abs=1e-3)  # N R I = 1.6 V
    half = sim.update(DT, 0.5)
    i_half = 40.0 * 0.5 ** 1.5
    assert half.current_a == pytest.approx(i_half)
    assert v_oc - half.voltage_v == pytest.approx(4 * 0.01 * i_half, abs=1e-3)
    remaining_before = half.remaining
    assert sim.update(DT, 1.0).remaining == pytest.approx(remaining_before - DT / 1000.0)  # sag is not charge
    mah0 = sim.status.discharged_mah
    run(sim, 36.0, thrust=1.0)
    assert sim.status.discharged_mah - mah0 == pytest.approx(40.0 * 36.0 / 3.6, rel=1e-3)  # 400 mAh
    assert sim.update(DT, 2.0).current_a == pytest.approx(40.0)  # thrust clipped to 1
    assert sim.update(DT, float("nan")).current_a == 0.0


def test_sag_with_px4s_load_drop_model():
    sim = BatterySimulator(store(SIM_BAT_I_MAX=30.0))  # BAT1_R_INTERNAL -1: BAT1_V_LOAD_DROP * throttle
    v0 = sim.update(DT, 0.0).voltage_v
    assert v0 - sim.update(DT, 0.6).voltage_v == pytest.approx(4 * 0.3 * 0.6, abs=1e-3)


def test_one_status_object_no_allocation_and_bad_inputs():
    sim = BatterySimulator(BatteryParams(min_pct=0.0))
    st = sim.update(DT, 0.5)
    assert sim.update(DT, 0.5) is st
    for dt in (float("nan"), -1.0, 0.0):
        r = st.remaining
        assert sim.update(dt, 0.5).remaining == r  # no drain, no exception
    flat = BatterySimulator(BatteryParams(v_charged=3.0, v_empty=3.5))  # a misconfigured range
    assert flat.update(1.0, 0.0).voltage_v == pytest.approx(4 * 3.5)
