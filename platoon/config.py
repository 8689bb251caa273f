"""Experiment files: a strictly validated TOML description of one run.

An experiment file names the plant, the horizon, the platoon, its initial state, the leader's
motion, the protocol and its operators, communication, actuation and outputs.  The same file
runs on the ideal double integrator (``plant = "ideal"``) and on SUMO (``plant = "sumo"``,
with the ``[sumo]`` table saying where).  :func:`load_experiment` refuses every unknown key,
wrong type, out-of-range or inconsistent value with one :class:`~platoon.errors.InputError`;
:func:`resolve` writes every default out so that the run's ``config.toml`` reruns it exactly.

Conventions
-----------
* Vehicle 0 is the leader, vehicle i follows i-1.  Positions are front bumpers along the route.
* The desired bumper-to-bumper gap of vehicle i to i-1 is ``spacing_m[i]`` (``spacing_policy
  = "constant"``) or ``standstill_m[i] + headway_s[i] * v_i`` (``"time-headway"``); the
  spacing error is ``e_i = gap_i - desired gap_i``.  The controllers act on ``x - d_ref``
  with ``d_ref_i = -sum_{k<=i} (g_k + length_{k-1})``, ``g`` the constant part of the gap
  (``spacing_m``, or ``standstill_m``), so that with constant spacing
  ``(L_path (x - d_ref))_i = -e_i``.
* ``[controller.L1]`` is the inner operator (acting on positions) and ``[controller.L2]`` the
  outer one (acting on the velocity level): compositional ``u = -L2(v + L1 x) - d/dt L1 x``,
  naive serial ``u = -(L1 + L2) v - L2 L1 x`` and conventional ``u = -L2(v) - L1(x)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from controllers.fallback import FallbackParams
from controllers.peers import (
    CC_STANDSTILL_M,
    CONSENSUS_STANDSTILL_M,
    DEFAULT_HEADWAY_S,
    ACCParams,
    ConsensusParams,
    PathCACCParams,
    PloegCACCParams,
)
from platoon.beacons import check_cc_feed
from platoon.comms.spec import ChannelSpec, resolve_channel, validate_channel
from platoon.errors import InputError
from platoon.leader_drive import check_drive
from platoon.schema import Loader, read_toml, to_toml_dict
from platoon.vehicles import EnergySpec, VehicleClassSpec, apply_vehicle_classes, check_energy

Number = float | tuple[float, ...]

#: The paper's laws (built from the operators L1, L2).
CONSENSUS_PROTOCOLS = ("compositional", "conventional", "naive")
#: The peers platoons use today (``controllers.peers``), with their own parameter tables.
PEER_PROTOCOLS = ("acc", "path-cacc", "ploeg-cacc", "consensus")
#: SUMO's own C++ drives the followers (SUMO plant only): its ACC and CACC car-following
#: models, and the CC model (Plexe) running the same three peers as ``controllers.peers``.
NATIVE_PROTOCOLS = ("sumo-acc", "sumo-cacc", "cc-acc", "cc-path-cacc", "cc-ploeg-cacc",
                    "cc-consensus")
PROTOCOL_NAMES = (*CONSENSUS_PROTOCOLS, *PEER_PROTOCOLS, *NATIVE_PROTOCOLS)
#: The spacing policy each protocol is designed for; another one is refused (``platoon
#: compare`` gives each controller its own).
PROTOCOL_POLICY = {"compositional": "constant", "conventional": "constant", "naive": "constant",
                   "path-cacc": "constant", "acc": "time-headway", "ploeg-cacc": "time-headway",
                   "cc-path-cacc": "constant", "cc-acc": "time-headway",
                   "cc-ploeg-cacc": "time-headway", "sumo-acc": "time-headway",
                   "sumo-cacc": "time-headway", "consensus": "time-headway",
                   "cc-consensus": "time-headway"}
#: The peer law (and parameter table) a CC-model controller runs.
CC_PEER = {"cc-acc": "acc", "cc-path-cacc": "path-cacc", "cc-ploeg-cacc": "ploeg-cacc",
           "cc-consensus": "consensus"}
#: Default time headway of SUMO's own ACC and CACC car-following models (their ``tau``) [s].
SUMO_MODEL_HEADWAY_S = 1.0
#: Unused by constant-spacing laws, written out so that ``config.toml`` is complete.
UNUSED_HEADWAY_S, UNUSED_STANDSTILL_M = 1.0, 2.0


def protocol_defaults(protocol: str) -> dict[str, str | float]:
    """The spacing policy of ``protocol`` and its defaults, the one source of them for
    ``platoon run``, ``sweep`` and ``compare`` (and :func:`experiment_from_dict`).

    Time-headway peers take the headway of SUMO's CC model for their law (ACC 1.5 s, Ploeg
    0.5 s, consensus 0.8 s; ``controllers.peers.DEFAULT_HEADWAY_S``), SUMO's own ACC/CACC
    models their ``tau`` (1 s), and a 2 m standstill gap (consensus: 15 m).

    Parameters
    ----------
    protocol : one of :data:`PROTOCOL_NAMES`.

    Returns
    -------
    dict
        ``spacing_policy``, ``headway_s``, ``standstill_m``.
    """
    policy = PROTOCOL_POLICY[protocol]
    if policy == "constant":
        return {"spacing_policy": policy, "headway_s": UNUSED_HEADWAY_S,
                "standstill_m": UNUSED_STANDSTILL_M}
    peer = CC_PEER.get(protocol, protocol)
    standstill = CONSENSUS_STANDSTILL_M if peer == "consensus" else CC_STANDSTILL_M
    return {"spacing_policy": policy,
            "headway_s": DEFAULT_HEADWAY_S.get(peer, SUMO_MODEL_HEADWAY_S),
            "standstill_m": standstill}


#: What ``platoon compare --controllers`` accepts: the protocols (at the file's operators,
#: order 2) and ``compositional-3``, the lag-aware third-order compositional law
#: (``controller.order = 3``; ``[controller.L3]`` defaults to the file's L2).
CONTROLLER_NAMES = (*PROTOCOL_NAMES, "compositional-3")
TOPOLOGIES = ("predecessor", "bidirectional", "lookahead", "leader-predecessor", "custom")
OPERATOR_KINDS = ("linear", "saturated", "time-varying", "delayed", "gps")
LEADER_PROFILES = ("constant", "step", "sinusoid", "chirp", "braking", "csv", "traffic")

#: Seeds are SUMO's ``--seed`` (a signed 32-bit integer) and numpy's: 0 .. 2**31 - 1.
SEED_MAX = 2**31 - 1
#: Sanity bounds: values beyond these are not a vehicle platoon (and would lose the
#: resolution of the float64 state or allocate absurd arrays before any resource estimate).
#: Platoons this large are refused outright; the documented, overridable limits on run size
#: are in :mod:`platoon.preflight`.
SIZE_MAX = 10_000_000
SPEED_MAX_MPS = 200.0  # 720 km/h
LENGTH_MAX_M = 100.0
DISTANCE_MAX_M = 1e5  # any gap, spacing or position offset: 100 km
#: A run name becomes a directory name: one safe path component (unicode letters allowed).
NAME_PATTERN = r"[^\W_][\w.+=-]*"
NAME_MAX_CHARS = 200


@dataclass(frozen=True)
class PlatoonSpec:
    """The platoon: size, per-vehicle parameters (a number applies to every vehicle).

    ``spacing_policy``, ``headway_s`` and ``standstill_m`` left out are the protocol's own
    (:func:`protocol_defaults`, the one source ``run``, ``sweep`` and ``compare`` read).
    ``matched_spacing_m``: every follower's desired gap at the cruise speed
    (``leader.speed_mps``) is this many metres, whatever the policy: constant spacing gets
    ``spacing_m = matched_spacing_m``, time headway ``headway_s = (matched_spacing_m -
    standstill_m) / leader.speed_mps`` (``platoon compare --matched-spacing GAP``).
    """

    size: int = 10
    length_m: Number = 5.0
    accel_max_mps2: Number = 2.5
    decel_max_mps2: Number = 6.0
    spacing_policy: Literal["constant", "time-headway"] | None = None
    spacing_m: Number = 10.0
    headway_s: Number | None = None
    standstill_m: Number | None = None
    min_gap_m: float = 2.5
    ids: tuple[str, ...] | None = None
    #: Followers at a red (SUMO): ``as-unit`` (they follow their law across, every red
    #: crossing recorded) or ``split`` (:mod:`platoon.signals`); default ``as-unit`` on SUMO.
    at_signal: Literal["as-unit", "split"] | None = None
    #: The comfortable deceleration of a stop at a signal (the ``obey`` leader's, a
    #: splitting follower's test) [m/s^2]; default min(3, decel_max_mps2).
    stop_decel_mps2: float | None = None
    #: each member's vehicle class (one name or N; ``[vehicles]``, :mod:`platoon.vehicles`):
    #: its length, limits, lag, road load, power limit and drafting model
    vehicle_class: str | tuple[str, ...] | None = None
    matched_spacing_m: float | None = None


@dataclass(frozen=True)
class InitialSpec:
    """Initial state: defaults (in formation at the leader's speed) or explicit arrays."""

    speed_mps: Number | None = None
    spacing_error_m: Number = 0.0
    positions_m: tuple[float, ...] | None = None
    speeds_mps: tuple[float, ...] | None = None
    leader_position_m: float = 0.0


@dataclass(frozen=True)
class CruiseSpec:
    """The cruise controller of SUMO's CC model (``MSCFModel_CC::_cc``, Rajamani eq. 5.5 with
    no integral term) as a leader's drive: ``u = clip(kp (v_des - v), -decel_mps2,
    accel_mps2)``, the desired speed ``v_des`` the profile's speed, refreshed every
    ``update_s`` from the profile's ``start_s`` (``step_s``: every step).  Defaults: the CC
    model's (kp 1, ccAccel = ccDecel = 1.5 m/s^2) and Plexe's sinusoidal scenario's 0.1 s."""

    kp: float = 1.0
    accel_mps2: float = 1.5
    decel_mps2: float = 1.5
    update_s: float = 0.1


@dataclass(frozen=True)
class LeaderSpec:
    """Leader motion.

    ``constant``: ``speed_mps``; ``step``: ``speed_mps`` then ``step_to_mps`` from
    ``start_s``; ``sinusoid``: ``speed_mps + amplitude_mps sin(2 pi frequency_hz (t-start_s))``;
    ``chirp``: a linear sweep from ``frequency_hz`` to ``frequency_end_hz`` over the run;
    ``braking``: decelerate at ``decel_mps2`` from ``start_s`` down to ``step_to_mps``;
    ``csv``: ``file`` with columns ``time_s,speed_mps`` (linear interpolation);
    ``traffic``: SUMO's car-following model drives the leader (SUMO plant only).
    """

    profile: Literal[LEADER_PROFILES] = "constant"  # type: ignore[valid-type]
    speed_mps: float = 20.0
    start_s: float = 5.0
    step_to_mps: float | None = None
    amplitude_mps: float = 1.0
    frequency_hz: float = 0.1
    frequency_end_hz: float | None = None
    decel_mps2: float = 3.0
    file: str | None = None
    #: At traffic signals (SUMO): ``obey`` caps the profile by a comfortable stop at a red
    #: (or a yellow it cannot clear) and resumes it at green; ``ignore`` drives the profile
    #: through, every red crossed recorded (:mod:`platoon.signals`). Default ``obey`` on SUMO.
    signals: Literal["obey", "ignore"] | None = None
    #: How the leader is commanded (:mod:`platoon.leader_drive`): ``profile`` (the profile's
    #: acceleration as written), ``fixed-acceleration`` (Plexe's ``set_fixed_acceleration``:
    #: ``-decel_mps2`` from ``start_s`` until the leader itself stands still; ``braking`` to 0
    #: only) or ``cruise-control`` (Plexe's cruise controller tracking the profile's speed,
    #: ``[leader.cruise]``).
    drive: Literal["profile", "fixed-acceleration", "cruise-control"] = "profile"
    cruise: CruiseSpec | None = None


@dataclass(frozen=True)
class OperatorSpec:
    """One first-order operator L_k of the protocol.

    ``linear``: gain * L; ``saturated``: sat(gain * L z) at ``limit``; ``time-varying``:
    D(t) gain L with D_ii = max(sin(omega_i t + phi_i), 0) (explicit ``omega``/``phi`` or drawn
    from ``seed`` in [``omega_min``, ``omega_max``]); ``delayed``: relative feedback with the
    delay ``delay_s`` (outermost only); ``gps``: delayed absolute velocity feedback with
    arrivals from a Poisson process of mean ``mean_interarrival_s`` (outermost only; 0 means
    a fresh sample every step, i.e. ideal absolute feedback).
    """

    kind: Literal[OPERATOR_KINDS] = "linear"  # type: ignore[valid-type]
    gain: float = 1.0
    limit: float | None = None
    omega: tuple[float, ...] | None = None
    phi: tuple[float, ...] | None = None
    omega_min: float = 0.5
    omega_max: float = 2.0
    seed: int | None = None
    delay_s: float = 0.0
    mean_interarrival_s: float = 1.0
    history_compensation: bool = True


@dataclass(frozen=True)
class ControllerSpec:
    """Protocol, topology and the operators.

    ``order = 3`` (compositional only) is the paper's n-th order construction for vehicles
    with a first-order actuator lag ``tau a' = u - a`` (state position, speed, acceleration):
    the closed loop ``(d/dt + L3)(d/dt + L2)(d/dt + L1) x = 0`` asks for a jerk ``j``, which
    the command ``u = a + tau j`` realises; ``[controller.L3]`` is the outermost operator.
    """

    protocol: Literal[PROTOCOL_NAMES] = "compositional"  # type: ignore[valid-type]
    topology: Literal[TOPOLOGIES] = "predecessor"  # type: ignore[valid-type]
    order: int = 2
    lookahead: int = 2
    leader_weight: float = 1.0
    edges: tuple[tuple[float, ...], ...] | None = None
    L1: OperatorSpec = field(default_factory=OperatorSpec)
    L2: OperatorSpec = field(default_factory=OperatorSpec)
    L3: OperatorSpec | None = None
    #: Parameters of the peer laws (``controllers.peers``; defaults: SUMO's CC model's),
    #: written out for the protocol that runs.
    acc: ACCParams | None = None
    path_cacc: PathCACCParams | None = None
    ploeg_cacc: PloegCACCParams | None = None
    consensus: ConsensusParams | None = None
    #: ``[controller.fallback]``: graceful degradation when V2V data goes stale
    #: (:mod:`controllers.fallback`; checked by :func:`platoon.control.check_fallback`)
    fallback: FallbackParams | None = None

    @property
    def operator_labels(self) -> tuple[str, ...]:
        """``("L1", "L2")``, or ``("L1", "L2", "L3")`` for order 3."""
        return ("L1", "L2", "L3")[: self.order]


@dataclass(frozen=True)
class CommsSpec:
    """V2V communication of neighbour signals (including the compositional L1 x).

    With ``enabled = false`` every vehicle knows its neighbours' signals exactly and at once.
    Otherwise a vehicle broadcasts every ``beacon_interval_s`` (a multiple of the step), each
    packet arrives ``delay_s`` later (a multiple of the step) or is lost with probability
    ``loss`` (the ``bernoulli`` channel), or as ``[comms.channel]``'s composed models say
    (:mod:`platoon.comms.spec`); receivers hold the last packet.  With ``radar = true`` the
    relative position and speed of the immediate predecessor are measured on board (current,
    exact) instead.
    """

    enabled: bool = False
    delay_s: float = 0.0
    beacon_interval_s: float | None = None
    loss: float = 0.0
    radar: bool = True
    seed: int | None = None
    #: ``[comms.channel]``: the channel models (:mod:`platoon.comms.spec`)
    channel: ChannelSpec = field(default_factory=ChannelSpec)
    #: What a beacon's acceleration, the one every law reads as the sender's (PATH's and
    #: Ploeg's feed-forward, the lag-aware law's neighbour accelerations, the CC model's
    #: ``useControllerAcceleration``), is: ``controller`` (the sender's controller
    #: acceleration, its last command: the CC model's default) or ``measured`` (the
    #: acceleration it realised over the last step: Plexe's brakedemo).  Receivers predict
    #: positions and speeds with the measured one either way, as the CC model does.
    beacon_acceleration: Literal["controller", "measured"] = "controller"


@dataclass(frozen=True)
class SensingSpec:
    """On-board sensor noise (Gaussian, standard deviations)."""

    position_noise_m: float = 0.0
    speed_noise_mps: float = 0.0


@dataclass(frozen=True)
class ActuationSpec:
    """Actuation: commands are saturated to the vehicle limits, then pass a first-order lag
    ``tau a' = u - a`` (on both sampled plants the discrete
    :class:`platoon.plant.DiscreteLag`).

    ``lag_s`` is a number (every follower) or a list of N (entry 0 is the leader's and must
    equal ``leader_lag_s``); the leader's lag is separate and explicit, ``leader_lag_s``
    (default 0: the leader realises its profile's acceleration as written).
    """

    lag_s: Number = 0.0
    leader_lag_s: float = 0.0
    #: ``exact``: alpha = exp(-h / tau) (the continuous lag sampled exactly); ``plexe``:
    #: alpha = tau / (tau + h), the backward-Euler lag of SUMO's CC model (Plexe).
    lag_model: Literal["exact", "plexe"] = "exact"


@dataclass(frozen=True)
class IdealSpec:
    """Ideal plant: x'' = u; ``rk4`` evaluates the law continuously (method of lines, the
    paper's ODE), ``zoh`` holds the command over each step exactly as SUMO does."""

    integrator: Literal["rk4", "zoh"] = "rk4"


@dataclass(frozen=True)
class SumoSpec:
    """Where and how the platoon drives on SUMO (used when ``plant = "sumo"``).

    The route: a shipped ``scenario`` (a name, or a directory relative to the experiment
    file) or a user ``sumocfg``, with ``route`` (an id wherever SUMO defines it), ``edges``,
    or ``from_edge``/``to_edge`` (+ ``via_edges``). ``lane`` is the first edge's lane (default:
    the scenario's, else chosen from the connections); ``lanes`` pins lanes per edge id.
    ``warmup_s`` and ``background_traffic`` override the scenario's; ``vtype`` and
    ``leader_vtype`` are further SUMO vType attributes of the members and of the leader (e.g.
    ``carFollowModel``, ``sigma``, ``tau``). Paths are relative to the experiment file.
    """

    scenario: str = "highway"
    sumocfg: str | None = None
    route: str | None = None
    edges: tuple[str, ...] | None = None
    from_edge: str | None = None
    to_edge: str | None = None
    via_edges: tuple[str, ...] = ()
    lane: int | None = None
    lanes: dict[str, int] | None = None
    depart_pos_m: float | None = None
    speed_mode: int = 0
    lane_change_mode: int = 0
    collision_action: Literal["none", "warn", "teleport", "remove"] = "warn"
    collision_mingap_factor: float = 0.0
    check_junctions: bool = True
    time_to_teleport_s: float = -1.0
    stop_on_collision: bool = True
    fcd_output: bool = False
    emission_output: bool = False
    log_emissions: bool = False
    extra_args: tuple[str, ...] = ()
    warmup_s: float | None = None
    background_traffic: bool | None = None
    vtype: dict[str, str | float] | None = None
    leader_vtype: dict[str, str | float] | None = None
    #: A plain network instead of ``sumocfg``/``scenario``: the ``.net.xml`` (or ``.gz``),
    #: optional route and additional files, and background trips from SUMO's
    #: ``randomTrips.py`` at this rate [vehicles/h] (:mod:`platoon.sumo.plain`).
    net: str | None = None
    routes: tuple[str, ...] | None = None
    additional: tuple[str, ...] | None = None
    random_trips_veh_per_h: float | None = None
    #: recorded cut-ins replayed as scripted strangers (a ``cut_ins.csv`` that ``platoon
    #: compare`` writes from its reference run; :mod:`platoon.disturbance`)
    cut_ins: str | None = None


@dataclass(frozen=True)
class OutputSpec:
    """What the run writes: every ``log_every``-th step is logged.  ``discard_s``: start-up
    time left out of the strict Lp verdicts and error norms (a run starting off equilibrium
    is judged on its response after the transient, as the definition means)."""

    log_every: int = 1
    report: bool = True
    discard_s: float = 0.0


@dataclass(frozen=True)
class JoinerSpec:
    """A vehicle outside the platoon at the start, that a ``join`` manoeuvre brings in
    (``[[joiners]]``; SUMO plant): it departs with the platoon, in its own lane, and is a
    row of the trajectories from the start (:mod:`platoon.maneuvers`).

    ``lane`` is its lane index on the route's edge where it starts, ``offset_m`` its front
    bumper's position relative to the leader's at departure (negative: behind it),
    ``speed_mps`` its departure speed (default: the leader's initial speed); ``lag_s`` its
    actuator lag (default: the followers'); ``vtype`` more SUMO vType attributes.
    """

    id: str
    lane: int
    offset_m: float
    speed_mps: float | None = None
    length_m: float = 5.0
    accel_max_mps2: float = 2.5
    decel_max_mps2: float = 6.0
    lag_s: float | None = None
    vtype: dict[str, str | float] | None = None


@dataclass(frozen=True)
class ManeuverSpec:
    """One manoeuvre (``[[maneuvers]]``; SUMO plant), a sequence of phases with timeouts
    (:mod:`platoon.maneuvers`): ``join`` (``vehicle`` of ``[[joiners]]`` at ``position``:
    ``"back"``, ``"front"`` or the member index k it takes), ``leave`` (member ``vehicle``
    changes to ``lane`` and drives on, or to ``exit_edge``), ``split`` (platoon ``platoon`` at
    member index ``position``: a new platoon from there) and ``merge`` (platoon ``platoon``
    joins the tail of the one ahead).  It starts at ``start_s``, once manoeuvre ``after`` has
    completed, and (join, merge) once the vehicle that approaches is ``within_m`` of its
    target; ``gap_m`` is the gap kept around a joiner changing lanes (default twice the
    spacing, Plexe's ``JOIN_DISTANCE``) or opened by a split; desired gaps change at
    ``gap_rate_mps``; a phase that has not ended after ``phase_timeout_s`` aborts; a gap has
    settled within ``tolerance_m``; an approaching vehicle closes in at most
    ``approach_speed_mps`` faster than its target.
    """

    kind: Literal["join", "leave", "split", "merge"]
    id: str | None = None
    start_s: float = 0.0
    after: str | None = None
    within_m: float | None = None
    vehicle: str | None = None
    position: int | str | None = None
    platoon: int = 0
    lane: int | None = None
    exit_edge: str | None = None
    gap_m: float | None = None
    gap_rate_mps: float = 1.0
    tolerance_m: float = 0.5
    phase_timeout_s: float = 60.0
    approach_speed_mps: float = 5.0


@dataclass(frozen=True)
class Experiment:
    """One experiment (see the module docstring for the conventions)."""

    name: str = "experiment"
    plant: Literal["ideal", "sumo"] = "ideal"
    duration_s: float = 60.0
    step_s: float = 0.05
    seed: int = 0
    platoon: PlatoonSpec = field(default_factory=PlatoonSpec)
    initial: InitialSpec = field(default_factory=InitialSpec)
    leader: LeaderSpec = field(default_factory=LeaderSpec)
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    comms: CommsSpec = field(default_factory=CommsSpec)
    sensing: SensingSpec = field(default_factory=SensingSpec)
    actuation: ActuationSpec = field(default_factory=ActuationSpec)
    ideal: IdealSpec = field(default_factory=IdealSpec)
    sumo: SumoSpec = field(default_factory=SumoSpec)
    output: OutputSpec = field(default_factory=OutputSpec)
    #: Directory that relative paths in the file (leader CSV, sumocfg) are resolved against.
    base_dir: str | None = None
    #: Vehicle classes by name (:mod:`platoon.vehicles`); the resolved file holds every class
    #: a member uses, complete.
    vehicles: dict[str, VehicleClassSpec] | None = None
    #: Energy accounting of the vehicle classes (:mod:`platoon.energy`).
    energy: EnergySpec | None = None
    #: Vehicles outside the platoon at the start (joiners) and the manoeuvres
    #: (:mod:`platoon.maneuvers`).
    joiners: tuple[JoinerSpec, ...] | None = None
    maneuvers: tuple[ManeuverSpec, ...] | None = None

    @property
    def n(self) -> int:
        return self.platoon.size

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.step_s))


