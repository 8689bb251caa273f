"""The sweep report and the example sweep files."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from platoon.sweep import load_sweep
from platoon.sweep.report import write_sweep_report

EXAMPLES = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "sweeps"


def test_report_is_self_contained(reference, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(reference.out_dir, out)
    path = write_sweep_report(out)
    assert path == out / "report.html"
    text = path.read_text()
    assert "data:image/png;base64," in text
    assert "<script" not in text and "http" not in text.replace("http-equiv", "")
    for run_id in reference.results["run_id"]:
        assert run_id in text


@pytest.mark.parametrize("name", ["saturated-scale-ideal", "saturated-scale-sumo-highway"])
def test_example_sweeps_expand(name):
    sweep = load_sweep(EXAMPLES / f"{name}.toml")
    sizes = sorted({r.params["platoon.size"] for r in sweep.runs})
    protocols = {r.params["controller.protocol"] for r in sweep.runs}
    assert protocols == {"compositional", "conventional", "naive"}
    assert sizes[0] == 5 and sizes[-1] == (100 if "ideal" in name else 50)
    for run in sweep.runs:
        ctl = run.experiment["controller"]
        assert ctl["L1"] == ctl["L2"]
        assert ctl["L1"]["kind"] == "saturated" and ctl["L1"]["limit"] == 1.0
        assert run.experiment["leader"]["speed_mps"] == 20.0
        assert run.experiment["initial"]["spacing_error_m"][1:] == [2.0] * (
            run.params["platoon.size"] - 1)
    exp = sweep.runs[0].experiment
    if "ideal" in name:
        assert exp["plant"] == "ideal" and exp["step_s"] == 0.01
        assert exp["platoon"]["accel_max_mps2"][0] == 1.0e6
    else:
        assert exp["plant"] == "sumo" and exp["sumo"]["scenario"] == "highway"
        assert exp["platoon"]["accel_max_mps2"][0] == 2.5


def test_results_carry_the_outcome_and_the_report_shows_it_for_runs_not_ok(reference,
                                                                          tmp_path):
    import pandas as pd

    assert (reference.results["metrics.outcome.reason"] == "horizon").all()
    out = tmp_path / "copy"
    shutil.copytree(reference.out_dir, out)
    frame = pd.read_parquet(out / "results.parquet")
    frame.loc[0, "status"] = "arrived"  # as a run that reached the end of its route
    frame.loc[0, "metrics.outcome.text"] = "Ended at 41 s of the 60 s horizon: arrival."
    frame.to_parquet(out / "results.parquet")
    text = write_sweep_report(out).read_text()
    runs_not_ok = text.split("Runs not ok")[1].split("<h2>")[0]
    assert "Ended at 41 s of the 60 s horizon: arrival." in runs_not_ok
