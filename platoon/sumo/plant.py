"""The SUMO plant: the only module of the project that imports libsumo.

libsumo is imported lazily inside the functions that need it, so ``import platoon`` (and
``import platoon.sumo``) never loads it. One simulation per process: a second running
:class:`SumoPlant` in the same process is refused (libsumo would silently replace the first).

Insertion
---------
The members are written, with one vType each (declared length, minGap, accel, decel), into a
generated additional file loaded with the scenario's ``.sumocfg``, departing at
``warmup_s`` with ``insertionChecks="collision"``. With SUMO's default insertion checks a
platoon closer than SUMO's own safe gap is inserted one vehicle every few steps (measured: at
25 m/s and 6 m gaps one member per ~1 s); with only the overlap check all N members appear in
the same step at exactly their ``departPos``/``departSpeed``. Each member gets its own route,
the suffix of the platoon route that starts on the edge holding its initial position, so
followers may start on earlier edges than the leader. When other traffic exists (after a
warm-up), background vehicles overlapping the platoon's insertion footprint are removed just
before insertion (recorded as ``removal`` events). A member that is still missing after
:data:`INSERTION_TIMEOUT_S` of simulated time is an :class:`~platoon.errors.InputError`.
``Snapshot.time_s`` is 0 at the step where the last member appeared (control start).

Position along the route
------------------------
``x_i = offset(start edge of i) + departPos_i + vehicle.getDistance(i)``, where the offsets
are the cumulative lane lengths of the route, junction-internal lanes included. SUMO's
odometer counts internal lanes, so x is continuous across edges and junctions; with the
ballistic update each step adds exactly ``(v_k + v_{k+1}) / 2 * dt`` (checked by the tests to
1e-9 m on all scenarios).

Commanding: setSpeed, not setAcceleration
-----------------------------------------
Measured on libsumo 1.28, ballistic update, step 0.1 s, speed mode 0, five vehicles, 60 steps
of +1.5/+3 then -3/-6 m/s² (beyond the vType's 2.6/4.5): ``setSpeed(v + a dt)`` and
``setAcceleration(a, dt)`` both realise ``a`` exactly (``|getAcceleration - a| < 3e-13``) and
identical trajectories; in mode 31 both are clipped identically (+3 → -3.72 into a 6 m gap,
-6 → -4.5). setAcceleration was 0.1-0.25 µs per call cheaper (0.40 vs 0.52-0.68 µs),
negligible against the ~1 µs per vehicle of a step. We use ``setSpeed`` because the command
is a persistent state rather than a timer that lapses after ``duration`` (a missed step keeps
the speed instead of handing the vehicle to Krauss), the standstill is explicit (the target
is clipped at 0, no reversing through a negative acceleration), releasing a member to SUMO is
an explicit ``setSpeed(-1)``, and a speed override is detected by comparing a speed with the
speed we asked for.

getLeader convention
--------------------
``vehicle.getLeader(follower, dist)`` returns ``(leader_id, d)`` with
``d = geometric gap - minGap(follower)`` (measured: gap 5.9925 m, minGap 2 m, d = 3.9925 m;
it is negative when the gap is below minGap and stays available while vehicles overlap with
``--collision.action warn``). ``Snapshot.extra["leader_gap_sumo_m"]`` holds ``d + minGap``
where the leader found is the predecessor (NaN otherwise); it equals the geometric gap to
1e-6 m for same-lane consecutive members, across edges and junctions.

To keep the per-step cost near libsumo's own, the N ``getLeader`` calls are made only when a
vehicle other than the members is on the lanes under the platoon (none when the simulation
holds only the members, ``vehicle.getIDCount() == N``; else counted with one
``lane.getLastStepVehicleNumber``, or ``getLastStepVehicleIDs`` when members may change
lanes, per lane, 1-3 lanes): when the lanes hold exactly the members,
in order, every member's leader is its predecessor at the geometric gap, there is no cut-in,
and ``leader_gap_sumo_m`` is that geometric gap (measured identical to 1.8e-12 m).

Commands and release
--------------------
Per step: ``u = policy(t, x, v)``; NaN (and, for a ``traffic`` leader, any value) means "not
commanded": the member is released once with ``setSpeed(-1)`` and speed mode 31, so SUMO's
car following drives it with SUMO's own checks (in mode 0 Krauss ignored the speed limit:
40.8 m/s measured on a 33.33 m/s road). Other commands (±inf included) are clipped to
``[-decel_max, accel_max]``, passed through the optional first-order lag and sent as
``setSpeed(max(0, v + a dt))`` under the configured speed mode.

Events (``self.events``)
------------------------
``insertion`` (per member; also when a start inside a junction was moved to the next edge),
``removal`` (background vehicle cleared from the insertion footprint), ``collision``
(``simulation.getCollisions()``, once per pair; ends control with status ``collision`` when
``stop_on_collision``), ``teleport`` (``getStartingTeleportIDList``; status ``member-lost``),
``arrival`` (``getArrivedIDList``; status ``arrived``), ``member-lost`` (a getter raises
"not known" or returns SUMO's invalid value; status ``member-lost``), ``emergency-brake``
(``getEmergencyStoppingVehiclesIDList`` or a realised deceleration beyond ``decel_max``),
``speed-override`` (SUMO's speed differs from the commanded one by more than
:data:`SPEED_OVERRIDE_TOL_MPS`, e.g. speed mode 31 clipping), ``cut-in`` (``getLeader`` of a
member is an outsider instead of its predecessor; the snapshot's ``extra`` then carries
``cut_in``, and ``radar_gap_m`` / ``radar_speed_mps`` are the gap to and speed of the
outsider), ``cut-out`` (it has left), ``lane-change`` (a lane change the route needs, made
as a unit: :meth:`SumoPlant._change_lanes`). Episodic kinds are reported when they start,
not every step. After control ended ``advance`` keeps returning ``None``.
"""


