"""``platoon compare`` on realistic traffic gives every controller the same disturbance
(issue 21): on ``merge-traffic.toml`` the leader's speed trace is identical for every
controller and equal to the reference run's, and the cut-ins are the same events (member,
time, gap), replayed from the reference run; no run stops on bad data."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from platoon.compare import compare

ROOT = Path(__file__).resolve().parents[2]
MERGE = ROOT / "sumo_scenarios" / "experiments" / "merge-traffic.toml"
#: a time-headway peer over V2V and a controller SUMO drives; the reference run is the
#: file's own protocol (the compositional law), under the file's traffic
CONTROLLERS = ("ploeg-cacc", "sumo-acc")
#: The arrival gap of a replayed cut-in: to 0.05 m where the tool commands the member (its
#: motion over the arrival step is known), to 1 m where SUMO drives it (it reacts to the
#: stranger within that step).
GAP_TOL_M = {"ploeg-cacc": 0.05, "sumo-acc": 1.0}


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    out = tmp_path_factory.mktemp("merge") / "cmp"
    # the cut-ins of this traffic happen by 90 s: a shorter horizon replays them all
    compare(MERGE, list(CONTROLLERS), out, overrides={"output": {"report": False},
                                                      "duration_s": 95.0})
    return out


def _leader(run: Path) -> pd.DataFrame:
    return pq.read_table(run / "trajectories.parquet", columns=["time_s", "speed_mps"],
                         filters=[("vehicle", "=", 0)]).to_pandas()


def test_every_controller_meets_the_same_leader_speed_trace(comparison):
    ref = _leader(comparison / "reference")  # SUMO drove this leader among the traffic
    assert np.ptp(ref["speed_mps"]) > 0.5  # a real disturbance, not a constant leader
    for p in CONTROLLERS:
        got = _leader(comparison / "runs" / p)
        assert np.array_equal(got["time_s"].round(9), ref["time_s"].round(9)), p
        np.testing.assert_allclose(got["speed_mps"], ref["speed_mps"], rtol=0, atol=1e-6,
                                   err_msg=p)


def _cut_ins(run: Path) -> pd.DataFrame:
    ev = pd.read_csv(run / "events.csv")
    ins = ev[ev["kind"] == "cut-in"]
    traj = pq.read_table(run / "trajectories.parquet", columns=["time_s", "vehicle",
                                                                "radar_gap_m"]).to_pandas()
    rows = []
    for _, e in ins.iterrows():
        i = int(str(e["vehicle"]).rsplit(".", 1)[1])
        at = traj[(traj["vehicle"] == i) & ((traj["time_s"] - e["time_s"]).abs() < 1e-6)]
        rows.append((e["vehicle"], round(float(e["time_s"]), 6),
                     float(at["radar_gap_m"].iloc[0])))
    outs = ev[ev["kind"] == "cut-out"]
    return pd.DataFrame(rows, columns=["member", "time_s", "gap_m"]), \
        sorted((v, round(float(t), 6)) for v, t in zip(outs["vehicle"], outs["time_s"],
                                                       strict=True))


def test_every_controller_meets_the_same_cut_ins(comparison):
    ref, ref_outs = _cut_ins(comparison / "reference")
    assert len(ref) >= 1  # drivers from the ramp cut in (the reason for replaying)
    recorded = pd.read_csv(comparison / "reference" / "disturbance" / "cut_ins.csv")
    assert recorded["cut_in"].nunique() == len(ref)
    for p in CONTROLLERS:
        got, outs = _cut_ins(comparison / "runs" / p)
        ev = pd.read_csv(comparison / "runs" / p / "events.csv")
        assert not (ev["kind"] == "cut-in-not-replayed").any(), p
        assert list(zip(got["member"], got["time_s"], strict=True)) == \
            list(zip(ref["member"], ref["time_s"], strict=True)), p
        assert outs == ref_outs, p  # the strangers leave when they left
        np.testing.assert_allclose(got["gap_m"], ref["gap_m"], atol=GAP_TOL_M[p],
                                   err_msg=p)


def test_no_run_stops_on_bad_data_and_the_ranking_names_its_winners(comparison):
    for p in CONTROLLERS:
        ev = pd.read_csv(comparison / "runs" / p / "events.csv")
        assert not ev["kind"].isin(["data-fault", "diverged"]).any(), p
    with open(comparison / "ranking.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert [r[0] for r in rows[1:-1]] == list(CONTROLLERS) and rows[-1][0] == "winner"
    text = (comparison / "ranking.md").read_text().splitlines()
    headline = text[-1]
    assert len(headline) <= 300 and "safest" in headline and "least amplifying" in headline
    report = (comparison / "report.html").read_text()
    assert "The disturbance every controller met" in report and "id='ranking'" in report
