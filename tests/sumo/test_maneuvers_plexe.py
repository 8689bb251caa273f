"""Plexe's join demo two ways: Plexe's own state machine on SUMO's CC model
(:mod:`plexe_join_reference`) and ``join-plexe.toml`` through this tool's membership
timeline and its Python PATH CACC.  Both must end with the joiner between the third and the
fourth car, without a collision, after opening the gap past Plexe's threshold (22 m), with
every gap back at 5 m; how long each phase takes differs by design (README: Plexe's opener
steps its spacing, this tool's ramps it at gap_rate_mps; Plexe's joiner cruises up at its
cruise controller's 1.5 m/s^2, this tool's at its vehicle limit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from plexe_join_reference import run as plexe_run

from platoon.config import load_experiment
from platoon.runner import simulate

EXPERIMENT = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "experiments" / \
    "join-plexe.toml"


@pytest.mark.extended
def test_plexe_and_this_tool_join_alike(tmp_path):
    ref = plexe_run(tmp_path)
    assert ref["collisions"] == 0 and ref["completed_s"] is not None
    assert ref["gap_opened_m"] > 22.0 and ref["settled_s"] < 60.0

    res = simulate(load_experiment(EXPERIMENT), tmp_path / "ours", report=False)
    m = res.metrics.maneuvers[0]
    assert res.status == "ok" and m["status"] == "completed"
    traj = res.trajectories
    last = traj[traj.time_s == traj.time_s.max()].set_index("vehicle")
    assert last.loc[8, "member_index"] == 3 and last.loc[3, "predecessor"] == 8
    gaps = last.gap_m.dropna()
    assert len(gaps) == 8 and np.abs(gaps - 5.0).max() < 0.5
    x = traj.pivot(index="time_s", columns="vehicle", values="position_m")
    opened = (x[2] - 4.0 - x[3]).max()  # third to fourth car before the joiner is in
    assert opened > 22.0 and abs(opened - ref["max_gap_m"]) < 2.5
    print(f"Plexe: opening at {ref['opening_s']} s, completed at {ref['completed_s']} s, "
          f"gap {ref['gap_opened_m']:.2f} m, settled at {ref['settled_s']} s; here: "
          + ", ".join(f"{p['phase']} {p['start_s']:.2f}-{p['end_s']:.2f} s"
                      for p in m["phases"]) + f", gap {opened:.2f} m")
