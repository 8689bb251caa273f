"""Hostile output paths: unwritable, occupied, replaced; file modes."""

from __future__ import annotations

import os
import stat

import pytest
from hostile_helpers import TINY, assert_refused, half_written, run_cli, snapshot, write

import platoon.cli
import platoon.rundir


@pytest.fixture
def readonly(tmp_path, monkeypatch):
    """A directory this user cannot write into (simulated for root, who may write anywhere:
    the check is os.access, as it would answer for an ordinary user)."""
    d = tmp_path / "ro"
    d.mkdir()
    if os.geteuid() == 0:
        real = os.access

        def access(path, mode, *a, **k):
            if str(os.path.abspath(path)).startswith(str(d)) and mode & os.W_OK:
                return False
            return real(path, mode, *a, **k)

        monkeypatch.setattr(platoon.rundir.os, "access", access)
    else:  # pragma: no cover - CI as a normal user
        d.chmod(0o555)
    yield d
    d.chmod(0o755)


SWEEP = 'name = "w"\n[base]\nduration_s = 1.0\nstep_s = 0.1\noutput.report = false\n' \
        '[grid]\n"platoon.size" = [3]\n'


@pytest.mark.parametrize("command", ["run", "compare", "sweep"])
def test_unwritable_parent_of_out(tmp_path, capsys, readonly, command):
    src = write(tmp_path / "e.toml", SWEEP if command == "sweep" else TINY)
    code, _, err = run_cli([command, src, "--out", readonly / "sub" / "out"], capsys)
    assert_refused(code, err, "--out: ", "not writable", str(readonly))
    assert list(readonly.iterdir()) == []


def test_out_parent_is_a_file(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", TINY)
    write(tmp_path / "afile", "x")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "afile" / "out"], capsys)
    assert_refused(code, err, "is not a directory")


def test_out_is_a_file(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", TINY)
    f = write(tmp_path / "afile", "x")
    code, _, err = run_cli(["run", exp, "--out", f], capsys)
    assert_refused(code, err, "exists and is not a directory")
    assert f.read_text() == "x"


def test_write_error_during_a_run_is_one_message(tmp_path, capsys, monkeypatch):
    """A PermissionError after the checks (e.g. a directory made read-only mid-run)."""
    exp = write(tmp_path / "e.toml", TINY)

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / "o" / "metrics.json"))

    monkeypatch.setattr("platoon.rundir.write_json", denied)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "metrics.json", "Permission denied")


def test_overwrite_replaces_the_whole_directory(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", TINY.replace("report = false", "report = true"))
    out = tmp_path / "o"
    assert run_cli(["run", exp, "--out", out, "--quiet"], capsys)[0] == 0
    assert (out / "report.html").is_file()
    write(out / "stale-notes.txt", "mine")
    exp.write_text(TINY)  # report = false now
    assert run_cli(["run", exp, "--out", out, "--overwrite", "--quiet"], capsys)[0] == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["config.toml", "events.csv", "metrics.json", "trajectories.parquet"]
    assert half_written(tmp_path) == []


def test_overwrite_keeps_the_old_run_when_the_new_one_fails(tmp_path, capsys, monkeypatch):
    exp = write(tmp_path / "e.toml", TINY)
    out = tmp_path / "o"
    assert run_cli(["run", exp, "--out", out, "--quiet"], capsys)[0] == 0
    before = snapshot(out)
    from platoon import runner
    from platoon.errors import SimulationError

    real = runner.simulate

    def failing(exp, out_dir, **kw):
        real(exp, out_dir, **kw)
        raise SimulationError("the plant fell over")

    monkeypatch.setattr(runner, "simulate", failing)
    code, _, err = run_cli(["run", exp, "--out", out, "--overwrite"], capsys)
    assert code == 1 and "the plant fell over" in err
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.toml", "o"]


def test_compare_overwrite_replaces_everything(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", TINY)
    out = tmp_path / "c"
    assert run_cli(["compare", exp, "--out", out, "--quiet"], capsys)[0] == 0
    assert sorted(p.name for p in (out / "runs").iterdir()) == [
        "compositional", "conventional", "naive"]
    code, _, _ = run_cli(["compare", exp, "--out", out, "--overwrite", "--quiet",
                          "--controllers", "naive"], capsys)
    assert code == 0
    assert [p.name for p in (out / "runs").iterdir()] == ["naive"]
    assert (out / "report.html").is_file() and half_written(tmp_path) == []


def test_existing_output_is_not_touched_without_overwrite(tmp_path, capsys):  # CLEAN
    exp = write(tmp_path / "e.toml", TINY)
    out = tmp_path / "o"
    assert run_cli(["run", exp, "--out", out, "--quiet"], capsys)[0] == 0
    before = snapshot(out)
    code, _, err = run_cli(["run", exp, "--out", out], capsys)
    assert_refused(code, err, "not empty")
    assert snapshot(out) == before


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_file_modes_follow_the_umask(tmp_path, capsys, mask):
    exp = write(tmp_path / "e.toml", TINY.replace("report = false", "report = true"))
    old = os.umask(mask)
    try:
        assert run_cli(["run", exp, "--out", tmp_path / "o", "--quiet"], capsys)[0] == 0
    finally:
        os.umask(old)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "o").iterdir()}
    assert set(modes) >= {"config.toml", "metrics.json", "report.html", "trajectories.parquet",
                          "events.csv"}
    assert set(modes.values()) == {0o666 & ~mask}, modes


def test_out_with_spaces_and_unicode(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", TINY)
    out = tmp_path / "my runs" / "kör ning"
    assert run_cli(["run", exp, "--out", out, "--quiet"], capsys)[0] == 0
    assert (out / "metrics.json").is_file()


def test_sweep_file_modes_follow_the_umask(tmp_path, capsys):
    sweep = write(tmp_path / "s.toml", SWEEP)
    old = os.umask(0o027)
    try:
        code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o", "--quiet"], capsys)
    finally:
        os.umask(old)
    assert code == 0, err
    modes = {str(p.relative_to(tmp_path / "o")): stat.S_IMODE(p.stat().st_mode)
             for p in (tmp_path / "o").rglob("*") if p.is_file() and p.name != ".lock"}
    assert {"plan.json", "results.parquet"} <= set(modes)
    assert set(modes.values()) == {0o640}, modes