def per_vehicle(value: Number, n: int, field_name: str, file: str | None = None) -> np.ndarray:
    """A number or a list of length ``n`` as an (n,) float array."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(
            f"has {arr.size} entries but the platoon has {n} vehicles; give one number or {n}",
            file=file,
            field=field_name,
        )
    return arr


def load_experiment(path: str | Path, overrides: dict | None = None) -> Experiment:
    """Read, strictly validate and resolve an experiment file.

    Parameters
    ----------
    path : path of the TOML file.
    overrides : optional fields to set over the file's, as ``platoon run --set`` sets them:
        dotted keys (``{"controller.topology": "leader-predecessor"}``) or nested tables
        (``{"controller": {"topology": ...}}``), validated with the file (an unknown or
        misspelt field is refused naming it) — :func:`overrides_table`.
    """
    return experiment_from_dict(read_experiment_data(path, overrides), file=str(path))


def read_experiment_data(path: str | Path, overrides: dict | None = None) -> dict:
    """The tables of an experiment file with ``overrides`` merged over them (not yet
    validated: :func:`experiment_from_dict`), ``base_dir`` set to the file's directory."""
    path = Path(path)
    data = read_toml(path)
    if not data:
        raise InputError("is empty: an experiment file needs at least a name and the tables "
                         "it changes (see sumo_scenarios/experiments/ for examples); an empty "
                         "file would silently run 60 s on defaults", file=str(path))
    if overrides:
        data = merge_tables(data, overrides_table(overrides))
    data.setdefault("base_dir", str(path.resolve().parent))
    return data


