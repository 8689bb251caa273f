"""Build the :mod:`controllers` objects an experiment describes (graph, operators, protocol).

This is the only place where experiment fields meet the controller library; the library
itself knows nothing of files or simulators.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

import controllers as ctl
from controllers import peers
from controllers.fallback import ACC_DEFAULTS, ESTIMATOR_DEFAULTS, Degrading, FallbackParams
from platoon.beacons import controller_accelerations
from platoon.config import (
    CONSENSUS_PROTOCOLS,
    NATIVE_PROTOCOLS,
    PEER_PROTOCOLS,
    Experiment,
    OperatorSpec,
    desired_offsets,
    spacing_policy,
)
from platoon.errors import InputError
from platoon.leader import LeaderProfile
from platoon.plant import Event


def build_graph(exp: Experiment):
    """The communication/sensing graph of the experiment's topology."""
    c = exp.controller
    n = exp.n
    if c.topology == "predecessor":
        return ctl.predecessor_following(n)
    if c.topology == "bidirectional":
        return ctl.bidirectional_path(n)
    if c.topology == "lookahead":
        return ctl.lookahead(n, c.lookahead)
    if c.topology == "leader-predecessor":
        return ctl.leader_predecessor(n, leader_weight=c.leader_weight)
    edges = [(int(i), int(j), float(w)) for i, j, w in c.edges]
    return ctl.from_edges(n, edges)


def build_operator(spec: OperatorSpec, graph, exp: Experiment, leader: LeaderProfile):
    """One first-order operator from its spec (see :class:`platoon.config.OperatorSpec`)."""
    if spec.kind == "linear":
        return ctl.Linear(graph, spec.gain)
    if spec.kind == "saturated":
        return ctl.Saturated(ctl.Linear(graph, spec.gain), spec.limit)
    if spec.kind == "time-varying":
        gating = ctl.SinusoidalGating(np.asarray(spec.omega), np.asarray(spec.phi))
        return ctl.TimeVarying(graph, gating, spec.gain)
    if spec.kind == "delayed":
        return ctl.DelayedRelative(graph, spec.gain, spec.delay_s)
    # gps: Poisson arrivals snapped up onto the step grid (the delay resolution).
    h = exp.step_s
    if spec.mean_interarrival_s == 0:  # a fresh sample every step: ideal absolute feedback
        grid = np.arange(exp.steps + 1) * h
        arrivals = [grid] * exp.n
    else:
        rng = np.random.default_rng(spec.seed)
        arrivals = ctl.poisson_arrivals(exp.n, spec.mean_interarrival_s, exp.duration_s, rng)
        arrivals = [np.unique(np.ceil(np.round(a / h, 9)) * h) for a in arrivals]
    return ctl.DelayedAbsolute(
        spec.gain,
        leader.speed,
        arrivals,
        own_state="current" if spec.history_compensation else "delayed",
    )


