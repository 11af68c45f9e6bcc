"""Commander / navigator / failsafe parameters (names and meaning follow PX4 where PX4 has them).

Defaults are chosen for the paper's small vehicle (0.486 kg, flights of a metre or two), not for
PX4's 2 kg reference quad: PX4's MIS_TAKEOFF_ALT is 2.5 m and NAV_ACC_RAD 10 m; here 1.0 m and
0.3 m. The parameters PX4 declares INT32 (NAV_DLL_ACT, COM_ARM_WO_GPS, GF_ACTION) are INT32 here
too; the others REAL32. All times are *simulated* seconds except where said.
"""
from __future__ import annotations

from fc.params import ParamDef

PARAMS: list[ParamDef] = [
    # --- take-off, landing, mission geometry -----------------------------------------------------
    ParamDef("MIS_TAKEOFF_ALT", 1.0, 0.2, 50.0, "m",
             "Take-off altitude above home for NAV_TAKEOFF with p7 NaN (MAVSDK) and for missions that "
             "start on the ground (PX4 default 2.5 m; 1.0 m matches the paper's flights)"),
    ParamDef("MPC_TKO_SPEED", 0.8, 0.1, 5.0, "m/s", "Climb speed during take-off"),
    ParamDef("MPC_LAND_SPEED", 0.4, 0.1, 2.0, "m/s", "Descent speed in LAND and mission NAV_LAND"),
    ParamDef("MPC_XY_CRUISE", 1.0, 0.1, 10.0, "m/s",
             "Horizontal speed of mission legs and DO_REPOSITION (DO_CHANGE_SPEED overrides it for a mission)"),
    ParamDef("MPC_Z_V_AUTO", 0.8, 0.1, 5.0, "m/s", "Vertical speed of mission legs"),
    ParamDef("NAV_ACC_RAD", 0.3, 0.05, 50.0, "m",
             "Horizontal acceptance radius of a waypoint (mission item p2, when > 0, overrides it)"),
    ParamDef("NAV_MC_ALT_RAD", 0.2, 0.05, 10.0, "m", "Vertical acceptance radius of a waypoint / take-off"),
    ParamDef("MIS_YAW_ERR", 12.0, 1.0, 90.0, "deg",
             "Heading error under which a waypoint with a finite yaw (p4) counts as reached "
             "(given up after 5 s, as PX4's MIS_YAW_TMT)"),
    ParamDef("RTL_RETURN_ALT", 1.5, 0.5, 100.0, "m",
             "RTL: climb to at least this altitude above the destination (home or the closest rally point) "
             "before flying there (PX4 default 60 m)"),
    ParamDef("RTL_DESCEND_ALT", 1.0, 0.2, 100.0, "m",
             "RTL: over the destination, descend to this altitude above it (at most the return altitude), "
             "wait RTL_LAND_DELAY, then land (PX4 default 30 m)"),
    ParamDef("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s",
             "RTL: hover this long at RTL_DESCEND_ALT before landing; -1: stay there (PX4's loiter)"),
    # --- land detector ---------------------------------------------------------------------------
    ParamDef("LNDMC_Z_VEL_MAX", 0.25, 0.05, 2.0, "m/s",
             "Land detector: vertical speed below which the vehicle may be on the ground"),
    ParamDef("LNDMC_XY_VEL_MAX", 0.5, 0.05, 5.0, "m/s", "Land detector: horizontal speed limit"),
    ParamDef("LNDMC_LOW_T_THR", 0.5, 0.05, 0.9, "",
             "Land detector: collective thrust below this fraction of the hover thrust (of the "
             "controller's mass estimate), while the setpoint pushes down, counts as ground contact"),
    ParamDef("LNDMC_TRIG_TIME", 0.5, 0.1, 10.0, "s",
             "Land detector: how long ground contact (setpoint pushing down and thrust below "
             "LNDMC_LOW_T_THR, or LAND's descent stopped with thrust below 0.8 of hover) must last "
             "before 'landed'"),
    # --- arming / disarming ----------------------------------------------------------------------
    ParamDef("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s",
             "Auto-disarm this long after landing (-1 or 0: never)"),
    ParamDef("COM_DISARM_PRFLT", 10.0, -1.0, 600.0, "s",
             "Auto-disarm this long after arming if the vehicle does not take off (-1 or 0: never)"),
    ParamDef("COM_ARM_WO_GPS", 0, 0, 1, "",
             "1: allow arming without a valid horizontal position (attitude and altitude still required)",
             type="INT32", values=((0, "Require a position"), (1, "Allow arming without GPS"))),
    # --- failsafes -------------------------------------------------------------------------------
    ParamDef("COM_OF_LOSS_T", 0.5, 0.05, 60.0, "s",
             "Offboard loss timeout: OFFBOARD needs a setpoint this recent to engage and falls back "
             "to HOLD when they stop for this long (SPEC: 0.5 s)"),
    ParamDef("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s",
             "Data-link loss timeout, WALL-CLOCK seconds (ground stations live in real time): no "
             "ground-station HEARTBEAT for this long, after one was seen, triggers NAV_DLL_ACT"),
    ParamDef("NAV_DLL_ACT", 0, 0, 3, "",
             "Data-link loss action: 0 none (PX4 default), 1 HOLD then LAND after COM_DLL_LAND_T, "
             "2 RTL, 3 LAND", type="INT32",
             values=((0, "Disabled"), (1, "Hold mode"), (2, "Return mode"), (3, "Land mode"))),
    ParamDef("COM_DLL_LAND_T", 10.0, 0.0, 600.0, "s",
             "NAV_DLL_ACT 1: hold this long (simulated time) for the link to come back, then land"),
    ParamDef("COM_SNS_LOSS_T", 0.5, 0.05, 5.0, "s",
             "--realtime: no new sensor sample for this long (wall time) while flying: blind landing, "
             "then motors off (shorter gaps: the simulator keeps the last motor command)"),
    ParamDef("COM_SNS_BAD_T", 0.1, 0.02, 5.0, "s",
             "IMU samples unusable (accel or gyro missing, non-finite or out of range) or bit-identical "
             "(a frozen stream) for this long while flying: blind landing, then motors off"),
    ParamDef("COM_POS_FS_DELAY", 1.0, 0.0, 10.0, "s",
             "Position estimate invalid (no GPS fix accepted for 1 s) for this long while flying: LAND"),
    ParamDef("COM_EST_ZREC_T", 3.0, 0.5, 60.0, "s",
             "Estimator divergence: altitude observer in recovery mode (fast gains) this long while "
             "flying (leaky: time out of recovery counts down at a quarter rate), or 3 recoveries "
             "within 10 s: LAND"),
    ParamDef("COM_EST_ALT_ERR", 1.0, 0.1, 20.0, "m",
             "Estimator divergence: low-passed baro innovation of the altitude observer above this for "
             "1 s while flying: LAND"),
    ParamDef("COM_MHAT_BND_T", 3.0, 0.2, 60.0, "s",
             "Mass estimate pinned at a projection bound (ASMC_M_MIN / ASMC_M_MAX) for this long while "
             "airborne: LAND"),
    ParamDef("COM_THR_SAT_T", 1.0, 0.1, 10.0, "s",
             "Low thrust margin: collective thrust saturated (motors at their limit) for this long while "
             "flying: climbs refused until disarmed, LAND"),
    # --- flight envelope (setpoints, commands, mission items) -------------------------------------
    ParamDef("GF_MAX_HOR_DIST", 50.0, 0.0, 10000.0, "m",
             "Horizontal distance from home: targets beyond are refused (commands, mission items) or "
             "clamped to it (offboard setpoints); 0 = no limit (PX4 default 0)"),
    ParamDef("GF_ACTION", 2, 0, 5, "",
             "Geofence breach (the uploaded fence, GF_MAX_HOR_DIST, GF_MAX_VER_DIST) in the air: 0 none, "
             "1 warning, 2 HOLD, 3 RTL, 4 terminate (here: LAND; no flight termination in this SITL), 5 LAND",
             type="INT32", values=((0, "None"), (1, "Warning"), (2, "Hold mode"), (3, "Return mode"),
                                   (4, "Terminate (LAND here)"), (5, "Land mode"))),
    ParamDef("GF_PREDICT", 1, 0, 1, "",
             "Geofence breach predicted from the braking stop point (where the vehicle would come to rest from "
             "its velocity at MPC_ACC_HOR, MPC_JERK_AUTO), so that GF_ACTION acts before the fence is crossed "
             "(PX4 default 1)",
             type="INT32", values=((0, "Disabled"), (1, "Enabled"))),
    ParamDef("GF_MAX_VER_DIST", 30.0, 0.0, 10000.0, "m",
             "Altitude above home: targets above are refused (commands, mission items) or clamped to "
             "it (offboard setpoints); 0 = no limit (PX4 default 0)"),
]
