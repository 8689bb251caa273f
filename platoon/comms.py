"""Sensing and V2V communication: what each vehicle knows of the others.

A protocol from :mod:`controllers` asks its *link* for neighbour values edge by edge:
``link.neighbours(signal, values, graph)`` returns, for every edge ``rows[e] <- cols[e]`` of
``graph``, what receiver ``rows[e]`` knows of sender ``cols[e]``'s ``signal`` (``position``,
``speed`` or the intermediate ``L1x`` that the compositional and naive laws pass on).

:class:`V2VLink` models beacons: every ``beacon_interval_s`` each sender's current values are
sent on every edge; a packet is lost with probability ``loss`` (independently per edge) and
otherwise arrives ``delay_s`` later; receivers hold the newest packet received.  The relative
position and speed of the immediate predecessor are measured on board by radar (current and
exact, plus sensor noise) when ``radar`` is on.  All of this is explicit state updated once per
step (:meth:`V2VLink.begin_step`), so the protocols remain pure functions of what they receive.
"""

from __future__ import annotations

from collections import deque

import numpy as np

RADAR_SIGNALS = ("position", "speed")


class V2VLink:
    """Beacon-based V2V with delay, beacon interval and per-edge loss.

    Parameters
    ----------
    step_s : float
        Simulation step.
    delay_s, beacon_interval_s : float
        Multiples of ``step_s`` (validated by the experiment loader).
    loss : float
        Packet loss probability per edge and beacon, in [0, 1).
    radar : bool
        Predecessor relative position and speed measured on board instead of communicated.
    seed : int
        Seed of the loss process.
    """

    def __init__(
        self,
        step_s: float,
        delay_s: float = 0.0,
        beacon_interval_s: float | None = None,
        loss: float = 0.0,
        radar: bool = True,
        seed: int = 0,
    ) -> None:
        self.delay_steps = int(round(delay_s / step_s))
        self.beacon_steps = max(1, int(round((beacon_interval_s or step_s) / step_s)))
        self.loss = float(loss)
        self.radar = radar
        self.rng = np.random.default_rng(seed)
        self._step = -1
        self._sending = False
        self._held: dict[tuple[str, int], np.ndarray] = {}
        self._queue: dict[tuple[str, int], deque] = {}
        self._radar_edges: dict[int, np.ndarray] = {}
        self.sent = 0
        self.delivered = 0

    def begin_step(self, k: int) -> None:
        """Mark the start of step ``k``: the next evaluation broadcasts and delivers."""
        self._step = k
        self._sending = True

    def end_evaluation(self) -> None:
        """Called after the first policy evaluation of a step (later stages only read)."""
        self._sending = False

    def neighbours(self, signal: str, values: np.ndarray, graph) -> np.ndarray:
        key = (signal, id(graph))
        cols = graph.cols
        if key not in self._held:
            self._held[key] = values[cols].astype(float)
            self._queue[key] = deque()
        held = self._held[key]
        if self._sending:
            queue = self._queue[key]
            if self._step % self.beacon_steps == 0:
                packet = values[cols].astype(float)
                ok = self.rng.random(len(cols)) >= self.loss if self.loss > 0 else None
                queue.append((self._step + self.delay_steps, packet, ok))
                self.sent += len(cols)
            while queue and queue[0][0] <= self._step:
                _, packet, ok = queue.popleft()
                if ok is None:
                    held[:] = packet
                    self.delivered += len(cols)
                else:
                    held[ok] = packet[ok]
                    self.delivered += int(ok.sum())
        out = held.copy()
        if self.radar and signal in RADAR_SIGNALS:
            pred = self._radar_edges.get(id(graph))
            if pred is None:
                pred = np.flatnonzero(cols == graph.rows - 1)
                self._radar_edges[id(graph)] = pred
            out[pred] = values[cols[pred]]
        return out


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
