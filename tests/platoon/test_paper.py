"""The paper's case-study claims (Hansson & Tegling, Sec. V), asserted as numbers.

Each test runs the same experiments as ``platoon paper CASE`` on the ideal RK4 plant, with a
coarser step (0.02 s instead of 0.01 s) and, for the time-varying case, a shorter horizon so
the suite stays fast.
"""

import contextlib
import copy

import numpy as np
import pytest

from platoon.config import experiment_from_dict
from platoon.paper import VARIANTS, case_metrics, experiment_dict
from platoon.runner import simulate


def run_variants(case, tmp_path, duration_s=None, step_s=0.02):
    out = {}
    for variant in VARIANTS[case]:
        d = copy.deepcopy(experiment_dict(case, variant))
        d["step_s"] = step_s
        d["output"]["log_every"] = 5
        if duration_s:
            d["duration_s"] = duration_s
        exp = experiment_from_dict(d)
        expect_warning = variant == "compositional-delayed"
        guard = pytest.warns(UserWarning, match="Assumption 1") if expect_warning else (
            contextlib.nullcontext()
        )
        with guard:
            res = simulate(exp, tmp_path / variant)
        assert res.status == "ok"
        traj = res.trajectories
        out[variant] = (traj, case_metrics(traj))
    return out


def peak_by_window(traj, n_windows=3):
    t = traj["time_s"].to_numpy()
    e = np.abs(traj["spacing_error_m"].to_numpy())
    edges = np.linspace(t.min(), t.max(), n_windows + 1)
    return [np.nanmax(e[(t >= a) & (t <= b)]) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def test_time_varying_claims(tmp_path):
    r = run_variants("time-varying", tmp_path, duration_s=150.0)
    comp, conv, naive = (r[v][1] for v in ("compositional", "conventional", "naive"))
    # compositional reaches second-order consensus
    assert comp["final_position_disagreement_m"] < 1e-3
    assert comp["final_speed_disagreement_mps"] < 1e-3
    # conventional grows without bound: orders of magnitude, still growing at the end
    w = peak_by_window(r["conventional"][0])
    assert w[-1] > 1e3 and w[-1] > 100 * w[0] and w[2] > w[1]
    assert conv["final_position_disagreement_m"] > 1e3
    # naive serial: a transient many times larger than compositional's, converging later
    assert naive["peak_error_m"] > 100 * comp["peak_error_m"]
    assert naive["settling_time_s"] > comp["settling_time_s"] + 20
    wn = peak_by_window(r["naive"][0], 6)
    assert wn[-1] < max(wn) / 4, "naive serial should be converging by the end"


def test_saturated_claims(tmp_path):
    r = run_variants("saturated", tmp_path)
    initial = 2.0
    comp, conv = r["compositional"], r["conventional"]
    peak_comp = comp[0].groupby("vehicle")["spacing_error_m"].apply(lambda s: s.abs().max())
    peak_conv = conv[0].groupby("vehicle")["spacing_error_m"].apply(lambda s: s.abs().max())
    # compositional stays bounded near the initial error, the same at every index
    assert peak_comp.max() <= 1.6 * initial
    assert peak_comp.iloc[-1] - peak_comp.iloc[len(peak_comp) // 2] < 0.05
    # conventional's peak error grows along the string
    assert peak_conv.iloc[-1] > 5 * peak_conv.iloc[1]
    slope = np.polyfit(np.arange(1, len(peak_conv)), peak_conv.iloc[1:].to_numpy(), 1)[0]
    assert slope > 0.5
    # compositional and naive converge: within 5 % of the initial error after 80 s
    assert comp[1]["final_position_disagreement_m"] < 0.05 * initial
    assert r["naive"][1]["final_position_disagreement_m"] < 0.05 * initial
    assert conv[1]["final_position_disagreement_m"] > 5 * initial


def test_gps_delay_claims(tmp_path):
    r = run_variants("gps-delay", tmp_path)
    comp = r["compositional-delayed"][1]
    ideal = r["conventional-ideal"][1]
    delayed = r["conventional-delayed"][1]
    # compositional with delays oscillates far less than conventional with the same delays
    assert comp["speed_error_energy_m2ps"] < delayed["speed_error_energy_m2ps"] / 5
    assert comp["peak_error_m"] < delayed["peak_error_m"] / 3
    # the delays hurt the conventional law: more oscillation than with ideal feedback
    assert delayed["speed_error_energy_m2ps"] > 3 * ideal["speed_error_energy_m2ps"]
    assert delayed["final_position_disagreement_m"] > 0.5  # still oscillating after 60 s
    # compositional reaches consensus despite the delays, better than conventional with
    # ideal feedback does
    assert comp["final_speed_disagreement_mps"] < 1e-3
    assert comp["final_speed_disagreement_mps"] < ideal["final_speed_disagreement_mps"] / 100
