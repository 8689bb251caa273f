"""What the SUMO plant does for manoeuvres (:mod:`platoon.maneuvers`): gaps, radar and
cut-ins measured to each member's *current* predecessor, lane changes asked by the
timeline, vehicles released or sent to an exit edge, and vehicles that have left the
simulation after leaving the platoon.

The plant keeps the timeline's predecessor of every vehicle (:meth:`MembershipReads.
set_predecessors`); with it, every step reads ``getLeader`` of every vehicle present (the
radar of a joiner in its lane and of a split-off leader too), logs which run vehicle SUMO
sees ahead (``sumo_leader``: its index, -1 a stranger, NaN nothing within range), and
flags a stranger (a vehicle of no platoon and no ``[[joiners]]``) directly ahead of a
follower as a cut-in; a joiner that has changed into the gap is never a stranger.
"""

from __future__ import annotations

import numpy as np

from platoon.plant import Snapshot

#: How far ahead a vehicle outside the platoons looks for the vehicle ahead [m].
RADAR_RANGE_M = 250.0
#: Lane-change mode of a vehicle released to SUMO (SUMO's default, 1621: strategic,
#: cooperative, speed gain and keep-right changes, respecting others).
RELEASED_LANE_CHANGE_MODE = 1621


class MembershipReads:
    """Mixed into :class:`platoon.sumo.plant.SumoPlant` (it provides ``ids``, ``n``,
    ``setup``, ``_members``, ``_event``)."""

    _pred: np.ndarray | None = None

    def set_predecessors(self, pred: np.ndarray) -> None:
        """Each vehicle's predecessor in its platoon (-1: a leader or in no platoon)."""
        self._pred = np.asarray(pred, dtype=np.int64).copy()
        self._fast_leaders = False  # members change lanes and order: always ask SUMO
        if not hasattr(self, "_gone"):
            self._gone = np.zeros(self.n, dtype=bool)
            self._free = np.zeros(self.n, dtype=bool)
            self._lane_req: dict[int, int] = {}

    # ---------------------------------------------------------------- lanes
    def lane_of(self, i: int) -> int:
        """The lane index vehicle ``i`` is on now."""
        import libsumo

        return int(libsumo.vehicle.getLaneIndex(self.ids[i]))

    def same_edge(self, i: int, j: int) -> bool:
        """Whether ``i`` and ``j`` are on the same (non-internal) edge now."""
        import libsumo

        a = libsumo.vehicle.getRoadID(self.ids[i])
        return bool(a) and not a.startswith(":") and a == libsumo.vehicle.getRoadID(self.ids[j])

    def side_lane(self, i: int, lane: int) -> int:
        """The lane to the left of ``lane`` on vehicle ``i``'s edge, else the one to its
        right, else -1."""
        import libsumo

        edge = libsumo.vehicle.getRoadID(self.ids[i])
        count = int(libsumo.edge.getLaneNumber(edge)) if edge and not edge.startswith(":") \
            else 0
        if lane + 1 < count:
            return lane + 1
        return lane - 1 if lane >= 1 else -1

    def lane_blocker(self, i: int, lane: int, behind_m: float, ahead_m: float) -> str:
        """A vehicle on ``lane`` of ``i``'s edge that overlaps the room ``i`` needs there
        (``behind_m`` behind its rear, ``ahead_m`` ahead of its front), or ``""``."""
        import libsumo

        veh = libsumo.vehicle
        vid = self.ids[i]
        edge = veh.getRoadID(vid)
        if not edge or edge.startswith(":"):
            return "a junction"
        pos = veh.getLanePosition(vid)
        lo, hi = pos - float(self.setup.lengths_m[i]) - behind_m, pos + ahead_m
        try:
            others = libsumo.lane.getLastStepVehicleIDs(f"{edge}_{lane}")
        except libsumo.TraCIException:
            return f"no lane {lane} on edge {edge}"
        for other in others:
            front = veh.getLanePosition(other)
            if front > lo and front - veh.getLength(other) < hi:
                return other
        return ""

    def request_lane(self, i: int, lane: int) -> None:
        """Ask ``i`` to change to ``lane`` now (repeated by the timeline until it is there;
        the lane-change mode of the platoon: with 0 the request is carried out)."""
        import libsumo

        from platoon.sumo.setup import LANE_CHANGE_HOLD_S

        libsumo.vehicle.changeLane(self.ids[i], int(lane), LANE_CHANGE_HOLD_S)

    def hold_lane(self, i: int) -> None:
        """Keep ``i`` on its lane (a pending request is replaced)."""
        import libsumo

        from platoon.sumo.setup import LANE_CHANGE_HOLD_S

        veh = libsumo.vehicle
        veh.changeLane(self.ids[i], int(veh.getLaneIndex(self.ids[i])), LANE_CHANGE_HOLD_S)

    def send_to(self, i: int, edge: str) -> None:
        """Route ``i`` (released) to ``edge``; it leaves the simulation there."""
        import libsumo

        veh = libsumo.vehicle
        try:
            veh.changeTarget(self.ids[i], edge)
        except libsumo.TraCIException as exc:
            self._event("exit", self.ids[i], detail=f"cannot route to exit edge {edge!r}: "
                        f"{exc}; it drives on")
            return
        veh.setLaneChangeMode(self.ids[i], RELEASED_LANE_CHANGE_MODE)
        self._free[i] = True
        self._event("exit", self.ids[i], detail=f"routed to exit edge {edge!r}")

    def may_leave(self, vid: str) -> bool:
        """Whether ``vid`` has left the platoon for an exit, so its arrival is no end of
        control."""
        free = getattr(self, "_free", None)
        return free is not None and bool(free[self._index[vid]])

    def gone(self, vid: str) -> None:
        """``vid`` has left the simulation at its exit: NaN from now on."""
        self._gone[self._index[vid]] = True

    # ---------------------------------------------------------------- the read
    def _read_members(self, libsumo: object, x: np.ndarray, v: np.ndarray, a: np.ndarray,
                      first: bool) -> Snapshot:
        """The snapshot of a run with manoeuvres (module docstring)."""
        veh = libsumo.vehicle
        s = self.setup
        ids, n, pred = self.ids, self.n, self._pred
        lengths = s.lengths_m
        gap = np.full(n, np.nan)
        f = np.flatnonzero(pred >= 0)
        gap[f] = x[pred[f]] - x[f] - lengths[pred[f]]
        sg = np.full(n, np.nan)
        radar_gap = np.full(n, np.nan)
        radar_v = np.full(n, np.nan)
        seen = np.full(n, np.nan)
        cut = np.zeros(n, dtype=bool)
        for i in range(n):
            if self._gone[i]:
                continue
            look = gap[i] + 50.0 if np.isfinite(gap[i]) and gap[i] > 0 else RADAR_RANGE_M
            lead = veh.getLeader(ids[i], float(look))
            who = lead[0] if lead else ""
            if who:
                radar_gap[i] = lead[1] + s.min_gap_m
                radar_v[i] = veh.getSpeed(who)
                seen[i] = self._index.get(who, -1)
            intruder = ""
            if pred[i] >= 0:
                if who == ids[pred[i]]:
                    sg[i] = lead[1] + s.min_gap_m
                elif who and who not in self._members:
                    intruder = who
                    cut[i] = True
            if intruder != self._cut_in[i]:
                if self._cut_in[i] and not first:
                    self._event("cut-out", ids[i], self._cut_in[i],
                                detail=f"{self._cut_in[i]} is no longer directly ahead of "
                                f"{ids[i]}")
                if intruder and not first:
                    self._event("cut-in", ids[i], intruder, detail=f"{intruder} is between "
                                f"{ids[i]} and its predecessor {ids[pred[i]]} (radar gap "
                                f"{radar_gap[i]:.2f} m)")
                self._cut_in[i] = intruder
        self._cut_in_any = any(self._cut_in)
        snap = self._snapshot(libsumo, x, v, a, gap, sg, radar_gap, radar_v, cut)
        snap.extra["sumo_leader"] = seen
        return snap
