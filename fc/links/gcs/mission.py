"""The MAVLink mission protocol (PX4's MavlinkMissionManager): upload (MISSION_COUNT ->
MISSION_REQUEST_INT -> MISSION_ITEM_INT -> MISSION_ACK), download, clear, set current.

Items are validated one by one as they arrive (fc.mission.validate_item, then the flight
envelope): the first bad item ends the upload with its MISSION_ACK result and a STATUSTEXT saying
why. Retries and timeouts run on the wall clock (the ground station lives in real time). Fence and
rally lists (mission_type 1, 2) are not stored: an empty one is accepted (QGC uploads those with
every plan), anything else is UNSUPPORTED.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as ML

from fc import mission as M
from fc.modes import SEV_CRITICAL, SEV_ERROR, SEV_INFO, SEV_WARNING

if TYPE_CHECKING:  # pragma: no cover
    from .server import GcsServer

UPLOAD_RETRY_S = 0.5  # wall clock
UPLOAD_RETRIES = 6
MISSION_ITEM_XY_SCALE = 1e-7  # degE7 -> deg (global frames) for the float MISSION_ITEM
LOCAL_XY_SCALE = 1e-4  # MISSION_ITEM_INT local x, y: m * 1e4


@dataclass
class Upload:
    """A mission upload in progress on one link."""

    addr: tuple
    sysid: int
    compid: int
    count: int
    items: list = field(default_factory=list)
    last_tx: float = 0.0  # wall clock of the last MISSION_REQUEST_INT
    retries: int = 0


class MissionProtocol:
    def __init__(self, server: GcsServer):
        self.s = server
        self.uploads: dict[int, Upload] = {}  # link index -> upload in progress

    def _ack(self, link, peer, result: int, mission_type: int = 0) -> None:
        self.s.send(link, link.enc.mission_ack_encode(peer.sysid, peer.compid, result, mission_type), peer.addr)

    def _request_item(self, link, up: Upload) -> None:
        self.s.send(link, link.enc.mission_request_int_encode(up.sysid, up.compid, len(up.items), 0), up.addr)
        up.last_tx = time.monotonic()

    # -- upload ---------------------------------------------------------------------------------
    def on_count(self, link, peer, msg) -> None:
        c = self.s.commander
        mtype = msg.mission_type
        if mtype != ML.MAV_MISSION_TYPE_MISSION:
            # no geofence / rally support: an empty one is fine (QGC uploads those with every plan)
            self._ack(link, peer, M.MISSION_ACCEPTED if msg.count == 0 else M.MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            self.uploads.pop(link.index, None)
            c.replace_mission([])
            self._ack(link, peer, M.MISSION_ACCEPTED)
            return
        if msg.count > M.MAX_ITEMS:
            self._ack(link, peer, M.MISSION_NO_SPACE)
            return
        up = self.uploads.get(link.index)
        if up is not None and up.addr != peer.addr and time.monotonic() - up.last_tx < UPLOAD_RETRY_S * UPLOAD_RETRIES:
            self._ack(link, peer, M.MISSION_DENIED)  # another GCS is uploading
            return
        up = self.uploads[link.index] = Upload(peer.addr, peer.sysid, peer.compid, int(msg.count))
        self._request_item(link, up)

    def on_item(self, link, peer, msg) -> None:
        s = self.s
        mtype = msg.mission_type
        up = self.uploads.get(link.index)
        if up is None or up.addr != peer.addr or mtype != 0:
            return  # not in an upload (a late duplicate): ignore, as PX4 does
        expected = len(up.items)
        if msg.seq != expected:
            if msg.seq > expected:  # out of order: ask again for the one we need (a bounded number of times)
                up.retries += 1
                if up.retries > UPLOAD_RETRIES:
                    del self.uploads[link.index]
                    self._ack(link, peer, M.MISSION_INVALID_SEQUENCE)
                    return
                self._request_item(link, up)
            return
        if msg.get_type() == "MISSION_ITEM":
            item = M.item_from_float(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                     msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        else:
            item = M.MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                 msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
        result, why = M.validate_item(item)
        if result == M.MISSION_ACCEPTED:
            result, why = self._item_envelope(item)
        if result != M.MISSION_ACCEPTED:
            del self.uploads[link.index]
            self._ack(link, peer, result)
            s.statustext(SEV_CRITICAL, f"Mission rejected: {why}")
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(link, up)
            return
        del self.uploads[link.index]
        s.commander.replace_mission(up.items)
        self._ack(link, peer, M.MISSION_ACCEPTED)
        s.statustext(SEV_INFO, f"Mission uploaded: {up.count} items")
        s.flush()

    def _item_envelope(self, item: M.MissionItem) -> tuple[int, str]:
        """Hostile values and the flight envelope (fc/envelope.py) for one uploaded mission item:
        an infinite parameter, a non-finite hold / acceptance radius, or a target outside
        GF_MAX_HOR_DIST / GF_MAX_VER_DIST of home (known once there is a GPS origin; otherwise the
        mission start checks it) -> the upload is refused with the reason."""
        c = self.s.commander
        for k, v in enumerate((item.param1, item.param2, item.param3, item.param4, item.z), 1):
            if math.isinf(v):
                c.note_refused()
                return M.MISSION_DENIED, f"item {item.seq}: {'altitude' if k == 5 else f'param{k}'} is infinite"
        if item.is_nav and abs(item.z) > 1e5:
            c.note_refused()
            return M.MISSION_DENIED, f"item {item.seq}: altitude {item.z:.3g} m is not plausible"
        why = c.mission_item_outside(item)
        if why:
            return M.MISSION_DENIED, why
        if item.command == M.DO_CHANGE_SPEED and math.isfinite(item.param2):
            said = c.speed_limit_note(item.param2)
            if said:
                self.s.statustext(SEV_WARNING, f"Mission item {item.seq}: {said} when flown")
        return M.MISSION_ACCEPTED, ""

    def timeouts(self) -> None:
        """Upload retries and time-outs (wall clock); called at a low rate."""
        now = time.monotonic()
        s = self.s
        for link in s.links:
            up = self.uploads.get(link.index)
            if up is None or now - up.last_tx < UPLOAD_RETRY_S:
                continue
            if up.retries >= UPLOAD_RETRIES:
                del self.uploads[link.index]
                s.send(link, link.enc.mission_ack_encode(up.sysid, up.compid, M.MISSION_OPERATION_CANCELLED, 0),
                       up.addr)
                s.statustext(SEV_WARNING, "Mission upload timed out")
                continue
            up.retries += 1
            self._request_item(link, up)

    # -- download, clear, current -----------------------------------------------------------------
    def on_request_list(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        n = len(self.s.commander.mission) if mtype == ML.MAV_MISSION_TYPE_MISSION else 0
        self.s.send(link, link.enc.mission_count_encode(peer.sysid, peer.compid, n, mtype), peer.addr)

    def on_request(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        mission = self.s.commander.mission
        items = mission.items if mtype == 0 else []
        if not (0 <= msg.seq < len(items)):
            self._ack(link, peer, M.MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        cur = 1 if msg.seq == mission.current else 0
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
        pass  # end of a download: nothing to do

    def on_clear_all(self, link, peer, msg) -> None:
        mtype = msg.mission_type
        if mtype in (ML.MAV_MISSION_TYPE_MISSION, ML.MAV_MISSION_TYPE_ALL):
            self.uploads.pop(link.index, None)
            self.s.commander.replace_mission([])
        self._ack(link, peer, M.MISSION_ACCEPTED, mtype if mtype != ML.MAV_MISSION_TYPE_ALL else 0)
        self.s.flush()

    def on_set_current(self, link, peer, msg) -> None:
        s = self.s
        if not s.commander.set_mission_current(int(msg.seq)):
            s.statustext(SEV_ERROR, f"Set mission item: no item {msg.seq}")
        s.send(link, s.streams.mission_current(link))
        s.flush()

