r"""The ``signals`` section of ``metrics.json`` and its place in the report.

Computed once at the end of a SUMO run whose route has signals (:func:`signal_section`)
from the signal layer's record (:class:`platoon.signals.SignalLayer`) and one streamed pass
over ``trajectories.parquet``:

* ``stops_per_vehicle`` (``signal-stop`` events), ``red_crossings_per_vehicle`` and the
  latest ``max_seconds_into_red``;
* ``time_lost_s`` per member against a free run, the scripted profile driven without
  signals: a member that drove :math:`\Delta_i = x_i(T) - x_i(0)` by the end ``T`` lost
  :math:`T - t_f(\Delta_i)`, where :math:`t_f(d)` is the first time the profile has covered
  ``d`` (extrapolated at its final speed beyond the horizon).  Zero for a leader that crossed
  every signal (``ignore``); ``None`` for a ``traffic`` leader (no free run to compare with);
* ``stop_waves``: the members stopped for one red at one stop line.  A wave starts where the
  first member to stop began its final deceleration (its last logged acceleration
  :math:`\ge` :data:`BRAKING_MPS2` before the stop) and ends when the last member has crossed
  that stop line (or the run ends); in it, the minimum gap and the worst spacing error over
  the followers (value, vehicle, time);
* ``phases``: per stop line, the red intervals of the route's link while the platoon
  approached and crossed it (drawn on the report's time plots);
* ``splits``, ``rejoins``, ``rejoin_durations_s`` (split to rejoin) and ``split_records``
  (per split: signal, head of the rear part, split, green, rejoin and in-formation times,
  ``rejoin_after_green_s``, status): the ``split`` policy's (none ``as-unit``).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from platoon.config import Experiment
    from platoon.signals import SignalLayer

#: A member is braking while its realised acceleration is below this [m/s^2].
BRAKING_MPS2 = -0.05


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def time_lost(profile, distance_m: np.ndarray, end_s: float) -> list[float]:
    """``end_s - t_f(d)`` per member (module docstring), ``t_f`` by bisection on the
    profile's distance."""
    from platoon.signals import time_at_distance

    free_end = profile.distance(end_s)
    v_end = max(float(profile.speed(end_s)), 1e-9)
    out = []
    for d in np.asarray(distance_m, float):
        if d > free_end:
            t = end_s + (d - free_end) / v_end
        else:
            t = time_at_distance(profile, float(d), end_s)
        out.append(float(end_s - t))
    return out


def _waves(layer: SignalLayer, end_s: float) -> list[dict[str, Any]]:
    """The stop waves (members stopped for one red at one stop line), without the
    trajectory figures."""
    obs = layer.observer
    groups: dict[tuple[int, float], list] = {}
    for s in obs.stops:
        key = (s.line, round(s.red_since_s, 3) if s.red_since_s is not None else s.time_s)
        groups.setdefault(key, []).append(s)
    waves = []
    for (j, _), stops in sorted(groups.items(), key=lambda kv: kv[1][0].time_s):
        first = min(stops, key=lambda s: s.time_s)
        after = [c.time_s for c in obs.crossings if c.line == j and c.time_s >= first.time_s]
        crossed = {c.vehicle for c in obs.crossings if c.line == j and c.time_s >= first.time_s}
        n = len(layer.exp.platoon.ids)
        complete = len(crossed) == n or len(after) >= n
        line = layer.lines[j]
        waves.append({
            "tls": line.tls, "stop_line_m": line.position_m,
            "first_stop_s": first.time_s, "first_stopped": int(first.vehicle),
            "stopped": sorted({int(s.vehicle) for s in stops}),
            "end_s": max(after) if complete and after else end_s,
            "cleared": bool(complete),
        })
    return waves


