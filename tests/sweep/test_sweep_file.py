"""Sweep files: expansion, run ids, seeds, and refusal of bad files (exit status 2)."""

from __future__ import annotations

import hashlib
import socket
import time

import pytest
from conftest import BASE, FOUR, write

from platoon.cli import main
from platoon.errors import InputError
from platoon.sweep import load_sweep, make_run_id, run_seed


def refused(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_grid_and_zip_expand_in_file_order(tmp_path):
    path = write(tmp_path, f"""repetitions = 2
{BASE}
[grid]
"controller.protocol" = ["compositional", "naive"]
platoon.size = [3, 5]
[zip]
"controller.L1.gain" = [1.0, 2.0]
"controller.L2.gain" = [1.0, 2.0]
""")
    sweep = load_sweep(path)
    assert sweep.fields == ("controller.protocol", "platoon.size", "controller.L1.gain",
                            "controller.L2.gain")
    assert len(sweep.runs) == 2 * 2 * 2 * 2
    first, last = sweep.runs[0], sweep.runs[-1]
    assert first.run_id == ("0000-protocol=compositional-size=3-L1.gain=1.0-L2.gain=1.0-rep=0")
    assert last.params == {"controller.protocol": "naive", "platoon.size": 5,
                           "controller.L1.gain": 2.0, "controller.L2.gain": 2.0}
    assert last.repetition == 1
    for run in sweep.runs:
        exp = run.experiment
        assert exp["controller"]["L1"]["gain"] == exp["controller"]["L2"]["gain"]
        assert exp["platoon"]["size"] == run.params["platoon.size"]
        assert exp["seed"] == run.seed
    seeds = [r.seed for r in sweep.runs]
    assert len(set(seeds)) == len(seeds)
    # the plan (and its fingerprint) does not depend on anything but the file
    assert load_sweep(path).fingerprint == sweep.fingerprint


def test_run_seed_is_a_stable_hash():
    params = {"controller.protocol": "naive", "platoon.size": 10}
    assert run_seed(params, 0, 0) == run_seed(dict(params), 0, 0)
    # the documented rule (not Python's randomised hash()), pinned by value
    text = '{"params":{"controller.protocol":"naive","platoon.size":10},"repetition":0,"seed":0}'
    expected = int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF
    assert run_seed(params, 0, 0) == expected == 1955254547
    assert run_seed(params, 1, 0) != run_seed(params, 0, 0)
    assert run_seed(params, 0, 1) != run_seed(params, 0, 0)
    assert make_run_id(7, params, 0) == "0007-protocol=naive-size=10-rep=0"
    tables = {"controller.L1.omega": [0.1] * 40, "sumo.extra_args": ["x" * 90]}
    assert make_run_id(3, tables, 1) == "0003-omega=hc656ef-extra_args=hf6b708-rep=1"
    long = {f"a{i}.name": "x" * 30 for i in range(5)}
    rid = make_run_id(3, long, 1)
    assert rid.startswith("0003-") and rid.endswith("-rep=1") and len(rid) == 19


def test_base_file_relative_to_the_sweep(tmp_path):
    (tmp_path / "exps").mkdir()
    (tmp_path / "exps" / "base.toml").write_text("duration_s = 1.0\nstep_s = 0.05\n")
    path = write(tmp_path, 'base_file = "exps/base.toml"\n[base]\nstep_s = 0.1\n'
                 '[grid]\n"platoon.size" = [3]\n', "s.toml")
    (run,) = load_sweep(path).runs
    assert run.experiment["duration_s"] == 1.0 and run.experiment["step_s"] == 0.1
    assert run.experiment["base_dir"] == str((tmp_path / "exps").resolve())


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        (f'repetitons = 2\n{BASE}\n[grid]\n"platoon.size" = [3]\n',
         ["repetitons", "did you mean 'repetitions'", "allowed keys"]),
        (f'{BASE}\nrepetitions = 2\n[grid]\n"platoon.size" = [3]\n',
         ["base.repetitions", "unknown key", "from [base]"]),
        (f'{BASE}\n[grid]\n"controller.protocl" = ["naive"]\n',
         ["grid.controller.protocl", "did you mean 'controller.protocol'", "allowed keys"]),
        (f"{BASE}\n[grid]\n", ["grid", "is empty"]),
        (f'{BASE}\n[grid]\n"platoon.size" = []\n', ["grid.platoon.size", "empty list"]),
        (f'{BASE}\n[zip]\n"platoon.size" = [3, 4]\n"controller.protocol" = ["naive"]\n',
         ["zip", "different lengths", "platoon.size has 2", "controller.protocol has 1"]),
        (f'{BASE}\n[grid]\n"controller.protocol" = ["naive", "bogus"]\n',
         ["grid.controller.protocol", "'bogus' is not allowed", "compositional",
          "a swept value", "run 0001-protocol=bogus-rep=0"]),
        (f'{BASE}\n[grid]\n"platoon.size" = [3, 1]\n',
         ["grid.platoon.size", "needs >= 2 vehicles"]),
        (f'{BASE}\n[grid]\n"platoon.size" = 3\n', ["grid.platoon.size", "expected a list"]),
        (f'{BASE}\n[grid]\n"platoon.size.x" = [3]\n', ["platoon.size.x", "not a table"]),
        (f'{BASE}\n[grid]\n"controller.L1" = [{{kind = "linear"}}]\n'
         '"controller.L1.gain" = [1.0]\n', ["overlap"]),
        ('base = "missing.toml"\n[grid]\n"platoon.size" = [3]\n', ["missing.toml", "not found"]),
        (BASE, ["nothing to sweep"]),
        (f'{BASE}\n[grid]\n"leader.speed_mps" = [20.0, nan]\n',
         ["grid.leader.speed_mps", "nan", "finite"]),
        (f'{BASE}\nseed = "x"\n[grid]\n"platoon.size" = [3]\n', ["base.seed", "integer"]),
    ],
)
def test_bad_sweep_files_are_refused(tmp_path, capsys, text, needles):
    path = write(tmp_path, text)
    err = refused(capsys, ["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    assert str(path) in err
    for needle in needles:
        assert needle in err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_schema_error_names_the_sweep_file(tmp_path):
    path = write(tmp_path, f'{BASE}\n[grid]\n"controller.L1.kind" = ["saturated"]\n')
    with pytest.raises(InputError) as info:
        load_sweep(path)
    assert str(path) in str(info.value) and "controller.L1.limit" in str(info.value)


def test_unreachable_scheduler_is_reported_quickly(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("platoon.sweep.driver.SCHEDULER_TIMEOUT_S", 2.0)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = write(tmp_path, FOUR)
    t0 = time.monotonic()
    err = refused(capsys, ["sweep", str(path), "--out", str(tmp_path / "out"), "--quiet",
                           "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 8
    assert "--scheduler" in err and "cannot reach the Dask scheduler" in err


def test_a_different_sweep_into_the_same_directory_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "something.txt").write_text("not a sweep")
    path = write(tmp_path, FOUR)
    err = refused(capsys, ["sweep", str(path), "--out", str(out), "--quiet"])
    assert "not a sweep directory" in err
    assert (out / "something.txt").read_text() == "not a sweep"


def test_bad_options_are_refused(tmp_path, capsys):
    path = write(tmp_path, FOUR)
    err = refused(capsys, ["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert "--workers" in err
    err = refused(capsys, ["sweep", str(path), "--out", str(tmp_path / "o"),
                           "--timeout-per-run", "-1"])
    assert "--timeout-per-run" in err


def test_table_values_zip_and_swept_seed_reach_the_results(tmp_path):
    from platoon.sweep import load_results, run_sweep

    path = write(tmp_path, f"""{BASE}
platoon.size = 3
[zip]
"controller.L1" = [{{kind = "linear"}}, {{kind = "saturated", limit = 0.5}}]
seed = [11, 12]
""")
    sweep = load_sweep(path)
    assert [r.seed for r in sweep.runs] == [11, 12]
    assert sweep.runs[1].experiment["controller"]["L1"]["limit"] == 0.5
    result = run_sweep(path, tmp_path / "out", workers=2, report=False)
    res = load_results(tmp_path / "out")
    assert result.counts == {"ok": 2}
    assert list(res["seed"]) == [11, 12]
    assert res["controller.L1"][1] == '{"kind":"saturated","limit":0.5}'
    bad = write(tmp_path, f'repetitions = 2\n{BASE}\n[grid]\nseed = [1, 2]\n', "bad.toml")
    with pytest.raises(InputError, match="seed is swept"):
        load_sweep(bad)
