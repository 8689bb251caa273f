"""``at_signal = "split"`` on SUMO (issue 26 on issue 23's membership timeline): a follower
that can stop comfortably before a red its predecessor crosses stops and heads the rear
part; after green it catches up and rejoins.

A straight road with one signal (netgenerate, generated here: three junctions 200 m apart,
only the middle one, B0, signalised, 2.5 km streets on both sides); the leader at 12 m/s
reaches B0 0.4 s into its yellow (it clears it); the follower that cannot clear it but can
stop at 3 m/s^2 splits off. Checked against the trajectories and the net file's programme:
no follower crosses a red it could have stopped for, and the platoon is whole again within
the time the catch-up law needs."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from platoon.config import experiment_from_dict
from platoon.runner import simulate
from platoon.scenarios import _sumo_tool
from platoon.signals import RED_STATES, YELLOW_STATES

B0_LINE_M = 2692.8
LINK = 13
B = 3.0  # stop_decel_mps2


@pytest.fixture(scope="module")
def line(tmp_path_factory) -> Path:
    exe, env = _sumo_tool("netgenerate")
    out = tmp_path_factory.mktemp("line") / "line.net.xml"
    subprocess.run([str(exe), "--grid", "--grid.x-number", "3", "--grid.y-number", "1",
                    "--grid.length", "200", "--grid.attach-length", "2500",
                    "--default-junction-type", "priority", "--tls.set", "B0", "-o", str(out)],
                   check=True, capture_output=True, env=env)
    return out


def experiment(net: Path, **over) -> dict:
    d = {"name": "split", "plant": "sumo", "duration_s": 300.0, "step_s": 0.1, "seed": 1,
         "platoon": {"size": 6, "length_m": 5.0, "spacing_m": 10.0, "at_signal": "split",
                     "stop_decel_mps2": B},
         "leader": {"profile": "constant", "speed_mps": 12.0},
         "comms": {"enabled": True, "beacon_interval_s": 0.1},
         "sumo": {"net": str(net), "edges": ["left0A0", "A0B0", "B0C0", "C0right0"],
                  "depart_pos_m": 1645.0},
         "output": {"report": False}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return d


def state(net: Path, sumo_time: float) -> str:
    """B0's link 13 by the net file's programme (offset 0; a phase shows on (start, end])."""
    import sumolib

    prog = list(sumolib.net.readNet(str(net), withPrograms=True).getTLS("B0")
                .getPrograms().values())[0]
    phases = [(float(p.duration), p.state) for p in prog.getPhases()]
    pos = (sumo_time - float(prog.getOffset())) % sum(d for d, _ in phases) or 90.0
    end = 0.0
    for d, st in phases:
        end += d
        if pos <= end + 1e-6:
            return st[LINK]
    return phases[-1][1][LINK]


def could_have_stopped(run, net: Path) -> list[tuple[int, float]]:
    """(vehicle, time) of every crossing of B0 at red by a member that, when the yellow
    before that red began (or the red, if it came first), could have stopped before the
    line at B (v^2 <= 2 B (line - 1 - x)) and had not yet reached it."""
    t0 = 0.1  # SUMO time at control start (inserted at the first step)
    traj = run.trajectories
    out = []
    for v, g in traj.groupby("vehicle"):
        t, x, sp = (g.time_s.to_numpy(), g.position_m.to_numpy(), g.speed_mps.to_numpy())
        k = np.flatnonzero((x[:-1] < B0_LINE_M) & (x[1:] >= B0_LINE_M))
        if not k.size or state(net, t[k[0] + 1] + t0) not in RED_STATES:
            continue
        i = k[0]
        while i > 0 and state(net, t[i] + t0) in RED_STATES | YELLOW_STATES:
            i -= 1
        i += 1  # the first step of the yellow (or red) before the crossing
        room = B0_LINE_M - 1.0 - x[i]
        if room > 0 and sp[i] ** 2 <= 2 * B * room:
            out.append((int(v), float(t[k[0] + 1])))
    return out


@pytest.fixture(scope="module")
def split(line, tmp_path_factory):
    return simulate(experiment_from_dict(experiment(line)), tmp_path_factory.mktemp("s") / "r")


def test_the_follower_that_can_stop_splits_off_and_the_platoon_rejoins(split, line):
    ev = split.events
    splits = ev.query("kind == 'split'")
    assert list(splits.vehicle) == ["platoon.3"] and list(splits.other) == ["B0"]
    assert could_have_stopped(split, line) == []
    assert not (ev.kind == "red-crossing").any()
    stops = ev.query("kind == 'signal-stop'")
    assert sorted(stops.vehicle) == [f"platoon.{i}" for i in (3, 4, 5)]  # the rear part
    rec = split.metrics.signals["split_records"][0]
    assert rec["status"] == "whole" and rec["head"] == "platoon.3"
    assert split.metrics.signals["splits"] == 1 and split.metrics.signals["rejoins"] == 1
    # whole again within the time the catch-up needs: the gap at green beyond the policy's,
    # closed at approach_speed_mps (5 m/s), plus the acceleration to the front's speed + 5
    traj = split.trajectories
    at = traj[np.isclose(traj.time_s, rec["green_s"])]
    x = at.set_index("vehicle").position_m
    gap = x[2] - 5.0 - x[3] - 10.0
    bound = gap / 5.0 + (12.0 + 5.0) / (2 * 2.5) + 10.0
    assert 0 < rec["rejoin_after_green_s"] <= bound
    assert rec["rejoin_after_green_s"] == pytest.approx(118.2, abs=1.0)  # as the README says
    assert ev.query("kind == 'rejoin'").time_s.iloc[0] == pytest.approx(rec["rejoin_s"],
                                                                        abs=0.11)
    # the membership: two platoons while split, one again after the rejoin
    pid = traj.pivot(index="time_s", columns="vehicle", values="platoon_id")
    between = pid[(pid.index > rec["split_s"] + 0.1) & (pid.index < rec["rejoin_s"] - 0.1)]
    assert (between[[0, 1, 2]] == 0).all().all() and (between[[3, 4, 5]] == 1).all().all()
    assert (pid[pid.index > rec["rejoin_s"] + 0.2] == 0).all().all()
    # the rear part waited at the line: its head stood still 1 m before it during the red
    head = traj.query("vehicle == 3")
    held = head[(head.time_s > 95) & (head.time_s < 130)]
    assert held.speed_mps.max() < 0.1
    assert held.position_m.max() == pytest.approx(B0_LINE_M - 1.0, abs=0.05)


def test_as_a_unit_the_same_followers_cross_at_red(line, tmp_path):
    """The check above can fail: crossing as a unit, the three that split off cross B0 at
    red, each of which could have stopped for it when its yellow began."""
    run = simulate(experiment_from_dict(experiment(line, platoon={"at_signal": "as-unit"})),
                   tmp_path / "unit")
    ev = run.events.query("kind == 'red-crossing'")
    assert sorted(ev.vehicle) == [f"platoon.{i}" for i in (3, 4, 5)]
    assert [v for v, _ in could_have_stopped(run, line)] == [3, 4, 5]


def test_where_the_head_stops_the_platoon_stops_as_a_unit(line, tmp_path):
    """The leader meets B0's red (it arrives 33 s into it): it stops, the platoon stops
    behind it, and nothing splits (every follower could stop comfortably, but none needs
    to leave its platoon for it)."""
    d = experiment(line, duration_s=60.0, sumo={"depart_pos_m": 2300.0})
    run = simulate(experiment_from_dict(d), tmp_path / "unit")
    ev = run.events
    assert not (ev.kind == "split").any() and not (ev.kind == "red-crossing").any()
    assert sorted(ev.query("kind == 'signal-stop'").vehicle) == [f"platoon.{i}"
                                                                 for i in range(6)]
    assert (run.trajectories.platoon_id == 0).all()