def _scan(path: Path, n: int, waves: list[dict[str, Any]]) -> None:
    """One pass over the trajectories: each wave's start (the first stopper's braking) and
    its minimum gap and worst spacing error over the followers."""
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(path)
    times: list[np.ndarray] = []
    gmin: list[np.ndarray] = []
    gveh: list[np.ndarray] = []
    emax: list[np.ndarray] = []
    eveh: list[np.ndarray] = []
    first = sorted({w["first_stopped"] for w in waves})
    acc: dict[int, list[np.ndarray]] = {i: [] for i in first}
    for k in range(pf.num_row_groups):
        df = pf.read_row_group(k, columns=["time_s", "accel_mps2", "gap_m",
                                           "spacing_error_m"]).to_pandas()
        t = df["time_s"].to_numpy(float)[::n]
        gap = df["gap_m"].to_numpy(float).reshape(-1, n)[:, 1:]
        err = np.abs(df["spacing_error_m"].to_numpy(float).reshape(-1, n)[:, 1:])
        a = df["accel_mps2"].to_numpy(float).reshape(-1, n)
        g = np.where(np.isfinite(gap), gap, np.inf)
        e = np.where(np.isfinite(err), err, -np.inf)
        times.append(t)
        gmin.append(g.min(axis=1))
        gveh.append(g.argmin(axis=1) + 1)
        emax.append(e.max(axis=1))
        eveh.append(e.argmax(axis=1) + 1)
        for i in first:
            acc[i].append(a[:, i])
    if not times:
        return
    t = np.concatenate(times)
    gmin_a, gveh_a = np.concatenate(gmin), np.concatenate(gveh)
    emax_a, eveh_a = np.concatenate(emax), np.concatenate(eveh)
    accel = {i: np.concatenate(v) for i, v in acc.items()}
    for w in waves:
        a = accel[w["first_stopped"]]
        before = np.flatnonzero((t < w["first_stop_s"] - 1e-9) & ~(a < BRAKING_MPS2))
        start = float(t[before[-1] + 1]) if before.size and before[-1] + 1 < t.size else \
            float(t[0])
        w["start_s"] = start
        inside = (t >= start - 1e-9) & (t <= w["end_s"] + 1e-9)
        if not inside.any():
            w.update(min_gap_m=None, min_gap_vehicle=None, min_gap_time_s=None,
                     worst_spacing_error_m=None, worst_spacing_error_vehicle=None,
                     worst_spacing_error_time_s=None)
            continue
        idx = np.flatnonzero(inside)
        kg = idx[np.argmin(gmin_a[idx])]
        ke = idx[np.argmax(emax_a[idx])]
        w.update(min_gap_m=_finite(gmin_a[kg]), min_gap_vehicle=int(gveh_a[kg]),
                 min_gap_time_s=float(t[kg]), worst_spacing_error_m=_finite(emax_a[ke]),
                 worst_spacing_error_vehicle=int(eveh_a[ke]),
                 worst_spacing_error_time_s=float(t[ke]))


def _phases(layer: SignalLayer, end_s: float) -> list[dict[str, Any]]:
    """Per stop line: the window from the leader's crossing of the stop line before it (or
    control start) to the last member's crossing of it, and the link's red intervals then."""
    obs = layer.observer
    out = []
    lead_cross: dict[int, float] = {}
    last_cross: dict[int, float] = {}
    for c in obs.crossings:
        if c.vehicle == 0:
            lead_cross.setdefault(c.line, c.time_s)
        last_cross[c.line] = max(last_cross.get(c.line, -math.inf), c.time_s)
    start = 0.0
    for j, line in enumerate(layer.lines):
        if float(line.position_m) < float(layer.start.position_m[-1]):
            continue  # behind the whole platoon at control start
        if j - 1 in lead_cross:
            start = lead_cross[j - 1]
        if start >= end_s:
            break
        stop = last_cross.get(j, end_s) if j in lead_cross else end_s
        pr = layer.live.programmes[line.tls]
        out.append({"tls": line.tls, "stop_line_m": line.position_m, "from_s": start,
                    "to_s": stop, "exact": pr.exact,
                    "red": [[a, b] for a, b in pr.red_intervals(line.link, start, stop)]})
        if j not in lead_cross:
            break
    return out


def signal_section(layer: SignalLayer, traj_path: Path) -> dict[str, Any]:
    """The ``signals`` section of ``metrics.json`` (module docstring)."""
    exp: Experiment = layer.exp
    obs = layer.observer
    n = exp.n
    end_s = float(layer.last.time_s)
    stops = [0] * n
    for s in obs.stops:
        stops[s.vehicle] += 1
    red = [0] * n
    late = [c.seconds_into_red for c in obs.crossings if c.state in _red()]
    for c in obs.crossings:
        if c.state in _red():
            red[c.vehicle] += 1
    lines = []
    for s in layer.lines:
        pr = layer.live.programmes[s.tls]
        lines.append({"tls": s.tls, "stop_line_m": s.position_m, "link": s.link,
                      "from_edge": s.from_edge, "to_edge": s.to_edge, "kind": pr.kind,
                      "cycle_s": pr.cycle_s, **pr.split(s.link)})
    lost = None
    reason = None
    if exp.leader.profile == "traffic":
        reason = "SUMO drives the leader: there is no scripted free run to compare with"
    else:
        drove = np.asarray(layer.last.position_m, float) - np.asarray(layer.start.position_m,
                                                                         float)
        lost = time_lost(layer.profile, drove, end_s)
    splits = layer.split.record() if layer.split is not None else []
    waves = _waves(layer, end_s)
    if waves:
        _scan(Path(traj_path), n, waves)
    finite_late = [x for x in late if x is not None]
    return {
        "leader": exp.leader.signals,
        "at_signal": exp.platoon.at_signal,
        "stop_decel_mps2": exp.platoon.stop_decel_mps2,
        "lines": lines,
        "stops": int(sum(stops)),
        "stops_per_vehicle": stops,
        "red_crossings": int(sum(red)),
        "red_crossings_per_vehicle": red,
        "max_seconds_into_red": max(finite_late) if finite_late else None,
        "red_crossing_times_s": [c.time_s for c in obs.crossings if c.state in _red()],
        "leader_capped_steps": layer.leader.capped_steps if layer.leader else 0,
        "time_lost_s": lost,
        "time_lost_reason": reason,
        "splits": len(splits),
        "rejoins": sum(1 for s in splits if s["rejoin_s"] is not None),
        "rejoin_durations_s": [s["rejoin_duration_s"] for s in splits
                               if s["rejoin_duration_s"] is not None],
        "split_records": splits,
        "stop_waves": waves,
        "phases": _phases(layer, end_s),
    }


