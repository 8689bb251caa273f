"""The batched ideal plant against single runs: every point's run record equals the one its
own ``platoon run`` (:func:`platoon.runner.simulate`) writes, figure for figure, to 1e-9 —
over the paper's laws and every peer law, with ``[comms]`` on (per point delay, beacon
interval, loss and seed, radar on and off, the per-link statistics and ages of information
of ``metrics.json``) and off (the peers' ideal link), lag (the leader's too, the plexe
engine), the leader's drives, both beacon accelerations, PATH's prediction, noise, both
integrators and a point that diverges beside points that do not."""

from __future__ import annotations

import pandas as pd
import pytest
from batch_helpers import differences, experiment

from platoon.batch import batch_key, run_batch, unsupported
from platoon.runner import simulate

LAG = {"actuation": {"lag_s": 0.3}}
TH = {"platoon": {"spacing_policy": "time-headway", "headway_s": 0.8, "standstill_m": 2.0}}
V2V = {"comms": {"enabled": True, "delay_s": 0.1, "loss": 0.3}}

OFF = {"comms": {"enabled": False}}
BRAKE = {"leader": {"profile": "braking", "decel_mps2": 4.0, "step_to_mps": 0.0,
                    "start_s": 1.0, "drive": "fixed-acceleration"}}
CRUISE = {"leader": {"profile": "sinusoid", "amplitude_mps": 2.0, "frequency_hz": 0.2,
                     "start_s": 1.0, "drive": "cruise-control"}}

