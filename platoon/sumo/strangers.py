"""Scripted strangers: recorded cut-ins replayed on SUMO (``[sumo] cut_ins``).

``platoon compare`` on traffic records one reference run's disturbance and gives every
controller the same one (:mod:`platoon.disturbance`): the leader replays its recorded speed,
and each recorded cut-in is replayed here.  A cut-in is "a stranger was directly ahead of
member m from ``start_s`` to ``end_s``, ``gap_m`` in front of it when it arrived, driving at
these speeds"; the replay creates exactly that, whatever the controller:

* **arrival** at ``start_s``: a vehicle of the recorded length is put into m's lane with its
  rear ``gap_m`` ahead of m's front at ``start_s``.  SUMO inserts only where its own safety
  checks allow (a stranger cutting in is what they forbid), so the vehicle is forced in
  with ``vehicle.add`` + ``vehicle.moveTo`` in the step before (SUMO's documented way,
  eclipse-sumo/sumo#15420), at the position that, after that step's movement, leaves
  ``gap_m`` to where m is commanded to be: ``x_m + (v_m + v_m') h / 2`` (ballistic), exact
  for a member the tool commands, to ``a h^2 / 2`` for one SUMO drives (native peers);
* **its speed**: commanded every step to the recorded one, under SUMO's default speed mode,
  which keeps it from running into the member ahead of it (that member moves differently
  under each controller); where SUMO's safe speed held it below its record, the replay says
  by how much (:attr:`Strangers.deviation_mps`).  It never changes lanes;
* **no room**: a recorded cut-in whose stranger would leave less than
  :data:`STRANGER_MIN_ROOM_M` to the member ahead (a controller keeping a shorter gap than
  the reference did: compare at ``--matched-spacing``) is not replayed, and the run records a
  ``cut-in-not-replayed`` event saying why;
* **departure** at ``end_s``: removed (SUMO's lane changes are instantaneous: the member
  behind sees it leave in one step either way).

What is behind it or beside the platoon does not matter to the laws (the radar and the laws'
graph see only what is directly ahead of each member), so only that is replayed.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

#: Acceleration limits of a stranger's vType [m/s^2]: its recorded speeds, not its type, say
#: how it moves (SUMO's safe-speed check still binds).
STRANGER_ACCEL_MPS2 = 9.0
#: Least room a stranger leaves to the member it arrives behind [m]: a recorded cut-in that
#: would leave less (the controller keeps a shorter gap than the reference run did) is not
#: replayed, and the run says so (event ``cut-in-not-replayed``): nobody cuts in where there
#: is no room, and a collision it forced would be blamed on the controller.
STRANGER_MIN_ROOM_M = 2.0


@dataclass(frozen=True)
class ScriptedCutIn:
    """One recorded cut-in (a row group of ``cut_ins.csv``; :func:`platoon.disturbance.
    load_cut_ins`).

    Attributes
    ----------
    index : its number in the recording.
    member : the member it cut in front of (index 1..N-1).
    start_s, end_s : control times it arrived and left (``end_s`` past the horizon: it stays).
    gap_m : the radar gap from the member's front to its rear at ``start_s``.
    length_m : its length.
    times_s, speeds_mps : its recorded speed at each step from ``start_s`` on.
    """

    index: int
    member: int
    start_s: float
    end_s: float
    gap_m: float
    length_m: float
    times_s: np.ndarray
    speeds_mps: np.ndarray

    def speed_at(self, t: float) -> float:
        """The recorded speed at ``t`` (held after the last recorded step)."""
        return float(np.interp(t, self.times_s, self.speeds_mps))


class Strangers:
    """Drives the scripted cut-ins of one run (called by :class:`platoon.sumo.SumoPlant`).

    Parameters
    ----------
    cut_ins : the recorded cut-ins.
    step_s : SUMO's step.
    ids : the members' ids.
    lengths_m : the members' lengths.
    event : ``event(kind, vehicle, other, detail)`` records an event of the run.
    """

    def __init__(self, cut_ins: tuple[ScriptedCutIn, ...], step_s: float,
                 ids: tuple[str, ...], lengths_m: np.ndarray, event=None) -> None:
        self.lengths = np.asarray(lengths_m, float)
        self.event = event or (lambda *a, **kw: None)
        self.cut_ins = tuple(sorted(cut_ins, key=lambda c: c.start_s))
        self.h = float(step_s)
        self.ids = ids
        self._next = 0
        self._on: dict[int, str] = {}  # cut-in index -> the SUMO id of its vehicle
        self._types: dict[float, str] = {}
        #: per cut-in index: how far SUMO's safe speed held the stranger below (or above) its
        #: recorded speed at most [m/s]; the realised gap at arrival [m]
        self.deviation_mps: dict[int, float] = {}
        self.arrival_gap_m: dict[int, float] = {}
        self._expect: dict[int, float] = {}

    def _type(self, libsumo, length: float) -> str:
        found = self._types.get(length)
        if found is None:
            found = self._types[length] = f"platoon.stranger.{len(self._types)}"
            vt = libsumo.vehicletype
            vt.copy("DEFAULT_VEHTYPE", found)
            vt.setLength(found, float(length))
            for setter in (vt.setAccel, vt.setDecel, vt.setEmergencyDecel):
                setter(found, STRANGER_ACCEL_MPS2)
            vt.setImperfection(found, 0.0)
        return found

    def before_step(self, libsumo, t: float, x: np.ndarray, v: np.ndarray,
                    target: np.ndarray, road) -> None:
        """Before SUMO's step from ``t``: bring in the strangers due at ``t + h``, command the
        others' recorded speeds, remove those that leave at ``t + h``.

        ``x``, ``v``: the members' positions (route coordinates) and speeds at ``t``;
        ``target``: the speeds they are commanded to at ``t + h`` (NaN: SUMO drives them).
        """
        veh = libsumo.vehicle
        h, nxt = self.h, t + self.h
        for k, sid in list(self._on.items()):
            c = self.cut_ins[k]
            want = self._expect.pop(k, None)
            if want is not None:  # what the last command asked for, against what SUMO did
                dev = abs(veh.getSpeed(sid) - want)
                self.deviation_mps[c.index] = max(self.deviation_mps.get(c.index, 0.0), dev)
            if nxt >= c.end_s - h / 2:
                veh.remove(sid)
                del self._on[k]
                continue
            self._expect[k] = c.speed_at(nxt)
            veh.setSpeed(sid, self._expect[k])
        while self._next < len(self.cut_ins) and \
                self.cut_ins[self._next].start_s <= nxt + h / 2:
            k = self._next
            self._next += 1
            c = self.cut_ins[k]
            if c.start_s < nxt - h / 2 or c.end_s <= c.start_s:
                continue  # due before control started, or gone at once
            m = c.member
            at = _ahead_of(x, v, target, h)  # the members' fronts at t + h
            front = at[m] + c.gap_m + c.length_m
            room = at[m - 1] - self.lengths[m - 1] - front
            if room < STRANGER_MIN_ROOM_M:
                self.event("cut-in-not-replayed", self.ids[m], f"cut-in-{c.index}",
                           f"no room: the recorded stranger ({c.length_m:.2f} m, "
                           f"{c.gap_m:.2f} m ahead of {self.ids[m]}) would leave "
                           f"{room:.2f} m to {self.ids[m - 1]} (at least "
                           f"{STRANGER_MIN_ROOM_M:g} m); {self.ids[m]} keeps a shorter gap "
                           "than the reference run did")
                continue
            speed = c.speed_at(nxt)
            place = _lane_at(road, front - speed * h)  # where it starts the step
            if place is None:
                continue
            lane, pos, edge_index = place
            sid = f"platoon.stranger.cut-in-{c.index}"
            rid = f"{sid}.route"
            libsumo.route.add(rid, list(road.edges[edge_index:]))
            veh.add(sid, rid, self._type(libsumo, c.length_m), depart="now",
                    departLane=lane.rsplit("_", 1)[1], departPos=str(pos),
                    departSpeed=str(speed))
            veh.moveTo(sid, lane, pos)  # forced in: no insertion checks
            veh.setLaneChangeMode(sid, 0)
            veh.setSpeed(sid, speed)
            self._on[k] = sid
            self._expect[k] = speed
            self.arrival_gap_m[c.index] = c.gap_m


def _ahead_of(x: np.ndarray, v: np.ndarray, target: np.ndarray, h: float) -> np.ndarray:
    """The members' fronts after SUMO's next step (ballistic update): commanded to
    ``target``, or (NaN: SUMO drives them) holding their speed."""
    nxt = np.where(np.isfinite(target), target, v)
    return np.asarray(x, float) + (np.asarray(v, float) + nxt) * h / 2


def _lane_at(road, x: float) -> tuple[str, float, int] | None:
    """The normal lane of the path holding route coordinate ``x``: (lane id, position on it,
    index of its edge in ``road.edges``); on a junction's internal lane, the start of the
    next normal lane.  None beyond the route."""
    lanes = road.path_lanes
    starts = [a for a, _, _ in lanes]
    k = bisect.bisect_right(starts, x) - 1
    while 0 <= k < len(lanes):
        start, end, lane = lanes[k]
        if not lane.startswith(":"):
            edge = lane.rsplit("_", 1)[0]
            pos = min(max(x - start, 0.0), end - start)
            return lane, pos, _edge_index(road, edge, start)
        k += 1
        x = lanes[k][0] if k < len(lanes) else x
    return None


def _edge_index(road, edge: str, start: float) -> int:
    """Index in ``road.edges`` of the (first) occurrence of ``edge`` starting at ``start``."""
    hits = [i for i, e in enumerate(road.edges) if e == edge]
    if len(hits) == 1:
        return hits[0]
    return min(hits, key=lambda i: abs(float(road.offsets[i]) - start))
