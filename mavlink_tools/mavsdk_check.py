"""Fly the vehicle with MAVSDK (the C++ library through its Python bindings) and report each step.

    python -m mavlink_tools.mavsdk_check [--url udpin://127.0.0.1:14550] [--plan missions/payload_drop.plan]
                                         [--mass-kg 0.486 --mass-tol-pct 5] [--skip-flight]

Connects as a ground station, waits for health (calibration, local/global position, home,
armable), checks a take-off while disarmed (accepted, TAKEOFF mode, as PX4) and refusals (offboard
without setpoints, a parameter that does not exist, an out-of-range value), reads / sets / reads
back MIS_TAKEOFF_ALT, arms, takes off, moves in OFFBOARD, repositions with goto_location, returns
to launch (landed, disarmed), uploads the plan (imported by MAVSDK's own QGC importer), arms,
starts it and flies it, reading MASS_EST through mavlink_direct, and ends landed and disarmed.
Prints ``ok STEP`` / ``FAIL STEP: why`` lines and a final JSON summary; exit 0 only if every step
passed. MAVSDK can block inside C calls: run this under a hard process timeout.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time

from fc.geometry import LocalFrame


class StepFailed(Exception):
    pass


async def first_value(agen, pred, timeout: float, what: str):
    """The first value of the async generator ``agen`` with ``pred(value)``; StepFailed after ``timeout`` s."""
    async def run():
        async for v in agen:
            if pred(v):
                return v
    try:
        return await asyncio.wait_for(run(), timeout)
    except TimeoutError:
        raise StepFailed(f"timed out after {timeout:g} s waiting for {what}") from None


async def main_async(a) -> int:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    results: dict[str, str] = {}
    summary: dict = {"steps": results}
    failed = False

    def ok(step: str, detail: str = "") -> None:
        results[step] = "ok" + (f": {detail}" if detail else "")
        print(f"ok {step}" + (f": {detail}" if detail else ""), flush=True)

    def fail(step: str, why: str) -> None:
        nonlocal failed
        failed = True
        results[step] = f"FAIL: {why}"
        print(f"FAIL {step}: {why}", flush=True)

    async def step(name, coro):
        try:
            r = await coro
            ok(name, r if isinstance(r, str) else "")
            return True
        except Exception as exc:  # noqa: BLE001 - a report, not a crash
            fail(name, f"{type(exc).__name__}: {exc}")
            return False

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await mavsdk.add_any_connection(a.url)
        t0 = time.monotonic()
        system = await mavsdk.first_autopilot(a.connect_timeout)
        if system is None:
            fail("connect", f"no autopilot on {a.url} within {a.connect_timeout:g} s")
            return 3
        ok("connect", f"{time.monotonic() - t0:.1f} s")
        action, tel, param = ActionAsync(system), TelemetryAsync(system), ParamAsync(system)
        offboard, mission, direct = OffboardAsync(system), MissionRawAsync(system), MavlinkDirectAsync(system)

        # MASS_EST and STATUSTEXT in the background
        mass: list[tuple[float, float]] = []
        texts: list[str] = []

        async def listen_mass():
            async for m in direct.subscribe_message("NAMED_VALUE_FLOAT"):
                try:
                    f = json.loads(m.fields_json)
                except ValueError:
                    continue
                if str(f.get("name", "")).rstrip("\x00") == "MASS_EST":
                    mass.append((time.monotonic(), float(f["value"])))

        async def listen_text():
            async for t in tel.subscribe_status_text():
                texts.append(t.text)

        bg = [asyncio.ensure_future(listen_mass()), asyncio.ensure_future(listen_text())]

        async def health():
            await first_value(tel.subscribe_health(),
                         lambda h: (h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
                                    and h.is_magnetometer_calibration_ok and h.is_local_position_ok
                                    and h.is_global_position_ok and h.is_home_position_ok and h.is_armable),
                         a.health_timeout, "health all ok")
            return "calibration, local/global position, home, armable"
        if not await step("health", health()):
            return 1

        async def home():
            hp = await first_value(tel.subscribe_home(), lambda h: math.isfinite(h.latitude_deg), 5, "home")
            summary["home"] = [hp.latitude_deg, hp.longitude_deg, hp.absolute_altitude_m]
            return f"{hp.latitude_deg:.6f} {hp.longitude_deg:.6f} {hp.absolute_altitude_m:.1f} m"
        await step("home", home())

        async def mode_hold():
            fm = await first_value(tel.subscribe_flight_mode(), lambda m: m != FlightMode.UNKNOWN, 5, "flight mode")
            if fm != FlightMode.HOLD:
                raise StepFailed(f"flight mode {fm.name}, expected HOLD")
            return fm.name
        await step("flight mode decoded", mode_hold())

        # --- refusals ------------------------------------------------------------------------
        async def expect_error(coro, what):
            try:
                await coro
            except Exception as exc:  # noqa: BLE001
                return f"refused ({type(exc).__name__}: {getattr(exc, 'result', exc)})"
            raise StepFailed(f"{what} was accepted")
        async def takeoff_disarmed():  # PX4 / QGroundControl: accepted, TAKEOFF mode, the climb starts on arming
            await action.takeoff()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 3, "TAKEOFF mode")
            await action.hold()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 3, "HOLD")
            return "accepted (TAKEOFF mode, disarmed), then HOLD"
        await step("takeoff accepted while disarmed", takeoff_disarmed())
        await step("refuse offboard without setpoints", expect_error(offboard.start(), "offboard without setpoints"))

        async def bad_range():
            t = time.monotonic()
            r = await expect_error(param.set_param_float("MPC_LAND_SPEED", 99.0), "MPC_LAND_SPEED = 99")
            v = await param.get_param_float("MPC_LAND_SPEED")
            return f"{r} in {time.monotonic() - t:.2f} s, still {v:g}"

        async def bad_param():
            t = time.monotonic()
            await expect_error(param.get_param_float("NO_SUCH_PARAM"), "get of an unknown parameter")
            return f"unknown parameter refused in {time.monotonic() - t:.2f} s"
        await step("refuse unknown parameter", bad_param())
        await step("refuse out-of-range parameter", bad_range())

        # --- parameters ----------------------------------------------------------------------
        async def params():
            v0 = await param.get_param_float("MIS_TAKEOFF_ALT")
            await action.set_takeoff_altitude(a.takeoff_alt)
            v1 = await param.get_param_float("MIS_TAKEOFF_ALT")
            if abs(v1 - a.takeoff_alt) > 1e-4:
                raise StepFailed(f"read back {v1}, set {a.takeoff_alt}")
            # an INT32 parameter, PX4's bytewise encoding (set_param_int / get_param_int)
            g0 = await param.get_param_int("GF_ACTION")
            await param.set_param_int("GF_ACTION", 1)
            g1 = await param.get_param_int("GF_ACTION")
            await param.set_param_int("GF_ACTION", g0)
            if g1 != 1:
                raise StepFailed(f"GF_ACTION read back {g1}, set 1")
            allp = await param.get_all_params()
            n, ni = len(allp.float_params), len(allp.int_params)
            summary["param_count"] = n + ni
            return f"MIS_TAKEOFF_ALT {v0:g} -> {v1:g}; GF_ACTION {g0} -> 1 -> {g0}; {n} float + {ni} int params listed"
        await step("params read/set/read back", params())

        if a.skip_flight:
            return 1 if failed else 0

        # --- flight --------------------------------------------------------------------------
        async def arm():
            await action.arm()
            await first_value(tel.subscribe_armed(), lambda x: x, 3, "armed")
            return ""
        if not await step("arm", arm()):
            return 1

        async def takeoff():
            await action.takeoff()
            await first_value(tel.subscribe_in_air(), lambda x: x, 10, "in air")
            p = await first_value(tel.subscribe_position(),
                             lambda p: abs(p.relative_altitude_m - a.takeoff_alt) < 0.1, 30, "take-off altitude")
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10, "HOLD after take-off")
            return f"{p.relative_altitude_m:.2f} m, HOLD"
        if not await step("takeoff", takeoff()):
            return 1

        async def offboard_move():
            pv = await tel.position_velocity_ned()
            n0, e0 = pv.position.north_m, pv.position.east_m
            z = -a.takeoff_alt
            await offboard.set_position_ned(PositionNedYaw(n0, e0, z, 0.0))
            await offboard.start()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3, "OFFBOARD")
            await offboard.set_position_ned(PositionNedYaw(n0 + 1.0, e0, z, 0.0))
            p = await first_value(tel.subscribe_position_velocity_ned(),
                             lambda p: abs(p.position.north_m - (n0 + 1.0)) < 0.15 and abs(p.position.east_m - e0) < 0.15,
                             20, "the offboard setpoint")
            await offboard.stop()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 3, "HOLD after offboard")
            return f"moved 1 m north to ({p.position.north_m:.2f}, {p.position.east_m:.2f})"
        await step("offboard move", offboard_move())

        async def goto():
            pos = await tel.position()
            lat, lon, _ = LocalFrame(pos.latitude_deg, pos.longitude_deg, 0.0).to_global(0.0, 1.0, 0.0)  # 1 m east
            await action.goto_location(lat, lon, pos.absolute_altitude_m, 0.0)
            pv0 = await tel.position_velocity_ned()
            e_target = pv0.position.east_m + 1.0
            p = await first_value(tel.subscribe_position_velocity_ned(),
                             lambda p: abs(p.position.east_m - e_target) < 0.2, 20, "the goto target")
            return f"east {p.position.east_m:.2f} m"
        await step("goto_location (DO_REPOSITION)", goto())

        async def rtl():
            await action.return_to_launch()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3, "RTL mode")
            await first_value(tel.subscribe_in_air(), lambda x: not x, 40, "on ground after RTL")
            await first_value(tel.subscribe_armed(), lambda x: not x, 15, "auto-disarm after RTL")
            pv = await tel.position_velocity_ned()
            d = math.hypot(pv.position.north_m, pv.position.east_m)
            if d > 0.5:
                raise StepFailed(f"landed {d:.2f} m from home")
            return f"landed {d:.2f} m from home, disarmed"
        if not await step("return_to_launch", rtl()):
            return 1

        # --- mission with a payload drop ----------------------------------------------------
        async def fly_mission():
            imp = await mission.import_qgroundcontrol_mission(a.plan)
            items = imp.mission_items
            if not items:
                raise StepFailed("MAVSDK imported no items")
            await mission.upload_mission(items)
            down = await mission.download_mission()
            if len(down) != len(items):
                raise StepFailed(f"downloaded {len(down)} items, uploaded {len(items)}")
            # MAVSDK's order: arm, then start (its arm switches a vehicle in MISSION to HOLD first, as
            # PX4 once required); QGroundControl's MISSION-then-arm is tested with pymavlink
            await action.arm()
            await first_value(tel.subscribe_armed(), lambda x: x, 3, "armed")
            await mission.start_mission()
            await first_value(tel.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, 3, "MISSION")
            last = None
            async for pr in mission.subscribe_mission_progress():
                last = pr
                # MASS_EST when the item after the drop (the loiter) is done
                if "mass_after_drop" not in summary and pr.current > a.mass_item and mass:
                    summary["mass_after_drop"] = mass[-1][1]
                if pr.total and pr.current >= pr.total:
                    break
            summary["mission_progress"] = [last.current, last.total]
            return f"{len(items)} items, finished ({last.current}/{last.total})"
        mission_ok = await step("mission upload/download/fly", asyncio.wait_for(fly_mission(), a.mission_timeout))

        async def landed():
            await first_value(tel.subscribe_in_air(), lambda x: not x, 30, "on ground")
            await first_value(tel.subscribe_armed(), lambda x: not x, 15, "auto-disarm")
            return "on ground, disarmed"
        await step("landed and disarmed", landed())

        async def mass_check():
            if not mass:
                raise StepFailed("no MASS_EST received through mavlink_direct")
            summary["mass_est_samples"] = len(mass)
            summary["mass_est_last"] = mass[-1][1]
            m = summary.get("mass_after_drop")
            if m is None:
                raise StepFailed(f"no MASS_EST when item {a.mass_item} was reached")
            if a.mass_kg is None:
                return f"{len(mass)} samples, {m:.3f} kg after item {a.mass_item}"
            err = 100 * (m - a.mass_kg) / a.mass_kg
            if abs(err) > a.mass_tol_pct:
                raise StepFailed(f"MASS_EST {m:.3f} kg vs {a.mass_kg} kg ({err:+.1f} %)")
            return f"{m:.3f} kg after item {a.mass_item} ({err:+.1f} %), {len(mass)} samples"
        if mission_ok:
            await step("MASS_EST via mavlink_direct", mass_check())
        summary["statustext"] = texts[-20:]
        for t in bg:
            t.cancel()
        return 1 if failed else 0
    finally:
        print("SUMMARY " + json.dumps(summary), flush=True)
        mavsdk.destroy()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mavlink_tools.mavsdk_check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default="udpin://127.0.0.1:14550")
    ap.add_argument("--plan", default="missions/payload_drop.plan")
    ap.add_argument("--takeoff-alt", type=float, default=1.2)
    ap.add_argument("--mass-item", type=int, default=4,
                    help="MASS_EST is read when this item (the loiter after the drop) is done (default 4)")
    ap.add_argument("--mass-kg", type=float, default=None, help="expected MASS_EST then (the post-drop mass)")
    ap.add_argument("--mass-tol-pct", type=float, default=5.0)
    ap.add_argument("--connect-timeout", type=float, default=20.0)
    ap.add_argument("--health-timeout", type=float, default=30.0)
    ap.add_argument("--mission-timeout", type=float, default=120.0)
    ap.add_argument("--skip-flight", action="store_true", help="connection, health, refusals and params only")
    a = ap.parse_args(argv)
    try:
        return asyncio.run(main_async(a))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
