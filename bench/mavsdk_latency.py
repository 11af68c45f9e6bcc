"""MAVSDK response times against a real SITL stack at `sim-bridge --speed 1` (wall clock).

    python -m bench.mavsdk_latency [--repeat N]    # prints one JSON object

For every MAVSDK action call (arm, takeoff, hold, land, set_takeoff_altitude, param set) the wall
time from the call to its return (MAVSDK returns on the COMMAND_ACK / PARAM_VALUE), and for arming
the time from the call until MAVSDK's own telemetry reports armed. Disarm is the auto-disarm after
touchdown (not an action call). Medians over ``--repeat``
arm/disarm cycles. MAVSDK can block inside C calls: `make bench` runs this under a hard timeout.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time

from mavlink_tools.launch import SitlStack, repo_root


async def _measure(url: str, repeat: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection(url)
    system = await mavsdk.first_autopilot(20.0)
    if system is None:
        raise RuntimeError(f"no autopilot on {url}")
    action = ActionAsync(system)
    tele = TelemetryAsync(system)
    param = ParamAsync(system)
    async for h in tele.subscribe_health():
        if h.is_armable and h.is_home_position_ok:
            break
    times: dict[str, list[float]] = {k: [] for k in
                                      ("arm", "armed_visible", "takeoff", "hold", "land",
                                       "set_takeoff_altitude", "param_set")}

    async def timed(name: str, coro):
        t = time.perf_counter()
        await coro
        times[name].append(time.perf_counter() - t)

    armed_seen: list[tuple[float, bool]] = []  # (perf_counter, armed) from MAVSDK's telemetry

    async def watch_armed():
        async for a in tele.subscribe_armed():
            armed_seen.append((time.perf_counter(), a))

    watcher = asyncio.ensure_future(watch_armed())
    await asyncio.sleep(0.5)

    async def wait_armed(since: float, want: bool, timeout: float = 5.0) -> float:
        end = time.perf_counter() + timeout
        while time.perf_counter() < end:
            for t, a in armed_seen:
                if t >= since and a == want:
                    return t
            await asyncio.sleep(0.001)
        raise RuntimeError(f"MAVSDK never reported armed={want}")

    for _ in range(repeat):
        await timed("set_takeoff_altitude", action.set_takeoff_altitude(1.0))
        await timed("param_set", param.set_param_float("MPC_LAND_SPEED", 0.7))
        t = time.perf_counter()
        await action.arm()
        times["arm"].append(time.perf_counter() - t)
        times["armed_visible"].append(await wait_armed(t, True) - t)
        await timed("takeoff", action.takeoff())
        await asyncio.sleep(3.0)
        await timed("hold", action.hold())
        await timed("land", action.land())
        async for in_air in tele.subscribe_in_air():
            if not in_air:
                break
        end = time.perf_counter() + 30.0  # touchdown, then the auto-disarm
        while armed_seen[-1][1] and time.perf_counter() < end:
            await asyncio.sleep(0.01)
        await asyncio.sleep(1.0)
    watcher.cancel()
    out = {f"mavsdk_{k}_s_p50": round(statistics.median(v), 4) for k, v in times.items() if v}
    out["mavsdk_action_s_max"] = round(max(max(v) for k, v in times.items() if v and k != "armed_visible"), 4)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.mavsdk_latency")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    with SitlStack(scenario=str(repo_root() / "scenarios" / "mass_change.toml"), speed=1.0,
                   duration_s=0, fc_args=["--quiet"], sim_args=["--quiet"]) as stack:
        res = asyncio.run(_measure(f"udpin://127.0.0.1:{stack.gcs_port}", a.repeat))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
