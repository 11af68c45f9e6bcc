"""The battery in the flight stack (fc/stack.py) and its failsafe (fc/failsafe.py, the commander's
hook), in-process (bench/rig.py: World + FlightStack stepped as the daemon steps them), and the
in-place restart of the flight software (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN). The real processes
with MAVSDK: tests/test_services_sitl.py."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.rig import Rig, hover_scenario  # noqa: E402
from fc import mission as M  # noqa: E402
from fc.failsafe import battery_action  # noqa: E402
from fc.stack import FlightStack  # noqa: E402

BASE = str(ROOT / "scenarios" / "robust_hover.toml")
QUICK = {"SIM_BAT_DRAIN": 20.0, "SIM_BAT_MIN_PCT": 0.0}  # low at 17 s, critical 18.6 s, emergency 19 s


def test_com_low_bat_act_is_px4s():
    """PX4's Failsafe::fromBatteryWarningActParam, value by value."""
    table = {0: ("", "", ""), 1: ("", "RTL", "RTL"), 2: ("", "LAND", "LAND"), 3: ("", "RTL", "LAND")}
    for act, want in table.items():
        assert tuple(battery_action(act, w) for w in (1, 2, 3)) == want, act
    assert battery_action(3, 0) == "" and battery_action(7, 3) == ""


def test_the_stack_drains_the_battery_only_while_armed():
    r = Rig(hover_scenario(BASE), params=dict(QUICK))
    b = r.stack.battery_status
    r.run(2.0)
    assert b.remaining == 1.0 and b.voltage_v == pytest.approx(4 * 4.05)
    r.take_off(1.0, settle_s=1.0)
    r0 = b.remaining
    assert r0 < 1.0
    r.run(4.0)
    assert b.remaining == pytest.approx(r0 - 4.0 / 20.0, abs=0.002)  # SIM_BAT_DRAIN s from full to empty
    assert b.cell_voltage_v == pytest.approx(3.5 + b.remaining * 0.55) and b.warning == 0


@pytest.mark.parametrize("act,mode", [(2, "LAND"), (0, "HOLD")])
def test_low_battery_failsafe(act, mode):
    r = Rig(hover_scenario(BASE), params={**QUICK, "COM_LOW_BAT_ACT": act})
    r.take_off(1.0)
    r.run(25.0, lambda: r.c.mode == "LAND" or r.stack.battery_status.warning == 3)
    texts = r.texts()
    assert any(t.startswith("Low battery level") and t.endswith("return advised") for t in texts), texts
    if act == 0:  # warnings only: the vehicle keeps hovering
        r.run(1.0)
        assert r.c.mode == mode and r.c.armed and r.alt > 0.8
        assert any(t.startswith("Critical battery level") and t.endswith("land now") for t in texts)
        assert any(t.startswith("Emergency battery level") for t in r.texts())
        assert not [h for h in r.c.fs.history if h["name"].startswith("battery")]
        return
    assert r.c.mode == "LAND"
    assert any(t.startswith("Critical battery level") and t.endswith(": LAND") for t in texts), texts
    rec = [h for h in r.c.fs.history if h["name"] == "battery_critical"]
    assert rec and rec[0]["action"] == "LAND"
    assert r.run(15.0, lambda: not r.c.armed), r.texts()[-5:]
    assert r.alt < 0.05
    # disarmed: a full pack again, the warning cleared (PX4 SITL's simulator)
    r.run(0.1)
    assert r.stack.battery_status.remaining == 1.0 and r.stack.battery_status.warning == 0


def test_restart_keeps_what_px4_keeps_and_drops_the_old_listeners():
    from fc.airframe import Vehicle
    from fc.registry import default_store

    store = default_store()
    st = FlightStack(Vehicle(), store)
    old_core, old_cmd = st.core, st.commander
    item = M.MissionItem(seq=0, frame=3, command=16, x=470000000, y=80000000, z=2.0)
    old_cmd.replace_mission([item])
    old_cmd.fence.replace([M.MissionItem(seq=0, frame=0, command=5003, param1=30.0, x=470000000, y=80000000,
                                         mission_type=M.TYPE_FENCE)])
    old_cmd.home = object()  # a home, as after the first fix
    n = len(store.listeners())
    store.set("MIS_TAKEOFF_ALT", 2.0)
    for _ in range(3):
        st.restart()
    assert len(store.listeners()) == n  # the old core's and commander's listeners are gone
    c = st.commander
    assert st.core is not old_core and c is not old_cmd and st.restarts == 3
    assert c.battery is st.battery_status and c.home is None and not c.armed and c.mode == "HOLD"
    assert c.mission is old_cmd.mission and len(c.mission) == 1 and len(c.fence) == 1
    assert store.get("MIS_TAKEOFF_ALT") == 2.0
    assert st.battery_status.remaining == 1.0
