r"""Traffic signals: a scripted leader that obeys them, what the platoon does at them, and the
record of it.  Pure logic, no simulator: :mod:`platoon.sumo.signals` reads SUMO's signals
and hands this module a state function.

A signal on the platoon's route is a *stop line* (:class:`StopLine`): the route position of
the end of the lane entering a signalised junction, the traffic light (``tls``) and the index
of the link the platoon's route uses in its state string.  SUMO's link states: ``G``/``g``
green (major / minor), ``y``/``Y`` yellow, ``r``/``R`` red, ``u`` red-yellow (still a stop),
``s`` green after a stop, ``o``/``O`` off.  A state read at (control) time ``t`` is the one
that governed the step that ended at ``t`` (SUMO switches a signal at the start of a step).

The ``obey`` leader (:class:`ObeyingLeader`)
--------------------------------------------
The scripted profile's command ``u_p`` (its mean acceleration over the step) is capped by a
comfortable stop at the stop point ``s* = s - STOP_MARGIN_M`` of a red, or of a yellow the
leader cannot clear:

* the cap is the braking curve of deceleration ``b`` (``platoon.stop_decel_mps2``) sampled as
  the plant realises a held acceleration: the largest next speed ``v1`` from which a stop at
  ``b`` still ends at ``s*``, ``v1^2 = 2 b (D - (v + v1) h / 2)`` with ``D = s* - x``, i.e.
  ``v1 = (-b h + sqrt(b^2 h^2 + 8 b (D - v h / 2))) / 2`` (``D`` less ``v tau`` for a
  leader with its own actuator lag ``tau``), and the command
  ``u = max(min(u_p, (v1 - v) / h), -decel_max)`` (the platoon's own limit); once
  ``v <= b h`` the next step stops (at most ``b``: the curve alone would creep on);
* a yellow is *cleared* when the line is reached before it ends at the current speed
  (``s - x <= v (t_switch - t)``); one that cannot be cleared is stopped for when the stop
  needs at most ``decel_max`` (``v^2 <= 2 decel_max (s - x - v tau)``), else the leader drives on
  (and a red crossing, if it comes to that, is recorded).  The decision is taken once per
  yellow;
* at green the cap lifts; the leader then returns to its profile's speed at most at its
  ``accel_max`` (at most ``decel_max`` down), ``u = clip((v_p(t + h) - v) / h)``, and is on
  its profile again (its command the profile's) once its speed has been the profile's to
  :data:`TRACK_TOL_MPS` at two steps in a row (soon after the step that reaches it without a
  lag of its own; a few more with ``leader_lag_s``, whose lag this tracking then settles).

The decision reads only the leader's own state, its profile and the signal: the capped trace
is the same for every controller behind it (the disturbance of a comparison), it is what is
logged and what the followers see.

The record (:class:`SignalObserver`)
------------------------------------
Every stop-line crossing of every member (its time interpolated within the step), the
``red-crossing`` events (the state that governed the step of the crossing was red; with the
seconds into red: crossing time minus the time the link turned red, walking back over the
programme's consecutive red phases), and the ``signal-stop`` events: a member stands (below
:data:`STOP_SPEED_MPS`) while the link of its next stop line is not green and it is queued
for it (within :data:`QUEUE_HEAD_M` of the line, plus the room of the members ahead of it:
their lengths, standstill gaps and :data:`QUEUE_SLACK_M` each); once per member and red
(a stop at yellow belongs to the red that follows it; creeping in the queue is no new
stop).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from platoon.errors import InputError
from platoon.plant import Event

if TYPE_CHECKING:
    from platoon.config import Experiment
    from platoon.leader import LeaderProfile

#: Link states that mean stop (red, and red-yellow before green).
RED_STATES = frozenset("rRu")
YELLOW_STATES = frozenset("yY")
#: A member counts as stopped below this speed [m/s].
STOP_SPEED_MPS = 0.1
#: The obeying leader stops with its front this far before the stop line [m].
STOP_MARGIN_M = 1.0
#: The leader is back on its profile when its speed is within this of the profile's [m/s].
TRACK_TOL_MPS = 1e-6
#: Default comfortable deceleration of a stop at a signal [m/s^2] (at most decel_max): the
#: deceleration traffic engineers take for the yellow interval (ITE: 3.0-3.4 m/s^2).
COMFORT_DECEL_MPS2 = 3.0
#: The first member of a queue stops within this distance of the stop line [m]; each member
#: behind it has the room of those ahead (length, standstill gap) and this much more.
QUEUE_HEAD_M = 30.0
QUEUE_SLACK_M = 10.0
#: The observer skips at most this many steps between full checks.
MAX_SKIP_STEPS = 20
_EPS_S = 1e-6

LEADER_MODES = ("obey", "ignore")
FOLLOWER_MODES = ("as-unit", "split")


# --------------------------------------------------------------------------- settings


def resolve_settings(exp: Experiment) -> Experiment:
    """The signal settings written out: on SUMO ``leader.signals = "obey"``,
    ``platoon.at_signal = "as-unit"`` and ``platoon.stop_decel_mps2 = min(3, decel_max)``
    unless given; the ideal plant keeps what the file says (it has no signals)."""
    if exp.plant != "sumo":
        return exp
    lead, pl = exp.leader, exp.platoon
    decel = float(np.min(np.asarray(pl.decel_max_mps2, float)))
    leader = dataclasses.replace(lead, signals=lead.signals or "obey")
    platoon = dataclasses.replace(
        pl, at_signal=pl.at_signal or "as-unit",
        stop_decel_mps2=pl.stop_decel_mps2 if pl.stop_decel_mps2 is not None
        else min(COMFORT_DECEL_MPS2, decel))
    return dataclasses.replace(exp, leader=leader, platoon=platoon)


def validate_settings(exp: Experiment, file: str) -> None:
    """Refuse signal settings that cannot be honoured (one message, exit 2)."""
    lead, pl = exp.leader, exp.platoon
    if lead.signals == "ignore" and lead.profile == "traffic":
        raise InputError("'ignore' applies to a scripted leader; SUMO drives a 'traffic' "
                         "leader, and SUMO's car following stops at red (use 'obey', or a "
                         "scripted profile)", file=file, field="leader.signals")
    if pl.at_signal == "split":
        _split_refusals(exp, file)
    if pl.stop_decel_mps2 is not None:
        decel = float(np.min(np.asarray(pl.decel_max_mps2, float)))
        if not 0 < pl.stop_decel_mps2 <= decel:
            raise InputError(f"{pl.stop_decel_mps2!r} is not allowed; a comfortable stop "
                             f"decelerates at more than 0 and at most the platoon's "
                             f"decel_max_mps2 ({decel:g} m/s^2)", file=file,
                             field="platoon.stop_decel_mps2")


def _split_refusals(exp: Experiment, file: str) -> None:
    """``split`` changes who follows whom (the manoeuvres' membership timeline): refused,
    with the law or setting that cannot take it, where the manoeuvres refuse it too."""
    c = exp.controller

    def bad(field: str, why: str) -> InputError:
        return InputError(f"'split' changes who follows whom at a signal; {why}", file=file,
                          field=field)

    if exp.plant == "sumo" and exp.leader.profile == "traffic":
        raise bad("platoon.at_signal", "with a 'traffic' leader SUMO drives the head; use "
                  "'as-unit' or a scripted leader")
    if c.protocol.startswith(("cc-", "sumo-")):
        raise bad("controller.protocol", f"{c.protocol!r} is SUMO's own C++ fed in the "
                  "platoon's fixed order and cannot follow it: use its Python twin "
                  f"{c.protocol.removeprefix('cc-')!r} (sumo-acc and sumo-cacc have none) "
                  "or 'as-unit'")
    if c.topology == "custom":
        raise bad("controller.topology", "'custom' edges name fixed vehicle indices: use "
                  "predecessor, bidirectional, lookahead or leader-predecessor")
    for label in c.operator_labels:
        kind = getattr(c, label).kind
        if kind in ("delayed", "gps"):
            raise bad(f"controller.{label}.kind", f"{kind!r} keeps a history of the fixed "
                      "platoon: use linear, saturated or time-varying operators")
    if exp.platoon.vehicle_class is not None:
        raise bad("platoon.vehicle_class", "vehicle classes follow the fixed platoon's "
                  "order; 'split' takes the platoon's own length and limit fields")


def ideal_note(exp: Experiment) -> str | None:
    """The one line that says the ideal plant has no signals, when a signal option is set."""
    if exp.plant == "sumo":
        return None
    given = [f"{k} = {v!r}" for k, v in (("leader.signals", exp.leader.signals),
                                        ("platoon.at_signal", exp.platoon.at_signal),
                                        ("platoon.stop_decel_mps2",
                                         exp.platoon.stop_decel_mps2)) if v is not None]
    if not given:
        return None
    return (f"the ideal plant has no traffic signals: {', '.join(given)} "
            "take effect on plant = 'sumo' only")


# --------------------------------------------------------------------------- the road


@dataclass(frozen=True)
class StopLine:
    """A signal on the route: where its stop line is and which link the route uses."""

    #: route position of the stop line (the end of the lane entering the junction) [m]
    position_m: float
    tls: str
    #: index of the route's link in the traffic light's state string
    link: int
    from_edge: str = ""
    to_edge: str = ""


def _link_word(c: str) -> str:
    if c in RED_STATES:
        return "red" if c != "u" else "red-yellow"
    if c in YELLOW_STATES:
        return "yellow"
    return {"G": "green", "g": "green (minor)", "s": "green after stop",
            "o": "off", "O": "off"}.get(c, repr(c))


def is_green(c: str) -> bool:
    """Whether the link state lets a vehicle drive on (not red, red-yellow or yellow)."""
    return c not in RED_STATES and c not in YELLOW_STATES


# --------------------------------------------------------------------------- programmes


@dataclass(frozen=True)
class Programme:
    """A traffic light's programme anchored in control time (0 = control start).

    ``phase`` is the phase showing at control start, switched in at ``start_s`` (<= 0): a
    phase switched in at ``s`` with duration ``d`` shows at the read times ``(s, s + d]``.
    Exact for static programmes (``kind = "static"``); for actuated ones it is the programme
    run at its phases' nominal durations.
    """

    tls: str
    kind: str
    durations: tuple[float, ...]
    states: tuple[str, ...]
    phase: int
    start_s: float

    @property
    def cycle_s(self) -> float:
        return float(sum(self.durations))

    @property
    def exact(self) -> bool:
        return self.kind == "static"

    def phase_at(self, t: float) -> tuple[int, float]:
        """The phase showing at read time ``t`` and the time it switched in."""
        d, n = self.durations, len(self.durations)
        p, s = self.phase, self.start_s
        end = s + d[p]
        if t <= end + _EPS_S or self.cycle_s <= 0:
            return p, s
        cycles = max(math.ceil((t - end) / self.cycle_s) - 1, 0)
        s, p = end + cycles * self.cycle_s, (p + 1) % n
        while t > s + d[p] + _EPS_S:
            s += d[p]
            p = (p + 1) % n
        return p, s

    def state_at(self, link: int, t: float) -> tuple[str, float]:
        """The link's state read at ``t`` and the time of the next switch."""
        p, s = self.phase_at(t)
        return self.states[p][link], s + self.durations[p]

    def red_since(self, link: int, t: float) -> float | None:
        """When the link turned red, if it is red (or red-yellow) at read time ``t``."""
        p, s = self.phase_at(t)
        if self.states[p][link] not in RED_STATES:
            return None
        n = len(self.durations)
        for _ in range(n - 1):
            q = (p - 1) % n
            if self.states[q][link] not in RED_STATES:
                break
            p, s = q, s - self.durations[q]
        return s

    def red_intervals(self, link: int, t0: float, t1: float) -> list[tuple[float, float]]:
        """The intervals ``[a, b]`` of switch times within ``[t0, t1]`` during which the link
        is red (it governs the steps from ``a`` to ``b``)."""
        out: list[tuple[float, float]] = []
        p, s = self.phase_at(t0 + _EPS_S)
        n = len(self.durations)
        while s < t1 and len(out) < 100_000:
            e = s + self.durations[p]
            if self.states[p][link] in RED_STATES and e > t0:
                a, b = max(s, t0), min(e, t1)
                if out and abs(out[-1][1] - a) < _EPS_S:
                    out[-1] = (out[-1][0], b)
                else:
                    out.append((a, b))
            s, p = e, (p + 1) % n
            if self.cycle_s <= 0:
                break
        return out

    def split(self, link: int) -> dict[str, float]:
        """Seconds of green, yellow and red of the link per cycle."""
        out = {"green_s": 0.0, "yellow_s": 0.0, "red_s": 0.0}
        for d, st in zip(self.durations, self.states, strict=True):
            c = st[link]
            key = "red_s" if c in RED_STATES else "yellow_s" if c in YELLOW_STATES else "green_s"
            out[key] += d
        return out


#: ``state(j, t) -> (link state, time of the next switch)`` of stop line ``j`` read at ``t``.
StateFn = Callable[[int, float], tuple[str, float]]


# --------------------------------------------------------------------------- the leader


class ObeyingLeader:
    """The scripted leader at signals (module docstring): its profile's command, capped by a
    comfortable stop at a red or at a yellow it cannot clear, resumed at green.

    Parameters
    ----------
    lines : sequence of StopLine
        The route's stop lines, in route order.
    state : StateFn
        The signal state of stop line ``j`` read at ``t`` (SUMO's, or a :class:`Programme`'s).
    profile : LeaderProfile
        The scripted profile (its speed is what the leader returns to after a stop).
    step_s, stop_decel_mps2, decel_max_mps2, accel_max_mps2 : float
        The step, the comfortable stop's deceleration ``b`` and the leader's limits.
    exact : sequence of int
        Stop lines whose programme is static (their next switch is exact: a leader standing
        at such a red is held until it switches without asking again).
    lag_s : float
        The leader's own first-order actuator lag ``tau`` (``actuation.leader_lag_s``): its
        deceleration builds up over about ``tau``, in which it drives ``v tau``; the braking
        curve is taken that much before the stop point (without it a lagged leader braking
        hard overshot the line at red).
    """

    def __init__(self, lines: Sequence[StopLine], state: StateFn, profile: LeaderProfile,
                 step_s: float, stop_decel_mps2: float, decel_max_mps2: float,
                 accel_max_mps2: float, exact: Sequence[int] = (), lag_s: float = 0.0) -> None:
        self.pos = [float(s.position_m) for s in lines]
        self.lag = float(lag_s)  # the leader's own actuator lag: it brakes v * lag earlier
        self.exact = frozenset(exact)  # stop lines whose next switch is known exactly
        self.state = state
        self.profile = profile
        self.h = float(step_s)
        self.b = float(stop_decel_mps2)
        self.decel = float(decel_max_mps2)
        self.accel = float(accel_max_mps2)
        self.next = 0  # the next stop line ahead of the leader
        self.off = False  # off its profile (after a cap): tracking the profile's speed back
        self._skip = 0  # next steps in which no stop can become due (see command)
        self._held = -1  # the stop line it stands at, at rest (see command)
        self._held_until = -math.inf
        self._close = False  # its speed was the profile's at the last step (see command)
        self._yellow: tuple[int, float] | None = None
        self._yellow_stop = False
        #: first time the cap bound, per stop line (the start of the leader's stop for it)
        self.first_cap_s: dict[int, float] = {}
        #: steps on which the cap bound
        self.capped_steps = 0

    def command(self, t: float, x: float, v: float, base: float) -> float:
        """The leader's command for the step from ``t`` (state ``x``, ``v``; the profile's
        command ``base``).

        On its profile and far from its next stop line the leader skips the steps in which
        no stop can become due (even at ``accel_max`` all along, it is still outside the
        braking curve's reach then): the profile's command is returned as it is."""
        if self._skip and not self.off:
            self._skip -= 1
            return base
        if v == 0.0 and self._held == self.next and (
                t < self._held_until or self.state(self.next, t)[0] in RED_STATES):
            self.capped_steps += 1  # standing at its stop point while the red lasts
            return 0.0
        pos = self.pos
        while self.next < len(pos) and x >= pos[self.next]:
            self.next += 1
        if not self.off and self.next < len(pos):
            self._skip = self._far(x, v, pos[self.next])
        back = False
        if self.off:
            # back on its profile once its speed is the profile's (with a lag of its own
            # the leader needs a few steps of this tracking to settle there)
            close = abs(v - self.profile.speed(t)) <= TRACK_TOL_MPS
            back = close and self._close  # two steps in a row: the lag has settled too
            self._close = close
            if not back:
                want = (self.profile.speed(t + self.h) - v) / self.h
                base = min(max(want, -self.decel), self.accel)
        if self.next < len(pos):
            cap = self._cap(t, x, v, pos[self.next])
            if cap < base:
                self.off = True
                self.capped_steps += 1
                self.first_cap_s.setdefault(self.next, t)
                # at rest with nothing left to creep: held there while the red lasts (a
                # static programme's red until its next switch, others read every step)
                self._held = self.next if v == 0.0 and cap == 0.0 else -1
                self._held_until = -math.inf
                if self._held >= 0 and self.next in self.exact:
                    c, switch = self.state(self.next, t)
                    if c in RED_STATES:
                        self._held_until = switch - _EPS_S
                return cap
        if back:
            self.off = False
        return base

    def _far(self, x: float, v: float, line: float) -> int:
        """How many next steps certainly leave the cap unbound (:data:`MAX_SKIP_STEPS` at
        most): after ``k`` steps at ``accel_max`` the leader is still beyond the zone in
        which :meth:`_cap` looks at the signal."""
        h, a, b = self.h, self.accel, self.b
        for k in (MAX_SKIP_STEPS, 10, 5, 2):
            vk = v + a * (k + 1) * h
            if line - x - (v * k * h + a * (k * h) ** 2 / 2) > \
                    STOP_MARGIN_M + vk * (h + self.lag) + vk * vk / (2 * b) + 0.5:
                return k
        return 0

    def _cap(self, t: float, x: float, v: float, line: float) -> float:
        """The braking curve's command for the stop line at ``line``, or +inf where no stop
        is due (far away, green, or a yellow that is cleared)."""
        h, b = self.h, self.b
        ahead = line - x
        v1 = v + self.accel * h
        if ahead > STOP_MARGIN_M + v1 * (h + self.lag) + v1 * v1 / (2 * b) + 0.5:
            return math.inf  # not even a full step at accel_max could make the stop binding
        c, t_switch = self.state(self.next, t)
        if c in YELLOW_STATES:
            key = (self.next, t_switch)
            if self._yellow != key:  # decide once per yellow
                self._yellow = key
                clears = ahead <= v * max(t_switch - t, 0.0)
                self._yellow_stop = not clears and \
                    v * v <= 2 * self.decel * (ahead - v * self.lag)
            if not self._yellow_stop:
                return math.inf
        elif c not in RED_STATES:
            return math.inf
        rest = max(line - STOP_MARGIN_M - x - v * h / 2 - v * self.lag, 0.0)
        nxt = (-b * h + math.sqrt(b * b * h * h + 8 * b * rest)) / 2
        if v <= b * h and nxt <= v:
            nxt = 0.0  # the stop's last step, at most b (the curve would creep on)
        return max((nxt - v) / h, -self.decel)


# --------------------------------------------------------------------------- the record


@dataclass
class Crossing:
    """A member crossing a stop line: when, in which state, and how late into red."""

    time_s: float
    vehicle: int
    line: int
    state: str
    speed_mps: float
    seconds_into_red: float | None = None


@dataclass
class Stop:
    """A member stopped for a signal (a ``signal-stop`` event): once per red it waits at."""

    time_s: float
    vehicle: int
    line: int
    state: str
    distance_m: float
    #: when that red began (for a stop at yellow: when it ends and the red begins)
    red_since_s: float | None = None


@dataclass
class SignalObserver:
    """Stop-line crossings, red crossings and signal stops of every member (module
    docstring); events go to ``events`` (the plant's list) as they happen.

    Parameters
    ----------
    lines : sequence of StopLine
    ids : member ids
    state : StateFn
    red_since : callable ``(j, t) -> float or None``
        When the link of stop line ``j`` turned red, read at ``t`` (None if not red).
    events : list of Event
    x0, v0 : initial positions and speeds
    queue_m : sequence of float, optional
        Per member, how far before its next stop line it may stand and still be queued for
        it (default :data:`QUEUE_HEAD_M`: the room of the members ahead is the caller's).
    step_s, accel_mps2, decel_mps2 : float
        The step and bounds of any member's acceleration and deceleration: between full
        checks the observer skips the steps in which no member can reach its next stop line
        or come to a stop, and in which the signal a stopped member waits at cannot change
        (the per-step cost of the record is then one comparison; :data:`MAX_SKIP_STEPS` at
        most).
    """

    lines: Sequence[StopLine]
    ids: Sequence[str]
    state: StateFn
    red_since: Callable[[int, float], float | None]
    events: list
    x0: np.ndarray
    v0: np.ndarray
    queue_m: Sequence[float] | None = None
    step_s: float = 0.1
    accel_mps2: float = 10.0
    decel_mps2: float = 10.0
    crossings: list[Crossing] = field(default_factory=list)
    stops: list[Stop] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.ids)
        self.pos = [float(s.position_m) for s in self.lines] + [math.inf]
        x0 = np.asarray(self.x0, float)
        self.next = np.searchsorted(self.pos[:-1], x0, side="right").astype(int).tolist()
        self.next_pos = [self.pos[j] for j in self.next]
        self.queue = list(self.queue_m) if self.queue_m is not None else [QUEUE_HEAD_M] * n
        #: per member: (stop line, red) of its last recorded stop, and until when nothing
        #: new can happen to it standing there (the signal's next switch)
        self.last: list[tuple[int, float] | None] = [None] * n
        self.until = [-math.inf] * n
        self.skip = 0  # steps in which nothing can happen (see step_s)

    def after_step(self, t0: float, x_prev: np.ndarray, t: float, x: np.ndarray,
                   v: np.ndarray) -> None:
        """Record what happened in the step from ``t0`` to ``t`` (the new state ``x``, ``v``).

        One pass over the members in Python scalars (cheaper than numpy's per-call cost for
        platoons of tens; a few percent of SUMO's own per-vehicle cost for thousands),
        which also bounds how many next steps cannot hold a crossing or a new stop (they are
        skipped): from speed ``v`` a member drives at most ``v T + a T^2 / 2`` in ``T`` and
        needs at least ``(v - v_stop) / b`` to stop; a member standing at a signal it has
        been recorded for cannot stop anew before that signal switches.
        """
        if self.skip:
            self.skip -= 1
            return
        xs, vs = x.tolist(), v.tolist()
        next_pos, until = self.next_pos, self.until
        ahead, fastest, soon = math.inf, 0.0, math.inf
        a, b = self.accel_mps2, self.decel_mps2
        for i, xi in enumerate(xs):
            vi = vs[i]
            if xi >= next_pos[i]:
                self._crossed(i, t0, float(x_prev[i]), t, xi, vi)
            if vi > fastest:
                fastest = vi
            gap = next_pos[i] - xi
            if gap < ahead:
                ahead = gap
            if vi >= STOP_SPEED_MPS:
                wait = (vi - STOP_SPEED_MPS) / b  # until it can stop
                room = gap - self.queue[i]
                if room > 0:  # a stop before it is within queueing room is no signal stop
                    wait = max(wait, (-vi + math.sqrt(vi * vi + 2 * a * room)) / a)
            else:
                if t >= until[i]:
                    self._stopped(i, t, xi)
                wait = until[i] - t  # nothing new before its signal switches
            if wait < soon:
                soon = wait
        # time until any member can reach its next stop line: v T + a T^2 / 2 = ahead
        reach = (-fastest + math.sqrt(fastest * fastest + 2 * a * ahead)) / a \
            if math.isfinite(ahead) else math.inf
        k = min(reach, soon) / self.step_s
        self.skip = max(int(min(k, MAX_SKIP_STEPS)) - 1, 0)

    def _crossed(self, i: int, t0: float, x0: float, t: float, x: float, v: float) -> None:
        while x >= self.pos[self.next[i]]:
            j = self.next[i]
            line = self.lines[j]
            dx = x - x0
            frac = (line.position_m - x0) / dx if dx > 0 else 1.0
            tc = t0 + min(max(frac, 0.0), 1.0) * (t - t0)
            c, _ = self.state(j, t)
            late = None
            if c in RED_STATES:
                since = self.red_since(j, t)
                late = None if since is None else tc - since
                self.events.append(Event(
                    t, "red-crossing", self.ids[i], line.tls,
                    (f"{late:.2f} s into red" if late is not None else "red")
                    + f"; signal {line.tls} link {line.link} ({line.from_edge} -> "
                    f"{line.to_edge}), stop line at x = {line.position_m:.2f} m, crossed "
                    f"at {v:.2f} m/s, t = {tc:.2f} s"))
            self.crossings.append(Crossing(tc, i, j, c, v, late))
            self.next[i] += 1
        self.next_pos[i] = self.pos[self.next[i]]
        self.until[i] = -math.inf

    def _stopped(self, i: int, t: float, x: float) -> None:
        """Member ``i`` stands still: a signal stop if its next stop line shows no green, it
        is queued for it, and it has not been recorded for this red there yet."""
        j = self.next[i]
        if j >= len(self.lines):
            self.until[i] = math.inf
            return
        c, switch = self.state(j, t)
        self.until[i] = switch + _EPS_S  # nothing changes for it before the next switch
        ahead = self.pos[j] - x
        if is_green(c) or ahead > self.queue[i]:
            return
        red = self.red_since(j, t) if c in RED_STATES else switch
        key = (j, round(red, 6) if red is not None else t)
        if self.last[i] == key:
            return
        self.last[i] = key
        line = self.lines[j]
        self.stops.append(Stop(t, i, j, c, ahead, red))
        self.events.append(Event(
            t, "signal-stop", self.ids[i], line.tls,
            f"stopped {ahead:.2f} m before the stop line of signal {line.tls} "
            f"({_link_word(c)}) at x = {x:.2f} m"))


