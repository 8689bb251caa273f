"""Build the :mod:`controllers` objects an experiment describes (graph, operators, protocol).

This is the only place where experiment fields meet the controller library; the library
itself knows nothing of files or simulators.
"""

from __future__ import annotations

import warnings

import numpy as np

import controllers as ctl
from controllers import peers
from platoon.config import (
    NATIVE_PROTOCOLS,
    PEER_PROTOCOLS,
    Experiment,
    OperatorSpec,
    desired_offsets,
    spacing_policy,
)
from platoon.errors import InputError
from platoon.leader import LeaderProfile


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
    if c.protocol in PEER_PROTOCOLS:
        return build_peer(exp, file)
    if c.protocol in NATIVE_PROTOCOLS:
        return NativeDriven(exp.n)
    specs = [getattr(c, label) for label in c.operator_labels]
    try:
        graph = build_graph(exp)
        ops = [build_operator(spec, graph, exp, leader) for spec in specs]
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
    return protocol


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
