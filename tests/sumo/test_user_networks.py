"""A user's own network, first time: networks the project did not draw.

OpenStreetMap scenarios that install with the pinned eclipse-sumo wheel (``tools/game/``:
``A10KW``, a motorway with ramps whose routes are defined inside ``<vehicle>`` elements;
``fkk_in``, an Ingolstadt city junction, ``.net.xml.gz``, traffic as ``<flow from= to=>``),
and networks generated here with ``netgenerate`` (a grid and a spider, traffic lights at
every junction)."""

from __future__ import annotations

import copy
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from platoon.check import check_experiment
from platoon.cli import main
from platoon.config import experiment_from_dict
from platoon.errors import InputError
from platoon.runner import simulate
from platoon.scenarios import _sumo_tool

REPO = Path(__file__).resolve().parents[2]


def game(name: str) -> Path:
    import sumo

    return Path(sumo.SUMO_HOME) / "tools" / "game" / f"{name}.sumocfg"


BASE = {
    "name": "mine",
    "plant": "sumo",
    "duration_s": 10.0,
    "step_s": 0.1,
    "platoon": {"size": 4, "spacing_m": 8.0, "length_m": 5.0},
    "initial": {"speed_mps": 10.0},
    "leader": {"profile": "constant", "speed_mps": 10.0},
    "output": {"report": False},
}


def exp_dict(sumo: dict, **over) -> dict:
    d = copy.deepcopy(BASE)
    d["sumo"] = sumo
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return d


def write(path: Path, d: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(d))
    return path


def netgenerate(out: Path, *args: str) -> Path:
    exe, env = _sumo_tool("netgenerate")
    net = out / "net.net.xml"
    subprocess.run([str(exe), *args, "--default-junction-type", "traffic_light",
                    "-o", str(net)], check=True, capture_output=True, env=env)
    cfg = out / "net.sumocfg"
    cfg.write_text('<configuration><input><net-file value="net.net.xml"/></input>'
                   "</configuration>")
    return cfg


@pytest.fixture(scope="module")
def grid(tmp_path_factory) -> Path:
    """3 x 3 junctions 200 m apart, two lanes per direction, a traffic light at each: left
    turns leave from the left lane only."""
    return netgenerate(tmp_path_factory.mktemp("grid"), "--grid", "--grid.number", "3",
                       "--grid.length", "200", "--default.lanenumber", "2")


@pytest.fixture(scope="module")
def spider(tmp_path_factory) -> Path:
    return netgenerate(tmp_path_factory.mktemp("spider"), "--spider", "--spider.arm-number",
                       "4", "--spider.circle-number", "3", "--spider.space-radius", "150")


# ------------------------------------------------------------------ routes SUMO defines


def test_route_inside_a_vehicle_on_an_osm_motorway(tmp_path, capfd):
    """A10KW: the route of <vehicle id="veh_mw1"> (not a top-level route), after a warm-up,
    SUMO's verbose loading log in sumo.log and not on the terminal."""
    d = exp_dict({"sumocfg": str(game("A10KW")), "route": "veh_mw1", "warmup_s": 30.0,
                  "depart_pos_m": 60.0})
    f = write(tmp_path / "a10.toml", d)
    out = tmp_path / "run"
    assert main(["run", str(f), "--out", str(out), "--quiet"]) == 0
    term = capfd.readouterr()
    assert "Loading net-file" not in term.out + term.err  # A10KW.sumocfg sets verbose
    log = (out / "sumo.log").read_text()
    assert "Loading net-file" in log and "osm.net.xml" in log
    events = (out / "events.csv").read_text()
    assert "teleport" not in events and "collision" not in events
    assert "SUMO time 30.1" in events  # inserted after the warm-up


def test_a_flow_routed_from_to_on_a_gzipped_city_network(tmp_path):
    """fkk_in: ingolstadt.net.xml.gz (read by sumolib), route = the id of a <flow from= to=>
    (routed); the platoon turns left across the signalised city junction."""
    d = exp_dict({"sumocfg": str(game("fkk_in")), "route": "1_left", "depart_pos_m": 40.0},
                 duration_s=25.0, platoon={"size": 3})
    res = check_experiment(write(tmp_path / "f.toml", d))
    assert res.route_edges[0] == "737320747#4" and res.route_edges[-1] == "-137246371#1"
    assert any("routed from '737320747#4'" in line for line in res.lines)
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    assert run.status in ("ok", "arrived")
    assert not {"teleport", "collision", "member-lost"} & set(run.events.kind)
    x = run.trajectories.query("vehicle == 0").position_m.to_numpy()
    assert np.all(np.diff(x) >= 0) and x[-1] > res.route_length_m * 0.5