# --------------------------------------------------------------------------- checks


def predict_leader(lines: Sequence[StopLine], programmes: dict[str, Programme],
                   profile: LeaderProfile, exp: Experiment, x0: float,
                   lag_s: float = 0.0) -> dict[str, Any]:
    """What the ``obey`` leader will do at each signal, from the programmes and its profile:
    the same :class:`ObeyingLeader` driven over the horizon on a sampled double integrator
    (the leader's own lag included), as SUMO realises it.

    Returns
    -------
    dict
        ``stops``: per stop line index, ``(stop time, wait [s])`` for each stop (empty when it
        drives through), ``crossings``: per stop line, the crossing time (None if not
        reached), ``red_crossings``: how many stop lines it would cross at red.
    """
    from platoon.plant import DiscreteLag

    h = exp.step_s

    def state(j: int, t: float) -> tuple[str, float]:
        return programmes[lines[j].tls].state_at(lines[j].link, t)

    lead = ObeyingLeader(lines, state, profile, h, exp.platoon.stop_decel_mps2 or
                         COMFORT_DECEL_MPS2, float(exp.platoon.decel_max_mps2[0]),
                         float(exp.platoon.accel_max_mps2[0]),
                         [j for j, s in enumerate(lines) if programmes[s.tls].exact], lag_s)
    lag = DiscreteLag(np.array([lag_s]), h)
    x, v = float(x0), float(profile.speed(0.0))
    stops: dict[int, list[tuple[float, float]]] = {j: [] for j in range(len(lines))}
    crossings: dict[int, float | None] = {j: None for j in range(len(lines))}
    red = 0
    halted = None
    nxt = 0
    lo, hi = -float(exp.platoon.decel_max_mps2[0]), float(exp.platoon.accel_max_mps2[0])
    for k in range(exp.steps):
        t = k * h
        base = (profile.speed(t + h) - profile.speed(t)) / h
        u = min(max(lead.command(t, x, v, base), lo), hi)
        a = float(lag(np.array([u]))[0])
        v1 = max(v + a * h, 0.0)
        x1 = x + (v + v1) / 2 * h
        t1 = t + h
        while nxt < len(lines) and x1 >= lines[nxt].position_m:
            crossings[nxt] = t1
            if state(nxt, t1)[0] in RED_STATES:
                red += 1
            nxt += 1
        if v1 < STOP_SPEED_MPS and halted is None and v >= STOP_SPEED_MPS \
                and nxt < len(lines):
            halted = (nxt, t1)
        if halted is not None and v1 > STOP_SPEED_MPS:
            stops[halted[0]].append((halted[1], t1 - halted[1]))
            halted = None
        x, v = x1, v1
    if halted is not None:
        stops[halted[0]].append((halted[1], exp.steps * h - halted[1]))
    return {"stops": stops, "crossings": crossings, "red_crossings": red}


