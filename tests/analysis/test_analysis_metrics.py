"""run_metrics on runs whose answer is known: synthetic errors and independent LTI simulations."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from platoon.analysis import classify_growth, load_run, run_metrics

LENGTH_M, SPACING_M = 5.0, 10.0


def synthetic(errors: np.ndarray, t: np.ndarray, **extra) -> pd.DataFrame:
    """Trajectories whose spacing errors are ``errors[:, i-1]`` (followers i = 1..N-1)."""
    n = errors.shape[1] + 1
    lead = 20.0 * t
    pos = np.empty((t.size, n))
    pos[:, 0] = lead
    for i in range(1, n):
        pos[:, i] = pos[:, i - 1] - LENGTH_M - SPACING_M - errors[:, i - 1]
    gap = np.full_like(pos, np.nan)
    gap[:, 1:] = pos[:, :-1] - pos[:, 1:] - LENGTH_M
    speed = np.gradient(pos, t, axis=0)
    accel = np.gradient(speed, t, axis=0)
    cols = {
        "time_s": np.repeat(t, n),
        "vehicle": np.tile(np.arange(n), t.size),
        "position_m": pos.ravel(),
        "speed_mps": speed.ravel(),
        "accel_mps2": accel.ravel(),
        "command_mps2": accel.ravel(),
        "gap_m": gap.ravel(),
        "spacing_error_m": (gap - SPACING_M).ravel(),
        "saturated": np.zeros(t.size * n, dtype=bool),
    }
    cols.update({k: np.broadcast_to(v, (t.size, n)).ravel() for k, v in extra.items()})
    return pd.DataFrame(cols)


T = np.arange(0.0, 200.0 + 1e-9, 0.05)
SIN = np.sin(2 * np.pi * 0.1 * T)  # 20 whole periods
# synthetic errors come from no loop: a saturated operator keeps the analytic model out, so
# the class under test is the empirical one
CONFIG = {"name": "synthetic", "controller": {"protocol": "conventional",
                                             "L1": {"kind": "saturated", "limit": 1e3}}}


def metrics_of(errors, **kw):
    m = run_metrics(synthetic(errors, T), CONFIG, **kw)
    json.dumps(m.to_dict(), allow_nan=False)  # JSON-serialisable, no NaN
    return m["string_stability"]


def test_norms_of_a_sinusoid_match_closed_form():
    ss = metrics_of(np.column_stack([0.5 * SIN, 0.25 * SIN]))
    v1, v2 = ss["per_vehicle"]
    assert v1["peak_abs_error_m"] == pytest.approx(0.5, rel=1e-9)
    assert v1["l2_error_m_sqrt_s"] == pytest.approx(0.5 * math.sqrt(200 / 2), rel=1e-6)
    assert v1["rms_error_m"] == pytest.approx(0.5 / math.sqrt(2), rel=1e-6)
    assert v2["ratio_l2"] == pytest.approx(0.5, rel=1e-6)
    assert v2["ratio_linf"] == pytest.approx(0.5, rel=1e-9)
    assert ss["strict_l2"] is True and ss["strict_linf"] is True


@pytest.mark.parametrize("r", [1.3, 1.05, 1.468])
def test_geometric_errors_are_classified_geometric_with_their_ratio(r):
    i = np.arange(1, 9)
    ss = metrics_of(0.1 * r**i * SIN[:, None])
    g = ss["growth"]
    assert g["class"] == "geometric"
    assert g["ratio_per_vehicle"] == pytest.approx(r, rel=1e-6)
    assert ss["strict_l2"] is False and ss["strict_linf"] is False
    assert ss["head_to_tail_ratio_linf"] == pytest.approx(r**7, rel=1e-6)
    assert ss["max_pairwise_ratio_l2"] == pytest.approx(r, rel=1e-6)


def test_geometric_decay_is_bounded_and_strictly_stable():
    i = np.arange(1, 9)
    ss = metrics_of(0.1 * 0.8**i * SIN[:, None])
    assert ss["growth"]["class"] == "bounded"
    assert ss["strict_l2"] is True and ss["strict_linf"] is True


@pytest.mark.parametrize("exponent", [1.0, 0.5, 2.0])
def test_power_law_errors_are_polynomial_with_their_exponent(exponent):
    i = np.arange(1, 11)
    ss = metrics_of(0.05 * i**exponent * SIN[:, None])
    g = ss["growth"]
    assert g["class"] == "polynomial"
    assert g["exponent"] == pytest.approx(exponent, abs=1e-6)
    assert ss["strict_linf"] is False


def test_linear_growth_e_i_equals_c_times_i():
    i = np.arange(1, 9)
    ss = metrics_of(np.broadcast_to(0.2 * i, (T.size, 8)).copy())
    assert ss["growth"]["class"] == "polynomial"
    assert ss["growth"]["exponent"] == pytest.approx(1.0, abs=1e-6)


def test_constant_errors_are_bounded_and_pass_within_tolerance():
    ss = metrics_of(np.full((T.size, 6), 0.3))
    assert ss["growth"]["class"] == "bounded"
    assert ss["strict_l2"] is True and ss["strict_linf"] is True
    # 0.05 % growth per vehicle is inside tol = 1e-3; 0.5 % is not
    i = np.arange(1, 7)
    assert metrics_of(0.3 * 1.0005**i * np.ones((T.size, 1)))["strict_linf"] is True
    assert metrics_of(0.3 * 1.005**i * np.ones((T.size, 1)))["strict_linf"] is False
    assert metrics_of(0.3 * 1.005**i * np.ones((T.size, 1)), tol=1e-2)["strict_linf"] is True


def test_no_error_at_all_is_bounded_with_null_ratios():
    ss = metrics_of(np.zeros((T.size, 5)))
    assert ss["growth"]["class"] == "bounded"
    assert ss["strict_l2"] is True
    assert all(v["ratio_l2"] is None for v in ss["per_vehicle"])
    assert ss["head_to_tail_ratio_l2"] is None


def test_one_atypical_first_vehicle_does_not_decide_the_class():
    i = np.arange(1, 9)
    peaks = 1.4**i
    peaks[0] *= 5.0  # vehicle 1, driven by the leader directly, out of line
    assert classify_growth(peaks)["class"] == "geometric"
    lin = i.astype(float)
    lin[0] = 0.2
    g = classify_growth(lin)
    assert g["class"] == "polynomial" and g["exponent"] == pytest.approx(1.0, abs=0.05)


def test_growth_that_stops_is_bounded_and_short_strings_are_indeterminate():
    assert classify_growth([1, 2, 3, 3.01, 3.0, 3.0, 3.0, 3.0])["class"] == "bounded"
    assert classify_growth([1.0, 2.0])["class"] == "indeterminate"
    assert classify_growth([1.0, 1.0])["class"] == "bounded"
    assert classify_growth([1.0])["class"] == "indeterminate"
    assert "Theil-Sen" in classify_growth([1, 2, 4, 8])["rule"]


def test_safety_comfort_energy_and_status():
    n_f = 3
    err = np.zeros((T.size, n_f))
    err[:, 1] = -8.0 * np.clip(T / 100, 0, 1)  # vehicle 2 closes in to a 2 m gap
    traj = synthetic(err, T, fuel_mg_per_s=100.0, co2_mg_per_s=300.0)
    traj.loc[(traj.vehicle == 1) & (traj.time_s < 50), "saturated"] = True
    events = pd.DataFrame(
        {
            "time_s": [10.0, 20.0],
            "kind": ["collision", "teleport"],
            "vehicle": ["f2", "f3"],
            "other": ["f1", ""],
            "detail": ["", ""],
        }
    )
    m = run_metrics(traj, CONFIG, events, status="collision")
    json.dumps(m.to_dict(), allow_nan=False)
    s = m["safety"]
    assert s["min_gap_m"] == pytest.approx(SPACING_M - 8.0, abs=1e-9)
    assert s["min_gap_vehicle"] == 2
    # closing at 0.08 m/s: ttc = gap / 0.08, smallest just before t = 100 s
    assert s["min_ttc_s"] == pytest.approx(2.0 / 0.08, rel=0.01)
    assert s["collisions"] == 1 and s["teleports"] == 1
    assert s["events_by_kind"] == {"collision": 1, "teleport": 1}
    c = m["comfort"]
    assert c["saturated_time_share"] == pytest.approx(50 / 200, abs=1e-3)
    followers = traj[traj.vehicle >= 1]
    expected = float(followers["command_mps2"].abs().max())
    assert expected > 0  # the closing vehicle is commanded: a real number to check
    assert c["max_abs_command_mps2"] == pytest.approx(expected, rel=1e-12)
    # the leader's command is not a follower's comfort figure
    traj.loc[traj.vehicle == 0, "command_mps2"] = 10 * expected
    m2 = run_metrics(traj, CONFIG, events, status="collision")
    assert m2["comfort"]["max_abs_command_mps2"] == pytest.approx(expected, rel=1e-12)
    e = m["energy"]
    assert e["fuel_total_mg"] == pytest.approx(100.0 * 200 * (n_f + 1), rel=1e-9)
    assert e["co2_total_mg"] == pytest.approx(300.0 * 200 * (n_f + 1), rel=1e-9)
    assert m["status"] == "collision"
    assert "fuel_total_mg" in run_metrics(synthetic(err, T), CONFIG)["energy"]


def test_rms_jerk_of_a_sinusoidal_acceleration():
    traj = synthetic(np.zeros((T.size, 2)), T)
    w = 2 * np.pi * 0.1
    traj["accel_mps2"] = np.sin(w * traj["time_s"])
    m = run_metrics(traj, CONFIG)
    assert m["comfort"]["rms_jerk_mps3"] == pytest.approx(w / math.sqrt(2), rel=1e-3)


# --- against independently simulated LTI runs and closed-form frequency responses -----------


def _steady(run_dir, discard_s):
    run = load_run(run_dir)
    m = run_metrics(run.trajectories, run.config, run.events, discard_s=discard_s)
    json.dumps(m.to_dict(), allow_nan=False)
    return m["string_stability"]


def test_conventional_at_its_resonance_grows_geometrically_by_1468(sim, lti):
    w0 = 0.8556
    ss = _steady(
        sim(
            protocol="conventional",
            n=8,
            leader=lti.sinusoid(w0, 0.5),
            duration_s=300.0,
            step_s=0.05,
        ),
        discard_s=150.0,
    )
    s = 1j * w0
    gain = abs((s + 1) / (s**2 + s + 1))  # closed form, computed here
    assert gain == pytest.approx(1.4679, abs=1e-4)
    for v in ss["per_vehicle"][1:]:
        assert v["ratio_linf"] == pytest.approx(gain, rel=2e-3)
        assert v["ratio_l2"] == pytest.approx(gain, rel=1e-2)
    assert ss["growth"]["class"] == "geometric"
    assert ss["growth"]["ratio_per_vehicle"] == pytest.approx(gain, rel=2e-3)
    assert ss["strict_l2"] is False and ss["strict_linf"] is False


@pytest.mark.parametrize("protocol", ["compositional", "naive"])
def test_compositional_at_low_frequency_grows_linearly(protocol, sim, lti):
    w0 = 0.05
    ss = _steady(
        sim(protocol=protocol, n=8, leader=lti.sinusoid(w0, 1.0), duration_s=500.0), discard_s=200.0
    )
    for k, v in enumerate(ss["per_vehicle"][1:], start=2):
        # E_i = i s^2 (s+1)^-(i+1) X_0  =>  |E_i / E_{i-1}| = i/(i-1) / |1 + j w|
        assert v["ratio_linf"] == pytest.approx(k / (k - 1) / abs(1 + 1j * w0), rel=3e-3)
    # over the 7 followers the peaks grow like i; the analytic amplitudes at w0 keep growing
    # over a long string (|1 + j w0|^-i decays only from i ~ 1/w0 on)
    emp = ss["growth"]["empirical"]
    assert emp["class"] == "polynomial"
    assert emp["exponent"] == pytest.approx(1.0, abs=0.05)
    assert ss["growth"]["class"] == "polynomial" and ss["growth"]["basis"] == "analytic"
    assert ss["strict_l2"] is False and ss["strict_linf"] is False


def test_absolute_velocity_feedback_is_strictly_string_stable(sim, lti):
    w0 = 0.5
    ss = _steady(
        sim(
            protocol="compositional",
            n=8,
            l2_topology="absolute",
            leader=lti.sinusoid(w0, 1.0),
            duration_s=200.0,
        ),
        discard_s=80.0,
    )
    for v in ss["per_vehicle"][1:]:
        assert v["ratio_linf"] == pytest.approx(1 / abs(1 + 1j * w0), rel=3e-3)  # 1/(s+1)
    assert ss["strict_l2"] is True and ss["strict_linf"] is True
    assert ss["growth"]["class"] == "bounded"


@settings(max_examples=60, deadline=None)
@given(
    r=st.floats(1.1, 2.0),  # slower growth over 4 vehicles is below the detection threshold
    scale=st.floats(1e-4, 1e3),
    m=st.integers(4, 20),
)
def test_geometric_sequences_any_ratio_scale_and_length(r, scale, m):
    g = classify_growth(scale * r ** np.arange(1, m + 1))
    assert g["class"] == "geometric"
    assert g["ratio_per_vehicle"] == pytest.approx(r, rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    b=st.floats(0.2, 3.0),
    scale=st.floats(1e-4, 1e3),
    m=st.integers(4, 20),
)
def test_power_laws_any_exponent_scale_and_length(b, scale, m):
    # exponents <= 0.1 are "bounded" by rule
    g = classify_growth(scale * np.arange(1, m + 1, dtype=float) ** b)
    assert g["class"] == "polynomial"
    assert g["exponent"] == pytest.approx(b, rel=1e-6)


def test_growth_below_the_detection_threshold_reads_bounded():
    # documented limit: exponent <= 0.1, e.g. 3 % per vehicle over 4 followers
    assert classify_growth(1.03 ** np.arange(1, 5))["class"] == "bounded"
    assert classify_growth(1.03 ** np.arange(1, 31))["class"] == "geometric"
