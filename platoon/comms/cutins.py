"""Strangers that cut into the platoon: the graph change they cause (see :mod:`platoon.comms`)."""

from __future__ import annotations

import numpy as np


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
