"""The parts of one run, batched: B platoons of N vehicles as one vectorised system.

Point ``b`` of a batch owns vehicles ``b N .. b N + N - 1`` of every flat array (its leader
first).  Each part implements the interface its single-run counterpart has, so the batch
loop (:mod:`platoon.batch.engine`) reads like :func:`platoon.runner.simulate`:

* :func:`block_graph` — the points' graphs on the diagonal (``scipy.sparse.block_diag``);
  every block's vehicle 0 is a root, so the paper's spanning-tree check is the single
  runs' check, block by block, and a sparse product of the block-diagonal Laplacian sums
  each row's entries in the single run's order;
* :func:`batched_protocol` — one law over all ``B N`` vehicles, every parameter (gains,
  saturation limits, headways, offsets, peers' gains) one value per vehicle, each
  point's own;
* :class:`BatchedIdealPlant` — :class:`platoon.ideal.IdealPlant` with the gaps, overlap
  events and leader resets of each platoon;
* :class:`BatchedV2VLink` — :class:`platoon.comms.V2VLink` with each point's delay, beacon
  interval and loss, and one loss draw per packet from each point's own seeded stream;
* :class:`BatchedSensing` — each point's sensor noise from its own seeded stream;
* :class:`LeaderCommands` — each point's leader command, computed once per distinct
  leader profile.

Random draws: a point's generator is seeded as its own run's is and drawn in blocks; numpy's
``Generator.random((K, N))`` and ``standard_normal((K, M))`` yield the same numbers as ``K``
successive calls of ``N`` (resp. ``M``), so every point sees the packets lost and the noise
its own ``platoon run`` sees.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

import controllers as ctl
from controllers import peers
from controllers.graphs import Graph
from platoon.comms import Packet, V2VLink
from platoon.comms.channel import Channel, Links
from platoon.comms.stats import LinkStats
from platoon.config import PEER_PROTOCOLS, Experiment, desired_offsets, spacing_policy
from platoon.control import build_graph
from platoon.ideal import IdealPlant
from platoon.leader import LeaderProfile
from platoon.plant import Event, Snapshot

#: Rows of random draws a point's generator makes at a time.
DRAW_BLOCK = 256


def block_graph(graphs: Sequence[Graph]) -> Graph:
    """The points' graphs (each of the same size) on the diagonal of one graph, in order;
    its roots are the points' leaders (:attr:`controllers.Graph.roots`), so the paper's
    spanning-tree check is each point's, and a sparse product sums each row's entries in
    the single run's order."""
    size = graphs[0].n
    adjacency = scipy.sparse.block_diag([g.adjacency for g in graphs], format="csr")
    return Graph(adjacency, name=f"{len(graphs)} x {graphs[0].name}",
                 roots=tuple(range(0, size * len(graphs), size)))


def _per_vehicle(values: Sequence, size: int) -> float | np.ndarray:
    """One value per point as one per vehicle (a single number when every point agrees)."""
    first = values[0]
    if all(v == first for v in values):
        return first
    return np.repeat(np.asarray(values, dtype=float), size)


def _concat(arrays: Sequence[np.ndarray]) -> np.ndarray:
    return np.concatenate([np.asarray(a, dtype=float) for a in arrays])