def describe(lines: Sequence[StopLine], programmes: dict[str, Programme], exp: Experiment,
             profile: LeaderProfile, x0: float) -> tuple[list[str], dict[str, Any] | None]:
    """``platoon check``'s lines on the signals of the route: each with its programme, its
    cycle and the route's link's split, and what a scripted leader will do there; and that
    prediction (:func:`predict_leader`; None for a ``traffic`` leader or actuated
    signals)."""
    out = ["  traffic lights: " + ", ".join(f"{s.tls} at {s.position_m:.1f} m" for s in lines),
           "  each signal (its stop line; cycle, and green/yellow/red of the route's link per "
           "cycle):"]
    scripted = exp.leader.profile != "traffic"
    pred = None
    if scripted and exp.leader.signals == "obey" and all(
            programmes[s.tls].exact for s in lines):
        pred = predict_leader(lines, programmes, profile, exp, x0,
                              float(exp.actuation.leader_lag_s))
    elif scripted and exp.leader.signals == "ignore":
        pred = _predict_ignore(lines, programmes, profile, exp, x0)
    for j, s in enumerate(lines):
        pr = programmes[s.tls]
        sp = pr.split(s.link)
        text = (f"    {s.tls} at {s.position_m:.1f} m ({s.from_edge} -> {s.to_edge}, link "
                f"{s.link}): {pr.kind}, cycle {pr.cycle_s:g} s, green {sp['green_s']:g} s, "
                f"yellow {sp['yellow_s']:g} s, red {sp['red_s']:g} s")
        if not scripted:
            text += "; leader: SUMO's car following (it stops at red)"
        elif pred is None:
            text += f"; leader: depends on the traffic ({pr.kind} programme)"
        else:
            when = pred["crossings"][j]
            stops = pred["stops"].get(j, [])
            if stops and exp.leader.signals == "obey":
                text += "; leader: stopped " + ", ".join(
                    f"at {a:.1f} s for {w:.1f} s" for a, w in stops)
            elif when is not None:
                state, _ = pr.state_at(s.link, when)
                word = "red: a red crossing" if state in RED_STATES else _link_word(state)
                text += f"; leader: crosses at {when:.1f} s ({word})"
            else:
                text += "; leader: not reached within the horizon"
        out.append(text)
    if pred is not None:
        total = sum(len(v) for v in pred["stops"].values())
        out.append(f"  leader ({exp.leader.profile}, signals = {exp.leader.signals!r}): "
                   f"{total} stop(s), {pred['red_crossings']} red crossing(s) predicted from "
                   "the programmes and the profile")
    return out, pred


