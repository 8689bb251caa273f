"""load_run: a good run loads; bad input is an InputError naming the path and the problem."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest

from platoon.analysis import load_run, run_metrics
from platoon.errors import InputError


@pytest.fixture
def run_dir(sim):
    return sim("good", n=4, duration_s=20.0)


def test_good_run_loads(run_dir):
    run = load_run(run_dir)
    assert run.path == run_dir
    assert run.config["controller"]["protocol"] == "conventional"
    assert sorted(run.trajectories.vehicle.unique()) == [0, 1, 2, 3]
    assert list(run.events.columns) == ["time_s", "kind", "vehicle", "other", "detail"]
    assert run.metrics is None
    record = run_metrics(run.trajectories, run.config)
    (run_dir / "metrics.json").write_text(json.dumps(record.to_dict()))
    assert load_run(run_dir).metrics["n_vehicles"] == 4


def test_directory_that_is_not_a_run(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    msg = f"{tmp_path}: not a run directory: missing config.toml, trajectories.parquet"
    with pytest.raises(InputError, match=re.escape(msg)):
        load_run(tmp_path)


def test_missing_trajectories_only(run_dir):
    (run_dir / "trajectories.parquet").unlink()
    with pytest.raises(InputError, match=r"not a run directory: missing trajectories\.parquet \("):
        load_run(run_dir)


def test_path_that_is_not_a_directory(tmp_path):
    with pytest.raises(InputError, match=re.escape(f"{tmp_path / 'nope'}: not a directory")):
        load_run(tmp_path / "nope")


def test_truncated_parquet(run_dir):
    path = run_dir / "trajectories.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as info:
        load_run(run_dir)
    msg = str(info.value)
    assert msg.startswith(f"{path}: cannot read Parquet (")
    assert msg.endswith("the file is truncated or corrupt: rerun the experiment")


def test_missing_columns(run_dir):
    path = run_dir / "trajectories.parquet"
    pd.read_parquet(path).drop(columns=["gap_m", "spacing_error_m"]).to_parquet(path)
    msg = f"{path}: missing column(s) gap_m, spacing_error_m; required: time_s, vehicle,"
    with pytest.raises(InputError, match=re.escape(msg)):
        load_run(run_dir)


def test_one_vehicle(run_dir):
    path = run_dir / "trajectories.parquet"
    traj = pd.read_parquet(path)
    traj[traj.vehicle == 0].to_parquet(path)
    msg = (
        f"{path}: vehicle: the run has 1 vehicle(s); string-stability analysis needs at "
        "least 2 (a leader and a follower)"
    )
    with pytest.raises(InputError, match=re.escape(msg)):
        load_run(run_dir)
    with pytest.raises(InputError, match="at least 2"):
        run_metrics(traj[traj.vehicle == 0], {})


def test_invalid_toml_and_json(run_dir):
    (run_dir / "metrics.json").write_text("{not json")
    with pytest.raises(InputError, match=re.escape(f"{run_dir / 'metrics.json'}: invalid JSON")):
        load_run(run_dir)
    (run_dir / "config.toml").write_text("name = \n")
    with pytest.raises(InputError, match=re.escape(f"{run_dir / 'config.toml'}: invalid TOML")):
        load_run(run_dir)


def test_events_optional_and_checked(run_dir):
    (run_dir / "events.csv").unlink()
    assert load_run(run_dir).events.empty
    (run_dir / "events.csv").write_text("")
    assert load_run(run_dir).events.empty
    (run_dir / "events.csv").write_text("time_s,kind\n1.0,collision\n")
    with pytest.raises(InputError, match="missing column"):
        load_run(run_dir)
