"""The one reducer: metrics do not depend on how the record is cut into row groups (one
whole DataFrame, single steps, 7 steps...), and its norms equal an independent trapezoid."""

import math

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import scipy.integrate

from platoon.analysis import Metrics, run_metrics, run_metrics_from_parquet
from platoon.config import experiment_from_dict, to_dict
from platoon.runner import simulate


def _close(a, b, path=""):
    if isinstance(a, Metrics):
        a, b = a.to_dict(), b.to_dict()
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{k}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)


@pytest.mark.parametrize("protocol", ["conventional", "compositional"])
@pytest.mark.parametrize("rows_per_group_steps", [1, 7, 1000])
def test_streamed_metrics_equal_in_memory(tmp_path, protocol, rows_per_group_steps):
    exp = experiment_from_dict({
        "duration_s": 12.0, "step_s": 0.05,
        "platoon": {"size": 6, "spacing_m": 3.0, "accel_max_mps2": 1.0, "decel_max_mps2": 1.0},
        "initial": {"spacing_error_m": [0.0, 1.0, -1.0, 0.5, 0.0, -2.0]},
        "leader": {"profile": "sinusoid", "amplitude_mps": 2.0, "frequency_hz": 0.15,
                   "start_s": 0.0},
        "controller": {"protocol": protocol},
        "output": {"report": False},
    })
    res = simulate(exp, tmp_path / "run")
    traj = res.trajectories
    assert (traj.gap_m <= 0).any() or protocol == "compositional"
    path = tmp_path / "regrouped.parquet"
    pq.write_table(pa.Table.from_pandas(traj, preserve_index=False), path,
                   row_group_size=rows_per_group_steps * 6)
    assert pq.ParquetFile(path).num_row_groups == -(-len(traj) // (rows_per_group_steps * 6))
    cfg = to_dict(exp)
    for discard in (0.0, 3.0):
        a = run_metrics(traj, cfg, res.events, discard_s=discard)
        b = run_metrics_from_parquet(path, cfg, res.events, discard_s=discard)
        _close(a, b)


def test_streamed_metrics_refuse_a_foreign_layout(tmp_path):
    from platoon.errors import InputError

    df = pd.DataFrame({"time_s": [0.0, 0.0, 0.1], "vehicle": [1, 0, 0]})
    for c in ("position_m", "speed_mps", "accel_mps2", "command_mps2", "gap_m",
              "spacing_error_m"):
        df[c] = 0.0
    path = tmp_path / "t.parquet"
    df.to_parquet(path)
    with pytest.raises(InputError, match="not whole steps"):
        run_metrics_from_parquet(path, {"platoon": {"size": 2}})


def test_streamed_norms_with_gaps_in_a_follower_record(tmp_path):
    # NaN stretches (a lost measurement) take the per-follower path, the others the
    # vectorised one; both must equal the in-memory trapezoid over the finite samples
    exp = experiment_from_dict({
        "duration_s": 8.0, "step_s": 0.1, "platoon": {"size": 5, "spacing_m": 5.0},
        "initial": {"spacing_error_m": [0.0, 1.0, -1.0, 0.5, 2.0]},
        "output": {"report": False},
    })
    res = simulate(exp, tmp_path / "run")
    traj = res.trajectories.copy()
    lost = (traj.vehicle == 2) & traj.time_s.between(2.0, 3.05)
    traj.loc[lost, "spacing_error_m"] = float("nan")
    path = tmp_path / "gaps.parquet"
    pq.write_table(pa.Table.from_pandas(traj, preserve_index=False), path,
                   row_group_size=5 * 7)
    cfg = to_dict(exp)
    whole = run_metrics(traj, cfg, res.events)
    _close(whole, run_metrics_from_parquet(path, cfg, res.events))
    # independent oracle: scipy's trapezoid over each stretch of finite samples (nothing is
    # integrated across a hole, issue 21), RMS over the time those stretches cover
    for row in whole.string_stability.per_vehicle:
        g = traj[traj.vehicle == row.vehicle].sort_values("time_s")
        t, e = g.time_s.to_numpy(), g.spacing_error_m.to_numpy()
        ok = np.isfinite(e)
        cuts = np.flatnonzero(np.diff(ok.astype(int)) != 0) + 1
        total = covered = 0.0
        for ts, es, oks in zip(np.split(t, cuts), np.split(e, cuts), np.split(ok, cuts),
                               strict=True):
            if oks[0] and ts.size > 1:
                total += scipy.integrate.trapezoid(es**2, ts)
                covered += ts[-1] - ts[0]
        assert math.isclose(row.l2_error_m_sqrt_s, math.sqrt(total), rel_tol=1e-12)
        assert math.isclose(row.peak_abs_error_m, abs(e[ok]).max(), rel_tol=1e-15)
        assert math.isclose(row.rms_error_m, math.sqrt(total / covered), rel_tol=1e-12)
