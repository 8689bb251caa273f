"""Hostile sizes: runs that would hang or exhaust memory are refused by the resource
estimate (documented limits, ``--allow-large`` overrides)."""

from __future__ import annotations

import pytest
from hostile_helpers import TINY, assert_refused, run_cli, tiny, write

from platoon import preflight
from platoon.config import experiment_from_dict
from platoon.schema import read_toml


@pytest.mark.parametrize(("text", "field", "words"), [
    (TINY.replace("duration_s = 1.0", "duration_s = 1e12"), "duration_s", "vehicle-steps"),
    (TINY.replace("step_s = 0.1", "step_s = 1e-12"), "duration_s", "vehicle-steps"),
    (TINY.replace("size = 3", "size = 2000000"), "platoon.size", "of memory"),
    (TINY.replace("size = 3", "size = 10000").replace("report = false", "report = true"),
     "output.report", "report = false"),
    (TINY.replace("duration_s = 1.0", "duration_s = 300000.0")
     .replace("step_s = 0.1", "step_s = 1.0").replace("size = 3", "size = 1000"),
     "output.log_every", "raise output.log_every"),
], ids=["duration-1e12", "step-1e-12", "size-2e6", "size-1e4-report", "log-rows"])
def test_oversized_run_is_refused_quickly(tmp_path, capsys, monkeypatch, text, field, words):
    """Refused from the estimate, before anything is built or simulated (no plant made, no
    output directory)."""
    import platoon.runner

    def no_plant(*args, **kwargs):
        raise AssertionError("a plant was built for a run the estimate refuses")

    monkeypatch.setattr(platoon.runner, "make_plant", no_plant)
    exp = write(tmp_path / "e.toml", text)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", words, "--allow-large")
    assert not (tmp_path / "o").exists()


def test_compare_and_sweep_refuse_oversized_runs(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", TINY.replace("duration_s = 1.0", "duration_s = 1e12"))
    code, _, err = run_cli(["compare", exp, "--out", tmp_path / "c"], capsys)
    assert_refused(code, err, "vehicle-steps")
    sweep = write(tmp_path / "s.toml", 'base = "e.toml"\n[grid]\n"platoon.size" = [3, 4]\n')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "s"], capsys)
    assert_refused(code, err, str(sweep), "vehicle-steps", "run 0000")
    assert not (tmp_path / "c").exists() and not (tmp_path / "s").exists()


def test_allow_large_overrides_the_limits(tmp_path, capsys, monkeypatch):
    """With tiny limits the tiny run is 'large': refused, then run with --allow-large."""
    monkeypatch.setattr(preflight, "LIMITS", preflight.Limits(vehicle_steps=5))
    exp = write(tmp_path / "e.toml", TINY)
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "exceeds the limit of 5")
    code, _, _ = run_cli(["run", exp, "--out", tmp_path / "o", "--allow-large", "--quiet"],
                         capsys)
    assert code == 0 and (tmp_path / "o" / "metrics.json").is_file()


def test_estimate_scales_with_log_every(tmp_path):
    text = tiny(output="log_every = 10").replace("report = false", "report = false")
    data = read_toml(write(tmp_path / "e.toml", text))
    est = preflight.estimate(experiment_from_dict(data))
    assert est.vehicle_steps == pytest.approx(30) and est.logged_rows == pytest.approx(3)
    assert est.report_s == 0


def test_shipped_examples_are_within_the_limits():  # CLEAN: nothing shipped is refused
    from hostile_helpers import SCENARIOS

    from platoon.config import load_experiment

    for path in sorted((SCENARIOS / "experiments").glob("*.toml")):
        preflight.check_resources(load_experiment(path), str(path))


@pytest.mark.parametrize("duration", ["1e12", "nan", "inf", "-1"])
def test_paper_duration(tmp_path, capsys, duration):
    code, _, err = run_cli(["paper", "saturated", f"--duration={duration}", "--out",
                            tmp_path / "p"], capsys)
    assert_refused(code, err, "<paper saturated>", "duration_s: ")
    assert not (tmp_path / "p").exists()
