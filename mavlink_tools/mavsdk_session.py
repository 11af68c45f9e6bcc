"""A PX4 SITL session with MAVSDK 4 (its native Python API, package ``mavsdk``): offboard attitude,
offboard body velocity, position-mode manual control, return to launch.

    python -m mavlink_tools.mavsdk_session [--url udpin://127.0.0.1:14540] [--hover-thrust 0.5]

Connects as a ground station, takes off (action), then

1. ``offboard.set_attitude``: pitch ``--pitch-deg`` nose down on the normalised hover thrust
   (``--hover-thrust`` / cos(pitch), so the vertical thrust stays the hover thrust) for
   ``--attitude-s`` s, then level for 1 s (SET_ATTITUDE_TARGET, quaternion + thrust);
2. ``offboard.set_velocity_body``: forward and right ``--body-speed`` m/s for ``--velocity-s`` s, then
   0 (SET_POSITION_TARGET_LOCAL_NED, frame BODY_NED);
3. ``manual_control``: sticks centred (z 0.5), ``start_position_control`` (POSCTL), the pitch stick
   forward (x ``--stick``) for ``--stick-s`` s, then centred for ``--hold-s`` s (MANUAL_CONTROL at 20 Hz);
4. ``action.return_to_launch``: RTL until landed and disarmed.

Prints ``ok STEP`` / ``FAIL STEP: why`` and ``PHASE name t0 t1`` lines (simulated seconds from the
vehicle's ATTITUDE.time_boot_ms, the clock of the simulator's truth log; every phase lasts that long
in simulated time, whatever the simulator's pace), then ``SUMMARY {json}``;
exit 0 only if every step passed. The flight is judged by the caller against the simulator's
ground truth (tests/test_mavsdk_session.py). MAVSDK can block inside C calls: run this under a hard
process timeout.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time

from mavlink_tools.mavsdk_check import StepFailed
from mavlink_tools.mavsdk_check import first_value as _first  # StepFailed after its timeout


async def main_async(a) -> int:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    summary: dict = {"phases": {}}
    state = {"t": math.nan, "failed": False}

    def say(line: str) -> None:
        print(line, flush=True)

    async def step(name, coro):
        try:
            r = await coro
            say(f"ok {name}" + (f": {r}" if isinstance(r, str) and r else ""))
            return True
        except Exception as exc:  # noqa: BLE001 - a report, not a crash
            state["failed"] = True
            say(f"FAIL {name}: {type(exc).__name__}: {exc}")
            return False

    async def sim_sleep(seconds: float, tick=None) -> None:
        """Wait ``seconds`` of the vehicle's simulated time (whatever pace the simulator keeps),
        calling ``tick()`` (a coroutine function) every 50 ms of wall time."""
        t_end = state["t"] + seconds
        wall_end = time.monotonic() + 10.0 * seconds + 5.0
        while state["t"] < t_end:
            if time.monotonic() > wall_end:
                raise StepFailed("the vehicle's clock stopped")
            if tick is not None:
                await tick()
            await asyncio.sleep(0.05)

    def phase(name: str, t0: float) -> None:
        t1 = state["t"]
        summary["phases"][name] = [t0, t1]
        say(f"PHASE {name} {t0:.3f} {t1:.3f}")

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    bg: list = []
    try:
        await mavsdk.add_any_connection(a.url)
        system = await mavsdk.first_autopilot(a.connect_timeout)
        if system is None:
            say(f"FAIL connect: no autopilot on {a.url} within {a.connect_timeout:g} s")
            return 3
        say("ok connect")
        action, tel = ActionAsync(system), TelemetryAsync(system)
        offboard, manual, direct = OffboardAsync(system), ManualControlAsync(system), MavlinkDirectAsync(system)

        async def clock():  # the vehicle's (simulated) time, from ATTITUDE.time_boot_ms
            async for m in direct.subscribe_message("ATTITUDE"):
                try:
                    state["t"] = json.loads(m.fields_json)["time_boot_ms"] / 1000.0
                except (ValueError, KeyError):
                    continue
        bg.append(asyncio.ensure_future(clock()))

        async def ready():
            await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                         and h.is_armable, a.health_timeout, "health ok")
            await _first(tel.subscribe_flight_mode(), lambda m: m != FlightMode.UNKNOWN, 5, "flight mode")
            end = time.monotonic() + 5
            while not math.isfinite(state["t"]) and time.monotonic() < end:
                await asyncio.sleep(0.05)
            if not math.isfinite(state["t"]):
                raise StepFailed("no ATTITUDE through mavlink_direct (the session clock)")
            return ""
        if not await step("ready", ready()):
            return 1

        async def takeoff():
            await action.set_takeoff_altitude(a.alt)
            await action.arm()
            await action.takeoff()
            p = await _first(tel.subscribe_position(), lambda p: abs(p.relative_altitude_m - a.alt) < 0.1, 30,
                             "take-off altitude")
            await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10, "HOLD after take-off")
            await asyncio.sleep(1.0)
            return f"{p.relative_altitude_m:.2f} m"
        if not await step("takeoff", takeoff()):
            return 1

        async def att():
            th = a.hover_thrust / math.cos(math.radians(a.pitch_deg))
            yaw = (await tel.attitude_euler()).yaw_deg
            summary["yaw_deg"] = yaw
            await offboard.set_attitude(Attitude(0.0, 0.0, yaw, a.hover_thrust))
            await offboard.start()
            await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3, "OFFBOARD")
            t0 = state["t"]

            async def pitched():  # MAVSDK streams the last setpoint itself; refreshed here at 20 Hz
                await offboard.set_attitude(Attitude(0.0, -a.pitch_deg, yaw, th))
            await sim_sleep(a.attitude_s, pitched)
            phase("attitude", t0)
            t0 = state["t"]

            async def level():
                await offboard.set_attitude(Attitude(0.0, 0.0, yaw, a.hover_thrust))
            await sim_sleep(1.0, level)
            phase("level", t0)
            return f"pitch {-a.pitch_deg:g} deg at thrust {th:.3f}"
        if not await step("offboard attitude", att()):
            return 1

        async def body_velocity():
            t0 = state["t"]

            async def moving():
                await offboard.set_velocity_body(VelocityBodyYawspeed(a.body_speed, a.body_speed, 0.0, 0.0))
            await sim_sleep(a.velocity_s, moving)
            phase("body_velocity", t0)

            async def stopped():
                await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
            await sim_sleep(1.5, stopped)
            await offboard.stop()
            await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 3, "HOLD after offboard")
            return f"forward and right {a.body_speed:g} m/s"
        if not await step("offboard body velocity", body_velocity()):
            return 1

        sticks = {"x": 0.0, "y": 0.0, "z": 0.5, "r": 0.0, "on": True}

        async def stick_stream():
            while sticks["on"]:
                await manual.set_manual_control_input(sticks["x"], sticks["y"], sticks["z"], sticks["r"])
                await asyncio.sleep(0.05)

        async def position_control():
            bg.append(asyncio.ensure_future(stick_stream()))
            await asyncio.sleep(0.3)
            await manual.start_position_control()
            await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.POSCTL, 3, "POSCTL")
            await sim_sleep(0.5)
            t0 = state["t"]
            sticks["x"] = a.stick
            await sim_sleep(a.stick_s)
            phase("stick_forward", t0)
            t0 = state["t"]
            sticks["x"] = 0.0
            await sim_sleep(a.hold_s)
            phase("centred", t0)
            return f"x {a.stick:g} for {a.stick_s:g} s, then centred {a.hold_s:g} s"
        if not await step("position control (manual sticks)", position_control()):
            return 1

        async def rtl():
            t0 = state["t"]
            await action.return_to_launch()
            await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3, "RTL mode")
            sticks["on"] = False
            await _first(tel.subscribe_in_air(), lambda x: not x, 60, "on ground after RTL")
            await _first(tel.subscribe_armed(), lambda x: not x, 15, "disarmed after RTL")
            phase("rtl", t0)
            return ""
        await step("return to launch", rtl())
        return 1 if state["failed"] else 0
    finally:
        for t in bg:
            t.cancel()
        print("SUMMARY " + json.dumps(summary), flush=True)
        mavsdk.destroy()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mavlink_tools.mavsdk_session", description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", default="udpin://127.0.0.1:14540")
    ap.add_argument("--alt", type=float, default=1.5, help="take-off altitude, m")
    ap.add_argument("--hover-thrust", type=float, default=0.5, help="normalised hover thrust of the airframe")
    ap.add_argument("--pitch-deg", type=float, default=8.0)
    ap.add_argument("--attitude-s", type=float, default=1.5, help="simulated seconds of the pitched attitude")
    ap.add_argument("--body-speed", type=float, default=0.5)
    ap.add_argument("--velocity-s", type=float, default=3.0)
    ap.add_argument("--stick", type=float, default=0.8)
    ap.add_argument("--stick-s", type=float, default=2.5)
    ap.add_argument("--hold-s", type=float, default=4.0)
    ap.add_argument("--connect-timeout", type=float, default=20.0)
    ap.add_argument("--health-timeout", type=float, default=30.0)
    a = ap.parse_args(argv)
    try:
        return asyncio.run(main_async(a))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
