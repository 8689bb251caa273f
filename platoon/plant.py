"""The plant interface shared by the ideal double integrator and the SUMO co-simulation.

Data flows one way per step::

    plant --Snapshot--> sensing/comms --> controller --> actuation --> plant.advance(policy)

A plant never sees a controller object, only a *policy*: a callable that maps the time and
the (possibly trial) state of every member to the commanded, already saturated, acceleration.
The ideal plant may call it at intermediate Runge-Kutta stages; the SUMO plant calls it once
per step with the snapshot's values.  A NaN entry means "not commanded by us" (a ``traffic``
leader left to SUMO's own car-following model).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: ``policy(time_s, position_m, speed_mps, accel_mps2) -> command_mps2`` (shape (N,) each);
#: ``accel_mps2`` is the acceleration the actuators are realising (the lag state).
Policy = Callable[[float, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class DiscreteLag:
    """First-order actuator lag ``tau a' = u - a`` as both sampled plants realise it.

    The acceleration realised over step k (held constant over it, as SUMO's ballistic update
    does) is

        a_k = alpha a_{k-1} + (1 - alpha) u_k,     alpha = exp(-h / tau),

    the exact response of the continuous lag sampled at the step ends, applied from the step
    that commands it; ``tau = 0`` gives ``a_k = u_k`` (no lag).  Vehicles have their own
    ``tau`` (the leader's lag is separate: ``actuation.leader_lag_s``).  The ideal ``zoh``
    plant and the SUMO plant share this class, which is why they agree to rounding with lag as
    without; the ``rk4`` plant integrates the continuous lag instead.

    ``model = "plexe"`` is the engine of SUMO's CC model (Plexe's ``FirstOrderLagModel``)
    instead, the backward-Euler coefficient ``alpha = tau / (tau + h)`` (0.833 against 0.819
    for tau = 0.5 s, h = 0.1 s), so that the Python peers and the CC model share one
    actuator.  That engine is fed the controller acceleration bounded above by what the car
    can reach in one step (``maxNextSpeed``: ``v + accel dt``) but not below (-11 m/s^2 read
    back from a braking PATH CACC with decel 8 m/s^2), and clamps its *output* to
    ``[-decel, accel]`` (``FirstOrderLagModel::getRealAcceleration``): with ``limits`` this
    lag does the same (the runner clips the command above only), and the clamped output is
    the acceleration the next step goes on from (the CC model's ``getAcceleration``).

    Parameters
    ----------
    lag_s : ndarray (N,)
        Time constants tau >= 0 [s].
    step_s : float
    model : {"exact", "plexe"}
    limits : (ndarray, ndarray), optional
        ``(lo, hi)`` the output is clamped to (``plexe``).
    """

    def __init__(self, lag_s: np.ndarray, step_s: float, model: str = "exact",
                 limits: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        tau = np.asarray(lag_s, float)
        self.lag_s = tau
        self.model = model
        self.limits = limits
        self.active = bool((tau > 0).any())
        safe = np.where(tau > 0, tau, 1.0)
        if model == "plexe":  # SUMO's CC model: a_k = h/(tau+h) u_k + tau/(tau+h) a_{k-1}
            self.alpha = np.where(tau > 0, safe / (safe + step_s), 0.0)
        else:
            self.alpha = np.where(tau > 0, np.exp(-step_s / safe), 0.0)
        self.a = np.zeros(tau.shape)

    def reset(self, a: np.ndarray) -> None:
        """Set the realised acceleration (e.g. the one measured at control start)."""
        self.a = np.array(a, float)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """The acceleration realised over this step for the command ``u``; advances the lag."""
        if not self.active:
            self.a = np.array(u, float)
        else:
            self.a = self.alpha * self.a + (1.0 - self.alpha) * u
        if self.limits is not None:  # the CC model's engine clamps its output (NaN stays)
            np.clip(self.a, self.limits[0], self.limits[1], out=self.a)
        return self.a


@dataclass(frozen=True)
class Snapshot:
    """Everything read from the plant at one instant, for all N members (index 0 = leader).

    Attributes
    ----------
    time_s : float
        Simulation time of the reading.
    position_m : ndarray, shape (N,)
        Front-bumper position along the platoon's route, continuous across edges and lanes.
    speed_mps : ndarray, shape (N,)
    accel_mps2 : ndarray, shape (N,)
        Acceleration realised over the step that ended at ``time_s``.
    gap_m : ndarray, shape (N,)
        Front bumper of i to rear bumper of i-1; ``nan`` for the leader.
    extra : dict of str to ndarray
        Plant-specific per-vehicle readings logged as extra columns (e.g. ``fuel_mg_per_s``).
    """

    time_s: float
    position_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    gap_m: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Event:
    """Something that happened to a member (or between two) at ``time_s``.

    ``kind`` is one of ``collision``, ``teleport``, ``arrival``, ``removal`` (also of
    background vehicles cleared from the platoon's start), ``emergency-brake``,
    ``speed-override``, ``cut-in`` (an outside vehicle between two members; ``other`` names it)
    and ``cut-out`` (it has left), ``member-lost``,
    ``insertion``; with manoeuvres (:mod:`platoon.maneuvers`) also ``maneuver`` (started,
    completed, aborted), ``phase`` (a phase's start and end), ``membership`` (the platoons
    after a change) and ``exit`` (a member that left, routed to or gone at its exit edge).
    """

    time_s: float
    kind: str
    vehicle: str
    other: str = ""
    detail: str = ""


class Plant(ABC):
    """A simulated platoon of ``n`` members advanced in fixed steps of ``step_s``.

    Use as a context manager: ``__enter__`` starts the simulator, ``__exit__`` closes it.
    """

    n: int
    step_s: float

    #: Why control ended: ``"ok"``, ``"collision"``, ``"member-lost"``, ...
    status: str = "ok"

    def __init__(self) -> None:
        self.events: list[Event] = []

    def __enter__(self) -> Plant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abstractmethod
    def start(self) -> Snapshot:
        """Bring every member into the simulation; return the snapshot where control begins."""

    @abstractmethod
    def advance(self, policy: Policy) -> Snapshot | None:
        """Advance one step under ``policy``; ``None`` when the run cannot go on (see status)."""

    def close(self) -> None:  # noqa: B027 - a plant with nothing to release keeps this
        """Release the simulator (idempotent)."""