def test_a_trip_and_a_vehicle_route_reference(grid, tmp_path):
    """A <trip from= to=> is routed; a <vehicle route="r"> names the route it uses; SUMO's
    own name of an embedded route ("!id") is accepted too."""
    rou = tmp_path / "mine.rou.xml"
    rou.write_text('<routes><route id="r1" edges="A0A1 A1A2"/>'
                   '<vehicle id="v1" route="r1" depart="500"/>'
                   '<trip id="t1" from="A0A1" to="B1B2" via="A1B1" depart="500"/>'
                   '<vehicle id="v2" depart="500"><route edges="A0B0 B0B1"/></vehicle>'
                   '</routes>')
    cfg = tmp_path / "mine.sumocfg"
    cfg.write_text(f'<configuration><input><net-file value="{grid.parent / "net.net.xml"}"/>'
                   '<route-files value="mine.rou.xml"/></input></configuration>')
    found = {}
    for rid in ("t1", "v1", "!v2"):
        d = exp_dict({"sumocfg": str(cfg), "route": rid, "depart_pos_m": 100.0})
        found[rid] = check_experiment(write(tmp_path / f"{rid[-2:]}.toml", d))
    assert found["t1"].route_edges == ["A0A1", "A1B1", "B1B2"]
    assert found["t1"].exit_lanes == [0, 1, 1]  # right then left: a lane change on A1B1
    assert found["v1"].route_edges == ["A0A1", "A1A2"]
    assert found["!v2"].route_edges == ["A0B0", "B0B1"] and found["!v2"].route_lanes == [1, 1]


def test_unknown_route_says_where_it_looked(tmp_path, capsys):
    f = write(tmp_path / "e.toml", exp_dict({"sumocfg": str(game("A10KW")),
                                             "route": "veh_nobody"}))
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "unknown route 'veh_nobody'" in err and "<vehicle>" in err
    assert "osm.passenger_mw.rou.xml" in err and "Traceback" not in err


def test_from_edge_to_edge_through_traffic_lights_on_a_spider(spider, tmp_path):
    d = exp_dict({"sumocfg": str(spider), "from_edge": "D1C1", "to_edge": "C3D3",
                  "depart_pos_m": 60.0}, duration_s=40.0)
    res = check_experiment(write(tmp_path / "s.toml", d))
    assert res.route_edges[0] == "D1C1" and res.route_edges[-1] == "C3D3"
    assert len(res.route_edges) >= 3
    assert any("traffic lights:" in line and " at " in line for line in res.lines)
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    assert not {"teleport", "collision", "member-lost"} & set(run.events.kind)


# ------------------------------------------------------------------ lanes from connections


def test_a_left_turn_takes_the_left_lane_automatically(grid, tmp_path):
    """Left turns at a grid junction leave from lane 1 only: the platoon's lane is chosen
    from the connections (before: 'lane 0 ... has no connection ...' and a refusal)."""
    d = exp_dict({"sumocfg": str(grid), "from_edge": "A0B0", "to_edge": "B0B1",
                  "depart_pos_m": 100.0}, duration_s=15.0)
    res = check_experiment(write(tmp_path / "g.toml", d))
    assert res.route_edges == ["A0B0", "B0B1"] and res.route_lanes == [1, 1]
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    assert run.status == "ok"
    assert not {"teleport", "collision", "member-lost"} & set(run.events.kind)
    x = run.trajectories.query("vehicle == 3").position_m.to_numpy()
    assert x[-1] > 200.0  # the last member turned too


