"""The ideal plant: an exact double integrator x'' = u for every member.

Two integrators, one interface (:class:`platoon.plant.Plant`):

``rk4``
    Classical fourth-order Runge-Kutta on the closed loop: the policy (the control law) is
    evaluated at every stage, so the run approximates the paper's continuous-time ODE with a
    global error O(h^4).  Delayed terms read recorded history (method of steps): the delay
    must be at least one step, so every delayed sample lies in the past.
``zoh``
    The command is held over each step (zero-order hold) and the double integrator is
    integrated exactly, ``x += v h + u h^2 / 2``: the same sampled loop SUMO realises with
    ballistic position updates, for ideal-vs-SUMO comparisons.

An optional first-order actuator lag ``a' = (u - a) / tau`` per vehicle is part of the state
(``rk4``), or, with ``zoh``, the discrete lag :class:`platoon.plant.DiscreteLag` that the SUMO
plant uses too (the acceleration realised over a step is held, as SUMO's ballistic update
holds it), so the two sampled plants agree to rounding with lag as without.  No speed floor:
the ideal plant is the mathematics.
"""

from __future__ import annotations

import numpy as np

from platoon.plant import DiscreteLag, Event, Plant, Policy, Snapshot


class IdealPlant(Plant):
    """Double-integrator platoon.

    Parameters
    ----------
    position_m, speed_mps : ndarray (N,)
        Initial front-bumper positions (leader first) and speeds.
    lengths_m : ndarray (N,)
        Vehicle lengths, for the bumper-to-bumper gaps.
    step_s : float
    integrator : ``"rk4"`` or ``"zoh"``
    lag_s : float or ndarray (N,)
        Actuator time constants tau per vehicle (0 = none).
    ids : tuple of str, optional
        Member names used in events (default ``platoon.<i>``).
    lag_model : {"exact", "plexe"}
        Discretisation of the lag on the ``zoh`` plant (:class:`platoon.plant.DiscreteLag`).
    accel_limits : (ndarray, ndarray), optional
        ``(-decel_max, accel_max)``: the ``plexe`` engine clamps its output to them.
    leader_state : callable, optional
        ``t -> (position_m, speed_mps)`` of a kinematically prescribed leader.  With ``rk4``
        the leader's state is reset to it at the end of every step, so kinks of its profile
        (the start of a sinusoid, the end of a ramp) cost no accuracy; the policy's leader
        acceleration drives only the intermediate stages.
    traction : platoon.energy.TractionLimit, optional
        Power-limited acceleration: ``zoh`` caps the acceleration realised over the step
        (and the lag goes on from the capped value, as on SUMO); ``rk4`` caps the
        acceleration at every stage (the lag relaxes towards the capped command).
    """

    def __init__(
        self,
        position_m: np.ndarray,
        speed_mps: np.ndarray,
        lengths_m: np.ndarray,
        step_s: float,
        integrator: str = "rk4",
        lag_s: float | np.ndarray = 0.0,
        leader_state=None,
        ids: tuple[str, ...] | None = None,
        lag_model: str = "exact",
        accel_limits: tuple[np.ndarray, np.ndarray] | None = None,
        traction=None,
    ) -> None:
        super().__init__()
        self.n = len(position_m)
        self.step_s = float(step_s)
        self.integrator = integrator
        self.lag_s = np.broadcast_to(np.asarray(lag_s, float), (self.n,)).copy()
        # the plexe engine clamps its output to the limits (DiscreteLag)
        limits = accel_limits if lag_model == "plexe" and integrator == "zoh" else None
        self._lag = DiscreteLag(self.lag_s, self.step_s, lag_model, limits)
        self._lagged = self.lag_s > 0
        self._x = np.array(position_m, float)
        self._v = np.array(speed_mps, float)
        self._a = np.zeros(self.n)
        self._lengths = np.asarray(lengths_m, float)
        self._k = 0
        self._leader_state = leader_state
        #: the vehicle(s) ``leader_state`` prescribes (the batched plant's leaders: an array)
        self._leader_index: int | np.ndarray = 0
        self._ids = ids or tuple(f"platoon.{i}" for i in range(self.n))
        self._overlap = np.zeros(self.n, dtype=bool)
        #: the power limit (``platoon.energy.TractionLimit``), or None
        self.traction = traction
        self._gap: np.ndarray | None = None

    def _gaps(self, x: np.ndarray) -> np.ndarray:
        if x is self._x and self._gap is not None:  # the last snapshot's (computed already)
            return self._gap
        gap = np.empty(self.n)
        gap[0] = np.nan
        gap[1:] = x[:-1] - x[1:] - self._lengths[:-1]
        return gap

    def _capped(self, t: float, x: np.ndarray, v: np.ndarray, u: np.ndarray,
                record: bool) -> np.ndarray:
        """``u`` within the power limit (events recorded only when ``record``)."""
        if self.traction is None:
            return u
        if record:
            return self.traction.apply(t, u, v, self._gaps(x), self.events)
        return np.minimum(u, self.traction.cap(v, self._gaps(x)))

    def _snapshot(self, accel: np.ndarray) -> Snapshot:
        gap = np.empty(self.n)
        gap[0] = np.nan
        gap[1:] = self._x[:-1] - self._x[1:] - self._lengths[:-1]
        self._gap = gap
        return Snapshot(
            time_s=self._k * self.step_s,
            position_m=self._x.copy(),
            speed_mps=self._v.copy(),
            accel_mps2=accel,
            gap_m=gap,
        )

    def start(self) -> Snapshot:
        self._k = 0
        return self._snapshot(np.zeros(self.n))

    def advance(self, policy: Policy) -> Snapshot:
        h = self.step_s
        t = self._k * h
        x, v, a = self._x, self._v, self._a
        v_old = v.copy()
        if self.integrator == "zoh":
            a = self._lag(_finite(policy(t, x, v, a)))
            if self.traction is not None:
                a = self._capped(t, x, v, a, True)
                self._lag.a = a  # the lag goes on from the acceleration really realised
            x, v = x + v * h + 0.5 * a * h * h, v + a * h
        elif self._lagged.any():
            tau = np.where(self._lagged, self.lag_s, 1.0)
            lagged = self._lagged
            first = []

            def f(tt, xx, vv, aa):
                u = self._capped(tt, xx, vv, _finite(policy(tt, xx, vv, aa)), not first)
                if not first:
                    first.append(u)
                acc = aa if self.traction is None else \
                    np.minimum(aa, self.traction.cap(vv, self._gaps(xx)))
                return vv, np.where(lagged, acc, u), np.where(lagged, (u - aa) / tau, 0.0)

            k1 = f(t, x, v, a)
            k2 = f(t + h / 2, x + h / 2 * k1[0], v + h / 2 * k1[1], a + h / 2 * k1[2])
            k3 = f(t + h / 2, x + h / 2 * k2[0], v + h / 2 * k2[1], a + h / 2 * k2[2])
            k4 = f(t + h, x + h * k3[0], v + h * k3[1], a + h * k3[2])
            x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            a = a + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            a = np.where(lagged, a, first[0])  # unlagged: the command at the step start
        else:
            a1 = self._capped(t, x, v, _finite(policy(t, x, v, a)), True)
            x2, v2 = x + h / 2 * v, v + h / 2 * a1
            a2 = self._capped(t, x2, v2, _finite(policy(t + h / 2, x2, v2, a1)), False)
            x3, v3 = x + h / 2 * v2, v + h / 2 * a2
            a3 = self._capped(t, x3, v3, _finite(policy(t + h / 2, x3, v3, a2)), False)
            x4, v4 = x + h * v3, v + h * a3
            a4 = self._capped(t, x4, v4, _finite(policy(t + h, x4, v4, a3)), False)
            x = x + h / 6 * (v + 2 * v2 + 2 * v3 + v4)
            v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            a = a1
        self._k += 1
        if self._leader_state is not None and self.integrator == "rk4":
            x[self._leader_index], v[self._leader_index] = self._leader_state(self._k * h)
        self._x, self._v, self._a = x, v, a
        snap = self._snapshot((v - v_old) / h)
        self._record_overlaps(snap)
        return snap

    def _record_overlaps(self, snap: Snapshot) -> None:
        """A ``collision`` event when a follower's gap first drops to zero or below; the
        double integrator itself goes on (it is the mathematics, not a car)."""
        overlap = np.zeros(self.n, dtype=bool)
        overlap[1:] = snap.gap_m[1:] <= 0
        for i in np.flatnonzero(overlap & ~self._overlap):
            self.events.append(Event(snap.time_s, "collision", self._ids[i], self._ids[i - 1],
                                     f"ideal plant: gap {snap.gap_m[i]:.3f} m (overlap)"))
        self._overlap = overlap


def _finite(u: np.ndarray) -> np.ndarray:
    """The ideal plant has no car-following model to fall back on: NaN means zero."""
    u = np.asarray(u, float)
    return np.where(np.isfinite(u), u, 0.0)
