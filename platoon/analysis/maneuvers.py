"""The ``maneuvers`` section of ``metrics.json``: for each manoeuvre its phases (start, end,
duration, outcome), success or abort reason, and what it did to the platoon while it ran.

Figures over the manoeuvre's window ``[start_s, end_s]`` (logged rows):

* ``min_gap_m``: the smallest gap of any follower to its predecessor, and of the vehicle
  that moves (joiner, leaver, new or rear leader) to whatever its radar sees ahead;
* ``members``: per vehicle that was a follower in the window, its peak ``|spacing_error_m|``
  (the gap less the reference the law regulated, ``desired_gap_m``) and its peak ``|jerk|``
  (the difference of the realised accelerations over one logged interval), both over the
  rows where it followed a member (a leaver's release to SUMO is not its law's jerk);
* ``head_to_tail_ratio``: the transient the manoeuvre's gap change sends down the string.
  The *string* is the opener (the member whose reference gap moves: the one behind a
  joiner, a leaver's follower, a split-off or merging leader) and the members behind it at
  the end; the ratio is the peak ``|e|`` of the last of them over that of the first behind
  the opener (``head``), None with fewer than two behind it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq


def _finite(value: float) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def maneuver_metrics(records: list[dict], trajectories: str | Path, exp) -> list[dict]:
    """``records`` (:meth:`platoon.maneuvers.Timeline.record`) with the figures of each
    manoeuvre computed from ``trajectories`` (strict JSON: None for what is unknown)."""
    cols = ["time_s", "vehicle", "gap_m", "spacing_error_m", "accel_mps2", "radar_gap_m",
            "platoon_id"]
    table = pq.read_table(trajectories, columns=cols).to_pandas()
    ids = list(exp.platoon.ids)
    out = []
    for rec in records:
        rec = dict(rec)
        start, end = rec["start_s"], rec["end_s"]
        if start is None:
            rec.update(min_gap_m=None, members={}, head=None, tail=None,
                       head_to_tail_ratio=None)
            out.append(rec)
            continue
        win = table[(table.time_s >= start - 1e-9) & (table.time_s <= end + 1e-9)]
        gaps = win.loc[win.gap_m.notna(), "gap_m"]
        lows = [float(gaps.min())] if len(gaps) else []
        if rec["vehicle"] is not None:
            own = win.loc[win.vehicle == ids.index(rec["vehicle"]), "radar_gap_m"].dropna()
            if len(own):
                lows.append(float(own.min()))
        members: dict[str, Any] = {}
        peaks: dict[str, float] = {}
        for vid, rows in win.groupby("vehicle"):
            followed = rows.spacing_error_m.notna().to_numpy()
            if not followed.any():
                continue
            e = rows.spacing_error_m.to_numpy()
            acc = rows.accel_mps2.to_numpy()
            t = rows.time_s.to_numpy()
            # the jerk while it follows under a law (not where a leaver is released to SUMO)
            both = followed[1:] & followed[:-1]
            jerk = (np.diff(acc) / np.diff(t))[both] if len(t) > 1 else np.array([])
            peak = float(np.nanmax(np.abs(e)))
            name = ids[int(vid)]
            peaks[name] = peak
            members[name] = {"peak_abs_spacing_error_m": _finite(peak),
                             "peak_abs_jerk_mps3": _finite(float(np.nanmax(np.abs(jerk))))
                             if np.isfinite(jerk).any() else None}
        string = rec.pop("string")
        head = string[1] if len(string) >= 3 else None
        tail = string[-1] if len(string) >= 3 else None
        ratio = None
        if head is not None and peaks.get(head):
            ratio = _finite(peaks.get(tail, math.nan) / peaks[head])
        rec.update(min_gap_m=_finite(min(lows)) if lows else None, members=members,
                   string=string, head=head, tail=tail, head_to_tail_ratio=ratio)
        out.append(rec)
    return out


def maneuver_table(maneuvers: list[dict]) -> pd.DataFrame:
    """One row per manoeuvre (the report's table): kind, vehicle, outcome, phase durations,
    minimum gap, the largest peak spacing error and jerk, head-to-tail ratio."""
    rows = []
    for m in maneuvers:
        members = m.get("members") or {}
        errs = [v["peak_abs_spacing_error_m"] for v in members.values()
                if v["peak_abs_spacing_error_m"] is not None]
        jerks = [v["peak_abs_jerk_mps3"] for v in members.values()
                 if v["peak_abs_jerk_mps3"] is not None]
        rows.append({
            "id": m["id"], "kind": m["kind"], "vehicle": m.get("vehicle"),
            "outcome": m["status"] + (f": {m['reason']}" if m.get("reason") else ""),
            "phases": ", ".join(f"{p['phase']} {p['duration_s']:.1f} s"
                                for p in m.get("phases") or []),
            "duration_s": m.get("duration_s"), "min_gap_m": m.get("min_gap_m"),
            "max_peak_error_m": max(errs) if errs else None,
            "max_peak_jerk_mps3": max(jerks) if jerks else None,
            "head_to_tail": m.get("head_to_tail_ratio"),
        })
    return pd.DataFrame(rows)


#: Colours of the phases shaded on the report's time plots.
PHASE_COLOURS = {"approach": "tab:blue", "open-gap": "tab:orange", "lane-change": "tab:purple",
                 "close-gap": "tab:green"}


def phase_windows(events: pd.DataFrame | None, end_s: float) -> list[tuple[str, str, float,
                                                                          float]]:
    """``(manoeuvre, phase, start_s, end_s)`` of every phase, from the ``phase`` events (a
    phase still running at the end lasts to ``end_s``)."""
    if events is None or not len(events):
        return []
    rows = events[events["kind"] == "phase"]
    out, open_ = [], {}
    for _, e in rows.iterrows():
        words = str(e["detail"]).split()
        key = (str(e["other"]), words[0])
        if len(words) > 1 and words[1] == "start":
            open_[key] = float(e["time_s"])
        elif key in open_:
            out.append((*key, open_.pop(key), float(e["time_s"])))
    out += [(*key, t0, float(end_s)) for key, t0 in open_.items()]
    return sorted(out, key=lambda w: w[2])


def mark_phases(ax, events: pd.DataFrame | None, end_s: float) -> None:
    """Shade each manoeuvre phase on a time axis and draw the membership changes."""
    seen = set()
    for _, phase, t0, t1 in phase_windows(events, end_s):
        colour = PHASE_COLOURS.get(phase, "tab:gray")
        ax.axvspan(t0, max(t1, t0 + 1e-3), color=colour, alpha=0.12, lw=0,
                   label=phase if phase not in seen else None)
        seen.add(phase)
    if events is not None and len(events):
        for k, t in enumerate(events.loc[events["kind"] == "membership", "time_s"]):
            ax.axvline(float(t), color="k", lw=0.7, ls="--",
                       label="membership change" if k == 0 else None)


def summary_lines(maneuvers: list[dict] | None) -> list[str]:
    """One line per manoeuvre for ``platoon run``'s summary."""
    out = []
    for m in maneuvers or ():
        phases = ", ".join(f"{p['phase']} {p['duration_s']:.2f} s" for p in m["phases"])
        what = m["status"] + (f" ({m['reason']})" if m.get("reason") else "")
        if m.get("duration_s") is not None:
            what += f" after {m['duration_s']:.2f} s"
        figs = []
        if m.get("min_gap_m") is not None:
            figs.append(f"min gap {m['min_gap_m']:.2f} m")
        if m.get("head_to_tail_ratio") is not None:
            figs.append(f"head-to-tail {m['head_to_tail_ratio']:.3g} ({m['head']} to "
                        f"{m['tail']})")
        out.append(f"  maneuver {m['id']} ({m['kind']} {m.get('vehicle') or ''}): {what}"
                   + (f": {phases}" if phases else "") + ("; " + ", ".join(figs) if figs
                                                          else ""))
    return out
