"""MAVSDK client for the failure-injection tests (tests/test_faults.py), run in a subprocess with a
hard timeout (MAVSDK can block inside C calls). Connects as a ground station on
``udpin://127.0.0.1:PORT``, injects failures with MAVSDK's failure plugin (MAV_CMD_INJECT_FAILURE)
and prints one JSON line: {"ok": bool, "cases": [...], "texts": [...]}.

    python tests/mavsdk_failure_client.py PORT JOB

JOBs (each but ``disabled`` first sets SYS_FAILURE_EN to 1 with MAVSDK's set_param_int, as PX4's
examples do; each case: arm, take off, inject in the hover, wait until the vehicle is disarmed on
the ground, clear the failure with OK):
  imu       gyro OFF, accel OFF (IMU unusable: blind landing), gyro + accel STUCK (IMU frozen)
  nav       baro OFF (altitude lost: LAND), GPS OFF (position lost: LAND)
  ground    mag OFF on the ground (arming refused, mag unhealthy), then OK and an arming that
            works; motor 1 OFF while armed on the ground, then OK; an unsupported pair
  disabled  an injection with SYS_FAILURE_EN 0 (MAVSDK refuses it itself: DISABLED)
"""
from __future__ import annotations

import asyncio
import json
import sys
import time
import traceback

from mavlink_tools.mavsdk_check import first_value as _first  # StepFailed after its timeout


