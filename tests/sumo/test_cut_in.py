"""A stranger forced into the platoon on SUMO: events, the graph change, the gap it opens."""

import numpy as np
import pandas as pd
import pytest

from platoon import rundir as rd
from platoon.config import experiment_from_dict
from platoon.runner import simulate

SPACING = 25.0


def experiment(topology: str, comms: bool):
    return experiment_from_dict({
        "name": "cut-in", "plant": "sumo", "duration_s": 60.0, "step_s": 0.1,
        "platoon": {"size": 4, "length_m": 5.0, "spacing_m": SPACING, "accel_max_mps2": 2.5,
                    "decel_max_mps2": 6.0},
        "initial": {"speed_mps": 25.0},
        "leader": {"profile": "constant", "speed_mps": 25.0},
        "controller": {"topology": topology},
        "comms": {"enabled": comms, "beacon_interval_s": 0.1, "delay_s": 0.1},
        "sumo": {"scenario": "highway"},
        "output": {"report": True},
    })


def force_cut_in(enter_k: int, leave_k: int):
    """A hook that drives a car beside the platoon on the next lane (libsumo's vehicle.add,
    from 20 steps before enter_k), moves it into the gap between platoon.1 and platoon.2 at
    step enter_k (vehicle.moveTo, 10 m behind platoon.1's rear) and removes it at
    leave_k."""
    def hook(k, snap):
        import libsumo

        veh = libsumo.vehicle
        ahead = "platoon.1"
        pos = veh.getLanePosition(ahead) - veh.getLength(ahead) - 10.0
        if k == enter_k - 20:
            veh.add("stranger", veh.getRouteID("platoon.2"), depart="now", departLane="0",
                    departPos=str(pos), departSpeed=str(veh.getSpeed(ahead)))
            veh.setLaneChangeMode("stranger", 0)
        if k == enter_k:
            veh.moveTo("stranger", veh.getLaneID(ahead), pos)
            veh.setSpeed("stranger", veh.getSpeed(ahead))
        if k == leave_k:
            veh.remove("stranger")
    return hook


@pytest.mark.parametrize(("topology", "comms"), [("predecessor", False),
                                                 ("leader-predecessor", True)])
def test_a_forced_cut_in_opens_the_gap_and_its_exit_restores_the_graph(tmp_path, topology,
                                                                      comms):
    res = simulate(experiment(topology, comms), tmp_path / "run", hook=force_cut_in(50, 250))
    assert res.status == "ok"
    ev = res.events
    cuts = ev[ev.kind.isin(["cut-in", "cut-out"])]
    assert list(zip(cuts.kind, cuts.vehicle, cuts.other, strict=True)) == [
        ("cut-in", "platoon.2", "stranger"), ("cut-out", "platoon.2", "stranger")]
    t_in, t_out = cuts.time_s.to_numpy()
    assert 5.0 <= t_in <= 5.3 and 25.0 <= t_out <= 25.3
    assert "collision" not in set(ev.kind)
    traj = res.trajectories
    p2 = traj[traj.vehicle == 2].set_index("time_s")
    # the graph change is in the run: platoon.2's radar predecessor is the stranger exactly
    # between the two events, and only for platoon.2
    inside = (p2.index > t_in + 1e-9) & (p2.index < t_out - 1e-9)
    assert p2.cut_in[inside].all() and not p2.cut_in[p2.index < t_in - 1e-9].any()
    assert not p2.cut_in[p2.index > t_out + 0.15].any()
    assert not traj[traj.vehicle != 2].cut_in.any()
    # platoon.2 opens the gap behind the stranger to the spacing policy's value ...
    settled = p2[(p2.index > t_out - 3.0) & (p2.index < t_out - 0.1)]
    np.testing.assert_allclose(settled.radar_gap_m, SPACING, atol=0.5)
    assert settled.gap_m.min() > 2 * SPACING  # to platoon.1: the stranger and both gaps
    # ... the member behind regains its formation to platoon.2 (the stranger is not in its
    # gap), and after the exit the platoon closes up to its formation again
    p3 = traj[traj.vehicle == 3].set_index("time_s")
    assert p3.spacing_error_m[settled.index].abs().max() < 0.5
    end = traj[traj.time_s > 58.0]
    assert end[end.vehicle > 0].spacing_error_m.abs().max() < 0.5
    # the report shows the cut-in
    html = (tmp_path / "run" / rd.REPORT).read_text()
    assert "cut-in" in html


def test_cut_in_columns_are_flags_and_gaps(tmp_path):
    res = simulate(experiment("predecessor", False), tmp_path / "run", hook=force_cut_in(20, 60))
    table = pd.read_parquet(tmp_path / "run" / rd.TRAJECTORIES)
    assert table.cut_in.dtype == bool
    assert {"radar_gap_m", "radar_speed_mps"} <= set(table.columns)
    assert res.status == "ok"


def test_human_drivers_cut_in_on_the_merge_example(tmp_path):
    """merge-traffic.toml: drivers from the on-ramp merge into the platoon's gaps (none did
    before); the member behind each follows it without collision, and the flag in the
    trajectories covers exactly the time between its cut-in and cut-out events."""
    from platoon.config import load_experiment
    from platoon.scenarios import find_scenarios_dir

    exp = load_experiment(find_scenarios_dir() / "experiments" / "merge-traffic.toml",
                          {"output": {"report": False}})
    res = simulate(exp, tmp_path / "run")
    assert res.status == "ok"
    ev = res.events
    ins, outs = ev[ev.kind == "cut-in"], ev[ev.kind == "cut-out"]
    assert len(ins) >= 1 and len(outs) == len(ins)
    assert "collision" not in set(ev.kind)
    traj = res.trajectories
    ids = {f"platoon.{i}": i for i in range(exp.n)}
    flagged = 0
    for _, a in ins.iterrows():
        b = outs[(outs.vehicle == a.vehicle) & (outs.other == a.other)
                 & (outs.time_s > a.time_s)].iloc[0]
        m = traj[traj.vehicle == ids[a.vehicle]].set_index("time_s").cut_in
        window = (m.index >= a.time_s - 1e-9) & (m.index < b.time_s - 1e-9)
        assert m[window].all(), (a.vehicle, a.time_s)
        flagged += int(window.sum())
    assert int(traj.cut_in.sum()) == flagged
