"""The beacon link (:class:`V2VLink`): packets, the channel's outcomes, what each receiver
holds of each sender, age of information (see :mod:`platoon.comms`)."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from platoon.comms.channel import Bernoulli, Channel, Links
from platoon.comms.stats import LinkStats

#: Signals the packet's state carries and the receiver predicts to the current time, in the
#: order of the rows of :attr:`Packet.state`.
STATE_SIGNALS = ("position", "speed", "acceleration", "command")
#: Signals a radar measures (through gap and relative speed to the vehicle directly ahead).
RADAR_SIGNALS = ("position", "speed")
#: Trajectory columns of the age of information (s) of each follower's newest packet from
#: its predecessor and from the leader (NaN for the leader itself).
AGE_COLUMNS = ("v2v_age_predecessor_s", "v2v_age_leader_s")


@dataclass
class Packet:
    """One beacon of every sender: what a packet carries, in one place.

    ``state`` holds, row by row, the senders' :data:`STATE_SIGNALS` (position, speed,
    acceleration, last command) at the send time; ``extra`` the intermediate values their
    law computed in that step (filled by the step's first evaluation).  ``ok`` is the
    channel's outcome per tracked link (None: every link receives it).
    """

    step: int
    time_s: float
    arrival: int
    state: np.ndarray  # (4, N)
    ok: np.ndarray | None  # (E,) bool per tracked link, or None (all delivered)
    #: the per-sender models' outcome (N,) (None: no per-sender loss)
    sender_ok: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    delivered: bool = False


def packet(step: int, time_s: float, arrival: int, x: np.ndarray, v: np.ndarray,
           a: np.ndarray, u: np.ndarray) -> Packet:
    """The beacon every vehicle sends at ``step``: its send time and measured state."""
    return Packet(step, float(time_s), arrival, np.array((x, v, a, u), dtype=float), None)


class V2VLink:
    """Beacon-based V2V with delay, beacon interval, a channel model and age compensation;
    radar for the vehicle directly ahead.

    What each receiver knows is held **per link** (receiver, sender): the newest packet the
    channel delivered on that link.  The links are every follower's predecessor and leader
    (for the age of information) and every edge of the graphs the law reads
    (:meth:`listen`), fixed at the first :meth:`begin_step`.

    Parameters
    ----------
    n : int
        Number of vehicles.
    step_s : float
        Simulation step.
    delay_s, beacon_interval_s : float
        Multiples of ``step_s`` (validated by the experiment loader); ``None`` beacons every
        step.
    loss : float
        Packet loss probability per packet (sender, beacon), in [0, 1): the
        :class:`~platoon.comms.channel.Bernoulli` channel, used when ``channel`` is None.
    radar : bool
        Predecessor relative position and speed measured on board instead of communicated.
    seed : int
        Seed of the loss process (with ``channel`` None).
    offsets : ndarray (N,), optional
        Formation offsets ``d_ref`` the protocols subtract from positions: a predicted absolute
        position ``x_hat_j`` is returned as ``x_hat_j - d_ref_j``.
    channel : Channel, optional
        The channel models (:mod:`platoon.comms.channel`); default ``Bernoulli(loss, seed)``.
    beacon_acceleration : {"controller", "measured"}
        Which of the packet's two accelerations a law reading ``"acceleration"`` gets
        (:mod:`platoon.beacons`); the prediction uses the measured one either way.
    """

    def __init__(
        self,
        n: int,
        step_s: float,
        delay_s: float = 0.0,
        beacon_interval_s: float | None = None,
        loss: float = 0.0,
        radar: bool = True,
        seed: int = 0,
        offsets: np.ndarray | None = None,
        channel: Channel | None = None,
        beacon_acceleration: str = "measured",
    ) -> None:
        from platoon.beacons import acceleration_signal

        #: the packet field laws read as the sender's acceleration (``comms.beacon_acceleration``)
        self.acceleration_signal = acceleration_signal(beacon_acceleration)
        self.n = int(n)
        self.step_s = float(step_s)
        self.delay_steps = int(round(delay_s / step_s))
        self.beacon_steps = max(1, int(round((beacon_interval_s or step_s) / step_s)))
        self.loss = float(loss)
        self.radar = radar
        self.channel = channel if channel is not None else \
            Channel([Bernoulli(loss, seed)], ("bernoulli",))
        self.offsets = np.zeros(n) if offsets is None else np.asarray(offsets, float)
        #: Cut-ins this link applies (set by the runner on a plant with strangers).
        self.cut_ins = None
        self._step = -1
        self._t = 0.0
        self._first = False
        self._in_flight: deque[Packet] = deque()
        self._current: Packet | None = None
        #: each vehicle's predecessor (radar) and platoon leader (-1: none); manoeuvres
        #: change them (:meth:`set_predecessors`)
        self.predecessor = np.arange(-1, self.n - 1)
        self.leader = np.r_[-1, np.zeros(self.n - 1, dtype=np.int64)]
        self._pairs: set[tuple[int, int]] = set()
        self._add_age_pairs()
        self.links: Links | None = None
        self._graph_links: dict[int, np.ndarray] = {}
        self._v2v_edges: dict[tuple[str, int], np.ndarray] = {}
        self._v2v_graph_edges: dict[int, np.ndarray] = {}
        self._plans: dict[tuple[str, int], tuple] = {}
        #: tracked links some law reads over V2V (any signal that is not radar's), and a
        #: counter of its changes and of the deliveries (for readers that cache)
        self.v2v_links: np.ndarray = np.zeros(0, dtype=bool)
        self.plan_version = 0
        self.deliveries = 0
        # per sender: packets due by now (sent at least delay_s ago), and of those delivered
        # (per-sender channels only; a per-link channel has no per-sender outcome)
        self.sent = np.zeros(n, dtype=np.int64)
        self.delivered = np.zeros(n, dtype=np.int64)

    # ---------------------------------------------------------------- links
    def listen(self, *graphs) -> None:
        """Track the edges of these graphs too.  Links added after the first
        :meth:`begin_step` (a membership change) start from the newest packet delivered
        to anyone, as if their receiver had kept it."""
        new: set[tuple[int, int]] = set()
        for g in graphs:
            new |= set(zip(g.rows.tolist(), g.cols.tolist(), strict=True))
        self._track(new)

    def set_predecessors(self, predecessor: np.ndarray) -> None:
        """A membership change: the radar measures each vehicle's new predecessor (-1:
        none) from now on, the ages of information follow the new predecessor and platoon
        leader, and the graphs the laws read are new ones."""
        pred = np.asarray(predecessor, dtype=np.int64).copy()
        self.predecessor = pred
        leader = np.full(self.n, -1, dtype=np.int64)
        for i in range(self.n):  # the root of each chain (pred < 0: a platoon's leader)
            j, seen = i, 0
            while pred[j] >= 0 and seen <= self.n:
                j, seen = int(pred[j]), seen + 1
            leader[i] = j if j != i else -1
        self.leader = leader
        self._plans.clear()
        self._add_age_pairs()
        self._track(set())
        if self.links is not None:
            self._age_index()

    def _add_age_pairs(self) -> None:
        for name in ("predecessor", "leader"):
            who = getattr(self, name)
            self._pairs |= {(int(i), int(j)) for i, j in enumerate(who) if j >= 0}

    def _track(self, new: set[tuple[int, int]]) -> None:
        new = new - self._pairs
        self._pairs |= new
        if self.links is not None and (new or self._pairs_changed()):
            self._grow()

    def _pairs_changed(self) -> bool:
        return len(self._pairs) != self.links.size

    def _bind(self, x, v, a, u, t) -> None:
        pairs = np.array(sorted(self._pairs), dtype=np.int64).reshape(-1, 2)
        self.links = Links(rx=pairs[:, 0].copy(), tx=pairs[:, 1].copy())
        self._keys = self.links.rx * self.n + self.links.tx
        self.channel.bind(self.links, self.n)
        e = self.links.size
        self.stats_ = LinkStats(e, float(t))
        self.v2v_links = np.zeros(e, dtype=bool)
        tx = self.links.tx
        self._newest = packet(-1, t, -1, x, v, a, u)  # the initial state everyone knows
        self._held = self._newest.state[:, tx].copy()
        self._held_t = np.full(e, float(t))
        self._held_extra: dict[str, np.ndarray] = {}
        self._ages = np.full((2, self.n), np.nan)
        self._age_sum = np.zeros(2 * self.n)
        self._age_count = np.zeros(2 * self.n, dtype=np.int64)
        self._age_max = np.full(2 * self.n, np.nan)
        self._age_index()

    def _age_index(self) -> None:
        """The tracked links of every vehicle's predecessor and leader (ages of
        information), and which vehicles have one."""
        who = np.r_[self.predecessor, self.leader]
        me = np.r_[np.arange(self.n), np.arange(self.n)]
        self._age_valid = who >= 0
        links = np.zeros(2 * self.n, dtype=np.int64)
        links[self._age_valid] = self._index(me[self._age_valid], who[self._age_valid])
        self._age_links = links
        self._all_valid = bool(self._age_valid[1:self.n].all()
                               and self._age_valid[self.n + 1:].all()
                               and not self._age_valid[0] and not self._age_valid[self.n])

    def _grow(self) -> None:
        """Track the new pairs: every per-link array grows, existing links keep their state,
        new ones start from the newest delivered packet (the channel's and the statistics'
        state too)."""
        old_keys = self._keys
        pairs = np.array(sorted(self._pairs), dtype=np.int64).reshape(-1, 2)
        self.links = Links(rx=pairs[:, 0].copy(), tx=pairs[:, 1].copy())
        self._keys = self.links.rx * self.n + self.links.tx
        e, tx = self.links.size, self.links.tx
        pos = np.searchsorted(self._keys, old_keys)  # where each old link went
        fresh = np.ones(e, dtype=bool)
        fresh[pos] = False
        base = self._newest

        def grown(old: np.ndarray, fill: np.ndarray) -> np.ndarray:
            out = np.empty(old.shape[:-1] + (e,), dtype=old.dtype)
            out[..., pos] = old
            out[..., fresh] = fill[..., fresh]
            return out

        self._held = grown(self._held, base.state[:, tx])
        self._held_t = grown(self._held_t, np.full(e, base.time_s))
        for name, held in self._held_extra.items():
            fill = base.extra[name][tx] if name in base.extra else np.zeros(e)
            self._held_extra[name] = grown(held, fill)
        self.v2v_links = grown(self.v2v_links, np.zeros(e, dtype=bool))
        self._v2v_edges = {k: pos[li] for k, li in self._v2v_edges.items()}
        self._graph_links.clear()
        self._plans.clear()
        for p in self._in_flight:  # packets on the air: new links receive them
            if p.ok is not None:
                p.ok = grown(p.ok, np.ones(e, dtype=bool))
        self.stats_.grow(pos, e, base.time_s)
        self.channel.rebind(self.links, self.n, pos)
        self.plan_version += 1
        self._age_index()

    def _index(self, rx: np.ndarray, tx: np.ndarray) -> np.ndarray:
        keys = np.asarray(rx, np.int64) * self.n + np.asarray(tx, np.int64)
        idx = np.searchsorted(self._keys, keys)
        bad = (idx >= self._keys.size) | (self._keys[np.minimum(idx, self._keys.size - 1)]
                                          != keys)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"V2VLink: link {int(rx[k])} <- {int(tx[k])} is not tracked; "
                             "listen() to its graph before the first begin_step()")
        return idx

    def _links_of(self, graph) -> np.ndarray:
        """The tracked link of each edge of ``graph``."""
        li = self._graph_links.get(id(graph))
        if li is None:
            li = self._graph_links[id(graph)] = self._index(graph.rows, graph.cols)
        return li

    def edge_links(self, graph) -> tuple[np.ndarray, np.ndarray]:
        """The tracked link of each edge of ``graph`` and whether a law has read any signal
        over V2V on that edge (not by radar)."""
        li = self._links_of(graph)
        return li, self._v2v_graph_edges.get(id(graph), np.zeros(li.size, dtype=bool))

    # ---------------------------------------------------------------- per step
    def begin_step(
        self,
        k: int,
        t: float,
        x: np.ndarray,
        v: np.ndarray,
        a: np.ndarray,
        u: np.ndarray | None = None,
    ) -> None:
        """Start step ``k`` at time ``t`` with every sender's measured state: broadcast (on
        beacon steps) and deliver the packets due by now.  The next policy evaluation is the
        step's first: the intermediate values it computes are what this step's packet
        carries (:meth:`end_evaluation` closes it)."""
        self._step, self._t, self._first = k, float(t), True
        u = np.zeros(self.n) if u is None else np.array(u, float)
        if self.links is None:  # before the first beacon every vehicle knows the initial state
            self._bind(x, v, a, u, t)
        self._current = None
        if k % self.beacon_steps == 0:
            p = packet(k, t, k + self.delay_steps, x, v, a, u)
            p.ok = self.channel.delivered(k // self.beacon_steps, p.time_s,
                                          p.time_s + self.delay_steps * self.step_s,
                                          p.state[0])
            p.sender_ok = self.channel.sender_ok
            self._current = p
            self._in_flight.append(p)
        while self._in_flight and self._in_flight[0].arrival <= k:
            self._deliver(self._in_flight.popleft())
        ages = self._t - self._held_t[self._age_links]
        if not self._all_valid:  # a vehicle without a predecessor or leader: NaN
            ages[~self._age_valid] = np.nan
        else:  # the platoon's leader alone has neither
            ages[0] = ages[self.n] = np.nan
        self._ages.reshape(-1)[:] = ages
        ages[~self._age_valid] = 0.0
        self._age_sum += ages
        self._age_count += self._age_valid
        np.fmax(self._age_max, self._ages.reshape(-1), out=self._age_max)

    def _deliver(self, p: Packet) -> None:
        tx, ok = self.links.tx, p.ok
        self.stats_.update(ok, p.time_s)
        if ok is None:
            self._held_t[:] = p.time_s
            np.take(p.state, tx, axis=1, out=self._held)
            for name, values in p.extra.items():
                np.take(values, tx, out=self._held_extra[name])
        else:
            np.copyto(self._held_t, p.time_s, where=ok)
            np.copyto(self._held, p.state[:, tx], where=ok)
            for name, values in p.extra.items():
                np.copyto(self._held_extra[name], values[tx], where=ok)
        p.delivered = True
        self._newest = p
        self.deliveries += 1
        self.sent += 1
        if p.sender_ok is None:
            self.delivered += 1
        else:
            self.delivered += p.sender_ok

    def end_evaluation(self) -> None:
        """Called after the first policy evaluation of a step (later stages only read)."""
        self._first = False

    def at(self, t: float) -> None:
        """Set the time of the next reads (Runge-Kutta stages read between steps)."""
        self._t = float(t)

    # ---------------------------------------------------------------- reads
    def neighbours(self, signal: str, values: np.ndarray, graph) -> np.ndarray:
        """What ``graph.rows[e]`` knows of ``graph.cols[e]``'s ``signal`` (edge-aligned).

        ``values`` are the senders' true current values (the trial state at Runge-Kutta
        stages); only radar edges and this step's own packet read them.
        """
        if signal == "acceleration":
            signal = self.acceleration_signal
        plan = self._plans.get((signal, id(graph)))
        if plan is None:
            if id(graph) not in self._graph_links:
                self.listen(graph)  # a graph a membership change made
            plan = self._plan(signal, graph)
        v2v, li, cols, radar, radar_cols = plan
        if signal not in STATE_SIGNALS:
            out = self._extra(signal, values)[li]
        elif radar is None:
            out = self._predicted(signal, li, cols)
        elif v2v is None:  # every edge is the radar's
            out = values[radar_cols]
        else:
            out = np.empty(graph.num_edges)
            out[radar] = values[radar_cols]
            out[v2v] = self._predicted(signal, li, cols)
        if self.cut_ins is not None and self.cut_ins.active:
            out = self.cut_ins.adjust(signal, values, graph, out)
        return out

    def received(self) -> dict[str, np.ndarray]:
        """The newest value held from each sender, per signal, before age compensation and
        radar (what the laws' reads start from; :mod:`platoon.datafault` searches it).

        A sender's entry is non-finite when any link holds a non-finite value of it (0
        elsewhere, and for a vehicle no one hears)."""
        if self.links is None:
            return {}
        tx = self.links.tx
        out = {}
        for name, held in (*zip(STATE_SIGNALS, self._held, strict=True), *self._held_extra.items()):
            per_sender = np.zeros(self.n)
            bad = ~np.isfinite(held)
            per_sender[tx[bad]] = held[bad]
            out[name] = per_sender
        return out

    def held(self, signal: str, graph, values: np.ndarray | None = None) -> np.ndarray:
        """What ``graph.rows[e]`` holds of ``graph.cols[e]``: the newest packet it received on
        that link, its ``signal`` (``"time"`` of sending, or a state signal) *as sent*, with
        no age compensation and no radar: what SUMO's CC model stores of a neighbour (its
        CACCs do their own prediction, if any).  Positions are returned as ``x_b - d_ref``.
        Edges a cut-in retargets or drops read as :meth:`neighbours` does (``values``: the
        senders' current values; for ``"time"`` they read the current time).  Every edge
        read so counts as read over V2V (statistics, ages, the fallback layer)."""
        key = ("held", signal, id(graph))
        li = self._plans.get(key)
        if li is None:
            if id(graph) not in self._graph_links:
                self.listen(graph)
            li = self._links_of(graph)
            mask = self._v2v_graph_edges.setdefault(id(graph), np.zeros(li.size, dtype=bool))
            mask[:] = True
            if signal != "time":
                self._v2v_edges[(signal, id(graph))] = li
            self.v2v_links[li] = True
            self.plan_version += 1
            self._plans[key] = li
        if signal == "time":
            out = self._held_t[li].copy()
        else:
            out = self._held[STATE_SIGNALS.index(signal), li].copy()
            if signal == "position":
                out -= self.offsets[graph.cols]
        if self.cut_ins is not None and self.cut_ins.active:
            if signal == "time":
                retarget, drop = self.cut_ins._masks(graph)
                out[retarget] = out[drop] = self._t
            else:
                out = self.cut_ins.adjust(signal, values, graph, out)
        return out

    def _plan(self, signal: str, graph) -> tuple:
        """How ``signal`` is read on ``graph``: its V2V edges (and their links and senders)
        and its radar edges (the predecessor's, for position and speed with radar on)."""
        cols = graph.cols
        li = self._links_of(graph)
        over_v2v = np.ones(li.size, dtype=bool)
        if self.radar and signal in RADAR_SIGNALS:
            over_v2v[cols == self.predecessor[graph.rows]] = False
        mask = self._v2v_graph_edges.setdefault(id(graph), np.zeros(li.size, dtype=bool))
        mask |= over_v2v
        self._v2v_edges[(signal, id(graph))] = li[over_v2v]
        self.v2v_links[li[over_v2v]] = True
        self.plan_version += 1
        v2v = np.flatnonzero(over_v2v)
        radar = np.flatnonzero(~over_v2v)
        if not radar.size:
            plan = (None, li, cols, None, None)
        elif not v2v.size:
            plan = (None, None, None, radar, cols[radar])
        else:
            plan = (v2v, li[v2v], cols[v2v], radar, cols[radar])
        self._plans[(signal, id(graph))] = plan
        return plan

    def _predicted(self, signal: str, li: np.ndarray, cols: np.ndarray) -> np.ndarray:
        h = self._held
        age = self._t - self._held_t[li]
        if signal == "position":
            x = h[0, li] + age * (h[1, li] + 0.5 * age * h[2, li])
            return x - self.offsets[cols]
        if signal == "speed":
            return h[1, li] + age * h[2, li]
        return h[STATE_SIGNALS.index(signal), li]

    def _extra(self, signal: str, values: np.ndarray) -> np.ndarray:
        """Held intermediate values per link; the step's first evaluation fills this step's
        packet."""
        held = self._held_extra.get(signal)
        if held is None:
            held = self._held_extra[signal] = np.array(values, float)[self.links.tx]
        p = self._current
        if self._first and p is not None and signal not in p.extra:
            p.extra[signal] = np.array(values, float)
            if p.delivered:  # no delay: this step's own packet is already the newest
                if p.ok is None:
                    np.take(p.extra[signal], self.links.tx, out=held)
                else:
                    np.copyto(held, p.extra[signal][self.links.tx], where=p.ok)
        return held

    # ---------------------------------------------------------------- age of information
    def link_ages(self) -> np.ndarray:
        """Age ``t - t_b`` of the newest packet held on every tracked link (E,)."""
        return self._t - self._held_t

    def link_ages_of(self, links: np.ndarray) -> np.ndarray:
        """Age of the newest packet held on these tracked links."""
        return self._t - self._held_t[links]

    def newest_times(self, links: np.ndarray) -> np.ndarray:
        """Send time ``t_b`` of the newest packet held on these tracked links."""
        return self._held_t[links]

    def age_columns(self) -> dict[str, np.ndarray]:
        """The step's :data:`AGE_COLUMNS` (age of each follower's newest packet from its
        predecessor and from the leader, at the step's start; NaN for the leader)."""
        return {AGE_COLUMNS[0]: self._ages[0], AGE_COLUMNS[1]: self._ages[1]}

    # ---------------------------------------------------------------- statistics
    def stats(self) -> dict:
        """Packets sent and delivered, overall and per signal read over V2V (``metrics.json``
        ``comms``): a packet of sender j counts once per edge that reads the signal from j;
        radar edges are not V2V.  Packets still in flight at the end are not counted.

        ``packets_delivered`` and ``loss_share`` are per packet (sender, beacon) where the
        channel decides per packet (bernoulli, outages of all); where it decides per
        receiver they are None and ``receptions`` and ``links`` say what arrived: per
        tracked link (receiver, sender) the delivered share, the mean and longest run of
        consecutive lost packets and the longest time between the send times of two
        packets received in a row (the run's last due beacon closes the last interval).
        ``age_of_information`` summarises the trajectories' :data:`AGE_COLUMNS` per
        vehicle (lists indexed by vehicle: mean and max over the steps it had a predecessor,
        or a leader, s; None where it never had one) and the worst vehicle's.
        """
        def share(sent: int, delivered: int) -> float | None:
            return None if sent == 0 else 1.0 - delivered / sent

        ls = self.stats_ if self.links is not None else None
        signals: dict[str, dict] = {}
        for (signal, _), li in self._v2v_edges.items():
            s = signals.setdefault(signal, {"sent": 0, "delivered": 0})
            s["sent"] += int(ls.sent[li].sum())
            s["delivered"] += int(ls.delivered[li].sum())
        for s in signals.values():
            s["loss_share"] = share(s["sent"], s["delivered"])
        sent = int(self.sent.sum())
        per_link = self.channel.per_link
        delivered = None if per_link else int(self.delivered.sum())
        out = {
            "delay_s": self.delay_steps * self.step_s,
            "beacon_interval_s": self.beacon_steps * self.step_s,
            "loss": self.loss,
            "radar": bool(self.radar),
            "channel": list(self.channel.names),
            "packets_sent": sent,
            "packets_delivered": delivered,
            "loss_share": None if per_link else share(sent, delivered),
            "signals": dict(sorted(signals.items())),
        }
        if ls is None:
            return out
        out["receptions"] = {"sent": int(ls.sent.sum()), "delivered": int(ls.delivered.sum()),
                             "loss_share": share(int(ls.sent.sum()),
                                                 int(ls.delivered.sum()))}
        out["links"] = ls.per_link(self.links, self.v2v_links)
        read = [r for r in out["links"] if r["read_over_v2v"]]
        shares = [r["delivered_share"] for r in read if r["delivered_share"] is not None]
        out["links_read_over_v2v"] = {
            "count": len(read),
            "min_delivered_share": min(shares) if shares else None,
            "max_burst": max((r["max_burst"] for r in read), default=None),
            "longest_gap_s": max((r["longest_gap_s"] for r in read), default=None),
        }
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(self._age_count > 0, self._age_sum / np.maximum(self._age_count, 1),
                            np.nan)

        def per_vehicle(values: np.ndarray) -> list:
            return [None if not np.isfinite(v) else float(v) for v in values]

        n = self.n
        out["age_of_information"] = {
            name: {"mean_s": per_vehicle(mean[sl]), "max_s": per_vehicle(self._age_max[sl]),
                   "worst_mean_s": _nanmax(mean[sl]),
                   "worst_max_s": _nanmax(self._age_max[sl])}
            for name, sl in (("predecessor", slice(0, n)), ("leader", slice(n, 2 * n)))
        }
        return out


def _nanmax(values: np.ndarray) -> float | None:
    """The largest finite value (None when there is none)."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None
