"""What the SUMO plant needs (:class:`SumoSetup`, validated) and how an experiment becomes
one (:func:`sumo_setup`); no libsumo here.

From an experiment to the SUMO plant's :class:`~platoon.sumo.SumoSetup` (no libsumo here).

Where the platoon drives comes from the named scenario's ``scenario.toml`` (route, lane, the
leader's departure position, warm-up) unless the experiment's ``[sumo]`` table overrides it,
or from the user's own network: ``sumocfg`` plus ``route``, ``edges`` or ``from_edge`` /
``to_edge``. Every path in the experiment file (``sumocfg``, a ``scenario`` given as a
directory) is relative to the experiment file, not to the working directory. A user network
gets the same traffic settings as a shipped scenario: ``warmup_s``, ``background_traffic``,
the members' and the traffic leader's vType attributes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from platoon.config import NATIVE_PROTOCOLS, Experiment, initial_state, spacing_policy
from platoon.energy import vehicle_settings
from platoon.errors import InputError
from platoon.scenarios import load_scenario
from platoon.sumo.ccfeed import FeedSpec
from platoon.sumo.plain import plain_fields, refuse_network_as_config

if TYPE_CHECKING:
    from platoon.scenarios import Scenario

#: ``--collision.action`` values SUMO accepts.
COLLISION_ACTIONS = ("none", "warn", "teleport", "remove")
#: ``commanded``: the policy drives the leader; ``traffic``: SUMO's car following drives it.
LEADER_MODES = ("commanded", "traffic")
#: Speed mode is a bit set of 7 bits (safe speed, max accel, max decel, right of way, red
#: light, disregard right of way inside intersections, bit6 = 64: disregard the speed limit):
#: 0..127. Measured: 31 → capped at lane limit x speedFactor, 95 → not; libsumo silently
#: masks larger values (128 → 0, 255 → 127, 1000 → 104), so they are refused here.
SPEED_MODE_MAX = 127
#: Controllers SUMO's own C++ runs for the followers: its ACC and CACC car-following models,
#: and the CC model (Plexe's cruise controllers) with its ACC, PATH CACC and Ploeg CACC.
NATIVE_CONTROLLERS = ("sumo-acc", "sumo-cacc", "cc-acc", "cc-path-cacc", "cc-ploeg-cacc",
                      "cc-consensus")
#: The CC model's ``ccac`` codes (``Plexe::ACTIVE_CONTROLLER``).
CC_CONTROLLER_CODES = {"cc-acc": 1, "cc-path-cacc": 2, "cc-ploeg-cacc": 4, "cc-consensus": 5}
#: The CC model's consensus controller holds the data of at most this many cars.
CC_MAX_CARS = 8
#: SUMO's default speed mode (all checks on), used for members left to SUMO.
DEFAULT_SPEED_MODE = 31
#: Lane-change mode is a bit set of 12 bits (strategic, cooperative, speed gain, keep right,
#: respect others, sublane; two bits each): 0..4095.
LANE_CHANGE_MODE_MAX = 4095
#: SUMO's INVALID_DOUBLE_VALUE, returned by getters for a vehicle not on the road.
SUMO_INVALID = -1073741824.0
#: Simulated time allowed for all members to be inserted.
INSERTION_TIMEOUT_S = 10.0
#: |v_SUMO - v_commanded| above which a speed override is reported [m/s].
SPEED_OVERRIDE_TOL_MPS = 1e-6
#: A route's lane change starts at the latest when the leader is this close to the end of
#: the edge where it must be made [m] (half the edge on shorter edges).
LANE_CHANGE_RESERVE_M = 30.0
#: Duration of a ``changeLane`` request [s] (renewed until SUMO reports the new lane).
LANE_CHANGE_HOLD_S = 1.0
#: Default SUMO emergency deceleration; a vType's emergencyDecel is at least its decel.
DEFAULT_EMERGENCY_DECEL_MPS2 = 9.0
#: extra_args that would break the plant's invariants.
_FORBIDDEN_ARGS = {
    "--random": "seeds from the clock (one-second resolution): runs are not reproducible; "
                "use the seed field",
    "--step-length": "set by the step_s field",
    "--seed": "set by the seed field",
    "-c": "the configuration is the sumocfg field",
    "--configuration-file": "the configuration is the sumocfg field",
    "--error-log": "used by the plant to capture SUMO's messages",
    "--step-method.ballistic": "the plant relies on the ballistic update",
}


def _as_array(name: str, value: object, n: int | None, *, positive: bool = False,
              nonneg: bool = False) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{value!r} is not an array of numbers", field=name) from None
    if n is not None and arr.shape != (n,):
        raise InputError(f"has {arr.size} entries, expected {n} (one per member)", field=name)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{arr.tolist()!r} has non-finite entries", field=name)
    if positive and np.any(arr <= 0):
        raise InputError(f"{arr.tolist()!r}: every entry must be > 0", field=name)
    if nonneg and np.any(arr < 0):
        raise InputError(f"{arr.tolist()!r}: every entry must be >= 0", field=name)
    arr.setflags(write=False)
    return arr


#: vType attributes the platoon's own fields set (not overridable through vtype_attrs).
_OWN_VTYPE_ATTRS = ("id", "length", "minGap", "accel", "decel")


def _vtype_attrs(name: str, attrs: object) -> dict[str, str] | None:
    """Validated SUMO vType attributes: identifier names, values as strings."""
    if attrs is None:
        return None
    if not isinstance(attrs, dict):
        raise InputError(f"{attrs!r} is not a table of vType attributes", field=name)
    out = {}
    for k, v in attrs.items():
        if not isinstance(k, str) or not k.replace("_", "a").isalnum() or not k[0].isalpha():
            raise InputError(f"{k!r} is not a SUMO vType attribute name", field=name)
        if k in _OWN_VTYPE_ATTRS:
            raise InputError(f"{k!r} is set by the platoon's own fields (platoon.length_m, "
                             "min_gap_m, accel_max_mps2, decel_max_mps2)", field=f"{name}.{k}")
        if isinstance(v, bool) or not isinstance(v, (str, int, float)):
            raise InputError(f"{v!r} is not a string or a number", field=f"{name}.{k}")
        out[k] = v if isinstance(v, str) else repr(v)
    return out



@dataclass(frozen=True, eq=False)
class SumoSetup:
    """Everything the SUMO plant needs; filled by the configuration layer.

    Arrays are stored as read-only float copies. ``eq=False``: setups compare (and hash) by
    identity, since element-wise array comparison has no single truth value.

    Attributes
    ----------
    sumocfg : Path
        The scenario's SUMO configuration (network, background routes).
    route_id, route_edges, from_edge
        Exactly one: a route id wherever the configuration's route files define it (a
        ``<route>``, or the route of a ``<vehicle>``, ``<flow>`` or ``<trip>`` of that id), the
        edge ids, or ``from_edge`` with ``to_edge`` (and ``via_edges``) routed by sumolib.
    lane : int or None
        Lane index on the route's first edge; ``None``: chosen from the connections (the
        rightmost lane from which the route is driven without a lane change). The lanes along
        the route follow the connections (:func:`platoon.sumo.network.choose_lanes`).
    lengths_m, min_gap_m, accel_max_mps2, decel_max_mps2
        Per-member vehicle length, common minGap, and acceleration limits (positive).
    initial_positions_m : ndarray (N,)
        Front bumpers along the route, leader first and largest, strictly decreasing with
        no overlap (``x_{i-1} - x_i >= length_{i-1}``), all >= 0.
    initial_speeds_mps : ndarray (N,)
    step_s : float
        SUMO step length; also the control period.
    seed : int
        ``--seed``.
    speed_mode, lane_change_mode : int
        Set on every member (speed mode 0: commands are applied exactly; 31 = SUMO's safe
        default, which clips unsafe commands).
    collision_action : {"none", "warn", "teleport", "remove"}
    collision_mingap_factor : float
        0: a collision is real overlap; 1: gaps below minGap count.
    check_junctions : bool
    time_to_teleport_s : float
        -1 disables teleporting of stuck vehicles.
    stop_on_collision : bool
        End control (status ``"collision"``) at the first collision involving a member.
    lag_s : float or ndarray (N,)
        First-order actuator lag ``tau a' = u - a`` per member (the leader's first), as
        :class:`platoon.plant.DiscreteLag` realises it (shared with the ideal ``zoh`` plant):
        ``a_k = e^{-dt/tau} a_{k-1} + (1 - e^{-dt/tau}) u_k``, held over step k; 0 = no lag.
    leader_mode : {"commanded", "traffic"}
        ``traffic``: the leader is left to SUMO's car following (speed mode 31 and never
        commanded, whatever the policy returns for it).
    vehicle_ids : tuple of str, optional
        Default ``platoon.0`` ... ``platoon.N-1``.
    warmup_s : float
        SUMO time simulated before the platoon departs (background traffic fills the road).
    fcd_output, emission_output : Path, optional
        SUMO XML outputs.
    log_emissions : bool
        Add ``fuel_mg_per_s`` and ``co2_mg_per_s`` (SUMO's HBEFA model) to ``Snapshot.extra``.
    extra_args : tuple of str
        Further SUMO options (``--random`` and options the plant sets itself are refused).
    scenario_file : Path, optional
        Named in error messages about the route, lane and positions (e.g. the scenario.toml).
    to_edge : str, optional
    via_edges : tuple of str
    lane_overrides : dict of str to int, optional
        Pins the lane on the edges named (the rest is chosen around them).
    background_traffic : bool
        False: the configuration's route files are not loaded (the platoon drives alone).
    vtype_attrs, leader_vtype_attrs : dict of str to str
        Further SUMO vType attributes of every member (e.g. ``carFollowModel``, ``sigma``,
        ``tau``, ``vClass``) and, over those, of the leader (they matter where SUMO drives: the
        ``traffic`` leader, a released member). ``length``, ``minGap``, ``accel`` and ``decel``
        come from the platoon's own fields.
    log_file : Path, optional
        SUMO's own output (stdout, stderr, warnings) for the plant's lifetime goes here
        (written as a hidden temporary file and renamed into place at :meth:`SumoPlant.close`)
        instead of the terminal.
    native : str, optional
        One of :data:`NATIVE_CONTROLLERS`: SUMO's own C++ drives the followers (the plant
        only feeds them their neighbours' data, observes and logs); the policy's commands for
        them are ignored.
    native_vtype : tuple of (attribute, value)
        Car-following attributes of the followers' vTypes (``carFollowModel`` included).
    native_settings : tuple of (key, value)
        CC-model parameters set on every follower at insertion
        (``vehicle.setParameter(id, "carFollowModel.<key>", value)``).
    net_file : Path, optional
        A plain network instead of ``sumocfg`` (exactly one of the two; ``sumocfg`` is then
        None): SUMO starts with ``-n``, ``route_files`` (``-r``, background traffic) and
        ``additional_files`` (:mod:`platoon.sumo.plain`).
    random_trips_veh_per_h, random_trips_end_s : float
        Background trips of a plain network from SUMO's ``randomTrips.py`` (0: none), from
        SUMO time 0 to ``random_trips_end_s``.
    cut_ins : tuple of :class:`platoon.sumo.strangers.ScriptedCutIn`
        Recorded cut-ins replayed as scripted strangers (``[sumo] cut_ins``).
    native_feed : FeedSpec, optional
        The channel through which the CC model's followers get their neighbours' beacons
        (:mod:`platoon.sumo.ccfeed`).
    traction : platoon.energy.TractionLimit, optional
        The members' power limit (vehicle classes): caps the realised acceleration.
    read_grade : bool
        Read every member's ``getSlope`` each step (``Snapshot.extra["slope_deg"]``) when
        the route has elevation (vehicle classes: the road load's grade term).
    sumo_energy : bool
        Log SUMO's own Energy model's power (``getElectricityConsumption``, W) as
        ``Snapshot.extra["sumo_power_w"]`` (the step that ended at the reading).
    member_vtype, member_params : per member, (attribute, value) pairs of its vType and
        its ``<param>`` children (the vehicle class's mass; SUMO's Energy model).
    """

    sumocfg: Path | None
    route_id: str | None
    route_edges: tuple[str, ...] | None
    lane: int | None
    lengths_m: np.ndarray
    min_gap_m: float
    accel_max_mps2: np.ndarray
    decel_max_mps2: np.ndarray
    initial_positions_m: np.ndarray
    initial_speeds_mps: np.ndarray
    step_s: float
    seed: int
    speed_mode: int = 0
    lane_change_mode: int = 0
    collision_action: str = "warn"
    collision_mingap_factor: float = 0.0
    check_junctions: bool = True
    time_to_teleport_s: float = -1
    stop_on_collision: bool = True
    lag_s: float | np.ndarray = 0.0
    leader_mode: str = "commanded"
    vehicle_ids: tuple[str, ...] | None = None
    warmup_s: float = 0.0
    fcd_output: Path | None = None
    emission_output: Path | None = None
    log_emissions: bool = False
    extra_args: tuple[str, ...] = ()
    scenario_file: Path | None = None
    from_edge: str | None = None
    to_edge: str | None = None
    via_edges: tuple[str, ...] = ()
    lane_overrides: dict[str, int] | None = None
    background_traffic: bool = True
    vtype_attrs: dict[str, str] | None = None
    leader_vtype_attrs: dict[str, str] | None = None
    log_file: Path | None = None
    lag_model: str = "exact"
    native: str | None = None
    native_vtype: tuple[tuple[str, str], ...] = ()
    native_settings: tuple[tuple[str, str], ...] = ()
    net_file: Path | None = None
    route_files: tuple[Path, ...] = ()
    additional_files: tuple[Path, ...] = ()
    random_trips_veh_per_h: float = 0.0
    random_trips_end_s: float = 0.0
    cut_ins: tuple = ()
    native_feed: FeedSpec | None = None
    #: per member: its departure lane (None: the route's) and its own extra vType
    #: attributes (the joiners of manoeuvres, :mod:`platoon.maneuvers`)
    depart_lanes: tuple[int | None, ...] | None = None
    member_vtypes: tuple[dict | None, ...] | None = None
    traction: object | None = None
    read_grade: bool = False
    sumo_energy: bool = False
    member_vtype: tuple[tuple[tuple[str, str], ...], ...] | None = None
    member_params: tuple[tuple[tuple[str, str], ...], ...] | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        if (self.sumocfg is None) == (self.net_file is None):
            raise InputError("give exactly one of sumocfg and net_file", field="sumocfg")
        for name in ("sumocfg", "net_file"):
            if getattr(self, name) is not None:
                s(self, name, Path(getattr(self, name)))
        s(self, "route_files", tuple(Path(p) for p in self.route_files))
        s(self, "additional_files", tuple(Path(p) for p in self.additional_files))
        given = [self.route_id is not None, self.route_edges is not None,
                 self.from_edge is not None]
        if sum(given) != 1:
            raise InputError("give exactly one of route_id, route_edges and from_edge/to_edge",
                             field="route_id")
        if (self.from_edge is None) != (self.to_edge is None):
            raise InputError("from_edge and to_edge go together", field="to_edge")
        for name in ("from_edge", "to_edge"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v):
                raise InputError(f"{v!r} is not an edge id", field=name)
        via = tuple(self.via_edges)
        if not all(isinstance(e, str) and e for e in via):
            raise InputError(f"{list(via)!r} is not a list of edge ids", field="via_edges")
        s(self, "via_edges", via)
        if self.lane_overrides is not None:
            lanes = dict(self.lane_overrides)
            for e, k in lanes.items():
                if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
                    raise InputError(f"{k!r} is not a lane index (an integer >= 0)",
                                     field=f"lanes.{e}")
            s(self, "lane_overrides", {str(e): int(k) for e, k in lanes.items()})
        for name in ("vtype_attrs", "leader_vtype_attrs"):
            s(self, name, _vtype_attrs(name, getattr(self, name)))
        if self.route_id is not None and (not isinstance(self.route_id, str) or not self.route_id):
            raise InputError(f"{self.route_id!r} is not a route id", field="route_id")
        if self.route_edges is not None:
            edges = tuple(self.route_edges)
            if not edges or not all(isinstance(e, str) and e for e in edges):
                raise InputError(f"{self.route_edges!r} is not a non-empty list of edge ids",
                                 field="route_edges")
            s(self, "route_edges", edges)
        for name, hi in (("lane", None), ("seed", None), ("speed_mode", SPEED_MODE_MAX),
                         ("lane_change_mode", LANE_CHANGE_MODE_MAX)):
            value = getattr(self, name)
            if name == "lane" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0 \
                    or (hi is not None and value > hi):
                allowed = "an integer >= 0" if hi is None else f"an integer bit set 0..{hi}"
                raise InputError(f"{value!r} is not allowed ({allowed})", field=name)
            s(self, name, int(value))
        lengths = _as_array("lengths_m", self.lengths_m, None, positive=True)
        n = lengths.size
        if n == 0:
            raise InputError("the platoon needs at least one member", field="lengths_m")
        s(self, "lengths_m", lengths)
        s(self, "accel_max_mps2", _as_array("accel_max_mps2", self.accel_max_mps2, n,
                                            positive=True))
        s(self, "decel_max_mps2", _as_array("decel_max_mps2", self.decel_max_mps2, n,
                                            positive=True))
        s(self, "initial_positions_m", _as_array("initial_positions_m",
                                                 self.initial_positions_m, n))
        s(self, "initial_speeds_mps", _as_array("initial_speeds_mps", self.initial_speeds_mps,
                                                n, nonneg=True))
        lag = self.lag_s
        if isinstance(lag, bool):
            raise InputError(f"{lag!r} is not allowed (seconds >= 0)", field="lag_s")
        s(self, "lag_s", _as_array("lag_s", np.broadcast_to(np.asarray(lag, float), (n,))
                                   if np.ndim(lag) == 0 else lag, n, nonneg=True))
        for name, lo, strict in (("min_gap_m", 0.0, False), ("step_s", 0.0, True),
                                 ("collision_mingap_factor", 0.0, False),
                                 ("warmup_s", 0.0, False)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                    or not math.isfinite(value) or value < lo or (strict and value == lo):
                rel = ">" if strict else ">="
                raise InputError(f"{value!r} is not allowed (a finite number {rel} {lo})",
                                 field=name)
            s(self, name, float(value))
        tt = self.time_to_teleport_s
        if isinstance(tt, bool) or not isinstance(tt, (int, float)) or not math.isfinite(tt) \
                or (tt < 0 and tt != -1):
            raise InputError(f"{tt!r} is not allowed (seconds >= 0, or -1 to disable)",
                             field="time_to_teleport_s")
        if self.collision_action not in COLLISION_ACTIONS:
            raise InputError(f"{self.collision_action!r} is not allowed (one of "
                             f"{', '.join(COLLISION_ACTIONS)})", field="collision_action")
        if self.leader_mode not in LEADER_MODES:
            raise InputError(f"{self.leader_mode!r} is not allowed (one of "
                             f"{', '.join(LEADER_MODES)})", field="leader_mode")
        ids = self.vehicle_ids
        if ids is None:
            ids = tuple(f"platoon.{i}" for i in range(n))
        ids = tuple(ids)
        if len(ids) != n or not all(isinstance(v, str) and v for v in ids):
            raise InputError(f"{list(ids)!r}: need {n} non-empty ids", field="vehicle_ids")
        dup = sorted({v for v in ids if ids.count(v) > 1})
        if dup:
            raise InputError(f"duplicate vehicle ids {dup!r} (ids must be unique)",
                             field="vehicle_ids")
        s(self, "vehicle_ids", ids)
        x = self.initial_positions_m
        if np.any(x < 0):
            raise InputError(
                f"{x.tolist()!r}: every member must start on the route (position >= 0): the "
                "platoon is longer than the road before its leader; start the leader further "
                "along the route", field="initial_positions_m")
        own = np.array([lane is None for lane in self.depart_lanes], dtype=bool) \
            if self.depart_lanes else np.ones(n, dtype=bool)  # joiners start in their lanes
        xo, lo = x[own], lengths[own]
        if xo.size > 1 and np.any(xo[:-1] - xo[1:] < lo[:-1]):
            raise InputError(f"{x.tolist()!r}: must decrease from the leader with x[i-1] - x[i]"
                             " >= length[i-1] (no overlap)", field="initial_positions_m")
        args = tuple(str(a) for a in self.extra_args)
        for a in args:
            key = a.split("=", 1)[0]
            if key in _FORBIDDEN_ARGS:
                raise InputError(f"{a!r} is not allowed: {_FORBIDDEN_ARGS[key]}",
                                 field="extra_args")
        s(self, "extra_args", args)
        for name in ("fcd_output", "emission_output", "scenario_file", "log_file"):
            if getattr(self, name) is not None:
                s(self, name, Path(getattr(self, name)))
        if self.native is not None and self.native not in NATIVE_CONTROLLERS:
            raise InputError(f"{self.native!r} is not allowed (one of "
                             f"{', '.join(NATIVE_CONTROLLERS)})", field="native")
        if self.native == "cc-consensus" and n > CC_MAX_CARS:
            raise InputError(f"{n} members: SUMO's CC model holds the data of at most "
                             f"{CC_MAX_CARS} cars for its consensus CACC (use the Python "
                             "'consensus', which has no limit)", field="platoon.size")
        s(self, "native_vtype", tuple((str(k), str(v)) for k, v in self.native_vtype))
        s(self, "native_settings", tuple((str(k), str(v)) for k, v in self.native_settings))

    @property
    def source(self) -> Path:
        """The file SUMO is started from: the configuration, or the plain network."""
        return self.sumocfg if self.sumocfg is not None else self.net_file

    @property
    def n(self) -> int:
        """Number of members."""
        return int(self.lengths_m.size)

    @property
    def vclass(self) -> str:
        """The members' SUMO vehicle class (lanes are chosen among those open to it)."""
        return (self.vtype_attrs or {}).get("vClass", "passenger")

    @classmethod
    def for_scenario(cls, scenario: Scenario, n: int, *, spacing_m: float = 10.0,
                     speed_mps: float = 25.0, length_m: float = 4.0, min_gap_m: float = 2.0,
                     accel_max_mps2: float = 2.6, decel_max_mps2: float = 4.5,
                     step_s: float = 0.1, seed: int = 42, **kwargs: object) -> SumoSetup:
        """A homogeneous platoon on a :class:`platoon.scenarios.Scenario` (tests, examples).

        Members start ``spacing_m`` apart (gap, bumper to bumper) behind the scenario's
        ``depart_pos_m``, all at ``speed_mps``.
        """
        lengths = np.full(n, float(length_m))
        x = scenario.depart_pos_m - np.arange(n) * (spacing_m + length_m)
        kwargs.setdefault("warmup_s", scenario.warmup_s)
        return cls(
            sumocfg=scenario.sumocfg, route_id=scenario.route,
            route_edges=scenario.edges, lane=scenario.lane, lengths_m=lengths,
            min_gap_m=min_gap_m, accel_max_mps2=np.full(n, accel_max_mps2),
            decel_max_mps2=np.full(n, decel_max_mps2), initial_positions_m=x,
            initial_speeds_mps=np.full(n, float(speed_mps)), step_s=step_s, seed=seed,
            scenario_file=scenario.directory / "scenario.toml", **kwargs)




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
    plain = plain_fields(exp, file, base)  # [sumo] net: a plain network (issue 26)
    if s.sumocfg is not None or plain:
        sumocfg = None
        if s.sumocfg is not None:
            sumocfg = Path(s.sumocfg)
            if not sumocfg.is_absolute():
                sumocfg = base / sumocfg
            refuse_network_as_config(sumocfg, s.sumocfg, file)
        if not ways:
            which = "sumo.sumocfg" if s.sumocfg is not None else "sumo.net"
            raise InputError(f"a user network ({which}) needs sumo.route, sumo.edges or "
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
            cut_ins=scripted_cut_ins(exp, file),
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
            **plain,
            **_joiners(exp),
            **vehicle_settings(exp),
        )
    except InputError as exc:
        if exc.file is None:
            field = f"sumo ({exc.field})" if exc.field else "sumo"
            raise exc.readdressed(file=file, field=field) from None
        raise


def scripted_cut_ins(exp: Experiment, file: str = "<experiment>") -> tuple:
    """The recorded cut-ins of ``[sumo] cut_ins`` (read and checked), or ``()``."""
    if exp.sumo.cut_ins is None:
        return ()
    from platoon.disturbance import load_cut_ins

    path = Path(exp.sumo.cut_ins)
    if not path.is_absolute() and exp.base_dir:
        path = Path(exp.base_dir) / path
    return load_cut_ins(path, exp)
def _joiners(exp: Experiment) -> dict:
    """The departure lanes and vTypes of the joiners of manoeuvres (none: empty)."""
    from platoon.maneuvers import joiner_lanes, joiner_vtypes, members_of

    if not exp.joiners or members_of(exp) == exp.n:  # none, or the platoon alone (checks)
        return {}
    return {"depart_lanes": joiner_lanes(exp), "member_vtypes": joiner_vtypes(exp)}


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
        settings = [("ccac", "2"), ("ccsp", fmt(g)), ("ccds", NO_CRUISE_LIMIT),
                    ("ccup", "1" if p.use_prediction else "0")]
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
    # which of a packet's accelerations the CACCs read (comms.beacon_acceleration)
    settings.append(("ccca", "1" if exp.comms.beacon_acceleration == "controller" else "0"))
    com = exp.comms
    h_s = exp.step_s
    feed = FeedSpec(name) if not com.enabled else FeedSpec(
        name, beacon_steps=max(1, round((com.beacon_interval_s or h_s) / h_s)),
        delay_steps=round(com.delay_s / h_s), loss=com.loss, seed=int(com.seed or 0))
    return {"native": name, "native_vtype": tuple(vtype), "native_settings": tuple(settings),
            "native_feed": feed}
