"""What today's suite let through (issue 21), each tried by breaking the code on purpose:
time to collision counted on opening gaps; an unknown key inside ``[comms]``; a NaN written
into ``metrics.json`` as ``NaN``; ``run_experiment(overrides=...)`` with dotted keys; a
comparison at ``--matched-spacing``."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hostile_helpers import assert_refused, run_cli, tiny, write

import platoon
from platoon.analysis.metrics import run_metrics
from platoon.config import (
    PROTOCOL_NAMES,
    experiment_from_dict,
    read_experiment_data,
    spacing_policy,
    variant_data,
)
from platoon.errors import InputError
from platoon.rundir import write_json


def _two_cars(gap: np.ndarray, v_lead: np.ndarray, v_follow: np.ndarray) -> pd.DataFrame:
    t = np.arange(gap.size) * 0.1
    rows = []
    for k, tk in enumerate(t):
        rows.append((tk, 0, 100.0 + k, v_lead[k], 0.0, 0.0, np.nan, np.nan))
        rows.append((tk, 1, 95.0 - gap[k], v_follow[k], 0.0, 0.0, gap[k], gap[k] - 10.0))
    return pd.DataFrame(rows, columns=["time_s", "vehicle", "position_m", "speed_mps",
                                       "accel_mps2", "command_mps2", "gap_m",
                                       "spacing_error_m"])


def test_time_to_collision_counts_closing_gaps_only():
    """A follower slower than its predecessor (the gap opens) is on no collision course:
    a TTC from |relative speed| would say 2 s here."""
    cfg = {"platoon": {"size": 2}}
    opening = _two_cars(np.full(50, 4.0), np.full(50, 22.0), np.full(50, 20.0))
    m = run_metrics(opening, cfg)
    assert m.safety.min_ttc_s is None and m.safety.time_exposed_ttc_s == 0.0
    closing = _two_cars(np.full(50, 4.0), np.full(50, 20.0), np.full(50, 22.0))
    m = run_metrics(closing, cfg)
    assert m.safety.min_ttc_s == pytest.approx(4.0 / 2.0)
    # below the 3 s threshold at every sample: exposed 49 intervals of 0.1 s, one follower
    assert m.safety.time_exposed_ttc_s == pytest.approx(4.9)


def test_an_unknown_key_inside_comms_is_refused(tmp_path, capsys):
    f = write(tmp_path / "e.toml", tiny(comms="enabled = true\nbeacon_intervall_s = 0.1"))
    code, _, err = run_cli(["run", f, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(f), "comms.beacon_intervall_s: unknown key (did you mean "
                   "'beacon_interval_s'?)")
    assert not (tmp_path / "o").exists()


def test_a_nan_is_written_into_metrics_json_as_null(tmp_path):
    """A figure that is not a number (a diverged run's) is JSON's null, never NaN."""
    path = tmp_path / "metrics.json"
    write_json(path, {"a": float("nan"), "b": [1.0, float("inf")],
                      "c": {"d": np.float64("nan"), "e": np.array([np.nan, 2.0])}})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": None, "e": [None, 2.0]}}
    # and in a real record: a run whose only follower never has an error reads null
    res = platoon.run_experiment(write(tmp_path / "x.toml", tiny()), tmp_path / "run")
    record = json.loads((res.path / "metrics.json").read_text(),
                        parse_constant=lambda c: pytest.fail(f"{c} in metrics.json"))
    assert record["string_stability"]["per_vehicle"][0]["ratio_l2"] is None


def test_run_experiment_overrides_take_dotted_keys_and_are_validated(tmp_path):
    f = write(tmp_path / "x.toml", tiny())
    res = platoon.run_experiment(f, tmp_path / "a", overrides={"platoon.size": 4,
                                                               "controller.topology":
                                                               "bidirectional"})
    exp = res.experiment
    assert exp.platoon.size == 4 and exp.controller.topology == "bidirectional"
    with pytest.raises(InputError, match=r"controller\.topolgy: unknown key \(did you mean "
                                         r"'topology'\?\)"):
        platoon.run_experiment(f, tmp_path / "b", overrides={"controller.topolgy": "x"})
    with pytest.raises(InputError, match=r"overrides: 'a\.\.b' is not a field name"):
        platoon.run_experiment(f, tmp_path / "c", overrides={"a..b": 1})
    with pytest.raises(InputError, match=r"overrides: 'platoon' is set to a value and "):
        platoon.run_experiment(f, tmp_path / "d", overrides={"platoon": 5, "platoon.size": 3})
    with pytest.raises(InputError, match="overrides: 1 is not a field name"):
        platoon.run_experiment(f, tmp_path / "e", overrides={1: 2})


def test_matched_spacing_gives_every_controller_the_same_gap_at_cruise(tmp_path):
    """--matched-spacing GAP: the desired gap at the cruise speed equals GAP for every
    controller to 1e-9 m, and a platoon starting in formation keeps it (ideal plant)."""
    from platoon.scenarios import find_scenarios_dir

    brake = find_scenarios_dir() / "experiments" / "brake-peers.toml"
    data = read_experiment_data(brake, {"platoon": {"matched_spacing_m": 24.0}})
    speed = 33.33
    for p in (*PROTOCOL_NAMES, "compositional-3"):
        if p == "cc-consensus":  # its gains and 0.8 s headway are built in: refused
            with pytest.raises(InputError, match="built-in gains"):
                from platoon.sumo.setup import native_controller

                native_controller(experiment_from_dict(variant_data(data, p)))
            continue
        exp = experiment_from_dict(variant_data(data, p))
        g, h = spacing_policy(exp)
        gap = g[1:] + h[1:] * speed
        assert np.all(np.abs(gap - 24.0) <= 1e-9), (p, gap)
    for p in ("compositional", "acc", "ploeg-cacc", "path-cacc", "consensus"):
        d = variant_data(data, p)
        d.update(plant="ideal", duration_s=10.0, leader={"profile": "constant",
                                                          "speed_mps": speed})
        d["ideal"] = {"integrator": "zoh"}
        d["output"] = {"report": False}
        res = platoon.run_experiment(experiment_from_dict(d), tmp_path / p)
        traj = res.trajectories
        gaps = traj[traj.vehicle > 0]["gap_m"].to_numpy()
        assert np.max(np.abs(gaps - 24.0)) <= 1e-9, p
    with pytest.raises(InputError, match="platoon.matched_spacing_m: 1.0 m is not above the "
                                         "standstill gap"):
        experiment_from_dict(variant_data(read_experiment_data(
            brake, {"platoon": {"matched_spacing_m": 1.0}}), "acc"))
    assert math.isclose(experiment_from_dict(variant_data(data, "acc")).platoon.headway_s[1],
                        (24.0 - 2.0) / speed)


GOOD_CUT_INS = ("cut_in,member,start_s,end_s,length_m,time_s,speed_mps,gap_m\n"
                "0,platoon.2,1.0,2.0,4.5,1.0,20.0,8.0\n0,platoon.2,1.0,2.0,4.5,1.1,20.0,7.9\n")


@pytest.mark.parametrize(("name", "text", "words"), [
    ("missing-column", GOOD_CUT_INS.replace(",gap_m", "").replace(",8.0\n", "\n")
     .replace(",7.9\n", "\n"), "missing column(s) gap_m"),
    ("nan", GOOD_CUT_INS.replace("20.0,8.0", "nan,8.0"), "column speed_mps, data row 1"),
    ("leader", GOOD_CUT_INS.replace("platoon.2", "platoon.0"), "'platoon.0' is not a "
     "follower of the platoon"),
    ("negative-gap", GOOD_CUT_INS.replace(",8.0\n", ",-1.0\n"), "gap_m -1.0 at arrival"),
    ("backwards", GOOD_CUT_INS.replace("1.1,20.0", "0.9,20.0"), "time_s must increase"),
    ("empty", "", "is empty"),
])
def test_a_bad_recorded_cut_ins_file_is_refused(tmp_path, capsys, name, text, words):
    cuts = write(tmp_path / "cut_ins.csv", text)
    f = write(tmp_path / "e.toml", tiny(top='plant = "sumo"', sumo=f'cut_ins = "{cuts}"'))
    code, _, err = run_cli(["run", f, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(cuts), "sumo.cut_ins: ", words)
    assert not (tmp_path / "o").exists()