from __future__ import annotations

import bisect
import shutil
import tempfile
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from platoon.beacons import controller_accelerations
from platoon.errors import InputError, MalformedFile, SimulationError
from platoon.plant import DiscreteLag, Event, Plant, Policy, Snapshot
from platoon.sumo.ccfeed import CCFeed
from platoon.sumo.launch import (
    Console,
    start_libsumo,
    sumo_command,
    sumo_load_messages,
    sumo_messages,
    write_additional,
)
from platoon.sumo.membership import MembershipReads
from platoon.sumo.network import Road, read_road
from platoon.sumo.setup import (
    COLLISION_ACTIONS,
    DEFAULT_SPEED_MODE,
    INSERTION_TIMEOUT_S,
    LANE_CHANGE_HOLD_S,
    LANE_CHANGE_RESERVE_M,
    LEADER_MODES,
    SPEED_OVERRIDE_TOL_MPS,
    SUMO_INVALID,
    SumoSetup,
)

if TYPE_CHECKING:
    from platoon.sumo.signals import LiveSignals

__all__ = [
    "COLLISION_ACTIONS",
    "LEADER_MODES",
    "SumoPlant",
    "SumoSetup",
    "sumo_version",
]



_version: tuple[int, str] | None = None
_active: SumoPlant | None = None


def sumo_version() -> tuple[int, str] | None:
    """What the last ``libsumo.start`` returned (API level, ``"SUMO 1.28.0"``), or ``None``."""
    return _version



# --------------------------------------------------------------------------- the plant


#: Route positions between elevation samples when looking for a grade [m].
GRADE_SAMPLE_M = 25.0


