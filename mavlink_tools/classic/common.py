"""What the classic-API scripts share: arguments, connecting, a simulated-time clock, steps."""
from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time


class StepFailed(Exception):
    pass


def arguments(prog: str, doc: str, **extra) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog=f"python -m mavlink_tools.classic.{prog}", description=doc.split("\n\n")[0])
    ap.add_argument("--url", default="udpin://0.0.0.0:14540", help="the fc's API link (MAVSDK URL)")
    ap.add_argument("--grpc-port", type=int, default=50051, help="port of the embedded mavsdk_server")
    ap.add_argument("--alt", type=float, default=1.5, help="take-off altitude, m")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the vehicle and its health")
    for name, (kind, default, help_) in extra.items():
        ap.add_argument("--" + name.replace("_", "-"), type=kind, default=default, help=help_)
    return ap.parse_args()


async def first(agen, pred=lambda v: True, timeout: float = 10.0, what: str = "a value"):
    """The first item of a classic-API stream satisfying ``pred`` (wall-clock ``timeout``)."""
    async def run():
        async for v in agen:
            if pred(v):
                return v
    try:
        return await asyncio.wait_for(run(), timeout)
    except TimeoutError:
        raise StepFailed(f"timed out after {timeout:g} s waiting for {what}") from None


class Session:
    """A connected System, a simulated-time clock (ATTITUDE time stamps) and the report."""

    def __init__(self, a):
        self.a = a
        self.drone = None
        self.t = math.nan  # simulated seconds (the vehicle's time_boot_ms)
        self.summary: dict = {}
        self.failed = False
        self._bg: list = []

    async def connect(self):
        from mavsdk_grpc import System
        self.drone = d = System(port=self.a.grpc_port)
        await d.connect(system_address=self.a.url)
        await first(d.core.connection_state(), lambda s: s.is_connected, self.a.timeout, "the vehicle")
        self.say("ok connect")

        async def clock():
            async for e in d.telemetry.attitude_euler():
                self.t = e.timestamp_us / 1e6
        self._bg.append(asyncio.ensure_future(clock()))
        await first(d.telemetry.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                    and h.is_armable, self.a.timeout, "health: global position, home, armable")
        end = time.monotonic() + 5.0
        while not math.isfinite(self.t) and time.monotonic() < end:
            await asyncio.sleep(0.05)
        if not math.isfinite(self.t):
            raise StepFailed("no attitude time stamps (the simulated clock)")
        self.say("ok health")
        return d

    async def sleep(self, seconds: float, every: float = 0.05, tick=None):
        """Wait ``seconds`` of simulated time; ``tick()`` (a coroutine function) every ``every`` s of wall."""
        t_end = self.t + seconds
        wall_end = time.monotonic() + 10.0 * seconds + 5.0  # a stopped simulator does not hang the script
        while self.t < t_end and time.monotonic() < wall_end:
            if tick is not None:
                await tick()
            await asyncio.sleep(every)
        if self.t < t_end:
            raise StepFailed("the simulated clock stopped")

    def say(self, line: str) -> None:
        print(line, flush=True)

    async def step(self, name: str, coro) -> bool:
        try:
            r = await coro
            self.say(f"ok {name}" + (f": {r}" if isinstance(r, str) and r else ""))
            return True
        except Exception as exc:  # noqa: BLE001 - a report, not a crash
            self.failed = True
            self.say(f"FAIL {name}: {type(exc).__name__}: {exc}")
            return False

    async def takeoff(self) -> str:
        d = self.drone
        await d.action.set_takeoff_altitude(self.a.alt)
        await d.action.arm()
        self.summary["t"] = [self.t, math.nan]
        await d.action.takeoff()
        p = await first(d.telemetry.position(), lambda p: abs(p.relative_altitude_m - self.a.alt) < 0.15, 40,
                        "the take-off altitude")
        await self.sleep(1.0)
        return f"{p.relative_altitude_m:.2f} m"

    async def land(self) -> str:
        d = self.drone
        await d.action.land()
        await first(d.telemetry.in_air(), lambda x: not x, 60, "on the ground")
        await first(d.telemetry.armed(), lambda x: not x, 20, "disarmed")
        self.summary.setdefault("t", [math.nan, math.nan])[1] = self.t
        return "landed, disarmed"

    def close(self) -> None:
        for t in self._bg:
            t.cancel()
        print("SUMMARY " + json.dumps(self.summary), flush=True)
        if self.drone is not None:
            self.drone._stop_mavsdk_server()  # (the package's own clean-up, also registered at exit)


def main(body, prog: str, doc: str, **extra) -> int:
    """Run ``body(session)`` (a coroutine function returning nothing) as a script."""
    a = arguments(prog, doc, **extra)

    async def go() -> int:
        s = Session(a)
        try:
            if not await s.step("connect and health", s.connect()):
                return 3
            await body(s)
            return 1 if s.failed else 0
        finally:
            s.close()
    try:
        return asyncio.run(go())
    except KeyboardInterrupt:
        return 130


def run(body, prog: str, doc: str, **extra) -> None:
    sys.exit(main(body, prog, doc, **extra))
