"""Divergence is a status: a law that blows up stops the run at the step it happened, the
headline says so, and metrics.json stays strict JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hostile_helpers import TINY, run_cli, tiny, write

from platoon.divergence import divergence
from platoon.rundir import strict_json


def strict_load(path):
    def refuse(name):
        raise AssertionError(f"{name} in {path}: not strict JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def huge_gains(protocol: str, gain: str, report: bool = False) -> str:
    text = tiny(controller=f'protocol = "{protocol}"',
                **{"controller.L1": f"gain = {gain}", "controller.L2": f"gain = {gain}"})
    return text.replace("report = false", f"report = {'true' if report else 'false'}")


@pytest.mark.parametrize(("protocol", "gain", "reason"), [
    ("conventional", "1e150", "|command|"),
    ("naive", "1e200", "command is inf"),
    ("compositional", "1e200", "command is"),
], ids=["runaway-command", "inf-command", "compositional-inf"])
def test_diverging_law_stops_with_status_diverged(tmp_path, capsys, protocol, gain, reason):
    exp = write(tmp_path / "e.toml", huge_gains(protocol, gain, report=True))
    out = tmp_path / "o"
    code, stdout, _ = run_cli(["run", exp, "--out", out], capsys)
    assert code == 0
    assert "status diverged" in stdout and "the law diverged" in stdout
    m = strict_load(out / "metrics.json")
    assert m["status"] == "diverged" and reason in m["diverged"]["reason"]
    t = m["diverged"]["time_s"]
    traj = pd.read_parquet(out / "trajectories.parquet")
    assert traj["time_s"].max() == pytest.approx(t)  # stopped at that step, not later
    assert traj["time_s"].max() < 1.0 - 0.1
    events = pd.read_csv(out / "events.csv")
    assert (events["kind"] == "diverged").sum() == 1
    html = (out / "report.html").read_text()
    assert "the law diverged at t =" in html and "strictly L2 string stable" not in html


def test_sane_law_is_not_diverged(tmp_path, capsys):  # CLEAN: a good run stays ok
    exp = write(tmp_path / "e.toml", TINY)
    code, stdout, _ = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert code == 0 and "status ok" in stdout
    assert "diverged" not in strict_load(tmp_path / "o" / "metrics.json")


def test_paper_unbounded_growth_still_runs_to_the_end(tmp_path, capsys):
    """Unconstrained accelerations and an exploding conventional law (the paper's
    time-varying case) are mathematics, not divergence of the numbers."""
    code, _, _ = run_cli(["paper", "time-varying", "--duration", "40", "--out",
                          tmp_path / "p", "--quiet"], capsys)
    assert code == 0
    for m in (tmp_path / "p" / "runs").glob("*/metrics.json"):
        assert strict_load(m)["status"] == "ok"


def test_compare_groups_diverged_runs(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", huge_gains("naive", "1e200"))
    code, _, _ = run_cli(["compare", exp, "--out", tmp_path / "c", "--quiet",
                          "--controllers", "naive,conventional"], capsys)
    assert code == 0
    html = (tmp_path / "c" / "report.html").read_text()
    assert "diverged (run stopped, no verdict) under naive" in html


def test_sweep_records_diverged(tmp_path, capsys):
    sweep = write(tmp_path / "s.toml", 'name = "d"\n[base]\nduration_s = 1.0\nstep_s = 0.1\n'
                  'output.report = false\ncontroller.protocol = "naive"\n'
                  '[grid]\n"controller.L1.gain" = [1.0, 1e200]\n'
                  '"controller.L2.gain" = [1e200]\n')
    code, _, err = run_cli(["sweep", sweep, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0, err
    res = pd.read_parquet(tmp_path / "o" / "results.parquet")
    assert set(res["status"]) == {"diverged"}


@pytest.mark.parametrize(("x", "v", "u", "e", "words"), [
    ([0.0, np.nan], [1.0, 1.0], [0.0, 0.0], None, "position is nan"),
    ([0.0, -1.0], [1.0, np.inf], [0.0, 0.0], None, "speed is inf"),
    ([0.0, -1.0], [1.0, 2e10], [0.0, 0.0], None, "|speed|"),
    ([0.0, -1.0], [1.0, 1.0], [0.0, -np.inf], None, "command is -inf"),
    ([0.0, -1.0], [1.0, 1.0], [0.0, 0.0], [np.nan, 5e12], "|spacing error|"),
], ids=["nan-position", "inf-speed", "runaway-speed", "inf-command", "runaway-error"])
def test_divergence_guard_names_the_reason(x, v, u, e, words):
    found = divergence(2.0, np.array(x), np.array(v), np.array(u),
                       None if e is None else np.array(e))
    assert found is not None and found.vehicle == 1 and words in found.reason


@pytest.mark.parametrize("case", ["leader-nan-command", "unknown-gap", "fine"])
def test_divergence_guard_ignores_what_is_no_sign(case):
    u = np.array([np.nan if case == "leader-nan-command" else 0.5, 0.1])
    e = np.array([np.nan, np.nan if case == "unknown-gap" else 0.3])
    assert divergence(0.0, np.array([0.0, -15.0]), np.array([20.0, 20.0]), u, e) is None


def _oracle(x, v, u, e) -> bool:
    """Diverged? Written from the documented rule, independently of the guard's code."""
    from platoon.divergence import RUNAWAY_COMMAND_MPS2, RUNAWAY_ERROR_M, RUNAWAY_SPEED_MPS

    bad = not all(math.isfinite(p) for p in x)
    bad |= any(not math.isfinite(s) or abs(s) > RUNAWAY_SPEED_MPS for s in v)
    bad |= any(not math.isfinite(c) or abs(c) > RUNAWAY_COMMAND_MPS2 for c in u[1:])
    if e is not None:
        bad |= any(math.isfinite(d) and abs(d) > RUNAWAY_ERROR_M for d in e)
    return bad


