"""``platoon map`` end to end: a map of a controller, invalid points kept with their reason,
the map's columns and report, each point equal to its own ``platoon run``, and a rerun that
finds everything done."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from map_helpers import write

from platoon.cli import main
from platoon.maps import parse_axis, run_map
from platoon.runner import run_experiment


def _stamps(out):
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}


def test_map_runs_reports_and_resumes(tmp_path, capsys):
    path = write(tmp_path)
    out = tmp_path / "map"
    argv = ["map", str(path), "--x", "platoon.headway_s=[0.0, 0.4, 1.2]",
            "--y", "actuation.lag_s=0.1:0.5:2", "--controllers", "acc",
            "--set", "comms.enabled=true", "--out", str(out), "--workers", "1", "--quiet"]
    assert main(argv) == 0
    res = pd.read_parquet(out / "results.parquet")
    assert len(res) == 6 and set(res["map.controller"]) == {"acc"}
    # a headway of 0 is refused by the experiment: those points are invalid, with the reason
    bad = res[res["platoon.headway_s"] == 0.0]
    assert len(bad) == 2 and (bad["status"] == "invalid").all()
    assert bad["error"].str.contains("platoon.headway_s").all()
    good = res[res["platoon.headway_s"] > 0]
    assert (good["status"] == "ok").all()
    assert good["metrics.string_stability.strict_l2"].notna().all()
    # the controller's own policy (time headway), with the mapped headway and lag
    assert set(good["metrics.protocol"]) == {"acc"}
    assert sorted(good["map.x_index"].unique()) == [1, 2]
    # ACC: analytic verdict h >= 2 tau where the loop is LTI (no saturation acted)
    acc = good[(good["map.controller"] == "acc") & good["analytic.string_stable"].notna()]
    assert len(acc) >= 2
    theory = acc["platoon.headway_s"] >= 2 * acc["actuation.lag_s"] - 1e-12
    assert (acc["analytic.string_stable"].astype(bool) == theory).all()
    html = (out / "report.html").read_text()
    assert "acc: strictly L2 string stable at" in html
    assert "Points without a verdict (2)" in html and "invalid" in html
    assert (out / "figures" / "acc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plan = json.loads((out / "plan.json").read_text())
    assert plan["map"]["x"]["key"] == "platoon.headway_s"
    # a point of the map is its own platoon run
    row = good[(good["map.controller"] == "acc") & (good["platoon.headway_s"] == 1.2)
               & (good["actuation.lag_s"] == 0.5)].iloc[0]
    rec = json.loads((out / "runs" / row["run_id"] / "result.json").read_text())["record"]
    own = run_experiment(path, tmp_path / "own", overrides={
        "controller": {"protocol": "acc"}, "comms": {"enabled": True},
        "platoon": {"spacing_policy": "time-headway", "headway_s": 1.2, "standstill_m": 2.0},
        "actuation": {"lag_s": 0.5}}).metrics.to_dict()
    for key in ("head_to_tail_ratio_l2", "max_pairwise_ratio_l2", "max_peak_abs_error_m"):
        np.testing.assert_allclose(rec["string_stability"][key], own["string_stability"][key],
                                   rtol=1e-9)
    assert rec["safety"] == own["safety"]
    # the same map again: every point is finished, nothing is redone
    before = _stamps(out)
    again = run_map(path, parse_axis(argv[3], "--x"), parse_axis(argv[5], "--y"), out,
                    controllers=["acc"], overrides={"comms": {"enabled": True}},
                    workers=1, report=False)
    assert _stamps(out) == before and len(before) == 6
    assert again.counts == {"ok": 4, "invalid": 2}
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet")
                                  .drop(columns=["wall_time_s"]),
                                  res.drop(columns=["wall_time_s"]))
