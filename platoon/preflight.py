"""Everything checked before a run starts: its inputs, its road and what it would cost.

``platoon run``, ``compare`` and ``sweep`` call :func:`check_run` for every run before the
first one starts, so a bad leader CSV, an unknown route, a platoon longer than its road or a
run that would take days is refused with one message (exit 2) instead of failing, or
hanging, half-way through.

Resource limits
---------------
:func:`estimate` predicts a run's cost from the resolved experiment; :func:`check_resources`
refuses it when any figure exceeds :data:`LIMITS`, unless the user passes ``--allow-large``
(``allow_large=True``).  The per-unit costs are measurements on this project's 2-core VM
(``benchmarks/README.md``):

==================  ==========================================  ===================
figure              estimate                                    limit
==================  ==========================================  ===================
vehicle-steps       ``steps * size``                            1e9
logged rows         ``ceil(steps / log_every) * size``          2e8 (about 6 GiB)
memory              ``size * 4 KiB + 128 MiB``                  4 GiB
report              ``size * 6 ms`` (analytic Gamma, plots)      30 s
==================  ==========================================  ===================
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from platoon.config import Experiment
from platoon.errors import InputError

#: Measured costs (2-core VM, see benchmarks/README.md).
US_PER_VEHICLE_STEP = {"ideal": 0.3, "sumo": 6.0}
#: lz4 Parquet, ~27 bytes per row on a SUMO platoon; 32 leaves room for the extra columns.
BYTES_PER_ROW = 32
BYTES_PER_VEHICLE = 4096
BASE_MEMORY_BYTES = 128 * 2**20
#: The run report's cost grows with the platoon (analytic Gamma: one sparse solve per
#: frequency of an n x n system; a speed trace per vehicle): 63 s measured at n = 10000.
REPORT_S_PER_VEHICLE = 6e-3


@dataclass(frozen=True)
class Limits:
    """Documented upper bounds of one run (override with ``--allow-large``)."""

    vehicle_steps: float = 1e9
    logged_rows: float = 2e8
    memory_bytes: float = 4 * 2**30
    report_s: float = 30.0


LIMITS = Limits()


@dataclass(frozen=True)
class Estimate:
    """What a run would cost: the figures :data:`LIMITS` bounds, and the wall time."""

    vehicle_steps: float
    logged_rows: float
    log_bytes: float
    memory_bytes: float
    report_s: float
    wall_s: float


def estimate(exp: Experiment) -> Estimate:
    """The predicted cost of ``exp`` (floats: nonsense inputs must not overflow here).

    Parameters
    ----------
    exp : a validated, resolved experiment.

    Returns
    -------
    Estimate
    """
    n = float(exp.platoon.size)
    steps = exp.duration_s / exp.step_s
    rows = math.ceil(steps / exp.output.log_every) * n if math.isfinite(steps) else math.inf
    report_s = n * REPORT_S_PER_VEHICLE if exp.output.report else 0.0
    wall = steps * n * US_PER_VEHICLE_STEP[exp.plant] * 1e-6 + report_s
    return Estimate(vehicle_steps=steps * n, logged_rows=rows, log_bytes=rows * BYTES_PER_ROW,
                    memory_bytes=n * BYTES_PER_VEHICLE + BASE_MEMORY_BYTES, report_s=report_s,
                    wall_s=wall)


def _size(nbytes: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 2**10:.3g} KiB"


def _duration(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.3g} h"
    return f"{seconds:.3g} s"


def check_resources(exp: Experiment, file: str, *, allow_large: bool = False,
                    limits: Limits | None = None) -> Estimate:
    """Refuse a run whose estimate exceeds ``limits`` (unless ``allow_large``).

    Parameters
    ----------
    exp : a validated, resolved experiment.
    file : the file named in the message.
    allow_large : the user's explicit override (``--allow-large``).
    limits : the bounds (default :data:`LIMITS`).

    Returns
    -------
    Estimate

    Raises
    ------
    InputError
        Naming the figure, its estimate, the limit and the fields that drive it.
    """
    est = estimate(exp)
    if allow_large:
        return est
    limits = limits if limits is not None else LIMITS
    n, steps = exp.platoon.size, est.vehicle_steps / exp.platoon.size
    wall = f"estimated {_duration(est.wall_s)} of computing"
    checks = (
        (est.vehicle_steps > limits.vehicle_steps, "duration_s",
         f"{steps:.3g} steps (duration_s {exp.duration_s!r} / step_s {exp.step_s!r}) x {n} "
         f"vehicles = {est.vehicle_steps:.3g} vehicle-steps exceeds the limit of "
         f"{limits.vehicle_steps:.3g} ({wall}); shorten duration_s, raise step_s or use fewer "
         "vehicles"),
        (est.logged_rows > limits.logged_rows, "output.log_every",
         f"{est.logged_rows:.3g} logged rows ({_size(est.log_bytes)} of trajectories) exceed "
         f"the limit of {limits.logged_rows:.3g}; raise output.log_every (now "
         f"{exp.output.log_every}), shorten duration_s or use fewer vehicles"),
        (est.memory_bytes > limits.memory_bytes, "platoon.size",
         f"{n} vehicles need about {_size(est.memory_bytes)} of memory, above the limit of "
         f"{_size(limits.memory_bytes)}; use fewer vehicles"),
        (est.report_s > limits.report_s, "output.report",
         f"the report of {n} vehicles (analytic Gamma, per-vehicle plots) would take about "
         f"{_duration(est.report_s)}, above the limit of {_duration(limits.report_s)}; set "
         "[output] report = false (metrics.json is still written) or use fewer vehicles"),
    )
    for too_big, field, message in checks:
        if too_big:
            raise InputError(message + "; or pass --allow-large to run it anyway", file=file,
                             field=field)
    return est


def check_run(exp: Experiment, file: str, *, allow_large: bool = False,
              roads: dict | None = None) -> Estimate:
    """Everything about one run that can be refused before it starts.

    The resource estimate, the leader profile (its CSV read and checked), the protocol (the
    paper's assumptions) and, on the SUMO plant, the road: route, edges and lane known, and
    the platoon fitting on it.  No simulator is started (libsumo is not imported).

    Parameters
    ----------
    exp : a validated, resolved experiment.
    file : the experiment (or sweep) file named in messages.
    allow_large : override the resource limits.
    roads : optional cache of roads already read (a sweep's runs share their network).

    Returns
    -------
    Estimate

    Raises
    ------
    InputError
    """
    from platoon.control import build_protocol
    from platoon.leader import leader_profile

    est = check_resources(exp, file, allow_large=allow_large)
    leader = leader_profile(exp)
    build_protocol(exp, leader, file)
    if exp.plant == "sumo":
        check_road(exp, file, roads)
    return est


#: ``read_road`` field -> the experiment's ``[sumo]`` key it comes from.
_ROAD_FIELDS = {"route": "route", "edges": "edges", "lane": "lane",
                "depart_pos_m": "depart_pos_m"}


def check_road(exp: Experiment, file: str, roads: dict | None = None) -> None:
    """The SUMO road of ``exp`` exists and holds the platoon (no libsumo).

    An error about a value the user set in ``[sumo]`` (route, edges, lane,
    depart_pos_m) names the user's file and field, not the shipped scenario's file.
    """
    from platoon.sumo import read_road, sumo_setup

    try:
        setup = sumo_setup(exp, file)
    except InputError as exc:
        if exc.field == "sumo.depart_pos_m" and exp.sumo.depart_pos_m is None:
            # the departure position is the scenario's: what the user chose is the size
            raise InputError(f"{exp.platoon.size} vehicles do not fit: {exc.reason}", file=file,
                             field="platoon.size") from None
        raise
    if not setup.source.is_file():
        raise InputError(f"no such SUMO configuration: {setup.source}", file=file,
                         field="sumo.sumocfg" if exp.sumo.sumocfg else "sumo.scenario")
    # the road depends on where the platoon drives, not on the platoon: read it once
    key = repr([getattr(setup, f, None) for f in (
        "sumocfg", "net_file", "route_files", "route_id", "route_edges", "lane", "from_edge",
        "to_edge", "via_edges", "lane_overrides", "vclass")])
    road = roads.get(key) if roads is not None else None
    if road is None:
        try:
            road = read_road(setup)
        except InputError as exc:
            raise _readdress(exc, exp, file) from None
        if roads is not None:
            roads[key] = road
    for edge, lane, length in zip(road.edges, road.lanes, road.lane_lengths, strict=False):
        if not (math.isfinite(length) and length > 0):
            raise InputError(
                f"lane {lane} of edge {edge!r} has length = {length!r} m; a lane length must "
                "be a finite number > 0 (rebuild the network with netconvert)",
                file=str(road.net_file or setup.source), field=f"edge {edge!r}")
    lead = float(setup.initial_positions_m[0])
    if lead >= road.length_m:
        given = exp.sumo.depart_pos_m is not None
        raise InputError(
            f"{exp.platoon.size} vehicles do not fit on this road: the leader would start at "
            f"{lead:g} m, beyond the end of the route ({road.length_m:.2f} m"
            + (f" from sumo.depart_pos_m = {exp.sumo.depart_pos_m!r}" if given else "")
            + "); use fewer vehicles, a smaller spacing or a longer route", file=file,
            field="sumo.depart_pos_m" if given else "platoon.size")


def _readdress(exc: InputError, exp: Experiment, file: str) -> InputError:
    """Name the user's file and ``[sumo]`` field when the user set the offending value."""
    key = _ROAD_FIELDS.get(exc.field or "")
    value = getattr(exp.sumo, key) if key else None
    if key is None or (value is None and exp.sumo.sumocfg is None and exp.sumo.net is None):
        return exc
    shown = f"{value!r}: " if value is not None else ""
    return InputError(f"{shown}{exc.reason}", file=file, field=f"sumo.{key}")


def with_partial_outputs(setup):
    """A SUMO setup whose own output files (fcd, emissions) go to hidden temporary names.

    SUMO writes them while it runs; :func:`platoon.rundir.publish_partials` renames them
    to their final names when the run ends cleanly, so a killed run never leaves a truncated
    ``fcd.xml`` under its final name.
    """
    from platoon.rundir import partial_name

    changes = {name: partial_name(Path(getattr(setup, name)))
               for name in ("fcd_output", "emission_output") if getattr(setup, name) is not None}
    return dataclasses.replace(setup, **changes) if changes else setup


#: SUMO plant fields -> the experiment field a user changes to fix them.
_PLANT_FIELDS = {"initial_positions_m": "initial", "initial_speeds_mps": "initial.speed_mps",
                 "depart_pos_m": "sumo.depart_pos_m", "route": "sumo.route",
                 "edges": "sumo.edges", "lane": "sumo.lane"}


def blame_user(exc: InputError, exp: Experiment, file: str) -> InputError:
    """Re-address a refusal raised while SUMO starts (against a scenario file or sumocfg) to
    the user's experiment file and the field that chose it; SUMO's file stays named in the
    message, and SUMO's own text stays below the first line."""
    if exp.plant != "sumo" or exc.file is None or exc.file == file:
        return exc
    text = exc.reason
    first, _, rest = text.partition("\n")
    if exc.field in _PLANT_FIELDS:
        field = _PLANT_FIELDS[exc.field]
    elif "SUMO refused to start" in first and exp.sumo.extra_args:
        field = "sumo.extra_args"
    else:
        field = ("sumo.sumocfg" if exp.sumo.sumocfg else "sumo.net" if exp.sumo.net
                 else "sumo.scenario")
    where = f"SUMO file {exc.file}" + (f", plant field {exc.field}" if exc.field else "")
    message = f"{first} ({where})" + (f"\n{rest}" if rest else "")
    return InputError(message, file=file, field=field)
