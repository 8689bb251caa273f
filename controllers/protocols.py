"""Second- and higher-order consensus protocols built from first-order operators.

All protocols compute the commands of all ``N`` vehicles in one vectorised call and check the
paper's assumptions when constructed, so an inadmissible protocol cannot be built:

* every relative operator's graph has a directed spanning tree rooted at the leader
  (vehicle 0); for time-varying operators this is the necessary condition on the union graph,
  and :func:`check_joint_connectivity` checks paper Prop. 3 over time windows;
* all operators act on the same number of vehicles;
* in compositions (:class:`Compositional`, :class:`NaiveSerial`, :class:`CompositionalN`) a
  delayed or absolute (non-relative) operator may only be the outermost one (paper Sec. IV-C and
  the appendix counterexample); an absolute outermost operator (the paper's GPS case study)
  is allowed with a warning that Assumption 1 is relaxed.

Neighbour information comes from a *link* (:class:`Link`): ``link.neighbours(signal, values,
graph)`` returns, edge-aligned, what each receiver knows of its neighbour's ``signal`` whose
true current values are ``values``. ``link=None`` means ideal, instantaneous sensing
(:class:`IdealLink`). Delayed operators never ask the link: they use their own history, pushed
by the protocol's ``record``.
"""

from __future__ import annotations

import copy
import math
import typing
import warnings
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import final

import numpy as np
import numpy.typing as npt

from controllers.errors import AssumptionError, ControllerError, GraphError
from controllers.graphs import Graph, _format_vehicles
from controllers.operators import (
    Linear,
    Operator,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    _csr_matvec,
)

__all__ = [
    "PROTOCOLS",
    "Compositional",
    "CompositionalN",
    "Conventional",
    "IdealLink",
    "LagCompensated",
    "Link",
    "NaiveSerial",
    "SecondOrderProtocol",
    "check_joint_connectivity",
]

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike


class Link(typing.Protocol):
    """What receivers know of their neighbours' signals (ideal sensing, V2V with delays, ...)."""

    def neighbours(self, signal: str, values: FloatArray, graph: Graph) -> FloatArray:
        """Edge-aligned ``(E,)`` values of ``signal`` as known by ``graph.rows[e]`` about
        ``graph.cols[e]``, given the senders' true current ``values`` (shape ``(N,)``)."""
        ...


@final
class IdealLink:
    """Ideal, instantaneous link: ``neighbours(...) = values[graph.cols]``."""

    def neighbours(self, signal: str, values: FloatArray, graph: Graph) -> FloatArray:
        """The senders' current values, edge-aligned."""
        return np.asarray(values, dtype=np.float64)[graph.cols]


# --------------------------------------------------------------------------------------------
# assumption checks
# --------------------------------------------------------------------------------------------


def _kind(op: Operator) -> str:
    if isinstance(op, Saturated):
        return f"Saturated({_kind(op.inner)})"
    return type(op).__name__


def _check_operators(
    operators: Sequence[Operator], labels: Sequence[str], composed: bool, stacklevel: int = 4
) -> tuple[Operator, ...]:
    """Validate and label the operators of a protocol (see the module docstring)."""
    ops = tuple(operators)
    for op, label in zip(ops, labels, strict=True):
        if not isinstance(op, Operator):
            raise ControllerError(f"{label}: expected an Operator, got {type(op).__name__}")
    outer = labels[-1]
    if composed:
        for op, label in zip(ops[:-1], labels[:-1], strict=True):
            if op.delayed:
                raise AssumptionError(
                    f"{label}: a delayed operator ({_kind(op)}) may only be the outermost "
                    f"operator {outer} (the paper's appendix: delayed inner operators break the "
                    f"relative-feedback assumption)"
                )
            if not op.relative:
                raise AssumptionError(
                    f"{label}: an absolute (non-relative) operator ({_kind(op)}) may only be "
                    f"the outermost operator {outer} (paper Assumption 1: inner operators must "
                    f"implement relative feedback)"
                )
    n0 = ops[0].n
    for op, label in zip(ops[1:], labels[1:], strict=True):
        if op.n != n0:
            raise AssumptionError(f"{label}: operator has {op.n} vehicles but {labels[0]} has {n0}")
    for op, label in zip(ops, labels, strict=True):
        if op.relative:
            op.graph.check_spanning_tree(label)
        if isinstance(op, TimeVarying) and isinstance(op.gating, SinusoidalGating):
            check_joint_connectivity(op, **sinusoidal_joint_window(op), label=label)
    if composed and not ops[-1].relative:
        warnings.warn(
            f"{outer}: {_kind(ops[-1])} is absolute feedback; Assumption 1 (relative feedback) "
            f"is relaxed for the outermost operator, as in the paper's GPS case study, so "
            f"Theorem 1 does not guarantee consensus",
            UserWarning,
            stacklevel=stacklevel,
        )
    names: dict[int, list[str]] = {}
    for op, label in zip(ops, labels, strict=True):
        names.setdefault(id(op), []).append(label)
    for op in ops:
        op.label = "/".join(names[id(op)])
    return ops


