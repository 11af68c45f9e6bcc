"""The MAVLink parameter protocol (PX4's MavlinkParametersManager) over the fc's ParamStore:
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE, PARAM_ERROR.

The project's own parameters are REAL32 (type 9); a parameter PX4 declares INT32 (ParamDef.type)
is INT32 (type 6) in PX4's *bytewise* encoding: PARAM_VALUE.param_value carries the int32's four
bytes (MAVSDK, QGC and MAVProxy decode it so for autopilot 12). A PARAM_SET is echoed to every
ground station (PX4 broadcasts changes); a change made elsewhere (another link, the host) is
broadcast at the next flush. Refused, each with a STATUSTEXT saying why and nothing changed:
an unknown name (PARAM_ERROR DOES_NOT_EXIST: MAVSDK fails at once instead of retrying), a
PARAM_SET of the other type (PARAM_ERROR TYPE_MISMATCH, then PARAM_VALUE with the stored value and
type, as PX4 refuses a type mismatch), an out-of-range or non-integer value (PARAM_ERROR
VALUE_OUT_OF_RANGE, then PARAM_VALUE with the old value).

An INT32 PARAM_SET is read bytewise; a ground station that casts instead (ArduPilot's
convention: 1.0 for 1) is understood too when the bytewise reading is out of the parameter's
range and the cast is not (the two never overlap for the ranges these parameters have).
"""
from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc.modes import SEV_ERROR
from fc.params import ParamError

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

PARAM_LIST_BURST = 25  # PARAM_VALUEs of a list transfer sent per pump (a tick or a poll)
WIRE_TYPE = {"FLOAT": ML.MAV_PARAM_TYPE_REAL32, "INT32": ML.MAV_PARAM_TYPE_INT32}
TYPE_NAME = {ML.MAV_PARAM_TYPE_REAL32: "REAL32", ML.MAV_PARAM_TYPE_INT32: "INT32"}
_F32, _I32 = struct.Struct("<f"), struct.Struct("<i")
PARAM_ERROR_TYPE_MISMATCH = 7  # MAV_PARAM_ERROR_TYPE_MISMATCH (common.xml; newer than pymavlink 2.4's enum)


def int32_as_float(v: int) -> float:
    """PX4's bytewise INT32: the float whose four bytes are the int32's."""
    return _F32.unpack(_I32.pack(v))[0]


def float_as_int32(f: float) -> int:
    """The int32 whose four bytes a PARAM_SET's float carries (bytewise)."""
    return _I32.unpack(_F32.pack(f))[0]


def param_name(raw) -> str:
    """param_id (bytes or str, NUL padded) -> str."""
    name = raw if isinstance(raw, str) else raw.decode("ascii", "replace")
    return name.rstrip("\x00")


class ParamProtocol:
    def __init__(self, server: GcsServer):
        self.s = server
        self.store = server.store
        self._from_link: str | None = None  # the name a PARAM_SET is changing right now
        self.pending: list[str] = []  # changed elsewhere: broadcast at the next flush
        self._lists: dict[tuple, list] = {}  # (link index, peer address) -> [link, next index]
        self.store.subscribe(self._on_changed)

    def _on_changed(self, name: str, value: float) -> None:
        if name != self._from_link:
            self.pending.append(name)

    def value_msg(self, link, name: str):
        s = self.store
        v = s.get(name)
        if s.definition(name).type == "INT32":
            return link.enc.param_value_encode(name.encode(), int32_as_float(int(v)), ML.MAV_PARAM_TYPE_INT32,
                                               len(s), s.index(name))
        return link.enc.param_value_encode(name.encode(), float(v), ML.MAV_PARAM_TYPE_REAL32, len(s), s.index(name))

    def _decode_set(self, d, msg) -> float | None:
        """The value a PARAM_SET asks for, or None for a type that is not the parameter's."""
        want = WIRE_TYPE[d.type]
        if msg.param_type != want:
            return None
        if want == ML.MAV_PARAM_TYPE_REAL32:
            return msg.param_value
        v = float_as_int32(msg.param_value)
        f = msg.param_value
        if not d.min <= v <= d.max and math.isfinite(f) and f.is_integer() and d.min <= f <= d.max:
            return f  # a ground station that casts (ArduPilot's convention)
        return float(v)

    def _error(self, link, peer, name: str, index: int, error: int) -> None:
        self.s.send(link, link.enc.param_error_encode(peer.sysid, peer.compid, name.encode()[:16], index, error),
                    peer.addr)

    def flush(self) -> None:
        s = self.s
        while self.pending:
            name = self.pending.pop(0)
            s.send_all(lambda link, name=name: self.value_msg(link, name))

    @property
    def busy(self) -> bool:
        return bool(self._lists)

    def pump(self, budget: int = PARAM_LIST_BURST) -> None:
        """Send the next PARAM_VALUEs of the list transfers in flight (PX4 streams them too)."""
        store = self.store
        n = len(store)
        for key, st in list(self._lists.items()):
            link, i = st
            end = min(n, i + budget)
            for k in range(i, end):
                self.s.send(link, self.value_msg(link, store.name_at(k)), key[1])
            if end >= n:
                del self._lists[key]
            else:
                st[1] = end
    # -- handlers -------------------------------------------------------------------------------
    def on_request_list(self, link, peer, msg) -> None:
        """Start a list transfer to this peer; while one is in flight to it, a repeat is ignored
        (counted as flood: ~170 replies each would make requests an amplifier). A new request after
        the transfer ended (a new client on the same address, a retry) is served."""
        key = (link.index, peer.addr)
        if key in self._lists:
            self.s.rx_error("flood", peer.addr, "PARAM_REQUEST_LIST while one is being answered")
            return
        self._lists[key] = [link, 0]

    def on_request_read(self, link, peer, msg) -> None:
        name = param_name(msg.param_id)
        store = self.store
        if msg.param_index >= 0:
            if msg.param_index < len(store):
                self.s.send(link, self.value_msg(link, store.name_at(msg.param_index)), peer.addr)
            else:
                self._error(link, peer, name, msg.param_index, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        if name in store:
            self.s.send(link, self.value_msg(link, name), peer.addr)
        else:
            self._error(link, peer, name, -1, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)

    def on_set(self, link, peer, msg) -> None:
        s = self.s
        name = param_name(msg.param_id)
        store = self.store
        if name not in store:
            self._error(link, peer, name, -1, ML.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            s.statustext(SEV_ERROR, f"Param {name!r}: unknown"[:120])
            return
        d = store.definition(name)
        value = self._decode_set(d, msg)
        if value is None:
            s.commander.note_refused()
            self._error(link, peer, name, store.index(name), PARAM_ERROR_TYPE_MISMATCH)
            s.send(link, self.value_msg(link, name), peer.addr)
            got = TYPE_NAME.get(msg.param_type, f"type {msg.param_type}")
            s.statustext(SEV_ERROR, f"Param {name}: is {TYPE_NAME[WIRE_TYPE[d.type]]}, set as {got}: not applied")
            return
        self._from_link = name
        try:
            if d.type == "INT32" and not float(value).is_integer():
                raise ParamError(f"{name}: {value:g} is not an integer")
            store.set(name, value)
        except ParamError as exc:
            s.commander.note_refused()
            # not applied: PARAM_ERROR (MAVSDK fails at once instead of retrying), then the old value
            self._error(link, peer, name, store.index(name), ML.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            s.send(link, self.value_msg(link, name), peer.addr)
            s.statustext(SEV_ERROR, f"Param {exc}")
            return
        finally:
            self._from_link = None
        s.send_all(lambda link: self.value_msg(link, name))  # echo to every ground station
