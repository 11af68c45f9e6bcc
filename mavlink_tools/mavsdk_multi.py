"""Several vehicles in one MAVSDK session: every system on one connection, each flown or left alone.

    python -m mavlink_tools.mavsdk_multi [--url udpin://0.0.0.0:14550] --systems 2 [--fly SYSID]

Waits until ``--systems`` autopilots are seen on the connection (as QGroundControl's vehicle
selector does), prints their system ids, then (with ``--fly``) arms that one through MAVSDK's
action plugin, takes off to MIS_TAKEOFF_ALT and returns to launch, while checking that every other
system stays disarmed. Prints ``ok STEP`` / ``FAIL STEP: why`` lines and a final ``SUMMARY {json}``;
exit 0 only if every step passed. Run it under a hard process timeout (MAVSDK can block in C calls).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time


async def main_async(a) -> int:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from mavlink_tools.mavsdk_check import first_value

    summary: dict = {"sysids": [], "steps": {}}
    failed = False

    def report(step: str, ok: bool, detail: str = "") -> None:
        nonlocal failed
        failed |= not ok
        summary["steps"][step] = ("ok" if ok else "FAIL") + (f": {detail}" if detail else "")
        print(("ok " if ok else "FAIL ") + step + (f": {detail}" if detail else ""), flush=True)

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await mavsdk.add_any_connection(a.url)
        end = time.monotonic() + a.connect_timeout
        systems = []
        while time.monotonic() < end:
            systems = [s for s in await mavsdk.get_systems() if await s.has_autopilot()]
            if len(systems) >= a.systems:
                break
            await asyncio.sleep(0.2)
        ids = sorted([await s.get_system_id() for s in systems])
        summary["sysids"] = ids
        report("systems", len(ids) >= a.systems, f"system ids {ids}")
        if failed or a.fly is None:
            return 0 if not failed else 1
        by_id = {await s.get_system_id(): s for s in systems}
        if a.fly not in by_id:
            report("fly", False, f"no system {a.fly}")
            return 1
        others = [TelemetryAsync(s) for i, s in by_id.items() if i != a.fly]
        action, tel = ActionAsync(by_id[a.fly]), TelemetryAsync(by_id[a.fly])

        async def step(name: str, coro) -> bool:
            try:
                r = await coro
                report(name, True, r if isinstance(r, str) else "")
                return True
            except Exception as exc:  # noqa: BLE001 - a report, not a crash
                report(name, False, f"{type(exc).__name__}: {exc}")
                return False

        async def health():
            await first_value(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 30, "armable")

        async def fly():
            await action.arm()
            await action.takeoff()
            await first_value(tel.subscribe_position(), lambda p: p.relative_altitude_m > 0.8, 30, "1 m up")
            for o in others:  # the other vehicles never armed meanwhile
                if await first_value(o.subscribe_armed(), lambda _x: True, 5, "armed state"):
                    raise RuntimeError("another system is armed")
            return "took off to 1 m, the others disarmed"

        async def rtl():
            await action.return_to_launch()
            await first_value(tel.subscribe_armed(), lambda x: not x, 60, "landed and disarmed after RTL")
            return "landed, disarmed"

        if await step("health", health()) and await step("takeoff", fly()):
            await step("return_to_launch", rtl())
        return 0 if not failed else 1
    finally:
        print("SUMMARY " + json.dumps(summary), flush=True)
        mavsdk.destroy()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m mavlink_tools.mavsdk_multi", description=__doc__.split("\n\n")[0])
    p.add_argument("--url", default="udpin://0.0.0.0:14550", help="MAVSDK connection URL")
    p.add_argument("--systems", type=int, default=2, help="autopilots to wait for")
    p.add_argument("--fly", type=int, default=None, metavar="SYSID", help="arm, take off and RTL this system")
    p.add_argument("--connect-timeout", type=float, default=20.0)
    a = p.parse_args(argv)
    return asyncio.run(main_async(a))


if __name__ == "__main__":
    sys.exit(main())