def build_protocol(exp: Experiment, leader: LeaderProfile, file: str = "<experiment>"):
    """The experiment's protocol, with the paper's assumptions checked by the protocol itself
    (spanning trees, joint connectivity of time-varying operators, delayed and absolute
    operators only where they are admissible).

    Violations (no spanning tree, a delayed inner operator, ...) become an
    :class:`~platoon.errors.InputError` naming the file and the ``controller`` field.
    """
    c = exp.controller
    check_fallback_user(exp, file)
    if c.protocol in NATIVE_PROTOCOLS:
        lag = np.asarray(exp.actuation.lag_s, float)
        if c.protocol in ("sumo-acc", "sumo-cacc") and np.any(lag[1:] > 0):
            warnings.warn(  # issue 21: shown, never silently ignored
                f"{file}: {c.protocol!r} is SUMO's {c.protocol[5:].upper()} car-following "
                f"model, which takes no actuator lag: actuation.lag_s = "
                f"{float(lag[1:].max()):g} s does not reach it (compared with lagged "
                "controllers it is 'not comparable: no actuator lag')", UserWarning,
                stacklevel=2)
        return NativeDriven(exp.n)
    if c.protocol in PEER_PROTOCOLS:
        return with_fallback(build_peer(exp, file), exp)
    specs = [getattr(c, label) for label in c.operator_labels]
    # drop-edges decides per operator's edge (a radar-only L1 edge never goes stale while the
    # L2 edge beside it, which carries L1 x, may): each operator gets its own graph object
    own_graphs = c.fallback is not None and c.fallback.mode == "drop-edges"
    try:
        graph = build_graph(exp)
        ops = [build_operator(spec, build_graph(exp) if own_graphs else graph, exp, leader)
               for spec in specs]
        if c.order == 3:
            protocol = ctl.LagCompensated(*ops, lag_s=np.asarray(exp.actuation.lag_s),
                                          offsets=desired_offsets(exp))
        else:
            protocol = ctl.PROTOCOLS[c.protocol](*ops, offsets=desired_offsets(exp))
    except ctl.ControllerError as exc:
        raise InputError(str(exc), file=file, field="controller") from None
    delayed = [f"{name} ({spec.kind})" for name, op, spec in
               zip(c.operator_labels, ops, specs, strict=True) if op.delayed]
    if exp.comms.enabled and delayed:
        warnings.warn(
            f"{file}: controller.{', '.join(delayed)} models its own delay: it reads delayed "
            "values from its history (or GPS samples), not from the V2V link, so [comms] "
            "(delay, loss, beacons) applies to the other operator's signals only",
            UserWarning,
            stacklevel=2,
        )
    return with_fallback(protocol, exp)


def build_peer(exp: Experiment, file: str = "<experiment>"):
    """One of :data:`controllers.peers.PEERS` with the experiment's spacing policy and its
    parameter table (``[controller.acc]``, ``[controller.path_cacc]``,
    ``[controller.ploeg_cacc]``)."""
    c = exp.controller
    offsets = desired_offsets(exp)
    _, headway = spacing_policy(exp)
    limits = (-np.asarray(exp.platoon.decel_max_mps2, float),
              np.asarray(exp.platoon.accel_max_mps2, float))
    try:
        if c.protocol == "acc":
            return peers.ACC(exp.n, offsets, headway, c.acc, limits, exp.step_s)
        if c.protocol == "path-cacc":
            return peers.PathCACC(exp.n, offsets, c.path_cacc, limits, exp.step_s)
        if c.protocol == "consensus":
            return peers.ConsensusCACC(exp.n, offsets, headway, exp.step_s, c.consensus,
                                       limits)
        return peers.PloegCACC(exp.n, offsets, headway, exp.step_s, c.ploeg_cacc, limits)
    except ctl.ControllerError as exc:
        raise InputError(str(exc), file=file, field="controller") from None


def rewire(protocol, exp: Experiment, membership, offsets: np.ndarray,
           file: str = "<experiment>") -> list:
    """Put ``protocol`` on the graph of ``membership`` (:class:`platoon.maneuvers.Membership`):
    the paper's laws on the topology built within each platoon
    (:func:`controllers.graphs.from_chains`), the peers on each follower's predecessor and
    leader; ``offsets`` are the formation offsets of every vehicle.  A graph that breaks an
    assumption (no spanning forest rooted at the leaders) is an
    :class:`~platoon.errors.InputError` naming the ``controller`` field.  Returns the new
    graphs (the caller keeps them alive: the V2V link keys its per-graph bookkeeping by
    ``id``, which a freed graph's successor could reuse)."""
    c = exp.controller
    try:
        if c.protocol in PEER_PROTOCOLS:
            protocol.rewire(membership.predecessor, membership.leader, offsets)
            return [protocol.pred, protocol.lead]
        graph = ctl.from_chains(exp.n, membership.chains, c.topology, c.lookahead,
                                c.leader_weight)
        protocol.rewire(graph, offsets)
    except ctl.ControllerError as exc:
        raise InputError(str(exc), file=file, field="controller") from None
    return [graph]


