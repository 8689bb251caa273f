"""Hostile sweeps: every expanded run is validated completely (roads, CSVs, seeds, sizes)
before the first starts; finished results are never lost."""

from __future__ import annotations

import pytest
from hostile_helpers import assert_refused, run_cli, snapshot, write

BASE = """
[base]
duration_s = 1.0
step_s = 0.1
platoon.size = 3
output.report = false
"""


def sweep_file(tmp_path, grid: str, base: str = BASE, name: str = "hs"):
    return write(tmp_path / "s.toml", f'name = "{name}"\n{base}\n[grid]\n{grid}\n')


@pytest.mark.parametrize(("grid", "base", "words"), [
    ('"sumo.route" = ["platoon", "nowhere"]', BASE + 'plant = "sumo"\n',
     ["grid.sumo.route", "unknown route", "run 0001"]),
    ('"platoon.size" = [3, 2000]', BASE + 'plant = "sumo"\n',
     ["grid.platoon.size", "does not fit", "run 0001"]),
    ('"leader.file" = ["lead.csv", "missing.csv"]',
     BASE + 'leader.profile = "csv"\n', ["missing.csv", "file not found"]),
    ('"seed" = [1, -1]', BASE, ["grid.seed", "0..2147483647", "run 0001"]),
    ('"duration_s" = [1.0, 1e12]', BASE, ["grid.duration_s", "vehicle-steps", "run 0001"]),
    ('"name" = ["ok", "../escape"]', BASE, ["grid.name", "one file name"]),
    ('"leader.speed_mps" = [20.0, 1e300]', BASE, ["grid.leader.speed_mps", "at most 200"]),
    # CLEAN before
    ('"platoon.size" = [3, 1]', BASE, ["grid.platoon.size", ">= 2"]),
    ('"platoon.sise" = [3]', BASE, ["grid.platoon.sise", "unknown"]),
], ids=["unknown-route", "longer-than-road", "missing-csv", "negative-seed", "too-long",
        "unsafe-run-name", "huge-speed", "size-one", "unknown-field"])
@pytest.mark.parametrize("quiet", [False, True], ids=["loud", "quiet"])
def test_bad_run_is_refused_before_the_first_starts(tmp_path, capsys, grid, base, words,
                                                    quiet):
    write(tmp_path / "lead.csv", "time_s,speed_mps\n0,20\n1,21\n")
    sweep = sweep_file(tmp_path, grid, base)
    out = tmp_path / "out"
    code, _, err = run_cli(["sweep", sweep, "--out", out] + (["--quiet"] if quiet else []),
                           capsys)
    assert_refused(code, err, str(sweep), *words)
    assert not out.exists()


@pytest.mark.parametrize("name", ["..", ".", "a/b", "-x"])
def test_unsafe_sweep_name(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    sweep = sweep_file(tmp_path, '"platoon.size" = [3, 4]', name=name)
    code, _, err = run_cli(["sweep", sweep], capsys)
    assert_refused(code, err, "name: ")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("timeout", ["inf", "nan", "-1", "0"])
def test_bad_timeout_per_run(tmp_path, capsys, timeout):
    sweep = sweep_file(tmp_path, '"platoon.size" = [3, 4]')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o",
                            f"--timeout-per-run={timeout}"], capsys)
    assert_refused(code, err, "--timeout-per-run: ")
    assert not (tmp_path / "o").exists()


@pytest.fixture
def finished(tmp_path, capsys):
    """A finished two-run sweep and its directory."""
    sweep = sweep_file(tmp_path, '"platoon.size" = [3, 4]')
    out = tmp_path / "out"
    code, _, err = run_cli(["sweep", sweep, "--out", out, "--quiet"], capsys)
    assert code == 0, err
    return sweep, out


def test_bad_edit_of_a_finished_sweep_loses_nothing(finished, capsys):
    sweep, out = finished
    before = snapshot(out)
    sweep.write_text(sweep.read_text().replace("[3, 4]", "[3, 4, -5]"))
    code, _, err = run_cli(["sweep", sweep, "--out", out], capsys)
    assert_refused(code, err, "grid.platoon.size")
    assert snapshot(out) == before


def test_garbage_results_are_rebuilt_by_report(finished, capsys):
    _, out = finished
    (out / "results.parquet").write_bytes(b"garbage, not parquet")
    code, _, err = run_cli(["report", out], capsys)
    assert code == 0, err
    assert "rebuilt from 2 run records" in err
    import pandas as pd

    assert len(pd.read_parquet(out / "results.parquet")) == 2


def test_garbage_results_without_a_plan(tmp_path, capsys):
    d = tmp_path / "notasweep"
    write(d / "results.parquet", b"PAR1garbage")
    code, _, err = run_cli(["report", d], capsys)
    assert_refused(code, err, "results.parquet", "not a readable Parquet file")


def test_workers_zero(tmp_path, capsys):  # CLEAN before
    sweep = sweep_file(tmp_path, '"platoon.size" = [3, 4]')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o", "--workers", "0"], capsys)
    assert_refused(code, err, "--workers")
