"""What makes a comparison fair, said with it: the disturbance every controller met, the
vehicle it drove, the gap it kept, and what could not be made equal (issue 21).

:func:`not_comparable` names what a controller cannot honour (SUMO's own ACC and CACC
car-following models take no actuator lag: their documentation and parameter list have
none, so ``actuation.lag_s`` does not reach them) and what a replay could not reproduce for
it; :func:`comparison_context` builds the ranking, the headline and the report sections of
``platoon compare`` from the finished runs.
"""

from __future__ import annotations

import html
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from platoon.config import Experiment, spacing_policy

#: SUMO's car-following models that take no actuator lag (Car-Following-Models/ACC, /CACC).
NO_LAG_MODELS = ("sumo-acc", "sumo-cacc")
NO_LAG = "no actuator lag"


def not_comparable(exp: Experiment, events: pd.DataFrame | None = None,
                   trace_deviation_mps: float | None = None) -> list[str]:
    """Why a run is not like for like with the others of its comparison (empty: it is).

    Parameters
    ----------
    exp : the run's experiment.
    events : its ``events.csv`` (recorded cut-ins a replay could not place).
    trace_deviation_mps : in a replay, its leader's largest deviation from the record.
    """
    out = []
    lag = np.asarray(exp.actuation.lag_s, float)
    if exp.controller.protocol in NO_LAG_MODELS and np.any(lag[1:] > 0):
        out.append(NO_LAG)
    from platoon.control import CHANNEL_NOT_REACHING, sumo_cacc_misses_losses

    if sumo_cacc_misses_losses(exp):
        out.append(CHANNEL_NOT_REACHING)
    if events is not None and len(events):
        skipped = int((events["kind"] == "cut-in-not-replayed").sum())
        if skipped:
            out.append(f"{skipped} recorded cut-in(s) not replayed (no room)")
    from platoon.disturbance import TRACE_TOL_MPS

    if trace_deviation_mps is not None and trace_deviation_mps > TRACE_TOL_MPS:
        out.append(f"leader trace off its record by {trace_deviation_mps:.2g} m/s")
    return out


def cruise_gap_m(exp: Experiment) -> float:
    """The last follower's desired gap at the cruise speed ``leader.speed_mps``."""
    g, h = spacing_policy(exp)
    return float(g[-1] + h[-1] * exp.leader.speed_mps)


@dataclass
class Context:
    """What ``platoon compare`` puts above its figures."""

    ranking: Any
    headline: str
    sections: list[str]