def _predict_ignore(lines, programmes, profile, exp, x0) -> dict[str, Any]:
    """The ``ignore`` leader crosses where its profile takes it (profile distance)."""
    crossings: dict[int, float | None] = {}
    red = 0
    horizon = exp.duration_s
    for j, s in enumerate(lines):
        t = time_at_distance(profile, s.position_m - x0, horizon)
        crossings[j] = t
        if t is not None and programmes[s.tls].state_at(
                s.link, math.ceil(t / exp.step_s - 1e-9) * exp.step_s)[0] in RED_STATES:
            red += 1
    return {"stops": {}, "crossings": crossings, "red_crossings": red}


def time_at_distance(profile: LeaderProfile, d: float, horizon: float) -> float | None:
    """The first time at which the profile has driven ``d`` metres (None beyond the horizon)."""
    if d <= 0:
        return 0.0
    if profile.distance(horizon) < d:
        return None
    lo, hi = 0.0, horizon
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if profile.distance(mid) >= d:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-9:
            break
    return hi


# --------------------------------------------------------------------------- the layer


class SignalLayer:
    """The signal layer of one SUMO run: the ``obey`` leader's cap, the observer, and the
    record for ``metrics.json`` (:func:`platoon.analysis.signals.signal_section`).

    :meth:`leader_command` wraps the profile's command, and the runner hands every new
    snapshot to :meth:`after_step`; nothing else runs per step.

    Parameters
    ----------
    exp : Experiment
    live : platoon.sumo.signals.LiveSignals
    profile : LeaderProfile
    snap : Snapshot
        Where control starts.
    events : list of Event
        The plant's events (``red-crossing``, ``signal-stop`` are appended).
    """

    def __init__(self, exp: Experiment, live: Any, profile: LeaderProfile, snap: Any,
                 events: list) -> None:
        self.exp = exp
        self.live = live
        self.lines = live.lines
        self.profile = profile
        # SUMO may brake a member it drives at its emergency deceleration (9 m/s^2 or more)
        self.observer = SignalObserver(
            self.lines, tuple(exp.platoon.ids), live.state, live.red_since, events,
            snap.position_m, snap.speed_mps, queue_room(exp), exp.step_s,
            float(np.max(exp.platoon.accel_max_mps2)) + 1.0,
            max(float(np.max(exp.platoon.decel_max_mps2)), 9.0) + 1.0)
        self.leader = None
        if exp.leader.profile != "traffic" and exp.leader.signals == "obey":
            self.leader = ObeyingLeader(
                self.lines, live.state, profile, exp.step_s, exp.platoon.stop_decel_mps2,
                float(exp.platoon.decel_max_mps2[0]), float(exp.platoon.accel_max_mps2[0]),
                [j for j, s in enumerate(self.lines) if live.programmes[s.tls].exact],
                float(exp.actuation.leader_lag_s))
        self.start = snap
        self.last = snap
        self._snap = snap
        self.split: SignalSplitter | None = None

    def leader_command(self, command: Callable[[float, float], float]
                       ) -> Callable[[float, float], float]:
        """``command`` (the leader's, ``(t, v_0) -> u_0``: :mod:`platoon.leader_drive`) capped
        by :class:`ObeyingLeader` when it obeys."""
        lead = self.leader
        if lead is None:
            return command

        def capped(t: float, v0: float) -> float:
            base = command(t, v0)
            if lead._skip and not lead.off:  # far from any stop (ObeyingLeader.command)
                lead._skip -= 1
                return base
            s = self._snap
            return lead.command(t, float(s.position_m[0]), float(s.speed_mps[0]), base)

        return capped

    def splitter(self, timeline: Any) -> SignalSplitter:
        """The ``split`` policy on the run's membership timeline (kept for the record)."""
        self.split = SignalSplitter(self.exp, timeline, self.live, self.observer,
                                    self.observer.events)
        return self.split

    def after_step(self, new: Any) -> None:
        """Crossings and stops of the step that ended in ``new`` (which the next step starts
        from)."""
        s = self._snap
        self._snap = self.last = new
        obs = self.observer
        if obs.skip:  # nothing can have happened (SignalObserver.after_step)
            obs.skip -= 1
            return
        obs.after_step(s.time_s, s.position_m, new.time_s, new.position_m, new.speed_mps)


