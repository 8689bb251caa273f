r"""Graceful degradation: what a law does when its V2V data goes stale.

Pure mathematics of packet ages and time (no simulator): :class:`Degrading` wraps any
protocol of :mod:`controllers` and, at every control step, compares the age of the newest
packet on each link the law reads over V2V with ``max_age_s``.

Switching (:class:`Hysteresis`)
-------------------------------
A unit (a vehicle, or a link for ``drop-edges``) falls back at the first step at which the
age of a needed packet exceeds ``max_age_s`` (ages are read at every step's start, so within
one step, hence one beacon interval, of the moment it is exceeded), and is released only
after every needed packet has stayed at most ``max_age_s`` old for ``recover_after_s`` without
interruption (hysteresis: no chatter on a link that flickers).

Modes
-----
``acc``
    The vehicle drives on radar alone, Rajamani's constant-time-gap ACC
    (*Vehicle Dynamics and Control*, 2nd ed., eq. (6.18), the CC model's ``_acc``):
    ``u = (dv + lambda (d - r)) / h`` with the radar gap ``d``, relative speed ``dv``,
    headway ``h`` (``headway_s``) and desired gap ``r``.  The desired gap does not jump:
    ``r = g_fb(v) + delta`` with the fallback policy ``g_fb(v) = s_0 + h v`` and an offset
    ``delta`` that starts at ``g_coop(v) - g_fb(v)`` (so ``r`` equals the cooperative desired
    gap at the switch) and moves to 0 by at most ``gap_rate_mps * dt`` per step.  On recovery
    the target becomes the cooperative gap again, ``r = g_coop(v) + delta`` with ``delta``
    moving to 0 at the same rate, and the cooperative law resumes when ``r`` has reached it
    (the ``recover`` event).  Every law can use it (it needs the radar).
``estimated``
    Ploeg, Semsar-Kazerooni, Lijster, van de Wouw & Nijmeijer, "Graceful degradation of
    cooperative adaptive cruise control", IEEE T-ITS 16(1), 2015: the CACC keeps its law and
    spacing, with the predecessor's acceleration estimated from on-board sensors in place of
    the communicated one.  The estimate (:class:`PredecessorEstimator`) is a steady-state
    Kalman filter on the predecessor's speed and acceleration with Singer's manoeuvre model
    (``a' = -a / tau_m + w``; Singer, IEEE TAES 6(4), 1970), measuring its speed
    ``v_i + dv_i`` by radar.  For laws whose only V2V signal is the predecessor's command
    (``ploeg-cacc``).
``drop-edges``
    For the paper's laws: the edges whose V2V data is stale leave the graph (the receiver
    reads its own value on them, so they contribute nothing), which makes every operator's
    Laplacian time-varying, ``L_k(t)``.  Radar-only edges never go stale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from controllers.errors import ControllerError
from controllers.graphs import predecessor_following

__all__ = [
    "FALLBACK_MODES",
    "Degrading",
    "FallbackParams",
    "Hysteresis",
    "PredecessorEstimator",
    "acc_command",
]

#: ``off`` (no fallback layer) and the modes of the module docstring.
FALLBACK_MODES = ("off", "acc", "estimated", "drop-edges")

#: Defaults of the mode-specific parameters (written out for the mode in use):
#: ``acc``: the CC model's ACC lambda and 2 m standstill, Plexe's 1.2 s ACC headway, a 1 m/s
#: gap rate; ``estimated``: the estimator's manoeuvre time, acceleration and speed noise.
ACC_DEFAULTS = {"headway_s": 1.2, "standstill_m": 2.0, "gap_rate_mps": 1.0,
                "lambda_per_s": 0.1}
ESTIMATOR_DEFAULTS = {"maneuver_time_s": 1.0, "accel_std_mps2": 1.0, "speed_noise_mps": 0.05}


@dataclass(frozen=True)
class FallbackParams:
    """``[controller.fallback]``: when and how a law degrades (module docstring).

    ``max_age_s``: a needed neighbour's newest packet older than this switches; ``mode``;
    ``recover_after_s``: fresh data for this long switches back.  ``acc`` reads
    ``headway_s``, ``standstill_m``, ``gap_rate_mps`` and ``lambda_per_s``; ``estimated``
    reads ``maneuver_time_s``, ``accel_std_mps2`` and ``speed_noise_mps``
    (:data:`ACC_DEFAULTS`, :data:`ESTIMATOR_DEFAULTS`).
    """

    mode: Literal[FALLBACK_MODES] = "acc"  # type: ignore[valid-type]
    max_age_s: float = 0.5
    recover_after_s: float = 1.0
    headway_s: float | None = None
    standstill_m: float | None = None
    gap_rate_mps: float | None = None
    lambda_per_s: float | None = None
    maneuver_time_s: float | None = None
    accel_std_mps2: float | None = None
    speed_noise_mps: float | None = None


class Hysteresis:
    """Switching of ``n`` units on packet ages, sampled every ``step_s`` (module docstring).

    ``update(t, age)`` returns the indices that entered fallback (``age > max_age_s``) and
    those released: every sample since the last stale one fresh, for ``recover_after_s``
    counted from the first fresh sample (``t - t_last_stale >= recover_after_s + step_s``).
    """

    def __init__(self, n: int, max_age_s: float, recover_after_s: float,
                 step_s: float) -> None:
        self.max_age = float(max_age_s)
        self.hold = float(recover_after_s) + float(step_s) - 1e-9
        self.active = np.zeros(n, dtype=bool)
        self.last_stale = np.full(n, -np.inf)
        self._stale = np.zeros(n, dtype=bool)
        self._scratch = np.zeros(n, dtype=bool)

    def update(self, t: float, age: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        stale, act, tmp = self._stale, self.active, self._scratch
        np.greater(age, self.max_age, out=stale)
        np.copyto(self.last_stale, t, where=stale)
        np.greater(stale, act, out=tmp)  # stale and not active
        entered = np.flatnonzero(tmp)
        if not np.count_nonzero(act):
            act |= tmp
            return entered, entered[:0]
        np.less_equal(self.last_stale, t - self.hold, out=tmp)
        tmp &= act
        released = np.flatnonzero(tmp)
        act[released] = False
        act[entered] = True
        return entered, released


def acc_command(gap: np.ndarray, dv: np.ndarray, desired: np.ndarray, headway_s: float,
                lambda_per_s: float) -> np.ndarray:
    """Rajamani's CTG ACC, eq. (6.18): ``u = (dv + lambda (gap - desired)) / h``."""
    return (dv + lambda_per_s * (gap - desired)) / headway_s


