"""Mission items, validation, projection, mission files and expectations (no processes)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fc import mission as M
from mavlink_tools import expect as X
from mavlink_tools.missionfile import MissionFileError, load

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


def test_local_frame_roundtrip_matches_estimator_projection():
    from fc import geometry as geo

    f = M.LocalFrame(47.397742, 8.545594, 488.0)  # (fc.geometry.LocalFrame)
    lat, lon, alt = f.to_global(12.5, -7.25, -3.0)
    assert alt == pytest.approx(491.0)
    assert f.to_local(lat, lon, alt) == pytest.approx((12.5, -7.25, -3.0), abs=1e-6)
    assert (lat, lon, alt) == pytest.approx(geo.geodetic_from_ned(12.5, -7.25, -3.0, 47.397742, 8.545594, 488.0))


@pytest.mark.parametrize("item,result", [
    (M.MissionItem(0, 3, 16, x=473977420, y=85455940, z=1.0), M.MISSION_ACCEPTED),
    (M.MissionItem(0, 6, 22, z=1.5), M.MISSION_ACCEPTED),
    (M.MissionItem(0, 0, 21, z=488.0), M.MISSION_ACCEPTED),  # land here
    (M.MissionItem(0, 2, 178, param1=1, param2=0.5), M.MISSION_ACCEPTED),
    (M.MissionItem(0, 2, 211, param1=1, param2=0), M.MISSION_ACCEPTED),
    (M.MissionItem(0, 3, 19, param1=5, x=473977420, y=85455940, z=1.0), M.MISSION_ACCEPTED),
    (M.MissionItem(0, 3, 31000, x=1, y=1, z=1.0), M.MISSION_UNSUPPORTED),  # an unknown command
    (M.MissionItem(0, 2, 20), M.MISSION_ACCEPTED),  # RTL as an item (QGC's plans end with it)
    (M.MissionItem(0, 2, 177, param1=0, param2=2), M.MISSION_ACCEPTED),  # DO_JUMP
    (M.MissionItem(0, 2, 177, param1=1.5, param2=2), M.MISSION_INVALID_PARAM1),
    (M.MissionItem(0, 2, 115, param1=math.nan), M.MISSION_INVALID_PARAM1),  # CONDITION_YAW
    (M.MissionItem(0, 2, 93, param1=-1), M.MISSION_INVALID_PARAM1),  # NAV_DELAY
    (M.MissionItem(0, 2, 203), M.MISSION_ACCEPTED),  # camera: accepted (and ignored when flown)
    (M.MissionItem(0, 3, 5001, param1=3, x=1, y=1), M.MISSION_ERROR),  # a fence vertex in a mission
    (M.MissionItem(0, 1, 16, z=1.0), M.MISSION_UNSUPPORTED_FRAME),  # local frame
    (M.MissionItem(0, 3, 16, x=1, y=1, z=math.nan), M.MISSION_INVALID_PARAM7),
    (M.MissionItem(0, 3, 16, x=950000000, y=1, z=1.0), M.MISSION_INVALID_PARAM5_X),
    (M.MissionItem(0, 2, 211, param2=3), M.MISSION_INVALID_PARAM2),
    (M.MissionItem(0, 2, 178, param1=1, param2=math.nan), M.MISSION_INVALID_PARAM2),
    (M.MissionItem(0, 3, 19, param1=-1, x=1, y=1, z=1.0), M.MISSION_INVALID_PARAM1),
])
def test_validate_item(item, result):
    """One item of a mission (mission_type 0)."""
    res, why = M.validate_item(item)
    assert res == result
    assert (why == "") == (result == M.MISSION_ACCEPTED)


def test_legacy_float_item_nan_position_is_refused():
    it = M.item_from_float(0, 3, 16, 0, 1, 0, 0, 0, math.nan, math.nan, 8.5, 1.0)
    assert M.validate_item(it)[0] == M.MISSION_INVALID_PARAM5_X
    it = M.item_from_float(0, 3, 16, 0, 1, 0, 0, 0, math.nan, 47.39, 8.54, 1.0)
    assert (it.x, it.y) == (473900000, 85400000)


def test_store_renumbers_and_bumps_version():
    s = M.MissionStore()
    s.replace([M.MissionItem(7, 3, 16, z=1), M.MissionItem(9, 3, 16, z=2)])
    assert [it.seq for it in s.items] == [0, 1] and s.version == 1
    assert s.set_current(1) and not s.set_current(2)
    s.clear()
    assert len(s) == 0 and s.current == 0


def test_home_placeholder():
    home = M.MissionItem(0, 0, 16, current=1, x=473977420, y=85455940, z=488.0)
    assert M.is_home_placeholder(home, 488.0)
    assert not M.is_home_placeholder(M.MissionItem(0, 0, 16, x=473977420, y=85455940, z=495.0), 488.0)
    assert not M.is_home_placeholder(M.MissionItem(1, 0, 16, x=1, y=1, z=488.0), 488.0)
    assert not M.is_home_placeholder(M.MissionItem(0, 3, 16, x=1, y=1, z=0.0), 488.0)


# --- files ------------------------------------------------------------------------------------------
def test_payload_drop_plan():
    mf = load(MISSIONS / "payload_drop.plan")
    assert mf.kind == "plan" and mf.home == (47.397742, 8.545594, 488.0)
    cmds = [it.command for it in mf.items]
    assert cmds == [22, 16, 16, 211, 19, 16, 21]
    assert mf.items[0].z == 1.5 and mf.items[3].param2 == 0  # release
    types = {c["type"] for c in mf.expect}
    assert {"altitude_reached", "mass_estimate", "landed_disarmed", "mission_finished"} <= types
    mass = next(c for c in mf.expect if c["type"] == "mass_estimate")
    assert mass["kg"] == pytest.approx(0.486) and mass["tol_pct"] == 5
    assert mf.items[mass["at_item"]].command == M.NAV_LOITER_TIME


def test_payload_scenario_is_a_valid_sim_scenario():
    from sim_bridge.scenario import load_scenario

    sc = load_scenario(MISSIONS / "payload_scenario.toml")
    assert sc.payload_mass == pytest.approx(0.15)


def test_square_wpl_skips_home_and_reads_sidecar():
    mf = load(MISSIONS / "square.waypoints")
    assert mf.kind == "wpl" and mf.home == (47.397742, 8.545594, 488.0)
    assert [it.command for it in mf.items] == [22, 16, 16, 16, 16, 21]
    assert [it.seq for it in mf.items] == list(range(6))
    assert mf.expect and mf.expect[0]["type"] == "altitude_reached"


def _plan(tmp_path, items, **extra):
    d = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
         "mission": {"version": 2, "items": items, "plannedHomePosition": [47.0, 8.0, 400.0]}, **extra}
    p = tmp_path / "m.plan"
    p.write_text(json.dumps(d))
    return p


WP = {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
      "params": [0, 0, 0, None, 47.0001, 8.0001, 2.0]}


@pytest.mark.parametrize("mutate,message", [
    (lambda p: p.write_text("{not json"), "not valid JSON"),
    (lambda p: p.write_text(json.dumps({"fileType": "Other"})), "fileType"),
    (lambda p: p.write_text("hello"), "neither"),
    (lambda p: p.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\n"), "expected 12 fields"),
    (lambda p: p.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tx\t8\t400\t1\n"), "not a number"),
])
def test_bad_files_say_why(tmp_path, mutate, message):
    p = tmp_path / "m.plan"
    mutate(p)
    with pytest.raises(MissionFileError, match=message):
        load(p)


def test_bad_plan_items(tmp_path):
    with pytest.raises(MissionFileError, match=r"items\[0\].*ComplexItem"):
        load(_plan(tmp_path, [{"type": "ComplexItem"}]))
    with pytest.raises(MissionFileError, match=r"params: expected a list of 7"):
        load(_plan(tmp_path, [dict(WP, params=[0, 0, 0])]))
    with pytest.raises(MissionFileError, match="command 31337 not supported"):
        load(_plan(tmp_path, [dict(WP, command=31337)]))
    with pytest.raises(MissionFileError, match="no mission items"):
        load(_plan(tmp_path, []))
    with pytest.raises(MissionFileError, match="no such file"):
        load(tmp_path / "missing.plan")


def test_expectations_schema(tmp_path):
    with pytest.raises(MissionFileError, match="unknown check type"):
        load(_plan(tmp_path, [WP], expect=[{"type": "fly_well"}]))
    with pytest.raises(MissionFileError, match="missing 'kg'"):
        load(_plan(tmp_path, [WP], expect=[{"type": "mass_estimate", "tol_pct": 5, "at_item": 0}]))
    with pytest.raises(MissionFileError, match="unknown key 'foo'"):
        load(_plan(tmp_path, [WP], expect=[{"type": "landed_disarmed", "foo": 1}]))
    p = _plan(tmp_path, [WP], expect=[{"type": "landed_disarmed"}])
    (tmp_path / "m.plan.expect.toml").write_text('[[expect]]\ntype = "max_duration"\ns = 30\n')
    assert load(p).expect == [{"type": "max_duration", "s": 30}]  # the sidecar wins
    (tmp_path / "m.plan.expect.toml").write_text("[[expect\n")
    with pytest.raises(MissionFileError, match="cannot parse"):
        load(p)


def test_evaluate_expectations():
    rec = X.FlightRecord(count=3)
    rec.rel_alt = [(1000, 0.0), (2000, 1.2), (3000, 1.52), (4000, 0.0)]
    rec.mass = [(t, 0.636) for t in range(0, 5000, 100)] + [(t, 0.49) for t in range(5000, 8000, 100)]
    rec.reached = {0: 3000, 1: 8000, 2: 12000}
    rec.t_arm_ms, rec.t_disarm_ms, rec.last_ms = 1000, 13000, 14000
    rec.landed_state = 1
    rec.statustext = [(500, 6, "Armed"), (900, 2, "Takeoff denied: disarmed")]
    checks = [
        {"type": "altitude_reached", "min_m": 1.4, "max_m": 1.6},
        {"type": "mass_estimate", "at_item": 1, "kg": 0.486, "tol_pct": 5},
        {"type": "mass_estimate", "at_item": 0, "kg": 0.486, "tol_pct": 5, "name": "too early"},
        {"type": "mission_finished"},
        {"type": "item_reached", "seq": 2},
        {"type": "landed_disarmed"},
        {"type": "max_duration", "s": 10},
        {"type": "no_errors"},
    ]
    X.validate_checks(checks)
    res = X.evaluate(checks, rec)
    assert [r.passed for r in res] == [True, True, False, True, True, True, False, False]
    assert "0.490 kg" in res[1].detail and "12.0 s" in res[6].detail
    t = X.table(res)
    assert "too early" in t and "5 of 8 checks passed" in t
