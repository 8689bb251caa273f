"""Plexe's join demo as Plexe runs it, for comparison with ``join-plexe.toml``: the state
machine of plexe-pyapi ``examples/joindemo.py`` (GOING_TO_POSITION, OPENING_GAP,
COMPLETED) driving SUMO's own CC car-following model (Plexe's controllers, in the
eclipse-sumo wheel) through ``vehicle.setParameter``, written here from the demo's
description and SUMO's CC-model parameter names (``src/microsim/cfmodels/CC_Const.h``),
not copied.

The demo's values: 8 cars of 4 m at 5 m CACC spacing (PATH's CACC with C1 0.5, xi 2,
omega_n 1), 120 km/h, the leader on ACC at that speed, a ninth car 121 m behind the
leader's front bumper in the next lane on ACC with the spacing 10 m (JOIN_DISTANCE); at
1 s it is sent towards the third car (the "faked" CACC on the GPS distance, cruise speed
+15 m/s); when it is less than JOIN_DISTANCE + 1 m from it, the fourth car switches to the
faked CACC behind the joiner at JOIN_DISTANCE (and the cars behind it take it as their
leader); when the gap between the third and the fourth car exceeds 2 JOIN_DISTANCE + 2 m
the joiner changes lanes and both go back to the CACC at 5 m.  Engine lag 0.5 s, step
0.01 s, data exchanged every 100 ms.  Here on the shipped ``highway`` (lanes 1 and 2 for
Plexe's 0 and 1), lane changes in one step (Plexe's demo: ``--lanechange.duration 3``).
"""

from __future__ import annotations

import math
from pathlib import Path

SCENARIO = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "highway"
LENGTH, DISTANCE, SPEED = 4.0, 5.0, 120 / 3.6
JOIN_DISTANCE = 2 * DISTANCE
N, JOIN_POSITION = 8, 3
ACC, CACC, FAKED_CACC = 1, 2, 3  # the CC model's ACTIVE_CONTROLLER codes


def _add(workdir: Path) -> Path:
    add = workdir / "plexe.add.xml"
    add.write_text(
        '<additional>\n'
        '  <vType id="vtypeauto" accel="2.5" decel="8" sigma="0.5" length="4" minGap="0" '
        'maxSpeed="1000" carFollowModel="CC" tauEngine="0.5" omegaN="0.2" xi="1" c1="0.5" '
        'lanesCount="3" ccAccel="1.5" ploegKp="0.2" ploegKd="0.7" ploegH="0.5" '
        'speedFactor="2"/>\n</additional>\n')
    return add


