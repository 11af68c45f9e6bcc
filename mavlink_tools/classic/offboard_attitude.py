"""Offboard attitude (classic API): take off, offboard.set_attitude (SET_ATTITUDE_TARGET: a
quaternion and a normalised thrust): roll --roll-deg right on --hover-thrust / cos(roll), then level;
stop offboard (HOLD), land."""
from __future__ import annotations

import math

from mavlink_tools.classic.common import StepFailed, first, run


async def body(s):
    from mavsdk_grpc.offboard import Attitude, OffboardError
    d = s.drone
    if not await s.step("takeoff", s.takeoff()):
        return

    async def fly():
        yaw = (await first(d.telemetry.attitude_euler())).yaw_deg
        h = s.a.hover_thrust
        await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, h))
        try:
            await d.offboard.start()
        except OffboardError as exc:
            raise StepFailed(f"offboard start: {exc._result.result}") from None
        th = h / math.cos(math.radians(s.a.roll_deg))
        t0 = s.t

        async def roll():
            await d.offboard.set_attitude(Attitude(s.a.roll_deg, 0.0, yaw, th))
        await s.sleep(1.5, tick=roll)
        s.summary["roll_phase"] = [t0, s.t]

        async def level():
            await d.offboard.set_attitude(Attitude(0.0, 0.0, yaw, h))
        await s.sleep(1.0, tick=level)
        await d.offboard.stop()
        return f"roll {s.a.roll_deg:g} deg at thrust {th:.3f}"
    if await s.step("offboard attitude", fly()):
        await s.step("land", s.land())


if __name__ == "__main__":
    run(body, "offboard_attitude", __doc__, roll_deg=(float, 5.0, "roll, deg (right)"),
        hover_thrust=(float, 0.5, "normalised hover thrust of the airframe"))
