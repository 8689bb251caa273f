"""Join, leave, split and merge: a membership timeline from which the graphs, the formation
offsets and the V2V sets of every step follow.

Every vehicle that is ever in a platoon is a row of the trajectories from the start: the
platoon's members (indices ``0 .. size-1``) and the joiners declared in ``[[joiners]]``
(indices ``size ..``), which depart with the platoon in their own lanes.  A
:class:`Membership` says, at each step, which platoons there are (each a *chain*: its
leader first, every member following the one before it) and who is in none.  The laws act
on the members only, through the graph :func:`controllers.graphs.from_chains` builds from
the chains with the experiment's topology: its Laplacian is block-diagonal, one block per
platoon, and it changes only at the phase boundaries where the membership does (the
paper's time-varying Laplacian ``L(t)``, piecewise constant).  Every law, the paper's and
the peers', is rewired to it (:func:`platoon.control.rewire`), the V2V link reads radar on
each member's new predecessor edge, and the SUMO plant measures each member's gap to its
new predecessor (and flags a stranger ahead of it, never a joiner, as a cut-in).

Formation offsets
-----------------
Each follower ``i`` has a reference ``g_i(t)`` for the constant part of its desired gap
(``spacing_m``, or ``standstill_m`` under the time-headway policy); the offsets are
``d_leader = 0``, ``d_i = d_pred(i) - length_pred(i) - g_i(t)`` along each chain
(:func:`platoon.config.desired_offsets` with time-varying gaps).  A manoeuvre moves
``g_i`` at most ``gap_rate_mps`` per second towards its goal, so gaps open and close at a
bounded rate, and at a membership change every new edge starts from the gap it has
(``g_i`` = the measured gap less the headway term: no jump of the spacing error, a
bumpless switch), then closes at that rate to the policy's spacing.  The logged
``spacing_error_m`` is the gap less this reference (what the law regulates) and
``desired_gap_m`` the reference itself.

Vehicles outside the laws
-------------------------
A joiner approaching its place, and the leader of a platoon split off the back of another,
are driven by an explicit position-tracking speed controller (:func:`track`) on the place
they head for (beside the gap, or ``gap_m`` behind the platoon ahead): the speed reference
``v_ref + clip(k_x (x* - x), +-approach_speed_mps)``, tracked with gain ``k_v``, within the
vehicle's limits, never faster than a constant-time-gap guard on whatever its radar sees
ahead in its own lane.  A member that has left, and a joiner whose join was aborted, are
released to SUMO (its car following, speed mode 31: SUMO's own safety checks).

Phases (each with ``phase_timeout_s``; an abort names its reason, and the platoon carries
on)
-------------------------------------------------------------------------------------------
* ``join`` (Plexe's ``joindemo.py``: GOING_TO_POSITION, OPENING_GAP, COMPLETED):
  ``approach`` (the joiner, in its lane, reaches ``gap_m`` behind the member that will be
  ahead of it, or ``gap_m`` ahead of the leader for a front join), ``open-gap`` (position k
  only: the member that will be behind it opens its gap to ``2 gap_m + length``),
  ``lane-change`` (when the target lane is free around the joiner; else it waits, and
  aborts as *target lane full*), then the membership changes and ``close-gap`` brings both
  new gaps to the policy;
* ``leave``: ``lane-change`` of the member (when the lane is free), the membership changes
  (its follower now follows its predecessor; the member is released, or sent to
  ``exit_edge``) and ``close-gap``;
* ``split`` at k: the membership changes at once (members k.. form a new platoon led by
  member k, tracking the front platoon's tail) and ``open-gap`` to ``gap_m``;
* ``merge``: the membership changes at once (the rear platoon becomes the tail of the one
  ahead) and ``close-gap``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from platoon.config import Experiment, ManeuverSpec, initial_state, spacing_policy
from platoon.errors import InputError
from platoon.plant import Event

#: Gains of :func:`track`: position error to speed reference [1/s] and speed error to
#: acceleration [1/s] (a second-order loop with omega_n = 0.71 rad/s, damping 0.71).
TRACK_KX_PER_S = 0.5
TRACK_KV_PER_S = 1.0
#: The guard of :func:`track` on the vehicle ahead in its own lane: standstill gap [m] and
#: time gap [s] below which the tracking controller may not accelerate towards it.
GUARD_STANDSTILL_M = 2.0
GUARD_HEADWAY_S = 1.0
#: Room a lane change needs behind and ahead of the vehicle's own length in the target
#: lane [m] (the joiner's gap to its future neighbours is ``gap_m``; strangers get this).
LANE_CHANGE_ROOM_M = 2.0
#: The trajectories' columns of a run with manoeuvres: each row's platoon (-1: none), index
#: in it, predecessor (vehicle index, -1: none), reference gap (the logged
#: ``spacing_error_m`` is ``gap_m - desired_gap_m``) and the run vehicle SUMO's
#: ``getLeader`` sees ahead (its index; -1 a stranger; NaN none within range).
MEMBERSHIP_COLUMNS = ("platoon_id", "member_index", "predecessor", "desired_gap_m",
                      "sumo_leader")
#: Phases of each kind, in order.
PHASES = {"join": ("approach", "open-gap", "lane-change", "close-gap"),
          "leave": ("lane-change", "close-gap"),
          "split": ("open-gap",),
          "merge": ("close-gap",)}


# --------------------------------------------------------------------------- membership


@dataclass(frozen=True)
class Membership:
    """Which platoons there are, and who is in none.

    ``chains[p]`` is platoon ``p``'s vehicle indices, its leader first, each member following
    the one before it (empty once the platoon has merged into another); vehicles in no
    chain are in no platoon.
    """

    n: int
    chains: tuple[tuple[int, ...], ...]

    @property
    def platoon_id(self) -> np.ndarray:
        """Per vehicle: its platoon, -1 for none."""
        out = np.full(self.n, -1)
        for p, chain in enumerate(self.chains):
            out[list(chain)] = p
        return out

    @property
    def member_index(self) -> np.ndarray:
        """Per vehicle: its index in its platoon (0 = its leader), -1 for none."""
        out = np.full(self.n, -1)
        for chain in self.chains:
            out[list(chain)] = np.arange(len(chain))
        return out

    @property
    def predecessor(self) -> np.ndarray:
        """Per vehicle: the member it follows, -1 for a leader or a vehicle in no platoon."""
        out = np.full(self.n, -1)
        for chain in self.chains:
            for a, b in zip(chain[:-1], chain[1:], strict=True):
                out[b] = a
        return out

    @property
    def leader(self) -> np.ndarray:
        """Per vehicle: the leader of its platoon (itself for a leader), -1 for none."""
        out = np.full(self.n, -1)
        for chain in self.chains:
            if chain:
                out[list(chain)] = chain[0]
        return out

    @property
    def order(self) -> np.ndarray:
        """A total order of the vehicles, platoon after platoon along each chain (the
        cut-in bookkeeping's notion of 'ahead of')."""
        out = np.full(self.n, -1)
        k = 0
        for chain in self.chains:
            out[list(chain)] = np.arange(k, k + len(chain))
            k += len(chain)
        rest = np.flatnonzero(out < 0)
        out[rest] = np.arange(k, k + rest.size)
        return out

    def text(self, ids: tuple[str, ...]) -> str:
        """``platoon 0: a b c; platoon 1: d e`` (the ``membership`` event's detail)."""
        return "; ".join(f"platoon {p}: " + " ".join(ids[i] for i in chain)
                         for p, chain in enumerate(self.chains) if chain)


# --------------------------------------------------------------------------- validation


def _vehicle_ids(exp: Experiment) -> tuple[str, ...]:
    own = exp.platoon.ids or tuple(f"platoon.{i}" for i in range(exp.platoon.size))
    return tuple(own) + tuple(v.id for v in exp.joiners or ())


def maneuver_ids(exp: Experiment) -> list[str]:
    """Each manoeuvre's id (``kind-k`` where the file names none)."""
    return [m.id if m.id is not None else f"{m.kind}-{k}"
            for k, m in enumerate(exp.maneuvers or ())]


def _max_duration(m: ManeuverSpec) -> float:
    return len(PHASES[m.kind]) * m.phase_timeout_s


def validate_maneuvers(exp: Experiment, file: str) -> None:
    """Refuse what a manoeuvre table cannot mean, with one line each (file, field, value,
    what is allowed): a join position beyond the platoon, a manoeuvre on a vehicle or a
    platoon before the manoeuvre that brings it in, two manoeuvres on one member that can
    run at once, unknown vehicles, settings a law or a plant cannot honour.

    The platoons are followed through the manoeuvres in file order, each assumed to
    complete (at run time one that cannot, aborts with its reason)."""
    def bad(field: str, message: str) -> InputError:
        return InputError(message, file=file, field=field)

    vehicles = exp.joiners or ()
    maneuvers = exp.maneuvers or ()
    if exp.plant != "sumo":
        raise bad("maneuvers", "manoeuvres change lanes on SUMO: they need plant = 'sumo'")
    c = exp.controller
    if maneuvers and exp.platoon.vehicle_class is not None:
        raise bad("platoon.vehicle_class", "vehicle classes (their drafting, power limits and "
                  "energy meter) follow the fixed platoon's order, which manoeuvres change; "
                  "manoeuvres take the platoon's own length and limit fields only")
    if maneuvers and c.protocol.startswith(("cc-", "sumo-")):
        raise bad("controller.protocol",
                  f"{c.protocol!r} is SUMO's own C++ fed by the plant in the platoon's fixed "
                  "order; manoeuvres change who follows whom, which it cannot follow here: "
                  f"use its Python twin {c.protocol.removeprefix('cc-')!r} (sumo-acc and "
                  "sumo-cacc have none)")
    if maneuvers and c.topology == "custom":
        raise bad("controller.topology", "'custom' edges name fixed vehicle indices, which "
                  "manoeuvres reorder; use predecessor, bidirectional, lookahead or "
                  "leader-predecessor (built within each platoon)")
    for label in c.operator_labels:
        kind = getattr(c, label).kind
        if maneuvers and kind in ("delayed", "gps"):
            raise bad(f"controller.{label}.kind",
                      f"{kind!r} keeps a history or a reference of the fixed platoon (a GPS "
                      "reference is the first leader's speed), which a split or a join "
                      "changes; use linear, saturated or time-varying operators with "
                      "manoeuvres (delays come from [comms])")
    own = exp.platoon.ids or tuple(f"platoon.{i}" for i in range(exp.platoon.size))
    seen: set[str] = set(own)
    for k, v in enumerate(vehicles):
        f = f"joiners[{k}]"
        if not v.id or v.id in seen:
            raise bad(f"{f}.id", f"{v.id!r} is empty or already the id of another vehicle")
        seen.add(v.id)
        if v.lane < 0:
            raise bad(f"{f}.lane", f"{v.lane!r} is not a lane index (an integer >= 0)")
        for name in ("length_m", "accel_max_mps2", "decel_max_mps2"):
            if not getattr(v, name) > 0:
                raise bad(f"{f}.{name}", f"{getattr(v, name)!r} is not allowed; must be > 0")
        if v.speed_mps is not None and not 0 <= v.speed_mps <= 200:
            raise bad(f"{f}.speed_mps", f"{v.speed_mps!r} is not allowed; 0..200 m/s")
        if v.lag_s is not None and not v.lag_s >= 0:
            raise bad(f"{f}.lag_s", f"{v.lag_s!r} is not allowed; must be >= 0 s")
        if abs(v.offset_m) > 1e5:
            raise bad(f"{f}.offset_m", f"{v.offset_m!r} is not allowed; within 100 km of the "
                      "leader")
    ids = maneuver_ids(exp)
    joiners = {v.id for v in vehicles}
    index = {vid: i for i, vid in enumerate(_vehicle_ids(exp))}
    chains: list[list[str]] = [list(own)]
    # when each vehicle and platoon comes into existence (file-order plan): the manoeuvre
    # that brings it in, and that manoeuvre's start
    since: dict[str, tuple[str, float]] = {}
    platoon_since: dict[int, tuple[str, float]] = {}
    busy: list[tuple[str, set[str], float, float, set[str]]] = []  # id, actors, start, end, after
    for k, (m, mid) in enumerate(zip(maneuvers, ids, strict=True)):
        f = f"maneuvers[{k}]"
        if mid in ids[:k]:
            raise bad(f"{f}.id", f"{mid!r} is the id of another manoeuvre; ids must be unique")
        for name, lo, strict in (("gap_rate_mps", 0.0, True), ("tolerance_m", 0.0, True),
                                 ("phase_timeout_s", 0.0, True),
                                 ("approach_speed_mps", 0.0, True), ("start_s", 0.0, False)):
            value = getattr(m, name)
            if not (value > lo if strict else value >= lo):
                raise bad(f"{f}.{name}", f"{value!r} is not allowed; must be "
                          f"{'>' if strict else '>='} {lo:g}")
        if m.start_s >= exp.duration_s:
            raise bad(f"{f}.start_s", f"{m.start_s!r} is not before the end of the run "
                      f"(duration_s = {exp.duration_s!r})")
        if m.gap_m is not None and not 0 < m.gap_m <= 1e4:
            raise bad(f"{f}.gap_m", f"{m.gap_m!r} is not allowed; a gap in (0, 10000] m")
        if m.within_m is not None:
            if m.kind not in ("join", "merge"):
                raise bad(f"{f}.within_m", f"a distance trigger applies to join and merge "
                          f"(the vehicle that approaches), not to {m.kind!r}")
            if not m.within_m >= 0:
                raise bad(f"{f}.within_m", f"{m.within_m!r} is not allowed; must be >= 0 m")
        afters: set[str] = set()
        if m.after is not None:
            if m.after not in ids[:k]:
                raise bad(f"{f}.after", f"{m.after!r} is not the id of an earlier manoeuvre "
                          f"(earlier: {', '.join(ids[:k]) or 'none'})")
            afters = {m.after}
            for other, _, _, _, before in busy:  # after is transitive
                if other == m.after:
                    afters |= before
        if m.lane is not None and m.kind != "leave":
            raise bad(f"{f}.lane", f"lane is the lane a leaving member changes to; not for "
                      f"{m.kind!r}")
        if m.exit_edge is not None and m.kind != "leave":
            raise bad(f"{f}.exit_edge", f"exit_edge is where a leaving member drives; not for "
                      f"{m.kind!r}")
        p = m.platoon
        if not 0 <= p < len(chains):
            raise bad(f"{f}.platoon", f"{p!r}: there is no platoon {p} at this manoeuvre "
                      f"(platoons 0..{len(chains) - 1}; a split creates the next one)")
        if p in platoon_since and m.after is None and m.start_s <= platoon_since[p][1]:
            raise bad(f"{f}.start_s", f"{m.start_s!r}: platoon {p} exists only once "
                      f"{platoon_since[p][0]!r} (from {platoon_since[p][1]:g} s) has split it "
                      f"off; start later or with after = {platoon_since[p][0]!r}")
        chain = chains[p]
        if not chain and m.kind != "join":
            raise bad(f"{f}.platoon", f"platoon {p} has merged into another by then")
        actors: set[str]
        if m.kind == "join":
            if m.vehicle not in joiners:
                raise bad(f"{f}.vehicle", f"{m.vehicle!r} is not a vehicle of [[joiners]] "
                          f"(declared: {', '.join(sorted(joiners)) or 'none'})")
            if any(m.vehicle in ch for ch in chains):
                raise bad(f"{f}.vehicle", f"{m.vehicle!r} is already in a platoon by then")
            pos = "back" if m.position is None else m.position
            size = len(chain)
            if pos == "front" and exp.leader.profile == "traffic":
                raise bad(f"{f}.position", "'front' hands the leader's profile to the joiner; "
                          "a 'traffic' leader is SUMO's and stays so: join behind it")
            if isinstance(pos, str):
                if pos not in ("back", "front"):
                    raise bad(f"{f}.position", f"{pos!r} is not allowed; 'back', 'front' or "
                              f"the member index k the joiner takes (1..{size})")
                k_at = size if pos == "back" else 0
            else:
                if not 1 <= pos <= size:
                    raise bad(f"{f}.position", f"{pos!r} is beyond the platoon: platoon {p} "
                              f"has {size} members then, so a joiner takes index 1..{size} "
                              f"({size} = the back), or 'front'")
                k_at = pos
            actors = {m.vehicle} | ({chain[k_at - 1]} if k_at > 0 else set()) | \
                ({chain[k_at]} if k_at < size else set())
            chain.insert(k_at, m.vehicle)
            since[m.vehicle] = (mid, m.start_s)
        elif m.kind == "leave":
            if m.vehicle is None or m.vehicle not in index:
                raise bad(f"{f}.vehicle", f"{m.vehicle!r} is not a vehicle of the run")
            if m.vehicle not in chain:
                if m.vehicle in joiners and m.vehicle not in since:
                    raise bad(f"{f}.vehicle", f"{m.vehicle!r} is in no platoon yet: it comes "
                              "in only after a join of it, which must come first in the file "
                              "(and this manoeuvre start after it)")
                raise bad(f"{f}.vehicle", f"{m.vehicle!r} is not in platoon {p} at this "
                          "manoeuvre (platoons follow the manoeuvres in file order)")
            if chain.index(m.vehicle) == 0:
                raise bad(f"{f}.vehicle", f"{m.vehicle!r} leads platoon {p}; a leader does "
                          "not leave (split the platoon behind it instead)")
            if m.vehicle in since and m.after is None and m.start_s <= since[m.vehicle][1]:
                raise bad(f"{f}.start_s", f"{m.start_s!r}: {m.vehicle!r} is in the platoon "
                          f"only once {since[m.vehicle][0]!r} (from {since[m.vehicle][1]:g} s)"
                          f" has brought it in; start later or with after = "
                          f"{since[m.vehicle][0]!r}")
            j = chain.index(m.vehicle)
            actors = {m.vehicle, chain[j - 1]} | ({chain[j + 1]} if j + 1 < len(chain)
                                                  else set())
            chain.remove(m.vehicle)
        elif m.kind == "split":
            size = len(chain)
            if not isinstance(m.position, int) or not 1 <= m.position < size:
                raise bad(f"{f}.position", f"{m.position!r} is not allowed; a split needs the "
                          f"member index k that leads the new platoon, 1..{size - 1}")
            actors = {chain[m.position - 1], chain[m.position]}
            chains.append(chain[m.position:])
            del chain[m.position:]
            platoon_since[len(chains) - 1] = (mid, m.start_s)
        else:  # merge
            if p == 0:
                raise bad(f"{f}.platoon", "platoon 0 is the front one: a merge names the rear "
                          "platoon, which joins the tail of the one ahead (created by a split)")
            front = next((q for q in range(p - 1, -1, -1) if chains[q]), None)
            if front is None:
                raise bad(f"{f}.platoon", f"no platoon ahead of platoon {p} to merge into")
            actors = {chain[0], chains[front][-1]}
            chains[front].extend(chain)
            chain.clear()
        start = m.start_s
        end = math.inf if m.within_m is not None else start + _max_duration(m)
        for other, o_actors, o_start, o_end, _ in busy:
            shared = actors & o_actors
            if shared and other not in afters and start < o_end and o_start < end:
                who = m.vehicle if m.vehicle in shared else sorted(shared)[0]
                raise bad(f"{f}.start_s", f"{m.start_s!r}: {who!r} would be in {other!r} and "
                          f"{mid!r} at once ({other!r} may run {o_start:g}-{o_end:g} s: "
                          f"phases x phase_timeout_s); start {mid!r} after that or with "
                          f"after = {other!r}")
        busy.append((mid, actors, start, end, afters))


# --------------------------------------------------------------------------- the run's vehicles


def expand(exp: Experiment) -> Experiment:
    """The experiment of the run's vehicles: the platoon's members and then the joiners of
    ``[[joiners]]``, with every per-vehicle field extended and the initial state explicit
    (the joiners at their offsets from the leader, in their own lanes).  Without vehicles
    it is ``exp`` itself; an expanded experiment is returned as it is."""
    extra = exp.joiners or ()
    if not extra or getattr(exp, "_expanded", False):
        return exp
    p = exp.platoon
    x0, v0 = initial_state(exp)
    n = p.size

    def ext(values, own):
        return tuple(np.broadcast_to(np.asarray(values), (n,)).tolist()) + tuple(own)

    gap0, _ = spacing_policy(exp)
    platoon = dataclasses.replace(
        p, size=n + len(extra),
        length_m=ext(p.length_m, [v.length_m for v in extra]),
        accel_max_mps2=ext(p.accel_max_mps2, [v.accel_max_mps2 for v in extra]),
        decel_max_mps2=ext(p.decel_max_mps2, [v.decel_max_mps2 for v in extra]),
        spacing_m=ext(p.spacing_m, [p.spacing_m[-1]] * len(extra)),
        headway_s=ext(p.headway_s, [p.headway_s[-1]] * len(extra)),
        standstill_m=ext(p.standstill_m, [p.standstill_m[-1]] * len(extra)),
        ids=ext(p.ids or [f"platoon.{i}" for i in range(n)], [v.id for v in extra]))
    speeds = [v0[0] if v.speed_mps is None else v.speed_mps for v in extra]
    initial = dataclasses.replace(
        exp.initial, positions_m=ext(x0, [x0[0] + v.offset_m for v in extra]),
        speeds_mps=ext(v0, speeds), speed_mps=ext(v0, speeds),
        spacing_error_m=ext(exp.initial.spacing_error_m, [0.0] * len(extra)))
    lag = exp.actuation.lag_s
    actuation = dataclasses.replace(exp.actuation, lag_s=ext(
        lag, [lag[-1] if v.lag_s is None else v.lag_s for v in extra]))
    out = dataclasses.replace(exp, platoon=platoon, initial=initial, actuation=actuation)
    object.__setattr__(out, "_expanded", True)
    object.__setattr__(out, "members", n)
    return out


def members_of(exp: Experiment) -> int:
    """How many of the run's vehicles start in the platoon (the rest are joiners)."""
    return int(getattr(exp, "members", exp.n))


def joiner_lanes(exp: Experiment) -> tuple[int | None, ...]:
    """Each run vehicle's departure lane: None (the route's) for members, the declared lane
    for joiners."""
    return (None,) * members_of(exp) + tuple(v.lane for v in exp.joiners or ())


def joiner_vtypes(exp: Experiment) -> tuple[dict | None, ...]:
    """Each run vehicle's own extra vType attributes (joiners' ``vtype``)."""
    return (None,) * members_of(exp) + tuple(dict(v.vtype) if v.vtype else None
                                             for v in exp.joiners or ())


# --------------------------------------------------------------------------- controllers


def track(target_m: np.ndarray, x: np.ndarray, v_ref: np.ndarray, v: np.ndarray,
          approach_mps: np.ndarray, guard_gap_m: np.ndarray, guard_speed_mps: np.ndarray,
          lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The explicit controller of vehicles outside the laws (a joiner approaching its place,
    a split-off leader keeping its distance):

    ``u = clip(k_v (v_ref + clip(k_x (x* - x), -a, a) - v), lo, hi)``,

    never above the guard on the vehicle ahead in its own lane (radar gap ``s``, its speed
    ``v_a``): ``u <= k_v (v_a + k_x (s - s_0 - h v) - v)``, the same loop on a constant
    time gap ``s_0 + h v`` (:data:`GUARD_STANDSTILL_M`, :data:`GUARD_HEADWAY_S`).  Gains
    :data:`TRACK_KX_PER_S`, :data:`TRACK_KV_PER_S`."""
    ref = v_ref + np.clip(TRACK_KX_PER_S * (target_m - x), -approach_mps, approach_mps)
    u = TRACK_KV_PER_S * (ref - v)
    room = guard_gap_m - GUARD_STANDSTILL_M - GUARD_HEADWAY_S * v
    guard = TRACK_KV_PER_S * (guard_speed_mps + TRACK_KX_PER_S * room - v)
    u = np.where(np.isfinite(guard), np.minimum(u, guard), u)
    return np.clip(u, lo, hi)


# --------------------------------------------------------------------------- the timeline


@dataclass
class _Running:
    """One manoeuvre's run-time state."""

    spec: ManeuverSpec
    id: str
    status: str = "waiting"  # waiting | running | completed | aborted
    phase: str | None = None
    phase_start: float = 0.0
    start_s: float | None = None
    end_s: float | None = None
    reason: str | None = None
    phases: list[dict] = field(default_factory=list)
    actor: int = -1          # the vehicle that moves (joiner, leaver, new leader, rear leader)
    front: int = -1          # the member ahead of the joiner's place
    behind: int = -1         # the member behind it
    platoon: int = 0
    lane: int = -1           # target lane of a lane change
    gap: float = 0.0         # gap_m resolved
    string: tuple[int, ...] = ()  # the members whose transient is measured (head .. tail)


class Timeline:
    """The membership of every step and the manoeuvres that change it (module docstring).

    Parameters
    ----------
    exp : the run's experiment (:func:`expand`).
    events : the plant's event list (phase and membership events are appended to it).
    """

    def __init__(self, exp: Experiment, events: list[Event]) -> None:
        self.exp = exp
        self.n = exp.n
        self.ids = tuple(exp.platoon.ids)
        m = members_of(exp)
        self.membership = Membership(self.n, (tuple(range(m)),))
        self.lengths = np.asarray(exp.platoon.length_m, float)
        self.policy, self.headway = spacing_policy(exp)
        self.gap_ref = self.policy.copy()
        self.gap_goal = self.policy.copy()
        self.rate = np.ones(self.n)
        self.lo = -np.asarray(exp.platoon.decel_max_mps2, float)
        self.hi = np.asarray(exp.platoon.accel_max_mps2, float)
        self.events = events
        self.changed = True  # the first step builds the graph
        self.running = [_Running(spec, mid) for spec, mid in
                        zip(exp.maneuvers or (), maneuver_ids(exp), strict=True)]
        #: vehicles the explicit controller drives: index -> (maneuver, kind of target)
        self.tracked: dict[int, _Running] = {}
        #: vehicles released to SUMO (NaN command)
        self.released = np.zeros(self.n, dtype=bool)
        #: every graph the laws have acted on (kept alive: see platoon.control.rewire)
        self.graphs: list = []
        self._refresh()

    # ------------------------------------------------------------ derived arrays
    def _refresh(self) -> None:
        mb = self.membership
        self.pred = mb.predecessor
        self.platoon_id = mb.platoon_id
        self.member_index = mb.member_index
        self.follower = self.pred >= 0
        self.in_law = self.follower.copy()  # the law commands followers only

    @property
    def head(self) -> int:
        """The first platoon's leader: the vehicle the leader profile drives (vehicle 0
        until a front join puts the joiner ahead of it)."""
        return int(self.membership.chains[0][0])

    def offsets(self) -> np.ndarray:
        """Formation offsets ``d`` of every vehicle (0 outside the platoons)."""
        d = np.zeros(self.n)
        for chain in self.membership.chains:
            for a, b in zip(chain[:-1], chain[1:], strict=True):
                d[b] = d[a] - self.lengths[a] - self.gap_ref[b]
        return d

    def desired_gap(self, v: np.ndarray) -> np.ndarray:
        """The reference gap of every follower (NaN elsewhere): ``g_i(t) + h_i v_i``."""
        return np.where(self.follower, self.gap_ref + self.headway * v, np.nan)

    def _event(self, t: float, kind: str, r: _Running | None, who: int, detail: str) -> None:
        self.events.append(Event(float(t), kind, self.ids[who] if who >= 0 else "",
                                 r.id if r is not None else "", detail))

    def _set_membership(self, t: float, chains: list[tuple[int, ...]], r: _Running) -> None:
        self.membership = Membership(self.n, tuple(tuple(c) for c in chains))
        self._refresh()
        self.changed = True
        self._event(t, "membership", r, r.actor, self.membership.text(self.ids))

    def _bumpless(self, i: int, gap: float, v: float, goal: float, rate: float) -> None:
        """A new edge starts from the gap it has and moves to ``goal`` at ``rate``."""
        self.gap_ref[i] = gap - self.headway[i] * v
        self.gap_goal[i] = goal
        self.rate[i] = rate

    # ------------------------------------------------------------ per step
    def ramp(self, dt: float) -> bool:
        """Move every reference gap towards its goal by at most ``rate * dt``; True when
        some moved (the offsets changed)."""
        diff = self.gap_goal - self.gap_ref
        if not np.any(diff):
            return False
        step = np.clip(diff, -self.rate * dt, self.rate * dt)
        self.gap_ref = self.gap_ref + step
        return True

    def step(self, t: float, snap, plant) -> None:
        """Advance every manoeuvre by one step at time ``t`` on the snapshot ``snap``;
        membership changes set :attr:`changed`; lane changes are asked of ``plant``."""
        x, v, gap = snap.position_m, snap.speed_mps, snap.gap_m
        self._speed = v
        for r in self.running:
            if r.status == "waiting":
                self._maybe_start(t, r, x, v, gap, plant)
            if r.status == "running":
                self._advance(t, r, x, v, gap, plant)

    def _ahead_gap(self, i: int, j: int, x: np.ndarray) -> float:
        """Gap of ``i`` behind ``j`` along the route (front bumper to rear bumper)."""
        return float(x[j] - x[i] - self.lengths[j])

    def _target(self, r: _Running, x: np.ndarray) -> float:
        """Where the approaching vehicle's front bumper is headed."""
        s = r.spec
        if s.kind == "join" and r.front < 0:  # front join: ahead of the leader
            return float(x[r.behind] + r.gap + self.lengths[r.actor])
        ahead = r.front
        return float(x[ahead] - self.lengths[ahead] - (self.gap_ref[r.actor]
                                                      if s.kind == "split" else r.gap))

    def _maybe_start(self, t: float, r: _Running, x, v, gap, plant) -> None:
        s = r.spec
        if t < s.start_s - 1e-9:
            return
        if s.after is not None:
            dep = next(o for o in self.running if o.id == s.after)
            if dep.status != "completed":
                if dep.status == "aborted":
                    self._abort(t, r, f"{s.after!r}, which it waits for, aborted")
                return
        chains = [list(c) for c in self.membership.chains]
        p = s.platoon
        if p >= len(chains) or not chains[p]:
            self._abort(t, r, f"there is no platoon {p} now")
            return
        chain = chains[p]
        r.platoon = p
        if s.gap_m is not None:
            r.gap = float(s.gap_m)
        else:  # twice the policy's gap at the platoon's speed now (Plexe's JOIN_DISTANCE)
            tail = chain[-1] if len(chain) > 1 else self.n - 1
            r.gap = 2.0 * float(self.policy[tail] + self.headway[tail] * v[chain[0]])
        if s.kind == "join":
            j = self.ids.index(s.vehicle)
            if self.platoon_id[j] >= 0 or self.released[j]:
                self._abort(t, r, f"{s.vehicle!r} is not available to join")
                return
            pos = "back" if s.position is None else s.position
            k = len(chain) if pos == "back" else (0 if pos == "front" else int(pos))
            if k > len(chain):
                self._abort(t, r, f"position {k} is beyond platoon {p} ({len(chain)} "
                            "members now)")
                return
            r.actor, r.front = j, (chain[k - 1] if k > 0 else -1)
            r.behind = chain[k] if k < len(chain) else -1
            if s.within_m is not None and abs(self._target(r, x) - x[j]) > s.within_m:
                return
            self.tracked[j] = r
        elif s.kind == "leave":
            i = self.ids.index(s.vehicle)
            if self.platoon_id[i] != p or self.member_index[i] <= 0:
                self._abort(t, r, f"{s.vehicle!r} is not a follower in platoon {p} now")
                return
            r.actor = i
            where = chain.index(i)
            r.front = chain[where - 1]
            r.behind = chain[where + 1] if where + 1 < len(chain) else -1
            here = plant.lane_of(i)
            r.lane = s.lane if s.lane is not None else plant.side_lane(i, here)
            if r.lane < 0:
                self._abort(t, r, f"no lane beside lane {here} to leave to")
                return
        elif s.kind == "split":
            k = int(s.position)
            if k >= len(chain):
                self._abort(t, r, f"position {k} is beyond platoon {p} ({len(chain)} members "
                            "now)")
                return
            r.actor, r.front = chain[k], chain[k - 1]
            r.string = tuple(chain[k:])
        else:  # merge
            lead = chain[0]
            ahead = [c for q, c in enumerate(chains) if c and q != p and x[c[-1]] > x[lead]]
            if not ahead:
                self._abort(t, r, f"no platoon ahead of platoon {p} to merge into")
                return
            front = min(ahead, key=lambda c: x[c[-1]])
            r.actor, r.front = lead, front[-1]
            if s.within_m is not None and self._ahead_gap(lead, r.front, x) > s.within_m:
                return
        r.status, r.start_s = "running", float(t)
        self._event(t, "maneuver", r, r.actor, f"{s.kind} started")
        self._begin(t, r, PHASES[s.kind][0])
        if s.kind == "split":
            rest = chain[: int(s.position)]
            chains[p] = rest
            chains.append(list(r.string))
            # the split-off leader keeps a plain distance behind the front platoon's tail
            self._bumpless(r.actor, self._ahead_gap(r.actor, r.front, x), 0.0, r.gap,
                           s.gap_rate_mps)
            self.tracked[r.actor] = r
            r.platoon = len(chains) - 1
            self._set_membership(t, [tuple(c) for c in chains], r)
        elif s.kind == "merge":
            front_p = int(self.platoon_id[r.front])
            chains[front_p] = chains[front_p] + chain
            chains[p] = []
            self.tracked.pop(r.actor, None)
            self._bumpless(r.actor, self._ahead_gap(r.actor, r.front, x), float(v[r.actor]),
                           float(self.policy[r.actor]), s.gap_rate_mps)
            r.string = tuple(chains[front_p][chains[front_p].index(r.actor):])
            self._set_membership(t, [tuple(c) for c in chains], r)

    def _begin(self, t: float, r: _Running, phase: str) -> None:
        r.phase, r.phase_start = phase, float(t)
        self._event(t, "phase", r, r.actor, f"{phase} start")

    def _end_phase(self, t: float, r: _Running, outcome: str = "done") -> None:
        r.phases.append({"phase": r.phase, "start_s": r.phase_start, "end_s": float(t),
                         "duration_s": float(t) - r.phase_start, "outcome": outcome})
        self._event(t, "phase", r, r.actor, f"{r.phase} {outcome} after "
                    f"{float(t) - r.phase_start:.2f} s")

    def _next(self, t: float, r: _Running) -> None:
        phases = PHASES[r.spec.kind]
        self._end_phase(t, r)
        k = phases.index(r.phase) + 1
        nxt = phases[k] if k < len(phases) else None
        if nxt == "open-gap" and (r.behind < 0 or r.front < 0):
            k += 1  # a join at the back or the front: no gap to open
        if nxt == "close-gap" and r.spec.kind == "leave" and r.behind < 0:
            k += 1  # the tail left: nothing to close
        if k >= len(phases):
            r.status, r.end_s, r.phase = "completed", float(t), None
            self._event(t, "maneuver", r, r.actor, f"{r.spec.kind} completed after "
                        f"{float(t) - r.start_s:.2f} s")
            return
        self._begin(t, r, phases[k])
        if phases[k] == "open-gap" and r.spec.kind == "join":
            # the opened gap 2 gap_m + length at the speed now (the reference is the
            # constant part of the desired gap: the headway term comes on top)
            b = r.behind
            self.gap_goal[b] = 2.0 * r.gap + self.lengths[r.actor] - \
                self.headway[b] * self._speed[b]
            self.rate[b] = r.spec.gap_rate_mps

    def _abort(self, t: float, r: _Running, reason: str) -> None:
        if r.status == "running":
            self._end_phase(t, r, "aborted")
        r.status, r.end_s, r.reason, r.phase = "aborted", float(t), reason, None
        if r.start_s is None:
            r.start_s = float(t)
        self._event(t, "maneuver", r, r.actor, f"{r.spec.kind} aborted: {reason}")
        if r.spec.kind == "join" and r.actor >= 0 and self.platoon_id[r.actor] < 0:
            self.tracked.pop(r.actor, None)
            self.released[r.actor] = True  # the joiner drives on under SUMO
            if r.behind >= 0 and self.platoon_id[r.behind] >= 0:
                self.gap_goal[r.behind] = self.policy[r.behind]  # the gap closes again
                self.rate[r.behind] = r.spec.gap_rate_mps

    def _timed_out(self, t: float, r: _Running) -> bool:
        return t - r.phase_start > r.spec.phase_timeout_s + 1e-9

    def _settled(self, i: int, gap: np.ndarray, v: np.ndarray, tol: float) -> bool:
        want = self.policy[i] + self.headway[i] * v[i]
        return bool(abs(gap[i] - want) <= tol and abs(self.gap_ref[i] - self.policy[i]) < 1e-9)

    def _advance(self, t: float, r: _Running, x, v, gap, plant) -> None:
        s = r.spec
        tol = s.tolerance_m
        if r.phase == "approach":
            off = self._target(r, x) - float(x[r.actor])
            if abs(off) <= tol:
                self._next(t, r)
            elif self._timed_out(t, r):
                self._abort(t, r, f"the joiner cannot catch up: still {off:.1f} m from its "
                            f"place after {s.phase_timeout_s:g} s")
        elif r.phase == "open-gap" and s.kind == "join":
            opened = self._ahead_gap(r.behind, r.front, x)
            if opened >= 2.0 * r.gap + self.lengths[r.actor] - tol:
                self._next(t, r)
            elif self._timed_out(t, r):
                self._abort(t, r, f"the gap opened to {opened:.1f} m only, not "
                            f"{2.0 * r.gap + self.lengths[r.actor]:.1f} m, in "
                            f"{s.phase_timeout_s:g} s")
        elif r.phase == "lane-change":
            i = r.actor
            if s.kind == "join":  # the platoon's lane where the joiner is, now
                ref = r.front if r.front >= 0 else r.behind
                if not plant.same_edge(i, ref):
                    plant.hold_lane(i)
                    if self._timed_out(t, r):
                        self._abort(t, r, f"{self.ids[i]} and {self.ids[ref]} were not on one "
                                    f"edge within {s.phase_timeout_s:g} s")
                    return
                r.lane = plant.lane_of(ref)
            if plant.lane_of(i) == r.lane:
                plant.hold_lane(i)
                self._changed_lane(t, r, x, v, plant)
                return
            if s.kind == "join":
                room = (r.gap - tol, r.gap - tol)
            else:
                room = (LANE_CHANGE_ROOM_M, LANE_CHANGE_ROOM_M)
            blocker = plant.lane_blocker(i, r.lane, *room)
            if blocker:
                plant.hold_lane(i)
                if self._timed_out(t, r):
                    self._abort(t, r, f"target lane {r.lane} full: {blocker} occupies the "
                                f"room {self.ids[i]} needs there for {s.phase_timeout_s:g} s")
            else:
                plant.request_lane(i, r.lane)
                if self._timed_out(t, r):
                    self._abort(t, r, f"{self.ids[i]} did not reach lane {r.lane} in "
                                f"{s.phase_timeout_s:g} s")
        elif r.phase == "close-gap":
            ok = all(self._settled(i, gap, v, tol) for i in self._closing(r))
            if ok:
                self._next(t, r)
            elif self._timed_out(t, r):
                self._abort(t, r, f"the gaps did not settle within {tol:g} m of the policy "
                            f"in {s.phase_timeout_s:g} s")
        elif r.phase == "open-gap":  # split
            i = r.actor
            if abs(self._ahead_gap(i, r.front, x) - r.gap) <= tol and \
                    abs(self.gap_ref[i] - r.gap) < 1e-9 and \
                    all(self._settled(j, gap, v, tol) for j in self._closing(r)):
                self._next(t, r)
            elif self._timed_out(t, r):
                self._abort(t, r, f"the new platoon's gap did not reach {r.gap:g} m in "
                            f"{s.phase_timeout_s:g} s")

    def _closing(self, r: _Running) -> list[int]:
        """The followers that must be back at the policy for the manoeuvre to end: the new
        edges and every member behind them (the transient they start travels down the
        string; the manoeuvre ends when the platoon is in formation again)."""
        s = r.spec
        first = {"join": r.actor, "leave": r.behind}.get(s.kind, r.actor)
        if first < 0 or self.platoon_id[first] < 0:
            return []
        chain = self.membership.chains[self.platoon_id[first]]
        return [i for i in chain[chain.index(first):] if self.pred[i] >= 0]

    def _changed_lane(self, t: float, r: _Running, x, v, plant) -> None:
        """The lane change is done: the membership changes (join: the joiner is in; leave:
        the member is out and released)."""
        s = r.spec
        chains = [list(c) for c in self.membership.chains]
        i = r.actor
        if s.kind == "join":
            chain = chains[r.platoon]
            if r.front >= 0:
                where = chain.index(r.front) + 1
            else:
                where = 0
            if r.front >= 0 and not x[r.front] > x[i]:
                self._abort(t, r, f"{self.ids[i]} is not behind {self.ids[r.front]} after its "
                            "lane change")
                return
            chain.insert(where, i)
            self.tracked.pop(i, None)
            if r.front >= 0:
                self._bumpless(i, self._ahead_gap(i, r.front, x), float(v[i]),
                               float(self.policy[i]), s.gap_rate_mps)
            if r.behind >= 0:
                self._bumpless(r.behind, self._ahead_gap(r.behind, i, x), float(v[r.behind]),
                               float(self.policy[r.behind]), s.gap_rate_mps)
            r.string = tuple(chain[chain.index(r.behind):]) if r.behind >= 0 else ()
        else:
            chain = chains[self.platoon_id[i]]
            chain.remove(i)
            self.released[i] = True
            if s.exit_edge is not None:
                plant.send_to(i, s.exit_edge)
            if r.behind >= 0:
                self._bumpless(r.behind, self._ahead_gap(r.behind, r.front, x),
                               float(v[r.behind]), float(self.policy[r.behind]),
                               s.gap_rate_mps)
                r.string = tuple(chain[chain.index(r.behind):])
        self._set_membership(t, [tuple(c) for c in chains], r)
        self._next(t, r)

    # ------------------------------------------------------------ commands
    def commands(self, x: np.ndarray, v: np.ndarray, radar_gap: np.ndarray,
                 radar_speed: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, u)``: the commands of the vehicles the laws do not command (tracked
        vehicles: :func:`track`; released ones and idle joiners: NaN, left to SUMO; the
        leaders of platoons split off keep tracking).  The first platoon's leader is the
        runner's (its profile).  ``seen``: the run vehicle each car's radar sees ahead
        (``sumo_leader``); the guard of :func:`track` applies where that is not the car it
        tracks (a stranger, or another car of the run, in its lane)."""
        mask = ~self.in_law
        mask[self.head] = False
        u = np.full(self.n, np.nan)
        idx = [i for i in self.tracked if mask[i]]
        if idx:
            a = np.asarray(idx)
            tgt = np.array([self._target(self.tracked[i], x) for i in idx])
            fronts = [self.tracked[i].front if self.tracked[i].front >= 0
                      else self.tracked[i].behind for i in idx]
            vref = v[fronts]
            appr = np.array([self.tracked[i].spec.approach_speed_mps for i in idx])
            other = seen[a] != np.asarray(fronts)  # the radar sees another car than its own
            u[a] = track(tgt, x[a], vref, v[a], appr, np.where(other, radar_gap[a], np.nan),
                         radar_speed[a], self.lo[a], self.hi[a])
        # a vehicle in no platoon that nothing tracks waits for its join at its speed
        idle = mask & ~self.released & np.isnan(u) & (self.platoon_id < 0)
        u[idle] = 0.0
        idle_lead = mask & ~self.released & np.isnan(u)
        u[idle_lead] = 0.0
        return mask, u

    # ------------------------------------------------------------ record
    def record(self, end_s: float) -> list[dict]:
        """Each manoeuvre's outcome and phases (the ``maneuvers`` section's skeleton)."""
        out = []
        for r in self.running:
            phases = list(r.phases)
            if r.status == "running":
                phases.append({"phase": r.phase, "start_s": r.phase_start, "end_s": end_s,
                               "duration_s": end_s - r.phase_start,
                               "outcome": "run ended"})
            out.append({
                "id": r.id, "kind": r.spec.kind,
                "vehicle": self.ids[r.actor] if r.actor >= 0 else None,
                "status": "not started" if r.status == "waiting" else
                ("unfinished" if r.status == "running" else r.status),
                "reason": r.reason, "start_s": r.start_s,
                "end_s": r.end_s if r.end_s is not None else (end_s if r.start_s is not None
                                                             else None),
                "duration_s": None if r.start_s is None else
                (r.end_s if r.end_s is not None else end_s) - r.start_s,
                "phases": phases,
                "string": [self.ids[i] for i in r.string],
            })
        return out
