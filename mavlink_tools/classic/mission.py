"""A mission (classic API): three waypoints around home at --alt, return to launch after it
(set_return_to_launch_after_mission), upload, arm, start, follow the progress until landed."""
from __future__ import annotations

from fc.geometry import LocalFrame
from mavlink_tools.classic.common import first, run


async def body(s):
    from mavsdk_grpc.mission import MissionItem, MissionPlan
    d = s.drone

    async def upload():
        home = await first(d.telemetry.home())
        f = LocalFrame(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
        items = []
        for n, e in ((1.5, 0.0), (1.5, 1.5), (0.0, 1.5)):
            lat, lon, _ = f.to_global(n, e, 0.0)
            items.append(MissionItem(lat, lon, s.a.alt, 1.0, True, float("nan"), float("nan"),
                                     MissionItem.CameraAction.NONE, float("nan"), float("nan"), 0.3,
                                     float("nan"), float("nan"), MissionItem.VehicleAction.NONE))
        await d.mission.set_return_to_launch_after_mission(True)
        await d.mission.upload_mission(MissionPlan(items))
        return f"{len(items)} waypoints, RTL after"
    if not await s.step("upload", upload()):
        return

    async def fly():
        await d.action.arm()
        s.summary["t"] = [s.t, float("nan")]
        await d.mission.start_mission()
        last = None
        async for pr in d.mission.mission_progress():
            last = pr
            if pr.total and pr.current >= pr.total:
                break
        s.summary["progress"] = [last.current, last.total]
        await first(d.telemetry.in_air(), lambda x: not x, 90, "on the ground after RTL")
        await first(d.telemetry.armed(), lambda x: not x, 20, "disarmed")
        s.summary["t"][1] = s.t
        return f"{last.current}/{last.total}, landed"
    await s.step("mission", fly())


if __name__ == "__main__":
    run(body, "mission", __doc__)
