"""The MAVLink mission protocol (PX4's MavlinkMissionManager): upload (MISSION_COUNT ->
MISSION_REQUEST_INT -> MISSION_ITEM_INT -> MISSION_ACK), download, clear, set current, for the
mission (mission_type 0), the fence (1) and the rally points (2).

Items are validated one by one as they arrive (fc.mission.validate_item, then the flight envelope
and the fence), and the list as a whole at the end (fc.mission.validate_list): the first bad item
ends the upload with its MISSION_ACK result and a STATUSTEXT saying why. As PX4:

* one transfer at a time across all links: another ground station's MISSION_COUNT meanwhile gets
  MAV_MISSION_ERROR (it may try again when this one is done);
* a MISSION_ACK with an error from the uploading ground station cancels its upload;
* the last item sent again after the upload completed (the ground station lost our ACK) is acked
  again;
* MISSION_CLEAR_ALL of type ALL (255) clears the three lists and is acked with type 255.

Retries and timeouts run on the wall clock (the ground station lives in real time).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from fc import mission as M
from fc.modes import SEV_CRITICAL, SEV_ERROR, SEV_INFO, SEV_WARNING

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

UPLOAD_RETRY_S = 0.5  # wall clock
UPLOAD_RETRIES = 6
MISSION_ITEM_XY_SCALE = 1e-7  # degE7 -> deg (global frames) for the float MISSION_ITEM
LOCAL_XY_SCALE = 1e-4  # MISSION_ITEM_INT local x, y: m * 1e4


LIST_NAMES = {M.TYPE_MISSION: "Mission", M.TYPE_FENCE: "Geofence", M.TYPE_RALLY: "Rally points"}


@dataclass
class Upload:
    """The upload in progress (one at a time, all links)."""

    addr: tuple
    sysid: int
    compid: int
    count: int
    mission_type: int = 0
    items: list = field(default_factory=list)
    last_tx: float = 0.0  # wall clock of the last MISSION_REQUEST_INT
    retries: int = 0


class MissionProtocol:
    def __init__(self, server: GcsServer):
        self.s = server
        self.upload: Upload | None = None  # the one transfer in progress (all links)
        self._link = None  # the link it runs on
        self._done: tuple | None = None  # (addr, mission_type, count) of the last completed upload

    def _ack(self, link, peer, result: int, mission_type: int = 0) -> None:
        self.s.send(link, link.enc.mission_ack_encode(peer.sysid, peer.compid, result, mission_type), peer.addr)

    def _request_item(self, link, up: Upload) -> None:
        self.s.send(link, link.enc.mission_request_int_encode(up.sysid, up.compid, len(up.items), up.mission_type),
                    up.addr)
        up.last_tx = time.monotonic()

    def _busy_with_another(self, link, peer) -> bool:
        up = self.upload
        if up is None:
            return False
        if time.monotonic() - up.last_tx >= UPLOAD_RETRY_S * (UPLOAD_RETRIES + 1):
            self.upload = None  # abandoned
            return False
        return up.addr != peer.addr or self._link is not link

    # -- upload ---------------------------------------------------------------------------------
    def on_count(self, link, peer, msg) -> None:
        c = self.s.commander
        mtype = msg.mission_type
        if mtype not in (M.TYPE_MISSION, M.TYPE_FENCE, M.TYPE_RALLY):
            self._ack(link, peer, M.MISSION_INVALID, mtype)
            return
        if self._busy_with_another(link, peer):
            self._ack(link, peer, M.MISSION_ERROR, mtype)  # PX4: one transfer at a time
            return
        self._done = None
        if msg.count == 0:
            self.upload = None
            c.replace_mission([], mtype)
            self._ack(link, peer, M.MISSION_ACCEPTED, mtype)
            return
        if msg.count > M.MAX_ITEMS:
            self._ack(link, peer, M.MISSION_NO_SPACE, mtype)
            return
        up = self.upload = Upload(peer.addr, peer.sysid, peer.compid, int(msg.count), mtype)
        self._link = link
        self._request_item(link, up)

    def on_item(self, link, peer, msg) -> None:
        s = self.s
        mtype = msg.mission_type
        up = self.upload
        if up is None or up.addr != peer.addr or self._link is not link or mtype != up.mission_type:
            d = self._done
            if d is not None and d == (peer.addr, mtype, msg.seq + 1):
                self._ack(link, peer, M.MISSION_ACCEPTED, mtype)  # our ACK was lost: say it again
            return  # not in an upload (a late duplicate): ignore, as PX4 does
        expected = len(up.items)
        if msg.seq != expected:
            if msg.seq > expected:  # out of order: ask again for the one we need (a bounded number of times)
                up.retries += 1
                if up.retries > UPLOAD_RETRIES:
                    self.upload = None
                    self._ack(link, peer, M.MISSION_INVALID_SEQUENCE, mtype)
                    return
                self._request_item(link, up)
            return
        if msg.get_type() == "MISSION_ITEM":
            item = M.item_from_float(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                     msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        else:
            item = M.MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                 msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        result, why = M.validate_item(item, mtype)
        if result == M.MISSION_ACCEPTED:
            result, why = self._item_envelope(item)
        if result == M.MISSION_ACCEPTED and len(up.items) + 1 == up.count:
            result, why = M.validate_list(up.items + [item], mtype)
        if result != M.MISSION_ACCEPTED:
            self.upload = None
            self._ack(link, peer, result, mtype)
            s.statustext(SEV_CRITICAL, f"{LIST_NAMES[mtype]} rejected: {why}")
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(link, up)
            return
        self.upload = None
        self._done = (peer.addr, mtype, up.count)
        s.commander.replace_mission(up.items, mtype)
        self._ack(link, peer, M.MISSION_ACCEPTED, mtype)
        s.statustext(SEV_INFO, f"{LIST_NAMES[mtype]} uploaded: {up.count} items")
        s.flush()

    def _item_envelope(self, item: M.MissionItem) -> tuple[int, str]:
        """Hostile values and the flight envelope (fc/envelope.py) for one uploaded mission item:
        an infinite parameter, a non-finite hold / acceptance radius, or a target outside
        GF_MAX_HOR_DIST / GF_MAX_VER_DIST of home or the fence (known once there is a GPS origin;
        otherwise the mission start checks it) -> the upload is refused with the reason."""
        c = self.s.commander
        for k, v in enumerate((item.param1, item.param2, item.param3, item.param4, item.z), 1):
            if math.isinf(v):
                c.note_refused()
                return M.MISSION_DENIED, f"item {item.seq}: {'altitude' if k == 5 else f'param{k}'} is infinite"
        if item.has_position and abs(item.z) > 1e5:
            c.note_refused()
            return M.MISSION_DENIED, f"item {item.seq}: altitude {item.z:.3g} m is not plausible"
        why = c.mission_item_outside(item)
        if why:
            return M.MISSION_DENIED, why
        if item.command == M.DO_CHANGE_SPEED and math.isfinite(item.param2) and item.param1 in (0.0, 1.0):
            said = c.speed_limit_note(item.param2)
            if said:
                self.s.statustext(SEV_WARNING, f"Mission item {item.seq}: {said} when flown")
        return M.MISSION_ACCEPTED, ""

    def timeouts(self) -> None:
        """Upload retries and time-outs (wall clock); called at a low rate."""
        up = self.upload
        if up is None or time.monotonic() - up.last_tx < UPLOAD_RETRY_S:
            return
        s = self.s
        link = self._link
        if up.retries >= UPLOAD_RETRIES:
            self.upload = None
            s.send(link, link.enc.mission_ack_encode(up.sysid, up.compid, M.MISSION_OPERATION_CANCELLED,
                                                     up.mission_type), up.addr)
            s.statustext(SEV_WARNING, f"{LIST_NAMES[up.mission_type]} upload timed out")
            return
        up.retries += 1
        self._request_item(link, up)

    # -- download, clear, current -----------------------------------------------------------------
    def on_request_list(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        n = len(self.s.commander.store_of(mtype)) if mtype in (M.TYPE_MISSION, M.TYPE_FENCE, M.TYPE_RALLY) else 0
        self.s.send(link, link.enc.mission_count_encode(peer.sysid, peer.compid, n, mtype), peer.addr)

    def on_request(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        store = self.s.commander.store_of(mtype)
        items = store.items if mtype in (M.TYPE_MISSION, M.TYPE_FENCE, M.TYPE_RALLY) else []
        if not (0 <= msg.seq < len(items)):
            self._ack(link, peer, M.MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        cur = 1 if mtype == M.TYPE_MISSION and msg.seq == store.current else 0
        if msg.get_type() == "MISSION_REQUEST":
            scale = MISSION_ITEM_XY_SCALE if it.frame in M.GLOBAL_FRAMES else LOCAL_XY_SCALE
            out = link.enc.mission_item_encode(peer.sysid, peer.compid, it.seq, it.frame, it.command, cur,
                                               it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                               it.x * scale, it.y * scale, it.z, mtype)
        else:
            out = link.enc.mission_item_int_encode(peer.sysid, peer.compid, it.seq, it.frame, it.command, cur,
                                                   it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                                   it.x, it.y, it.z, mtype)
        self.s.send(link, out, peer.addr)

    def on_ack(self, link, peer, msg) -> None:
        """The end of a download (nothing to do), or -- with an error, from the uploading ground
        station -- the cancellation of its upload."""
        up = self.upload
        if (up is not None and up.addr == peer.addr and self._link is link and msg.mission_type == up.mission_type
                and msg.type != M.MISSION_ACCEPTED):
            self.upload = None
            self.s.statustext(SEV_WARNING, f"{LIST_NAMES[up.mission_type]} upload cancelled by the ground station")

    def on_clear_all(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        if mtype not in (M.TYPE_MISSION, M.TYPE_FENCE, M.TYPE_RALLY, M.TYPE_ALL):
            self._ack(link, peer, M.MISSION_INVALID, mtype)
            return
        if self._busy_with_another(link, peer):
            self._ack(link, peer, M.MISSION_ERROR, mtype)
            return
        self.upload = None
        self.s.commander.replace_mission([], mtype)
        self._ack(link, peer, M.MISSION_ACCEPTED, mtype)  # ALL is acked as ALL (PX4)
        self.s.flush()

    def on_set_current(self, link, peer, msg) -> None:
        s = self.s
        if not s.commander.set_mission_current(int(msg.seq)):
            s.statustext(SEV_ERROR, f"Set mission item: no item {msg.seq}")
        s.send(link, s.streams.mission_current(link))
        s.flush()