def queue_room(exp: Experiment) -> list[float]:
    """Per member, how far before a stop line it may stand and be queued for it:
    :data:`QUEUE_HEAD_M`, plus, for every member ahead, its length, the standstill gap behind
    it (``spacing_m`` or ``standstill_m``) and :data:`QUEUE_SLACK_M`."""
    from platoon.config import spacing_policy

    gap0, _ = spacing_policy(exp)
    lengths = np.asarray(exp.platoon.length_m, float)
    room = np.zeros(exp.n)
    room[1:] = np.cumsum(lengths[:-1] + gap0[1:] + QUEUE_SLACK_M)
    return (QUEUE_HEAD_M + room).tolist()


def start_signals(exp: Experiment, plant: Any, profile: LeaderProfile,
                  snap: Any) -> SignalLayer | None:
    """The signal layer of a run (None on the ideal plant and on a route without signals,
    where nothing of it runs). SUMO-driven followers (SUMO's own models) cross reds as the
    laws' members do when they cross as a unit."""
    if exp.plant != "sumo":
        return None
    live = plant.signals()
    if live is None:
        return None
    from platoon.config import NATIVE_PROTOCOLS

    if exp.controller.protocol in NATIVE_PROTOCOLS and exp.platoon.at_signal == "as-unit":
        live.ignore_red(tuple(exp.platoon.ids)[1:])
    return SignalLayer(exp, live, profile, snap, plant.events)