class NativeDriven:
    """The 'law' of a SUMO-native controller: SUMO's C++ drives the followers, so every
    follower's command is NaN (not commanded); the leader is the runner's business."""

    order = 2
    operators: tuple = ()

    def __init__(self, n: int) -> None:
        self.n = n
        self._u = np.full(n, np.nan)

    def accel(self, t: float, x: np.ndarray, v: np.ndarray, link=None) -> np.ndarray:
        """NaN for every vehicle."""
        return self._u.copy()

    def record(self, t: float, x: np.ndarray, v: np.ndarray) -> None:
        """Nothing to remember."""

    def reset(self) -> None:
        """Nothing to forget."""


# ------------------------------------------------------------------------------ fallback

#: The fallback modes each kind of law can use (``off`` always): ``acc`` every Python law
#: (it needs only the radar), ``estimated`` the CACC whose only V2V signal is the
#: predecessor's command (Ploeg et al. 2015), ``drop-edges`` the paper's laws (their graphs).
FALLBACK_USERS = {"acc": (*CONSENSUS_PROTOCOLS, *PEER_PROTOCOLS), "estimated": ("ploeg-cacc",),
                  "drop-edges": CONSENSUS_PROTOCOLS}
_MODE_FIELDS = {"acc": tuple(ACC_DEFAULTS), "estimated": tuple(ESTIMATOR_DEFAULTS)}


#: What a comparison says of SUMO's CACC model on a lossy channel (platoon.fairness).
CHANNEL_NOT_REACHING = "the V2V channel's losses do not reach it"


def sumo_cacc_misses_losses(exp: Experiment) -> bool:
    """SUMO's CACC model on an enabled channel that loses packets: it reads its predecessor
    through SUMO, so the losses do not reach it (shown, not refused)."""
    com = exp.comms
    return exp.controller.protocol == "sumo-cacc" and com.enabled and (
        com.loss > 0 or any(m != "bernoulli" for m in com.channel.models))


def check_fallback_user(exp: Experiment, file: str = "<experiment>") -> None:
    """Refuse a fallback mode the experiment's law cannot use, and warn of a lossy channel
    that does not reach SUMO's CACC model (when the protocol is built: ``platoon compare``
    changes the protocol after the file is read)."""
    fb = exp.controller.fallback
    f = "controller.fallback"
    protocol = exp.controller.protocol
    com = exp.comms
    # the CC model's followers get their beacons through platoon.sumo.ccfeed, with the
    # bernoulli channel's losses (platoon.beacons.check_cc_feed refuses the other models);
    # SUMO's CACC model reads its predecessor through SUMO: shown, as its missing lag is
    # (SUMO's ACC model reads the radar only, as the Python acc does: nothing to ignore)
    if sumo_cacc_misses_losses(exp):
        warnings.warn(f"{file}: {CHANNEL_NOT_REACHING} (loss {com.loss:g}, models "
                      f"{list(com.channel.models)!r}): 'sumo-cacc' is SUMO's CACC model, "
                      "which reads its predecessor through SUMO, not through the V2V link "
                      "(compared with the others it is 'not comparable: "
                      f"{CHANNEL_NOT_REACHING}')", UserWarning, stacklevel=2)
    if fb is None or fb.mode == "off":
        return
    if protocol in NATIVE_PROTOCOLS:
        raise InputError(f"mode {fb.mode!r}: {protocol!r} is SUMO's own C++ driving the "
                         "followers, which the fallback layer cannot switch; use its Python "
                         "twin or mode = \"off\"", file=file, field=f"{f}.mode")
    users = FALLBACK_USERS[fb.mode]
    if protocol not in users:
        why = {"estimated": "it replaces the predecessor's communicated command by an estimate "
                            "from radar, which only ploeg-cacc reads alone",
               "drop-edges": "it removes stale edges from the paper's graph Laplacians"}
        raise InputError(f"mode {fb.mode!r} cannot be used by protocol {protocol!r} "
                         f"({why.get(fb.mode, '')}); it works with {', '.join(users)}; "
                         "mode 'acc' works with every Python law", file=file,
                         field=f"{f}.mode")


