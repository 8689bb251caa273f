"""Hostile leader CSVs: every defect names the file, the column, the row and the value."""

from __future__ import annotations

import pytest
from hostile_helpers import assert_refused, run_cli, tiny, write

CSV_EXP = tiny(leader='profile = "csv"\nfile = "lead.csv"')


@pytest.mark.parametrize(("csv", "words"), [
    (b"time_s,speed_mps\n0,20\nNaN,21\n10,22\n", ["column time_s, data row 2", "NaN"]),
    (b"time_s,speed_mps\n0,20\n5,fast\n10,22\n", ["column speed_mps, data row 2", "'fast'"]),
    (b"time_s,speed_mps\n0,20\nsoon,21\n", ["column time_s, data row 2", "'soon'"]),
    (b"time_s,speed_mps\n0,20\n5,\n10,22\n", ["column speed_mps, data row 2", "empty"]),
    (b"time_s,speed_mps\n0,20\n5,inf\n", ["column speed_mps, data row 2", "finite"]),
    (b"time_s,speed_mps\n0,20\n5,1e300\n", ["column speed_mps", "0..200"]),
    (b"time_s,speed_mps\n0,20\n", ["1 data row", ">= 2 rows"]),
    (b"time_s,speed_mps\n", ["0 data row"]),
    (b"", ["not a readable CSV"]),
    (b"time_s,speed_mps\n0,20\n1,\xe9\n", ["not UTF-8"]),
    # CLEAN before
    (b"time_s,speed_mps\n0,20\n5,21\n3,22\n", ["data row 3", "increase strictly"]),
    (b"time_s,v\n0,20\n5,21\n", ["missing column(s) speed_mps"]),
    (b"time_s,speed_mps\n0,20\n5,-1\n", ["column speed_mps", "0..200"]),
], ids=["nan-time", "text-speed", "text-time", "empty-cell", "inf-speed", "huge-speed",
        "one-row", "header-only", "empty-file", "not-utf8", "non-monotone", "missing-column",
        "negative-speed"])
def test_bad_leader_csv(tmp_path, capsys, csv, words):
    write(tmp_path / "lead.csv", csv)
    exp = write(tmp_path / "e.toml", CSV_EXP)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "lead.csv", *words)
    assert not (tmp_path / "o").exists()


def test_missing_csv(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", CSV_EXP)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "lead.csv", "leader.file", "file not found")


def test_csv_is_a_directory(tmp_path, capsys):
    (tmp_path / "lead.csv").mkdir()
    exp = write(tmp_path / "e.toml", CSV_EXP)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "is a directory")


def test_good_csv_runs(tmp_path, capsys):  # CLEAN: the happy path still runs
    write(tmp_path / "lead.csv", "time_s,speed_mps\n0,20\n0.5,20.5\n1,20\n")
    exp = write(tmp_path / "e.toml", CSV_EXP)
    code, _, _ = run_cli(["run", exp, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0