def overrides_table(overrides: dict, field: str = "overrides") -> dict:
    """Overrides as nested tables: a dotted key ``"a.b.c"`` is the table path ``a -> b -> c``
    (as ``--set a.b.c=VALUE``); nested tables may be mixed with dotted keys.

    Raises
    ------
    InputError
        A key that is not text or has an empty part (``"a..b"``), or two entries that set
        the same field or a field inside a value (``"platoon": 5`` with ``"platoon.size"``),
        naming ``field`` (``overrides``; the CLI passes ``--set``).
    """
    if not isinstance(overrides, dict):
        raise InputError(f"{overrides!r} is not a table of field = value", field=field)
    out: dict = {}
    for key, value in overrides.items():
        parts = key.split(".") if isinstance(key, str) else None
        if not parts or not all(p.strip() for p in parts):
            raise InputError(f"{key!r} is not a field name (dotted, e.g. "
                             "controller.topology)", field=field)
        if isinstance(value, dict):
            value = overrides_table(value, field)
        node = out
        for k, part in enumerate(parts):
            part = part.strip()
            if k == len(parts) - 1:
                have = node.get(part)
                if part in node and not (isinstance(have, dict) and isinstance(value, dict)):
                    raise InputError(f"{'.'.join(parts)!r} is set twice", field=field)
                node[part] = merge_tables(have, value) if isinstance(have, dict) else value
            else:
                node = node.setdefault(part, {})
                if not isinstance(node, dict):
                    raise InputError(f"{'.'.join(parts[:k + 1])!r} is set to a value and "
                                     f"{key!r} inside it", field=field)
    return out


