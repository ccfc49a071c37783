"""The MAVLink mission protocol (mavlink.io/en/services/mission.html) for missions, geofence and rally points.

Upload: MISSION_COUNT -> the vehicle requests every item with MISSION_REQUEST_INT (re-requesting after
``RETRY_S`` without an answer, giving up after ``MAX_RETRIES``) -> MISSION_ACK with a MAV_MISSION_RESULT. The new
plan replaces the old one only when every item arrived and the whole plan validates, as PX4 does (a refused or
abandoned upload leaves the stored plan untouched). Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> the
client requests items (MISSION_REQUEST_INT -> MISSION_ITEM_INT, MISSION_REQUEST -> MISSION_ITEM) -> the client's
MISSION_ACK. MISSION_CLEAR_ALL clears one plan or all (255). Partial uploads (MISSION_WRITE_PARTIAL_LIST) replace
the items start..end of the stored plan. The validation (frames, commands, parameters, jump targets, fence
vertex counts) lives in px4mix.mavlink.mission_items; this module only moves items and answers.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from px4mix.mavlink.mission_items import MissionItem, plan_id, validate_plan
from px4mix.mavlink.modes import MissionType

log = logging.getLogger(__name__)

RETRY_S = 1.0  # sim s before an unanswered MISSION_REQUEST_INT is repeated (MAVLink default 1.5 s; lockstep runs faster)
MAX_RETRIES = 20
CAPACITY = {MissionType.MISSION: 1000, MissionType.FENCE: 256, MissionType.RALLY: 32}


@dataclass
class _Upload:
    mission_type: MissionType
    count: int
    peer: object
    link_state: object
    src: tuple[int, int]
    start: int = 0  # partial upload: first index replaced
    items: list = field(default_factory=list)
    next_seq: int = 0
    last_request_s: float = -math.inf
    retries: int = 0


class MissionProtocol:
    """Stores the three plans and runs one upload at a time. ``send(ls, msg, peer)`` transmits; ``notify(sev,
    text)`` sends STATUSTEXT; ``on_plan_changed(mission_type)`` tells the navigator a plan was replaced."""

    def __init__(self, send, notify, on_plan_changed, validate_context=None):
        self.plans: dict[MissionType, list[MissionItem]] = {t: [] for t in MissionType}
        self.plan_ids: dict[MissionType, int] = {t: 0 for t in MissionType}
        self._send = send
        self._notify = notify
        self._on_plan_changed = on_plan_changed
        self._upload: _Upload | None = None
        self.validate_context = validate_context  # callable -> dict of params the validator needs
        self.results: list[tuple[MissionType, int]] = []  # every upload's MAV_MISSION_RESULT (for tests / stats)

    # --- messages from a client -------------------------------------------------------------------------------

    def on_count(self, ls, peer, m, t_s: float) -> None:
        mt = _mission_type(m)
        if mt is None:
            return self._ack(ls, peer, m, mav.MAV_MISSION_UNSUPPORTED, getattr(m, "mission_type", 0))
        if m.count > CAPACITY[mt]:
            self._notify_text(f"{mt.name.lower()} upload refused: {m.count} items, capacity {CAPACITY[mt]}")
            return self._ack(ls, peer, m, mav.MAV_MISSION_NO_SPACE, mt)
        if m.count == 0:
            self._commit(mt, [], 0, replace_all=True)
            return self._ack(ls, peer, m, mav.MAV_MISSION_ACCEPTED, mt)
        self._upload = _Upload(mt, int(m.count), peer, ls, (m.get_srcSystem(), m.get_srcComponent()))
        self._request_next(t_s)

    def on_partial_list(self, ls, peer, m, t_s: float) -> None:
        mt = _mission_type(m)
        plan = self.plans.get(mt, []) if mt is not None else []
        start, end = int(m.start_index), int(m.end_index)
        if end == -1:
            end = len(plan) - 1
        if mt is None or not 0 <= start <= end < len(plan):
            return self._ack(ls, peer, m, mav.MAV_MISSION_INVALID_SEQUENCE, getattr(m, "mission_type", 0))
        self._upload = _Upload(mt, end - start + 1, peer, ls, (m.get_srcSystem(), m.get_srcComponent()), start=start)
        self._upload.next_seq = start
        self._request_next(t_s)

    def on_item(self, ls, peer, m, t_s: float) -> None:
        """MISSION_ITEM_INT or MISSION_ITEM (float lat/lon, converted to 1e-7 deg integers for global frames)."""
        up = self._upload
        mt = _mission_type(m)
        if up is None or mt != up.mission_type:
            return self._ack(ls, peer, m, mav.MAV_MISSION_DENIED if up is None else mav.MAV_MISSION_INVALID,
                             getattr(m, "mission_type", 0))
        if m.seq != up.next_seq:
            if m.seq < up.next_seq:  # a duplicate of an item already stored: the next request went missing
                up.last_request_s = -math.inf
                self._request_next(t_s)
            else:
                self._finish(mav.MAV_MISSION_INVALID_SEQUENCE, f"item {m.seq} out of sequence (expected {up.next_seq})")
            return
        up.items.append(MissionItem.from_message(m))
        up.next_seq += 1
        up.retries = 0
        if up.next_seq - up.start >= up.count:
            self._complete()
        else:
            up.last_request_s = -math.inf
            self._request_next(t_s)

    def on_request_list(self, ls, peer, m, t_s: float) -> None:
        mt = _mission_type(m)
        if mt is None:
            return self._ack(ls, peer, m, mav.MAV_MISSION_UNSUPPORTED, getattr(m, "mission_type", 0))
        self._send(ls, mav.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(),
                                                         len(self.plans[mt]), int(mt)), peer)

    def on_request(self, ls, peer, m, t_s: float, as_int: bool) -> None:
        mt = _mission_type(m)
        plan = self.plans.get(mt, []) if mt is not None else []
        if not 0 <= m.seq < len(plan):
            return self._ack(ls, peer, m, mav.MAV_MISSION_INVALID_SEQUENCE, getattr(m, "mission_type", 0))
        item = plan[m.seq]
        current = 1 if (mt == MissionType.MISSION and m.seq == self.current_seq) else 0
        self._send(ls, item.to_message(m.get_srcSystem(), m.get_srcComponent(), as_int, current), peer)

    def on_ack(self, ls, peer, m, t_s: float) -> None:
        """The client's ACK ends a download (nothing to do) or cancels an upload in progress."""
        up = self._upload
        if up is not None and m.type == mav.MAV_MISSION_OPERATION_CANCELLED and _mission_type(m) == up.mission_type:
            self._upload = None

    def on_clear_all(self, ls, peer, m, t_s: float) -> None:
        mtype = getattr(m, "mission_type", 0)
        types = list(MissionType) if mtype == mav.MAV_MISSION_TYPE_ALL else [_mission_type(m)]
        if types == [None]:
            return self._ack(ls, peer, m, mav.MAV_MISSION_UNSUPPORTED, mtype)
        for mt in types:
            self._commit(mt, [], 0, replace_all=True)
        self._ack(ls, peer, m, mav.MAV_MISSION_ACCEPTED, mtype)

    current_seq = 0  # set by the navigator (the index MISSION_REQUEST answers mark current)

    # --- the per-tick part ---------------------------------------------------------------------------------

    def update(self, t_s: float) -> None:
        up = self._upload
        if up is not None and t_s - up.last_request_s >= RETRY_S:
            if up.retries >= MAX_RETRIES:
                self._finish(mav.MAV_MISSION_OPERATION_CANCELLED, f"upload timed out waiting for item {up.next_seq}")
                return
            up.retries += 1
            self._request_next(t_s)

    # --- helpers --------------------------------------------------------------------------------------------

    def _request_next(self, t_s: float) -> None:
        up = self._upload
        if up is None or t_s - up.last_request_s < RETRY_S:
            return
        up.last_request_s = t_s
        self._send(up.link_state, mav.MAVLink_mission_request_int_message(up.src[0], up.src[1], up.next_seq,
                                                                          int(up.mission_type)), up.peer)

    def _complete(self) -> None:
        up = self._upload
        if up.start:  # partial: splice into the stored plan, then validate the whole
            plan = list(self.plans[up.mission_type])
            plan[up.start:up.start + up.count] = up.items
        else:
            plan = up.items
        plan = [it.with_seq(i) for i, it in enumerate(plan)]
        ctx = self.validate_context() if self.validate_context else {}
        result, reason = validate_plan(up.mission_type, plan, **ctx)
        if result != mav.MAV_MISSION_ACCEPTED:
            self._finish(result, reason)
            return
        current = next((i for i, it in enumerate(up.items) if it.current), 0) if not up.start else None
        self._commit(up.mission_type, plan, current, replace_all=not up.start)
        self._finish(mav.MAV_MISSION_ACCEPTED, "")

    def _commit(self, mt: MissionType, plan: list, current, replace_all: bool) -> None:
        self.plans[mt] = plan
        self.plan_ids[mt] = plan_id(plan)
        self._on_plan_changed(mt, current)

    def _finish(self, result: int, reason: str) -> None:
        up = self._upload
        self._upload = None
        self.results.append((up.mission_type, result))
        if result != mav.MAV_MISSION_ACCEPTED:
            self._notify_text(f"{up.mission_type.name.lower()} upload rejected: {reason}")
        else:
            log.info("%s uploaded: %d items", up.mission_type.name.lower(), len(self.plans[up.mission_type]))
        self._send(up.link_state, mav.MAVLink_mission_ack_message(up.src[0], up.src[1], result, int(up.mission_type)),
                   up.peer)

    def _ack(self, ls, peer, m, result: int, mission_type) -> None:
        self._send(ls, mav.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result,
                                                       int(mission_type) & 0xFF), peer)

    def _notify_text(self, text: str) -> None:
        from px4mix.mavlink.modes import Severity

        self._notify(Severity.CRITICAL, text)


def _mission_type(m) -> MissionType | None:
    try:
        return MissionType(int(getattr(m, "mission_type", 0)))
    except ValueError:
        return None
