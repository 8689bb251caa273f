"""Realised per-link channel figures: deliveries, runs of lost packets, gaps."""

from __future__ import annotations

import numpy as np


class LinkStats:
    """Counters per tracked link, over every packet due (vectorised over links).

    Per link: packets due and delivered; the number of runs of consecutive lost packets
    (bursts) and the longest; the send time of the newest packet received and the longest
    interval between the send times of two packets received in a row.  The initial state
    every vehicle knows at the start counts as a packet sent then.

    The outcomes are buffered and reduced :attr:`CHUNK` packets at a time (one copy per
    packet, the run-length arithmetic on a ``(CHUNK, E)`` block), so the per-step cost is a
    row copy, not a dozen operations.

    Parameters
    ----------
    links : int
        Number of tracked links ``E``.
    t0 : float
        Start time (the initial state's "send time").
    """

    CHUNK = 64

    def __init__(self, links: int, t0: float) -> None:
        self._sent = 0
        self._offset = np.zeros(links, dtype=np.int64)  # packets due before a link existed
        self._delivered = np.zeros(links, dtype=np.int64)
        self.run = np.zeros(links, dtype=np.int64)  # current run of losses (carried)
        self._max_run = np.zeros(links, dtype=np.int64)
        self._bursts = np.zeros(links, dtype=np.int64)
        self.last_rx = np.full(links, float(t0))
        self._max_gap = np.zeros(links)
        #: send time of the newest packet due
        self.last_due = float(t0)
        self._ok = np.empty((self.CHUNK, links), dtype=bool)
        self._times = np.empty(self.CHUNK)
        self._k = 0
        self._rows = np.arange(self.CHUNK)[:, None]

    def update(self, ok: np.ndarray | None, t_send: float) -> None:
        """Account for one packet due on every link: ``ok`` (E,) delivered (None: all)."""
        k = self._k
        if ok is None:
            self._ok[k] = True
        else:
            self._ok[k] = ok
        self._times[k] = t_send
        self.last_due = t_send
        self._k = k + 1
        if self._k == self.CHUNK:
            self.flush()

    def flush(self) -> None:
        """Reduce the buffered packets into the counters."""
        k = self._k
        if k == 0:
            return
        self._k = 0
        ok, t = self._ok[:k], self._times[:k]
        self._sent += k
        self._delivered += ok.sum(axis=0)
        rows = self._rows[:k]
        # index of the last delivered packet at or before each row; before the block, the
        # carried run of losses puts it at -1 - run
        last_ok = np.where(ok, rows, -1 - self.run)
        np.maximum.accumulate(last_ok, axis=0, out=last_ok)
        run = rows - last_ok  # 0 where delivered, else the length of the run so far
        np.maximum(self._max_run, run.max(axis=0), out=self._max_run)
        self._bursts += (run == 1).sum(axis=0)
        self.run = run[-1].copy()
        # send time of the newest packet received before each row (the carried one first)
        newest = np.where(ok, t[:, None], -np.inf)
        np.maximum.accumulate(newest, axis=0, out=newest)
        before = np.vstack([self.last_rx[None, :], newest[:-1]])
        np.maximum(before, self.last_rx, out=before)
        gap = np.where(ok, t[:, None] - before, 0.0)
        np.maximum(self._max_gap, gap.max(axis=0), out=self._max_gap)
        np.maximum(self.last_rx, newest[-1], out=self.last_rx)

    @property
    def sent(self) -> np.ndarray:
        """Packets due per link (every packet since the link was tracked)."""
        self.flush()
        return self._sent - self._offset

    def grow(self, pos: np.ndarray, links: int, t: float) -> None:
        """More links: the old ones move to ``pos``, the new ones start now (their newest
        packet received is the one sent at ``t``)."""
        self.flush()
        fresh = np.ones(links, dtype=bool)
        fresh[pos] = False
        for name, fill in (("_offset", self._sent), ("_delivered", 0), ("run", 0),
                           ("_max_run", 0), ("_bursts", 0), ("last_rx", t), ("_max_gap", 0.0)):
            old = getattr(self, name)
            new = np.full(links, fill, dtype=old.dtype)
            new[pos] = old
            setattr(self, name, new)
        self._ok = np.empty((self.CHUNK, links), dtype=bool)

    @property
    def delivered(self) -> np.ndarray:
        """Packets delivered per link."""
        self.flush()
        return self._delivered

    @property
    def bursts(self) -> np.ndarray:
        """Runs of consecutive lost packets per link."""
        self.flush()
        return self._bursts

    @property
    def max_run(self) -> np.ndarray:
        """The longest run of consecutive lost packets per link."""
        self.flush()
        return self._max_run

    @property
    def max_gap(self) -> np.ndarray:
        """The longest interval between the send times of two packets received in a row."""
        self.flush()
        return self._max_gap

    def per_link(self, links, v2v: np.ndarray) -> list[dict]:
        """One record per link for ``metrics.json`` (``v2v``: links a law reads over V2V)."""
        sent, delivered = self.sent, self.delivered
        lost = sent - delivered
        open_gap = np.maximum(self.max_gap, self.last_due - self.last_rx)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(sent > 0, delivered / np.maximum(sent, 1), np.nan)
            mean = np.where(self._bursts > 0, lost / np.maximum(self._bursts, 1), 0.0)
        return [
            {"receiver": int(r), "sender": int(s), "read_over_v2v": bool(w),
             "sent": int(n), "delivered": int(d),
             "delivered_share": None if not np.isfinite(f) else float(f),
             "mean_burst": float(m), "max_burst": int(mx), "longest_gap_s": float(g)}
            for r, s, w, n, d, f, m, mx, g in zip(
                links.rx, links.tx, v2v, sent, delivered, share, mean,
                self._max_run, open_gap, strict=True)
        ]