def experiment_from_dict(data: dict, file: str = "<experiment>") -> Experiment:
    """Validate a nested dict (a parsed experiment file) and resolve every default."""
    exp = Loader(file).load(Experiment, data, "")
    exp = apply_vehicle_classes(exp, data, file)
    exp = _spacing_defaults(exp, file)
    validate(exp, file)
    from platoon.signals import resolve_settings  # traffic signals (issue 26)

    return resolve_settings(resolve(exp, file))


def _spacing_defaults(exp: Experiment, file: str) -> Experiment:
    """The spacing fields the file leaves out, from :func:`protocol_defaults`; then
    ``platoon.matched_spacing_m``: the gap at the cruise speed ``leader.speed_mps`` that
    gives it (see :class:`PlatoonSpec`)."""
    p = exp.platoon
    own = protocol_defaults(exp.controller.protocol)
    fill = {k: v for k, v in own.items() if getattr(p, k) is None}
    if fill:
        p = dataclasses.replace(p, **fill)
    gap = p.matched_spacing_m
    if gap is not None:
        f = "platoon.matched_spacing_m"
        _positive(file, f, gap)
        _at_most(file, f, gap, DISTANCE_MAX_M, f"{DISTANCE_MAX_M / 1000:g} km; farther "
                 "apart is not a platoon")
        if p.spacing_policy == "constant":
            p = dataclasses.replace(p, spacing_m=gap)
        else:
            speed = exp.leader.speed_mps
            if not speed > 0:
                raise InputError(f"{gap!r} m at the cruise speed needs leader.speed_mps > 0 "
                                 f"(got {speed!r}) to give the time-headway policy a headway",
                                 file=file, field=f)
            standstill = per_vehicle(p.standstill_m, p.size, "platoon.standstill_m", file)
            if np.any(standstill[1:] >= gap):
                raise InputError(f"{gap!r} m is not above the standstill gap "
                                 f"{float(standstill[1:].max())!r} m of the time-headway "
                                 "policy (gap = standstill_m + headway_s * speed): give a "
                                 "larger gap or a smaller platoon.standstill_m", file=file,
                                 field=f)
            headway = (gap - standstill) / speed
            headway[0] = headway[1] if headway.size > 1 else headway[0]  # the leader: unused
            p = dataclasses.replace(p, headway_s=tuple(float(h) for h in headway))
    return dataclasses.replace(exp, platoon=p)


