"""``platoon compare`` simulates and draws in worker processes (issue 16): the same files as
when everything runs in one process, and the runs really leave this process."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import platoon.compare as compare_mod
from platoon.compare import compare

EXPERIMENT = ('name = "workers"\nplant = "sumo"\nduration_s = 15.0\nstep_s = 0.1\n'
              '[platoon]\nsize = 4\n[leader]\nprofile = "sinusoid"\namplitude_mps = 0.5\n'
              'frequency_hz = 0.2\nstart_s = 1.0\n[sumo]\nscenario = "ring"\n')
PROTOCOLS = ["compositional", "conventional", "naive"]
WRITTEN = ["report.html", "metrics.csv", "per_vehicle.csv"] + [
    f"runs/{p}/{name}" for p in PROTOCOLS for name in ("report.html", "metrics.csv")]


def _run(tmp_path: Path, name: str, monkeypatch, workers: int) -> tuple[Path, list[int]]:
    exp = tmp_path / "e.toml"
    exp.write_text(EXPERIMENT)
    pids = tmp_path / f"{name}.pids"
    real = compare_mod.simulate

    def recording(*args, **kwargs):
        with open(pids, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        return real(*args, **kwargs)

    monkeypatch.setattr(compare_mod, "simulate", recording)
    monkeypatch.setattr(compare_mod, "WORKERS", workers)
    out = tmp_path / name
    compare(exp, PROTOCOLS, out)
    return out, [int(p) for p in pids.read_text().split()]


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="workers need two cores")
def test_workers_write_what_one_process_writes(tmp_path, monkeypatch):
    par, par_pids = _run(tmp_path, "workers", monkeypatch, 2)
    seq, seq_pids = _run(tmp_path, "one", monkeypatch, 1)
    assert seq_pids == [os.getpid()] * 3  # the one-process path
    assert os.getpid() not in par_pids and len(set(par_pids)) == 2  # both workers simulated
    for name in WRITTEN:
        assert (par / name).read_bytes() == (seq / name).read_bytes(), name
    for p in PROTOCOLS:  # the runs themselves: identical trajectories and metrics
        assert (par / "runs" / p / "trajectories.parquet").read_bytes() == (
            seq / "runs" / p / "trajectories.parquet").read_bytes()
    assert (par / "report.html").read_text().count("data:image/png;base64,") == 5


def test_one_core_draws_here(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert compare_mod.workers() is None
