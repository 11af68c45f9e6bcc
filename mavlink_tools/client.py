"""A small ground-station client on pymavlink: connect, commands with retries, parameters, missions.

Everything blocks with a timeout and raises :class:`Timeout` (exit 3) or :class:`Refused` (exit 1,
with the vehicle's STATUSTEXT reason when it sent one). Received telemetry is cached in
``Vehicle.state`` and, with ``tlog=``, recorded as a MAVProxy telemetry log.
"""
from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink.mavutil is imported

from pymavlink import mavutil  # noqa: E402

from fc.mission import MissionItem  # noqa: E402
from fc.modes import MODES, parse_mode_name  # noqa: E402

ML = mavutil.mavlink
RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}
MISSION_RESULT_NAMES = {getattr(ML, n): n[len("MAV_MISSION_"):] for n in dir(ML)
                        if n.startswith("MAV_MISSION_") and not n.startswith("MAV_MISSION_TYPE")
                        and isinstance(getattr(ML, n), int)}
LANDED_NAMES = {0: "unknown", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}


class VehicleError(Exception):
    exit_code = 1


class Refused(VehicleError):
    exit_code = 1


class Timeout(VehicleError):
    exit_code = 3


_F32, _I32 = struct.Struct("<f"), struct.Struct("<i")
STATUSTEXT_CHUNK = 50  # characters of one STATUSTEXT; longer texts come in chunks (MAVLink 2 id / chunk_seq)
CHUNK_TIMEOUT_S = 2.0


def int32_as_float(v: int) -> float:
    """PX4's bytewise INT32 parameter encoding: the float whose bytes are the int32's."""
    return _F32.unpack(_I32.pack(v))[0]


def param_value(f: float, param_type: int) -> float:
    """A PARAM_VALUE's value: REAL32 as it is, INT32 (PX4, bytewise) as the integer it carries."""
    return float(_I32.unpack(_F32.pack(f))[0]) if param_type == ML.MAV_PARAM_TYPE_INT32 else f


class StatustextChunks:
    """Reassembles long STATUSTEXTs (MAVLink 2: the same ``id``, ``chunk_seq`` 0, 1, ...; the last
    chunk is the first shorter than 50 characters). ``add`` returns the whole text when complete,
    else None; a text whose chunks stop coming is returned as it is after CHUNK_TIMEOUT_S."""

    def __init__(self):
        self._open: dict[int, tuple[float, dict[int, str]]] = {}

    def add(self, text_id: int, seq: int, text: str) -> str | None:
        if not text_id:
            return text
        now = time.monotonic()
        t0, parts = self._open.setdefault(text_id, (now, {}))
        parts[seq] = text
        if len(text) < STATUSTEXT_CHUNK:
            del self._open[text_id]
            return "".join(parts[k] for k in sorted(parts))
        for k in [k for k, (t, _) in self._open.items() if now - t > CHUNK_TIMEOUT_S]:
            del self._open[k]  # lost the end: drop what was there (bounded)
        return None


def mode_of(custom_mode: int) -> str:
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    for name, mm in MODES.items():
        if mm == (main, sub):
            return name
    return mavutil.interpret_px4_mode(0, custom_mode)


@dataclass
class State:
    armed: bool = False
    mode: str = "?"
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    time_ms: int = 0  # the vehicle's clock (simulated time)
    heartbeat_wall: float = 0.0
    mass_est: float = math.nan
    last: dict = field(default_factory=dict)
    statustext: list = field(default_factory=list)  # (time_ms, severity, text)
    reached: dict = field(default_factory=dict)  # seq -> time_ms
    mission_current: int = -1
    armable: bool = False