def variant_data(data: dict, controller: str) -> dict:
    """An experiment's tables (a parsed file, or a resolved experiment's :func:`to_dict`) under
    another controller of :data:`CONTROLLER_NAMES`: what ``platoon compare`` runs.

    ``controller.protocol`` is set (``compositional-3``: the compositional law at order 3,
    ``[controller.L3]`` defaulting to L2; else order 2); a ``cc-*`` controller runs Plexe's
    lag (``actuation.lag_model = "plexe"``, the CC model's engine).  A spacing policy the
    tables give that the controller is not designed for is dropped with its headway and
    standstill gap, so the controller gets its own (:func:`protocol_defaults`; a run of the
    same tables would refuse it); the spacing fields left out are the controller's own
    either way, as for ``platoon run`` and ``platoon sweep``.  The name gets ``-<controller>``.
    """
    import copy

    out = copy.deepcopy(data)
    ctl = out.setdefault("controller", {})
    if controller == "compositional-3":
        ctl.update(protocol="compositional", order=3)
        ctl.setdefault("L3", copy.deepcopy(ctl.get("L2", {"kind": "linear"})))
    else:
        ctl.update(protocol=controller, order=2)
        ctl.pop("L3", None)
    protocol = ctl["protocol"]
    if protocol.startswith("cc-"):
        out.setdefault("actuation", {})["lag_model"] = "plexe"
    plat = out.get("platoon")
    if isinstance(plat, dict) and plat.get("spacing_policy") not in (
            None, PROTOCOL_POLICY.get(protocol)):
        for key in ("spacing_policy", "headway_s", "standstill_m"):
            plat.pop(key, None)
    out["name"] = f"{out.get('name', 'experiment')}-{controller}"
    return out


def merge_tables(base: dict, over: dict) -> dict:
    """``over`` merged into ``base`` table by table (values of ``over`` win)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def _positive(file: str, name: str, value: float, allow_zero: bool = False) -> None:
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        allowed = ">= 0" if allow_zero else "> 0"
        raise InputError(f"{value!r} is not allowed; must be {allowed}", file=file, field=name)


def _multiple_of_step(file: str, name: str, value: float, step: float) -> None:
    k = value / step
    if abs(k - round(k)) > 1e-9 * max(1.0, k):
        raise InputError(
            f"{value!r} is not a multiple of step_s = {step!r}; use a whole number of steps",
            file=file,
            field=name,
        )


def _shorter_than_run(file: str, name: str, value: float, duration_s: float) -> None:
    if value >= duration_s:
        raise InputError(f"{value!r} is not allowed: not shorter than the run (duration_s = "
                         f"{duration_s!r}), so nothing would ever arrive; use a value < "
                         "duration_s", file=file, field=name)


def _check_length(file: str, name: str, arr: tuple | None, n: int) -> None:
    """An optional per-vehicle list must have one entry per vehicle."""
    if arr is not None and len(arr) != n:
        raise InputError(f"has {len(arr)} entries but the platoon has {n} vehicles",
                         file=file, field=name)


def check_name(name: object, file: str | None, field_name: str) -> None:
    """Refuse a name that would not be one safe file name (it becomes a directory).

    Allowed: letters (unicode included), digits and ``. _ + - =``, starting with a letter or
    digit, at most :data:`NAME_MAX_CHARS` characters — so no ``/``, no ``..``, no empty name.

    Parameters
    ----------
    name : the value given.
    file : the file named in the message.
    field_name : the field named in the message (``name``).

    Raises
    ------
    InputError
    """
    import re

    if not isinstance(name, str) or not re.fullmatch(NAME_PATTERN, name) \
            or len(name) > NAME_MAX_CHARS:
        raise InputError(
            f"{name!r} is not allowed: the name becomes a directory, so it must be one file "
            f"name of letters, digits and . _ + - = (starting with a letter or digit, at most "
            f"{NAME_MAX_CHARS} characters; no '/', no '..', not empty); use --out to choose "
            "where it is written", file=file, field=field_name)


def _check_seed(file: str, name: str, seed: int | None, top: bool = False) -> None:
    """The run's seed is also SUMO's ``--seed`` (0..2**31-1); the seeds of the comms and
    operator draws are numpy's (any integer >= 0)."""
    if seed is None:
        return
    if top and not 0 <= seed <= SEED_MAX:
        raise InputError(f"{seed!r} is not allowed; a seed is an integer in 0..{SEED_MAX} "
                         "(SUMO's --seed is a 32-bit integer)", file=file, field=name)
    if seed < 0:
        raise InputError(f"{seed!r} is not allowed; a seed is an integer >= 0", file=file,
                         field=name)


def _at_most(file: str, name: str, value: Number | None, limit: float, what: str) -> None:
    """Refuse magnitudes beyond a sanity bound (``what`` says why it is nonsense)."""
    if value is None:
        return
    arr = np.abs(np.asarray(value, dtype=float))
    if arr.size and float(arr.max()) > limit:
        raise InputError(f"{value!r} is not allowed; must be at most {limit:g} in magnitude "
                         f"({what})", file=file, field=name)


