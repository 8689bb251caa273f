"""Sensing and V2V communication: what each vehicle knows of the others.

A protocol from :mod:`controllers` asks its *link* for neighbour values edge by edge:
``link.neighbours(signal, values, graph)`` returns, for every edge ``rows[e] <- cols[e]`` of
``graph``, what receiver ``rows[e]`` knows of sender ``cols[e]``'s ``signal`` (``position``,
``speed``, ``acceleration``, ``command``, or an intermediate value a law passes on, such as the
compositional ``L1x``).

Beacons (:class:`V2VLink`)
--------------------------
Every ``beacon_interval_s`` each vehicle broadcasts **one packet**: its send time ``t_b`` and
its own (measured) state, position ``x_b``, speed ``v_b``, acceleration ``a_b``, its last
command ``u_b``, and the intermediate values its law computed in that step.  The packet is lost
with probability ``loss`` by **one draw per packet** (sender, beacon time), shared by every
receiver and every signal that reads it, so all protocols are compared on the same channel;
otherwise it arrives ``delay_s`` later.  Receivers hold the newest packet received from each
sender and compensate its age ``tau = t - t_b`` by constant-acceleration prediction:

    x_hat = x_b + v_b tau + a_b tau^2 / 2,      v_hat = v_b + a_b tau,      a_hat = a_b,

so a platoon in steady motion reads its neighbours exactly, however old the last packet is.
Intermediate values (``L1x``, ``xi2^(0)``, ...) are relative quantities and are held as sent.

Radar
-----
With ``radar = true`` the vehicle directly ahead is measured on board, current and exact (plus
sensor noise): the gap and the relative speed, nothing else.  The predecessor's position and
speed the laws read on that edge are what those two numbers imply, ``x_i + gap_i +
length_{i-1}`` and ``v_i + dv_i``; its acceleration and intermediate values still come by V2V.

Cut-ins (:class:`CutIns`)
-------------------------
When a stranger (a vehicle not of the platoon) is directly ahead of member ``m`` (the SUMO
plant's ``cut_in`` flag), the graph the laws act on changes for as long as it stays there
(the paper's time-varying Laplacian):

* ``m``'s edge to ``m-1`` is retargeted to the stranger, which the radar measures: ``m``
  reads the position and speed implied by the radar gap and the stranger's speed, so it keeps
  the spacing policy's gap *behind the stranger*; a stranger sends no V2V, so the
  acceleration, command and intermediate values ``m`` reads on that edge are 0, as of a
  leader in steady motion (the stranger is a virtual leader of the members behind it);
* every other edge that crosses the stranger (a leader or look-ahead edge from behind it, a
  backward edge from ahead of it) drops out: the receiver reads its own value, so the edge
  contributes nothing.  Each member still reaches a root (the leader or the stranger), so
  every operator keeps a directed spanning tree;
* when the stranger leaves, the graph is restored.

All of this is explicit state updated once per step (:meth:`V2VLink.begin_step`), so the
protocols remain pure functions of what they receive.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

#: Signals the packet's state carries and the receiver predicts to the current time.
STATE_SIGNALS = ("position", "speed", "acceleration", "command")
#: Signals a radar measures (through gap and relative speed to the vehicle directly ahead).
RADAR_SIGNALS = ("position", "speed")


@dataclass
class _Packet:
    """One beacon of every sender: send step and time, state, and the per-sender loss draw."""

    step: int
    time_s: float
    arrival: int
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray
    ok: np.ndarray  # (N,) bool: delivered (one draw per sender and beacon)
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    delivered: bool = False


class V2VLink:
    """Beacon-based V2V with delay, beacon interval, one loss draw per packet and age
    compensation; radar for the vehicle directly ahead.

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
        Packet loss probability per packet (sender, beacon), in [0, 1).
    radar : bool
        Predecessor relative position and speed measured on board instead of communicated.
    seed : int
        Seed of the loss process.
    offsets : ndarray (N,), optional
        Formation offsets ``d_ref`` the protocols subtract from positions: a predicted absolute
        position ``x_hat_j`` is returned as ``x_hat_j - d_ref_j``.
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
    ) -> None:
        self.n = int(n)
        self.step_s = float(step_s)
        self.delay_steps = int(round(delay_s / step_s))
        self.beacon_steps = max(1, int(round((beacon_interval_s or step_s) / step_s)))
        self.loss = float(loss)
        self.radar = radar
        self.rng = np.random.default_rng(seed)
        self.offsets = np.zeros(n) if offsets is None else np.asarray(offsets, float)
        #: Cut-ins this link applies (set by the runner on a plant with strangers).
        self.cut_ins: CutIns | None = None
        #: each vehicle's predecessor, whose position and speed the radar measures (None:
        #: vehicle i - 1; manoeuvres set it, :meth:`set_predecessors`)
        self.predecessor: np.ndarray | None = None
        self._step = -1
        self._t = 0.0
        self._first = False
        self._in_flight: deque[_Packet] = deque()
        self._current: _Packet | None = None
        # newest packet received from each sender (held state, per sender)
        self._held_t = np.zeros(n)
        self._held: dict[str, np.ndarray] = {}
        self._held_extra: dict[str, np.ndarray] = {}
        self._radar_edges: dict[int, np.ndarray] = {}
        self._v2v_edges: dict[tuple[str, int], np.ndarray] = {}
        # per sender: packets due by now (sent at least delay_s ago), and of those delivered
        self.sent = np.zeros(n, dtype=np.int64)
        self.delivered = np.zeros(n, dtype=np.int64)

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
        if not self._held:  # before the first beacon every vehicle knows the initial state
            self._held = {"position": np.array(x, float), "speed": np.array(v, float),
                          "acceleration": np.array(a, float), "command": u.copy()}
            self._held_t[:] = t
        self._current = None
        if k % self.beacon_steps == 0:
            ok = (self.rng.random(self.n) >= self.loss) if self.loss > 0 else \
                np.ones(self.n, dtype=bool)
            packet = _Packet(k, float(t), k + self.delay_steps, np.array(x, float),
                             np.array(v, float), np.array(a, float), u, ok)
            self._current = packet
            self._in_flight.append(packet)
        while self._in_flight and self._in_flight[0].arrival <= k:
            self._deliver(self._in_flight.popleft())

    def _deliver(self, p: _Packet) -> None:
        ok = p.ok
        self._held_t[ok] = p.time_s
        for name, values in (("position", p.x), ("speed", p.v), ("acceleration", p.a),
                             ("command", p.u)):
            self._held[name][ok] = values[ok]
        for name, values in p.extra.items():
            self._held_extra[name][ok] = values[ok]
        p.delivered = True
        self.sent += 1
        self.delivered += ok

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
        cols = graph.cols
        if signal in STATE_SIGNALS:
            out = self._predicted(signal, cols)
        else:
            out = self._extra(signal, values)[cols]
        radar = self.radar and signal in RADAR_SIGNALS
        pred = self._radar_edges.get(id(graph)) if radar else None
        if radar and pred is None:
            ahead = graph.rows - 1 if self.predecessor is None else self.predecessor[graph.rows]
            pred = self._radar_edges[id(graph)] = np.flatnonzero(cols == ahead)
        key = (signal, id(graph))
        if key not in self._v2v_edges:
            self._v2v_edges[key] = np.delete(cols, pred) if radar else cols
        if radar:
            out[pred] = values[cols[pred]]
        if self.cut_ins is not None and self.cut_ins.active:
            out = self.cut_ins.adjust(signal, values, graph, out)
        return out

    def set_predecessors(self, predecessor: np.ndarray) -> None:
        """A membership change: the radar measures each vehicle's new predecessor (-1:
        none) from now on; the graphs the laws read are new ones."""
        self.predecessor = np.asarray(predecessor, dtype=np.int64).copy()
        self._radar_edges.clear()

    def _predicted(self, signal: str, cols: np.ndarray) -> np.ndarray:
        h = self._held
        age = self._t - self._held_t[cols]
        if signal == "position":
            x = h["position"][cols] + age * (h["speed"][cols] + 0.5 * age * h["acceleration"][cols])
            return x - self.offsets[cols]
        if signal == "speed":
            return h["speed"][cols] + age * h["acceleration"][cols]
        return h[signal][cols].copy()

    def _extra(self, signal: str, values: np.ndarray) -> np.ndarray:
        """Held intermediate values; the step's first evaluation fills this step's packet."""
        held = self._held_extra.get(signal)
        if held is None:
            held = self._held_extra[signal] = np.array(values, float)
        p = self._current
        if self._first and p is not None and signal not in p.extra:
            p.extra[signal] = np.array(values, float)
            if p.delivered:  # no delay: this step's own packet is already the newest
                held[p.ok] = p.extra[signal][p.ok]
        return held

    # ---------------------------------------------------------------- statistics
    def stats(self) -> dict:
        """Packets sent and delivered, overall and per signal read over V2V (``metrics.json``
        ``comms``): a packet of sender j counts once per edge that reads the signal from j;
        radar edges are not V2V.  Packets still in flight at the end are not counted."""
        def share(sent: int, delivered: int) -> float | None:
            return None if sent == 0 else 1.0 - delivered / sent

        signals: dict[str, dict] = {}
        for (signal, _), cols in self._v2v_edges.items():
            s = signals.setdefault(signal, {"sent": 0, "delivered": 0})
            s["sent"] += int(self.sent[cols].sum())
            s["delivered"] += int(self.delivered[cols].sum())
        for s in signals.values():
            s["loss_share"] = share(s["sent"], s["delivered"])
        sent, delivered = int(self.sent.sum()), int(self.delivered.sum())
        return {
            "delay_s": self.delay_steps * self.step_s,
            "beacon_interval_s": self.beacon_steps * self.step_s,
            "loss": self.loss,
            "radar": bool(self.radar),
            "packets_sent": sent,
            "packets_delivered": delivered,
            "loss_share": share(sent, delivered),
            "signals": dict(sorted(signals.items())),
        }


