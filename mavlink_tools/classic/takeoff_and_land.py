"""Take off to --alt with action.takeoff, hover --hover-s, land (classic API, as PX4's example)."""
from __future__ import annotations

from mavlink_tools.classic.common import run


async def body(s):
    if not await s.step("takeoff", s.takeoff()):
        return
    await s.step("hover", s.sleep(s.a.hover_s))
    await s.step("land", s.land())


if __name__ == "__main__":
    run(body, "takeoff_and_land", __doc__, hover_s=(float, 3.0, "simulated seconds of hover"))
