"""Determinism: 1 or 2 local workers and a Dask cluster give identical results."""

from __future__ import annotations

import pandas as pd
from conftest import FOUR, inject_faults, write

from platoon.sweep import comparable, load_results, run_sweep


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(comparable(a), comparable(b))


def test_reference_is_complete(reference):
    res = load_results(reference.out_dir)
    assert len(res) == 4 and res["run_id"].is_unique
    assert (res["status"] == "ok").all()
    assert list(res["index"]) == list(range(4))
    assert set(res["controller.protocol"]) == {"compositional", "naive"}
    assert res["seed"].is_unique
    for col in ("metrics.string_stability.max_peak_abs_error_m",
                "metrics.string_stability.head_to_tail_ratio_linf",
                "metrics.string_stability.growth.class", "metrics.safety.min_gap_m"):
        assert res[col].notna().all(), col


def test_one_and_two_workers_agree(reference, standard_sweep, tmp_path):
    one = run_sweep(standard_sweep, tmp_path / "one", workers=1, report=False)
    assert one.ran == 4 and one.counts == {"ok": 4}
    _same(load_results(tmp_path / "one"), load_results(reference.out_dir))


def test_dask_cluster_agrees_with_local_processes(reference, standard_sweep, tmp_path,
                                                  monkeypatch):
    from distributed import LocalCluster

    # the workers' run children inherit this; it names a run of FOUR only
    crash = "0002-protocol=conventional-size=3-rep=0"
    inject_faults(monkeypatch, f"abort:{crash}")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        result = run_sweep(standard_sweep, tmp_path / "dask",
                           scheduler=cluster.scheduler_address, report=False)
        assert result.counts == {"ok": 4}
        _same(load_results(tmp_path / "dask"), load_results(reference.out_dir))
        # an aborting run on a Dask worker is recorded; the workers and other runs survive
        four = run_sweep(write(tmp_path, FOUR), tmp_path / "four",
                         scheduler=cluster.scheduler_address, report=False)
        assert len(cluster.scheduler.workers) == 2
    res = four.results.set_index("run_id")
    assert res.loc[crash, "status"] == "crashed" and "SIGABRT" in res.loc[crash, "error"]
    assert (res.drop(index=crash)["status"] == "ok").all()
