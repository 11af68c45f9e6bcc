"""Offboard position control in local NED (classic API): take off, fly a square of --side m
through offboard.set_position_ned (SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, position + yaw),
stop offboard (HOLD), land."""
from __future__ import annotations

import math

from mavlink_tools.classic.common import StepFailed, first, run


async def body(s):
    from mavsdk_grpc.offboard import OffboardError, PositionNedYaw
    d = s.drone
    if not await s.step("takeoff", s.takeoff()):
        return

    async def square():
        pv = await first(d.telemetry.position_velocity_ned())
        n0, e0, z = pv.position.north_m, pv.position.east_m, pv.position.down_m
        await d.offboard.set_position_ned(PositionNedYaw(n0, e0, z, 0.0))  # a setpoint before start
        try:
            await d.offboard.start()
        except OffboardError as exc:
            raise StepFailed(f"offboard start: {exc._result.result}") from None
        side = s.a.side
        corners = [(n0 + side, e0), (n0 + side, e0 + side), (n0, e0 + side), (n0, e0)]
        s.summary["corners"] = corners
        for n, e in corners:
            await d.offboard.set_position_ned(PositionNedYaw(n, e, z, 0.0))
            await first(d.telemetry.position_velocity_ned(),
                        lambda p, n=n, e=e: math.hypot(p.position.north_m - n, p.position.east_m - e) < 0.15, 30,
                        f"corner ({n:.2f}, {e:.2f})")
        await d.offboard.stop()
        return f"{side:g} m square"
    if await s.step("offboard square", square()):
        await s.step("land", s.land())


if __name__ == "__main__":
    run(body, "offboard_position_ned", __doc__, side=(float, 1.0, "side of the square, m"))
