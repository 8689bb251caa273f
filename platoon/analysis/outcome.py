"""What ended a run and when, said before any string-stability verdict."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pandas as pd

from platoon.analysis.load import as_experiment
from platoon.config import Experiment

#: Event kinds that say why a run ended early, per status.
_ENDING_EVENTS = {
    "collision": ("collision",),
    "arrived": ("arrival",),
    "member-lost": ("teleport", "member-lost"),
    "diverged": ("diverged",),  # issue 14: the law's states or commands ran away
    "data-fault": ("data-fault",),  # issue 21: a NaN read from SUMO or received, not the law
}


def run_outcome(metrics: Mapping[str, Any], config: Experiment | Mapping,
                events: pd.DataFrame | None = None) -> dict[str, Any]:
    """What ended the run and when, said before any string-stability verdict.

    Parameters
    ----------
    metrics : dict
        The run's metrics (``status`` and the recorded ``duration_s``).
    config : Experiment
        The run's experiment (the planned ``duration_s``, ``step_s``, ``log_every``); a
        parsed ``config.toml`` is read as one.
    events : DataFrame, optional
        ``events.csv``; the first event of the kind that ended the run gives its time and
        who was involved.

    Returns
    -------
    dict
        ``status``, ``ended_s`` (time since control start), ``horizon_s`` (planned),
        ``complete`` (the whole horizon was simulated with status ``ok``), ``reason``
        (collision, arrival, teleport, member lost, truncated horizon, diverged, ...) and
        ``text``, one sentence.
    """
    status = str(metrics.get("status") or "ok")
    exp = as_experiment(config)
    horizon = float(exp.duration_s)
    step = float(exp.step_s)
    every = int(exp.output.log_every)
    ended = float(metrics.get("duration_s") or 0.0) + step * every  # last logged step + 1
    who = ""
    kind = None
    if events is not None and len(events) and status in _ENDING_EVENTS:
        hit = events[events["kind"].isin(_ENDING_EVENTS[status])]
        if len(hit):
            first = hit.iloc[0]
            ended = float(first["time_s"])
            kind = str(first["kind"])
            other = first.get("other")
            other = "" if other is None or (isinstance(other, float) and math.isnan(other)) \
                else str(other)
            who = str(first["vehicle"]) + (f" and {other}" if other else "")
    if horizon is not None:
        ended = min(ended, float(horizon))
    complete = status == "ok" and (horizon is None or ended >= float(horizon) - step / 2)
    of = f" of the {float(horizon):.4g} s horizon" if horizon is not None else ""
    if complete:
        reason = "horizon"
        text = (f"Ran the whole {float(horizon):.4g} s horizon." if horizon is not None
                else "Ran to the end.")
    elif status == "ok":
        reason = "truncated horizon"
        text = f"Stopped at {ended:.4g} s{of} (truncated horizon)."
    else:
        reason = {"arrival": "arrival", "teleport": "teleport", "collision": "collision",
                  "member-lost": "member lost"}.get(kind or "", status)
        what = {
            "collision": f"collision ({who})" if who else "collision",
            "arrival": f"{who} arrived at the end of its route" if who else "arrival",
            "teleport": f"SUMO teleported {who}" if who else "teleport",
            "member lost": f"{who} left the simulation (member lost)" if who else "member lost",
            "diverged": (f"the law diverged ({who}: {first['detail']})" if who
                         else "the law diverged"),
            "data-fault": (f"a data fault ({first['detail']} at {ended:.4g} s), not the "
                           "law's doing" if who else "a data fault"),
        }.get(reason, f"status {status}")
        text = f"Ended at {ended:.4g} s{of}: {what}."
    return {"status": status, "ended_s": ended,
            "horizon_s": None if horizon is None else float(horizon), "complete": complete,
            "reason": reason, "text": text}
