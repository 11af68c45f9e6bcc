"""COMMAND_LONG / COMMAND_INT: one handler per MAV_CMD in a dispatch table (PX4's
MavlinkReceiver::handle_message_command_* + the commander's handle_command).

Every command is acknowledged (COMMAND_ACK) at once; a handler returns ``(MAV_RESULT, after)``
where ``after`` (or None) sends what the command asked for after the ACK (REQUEST_MESSAGE).
Unknown commands get UNSUPPORTED; a refused one DENIED with the commander's STATUSTEXT saying why.
A parameter that is +-Inf is refused for every known command (Inf is never meaningful in MAVLink;
NaN means 'unset' in places).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc.commander import FORCE_MAGIC
from fc.modes import ACCEPTED, DENIED, FAILED, SEV_ERROR, SEV_INFO, SEV_WARNING, TEMPORARILY_REJECTED, UNSUPPORTED

if TYPE_CHECKING:  # pragma: no cover
    from .link import GcsLink, Peer
    from .server import GcsServer

INT32_MAX = 2 ** 31 - 1  # COMMAND_INT x / y: 'not set'
MAX_STREAM_RATE_US = 1000  # SET_MESSAGE_INTERVAL: at most 1 kHz
# MAV_FRAME values a positioned COMMAND_INT (DO_REPOSITION, NAV_TAKEOFF) may come in: z relative to
# home (GLOBAL_RELATIVE_ALT and its _INT alias; GLOBAL_TERRAIN_ALT(_INT), treated as relative:
# there is no terrain model) or AMSL
RELATIVE_ALT_FRAMES = (ML.MAV_FRAME_GLOBAL_RELATIVE_ALT, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       ML.MAV_FRAME_GLOBAL_TERRAIN_ALT, ML.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
AMSL_FRAMES = (ML.MAV_FRAME_GLOBAL, ML.MAV_FRAME_GLOBAL_INT)
REPOSITION_FLAG_CHANGE_MODE = ML.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE  # DO_REPOSITION p2 bit 0
RESULT_UNSUPPORTED_FRAME = 9  # MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME (common.xml; newer than pymavlink 2.4)

Result = tuple[int, "Callable[[], None] | None"]


def _f(v) -> float:
    return float(v) if v is not None else math.nan


@dataclass(slots=True)
class Command:
    """One received command: where it came from, its id, its seven parameters (COMMAND_INT: x, y
    in degrees, NaN for INT32_MAX) and its frame (None for COMMAND_LONG)."""

    link: GcsLink
    peer: Peer
    cmd: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int | None


class Commands:
    def __init__(self, server: GcsServer):
        self.s = server
        self.table: dict[int, Callable[[Command], Result]] = {
            ML.MAV_CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            ML.MAV_CMD_NAV_TAKEOFF: self.takeoff,
            ML.MAV_CMD_NAV_LAND: self.land,
            ML.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.rtl,
            ML.MAV_CMD_DO_SET_MODE: self.set_mode,
            ML.MAV_CMD_DO_REPOSITION: self.reposition,
            ML.MAV_CMD_MISSION_START: self.mission_start,
            ML.MAV_CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            ML.MAV_CMD_DO_GRIPPER: self.gripper,
            ML.MAV_CMD_DO_CHANGE_SPEED: self.change_speed,
            ML.MAV_CMD_DO_SET_HOME: self.set_home,
            ML.MAV_CMD_DO_LAND_START: self.land_start,
            ML.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            ML.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            ML.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            ML.MAV_CMD_GET_HOME_POSITION: self.get_home_position,
            ML.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.request_autopilot_capabilities,
            ML.MAV_CMD_INJECT_FAILURE: self.inject_failure,
            # issue 12: parameter storage and reboot (the services' section below)
            ML.MAV_CMD_PREFLIGHT_STORAGE: self.preflight_storage,
            ML.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self.reboot_shutdown,
        }

    # -- the receive side -----------------------------------------------------------------------
    def on_command_long(self, link, peer, msg) -> None:
        self.run(Command(link, peer, msg.command, _f(msg.param1), _f(msg.param2), _f(msg.param3), _f(msg.param4),
                         _f(msg.param5), _f(msg.param6), _f(msg.param7), None))

    def on_command_int(self, link, peer, msg) -> None:
        x = math.nan if msg.x == INT32_MAX else msg.x * 1e-7
        y = math.nan if msg.y == INT32_MAX else msg.y * 1e-7
        self.run(Command(link, peer, msg.command, _f(msg.param1), _f(msg.param2), _f(msg.param3), _f(msg.param4),
                         x, y, _f(msg.z), msg.frame))

    def run(self, k: Command) -> None:
        s = self.s
        try:
            result, after = self.dispatch(k)
        except Exception as exc:  # never leave a command unanswered
            result, after = FAILED, None
            s.commander.event(SEV_ERROR, f"command {k.cmd} failed: {exc}"[:100])
        s.send(k.link, k.link.enc.command_ack_encode(k.cmd, result, 0, 0, k.peer.sysid, k.peer.compid), k.peer.addr)
        if after is not None:
            after()
        s.flush()

    def dispatch(self, k: Command) -> Result:
        h = self.table.get(k.cmd)
        if h is None:
            return UNSUPPORTED, None
        for i, v in enumerate((k.p1, k.p2, k.p3, k.p4, k.p5, k.p6, k.p7), 1):
            if math.isinf(v):
                return self.s.commander.refuse(f"Command {k.cmd}", f"param{i} is infinite")[0], None
        return h(k)

    # -- handlers -------------------------------------------------------------------------------
    def arm_disarm(self, k: Command) -> Result:
        c, now = self.s.commander, self.s.now_us
        force = any(abs(k.p2 - f) < 0.5 for f in FORCE_MAGIC) if math.isfinite(k.p2) else False
        if k.p1 == 1.0:
            return c.arm(now, force)[0], None
        if k.p1 == 0.0:
            return c.disarm(now, force)[0], None
        return c.refuse("Arming", f"param1 {k.p1:g} (use 1 arm, 0 disarm)")[0], None

    def _amsl(self, k: Command, what: str) -> float | Result:
        """p7 as an AMSL altitude (COMMAND_INT: by its frame), or the refusal (a Result)."""
        c = self.s.commander
        z = k.p7
        if k.frame is None or k.frame in AMSL_FRAMES or not math.isfinite(z):
            return z
        if k.frame in RELATIVE_ALT_FRAMES:
            home = c.vehicle_status().home
            if home is None:
                return c.deny(what, "no home position for an altitude relative to it")[0], None
            return home.alt + z
        c.deny(what, f"frame {k.frame} not supported (use GLOBAL 0, GLOBAL_RELATIVE_ALT 3 or their _INT 5, 6)")
        return RESULT_UNSUPPORTED_FRAME, None

    def takeoff(self, k: Command) -> Result:
        """p7 AMSL (PX4, QGroundControl), accepted while disarmed (fc.commander.Commander.takeoff)."""
        alt = self._amsl(k, "Takeoff")
        if isinstance(alt, tuple):
            return alt
        return self.s.commander.takeoff(alt, self.s.now_us)[0], None

    def land(self, k: Command) -> Result:
        return self.s.commander.land(self.s.now_us)[0], None

    def rtl(self, k: Command) -> Result:
        return self.s.commander.rtl(self.s.now_us)[0], None

    def set_mode(self, k: Command) -> Result:
        c = self.s.commander
        p1, p2, p3 = k.p1, k.p2, k.p3
        if not (math.isfinite(p2) and math.isfinite(p3 if p3 == p3 else 0.0)):
            return c.refuse("Mode change", f"mode {p2:g}/{p3:g} is not a number")[0], None
        if not (0 <= p2 <= 255 and (p3 != p3 or 0 <= p3 <= 255)):
            return c.refuse("Mode change", f"mode {p2:g}/{p3:g} out of range")[0], None
        base = int(p1) if math.isfinite(p1) and 0 <= p1 <= 255 else 0
        if not (base & ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and not p2 > 0:
            return c.deny("Mode change", "only PX4 custom modes are supported")[0], None
        # the armed bit of p1 is ignored: DO_SET_MODE never arms or disarms
        return c.set_mode(int(p2), int(p3) if math.isfinite(p3) else 0, self.s.now_us)[0], None

    def reposition(self, k: Command) -> Result:
        """p1 ground speed (<= 0 or NaN: default), p2 MAV_DO_REPOSITION_FLAGS (CHANGE_MODE: switch to
        HOLD; without it only a vehicle in HOLD moves), p4 yaw (rad), p5 / p6 lat / lon (NaN, or
        COMMAND_INT's INT32_MAX: keep), p7 altitude (AMSL; COMMAND_INT by its frame)."""
        c = self.s.commander
        alt = self._amsl(k, "Reposition")
        if isinstance(alt, tuple):
            return alt
        speed = k.p1 if math.isfinite(k.p1) and k.p1 > 0 else math.nan
        flags = int(k.p2) if math.isfinite(k.p2) and 0 <= k.p2 < 2 ** 31 else 0
        return c.reposition(k.p5, k.p6, alt, k.p4, speed, self.s.now_us,
                            change_mode=bool(flags & REPOSITION_FLAG_CHANGE_MODE))[0], None

    def mission_start(self, k: Command) -> Result:
        return self.s.commander.mission_start(k.p1, self.s.now_us)[0], None

    def set_mission_current(self, k: Command) -> Result:
        c = self.s.commander
        if not math.isfinite(k.p1) or not c.set_mission_current(int(k.p1)):
            return c.refuse("Set mission item", f"no item {k.p1:g}")[0], None
        return ACCEPTED, None

    def gripper(self, k: Command) -> Result:
        return self.s.commander.set_gripper(int(k.p2) if math.isfinite(k.p2) else -1)[0], None

    def change_speed(self, k: Command) -> Result:
        """p1 speed type (0 / 1 ground, 2 climb, 3 descent), p2 speed (m/s; -1 no change, -2 default)."""
        return self.s.commander.change_speed(k.p2, k.p1)[0], None

    def set_home(self, k: Command) -> Result:
        """p1 1: here; else p5 / p6 / p7 lat, lon, altitude (AMSL; COMMAND_INT by its frame)."""
        c = self.s.commander
        if math.isfinite(k.p1) and k.p1 >= 0.5:
            return c.set_home()[0], None
        alt = self._amsl(k, "Set home")
        if isinstance(alt, tuple):
            return alt
        if not (math.isfinite(k.p5) and math.isfinite(k.p6) and math.isfinite(alt)):
            return c.refuse("Set home", "latitude, longitude and altitude are needed (or param1 1: here)")[0], None
        return c.set_home(k.p5, k.p6, alt)[0], None

    def land_start(self, k: Command) -> Result:
        return self.s.commander.land_start(self.s.now_us)[0], None

    def set_message_interval(self, k: Command) -> Result:
        s = self.s
        mid = int(k.p1) if math.isfinite(k.p1) else -1
        if mid not in s.streams.builders:
            return UNSUPPORTED, None
        iv = int(k.p2) if math.isfinite(k.p2) else 0
        link = k.link
        if iv == 0:
            link.interval_us.pop(mid, None)
        elif iv < 0:
            link.interval_us[mid] = -1
        else:
            link.interval_us[mid] = max(iv, MAX_STREAM_RATE_US)
        link.next_due.pop(mid, None)
        s.schedule_changed()
        return ACCEPTED, None

    def get_message_interval(self, k: Command) -> Result:
        s = self.s
        mid = int(k.p1) if math.isfinite(k.p1) else -1
        if mid not in s.streams.builders:
            return UNSUPPORTED, None
        iv = s.interval_us(k.link, mid)
        return ACCEPTED, (lambda: s.send(k.link, k.link.enc.message_interval_encode(mid, iv if iv > 0 else -1),
                                         k.peer.addr))

    def request_message(self, k: Command) -> Result:
        s = self.s
        mid = int(k.p1) if math.isfinite(k.p1) else -1
        if mid == COMPONENT_METADATA_ID and s.host.metadata is not None:
            return self.component_metadata(k)
        b = s.streams.builders.get(mid)
        if b is None:
            return UNSUPPORTED, None
        msg = b(k.link)
        if msg is None and mid == ML.MAVLINK_MSG_ID_HOME_POSITION:
            return TEMPORARILY_REJECTED, None  # no home yet (MAVSDK asks again every 2 s)
        return ACCEPTED, (lambda: s.send(k.link, msg, k.peer.addr))

    def get_home_position(self, k: Command) -> Result:
        s = self.s
        msg = s.streams.home_position(k.link)
        if msg is None:
            return TEMPORARILY_REJECTED, None
        return ACCEPTED, (lambda: s.send(k.link, msg, k.peer.addr))

    def request_autopilot_capabilities(self, k: Command) -> Result:
        s = self.s
        return ACCEPTED, (lambda: s.send(k.link, s.streams.autopilot_version(k.link), k.peer.addr))

    def inject_failure(self, k: Command) -> Result:
        """MAV_CMD_INJECT_FAILURE (420): p1 unit, p2 type, p3 instance (fc/failure.py), behind
        SYS_FAILURE_EN; what was done or why not is said in a STATUSTEXT."""
        s = self.s
        if s.inject_failure is None:
            return UNSUPPORTED, None
        result, text = s.inject_failure(k.p1, k.p2, k.p3)
        if result == DENIED:
            return s.commander.deny("Failure injection", text)[0], None
        if text:
            s.commander.event(SEV_WARNING if result == ACCEPTED else SEV_INFO, text)
        return result, None

    # -- issue 12: component metadata, parameter storage, reboot --------------------------------
    def component_metadata(self, k: Command) -> Result:
        """REQUEST_MESSAGE 397: COMPONENT_METADATA, pointing at the general-metadata file on our FTP
        server (fc/param_metadata.py)."""
        s = self.s
        msg = s.host.metadata.message((s.now_us // 1000) & 0xFFFFFFFF)
        return ACCEPTED, (lambda: s.send(k.link, msg, k.peer.addr))

    def preflight_storage(self, k: Command) -> Result:
        """245, as PX4: p1 0 load the parameter file, 1 save it, 2 reset to defaults (fc/paramfile.py:
        MAV_SYS_ID and SYS_AUTOSTART, the instance's identity, are kept); refused while armed."""
        s = self.s
        saver = s.host.param_saver
        if saver is None:
            return UNSUPPORTED, None
        if s.commander.armed:
            s.commander.deny("Parameter storage", "disarm first")
            return TEMPORARILY_REJECTED, None
        result, text = saver.storage_command(k.p1, keep=STORAGE_KEEP)
        s.commander.event(SEV_INFO if result == ACCEPTED else SEV_WARNING, text)
        return result, None

    def reboot_shutdown(self, k: Command) -> Result:
        """246, as PX4's commander: p1 0 nothing (ACCEPTED; p2.. address other components), 1 restart
        the flight software (disarmed only; fc.stack.FlightStack.restart, after the ACK), 2 shutdown
        and 3 bootloader are DENIED (SITL: stop the process to shut it down)."""
        s = self.s
        c = s.commander
        p1 = int(k.p1) if math.isfinite(k.p1) and 0 <= k.p1 <= 255 else -1
        if p1 == 0:
            return ACCEPTED, None
        if p1 != 1 or s.host.on_reboot is None:
            c.deny("Reboot", "only param1 1 (reboot the autopilot) is supported; stop the process to shut down")
            return DENIED, None
        if c.armed:
            return c.deny("Reboot", "disarm first")[0], None
        reboot = s.host.on_reboot

        def after() -> None:
            s.flush()  # what the old commander still has to say
            s.statustext(SEV_WARNING, "Rebooting: the flight software restarts (parameters, mission, fence and "
                         "rally points kept)")
            reboot()
        return ACCEPTED, after


COMPONENT_METADATA_ID = 397  # not in pymavlink 2.4.50's dialect (fc/param_metadata.py encodes it)
STORAGE_KEEP = ("MAV_SYS_ID", "SYS_AUTOSTART")  # PREFLIGHT_STORAGE reset: the instance's identity (fc/cli.py)

__all__ = ["Command", "Commands", "INT32_MAX"]
