"""First-order feedback operators ``L_k(z, t)`` and their time derivatives along trajectories.

Each operator maps a signal ``z in R^N`` (one value per vehicle) at time ``t`` to ``R^N``.
The compositional protocols (paper eq. (second-controller) and eq. (statespace)) need, besides
the value, the exact time derivatives ``d^k/dt^k L(z(t), t)`` along a trajectory given
``z, z', ..., z^(k)``; these are computed analytically, never by numerically differentiating
signals.

Neighbour values
----------------
``value(z, t, nbr)`` optionally takes ``nbr``, an edge-aligned array (length ``E`` of the
operator's graph): ``nbr[e]`` is what vehicle ``graph.rows[e]`` knows of the signal of its
neighbour ``graph.cols[e]`` (e.g. a delayed V2V message). By default ``nbr = z[graph.cols]``
(ideal, instantaneous relative sensing). Then

    (L z)_i = sum_{e : rows[e] = i} w_e (z_i - nbr_e).

Delayed operators (:class:`DelayedRelative`, :class:`DelayedAbsolute`) draw delayed values
from their own history, pushed by ``record(t, z)``; they refuse an explicit ``nbr``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any, Literal, final

import numpy as np
import numpy.typing as npt
from scipy import sparse

try:  # the C++ kernel behind ``csr_array @ vector``, without ~10 us of dispatch per call
    from scipy.sparse._sparsetools import csr_matvec as _csr_matvec
except ImportError:  # pragma: no cover - private scipy API; fall back to the operator
    _csr_matvec = None

from controllers.errors import ControllerError, GraphError
from controllers.graphs import Graph

__all__ = [
    "DelayedAbsolute",
    "DelayedRelative",
    "Gating",
    "Linear",
    "Operator",
    "Saturated",
    "SinusoidalGating",
    "TimeVarying",
    "poisson_arrivals",
]

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _positive(
    value: ArrayLike, n: int, who: str, what: str, allow_zero_entries: bool = False
) -> float | FloatArray:
    """A scalar > 0 or an ``(n,)`` array of finite values (> 0, or >= 0 if allowed)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"{who}: {what} must be a number, got {value!r}") from exc
    if arr.ndim == 0:
        v = float(arr)
        if not math.isfinite(v) or v <= 0.0:
            raise ControllerError(f"{who}: {what} must be finite and > 0, got {v}")
        return v
    if arr.shape != (n,):
        raise ControllerError(
            f"{who}: {what} must be a scalar or have shape ({n},), got shape {arr.shape}"
        )
    bad = ~np.isfinite(arr) | ((arr < 0.0) if allow_zero_entries else (arr <= 0.0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        bound = ">= 0" if allow_zero_entries else "> 0"
        raise ControllerError(
            f"{who}: {what} must be finite and {bound}, got {float(arr[k])} at vehicle {k}"
        )
    if allow_zero_entries and not (arr > 0).any():
        raise ControllerError(f"{who}: {what} is zero for every vehicle")
    return arr.copy()


def _as_signal(z: ArrayLike, n: int, who: str, what: str = "signal") -> FloatArray:
    arr = np.asarray(z, dtype=np.float64)
    if arr.shape != (n,):
        raise ControllerError(f"{who}: {what} must have shape ({n},), got shape {arr.shape}")
    return arr


def _edge_signal(nbr: ArrayLike, graph: Graph, who: str) -> FloatArray:
    arr = np.asarray(nbr, dtype=np.float64)
    if arr.shape != (graph.num_edges,):
        raise ControllerError(
            f"{who}: neighbour values must be edge-aligned with shape ({graph.num_edges},) "
            f"for graph '{graph.name}', got shape {arr.shape}"
        )
    return arr


def _laplacian_apply(graph: Graph, z: FloatArray, nbr: FloatArray | None, who: str) -> FloatArray:
    """``(L z)_i = sum_e w_e (z_i - nbr_e)``; CSR matvec ``L z`` when ``nbr`` is ``None``."""
    if nbr is None:
        lap = graph.laplacian
        if _csr_matvec is None:
            return lap @ z
        n = graph.n
        out = np.zeros(n)
        _csr_matvec(n, n, lap.indptr, lap.indices, lap.data, np.ascontiguousarray(z), out)
        return out
    nbr = _edge_signal(nbr, graph, who)
    diff = graph.weights * (z[graph.rows] - nbr)
    return np.bincount(graph.rows, weights=diff, minlength=graph.n)


def _check_order(order: int, zs: Sequence[Any], who: str) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise ControllerError(f"{who}: derivative order must be an integer >= 0, got {order!r}")
    if len(zs) < order + 1:
        raise ControllerError(
            f"{who}: derivative of order {order} needs {order + 1} signals "
            f"[z, z', ..., z^({order})], got {len(zs)}"
        )
    return int(order)


def _nbr_at(nbrs: Sequence[ArrayLike | None] | None, k: int) -> ArrayLike | None:
    if nbrs is None or k >= len(nbrs):
        return None
    return nbrs[k]


# --------------------------------------------------------------------------------------------
# operators
# --------------------------------------------------------------------------------------------


class Operator(ABC):
    """A first-order feedback operator ``L(z, t): R^N -> R^N`` on a graph.

    Attributes
    ----------
    graph
        The communication/sensing graph (``W[i, j] > 0`` iff ``i`` listens to ``j``).
    label
        Name used in error messages; protocols set it to ``"L1"``, ``"L2"``, ...
    relative
        Whether the operator implements relative feedback, paper Assumption 1:
        ``L(z + 1 a, t) = L(z, t)``.
    delayed
        Whether the operator depends on the past of ``z`` (a functional ``L(z_t, t)``); such
        operators may only be the outermost operator of a composition (paper Sec. IV-C and
        appendix counterexample).
    smoothness
        ``k`` such that ``L`` is ``C^k`` along trajectories (``inf`` for linear time-invariant
        operators, 0 for saturations and ``max(sin, 0)`` gatings); paper Assumption 4 needs
        ``L_k in C^(n-1-k)``.
    """

    relative: bool = True
    delayed: bool = False
    smoothness: float = math.inf

    def __init__(self, graph: Graph, label: str | None = None) -> None:
        if not isinstance(graph, Graph):
            raise GraphError(
                f"{label or type(self).__name__}: graph must be a controllers.Graph, "
                f"got {type(graph).__name__}"
            )
        self.graph = graph
        self._label = label

    @property
    def label(self) -> str:
        """Label used in messages (``"L1"``, ...); the class name until a protocol sets it."""
        return self._label if self._label is not None else type(self).__name__

    @label.setter
    def label(self, value: str) -> None:
        self._label = str(value)

    @property
    def n(self) -> int:
        """Number of vehicles ``N``."""
        return self.graph.n

    def set_graph(self, graph: Graph) -> None:
        """Act on ``graph`` from now on (same ``N``): the time-varying Laplacian of a
        platoon whose membership changes."""
        if not isinstance(graph, Graph) or graph.n != self.graph.n:
            raise GraphError(f"{self.label}: set_graph needs a Graph over {self.graph.n} "
                             "vehicles")
        self.graph = graph

    @abstractmethod
    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        """``L(z, t)``, shape ``(N,)``."""

    @abstractmethod
    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        """``d^order/dt^order L(z(t), t)`` given ``zs = [z, z', ..., z^(order)]``.

        ``nbrs`` optionally holds the edge-aligned neighbour values of each ``z^(k)``
        (``None`` entries mean ideal sensing). ``order = 0`` is :meth:`value`.
        """

    def rate(
        self,
        z: ArrayLike,
        zdot: ArrayLike,
        t: float,
        nbr: ArrayLike | None = None,
        nbr_dot: ArrayLike | None = None,
    ) -> FloatArray:
        """``d/dt L(z(t), t)`` along a trajectory with ``z' = zdot``: :meth:`derivative` order 1.

        This is the compositional term ``d/dt L_1(x, t)`` of paper eq. (second-controller).
        """
        nbrs = None if nbr is None and nbr_dot is None else [nbr, nbr_dot]
        return self.derivative([z, zdot], t, 1, nbrs)

    def record(self, t: float, z: ArrayLike) -> None:  # noqa: B027 - deliberate no-op default
        """Push the sample ``z(t)`` to the operator's history (no-op unless delayed)."""

    def reset(self) -> None:  # noqa: B027 - deliberate no-op default
        """Forget any recorded history (no-op unless delayed)."""


@final
class Linear(Operator):
    """Linear time-invariant consensus operator ``L(z) = k L z`` (paper Example 1).

    Parameters
    ----------
    graph
        Graph with Laplacian ``L = diag(W 1) - W``.
    gain
        ``k``, a scalar or per-vehicle ``(N,)`` array, finite and ``> 0``.

    Notes
    -----
    Time derivatives: ``d^j/dt^j (k L z) = k L z^(j)`` (paper Sec. IV-A).
    """

    def __init__(self, graph: Graph, gain: ArrayLike = 1.0, label: str | None = None) -> None:
        super().__init__(graph, label)
        self.gain = _positive(gain, graph.n, self.label, "gain")

    @property
    def gain(self) -> float | FloatArray:
        """``k`` (a scalar or ``(N,)`` array)."""
        return self._gain

    @gain.setter
    def gain(self, value: float | FloatArray) -> None:
        self._gain = value
        # a unit scalar gain multiplies by 1.0, an exact no-op: skipped (one array operation
        # less per evaluation, ~0.5 us at small N)
        self._unit = isinstance(value, float) and value == 1.0

    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        z = _as_signal(z, self.n, self.label)
        if nbr is None and _csr_matvec is not None:
            return self._product(np.ascontiguousarray(z))
        lz = _laplacian_apply(self.graph, z, nbr, self.label)
        return lz if self._unit else self._gain * lz

    def _product(self, z: FloatArray) -> FloatArray:
        """``k L z`` for a checked, contiguous float64 ``z`` of shape ``(N,)``: the CSR
        product of :func:`_laplacian_apply` without its checks and dispatch (the
        compositional law evaluates three per step, and at small N each Python call is a
        sizeable share of the step).  Needs scipy's ``csr_matvec``."""
        n = self.n
        lap = self.graph.laplacian
        lz = np.zeros(n)
        _csr_matvec(n, n, lap.indptr, lap.indices, lap.data, z, lz)
        return lz if self._unit else self._gain * lz

    def rate(
        self,
        z: ArrayLike,
        zdot: ArrayLike,
        t: float,
        nbr: ArrayLike | None = None,
        nbr_dot: ArrayLike | None = None,
    ) -> FloatArray:
        """``d/dt k L z = k L zdot``: :meth:`value` of ``zdot`` (the same numbers as
        :meth:`derivative` of order 1, without its generic bookkeeping)."""
        return self.value(zdot, t, nbr_dot)

    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        order = _check_order(order, zs, self.label)
        z = _as_signal(zs[order], self.n, self.label)
        lz = _laplacian_apply(self.graph, z, _nbr_at(nbrs, order), self.label)
        return lz if self._unit else self._gain * lz

    def __repr__(self) -> str:
        return f"Linear({self.graph.name}, gain={self.gain})"


@final
class Saturated(Operator):
    """Saturated operator ``sat(L_in(z, t))``, clipped elementwise to ``[-limit, limit]``.

    Paper Sec. IV-A / V-B: ``L(z, t) = sat(L z)``. A wrapper around any inner operator.

    Notes
    -----
    Derivatives are taken almost everywhere (paper Sec. III-C, Dini derivative):
    ``d^k/dt^k sat(f(t)) = 1{|f(t)| < limit} f^(k)(t)`` for ``k >= 1``.
    """

    def __init__(self, inner: Operator, limit: ArrayLike, label: str | None = None) -> None:
        if not isinstance(inner, Operator):
            raise ControllerError(
                f"{label or 'Saturated'}: inner must be an Operator, got {type(inner).__name__}"
            )
        self.inner = inner
        super().__init__(inner.graph, label)
        if label is not None:
            self.label = label
        self.limit = _positive(limit, self.n, self.label, "limit")

    @Operator.label.setter
    def label(self, value: str) -> None:
        self._label = str(value)
        self.inner.label = str(value)

    @property
    def relative(self) -> bool:  # type: ignore[override]
        return self.inner.relative

    @property
    def delayed(self) -> bool:  # type: ignore[override]
        return self.inner.delayed

    @property
    def smoothness(self) -> float:  # type: ignore[override]
        return min(0.0, self.inner.smoothness)

    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        inner = self.inner.value(z, t, nbr)
        return np.clip(inner, -self.limit, self.limit)

    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        order = _check_order(order, zs, self.label)
        if order == 0:
            return self.value(zs[0], t, _nbr_at(nbrs, 0))
        unsaturated = np.abs(self.inner.value(zs[0], t, _nbr_at(nbrs, 0))) < self.limit
        return np.where(unsaturated, self.inner.derivative(zs, t, order, nbrs), 0.0)

    def record(self, t: float, z: ArrayLike) -> None:
        self.inner.record(t, z)

    def reset(self) -> None:
        self.inner.reset()

    def set_graph(self, graph: Graph) -> None:
        self.inner.set_graph(graph)
        self.graph = graph

    def __repr__(self) -> str:
        return f"Saturated({self.inner!r}, limit={self.limit})"


class Gating(ABC):
    """Diagonal time-varying gating ``D(t)`` for :class:`TimeVarying` (``L(t) = D(t) L``)."""

    smoothness: float = math.inf

    @property
    @abstractmethod
    def n(self) -> int:
        """Number of vehicles."""

    @abstractmethod
    def value(self, t: float) -> FloatArray:
        """Diagonal of ``D(t)``, shape ``(N,)``, entries ``>= 0``."""

    @abstractmethod
    def derivative(self, t: float, order: int) -> FloatArray:
        """Diagonal of ``D^(order)(t)`` (almost everywhere), shape ``(N,)``."""

    @abstractmethod
    def integral(self, t0: float, t1: float) -> FloatArray:
        """Diagonal of ``int_{t0}^{t1} D(tau) dtau``, shape ``(N,)``."""


@final
class SinusoidalGating(Gating):
    """Gating of the paper's time-varying example (Sec. V-A).

    ``D_ii(t) = max(sin(w_i t + p_i), 0)``.

    Parameters
    ----------
    omega
        Angular frequencies ``w_i`` (rad/s), shape ``(N,)``, finite and non-zero.
    phi
        Phases ``p_i`` (rad), shape ``(N,)``, finite.

    Notes
    -----
    ``D`` is continuous but only piecewise smooth: a.e. ``D^(k)_ii(t) = w_i^k sin(w_i t + p_i +
    k pi/2)`` where ``sin(w_i t + p_i) > 0`` and 0 elsewhere (so ``Ddot_ii = w_i cos(.)`` on the
    active set, as used by paper eq. (2ndtimevarying)).
    """

    smoothness = 0.0

    def __init__(self, omega: ArrayLike, phi: ArrayLike) -> None:
        omega = np.asarray(omega, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        if omega.ndim != 1 or phi.shape != omega.shape or omega.size < 1:
            raise ControllerError(
                f"SinusoidalGating: omega and phi must be 1-D arrays of the same length, "
                f"got shapes {omega.shape} and {phi.shape}"
            )
        bad = ~np.isfinite(omega) | (omega == 0.0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ControllerError(
                f"SinusoidalGating: omega must be finite and non-zero, got {float(omega[k])} "
                f"at vehicle {k}"
            )
        if not np.isfinite(phi).all():
            k = int(np.flatnonzero(~np.isfinite(phi))[0])
            raise ControllerError(
                f"SinusoidalGating: phi must be finite, got {float(phi[k])} at vehicle {k}"
            )
        self.omega = omega.copy()
        self.phi = phi.copy()

    @classmethod
    def random(
        cls,
        n: int,
        rng: np.random.Generator,
        omega_range: tuple[float, float] = (0.5, 2.0),
    ) -> SinusoidalGating:
        """Frequencies uniform in ``omega_range`` (rad/s), phases uniform in ``[0, 2 pi)``."""
        lo, hi = (float(v) for v in omega_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
            raise ControllerError(
                f"SinusoidalGating.random: omega_range must satisfy 0 < lo <= hi, got {omega_range}"
            )
        return cls(rng.uniform(lo, hi, size=n), rng.uniform(0.0, 2.0 * math.pi, size=n))

    @property
    def n(self) -> int:
        return int(self.omega.size)

    def value(self, t: float) -> FloatArray:
        return np.maximum(np.sin(self.omega * t + self.phi), 0.0)

    def derivative(self, t: float, order: int) -> FloatArray:
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
            raise ControllerError(
                f"SinusoidalGating: derivative order must be an integer >= 0, got {order!r}"
            )
        if order == 0:
            return self.value(t)
        angle = self.omega * t + self.phi
        active = np.sin(angle) > 0.0
        return np.where(active, self.omega**order * np.sin(angle + order * math.pi / 2), 0.0)

    def integral(self, t0: float, t1: float) -> FloatArray:
        """Closed form of ``int_{t0}^{t1} max(sin(w tau + p), 0) dtau`` per vehicle."""

        def antiderivative(theta: FloatArray) -> FloatArray:
            # F(theta) = int_0^theta max(sin s, 0) ds: 2 per full period, 1 - cos on [0, pi].
            periods = np.floor(theta / (2.0 * math.pi))
            s = theta - 2.0 * math.pi * periods
            partial = np.where(s < math.pi, 1.0 - np.cos(s), 2.0)
            return 2.0 * periods + partial

        th0 = self.omega * float(t0) + self.phi
        th1 = self.omega * float(t1) + self.phi
        return (antiderivative(th1) - antiderivative(th0)) / self.omega

    def __repr__(self) -> str:
        return f"SinusoidalGating(n={self.n})"


@final
class TimeVarying(Operator):
    """Time-varying linear operator ``L(t) z = k D(t) L z`` with diagonal gating ``D(t)``.

    Paper Sec. IV-B and V-A: ``L_k(t) = D(t) L_path`` with ``D_ii(t) = max(sin(w_i t + p_i), 0)``.

    Notes
    -----
    Derivatives by the Leibniz rule (paper Sec. IV-B):
    ``d^j/dt^j (D(t) L z) = sum_i binom(j, i) D^(i)(t) L z^(j-i)``; in particular the rate
    ``Ddot(t) L z + D(t) L zdot`` of paper eq. (2ndtimevarying). With ``max(sin, 0)`` gating
    ``D`` is only ``C^0``, so derivatives of order >= 1 hold almost everywhere (away from the
    gating kinks).
    """

    def __init__(
        self, graph: Graph, gating: Gating, gain: ArrayLike = 1.0, label: str | None = None
    ) -> None:
        super().__init__(graph, label)
        if not isinstance(gating, Gating):
            raise ControllerError(
                f"{self.label}: gating must be a Gating (e.g. SinusoidalGating), "
                f"got {type(gating).__name__}"
            )
        if gating.n != graph.n:
            raise ControllerError(
                f"{self.label}: gating has {gating.n} vehicles but graph '{graph.name}' "
                f"has {graph.n}"
            )
        self.gating = gating
        self.gain = _positive(gain, graph.n, self.label, "gain")

    @property
    def smoothness(self) -> float:  # type: ignore[override]
        return self.gating.smoothness

    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        z = _as_signal(z, self.n, self.label)
        lz = _laplacian_apply(self.graph, z, nbr, self.label)
        return self.gain * self.gating.value(t) * lz

    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        order = _check_order(order, zs, self.label)
        total = np.zeros(self.n)
        for i in range(order + 1):  # Leibniz rule over derivative orders, not vehicles
            z = _as_signal(zs[order - i], self.n, self.label)
            lz = _laplacian_apply(self.graph, z, _nbr_at(nbrs, order - i), self.label)
            total += math.comb(order, i) * self.gating.derivative(t, i) * lz
        return self.gain * total

    def weighted_adjacency_integral(self, t0: float, t1: float) -> sparse.csr_array:
        """``int_{t0}^{t1} W(tau) dtau`` with ``W(t) = k D(t) W`` (for joint connectivity)."""
        scale = np.broadcast_to(self.gain * self.gating.integral(t0, t1), (self.n,))
        return sparse.csr_array(sparse.diags_array(scale) @ self.graph.adjacency)

    def __repr__(self) -> str:
        return f"TimeVarying({self.graph.name}, {self.gating!r}, gain={self.gain})"


class _History:
    """Recorded samples ``(t_k, z_k)`` with linear interpolation, amortised O(1) pushes."""

    def __init__(self, n: int, owner: Operator) -> None:
        self._n = n
        self._owner = owner  # for the label in messages (protocols relabel operators)
        self.clear()

    @property
    def _who(self) -> str:
        return self._owner.label

    def clear(self) -> None:
        self._t = np.empty(64)
        self._z = np.empty((64, self._n))
        self._start = 0
        self._stop = 0

    @property
    def times(self) -> FloatArray:
        return self._t[self._start : self._stop]

    @property
    def states(self) -> FloatArray:
        return self._z[self._start : self._stop]

    def push(self, t: float, z: FloatArray) -> None:
        t = float(t)
        if not math.isfinite(t):
            raise ControllerError(f"{self._who}: record time must be finite, got {t}")
        if self._stop > self._start:
            last = self._t[self._stop - 1]
            if t < last:
                raise ControllerError(
                    f"{self._who}: record times must be non-decreasing, got t={t} after {last}"
                )
            if t == last:
                self._z[self._stop - 1] = z
                return
        if self._stop == self._t.size:
            size = self._stop - self._start
            capacity = self._t.size if size < self._t.size // 2 else 2 * self._t.size
            new_t = np.empty(capacity)
            new_z = np.empty((capacity, self._n))
            new_t[:size] = self.times
            new_z[:size] = self.states
            self._t, self._z, self._start, self._stop = new_t, new_z, 0, size
        self._t[self._stop] = t
        self._z[self._stop] = z
        self._stop += 1

    def prune(self, before: float) -> None:
        """Drop samples not needed for queries at times ``>= before``."""
        k = int(np.searchsorted(self.times, before, side="right")) - 1
        if k > 0:
            self._start += k

    def sample(
        self, s: ArrayLike, idx: npt.NDArray[np.int64], now_t: float, now_z: FloatArray
    ) -> FloatArray:
        """``z_{idx[m]}(s[m])`` by linear interpolation.

        The current ``(now_t, now_z)`` acts as the newest sample when it is newer than the
        history; queries before the first sample return the first value.
        """
        times, states = self.times, self.states
        stored = times.size
        if stored == 0:
            return now_z[idx].astype(np.float64, copy=True)
        if now_t > times[-1]:
            times = np.append(times, now_t)  # O(history) floats; states are read in place
        h = times.size
        s = np.clip(np.asarray(s, dtype=np.float64), times[0], times[-1])
        if h == 1:
            return states[0, idx].astype(np.float64, copy=True)
        k = np.clip(np.searchsorted(times, s, side="right") - 1, 0, h - 2)
        t0, t1 = times[k], times[k + 1]
        width = t1 - t0
        frac = np.divide(s - t0, width, out=np.zeros_like(s), where=width > 0)
        z0 = states[k, idx]
        k1 = k + 1
        newest = k1 >= stored
        z1 = states[np.minimum(k1, stored - 1), idx]
        if newest.any():
            z1 = np.where(newest, now_z[idx], z1)
        return z0 + frac * (z1 - z0)


@final
class DelayedRelative(Operator):
    """Delayed relative consensus operator (paper eq. (delayed_consensus)), outermost only.

    ``L(z_t, t)_i = k sum_j w_ij (z_i(t) - z_j(t - tau_ij(t)))`` with bounded delays
    ``0 <= tau_ij(t) <= max_delay_s``.

    Parameters
    ----------
    graph, gain
        Graph and gain ``k`` (scalar or ``(N,)``).
    delay_s
        Constant delay (s) or a callable ``t -> (E,)`` per-edge delays (CSR edge order).
    max_delay_s
        Bound on the delays (defaults to ``delay_s`` when it is a constant; required for a
        callable). History older than this is discarded.

    Notes
    -----
    Delayed neighbour values are linearly interpolated from samples pushed by
    :meth:`record`; before the first sample the first value is used, and between the newest
    sample and ``t`` the current ``z`` is the newest point. The operator is a functional of the
    past, so it has no time derivative and, by the paper's appendix counterexample, may only be
    the outermost operator ``L_n`` of a composition.
    """

    delayed = True

    def __init__(
        self,
        graph: Graph,
        gain: ArrayLike = 1.0,
        delay_s: float | Callable[[float], ArrayLike] = 0.0,
        max_delay_s: float | None = None,
        label: str | None = None,
    ) -> None:
        super().__init__(graph, label)
        self.gain = _positive(gain, graph.n, self.label, "gain")
        if callable(delay_s):
            if max_delay_s is None:
                raise ControllerError(
                    f"{self.label}: max_delay_s is required when delay_s is a callable"
                )
            self._delay_fn: Callable[[float], ArrayLike] | None = delay_s
            self._delay_const = 0.0
        else:
            d = float(delay_s)
            if not math.isfinite(d) or d < 0.0:
                raise ControllerError(f"{self.label}: delay_s must be finite and >= 0, got {d}")
            self._delay_fn = None
            self._delay_const = d
            max_delay_s = d if max_delay_s is None else max_delay_s
        m = float(max_delay_s)
        if not math.isfinite(m) or m < 0.0:
            raise ControllerError(f"{self.label}: max_delay_s must be finite and >= 0, got {m}")
        if self._delay_fn is None and self._delay_const > m:
            raise ControllerError(
                f"{self.label}: delay_s = {self._delay_const} exceeds max_delay_s = {m}"
            )
        self.max_delay_s = m
        self._history = _History(graph.n, self)

    def delays(self, t: float) -> FloatArray:
        """Per-edge delays ``tau_e(t)``, shape ``(E,)``, checked against ``max_delay_s``."""
        e = self.graph.num_edges
        if self._delay_fn is None:
            return np.full(e, self._delay_const)
        raw = np.asarray(self._delay_fn(t), dtype=np.float64)
        try:
            tau = np.broadcast_to(raw, (e,))
        except ValueError as exc:
            raise ControllerError(
                f"{self.label}: delay_s(t) must return a scalar or shape ({e},), "
                f"got shape {raw.shape}"
            ) from exc
        bad = ~np.isfinite(tau) | (tau < 0.0) | (tau > self.max_delay_s * (1 + 1e-12))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ControllerError(
                f"{self.label}: delay at t={t} on edge {k} must be in "
                f"[0, max_delay_s={self.max_delay_s}], got {float(tau[k])}"
            )
        return tau

    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        if nbr is not None:
            raise ControllerError(
                f"{self.label}: DelayedRelative takes delayed neighbour values from its own "
                f"recorded history; pass nbr=None (use Linear with a delaying link instead)"
            )
        z = _as_signal(z, self.n, self.label)
        g = self.graph
        if g.num_edges == 0:
            return np.zeros(self.n)
        delayed = self._history.sample(t - self.delays(t), g.cols, float(t), z)
        diff = g.weights * (z[g.rows] - delayed)
        return self.gain * np.bincount(g.rows, weights=diff, minlength=g.n)

    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        order = _check_order(order, zs, self.label)
        if order == 0:
            return self.value(zs[0], t, _nbr_at(nbrs, 0))
        raise ControllerError(
            f"{self.label}: DelayedRelative has no time derivative (a delayed operator may "
            f"only be the outermost operator of a composition)"
        )

    def record(self, t: float, z: ArrayLike) -> None:
        self._history.push(t, _as_signal(z, self.n, self.label))
        self._history.prune(float(t) - self.max_delay_s)

    def reset(self) -> None:
        self._history.clear()

    def __repr__(self) -> str:
        return (
            f"DelayedRelative({self.graph.name}, gain={self.gain}, max_delay_s={self.max_delay_s})"
        )


OwnState = Literal["current", "delayed"]


@final
class DelayedAbsolute(Operator):
    """Delayed absolute (GPS) feedback of the paper's last case study (Sec. V-C), outermost only.

    ``L2(z_t, t) = D z(t) - D_tau(t) (1 r)``, i.e.
    ``value_i = d_i (z_i(t) - r(t_i^k))`` where ``t_i^k <= t`` is vehicle ``i``'s latest GPS
    arrival time (``tau_i(t) = t - t_i^k``) and ``r`` the GPS reference (e.g. the virtual
    leader's speed).

    Parameters
    ----------
    gain
        ``d``: scalar ``> 0`` or per-vehicle ``(N,)`` array ``>= 0`` (zero ``d_0`` switches the
        leader's GPS feedback off; otherwise it acts on vehicle 0 too).
    reference
        Callable ``r(t) -> float``. Evaluated once per arrival time, the first time it is
        needed, and cached.
    arrivals
        ``N`` sorted arrays of GPS arrival times (see :func:`poisson_arrivals`).
    own_state
        ``"current"`` (the compositional GPS term, paper Sec. V-C) or ``"delayed"``:
        ``value_i = d_i (z_i(t_i^k) - r(t_i^k))``, the raw delayed GPS error a conventional
        controller would use; needs the own history via :meth:`record`.

    Notes
    -----
    Before a vehicle's first arrival it has no GPS fix and contributes 0. The operator has no
    edges (its graph is the empty graph on ``N`` vehicles), ``relative = False`` (it relaxes
    Assumption 1) and ``delayed = True``.
    """

    relative = False
    delayed = True

    def __init__(
        self,
        gain: ArrayLike,
        reference: Callable[[float], float],
        arrivals: Sequence[ArrayLike],
        own_state: OwnState = "current",
        label: str | None = None,
    ) -> None:
        who = label or "DelayedAbsolute"
        if not callable(reference):
            raise ControllerError(f"{who}: reference must be a callable r(t) -> float")
        if own_state not in ("current", "delayed"):
            raise ControllerError(
                f"{who}: own_state must be 'current' or 'delayed', got {own_state!r}"
            )
        arrays = [np.asarray(a, dtype=np.float64).ravel() for a in arrivals]
        n = len(arrays)
        if n < 1:
            raise ControllerError(f"{who}: arrivals must hold one array per vehicle, got none")
        for i, a in enumerate(arrays):
            if not np.isfinite(a).all():
                raise ControllerError(f"{who}: arrival times of vehicle {i} must be finite")
            if a.size > 1 and (np.diff(a) < 0).any():
                raise ControllerError(f"{who}: arrival times of vehicle {i} must be sorted")
        super().__init__(
            Graph(sparse.csr_array((n, n), dtype=np.float64), name="gps (no edges)"), label
        )
        self.gain = _positive(gain, n, self.label, "gain", allow_zero_entries=True)
        self.reference = reference
        self.own_state: OwnState = own_state
        self._lengths = np.array([a.size for a in arrays], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(self._lengths)[:-1]]).astype(np.int64)
        self._flat = np.concatenate(arrays) if self._lengths.sum() else np.zeros(0)
        self._ref_cache = np.full(self._flat.size, np.nan)
        self._history = _History(n, self)

    def _search(self, t: float) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """Flat index of each vehicle's latest arrival ``<= t`` (vectorised bisection)."""
        lo = np.zeros(self.n, dtype=np.int64)
        hi = self._lengths.copy()
        last = max(self._flat.size - 1, 0)
        while True:
            active = lo < hi
            if not active.any():
                break
            mid = (lo + hi) // 2
            le = self._flat[np.minimum(self._offsets + mid, last)] <= t
            lo = np.where(active & le, mid + 1, lo)
            hi = np.where(active & ~le, mid, hi)
        has = lo > 0
        return np.minimum(self._offsets + np.maximum(lo - 1, 0), last), has

    def last_arrival(self, t: float) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """Latest GPS arrival ``t_i^k <= t`` per vehicle (``-inf`` if none) and a has-fix mask."""
        flat_idx, has = self._search(t)
        if self._flat.size == 0:
            return np.full(self.n, -np.inf), has
        return np.where(has, self._flat[flat_idx], -np.inf), has

    def _reference_at(
        self, flat_idx: npt.NDArray[np.int64], has: npt.NDArray[np.bool_]
    ) -> FloatArray:
        need = flat_idx[has]
        missing = np.unique(need[np.isnan(self._ref_cache[need])])
        for k in missing:  # only arrivals not evaluated before (usually none per step)
            value = float(self.reference(float(self._flat[k])))
            if not math.isfinite(value):
                raise ControllerError(
                    f"{self.label}: reference({float(self._flat[k])}) is not finite: {value}"
                )
            self._ref_cache[k] = value
        out = np.zeros(self.n)
        out[has] = self._ref_cache[need]
        return out

    def value(self, z: ArrayLike, t: float, nbr: ArrayLike | None = None) -> FloatArray:
        if nbr is not None and np.asarray(nbr).size:
            raise ControllerError(f"{self.label}: DelayedAbsolute has no neighbours (nbr given)")
        z = _as_signal(z, self.n, self.label)
        flat_idx, has = self._search(t)
        ref = self._reference_at(flat_idx, has)
        if self.own_state == "current":
            own = z
        else:
            t_k = np.where(has, self._flat[flat_idx] if self._flat.size else t, t)
            own = self._history.sample(t_k, np.arange(self.n), float(t), z)
        return self.gain * np.where(has, own - ref, 0.0)

    def derivative(
        self,
        zs: Sequence[ArrayLike],
        t: float,
        order: int,
        nbrs: Sequence[ArrayLike | None] | None = None,
    ) -> FloatArray:
        order = _check_order(order, zs, self.label)
        if order == 0:
            return self.value(zs[0], t)
        raise ControllerError(
            f"{self.label}: DelayedAbsolute has no time derivative (a delayed operator may "
            f"only be the outermost operator of a composition)"
        )

    def record(self, t: float, z: ArrayLike) -> None:
        if self.own_state != "delayed":
            return
        self._history.push(t, _as_signal(z, self.n, self.label))
        t_k, has = self.last_arrival(t)
        if has.all():
            self._history.prune(float(t_k.min()))

    def reset(self) -> None:
        self._history.clear()

    def __repr__(self) -> str:
        return f"DelayedAbsolute(n={self.n}, own_state={self.own_state!r})"


def poisson_arrivals(
    n: int,
    mean_interarrival_s: float,
    horizon_s: float,
    rng: np.random.Generator,
    start_s: float = 0.0,
) -> list[FloatArray]:
    """GPS arrival times per vehicle: a Poisson process with an arrival at ``start_s``.

    Returns ``n`` sorted arrays ``[start_s, start_s + E_1, start_s + E_1 + E_2, ...]`` with
    exponential gaps of mean ``mean_interarrival_s``, truncated at ``horizon_s`` (inclusive).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ControllerError(f"poisson_arrivals: n must be an integer >= 1, got {n!r}")
    mean = float(mean_interarrival_s)
    if not math.isfinite(mean) or mean <= 0.0:
        raise ControllerError(
            f"poisson_arrivals: mean_interarrival_s must be finite and > 0, got {mean}"
        )
    horizon, start = float(horizon_s), float(start_s)
    if not (math.isfinite(horizon) and math.isfinite(start)) or horizon < start:
        raise ControllerError(
            f"poisson_arrivals: need finite start_s <= horizon_s, got {start} and {horizon}"
        )
    if not isinstance(rng, np.random.Generator):
        raise ControllerError("poisson_arrivals: rng must be a numpy.random.Generator")
    span = horizon - start
    m = int(span / mean * 1.5 + 10 * math.sqrt(span / mean + 1) + 10)
    gaps = rng.exponential(mean, size=(n, m))
    times = start + np.concatenate([np.zeros((n, 1)), np.cumsum(gaps, axis=1)], axis=1)
    while (times[:, -1] <= horizon).any():  # extremely unlikely: extend every row
        more = rng.exponential(mean, size=(n, m))
        times = np.concatenate([times, times[:, -1:] + np.cumsum(more, axis=1)], axis=1)
    return [row[row <= horizon].copy() for row in times]
