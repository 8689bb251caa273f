"""Data faults: a non-finite value where a signal crosses into the controllers.

A NaN is not physics.  Before issue 21 a SUMO-driven leader's NaN command went out over V2V
and a Ploeg or PATH follower that read it was reported as "the law diverged (command is
nan)".  The boundaries are guarded here, and a non-finite value found there is named as what
it is: a ``data-fault`` (status, event and ``metrics.json["data_fault"]``) with the vehicle,
the signal, where it came from and when — never the law's divergence.

The boundaries and what guards them (no per-step cost beyond one scalar test):

* **plant reads** (SUMO's getters): positions and speeds are tested every step by the
  divergence check's fast path (:func:`platoon.divergence.divergence`), which can only fail
  on them when they are non-finite or run away; when it fails on a SUMO plant,
  :func:`read_fault` names a non-finite reading as a data fault first.  The first snapshot
  (its acceleration is SUMO's ``getAcceleration``) and the radar readings of a stranger
  ahead (cut-ins) are tested where they are read;
* **V2V packet content**: a packet carries the sender's measured state (the plant reads
  above) and its last command, the law's (a non-finite law command stops the run as
  divergence before it is sent) or, for the leader, its profile's acceleration or, when
  SUMO drives it, its realised acceleration (:func:`beacon_command`), tested when sent;
* **what the laws receive**: when a law's command is non-finite, the values the link holds
  for it (:meth:`platoon.comms.V2VLink.received`) are searched before the run is called
  diverged (:func:`received_fault`): a non-finite value there is a data fault of that
  sender's signal.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

#: Where a faulty value came from (``DataFault.source``).
SUMO_READ = "read from SUMO"
PLANT_READ = "read from the plant"
SENT = "sent over V2V"
RECEIVED = "received over V2V"
RADAR = "measured by radar"


@dataclass(frozen=True)
class DataFault:
    """A non-finite value at a boundary: when, whose, which signal, from where."""

    time_s: float
    vehicle: int
    signal: str
    source: str
    value: float

    def text(self, ids: tuple[str, ...] | None = None) -> str:
        """``"speed of platoon.3 read from SUMO is nan"``."""
        who = ids[self.vehicle] if ids else str(self.vehicle)
        return f"{self.signal} of {who} {self.source} is {self.value!r}"

    def as_metrics(self, ids: tuple[str, ...] | None = None) -> dict:
        """The ``data_fault`` entry of ``metrics.json`` (the value as text: JSON has no NaN)."""
        who = ids[self.vehicle] if ids else str(self.vehicle)
        return {"time_s": float(self.time_s), "vehicle": who, "signal": self.signal,
                "source": self.source, "value": repr(float(self.value)),
                "text": self.text(ids)}


def first_nonfinite(values: np.ndarray, skip_leader: bool = False) -> int | None:
    """Index of the first non-finite entry of ``values`` (None: all finite).

    A dot product is the fast path (NaN or infinite when any entry is; it may also overflow
    for huge finite values, which the exact test then clears)."""
    arr = np.asarray(values, dtype=float)
    if skip_leader:
        arr = arr[1:]
    if arr.size == 0 or math.isfinite(float(arr @ arr)):
        return None
    bad = np.flatnonzero(~np.isfinite(arr))
    if not bad.size:
        return None
    return int(bad[0]) + (1 if skip_leader else 0)


def scan(time_s: float, signals: Iterable[tuple[str, np.ndarray, bool]],
         source: str) -> DataFault | None:
    """The first non-finite entry of ``(signal, values, skip_leader)`` triples, or None."""
    for name, values, skip in signals:
        i = first_nonfinite(values, skip)
        if i is not None:
            return DataFault(float(time_s), i, name, source, float(np.asarray(values)[i]))
    return None


def read_fault(time_s: float, snap, cut_in: np.ndarray | None = None,
               source: str = SUMO_READ, gaps: bool = True) -> DataFault | None:
    """A non-finite plant reading in snapshot ``snap``: position, speed, acceleration, the
    gap (followers; not with ``gaps = False``: with manoeuvres a car that follows no one
    has none) and, for members with a stranger ahead (``cut_in``), the radar's gap and
    speed."""
    found = scan(time_s, (("position", snap.position_m, False),
                          ("speed", snap.speed_mps, False),
                          ("acceleration", snap.accel_mps2, False),
                          *((("gap", snap.gap_m, True),) if gaps else ())), source)
    if found is not None or cut_in is None or not np.count_nonzero(cut_in):
        return found
    return radar_fault(time_s, cut_in, snap.extra.get("radar_gap_m"),
                       snap.extra.get("radar_speed_mps"))


def radar_fault(time_s: float, cut_in: np.ndarray, gap: np.ndarray | None,
                speed: np.ndarray | None) -> DataFault | None:
    """A non-finite radar reading of a stranger directly ahead of a member."""
    where = np.flatnonzero(cut_in)
    for name, values in (("radar gap to the vehicle ahead", gap),
                         ("radar speed of the vehicle ahead", speed)):
        if values is None:
            continue
        vals = np.asarray(values, dtype=float)[where]
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            i = int(where[bad[0]])
            return DataFault(float(time_s), i, name, RADAR, float(vals[bad[0]]))
    return None


def received_fault(time_s: float, received: Mapping[str, np.ndarray]) -> DataFault | None:
    """A non-finite value among those a link holds for the laws (``V2VLink.received()``:
    signal -> newest value per sender)."""
    return scan(time_s, ((name, values, False) for name, values in received.items()),
                RECEIVED)


def beacon_command(command: np.ndarray, accel_mps2: np.ndarray, sumo_leader: bool,
                   time_s: float) -> DataFault | None:
    """Fill the leader's entry of the command a packet carries, and test it.

    The leader's command is its profile's acceleration; a leader that SUMO drives (a
    ``traffic`` leader) has none, so its beacons carry the acceleration it realised over
    the last step instead (``metrics.json["comms"]["leader_beacon"]`` says which).

    Parameters
    ----------
    command : the commands packets carry, shape (N,); entry 0 is set in place.
    accel_mps2 : realised accelerations (the plant's), shape (N,).
    sumo_leader : SUMO drives the leader.
    time_s : time of the step.
    """
    if sumo_leader:
        command[0] = accel_mps2[0]
    if not math.isfinite(float(command[0])):
        return DataFault(float(time_s), 0, "command", SENT, float(command[0]))
    return None


def leader_beacon_text(sumo_leader: bool) -> str:
    """What the leader's beacons carry as its command (``metrics.json["comms"]``)."""
    return ("realised acceleration (SUMO drives the leader: it has no command)" if sumo_leader
            else "profile acceleration (its command)")