def _rewire_operators(operators: Sequence[Operator], graph: Graph) -> None:
    """Put every operator on ``graph`` (a membership change: the paper's time-varying
    Laplacian ``L(t)``, piecewise constant between phase boundaries) and check the
    connectivity assumption on it again: a spanning forest rooted at the platoon leaders
    (:attr:`Graph.roots`), jointly over a window for time-varying operators."""
    for op in operators:
        if op.n != graph.n:
            raise AssumptionError(f"{op.label}: the new graph has {graph.n} vehicles, the "
                                  f"operator {op.n}")
    for op in operators:
        if op.relative:
            op.set_graph(graph)
            graph.check_spanning_tree(op.label)
            if isinstance(op, TimeVarying) and isinstance(op.gating, SinusoidalGating):
                check_joint_connectivity(op, **sinusoidal_joint_window(op), label=op.label)


def _offsets(offsets: ArrayLike | None, n: int) -> FloatArray:
    if offsets is None:
        return np.zeros(n)
    arr = np.asarray(offsets, dtype=np.float64)
    if arr.shape != (n,):
        raise ControllerError(f"offsets: must have shape ({n},), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        k = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ControllerError(f"offsets: must be finite, got {float(arr[k])} at vehicle {k}")
    return arr.copy()


def _accel_limits(
    limits: tuple[ArrayLike, ArrayLike] | None, n: int
) -> tuple[FloatArray, FloatArray] | None:
    if limits is None:
        return None
    try:
        lo_raw, hi_raw = limits
    except (TypeError, ValueError) as exc:
        raise ControllerError("accel_limits: must be a pair (lo, hi) of (N,) arrays") from exc
    out = []
    for name, raw in (("lo", lo_raw), ("hi", hi_raw)):
        arr = np.asarray(raw, dtype=np.float64)
        try:
            arr = np.broadcast_to(arr, (n,)).copy()
        except ValueError as exc:
            raise ControllerError(
                f"accel_limits: {name} must be a scalar or have shape ({n},), got {arr.shape}"
            ) from exc
        if np.isnan(arr).any():
            raise ControllerError(f"accel_limits: {name} contains NaN")
        out.append(arr)
    lo, hi = out
    if (lo > hi).any():
        k = int(np.flatnonzero(lo > hi)[0])
        raise ControllerError(
            f"accel_limits: lo > hi at vehicle {k} ({float(lo[k])} > {float(hi[k])})"
        )
    return lo, hi


def _signal(values: ArrayLike, n: int, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ControllerError(f"{what}: must have shape ({n},), got shape {arr.shape}")
    return arr


# --------------------------------------------------------------------------------------------
# second-order protocols
# --------------------------------------------------------------------------------------------


class SecondOrderProtocol(ABC):
    """Common interface of the second-order laws ``x'' = u(t, x, v)`` (double integrators).

    Parameters
    ----------
    offsets
        Formation offsets ``d_ref`` (shape ``(N,)``); the law acts on ``x - d_ref``.
    accel_limits
        Optional pair ``(lo, hi)`` of ``(N,)`` arrays (or scalars); the output is clipped.
    """

    signals: tuple[str, ...] = ()
    #: Order of the vehicle model the law is designed for (2: double integrators).
    order: int = 2

    def __init__(
        self,
        operators: Sequence[Operator],
        labels: Sequence[str],
        composed: bool,
        offsets: ArrayLike | None,
        accel_limits: tuple[ArrayLike, ArrayLike] | None,
    ) -> None:
        self.operators = _check_operators(operators, labels, composed)
        self.n = self.operators[0].n
        self.offsets = _offsets(offsets, self.n)
        self.accel_limits = _accel_limits(accel_limits, self.n)

    def _inputs(self, x: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        return _signal(x, self.n, "x") - self.offsets, _signal(v, self.n, "v")

    def _output(self, u: FloatArray) -> FloatArray:
        if self.accel_limits is None:
            return u
        return np.clip(u, self.accel_limits[0], self.accel_limits[1])

    @abstractmethod
    def accel(self, t: float, x: ArrayLike, v: ArrayLike, link: Link | None = None) -> FloatArray:
        """Commanded accelerations ``u``, shape ``(N,)``."""

    @abstractmethod
    def record(self, t: float, x: ArrayLike, v: ArrayLike) -> None:
        """Push the signals the delayed operators need (call once per step with the state)."""

    def reset(self) -> None:
        """Forget the history of every operator."""
        for op in self.operators:
            op.reset()

    def rewire(self, graph: Graph, offsets: ArrayLike | None = None) -> None:
        """Act on ``graph`` (and the formation ``offsets``) from now on: a membership change.

        Every operator keeps its gains and state (a time-varying gating, a delayed
        operator's history of its own signal); the assumptions are checked on the new graph
        (a spanning forest rooted at ``graph.roots``)."""
        _rewire_operators(self._all_operators(), graph)
        if offsets is not None:
            self.offsets = _offsets(offsets, self.n)

    def _all_operators(self) -> tuple[Operator, ...]:
        return tuple(self.operators)


def _ask(link: Link | None, op: Operator, signal: str, values: FloatArray) -> FloatArray | None:
    if link is None or op.delayed:
        return None
    return np.asarray(link.neighbours(signal, values, op.graph), dtype=np.float64)


@final
class Compositional(SecondOrderProtocol):
    """Compositional consensus, paper eq. (second-controller).

    ``u = -L2(v + L1(x, t), t) - d/dt L1(x, t)``

    closes the loop ``(d/dt + L2) o (d/dt + L1) (x) = 0`` (paper eq. (nonlinear_serial), n = 2).
    ``L1`` must be relative and undelayed; ``L2`` may be delayed (DelayedRelative) or absolute
    (DelayedAbsolute, with a warning). Signals: ``"position"`` and ``"speed"`` on L1's graph;
    ``"speed"`` and ``"L1x"`` (each vehicle's own ``L1(x)`` value) on L2's graph.
    """

    signals = ("position", "speed", "L1x")

    def __init__(
        self,
        L1: Operator,  # noqa: N803 - the paper's name
        L2: Operator,  # noqa: N803
        offsets: ArrayLike | None = None,
        accel_limits: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> None:
        super().__init__((L1, L2), ("L1", "L2"), True, offsets, accel_limits)
        self.L1, self.L2 = self.operators
        #: both operators linear and scipy's CSR kernel available: :meth:`accel` without a
        #: link evaluates ``-k2 L (v + k1 L x) - k1 L v`` directly (the same three products
        #: and the same arithmetic, in the same order, without the generic operator calls)
        self._linear = (type(self.L1) is Linear and type(self.L2) is Linear
                        and _csr_matvec is not None)

    def accel(self, t: float, x: ArrayLike, v: ArrayLike, link: Link | None = None) -> FloatArray:
        xt, v = self._inputs(x, v)
        L1, L2 = self.L1, self.L2
        if link is None and self._linear:
            vc = np.ascontiguousarray(v)
            e = L1._product(xt)
            return self._output(-L2._product(v + e) - L1._product(vc))
        px = _ask(link, L1, "position", xt)
        pv = _ask(link, L1, "speed", v)
        e = L1.value(xt, t, px)
        edot = L1.rate(xt, v, t, px, pv)
        if link is None or L2.delayed:
            ny = None
        else:
            ny = _ask(link, L2, "speed", v) + _ask(link, L2, "L1x", e)
        return self._output(-L2.value(v + e, t, ny) - edot)

    def record(self, t: float, x: ArrayLike, v: ArrayLike) -> None:
        if not (self.L1.delayed or self.L2.delayed):
            return  # nothing keeps history: skip the L1(x) evaluation
        xt, v = self._inputs(x, v)
        self.L1.record(t, xt)
        self.L2.record(t, v + self.L1.value(xt, t))


@final
class Conventional(SecondOrderProtocol):
    """Conventional second-order consensus, paper eq. (2ndconventional).

    ``u = -L_vel(v, t) - L_pos(x, t)``; with saturated operators
    ``u = -sat(L v) - sat(L x)`` (paper Sec. V-B). Signals: ``"position"``, ``"speed"``.
    """

    signals = ("position", "speed")

    def __init__(
        self,
        L_pos: Operator,  # noqa: N803 - the paper's name
        L_vel: Operator,  # noqa: N803
        offsets: ArrayLike | None = None,
        accel_limits: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> None:
        super().__init__((L_pos, L_vel), ("L_pos", "L_vel"), False, offsets, accel_limits)
        self.L_pos, self.L_vel = self.operators
        if not self.L_pos.relative:
            raise AssumptionError(
                f"L_pos: an absolute operator ({_kind(self.L_pos)}) compares a position with a "
                f"reference velocity; absolute (GPS) velocity feedback belongs in L_vel"
            )

    def accel(self, t: float, x: ArrayLike, v: ArrayLike, link: Link | None = None) -> FloatArray:
        xt, v = self._inputs(x, v)
        u = -self.L_vel.value(v, t, _ask(link, self.L_vel, "speed", v))
        u = u - self.L_pos.value(xt, t, _ask(link, self.L_pos, "position", xt))
        return self._output(u)

    def record(self, t: float, x: ArrayLike, v: ArrayLike) -> None:
        xt, v = self._inputs(x, v)
        self.L_pos.record(t, xt)
        self.L_vel.record(t, v)


@final
class NaiveSerial(SecondOrderProtocol):
    """Naive serial consensus, paper eq. (2ndserial).

    ``u = -(L1 + L2)(v) - L2(L1(x))``, each operator applied to ``v`` separately and summed;
    with ``L1 = L2 = sat(L_path .)`` this is ``-2 sat(L v) - sat(L sat(L x))`` (Sec. V-B). With
    linear time-invariant operators it coincides with :class:`Compositional`. A delayed ``L2``
    keeps two histories (of ``v`` and of ``L1(x)``). Signals: ``"position"``, ``"speed"``,
    ``"L1x"``.
    """

    signals = ("position", "speed", "L1x")

    def __init__(
        self,
        L1: Operator,  # noqa: N803 - the paper's name
        L2: Operator,  # noqa: N803
        offsets: ArrayLike | None = None,
        accel_limits: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> None:
        super().__init__((L1, L2), ("L1", "L2"), True, offsets, accel_limits)
        self.L1, self.L2 = self.operators
        if not self.L2.relative:
            raise AssumptionError(
                f"L2: the naive serial law applies L2 to L1(x) as well as to v, so an absolute "
                f"operator ({_kind(self.L2)}) would compare a position error with a reference "
                f"velocity; use the compositional law for absolute (GPS) feedback"
            )
        # L2 acts on two signals; a delayed L2 needs a second, independent history.
        self._L2_of_L1x = copy.deepcopy(self.L2) if self.L2.delayed else self.L2

    def accel(self, t: float, x: ArrayLike, v: ArrayLike, link: Link | None = None) -> FloatArray:
        xt, v = self._inputs(x, v)
        L1, L2 = self.L1, self.L2
        e = L1.value(xt, t, _ask(link, L1, "position", xt))
        u = -L1.value(v, t, _ask(link, L1, "speed", v)) - L2.value(v, t, _ask(link, L2, "speed", v))
        u = u - self._L2_of_L1x.value(e, t, _ask(link, self._L2_of_L1x, "L1x", e))
        return self._output(u)

    def record(self, t: float, x: ArrayLike, v: ArrayLike) -> None:
        if not self.L2.delayed:
            return  # nothing keeps history: skip the L1(x) evaluation
        xt, v = self._inputs(x, v)
        self.L2.record(t, v)
        self._L2_of_L1x.record(t, self.L1.value(xt, t))

    def reset(self) -> None:
        super().reset()
        self._L2_of_L1x.reset()

    def _all_operators(self) -> tuple[Operator, ...]:
        extra = (self._L2_of_L1x,) if self._L2_of_L1x is not self.L2 else ()
        return (*self.operators, *extra)


PROTOCOLS: dict[str, type[SecondOrderProtocol]] = {
    "compositional": Compositional,
    "conventional": Conventional,
    "naive": NaiveSerial,
}


# --------------------------------------------------------------------------------------------
# n-th order compositional consensus
# --------------------------------------------------------------------------------------------


_STATE_SIGNALS = ("position", "speed", "acceleration", "jerk")


@final
class CompositionalN:
    """Compositional consensus of order ``n``, paper eq. (nonlinear_serial) / (controller_nthorder).

    The closed loop ``(d/dt + L_n) o ... o (d/dt + L_1)(x) = 0`` in state-space form
    (paper eq. (statespace)):

    ``xi_1 = x``, ``xi_{k+1} = xi_k' + L_k(xi_k, t)``, ``xi_k' = -L_k(xi_k, t) + xi_{k+1}``,
    ``xi_n' = -L_n(xi_n, t)``.

    :meth:`accel` returns the implied highest derivative

    ``x^(n) = -L_n(xi_n, t) - sum_{k<n} d^(n-k)/dt^(n-k) L_k(xi_k, t)``,

    where every ``xi_k^(j)`` (``j <= n-k``) follows from ``x, x', ..., x^(n-1)`` through
    ``xi_{k+1}^(j) = xi_k^(j+1) + d^j/dt^j L_k(xi_k, t)`` using each operator's analytic
    ``derivative``. Inner operators must be relative and undelayed; an inner operator that is
    less smooth than Assumption 4 asks (``L_k in C^(n-1-k)``) triggers a warning.

    Signals asked from a link: ``"position"``, ``"speed"``, ``"acceleration"``, ``"jerk"``,
    ``"x^(j)"`` for the derivatives of ``xi_1 = x`` and ``"xi{k}^(j)"`` for ``k >= 2``.
    """

    def __init__(
        self,
        operators: Sequence[Operator],
        offsets: ArrayLike | None = None,
        accel_limits: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> None:
        ops = tuple(operators)
        if len(ops) < 1:
            raise ControllerError("CompositionalN: needs at least one operator")
        self.order = len(ops)
        labels = [f"L{k + 1}" for k in range(self.order)]
        self.operators = _check_operators(ops, labels, True, stacklevel=3)
        n = self.order
        for k, (op, label) in enumerate(zip(self.operators[:-1], labels[:-1], strict=True)):
            needed = n - 2 - k  # Assumption 4: L_k in C^(n-1-k), k 1-based
            if op.smoothness < needed:
                warnings.warn(
                    f"{label}: {_kind(op)} is only C^{int(op.smoothness)} but Assumption 4 asks "
                    f"{label} in C^{needed} for order {n}; its derivative of order {n - 1 - k} "
                    f"is used almost everywhere and Theorem 1 does not guarantee consensus",
                    UserWarning,
                    stacklevel=2,
                )
        self.n = self.operators[0].n
        self.offsets = _offsets(offsets, self.n)
        self.accel_limits = _accel_limits(accel_limits, self.n)
        names = [_STATE_SIGNALS[j] if j < len(_STATE_SIGNALS) else f"x^({j})" for j in range(n)]
        names += [f"xi{k}^({j})" for k in range(2, n + 1) for j in range(n - k + 1)]
        self.signals: tuple[str, ...] = tuple(names)

    @staticmethod
    def _signal_name(k: int, j: int) -> str:
        if k == 1:
            return _STATE_SIGNALS[j] if j < len(_STATE_SIGNALS) else f"x^({j})"
        return f"xi{k}^({j})"

    def _states(self, states: Sequence[ArrayLike]) -> list[FloatArray]:
        if len(states) != self.order:
            raise ControllerError(
                f"CompositionalN: states must be [x, x', ..., x^({self.order - 1})] "
                f"({self.order} arrays), got {len(states)}"
            )
        out = [_signal(s, self.n, f"states[{j}]") for j, s in enumerate(states)]
        out[0] = out[0] - self.offsets
        return out

    def _xi_derivatives(
        self, t: float, states: list[FloatArray], link: Link | None
    ) -> tuple[list[list[FloatArray]], list[list[FloatArray]]]:
        """``xi[k][j] = xi_{k+1}^(j)`` for ``j <= n-1-k`` and ``dl[k][j] = d^j L_{k+1}(xi_{k+1})``
        (0-based ``k``; the outermost keeps ``j = 0`` only)."""
        n = self.order
        xi: list[list[FloatArray]] = [list(states)]
        dl: list[list[FloatArray]] = []
        for k in range(n):
            op = self.operators[k]
            derivs = xi[k]
            nbrs = None
            if link is not None and not op.delayed:
                nbrs = [
                    np.asarray(
                        link.neighbours(self._signal_name(k + 1, j), d, op.graph), dtype=float
                    )
                    for j, d in enumerate(derivs)
                ]
            dl.append([op.derivative(derivs, t, j, nbrs) for j in range(len(derivs))])
            if k + 1 < n:
                xi.append([derivs[j + 1] + dl[k][j] for j in range(len(derivs) - 1)])
        return xi, dl

    def accel(self, t: float, states: Sequence[ArrayLike], link: Link | None = None) -> FloatArray:
        """``x^(n)`` given ``states = [x, x', ..., x^(n-1)]`` (shape ``(N,)`` each)."""
        n = self.order
        xi, dl = self._xi_derivatives(t, self._states(states), link)
        u = -dl[n - 1][0]
        for k in range(n - 1):
            u = u - dl[k][n - 1 - k]
        if self.accel_limits is None:
            return u
        return np.clip(u, self.accel_limits[0], self.accel_limits[1])

    def xi_from_states(self, t: float, states: Sequence[ArrayLike]) -> FloatArray:
        """``[xi_1, ..., xi_n]`` (shape ``(n, N)``) from ``[x, ..., x^(n-1)]`` (ideal sensing)."""
        xi, _ = self._xi_derivatives(t, self._states(states), None)
        return np.stack([xi[k][0] for k in range(self.order)])

    def xi_rhs(self, t: float, xi: Sequence[ArrayLike] | FloatArray) -> FloatArray:
        """Right-hand side of paper eq. (statespace), shape ``(n, N)``:
        ``xi_k' = -L_k(xi_k, t) + xi_{k+1}``, ``xi_n' = -L_n(xi_n, t)``."""
        if len(xi) != self.order:
            raise ControllerError(
                f"CompositionalN: xi must hold {self.order} arrays, got {len(xi)}"
            )
        parts = [_signal(s, self.n, f"xi[{k}]") for k, s in enumerate(xi)]
        out = np.empty((self.order, self.n))
        for k, op in enumerate(self.operators):
            out[k] = -op.value(parts[k], t)
            if k + 1 < self.order:
                out[k] += parts[k + 1]
        return out

    def rewire(self, graph: Graph, offsets: ArrayLike | None = None) -> None:
        """Act on ``graph`` and ``offsets`` from now on (see
        :meth:`SecondOrderProtocol.rewire`)."""
        _rewire_operators(self.operators, graph)
        if offsets is not None:
            self.offsets = _offsets(offsets, self.n)

    def record(self, t: float, states: Sequence[ArrayLike]) -> None:
        """Push ``xi_k(t)`` to each operator's history (only delayed ones keep it)."""
        xi = self.xi_from_states(t, states)
        for k, op in enumerate(self.operators):
            op.record(t, xi[k])

    def reset(self) -> None:
        """Forget the history of every operator."""
        for op in self.operators:
            op.reset()


@final
class LagCompensated:
    """Third-order compositional consensus for vehicles with first-order actuator lag.

    A vehicle with lag ``tau_i a_i' = u_i - a_i`` is a triple integrator in the state
    ``(x_i, v_i, a_i)`` with input ``u``: ``x_i^(3) = (u_i - a_i) / tau_i``.  The paper's n-th
    order construction (eq. (statespace), n = 3, :class:`CompositionalN`) gives the jerk

    ``j = -L3(xi_3, t) - d/dt L2(xi_2, t) - d^2/dt^2 L1(x, t)``,  ``xi_2 = v + L1(x, t)``,
    ``xi_3 = xi_2' + L2(xi_2, t)``,

    which closes ``(d/dt + L3) o (d/dt + L2) o (d/dt + L1)(x) = 0``, and the command that
    realises it is ``u = a + tau j``.  Neighbours' accelerations enter through ``xi_k'`` (the
    link's ``"acceleration"`` signal, e.g. from V2V).

    Parameters
    ----------
    L1, L2, L3
        First-order operators (inner ones relative and undelayed; see :class:`CompositionalN`).
    lag_s
        ``tau`` per vehicle, shape ``(N,)`` or scalar (> 0 for every controlled vehicle).
    offsets
        Formation offsets ``d_ref``.
    """

    order = 3

    def __init__(
        self,
        L1: Operator,  # noqa: N803 - the paper's names
        L2: Operator,  # noqa: N803
        L3: Operator,  # noqa: N803
        lag_s: ArrayLike,
        offsets: ArrayLike | None = None,
    ) -> None:
        self.law = CompositionalN((L1, L2, L3), offsets=offsets)
        self.operators = self.law.operators
        self.n = self.law.n
        tau = np.broadcast_to(np.asarray(lag_s, dtype=np.float64), (self.n,)).copy()
        if not np.isfinite(tau).all() or (tau < 0).any():
            raise ControllerError(f"lag_s: must be finite and >= 0, got {tau.tolist()}")
        self.lag_s = tau
        self.signals = self.law.signals

    def accel(
        self, t: float, x: ArrayLike, v: ArrayLike, link: Link | None = None,
        a: ArrayLike | None = None,
    ) -> FloatArray:
        """The command ``u = a + tau j`` (shape ``(N,)``) given positions, speeds and the
        accelerations ``a`` the actuators are realising."""
        if a is None:
            raise ControllerError("LagCompensated.accel needs the accelerations a")
        a = _signal(a, self.n, "a")
        return a + self.lag_s * self.law.accel(t, [x, v, a], link)

    def record(self, t: float, x: ArrayLike, v: ArrayLike, a: ArrayLike | None = None) -> None:
        """Push ``xi_k(t)`` to the delayed operators' histories."""
        if any(op.delayed for op in self.operators):
            self.law.record(t, [x, v, np.zeros(self.n) if a is None else a])

    def reset(self) -> None:
        """Forget the history of every operator."""
        self.law.reset()

    @property
    def offsets(self) -> FloatArray:
        """The formation offsets ``d_ref`` the law acts on."""
        return self.law.offsets

    @offsets.setter
    def offsets(self, value: ArrayLike) -> None:
        self.law.offsets = _offsets(value, self.n)

    def rewire(self, graph: Graph, offsets: ArrayLike | None = None) -> None:
        """Act on ``graph`` and ``offsets`` from now on (a membership change)."""
        self.law.rewire(graph, offsets)


# --------------------------------------------------------------------------------------------
# joint connectivity (paper Prop. 3)
# --------------------------------------------------------------------------------------------


def check_joint_connectivity(
    op: TimeVarying,
    window_s: float,
    horizon_s: float,
    delta: float,
    label: str = "L1",
    step_s: float | None = None,
) -> None:
    """Check joint connectivity of a time-varying operator, paper Prop. 3.

    For every window ``[t, t + T]`` with ``t = 0, step_s, 2 step_s, ...`` and
    ``t + T <= horizon_s``, the ``delta``-digraph of ``A(t) = int_t^{t+T} W(tau) dtau``
    (edges with ``A_ij >= delta``; ``W(t) = k D(t) W``) must contain a directed spanning tree
    rooted at the leader (vehicle 0).

    Parameters
    ----------
    op
        The :class:`TimeVarying` operator.
    window_s, horizon_s, delta
        ``T`` (s), the horizon (s, ``>= T``) and the threshold ``delta > 0``.
    label
        Operator label used in the message.
    step_s
        Grid step of the window starts (s); defaults to ``T / 4``.

    Raises
    ------
    GraphError
        Naming the first failing window and the unreachable vehicles.
    """
    if not isinstance(op, TimeVarying):
        raise ControllerError(
            f"{label}: joint connectivity applies to TimeVarying operators, got {type(op).__name__}"
        )
    values = {"window_s": window_s, "horizon_s": horizon_s, "delta": delta}
    if step_s is not None:
        values["step_s"] = step_s
    for name, value in values.items():
        fv = float(value)
        if not math.isfinite(fv) or fv <= 0.0:
            raise ControllerError(f"{label}: {name} must be finite and > 0, got {fv}")
    window, horizon = float(window_s), float(horizon_s)
    if horizon < window:
        raise ControllerError(
            f"{label}: horizon_s ({horizon}) must be at least window_s ({window})"
        )
    step = window / 4.0 if step_s is None else float(step_s)
    starts = np.arange(0.0, horizon - window + 1e-12 * horizon, step)
    g = op.graph
    for t0 in starts:
        integrated = op.weighted_adjacency_integral(float(t0), float(t0) + window)
        keep = integrated.data >= delta
        pruned = Graph(_masked(integrated, keep), name=f"{g.name} delta-graph", roots=g.roots)
        unreachable = np.flatnonzero(~pruned.reachable_from())
        if unreachable.size:
            raise GraphError(
                f"{label} ({g.name}): not jointly connected over the window "
                f"[{t0:.6g}, {t0 + window:.6g}] s: the delta-graph (delta = {float(delta):g}) of "
                f"the integrated adjacency has no directed spanning tree rooted at the leader "
                f"(vehicle 0); unreachable vehicles: {_format_vehicles(unreachable)}"
            )


def sinusoidal_joint_window(op: TimeVarying, windows: int = 4) -> dict[str, float]:
    """Window, horizon and threshold for :func:`check_joint_connectivity` of a sinusoidal gating.

    ``T = 2 pi / min_i omega_i``: every window of that length holds one full period of each
    ``D_ii``, whose integral is ``2 / omega_i``, so every edge ``(i, j)`` integrates to at least
    ``k w_ij 2 / omega_max``; ``delta`` is half of that smallest guaranteed value (any
    ``delta > 0`` would do for Prop. 3; tying it to the gains keeps small gains admissible).
    """
    omega = np.abs(np.asarray(op.gating.omega, dtype=float))
    gain = float(np.min(np.broadcast_to(np.asarray(op.gain, dtype=float), omega.shape)))
    w = op.graph.weights
    w_min = float(w.min()) if w.size else 1.0
    window = 2.0 * math.pi / float(omega.min())
    return {
        "window_s": window,
        "horizon_s": windows * window,
        "delta": 0.5 * gain * w_min * 2.0 / float(omega.max()),
    }


def _masked(matrix: typing.Any, keep: npt.NDArray[np.bool_]) -> typing.Any:
    out = matrix.copy()
    out.data = np.where(keep, out.data, 0.0)
    out.eliminate_zeros()
    return out
