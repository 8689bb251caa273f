"""Signals: SIGTERM and SIGINT remove temporary files; SIGKILL leaves nothing half-written
under a final name (real subprocesses on the SUMO ring)."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from hostile_helpers import half_written, start_cli, sumo_tmp, write

LONG_SUMO = ('name = "sig"\nplant = "sumo"\nduration_s = 20000.0\nstep_s = 0.1\n[platoon]\n'
             'size = 3\n[sumo]\nscenario = "ring"\nfcd_output = true\n[output]\n'
             'report = false\n')


start = start_cli


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)
    time.sleep(0.3)  # well inside the stepping loop


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_interrupted_sumo_run_cleans_up(tmp_path, tmpdir_env, sig, status):
    exp = write(tmp_path / "e.toml", LONG_SUMO)
    out = tmp_path / "o"
    proc = start(["run", exp, "--out", out, "--quiet"], tmpdir_env)
    wait_for(out / "config.toml", proc)
    assert sumo_tmp(tmpdir_env), "SUMO's temporary directory should exist while it runs"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert sumo_tmp(tmpdir_env) == []
    assert half_written(out) == []
    assert not (out / "fcd.xml").exists() and not (out / "trajectories.parquet").exists()


def test_sigkill_leaves_no_truncated_fcd(tmp_path, tmpdir_env):
    exp = write(tmp_path / "e.toml", LONG_SUMO)
    out = tmp_path / "o"
    proc = start(["run", exp, "--out", out, "--quiet"], tmpdir_env)
    wait_for(out / "config.toml", proc)
    proc.kill()
    proc.communicate(timeout=60)
    names = {p.name for p in out.iterdir()}
    assert "fcd.xml" not in names and "trajectories.parquet" not in names
    assert "metrics.json" not in names  # the run is visibly unfinished


def test_clean_end_publishes_fcd(tmp_path, tmpdir_env):  # CLEAN: the happy path
    exp = write(tmp_path / "e.toml", LONG_SUMO.replace("20000.0", "5.0"))
    out = tmp_path / "o"
    proc = start(["run", exp, "--out", out, "--quiet"], tmpdir_env)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert (out / "fcd.xml").read_text().rstrip().endswith("</fcd-export>")
    assert half_written(out) == [] and sumo_tmp(tmpdir_env) == []


def test_sigterm_of_a_sweep_cleans_its_children(tmp_path, tmpdir_env):
    sweep = write(tmp_path / "s.toml", 'name = "sig"\n[base]\nplant = "sumo"\n'
                  'duration_s = 20000.0\nstep_s = 0.1\nsumo.scenario = "ring"\n'
                  'output.report = false\n[grid]\n"platoon.size" = [3, 4]\n')
    out = tmp_path / "o"
    proc = start(["sweep", sweep, "--out", out, "--workers", "1", "--quiet"], tmpdir_env)
    deadline = time.monotonic() + 60
    while not list((out / "runs").glob(".attempt-*/.tmp/platoon-sumo-*")) \
            if (out / "runs").is_dir() else True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert sumo_tmp(tmpdir_env) == []
    assert list((out / "runs").glob(".attempt-*")) == []
    assert list(out.rglob("platoon-sumo-*")) == []
