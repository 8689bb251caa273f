"""``platoon compare --traffic closed-loop --seeds``: the traffic reacts to each controller,
one run per seed, labelled so, with the median [min-max] over the seeds in the ranking and
the peak-error figure (issue 21).  Five SUMO runs with traffic: extended suite."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from matplotlib.figure import Figure

from platoon.analysis.report import _plot_peaks
from platoon.compare import compare

ROOT = Path(__file__).resolve().parents[2]
MERGE = ROOT / "sumo_scenarios" / "experiments" / "merge-traffic.toml"


@pytest.mark.extended
def test_closed_loop_runs_every_seed_and_shows_the_spread(tmp_path):
    out = tmp_path / "cmp"
    compare(MERGE, ["compositional", "ploeg-cacc"], out, traffic="closed-loop", seeds=[1, 2],
            overrides={"output": {"report": False}, "duration_s": 60.0})
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == ["compositional-seed1", "compositional-seed2", "ploeg-cacc-seed1",
                    "ploeg-cacc-seed2"]
    assert not (out / "reference").exists()  # nothing is replayed
    lead = {r: pq.read_table(out / "runs" / r / "trajectories.parquet",
                             columns=["speed_mps"], filters=[("vehicle", "=", 0)])
            .column("speed_mps").to_numpy() for r in runs}
    assert not np.allclose(lead["compositional-seed1"], lead["compositional-seed2"])
    with open(out / "ranking.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    gaps = [r[2] for r in rows[1:-1]]
    assert all("[" in g and "–" in g for g in gaps), gaps  # median [min–max]
    headline = (out / "ranking.md").read_text().strip().splitlines()[-1]
    assert "(closed loop, 2 seeds)" in headline and len(headline) <= 300
    spread = {p: [json.loads((out / "runs" / f"{p}-seed{s}" / "metrics.json").read_text())
                  for s in (1, 2)] for p in ("compositional", "ploeg-cacc")}
    fig = Figure()
    ax = fig.subplots()
    _plot_peaks(ax, [(p, spread[p][0]) for p in spread], spread)
    assert len(ax.collections) == 2  # a min-max band per controller
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert all("median [min-max] of 2 seeds" in lab for lab in labels)