class PredecessorEstimator:
    r"""The predecessor's speed and acceleration estimated from radar (Ploeg et al. 2015).

    State :math:`(v_p, a_p)` with Singer's model :math:`\dot a_p = -a_p/\tau_m + w`, white
    noise of intensity :math:`2 \sigma_a^2 / \tau_m` (stationary acceleration variance
    :math:`\sigma_a^2`), sampled exactly over the step ``h`` (Van Loan's matrix exponential);
    measurement :math:`z = v_p + n`, :math:`n \sim N(0, \sigma_v^2)`.  The filter runs with
    its steady-state gain (``scipy.linalg.solve_discrete_are``), identical for every
    follower, so one update is a few vector operations:
    :math:`\hat x^- = F \hat x`, :math:`\hat x = \hat x^- + K (z - \hat v_p^-)`.
    """

    def __init__(self, n: int, step_s: float, maneuver_time_s: float, accel_std_mps2: float,
                 speed_noise_mps: float) -> None:
        from scipy.linalg import expm, solve_discrete_are

        alpha = 1.0 / maneuver_time_s
        a_c = np.array([[0.0, 1.0], [0.0, -alpha]])
        q_c = np.array([[0.0, 0.0], [0.0, 2.0 * alpha * accel_std_mps2**2]])
        van_loan = expm(np.block([[-a_c, q_c], [np.zeros((2, 2)), a_c.T]]) * step_s)
        f = van_loan[2:, 2:].T
        q = f @ van_loan[:2, 2:]
        h = np.array([[1.0, 0.0]])
        r = np.array([[speed_noise_mps**2]])
        prior = solve_discrete_are(f.T, h.T, q, r)  # the predicted covariance's fixed point
        self.gain = (prior @ h.T / (h @ prior @ h.T + r)).ravel()
        self.f = f
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self._started = False

    def update(self, z: np.ndarray) -> np.ndarray:
        """One step with the measured predecessor speeds ``z``; returns the acceleration
        estimates."""
        if not self._started:
            self._started = True
            self.v[:] = z
            return self.a
        f, k = self.f, self.gain
        v = f[0, 0] * self.v + f[0, 1] * self.a
        a = f[1, 1] * self.a
        innovation = z - v
        self.v = v + k[0] * innovation
        self.a = a + k[1] * innovation
        return self.a