class Vehicle:
    def __init__(self, url: str = "udpin:127.0.0.1:14550", timeout: float = 10.0, tlog: str | None = None,
                 source_system: int = 255, source_component: int = 190, on_message=None):
        self.url = url
        self.timeout = timeout
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                   source_component=source_component, dialect="common")
        except Exception as exc:  # bad URL, port in use
            raise VehicleError(f"cannot open {url}: {exc}") from None
        self._tlog = None
        if tlog:
            try:
                self._tlog = open(tlog, "wb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise VehicleError(f"cannot write {tlog}: {exc}") from None
        self.mav = self.conn.mav
        self.state = State()
        self.target = (1, 1)
        self.on_message = on_message
        self._next_hb = 0.0
        self._params: dict[str, tuple[int, float]] = {}
        self._param_types: dict[str, int] = {}  # name -> MAV_PARAM_TYPE, as the vehicle reported it
        self._chunks = StatustextChunks()
        self._param_count = -1
        self._param_error: str | None = None
        self._param_error_code = 0

    def close(self) -> None:
        if self.conn is None:
            return
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError:
                pass
            self._tlog = None
        self.conn.close()
        self.conn = None

    # --- receiving -----------------------------------------------------------------------------
    def _gcs_heartbeat(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            try:
                self.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, ML.MAV_STATE_ACTIVE)
            except OSError:
                pass  # udpin before the vehicle's first packet: nowhere to send yet

    def _recv(self, timeout: float, type=None):  # noqa: A002
        m = self.conn.recv_match(type=type, blocking=True, timeout=timeout)
        if m is not None and self._tlog is not None and m.get_type() != "BAD_DATA":
            # MAVProxy .tlog: 8-byte big-endian microseconds (wall clock) + the raw packet
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + bytes(m.get_msgbuf()))
        return m

    def pump(self, timeout: float = 0.05):
        """Receive (at most) one message; update the state. Returns it or None."""
        self._gcs_heartbeat()
        m = self._recv(timeout)
        if m is None or m.get_type() == "BAD_DATA":
            return None
        if m.get_srcSystem() != self.target[0]:
            return m if m.get_type() != "HEARTBEAT" else None
        self._note(m)
        if self.on_message is not None:
            self.on_message(m)
        return m

    def _note(self, m) -> None:
        s = self.state
        t = m.get_type()
        comp = m.get_srcComponent()
        if hasattr(m, "time_boot_ms"):
            s.time_ms = max(s.time_ms, int(m.time_boot_ms))
        if t == "HEARTBEAT":
            if comp != self.target[1] or m.autopilot == ML.MAV_AUTOPILOT_INVALID:
                return
            s.armed = bool(m.base_mode & ML.MAV_MODE_FLAG_SAFETY_ARMED)
            s.custom_mode = m.custom_mode
            s.mode = mode_of(m.custom_mode)
            s.system_status = m.system_status
            s.heartbeat_wall = time.monotonic()
        elif t == "EXTENDED_SYS_STATE":
            s.landed_state = m.landed_state
        elif t == "SYS_STATUS":
            s.armable = bool(m.onboard_control_sensors_health & ML.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "NAMED_VALUE_FLOAT":
            name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00")
            if name == "MASS_EST":
                s.mass_est = m.value
        elif t == "STATUSTEXT":
            text = m.text.rstrip("\x00") if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
            text = self._chunks.add(m.id, m.chunk_seq, text)
            if text is not None:
                s.statustext.append((s.time_ms, m.severity, text))
        elif t == "MISSION_ITEM_REACHED":
            s.reached.setdefault(m.seq, s.time_ms)
        elif t == "MISSION_CURRENT":
            s.mission_current = m.seq
        elif t == "PARAM_VALUE":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode()
            self._params[name] = (m.param_index, param_value(m.param_value, m.param_type))
            self._param_types[name] = m.param_type
            self._param_count = m.param_count
        elif t == "PARAM_ERROR":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode()
            self._param_error = name
            self._param_error_code = m.error
        s.last[t] = m

    def wait(self, pred, timeout: float | None = None, what: str = "the vehicle"):
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            r = pred()
            if r:
                return r
            if time.monotonic() >= end:
                raise Timeout(f"timed out waiting for {what}")
            self.pump(min(0.05, max(0.0, end - time.monotonic())))

    def connect(self, timeout: float | None = None) -> Vehicle:
        """Wait for an autopilot HEARTBEAT (component 1) and target it."""
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while time.monotonic() < end:
            self._gcs_heartbeat()
            m = self._recv(0.2)
            if m is not None and m.get_type() != "HEARTBEAT":
                continue
            if m is None or m.autopilot == ML.MAV_AUTOPILOT_INVALID or m.get_srcComponent() != 1:
                continue
            self.target = (m.get_srcSystem(), m.get_srcComponent())
            self.conn.target_system, self.conn.target_component = self.target
            self._note(m)
            return self
        raise Timeout(f"no vehicle heartbeat on {self.url} within {self.timeout if timeout is None else timeout:g} s")

    def latest_text(self, since: int = 0, max_severity: int = 4) -> str:
        for _, sev, txt in reversed(self.state.statustext[since:]):
            if sev <= max_severity:
                return txt
        return ""

    # --- commands ------------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout: float = 2.0, retries: int = 4,
                raise_on_refusal: bool = True, before: Callable[[], None] | None = None) -> int:
        """COMMAND_LONG with MAVSDK-like retries; returns MAV_RESULT. A refusal raises Refused with
        the vehicle's reason (its STATUSTEXT) unless ``raise_on_refusal`` is False. ``before`` is
        called before each attempt (OFFBOARD: a fresh setpoint, as MAVSDK streams one)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        n_text = len(self.state.statustext)
        per = timeout / max(1, retries)
        for attempt in range(retries):
            if before is not None:
                before()
            self.mav.command_long_send(self.target[0], self.target[1], command, attempt, *p)
            end = time.monotonic() + per
            while time.monotonic() < end:
                m = self.pump(min(0.05, max(0.0, end - time.monotonic())))
                if m is not None and m.get_type() == "COMMAND_ACK" and m.command == command:
                    if m.result == ML.MAV_RESULT_IN_PROGRESS:
                        end = time.monotonic() + per
                        continue
                    if m.result != ML.MAV_RESULT_ACCEPTED and raise_on_refusal:
                        self.drain(0.1)  # the STATUSTEXT saying why follows the ack
                        why = self.latest_text(n_text) or RESULT_NAMES.get(m.result, str(m.result))
                        raise Refused(f"command {command} {RESULT_NAMES.get(m.result, m.result)}: {why}")
                    return m.result
        raise Timeout(f"no COMMAND_ACK for command {command}")

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump(min(0.05, max(0.0, end - time.monotonic())))

    def arm(self, force: bool = False) -> None:
        self.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)
        self.wait(lambda: self.state.armed, what="the armed heartbeat")

    def disarm(self, force: bool = False) -> None:
        self.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)
        self.wait(lambda: not self.state.armed, what="the disarmed heartbeat")

    def home_alt_amsl(self, timeout: float = 3.0) -> float:
        """Home's altitude AMSL, m (HOME_POSITION: asked for when not seen yet)."""
        if "HOME_POSITION" not in self.state.last:
            for _ in range(3):
                self.command(ML.MAV_CMD_REQUEST_MESSAGE, ML.MAVLINK_MSG_ID_HOME_POSITION, raise_on_refusal=False)
                try:
                    self.wait(lambda: "HOME_POSITION" in self.state.last, timeout=timeout / 3, what="HOME_POSITION")
                    break
                except Timeout:
                    continue
            else:
                raise Timeout("no HOME_POSITION from the vehicle (no GPS fix yet?)")
        return self.state.last["HOME_POSITION"].altitude / 1000.0

    def takeoff(self, alt: float = math.nan) -> None:
        """Take off to ``alt`` m above home (NaN: the vehicle's MIS_TAKEOFF_ALT). NAV_TAKEOFF's p7 is
        AMSL, as on PX4: home AMSL + ``alt`` is sent."""
        p7 = self.home_alt_amsl() + alt if math.isfinite(alt) else math.nan
        self.command(ML.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, p7)

    def land(self) -> None:
        self.command(ML.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def set_mode(self, name: str, before: Callable[[], None] | None = None) -> None:
        """DO_SET_MODE, waiting for the HEARTBEAT in the new mode. ``before``: called before each
        attempt (for OFFBOARD, send the setpoint: in lockstep a retry half a second of wall time
        later is seconds of simulated time, beyond COM_OF_LOSS_T)."""
        mm = parse_mode_name(name)
        if mm is None:
            raise Refused(f"unknown mode {name!r} (known: {', '.join(MODES)})")
        base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ML.MAV_MODE_FLAG_SAFETY_ARMED if self.state.armed else 0)
        self.command(ML.MAV_CMD_DO_SET_MODE, base, mm[0], mm[1], before=before)
        want = (mm[0] << 16) | (mm[1] << 24)
        self.wait(lambda: self.state.custom_mode == want, what=f"mode {name}")

    # --- parameters ----------------------------------------------------------------------------
    def param_list(self, timeout: float | None = None) -> dict[str, float]:
        """Every parameter (INT32 ones as ints): PARAM_REQUEST_LIST, asked again while nothing
        comes, then the gaps one by one by index (as QGroundControl does)."""
        self._params.clear()
        self._param_count = -1
        self.mav.param_request_list_send(*self.target)
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        quiet_until = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = self.pump(0.05)
            if m is not None and m.get_type() == "PARAM_VALUE":
                quiet_until = time.monotonic() + 0.5
            if 0 <= self._param_count <= len(self._params):
                break
            if time.monotonic() > quiet_until and self._param_count < 0:
                self.mav.param_request_list_send(*self.target)  # nothing yet: ask again
                quiet_until = time.monotonic() + 1.0
            if time.monotonic() > quiet_until and self._param_count >= 0:
                # fill the gaps one by one, by index
                have = {i for i, _ in self._params.values()}
                for i in range(self._param_count):
                    if i not in have:
                        self.mav.param_request_read_send(self.target[0], self.target[1], b"", i)
                quiet_until = time.monotonic() + 0.5
        if self._param_count < 0:
            raise Timeout("no PARAM_VALUE received")
        if len(self._params) < self._param_count:
            raise Timeout(f"got {len(self._params)} of {self._param_count} parameters")
        return {n: v for n, (i, v) in sorted(self._params.items(), key=lambda kv: kv[1][0])}

    def param_get(self, name: str, timeout: float = 3.0) -> float:
        self._params.pop(name, None)
        self._param_error = None
        for _ in range(3):
            self.mav.param_request_read_send(self.target[0], self.target[1], name.encode(), -1)
            end = time.monotonic() + timeout / 3
            while time.monotonic() < end:
                self.pump(0.05)
                if name in self._params:
                    return self._params[name][1]
                if self._param_error == name:
                    raise Refused(f"parameter {name}: does not exist")
        raise Timeout(f"no PARAM_VALUE for {name}")

    def param_set(self, name: str, value: float, timeout: float = 3.0) -> float:
        """Set a parameter in its own type (REAL32, or INT32 in PX4's bytewise encoding: the type is
        learnt from the vehicle first when not known yet)."""
        if name not in self._param_types:
            self.param_get(name, timeout)
        ptype = self._param_types.get(name, ML.MAV_PARAM_TYPE_REAL32)
        if ptype == ML.MAV_PARAM_TYPE_INT32 and not float(value).is_integer():
            raise Refused(f"parameter {name} is an integer (INT32): {value:g}")
        wire = int32_as_float(int(value)) if ptype == ML.MAV_PARAM_TYPE_INT32 else float(value)
        self._params.pop(name, None)
        self._param_error = None
        n_text = len(self.state.statustext)
        for _ in range(3):
            self.mav.param_set_send(self.target[0], self.target[1], name.encode(), wire, ptype)
            end = time.monotonic() + timeout / 3
            while time.monotonic() < end:
                self.pump(0.05)
                if self._param_error == name and self._param_error_code == ML.MAV_PARAM_ERROR_DOES_NOT_EXIST:
                    raise Refused(f"parameter {name}: does not exist")
                if self._param_error == name:  # out of range, read only, ...: the old value and a reason follow
                    self.drain(0.2)
                    why = self.latest_text(n_text, 4) or f"PARAM_ERROR {self._param_error_code}"
                    raise Refused(why)
                if name in self._params:
                    got = self._params[name][1]
                    if not math.isclose(got, float(value), rel_tol=1e-6, abs_tol=1e-6):
                        self.drain(0.1)
                        why = self.latest_text(n_text, 4) or "value not accepted"
                        raise Refused(f"{why} (still {got:g})")
                    return got
        raise Timeout(f"no PARAM_VALUE echo for {name}")

    # --- missions ------------------------------------------------------------------------------
    def upload_mission(self, items: list[MissionItem], timeout: float | None = None) -> None:
        n_text = len(self.state.statustext)
        t_out = self.timeout if timeout is None else timeout
        self.mav.mission_count_send(self.target[0], self.target[1], len(items), 0)
        end = time.monotonic() + t_out
        last_tx = time.monotonic()
        while time.monotonic() < end:
            m = self.pump(0.05)
            if m is None:
                if time.monotonic() - last_tx > 1.5:  # our COUNT was lost: send it again
                    self.mav.mission_count_send(self.target[0], self.target[1], len(items), 0)
                    last_tx = time.monotonic()
                continue
            t = m.get_type()
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and getattr(m, "mission_type", 0) == 0:
                last_tx = time.monotonic()
                if not 0 <= m.seq < len(items):
                    continue
                it = items[m.seq]
                if t == "MISSION_REQUEST_INT":
                    self.mav.mission_item_int_send(self.target[0], self.target[1], m.seq, it.frame, it.command,
                                                   1 if m.seq == 0 else 0, it.autocontinue, it.param1, it.param2,
                                                   it.param3, it.param4, it.x, it.y, it.z, 0)
                else:
                    glob = it.frame in (0, 3, 5, 6)
                    k = 1e-7 if glob else 1e-4
                    self.mav.mission_item_send(self.target[0], self.target[1], m.seq, it.frame, it.command,
                                               1 if m.seq == 0 else 0, it.autocontinue, it.param1, it.param2,
                                               it.param3, it.param4, it.x * k, it.y * k, it.z, 0)
            elif t == "MISSION_ACK" and getattr(m, "mission_type", 0) == 0:
                if m.type == ML.MAV_MISSION_ACCEPTED:
                    return
                self.drain(0.1)
                why = self.latest_text(n_text) or MISSION_RESULT_NAMES.get(m.type, str(m.type))
                raise Refused(f"mission upload refused ({MISSION_RESULT_NAMES.get(m.type, m.type)}): {why}")
        raise Timeout("mission upload timed out")

    def download_mission(self, timeout: float | None = None) -> list[MissionItem]:
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        self.mav.mission_request_list_send(self.target[0], self.target[1], 0)
        count = None
        items: dict[int, MissionItem] = {}
        last = time.monotonic()
        while time.monotonic() < end:
            if count is not None and len(items) >= count:
                self.mav.mission_ack_send(self.target[0], self.target[1], ML.MAV_MISSION_ACCEPTED, 0)
                return [items[i] for i in range(count)]
            m = self.pump(0.05)
            if m is None:
                if time.monotonic() - last > 1.0:
                    last = time.monotonic()
                    if count is None:
                        self.mav.mission_request_list_send(self.target[0], self.target[1], 0)
                    else:
                        self.mav.mission_request_int_send(self.target[0], self.target[1], len(items), 0)
                continue
            t = m.get_type()
            if t == "MISSION_COUNT" and count is None:
                count = m.count
                last = time.monotonic()
                if count:
                    self.mav.mission_request_int_send(self.target[0], self.target[1], 0, 0)
            elif t == "MISSION_ITEM_INT" and count is not None and m.seq == len(items):
                items[m.seq] = MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                                           m.param3, m.param4, m.x, m.y, m.z, 0)
                last = time.monotonic()
                if len(items) < count:
                    self.mav.mission_request_int_send(self.target[0], self.target[1], len(items), 0)
        raise Timeout("mission download timed out")

    def clear_mission(self) -> None:
        self.mav.mission_clear_all_send(self.target[0], self.target[1], 0)
        self.wait(lambda: self.state.last.get("MISSION_ACK"), what="MISSION_ACK")
