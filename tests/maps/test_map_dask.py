"""A map on a Dask cluster (its batches as tasks, each a fresh interpreter) gives the results
of the local fork server."""

from __future__ import annotations

import pandas as pd
import pytest
from map_helpers import write

from platoon.maps import parse_axis, run_map
from platoon.sweep import comparable


@pytest.mark.extended
def test_a_map_on_dask_equals_the_local_map(tmp_path):
    from distributed import LocalCluster

    exp = write(tmp_path)
    x = parse_axis("controller.L1.gain=0.5:2.0:3")
    y = parse_axis("actuation.lag_s=[0.0, 0.3]")
    local = run_map(exp, x, y, tmp_path / "local", workers=2, report=False).results
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = run_map(exp, x, y, tmp_path / "dask", scheduler=cluster.scheduler_address,
                       report=False).results
    assert (dask["status"] == "ok").all() and len(dask) == 6
    drop = ["stderr_tail", "returncode", "process", "host"]
    pd.testing.assert_frame_equal(comparable(dask).drop(columns=drop, errors="ignore"),
                                  comparable(local).drop(columns=drop, errors="ignore"),
                                  check_exact=False, rtol=1e-9)