def run(workdir: Path, steps: int = 6000, step_s: float = 0.01, depart_m: float = 1000.0):
    """Plexe's demo on libsumo: the step of each state change and the gaps then.

    Returns a dict: ``opening_s`` (OPENING_GAP entered), ``completed_s`` (COMPLETED),
    ``gap_opened_m`` (the third to fourth car's bumper gap at COMPLETED), ``max_gap_m``
    (largest over the run), ``settled_s`` (when every gap is back within 0.5 m of 5 m and
    stays so), ``collisions``.
    """
    import libsumo

    veh = libsumo.vehicle
    empty = workdir / "none.rou.xml"
    empty.write_text("<routes/>\n")
    libsumo.start(["sumo", "-c", str(SCENARIO / "highway.sumocfg"), "--route-files",
                   str(SCENARIO / "highway.rou.xml"), "--additional-files",
                   str(_add(workdir)), "--step-length", repr(step_s), "--no-step-log",
                   "true", "--collision.action", "warn", "--collision.mingap-factor", "0"])
    ids = [f"v.{i}" for i in range(N + 1)]
    joiner, front, behind = ids[N], ids[JOIN_POSITION - 1], ids[JOIN_POSITION]
    topology: dict[str, dict[str, str]] = {}
    out = {"opening_s": None, "completed_s": None, "gap_opened_m": None, "max_gap_m": 0.0,
           "collisions": 0, "settled_s": None}
    try:
        # the platoon at Plexe's (n - i + 1) * (DISTANCE + LENGTH) + 50 m, shifted to the
        # highway's 1000 m; the joiner at Plexe's 10 m
        base = depart_m - ((N + 1) * (DISTANCE + LENGTH) + 50.0)
        for i, vid in enumerate(ids):
            pos = base + ((N - i + 1) * (DISTANCE + LENGTH) + 50.0 if i < N else 10.0)
            veh.add(vid, "platoon", typeID="vtypeauto", departPos=repr(pos),
                    departSpeed=repr(SPEED), departLane="1" if i < N else "2")
            for key, value in (("ccsp", DISTANCE), ("ccxi", 2), ("ccon", 1), ("ccc1", 0.5),
                               ("ccds", SPEED), ("ccaht", 1.5)):
                veh.setParameter(vid, f"carFollowModel.{key}", repr(float(value)))
            veh.setSpeedMode(vid, 0)
            veh.setLaneChangeMode(vid, 0)
            ctl = ACC if i in (0, N) else CACC
            veh.setParameter(vid, "carFollowModel.ccac", str(ctl))
            if 0 < i < N:
                topology[vid] = {"front": ids[i - 1], "leader": ids[0]}
        veh.setParameter(joiner, "carFollowModel.ccsp", repr(JOIN_DISTANCE))

        def data(vid):
            return [float(v) for v in veh.getParameter(vid, "carFollowModel.ccsa").split(":")]

        def distance(a, b):  # Plexe's get_distance: front bumpers, Euclidean, less 4 m
            (xa, ya), (xb, yb) = veh.getPosition(a), veh.getPosition(b)
            return math.hypot(xa - xb, ya - yb) - LENGTH

        def communicate():
            for vid, link in topology.items():
                for role, key, fake in (("leader", "cclsa", "cclfd"), ("front", "ccpsa",
                                                                      "ccffd")):
                    if role not in link:
                        continue
                    s, a, u, x, y, t, vx, vy, ang = data(link[role])
                    veh.setParameter(vid, f"carFollowModel.{key}",
                                     ":".join(map(repr, (s, a, x, y, t, u, vx, vy, ang))))
                    if role == "leader":
                        veh.setParameter(vid, f"carFollowModel.{fake}", f"{s!r}:{a!r}:{u!r}")
                    else:
                        d = distance(vid, link[role])
                        veh.setParameter(vid, f"carFollowModel.{fake}",
                                         f"{s!r}:{a!r}:{d!r}:{u!r}")

        state = "GOING_TO_POSITION"
        last_bad = 0.0
        for step in range(steps + 1):
            libsumo.simulationStep()
            t = round(step * step_s, 9)
            out["collisions"] += len(libsumo.simulation.getCollisions())
            if step % 10 == 1:
                communicate()
            if step == 100:
                topology[joiner] = {"leader": ids[0], "front": front}
                veh.setParameter(joiner, "carFollowModel.ccds", repr(SPEED + 15))
                veh.setParameter(joiner, "carFollowModel.ccac", str(FAKED_CACC))
            if state == "GOING_TO_POSITION" and step > 0 \
                    and distance(joiner, front) < JOIN_DISTANCE + 1:
                state, out["opening_s"] = "OPENING_GAP", t
                for i in range(JOIN_POSITION + 1, N):
                    topology[ids[i]]["leader"] = behind
                topology[behind]["front"] = joiner
                veh.setParameter(behind, "carFollowModel.ccac", str(FAKED_CACC))
                veh.setParameter(behind, "carFollowModel.ccsp", repr(JOIN_DISTANCE))
            if state == "OPENING_GAP" and distance(behind, front) > 2 * JOIN_DISTANCE + 2:
                state, out["completed_s"] = "COMPLETED", t
                out["gap_opened_m"] = distance(behind, front)
                veh.changeLane(joiner, 1, 1000.0)
                for vid in (joiner, behind):
                    veh.setParameter(vid, "carFollowModel.ccac", str(CACC))
                    veh.setParameter(vid, "carFollowModel.ccsp", repr(DISTANCE))
                for i in range(JOIN_POSITION + 1, N):
                    topology[ids[i]]["leader"] = ids[0]
                topology[behind]["front"] = joiner
            order = ids[:JOIN_POSITION] + [joiner] + ids[JOIN_POSITION:N] \
                if state == "COMPLETED" else ids[:N]
            gaps = [veh.getLanePosition(a) - LENGTH - veh.getLanePosition(b)
                    for a, b in zip(order[:-1], order[1:], strict=True)]
            out["max_gap_m"] = max(out["max_gap_m"], *gaps)
            if state != "COMPLETED" or max(abs(g - DISTANCE) for g in gaps) > 0.5:
                last_bad = t
        if state == "COMPLETED":
            out["settled_s"] = last_bad
    finally:
        libsumo.close()
    return out
