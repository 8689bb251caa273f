"""Bad input to ``platoon map``: exit 2, one line naming the option, the key and what is
allowed, and nothing written — or, for an axis that makes some points invalid, those points
recorded as invalid with the reason while the rest of the map runs."""

from __future__ import annotations

import pandas as pd
import pytest
from hostile_helpers import assert_refused, run_cli, tiny, write

X = "platoon.spacing_m=5:10:2"
Y = "actuation.lag_s=0.1:0.2:2"


@pytest.mark.parametrize(("x", "y", "extra", "fragments"), [
    ("platoon.headwy_s=0.1:1:3", Y, [], ("--x", "did you mean 'platoon.headway_s'")),
    (X, "actuation.lag_s=0.1:0.5:1", [], ("--y actuation.lag_s", "N = 1 is not allowed",
                                          "N >= 2")),
    (X, "actuation.lag_s=0.1:0.5:x", [], ("--y actuation.lag_s", "must be an integer >= 2")),
    (X, "actuation.lag_s=0.0:0.5:4:log", [], ("log range needs START and STOP > 0",)),
    (X, "actuation.lag_s=0.2:0.2:4", [], ("START = STOP",)),
    (X, "actuation.lag_s=0.1:inf:4", [], ("must be finite",)),
    (X, "actuation.lag_s=[]", [], ("empty list",)),
    (X, "actuation.lag_s=[0.1, 0.1]", [], ("repeats a value",)),
    (X, "actuation.lag_s", [], ("is not KEY=START:STOP:N",)),
    ("name=[a, b]", Y, [], ("'name' cannot vary per point",)),
    ("platoon.ids=[a, b]", Y, [], ("cannot vary per point",)),
    ("controller.L1=0.1:1:3", Y, [], ("is a table, not a value", "controller.L1.gain")),
    (X, "platoon.spacing_m=1:2:3", [], ("overlap",)),
    (X, Y, ["--controllers", "acc,bogus"], ("--controllers", "unknown controller 'bogus'")),
    (X, Y, ["--controllers", ","], ("--controllers", "names no controller")),
    (X, Y, ["--workers", "0"], ("--workers", "must be >= 1")),
])
def test_bad_axes_are_refused_in_one_line(tmp_path, capsys, x, y, extra, fragments):
    exp = write(tmp_path / "exp.toml", tiny())
    out = tmp_path / "map"
    code, _, err = run_cli(["map", exp, "--x", x, "--y", y, "--out", out, "--quiet", *extra],
                           capsys)
    assert_refused(code, err, *fragments)
    assert not out.exists()


def test_a_bad_experiment_is_refused_before_any_point(tmp_path, capsys):
    exp = write(tmp_path / "exp.toml", tiny(platoon="headway_s = -1"))
    code, _, err = run_cli(["map", exp, "--x", X, "--y", Y, "--out", tmp_path / "m"], capsys)
    assert_refused(code, err, "platoon.headway_s", "-1")


@pytest.mark.extended  # the default suite has invalid points in tests/maps/test_map_cli.py
def test_an_axis_that_makes_some_points_invalid_runs_the_others(tmp_path, capsys):
    """A V2V delay that is not a multiple of the step, and a lag that order 3 cannot take:
    those points are invalid, with the experiment's own reason; the others run."""
    exp = write(tmp_path / "exp.toml", tiny(comms="enabled = true"))
    out = tmp_path / "map"
    code, _, err = run_cli(["map", exp, "--x", "comms.delay_s=[0.0, 0.1, 0.15]",
                            "--y", "controller.L1.gain=[0.5, 1.0]", "--out", out, "--quiet",
                            "--workers", "1"], capsys)
    assert code == 0, err
    res = pd.read_parquet(out / "results.parquet")
    bad = res[res["status"] == "invalid"]
    assert sorted(bad["comms.delay_s"]) == [0.15, 0.15]
    assert bad["error"].str.contains("comms.delay_s: 0.15 is not a multiple of step_s").all()
    assert (res[res["comms.delay_s"] < 0.15]["status"] == "ok").all()
