"""The pre-loaded fork server: same results as fresh interpreters, no run pays the imports,
and a server that dies costs only the runs inside it."""

from __future__ import annotations

import json
import os
import signal
import statistics
import threading
import time
from pathlib import Path

import pandas as pd
from conftest import FOUR, inject_faults, write
from sweep_helpers import alive

from platoon.sweep import RESULT, comparable, load_results, load_sweep, run_sweep
from platoon.sweep.server import PRELOAD_REPORT, PRELOAD_SUMO, ForkServer, preload_for
from platoon.sweep.worker import child_env, execute_run


def _records(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob(f"*/{RESULT}"))]


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
        except (OSError, IndexError):
            continue
    return out


def test_fork_server_and_fresh_interpreters_agree_and_no_run_pays_the_imports(
        reference, standard_sweep, tmp_path):
    fresh = run_sweep(standard_sweep, tmp_path / "fresh", workers=2, report=False,
                      fork_server=False)
    assert fresh.server_start_s is None and fresh.counts == {"ok": 4}
    pd.testing.assert_frame_equal(comparable(load_results(tmp_path / "fresh")),
                                  comparable(load_results(reference.out_dir)))
    assert {r["process"] for r in _records(tmp_path / "fresh")} == {"interpreter"}
    forked = _records(reference.out_dir)
    assert {r["process"] for r in forked} == {"fork-server"}
    assert reference.server_start_s > 0
    # the server imported everything before the first run was dispatched: even run 0 (the
    # first one started) costs less than a typical run in a fresh interpreter
    walls = [r["wall_time_s"] for r in _records(tmp_path / "fresh")]
    first = next(r for r in forked if r["index"] == 0)
    assert first["wall_time_s"] < statistics.median(walls), (first, walls)


def test_the_server_preloads_what_runs_import(tmp_path):
    ideal = preload_for([{"plant": "ideal", "output": {"report": False}}])
    assert not set(PRELOAD_SUMO + PRELOAD_REPORT) & set(ideal)
    with ForkServer(preload_for([{"plant": "sumo"}]), child_env()) as server:
        assert server.ready["missing"] == []  # every module name resolves
        assert server.ready["threads"] == 1  # safe to fork
        maps = Path(f"/proc/{server.ready['pid']}/maps")
        if maps.exists():
            assert "libsumo" in maps.read_text()  # imported, never started


def test_a_dead_server_costs_only_the_run_inside_it(tmp_path, monkeypatch):
    sweep = load_sweep(write(tmp_path, FOUR))
    hang, other = sweep.runs[0], sweep.runs[1]
    inject_faults(monkeypatch, f"hang:{hang.run_id}")

    def task(run):
        return {"run_id": run.run_id, "attempt_dir": str(tmp_path / f".attempt-{run.run_id}"),
                "experiment": run.experiment, "file": "sweep.toml", "timeout_s": 60.0}

    server = ForkServer(preload_for([hang.experiment]), child_env())
    got: dict = {}
    thread = threading.Thread(target=lambda: got.update(execute_run(task(hang), server)))
    thread.start()
    log = tmp_path / f".attempt-{hang.run_id}" / "stderr.log"
    deadline = time.monotonic() + 30
    while not (log.is_file() and "injected" in log.read_text()):
        assert time.monotonic() < deadline and thread.is_alive()
        time.sleep(0.05)
    (child,) = _children(server.ready["pid"])
    os.kill(server.ready["pid"], signal.SIGKILL)
    thread.join(30)
    assert got["status"] == "crashed" and "fork server ended" in got["error"]
    deadline = time.monotonic() + 10
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child)  # the kernel killed it with the server
    # the next run starts a fresh interpreter and finishes
    record = execute_run(task(other), server)
    assert record["status"] == "ok" and record["process"] == "interpreter"
    server.close()


def test_a_wedged_server_cannot_hang_a_timed_out_run(tmp_path, monkeypatch):
    """A server that stops answering (SIGSTOP here) is killed when the timed-out run's
    SIGKILL goes unreported; the run is recorded as a timeout, its child dies."""
    import platoon.sweep.server as server_mod

    monkeypatch.setattr(server_mod, "KILL_WAIT_S", 1.0)
    sweep = load_sweep(write(tmp_path, FOUR))
    hang = sweep.runs[0]
    inject_faults(monkeypatch, f"hang:{hang.run_id}")
    server = ForkServer(preload_for([hang.experiment]), child_env())
    task = {"run_id": hang.run_id, "attempt_dir": str(tmp_path / f".attempt-{hang.run_id}"),
            "experiment": hang.experiment, "file": "sweep.toml", "timeout_s": 3.0}
    got: dict = {}
    thread = threading.Thread(target=lambda: got.update(execute_run(task, server)))
    thread.start()
    deadline = time.monotonic() + 30
    while not _children(server.ready["pid"]):
        assert time.monotonic() < deadline
        time.sleep(0.02)
    (child,) = _children(server.ready["pid"])
    os.kill(server.ready["pid"], signal.SIGSTOP)
    thread.join(30)
    assert not thread.is_alive()
    assert got["status"] == "timeout" and "per-run timeout of 3 s" in got["error"]
    deadline = time.monotonic() + 10
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(child)
    server.close()