def check_fallback(exp: Experiment, file: str = "<experiment>") -> None:
    """Refuse a ``[controller.fallback]`` the experiment's link cannot honour (whatever the
    law; :func:`check_fallback_user` checks the law)."""
    fb = exp.controller.fallback
    f = "controller.fallback"
    if fb.mode == "off":
        return
    if exp.maneuvers:
        raise InputError(f"mode {fb.mode!r} with [[maneuvers]] is not supported: a membership "
                         "change rewires the law under the fallback layer, whose cooperative "
                         "gaps and needed links would be the old membership's; set mode = "
                         "\"off\" or leave the manoeuvres out", file=file, field=f"{f}.mode")
    if not exp.comms.enabled:
        raise InputError(f"mode {fb.mode!r} switches on the age of V2V packets, but "
                         "comms.enabled = false (ideal sensing never goes stale); enable "
                         "[comms] or set mode = \"off\"", file=file, field=f"{f}.mode")
    if fb.mode in ("acc", "estimated") and not exp.comms.radar:
        raise InputError(f"mode {fb.mode!r} drives on the radar, but comms.radar = false",
                         file=file, field=f"{f}.mode")
    normal = exp.comms.delay_s + (exp.comms.beacon_interval_s or exp.step_s) - exp.step_s
    if fb.max_age_s <= normal + 1e-9:
        raise InputError(f"{fb.max_age_s!r} s is not above the age a perfect link reaches "
                         f"(delay_s + beacon_interval_s - step_s = {normal:.6g} s), so the "
                         "law would fall back without any loss; use a larger max_age_s",
                         file=file, field=f"{f}.max_age_s")
    if fb.recover_after_s < 0:
        raise InputError(f"{fb.recover_after_s!r} is not allowed; must be >= 0", file=file,
                         field=f"{f}.recover_after_s")
    for mode, names in _MODE_FIELDS.items():
        for name in names:
            value = getattr(fb, name)
            if value is None:
                continue
            if mode != fb.mode:
                raise InputError(f"is a parameter of mode {mode!r}, not of {fb.mode!r}; it "
                                 "would be ignored", file=file, field=f"{f}.{name}")
            zero_ok = name == "standstill_m"
            if value < 0 or (value == 0 and not zero_ok):
                raise InputError(f"{value!r} is not allowed; must be {'>=' if zero_ok else '>'}"
                                 " 0", file=file, field=f"{f}.{name}")


def resolve_fallback(fb: FallbackParams) -> FallbackParams:
    """The mode's parameters written out (defaults of :mod:`controllers.fallback`)."""
    defaults = {"acc": ACC_DEFAULTS, "estimated": ESTIMATOR_DEFAULTS}.get(fb.mode, {})
    return dataclasses.replace(fb, **{k: v for k, v in defaults.items()
                                      if getattr(fb, k) is None})


def with_fallback(protocol, exp: Experiment):
    """``protocol`` inside the fallback layer when ``[controller.fallback]`` asks for one."""
    fb = exp.controller.fallback
    if fb is None or fb.mode == "off":
        return protocol
    gap, headway = spacing_policy(exp)
    return Degrading(protocol, fb, desired_offsets(exp), gap, headway, exp.step_s)


def protocol_graphs(protocol) -> list:
    """Every graph a protocol (or the law inside its fallback layer) reads neighbours on:
    what the V2V link must track."""
    law = getattr(protocol, "law", protocol)
    found = [op.graph for op in getattr(law, "operators", ()) if hasattr(op, "graph")]
    found += [g for g in vars(law).values() if isinstance(g, ctl.Graph)]
    return found