def _check_sanity(exp: Experiment, file: str) -> None:
    """Values a careful user would call nonsense: refused before any array is allocated."""
    check_name(exp.name, file, "name")
    n = exp.platoon.size
    if n > SIZE_MAX:
        raise InputError(f"{n!r} is not allowed; a platoon has at most {SIZE_MAX:,} vehicles "
                         "(and runs above the resource limits need --allow-large)", file=file,
                         field="platoon.size")
    _check_seed(file, "seed", exp.seed, top=True)
    _check_seed(file, "comms.seed", exp.comms.seed)
    for label in ("L1", "L2"):
        _check_seed(file, f"controller.{label}.seed", getattr(exp.controller, label).seed)
    p, ini, lead = exp.platoon, exp.initial, exp.leader
    speed = f"at most {SPEED_MAX_MPS:g} m/s = {SPEED_MAX_MPS * 3.6:g} km/h for a road vehicle"
    dist = f"{DISTANCE_MAX_M / 1000:g} km; farther apart is not a platoon"
    for name, value, limit, why in (
        ("platoon.length_m", p.length_m, LENGTH_MAX_M, "a vehicle length in metres"),
        ("platoon.spacing_m", p.spacing_m, DISTANCE_MAX_M, dist),
        ("platoon.min_gap_m", p.min_gap_m, DISTANCE_MAX_M, dist),
        ("initial.speed_mps", ini.speed_mps, SPEED_MAX_MPS, speed),
        ("initial.speeds_mps", ini.speeds_mps, SPEED_MAX_MPS, speed),
        ("initial.spacing_error_m", ini.spacing_error_m, DISTANCE_MAX_M, dist),
        ("initial.leader_position_m", ini.leader_position_m, 100 * DISTANCE_MAX_M,
         "10000 km; positions that large lose their float64 resolution"),
        ("leader.speed_mps", lead.speed_mps, SPEED_MAX_MPS, speed),
        ("leader.step_to_mps", lead.step_to_mps, SPEED_MAX_MPS, speed),
        ("leader.amplitude_mps", lead.amplitude_mps, SPEED_MAX_MPS, speed),
    ):
        _at_most(file, name, value, limit, why)
    if ini.positions_m is not None:
        spread = max(ini.positions_m) - min(ini.positions_m)
        if abs(max(ini.positions_m, key=abs)) > 100 * DISTANCE_MAX_M or \
                spread > DISTANCE_MAX_M * max(1, n):
            raise InputError(f"spans {spread:g} m; positions must lie within "
                             f"{100 * DISTANCE_MAX_M / 1000:g} km and the platoon within "
                             f"{DISTANCE_MAX_M / 1000:g} km per vehicle", file=file,
                             field="initial.positions_m")


