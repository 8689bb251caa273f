"""Plexe's braking demo with none of this tool in between: plexe-pyapi's
``examples/brakedemo.py`` (with ``examples/utils.py``; commit 112848c of
michele-segata/plexe-pyapi) written out as the libsumo calls its ``Plexe`` class makes
(``plexe/plexe_imp/plexe_sumo_eclipse.py``, parameter names of ``ccparams.py``), on the
``highway`` scenario's straight motorway instead of Plexe's ``freeway.net.xml``.

The leader here is itself a CC car (Plexe's ACC, then ``set_fixed_acceleration(-6)``), not a
vehicle this tool commands; followers get ``communicate()``'s data every ten steps
(``step % 10 == 1``), their own ``ccsa`` strings, as the demo hands them over.  The numbers it
gives are an independent check of ``plexe-brake.toml`` run through the tool.

    python tests/sumo/plexe_brakedemo.py [CACC|PLOEG]
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from platoon.scenarios import find_scenarios_dir

LENGTH, DISTANCE, SPEED, N = 4, 5, 120 / 3.6, 8  # brakedemo.py
#: freeway.rou.xml's vtypeauto (sigma and the lane-change model do not act here)
VTYPE = ('<vType id="vtypeauto" accel="2.5" decel="8" sigma="0.5" length="4" minGap="0" '
         'maxSpeed="1000" carFollowModel="CC" tauEngine="0.5" omegaN="0.2" xi="1" c1="0.5" '
         'lanesCount="4" ccAccel="1.5" ploegKp="0.2" ploegKd="0.7" ploegH="0.5" '
         'speedFactor="2"/>')
ACC, CACC, PLOEG = 1, 2, 4  # ccparams.py


def run(controller: str = "CACC", steps: int = 1500) -> dict:
    """The demo's run; returns per-follower peak |e|, the minimum gap, follower 1's minimum
    radar distance (what the demo prints) and the trajectories (step, positions, speeds).

    ``PLOEG``: the same with Ploeg's CACC in the followers, inserted at its own steady state
    (2 m + 0.5 s v, as Plexe's BaseScenario::getTargetDistance), an aside brakedemo.py
    does not make."""
    import libsumo as traci

    highway = find_scenarios_dir() / "highway"
    gap = DISTANCE if controller == "CACC" else 2 + 0.5 * SPEED
    with tempfile.TemporaryDirectory() as tmp:
        add = Path(tmp) / "demo.add.xml"
        add.write_text(f'<additional>{VTYPE}<route id="platoon_route" edges="h0 h1 h2"/>'
                       '</additional>\n')
        traci.start(["sumo", "-c", str(highway / "highway.sumocfg"), "--additional-files",
                     str(add), "--step-length", "0.01", "--lanechange.duration", "3",
                     "--collision.action", "warn", "--collision.mingap-factor", "0",
                     "--step-method.ballistic", "true", "--no-step-log", "true",
                     "--seed", "1"])
        try:
            return _loop(traci, controller, gap, steps)
        finally:
            traci.close()


def _loop(traci, controller: str, gap: float, steps: int) -> dict:
    veh = traci.vehicle

    def set_par(vid, par, value):
        veh.setParameter(vid, f"carFollowModel.{par}", str(value))

    ids = [f"v.0.{i}" for i in range(N)]
    topology: dict[str, dict] = {}
    min_radar = 1e6
    rows = []
    first_collision = None  # (collider, time since all cars are in) of the first one
    for step in range(steps + 1):
        traci.simulation.step()
        if step == 0:  # add_vehicles(plexe, 8, 1): utils.add_platooning_vehicle per car
            for i, vid in enumerate(ids):
                pos = 2000.0 + (N - i + 1) * (gap + LENGTH)
                veh.add(vid, "platoon_route", departPos=str(pos), departSpeed=str(SPEED),
                        departLane="0", typeID="vtypeauto")
                set_par(vid, "ccsp", DISTANCE)  # set_path_cacc_parameters(vid, 5, 2, 1, 0.5)
                set_par(vid, "ccxi", 2)
                set_par(vid, "ccon", 1)
                set_par(vid, "ccc1", 0.5)
                set_par(vid, "ccds", SPEED)  # set_cc_desired_speed
                set_par(vid, "ccaht", 1.5)  # set_acc_headway_time
                veh.setLaneChangeMode(vid, 0)  # set_fixed_lane(vid, 0, False)
                veh.setSpeedMode(vid, 0)
                set_par(vid, "ccca", 0)  # use_controller_acceleration(vid, False)
                set_par(vid, "ccac", ACC if i == 0 else (CACC if controller == "CACC"
                                                         else PLOEG))
                topology[vid] = {"front": ids[i - 1], "leader": ids[0]} if i else {}
        if step % 10 == 1:  # communicate(plexe, topology)
            for vid, link in topology.items():
                if link:
                    ld = veh.getParameter(link["leader"], "carFollowModel.ccsa").split(":")
                    fd = veh.getParameter(link["front"], "carFollowModel.ccsa").split(":")
                    # set_*_vehicle_data: speed, acceleration, x, y, time, u
                    set_par(vid, "cclsa", ":".join([ld[0], ld[1], ld[3], ld[4], ld[5], ld[2]]))
                    set_par(vid, "ccpsa", ":".join([fd[0], fd[1], fd[3], fd[4], fd[5], fd[2]]))
        if step == 500:
            set_par(ids[0], "ccfa", "1:-6")  # set_fixed_acceleration(BRAKING_VEHICLE, True, -6)
        if step > 1:
            radar = veh.getParameter(ids[1], "carFollowModel.ccrd").split(":")
            if float(radar[0]) < min_radar:
                min_radar = float(radar[0])
        if step >= 1 and all(v in veh.getIDList() for v in ids):
            rows.append((step, [veh.getDistance(v) for v in ids],
                         [veh.getSpeed(v) for v in ids]))
            hits = traci.simulation.getCollisions()
            if hits and first_collision is None:
                first_collision = (hits[0].collider, (step - rows[0][0]) * 0.01, len(rows))
    steps_, dist, speed = (np.array([r[k] for r in rows]) for k in range(3))
    x = dist + (np.arange(N)[::-1] * (gap + LENGTH))  # route positions (common origin)
    gaps = x[:, :-1] - x[:, 1:] - LENGTH
    desired = DISTANCE if controller == "CACC" else 2 + 0.5 * speed[:, 1:]
    err = gaps - desired
    end = len(rows) if first_collision is None else first_collision[2]  # as the tool stops
    return {"peaks": np.abs(err).max(axis=0), "peaks_to_collision": np.abs(err[:end]).max(
            axis=0), "min_gap": float(gaps.min()), "min_gap_to_collision": float(
            gaps[:end].min()),
            "min_radar_v01": min_radar, "first_collision": first_collision,
            "steps": steps_, "x": x, "v": speed}


if __name__ == "__main__":
    import sys

    got = run(sys.argv[1] if len(sys.argv) > 1 else "CACC")
    print("peak |e| per follower:", " ".join(f"{p:.2f}" for p in got["peaks"]))
    print(f"min gap {got['min_gap']:.3f} m; Min dist (v.0.1's radar, as the demo prints) "
          f"{got['min_radar_v01']:.3f} m; first collision {got['first_collision']}")