async def main(port: int, job: str) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.failure import FailureAsync, FailureError, FailureType, FailureUnit
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mavsdk.first_autopilot(20.0)
    if system is None:
        return {"ok": False, "error": "no autopilot"}
    action, tel = ActionAsync(system), TelemetryAsync(system)
    failure = None  # (made once SYS_FAILURE_EN is set: the plugin reads it when it is made)
    texts: list[str] = []
    state = {"armed": False, "in_air": False, "rel_alt": 0.0}

    async def listen_text():
        async for st in tel.subscribe_status_text():
            texts.append(st.text)

    async def listen_armed():
        async for a in tel.subscribe_armed():
            state["armed"] = bool(a)

    async def listen_in_air():
        async for a in tel.subscribe_in_air():
            state["in_air"] = bool(a)

    async def listen_position():
        async for p in tel.subscribe_position():
            state["rel_alt"] = p.relative_altitude_m

    tasks = [asyncio.ensure_future(f()) for f in (listen_text, listen_armed, listen_in_air, listen_position)]

    async def until(pred, timeout: float, what: str) -> float:
        t0 = time.monotonic()
        while not pred():
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}; state {state}; "
                                   f"texts {texts[-12:]}")
            await asyncio.sleep(0.02)
        return time.monotonic() - t0

    async def arm_when_armable(timeout: float = 30.0) -> None:
        t0 = time.monotonic()
        while True:
            try:
                await action.arm()
                break
            except ActionError:
                if time.monotonic() - t0 > timeout:
                    raise
                await asyncio.sleep(0.3)
        await until(lambda: state["armed"], 5.0, "armed")

    async def fly(alt: float = 1.5) -> None:
        await action.set_takeoff_altitude(alt)
        await arm_when_armable()
        await action.takeoff()
        await until(lambda: state["in_air"] and state["rel_alt"] > alt - 0.15, 30.0, f"hover at {alt} m")
        await asyncio.sleep(0.3)

    async def inject(unit, ftype, instance: int = 0) -> str:
        try:
            await failure.inject(unit, ftype, instance)
            return "SUCCESS"
        except FailureError as exc:
            return exc.result.name

    async def case(name: str, failures: list, expect_text: str) -> dict:
        try:
            await fly()
        except RuntimeError as exc:
            raise RuntimeError(f"{name}: before the injection: {exc}") from None
        n0 = len(texts)
        results = [await inject(u, t) for u, t in failures]
        wait = await until(lambda: not state["armed"] and not state["in_air"]
                           and any(t.startswith("Disarmed") for t in texts[n0:]), 60.0, f"{name}: landed, disarmed")
        said = [t for t in texts[n0:] if expect_text in t]
        cleared = [await inject(u, FailureType.OK) for u, _ in failures]
        return {"case": name, "inject": results, "clear": cleared, "said": said, "disarmed_after_s": round(wait, 2),
                "texts": texts[n0:][-8:]}

    cases = []
    try:
        await _first(tel.subscribe_health_all_ok(), lambda ok: ok, 30.0, "health all ok")
        if job != "disabled":  # as PX4's examples do: enable failure injection, an INT32 parameter
            from mavsdk.asyncio.plugins.param import ParamAsync

            param = ParamAsync(system)
            await param.set_param_int("SYS_FAILURE_EN", 1)
            if await param.get_param_int("SYS_FAILURE_EN") != 1:
                return {"ok": False, "error": "SYS_FAILURE_EN did not read back as 1"}
        failure = FailureAsync(system)
        if job == "imu":
            cases.append(await case("gyro off", [(FailureUnit.SENSOR_GYRO, FailureType.OFF)], "Sensor data unusable"))
            cases.append(await case("accel off", [(FailureUnit.SENSOR_ACCEL, FailureType.OFF)], "Sensor data unusable"))
            cases.append(await case("imu stuck", [(FailureUnit.SENSOR_GYRO, FailureType.STUCK),
                                                  (FailureUnit.SENSOR_ACCEL, FailureType.STUCK)], "Sensor data frozen"))
        elif job == "nav":
            cases.append(await case("baro off", [(FailureUnit.SENSOR_BARO, FailureType.OFF)], "Altitude estimate lost"))
            cases.append(await case("gps off", [(FailureUnit.SENSOR_GPS, FailureType.OFF)], "Position estimate lost"))
        elif job == "ground":
            n0 = len(texts)
            r = await inject(FailureUnit.SENSOR_MAG, FailureType.OFF)
            await asyncio.sleep(1.0)
            try:
                await action.arm()
                armed = "ARMED"
            except ActionError as exc:
                armed = exc.result.name
            await asyncio.sleep(0.5)  # (the refusal's STATUSTEXT)
            cases.append({"case": "mag off", "inject": [r], "arm": armed,
                          "said": [t for t in texts[n0:] if "mag" in t]})
            cases.append({"case": "mag ok", "inject": [await inject(FailureUnit.SENSOR_MAG, FailureType.OK)]})
            await arm_when_armable()  # (motors at MOT_SPIN_ARM on the ground)
            await asyncio.sleep(0.2)
            n0 = len(texts)
            r = await inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
            await asyncio.sleep(0.3)
            r2 = await inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 1)
            await asyncio.sleep(0.2)
            cases.append({"case": "motor 1 off", "inject": [r, r2], "said": texts[n0:][-4:]})
            await action.disarm()
            cases.append({"case": "unsupported", "inject": [await inject(FailureUnit.SENSOR_GYRO, FailureType.GARBAGE),
                                                            await inject(FailureUnit.SENSOR_AIRSPEED, FailureType.OFF)]})
        elif job == "disabled":
            cases.append({"case": "disabled", "inject": [await inject(FailureUnit.SENSOR_GPS, FailureType.OFF)],
                          "said": texts[-3:]})
        else:
            return {"ok": False, "error": f"unknown job {job!r}"}
        return {"ok": True, "cases": cases, "texts": texts[-40:]}
    finally:
        for t in tasks:
            t.cancel()


if __name__ == "__main__":
    try:
        out = asyncio.run(main(int(sys.argv[1]), sys.argv[2]))
    except Exception as exc:  # noqa: BLE001 - the test reads the JSON line
        out = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()[-2000:]}
    print(json.dumps(out), flush=True)
    sys.stdout.flush()
    import os

    os._exit(0)  # MAVSDK's threads can keep the interpreter from exiting
