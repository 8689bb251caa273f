"""Resume: SIGKILL the driver mid-sweep, rerun, and get exactly the uninterrupted results."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
from conftest import FOUR, write
from sweep_helpers import alive

import platoon
from platoon.cli import main
from platoon.sweep import PLAN, RESULT, comparable, load_results, run_sweep


def _finished(out):
    return len(list((out / "runs").glob(f"*/{RESULT}"))) if (out / "runs").is_dir() else 0


def _children(pid: int) -> list[int]:
    """Pids descending from ``pid`` — the fork server and the run it forked, or a spawned
    run child (Linux /proc; empty elsewhere)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    out, todo = [], [pid]
    while todo:
        parent = todo.pop()
        kids = [p for p, pp in parents.items() if pp == parent]
        out += kids
        todo += kids
    return out


def _all_readable(out):
    for path in out.rglob("*"):
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".parquet":
            pq.read_table(path)
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]


def test_kill_driver_and_resume(reference, standard_sweep, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "platoon.cli", "sweep", str(standard_sweep), "--out", str(out),
           "--workers", "1", "--quiet"]
    root = Path(platoon.__file__).resolve().parents[1]  # run this checkout's platoon
    env = {**os.environ, "PYTHONPATH": str(root)}
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                              cwd=root)
    deadline = time.monotonic() + 60
    while _finished(out) < 2 and driver.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert driver.poll() is None, driver.stderr.read().decode()
    running = _children(driver.pid)  # the run in progress (on Linux)
    assert running or not Path("/proc").is_dir()  # the fork server (and its run)
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    driver.stderr.close()
    done = _finished(out)
    assert 2 <= done < 4
    # the killed driver's children die with it (PR_SET_PDEATHSIG): no orphan keeps writing
    deadline = time.monotonic() + 10
    while any(alive(p) for p in running) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(p) for p in running)
    # what the killed driver left is readable: records, plan and (older) results
    for rec in (out / "runs").glob(f"*/{RESULT}"):
        json.loads(rec.read_text())
    json.loads((out / PLAN).read_text())

    result = run_sweep(standard_sweep, out, workers=2, report=False)
    assert result.skipped == done and result.ran == 4 - done
    res = load_results(out)
    assert res["run_id"].is_unique and len(res) == 4
    pd.testing.assert_frame_equal(comparable(res), comparable(load_results(reference.out_dir)))
    _all_readable(out)


def test_half_written_run_directory_is_redone(reference, standard_sweep, tmp_path):
    out = tmp_path / "half"
    shutil.copytree(reference.out_dir, out)
    victim = reference.results["run_id"][3]
    (out / "runs" / victim / RESULT).unlink()  # as if killed before the record was complete
    (out / "runs" / victim / "trajectories.parquet").write_bytes(b"garbage")
    (out / "runs" / f".attempt-{victim}-deadbeef").mkdir()  # a stale attempt
    result = run_sweep(standard_sweep, out, workers=2, report=False)
    assert result.ran == 1 and result.skipped == 3
    pd.testing.assert_frame_equal(comparable(load_results(out)),
                                  comparable(load_results(reference.out_dir)))
    _all_readable(out)


def test_a_different_sweep_is_refused(reference, tmp_path, capsys):
    other = write(tmp_path, FOUR)
    before = sorted(p.name for p in reference.out_dir.iterdir())
    assert main(["sweep", str(other), "--out", str(reference.out_dir), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds a different sweep" in err and str(reference.out_dir) in err
    assert sorted(p.name for p in reference.out_dir.iterdir()) == before


def test_a_second_driver_on_the_same_directory_is_refused(tmp_path, capsys):
    from platoon.sweep.store import lock_dir

    path = write(tmp_path, FOUR)
    out = tmp_path / "out"
    held = lock_dir(out)  # as if another driver were running
    try:
        assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
        assert "another 'platoon sweep' is running" in capsys.readouterr().err
    finally:
        held.close()