def batched_protocol(exps: Sequence[Experiment]):
    """The law of every point as one protocol over ``B N`` vehicles.

    The paper's laws get :class:`BlockGraph` operators with per-vehicle gains and limits;
    the peers (:mod:`controllers.peers`) ``platoons = B`` with per-vehicle parameters.  The
    points must share the protocol and its operator kinds (:func:`platoon.batch.plan.
    batch_key`); each point's own protocol has been built (and its assumptions checked)
    before.
    """
    e0 = exps[0]
    c = e0.controller
    n, size = e0.n * len(exps), e0.n
    offsets = _concat([desired_offsets(e) for e in exps])
    if c.protocol in PEER_PROTOCOLS:
        headway = _concat([spacing_policy(e)[1] for e in exps])
        limits = (-_concat([e.platoon.decel_max_mps2 for e in exps]),
                  _concat([e.platoon.accel_max_mps2 for e in exps]))
        table = c.protocol.replace("-", "_")
        specs = [getattr(e.controller, table) for e in exps]
        params = type(specs[0])(**{f.name: _per_vehicle([getattr(s, f.name) for s in specs],
                                                        size)
                                   for f in dataclasses.fields(specs[0])})
        kw = {"platoons": len(exps)}
        if c.protocol == "acc":
            return peers.ACC(n, offsets, headway, params, limits, e0.step_s, **kw)
        if c.protocol == "path-cacc":
            return peers.PathCACC(n, offsets, params, limits, e0.step_s, **kw)
        if c.protocol == "consensus":
            return peers.ConsensusCACC(n, offsets, headway, e0.step_s, params, limits, **kw)
        return peers.PloegCACC(n, offsets, headway, e0.step_s, params, limits, **kw)
    graph = block_graph([build_graph(e) for e in exps])
    ops = []
    for label in c.operator_labels:
        specs = [getattr(e.controller, label) for e in exps]
        gain = _per_vehicle([s.gain for s in specs], size)
        op = ctl.Linear(graph, gain)
        if specs[0].kind == "saturated":
            op = ctl.Saturated(op, _per_vehicle([s.limit for s in specs], size))
        ops.append(op)
    if c.order == 3:
        lag = _concat([e.actuation.lag_s for e in exps])
        return ctl.LagCompensated(*ops, lag_s=lag, offsets=offsets)
    return ctl.PROTOCOLS[c.protocol](*ops, offsets=offsets)


