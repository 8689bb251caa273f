"""The V2V of SUMO's CC model (Plexe's cruise controllers): beacons captured from SUMO and
fed to the followers as Plexe's own demos feed them, with the same schedule, delay and losses
as the Python laws' :class:`platoon.comms.V2VLink` — but an implementation of its own, so
that a fault in either shows up as the twins parting.

plexe-pyapi's ``examples/utils.py`` ``communicate()`` is the model: every beacon interval
(``brakedemo.py``: ``if step % 10 == 1``, 100 ms at 0.01 s steps) it reads each sender's
``carFollowModel.ccsa`` (speed, measured acceleration, controller acceleration, position,
time) and hands it to its receivers with ``setParameter`` (``cclsa`` from the leader,
``ccpsa`` from the predecessor; the consensus CACC's table ``ccvd`` from every member);
between beacons the CC model holds what it got (``usePrediction`` off: as it is;
``usePrediction`` on: speeds predicted by the CC model itself).  Here, per sender and beacon:

* the packet is captured before SUMO's step ``k`` (the state at its start, what the Python
  laws read at ``k``): the leader's speed, measured acceleration and controller acceleration
  (its command of the step before, prior to its lag: :mod:`platoon.beacons`), a follower's
  speed and measured acceleration and the controller acceleration the CC model stored in
  the step before (read back after every step: :attr:`CCFeed.commands`);
* one loss draw per packet (sender, beacon), the link's process (same seed, same draws);
* delivered ``delay_s`` later, before SUMO's step; before the first delivery every follower
  holds the initial state (the link's "before the first beacon every vehicle knows the
  initial state"), fed at control start;
* the time field is SUMO's time at capture, which the CC model's predictions subtract from
  the time of actuation (its ``currentTime``, the end of the step).

``comms.enabled = false``: a packet every step, no delay, no loss (the ideal link the runner
gives the Python peers).  The acceleration the CACCs read is set once per follower at
insertion (``ccca``, :func:`platoon.sumo.setup.native_controller`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["CCFeed", "FeedSpec"]


@dataclass(frozen=True)
class FeedSpec:
    """The channel the CC model's followers are fed through (``[comms]``)."""

    controller: str
    beacon_steps: int = 1
    delay_steps: int = 0
    loss: float = 0.0
    seed: int = 0


@dataclass
class _Packet:
    arrival: int
    rows: list[str]
    ok: np.ndarray


class CCFeed:
    """Beacons of every member into the CC model's followers (see the module docstring).

    Parameters
    ----------
    spec : FeedSpec
    ids : tuple of str
        The members, leader first.
    lengths_m : ndarray (N,)
        Vehicle lengths (the consensus CACC's table carries them).
    """

    def __init__(self, spec: FeedSpec, ids: tuple[str, ...], lengths_m: np.ndarray) -> None:
        self.spec = spec
        self.ids = tuple(ids)
        self.n = len(self.ids)
        self.lengths = np.asarray(lengths_m, float)
        self.consensus = spec.controller == "cc-consensus"
        self.path = spec.controller == "cc-path-cacc"
        self.active = spec.controller in ("cc-path-cacc", "cc-ploeg-cacc", "cc-consensus")
        self.rng = np.random.default_rng(spec.seed)
        self._queue: deque[_Packet] = deque()
        #: the controller acceleration SUMO's CC model stored for each follower in the last
        #: step (``ccsa``, 6 significant digits); NaN for the leader (not a CC car here)
        self.commands = np.full(self.n, np.nan)
        self.commands[1:] = 0.0

    # ---------------------------------------------------------------- per step
    def start(self, libsumo: object, v: np.ndarray, a: np.ndarray) -> None:
        """At control start: every follower holds the initial state of every member."""
        if not self.active:
            return
        rows = self._capture(libsumo, v, a, 0.0)
        self._deliver(libsumo, rows, np.ones(self.n, dtype=bool), own=True)

    def feed(self, libsumo: object, k: int, v: np.ndarray, a: np.ndarray,
             leader_u: float) -> None:
        """Before SUMO's step ``k``: broadcast on beacon steps, deliver what is due.

        ``v``, ``a``: the members' speeds and measured accelerations at the step's start;
        ``leader_u``: the leader's controller acceleration of the step before."""
        if not self.active:
            return
        s = self.spec
        if k % s.beacon_steps == 0:
            ok = (self.rng.random(self.n) >= s.loss) if s.loss > 0 else \
                np.ones(self.n, dtype=bool)
            self._queue.append(_Packet(k + s.delay_steps,
                                       self._capture(libsumo, v, a, leader_u), ok))
        while self._queue and self._queue[0].arrival <= k:
            p = self._queue.popleft()
            self._deliver(libsumo, p.rows, p.ok)

    def read_commands(self, libsumo: object) -> np.ndarray:
        """After SUMO's step: the controller acceleration each CC follower computed in it
        (``carFollowModel.ccsa``, field 3); NaN for a follower SUMO no longer knows."""
        veh = libsumo.vehicle
        for i in range(1, self.n):
            try:
                self.commands[i] = float(veh.getParameter(self.ids[i],
                                                          "carFollowModel.ccsa").split(":")[2])
            except (libsumo.TraCIException, IndexError, ValueError):
                self.commands[i] = np.nan
        return self.commands

    # ---------------------------------------------------------------- packets
    def _capture(self, libsumo: object, v: np.ndarray, a: np.ndarray,
                 leader_u: float) -> list[str]:
        """Every member's packet now, as the CC model's parameter strings."""
        now = float(libsumo.simulation.getTime())
        u = self.commands.copy()
        u[0] = leader_u if math.isfinite(leader_u) else 0.0  # a SUMO-driven leader: none
        if not self.consensus:
            # speed : acceleration : x : y : time : controller acceleration : vx : vy : angle
            return [f"{float(v[j])!r}:{float(a[j])!r}:0:0:{now!r}:{float(u[j])!r}:0:0:0"
                    for j in range(self.n - 1)]
        veh = libsumo.vehicle
        rows = []
        for j, vid in enumerate(self.ids):
            x, y = veh.getPosition(vid)
            ang = math.radians(veh.getAngle(vid))
            sj = float(v[j])
            # index : speed : acceleration : x : y : time : length : u : vx : vy : angle
            rows.append(f"{j}:{sj!r}:{float(a[j])!r}:{x!r}:{y!r}:{now!r}:"
                        f"{float(self.lengths[j])!r}:{float(u[j])!r}:{sj * math.sin(ang)!r}:"
                        f"{sj * math.cos(ang)!r}:{ang!r}")
        return rows

    def _deliver(self, libsumo: object, rows: list[str], ok: np.ndarray,
                 own: bool = False) -> None:
        set_parameter = libsumo.vehicle.setParameter
        ids = self.ids
        if self.consensus:
            # every delivered row to every follower; its own row at start only: the CC
            # model's d_ij reads the car's own length from its table, where nothing else
            # writes it (left unset it is uninitialised memory: an intermittent NaN command),
            # and it overwrites the own row's state with its current one
            for i in range(1, self.n):
                for j in np.flatnonzero(ok):
                    if j != i or own:
                        set_parameter(ids[i], "carFollowModel.ccvd", rows[j])
            return
        for i in range(1, self.n):
            if ok[i - 1]:
                set_parameter(ids[i], "carFollowModel.ccpsa", rows[i - 1])
            if self.path and ok[0]:
                set_parameter(ids[i], "carFollowModel.cclsa", rows[0])
