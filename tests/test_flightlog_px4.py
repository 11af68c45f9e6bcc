"""PX4's topics in the fc's ULog (fc/flightlog.py, PX4_TOPICS), read back with pyulog: the topic
names, field names, types and order are PX4's (the msg/*.msg definitions of PX4-Autopilot, copied
below as the reference), the values are the fc's, and the parameters are typed as PX4 logs them.
The flight: the in-process rig (World + the daemon's FlightStack), logged as the daemon logs."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from pyulog import ULog

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.rig import Rig, hover_scenario  # noqa: E402
from fc.flightlog import PX4_TOPICS, FlightLogger  # noqa: E402

# PX4-Autopilot msg/*.msg: the fields of each logged topic in order (constants and comments left out)
PX4_MSG = {
    "vehicle_local_position": """uint64 timestamp; uint64 timestamp_sample; bool xy_valid; bool z_valid;
        bool v_xy_valid; bool v_z_valid; float32 x; float32 y; float32 z; float32[2] delta_xy;
        uint8 xy_reset_counter; float32 delta_z; uint8 z_reset_counter; float32 vx; float32 vy; float32 vz;
        float32 z_deriv; float32[2] delta_vxy; uint8 vxy_reset_counter; float32 delta_vz; uint8 vz_reset_counter;
        float32 ax; float32 ay; float32 az; float32 heading; float32 heading_var; float32 unaided_heading;
        float32 delta_heading; uint8 heading_reset_counter; bool heading_good_for_control; float32 tilt_var;
        bool xy_global; bool z_global; uint64 ref_timestamp; float64 ref_lat; float64 ref_lon; float32 ref_alt;
        float32 dist_bottom; float32 dist_bottom_var; bool dist_bottom_valid; uint8 dist_bottom_sensor_bitfield;
        float32 eph; float32 epv; float32 evh; float32 evv; bool dead_reckoning; float32 vxy_max;
        float32 vz_max; float32 hagl_min; float32 hagl_max""",
    "vehicle_global_position": """uint64 timestamp; uint64 timestamp_sample; float64 lat; float64 lon; float32 alt;
        float32 alt_ellipsoid; float32 delta_alt; uint8 lat_lon_reset_counter; uint8 alt_reset_counter; float32 eph;
        float32 epv; float32 terrain_alt; bool terrain_alt_valid; bool dead_reckoning""",
    "vehicle_local_position_setpoint": """uint64 timestamp; float32 x; float32 y; float32 z; float32 yaw;
        float32 yawspeed; float32 vx; float32 vy; float32 vz; float32[3] acceleration; float32[3] jerk;
        float32[3] thrust""",
    "vehicle_attitude": """uint64 timestamp; uint64 timestamp_sample; float32[4] q; float32[4] delta_q_reset;
        uint8 quat_reset_counter""",
    "vehicle_attitude_setpoint": """uint64 timestamp; float32 roll_body; float32 pitch_body; float32 yaw_body;
        float32 yaw_sp_move_rate; float32[4] q_d; float32[3] thrust_body; bool reset_integral;
        bool fw_control_yaw_wheel""",
    "vehicle_angular_velocity": """uint64 timestamp; uint64 timestamp_sample; float32[3] xyz;
        float32[3] xyz_derivative; float32 dynamic_range""",
    "actuator_motors": """uint64 timestamp; uint64 timestamp_sample; uint16 reversible_flags;
        float32[12] control""",
    "vehicle_status": """uint64 timestamp; uint64 armed_time; uint64 takeoff_time; uint8 arming_state;
        uint8 latest_arming_reason; uint8 latest_disarming_reason; uint64 nav_state_timestamp;
        uint8 nav_state_user_intention; uint8 nav_state; uint8 executor_in_charge; uint32 valid_nav_states_mask;
        uint32 can_set_nav_states_mask; uint16 failure_detector_status; uint8 hil_state; uint8 vehicle_type;
        bool failsafe; bool failsafe_and_user_took_over; uint8 failsafe_defer_state; bool emergency_declared;
        bool gcs_connection_lost; uint8 gcs_connection_lost_counter; bool high_latency_data_link_lost;
        bool is_vtol; bool is_vtol_tailsitter; bool in_transition_mode; bool in_transition_to_fw;
        uint8 system_type; uint8 system_id; uint8 component_id""",
    "battery_status": """uint64 timestamp; bool connected; float32 voltage_v; float32 voltage_filtered_v;
        float32 current_a; float32 current_filtered_a; float32 current_average_a; float32 discharged_mah;
        float32 remaining; float32 scale; float32 time_remaining_s; float32 temperature; uint8 cell_count;
        uint8 source; uint8 priority; uint16 capacity; uint16 cycle_count; uint16 average_time_to_empty;
        uint16 serial_number; uint16 manufacture_date; uint16 state_of_health; uint16 max_error; uint8 id;
        uint16 interface_error; float32[14] voltage_cell_v; float32 max_cell_voltage_delta; bool is_powering_off;
        bool is_required; uint16 faults; uint32 custom_faults; uint8 warning; uint8 mode""",
    "sensor_combined": """uint64 timestamp; float32[3] gyro_rad; uint32 gyro_integral_dt;
        int32 accelerometer_timestamp_relative; float32[3] accelerometer_m_s2; uint32 accelerometer_integral_dt;
        uint8 accelerometer_clipping; uint8 gyro_clipping; uint8 accel_calibration_count;
        uint8 gyro_calibration_count""",
    "vehicle_gps_position": """uint64 timestamp; uint64 timestamp_sample; uint32 device_id; float64 latitude_deg;
        float64 longitude_deg; float64 altitude_msl_m; float64 altitude_ellipsoid_m; float32 s_variance_m_s;
        float32 c_variance_rad; uint8 fix_type; float32 eph; float32 epv; float32 hdop; float32 vdop;
        int32 noise_per_ms; uint16 automatic_gain_control; uint8 jamming_state; int32 jamming_indicator;
        uint8 spoofing_state; uint8 authentication_state; float32 vel_m_s; float32 vel_n_m_s; float32 vel_e_m_s;
        float32 vel_d_m_s; float32 cog_rad; bool vel_ned_valid; int32 timestamp_time_relative; uint64 time_utc_usec;
        uint8 satellites_used""",
    "hover_thrust_estimate": """uint64 timestamp; uint64 timestamp_sample; float32 hover_thrust;
        float32 hover_thrust_var; float32 accel_innov; float32 accel_innov_var; float32 accel_innov_test_ratio;
        float32 accel_noise_var; bool valid""",
}
_ULOG = {"float32": "float", "float64": "double", "bool": "bool", "uint8": "uint8_t", "uint16": "uint16_t",
         "uint32": "uint32_t", "int32": "int32_t", "uint64": "uint64_t"}


def _px4_fields(topic: str) -> list[tuple[str, str]]:
    out = []
    for decl in PX4_MSG[topic].split(";"):
        t, name = decl.split()
        base, _, n = t.partition("[")
        out.append((_ULOG[base] + (f"[{n}" if n else ""), name))
    return out


def _flight(tmp_path) -> tuple[Path, Rig]:
    r = Rig(hover_scenario(str(ROOT / "scenarios" / "robust_hover.toml")))
    st = r.store
    ints = {n for n in st.names() if st.definition(n).type == "INT32"}
    lg = FlightLogger(tmp_path, params=st.as_dict(), int_params=ints, px4=r.stack)
    st.subscribe(lambda n, v: lg.log_param(n, v, r.core.sample.time_us))
    step = r.step

    def logged_step() -> None:  # as the daemon: the record after each control step
        step()
        c = r.c
        lg.log_step(r.core, c.custom_mode, c.armed, r.core.sample.time_us)

    r.step = logged_step
    r.run(1.0)
    r.take_off(1.0, settle_s=2.0)
    st.set("MPC_LAND_SPEED", 0.5)
    st.set("COM_LOW_BAT_ACT", 2)
    r.run(1.0)
    lg.stop()
    return lg.files[0], r


def test_px4_topics_read_as_px4s(tmp_path):
    path, r = _flight(tmp_path)
    u = ULog(str(path))
    logged = {d.name: d for d in u.data_list}
    for spec in PX4_TOPICS:
        assert spec.name in logged, spec.name
        fmt = u.message_formats[spec.name]
        ours = [(t if n == 0 else f"{t}[{n}]", name) for t, n, name in fmt.fields]
        if spec.name == "mass_estimate":  # ours, not PX4's: its own topic name
            assert [n for _t, n in ours] == ["timestamp", "mass_kg", "hover_thrust_n", "valid", "adapting"]
            continue
        px4 = _px4_fields(spec.name)
        where = {name: i for i, (_t, name) in enumerate(px4)}
        assert all(f in px4 for f in ours), (spec.name, [f for f in ours if f not in px4])  # name and type
        idx = [where[name] for _t, name in ours]
        assert idx == sorted(idx), spec.name  # in PX4's order
        assert ours[0] == ("uint64_t", "timestamp")
    # the values are the fc's: the estimate, the motors, the battery, the mode
    fc = logged["fc_step"].data
    lp = logged["vehicle_local_position"].data
    i = np.searchsorted(fc["timestamp"], lp["timestamp"])
    assert (fc["timestamp"][i] == lp["timestamp"]).all() and np.allclose(fc["z"][i], lp["z"])
    assert lp["z"][-1] < -0.9 and lp["xy_valid"][-1] == 1 and abs(lp["ref_lat"][-1]) > 1.0
    att = logged["vehicle_attitude"].data
    q = np.stack([att[f"q[{k}]"] for k in range(4)])
    assert np.allclose((q ** 2).sum(axis=0), 1.0, atol=1e-5)
    mot = logged["actuator_motors"].data
    armed = logged["vehicle_status"].data["arming_state"] == 2
    assert armed.any() and (~armed).any()
    assert 0.3 < mot["control[0]"][-1] < 0.9 and math.isnan(mot["control[4]"][-1])
    assert logged["vehicle_status"].data["nav_state"][-1] == 4  # AUTO_LOITER (HOLD after the take-off)
    bat = logged["battery_status"].data
    assert bat["remaining"][0] == 1.0 and bat["remaining"][-1] < 1.0 and bat["cell_count"][-1] == 4
    assert abs(bat["voltage_v"][-1] - r.stack.battery_status.voltage_v) < 0.05
    gp = logged["vehicle_global_position"].data
    assert abs(gp["lat"][-1] - r.stack.core.gps.lat_deg) < 1e-5 and abs(gp["alt"][-1] - r.stack.core.gps.alt_m) < 0.5
    gps = logged["vehicle_gps_position"].data
    assert len(set(gps["timestamp_sample"].tolist())) == len(gps["timestamp_sample"])  # each fix once
    assert abs(gps["latitude_deg"][-1] - r.stack.core.gps.lat_deg) < 1e-6
    sp = logged["vehicle_attitude_setpoint"].data
    assert math.isnan(sp["q_d[0]"][0]) and abs(sp["thrust_body[2]"][-1] + 0.5) < 0.3  # not flying; hover
    assert logged["mass_estimate"].data["mass_kg"][-1] > 0.3
    # rates: PX4's logging intervals, in simulated time
    span = (lp["timestamp"][-1] - lp["timestamp"][0]) * 1e-6
    assert len(logged["vehicle_angular_velocity"].data["timestamp"]) > 3 * len(lp["timestamp"]) > 3 * 0.5 * span
    # parameters: PX4's types (INT32 ones as int32_t), changes in flight
    ip = u.initial_parameters
    assert isinstance(ip["SYS_AUTOSTART"], int) and isinstance(ip["MPC_LAND_SPEED"], float)
    changed = {n: v for _t, n, v in u.changed_parameters}
    assert changed["MPC_LAND_SPEED"] == np.float32(0.5) and changed["COM_LOW_BAT_ACT"] == 2
    assert isinstance(changed["COM_LOW_BAT_ACT"], int)
