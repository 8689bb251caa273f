"""``platoon sweep`` batches its ideal-plant runs: the same results and run directories as one
run per process, and a fault in a batch costs only the run that has it."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from conftest import BASE, inject_faults, write

from platoon.sweep import comparable, load_results, run_sweep

#: Four runs of one structure (one batch per worker); the V2V losses differ per run (and
#: keep the analytic model, and its cost, out of these tests of the machinery).
FOUR_BATCHED = f"""
name = "four-batched"
{BASE}
comms.enabled = true
comms.delay_s = 0.1
[grid]
"controller.L1.gain" = [0.5, 2.0]
"comms.loss" = [0.1, 0.3]
"""


@pytest.mark.extended
def test_batched_sweep_equals_one_run_per_process(tmp_path):
    path = write(tmp_path, FOUR_BATCHED)
    batched = run_sweep(path, tmp_path / "batched", workers=2, report=False)
    single = run_sweep(path, tmp_path / "single", workers=2, report=False, batch=False)
    a, b = load_results(batched.out_dir), load_results(single.out_dir)
    pd.testing.assert_frame_equal(comparable(a).drop(columns=["stderr_tail"]),
                                  comparable(b).drop(columns=["stderr_tail"]),
                                  check_exact=False, rtol=1e-9)
    assert (a["status"] == "ok").all() and len(a) == 4
    for run_id in a["run_id"]:
        rec = json.loads((batched.out_dir / "runs" / run_id / "result.json").read_text())
        assert rec["process"] == "batch"
        for name in ("config.toml", "events.csv", "metrics.json"):
            assert (batched.out_dir / "runs" / run_id / name).read_bytes() != b""
        got = pd.read_parquet(batched.out_dir / "runs" / run_id / "trajectories.parquet")
        own = pd.read_parquet(single.out_dir / "runs" / run_id / "trajectories.parquet")
        pd.testing.assert_frame_equal(got, own, check_exact=False, rtol=1e-9)


@pytest.mark.extended
def test_a_fault_in_a_batch_costs_only_its_run(tmp_path, monkeypatch):
    """The batch holding the faulty run aborts; its runs are redone one by one, where only
    the faulty one aborts again."""
    path = write(tmp_path, FOUR_BATCHED)
    victim = "0001-gain=0.5-loss=0.3-rep=0"
    inject_faults(monkeypatch, f"abort:{victim}")
    result = run_sweep(path, tmp_path / "out", workers=1, report=False)
    res = load_results(result.out_dir).set_index("run_id")
    assert res.loc[victim, "status"] == "crashed" and "SIGABRT" in res.loc[victim, "error"]
    others = res.drop(index=[victim])
    assert (others["status"] == "ok").all() and len(others) == 3
