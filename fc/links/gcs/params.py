"""The MAVLink parameter protocol (PX4's MavlinkParametersManager) over the fc's ParamStore:
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE, PARAM_ERROR.

Every value is REAL32 on the wire (type 9). A PARAM_SET is echoed to every ground station (PX4
broadcasts changes); a change made elsewhere (another link, the host) is broadcast at the next
flush. Unknown names get PARAM_ERROR DOES_NOT_EXIST (MAVSDK fails at once instead of retrying);
an out-of-range value is not applied: PARAM_ERROR VALUE_OUT_OF_RANGE, then PARAM_VALUE with the
old value, and a STATUSTEXT saying why.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc.modes import SEV_ERROR
from fc.params import ParamError

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

PARAM_LIST_MIN_S = 1.0  # PARAM_REQUEST_LIST answered at most this often per peer (it sends ~170)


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
        self.store.subscribe(self._on_changed)

    def _on_changed(self, name: str, value: float) -> None:
        if name != self._from_link:
            self.pending.append(name)

    def value_msg(self, link, name: str):
        s = self.store
        return link.enc.param_value_encode(name.encode(), float(s.get(name)), ML.MAV_PARAM_TYPE_REAL32,
                                           len(s), s.index(name))

    def _error(self, link, peer, name: str, index: int, error: int) -> None:
        self.s.send(link, link.enc.param_error_encode(peer.sysid, peer.compid, name.encode()[:16], index, error),
                    peer.addr)

    def flush(self) -> None:
        s = self.s
        while self.pending:
            name = self.pending.pop(0)
            s.send_all(lambda link, name=name: self.value_msg(link, name))

    # -- handlers -------------------------------------------------------------------------------
    def on_request_list(self, link, peer, msg) -> None:
        now = time.monotonic()
        if now - peer.last_param_list < PARAM_LIST_MIN_S:
            self.s.rx_error("flood", peer.addr, "PARAM_REQUEST_LIST repeated")
            return  # ~170 replies each: a repeat flood would be an amplifier
        peer.last_param_list = now
        for name in self.store.names():
            self.s.send(link, self.value_msg(link, name), peer.addr)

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
        self._from_link = name
        try:
            store.set(name, msg.param_value)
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