class _View:
    """The link the wrapped law reads through: the real one, with stale edges dropped
    (``drop-edges``) or the predecessor's acceleration estimated (``estimated``)."""

    def __init__(self, owner: Degrading, link) -> None:
        self.owner = owner
        self.link = link

    def neighbours(self, signal: str, values: np.ndarray, graph) -> np.ndarray:
        out = self.link.neighbours(signal, values, graph)
        return self.owner._adjust(signal, values, graph, out)

    def held(self, signal: str, graph, values: np.ndarray | None = None) -> np.ndarray:
        """The packets as sent (the peers' reads, ``V2VLink.held``), adjusted as
        :meth:`neighbours` is: a dropped edge reads the receiver's own value, the
        predecessor's acceleration its estimate (send times are left as they are)."""
        out = self.link.held(signal, graph, values)
        if signal == "time" or values is None:
            return out
        return self.owner._adjust(signal, values, graph, out)

    def __getattr__(self, name: str):
        return getattr(self.link, name)


class Degrading:
    """A protocol with the fallback layer (module docstring): the same interface as the law
    it wraps (``accel``, ``record``, ``reset``, ``order``, ...).

    Parameters
    ----------
    law
        The protocol (any law of :mod:`controllers`).
    params : FallbackParams
        Mode and switching; mode-specific fields resolved (not None) for the mode in use.
    offsets : ndarray (N,)
        The formation offsets ``d_ref`` the law and its link use.
    gap_m, headway_s : ndarray (N,)
        The law's own spacing policy ``g_coop(v) = gap_m + headway_s v``; ``gap_m`` is also
        the constant part that ``d_ref`` is built from (so the radar gap is
        ``x_hat_{i-1} - x_i + gap_m``, in the law's coordinates ``x - d_ref``).
    step_s : float
        Control step (the gap's rate limit is per step).
    """

    def __init__(self, law, params: FallbackParams, offsets: np.ndarray, gap_m: np.ndarray,
                 headway_s: np.ndarray, step_s: float) -> None:
        if params.mode not in FALLBACK_MODES[1:]:
            raise ControllerError(f"fallback mode: {params.mode!r} is not one of "
                                  f"{FALLBACK_MODES[1:]}")
        self.law = law
        self.params = params
        self.mode = params.mode
        self.n = int(np.asarray(offsets).size)
        self.offsets = np.asarray(offsets, float)
        self.gap = np.asarray(gap_m, float)
        self.headway = np.asarray(headway_s, float)
        self.step_s = float(step_s)
        self.order = getattr(law, "order", 2)
        self.uses_acceleration = getattr(law, "uses_acceleration", False)
        self.operators = getattr(law, "operators", ())
        self.signals = getattr(law, "signals", ())
        self.pred = predecessor_following(self.n)
        #: fallback (or returning) per vehicle; events ``(t, kind, vehicle, other, age)``
        self.in_fallback = np.zeros(self.n, dtype=bool)
        self.events: list[tuple[float, str, int, int, float]] = []
        self.steps_in_fallback = np.zeros(self.n, dtype=np.int64)
        self.switches = np.zeros(self.n, dtype=np.int64)
        self.steps = 0
        self._new_step = True
        self._bound = False
        # acc: 0 cooperative, 1 fallback, 2 returning; the desired gap's offset
        self.on_fb = np.zeros(self.n, dtype=bool)
        self.returning = np.zeros(self.n, dtype=bool)
        self.delta = np.zeros(self.n)
        self._on_acc = False
        self.desired_gap = np.full(self.n, np.nan)
        self.estimator = None
        if self.mode == "estimated":
            self.estimator = PredecessorEstimator(self.n - 1, self.step_s,
                                                  params.maneuver_time_s,
                                                  params.accel_std_mps2,
                                                  params.speed_noise_mps)
        self._dropped: dict[int, np.ndarray] = {}
        self._empty = np.zeros(0, dtype=np.int64)
        self._any_active = False
        self._seen = self._plan_seen = -1
        self._oldest = -math.inf
        #: the cooperative desired gap changes with the speed (time headway) or not
        self._policy_moves = bool(np.any(self.headway))
        self._coop = self.gap.copy()  # g_coop(v) (the constant gap when it does not move)
        self._fb = np.zeros(self.n)
        self._tmp = np.zeros(self.n)
        self._done = np.zeros(self.n, dtype=bool)
        if self.mode == "acc":
            rate = params.gap_rate_mps * self.step_s
            self._rate_lo, self._rate_hi = np.full(self.n, -rate), np.full(self.n, rate)
        self.desired_gap[:] = self.gap
        self.desired_gap[0] = np.nan

    # ------------------------------------------------------------------ protocol interface
    def record(self, t: float, x, v, a=None) -> None:
        """Start a control step (forwarded to the law)."""
        self._new_step = True
        if a is None:
            self.law.record(t, x, v)
        else:
            self.law.record(t, x, v, a)

    def reset(self) -> None:
        """Forget the law's history (the switching state is kept)."""
        self.law.reset()

    def accel(self, t: float, x, v, link=None, a=None) -> np.ndarray:
        """The law's commands, with vehicles in ``acc`` fallback on radar and the links of
        the other modes adjusted."""
        x = np.asarray(x, float)
        v = np.asarray(v, float)
        active = link is not None and hasattr(link, "link_ages")
        if active and self._new_step:
            self._new_step = False
            self._switch(t, x, v, link)
        view = _View(self, link) if active and self.mode != "acc" else link
        if a is None:
            u = self.law.accel(t, x, v, link=view)
        else:
            u = self.law.accel(t, x, v, link=view, a=a)
        if active and self.mode == "acc" and self._on_acc:  # the law's u is its own copy
            gap, dv = self._radar(x, v, link)
            p = self.params
            u_acc = acc_command(gap, dv, self.desired_gap[1:], p.headway_s, p.lambda_per_s)
            np.copyto(u[1:], u_acc, where=self.in_fallback[1:])
        return u

    # ------------------------------------------------------------------ switching
    def _radar(self, x: np.ndarray, v: np.ndarray, link) -> tuple[np.ndarray, np.ndarray]:
        """Gap to and relative speed of whatever is directly ahead (followers 1..N-1)."""
        xt = x - self.offsets
        xp = link.neighbours("position", xt, self.pred)
        vp = link.neighbours("speed", v, self.pred)
        return xp - xt[1:] + self.gap[1:], vp - v[1:]

    def _bind(self, link) -> None:
        self._bound = True
        rx = link.links.rx
        self._rx = rx
        self._tx = link.links.tx
        unit = rx.size if self.mode == "drop-edges" else self.n
        p = self.params
        self.hysteresis = Hysteresis(unit, p.max_age_s, p.recover_after_s, self.step_s)
        self._worst = np.full(self.n, -math.inf)
        self._needed_version = -1

    def _needed(self, link) -> None:
        """The links the law reads over V2V, grouped by receiver (kept until the link's
        plans change)."""
        if link.plan_version == self._needed_version:
            return
        self._needed_version = link.plan_version
        idx = np.flatnonzero(link.v2v_links)
        rx = self._rx[idx]
        self._need_idx, self._need_rx = idx, rx
        starts = np.flatnonzero(np.r_[True, rx[1:] != rx[:-1]]) if rx.size else rx
        self._need_starts = starts
        self._need_vehicle = rx[starts] if rx.size else rx
        self._one_each = rx.size == starts.size  # one needed link per vehicle

    def _vehicle_ages(self, link) -> np.ndarray:
        """Per vehicle, the largest age over its needed links (-inf: it needs none)."""
        self._needed(link)
        worst = self._worst
        if not self._need_idx.size:
            return worst
        ages = link.link_ages_of(self._need_idx)
        self._need_ages = ages
        if self._one_each:
            worst[self._need_rx] = ages
        else:
            worst[self._need_vehicle] = np.maximum.reduceat(ages, self._need_starts)
        return worst

    def _quiet(self, t: float, link) -> bool:
        """Nobody in fallback and no needed packet older than ``max_age_s``: nothing can
        switch this step (the common case, decided by one minimum over the needed links)."""
        if self._any_active or self._on_acc:
            return False
        if link.deliveries != self._seen or link.plan_version != self._plan_seen:
            self._seen, self._plan_seen = link.deliveries, link.plan_version
            needed = np.flatnonzero(link.v2v_links)
            self._oldest = link.newest_times(needed).min() if needed.size else math.inf
        return t - self._oldest <= self.params.max_age_s

    def _switch(self, t: float, x: np.ndarray, v: np.ndarray, link) -> None:
        if not self._bound:
            self._bind(link)
        self._link = link
        self.steps += 1
        if self.mode == "estimated":
            _, dv = self._radar(x, v, link)
            self.estimator.update(v[1:] + dv)
        if self._quiet(t, link):
            if self._policy_moves:
                np.add(self.gap, self.headway * v, out=self.desired_gap)
            return
        if self.mode == "drop-edges":
            ages = link.link_ages()
            age = np.where(link.v2v_links, ages, -math.inf)
            entered, released = self.hysteresis.update(t, age)
            if entered.size or released.size:
                self._dropped.clear()
                for e in entered:
                    self._event(t, "fallback", int(self._rx[e]), int(self._tx[e]), ages[e])
                for e in released:
                    self._event(t, "recover", int(self._rx[e]), int(self._tx[e]), ages[e])
                was = self.in_fallback.copy()
                self.in_fallback[:] = False
                self.in_fallback[self._rx[self.hysteresis.active]] = True
                self.switches += self.in_fallback & ~was
        else:
            worst = self._vehicle_ages(link)
            entered, released = self.hysteresis.update(t, worst)
            ages = None  # the needed links' ages: self._need_ages
            if self.mode == "acc":
                self._gaps(t, v, entered, released, ages)
            else:
                for i in entered:
                    self._event(t, "fallback", int(i), *self._stalest(i, ages))
                for i in released:
                    self._event(t, "recover", int(i), *self._stalest(i, ages))
                self.switches[entered] += 1
                self.in_fallback[entered] = True
                self.in_fallback[released] = False
        self._any_active = bool(np.count_nonzero(self.hysteresis.active))
        if self.mode != "acc" and self._policy_moves:
            np.add(self.gap, self.headway * v, out=self.desired_gap)
        self.desired_gap[0] = np.nan
        if self._any_active or self._on_acc:
            self.steps_in_fallback += self.in_fallback

    def _stalest(self, i: int, ages=None) -> tuple[int, float]:
        """The sender of vehicle ``i``'s oldest needed packet, and its age."""
        rx = self._need_rx
        lo, hi = np.searchsorted(rx, i), np.searchsorted(rx, i, side="right")
        k = lo + int(np.argmax(self._need_ages[lo:hi]))
        return int(self._tx[self._need_idx[k]]), float(self._need_ages[k])

    def _event(self, t: float, kind: str, vehicle: int, other: int, age: float) -> None:
        self.events.append((float(t), kind, vehicle, other, float(age)))

    def _gaps(self, t: float, v: np.ndarray, entered, released, ages) -> None:
        """The desired gap of every vehicle on ACC (module docstring, ``acc``): ``on_fb``
        (its target is the fallback policy) or ``returning`` (its target is the
        cooperative gap again; the cooperative law resumes when it is reached)."""
        p = self.params
        on_fb, back, delta = self.on_fb, self.returning, self.delta
        coop = self._coop
        if self._policy_moves:
            np.multiply(self.headway, v, out=coop)
            coop += self.gap
        if not (entered.size or released.size or self._on_acc):
            np.copyto(self.desired_gap, coop)
            return
        fb = self._fb
        np.multiply(v, p.headway_s, out=fb)
        fb += p.standstill_m
        if entered.size:
            e = entered
            new = e[~(on_fb[e] | back[e])]
            for i in new:  # a vehicle still returning never handed over: no new switch
                self._event(t, "fallback", int(i), *self._stalest(i, ages))
            self.switches[new] += 1
            delta[e] += coop[e] - fb[e]
            delta[new] = coop[new] - fb[new]
            on_fb[e] = True
            back[e] = False
        if released.size:
            r = released[on_fb[released]]
            delta[r] += fb[r] - coop[r]
            on_fb[r] = False
            back[r] = True
        # delta moves to 0 by at most one step's rate (exactly 0 once within it); vehicles
        # off ACC have delta = 0 already
        tmp = self._tmp
        np.maximum(delta, self._rate_lo, out=tmp)
        np.minimum(tmp, self._rate_hi, out=tmp)
        delta -= tmp
        done = self._done
        np.logical_not(delta, out=done)
        done &= back
        if np.count_nonzero(done):
            for i in np.flatnonzero(done):
                self._event(t, "recover", int(i), *self._stalest(i, ages))
            back &= ~done
        np.logical_or(on_fb, back, out=self.in_fallback)
        self._on_acc = bool(np.count_nonzero(self.in_fallback))
        gap = self.desired_gap
        np.copyto(gap, coop)
        np.copyto(gap, fb, where=on_fb)
        gap += delta

    # ------------------------------------------------------------------ link adjustments
    def _adjust(self, signal: str, values: np.ndarray, graph, out: np.ndarray) -> np.ndarray:
        if self.mode == "drop-edges":
            drop = self._dropped_edges(graph)
            if drop.size:
                out = np.array(out, float)
                out[drop] = values[graph.rows[drop]]
            return out
        if signal in ("command", "acceleration") and self.in_fallback.any():
            pred = (graph.cols == graph.rows - 1) & self.in_fallback[graph.rows]
            if pred.any():
                out = np.array(out, float)
                out[pred] = self.estimator.a[graph.rows[pred] - 1]
        return out

    def _dropped_edges(self, graph) -> np.ndarray:
        """Edges of ``graph`` read over V2V whose link is dropped."""
        if not self.hysteresis.active.any():
            return self._empty
        found = self._dropped.get(id(graph))
        if found is None:
            li, v2v = self._link.edge_links(graph)
            found = np.flatnonzero(self.hysteresis.active[li] & v2v)
            self._dropped[id(graph)] = found
        return found

    def summary(self) -> dict:
        """Time share in fallback and switches per vehicle (``metrics.json``)."""
        steps = max(self.steps, 1)
        share = self.steps_in_fallback / steps
        return {
            "mode": self.mode,
            "max_age_s": self.params.max_age_s,
            "recover_after_s": self.params.recover_after_s,
            "time_share": share[1:].tolist(),
            "switches": self.switches[1:].tolist(),
            "max_time_share": float(share[1:].max()) if self.n > 1 else 0.0,
            "total_switches": int(self.switches[1:].sum()),
        }
