"""``platoon compare`` simulates and draws in worker processes (issue 16): the same files as
when everything runs in one process, and the runs really leave the parent process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import platoon.compare as compare_mod
import platoon.sumo.plant

REPO = Path(__file__).resolve().parents[2]
EXPERIMENT = ('name = "workers"\nplant = "sumo"\nduration_s = 15.0\nstep_s = 0.1\n'
              '[platoon]\nsize = 4\n[leader]\nprofile = "sinusoid"\namplitude_mps = 0.5\n'
              'frequency_hz = 0.2\nstart_s = 1.0\n[sumo]\nscenario = "ring"\n')
PROTOCOLS = ["compositional", "conventional", "naive"]
WRITTEN = ["report.html", "metrics.csv", "per_vehicle.csv"] + [
    f"runs/{p}/{name}" for p in PROTOCOLS for name in ("report.html", "metrics.csv")]
#: A fresh process (one that has run no SUMO) comparing, each simulate noting its process.
SCRIPT = """
import os, sys
import platoon.compare as c
real = c.simulate
def noting(*args, **kwargs):
    with open(sys.argv[3], "a") as fh:
        fh.write(f"{os.getpid()}\\n")
    return real(*args, **kwargs)
c.simulate = noting
c.WORKERS = int(sys.argv[4])
c.compare(sys.argv[1], PROTOCOLS, c.Path(sys.argv[2]))
print(os.getpid())
"""


def _compare(tmp_path: Path, name: str, workers: int) -> tuple[Path, int, list[int]]:
    exp = tmp_path / "e.toml"
    exp.write_text(EXPERIMENT)
    out, pids = tmp_path / name, tmp_path / f"{name}.pids"
    script = SCRIPT.replace("PROTOCOLS", repr(PROTOCOLS))
    done = subprocess.run([sys.executable, "-c", script, str(exp), str(out), str(pids),
                           str(workers)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return out, int(done.stdout.split()[-1]), [int(p) for p in pids.read_text().split()]


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="workers need two cores")
def test_workers_write_what_one_process_writes(tmp_path):
    par, par_parent, par_pids = _compare(tmp_path, "workers", 2)
    seq, seq_parent, seq_pids = _compare(tmp_path, "one", 1)
    assert seq_pids == [seq_parent] * 3  # the one-process path
    assert par_parent not in par_pids and len(set(par_pids)) == 2  # both workers simulated
    for name in WRITTEN:
        assert (par / name).read_bytes() == (seq / name).read_bytes(), name
    for p in PROTOCOLS:  # the runs themselves: identical trajectories
        assert (par / "runs" / p / "trajectories.parquet").read_bytes() == (
            seq / "runs" / p / "trajectories.parquet").read_bytes()
    assert (par / "report.html").read_text().count("data:image/png;base64,") == 5


def test_one_core_draws_here(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert compare_mod.workers() is None


def test_a_process_that_ran_sumo_forks_no_worker(monkeypatch):
    monkeypatch.setattr(platoon.sumo.plant, "_version", (21, "SUMO 1.28.0"))  # as after a start
    assert compare_mod.workers() is None
