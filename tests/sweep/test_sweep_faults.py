"""Isolation: a run that aborts its process and one that hangs are recorded; the rest finish.

Faults are injected from the tests (``faults/sitecustomize.py`` on the children's PYTHONPATH,
driven by ``PLATOON_TEST_FAULT``); the production code has no fault hook.
"""

from __future__ import annotations

import json

import pandas as pd
from conftest import FAULT_ENV, FOUR, inject_faults, write

from platoon.cli import main
from platoon.sweep import RESULT, load_results, load_sweep

ABORT = "0001-protocol=compositional-size=4-rep=0"
HANG = "0002-protocol=conventional-size=3-rep=0"


def _stamps(out):
    return {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob(f"*/{RESULT}")}


def test_abort_and_hang_are_isolated_then_retried(tmp_path, monkeypatch, capsys):
    path = write(tmp_path, FOUR)
    out = tmp_path / "out"
    argv = ["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet"]
    inject_faults(monkeypatch, f"abort:{ABORT},hang:{HANG}")
    assert main([*argv, "--timeout-per-run", "6"]) == 1  # some runs failed
    res = load_results(out).set_index("run_id")
    assert len(res) == 4
    assert res.loc[ABORT, "status"] == "crashed"
    assert "SIGABRT" in res.loc[ABORT, "error"]
    assert "test fault 'abort' injected" in res.loc[ABORT, "stderr_tail"]
    assert res.loc[HANG, "status"] == "timeout"
    assert "test fault 'hang' injected" in res.loc[HANG, "stderr_tail"]
    others = res.drop(index=[ABORT, HANG])
    assert (others["status"] == "ok").all()
    assert others["metrics.string_stability.max_peak_abs_error_m"].notna().all()
    # the parameters and seed of a broken run are recorded like any other
    plan = {r.run_id: r for r in load_sweep(path).runs}
    assert res.loc[ABORT, "seed"] == plan[ABORT].seed
    assert res.loc[ABORT, "platoon.size"] == 4
    assert res.loc[ABORT, "controller.protocol"] == "compositional"
    record = json.loads((out / "runs" / ABORT / RESULT).read_text())
    assert record["status"] == "crashed" and record["params"]["platoon.size"] == 4
    assert (out / "report.html").is_file()

    # rerun without --retry-failed: nothing to do
    monkeypatch.delenv(FAULT_ENV)
    before = _stamps(out)
    assert main(argv) == 1
    assert _stamps(out) == before

    # --retry-failed redoes exactly the failed ones
    assert main([*argv, "--retry-failed"]) == 0
    after = _stamps(out)
    changed = {k for k in after if after[k] != before[k]}
    assert changed == {ABORT, HANG}
    res2 = load_results(out).set_index("run_id")
    assert (res2["status"] == "ok").all()
    pd.testing.assert_frame_equal(
        res2.drop(index=[ABORT, HANG]).drop(columns=["wall_time_s"]),
        res.drop(index=[ABORT, HANG]).drop(columns=["wall_time_s"]),
    )


def test_a_failing_run_is_recorded_with_its_error(tmp_path, monkeypatch):
    from platoon.sweep import run_sweep

    text = FOUR.replace('"platoon.size" = [3, 4]', '"platoon.size" = [3]')
    path = write(tmp_path, text)
    fail = "0000-protocol=compositional-size=3-rep=0"
    inject_faults(monkeypatch, f"fail:{fail},exit:0001-protocol=conventional-size=3-rep=0")
    result = run_sweep(path, tmp_path / "out", workers=2, report=False)
    res = result.results.set_index("run_id")
    assert res.loc[fail, "status"] == "failed"
    assert res.loc[fail, "error"] == f"RuntimeError: test fault injected into {fail}"
    assert "Traceback" in res.loc[fail, "stderr_tail"]
    other = res.loc["0001-protocol=conventional-size=3-rep=0"]
    assert other["status"] == "crashed" and other["returncode"] == 3
    assert result.failed == 2 and result.ran == 2


SUMO_TWO = """
name = "sumo-two"
[base]
plant = "sumo"
duration_s = 2.0
step_s = 0.1
platoon.size = 3
output.report = false
sumo.scenario = "highway"
sumo.extra_args = ["--verbose"]
[grid]
"controller.protocol" = ["compositional", "naive"]
"""


def test_a_sumo_run_that_aborts_keeps_sumos_own_output_in_its_record(tmp_path, monkeypatch):
    """SUMO's output goes to the run's sumo.log (a hidden temporary name until the run ends
    cleanly); when the child dies, its record still quotes what SUMO said."""
    path = write(tmp_path, SUMO_TWO)
    out = tmp_path / "out"
    run_id = "0000-protocol=compositional-rep=0"
    inject_faults(monkeypatch, f"abort:{run_id}")
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 1
    res = load_results(out).set_index("run_id")
    assert res.loc[run_id, "status"] == "crashed"
    tail = res.loc[run_id, "stderr_tail"]
    assert "[SUMO's output, .sumo.log.tmp]" in tail and "Loading net-file" in tail, tail
    assert res.drop(index=[run_id])["status"].eq("ok").all()
