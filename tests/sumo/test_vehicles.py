"""Vehicles as both plants realise them: actuator lag, the leader's profile, heterogeneous
members.  SUMO and the ideal zero-order-hold plant share one discrete lag model, so they
agree to rounding with lag as without; SUMO's own getLeader is the independent oracle for
the bumper-to-bumper gaps of unequal vehicles."""

import numpy as np
import pytest

from platoon.config import experiment_from_dict, load_experiment
from platoon.runner import simulate
from platoon.scenarios import find_scenarios_dir

BASE = {"name": "vehicles", "plant": "sumo", "step_s": 0.1, "output": {"report": False},
        "platoon": {"size": 4, "spacing_m": 10.0},
        "initial": {"speed_mps": 25.0},
        "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 1.0,
                   "frequency_hz": 0.2, "start_s": 0.5}}


def experiment(**over):
    d = {k: dict(v) if isinstance(v, dict) else v for k, v in BASE.items()}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)

EXPERIMENTS = find_scenarios_dir() / "experiments"


@pytest.mark.parametrize("lag_s", [0.5, [0.0, 0.3, 0.5, 0.8, 0.4, 0.6, 0.2, 0.7]])
def test_sumo_and_the_ideal_zoh_plant_agree_with_actuator_lag(tmp_path, lag_s):
    """highway-sinusoid.toml with lag for 60 s: SUMO against the ideal zoh plant to 1e-9 m
    (they differed by 7.3 m in gap and 4 m/s in speed when SUMO held the end-of-step lagged
    acceleration and the ideal plant integrated the lag within the step)."""
    over = {"duration_s": 60.0, "actuation": {"lag_s": lag_s}, "output": {"report": False}}
    sumo_exp = load_experiment(EXPERIMENTS / "highway-sinusoid.toml", over)
    zoh_exp = load_experiment(EXPERIMENTS / "highway-sinusoid.toml",
                              {**over, "plant": "ideal", "ideal": {"integrator": "zoh"}})
    sumo = simulate(sumo_exp, tmp_path / "sumo").trajectories
    zoh = simulate(zoh_exp, tmp_path / "zoh").trajectories
    assert len(sumo) == len(zoh) == 8 * 600
    for col in ("gap_m", "spacing_error_m", "speed_mps", "accel_mps2", "command_mps2"):
        np.testing.assert_allclose(sumo[col], zoh[col], atol=1e-9, err_msg=col)
    offset = sumo.position_m.iloc[0] - zoh.position_m.iloc[0]
    np.testing.assert_allclose(sumo.position_m - offset, zoh.position_m, atol=1e-9)
    # the lag is really there: the followers' realised acceleration trails their command
    f = sumo[sumo.vehicle > 0]
    assert (f.accel_mps2 - f.command_mps2).abs().max() > 1e-3


def test_the_leader_brakes_on_sumo_as_its_profile_says(tmp_path):
    exp = experiment(duration_s=8.0, step_s=0.1,
                     platoon={"size": 3, "spacing_m": 20.0, "decel_max_mps2": 9.0},
                     initial={"speed_mps": 30.0, "spacing_error_m": 0.0},
                     leader={"profile": "braking", "speed_mps": 30.0, "decel_mps2": 6.0,
                             "start_s": 1.0, "step_to_mps": 18.0},
                     actuation={"lag_s": 0.5})
    lead = simulate(exp, tmp_path / "run").trajectories.query("vehicle == 0")
    accel = lead.accel_mps2.to_numpy()[:-1]
    t = lead.time_s.to_numpy()[:-1]
    braking = (t >= 1.0 - 1e-9) & (t < 3.0 - 1e-9)
    np.testing.assert_allclose(accel[braking], -6.0, atol=1e-9)
    np.testing.assert_allclose(accel[~braking], 0.0, atol=1e-9)


def test_heterogeneous_platoon_gaps_on_sumo(tmp_path):
    """Unequal lengths, limits and lags: the logged gap of follower i uses the length of its
    predecessor i-1 (SUMO's getLeader, computed by SUMO from its own vTypes, is the oracle),
    and each member realises its own lag."""
    lengths = [4.0, 12.0, 4.5, 7.0]
    lags = [0.0, 0.2, 0.6, 0.4]
    exp = experiment(duration_s=6.0, step_s=0.1,
                     platoon={"size": 4, "length_m": lengths, "spacing_m": 10.0,
                              "accel_max_mps2": [2.5, 1.5, 3.0, 2.0],
                              "decel_max_mps2": [6.0, 4.0, 7.0, 5.0]},
                     actuation={"lag_s": lags}, sumo={"scenario": "highway"})
    traj = simulate(exp, tmp_path / "run").trajectories
    wide = traj.pivot(index="time_s", columns="vehicle", values="position_m").to_numpy()
    gap = traj.pivot(index="time_s", columns="vehicle", values="gap_m").to_numpy()
    sumo_gap = traj.pivot(index="time_s", columns="vehicle",
                          values="leader_gap_sumo_m").to_numpy()
    for i in range(1, 4):
        np.testing.assert_allclose(gap[:, i], wide[:, i - 1] - wide[:, i] - lengths[i - 1],
                                   atol=1e-9)
    np.testing.assert_allclose(gap[:, 1:], sumo_gap[:, 1:], atol=1e-6)
    # each follower's realised acceleration follows its own lag: a_k - a_{k-1} =
    # (1 - exp(-h / tau)) (u_k - a_{k-1}) wherever the command is inside the limits
    acc = traj.pivot(index="time_s", columns="vehicle", values="accel_mps2").to_numpy()
    cmd = traj.pivot(index="time_s", columns="vehicle", values="command_mps2").to_numpy()
    for i in range(1, 4):
        alpha = np.exp(-0.1 / lags[i])
        lo, hi = -exp.platoon.decel_max_mps2[i], exp.platoon.accel_max_mps2[i]
        u = np.clip(cmd[1:-1, i], lo, hi)
        np.testing.assert_allclose(acc[1:-1, i], alpha * acc[:-2, i] + (1 - alpha) * u,
                                   atol=1e-9)