class BatchedIdealPlant(IdealPlant):
    """:class:`platoon.ideal.IdealPlant` over ``B`` platoons of ``size`` vehicles.

    The integration is the single plant's (elementwise, so each vehicle's numbers are its
    own run's); the leaders have no gap, an overlap is an event of its own point
    (``point_events``), and ``leader_state`` resets the leaders ``leader_index``.
    """

    def __init__(self, position_m: np.ndarray, speed_mps: np.ndarray, lengths_m: np.ndarray,
                 step_s: float, *, size: int, ids: Sequence[Sequence[str]],
                 integrator: str = "rk4", lag_s: np.ndarray | float = 0.0,
                 leader_state: Callable | None = None,
                 leader_index: np.ndarray | None = None, lag_model: str = "exact",
                 accel_limits: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        super().__init__(position_m, speed_mps, lengths_m, step_s, integrator=integrator,
                         lag_s=lag_s, leader_state=leader_state, lag_model=lag_model,
                         accel_limits=accel_limits,
                         ids=tuple(f"{b}:{i}" for b, p in enumerate(ids) for i in p))
        self.size = int(size)
        self.heads = np.arange(0, self.n, self.size)
        if leader_index is not None:
            self._leader_index = leader_index
        self.point_ids = [tuple(p) for p in ids]
        self.point_events: list[list[Event]] = [[] for _ in self.point_ids]
        self.ended = np.zeros(len(self.point_ids), dtype=bool)

    def _snapshot(self, accel: np.ndarray) -> Snapshot:
        gap = np.empty(self.n)
        gap[0] = np.nan
        gap[1:] = self._x[:-1] - self._x[1:] - self._lengths[:-1]
        gap[self.heads] = np.nan
        self._gap = gap  # as the single plant keeps it (its power limit reads it)
        return Snapshot(time_s=self._k * self.step_s, position_m=self._x.copy(),
                        speed_mps=self._v.copy(), accel_mps2=accel, gap_m=gap)

    def _record_overlaps(self, snap: Snapshot) -> None:
        overlap = snap.gap_m <= 0  # NaN (a leader) is no overlap
        for i in np.flatnonzero(overlap & ~self._overlap):
            b, j = divmod(int(i), self.size)
            if self.ended[b]:
                continue
            ids = self.point_ids[b]
            self.point_events[b].append(Event(snap.time_s, "collision", ids[j], ids[j - 1],
                                              f"ideal plant: gap {snap.gap_m[i]:.3f} m "
                                              "(overlap)"))
        self._overlap = overlap

    def freeze(self, point: int) -> None:
        """Park a point that has ended (diverged): its state is reset to a finite one and
        it records no more events."""
        self.ended[point] = True
        rows = slice(point * self.size, (point + 1) * self.size)
        x0 = -np.arange(self.size) * 1e3
        self._x[rows], self._v[rows], self._a[rows] = x0, 0.0, 0.0
        self._lag.a[rows] = 0.0


class _Draws:
    """Blocks of draws from each point's own generator: ``next(points)`` is the next row
    of ``width`` numbers of every point named (``kind``: ``random`` or ``standard_normal``).
    """

    def __init__(self, seeds: Sequence[int], width: int, kind: str = "random") -> None:
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.width = int(width)
        self.kind = kind
        self.buf = np.empty((len(self.rngs), DRAW_BLOCK, self.width))
        self.row = np.full(len(self.rngs), DRAW_BLOCK)
        self._all = np.arange(len(self.rngs))

    def next(self, which: np.ndarray | None = None) -> np.ndarray:
        which = self._all if which is None else which
        for g in which[self.row[which] == DRAW_BLOCK]:
            self.buf[g] = getattr(self.rngs[g], self.kind)((DRAW_BLOCK, self.width))
            self.row[g] = 0
        out = self.buf[which, self.row[which]]
        self.row[which] += 1
        return out


@dataclass
class _Group:
    """The points of a batch's link that beacon and deliver together: one beacon interval and
    one delay.  ``links``: their tracked links (each point's, in order, contiguous within
    the point); ``stats``: those links' :class:`~platoon.comms.stats.LinkStats`."""

    points: np.ndarray
    beacon: int
    delay: int
    lossy: np.ndarray
    vehicles: np.ndarray
    links: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tx: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stats: LinkStats | None = None
    flight: deque = field(default_factory=deque)
    #: the group is the whole batch (its links are every tracked link, in order)
    every: bool = False


class _NoChannel(Channel):
    """The channel a batched link names: the ``bernoulli`` model, drawn by the link itself
    from each point's own generator (:class:`BatchedV2VLink`)."""

    def __init__(self) -> None:
        super().__init__((), ("bernoulli",))


class BatchedV2VLink(V2VLink):
    """:class:`platoon.comms.V2VLink` for ``B`` platoons, each with its own channel.

    The links are the single link's, point by point: every follower's predecessor and its
    own point's leader, and the edges of the (block-diagonal) graphs the law reads; point
    ``b``'s links are contiguous and in its own run's order.  Per point: delay, beacon
    interval and loss (its ``[comms]``) and the ``bernoulli`` draws of its own generator
    (``default_rng(comms.seed).random(N)`` per beacon, as its run's channel draws them).
    Points of one beacon interval and delay (a :class:`_Group`) send and deliver together,
    with their own :class:`~platoon.comms.stats.LinkStats`; reads (prediction of the held
    packets, radar edges, ``held`` as sent, the law's intermediate values) are the single
    link's.  :meth:`point_stats` is :meth:`~platoon.comms.V2VLink.stats` of one point.

    ``ideal``: the link the runner gives the peers when ``[comms]`` is off (a packet every
    step, no delay, no loss, radar on).  Only the ``bernoulli`` channel is batched
    (:func:`platoon.batch.plan.unsupported` sends any other to a run of its own).
    """

    def __init__(self, size: int, exps: Sequence[Experiment], offsets: np.ndarray, *,
                 ideal: bool = False) -> None:
        e0 = exps[0]
        h = e0.step_s
        com = [e.comms for e in exps]
        super().__init__(size * len(exps), h, offsets=offsets,
                         radar=True if ideal else e0.comms.radar, channel=_NoChannel(),
                         beacon_acceleration=e0.comms.beacon_acceleration)
        self.size = int(size)
        heads = np.arange(0, self.n, self.size)
        pred = np.arange(-1, self.n - 1)
        pred[heads] = -1
        leader = np.repeat(heads, self.size)
        leader[heads] = -1
        self.predecessor, self.leader = pred, leader
        self._pairs = set()
        self._add_age_pairs()
        if ideal:
            self.point_delay = np.zeros(len(exps), dtype=np.int64)
            self.point_beacon = np.ones(len(exps), dtype=np.int64)
            self.point_loss = np.zeros(len(exps))
        else:
            self.point_delay = np.array([int(round(c.delay_s / h)) for c in com])
            self.point_beacon = np.array([max(1, int(round((c.beacon_interval_s or h) / h)))
                                          for c in com])
            self.point_loss = np.array([float(c.loss) for c in com])
        lossy = np.flatnonzero(self.point_loss > 0)
        self._draw_of = np.full(len(exps), -1)
        self._draw_of[lossy] = np.arange(lossy.size)
        self._draws = _Draws([com[b].seed for b in lossy], self.size)
        self._groups: list[_Group] = []
        self._group_of = np.empty(len(exps), dtype=np.int64)
        for beacon, delay in sorted(set(zip(self.point_beacon.tolist(),
                                            self.point_delay.tolist(), strict=True))):
            pts = np.flatnonzero((self.point_beacon == beacon) & (self.point_delay == delay))
            self._group_of[pts] = len(self._groups)
            self._groups.append(_Group(pts, beacon, delay, pts[self.point_loss[pts] > 0],
                                       self._vehicles(pts)))
        self._now: list[tuple[_Group, Packet]] = []

    def _vehicles(self, points: np.ndarray) -> np.ndarray:
        return (points[:, None] * self.size + np.arange(self.size)).ravel()

    def _bind(self, x, v, a, u, t) -> None:
        super()._bind(x, v, a, u, t)
        #: the first tracked link of every point (and the end of the last)
        self.point_links = np.searchsorted(self.links.rx,
                                           np.arange(len(self._group_of) + 1) * self.size)
        self._offset_in_group = np.empty(len(self._group_of), dtype=np.int64)
        for g in self._groups:
            spans = [np.arange(self.point_links[b], self.point_links[b + 1]) for b in g.points]
            sizes = np.array([s.size for s in spans])
            self._offset_in_group[g.points] = np.cumsum(sizes) - sizes
            g.links = np.concatenate(spans)
            g.tx = self.links.tx[g.links]
            g.stats = LinkStats(g.links.size, float(t))
            g.every = g.links.size == self.links.size

    def _grow(self) -> None:
        raise RuntimeError("a batched link tracks every graph its law reads before the first "
                           "step (listen); it does not model membership changes")

    def begin_step(self, k: int, t: float, x: np.ndarray, v: np.ndarray, a: np.ndarray,
                   u: np.ndarray | None = None) -> None:
        """:meth:`platoon.comms.V2VLink.begin_step` with each point's beacons and delays."""
        self._step, self._t, self._first = k, float(t), True
        u = np.zeros(self.n) if u is None else np.array(u, float)
        if self.links is None:
            self._bind(x, v, a, u, t)
        self._current = None
        self._now = []
        state = extra = None
        for g in self._groups:
            if k % g.beacon:
                continue
            if state is None:  # one packet content for every group sending now
                state, extra = np.array((x, v, a, u), dtype=float), {}
            sender_ok = ok = None
            if g.lossy.size:
                draws = self._draws.next(self._draw_of[g.lossy])
                sender_ok = np.ones(self.n, dtype=bool)
                sender_ok[self._vehicles(g.lossy)] = \
                    (draws >= self.point_loss[g.lossy, None]).ravel()
                ok = sender_ok[g.tx]
            p = Packet(k, float(t), k + g.delay, state, ok, sender_ok, extra)
            self._now.append((g, p))
            g.flight.append(p)
        for g in self._groups:
            while g.flight and g.flight[0].arrival <= k:
                self._deliver_group(g, g.flight.popleft())
        ages = self._t - self._held_t[self._age_links]
        ages[~self._age_valid] = np.nan  # every point's leader has neither
        self._ages.reshape(-1)[:] = ages
        ages[~self._age_valid] = 0.0
        self._age_sum += ages
        self._age_count += self._age_valid
        np.fmax(self._age_max, self._ages.reshape(-1), out=self._age_max)

    def _deliver_group(self, g: _Group, p: Packet) -> None:
        """:meth:`platoon.comms.V2VLink._deliver` on the links of one group."""
        g.stats.update(p.ok, p.time_s)
        p.delivered = True
        self.deliveries += 1
        if g.every and p.ok is None:  # the whole batch, every packet: the single link's path
            self._held_t[:] = p.time_s
            np.take(p.state, self.links.tx, axis=1, out=self._held)
            for name, values in p.extra.items():
                np.take(values, self.links.tx, out=self._held_extra[name])
            self.sent += 1
            self.delivered += 1
            return
        li, tx = g.links, g.tx
        if p.ok is not None:
            li, tx = li[p.ok], tx[p.ok]
        self._held_t[li] = p.time_s
        self._held[:, li] = p.state[:, tx]
        for name, values in p.extra.items():
            self._held_extra[name][li] = values[tx]
        self.sent[g.vehicles] += 1
        self.delivered[g.vehicles] += 1 if p.sender_ok is None else p.sender_ok[g.vehicles]

    def _extra(self, signal: str, values: np.ndarray) -> np.ndarray:
        held = self._held_extra.get(signal)
        if held is None:
            held = self._held_extra[signal] = np.array(values, float)[self.links.tx]
        if self._first and self._now and signal not in self._now[0][1].extra:
            vals = np.array(values, float)
            self._now[0][1].extra[signal] = vals  # the dict every group's packet shares
            for g, p in self._now:
                if p.delivered:  # no delay: this step's own packet is the newest
                    li, tx = (g.links, g.tx) if p.ok is None else (g.links[p.ok], g.tx[p.ok])
                    held[li] = vals[tx]
        return held

    def point_stats(self, b: int) -> dict:
        """:meth:`platoon.comms.V2VLink.stats` of point ``b`` alone: the single link's method
        on a view of the point's links, senders, statistics and ages."""
        size, n = self.size, self.n
        lo, hi = int(self.point_links[b]), int(self.point_links[b + 1])
        g = self._groups[self._group_of[b]]
        off = int(self._offset_in_group[b])
        view = object.__new__(V2VLink)
        view.n, view.step_s, view.radar, view.channel = size, self.step_s, self.radar, \
            self.channel
        view.delay_steps, view.beacon_steps = g.delay, g.beacon
        view.loss = float(self.point_loss[b])
        view.links = Links(rx=self.links.rx[lo:hi] - b * size,
                           tx=self.links.tx[lo:hi] - b * size)
        view.stats_ = _stats_slice(g.stats, slice(off, off + hi - lo))
        view._v2v_edges = {key: li[(li >= lo) & (li < hi)] - lo
                           for key, li in self._v2v_edges.items()}
        view.v2v_links = self.v2v_links[lo:hi]
        rows = slice(b * size, (b + 1) * size)
        view.sent, view.delivered = self.sent[rows], self.delivered[rows]
        both = np.r_[np.arange(b * size, (b + 1) * size), n + np.arange(b * size,
                                                                         (b + 1) * size)]
        view._age_sum, view._age_count = self._age_sum[both], self._age_count[both]
        view._age_max = self._age_max[both]
        return V2VLink.stats(view)

    def stats(self) -> dict:  # pragma: no cover - a batch reports per point
        raise NotImplementedError("a batched link reports per point: point_stats(b)")


#: The per-link counters of :class:`~platoon.comms.stats.LinkStats` (one entry per link).
_LINK_COUNTERS = ("_offset", "_delivered", "run", "_max_run", "_bursts", "last_rx", "_max_gap")


def _stats_slice(stats: LinkStats, links: slice) -> LinkStats:
    """The statistics of some of the links (a copy): what a link tracking only them counts."""
    stats.flush()
    out = copy.copy(stats)
    for name in _LINK_COUNTERS:
        setattr(out, name, getattr(stats, name)[links].copy())
    return out


class BatchedSensing:
    """:class:`platoon.comms.Sensing` of every point: its noise from its own generator
    (seeded with its run's ``seed``), drawn every step as its run draws it."""

    def __init__(self, size: int, exps: Sequence[Experiment]) -> None:
        self.size = int(size)
        n = size * len(exps)
        self.dx = np.zeros(n)
        self.dv = np.zeros(n)
        sx = np.array([e.sensing.position_noise_m for e in exps], dtype=float)
        sv = np.array([e.sensing.speed_noise_mps for e in exps], dtype=float)
        self.active = bool((sx > 0).any() or (sv > 0).any())
        self._groups = []
        for wx, wv in ((True, True), (True, False), (False, True)):
            pts = np.flatnonzero(((sx > 0) == wx) & ((sv > 0) == wv))
            if pts.size:
                width = size * (int(wx) + int(wv))
                draws = _Draws([exps[b].seed for b in pts], width, "standard_normal")
                rows = (pts[:, None] * size + np.arange(size)).ravel()
                self._groups.append((wx, wv, draws, rows, sx[pts, None], sv[pts, None]))

    def begin_step(self) -> None:
        """Draw this step's noise (each point: position first, then speed)."""
        n = self.size
        for wx, wv, draws, rows, sx, sv in self._groups:
            z = draws.next()
            if wx:
                self.dx[rows] = (sx * z[:, :n]).ravel()
            if wv:
                self.dv[rows] = (sv * z[:, n:] if wx else sv * z[:, :n]).ravel()


class LeaderCommands:
    """Every point's leader command, one evaluation per distinct leader.

    ``command(t, v0)`` has one entry per point: its run's ``u_0 = drive(t, v_0)``
    (:func:`platoon.leader_drive.leader_drive`, or the profile's command
    ``platoon.runner._leader_command``), ``v0`` the points' leaders' speeds.  Points whose
    leader follows its profile with the same ``[leader]``, horizon and leader limits share
    one evaluation; a closed-loop drive (``fixed-acceleration``, ``cruise-control``) reads its
    own leader's speed, so each such point has its own.
    """

    def __init__(self, exps: Sequence[Experiment], profiles: Sequence[LeaderProfile],
                 step_start: list) -> None:
        from platoon.leader_drive import leader_drive
        from platoon.runner import _leader_command

        keys: dict = {}
        self.of_point = np.empty(len(exps), dtype=np.int64)
        self.commands: list[tuple[Callable, int | None]] = []
        self.profiles: list[LeaderProfile] = []
        for b, (e, prof) in enumerate(zip(exps, profiles, strict=True)):
            drive = leader_drive(e, prof)
            key = (prof.spec, prof.duration_s, prof.accel_max_mps2, prof.decel_max_mps2,
                   e.base_dir if prof.spec.profile == "csv" else None,
                   None if drive is None else b)
            if key not in keys:
                keys[key] = len(self.commands)
                if drive is None:
                    self.commands.append((_leader_command(e, prof, step_start), None))
                else:
                    self.commands.append((drive, b))
                self.profiles.append(prof)
            self.of_point[b] = keys[key]

    def command(self, t: float, v0: np.ndarray) -> np.ndarray:
        return np.array([c(t) if b is None else c(t, v0[b])
                         for c, b in self.commands])[self.of_point]

    def state(self, leader_x0: np.ndarray, points: np.ndarray):
        """``t -> (positions, speeds)`` of the prescribed leaders of ``points`` (the single
        plant's ``x0[0] + distance(t), speed(t)``)."""
        groups = self.of_point[points]
        x0 = leader_x0[points]
        profiles = self.profiles

        def at(t: float) -> tuple[np.ndarray, np.ndarray]:
            dist = np.array([p.distance(t) for p in profiles])
            speed = np.array([p.speed(t) for p in profiles])
            return x0 + dist[groups], speed[groups]

        return at