def _has_grade(libsumo: object, road: Road) -> bool:
    """Whether the platoon's lanes have any elevation change (SUMO's 3D positions sampled
    every :data:`GRADE_SAMPLE_M`): only then is each member's slope read every step."""
    z = []
    for start, end, lane in road.path_lanes:
        edge, _, index = lane.rpartition("_")
        length = end - start
        for pos in np.linspace(0.0, length, max(2, int(length // GRADE_SAMPLE_M) + 2)):
            try:
                z.append(libsumo.simulation.convert3D(edge, float(pos), int(index))[2])
            except (libsumo.TraCIException, ValueError):
                continue
    return bool(z) and float(np.ptp(z)) > 1e-6


class _StepAPI(NamedTuple):
    """The libsumo calls of every step (see :meth:`SumoPlant._api`)."""

    distance: Callable[[str], float]
    speed: Callable[[str], float]
    set_speed: Callable[[str, float], None]
    lane_count: Callable[[str], int]
    vehicle_count: Callable[[], int]
    step: Callable[[float], None]



class SumoPlant(MembershipReads, Plant):
    """A platoon driven in SUMO through libsumo (see the module docstring for the design).

    Parameters
    ----------
    setup : SumoSetup

    Examples
    --------
    >>> with SumoPlant(setup) as plant:                       # doctest: +SKIP
    ...     snap = plant.start()
    ...     while snap is not None and snap.time_s < 60:
    ...         snap = plant.advance(policy)
    """

    def __init__(self, setup: SumoSetup) -> None:
        super().__init__()
        self.setup = setup
        self.n = setup.n
        self.step_s = setup.step_s
        self.status = "ok"
        self.ids = setup.vehicle_ids
        self._started = False
        self._closed = False
        self._tmp: Path | None = None
        self._console: Console | None = None
        self._t0 = 0.0
        self.version: tuple[int, str] | None = None
        #: The reading after the step that ended control (e.g. the collision), if available.
        self.final_snapshot: Snapshot | None = None
        n = self.n
        self._x = np.zeros(n)
        self._v = np.zeros(n)
        self._a = np.zeros(n)
        self._base = np.zeros(n)       # offset of start edge + departPos
        self._target = np.full(n, np.nan)
        self._commanded = np.ones(n, dtype=bool)
        self._released = np.zeros(n, dtype=bool)
        if setup.leader_mode == "traffic":
            self._commanded[0] = False
            self._released[0] = True  # never commanded: SUMO's speed mode and car following
        if setup.native is not None:  # SUMO's own controllers drive the followers
            self._commanded[1:] = False
            self._released[1:] = True
        #: the leader's controller acceleration of the last step (its packets carry it)
        self._leader_u = 0.0
        #: SUMO's CC-model followers' beacons (Plexe's communicate(); None for the others)
        self._feed = None
        if setup.native_feed is not None:
            self._feed = CCFeed(setup.native_feed, self.ids, setup.lengths_m)
        #: per step, what SUMO's own controllers commanded the followers (the CC model's
        #: controller acceleration, read back; the realised acceleration for SUMO's ACC and
        #: CACC models, which expose no command); NaN for the leader and Python-driven runs
        self.native_commands = np.full(n, np.nan)
        self._plexe_lag = setup.lag_model == "plexe"
        self._override = np.zeros(n, dtype=bool)
        self._emergency = np.zeros(n, dtype=bool)
        self._cut_in = [""] * n
        self._cut_in_any = False
        self._no_cut = np.zeros(n, dtype=bool)
        self._collided: set[tuple[str, str]] = set()
        self._index = {v: i for i, v in enumerate(self.ids)}
        self._members = frozenset(self.ids)
        self._fast: _StepAPI | None = None
        self._lane_todo: list[dict] = []
        self._begin_s = 0.0  # the configuration's <begin> (SUMO time at load)
        self._lane_starts: list[float] | None = None
        self._lane_ends: list[float] = []
        self._lane_window: dict[tuple[int, int], list[str]] = {}
        #: skip per-member getLeader when the path's lanes hold only the members, in order
        self._fast_leaders = True
        self._commanded_all = bool(self._commanded.all())
        self._released_any = bool(self._released.any())
        self._lag = DiscreteLag(setup.lag_s, setup.step_s, setup.lag_model,
                                (-setup.decel_max_mps2, setup.accel_max_mps2)
                                if setup.lag_model == "plexe" else None)
        self._t = 0.0  # time of the last reading, s since control start (unrounded)
        self._k = 0  # steps advanced since control start
        self._lo = -setup.decel_max_mps2
        self._hi = setup.accel_max_mps2
        self._hard = -setup.decel_max_mps2 - 1e-6
        self._emergency_any = self._override_any = False
        #: recorded cut-ins replayed as scripted strangers (``[sumo] cut_ins``), or None
        self.strangers = None
        if setup.cut_ins:
            from platoon.sumo.strangers import Strangers

            self.strangers = Strangers(setup.cut_ins, setup.step_s, self.ids,
                                       setup.lengths_m, self._event)
        #: the members' power limit (``platoon.energy.TractionLimit``), or None
        self.traction = setup.traction
        self._gap = np.full(n, np.nan)  # the last reading's gaps and grade (power limit)
        self._slope: np.ndarray | None = None
        self._grade = False  # read getSlope every step: the route has elevation

    # ---------------------------------------------------------------- helpers

    def _event(self, kind: str, vehicle: str, other: str = "", detail: str = "") -> None:
        self.events.append(Event(self._now(), kind, vehicle, other, detail))

    def _now(self) -> float:
        if not self._started:
            return 0.0
        import libsumo

        return round(float(libsumo.simulation.getTime()) - self._t0, 9)  # as Snapshot.time_s

    def _sumo_messages(self) -> str:
        return sumo_messages(self._tmp)

    def _launch(self, cmd: list[str]) -> None:
        global _version, _active
        self.version = start_libsumo(cmd, self._tmp, self._console, self.setup.source)
        _version = self.version
        _active = self
        self._started = True

    # ---------------------------------------------------------------- Plant API

    def start(self) -> Snapshot:
        """Start SUMO, insert every member and return the snapshot where control begins.

        Raises
        ------
        InputError
            Missing or malformed configuration or network (SUMO's message included), unknown
            route or edge, lane out of range, platoon longer than the road, a member that
            cannot be inserted.
        SimulationError
            Another SumoPlant is running in this process, or SUMO fails while inserting.
        """
        global _active
        if self._started or self._closed:
            raise SimulationError("a SumoPlant starts once; create a new one")
        if _active is not None:
            raise SimulationError("another SumoPlant is running in this process (libsumo holds "
                                  "one simulation per process); close it first")
        s = self.setup
        if not s.source.is_file():
            what = "SUMO configuration" if s.net_file is None else "SUMO network"
            raise InputError(f"no such {what}: {s.source}", field="sumocfg",
                             file=str(s.scenario_file) if s.scenario_file else None)
        self._tmp = Path(tempfile.mkdtemp(prefix="platoon-sumo-"))
        # SUMO's own output never reaches the terminal: the run's sumo.log, else a
        # temporary log (deleted at close; errors quote SUMO's messages either way)
        try:
            self._console = Console(s.log_file or self._tmp / "sumo.log")
        except OSError:  # no fds 1/2 to redirect (a detached process): SUMO prints nowhere
            self._console = None
        self._start_edge: list[tuple[str, int, float]] = []
        try:
            try:
                road = read_road(s, self._tmp)
            except MalformedFile as exc:
                # Let SUMO speak (its text names file, line and column in its own terms),
                # but in a child process: some malformed networks crash SUMO outright
                # (a segmentation fault), which in-process would kill the interpreter.
                said = sumo_load_messages(s.source, net=s.net_file is not None)
                if said:
                    raise InputError(f"{exc}\nSUMO said:\n{said}") from None
                raise
            self.road = road
            # a configuration's <begin> shifts SUMO's clock: the warm-up counts from there
            from sumolib.miscutils import parseTime

            try:
                self._begin_s = float(parseTime(road.options.get("begin", "0")))
            except (TypeError, ValueError):
                self._begin_s = 0.0
            self._lane_todo = [
                {"k": k, "from": a, "to": b, "start": float(road.offsets[k]),
                 "end": float(road.offsets[k] + road.lane_lengths[k]), "started": False,
                 "pending": s.initial_positions_m < road.offsets[k] + road.lane_lengths[k]}
                for k, a, b in road.lane_changes]
            if s.initial_positions_m[0] >= road.length_m:
                raise InputError(
                    f"leader position {s.initial_positions_m[0]} m is beyond the end of the "
                    f"route ({road.length_m:.2f} m)", field="depart_pos_m",
                    file=str(s.scenario_file or s.source))
            members = write_additional(s, road, self.ids, self._begin_s, self._tmp)
            self._base[:] = members.base_m
            self._start_edge = list(members.starts)
            for vid, detail in members.notes:
                self._event("insertion", vid, detail=detail)
            background = ()
            if s.random_trips_veh_per_h > 0:  # a plain network's demand (platoon.sumo.plain)
                from platoon.sumo.plain import random_trips

                background = (random_trips(s, self._tmp),)
            self._launch(sumo_command(s, road, members.path, self._tmp, background))
            return self._insert(road)
        except BaseException:
            self.close()
            raise

    def _insert(self, road: Road) -> Snapshot:
        import libsumo

        s = self.setup
        sim, veh = libsumo.simulation, libsumo.vehicle
        eps = 1e-9
        try:
            while sim.getTime() < self._begin_s + s.warmup_s - s.step_s / 2:
                sim.step()
            self._clear_footprint(libsumo)
            deadline = sim.getTime() + INSERTION_TIMEOUT_S
            present = np.zeros(self.n, dtype=bool)
            while not present.all():
                if sim.getTime() > deadline + eps:
                    missing = [v for v, p in zip(self.ids, present, strict=True) if not p]
                    raise InputError(
                        f"members {missing} were not inserted within {INSERTION_TIMEOUT_S} s: "
                        "their start position is occupied or off the lane (check the initial "
                        "positions against the route, lane and other traffic)"
                        + self._messages_suffix(), field="initial_positions_m",
                        file=str(s.scenario_file or s.source))
                sim.step()
                for i, vid in enumerate(self.ids):
                    if present[i] or veh.getSpeed(vid) == SUMO_INVALID:
                        continue
                    present[i] = True
                    veh.setLaneChangeMode(vid, s.lane_change_mode)
                    if i > 0 and s.native is not None and s.native.startswith("cc-"):
                        for key, value in s.native_settings:
                            veh.setParameter(vid, f"carFollowModel.{key}", value)
                        if s.native == "cc-consensus":  # its index in the platoon
                            veh.setParameter(vid, "carFollowModel.ccvp", str(i))
                    if self._commanded[i]:
                        veh.setSpeedMode(vid, s.speed_mode)
                        veh.setSpeed(vid, float(s.initial_speeds_mps[i]))  # hold until control
                    edge, lane, pos = self._start_edge[i]
                    self._event("insertion", vid, detail=f"edge {edge} lane {lane} pos {pos:.3f}"
                                f" m at SUMO time {sim.getTime():.3f} s")
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            if "Departure speed" in str(exc):  # SUMO refuses the member's own input
                raise InputError(
                    f"{s.initial_speeds_mps.tolist()!r}: SUMO refused to insert the platoon: "
                    f"{exc} (start at most at the lane's speed limit)",
                    field="initial_speeds_mps", file=str(s.scenario_file or s.source)) from None
            raise SimulationError(f"SUMO failed while inserting the platoon: {exc}"
                                  + self._messages_suffix()) from None
        self._t0 = float(sim.getTime())
        self._grade = s.read_grade and _has_grade(libsumo, road)
        self.events[:] = [Event(0.0, e.kind, e.vehicle, e.other, e.detail) for e in self.events]
        snap = self._read(libsumo, first=True)
        if snap is None:
            raise SimulationError("a member vanished at insertion" + self._messages_suffix())
        self._lag.reset(np.zeros(self.n))  # as the ideal plant: no acceleration at start
        if self._feed is not None:
            self._feed.start(libsumo, snap.speed_mps, snap.accel_mps2)
        return snap

    def _messages_suffix(self, last_lines: int = 20) -> str:
        lines = self._sumo_messages().splitlines()
        if not lines:
            return ""
        head = f"(last {last_lines} of {len(lines)} lines)\n" if len(lines) > last_lines else ""
        return "\nSUMO said:\n" + head + "\n".join(lines[-last_lines:])

    def _clear_footprint(self, libsumo: object) -> None:
        """Remove background vehicles overlapping the members' start positions."""
        veh, lane = libsumo.vehicle, libsumo.lane
        s = self.setup
        margin = s.min_gap_m + 2 * s.step_s * float(np.max(s.initial_speeds_mps) + 40.0)
        by_lane: dict[str, list[tuple[float, float]]] = {}
        for i, (edge, idx, pos) in enumerate(self._start_edge):
            by_lane.setdefault(f"{edge}_{idx}", []).append(
                (pos - float(s.lengths_m[i]) - margin, pos + margin))
        for lane_id, spans in by_lane.items():
            for other in lane.getLastStepVehicleIDs(lane_id):
                if other in self._members:
                    continue
                front = veh.getLanePosition(other)
                back = front - veh.getLength(other)
                if any(back < hi and front > lo for lo, hi in spans):
                    veh.remove(other)
                    self._event("removal", other, detail="background vehicle removed from the "
                                "platoon's insertion footprint")

    def _api(self, libsumo: object) -> _StepAPI:
        """The SWIG entry points behind the per-step calls (``libsumo.vehicle.getDistance``
        etc. are one-line Python wrappers around them, and ``simulation.step`` also runs
        TraCI's step listeners, which this plant does not use; calling them directly saves
        ~0.05-0.2 us per call), falling back to the public API."""
        if self._fast is None:
            raw = getattr(libsumo, "_libsumo", None)
            try:
                self._fast = _StepAPI(raw.vehicle_getDistance, raw.vehicle_getSpeed,
                                      raw.vehicle_setSpeed, raw.lane_getLastStepVehicleNumber,
                                      raw.vehicle_getIDCount, raw.simulation_step)
            except AttributeError:
                veh = libsumo.vehicle
                self._fast = _StepAPI(veh.getDistance, veh.getSpeed, veh.setSpeed,
                                      libsumo.lane.getLastStepVehicleNumber,
                                      veh.getIDCount, libsumo.simulation.step)
        return self._fast

    def _path_lane_ids(self, x: np.ndarray) -> list[str]:
        """Lanes of the platoon's path between its last member's rear and its leader."""
        lanes = self.road.path_lanes
        if self._lane_starts is None:
            self._lane_starts = [a for a, _, _ in lanes]
            self._lane_ends = [b for _, b, _ in lanes]
        lo = float(x[-1]) - float(self.setup.lengths_m[-1])
        hi = float(x[0])
        key = (bisect.bisect_left(self._lane_ends, lo),
               bisect.bisect_right(self._lane_starts, hi))
        found = self._lane_window.get(key)
        if found is None:
            found = list(dict.fromkeys(lane for _, _, lane in lanes[key[0]:key[1]]))
            if len(self._lane_window) > 64:
                self._lane_window.clear()
            self._lane_window[key] = found
        return found

    def _no_outsider(self, libsumo: object, x: np.ndarray,
                     ahead: np.ndarray | None = None) -> bool:
        """True when the lanes of the platoon's path hold exactly the N members, in order:
        then every member's ``getLeader`` is its predecessor and there is no cut-in, and
        the per-member ``getLeader`` calls are skipped.

        ``ahead`` is ``x[:-1] - x[1:]`` when the caller has it (the gaps need it): the order
        test ``ahead > 0`` is then ``x[:-1] > x[1:]`` exactly (an IEEE difference has the
        sign of the comparison; a NaN fails both)."""
        if not self._fast_leaders or self.n < 2:
            return False
        if ahead is None:
            ahead = x[:-1] - x[1:]
        if np.count_nonzero(ahead > 0.0) != self.n - 1:
            return False
        if self.setup.lane_change_mode == 0:
            # members cannot leave the path's lanes (no lane changes; teleports and removals
            # end control), so N vehicles in the whole simulation, or else on these lanes,
            # are exactly the N members
            api = self._api(libsumo)
            if api.vehicle_count() == self.n:
                return True
            return sum(map(api.lane_count, self._path_lane_ids(x))) == self.n
        get_ids = libsumo.lane.getLastStepVehicleIDs
        count = 0
        members = self._members
        for lane in self._path_lane_ids(x):
            on = get_ids(lane)
            if not members.issuperset(on):
                return False
            count += len(on)
        return count == self.n

    def _read(self, libsumo: object, first: bool = False) -> Snapshot | None:
        """One batched read of every member (direct getters, no subscriptions).

        The realised acceleration is not read: SUMO sets it to ``(v_new - v_old) / dt``
        in every step (``MSVehicle::updateState``), so it is computed from the speeds
        (bit-identical to ``getAcceleration``; read once after insertion).
        """
        veh = libsumo.vehicle
        s = self.setup
        ids = self.ids
        n = self.n
        api = self._api(libsumo)
        try:
            if self._pred is not None and self._gone.any():  # some have left at an exit
                here = [vid for vid, g in zip(ids, self._gone, strict=True) if not g]
                dist, v = np.full(n, np.nan), np.full(n, np.nan)
                dist[~self._gone] = np.fromiter(map(api.distance, here), float, len(here))
                v[~self._gone] = np.fromiter(map(api.speed, here), float, len(here))
            else:
                dist = np.fromiter(map(api.distance, ids), float, n)
                v = np.fromiter(map(api.speed, ids), float, n)
            if first:
                a = np.fromiter(map(veh.getAcceleration, ids), float, n)
            else:
                a = (v - self._v) / s.step_s
        except libsumo.TraCIException:  # "Vehicle 'x' is not known": arrived, removed
            known = set(veh.getIDList())
            lost = next(vid for vid in ids if vid not in known)
            self._lose(lost, "no longer in the simulation")
            return None
        # off the road (e.g. while teleporting).  np.count_nonzero, here and below: 0.2 us on
        # a small boolean array, where ndarray.any / .all and ufunc reductions cost ~1 us
        if np.count_nonzero(dist == SUMO_INVALID):
            self._lose(ids[int(np.argmax(dist == SUMO_INVALID))], "not on the road")
            return None
        x = self._base + dist
        self._x, self._v, self._a = x, v, a
        if self._pred is not None:  # manoeuvres: gaps to each member's own predecessor
            return self._read_members(libsumo, x, v, a, first)
        ahead = x[:-1] - x[1:]
        gap = np.empty(self.n)
        gap[0] = np.nan
        np.subtract(ahead, s.lengths_m[:-1], out=gap[1:])
        if not first and self._no_outsider(libsumo, x, ahead):
            # no vehicle but members on the path: each leader is the predecessor, no cut-in
            # (getLeader's gap + minGap equals this geometric gap to 1e-6 m); the read-only gap
            # array serves as all three gap readings, unchanged, without copies
            if self._cut_in_any:
                self._cut_outs(range(1, n))
            return self._snapshot(libsumo, x, v, a, gap, gap, gap, v, self._no_cut)
        look = np.where(np.isfinite(gap[1:]), np.maximum(gap[1:], 0.0) + 50.0, 50.0).tolist()
        leads = [veh.getLeader(vid, d) for vid, d in zip(ids[1:], look, strict=True)]
        sg = np.full(self.n, np.nan)
        radar_gap, radar_v = gap.copy(), np.empty(n)
        radar_v[0], radar_v[1:] = np.nan, v[:-1]
        cut = np.zeros(n, dtype=bool)
        for i, lead in enumerate(leads, start=1):
            who = lead[0] if lead else ""
            if who == ids[i - 1]:
                sg[i] = radar_gap[i] = lead[1] + s.min_gap_m
                intruder = ""
            else:
                intruder = who if who and who not in self._members else ""
            if intruder:
                # the radar sees the stranger directly ahead: its gap and speed
                cut[i] = True
                radar_gap[i] = lead[1] + s.min_gap_m
                radar_v[i] = veh.getSpeed(intruder)
            if intruder != self._cut_in[i]:
                if self._cut_in[i] and not first:
                    self._cut_outs([i])
                if intruder and not first:
                    self._event("cut-in", ids[i], intruder, detail=f"{intruder} is between "
                                f"{ids[i]} and its predecessor {ids[i - 1]} "
                                f"(radar gap {radar_gap[i]:.2f} m, length "
                                f"{veh.getLength(intruder):.3f} m)")
                self._cut_in[i] = intruder
        self._cut_in_any = any(self._cut_in)
        return self._snapshot(libsumo, x, v, a, gap, sg, radar_gap, radar_v, cut)

    def _cut_outs(self, members) -> None:
        """``cut-out`` events for the members whose stranger ahead has left."""
        for i in members:
            if self._cut_in[i]:
                self._event("cut-out", self.ids[i], self._cut_in[i],
                            detail=f"{self._cut_in[i]} is no longer between {self.ids[i]} and "
                            f"its predecessor {self.ids[i - 1]}")
                self._cut_in[i] = ""
        self._cut_in_any = any(self._cut_in)

    def _snapshot(self, libsumo: object, x: np.ndarray, v: np.ndarray, a: np.ndarray,
                  gap: np.ndarray, sg: np.ndarray, radar_gap: np.ndarray,
                  radar_v: np.ndarray, cut: np.ndarray) -> Snapshot:
        s = self.setup
        veh = libsumo.vehicle
        ids = self.ids
        if radar_v is v:
            radar_v = np.empty(self.n)
            radar_v[0], radar_v[1:] = np.nan, v[:-1]
        extra = {"leader_gap_sumo_m": sg, "radar_gap_m": radar_gap,
                 "radar_speed_mps": radar_v, "cut_in": cut}
        if s.log_emissions:
            extra["fuel_mg_per_s"] = np.array([veh.getFuelConsumption(vid) for vid in ids])
            extra["co2_mg_per_s"] = np.array([veh.getCO2Emission(vid) for vid in ids])
        if s.sumo_energy:  # SUMO's Energy model over the step that ended now [Wh/s -> W]
            extra["sumo_power_w"] = 3600.0 * np.array(
                [veh.getElectricityConsumption(vid) for vid in ids])
        if self._grade:
            self._slope = extra["slope_deg"] = np.array([veh.getSlope(vid) for vid in ids])
        self._gap = gap
        # x, v, a and gap are new arrays every step, shared with the plant's state: read-only
        # (setflags: 0.12 us a call, the flags.writeable property 0.4)
        x.setflags(write=False)
        v.setflags(write=False)
        a.setflags(write=False)
        gap.setflags(write=False)
        self._t = t = float(libsumo.simulation.getTime()) - self._t0
        return Snapshot(time_s=round(t, 9), position_m=x, speed_mps=v, accel_mps2=a,
                        gap_m=gap, extra=extra)

    def _lose(self, vid: str, why: str) -> None:
        if self.status == "ok":
            self.status = "member-lost"
        self._event("member-lost", vid, detail=why)

    def advance(self, policy: Policy) -> Snapshot | None:
        """Command one step of ``policy``, step SUMO, read back.

        Returns ``None`` (and sets :attr:`status`) when control cannot go on: a collision
        involving a member (``stop_on_collision``), a member that arrived, teleported or was
        removed.
        """
        import libsumo

        if not self._started or self._closed:
            raise SimulationError("advance() needs a started, open SumoPlant")
        if self.status != "ok":
            return None
        t = self._t
        # the state arrays are the last snapshot's, read-only (see _snapshot): handed to the
        # policy as they are, no copies
        u = np.asarray(policy(t, self._x, self._v, self._a), dtype=float)
        if u.shape != (self.n,):
            raise ValueError(f"policy returned shape {u.shape}, expected ({self.n},)")
        if not self._plexe_lag:  # the plexe engine clamps its output instead (DiscreteLag)
            u = np.maximum(u, self._lo)  # NaN stays NaN
        np.minimum(u, self._hi, out=u)
        # "partial": some member is (or was) not commanded; the common case skips the masks
        partial = (self._released_any or not self._commanded_all
                   or bool(np.count_nonzero(np.isnan(u))))
        if partial:
            want = self._commanded & ~np.isnan(u)
            u[~want] = 0.0
        # what the leader's packets carry next step: its command, as a CC car would store it
        leader_u = float(controller_accelerations(u[:1], self._v[:1], self.step_s, True)[0])
        if self._plexe_lag:
            # the CC model's engine is fed its controller acceleration, floored at -v/dt
            u = controller_accelerations(u, self._v, self.step_s, True)
        if self._lag.active or self._plexe_lag:  # first-order actuator lag (as the zoh plant)
            u = self._lag(u)
            if partial:  # members left to SUMO keep their own acceleration in the lag state
                self._lag.a = u = np.where(want, u, self._a)
        if self.traction is not None:  # power-limited acceleration at this step's speed
            u = self.traction.apply(t, u, self._v, self._gap, self.events, self._slope,
                                    want if partial else None)
            if self._lag.active:
                self._lag.a = u  # the lag goes on from the acceleration really realised
        target = self._v + u * self.step_s
        if (self._lag.active or self._plexe_lag) and (target < 0).any():
            # the car stops instead of reversing: the actuator realises -v/dt, and that is
            # the acceleration the lag goes on from (as the CC model's engine does)
            stop = target < 0
            self._lag.a[stop] = -self._v[stop] / self.step_s
        np.maximum(target, 0.0, out=target)
        if partial:
            target[~want] = np.nan  # not commanded (no override check either)
        self._target = target
        api = self._api(libsumo)
        try:
            if self._feed is not None:
                self._feed.feed(libsumo, self._k, self._v, self._a, self._leader_u)
            self._leader_u = leader_u
            if partial:
                self._hand_over(libsumo, want)
                on = np.flatnonzero(want)
                deque(map(api.set_speed, [self.ids[i] for i in on], target[on].tolist()),
                      maxlen=0)
            else:
                deque(map(api.set_speed, self.ids, target.tolist()), maxlen=0)
            if self.strangers is not None:
                self.strangers.before_step(libsumo, t, self._x, self._v, target, self.road)
            api.step(0.0)
            self._k += 1
            if self._feed is not None:
                self.native_commands[1:] = self._feed.read_commands(libsumo)[1:]
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:  # unrelated classes
            raise SimulationError(f"SUMO failed at t = {t:.3f} s: {exc}"
                                  + self._messages_suffix()) from None
        snap = self._after_step(libsumo)
        if self.setup.native in ("sumo-acc", "sumo-cacc"):
            # SUMO's ACC and CACC models expose no command: their realised acceleration
            self.native_commands[1:] = snap.accel_mps2[1:] if snap is not None else np.nan
        return snap

    def _hand_over(self, libsumo: object, want: np.ndarray) -> None:
        """Release the members that are no longer commanded to SUMO, take back the others."""
        veh, ids, mode = libsumo.vehicle, self.ids, self.setup.speed_mode
        for i in np.flatnonzero(want & self._released):
            veh.setSpeedMode(ids[i], mode)  # back under our control
        for i in np.flatnonzero(~want & ~self._released):
            # hand over to SUMO's car following with SUMO's own safety checks (in mode 0
            # Krauss ignores the speed limit: measured 40.8 m/s on a 33.33 m/s road)
            veh.setSpeed(ids[i], -1.0)
            veh.setSpeedMode(ids[i], DEFAULT_SPEED_MODE)
        self._released = ~want
        self._released_any = bool(self._released.any())

    def _after_step(self, libsumo: object) -> Snapshot | None:
        self._step_events(libsumo)
        if self.status != "ok":
            if self.status == "collision":
                # the colliders still exist with collision.action warn: keep the final state
                self.final_snapshot = self._read(libsumo)
            return None
        snap = self._read(libsumo)
        if snap is None:
            return None
        self._check_speeds(libsumo, snap)
        if self._lane_todo:
            self._change_lanes(libsumo, snap.position_m)
        return snap

    def _change_lanes(self, libsumo: object, x: np.ndarray) -> None:
        """Lane changes the route needs (:attr:`platoon.sumo.network.Road.lane_changes`), as a unit.

        On an edge where the platoon must change lanes, every member still to change does so
        at the same step once all of them are on that edge, or once the leader is within
        :data:`LANE_CHANGE_RESERVE_M` of the edge's end; members that reach the edge later
        change on entering it. A request is repeated until SUMO reports the member on its
        new lane (``changeLane`` with the plant's lane-change mode)."""
        veh = libsumo.vehicle
        for todo in self._lane_todo:
            k, to, start, end, pending = todo["k"], todo["to"], todo["start"], todo["end"], \
                todo["pending"]
            on = pending & (x >= start) & (x < end)
            if not todo["started"]:
                reserve = min(LANE_CHANGE_RESERVE_M, 0.5 * (end - start))
                todo["started"] = bool(on[pending].all() or (pending[0] and x[0] >= end - reserve)
                                       or not pending[0])
            if not todo["started"]:
                continue
            for i in np.flatnonzero(on):
                vid = self.ids[i]
                if veh.getLaneIndex(vid) == to:
                    pending[i] = False
                    self._event("lane-change", vid, detail=f"edge {self.road.edges[k]} lane "
                                f"{todo['from']} -> {to} at x = {x[i]:.2f} m")
                else:
                    veh.changeLane(vid, to, LANE_CHANGE_HOLD_S)
        self._lane_todo = [t for t in self._lane_todo if t["pending"].any()]

    def _step_events(self, libsumo: object) -> None:
        sim = libsumo.simulation
        m = self._members
        for c in sim.getCollisions():
            if c.collider not in m and c.victim not in m:
                continue
            pair = (c.collider, c.victim)
            if pair in self._collided:
                continue
            self._collided.add(pair)
            me = c.collider if c.collider in m else c.victim
            other = c.victim if me == c.collider else c.collider
            self._event("collision", me, other,
                        detail=f"{c.type} collider {c.collider} ({c.colliderSpeed:.2f} m/s) "
                        f"victim {c.victim} ({c.victimSpeed:.2f} m/s) on {c.lane} at "
                        f"{c.pos:.2f} m")
            if self.setup.stop_on_collision and self.status == "ok":
                self.status = "collision"
        for vid in sim.getStartingTeleportIDList():
            if vid in m:
                self._event("teleport", vid, detail="SUMO teleported the member")
                if self.status == "ok":
                    self.status = "member-lost"
        for vid in sim.getArrivedIDList():
            if vid in m and self.may_leave(vid):  # it left the platoon for its exit
                self.gone(vid)
                self._event("exit", vid, detail="left the simulation at its exit edge")
            elif vid in m:
                self._event("arrival", vid, detail="reached the end of its route")
                if self.status == "ok":
                    self.status = "arrived"
        for vid in sim.getEmergencyStoppingVehiclesIDList():
            if vid in m and not self._emergency[self._index[vid]]:
                self._emergency[self._index[vid]] = True
                self._emergency_any = True
                self._event("emergency-brake", vid, detail="SUMO reports an emergency stop")

    def _check_speeds(self, libsumo: object, snap: Snapshot) -> None:
        hard = snap.accel_mps2 < self._hard
        if self._emergency_any or np.count_nonzero(hard):
            self._check_hard(snap, hard)
        # a NaN target (not commanded) compares False (no warning: comparisons are quiet)
        over = np.abs(snap.speed_mps - self._target) > SPEED_OVERRIDE_TOL_MPS
        if self._override_any or np.count_nonzero(over):
            self._check_override(snap, over)

    def _check_hard(self, snap: Snapshot, hard: np.ndarray) -> None:
        s = self.setup
        new = hard & ~self._emergency
        if new.any():
            for i in np.flatnonzero(new):
                self._event("emergency-brake", self.ids[i],
                            detail=f"deceleration {-snap.accel_mps2[i]:.3f} m/s² beyond "
                            f"decel_max {s.decel_max_mps2[i]:.3f}")
        self._emergency = hard | (self._emergency & (snap.accel_mps2 < 0))
        self._emergency_any = bool(self._emergency.any())

    def _check_override(self, snap: Snapshot, over: np.ndarray) -> None:
        s = self.setup
        new = over & ~self._override
        if new.any():
            for i in np.flatnonzero(new):
                self._event("speed-override", self.ids[i],
                            detail=f"commanded {self._target[i]:.4f} m/s, SUMO drove "
                            f"{snap.speed_mps[i]:.4f} m/s (speed mode {s.speed_mode})")
        self._override = over
        self._override_any = bool(over.any())

    def signals(self) -> LiveSignals | None:
        """The route's traffic signals in this simulation (:class:`platoon.sumo.signals.
        LiveSignals`), or None when the route has none; after :meth:`start`."""
        if not self.road.stop_lines:
            return None
        from platoon.sumo.signals import LiveSignals

        return LiveSignals(self.road.stop_lines, self._t0)

    def start_places(self) -> list[tuple[str, int, float]]:
        """Where each member was inserted: (edge, lane index, position on the lane [m])."""
        return list(self._start_edge)

    def traffic(self) -> dict[str, object]:
        """The other traffic now (``platoon check`` calls it right after :meth:`start`).

        Returns
        -------
        dict
            ``sumo_time_s``; ``others_total`` (vehicles in the simulation besides the
            members); ``others_on_route`` and ``mean_speed_on_route_mps`` (those on the
            route's edges, NaN speed when none); ``ahead_on_path`` (on the platoon's lanes
            ahead of the leader, within the route); ``types_on_route`` (vType id -> count of
            those on the route's edges); ``pending`` (vehicles loaded or still to depart,
            SUMO's ``getMinExpectedNumber`` less those running).
        """
        import libsumo

        veh, edge, sim = libsumo.vehicle, libsumo.edge, libsumo.simulation
        route_edges = list(dict.fromkeys(self.road.edges))
        ids = [v for e in route_edges for v in edge.getLastStepVehicleIDs(e)
               if v not in self._members]
        speeds = [veh.getSpeed(v) for v in ids]
        types: dict[str, int] = {}
        for v in ids:
            t = veh.getTypeID(v)
            types[t] = types.get(t, 0) + 1
        lead = float(self._x[0])
        ahead = 0
        for start, _end, lane in self.road.path_lanes:
            for v in libsumo.lane.getLastStepVehicleIDs(lane):
                if v not in self._members and start + veh.getLanePosition(v) > lead:
                    ahead += 1
        running = veh.getIDCount()
        return {"sumo_time_s": float(sim.getTime()), "others_total": running - self.n,
                "others_on_route": len(ids),
                "mean_speed_on_route_mps": float(np.mean(speeds)) if speeds else float("nan"),
                "ahead_on_path": ahead, "types_on_route": types,
                "pending": max(0, int(sim.getMinExpectedNumber()) - running)}

    def sumo_version(self) -> tuple[int, str] | None:
        """What ``libsumo.start`` returned for this plant (record it with the run)."""
        return self.version

    def close(self) -> None:
        """Close SUMO and delete the temporary files (idempotent)."""
        global _active
        if self._closed:
            return
        self._closed = True
        if self._started:
            import libsumo

            try:
                libsumo.close()
            except Exception:  # noqa: BLE001 - closing must not mask the real error
                pass
            if _active is self:
                _active = None
        if self._console is not None:
            self._console.restore()
            self._console = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

