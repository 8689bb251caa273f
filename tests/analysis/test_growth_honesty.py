"""The growth class says what it rests on: the analytic string structure where the loop is LTI
(with the empirical class beside it), otherwise the followers it was judged on, and
"indeterminate" where they cannot decide it; the analytic |Gamma| is withheld, with a reason,
where it does not describe the loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from platoon.analysis import classify_growth, run_metrics
from platoon.analysis.frequency import analytic_gamma, analytic_withheld
from platoon.analysis.growth import analytic_growth, undecided_reason


def synthetic(errors: np.ndarray, t: np.ndarray):
    """Trajectories whose spacing errors are ``errors[:, i-1]`` (5 m cars, 10 m gaps)."""
    import pandas as pd

    n = errors.shape[1] + 1
    pos = np.empty((t.size, n))
    pos[:, 0] = 20.0 * t
    for i in range(1, n):
        pos[:, i] = pos[:, i - 1] - 15.0 - errors[:, i - 1]
    gap = np.full_like(pos, np.nan)
    gap[:, 1:] = pos[:, :-1] - pos[:, 1:] - 5.0
    speed = np.gradient(pos, t, axis=0)
    accel = np.gradient(speed, t, axis=0)
    return pd.DataFrame({
        "time_s": np.repeat(t, n), "vehicle": np.tile(np.arange(n), t.size),
        "position_m": pos.ravel(), "speed_mps": speed.ravel(), "accel_mps2": accel.ravel(),
        "command_mps2": accel.ravel(), "gap_m": gap.ravel(),
        "spacing_error_m": (gap - 10.0).ravel(), "saturated": np.zeros(t.size * n, bool)})

T = np.arange(0.0, 200.0 + 1e-9, 0.05)
W0 = 2 * np.pi * 0.1


def highway_config(**controller) -> dict:
    """The shape of highway-sinusoid.toml: 8 cars, predecessor following, 0.1 Hz leader."""
    return {"name": "h", "plant": "ideal", "duration_s": 200.0, "step_s": 0.05,
            "platoon": {"size": 8},
            "leader": {"profile": "sinusoid", "frequency_hz": 0.1, "amplitude_mps": 0.5},
            "controller": {"protocol": "compositional", "topology": "predecessor",
                           "L1": {"kind": "linear"}, "L2": {"kind": "linear"}, **controller},
            "actuation": {"lag_s": 0.0}, "comms": {"enabled": False}}


def hump_errors(m: int = 7) -> np.ndarray:
    """Steady sinusoidal errors with peaks |E_i(j w0)| of the compositional law: i |s+1|^-i."""
    i = np.arange(1, m + 1)
    peaks = i * abs(1j * W0 + 1) ** (-i.astype(float))
    return np.sin(W0 * T)[:, None] * peaks[None, :]


def test_seven_followers_of_a_hump_cannot_decide_growth():
    peaks = np.abs(hump_errors()).max(axis=0)
    assert int(np.argmax(peaks)) + 1 == 6  # rises to follower 6, then falls
    fit = classify_growth(peaks)
    assert fit["class"] == "bounded"  # the fit alone: its tail has stopped growing
    why = undecided_reason(peaks, fit)
    assert why is not None and "follower 6" in why
    # the empirical SUMO run of highway-sinusoid: a fit that says "polynomial" of a hump
    sumo_like = peaks * (1 + 0.02 * np.arange(7))
    sumo_like[-1] = 0.985 * sumo_like[-2]
    fit = classify_growth(sumo_like)
    assert fit["class"] == "polynomial"
    assert "follower 6" in undecided_reason(sumo_like, fit)
    # a plateau over enough followers is bounded
    flat = [1, 2, 3, 3.01, 3.0, 3.0, 3.0, 3.0]
    assert undecided_reason(flat, classify_growth(flat)) is None
    # a genuinely growing string is decided
    grow = 1.3 ** np.arange(1, 8)
    assert undecided_reason(grow, classify_growth(grow)) is None
    # and three followers decide nothing
    assert "only 3" in undecided_reason(grow[:3], classify_growth(grow[:3]))


def test_lti_loop_is_classified_from_the_analytic_structure():
    m = run_metrics(synthetic(hump_errors(), T), highway_config())
    json.dumps(m.to_dict(), allow_nan=False)
    g = m["string_stability"]["growth"]
    assert g["basis"] == "analytic" and g["analytic_withheld"] == []
    # independent: |E_i/E_1| at w0 from analytic_gamma on 200 followers decays after i = 6
    long = np.abs(analytic_gamma("compositional", 201, np.array([W0])))[1:, 0]
    amp = np.r_[1.0, np.cumprod(long)]
    assert g["class"] == classify_growth(amp, floor_m=1e-12)["class"] == "bounded"
    assert g["analytic"]["peak_follower"] == int(np.argmax(amp)) + 1 == 6
    np.testing.assert_allclose(g["analytic"]["amplitudes"], amp[:7], rtol=1e-9)
    # the empirical class is shown beside it, and honest about the 7 followers
    assert g["empirical"]["class"] == "bounded"
    assert "follower 6" in g["undecided_reason"]
    assert "analytic" in g["label"] and "empirical over 7 followers: bounded" in g["label"]


def test_a_step_leader_is_judged_on_the_worst_case_over_frequency():
    cfg = highway_config()
    cfg["leader"] = {"profile": "step"}
    ana = analytic_growth(cfg, [])
    # compositional on a directed path: sup_w |E_i/E_1| = i (at w -> 0), linear growth
    assert ana["class"] == "polynomial" and ana["exponent"] == pytest.approx(1.0, abs=0.01)
    cfg["controller"]["protocol"] = "conventional"
    ana = analytic_growth(cfg, [])
    assert ana["class"] == "geometric"
    assert ana["ratio_per_vehicle"] == pytest.approx(1.468, abs=0.005)  # sup |Gamma|


@pytest.mark.parametrize(("change", "reason"), [
    ({"controller": {"L1": {"kind": "saturated", "limit": 1.0}}}, "L1 is saturated"),
    ({"controller": {"L2": {"kind": "time-varying"}}}, "time-varying graph"),
    ({"controller": {"order": 3, "L3": {"kind": "linear"}}, "actuation": {"lag_s": 0.5}},
     "controller.order = 3"),
    ({"comms": {"enabled": True, "delay_s": 0.1, "beacon_interval_s": 0.2}}, "beacon hold"),
    ({"comms": {"enabled": True, "loss": 0.1, "beacon_interval_s": 0.05}}, "loss"),
])
def test_not_lti_loops_withhold_the_analytic_model_and_say_why(change, reason):
    cfg = highway_config()
    for section, values in change.items():
        if section == "controller":
            cfg["controller"].update(values)
        else:
            cfg[section] = values
    why = analytic_withheld(cfg)
    assert any(reason in w for w in why), why
    m = run_metrics(synthetic(hump_errors(), T), cfg)
    g = m["string_stability"]["growth"]
    assert g["basis"] == "empirical" and g["analytic"] is None
    assert any(reason in w for w in g["analytic_withheld"])
    # the empirical verdict rests on 7 followers that show a hump: indeterminate
    assert g["class"] == "indeterminate" and g["empirical"]["class"] == "bounded"
    assert "empirical, 7 followers" in g["label"]


def test_saturation_that_acted_and_cut_ins_withhold_it_too():
    cfg = highway_config()
    assert analytic_withheld(cfg) == []
    assert "saturated 21 %" in analytic_withheld(cfg, saturated_time_share=0.21)[0]
    assert "cut-in" in analytic_withheld(cfg, cut_ins=2)[0]
    traj = synthetic(hump_errors(), T)
    traj.loc[(traj.vehicle == 3) & (traj.time_s < 20), "saturated"] = True
    g = run_metrics(traj, cfg)["string_stability"]["growth"]
    assert g["basis"] == "empirical"
    assert any("saturated" in w for w in g["analytic_withheld"])


def test_discard_s_judges_the_response_after_an_off_equilibrium_start():
    """Errors that start off equilibrium (decaying 2, 1, 0.5, ... m) and then carry a leader
    oscillation growing down the string: over the whole run the transient decides the strict
    verdict (ratios < 1), after discard_s the leader's disturbance does (ratios > 1)."""
    m = 5
    i = np.arange(1, m + 1)
    transient = np.exp(-T)[:, None] * (2.0 * 0.5 ** (i - 1))[None, :]
    steady = np.sin(W0 * T)[:, None] * (0.1 * 1.2 ** (i - 1))[None, :]
    errors = transient + steady
    cfg = {"name": "d", "initial": {"spacing_error_m": [0.0, 2.0, 1.0, 0.5, 0.25, 0.125]},
           "controller": {"protocol": "conventional"}}
    whole = run_metrics(synthetic(errors, T), cfg)["string_stability"]
    assert whole["window"]["starts_off_equilibrium"] is True
    assert "include the initial transient" in whole["window"]["text"]
    assert whole["strict_linf"] is True
    cfg["output"] = {"discard_s": 30.0}
    after = run_metrics(synthetic(errors, T), cfg)["string_stability"]
    assert after["discard_s"] == 30.0 and "t >= 30 s" in after["window"]["text"]
    assert after["strict_linf"] is False
    ratios = [v["ratio_linf"] for v in after["per_vehicle"][1:]]
    np.testing.assert_allclose(ratios, 1.2, rtol=1e-3)
    # an explicit argument wins over the configuration
    again = run_metrics(synthetic(errors, T), cfg, discard_s=0.0)["string_stability"]
    assert again["strict_linf"] is True


def test_discard_s_is_a_checked_experiment_field(tmp_path):
    from platoon.config import experiment_from_dict
    from platoon.errors import InputError
    from platoon.runner import simulate

    d = {"name": "w", "plant": "ideal", "duration_s": 20.0, "step_s": 0.05,
         "platoon": {"size": 4}, "initial": {"spacing_error_m": [0.0, 1.0, 0.0, 0.0]},
         "output": {"report": False, "discard_s": 10.0}}
    res = simulate(experiment_from_dict(d), tmp_path / "r")
    window = res.metrics["string_stability"]["window"]
    assert window["discard_s"] == 10.0 and window["starts_off_equilibrium"] is True
    d["output"]["discard_s"] = 20.0
    with pytest.raises(InputError, match="output.discard_s"):
        experiment_from_dict(d)