@pytest.mark.parametrize("n", [1, 2, 10, 100, 5000])  # 5000: the large-N path
def test_divergence_fast_path_agrees_with_the_rule_at_the_limits(n):
    """The per-step fast path (sums of squares) may only ever say "fine" when the rule
    says so, and the guard as a whole must agree with the rule everywhere: values just
    below, at and above each limit, NaN, +-inf, huge-but-finite positions, leader
    entries, in random mixtures."""
    from platoon.divergence import RUNAWAY_COMMAND_MPS2, RUNAWAY_ERROR_M, RUNAWAY_SPEED_MPS

    rng = np.random.default_rng(n)
    up = np.nextafter

    def pool(limit):
        return np.array([0.0, -0.0, 1.0, -3.5, limit, -limit, up(limit, np.inf),
                         -up(limit, np.inf), up(limit, 0), limit / 2, 0.9 * limit,
                         np.nan, np.inf, -np.inf, 1e300, -1e300])

    speeds, cmds, errs = (pool(RUNAWAY_SPEED_MPS), pool(RUNAWAY_COMMAND_MPS2),
                          pool(RUNAWAY_ERROR_M))
    positions = np.array([0.0, -8.0, 1e4, -1e12, 1e154, 1e300, np.nan, np.inf, -np.inf])
    tame = 0
    for trial in range(3000):
        # mostly tame arrays with a few entries drawn from the pools (so both paths run)
        k = rng.integers(0, 3)
        x = -8.0 * np.arange(n)
        v = np.full(n, 20.0)
        u = rng.normal(0.0, 1.0, n)
        e = np.r_[np.nan, rng.normal(0.0, 1.0, n - 1)]
        for arr, src in ((x, positions), (v, speeds), (u, cmds), (e, errs)):
            idx = rng.integers(0, n, k)
            arr[idx] = rng.choice(src, k)
        e_arg = None if trial % 7 == 0 else e
        want = _oracle(x, v, u, e_arg)
        got = divergence(0.0, x, v, u, e_arg)
        assert (got is not None) == want, (x, v, u, e_arg, got)
        tame += not want
    assert 300 < tame < 2900  # both outcomes were exercised


def test_strict_json_replaces_every_non_finite_number():
    data = {"a": math.inf, "b": [np.float64("nan"), 1.0], "c": {"d": -math.inf},
            "e": np.array([1.0, np.inf])}
    assert strict_json(data) == {"a": None, "b": [None, 1.0], "c": {"d": None},
                                 "e": [1.0, None]}
    json.dumps(strict_json(data), allow_nan=False)