def test_where_no_lane_avoids_a_change_the_platoon_changes_lanes_as_a_unit(grid, tmp_path):
    """A right turn onto A1B1 lands on lane 0 only, the left turn off it leaves from lane 1
    only: no lane sequence drives A0A1 A1B1 B1B2 without a lane change (before: refused).
    The platoon changes lanes on A1B1, all members in the same step; x stays continuous."""
    # the leader drives through the signals (with "obey" it waits at a red on this route):
    # the lane change is the subject here; leaders at signals are tests/sumo/test_signals.py's
    d = exp_dict({"sumocfg": str(grid), "edges": ["A0A1", "A1B1", "B1B2"],
                  "depart_pos_m": 100.0}, duration_s=45.0,
                 leader={"speed_mps": 8.0, "signals": "ignore"}, initial={"speed_mps": 8.0})
    res = check_experiment(write(tmp_path / "lc.toml", d))
    assert res.route_lanes == [0, 0, 1] and res.exit_lanes == [0, 1, 1]
    assert any("lane 0 -> 1 (the platoon changes lanes here" in line for line in res.lines)
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    assert run.status == "ok"
    changes = run.events.query("kind == 'lane-change'")
    assert sorted(changes.vehicle) == [f"platoon.{i}" for i in range(4)]
    assert changes.time_s.nunique() == 1  # as a unit
    assert not {"teleport", "collision", "member-lost"} & set(run.events.kind)
    traj = run.trajectories
    assert traj.query("vehicle == 3").position_m.max() > 390.8  # all on B1B2, after the turn
    np.testing.assert_allclose(traj.query("vehicle > 0").gap_m, 8.0, atol=1e-6)


def test_from_the_on_ramp_the_platoon_merges_as_a_unit(tmp_path):
    """Another route on a shipped scenario: the scenario's lane (1) and departure position
    describe its own route, not this one. The ramp feeds m1's acceleration lane 0, which
    ends: the platoon changes to lane 1 of m1 together."""
    d = exp_dict({"scenario": "merge", "from_edge": "ramp", "to_edge": "m2",
                  "depart_pos_m": 400.0, "background_traffic": False}, duration_s=20.0,
                 initial={"speed_mps": 20.0}, leader={"speed_mps": 20.0})
    res = check_experiment(write(tmp_path / "ramp.toml", d))
    assert res.route_edges == ["ramp", "m1", "m2"]
    assert res.route_lanes == [0, 0, 0] and res.exit_lanes == [0, 1, 0]
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    assert run.status == "ok"
    assert (run.events.kind == "lane-change").sum() == 4
    assert not {"teleport", "collision", "member-lost"} & set(run.events.kind)


def test_a_pinned_lane_changes_where_it_must_or_is_refused_naming_the_lanes(grid, tmp_path,
                                                                           capsys):
    d = exp_dict({"sumocfg": str(grid), "from_edge": "A0B0", "to_edge": "B0B1", "lane": 0,
                  "depart_pos_m": 100.0})
    res = check_experiment(write(tmp_path / "g.toml", d))  # lane 0 cannot turn left
    assert res.route_lanes == [0, 1] and res.exit_lanes == [1, 1]
    d["sumo"] = {"sumocfg": str(grid), "edges": ["A0B0", "B0B1"], "lanes": {"B0B1": 0},
                 "depart_pos_m": 100.0}
    assert main(["check", str(write(tmp_path / "g2.toml", d))]) == 2
    err = capsys.readouterr().err
    assert "'A0B0' -> 'B0B1'" in err and "1->1" in err  # the pair and the lanes that connect


# ------------------------------------------------------------------ a red light


def test_at_red_the_traffic_leader_stops_and_the_followers_stop_behind_it(grid, tmp_path):
    """What happens at red: the leader is SUMO-driven (profile "traffic") and obeys the
    signal; the followers obey their control law only (speed mode 0 ignores signals, so a
    platoon crosses as a unit once its leader has), and must not run into the leader.
    Measured on this grid: the leader stops 1 m before B1's stop line at 7.2 s, the last
    follower keeps at least 4 m, and all cross once it turns green."""
    d = exp_dict({"sumocfg": str(grid), "from_edge": "A1B1", "to_edge": "B1C1",
                  "depart_pos_m": 100.0}, duration_s=70.0,
                 leader={"profile": "traffic", "speed_mps": 10.0},
                 controller={"L2": {"gain": 3.0}})
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    traj = run.trajectories
    stop_line = 179.2  # the length of A1B1's lanes
    lead = traj.query("vehicle == 0")
    stopped = lead[(lead.speed_mps < 0.05) & (lead.position_m < stop_line)]
    assert len(stopped) > 10 and stop_line - stopped.position_m.max() < 2.0  # waited at red
    assert not {"collision", "teleport", "member-lost"} & set(run.events.kind)
    assert traj.gap_m.min() > 2.0
    last = traj.query("vehicle == 3").position_m.to_numpy()
    assert last[-1] > stop_line + 20.0  # after green the whole platoon crossed


