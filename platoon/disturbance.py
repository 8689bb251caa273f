"""The same disturbance for every controller: a reference run's traffic, recorded and replayed.

On realistic traffic each controller used to meet its own disturbance: the traffic reacts to
the platoon, so the leader's speed differed between runs (by up to 1.27 m/s on
``merge-traffic.toml``) and the cut-ins landed on different followers, and the comparison
measured where a cut-in landed rather than the law.  ``platoon compare`` on traffic therefore
runs, by default:

1. a **reference run**: the experiment as written (background traffic reacting, the leader
   driven by SUMO among it) under one controller — the experiment file's own protocol unless
   ``--reference`` names another: the file describes that run, and the comparison varies the
   controller in it;
2. :func:`record`: its leader's speed at every step (``leader.csv``) and, from its radar,
   every cut-in: which member, when the stranger arrived and left, the gap it arrived at,
   its length and its speed at every step while it was directly ahead (``cut_ins.csv``);
3. every controller (the reference's too) on :func:`replay_data`: the same experiment with
   the leader replaying ``leader.csv`` (``leader.profile = "csv"``: commanded its mean
   acceleration over each step, so its speed equals the record at every step) and the cut-ins
   replayed as scripted strangers (``[sumo] cut_ins``, :mod:`platoon.sumo.strangers`).

**Background traffic is left out of the replays**: vehicles around the platoon would react to
each controller differently (the very difference replay removes), and a leader replaying its
speed no longer reacts to them, so they could run into it or it into them.  What the traffic
did to the platoon is what reached it — the leader's speed and the strangers directly ahead
of members — and that is what is replayed; nothing else enters a law (radar and the laws'
graph see only the vehicle directly ahead).

The closed-loop comparison (``platoon compare --traffic closed-loop --seeds 1,2,3``), where the
traffic reacts to each controller, stays available; it is labelled as such and its tables
give the median and min-max over the seeds.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.config import LENGTH_MAX_M, SPEED_MAX_MPS, Experiment
from platoon.errors import InputError

LEADER_CSV = "leader.csv"
CUT_INS_CSV = "cut_ins.csv"
#: Columns of ``cut_ins.csv``: one row per step of each cut-in while its stranger is ahead.
CUT_IN_COLUMNS = ("cut_in", "member", "start_s", "end_s", "length_m", "time_s", "speed_mps",
                  "gap_m")
#: A stranger's length when the run's events do not say it (SUMO's default car) [m].
DEFAULT_STRANGER_LENGTH_M = 5.0
#: A leader's replayed speed counts as its record within this [m/s] (issue 21: 1e-6).
TRACE_TOL_MPS = 1e-6

_LENGTH = re.compile(r"length ([0-9.eE+-]+) m")


@dataclass(frozen=True)
class Disturbance:
    """A recorded disturbance (:func:`record`).

    Attributes
    ----------
    directory : where ``leader.csv`` and ``cut_ins.csv`` are.
    reference : the controller of the reference run.
    source : the reference run's directory.
    duration_s : the recorded span (the reference run's, which a collision may cut short).
    cut_ins : the recorded cut-ins: ``(member id, start_s, end_s, gap_m)``.
    leader_accel_mps2 : the recorded leader's extreme accelerations (min, max) [m/s^2].
    """

    directory: Path
    reference: str
    source: Path
    duration_s: float
    cut_ins: tuple[tuple[str, float, float, float], ...]
    leader_accel_mps2: tuple[float, float]

    @property
    def leader(self) -> Path:
        return self.directory / LEADER_CSV

    @property
    def cut_ins_file(self) -> Path:
        return self.directory / CUT_INS_CSV


def cut_in_windows(events: pd.DataFrame | None, end_s: float
                   ) -> list[tuple[str, str, float, float]]:
    """``(member, stranger, start_s, end_s)`` of every cut-in (a stranger directly ahead of a
    member), from the ``cut-in`` / ``cut-out`` events; a cut-in still open at the end lasts
    to ``end_s``."""
    if events is None or not len(events):
        return []
    out = []
    ins = events[events["kind"] == "cut-in"]
    outs = events[events["kind"] == "cut-out"]
    for _, a in ins.iterrows():
        later = outs[(outs["vehicle"] == a["vehicle"]) & (outs["other"] == a["other"])
                     & (outs["time_s"] >= a["time_s"])]
        stop = float(later["time_s"].iloc[0]) if len(later) else float(end_s)
        out.append((str(a["vehicle"]), str(a["other"]), float(a["time_s"]), stop))
    return out


def record(run_dir: str | Path, out_dir: str | Path, reference: str) -> Disturbance:
    """Record a finished SUMO run's disturbance into ``out_dir`` (``leader.csv``,
    ``cut_ins.csv``; see the module docstring).

    Raises
    ------
    InputError
        The run does not log every step (``[output] log_every = 1`` is needed to replay it).
    """
    from platoon.analysis.load import load_run

    run = load_run(run_dir)
    exp = run.experiment
    if exp.output.log_every != 1:
        raise InputError(f"{exp.output.log_every!r}: a run replayed as a disturbance must log "
                         "every step (its leader's speed at each one)", field="output.log_every")
    traj = run.trajectories
    h = exp.step_s
    lead = traj[traj["vehicle"] == 0].sort_values("time_s")
    t = lead["time_s"].to_numpy(float)
    v = lead["speed_mps"].to_numpy(float)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame({"time_s": t, "speed_mps": v})
    rd.atomic_write_bytes(out / LEADER_CSV, frame.to_csv(index=False, float_format="%.17g")
                          .encode())
    accel = np.diff(v) / h if v.size > 1 else np.zeros(1)
    end = float(t[-1]) + h  # a cut-in open at the end lasts past the record
    ids = list(exp.platoon.ids)
    rows, summary = [], []
    events = run.events
    for k, (member, stranger, start, stop) in enumerate(cut_in_windows(events, end)):
        if member not in ids:
            continue
        i = ids.index(member)
        mine = traj[(traj["vehicle"] == i) & (traj["time_s"] >= start - h / 2)
                    & (traj["time_s"] < stop - h / 2)].sort_values("time_s")
        if not len(mine):
            continue
        ev = events[(events["kind"] == "cut-in") & (events["vehicle"] == member)
                    & (events["other"] == stranger)]
        found = _LENGTH.search(str(ev["detail"].iloc[0])) if len(ev) else None
        length = float(found.group(1)) if found else DEFAULT_STRANGER_LENGTH_M
        gap = float(mine["radar_gap_m"].iloc[0])
        summary.append((member, start, stop, gap))
        for tk, sk, gk in zip(mine["time_s"], mine["radar_speed_mps"], mine["radar_gap_m"],
                              strict=True):
            rows.append((k, member, start, stop, length, float(tk), float(sk), float(gk)))
    cuts = pd.DataFrame(rows, columns=list(CUT_IN_COLUMNS))
    rd.atomic_write_bytes(out / CUT_INS_CSV, cuts.to_csv(index=False, float_format="%.17g")
                          .encode())
    return Disturbance(out, reference, Path(run_dir), float(t[-1]) + h, tuple(summary),
                       (float(accel.min()), float(accel.max())))


def replay_data(data: dict, dist: Disturbance) -> dict:
    """An experiment's tables (:func:`platoon.config.read_experiment_data` or a controller's
    :func:`platoon.config.variant_data`) replaying ``dist``: the leader replays its recorded
    speed (its nominal ``speed_mps``, the cruise speed of ``platoon.matched_spacing_m``,
    kept), the cut-ins are scripted strangers, no background traffic, no warm-up (nothing
    to fill in), the horizon at most the recorded span.  A leader whose record accelerates
    beyond the platoon's limits gets limits that hold its record (said in the report)."""
    out = copy.deepcopy(data)
    lead = out.get("leader") or {}
    out["leader"] = {"profile": "csv", "file": str(dist.leader.resolve()),
                     **({"speed_mps": lead["speed_mps"]} if "speed_mps" in lead else {})}
    sumo = out.setdefault("sumo", {})
    sumo.update(background_traffic=False, warmup_s=0.0,
                cut_ins=str(dist.cut_ins_file.resolve()))
    out["duration_s"] = min(float(out.get("duration_s", 60.0)), dist.duration_s)
    lo, hi = dist.leader_accel_mps2
    plat = out.setdefault("platoon", {})
    for key, need in (("accel_max_mps2", hi), ("decel_max_mps2", -lo)):
        have = plat.get(key, 2.5 if key == "accel_max_mps2" else 6.0)
        size = int(plat.get("size", 10))
        arr = [float(x) for x in (have if isinstance(have, list) else [have] * size)]
        if need > arr[0] + 1e-9:
            arr[0] = math.ceil(need * 1000) / 1000
            plat[key] = arr
    return out


