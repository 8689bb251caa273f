"""A map killed halfway (SIGKILL of the whole process group) and rerun with the same command
resumes: the points finished before are kept as they were, the others are run, and the
results equal those of a map that was never interrupted — batched on the ideal plant, one
process per point on SUMO."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from map_helpers import write

from platoon.sweep import comparable

REPO = Path(__file__).resolve().parents[2]


def _stamps(out: Path) -> dict[str, int]:
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}


def _start(argv: list[str], tmp: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "platoon.cli", *argv], cwd=tmp,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


def _kill_halfway(argv: list[str], out: Path, tmp: Path, total: int) -> dict[str, int]:
    proc = _start(argv, tmp)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        done = len(_stamps(out))
        if 0 < done < total:
            break
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = _stamps(out)
    assert 0 < len(kept) < total, "not killed halfway"
    return kept


def _same_results(out: Path, ref: Path) -> None:
    cols = lambda f: comparable(f).drop(columns=["stderr_tail", "returncode", "process"],  # noqa: E731
                                        errors="ignore")
    a = cols(pd.read_parquet(out / "results.parquet"))
    b = cols(pd.read_parquet(ref / "results.parquet"))
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9)


@pytest.mark.extended
def test_an_ideal_map_killed_halfway_resumes_losing_nothing(tmp_path):
    """Three controllers, three batches run one after another (one worker)."""
    exp = write(tmp_path, name="exp.toml")
    argv = ["map", str(exp), "--x", "platoon.headway_s=0.4:1.2:3", "--y",
            "actuation.lag_s=0.1:0.4:2", "--controllers", "acc,ploeg-cacc,consensus",
            "--set", "comms.enabled=true", "--set", "duration_s=30.0", "--workers", "1",
            "--quiet"]
    out, ref = tmp_path / "map", tmp_path / "ref"
    kept = _kill_halfway([*argv, "--out", str(out)], out, tmp_path, 18)
    assert subprocess.run([sys.executable, "-m", "platoon.cli", *argv, "--out", str(out)],
                          cwd=tmp_path).returncode == 0
    after = _stamps(out)
    assert len(after) == 18 and all(after[k] == v for k, v in kept.items())
    assert subprocess.run([sys.executable, "-m", "platoon.cli", *argv, "--out", str(ref)],
                          cwd=tmp_path).returncode == 0
    _same_results(out, ref)
    assert (out / "report.html").is_file()
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]


@pytest.mark.extended
def test_a_sumo_map_killed_halfway_resumes_losing_nothing(tmp_path):
    exp = REPO / "sumo_scenarios" / "experiments" / "highway-sinusoid.toml"
    argv = ["map", str(exp), "--x", "controller.L1.gain=[0.5, 1.0]", "--y",
            "controller.L2.gain=[1.0, 2.0]", "--set", "duration_s=6.0", "--workers", "1",
            "--quiet"]
    out, ref = tmp_path / "map", tmp_path / "ref"
    kept = _kill_halfway([*argv, "--out", str(out)], out, tmp_path, 4)
    assert subprocess.run([sys.executable, "-m", "platoon.cli", *argv, "--out", str(out)],
                          cwd=tmp_path).returncode == 0
    after = _stamps(out)
    assert len(after) == 4 and all(after[k] == v for k, v in kept.items())
    res = pd.read_parquet(out / "results.parquet")
    assert (res["status"] == "ok").all() and set(res["metrics.plant"]) == {"sumo"}
    for run_id in res["run_id"]:  # SUMO points are normal run directories
        assert (out / "runs" / run_id / "trajectories.parquet").is_file()
    assert subprocess.run([sys.executable, "-m", "platoon.cli", *argv, "--out", str(ref)],
                          cwd=tmp_path).returncode == 0
    _same_results(out, ref)