#: Per law: the points of one batch (each differs from the others in per-point fields; the
#: V2V ones in delay, beacon interval, loss and seed, so that they send and deliver apart).
CASES = {
    "compositional": [{}, {"controller": {"L1": {"gain": 0.5}, "L2": {"gain": 2.0}}, **LAG},
                      {"actuation": {"lag_s": 0.6}, "leader": {"step_to_mps": 15.0}}],
    "conventional-v2v": [
        {"controller": {"protocol": "conventional"}, **V2V},
        {"controller": {"protocol": "conventional"},
         "comms": {"enabled": True, "delay_s": 0.25, "loss": 0.05, "beacon_interval_s": 0.1},
         "seed": 11},
        {"controller": {"protocol": "conventional", "L2": {"gain": 3.0}},
         "comms": {"enabled": True, "delay_s": 0.0, "loss": 0.6}, **LAG}],
    "compositional-v2v-no-radar": [
        {"comms": {"enabled": True, "radar": False, "delay_s": 0.1, "loss": 0.2,
                   "beacon_interval_s": 0.1, "seed": 4}, **LAG},
        {"comms": {"enabled": True, "radar": False, "delay_s": 0.1, "loss": 0.0,
                   "beacon_interval_s": 0.2}},
        {"comms": {"enabled": True, "radar": False, "delay_s": 0.0, "loss": 0.4, "seed": 9},
         "controller": {"topology": "leader-predecessor"}}],
    "saturated-noise": [
        {"controller": {"L1": {"kind": "saturated", "limit": 0.3},
                        "L2": {"kind": "saturated", "limit": 0.5}},
         "sensing": {"position_noise_m": 0.05, "speed_noise_mps": 0.02}},
        {"controller": {"L1": {"kind": "saturated", "limit": 2.0},
                        "L2": {"kind": "saturated", "limit": 0.2}},
         "sensing": {"speed_noise_mps": 0.05}, "seed": 8}],
    "acc": [{"controller": {"protocol": "acc"}, **TH, **LAG},
            {"controller": {"protocol": "acc", "acc": {"lambda_per_s": 0.4}},
             "platoon": {**TH["platoon"], "headway_s": 0.3}, "actuation": {"lag_s": 0.5}}],
    "acc-v2v": [{"controller": {"protocol": "acc"}, **TH, **LAG, **V2V},
                {"controller": {"protocol": "acc", "acc": {"lambda_per_s": 0.4}},
                 "platoon": {**TH["platoon"], "headway_s": 0.3},
                 "comms": {"enabled": True, "beacon_interval_s": 0.15, "loss": 0.2}}],
    "ploeg-delay-zoh": [
        {"controller": {"protocol": "ploeg-cacc"}, **TH, **V2V, "ideal": {"integrator": "zoh"},
         "actuation": {"lag_s": 0.2, "leader_lag_s": 0.1}},
        {"controller": {"protocol": "ploeg-cacc", "ploeg_cacc": {"kp": 0.5, "kd": 1.0}},
         "platoon": {**TH["platoon"], "headway_s": 0.4}, "ideal": {"integrator": "zoh"},
         "comms": {"enabled": True, "delay_s": 0.35, "loss": 0.1, "beacon_interval_s": 0.1},
         "seed": 5}],
    # the peers without [comms]: the runner's ideal link (the leader's command by V2V),
    # the CC model's engine (plexe lag on zoh: commands unbounded below), a cruise leader
    "ploeg-off-plexe-cruise": [
        {"controller": {"protocol": "ploeg-cacc"}, **TH, **OFF, **CRUISE,
         "ideal": {"integrator": "zoh"},
         "actuation": {"lag_s": 0.5, "leader_lag_s": 0.5, "lag_model": "plexe"}},
        {"controller": {"protocol": "ploeg-cacc", "ploeg_cacc": {"kp": 0.4}},
         "platoon": {**TH["platoon"], "headway_s": 0.3, "decel_max_mps2": 3.0}, **OFF, **BRAKE,
         "ideal": {"integrator": "zoh"},
         "actuation": {"lag_s": 0.3, "leader_lag_s": 0.2, "lag_model": "plexe"}}],
    "path-cacc": [
        {"controller": {"protocol": "path-cacc"}, **V2V},
        {"controller": {"protocol": "path-cacc", "path_cacc": {"c1": 0.8, "omega_n": 0.4}},
         "comms": {"enabled": True, "delay_s": 0.05, "loss": 0.2}, **LAG}],
    "path-cacc-off-prediction-measured": [
        {"controller": {"protocol": "path-cacc", "path_cacc": {"use_prediction": True}},
         "comms": {"enabled": False, "beacon_acceleration": "measured"}, **LAG},
        {"controller": {"protocol": "path-cacc",
                        "path_cacc": {"use_prediction": True, "c1": 0.7}},
         "comms": {"enabled": False, "beacon_acceleration": "measured"}, **CRUISE,
         "actuation": {"lag_s": 0.4, "leader_lag_s": 0.4}}],
    "consensus": [
        {"controller": {"protocol": "consensus"}, **V2V,
         "platoon": {"spacing_policy": "time-headway", "headway_s": 0.8, "standstill_m": 15.0}},
        {"controller": {"protocol": "consensus", "consensus": {"b": 1.2, "k_leader": 0.2}},
         "comms": {"enabled": True, "delay_s": 0.1, "loss": 0.1},
         "platoon": {"spacing_policy": "time-headway", "headway_s": 0.5, "standstill_m": 15.0}}],
    "consensus-off-braking": [
        {"controller": {"protocol": "consensus"}, **OFF, **BRAKE, **LAG,
         "platoon": {"spacing_policy": "time-headway", "headway_s": 0.8, "standstill_m": 15.0}},
        {"controller": {"protocol": "consensus", "consensus": {"b": 1.2}}, **OFF,
         "platoon": {"spacing_policy": "time-headway", "headway_s": 0.5, "standstill_m": 15.0}}],
    "order-3": [{"controller": {"order": 3, "L3": {"kind": "linear", "gain": 1.0}}, **LAG},
                {"controller": {"order": 3, "L3": {"kind": "linear", "gain": 2.0}},
                 "actuation": {"lag_s": 0.8}}],
    "order-3-v2v-measured": [
        {"controller": {"order": 3, "L3": {"kind": "linear", "gain": 1.0}}, **LAG,
         "comms": {"enabled": True, "delay_s": 0.1, "loss": 0.1,
                   "beacon_acceleration": "measured"}},
        {"controller": {"order": 3, "L3": {"kind": "linear", "gain": 2.0}},
         "actuation": {"lag_s": 0.8},
         "comms": {"enabled": True, "delay_s": 0.2, "beacon_acceleration": "measured"}}],
    "diverging": [
        {"controller": {"protocol": "conventional", "L1": {"gain": 1e5}, "L2": {"gain": 1e3}},
         "platoon": {"accel_max_mps2": 1e12, "decel_max_mps2": 1e12}},
        {"controller": {"protocol": "conventional"},
         "platoon": {"accel_max_mps2": 1e12, "decel_max_mps2": 1e12}}],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_every_point_of_a_batch_is_its_own_run(case, tmp_path):
    exps = [experiment(**over) for over in CASES[case]]
    assert all(unsupported(e) is None for e in exps)
    assert len({batch_key(e) for e in exps}) == 1
    got = run_batch(exps)
    statuses = []
    for k, (exp, point) in enumerate(zip(exps, got, strict=True)):
        own = simulate(exp, tmp_path / f"run{k}", report=False)
        assert point.status == own.status
        bad = differences(own.metrics.to_dict(), point.metrics.to_dict())
        assert not bad, bad[:5]
        statuses.append(own.status)
    if case == "diverging":  # the diverging point ends alone; the other runs its horizon
        assert statuses == ["diverged", "ok"]


@pytest.mark.parametrize("case", ["conventional-v2v", "ploeg-off-plexe-cruise"])
def test_every_point_writes_its_own_runs_directory(case, tmp_path):
    """The run directories too: trajectories (with the link's age-of-information columns,
    the peers' ideal link's included) and events, as :func:`platoon.runner.simulate`
    writes them."""
    exps = [experiment(**over) for over in CASES[case]]
    run_batch(exps, out_dirs=[tmp_path / f"batch{k}" for k in range(len(exps))])
    for k, exp in enumerate(exps):
        own = simulate(exp, tmp_path / f"run{k}", report=False)
        got = pd.read_parquet(tmp_path / f"batch{k}" / "trajectories.parquet")
        lead = got[got.vehicle == 0]  # the leader has no predecessor and no leader: NaN
        assert lead.v2v_age_leader_s.isna().all() and lead.v2v_age_predecessor_s.isna().all()
        assert got[got.vehicle > 0].v2v_age_leader_s.notna().all()
        pd.testing.assert_frame_equal(got, own.trajectories, check_exact=False, rtol=1e-9)
        assert (tmp_path / f"batch{k}" / "events.csv").read_text() == \
            (own.path / "events.csv").read_text()