def _cut_in_rows(label: str, record: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for c in record.get("cut_ins") or []:
        dec = [d for d in c["decel_mps2"] if d is not None]
        rows.append({"controller": label, "member": c["member"],
                     "arrival_s": round(c["start_s"], 3), "departure_s": round(c["end_s"], 3),
                     "arrival gap [m]": c["arrival_gap_m"], "min gap [m]": c["min_gap_m"],
                     "decel on member [m/s²]": dec[0] if dec else None,
                     "max decel behind [m/s²]": max(dec[1:]) if len(dec) > 1 else None,
                     "recovery [s]": c["recovery_s"], "reach": c["reach"],
                     "window end [s]": round(c["window_end_s"], 3)})
    return rows


def _table(rows: list[dict[str, Any]], table_id: str) -> str:
    if not rows:
        return ""
    df = pd.DataFrame(rows)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = []
        for v in row:
            if v is None or (isinstance(v, float) and not np.isfinite(v)):
                cells.append("<td>&ndash;</td>")
            elif isinstance(v, float):
                cells.append(f"<td>{v:.4g}</td>")
            else:
                cells.append(f"<td class='l'>{html.escape(str(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table id='{table_id}'><tr>{head}</tr>{''.join(body)}</table>"


def _replay_rows(plan, done, dist) -> tuple[list[dict[str, Any]], dict[int, float | None]]:
    from platoon.disturbance import trace_deviation

    rows, devs = [], {}
    recorded = {(m, round(a, 6)): g for m, a, _, g in dist.cut_ins}
    for k, ((label, _sd, _d), (res, _)) in enumerate(zip(plan.runs, done, strict=True)):
        dev = trace_deviation(res.path, dist)
        devs[k] = dev
        ev = res.events
        ins = ev[ev["kind"] == "cut-in"]
        same, gap_err = 0, []
        for _, e in ins.iterrows():
            key = (str(e["vehicle"]), round(float(e["time_s"]), 6))
            if key in recorded:
                same += 1
                got = _radar_gap(res.path, e)
                if got is not None:
                    gap_err.append(abs(got - recorded[key]))
        rows.append({"controller": label, "leader max |Δv| [m/s]": dev,
                     "cut-ins as recorded": f"{same} of {len(dist.cut_ins)}",
                     "arrival gap max |Δ| [m]": max(gap_err) if gap_err else None,
                     "not replayed": int((ev["kind"] == "cut-in-not-replayed").sum())})
    return rows, devs


def _radar_gap(run_path, event) -> float | None:
    import pyarrow.parquet as pq

    from platoon import rundir as rd

    tab = pq.read_table(run_path / rd.TRAJECTORIES, columns=["time_s", "vehicle",
                                                             "radar_gap_m"],
                        filters=[("time_s", ">=", float(event["time_s"]) - 1e-6),
                                 ("time_s", "<=", float(event["time_s"]) + 1e-6)]).to_pandas()
    ids = None
    try:
        from platoon.analysis.load import load_run

        ids = list(load_run(run_path).experiment.platoon.ids)
    except Exception:  # noqa: BLE001 - the table then shows no gap
        return None
    row = tab[tab["vehicle"] == ids.index(str(event["vehicle"]))]
    return float(row["radar_gap_m"].iloc[0]) if len(row) else None


def comparison_context(plan, done, exp: Experiment, dist) -> Context:
    """The ranking, the headline and the report sections of a comparison.

    Parameters
    ----------
    plan : the comparison's plan (mode, runs (label, seed, tables), seeds, reference, notes).
    done : the finished runs, ``(RunResult, view)`` in ``plan.runs`` order.
    exp : the experiment as the file gives it.
    dist : the recorded disturbance (replay), else None.
    """
    from platoon.analysis import ranking as rk

    devs: dict[int, float | None] = {}
    sections = []
    if plan.mode == "replay":
        rows, devs = _replay_rows(plan, done, dist)
        mode = "(replayed disturbance)"
        sections += [
            "<h2>The disturbance every controller met</h2>",
            f"<p>{html.escape(_replay_text(plan, dist))}</p>", _table(rows, "replay")]
    elif plan.mode == "closed-loop":
        mode = f"(closed loop, {len(plan.seeds)} seed{'s' if len(plan.seeds) > 1 else ''})"
        sections += ["<h2>The disturbance</h2>", "<p>" + html.escape(
            "Closed loop: the background traffic reacted to each controller, so each met its "
            f"own disturbance; seeds {', '.join(map(str, plan.seeds))}"
            + (", median [min-max] over them in the ranking." if len(plan.seeds) > 1 else
               " (one seed: pass --seeds for the spread).")) + "</p>"]
    else:
        mode = ""
    entries: dict[str, rk.Entry] = {}
    gaps = []
    for k, ((label, sd, _d), (res, view)) in enumerate(zip(plan.runs, done, strict=True)):
        run_exp = view.run.experiment
        reasons = not_comparable(run_exp, res.events, devs.get(k))
        e = entries.setdefault(label, rk.Entry(label, []))
        e.records.append(res.metrics)
        for r in reasons:
            if r not in e.not_comparable:
                e.not_comparable.append(r)
        if sd == plan.seeds[0]:
            pol = run_exp.platoon
            gaps.append({"controller": label, "policy": pol.spacing_policy,
                         "desired gap at cruise [m]": cruise_gap_m(run_exp),
                         "lag [s]": float(np.max(run_exp.actuation.lag_s[1:]))})
    ranking = rk.rank(list(entries.values()), mode)
    headline = rk.headline(ranking, exp.name)
    cut_rows = [row for (label, sd, _), (res, _) in zip(plan.runs, done, strict=True)
                if sd == plan.seeds[0] for row in _cut_in_rows(label, res.metrics)]
    matched = exp.platoon.matched_spacing_m
    gap_text = (f"Every controller's desired gap at the cruise speed "
                f"{exp.leader.speed_mps:g} m/s is {matched:g} m (--matched-spacing)."
                if matched is not None else
                "Each controller keeps its own spacing policy's gap (--matched-spacing GAP "
                "gives all the same gap at the cruise speed).")
    head = ["<h2>Ranking</h2>", rk.html_table(ranking),
            "<h2>The vehicle and the gap</h2>", f"<p>{html.escape(gap_text)}</p>",
            _table(gaps, "spacing")]
    if plan.notes:
        head.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in plan.notes)
                    + "</ul>")
    if cut_rows:
        sections += [
            "<h2>Cut-ins</h2>",
            "<p>Each cut-in measured on its own: the member's error is against the stranger "
            "while it is ahead; its window (arrival to the moment every member from the cut "
            "one back is within its band again, at most 60 s after the departure) is left "
            "out of the string-stability verdicts, norms and gains above.</p>",
            _table(cut_rows, "cut-ins")]
    return Context(ranking, headline, head + sections)


def _replay_text(plan, dist) -> str:
    n = len(dist.cut_ins)
    return (f"Replayed disturbance: a reference run under {plan.reference} drove the file's "
            "traffic (SUMO's leader among human drivers); its leader's speed at every step and "
            f"its {n} cut-in(s) (member, time, gap, the stranger's length and speed) were "
            "recorded and replayed for every controller, the reference's included: the leader "
            "replays its speed, each stranger is put in at its recorded gap ahead of its "
            "recorded member and driven by its recorded speed, then removed at its recorded "
            "departure. The replays leave the background traffic out (it would react to each "
            "controller differently, and a replaying leader no longer reacts to it). "
            f"Recorded span: {dist.duration_s:g} s. Closed-loop traffic: --traffic "
            "closed-loop --seeds ...")
