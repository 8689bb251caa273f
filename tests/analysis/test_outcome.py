"""run_outcome: what ended a run and when, from the status, the events and the horizon."""

import pandas as pd
import pytest

from platoon.analysis import run_outcome

CONFIG = {"duration_s": 60.0, "step_s": 0.1}


def events(*rows):
    return pd.DataFrame(rows, columns=["time_s", "kind", "vehicle", "other", "detail"])


def test_a_whole_horizon_is_complete():
    out = run_outcome({"status": "ok", "duration_s": 59.9}, CONFIG, events())
    assert out["complete"] and out["text"] == "Ran the whole 60 s horizon."


def test_a_run_that_stopped_early_with_status_ok_is_a_truncated_horizon():
    out = run_outcome({"status": "ok", "duration_s": 29.9}, CONFIG, events())
    assert not out["complete"] and out["reason"] == "truncated horizon"
    assert out["text"] == "Stopped at 30 s of the 60 s horizon (truncated horizon)."


@pytest.mark.parametrize(("status", "row", "text"), [
    ("collision", (12.3, "collision", "platoon.2", "platoon.1", ""),
     "Ended at 12.3 s of the 60 s horizon: collision (platoon.2 and platoon.1)."),
    ("arrived", (41.0, "arrival", "platoon.0", float("nan"), ""),
     "Ended at 41 s of the 60 s horizon: platoon.0 arrived at the end of its route."),
    ("member-lost", (5.5, "teleport", "platoon.3", float("nan"), ""),
     "Ended at 5.5 s of the 60 s horizon: SUMO teleported platoon.3."),
    ("member-lost", (7.0, "member-lost", "platoon.1", float("nan"), ""),
     "Ended at 7 s of the 60 s horizon: platoon.1 left the simulation (member lost)."),
])
def test_the_ending_event_names_what_and_when(status, row, text):
    ev = events((0.0, "insertion", "platoon.0", float("nan"), ""), row)
    out = run_outcome({"status": status, "duration_s": 50.0}, CONFIG, ev)
    assert out["text"] == text and not out["complete"]
    assert out["ended_s"] == row[0]


def test_an_unknown_status_is_named():
    # (issue 14 made "diverged" a known status: see test_hostile_divergence.py)
    out = run_outcome({"status": "melted", "duration_s": 9.9}, CONFIG, events())
    assert out["text"] == "Ended at 10 s of the 60 s horizon: status melted."