def validate(exp: Experiment, file: str) -> None:
    """Cross-field checks that the types alone cannot express."""
    _check_sanity(exp, file)
    _positive(file, "duration_s", exp.duration_s)
    _positive(file, "step_s", exp.step_s)
    if exp.step_s > exp.duration_s:
        raise InputError(
            f"{exp.step_s!r} is longer than duration_s = {exp.duration_s!r}",
            file=file,
            field="step_s",
        )
    n = exp.platoon.size
    if n < 2:
        raise InputError(f"{n!r} is not allowed; a platoon needs >= 2 vehicles", file=file,
                         field="platoon.size")
    for name in ("length_m", "accel_max_mps2", "decel_max_mps2"):
        arr = per_vehicle(getattr(exp.platoon, name), n, f"platoon.{name}", file)
        if np.any(arr <= 0):
            raise InputError(f"{getattr(exp.platoon, name)!r} is not allowed; must be > 0",
                             file=file, field=f"platoon.{name}")
    spacing = per_vehicle(exp.platoon.spacing_m, n, "platoon.spacing_m", file)
    if np.any(spacing[1:] < 0):
        raise InputError("must be >= 0", file=file, field="platoon.spacing_m")
    for name, strict in (("headway_s", True), ("standstill_m", False)):
        arr = per_vehicle(getattr(exp.platoon, name), n, f"platoon.{name}", file)
        if not np.all(np.isfinite(arr)) or np.any(arr[1:] <= 0 if strict else arr[1:] < 0):
            raise InputError(f"{getattr(exp.platoon, name)!r} is not allowed; must be a finite "
                             f"number {'>' if strict else '>='} 0 (the time-headway policy's "
                             "gap is standstill_m + headway_s * speed)", file=file,
                             field=f"platoon.{name}")
    _positive(file, "platoon.min_gap_m", exp.platoon.min_gap_m, allow_zero=True)
    if exp.platoon.ids is not None:
        if len(exp.platoon.ids) != n:
            raise InputError(f"has {len(exp.platoon.ids)} ids for {n} vehicles", file=file,
                             field="platoon.ids")
        dup = sorted({i for i in exp.platoon.ids if exp.platoon.ids.count(i) > 1})
        if dup:
            raise InputError(f"duplicate vehicle ids: {', '.join(dup)}", file=file,
                             field="platoon.ids")
    ini = exp.initial
    per_vehicle(ini.spacing_error_m, n, "initial.spacing_error_m", file)
    if ini.speed_mps is not None:
        per_vehicle(ini.speed_mps, n, "initial.speed_mps", file)
    for name in ("positions_m", "speeds_mps"):
        _check_length(file, f"initial.{name}", getattr(ini, name), n)
    if ini.positions_m is not None and np.any(np.diff(ini.positions_m) >= 0):
        raise InputError("must decrease strictly from the leader (index 0) backwards",
                         file=file, field="initial.positions_m")
    lead = exp.leader
    if lead.profile == "csv" and lead.file is None:
        raise InputError("profile 'csv' needs leader.file (columns time_s,speed_mps)",
                         file=file, field="leader.file")
    if exp.sumo.cut_ins is not None and exp.plant != "sumo":
        raise InputError("scripted cut-ins are strangers on SUMO's road; they need plant = "
                         "'sumo'", file=file, field="sumo.cut_ins")
    if lead.profile == "traffic" and exp.plant != "sumo":
        raise InputError("profile 'traffic' needs plant = 'sumo' (SUMO drives the leader)",
                         file=file, field="leader.profile")
    _positive(file, "leader.speed_mps", lead.speed_mps, allow_zero=True)
    _positive(file, "leader.frequency_hz", lead.frequency_hz)
    _positive(file, "leader.decel_mps2", lead.decel_mps2)
    _positive(file, "leader.start_s", lead.start_s, allow_zero=True)
    _positive(file, "leader.amplitude_mps", lead.amplitude_mps, allow_zero=True)
    if lead.step_to_mps is not None:
        _positive(file, "leader.step_to_mps", lead.step_to_mps, allow_zero=True)
    if lead.frequency_end_hz is not None:
        _positive(file, "leader.frequency_end_hz", lead.frequency_end_hz)
    check_drive(exp, file)
    ctl = exp.controller
    if ctl.order not in (2, 3):
        raise InputError(f"{ctl.order!r} is not allowed; 2 (double integrators) or 3 (with "
                         "first-order actuator lag, compositional only)", file=file,
                         field="controller.order")
    if ctl.order == 3:
        if ctl.protocol != "compositional":
            raise InputError(f"order 3 is the compositional law's n-th order construction; "
                             f"protocol {ctl.protocol!r} is second order (use order = 2)",
                             file=file, field="controller.order")
        if ctl.L3 is None:
            raise InputError("order 3 needs the outermost operator [controller.L3] (e.g. "
                             "kind = \"linear\")", file=file, field="controller.L3")
    elif ctl.L3 is not None:
        raise InputError("[controller.L3] is used only with controller.order = 3", file=file,
                         field="controller.L3")
    if ctl.protocol in NATIVE_PROTOCOLS:
        if exp.plant != "sumo":
            raise InputError(f"{ctl.protocol!r} is SUMO's own C++ driving the followers; it "
                             "runs on plant = 'sumo' only (its Python twin on the ideal plant "
                             f"is {CC_PEER.get(ctl.protocol, 'not available')!r})", file=file,
                             field="controller.protocol")
        if ctl.protocol.startswith("cc-") and exp.actuation.lag_model != "plexe":
            raise InputError(f"{ctl.protocol!r}: the CC model's engine is Plexe's first-order "
                             "lag (alpha = h / (tau + h)); set actuation.lag_model = 'plexe' "
                             "so the file says what runs", file=file,
                             field="actuation.lag_model")
        if ctl.protocol.startswith("cc-"):
            check_cc_feed(exp, file)
    want = PROTOCOL_POLICY[ctl.protocol]
    if exp.platoon.spacing_policy != want:
        raise InputError(
            f"protocol {ctl.protocol!r} is designed for spacing_policy = {want!r}, not "
            f"{exp.platoon.spacing_policy!r}; set platoon.spacing_policy = {want!r} "
            "(platoon compare gives each controller its own policy)", file=file,
            field="platoon.spacing_policy")
    for name in PEER_PROTOCOLS:
        table = name.replace("-", "_")
        params = getattr(ctl, table)
        if params is not None:
            for key, value in dataclasses.asdict(params).items():
                if isinstance(value, bool):  # a switch (PATH's use_prediction)
                    continue
                zero_ok = key == "cruise_speed_mps"
                if value < 0 or (value == 0 and not zero_ok):
                    raise InputError(f"{value!r} is not allowed; must be a finite number "
                                     f"{'>=' if zero_ok else '>'} 0", file=file,
                                     field=f"controller.{table}.{key}")
            if name == "path-cacc" and params.xi < 1:
                raise InputError(f"{params.xi!r} is not allowed; PATH's damping ratio must be "
                                 ">= 1 (sqrt(xi^2 - 1))", file=file,
                                 field="controller.path_cacc.xi")
    for label in ctl.operator_labels:
        op: OperatorSpec = getattr(ctl, label)
        f = f"controller.{label}"
        _positive(file, f"{f}.gain", op.gain)
        if op.kind == "saturated":
            if op.limit is None:
                raise InputError("kind 'saturated' needs a limit (> 0)", file=file,
                                 field=f"{f}.limit")
            _positive(file, f"{f}.limit", op.limit)
        for name in ("omega", "phi"):
            _check_length(file, f"{f}.{name}", getattr(op, name), n)
        if op.kind == "time-varying" and op.omega_min > op.omega_max:
            raise InputError(f"omega_min {op.omega_min} > omega_max {op.omega_max}", file=file,
                             field=f"{f}.omega_min")
        if op.kind == "delayed":
            _positive(file, f"{f}.delay_s", op.delay_s)
            _shorter_than_run(file, f"{f}.delay_s", op.delay_s, exp.duration_s)
            if op.delay_s < exp.step_s - 1e-12:
                raise InputError(
                    f"{op.delay_s!r} is shorter than step_s = {exp.step_s!r}: the step must not "
                    "be larger than the delay resolution (use step_s <= delay_s)",
                    file=file, field=f"{f}.delay_s",
                )
        if op.kind == "gps":
            _positive(file, f"{f}.mean_interarrival_s", op.mean_interarrival_s, allow_zero=True)
            if 0 < op.mean_interarrival_s < exp.step_s:
                raise InputError(
                    f"{op.mean_interarrival_s!r} is shorter than step_s = {exp.step_s!r}: the "
                    "step must not be larger than the delay resolution",
                    file=file, field=f"{f}.mean_interarrival_s",
                )
    if ctl.topology == "lookahead" and not 1 <= ctl.lookahead < n:
        raise InputError(f"{ctl.lookahead!r} must be in 1..{n - 1}", file=file,
                         field="controller.lookahead")
    if ctl.topology == "custom" and ctl.edges is None:
        raise InputError("topology 'custom' needs controller.edges = [[i, j, weight], ...] "
                         "(vehicle i listens to vehicle j)", file=file, field="controller.edges")
    if ctl.edges is not None:
        for k, e in enumerate(ctl.edges):
            if len(e) != 3 or not all(float(v).is_integer() for v in e[:2]):
                raise InputError(f"{list(e)!r} is not [i, j, weight] with integer i, j",
                                 file=file, field=f"controller.edges[{k}]")
            if not (0 <= e[0] < n and 0 <= e[1] < n):
                raise InputError(f"{list(e)!r} names a vehicle outside 0..{n - 1}", file=file,
                                 field=f"controller.edges[{k}]")
    com = exp.comms
    if not 0 <= com.loss < 1:
        raise InputError(f"{com.loss!r} is not allowed; must be in [0, 1)", file=file,
                         field="comms.loss")
    _positive(file, "comms.delay_s", com.delay_s, allow_zero=True)
    if com.delay_s > 0:  # (0: at once, even in a one-step run)
        _shorter_than_run(file, "comms.delay_s", com.delay_s, exp.duration_s)
    _multiple_of_step(file, "comms.delay_s", com.delay_s, exp.step_s)
    if com.beacon_interval_s is not None:
        _positive(file, "comms.beacon_interval_s", com.beacon_interval_s)
        if com.beacon_interval_s > exp.step_s * (1 + 1e-9):  # every step (the default) is
            # always allowed: a one-step run beacons once, as any run does at its start
            _shorter_than_run(file, "comms.beacon_interval_s", com.beacon_interval_s,
                              exp.duration_s)
        _multiple_of_step(file, "comms.beacon_interval_s", com.beacon_interval_s, exp.step_s)
    validate_channel(com.channel, com.loss, n, exp.duration_s, file)
    if ctl.fallback is not None:
        from platoon.control import check_fallback

        check_fallback(exp, file)
    _positive(file, "sensing.position_noise_m", exp.sensing.position_noise_m, allow_zero=True)
    _positive(file, "sensing.speed_noise_mps", exp.sensing.speed_noise_mps, allow_zero=True)
    act = exp.actuation
    _positive(file, "actuation.leader_lag_s", act.leader_lag_s, allow_zero=True)
    lag = per_vehicle(act.lag_s, n, "actuation.lag_s", file)
    if np.any(lag < 0) or not np.all(np.isfinite(lag)):
        raise InputError(f"{act.lag_s!r} is not allowed; every lag must be a finite number "
                         ">= 0 s", file=file, field="actuation.lag_s")
    if np.ndim(act.lag_s) == 1 and lag[0] != act.leader_lag_s:
        raise InputError(f"entry 0 ({lag[0]!r}) is the leader's lag, which is "
                         f"actuation.leader_lag_s = {act.leader_lag_s!r}; give the same value "
                         "there or a single number for the followers", file=file,
                         field="actuation.lag_s")
    if ctl.order == 3 and np.any(lag[1:] <= 0):
        raise InputError(f"{act.lag_s!r}: order 3 commands u = a + tau * jerk for a first-order "
                         "actuator lag, so every follower needs a lag > 0 s", file=file,
                         field="actuation.lag_s")
    if exp.output.log_every < 1:
        raise InputError(f"{exp.output.log_every!r} must be >= 1", file=file,
                         field="output.log_every")
    if not 0.0 <= exp.output.discard_s < exp.duration_s:
        raise InputError(f"{exp.output.discard_s!r} must be >= 0 s and below duration_s "
                         f"({exp.duration_s!r} s)", file=file, field="output.discard_s")
    s = exp.sumo
    if not 0 <= s.speed_mode <= 127:
        raise InputError(f"{s.speed_mode!r} is not a SUMO speed mode; allowed: integers 0..127 "
                         "(a 7-bit set; 0 = the law acts unmodified, 31 = SUMO's default "
                         "safe-speed clipping)", file=file, field="sumo.speed_mode")
    if "--random" in s.extra_args:
        raise InputError("'--random' is refused: runs must be reproducible; use seed", file=file,
                         field="sumo.extra_args")
    from platoon.signals import validate_settings  # traffic signals (issue 26)

    validate_settings(exp, file)
    if exp.joiners or exp.maneuvers:
        from platoon.maneuvers import validate_maneuvers

        validate_maneuvers(exp, file)
    check_energy(exp, file)