# ------------------------------------------------------------------ traffic and warm-up


def test_warmup_and_background_traffic_on_a_user_sumocfg(tmp_path):
    cfg = str(game("A10KW"))
    warm = check_experiment(write(tmp_path / "w.toml", exp_dict(
        {"sumocfg": cfg, "route": "veh_mw1", "warmup_s": 60.0, "depart_pos_m": 60.0})))
    cold = check_experiment(write(tmp_path / "c.toml", exp_dict(
        {"sumocfg": cfg, "route": "veh_mw1", "depart_pos_m": 60.0})))
    alone = check_experiment(write(tmp_path / "a.toml", exp_dict(
        {"sumocfg": cfg, "route": "veh_mw1", "warmup_s": 60.0, "depart_pos_m": 60.0,
         "background_traffic": False})))
    assert warm.traffic["sumo_time_s"] == pytest.approx(60.1)
    assert warm.traffic["ahead_on_path"] >= 5 and warm.traffic["others_total"] >= 100
    assert cold.traffic["others_total"] < 20
    assert alone.traffic["others_total"] == 0


def test_the_warmup_counts_from_the_configurations_begin(grid, tmp_path):
    cfg = tmp_path / "late.sumocfg"
    cfg.write_text(f'<configuration><input><net-file value="{grid.parent / "net.net.xml"}"/>'
                   '</input><time><begin value="100"/></time></configuration>')
    d = exp_dict({"sumocfg": str(cfg), "edges": ["A0A1"], "depart_pos_m": 100.0,
                  "warmup_s": 5.0})
    res = check_experiment(write(tmp_path / "late.toml", d))
    assert res.traffic["sumo_time_s"] == pytest.approx(105.1)


def test_traffic_leader_vtype_reaches_sumo(tmp_path, capsys):
    """leader_vtype sets the traffic leader's car-following parameters (was: always
    default Krauss, sigma 0.5); vtype applies to every member."""
    import libsumo

    from platoon.sumo import SumoPlant, sumo_setup

    d = exp_dict({"sumocfg": str(game("A10KW")), "route": "veh_mw1", "depart_pos_m": 60.0,
                  "vtype": {"tau": 1.2},
                  "leader_vtype": {"carFollowModel": "Krauss", "sigma": 0.0, "tau": 1.5}},
                 leader={"profile": "traffic"})
    with SumoPlant(sumo_setup(experiment_from_dict(d))) as plant:
        plant.start()
        assert libsumo.vehicle.getTau("platoon.0") == 1.5
        assert libsumo.vehicle.getImperfection("platoon.0") == 0.0
        assert libsumo.vehicle.getTau("platoon.1") == 1.2
        assert libsumo.vehicle.getImperfection("platoon.1") == 0.5  # SUMO's default sigma
    d["sumo"]["leader_vtype"] = {"carFollowModel": "NoSuchModel"}
    f = write(tmp_path / "bad.toml", d)
    assert main(["check", str(f)]) == 2  # SUMO's own refusal, quoted
    err = capsys.readouterr().err
    assert "NoSuchModel" in err and "SUMO said" in err, err


def test_bad_vtype_attribute_is_refused(tmp_path, capsys):
    d = exp_dict({"scenario": "highway", "leader_vtype": {"length": 9.0}})
    assert main(["check", str(write(tmp_path / "v.toml", d))]) == 2
    err = capsys.readouterr().err
    assert "leader_vtype" in err and "'length' is set by the platoon's own fields" in err


