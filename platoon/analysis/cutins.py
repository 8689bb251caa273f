r"""Cut-ins measured as what they are (issue 21).

A stranger cutting in is a disturbance injected in the middle of the string, not a leader's
motion travelling down it: judged with the string-stability verdicts, it makes the
head-to-tail ratio measure where the cut-in landed (55 against 0.023 on
``merge-traffic.toml``) rather than the law.  So:

* during a cut-in the member's spacing error is against the vehicle it actually follows, the
  stranger (``spacing_error_m`` uses the radar gap there; ``gap_m`` stays the gap to the
  platoon predecessor);
* each cut-in's **window** — from its arrival to the moment every member from the cut one
  back is within its recovery band again (:func:`cut_in_figures`) — is left out of the
  string-stability verdicts, norms and amplification figures of the leader's disturbance;
* and it gets its own figures, per cut-in:

  - ``min_gap_m``: the least radar gap from the member to the stranger while it was ahead;
  - ``decel_mps2``: the deceleration forced on the member and on each member behind it
    (:math:`\max(0, -\min_t a_i)` over the window), and ``peak_error_m`` likewise;
  - ``recovery_s``: from the stranger's departure (cut-out) until the member's error is
    back within its band for good (within :data:`SETTLE_MAX_S`; None: not within it);
    the band is :math:`\max(` :data:`RECOVERY_BAND_M` :math:`, \max|e_i|` over the
    :data:`BASELINE_S` before the cut-in :math:`)`, the level the traffic kept it at anyway;
  - ``reach``: how far the disturbance travels down the string: the members behind the cut
    one whose peak error in the window left their band, and ``attenuation``, the last
    member's peak error over the cut member's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

#: Least half-width of the band a member's spacing error must return to [m].
RECOVERY_BAND_M = 0.5
#: The error level before a cut-in is measured over this long [s].
BASELINE_S = 10.0
#: Longest a cut-in's window lasts after the stranger's departure [s] (then it is closed
#: with ``recovery_s`` None: not recovered within it).
SETTLE_MAX_S = 60.0

#: ``read(t0, t1, columns) -> (time_s (T,), {column: (T, N) array})`` of whole steps.
Reader = Callable[[float, float, tuple[str, ...]], tuple[np.ndarray, dict[str, np.ndarray]]]


def parquet_reader(path: str | Path, n: int) -> Reader:
    """A :data:`Reader` of a runner-written ``trajectories.parquet`` (row groups filtered by
    their time statistics: only the windows are read)."""
    import pyarrow.parquet as pq

    def read(t0: float, t1: float, columns: tuple[str, ...]):
        tab = pq.read_table(path, columns=["time_s", "vehicle", *columns],
                            filters=[("time_s", ">=", t0), ("time_s", "<=", t1)])
        return _wide(tab.to_pandas(), n, columns)

    return read


def frame_reader(trajectories: pd.DataFrame, n: int) -> Reader:
    """A :data:`Reader` of trajectories held in memory (any row order)."""
    def read(t0: float, t1: float, columns: tuple[str, ...]):
        t = trajectories["time_s"]
        return _wide(trajectories[(t >= t0) & (t <= t1)], n, columns)

    return read


def _wide(df: pd.DataFrame, n: int, columns: tuple[str, ...]):
    df = df.sort_values(["time_s", "vehicle"], kind="stable")
    times = np.unique(df["time_s"].to_numpy(float))
    veh = df["vehicle"].to_numpy()
    if len(df) == times.size * n and np.array_equal(veh, np.tile(np.arange(n), times.size)):
        # whole steps of every vehicle (the runner's layout): a reshape, not a pivot
        return times, {c: (df[c].to_numpy(float).reshape(-1, n) if c in df.columns
                           else np.full((times.size, n), np.nan)) for c in columns}
    out = {}
    for c in columns:
        if c not in df.columns:
            out[c] = np.full((times.size, n), np.nan)
            continue
        table = df.pivot_table(index="time_s", columns="vehicle", values=c, dropna=False,
                               aggfunc="last").reindex(index=times, columns=range(n))
        out[c] = table.to_numpy(dtype=float)
    return times.astype(float), out


def _recovered_at(t: np.ndarray, e: np.ndarray, band: float, after: float) -> float | None:
    """The first instant from ``after`` on from which ``|e| <= band`` holds to the end of
    ``t`` (None: it never holds at the end)."""
    mask = t >= after - 1e-9
    tt, ee = t[mask], np.abs(e[mask])
    if not tt.size or not np.isfinite(ee[-1]) or ee[-1] > band:
        return None
    out = np.flatnonzero(~(ee <= band))
    return float(tt[0]) if not out.size else float(tt[min(out[-1] + 1, tt.size - 1)])


def cut_in_figures(windows: list[tuple[str, str, float, float]], ids: list[str],
                   read: Reader, end_s: float) -> list[dict[str, Any]]:
    """The figures of each cut-in (module docstring) and its window.

    Parameters
    ----------
    windows : ``(member, stranger, start_s, end_s)`` from the events
        (:func:`platoon.disturbance.cut_in_windows`).
    ids : the members' ids, in platoon order.
    read : whole steps of the trajectories in a time span.
    end_s : the record's last instant.

    Returns
    -------
    list of dict
        Per cut-in: ``member``, ``stranger``, ``start_s``, ``end_s`` (departure),
        ``window_end_s`` (the excluded window ends here), ``arrival_gap_m``, ``min_gap_m``,
        ``decel_mps2`` and ``peak_error_m`` (members from the cut one back, in order),
        ``recovery_s`` (cut member), ``settled_s`` (slowest member), ``reach``,
        ``attenuation``.
    """
    out = []
    cols = ("spacing_error_m", "accel_mps2", "radar_gap_m")
    for member, stranger, start, stop in windows:
        if member not in ids:
            continue
        m = ids.index(member)
        t, w = read(start - BASELINE_S, min(stop + SETTLE_MAX_S, end_s), cols)
        if not t.size:
            continue
        e, a, radar = (w[c] for c in cols)
        before = t < start - 1e-9
        during = (t >= start - 1e-9) & (t < stop - 1e-9)
        behind = list(range(m, len(ids)))
        bands, rec, peaks, decel = [], [], [], []
        for i in behind:
            base = np.abs(e[before, i])
            base = base[np.isfinite(base)]
            band = max(RECOVERY_BAND_M, float(base.max()) if base.size else 0.0)
            bands.append(band)
            rec.append(_recovered_at(t, e[:, i], band, stop))
        settled = None if any(r is None for r in rec) else max(rec)
        window_end = settled if settled is not None else min(stop + SETTLE_MAX_S, end_s)
        inside = (t >= start - 1e-9) & (t <= window_end + 1e-9)
        for i in behind:
            ei, ai = np.abs(e[inside, i]), a[inside, i]
            peaks.append(float(np.nanmax(ei)) if np.isfinite(ei).any() else None)
            decel.append(float(max(0.0, -np.nanmin(ai))) if np.isfinite(ai).any() else None)
        gaps = radar[during, m]
        gaps = gaps[np.isfinite(gaps)]
        first = radar[t >= start - 1e-9, m]
        reach = sum(1 for p, b in zip(peaks[1:], bands[1:], strict=True)
                    if p is not None and p > b)
        att = (peaks[-1] / peaks[0] if len(peaks) > 1 and peaks[0] and peaks[-1] is not None
               else None)
        out.append({
            "member": member, "stranger": stranger, "start_s": float(start),
            "end_s": float(stop), "window_end_s": float(window_end),
            "arrival_gap_m": float(first[0]) if first.size and np.isfinite(first[0]) else None,
            "min_gap_m": float(gaps.min()) if gaps.size else None,
            "decel_mps2": decel, "peak_error_m": peaks, "bands_m": bands,
            "recovery_s": None if rec[0] is None else float(max(0.0, rec[0] - stop)),
            "settled_s": None if settled is None else float(max(0.0, settled - stop)),
            "reach": int(reach), "attenuation": None if att is None else float(att),
        })
    return out


def excluded(figures: list[dict[str, Any]]) -> list[tuple[float, float]]:
    """The cut-in windows ``[start_s, window_end_s]``, merged where they overlap."""
    spans = sorted((f["start_s"], f["window_end_s"]) for f in figures)
    merged: list[tuple[float, float]] = []
    for a, b in spans:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def in_windows(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    """Which instants of ``t`` lie in one of ``windows`` (closed intervals)."""
    mask = np.zeros(np.shape(t), dtype=bool)
    for a, b in windows:
        mask |= (t >= a - 1e-9) & (t <= b + 1e-9)
    return mask