# --------------------------------------------------------------------------- split


def braking_cap(x: float, v: float, line: float, b: float, decel: float, h: float,
                lag: float = 0.0) -> float:
    """The braking curve's command for a stop ``STOP_MARGIN_M`` before ``line`` at ``b``
    (module docstring: ``v1^2 = 2 b (D - (v + v1) h / 2)``, ``D`` less ``v lag``), at
    least ``-decel``."""
    rest = max(line - STOP_MARGIN_M - x - v * h / 2 - v * lag, 0.0)
    nxt = (-b * h + math.sqrt(b * b * h * h + 8 * b * rest)) / 2
    if v <= b * h and nxt <= v:
        nxt = 0.0
    return max((nxt - v) / h, -decel)


def comfortable_stop(x: float, v: float, line: float, b: float, lag: float = 0.0) -> bool:
    """Whether a stop ``STOP_MARGIN_M`` before ``line`` needs at most ``b``:
    ``v^2 <= 2 b (line - margin - x - v lag)``."""
    room = line - STOP_MARGIN_M - x - v * lag
    return room > 0 and v * v <= 2 * b * room


#: Phase timeout of the manoeuvres a signal starts (a red's wait and the catch-up) [s].
SPLIT_TIMEOUT_S = 600.0


class SignalSplitter:
    """``at_signal = "split"``: a follower that can stop comfortably before a red (or a
    yellow it cannot clear) that the members ahead of it cross stops, and heads the rear
    part from then on; after green it catches up and rejoins — the manoeuvres' split and
    merge (:mod:`platoon.maneuvers`) started by the signal.

    Per step, before the law (:meth:`step`), along every platoon of the membership front
    to back: the first member ``b`` whose next stop line shows red (or a yellow it cannot
    clear at its speed) and that can stop before it at ``stop_decel_mps2``
    (:func:`comfortable_stop`, its own lag taken into account) splits off, unless the
    platoon's head stops there (then the platoon stops behind it, as a unit): the head has
    crossed that line, or clears its yellow, or cannot stop for it; the members between
    them cannot stop comfortably and cross behind it.

    The split keeps ``b`` ``gap_m`` (the policy's gap at the speed of the member ahead at
    the split) behind the front part's tail: it stops at the line (every head of a part
    split off obeys the signals as the leader does: :meth:`cap`), and after green catches
    up with the manoeuvres' tracking law (:func:`platoon.maneuvers.track`, at most
    ``approach_speed_mps`` faster than the front part); once it has crossed the line, a
    merge waits until it is back at that gap: the platoon is whole again (the rejoin), and
    the merge's close-gap brings it into formation. ``split`` and ``rejoin`` events; the
    record of every split for ``metrics.json``.

    Parameters
    ----------
    exp : the run's experiment
    timeline : platoon.maneuvers.Timeline
    live : the live signals (``state``; see :class:`platoon.sumo.signals.LiveSignals`)
    observer : SignalObserver (each vehicle's next stop line)
    events : list of Event
    """

    def __init__(self, exp: Experiment, timeline: Any, live: Any, observer: SignalObserver,
                 events: list) -> None:
        self.exp = exp
        self.timeline = timeline
        self.live = live
        self.obs = observer
        self.events = events
        self.lines = live.lines
        self.pos = [float(s.position_m) for s in self.lines]
        self.b = float(exp.platoon.stop_decel_mps2)
        self.h = float(exp.step_s)
        self.decel = np.asarray(exp.platoon.decel_max_mps2, float)
        self.lag = np.asarray(exp.actuation.lag_s, float)
        self.ids = tuple(exp.platoon.ids)
        self.splits: list[dict] = []
        self._yellow: dict[tuple[int, int, float], bool] = {}

    # -------------------------------------------------------------- decisions
    def _stops(self, i: int, j: int, t: float, x: float, v: float) -> bool:
        """Whether vehicle ``i`` would (or should) stop at stop line ``j`` now: red or a
        yellow it cannot clear, and a comfortable stop within reach."""
        c, switch = self.live.state(j, t)
        line = self.pos[j]
        if c in YELLOW_STATES:
            key = (i, j, switch)
            if key not in self._yellow:
                clears = line - x <= v * max(switch - t, 0.0)
                self._yellow[key] = not clears and comfortable_stop(
                    x, v, line, self.b, float(self.lag[i]))
            return self._yellow[key]
        if c not in RED_STATES:
            return False
        return comfortable_stop(x, v, line, self.b, float(self.lag[i]))

    def _head_stops(self, i: int, j: int, t: float, x: float, v: float) -> bool:
        """Whether a head (which obeys the signals, :class:`ObeyingLeader`, :meth:`cap`)
        stops at stop line ``j``: at red; at a yellow it cannot clear, when the stop needs
        at most its ``decel_max``."""
        c, switch = self.live.state(j, t)
        if c in RED_STATES:
            return True
        if c not in YELLOW_STATES:
            return False
        line = self.pos[j]
        clears = line - x <= v * max(switch - t, 0.0)
        return not clears and v * v <= 2 * float(self.decel[i]) * (line - x -
                                                                     v * float(self.lag[i]))

    def _rejoins(self, t: float) -> None:
        """Once the head of a part split off has crossed the stop line it stopped at, its
        rejoin waits (a merge after the split, when it is back at the gap behind the front
        part's tail)."""
        from platoon.config import ManeuverSpec
        from platoon.maneuvers import _Running

        tl = self.timeline
        for s in self.splits:
            if s["_merge"] is not None or self.obs.next[s["_head"]] <= s["_line"]:
                continue
            rear = int(tl.platoon_id[s["_head"]])
            if rear <= 0 or tl.membership.chains[rear][0] != s["_head"]:
                continue  # not the head of a part of its own (the split did not happen)
            n = s["_split"].rsplit("-", 1)[1]
            merge = ManeuverSpec(kind="merge", id=f"signal-rejoin-{n}", start_s=t,
                                 platoon=rear, after=s["_split"],
                                 within_m=s["_gap"] + 0.5, phase_timeout_s=SPLIT_TIMEOUT_S)
            tl.running.append(_Running(merge, merge.id))
            s["_merge"] = merge.id

    def step(self, t: float, snap: Any) -> None:
        """Start the splits the signals ask for (and their rejoins) on the membership now."""
        tl = self.timeline
        x, v = snap.position_m, snap.speed_mps
        nxt = self.obs.next
        if self.splits:
            self._rejoins(t)
        for p, chain in enumerate(tl.membership.chains):
            if len(chain) < 2:
                continue
            head = chain[0]
            for k in range(1, len(chain)):
                b = chain[k]
                j = nxt[b]
                if j >= len(self.lines) or self.pos[j] - x[b] > 300.0:
                    continue
                if nxt[head] == j and self._head_stops(head, j, t, float(x[head]),
                                                       float(v[head])):
                    break  # its head stops there: the part stops behind it, as a unit
                if nxt[head] < j or not self._stops(b, j, t, float(x[b]), float(v[b])):
                    continue  # the members ahead of it cross: it follows them across
                if any(r.status in ("waiting", "running") and r.spec.kind == "split"
                       and r.spec.platoon == p for r in tl.running):
                    break  # one split of a platoon at a time
                a = chain[k - 1]
                self._split(t, p, k, b, j, float(tl.policy[b] + tl.headway[b] * v[a]))
                break

    def _split(self, t: float, p: int, k: int, b: int, j: int, gap: float) -> None:
        """Platoon ``p`` splits at member index ``k`` (vehicle ``b``, stopping at stop line
        ``j``); the rear part keeps ``gap`` (the policy's gap at the speed of the member
        ahead now) behind the front part's tail."""
        from platoon.config import ManeuverSpec
        from platoon.maneuvers import _Running

        tl = self.timeline
        n = len(self.splits)
        split = ManeuverSpec(kind="split", id=f"signal-split-{n}", start_s=t, platoon=p,
                             position=k, gap_m=gap, phase_timeout_s=SPLIT_TIMEOUT_S)
        tl.running.append(_Running(split, split.id))
        line = self.lines[j]
        c, switch = self.live.state(j, t)
        self.splits.append({"tls": line.tls, "stop_line_m": line.position_m,
                            "head": self.ids[b], "platoon": p, "position": k,
                            "split_s": float(t), "state": c, "rejoin_s": None,
                            "whole_s": None, "green_s": None, "status": "split",
                            "_split": split.id, "_merge": None, "_line": j, "_head": b,
                            "_gap": gap})
        self.events.append(Event(float(t), "split", self.ids[b], line.tls,
                                 f"{self.ids[b]} can stop comfortably before signal "
                                 f"{line.tls} ({_link_word(c)}), the member ahead of it "
                                 f"will not: it heads the rear part (platoon {p} split at "
                                 f"member {k})"))

    def after_step(self, t: float) -> None:
        """Follow the rejoins: the membership whole again (the merge's start) and the
        formation settled (its end)."""
        if not self.splits:
            return
        status = {r.id: r for r in self.timeline.running}
        for s in self.splits:
            if s["status"] in ("whole", "aborted"):
                continue
            if s["green_s"] is None:
                c, _ = self.live.state(s["_line"], t)
                if is_green(c) and t > s["split_s"]:
                    s["green_s"] = float(t)
            sp = status[s["_split"]]
            if sp.status == "aborted":
                s["status"], s["reason"] = "aborted", sp.reason
                continue
            if s["_merge"] is None:
                continue
            r = status[s["_merge"]]
            if r.status == "running" and s["rejoin_s"] is None:
                s["rejoin_s"], s["status"] = float(r.start_s), "rejoined"
                self.events.append(Event(float(t), "rejoin", s["head"], s["tls"],
                                         f"the rear part headed by {s['head']} rejoined "
                                         f"{s['rejoin_s'] - s['split_s']:.1f} s after the "
                                         f"split at {s['tls']}"))
            if r.status == "completed":
                s["whole_s"], s["status"] = float(r.end_s), "whole"
            elif r.status == "aborted":
                s["status"], s["reason"] = "aborted", r.reason

    # -------------------------------------------------------------- commands
    def cap(self, t: float, x: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The heads of parts split off obey the signals: their commands capped by the
        braking curve of their next stop line (a red, or a yellow they cannot clear)."""
        tl = self.timeline
        out = u
        for chain in tl.membership.chains[1:] if len(tl.membership.chains) > 1 else ():
            if not chain:
                continue
            i = chain[0]
            if i == tl.head:
                continue
            j = self.obs.next[i]
            if j >= len(self.lines):
                continue
            xi, vi = float(x[i]), float(v[i])
            line = self.pos[j]
            if line - xi > STOP_MARGIN_M + vi * (self.h + self.lag[i]) + \
                    vi * vi / (2 * self.b) + 5.0:
                continue
            c, switch = self.live.state(j, t)
            stop = c in RED_STATES
            if c in YELLOW_STATES:
                key = (i, j, switch)
                if key not in self._yellow:
                    clears = line - xi <= vi * max(switch - t, 0.0)
                    self._yellow[key] = not clears and vi * vi <= 2 * float(self.decel[i]) * \
                        (line - xi - vi * float(self.lag[i]))
                stop = self._yellow[key]
            if stop:
                capped = braking_cap(xi, vi, line, self.b, float(self.decel[i]), self.h,
                                     float(self.lag[i]))
                if capped < out[i]:
                    if out is u:
                        out = u.copy()
                    out[i] = capped
        return out

    def record(self) -> list[dict]:
        """Every split: where, who heads the rear, when the link turned green again, when
        the platoon was whole (the rejoin) and in formation again, and the durations."""
        out = []
        for s in self.splits:
            row = {k: v for k, v in s.items() if not k.startswith("_")}
            g = s["green_s"]
            row["rejoin_after_green_s"] = (s["rejoin_s"] - g
                                           if s["rejoin_s"] is not None and g is not None
                                           else None)
            row["rejoin_duration_s"] = (s["rejoin_s"] - s["split_s"]
                                        if s["rejoin_s"] is not None else None)
            out.append(row)
        return out
