"""The runner on SUMO: every scenario with every protocol, agreement with the ideal plant,
the paper's saturated case on a real road, clean ends, and bad input through the CLI."""

import copy

import numpy as np
import pandas as pd
import pytest

from platoon import rundir as rd
from platoon.cli import main
from platoon.config import experiment_from_dict
from platoon.runner import simulate

BASE = {
    "name": "cosim",
    "plant": "sumo",
    "duration_s": 4.0,
    "step_s": 0.1,
    "platoon": {"size": 4, "spacing_m": 10.0},
    "initial": {"speed_mps": 25.0, "spacing_error_m": [0.0, 0.5, -0.5, 0.3]},
    "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 1.0,
               "frequency_hz": 0.2, "start_s": 0.5},
    "output": {"report": False},
}


def experiment(**over):
    d = copy.deepcopy(BASE)
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)


def toml(d: dict) -> str:
    import tomli_w

    return tomli_w.dumps(d)


@pytest.mark.parametrize("scenario", ["highway", "ring", "merge"])
def test_platoon_run_on_every_scenario_with_every_protocol(tmp_path, scenario, capsys):
    for protocol in ("compositional", "conventional", "naive"):
        d = copy.deepcopy(BASE)
        d["sumo"] = {"scenario": scenario}
        d["controller"] = {"protocol": protocol}
        f = tmp_path / f"{protocol}.toml"
        f.write_text(toml(d))
        out = tmp_path / protocol
        assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0, capsys.readouterr()
        traj = pd.read_parquet(out / rd.TRAJECTORIES)
        assert set(rd.COLUMNS) <= set(traj.columns)
        assert traj.vehicle.nunique() == 4 and traj.time_s.nunique() == 40
        assert traj.spacing_error_m.abs().max() < 2.0
        assert (out / rd.METRICS).is_file() and (out / rd.EVENTS).is_file()
        assert pd.read_csv(out / rd.EVENTS).kind.eq("insertion").sum() == 4


def test_ideal_and_sumo_plants_agree(tmp_path):
    """SUMO with ballistic updates realises a speed command v + a h in speed mode 0 exactly as
    a zero-order hold of a: the sampled ideal plant must agree to rounding (1e-9 m), and the
    continuous-time RK4 plant to O(h) (the hold's phase lag: 0.1 m at h = 0.05 s)."""
    common = {"step_s": 0.05, "duration_s": 10.0,
              "platoon": {"size": 4, "spacing_m": 10.0, "accel_max_mps2": 3.0,
                          "decel_max_mps2": 6.0}}
    sumo = simulate(experiment(**common), tmp_path / "sumo").trajectories
    zoh = simulate(experiment(plant="ideal", ideal={"integrator": "zoh"}, **common),
                   tmp_path / "zoh").trajectories
    rk4 = simulate(experiment(plant="ideal", **common), tmp_path / "rk4").trajectories
    assert len(sumo) == len(zoh) == len(rk4)
    for col in ("gap_m", "spacing_error_m", "speed_mps", "accel_mps2", "command_mps2"):
        np.testing.assert_allclose(sumo[col], zoh[col], atol=1e-9, err_msg=col)
    offset = sumo.position_m.iloc[0] - zoh.position_m.iloc[0]
    np.testing.assert_allclose(sumo.position_m - offset, zoh.position_m, atol=1e-9)
    assert np.nanmax(np.abs(sumo.gap_m - rk4.gap_m)) < 0.1


def test_paper_saturated_case_on_highway_ranks_conventional_worst(tmp_path):
    peaks = {}
    for protocol in ("compositional", "conventional", "naive"):
        exp = experiment(
            duration_s=30.0, step_s=0.05,
            platoon={"size": 10, "spacing_m": 25.0, "accel_max_mps2": 4.0,
                     "decel_max_mps2": 8.0},
            initial={"speed_mps": 25.0, "spacing_error_m": [0.0] + [2.0] * 9},
            leader={"profile": "constant", "speed_mps": 25.0},
            controller={"protocol": protocol, "L1": {"kind": "saturated", "limit": 1.0},
                        "L2": {"kind": "saturated", "limit": 1.0}},
            sumo={"scenario": "highway"},
        )
        res = simulate(exp, tmp_path / protocol)
        assert res.status == "ok"
        peak = res.trajectories.groupby("vehicle").spacing_error_m.apply(lambda s: s.abs().max())
        peaks[protocol] = peak.iloc[1:].to_numpy()
    growth = {p: v[-1] / v[0] for p, v in peaks.items()}
    assert growth["conventional"] > 3 * max(growth["compositional"], growth["naive"])
    assert max(growth, key=growth.get) == "conventional"
    # compositional and naive are different laws under saturation (d/dt sat(L1 x) carries the
    # clip indicator): one check that holds for both would not see them coincide
    assert np.abs(peaks["compositional"] - peaks["naive"]).max() > 0.2


