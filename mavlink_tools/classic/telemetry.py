"""Telemetry (classic API): position, home, attitude, flight mode, armed, in air, health, battery,
as PX4's example prints them; no flight."""
from __future__ import annotations

from mavlink_tools.classic.common import first, run


async def body(s):
    d = s.drone

    async def read():
        p = await first(d.telemetry.position())
        h = await first(d.telemetry.home())
        e = await first(d.telemetry.attitude_euler())
        fm = await first(d.telemetry.flight_mode())
        armed = await first(d.telemetry.armed())
        in_air = await first(d.telemetry.in_air())
        ok = await first(d.telemetry.health_all_ok())
        b = await first(d.telemetry.battery(), timeout=5.0)
        s.summary.update(latitude_deg=p.latitude_deg, longitude_deg=p.longitude_deg,
                         relative_altitude_m=p.relative_altitude_m, home_alt_m=h.absolute_altitude_m,
                         yaw_deg=e.yaw_deg, flight_mode=fm.name, armed=armed, in_air=in_air, health_ok=ok,
                         battery_v=b.voltage_v, battery_pct=b.remaining_percent)
        for k, v in s.summary.items():
            s.say(f"  {k}: {v}")
        return ""
    await s.step("telemetry", read())


if __name__ == "__main__":
    run(body, "telemetry", __doc__)
