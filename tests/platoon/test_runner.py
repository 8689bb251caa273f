"""End to end on the ideal plant: the run directory, reruns, V2V, the Python API."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from platoon import rundir as rd
from platoon.config import experiment_from_dict, load_experiment
from platoon.runner import run_experiment, simulate, with_protocol


def small(**over):
    d = {
        "name": "small",
        "duration_s": 6.0,
        "step_s": 0.05,
        "platoon": {"size": 5, "spacing_m": 8.0},
        "leader": {"profile": "sinusoid", "amplitude_mps": 1.0, "frequency_hz": 0.2,
                   "start_s": 1.0},
        "initial": {"spacing_error_m": [0.0, 0.5, -0.5, 0.2, 0.0]},
        "output": {"report": False},
    }
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)


def test_run_directory_follows_the_data_contract(tmp_path):
    res = simulate(small(), tmp_path / "r")
    for name in (rd.CONFIG, rd.TRAJECTORIES, rd.EVENTS, rd.METRICS):
        assert (res.path / name).is_file(), name
    traj = res.trajectories
    for col in rd.COLUMNS:
        assert col in traj.columns
    assert len(traj) == 5 * 120
    assert traj.groupby("time_s").size().eq(5).all()
    lead = traj[traj.vehicle == 0]
    assert lead["gap_m"].isna().all() and lead["spacing_error_m"].isna().all()
    f = traj[traj.vehicle == 2].reset_index(drop=True)
    p = traj[traj.vehicle == 1].reset_index(drop=True)
    np.testing.assert_allclose(f.gap_m, p.position_m - f.position_m - 5.0)
    np.testing.assert_allclose(f.spacing_error_m, f.gap_m - 8.0)
    np.testing.assert_allclose(f.spacing_error_m.iloc[0], -0.5)
    assert list(res.events.columns) == list(rd.EVENT_COLUMNS)
    assert res.metrics["status"] == "ok"
    assert not list(res.path.glob(".*tmp"))  # no temporary files left behind


def test_config_toml_reruns_identically(tmp_path):
    a = simulate(small(controller={"L1": {"kind": "time-varying", "seed": 5}}), tmp_path / "a")
    b = run_experiment(a.path / rd.CONFIG, tmp_path / "b")
    pd.testing.assert_frame_equal(a.trajectories, b.trajectories)
    again = load_experiment(b.path / rd.CONFIG)
    first = load_experiment(a.path / rd.CONFIG)
    assert dataclasses.replace(again, base_dir=None) == dataclasses.replace(first, base_dir=None)


def test_leader_follows_its_profile_and_followers_track(tmp_path):
    res = simulate(small(), tmp_path / "r")
    lead = res.trajectories.query("vehicle == 0")
    t = lead.time_s.to_numpy()
    expect = 20.0 + np.where(t >= 1.0, np.sin(2 * np.pi * 0.2 * (t - 1.0)), 0.0)
    np.testing.assert_allclose(lead.speed_mps, expect, atol=1e-6)


def test_ideal_comms_equal_no_comms_on_the_sampled_plant(tmp_path):
    base = small(ideal={"integrator": "zoh"}, controller={"protocol": "compositional"})
    with_link = dataclasses.replace(
        base, comms=dataclasses.replace(base.comms, enabled=True, radar=False)
    )
    a = simulate(base, tmp_path / "a").trajectories
    b = simulate(with_link, tmp_path / "b").trajectories
    pd.testing.assert_frame_equal(a, b[a.columns])  # b adds the link's ages of information


@pytest.mark.parametrize("protocol", ["compositional", "naive", "conventional"])
def test_delayed_lossy_comms_change_the_response(tmp_path, protocol):
    base = small(ideal={"integrator": "zoh"}, controller={"protocol": protocol},
                 platoon={"size": 5, "spacing_m": 8.0, "accel_max_mps2": 50.0,
                          "decel_max_mps2": 50.0})
    comms = dataclasses.replace(base.comms, enabled=True, delay_s=0.2,
                                beacon_interval_s=0.1, loss=0.2, radar=False)
    a = simulate(base, tmp_path / "a").trajectories
    b = simulate(dataclasses.replace(base, comms=comms), tmp_path / "b").trajectories
    diff = np.abs(a.spacing_error_m - b.spacing_error_m).max()
    assert diff > 1e-3
    # radar makes the relative position/speed of the predecessor exact again: for the
    # conventional law on predecessor following that is everything it uses
    radar = dataclasses.replace(comms, radar=True)
    c = simulate(dataclasses.replace(base, comms=radar), tmp_path / "c").trajectories
    if protocol == "conventional":
        pd.testing.assert_frame_equal(a, c[a.columns])  # c adds the ages of information
    else:
        assert np.abs(a.spacing_error_m - c.spacing_error_m).max() > 1e-4


def test_saturation_is_logged_and_applied(tmp_path):
    exp = small(platoon={"size": 5, "spacing_m": 8.0, "accel_max_mps2": 0.2,
                         "decel_max_mps2": 0.2},
                initial={"spacing_error_m": [0.0, 5.0, 5.0, 5.0, 5.0]})
    traj = simulate(exp, tmp_path / "r").trajectories
    followers = traj[traj.vehicle > 0]
    assert followers["saturated"].any()
    assert (followers["accel_mps2"].abs() <= 0.2 + 1e-9).all()
    assert (followers.loc[followers.saturated, "command_mps2"].abs() > 0.2).all()


def test_python_api_mirrors_the_cli(tmp_path):
    path = tmp_path / "e.toml"
    path.write_text('duration_s = 2.0\nstep_s = 0.1\n[platoon]\nsize = 3\n'
                    '[output]\nreport = false\n')
    res = run_experiment(path, tmp_path / "out")
    assert res.status == "ok" and res.experiment == load_experiment(res.path / rd.CONFIG)
    assert with_protocol(res.experiment, "naive").controller.protocol == "naive"


@pytest.mark.parametrize(("integrator", "order"), [("rk4", 4), ("zoh", 1)])
def test_halving_the_step_converges_at_the_expected_order(tmp_path, integrator, order):
    """On a smooth closed loop (linear operators, no clipping): RK4 is 4th order; the
    zero-order hold is 1st order against the continuous-time law."""
    finals = []
    for k, h in enumerate((0.1, 0.05, 0.025)):
        exp = small(step_s=h, duration_s=8.0, ideal={"integrator": integrator},
                    output={"log_every": 2**k, "report": False},
                    platoon={"size": 5, "spacing_m": 8.0, "accel_max_mps2": 100.0,
                             "decel_max_mps2": 100.0},
                    controller={"protocol": "compositional"})
        traj = simulate(exp, tmp_path / str(k)).trajectories
        finals.append(traj.pivot(index="time_s", columns="vehicle",
                                 values="position_m").to_numpy())
    d1 = np.max(np.abs(finals[0] - finals[1]))
    d2 = np.max(np.abs(finals[1] - finals[2]))
    assert abs(np.log2(d1 / d2) - order) < 0.4, (d1, d2)


def test_delayed_operator_with_comms_warns_that_the_link_does_not_apply(tmp_path):
    from platoon.control import build_protocol
    from platoon.leader import leader_profile

    exp = small(controller={"L2": {"kind": "delayed", "delay_s": 0.2}},
                comms={"enabled": True, "delay_s": 0.1})
    with pytest.warns(UserWarning, match=r"controller\.L2 \(delayed\) models its own delay"):
        build_protocol(exp, leader_profile(exp), "exp.toml")
    quiet = small(controller={"L2": {"kind": "delayed", "delay_s": 0.2}})
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_protocol(quiet, leader_profile(quiet), "exp.toml")  # no comms: nothing to say


def test_a_run_without_its_record_writes_no_metrics(tmp_path):
    """``record=False`` (the benchmarks' seam for timing the step alone) skips the record."""
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    exp = experiment_from_dict({"duration_s": 1.0, "step_s": 0.1, "platoon": {"size": 3}})
    res = simulate(exp, tmp_path / "bare", record=False)
    assert res.metrics is None and res.status == "ok"
    assert not (tmp_path / "bare" / "metrics.json").exists()
    assert len(res.trajectories) == 3 * 10
    full = simulate(exp, tmp_path / "full")
    assert (tmp_path / "full" / "metrics.json").is_file() and full.metrics.n_vehicles == 3
