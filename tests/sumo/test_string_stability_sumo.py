"""The string-stability classification is a property of the law, not of the plant: the same
experiment on SUMO and on the ideal plant gets the same verdicts and growth classes, and they
agree with the analytic frequency response."""

import copy

import numpy as np
import pytest

from platoon.analysis import classify_growth, run_metrics
from platoon.analysis.frequency import analytic_gamma
from platoon.config import experiment_from_dict, to_dict
from platoon.runner import simulate

OMEGA = 0.8556  # rad/s: where the conventional law's |Gamma| peaks (1.468)
EXP = {
    "name": "ss",
    "plant": "sumo",
    "duration_s": 60.0,
    "step_s": 0.05,
    "platoon": {"size": 7, "spacing_m": 20.0, "accel_max_mps2": 50.0,
                "decel_max_mps2": 50.0},
    "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 0.3,
               "frequency_hz": OMEGA / (2 * np.pi), "start_s": 0.0},
    "sumo": {"scenario": "highway"},
    "output": {"report": False},
}


@pytest.mark.parametrize("protocol", ["conventional", "compositional"])
def test_same_classification_on_sumo_and_ideal(tmp_path, protocol):
    found = {}
    for plant in ("sumo", "ideal"):
        d = copy.deepcopy(EXP)
        d["plant"] = plant
        d["controller"] = {"protocol": protocol}
        exp = experiment_from_dict(d)
        res = simulate(exp, tmp_path / plant)
        assert res.status == "ok"
        m = run_metrics(res.trajectories, to_dict(exp), res.events, discard_s=20.0)
        found[plant] = m["string_stability"]
    sumo, ideal = found["sumo"], found["ideal"]
    assert sumo["growth"]["class"] == ideal["growth"]["class"]
    assert sumo["strict_linf"] == ideal["strict_linf"] is False
    # steady-state pairwise ratios at the excitation frequency against the analytic |Gamma_i|
    gamma = np.abs(analytic_gamma(protocol, 7, np.array([OMEGA])))[1:, 0]
    for ss in (sumo, ideal):
        ratios = np.array([v["ratio_linf"] for v in ss["per_vehicle"][1:]], float)
        np.testing.assert_allclose(ratios, gamma, rtol=0.03)
    # the loop is LTI: the class is the analytic one, from |E_i/E_1| at the excitation
    # frequency on a long string (the conventional law x|Gamma| = 1.27 per vehicle; the
    # compositional one i |s+1|^-i, a hump at i = 3 that decays), the empirical one beside
    long = np.abs(analytic_gamma(protocol, 201, np.array([OMEGA])))[1:, 0]
    amp = np.r_[1.0, np.cumprod(long)]
    expected = "geometric" if protocol == "conventional" else "bounded"
    assert classify_growth(amp, floor_m=1e-12)["class"] == expected
    for ss in (sumo, ideal):
        assert ss["growth"]["basis"] == "analytic"
        assert ss["growth"]["class"] == expected
        assert ss["growth"]["analytic"]["peak_follower"] == int(np.argmax(amp)) + 1
    assert sumo["growth"]["empirical"]["class"] == ideal["growth"]["empirical"]["class"]
