"""The controllers platoons use today, beside the paper's laws: ACC, PATH CACC, Ploeg's CACC,
the consensus CACC of Santini et al.

Pure mathematics with the protocols' interface (:class:`controllers.SecondOrderProtocol`):
``accel(t, x, v, link=None, a=None)`` returns the commanded accelerations of all N vehicles
(the leader's entry is the plant's business), reading neighbours through the same *link*
(radar, V2V with delay, beacons, loss and age compensation) as the paper's laws.  Positions
enter as ``x - d_ref`` with ``d_ref`` built from the vehicle lengths and the constant part
``g`` of the desired gap (``spacing_m`` or ``standstill_m``), so the predecessor edge reads
``(x - d_ref)_{i-1} - (x - d_ref)_i = gap_i - g_i``.

Each law is written as SUMO's ``CC`` car-following model (Plexe's cruise controller, shipped
with eclipse-sumo; ``MSCFModel_CC``) implements it, with the same default parameters, so that
a run of the Python law and a run of the CC model are two implementations of one controller:

* what they receive by V2V they read as the CC model stores it: the newest packet of each
  neighbour *as sent* (``link.held``: no age compensation, no radar), with the prediction
  the CC model itself makes (PATH's ``use_prediction``, the consensus CACC's positions);
  what the CC model measures with its radar (the gap; Ploeg's and ACC's predecessor speed)
  they read from the link's radar;
* the neighbours' accelerations are the packets' field the experiment names
  (``comms.beacon_acceleration``, the link's ``acceleration_signal``): the *controller*
  accelerations (the commands they applied in the previous step, the CC model's
  ``useControllerAcceleration`` default) or the *measured* ones;
* :class:`PloegCACC` is the CC model's discrete form of Ploeg's dynamic controller (its
  state, the command, integrated by forward Euler over the control step); on the
  continuous ``rk4`` plant the peers are sampled controllers (V2V data are held over the
  step).

Without a link (a direct call) a law reads every neighbour's current state exactly and its
last command from its own memory (:attr:`PeerProtocol.acceleration_signal` decides which it
reads as the acceleration); that memory has no leader command, so the runner always gives
the peers a link (an ideal one, a packet every step, when ``comms.enabled = false``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import final

import numpy as np
import numpy.typing as npt

from controllers.errors import ControllerError
from controllers.graphs import Graph, from_edges, predecessor_following

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "ACC",
    "CONSENSUS_STANDSTILL_M",
    "ConsensusCACC",
    "ConsensusParams",
    "DEFAULT_HEADWAY_S",
    "PEERS",
    "ACCParams",
    "PathCACC",
    "PathCACCParams",
    "PeerProtocol",
    "PloegCACC",
    "PloegCACCParams",
]

#: The CC model's standstill distance of its ACC and Ploeg laws (hard-coded there) [m].
CC_STANDSTILL_M = 2.0


def _headways(headway_s: npt.ArrayLike, n: int) -> FloatArray:
    """Per-vehicle time headways, finite and > 0 for every follower."""
    h = np.broadcast_to(np.asarray(headway_s, dtype=np.float64), (n,)).copy()
    if not (np.isfinite(h[1:]).all() and (h[1:] > 0).all()):
        raise ControllerError(f"headway_s: must be finite and > 0, got "
                              f"{np.asarray(headway_s).tolist()!r}")
    return h


def _positive(name: str, value: float | FloatArray, zero: bool = False) -> float | FloatArray:
    """A parameter: a number, or (a batch of platoons) one number per vehicle."""
    if np.ndim(value):
        arr = np.asarray(value, dtype=np.float64)
        if not np.isfinite(arr).all() or (arr < 0).any() or (not zero and (arr == 0).any()):
            raise ControllerError(f"{name}: must be finite and {'>=' if zero else '>'} 0, "
                                  f"got {arr.tolist()!r}")
        return arr
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not zero):
        raise ControllerError(f"{name}: must be finite and {'>=' if zero else '>'} 0, got {v}")
    return v


class PeerProtocol(ABC):
    """Common machinery of the peer laws: predecessor (and leader) edges, commands latched
    once per step.

    Parameters
    ----------
    n
        Number of vehicles (0 = leader).
    offsets
        Formation offsets ``d_ref`` (shape ``(N,)``).
    accel_limits, step_s
        ``(lo, hi)``: the commands a vehicle can ask for; over a step ``step_s`` it cannot
        ask for more braking than brings it to rest.  What a law remembers of its own
        command (Ploeg's state) and what it reads as the neighbours' commands without a V2V
        model are bounded as in the CC model, whose controller acceleration is bounded by
        the speeds the vehicle can reach in one step: at most ``hi``, at least ``-v / dt``
        (``lo`` does not bound it: the CC model's engine clamps its output).
    platoons
        ``n`` vehicles as this many independent platoons of ``n / platoons`` each (vehicle
        ``b * size`` leads platoon ``b``; :meth:`rewire`): the batched ideal plant
        (:mod:`platoon.batch`) runs the points of a map as one system.  Every parameter may
        then be one number per vehicle (each platoon its own); with numbers, the arithmetic
        is the single run's, term for term.
    """

    order = 2
    #: The law reads its own acceleration (the runner passes ``a``).
    uses_acceleration = True
    #: Without a link: the field read as a neighbour's acceleration (``"command"``, the
    #: controller acceleration, or ``"acceleration"``, the measured one).
    acceleration_signal = "command"
    #: Whether the law needs the leader's state (V2V) besides the predecessor's.
    uses_leader = False
    signals: tuple[str, ...] = ()

    def __init__(self, n: int, offsets: npt.ArrayLike,
                 accel_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
                 step_s: float | None = None, *, platoons: int = 1) -> None:
        if n < 2:
            raise ControllerError(f"{type(self).__name__}: needs at least 2 vehicles, got {n}")
        self.n = int(n)
        if platoons < 1 or self.n % platoons or self.n // platoons < 2:
            raise ControllerError(f"{type(self).__name__}: {n} vehicles are not {platoons} "
                                  "platoons of at least 2")
        self.platoons = int(platoons)
        self.offsets = np.asarray(offsets, dtype=np.float64).copy()
        if self.offsets.shape != (self.n,):
            raise ControllerError(f"offsets: must have shape ({n},), got {self.offsets.shape}")
        self.pred: Graph = predecessor_following(self.n)
        self.lead: Graph = from_edges(self.n, [(i, 0, 1.0) for i in range(1, self.n)],
                                      name="leader")
        #: the followers the law commands (rows of ``pred``, in order) and each one's index
        #: in its platoon (1 for the leader's follower)
        self._f = np.arange(1, self.n)
        self._position = np.arange(self.n, dtype=np.float64)
        self.operators: tuple = ()
        if accel_limits is None:
            self._lo, self._hi = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        else:
            self._lo = np.broadcast_to(np.asarray(accel_limits[0], float), (self.n,)).copy()
            self._hi = np.broadcast_to(np.asarray(accel_limits[1], float), (self.n,)).copy()
        #: control step: a remembered command never reverses a vehicle, u >= -v / dt
        self.step_s = None if step_s is None else _positive("step_s", step_s)
        self._u = np.zeros(self.n)        # commands of the step being computed (saturated)
        self._u_prev = np.zeros(self.n)   # commands of the previous step (what V2V carries)
        self._have_step = False
        if self.platoons > 1:
            size = self.n // self.platoons
            idx = np.arange(self.n)
            head = idx - idx % size
            self.rewire(np.where(idx == head, -1, idx - 1), np.where(idx == head, -1, head))

    def record(self, t: float, x: npt.ArrayLike, v: npt.ArrayLike,
               a: npt.ArrayLike | None = None) -> None:
        """Start a control step at ``t``: the commands computed in the last one become the
        'previous' commands the neighbours' packets carry."""
        if self._have_step:
            self._u_prev = self._u.copy()
        self._have_step = False

    def reset(self) -> None:
        """Forget the commands (and any controller state)."""
        self._u[:] = 0.0
        self._u_prev[:] = 0.0
        self._have_step = False

    def rewire(self, predecessor: npt.ArrayLike, leader: npt.ArrayLike,
               offsets: npt.ArrayLike | None = None) -> None:
        """A membership change: follower ``i`` follows ``predecessor[i]`` in the platoon led
        by ``leader[i]`` (-1 for a platoon leader or a vehicle in no platoon, which the law
        does not command: its entry is 0).  Commands remembered and controller states are
        kept per vehicle."""
        pred = np.asarray(predecessor, dtype=np.int64)
        lead = np.asarray(leader, dtype=np.int64)
        if pred.shape != (self.n,) or lead.shape != (self.n,):
            raise ControllerError(f"rewire: predecessor and leader need shape ({self.n},)")
        f = np.flatnonzero(pred >= 0)
        if (lead[f] < 0).any():
            raise ControllerError("rewire: every follower needs its platoon's leader")
        self.pred = from_edges(self.n, [(int(i), int(pred[i]), 1.0) for i in f],
                               name="predecessor")
        self.lead = from_edges(self.n, [(int(i), int(lead[i]), 1.0) for i in f],
                               name="leader")
        position = np.zeros(self.n)
        for i in f:  # the index in the platoon: the number of predecessors up to its leader
            j, k = int(i), 0
            while j >= 0 and k <= self.n:
                j, k = int(pred[j]), k + 1
            position[i] = k - 1
        self._f, self._position = f, position
        if offsets is not None:
            self.offsets = np.asarray(offsets, dtype=np.float64).copy()

    def _nbr(self, link, signal: str, values: FloatArray, graph: Graph) -> FloatArray:
        """Per follower 1..N-1, what it knows of its neighbour on ``graph`` (one edge each)."""
        if link is None:
            return values[graph.cols]
        return np.asarray(link.neighbours(signal, values, graph), dtype=np.float64)

    def _packet(self, link, signal: str, graph: Graph) -> FloatArray:
        """Per follower, the newest packet it holds of its neighbour on ``graph``, as sent
        (``signal``: ``time``, ``position`` (as ``x - d_ref``), ``speed``, ``acceleration``
        (the field ``comms.beacon_acceleration`` names), ``measured`` (the measured
        acceleration, whatever that field), ``command``)."""
        if signal == "acceleration":
            signal = self.acceleration_signal if link is None else link.acceleration_signal
        elif signal == "measured":
            signal = "acceleration"
        if link is None:
            now = self._now
            return now[signal][graph.cols].copy()
        values = self._now.get(signal)
        return np.asarray(link.held(signal, graph, values), dtype=np.float64)

    def accel(self, t: float, x: npt.ArrayLike, v: npt.ArrayLike, link=None,
              a: npt.ArrayLike | None = None) -> FloatArray:
        """Commanded accelerations ``u`` (shape ``(N,)``; entry 0 is 0)."""
        xt = np.asarray(x, dtype=np.float64) - self.offsets
        v = np.asarray(v, dtype=np.float64)
        a = np.zeros(self.n) if a is None else np.asarray(a, dtype=np.float64)
        # the current values: what a direct call (no link) reads of its neighbours, and what
        # a cut-in's stranger edges read through the link
        self._now = {"time": np.full(self.n, float(t)), "position": xt, "speed": v,
                     "acceleration": a, "command": self._u_prev}
        first = not self._have_step  # the first evaluation since record(): the step's own
        u = np.zeros(self.n)
        u[self._f] = self._law(t, xt, v, a, link, first)
        if first:
            self._u = self._bounded(u, v)
            self._have_step = True
        return u

    def _bounded(self, u: FloatArray, v: FloatArray) -> FloatArray:
        """The controller acceleration the CC model stores: at most what the vehicle can
        reach in one step (``maxNextSpeed``, ``accel_max``) and, over one step, not below
        standstill (``v_next = max(0, v + u dt)``); *not* bounded by ``decel_max`` (its
        engine clamps the realised acceleration instead: -11 m/s^2 read back at 8)."""
        out = np.minimum(u, self._hi)
        if self.step_s is not None:
            np.maximum(out, -v / self.step_s, out=out)
        return out

    def _at(self, value: float | FloatArray) -> float | FloatArray:
        """A parameter as the law applies it: a number, or one per vehicle taken at the
        followers."""
        return value[self._f] if isinstance(value, np.ndarray) else value

    @abstractmethod
    def _law(self, t: float, xt: FloatArray, v: FloatArray, a: FloatArray, link,
             first: bool) -> FloatArray:
        """Commands of followers 1..N-1."""


#: The CC model's default time headways (its ACC, Ploeg's CACC, the consensus CACC) [s].
DEFAULT_HEADWAY_S = {"acc": 1.5, "ploeg-cacc": 0.5, "consensus": 0.8}
#: The CC model's standstill distance of its consensus CACC (hard-coded there) [m].
CONSENSUS_STANDSTILL_M = 15.0


@dataclass(frozen=True)
class ACCParams:
    """The CC model's ACC (``MSCFModel_CC::_acc`` and ``_cc``): lambda 0.1 1/s; cruise
    control kp 1, +1.5 / -1.5 m/s^2 towards ``cruise_speed_mps`` (the headway and the 2 m
    standstill are the platoon's time-headway policy)."""

    lambda_per_s: float = 0.1
    cruise_speed_mps: float = 36.0
    cruise_kp: float = 1.0
    cruise_accel_mps2: float = 1.5
    cruise_decel_mps2: float = 1.5


@final
class ACC(PeerProtocol):
    """Adaptive cruise control with a constant time headway, radar only (no V2V).

    Rajamani, *Vehicle Dynamics and Control* (2nd ed., 2012), eq. (6.18), as in SUMO's CC
    model: with the gap ``d_i`` to the vehicle ahead and its speed ``v_{i-1}`` (radar),

    ``u_acc = -(1/h) (v_i - v_{i-1} + lambda (-d_i + h v_i + s_0))
            = (1/h) (dv_i + lambda e_i)``,   ``e_i = d_i - s_0 - h v_i``,

    combined with the cruise controller ``u_cc = clip(-k_p (v_i - v_set), -b_cc, a_cc)`` as
    ``u = min(u_cc, u_acc)``.  Defaults are the CC model's: ``h = 1.5 s``, ``lambda = 0.1``,
    ``s_0 = 2 m``, ``k_p = 1``, ``a_cc = b_cc = 1.5 m/s^2``.  Without actuator lag the error
    obeys ``e_i' = -lambda e_i`` (string stable for every ``h > 0``); with a first-order lag
    ``tau`` the vehicle-to-vehicle transfer is
    ``Gamma(s) = (s + lambda) / (h tau s^3 + h s^2 + (1 + lambda h) s + lambda)``, string
    stable for ``h >= 2 tau`` (Rajamani Sec. 6.7).
    """

    signals = ("position", "speed")

    def __init__(self, n: int, offsets: npt.ArrayLike, headway_s: npt.ArrayLike,
                 params: ACCParams | None = None,
                 accel_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
                 step_s: float | None = None, *, platoons: int = 1) -> None:
        super().__init__(n, offsets, accel_limits, step_s, platoons=platoons)
        p = params or ACCParams()
        self.params = p
        self.headway = _headways(headway_s, self.n)
        self._k = tuple(_positive(name, getattr(p, name)) for name in (
            "lambda_per_s", "cruise_kp", "cruise_decel_mps2", "cruise_accel_mps2"))
        self._cruise = _positive("cruise_speed_mps", p.cruise_speed_mps, zero=True)

    def _law(self, t, xt, v, a, link, first):
        lam, kp, decel, accel = (self._at(k) for k in self._k)
        h = self.headway[self._f]
        xp = self._nbr(link, "position", xt, self.pred)
        vp = self._nbr(link, "speed", v, self.pred)
        e = xp - xt[self._f] - h * v[self._f]
        acc = (vp - v[self._f] + lam * e) / h
        cc = np.clip(-kp * (v[self._f] - self._at(self._cruise)), -decel, accel)
        return np.minimum(cc, acc)


@dataclass(frozen=True)
class PathCACCParams:
    """The CC model's PATH CACC defaults: C1 0.5, xi 1, omega_n 0.2 rad/s, no prediction
    (spacing: the platoon's constant ``spacing_m``)."""

    c1: float = 0.5
    xi: float = 1.0
    omega_n: float = 0.2
    #: the CC model's ``usePrediction`` (off by default; on in Plexe's Veins scenarios)
    use_prediction: bool = False


@final
class PathCACC(PeerProtocol):
    """The California PATH CACC: constant spacing, the leader's and the predecessor's speed
    and acceleration by V2V.

    Rajamani, *Vehicle Dynamics and Control*, eq. (7.39) (Rajamani, Tan, Law & Zhang,
    "Demonstration of integrated longitudinal and lateral control for the operation of
    automated vehicles in platoons", IEEE TCST 8(4), 2000), as SUMO's CC model implements it:

    ``u_i = a1 u_{i-1} + a2 u_0 + a3 (v_i - v_{i-1}) + a4 (v_i - v_0) + a5 eps_i``,
    ``eps_i = -e_i`` (the constant-spacing error, negative when too far),

    ``a1 = 1 - C1``, ``a2 = C1``, ``a3 = -(2 xi - C1 (xi + sqrt(xi^2 - 1))) omega_n``,
    ``a4 = -(xi + sqrt(xi^2 - 1)) omega_n C1``, ``a5 = -omega_n^2``; defaults ``C1 = 0.5``,
    ``xi = 1``, ``omega_n = 0.2 rad/s``.  As in ``MSCFModel_CC::_v`` (case ``CACC``): the gap
    from the radar; ``v_{i-1}``, ``v_0`` and the accelerations ``u_{i-1}``, ``u_0`` (the field
    ``comms.beacon_acceleration`` names) from the newest packets as sent ("overwrite pred
    speed using data obtained through wireless communication"); with ``use_prediction``
    (the CC model's ``usePrediction``, ``ccup``) each speed is predicted to the end of the
    step with the sender's measured acceleration, ``v_b + (t + dt - t_b) a_b``.
    """

    signals = ("position", "speed", "command")
    uses_leader = True

    def __init__(self, n: int, offsets: npt.ArrayLike,
                 params: PathCACCParams | None = None,
                 accel_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
                 step_s: float | None = None, *, platoons: int = 1) -> None:
        super().__init__(n, offsets, accel_limits, step_s, platoons=platoons)
        p = params or PathCACCParams()
        self.params = p
        c1, wn, xi = _positive("c1", p.c1), _positive("omega_n", p.omega_n), p.xi
        if np.ndim(xi):
            xi = np.asarray(xi, dtype=np.float64)
            root = np.sqrt(xi * xi - 1)
        elif math.isfinite(xi) and xi >= 1:
            root = math.sqrt(xi * xi - 1)
        if not (np.isfinite(xi).all() and np.all(np.asarray(xi) >= 1)):
            raise ControllerError(f"xi: must be finite and >= 1 (sqrt(xi^2 - 1)), got {p.xi}")
        if p.use_prediction and self.step_s is None:
            raise ControllerError("use_prediction predicts to the end of the control step: "
                                  "give step_s")
        self.alpha = (1 - c1, c1, -(2 * xi - c1 * (xi + root)) * wn,
                      -(xi + root) * wn * c1, -wn * wn)

    def _law(self, t, xt, v, a, link, first):
        a1, a2, a3, a4, a5 = (self._at(k) for k in self.alpha)
        xp = self._nbr(link, "position", xt, self.pred)  # the radar's gap
        vp = self._packet(link, "speed", self.pred)
        up = self._packet(link, "acceleration", self.pred)
        vl = self._packet(link, "speed", self.lead)
        ul = self._packet(link, "acceleration", self.lead)
        if self.params.use_prediction:
            end = t + self.step_s  # the CC model predicts to the time of actuation
            vp = vp + (end - self._packet(link, "time", self.pred)) * \
                self._packet(link, "measured", self.pred)
            vl = vl + (end - self._packet(link, "time", self.lead)) * \
                self._packet(link, "measured", self.lead)
        eps = -(xp - xt[self._f])
        return a1 * up + a2 * ul + a3 * (v[self._f] - vp) + a4 * (v[self._f] - vl) + a5 * eps


@dataclass(frozen=True)
class PloegCACCParams:
    """The CC model's Ploeg CACC gains: kp 0.2, kd 0.7 (the headway, 0.5 s by default, and
    the 2 m standstill are the platoon's time-headway policy)."""

    kp: float = 0.2
    kd: float = 0.7


@final
class PloegCACC(PeerProtocol):
    """Ploeg's CACC: time headway, the predecessor's acceleration from its beacon as
    feed-forward (its command, the design's ``u_{i-1}``, when ``comms.beacon_acceleration =
    "controller"``; its measured acceleration with ``"measured"``, as Plexe's brakedemo sends).

    Ploeg, Scheepers, van Nunen, van de Wouw & Nijmeijer, "Design and experimental evaluation
    of cooperative adaptive cruise control", IEEE ITSC 2011: the controller state is the
    command ``u_i`` itself,

    ``h u_i' = -u_i + k_p e_i + k_d e_i' + u_{i-1}``,
    ``e_i = d_i - s_0 - h v_i``,  ``e_i' = v_{i-1} - v_i - h a_i``,

    integrated as SUMO's CC model does, by forward Euler over the control step ``dt``:
    ``u_{i,k} = u_{i,k-1} + dt / h (-u_{i,k-1} + k_p e_i + k_d e_i' + u_{i-1,k-1})``.
    Defaults ``h = 0.5 s``, ``k_p = 0.2``, ``k_d = 0.7``, ``s_0 = 2 m``.  With the ideal
    feed-forward (the predecessor's command, undelayed) the vehicle-to-vehicle transfer is
    ``Gamma(s) = 1 / (h s + 1)`` whatever the vehicle's lag (strictly string stable); a
    measured acceleration arrives through the predecessor's lag, which the design does not
    assume.
    """

    signals = ("position", "speed", "command")

    def __init__(self, n: int, offsets: npt.ArrayLike, headway_s: npt.ArrayLike, step_s: float,
                 params: PloegCACCParams | None = None,
                 accel_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None, *,
                 platoons: int = 1) -> None:
        super().__init__(n, offsets, accel_limits, step_s, platoons=platoons)
        p = params or PloegCACCParams()
        self.params = p
        self._k = (_positive("kp", p.kp), _positive("kd", p.kd))
        self.headway = _headways(headway_s, self.n)
        self._state = np.zeros(self.n)
        self._held = np.zeros(self.n - 1)

    def reset(self) -> None:
        super().reset()
        self._state[:] = 0.0

    def _law(self, t, xt, v, a, link, first):
        if not first:
            return self._held
        kp, kd = (self._at(k) for k in self._k)
        h = self.headway[self._f]
        xp = self._nbr(link, "position", xt, self.pred)  # the radar's gap and speed
        vp = self._nbr(link, "speed", v, self.pred)
        up = self._packet(link, "acceleration", self.pred)  # the packet's, as sent
        e = xp - xt[self._f] - h * v[self._f]
        edot = vp - v[self._f] - h * a[self._f]
        u_old = self._state[self._f]
        self._held = u_old + self.step_s / h * (-u_old + kp * e + kd * edot + up)
        full = np.zeros(self.n)
        full[self._f] = self._held
        self._state[self._f] = self._bounded(full, v)[self._f]
        return self._held


@dataclass(frozen=True)
class ConsensusParams:
    """The CC model's consensus gains (its matrices divided by its factor 1000): b 1.8,
    k 0.08 to the leader and 0.86 to the predecessor (0.46 for the first follower, which
    has only the leader); the policy's headway (0.8 s) and standstill (15 m)."""

    b: float = 1.8
    k_leader: float = 0.08
    k_predecessor: float = 0.86
    k_first: float = 0.46


@final
class ConsensusCACC(PeerProtocol):
    """The consensus CACC of Santini, Salvi, Valente, Pescapè, Segata & Lo Cigno,
    "A consensus-based approach for platooning with inter-vehicular communications and its
    validation in realistic scenarios", IEEE Trans. Veh. Technol. 66(3), 2017, as SUMO's CC
    model implements it: every follower listens to the leader and its predecessor,

    ``u_i = -b (v_i - v_0) - (1 / d_i) sum_j k_ij (x_i - x_j + D_ij)``,
    ``D_ij = sum_{k=j}^{i-1} (h v_0 + l_k + s_0)`` (the desired front-to-front distance),

    ``d_i`` the number of neighbours, positions predicted to the time of actuation
    ``t + dt`` with each vehicle's speed: its own current state, the neighbours' newest
    packets as sent (``MSCFModel_CC::_consensus``: ``x_b + v_b (t + dt - t_b)``, the speeds
    held; no radar).  The gap it regulates is ``s_0 + h v_0``, the
    *leader's* speed (the platoon's time-headway policy, with the own speed, agrees in steady
    motion).  Defaults: the CC model's (b = 1.8, k = 0.08 / 0.86, h = 0.8 s, s_0 = 15 m).
    """

    signals = ("position", "speed")
    uses_leader = True

    def __init__(self, n: int, offsets: npt.ArrayLike, headway_s: npt.ArrayLike, step_s: float,
                 params: ConsensusParams | None = None,
                 accel_limits: tuple[npt.ArrayLike, npt.ArrayLike] | None = None, *,
                 platoons: int = 1) -> None:
        super().__init__(n, offsets, accel_limits, step_s, platoons=platoons)
        p = params or ConsensusParams()
        self.params = p
        self._k = tuple(_positive(name, getattr(p, name)) for name in (
            "b", "k_first", "k_leader", "k_predecessor"))
        h = _headways(headway_s, self.n)
        per = h[self._f].reshape(self.platoons, -1)  # the followers of each platoon
        if np.ptp(per, axis=1).max() > 0:
            raise ControllerError(f"headway_s: one finite value > 0 for every follower, got "
                                  f"{np.asarray(headway_s).tolist()!r}")
        #: one headway (with several platoons: each vehicle its platoon's)
        self.headway = float(h[-1]) if self.platoons == 1 else h

    def _law(self, t, xt, v, a, link, first):
        h, dt = self._at(self.headway), self.step_s
        b, k_first, k_leader, k_predecessor = (self._at(k) for k in self._k)
        i = self._position[self._f]
        end = t + dt

        def predicted(graph):  # the CC model's GPS positions, predicted at constant speed
            speed = self._packet(link, "speed", graph)
            ahead = end - self._packet(link, "time", graph)
            return self._packet(link, "position", graph) + speed * ahead, speed

        xl, vl = predicted(self.lead)
        xp, _ = predicted(self.pred)
        own = xt[self._f] + v[self._f] * dt
        lead_term = own - xl + i * h * vl
        pred_term = own - xp + h * vl
        k_lead = np.where(i == 1, k_first, k_leader)
        k_pred = np.where(i == 1, 0.0, k_predecessor)
        degree = np.where(i == 1, 1.0, 2.0)
        return -b * (v[self._f] - vl) - (k_lead * lead_term + k_pred * pred_term) / degree


#: Peer laws by the names experiment files and ``platoon compare`` use.
PEERS = {"acc": ACC, "path-cacc": PathCACC, "ploeg-cacc": PloegCACC,
         "consensus": ConsensusCACC}
