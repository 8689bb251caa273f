"""Signals to ``platoon compare``, whose runs simulate in worker processes (issue 16):
SIGTERM and SIGINT stop every worker's simulation and clean up as ``platoon run`` does;
SIGKILL of the parent leaves no worker behind (real subprocesses on the SUMO ring)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from hostile_helpers import half_written, start_cli, sumo_tmp, write

LONG_SUMO = ('name = "sig"\nplant = "sumo"\nduration_s = 20000.0\nstep_s = 0.1\n[platoon]\n'
             'size = 3\n[sumo]\nscenario = "ring"\nfcd_output = true\n')
CONTROLLERS = "compositional,conventional,naive"

pytestmark = pytest.mark.skipif((os.cpu_count() or 1) < 2,
                                reason="compare uses workers on two cores or more")


start = start_cli


def processes_naming(text: str) -> list[int]:
    """Live processes whose command line contains ``text`` (the workers are forks of the
    parent: the same command line)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(") ", 1)[1][0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append(int(d.name))
    return found


def wait_until_both_simulate(out: Path, tmp: Path, proc: subprocess.Popen) -> None:
    """Two runs under way at once (one per worker), well inside their stepping loops."""
    deadline = time.monotonic() + 90
    while len(list((out / "runs").glob("*/config.toml"))) < 2 or len(sumo_tmp(tmp)) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "two runs never started"
        time.sleep(0.05)
    time.sleep(0.5)


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_interrupted_compare_stops_its_workers_and_cleans_up(tmp_path, tmpdir_env, sig,
                                                             status):
    exp = write(tmp_path / "e.toml", LONG_SUMO)
    out = tmp_path / "o"
    proc = start(["compare", exp, "--controllers", CONTROLLERS, "--out", out, "--quiet"],
                 tmpdir_env)
    wait_until_both_simulate(out, tmpdir_env, proc)
    assert len(processes_naming(str(exp))) == 3  # the parent and its two workers
    proc.send_signal(sig)  # to the parent only, as `kill` does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert processes_naming(str(exp)) == []
    assert sumo_tmp(tmpdir_env) == []
    assert not out.exists() or half_written(out) == []
    assert not out.exists() or list(out.rglob("trajectories.parquet")) == []


def test_killed_compare_leaves_no_worker(tmp_path, tmpdir_env):
    exp = write(tmp_path / "e.toml", LONG_SUMO)
    out = tmp_path / "o"
    proc = start(["compare", exp, "--controllers", CONTROLLERS, "--out", out, "--quiet"],
                 tmpdir_env)
    wait_until_both_simulate(out, tmpdir_env, proc)
    proc.kill()
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 20
    while processes_naming(str(exp)):
        assert time.monotonic() < deadline, "a worker outlived its killed parent"
        time.sleep(0.2)
    assert not list(out.rglob("metrics.json"))  # visibly unfinished
