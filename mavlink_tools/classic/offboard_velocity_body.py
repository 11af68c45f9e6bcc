"""Offboard velocity in the body frame (classic API): take off, offboard.set_velocity_body
(SET_POSITION_TARGET_LOCAL_NED, frame BODY_NED): forward, turn at a yaw rate, right, stop; land."""
from __future__ import annotations

from mavlink_tools.classic.common import StepFailed, first, run


async def body(s):
    from mavsdk_grpc.offboard import OffboardError, VelocityBodyYawspeed
    d = s.drone
    if not await s.step("takeoff", s.takeoff()):
        return

    async def fly():
        await d.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        try:
            await d.offboard.start()
        except OffboardError as exc:
            raise StepFailed(f"offboard start: {exc._result.result}") from None
        legs = [("forward", VelocityBodyYawspeed(s.a.speed, 0.0, 0.0, 0.0)),
                ("turn", VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0)),
                ("right", VelocityBodyYawspeed(0.0, s.a.speed, 0.0, 0.0)),
                ("stop", VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))]
        yaw0 = (await first(d.telemetry.attitude_euler())).yaw_deg
        for name, v in legs:
            t0 = s.t

            async def send(v=v):
                await d.offboard.set_velocity_body(v)
            await s.sleep(2.0, tick=send)
            s.summary[name] = [t0, s.t]
        yaw1 = (await first(d.telemetry.attitude_euler())).yaw_deg
        s.summary["yaw_turned_deg"] = (yaw1 - yaw0 + 540.0) % 360.0 - 180.0
        await d.offboard.stop()
        return f"turned {s.summary['yaw_turned_deg']:.0f} deg"
    if await s.step("offboard body velocity", fly()):
        await s.step("land", s.land())


if __name__ == "__main__":
    run(body, "offboard_velocity_body", __doc__, speed=(float, 0.5, "m/s of the legs"))