def fallback_events(protocol, ids) -> list[Event]:
    """The fallback layer's switches since the last call, as events (``fallback`` /
    ``recover``: vehicle, the neighbour whose packet decided, its age)."""
    found = getattr(protocol, "events", None)
    if not found:
        return []
    fb = protocol.params
    out = []
    for t, kind, i, j, age in found:
        if kind == "fallback":
            detail = (f"newest packet from {ids[j]} is {age:.3g} s old (max_age_s "
                      f"{fb.max_age_s:g}); mode {fb.mode}")
        else:
            detail = (f"packets fresh for {fb.recover_after_s:g} s (recover_after_s); newest "
                      f"from {ids[j]} {age:.3g} s old; mode {fb.mode}")
        out.append(Event(t, kind, ids[i], ids[j], detail))
    found.clear()
    return out


def log_columns(link, protocol):
    """The trajectories' columns from the link (:data:`platoon.comms.AGE_COLUMNS`) and the
    fallback layer (``fallback``: the vehicle drives on its fallback; ``fallback_gap_m``: the
    gap its active law regulates): ``columns(extra)`` returns the plant's ``extra`` with
    them added, ``columns(None)`` their names."""
    from platoon.comms import AGE_COLUMNS

    names = AGE_COLUMNS if link is not None else ()
    layer = protocol if isinstance(protocol, Degrading) else None
    if layer is not None:
        names = (*names, "fallback", "fallback_gap_m")

    def columns(extra):
        if extra is None:
            return tuple(names)
        if not names:
            return extra
        out = dict(extra)
        out.update(link.age_columns())
        if layer is not None:
            out["fallback"] = layer.in_fallback
            out["fallback_gap_m"] = layer.desired_gap
        return out

    return columns


def comms_record(link, protocol) -> dict | None:
    """``metrics.json``'s ``comms``: the link's figures and, with a fallback layer, its
    ``fallback`` summary (time share in fallback and switches per follower)."""
    if link is None:
        return None
    out = link.stats()
    if isinstance(protocol, Degrading):
        out["fallback"] = protocol.summary()
    return out


class CommandStage:
    """What a step's policy does with the law's accelerations ``a``, the same for one run
    (:func:`platoon.runner.simulate`) and a batch (:mod:`platoon.batch.engine`).

    Every evaluation is saturated, ``u = min(max(a, floor), hi)``, with the heads' own
    commands ``u0`` put in.  The step's first evaluation is the step's command as the law gave
    it (``raw``, logged and read by the divergence check; the heads' commands in it), closes
    the link's evaluation (:meth:`platoon.comms.V2VLink.end_evaluation`) and, with a link,
    fills ``sent``: the controller accelerations the step's packets carry
    (:func:`platoon.beacons.controller_accelerations`; ``stops``: speeds stop at 0).
    """

    def __init__(self, n: int, floor: np.ndarray, hi: np.ndarray, link, step_s: float,
                 stops: bool) -> None:
        self.raw = np.zeros(n)
        self.sent = np.zeros(n) if link is not None else None
        self.floor, self.hi, self.link = floor, hi, link
        self.step_s, self.stops = step_s, stops
        self._first = True

    def begin_step(self) -> None:
        """The next evaluation is the first of a new step."""
        self._first = True

    def __call__(self, a: np.ndarray, heads, u0, v: np.ndarray) -> np.ndarray:
        first = self._first
        if first:
            self._first = False
            self.raw[...] = a
            self.raw[heads] = u0
            if self.link is not None:
                self.link.end_evaluation()
        u = np.maximum(a, self.floor)
        np.minimum(u, self.hi, out=u)
        u[heads] = u0
        if first and self.sent is not None:
            controller_accelerations(u, v, self.step_s, self.stops, out=self.sent)
        return u