def test_paths_resolve_against_the_experiment_file(tmp_path, monkeypatch):
    import shutil

    shutil.copytree(REPO / "sumo_scenarios" / "highway", tmp_path / "nets" / "hw")
    f = write(tmp_path / "exps" / "e.toml", exp_dict({"scenario": "../nets/hw"}))
    elsewhere = tmp_path / "somewhere" / "else"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    res = check_experiment(f)
    assert res.route_edges == ["h0", "h1", "h2"]
    assert any(str(tmp_path / "nets" / "hw") in line for line in res.lines)


# ------------------------------------------------------------------ check and headline


@pytest.mark.parametrize("name", ["highway-sinusoid", "merge-traffic", "ring-long"])
def test_check_takes_under_5_s_on_every_shipped_scenario(name, capsys):
    f = REPO / "sumo_scenarios" / "experiments" / f"{name}.toml"
    t0 = time.perf_counter()
    assert main(["check", str(f)]) == 0
    wall = time.perf_counter() - t0
    out = capsys.readouterr().out
    assert wall < 5.0, wall
    assert "route:" in out and "lane" in out and "platoon.0: x =" in out and "traffic:" in out
    if name == "merge-traffic":  # the traffic it meets: the scenario's human drivers
        assert "on the route by vType: human" in out and "leader: driven by SUMO" in out


def test_check_refuses_what_a_run_refuses_in_the_law_too(tmp_path, capsys):
    d = exp_dict({"scenario": "highway"},
                 controller={"L1": {"kind": "delayed", "delay_s": 0.2}})  # inner: not allowed
    assert main(["check", str(write(tmp_path / "law.toml", d))]) == 2
    err = capsys.readouterr().err
    assert "L1" in err and "Traceback" not in err


def test_the_headline_says_what_ended_the_run_first(grid, tmp_path):
    from platoon.analysis.report import write_run_report

    d = exp_dict({"sumocfg": str(grid), "edges": ["A0A1", "A1A2"], "depart_pos_m": 100.0},
                 duration_s=60.0)  # 10 m/s, 283 m to the end of A1A2 (straight: green)
    run = simulate(experiment_from_dict(d), tmp_path / "arrived")
    assert run.status == "arrived"
    head = write_run_report(run.path).read_text().split("class='headline'>")[1]
    t = float(run.events.query("kind == 'arrival'").time_s.iloc[0])
    assert 20.0 < t < 40.0
    assert run.metrics["outcome"]["reason"] == "arrival"  # in metrics.json too
    assert run.metrics["outcome"]["ended_s"] == t and not run.metrics["outcome"]["complete"]
    assert head.startswith(f"Ended at {t:.4g} s of the 60 s horizon: platoon.0 arrived at the "
                           f"end of its route. Partial verdict, from the first {t:.4g} s only: ")
    crash = exp_dict({"sumocfg": str(grid), "edges": ["A0A1", "A1A2"], "depart_pos_m": 100.0},
                     platoon={"size": 3, "spacing_m": 2.0, "accel_max_mps2": 0.1,
                              "decel_max_mps2": 0.1},
                     initial={"speeds_mps": [8.0, 13.5, 13.5]})
    run = simulate(experiment_from_dict(crash), tmp_path / "crash")
    assert run.status == "collision"
    head = write_run_report(run.path).read_text().split("class='headline'>")[1]
    assert head.startswith("Ended at ") and "collision (platoon.1 and platoon.0)" in head
    assert head.index("collision") < head.index("string stable")


def test_a_departure_speed_above_the_limit_is_bad_input(grid, tmp_path, capsys):
    d = exp_dict({"sumocfg": str(grid), "edges": ["A0A1"], "depart_pos_m": 100.0},
                 initial={"speed_mps": 20.0}, leader={"speed_mps": 20.0})  # limit 13.89 m/s
    assert main(["run", str(write(tmp_path / "fast.toml", d)), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "initial_speeds_mps" in err and "Departure speed" in err and "Traceback" not in err


def test_setup_refuses_two_ways_to_name_a_route():
    with pytest.raises(InputError, match="give one of sumo.route, sumo.edges and sumo.from_edge"):
        from platoon.sumo import sumo_setup

        sumo_setup(experiment_from_dict(exp_dict({"scenario": "highway", "route": "platoon",
                                                  "from_edge": "h0", "to_edge": "h2"})))
