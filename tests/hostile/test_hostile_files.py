"""Hostile input files: encodings, empty files, directories, malformed TOML."""

from __future__ import annotations

import pytest
from hostile_helpers import TINY, assert_refused, run_cli, snapshot, write

LATIN1 = 'name = "caf\xe9"\n'.encode("latin-1")


@pytest.mark.parametrize("command", ["run", "compare"])
def test_experiment_not_utf8(tmp_path, capsys, command):
    exp = write(tmp_path / "e.toml", LATIN1)
    code, _, err = run_cli([command, exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "not UTF-8", "0xe9")
    assert not (tmp_path / "o").exists()


def test_sweep_file_not_utf8(tmp_path, capsys):
    sweep = write(tmp_path / "s.toml", b'name = "s\xff"\n[grid]\n"platoon.size" = [3]\n')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(sweep), "not UTF-8")
    assert not (tmp_path / "o").exists()


def test_sweep_base_file_not_utf8(tmp_path, capsys):
    write(tmp_path / "base.toml", LATIN1)
    sweep = write(tmp_path / "s.toml", 'base = "base.toml"\n[grid]\n"platoon.size" = [3]\n')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "base.toml", "not UTF-8")


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"])
def test_empty_experiment_is_refused(tmp_path, capsys, text):
    exp = write(tmp_path / "e.toml", text)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "is empty")
    assert not (tmp_path / "o").exists()


def test_empty_experiment_with_plant_override_is_refused(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", "")
    code, _, err = run_cli(["run", exp, "--plant", "ideal", "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "is empty")


def test_experiment_is_a_directory(tmp_path, capsys):  # CLEAN before
    code, _, err = run_cli(["run", tmp_path, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "is a directory")


def test_malformed_toml(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", "name = \n")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "not valid TOML")


def test_unknown_key_with_hint(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", TINY.replace("size = 3", "sise = 3"))
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "platoon.sise", "did you mean 'size'")


def test_refusal_keeps_an_existing_run(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", TINY)
    out = tmp_path / "o"
    assert run_cli(["run", exp, "--out", out, "--quiet"], capsys)[0] == 0
    before = snapshot(out)
    write(exp, LATIN1)
    code, _, err = run_cli(["run", exp, "--out", out, "--overwrite"], capsys)
    assert_refused(code, err, "not UTF-8")
    assert snapshot(out) == before