class CutIns:
    """Strangers directly ahead of members: the graph change they cause (module docstring).

    Parameters
    ----------
    spacing_m : ndarray (N,)
        Desired gaps, so that a retargeted edge reads ``x_m + gap_radar - spacing_m`` (in the
        laws' coordinates ``x - d_ref``), the predecessor position that gap implies.
    """

    def __init__(self, spacing_m: np.ndarray) -> None:
        self.spacing = np.asarray(spacing_m, float)
        n = self.spacing.size
        self.active = False
        self.cut = np.zeros(n, dtype=bool)
        self.gap = np.full(n, np.nan)
        self.speed = np.full(n, np.nan)
        self._edges: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        #: manoeuvres (:meth:`set_membership`): each vehicle's predecessor and a total order
        #: along the platoons (None: vehicle i - 1, and the index)
        self.predecessor: np.ndarray | None = None
        self.order: np.ndarray | None = None

    def set_membership(self, predecessor: np.ndarray, order: np.ndarray,
                       spacing_m: np.ndarray) -> None:
        """A membership change: whom each member follows, the order 'ahead of' follows, and
        the desired gaps (a retargeted edge keeps ``spacing_m`` behind the stranger)."""
        self.predecessor = np.asarray(predecessor, dtype=np.int64).copy()
        self.order = np.asarray(order, dtype=np.int64).copy()
        self.spacing = np.asarray(spacing_m, float).copy()
        self._edges.clear()

    def update(self, extra: dict[str, np.ndarray]) -> None:
        """Read the plant's radar (``cut_in``, ``radar_gap_m``, ``radar_speed_mps``)."""
        cut = extra.get("cut_in")
        # every step: np.count_nonzero costs 0.2 us on a small flag array, ndarray.any 0.7-0.9
        if cut is None or not np.count_nonzero(cut):
            if self.active:
                self.active, self.cut = False, np.zeros_like(self.cut)
                self._edges.clear()
            return
        if self.active is False or not np.array_equal(cut, self.cut):
            self._edges.clear()
        self.active, self.cut = True, np.array(cut, dtype=bool)
        self.gap, self.speed = extra["radar_gap_m"], extra["radar_speed_mps"]

    def _masks(self, graph) -> tuple[np.ndarray, np.ndarray]:
        found = self._edges.get(id(graph))
        if found is None:
            rows, cols = graph.rows, graph.cols
            where = np.flatnonzero(self.cut)
            rank_r, rank_c = rows, cols
            ahead = rows - 1
            if self.order is not None:  # manoeuvres: ranks along the platoons
                rank_r, rank_c = self.order[rows], self.order[cols]
                where = np.sort(self.order[where])
                ahead = self.predecessor[rows]
            lo, hi = np.minimum(rank_r, rank_c), np.maximum(rank_r, rank_c)
            crosses = np.searchsorted(where, hi, "right") > np.searchsorted(where, lo, "right")
            retarget = (cols == ahead) & self.cut[rows]
            found = self._edges[id(graph)] = (np.flatnonzero(retarget),
                                              np.flatnonzero(crosses & ~retarget))
        return found

    def adjust(self, signal: str, values: np.ndarray, graph, out: np.ndarray) -> np.ndarray:
        """``out`` (edge-aligned neighbour values) with the cut-in edges retargeted or
        dropped."""
        retarget, drop = self._masks(graph)
        rows = graph.rows
        out[drop] = values[rows[drop]]
        r = rows[retarget]
        if signal == "position":
            out[retarget] = values[r] + self.gap[r] - self.spacing[r]
        elif signal == "speed":
            out[retarget] = self.speed[r]
        else:
            out[retarget] = 0.0
        return out


class CutInLink:
    """Ideal sensing (no V2V model) with the graph change of cut-ins."""

    def __init__(self, cut_ins: CutIns) -> None:
        self.cut_ins = cut_ins

    def neighbours(self, signal: str, values: np.ndarray, graph) -> np.ndarray:
        """The senders' current values, edge-aligned, adjusted for cut-ins."""
        out = np.asarray(values, float)[graph.cols]
        return self.cut_ins.adjust(signal, values, graph, out)


class Sensing:
    """Gaussian sensor noise on measured positions and speeds, drawn once per step."""

    def __init__(self, n: int, position_noise_m: float, speed_noise_mps: float, seed: int):
        self.n = n
        self.sx = position_noise_m
        self.sv = speed_noise_mps
        self.rng = np.random.default_rng(seed)
        self.dx = np.zeros(n)
        self.dv = np.zeros(n)

    @property
    def active(self) -> bool:
        return self.sx > 0 or self.sv > 0

    def begin_step(self) -> None:
        if self.sx > 0:
            self.dx = self.rng.normal(0.0, self.sx, self.n)
        if self.sv > 0:
            self.dv = self.rng.normal(0.0, self.sv, self.n)