def resolve(exp: Experiment, file: str) -> Experiment:
    """Write every derived default out (arrays of length N, drawn frequencies and phases)."""
    n = exp.n
    p = exp.platoon

    def vec(value: Number, name: str) -> tuple[float, ...]:
        return tuple(per_vehicle(value, n, name, file).tolist())  # 8x a float() per entry

    platoon = dataclasses.replace(
        p,
        length_m=vec(p.length_m, "platoon.length_m"),
        accel_max_mps2=vec(p.accel_max_mps2, "platoon.accel_max_mps2"),
        decel_max_mps2=vec(p.decel_max_mps2, "platoon.decel_max_mps2"),
        spacing_m=vec(p.spacing_m, "platoon.spacing_m"),
        headway_s=vec(p.headway_s, "platoon.headway_s"),
        standstill_m=vec(p.standstill_m, "platoon.standstill_m"),
        ids=p.ids if p.ids is not None else tuple(f"platoon.{i}" for i in range(n)),
    )
    ini = exp.initial
    speed = ini.speed_mps if ini.speed_mps is not None else exp.leader.speed_mps
    initial = dataclasses.replace(
        ini,
        speed_mps=vec(speed, "initial.speed_mps"),
        spacing_error_m=vec(ini.spacing_error_m, "initial.spacing_error_m"),
    )
    ctl = exp.controller
    ops = {}
    for k, label in enumerate(ctl.operator_labels):
        op: OperatorSpec = getattr(ctl, label)
        if op.kind == "time-varying" and (op.omega is None or op.phi is None):
            seed = op.seed if op.seed is not None else exp.seed * 1000 + k
            rng = np.random.default_rng(seed)
            omega = rng.uniform(op.omega_min, op.omega_max, n)
            phi = rng.uniform(0.0, 2 * np.pi, n)
            op = dataclasses.replace(
                op,
                seed=seed,
                omega=op.omega or tuple(omega.tolist()),
                phi=op.phi or tuple(phi.tolist()),
            )
        if op.kind == "gps" and op.seed is None:
            op = dataclasses.replace(op, seed=exp.seed * 1000 + 10 + k)
        ops[label] = op
    peer = CC_PEER.get(ctl.protocol, ctl.protocol)
    if peer in PEER_PROTOCOLS:
        key = peer.replace("-", "_")
        if getattr(ctl, key) is None:
            defaults = {"acc": ACCParams, "path_cacc": PathCACCParams,
                        "ploeg_cacc": PloegCACCParams, "consensus": ConsensusParams}[key]()
            ops[key] = defaults
    if ctl.fallback is not None:
        from platoon.control import resolve_fallback

        ops["fallback"] = resolve_fallback(ctl.fallback)
    controller = dataclasses.replace(ctl, **ops)
    comms = exp.comms
    comms = dataclasses.replace(
        comms,
        beacon_interval_s=comms.beacon_interval_s or exp.step_s,
        seed=comms.seed if comms.seed is not None else exp.seed * 1000 + 100,
        channel=resolve_channel(comms.channel),
    )
    act = exp.actuation
    lag = per_vehicle(act.lag_s, n, "actuation.lag_s", file).copy()
    lag[0] = act.leader_lag_s
    actuation = dataclasses.replace(act, lag_s=tuple(lag.tolist()))
    leader = exp.leader
    if leader.drive == "cruise-control" and leader.cruise is None:
        leader = dataclasses.replace(leader, cruise=CruiseSpec())
    maneuvers = exp.maneuvers and tuple(  # every manoeuvre named: events and metrics use it
        m if m.id is not None else dataclasses.replace(m, id=f"{m.kind}-{k}")
        for k, m in enumerate(exp.maneuvers))
    return dataclasses.replace(exp, platoon=platoon, initial=initial, controller=controller,
                               comms=comms, actuation=actuation, leader=leader,
                               maneuvers=maneuvers or None)


def to_dict(exp: Experiment) -> dict:
    """The experiment as a TOML-writable dict (the run's ``config.toml``)."""
    return to_toml_dict(exp)


def spacing_policy(exp: Experiment) -> tuple[np.ndarray, np.ndarray]:
    """``(g, h)`` of the spacing policy: the desired gap of vehicle i is ``g_i + h_i v_i``
    (constant spacing: ``g = spacing_m``, ``h = 0``; time headway: ``g = standstill_m``,
    ``h = headway_s``)."""
    p = exp.platoon
    if p.spacing_policy == "time-headway":
        return np.asarray(p.standstill_m, float), np.asarray(p.headway_s, float)
    return np.asarray(p.spacing_m, float), np.zeros(exp.n)


def desired_offsets(exp: Experiment) -> np.ndarray:
    """Formation offsets d_ref (leader at 0): ``d_i = d_{i-1} - length_{i-1} - g_i`` with
    ``g`` the constant part of the desired gap (:func:`spacing_policy`)."""
    lengths = np.asarray(exp.platoon.length_m, float)
    gap0, _ = spacing_policy(exp)
    step = np.zeros(exp.n)
    step[1:] = lengths[:-1] + gap0[1:]
    return -np.cumsum(step)


def initial_state(exp: Experiment) -> tuple[np.ndarray, np.ndarray]:
    """Initial front-bumper positions (route coordinates) and speeds of all members."""
    ini = exp.initial
    v = np.asarray(ini.speeds_mps if ini.speeds_mps is not None else ini.speed_mps, float)
    if ini.positions_m is not None:
        x = np.asarray(ini.positions_m, float)
    else:
        err = np.asarray(ini.spacing_error_m, float).copy()
        _, headway = spacing_policy(exp)
        err[1:] += headway[1:] * v[1:]  # time headway: the gap at the initial speed
        err[0] = 0.0
        x = ini.leader_position_m + desired_offsets(exp) - np.cumsum(err)
    return x, v
