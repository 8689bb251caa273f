"""From an experiment to the SUMO plant's :class:`~platoon.sumo.SumoSetup` (no libsumo here).

Where the platoon drives comes from the named scenario's ``scenario.toml`` (route, lane, the
leader's departure position, warm-up) unless the experiment's ``[sumo]`` table overrides it,
or from the user's own network: ``sumocfg`` plus ``route`` or ``edges``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from platoon.config import Experiment, initial_state
from platoon.errors import InputError
from platoon.scenarios import load_scenario


def sumo_setup(exp: Experiment, file: str = "<experiment>", out_dir: Path | None = None):
    """The :class:`~platoon.sumo.SumoSetup` of ``exp`` (outputs go to ``out_dir``)."""
    from platoon.sumo import SumoSetup

    s = exp.sumo
    base = Path(exp.base_dir) if exp.base_dir else Path.cwd()
    warmup = 0.0
    scenario_file = None
    if s.sumocfg is not None:
        sumocfg = Path(s.sumocfg)
        if not sumocfg.is_absolute():
            sumocfg = base / sumocfg
        if s.route is None and s.edges is None:
            raise InputError("a user network (sumo.sumocfg) needs sumo.route or sumo.edges",
                             file=file, field="sumo.route")
        route, edges = s.route, s.edges
        lane = s.lane if s.lane is not None else 0
        depart = s.depart_pos_m
    else:
        try:
            sc = load_scenario(s.scenario, near=base)
        except InputError as exc:
            raise InputError(str(exc), file=file, field=None) from None
        sumocfg = sc.sumocfg
        scenario_file = sc.directory / "scenario.toml"
        route, edges = (s.route, s.edges) if (s.route or s.edges) else (sc.route, sc.edges)
        lane = s.lane if s.lane is not None else sc.lane
        depart = s.depart_pos_m if s.depart_pos_m is not None else sc.depart_pos_m
        warmup = sc.warmup_s
    if route is not None and edges is not None:
        raise InputError("give sumo.route or sumo.edges, not both", file=file,
                         field="sumo.edges")
    x0, v0 = initial_state(exp)
    lengths = np.asarray(exp.platoon.length_m, float)
    if depart is None:  # the whole platoon starts on the route, its last member at 0
        depart = float(x0[0] - x0[-1])
    positions = x0 - x0[0] + depart
    if positions[-1] < 0:
        raise InputError(
            f"the platoon ({x0[0] - x0[-1] + lengths[-1]:.1f} m long) does not fit behind the "
            f"leader's departure position {depart!r} m; raise sumo.depart_pos_m to at least "
            f"{x0[0] - x0[-1]:.1f} on a road that long, or use fewer vehicles",
            file=file, field="sumo.depart_pos_m")
    out = Path(out_dir) if out_dir is not None else None
    try:
        return SumoSetup(
            sumocfg=sumocfg,
            route_id=route,
            route_edges=tuple(edges) if edges is not None else None,
            lane=int(lane),
            lengths_m=lengths,
            min_gap_m=exp.platoon.min_gap_m,
            accel_max_mps2=np.asarray(exp.platoon.accel_max_mps2, float),
            decel_max_mps2=np.asarray(exp.platoon.decel_max_mps2, float),
            initial_positions_m=positions,
            initial_speeds_mps=v0,
            step_s=exp.step_s,
            seed=exp.seed,
            speed_mode=s.speed_mode,
            lane_change_mode=s.lane_change_mode,
            collision_action=s.collision_action,
            collision_mingap_factor=s.collision_mingap_factor,
            check_junctions=s.check_junctions,
            time_to_teleport_s=s.time_to_teleport_s,
            stop_on_collision=s.stop_on_collision,
            lag_s=exp.actuation.lag_s,
            leader_mode="traffic" if exp.leader.profile == "traffic" else "commanded",
            vehicle_ids=tuple(exp.platoon.ids) if exp.platoon.ids else None,
            warmup_s=warmup,
            fcd_output=out / "fcd.xml" if (s.fcd_output and out) else None,
            emission_output=out / "emissions.xml" if (s.emission_output and out) else None,
            log_emissions=s.log_emissions,
            extra_args=tuple(s.extra_args),
            scenario_file=scenario_file,
        )
    except InputError as exc:
        if exc.file is None:
            field = f"sumo ({exc.field})" if exc.field else "sumo"
            msg = str(exc).split(": ", 1)[-1] if exc.field else str(exc)
            raise InputError(msg, file=file, field=field) from None
        raise