def _red() -> frozenset:
    from platoon.signals import RED_STATES

    return RED_STATES


# --------------------------------------------------------------------------- the report


def mark_signals(ax: Axes, metrics: Any, legend: bool = True) -> None:
    """Shade the red phases the platoon met (thin band at the top), the stop waves (light
    orange) and draw each red crossing (dashed red line) on a time plot."""
    sig = metrics.get("signals") if metrics is not None else None
    if not sig or not sig.get("lines"):
        return
    from matplotlib.transforms import blended_transform_factory

    band = blended_transform_factory(ax.transData, ax.transAxes)
    first = True
    for ph in sig.get("phases", []):
        for a, b in ph["red"]:
            ax.fill_between([a, b], 0.96, 1.0, transform=band, color="tab:red", alpha=0.6,
                            lw=0, label="red at the signal ahead" if first and legend
                            else None)
            first = False
    for k, w in enumerate(sig.get("stop_waves", [])):
        if w.get("start_s") is None:
            continue
        ax.axvspan(w["start_s"], w["end_s"], color="tab:orange", alpha=0.12, lw=0,
                   label="stop wave" if k == 0 and legend else None)
    seen = False
    for t in sig.get("red_crossing_times_s", []):
        ax.axvline(t, color="tab:red", ls="--", lw=0.8,
                   label="red crossing" if not seen and legend else None)
        seen = True


def report_section(metrics: Any, table) -> list[str]:
    """The report's "Traffic signals" section (empty without signals on the route);
    ``table(df, id)`` renders a table as the report does."""
    sig = metrics.get("signals") if metrics is not None else None
    if not sig or not sig.get("lines"):
        return []
    lost = sig.get("time_lost_s")
    lead = (f"The leader {'obeys' if sig['leader'] == 'obey' else 'ignores'} the signals "
            f"(leader.signals = {sig['leader']!r}, comfortable stop at "
            f"{sig['stop_decel_mps2']:g} m/s²); the followers cross "
            f"{'as a unit' if sig['at_signal'] == 'as-unit' else 'or split'} "
            f"(platoon.at_signal = {sig['at_signal']!r}). {sig['stops']} signal stop(s), "
            f"{sig['red_crossings']} red crossing(s)")
    if sig.get("max_seconds_into_red") is not None:
        lead += f" (the latest {sig['max_seconds_into_red']:.1f} s into red)"
    lead += f", {sig['splits']} split(s). "
    if lost is not None:
        lead += (f"Time lost against the free run of the profile: leader {lost[0]:.1f} s, "
                 f"last member {lost[-1]:.1f} s.")
    elif sig.get("time_lost_reason"):
        lead += f"Time lost: not computed ({sig['time_lost_reason']})."
    lines = pd.DataFrame(sig["lines"])
    out = ["<h2>Traffic signals</h2>", f"<p>{html.escape(lead)}</p>",
           "<p>Red phases met are the band at the top of the time plots, stop waves are "
           "shaded orange, red crossings are dashed red lines.</p>",
           table(lines, "signal-lines")]
    per = pd.DataFrame({"vehicle": range(len(sig["stops_per_vehicle"])),
                        "signal stops": sig["stops_per_vehicle"],
                        "red crossings": sig["red_crossings_per_vehicle"]})
    if lost is not None:
        per["time lost [s]"] = lost
    out.append(table(per, "signal-vehicles"))
    if sig["stop_waves"]:
        waves = pd.DataFrame(sig["stop_waves"])
        waves["stopped"] = waves["stopped"].map(lambda v: ", ".join(map(str, v)))
        out.append(table(waves, "stop-waves"))
    if sig.get("split_records"):
        out.append("<p>Splits (platoon.at_signal = 'split'): who heads the rear part, when "
                   "the link turned green again, when the platoon was whole again (the "
                   "rejoin) and in formation.</p>")
        out.append(table(pd.DataFrame(sig["split_records"]), "splits"))
    return out