def load_cut_ins(path: Path, exp: Experiment) -> tuple:
    """The recorded cut-ins of ``path`` (``cut_ins.csv``) for ``exp``'s platoon.

    Raises
    ------
    InputError
        A missing or unreadable file, a missing column, a value that is not a finite number,
        a member that is not a follower of the platoon, times that do not increase, a length
        or speed out of range, a negative gap (naming the file, the row and the column).
    """
    from platoon.sumo.strangers import ScriptedCutIn

    where = str(path)
    field = "sumo.cut_ins"
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError("file not found", file=where, field=field) from None
    except (IsADirectoryError, PermissionError) as exc:
        raise InputError(f"cannot be read ({exc.strerror})", file=where, field=field) from None
    except UnicodeDecodeError:
        raise InputError("is not UTF-8 text", file=where, field=field) from None
    except pd.errors.EmptyDataError:
        raise InputError(f"is empty; expected the columns "
                         f"{','.join(CUT_IN_COLUMNS)}", file=where, field=field) from None
    except Exception as exc:  # pandas raises several parser errors
        raise InputError(f"not a readable CSV ({' '.join(str(exc).split())})",
                         file=where, field=field) from None
    missing = [c for c in CUT_IN_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)}; expected "
                         f"{','.join(CUT_IN_COLUMNS)}", file=where, field=field)
    ids = list(exp.platoon.ids)
    numeric = [c for c in CUT_IN_COLUMNS if c != "member"]
    for c in numeric:
        col = pd.to_numeric(df[c], errors="coerce")
        bad = np.flatnonzero(~np.isfinite(col.to_numpy(float)))
        if bad.size:
            raise InputError(f"column {c}, data row {bad[0] + 1}: "
                             f"{df[c].iloc[bad[0]]!r} is not a finite number", file=where,
                             field=field)
        df[c] = col
    out = []
    for k, rows in df.groupby("cut_in", sort=True):
        first = int(rows.index[0]) + 1
        member = str(rows["member"].iloc[0])
        if member not in ids[1:]:
            raise InputError(f"column member, data row {first}: {member!r} is not a "
                             f"follower of the platoon ({', '.join(ids[1:])})", file=where,
                             field=field)
        for c in ("member", "start_s", "end_s", "length_m"):
            if rows[c].nunique() != 1:
                raise InputError(f"cut_in {k}: column {c} must be one value per "
                                 "cut-in", file=where, field=field)
        start, end = float(rows["start_s"].iloc[0]), float(rows["end_s"].iloc[0])
        t = rows["time_s"].to_numpy(float)
        if end <= start or start < 0:
            raise InputError(f"cut_in {k}: start_s {start!r}, end_s {end!r}; a "
                             "cut-in starts at a time >= 0 and ends after it", file=where,
                             field=field)
        if np.any(np.diff(t) <= 0) or t[0] < start - 1e-9 or t[-1] >= end:
            raise InputError(f"cut_in {k}: time_s must increase strictly from "
                             "start_s and stay below end_s", file=where, field=field)
        length = float(rows["length_m"].iloc[0])
        if not 0 < length <= LENGTH_MAX_M:
            raise InputError(f"cut_in {k}: length_m {length!r} is not in "
                             f"(0, {LENGTH_MAX_M:g}] m", file=where, field=field)
        speeds = rows["speed_mps"].to_numpy(float)
        if np.any((speeds < 0) | (speeds > SPEED_MAX_MPS)):
            raise InputError(f"cut_in {k}: speed_mps must lie in "
                             f"0..{SPEED_MAX_MPS:g} m/s", file=where, field=field)
        gap = float(rows["gap_m"].iloc[0])
        if gap < 0:
            raise InputError(f"cut_in {k}: gap_m {gap!r} at arrival is negative (the "
                             "stranger would overlap the member)", file=where, field=field)
        out.append(ScriptedCutIn(int(k), ids.index(member), start, end, gap, length, t,
                                 speeds))
    return tuple(out)


def trace_deviation(run_dir: str | Path, dist: Disturbance) -> float | None:
    """max |v_leader - record| [m/s] of a replayed run over the steps both cover (None when
    the run has no leader row)."""
    import pyarrow.parquet as pq

    table = pq.read_table(Path(run_dir) / rd.TRAJECTORIES, columns=["time_s", "vehicle",
                                                                     "speed_mps"],
                          filters=[("vehicle", "=", 0)]).to_pandas()
    rec = pd.read_csv(dist.leader)
    if not len(table):
        return None
    want = np.interp(table["time_s"].to_numpy(float), rec["time_s"].to_numpy(float),
                     rec["speed_mps"].to_numpy(float))
    return float(np.max(np.abs(table["speed_mps"].to_numpy(float) - want)))
