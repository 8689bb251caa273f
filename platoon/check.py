"""``platoon check EXPERIMENT``: validate an experiment against its network, in seconds.

Everything a run would refuse is refused here too (the same :func:`~platoon.sumo.
sumo_setup` and :meth:`~platoon.sumo.SumoPlant.start`: the configuration as SUMO resolves
it, the route, the lanes, the warm-up and the insertion of every member), and then the plant
is closed without a single controlled step. What it prints: the route (where it came from,
its edges with the lane chosen on each, its length, the traffic lights on it), where each
member is inserted, and the traffic the platoon meets at that moment.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from platoon.config import Experiment, load_experiment

__all__ = ["CheckResult", "check_experiment"]

#: Route edges listed one per line; longer routes show the first and the last ones.
MAX_EDGES_SHOWN = 24


@dataclass
class CheckResult:
    """What :func:`check_experiment` found (``lines`` is what ``platoon check`` prints)."""

    experiment: Experiment
    lines: list[str] = field(default_factory=list)
    route_edges: list[str] = field(default_factory=list)
    route_lanes: list[int] = field(default_factory=list)
    exit_lanes: list[int] = field(default_factory=list)
    route_length_m: float = 0.0
    starts: list[tuple[str, int, float]] = field(default_factory=list)
    traffic: dict[str, object] = field(default_factory=dict)
    wall_s: float = 0.0
    #: what the scripted leader will do at the route's signals
    #: (:func:`platoon.signals.predict_leader`), None without signals or for a traffic leader
    signal_prediction: dict | None = None


def check_experiment(path: str | Path, overrides: dict | None = None) -> CheckResult:
    """Validate ``path`` against its network and describe what the run will meet.

    Parameters
    ----------
    path : path of the experiment file
    overrides : dict, optional
        Merged over the file's tables (as ``platoon run`` does).

    Returns
    -------
    CheckResult

    Raises
    ------
    InputError
        Whatever a run would refuse before simulating (one message naming the file and field).
    """
    started = time.perf_counter()
    exp = load_experiment(path, overrides)
    from platoon.control import build_protocol
    from platoon.leader import leader_profile

    build_protocol(exp, leader_profile(exp), str(path))  # the law's own checks, as a run does
    res = CheckResult(exp)
    out = res.lines
    out.append(f"{path}: {exp.name!r}, plant {exp.plant}, {exp.n} vehicles, "
               f"{exp.duration_s:g} s at step {exp.step_s:g} s, leader {exp.leader.profile}")
    if exp.plant != "sumo":
        out.append("  ideal plant: no network to check (the file is valid)")
        res.wall_s = time.perf_counter() - started
        out.append(f"checked in {res.wall_s:.2f} s")
        return res
    from platoon.sumo import SumoPlant, sumo_setup

    setup = sumo_setup(exp, str(path))
    with SumoPlant(setup) as plant:
        snap = plant.start()
        road = plant.road
        res.route_edges, res.route_lanes = list(road.edges), list(road.lanes)
        res.exit_lanes = list(road.exit_lanes)
        res.route_length_m = float(road.length_m)
        res.starts = plant.start_places()
        res.traffic = plant.traffic()
        live = plant.signals()
        programmes = live.programmes if live is not None else {}
    out.append(f"network: {road.net_file}")
    out.append(f"route: {road.source}; {len(road.edges)} edges, {road.length_m:.1f} m")
    shown = range(len(road.edges)) if len(road.edges) <= MAX_EDGES_SHOWN else [
        *range(MAX_EDGES_SHOWN - 2), -1, len(road.edges) - 2, len(road.edges) - 1]
    for k in shown:
        if k < 0:
            out.append(f"  ... {len(road.edges) - MAX_EDGES_SHOWN + 1} edges more ...")
            continue
        e, lane = road.edges[k], road.lanes[k]
        change = ""
        if road.exit_lanes and road.exit_lanes[k] != lane:
            change = f" -> {road.exit_lanes[k]} (the platoon changes lanes here, as a unit)"
        out.append(f"  {road.offsets[k]:9.1f} m  edge {e}  lane {lane}{change}  "
                   f"({road.lane_lengths[k]:.1f} m)")
    if road.stop_lines:  # each signal, its programme and what the leader does there
        from platoon.leader import leader_profile
        from platoon.signals import describe

        said, res.signal_prediction = describe(road.stop_lines, programmes, exp,
                                               leader_profile(exp), float(snap.position_m[0]))
        out += said
    else:
        out.append("  traffic lights: none")
    out.append(f"members (inserted after a {setup.warmup_s:g} s warm-up, at SUMO time "
               f"{res.traffic['sumo_time_s']:.2f} s):")
    for i, vid in enumerate(setup.vehicle_ids):
        edge, lane, pos = res.starts[i]
        out.append(f"  {vid}: x = {snap.position_m[i]:.2f} m on the route (edge {edge} lane "
                   f"{lane} at {pos:.2f} m), {snap.speed_mps[i]:.2f} m/s")
    if exp.leader.profile == "traffic":
        attrs = {**(setup.vtype_attrs or {}), **(setup.leader_vtype_attrs or {})}
        out.append("leader: driven by SUMO's car following" + (
            " (" + ", ".join(f"{k}={v}" for k, v in attrs.items()) + ")" if attrs
            else " (SUMO's default vType: Krauss, sigma 0.5)"))
    t = res.traffic
    speed = t["mean_speed_on_route_mps"]
    speed_text = "" if math.isnan(speed) else f", mean speed {speed:.1f} m/s"
    out.append(f"traffic: {t['others_total']} other vehicles in the simulation, "
               f"{t['others_on_route']} on the route's edges{speed_text}, {t['ahead_on_path']} "
               f"ahead of the leader on its lanes; {t['pending']} more to depart"
               + ("" if setup.background_traffic else " (background traffic off)"))
    if t["types_on_route"]:
        out.append("  on the route by vType: " + ", ".join(
            f"{k} {n}" for k, n in sorted(t["types_on_route"].items(), key=lambda kv: -kv[1])))
    res.wall_s = time.perf_counter() - started
    out.append(f"checked in {res.wall_s:.2f} s")
    return res
