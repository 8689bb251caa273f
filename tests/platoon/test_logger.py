"""The trajectory logger: streamed row groups, and the columns it derives at each flush."""

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from platoon import rundir as rd


@pytest.mark.parametrize("steps", [1, 7, 8, 19])
def test_logger_rows_and_derived_columns_across_row_groups(tmp_path, steps):
    n, chunk = 4, 4  # several row groups and a partial last one
    rng = np.random.default_rng(steps)
    spacing = np.array([0.0, 8.0, 10.0, 12.0])
    lo, hi = -np.array([6.0, 5.0, 4.0, 3.0]), np.array([2.5, 2.0, 1.5, 1.0])
    path = tmp_path / rd.TRAJECTORIES
    log = rd.TrajectoryLogger(path, n, spacing, lo, hi, extra=("fuel_mg_per_s",),
                              chunk_steps=chunk)
    sent = []
    for k in range(steps):
        row = {
            "time_s": 0.1 * k,
            "position_m": rng.normal(size=n),
            "speed_mps": rng.normal(size=n),
            "accel_mps2": rng.normal(size=n),
            "command_mps2": rng.normal(scale=5.0, size=n),
            # the leader has no predecessor: its spacing error is NaN even if a gap is given
            "gap_m": np.r_[np.nan if k % 2 else 50.0, rng.normal(10.0, size=n - 1)],
            "fuel_mg_per_s": rng.normal(size=n),
        }
        row["command_mps2"][1] = hi[1]  # on the limit: not saturated
        log.log(row["time_s"], row["position_m"], row["speed_mps"], row["accel_mps2"],
                row["command_mps2"], row["gap_m"], {"fuel_mg_per_s": row["fuel_mg_per_s"]})
        for arr in row.values():  # the logger copies: later changes must not leak in
            if isinstance(arr, np.ndarray):
                arr += 1000.0
        sent.append({k: v - 1000.0 if isinstance(v, np.ndarray) else v for k, v in row.items()})
    assert not path.exists()  # only the hidden temporary file until close
    log.close()
    assert pq.ParquetFile(path).metadata.num_row_groups == -(-steps // chunk)
    got = pd.read_parquet(path)
    assert list(got.columns) == [*rd.COLUMNS, "fuel_mg_per_s"]
    assert len(got) == steps * n
    for k, row in enumerate(sent):
        g = got.iloc[k * n:(k + 1) * n]
        assert (g.time_s == row["time_s"]).all()
        assert g.vehicle.tolist() == list(range(n))
        for c in ("position_m", "speed_mps", "accel_mps2", "command_mps2", "fuel_mg_per_s"):
            np.testing.assert_allclose(g[c], row[c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(g.gap_m, row["gap_m"], rtol=0, atol=1e-9)
        expected_error = row["gap_m"] - spacing
        assert np.isnan(g.spacing_error_m.iloc[0])
        np.testing.assert_allclose(g.spacing_error_m.iloc[1:], expected_error[1:], atol=1e-9)
        u = row["command_mps2"]
        outside = [bool(x < a or x > b) for x, a, b in zip(u, lo, hi, strict=True)]
        assert g.saturated.tolist() == outside
        assert not g.saturated.iloc[1]


def test_abort_leaves_no_file(tmp_path):
    path = tmp_path / rd.TRAJECTORIES
    log = rd.TrajectoryLogger(path, 2, np.zeros(2), -np.ones(2), np.ones(2), chunk_steps=1)
    log.log(0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    log.abort()
    assert not path.exists() and not list(tmp_path.iterdir())