def test_collision_ends_control_cleanly(tmp_path):
    exp = experiment(
        duration_s=10.0,
        platoon={"size": 3, "spacing_m": 2.0, "accel_max_mps2": 0.1, "decel_max_mps2": 0.1},
        initial={"speeds_mps": [20.0, 26.0, 26.0], "spacing_error_m": [0.0, -1.5, 0.0]},
        leader={"profile": "constant", "speed_mps": 20.0},
    )
    res = simulate(exp, tmp_path / "crash")
    assert res.status == "collision" and res.metrics["status"] == "collision"
    assert "collision" in set(res.events.kind)
    traj = res.trajectories  # readable, and control stopped before the horizon
    assert traj.time_s.max() < 9.0


def test_traffic_leader_follows_sumo_among_background_traffic(tmp_path):
    exp = experiment(duration_s=20.0, leader={"profile": "traffic", "speed_mps": 25.0},
                     sumo={"scenario": "merge"}, comms={"enabled": True, "delay_s": 0.1})
    res = simulate(exp, tmp_path / "traffic")
    assert res.status == "ok"
    lead = res.trajectories.query("vehicle == 0")
    assert lead.speed_mps.std() > 0.01  # SUMO's car following, not a profile
    assert lead.command_mps2.isna().all()  # the leader is never commanded


@pytest.mark.parametrize(
    ("sumo", "message"),
    [
        ({"sumocfg": "nope.sumocfg", "route": "r"}, "nope.sumocfg"),
        ({"scenario": "atlantis"}, "unknown scenario 'atlantis'"),
        ({"route": "no-such-route"}, "no-such-route"),
        ({"edges": ["h0", "zz9"]}, "zz9"),
        ({"lane": 7}, "lane"),
        ({"speed_mode": 300}, "sumo.speed_mode: 300 is not a SUMO speed mode"),
        ({"depart_pos_m": 20.0}, "does not fit"),
    ],
)
def test_bad_sumo_input_exits_2(tmp_path, capsys, sumo, message):
    d = copy.deepcopy(BASE)
    d["sumo"] = sumo
    f = tmp_path / "e.toml"
    f.write_text(toml(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err


def test_malformed_network_message_carries_sumos_text(tmp_path, capsys):
    net = tmp_path / "bad.net.xml"
    net.write_text("<net><edge id='a'")
    cfg = tmp_path / "bad.sumocfg"
    cfg.write_text(f'<configuration><input><net-file value="{net}"/></input></configuration>')
    d = copy.deepcopy(BASE)
    d["sumo"] = {"sumocfg": str(cfg), "route": "r"}
    f = tmp_path / "e.toml"
    f.write_text(toml(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.net.xml" in err or "bad.sumocfg" in err
    assert "line" in err.lower() or "unexpected" in err.lower(), err


def test_longer_than_the_road_and_beacon_interval_refused(tmp_path, capsys):
    d = copy.deepcopy(BASE)
    d["platoon"] = {"size": 10, "spacing_m": 10.0}
    d["initial"] = {"speed_mps": 25.0}
    d["sumo"] = {"scenario": "highway", "depart_pos_m": 13000.0}
    f = tmp_path / "long.toml"
    f.write_text(toml(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    # issue 14: named against the user's file and the field the user set
    assert "beyond the end of the route" in err and "long.toml: sumo.depart_pos_m" in err, err
    assert not (tmp_path / "o").exists()  # a refused run leaves nothing behind
    d["platoon"]["size"] = 900
    d["sumo"]["depart_pos_m"] = 2000.0  # the leader fits, the other 899 do not
    f.write_text(toml(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "does not fit behind the leader" in capsys.readouterr().err
    d = copy.deepcopy(BASE)
    d["comms"] = {"enabled": True, "beacon_interval_s": 0.25}
    f.write_text(toml(d))
    assert main(["run", str(f), "--out", str(tmp_path / "o2")]) == 2
    assert "comms.beacon_interval_s: 0.25 is not a multiple of step_s = 0.1" in (
        capsys.readouterr().err
    )


def test_a_users_own_network_runs(tmp_path):
    """Not a shipped scenario: the experiment names a .sumocfg and an edge list."""
    import shutil

    from platoon.scenarios import find_scenarios_dir

    src = find_scenarios_dir() / "highway"
    shutil.copy(src / "highway.net.xml", tmp_path / "my.net.xml")
    (tmp_path / "my.sumocfg").write_text(
        '<configuration><input><net-file value="my.net.xml"/></input></configuration>')
    d = copy.deepcopy(BASE)
    d["sumo"] = {"sumocfg": "my.sumocfg", "edges": ["h0", "h1"], "lane": 0,
                 "depart_pos_m": 3990.0}
    d["duration_s"] = 5.0
    f = tmp_path / "mine.toml"
    f.write_text(toml(d))
    out = tmp_path / "run"
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0
    traj = pd.read_parquet(out / rd.TRAJECTORIES)
    lead = traj.query("vehicle == 0").position_m.to_numpy()
    assert lead[0] == pytest.approx(3990.0) and lead[-1] > 4000.0  # crossed h0 -> h1
    assert np.all(np.diff(lead) > 0)
