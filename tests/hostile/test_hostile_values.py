"""Hostile values: seeds, sizes, speeds, distances, profiles, delays and names."""

from __future__ import annotations

import pytest
from hostile_helpers import TINY, assert_refused, run_cli, tiny, write

REFUSED = [
    # (id, experiment text, field named, words of the message)
    ("seed-negative", tiny(top="seed = -1"), "seed", "0..2147483647"),
    ("seed-above-2^32", tiny(top="seed = 4294967297"), "seed", "0..2147483647"),
    ("size-10^12", TINY.replace("size = 3", "size = 1000000000000"), "platoon.size",
     "at most 10,000,000"),
    ("size-26-digits", TINY.replace("size = 3", "size = 12345678901234567890123456"),
     "platoon.size", "at most"),
    ("leader-speed-1e300", tiny(leader="speed_mps = 1e300"), "leader.speed_mps",
     "at most 200"),
    ("spacing-1e300", tiny(platoon="spacing_m = 1e300"), "platoon.spacing_m", "at most"),
    ("length-1e6", tiny(platoon="length_m = 1e6"), "platoon.length_m", "at most 100"),
    ("initial-speed-huge", tiny(initial="speed_mps = 5000.0"), "initial.speed_mps",
     "at most 200"),
    ("leader-position-1e300", tiny(initial="leader_position_m = 1e300"),
     "initial.leader_position_m", "resolution"),
    ("step-to-negative", tiny(leader='profile = "step"\nstep_to_mps = -10.0\nstart_s = 0.5'),
     "leader.step_to_mps", ">= 0"),
    ("chirp-end-negative", tiny(leader='profile = "chirp"\nfrequency_end_hz = -1.0\n'
                                      'start_s = 0.0'), "leader.frequency_end_hz", "> 0"),
    ("amplitude-negative", tiny(leader="amplitude_mps = -1.0"), "leader.amplitude_mps",
     ">= 0"),
    ("start-negative", tiny(leader="start_s = -1.0"), "leader.start_s", ">= 0"),
    ("comms-delay-longer-than-run", tiny(comms="enabled = true\ndelay_s = 2.0"),
     "comms.delay_s", "not shorter than the run"),
    ("beacon-longer-than-run", tiny(comms="enabled = true\nbeacon_interval_s = 5.0"),
     "comms.beacon_interval_s", "not shorter than the run"),
    ("operator-delay-longer-than-run",
     tiny(**{"controller.L2": 'kind = "delayed"\ndelay_s = 3.0'}), "controller.L2.delay_s",
     "not shorter than the run"),
    ("comms-seed-negative", tiny(comms="seed = -3"), "comms.seed", ">= 0"),
    ("operator-seed-negative", tiny(**{"controller.L1": 'kind = "time-varying"\nseed = -1'}),
     "controller.L1.seed", ">= 0"),
    ("name-dotdot", TINY.replace('name = "tiny"', 'name = "../../x"'), "name", "no '..'"),
    ("name-empty", TINY.replace('name = "tiny"', 'name = ""'), "name", "not empty"),
    ("name-dot", TINY.replace('name = "tiny"', 'name = "."'), "name", "one file name"),
    ("name-slash", TINY.replace('name = "tiny"', 'name = "a/b"'), "name", "no '/'"),
    ("name-absolute", TINY.replace('name = "tiny"', 'name = "/etc"'), "name", "no '/'"),
    ("name-hidden", TINY.replace('name = "tiny"', 'name = ".hidden"'), "name",
     "starting with a letter"),
    # CLEAN before (must stay so)
    ("duration-negative", tiny(top="duration_s = -2.0").replace("duration_s = 1.0\n", ""),
     "duration_s", "must be > 0"),
    ("size-one", TINY.replace("size = 3", "size = 1"), "platoon.size", ">= 2"),
    ("nan", tiny(leader="speed_mps = nan"), "leader.speed_mps", "finite"),
    ("inf", tiny(platoon="spacing_m = inf"), "platoon.spacing_m", "finite"),
    ("wrong-type", TINY.replace("size = 3", 'size = "ten"'), "platoon.size",
     "expected an integer"),
    ("list-length", tiny(platoon="length_m = [4.0, 5.0]"), "platoon.length_m",
     "has 2 entries"),
]


@pytest.mark.parametrize(("text", "field", "words"), [r[1:] for r in REFUSED],
                         ids=[r[0] for r in REFUSED])
def test_nonsense_value_is_refused_before_anything_runs(tmp_path, capsys, text, field, words):
    exp = write(tmp_path / "e.toml", text)
    out = tmp_path / "runs-here"
    code, _, err = run_cli(["run", exp, "--out", out], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", words)
    assert not out.exists()


def test_unsafe_name_never_writes_outside_runs(tmp_path, capsys, monkeypatch):
    """Without --out the name is the directory: '../../x' must not escape runs/."""
    monkeypatch.chdir(tmp_path)
    exp = write(tmp_path / "deep" / "e.toml", TINY.replace('name = "tiny"', 'name = "../x"'))
    code, _, err = run_cli(["run", exp], capsys)
    assert_refused(code, err, "name: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["deep"]


def test_unicode_name_is_a_safe_file_name(tmp_path, capsys, monkeypatch):  # CLEAN before
    monkeypatch.chdir(tmp_path)
    exp = write(tmp_path / "e.toml", TINY.replace('name = "tiny"', 'name = "körning-1"'))
    code, _, _ = run_cli(["run", exp, "--quiet"], capsys)
    assert code == 0 and (tmp_path / "runs" / "körning-1" / "metrics.json").is_file()


def test_compare_refuses_an_unsafe_name(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp = write(tmp_path / "e.toml", TINY.replace('name = "tiny"', 'name = ".."'))
    code, _, err = run_cli(["compare", exp], capsys)
    assert_refused(code, err, "name: ")
    assert not (tmp_path / "runs").exists()
