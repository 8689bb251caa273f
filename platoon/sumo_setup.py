"""From an experiment to the SUMO plant's :class:`~platoon.sumo.SumoSetup` (no libsumo here).

Where the platoon drives comes from the named scenario's ``scenario.toml`` (route, lane, the
leader's departure position, warm-up) unless the experiment's ``[sumo]`` table overrides it,
or from the user's own network: ``sumocfg`` plus ``route``, ``edges`` or ``from_edge`` /
``to_edge``. Every path in the experiment file (``sumocfg``, a ``scenario`` given as a
directory) is relative to the experiment file, not to the working directory. A user network
gets the same traffic settings as a shipped scenario: ``warmup_s``, ``background_traffic``,
the members' and the traffic leader's vType attributes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from platoon.config import NATIVE_PROTOCOLS, Experiment, initial_state, spacing_policy
from platoon.errors import InputError
from platoon.scenarios import load_scenario


def _scenario_ref(name: str, base: Path) -> str | Path:
    """A scenario name as it is, a path (anything with a separator or a dot) relative to
    ``base`` (the experiment file's directory)."""
    p = Path(name)
    if len(p.parts) == 1 and not p.suffix and not name.startswith("."):
        return name
    return p if p.is_absolute() else base / p


def sumo_setup(exp: Experiment, file: str = "<experiment>", out_dir: Path | None = None):
    """The :class:`~platoon.sumo.SumoSetup` of ``exp``.

    Parameters
    ----------
    exp : Experiment
    file : str
        The experiment file, named in error messages.
    out_dir : Path, optional
        The run directory: SUMO outputs (``sumo.log``, fcd, emissions) go there.

    Raises
    ------
    InputError
        An inconsistent ``[sumo]`` table (the message names the file and the field).
    """
    from platoon.sumo import SumoSetup

    s = exp.sumo
    base = Path(exp.base_dir) if exp.base_dir else Path.cwd()
    warmup = 0.0
    background = True
    scenario_file = None
    ways = [k for k in ("route", "edges", "from_edge") if getattr(s, k) is not None]
    if len(ways) > 1:
        raise InputError(f"give one of sumo.route, sumo.edges and sumo.from_edge, not "
                         f"{' and '.join('sumo.' + w for w in ways)}", file=file,
                         field=f"sumo.{ways[1]}")
    if (s.from_edge is None) != (s.to_edge is None):
        raise InputError("sumo.from_edge and sumo.to_edge go together", file=file,
                         field="sumo.to_edge" if s.to_edge is None else "sumo.from_edge")
    if s.via_edges and s.from_edge is None:
        raise InputError("sumo.via_edges needs sumo.from_edge and sumo.to_edge", file=file,
                         field="sumo.via_edges")
    if s.sumocfg is not None:
        sumocfg = Path(s.sumocfg)
        if not sumocfg.is_absolute():
            sumocfg = base / sumocfg
        if not ways:
            raise InputError("a user network (sumo.sumocfg) needs sumo.route, sumo.edges or "
                             "sumo.from_edge and sumo.to_edge", file=file, field="sumo.route")
        route, edges, from_edge = s.route, s.edges, s.from_edge
        lane = s.lane
        depart = s.depart_pos_m
    else:
        try:
            sc = load_scenario(_scenario_ref(s.scenario, base), near=base)
        except InputError as exc:
            raise InputError(str(exc), file=file, field=None) from None
        sumocfg = sc.sumocfg
        scenario_file = sc.directory / "scenario.toml"
        route, edges, from_edge = ((s.route, s.edges, s.from_edge) if ways
                                   else (sc.route, sc.edges, None))
        # the scenario's lane and departure position describe its own route: with another
        # route the lane is chosen from the connections and the platoon starts at its start
        lane = s.lane if (s.lane is not None or ways) else sc.lane
        depart = s.depart_pos_m if (s.depart_pos_m is not None or ways) else sc.depart_pos_m
        warmup = sc.warmup_s
        background = sc.background_traffic
    if s.warmup_s is not None:
        if s.warmup_s < 0:
            raise InputError(f"{s.warmup_s!r} is not allowed; must be >= 0 (seconds of SUMO "
                             "time before the platoon departs)", file=file,
                             field="sumo.warmup_s")
        warmup = s.warmup_s
    if s.background_traffic is not None:
        background = s.background_traffic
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
            lane=None if lane is None else int(lane),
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
            lag_model=exp.actuation.lag_model,
            **native_controller(exp, file),
            leader_mode="traffic" if exp.leader.profile == "traffic" else "commanded",
            vehicle_ids=tuple(exp.platoon.ids) if exp.platoon.ids else None,
            warmup_s=warmup,
            from_edge=from_edge,
            to_edge=s.to_edge if from_edge is not None else None,
            via_edges=tuple(s.via_edges) if from_edge is not None else (),
            lane_overrides=dict(s.lanes) if s.lanes else None,
            background_traffic=background,
            vtype_attrs=dict(s.vtype) if s.vtype else None,
            leader_vtype_attrs=dict(s.leader_vtype) if s.leader_vtype else None,
            log_file=out / "sumo.log" if out is not None else None,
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


#: The CC model caps a vehicle's speed at its cruise speed ``ccds`` (default 14 m/s) even when
#: a CACC is active (``setChosenSpeedFactor``); the CACCs get one no road reaches [m/s].
NO_CRUISE_LIMIT = "100"


def native_controller(exp: Experiment, file: str = "<experiment>") -> dict:
    """``native``, ``native_vtype`` and ``native_settings`` of a SUMO-native controller: the
    followers' car-following model and its parameters, from the same tables as the Python
    peers (``[controller.acc]``, ``[controller.path_cacc]``, ``[controller.ploeg_cacc]``) and
    the spacing policy.  Empty for a Python law."""
    name = exp.controller.protocol
    if name not in NATIVE_PROTOCOLS:
        return {}
    c = exp.controller
    gap0, headway = spacing_policy(exp)
    for label, arr in (("platoon.headway_s", headway), ("platoon.spacing_m", gap0)):
        if np.ptp(arr[1:]) > 0:
            raise InputError(f"{name!r} takes one value for every follower; got "
                             f"{arr[1:].tolist()!r}", file=file, field=label)
    h, g = float(headway[-1]), float(gap0[-1])
    fmt = repr
    if name in ("sumo-acc", "sumo-cacc"):  # desired gap: minGap + tau v (Milanes & Shladover)
        model = "ACC" if name == "sumo-acc" else "CACC"
        return {"native": name, "native_vtype": (("carFollowModel", model), ("tau", fmt(h)),
                                                 ("minGap", fmt(g)))}
    vtype = [("carFollowModel", "CC")]
    if name == "cc-acc":
        p = c.acc
        vtype += [("lambda", fmt(p.lambda_per_s)), ("kp", fmt(p.cruise_kp)),
                  ("ccAccel", fmt(p.cruise_accel_mps2)), ("ccDecel", fmt(p.cruise_decel_mps2))]
        settings = [("ccac", "1"), ("ccds", fmt(p.cruise_speed_mps)), ("ccaht", fmt(h))]
    elif name == "cc-path-cacc":
        p = c.path_cacc
        vtype += [("c1", fmt(p.c1)), ("xi", fmt(p.xi)), ("omegaN", fmt(p.omega_n)),
                  ("constSpacing", fmt(g))]
        settings = [("ccac", "2"), ("ccsp", fmt(g)), ("ccds", NO_CRUISE_LIMIT)]
    elif name == "cc-consensus":
        p = c.consensus
        if (p.b, p.k_leader, p.k_predecessor, p.k_first) != (1.8, 0.08, 0.86, 0.46) or \
                h != 0.8 or g != 15.0:
            raise InputError("SUMO's CC model runs its consensus CACC with its built-in gains "
                             "(b 1.8, k 0.08 / 0.86 / 0.46), headway 0.8 s and standstill "
                             "15 m only; use the Python 'consensus' for other values",
                             file=file, field="controller.consensus")
        settings = [("ccac", "5"), ("ccps", str(exp.n)), ("ccds", NO_CRUISE_LIMIT)]
    else:
        p = c.ploeg_cacc
        vtype += [("ploegH", fmt(h)), ("ploegKp", fmt(p.kp)), ("ploegKd", fmt(p.kd))]
        settings = [("ccac", "4"), ("ccph", fmt(h)), ("ccpkp", fmt(p.kp)),
                    ("ccpkd", fmt(p.kd)), ("ccds", NO_CRUISE_LIMIT)]
    return {"native": name, "native_vtype": tuple(vtype), "native_settings": tuple(settings)}
