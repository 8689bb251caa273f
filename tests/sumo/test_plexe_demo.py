"""plexe-brake.toml through the tool against Plexe's brakedemo.py itself, transcribed as its
libsumo calls with none of the tool in between (plexe_brakedemo.py): its leader a CC car
with ACC and a fixed acceleration, its own communicate() every ten steps.  Both the Python
PATH CACC and its CC twin must give the demo's per-follower peak errors and minimum gap; with
Ploeg's CACC, the same first collision."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from plexe_brakedemo import run
from twin_grid import DEMOS

from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol

FILE = str(DEMOS["brake"])
plexe_demo = lru_cache(run)  # one demo run per controller for the module


def tool(tmp_path, name):
    exp = with_protocol(load_experiment(FILE, {"output": {"report": False}}), name, FILE)
    res = simulate(exp, tmp_path / name, file=FILE)
    f = res.trajectories[res.trajectories.vehicle > 0]
    peaks = f.groupby("vehicle").spacing_error_m.apply(lambda e: e.abs().max()).to_numpy()
    return res, peaks, float(f.gap_m.min())


def close(a, b):
    return np.all(np.abs(np.asarray(a) - np.asarray(b)) <= np.maximum(0.05, 0.05 * np.abs(b)))


@pytest.mark.parametrize("name", ["path-cacc", "cc-path-cacc"])
def test_path_stops_as_in_plexes_demo(tmp_path, name):
    demo = plexe_demo("CACC")
    assert demo["first_collision"] is None and demo["min_gap"] > 3.0  # the demo's behaviour
    res, peaks, gap = tool(tmp_path, name)
    assert res.status == "ok"
    assert close(peaks, demo["peaks"]), (peaks, demo["peaks"])
    assert abs(gap - demo["min_gap"]) <= 0.05 * demo["min_gap"], (gap, demo["min_gap"])
    assert abs(gap - demo["min_radar_v01"]) < 0.05  # the demo's "Min dist" is follower 1's


def test_ploeg_collides_as_in_plexes_demo_with_ploeg(tmp_path):
    demo = plexe_demo("PLOEG")
    who, at, _ = demo["first_collision"]
    res, peaks, _ = tool(tmp_path, "ploeg-cacc")
    col = res.events[res.events.kind == "collision"]
    assert res.status == "collision" and col.vehicle.iloc[0] == who.replace("v.0.", "platoon.")
    assert abs(col.time_s.iloc[0] - at) <= 0.02, (col.time_s.iloc[0], at)
    assert close(peaks, demo["peaks_to_collision"]), (peaks, demo["peaks_to_collision"])
