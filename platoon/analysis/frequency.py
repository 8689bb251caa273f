r"""Frequency-domain string stability: empirical and analytic :math:`|\Gamma_i(j\omega)|`.

Spacing errors :math:`e_i = x_{i-1} - x_i - \ell_{i-1} - d_i` (vehicle 0 is the leader) propagate
down the platoon through the error transfer functions

.. math::  \Gamma_i(s) = \frac{E_i(s)}{E_{i-1}(s)}, \qquad i = 2, \dots, N-1,

and speeds through :math:`V_i(s) / V_{i-1}(s)`, :math:`i = 1, \dots, N-1`.  A platoon is strictly
:math:`\mathcal{L}_2` string stable when :math:`\sup_\omega |\Gamma_i(j\omega)| \le 1` for every
:math:`i` (Ploeg, van de Wouw and Nijmeijer 2014).

* :func:`empirical_gamma` estimates :math:`|\Gamma_i|` from logged trajectories with the H1
  estimator :math:`\hat\Gamma_i = \hat S_{e_{i-1} e_i} / \hat S_{e_{i-1} e_{i-1}}` (Welch
  cross- and auto-spectra, ``scipy.signal.csd`` / ``welch`` / ``coherence``).
* :func:`analytic_gamma` evaluates the exact transfer of a linear time-invariant protocol
  :math:`u = -A v - B x` on a graph, by solving the follower closed loop at :math:`s = j\omega`

  .. math::  (s^2 I + s A_{ff} + B_{ff}) X_f(s) = -(s A_{f0} + B_{f0}) X_0(s),

  where the subscripts :math:`f` / :math:`0` select follower / leader rows and columns.  The
  protocols of the paper (Hansson & Tegling, Sec. V, eqs. (2ndcontroller)-(2ndserial)) give

  ============== ======================== ==================
  protocol        :math:`A` (on speeds)    :math:`B` (on positions)
  ============== ======================== ==================
  compositional   :math:`L_1 + L_2`        :math:`L_2 L_1`
  naive           :math:`L_1 + L_2`        :math:`L_2 L_1`
  conventional    :math:`L_2`              :math:`L_1`
  ============== ======================== ==================

  (for the conventional law, ``L1`` is the position operator and ``L2`` the velocity operator,
  :math:`u = -L_2 v - L_1 x`).  With linear operators compositional and naive serial coincide.

Two closed forms this module is tested against: conventional predecessor following with unit
gains has :math:`\Gamma(s) = (s+1)/(s^2+s+1)`, :math:`\sup_\omega|\Gamma| \approx 1.468` at
:math:`\omega \approx 0.855` rad/s (geometric amplification); compositional predecessor following
with :math:`L_1 = L_2 = L_{\mathrm{path}}` has :math:`E_i = i\, s^2 (s+1)^{-(i+1)} X_0`, so
:math:`\Gamma_i = \frac{i}{i-1}\frac{1}{s+1} \to i/(i-1)` at low frequency (linear growth).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import pandas as pd
import scipy.signal
import scipy.sparse

from controllers.peers import ACCParams, PloegCACCParams
from platoon.analysis.load import as_experiment
from platoon.config import CC_PEER, ControllerSpec, Experiment, OperatorSpec
from platoon.errors import InputError

ArrayOrSparse = np.ndarray | scipy.sparse.sparray

#: Topologies :func:`analytic_gamma` can build (``"absolute"``: every follower to the leader,
#: i.e. undelayed absolute / GPS feedback relative to the leader's state).
TOPOLOGIES = ("predecessor", "bidirectional", "leader-predecessor", "lookahead", "absolute")

#: Protocols that are linear time invariant when both operators are linear.
LTI_PROTOCOLS = ("compositional", "conventional", "naive")

#: Default share of the record discarded as start-up transient by :func:`empirical_gamma`.
DEFAULT_DISCARD_FRACTION = 0.1


def _graph(topology: str, n: int, lookahead: int, leader_weight: float, edges: list | None):
    """The ``controllers`` graph of a topology: the one Laplacian builder the laws use too."""
    import controllers

    if topology == "predecessor":
        return controllers.predecessor_following(n)
    if topology == "bidirectional":
        return controllers.bidirectional_path(n)
    if topology == "leader-predecessor":
        return controllers.leader_predecessor(n, leader_weight=leader_weight)
    if topology == "lookahead":
        return controllers.lookahead(n, lookahead)
    if topology == "absolute":
        return controllers.from_edges(n, [(i, 0, 1.0) for i in range(1, n)], name="absolute")
    if topology == "custom":
        if not edges:
            raise InputError("topology 'custom' needs edges [[i, j, weight], ...]", field="edges")
        return controllers.from_edges(n, [(int(i), int(j), float(w)) for i, j, w in edges])
    raise InputError(
        f"unknown topology {topology!r}; allowed: {', '.join(TOPOLOGIES)}, custom",
        field="topology",
    )


def laplacian(
    topology: str,
    n: int,
    *,
    lookahead: int = ControllerSpec.lookahead,
    leader_weight: float = ControllerSpec.leader_weight,
    edges: list | None = None,
) -> np.ndarray:
    r"""Graph Laplacian of an ``n``-vehicle platoon (vehicle 0 = leader, zero row).

    :math:`L_{ii} = \sum_j a_{ij}`, :math:`L_{ij} = -a_{ij}`, with :math:`a_{ij} = 1` when
    vehicle ``i`` measures vehicle ``j``: ``predecessor`` (j = i-1), ``bidirectional``
    (i-1 and i+1), ``leader-predecessor`` (i-1 and 0 with ``leader_weight``; vehicle 1's single
    edge carries ``1 + leader_weight``), ``lookahead`` (i-1, ..., i-lookahead), ``absolute``
    (0 only), ``custom`` (``edges = [[i, j, weight], ...]``, i listens to j).  Built by the
    ``controllers`` package's graph constructors, the ones the laws themselves use, so the
    analytic model and the simulated loop cannot drift apart.

    Parameters
    ----------
    topology : str
        One of :data:`TOPOLOGIES`.
    n : int
        Platoon size including the leader.
    lookahead : int
        Number of vehicles ahead for ``lookahead``.
    leader_weight : float
        Weight of the leader edge for ``leader-predecessor``.
    edges : list of (i, j, weight), optional
        For ``custom``.

    Returns
    -------
    ndarray, shape (n, n)
    """
    return _sparse_laplacian(topology, n, lookahead=lookahead, leader_weight=leader_weight,
                             edges=edges).toarray()


def _sparse_laplacian(
    topology: str,
    n: int,
    *,
    lookahead: int = ControllerSpec.lookahead,
    leader_weight: float = ControllerSpec.leader_weight,
    edges: list | None = None,
) -> scipy.sparse.csr_array:
    """:func:`laplacian` as a CSR array (what :func:`analytic_gamma` works with)."""
    if n < 2:
        raise InputError(f"a platoon needs at least 2 vehicles, got n={n}", field="n")
    import controllers

    try:
        graph = _graph(topology, n, lookahead, leader_weight, edges)
    except controllers.GraphError as exc:
        raise InputError(str(exc), field="edges" if topology == "custom" else "topology") from None
    return scipy.sparse.csr_array(graph.laplacian, dtype=float)


def protocol_matrices(
    protocol: str, l1: ArrayOrSparse, l2: ArrayOrSparse
) -> tuple[ArrayOrSparse, ArrayOrSparse]:
    r"""Speed and position feedback matrices :math:`(A, B)` of :math:`u = -A v - B x`
    (dense or sparse, as the Laplacians given).

    Compositional and naive serial: :math:`A = L_1 + L_2`, :math:`B = L_2 L_1`; conventional:
    :math:`A = L_2` (velocity operator), :math:`B = L_1` (position operator).
    """
    if protocol in ("compositional", "naive"):
        return l1 + l2, l2 @ l1
    if protocol == "conventional":
        return l2, l1
    raise InputError(
        f"protocol {protocol!r} has no LTI form; allowed: {', '.join(LTI_PROTOCOLS)}",
        field="protocol",
    )


#: Largest batched dense system :func:`closed_loop_response` builds (complex entries,
#: ``len(omega) * (n - 1)**2``; 2**22 = 64 MiB); larger platoons are solved sparse, one
#: frequency at a time (a platoon of 1000 on 4000 frequencies would need 60 GiB dense).
DENSE_SOLVE_MAX_ENTRIES = 2**22


def closed_loop_response(a: ArrayOrSparse, b: ArrayOrSparse, omega: np.ndarray,
                         lag_s: np.ndarray | float = 0.0) -> np.ndarray:
    r"""Position transfers :math:`X_i(j\omega)/X_0(j\omega)` of :math:`\ddot x = -A\dot x - Bx`
    (with a first-order actuator lag :math:`\tau_i \dot a_i = u_i - a_i` on the followers
    when ``lag_s`` is given: :math:`s^2 (1 + \tau_i s) X_i = U_i`).

    Solves :math:`(s^2 (I + s T) + s A_{ff} + B_{ff}) X_f = -(s A_{f0} + B_{f0})`,
    :math:`T = \mathrm{diag}(\tau_1..\tau_{n-1})`, for every
    :math:`s = j\omega`: batched ``numpy.linalg.solve`` for small systems, a sparse LU
    (``scipy.sparse.linalg.spsolve``) per frequency when the batch would exceed
    :data:`DENSE_SOLVE_MAX_ENTRIES` (cost O(E) per frequency on a path-like graph).

    Parameters
    ----------
    a, b : ndarray or sparse array, shape (n, n)
    omega : array_like, rad/s
    lag_s : float or array_like, shape (n,)
        Actuator lag per vehicle [s] (entry 0, the leader's, is not used: :math:`X_0` is the
        leader's realised motion).

    Returns
    -------
    ndarray, complex, shape (n, len(omega))
        Row 0 is 1 (the leader itself).
    """
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    n = a.shape[0]
    tau = np.broadcast_to(np.asarray(lag_s, dtype=float), (n,))[1:]
    lead = np.ones((1, omega.size), dtype=complex)
    if omega.size * (n - 1) ** 2 <= DENSE_SOLVE_MAX_ENTRIES:
        a, b = _dense(a), _dense(b)
        s = 1j * omega[:, None, None]
        eye = np.diag(1.0 + 0j * tau)
        m = s**2 * (eye + s * np.diag(tau)) + s * a[1:, 1:] + b[1:, 1:]
        rhs = -(s[:, :, 0] * a[1:, 0] + b[1:, 0])
        xf = np.linalg.solve(m, rhs[:, :, None])[:, :, 0]
        return np.vstack([lead, xf.T])
    import scipy.sparse.linalg

    a, b = scipy.sparse.csc_array(a), scipy.sparse.csc_array(b)
    aff, bff = a[1:, 1:], b[1:, 1:]
    af0, bf0 = a[1:, [0]].toarray().ravel(), b[1:, [0]].toarray().ravel()
    eye = scipy.sparse.identity(n - 1, format="csc")
    lag = scipy.sparse.diags_array(tau, format="csc")
    xf = np.empty((n - 1, omega.size), dtype=complex)
    for k, w in enumerate(omega):
        s = 1j * w
        m = scipy.sparse.csc_array(s * s * (eye + s * lag) + s * aff + bff)
        xf[:, k] = scipy.sparse.linalg.spsolve(m, -(s * af0 + bf0))
    return np.vstack([lead, xf])


def link_closed_loop_response(
    protocol: str, w: np.ndarray, k1: float, k2: float, omega: np.ndarray,
    lag_s: np.ndarray | float = 0.0, delay_s: float = 0.0, radar: bool = True,
) -> np.ndarray:
    r""":func:`closed_loop_response` of a paper law reading its neighbours through the V2V
    model with a constant delay :math:`	au` (beacons every step) and, optionally, radar.

    Per edge :math:`i \leftarrow j` the receiver reads the sender's position, speed and
    intermediate value :math:`L_1x` through

    .. math::  P_x = e^{-s	au}(1 + 	au s + 	au^2 s^2/2), \quad
               P_v = e^{-s	au}(1 + 	au s), \quad P_e = e^{-s	au}

    (the age-compensating prediction of :mod:`platoon.comms`), except on radar edges
    (:math:`j = i - 1`), where position and speed are current (:math:`P = 1`).  With
    :math:`W_x, W_v, W_e` the adjacency weighted by these and :math:`D` the degrees,
    :math:`E = k_1 (D - W_x) X` and

    * compositional: :math:`U = -k_2 (D (sX + E) - W_v sX - W_e E) - k_1 (D - W_v) sX`;
    * naive serial: :math:`U = -(k_1 + k_2)(D - W_v) sX - k_2 (D - W_e) E`;
    * conventional: :math:`U = -k_2 (D - W_v) sX - k_1 (D - W_x) X`;

    with :math:`s^2(1 + 	au_i s) X_i = U_i` for the followers.  At :math:`	au = 0` this
    is :math:`\ddot x = -A\dot x - Bx` of :func:`protocol_matrices` exactly.  The hold of a
    packet between steps is left out (O(step) in phase).

    Parameters
    ----------
    protocol : {"compositional", "naive", "conventional"}
    w : ndarray (n, n)
        Adjacency, ``w[i, j] > 0`` when ``i`` listens to ``j`` (both operators).
    k1, k2 : float
        Gains of L1 (positions) and L2.
    omega : array_like, rad/s
    lag_s : float or array_like (n,)
    delay_s : float
    radar : bool

    Returns
    -------
    ndarray, complex, shape (n, len(omega))
        :math:`X_i / X_0`; row 0 is 1.
    """
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    if protocol not in LTI_PROTOCOLS:
        raise InputError(f"protocol {protocol!r} has no LTI form; allowed: "
                         f"{', '.join(LTI_PROTOCOLS)}", field="protocol")
    w = scipy.sparse.csr_array(w, dtype=float)
    n = w.shape[0]
    tau = np.broadcast_to(np.asarray(lag_s, dtype=float), (n,))[1:]
    d = scipy.sparse.diags_array(w.sum(axis=1), format="csr")
    radar_edges = scipy.sparse.diags_array(np.ones(n - 1), offsets=-1, shape=(n, n),
                                           format="csr")
    wr = w.multiply(radar_edges).tocsr() if radar else scipy.sparse.csr_array((n, n))
    wnr = (w - wr).tocsr()
    # Every matrix of the loop is a combination of constant matrices with scalar weights in
    # s and the three prediction factors c_x, c_v, c_e of the non-radar edges:
    # W_x = c_x W_nr + W_r, W_v = c_v W_nr + W_r, W_e = c_e W, E = e0 + c_x e1.
    e0, e1 = k1 * (d - wr), -k1 * wnr
    if protocol in ("compositional", "naive"):
        # compositional k2 (D (sI + E) - s W_v - W_e E) + k1 s (D - W_v) and naive serial
        # (k1 + k2) s (D - W_v) + k2 (D - W_e) E are the same matrix
        terms = [("s", (k1 + k2) * (d - wr)), ("s cv", -(k1 + k2) * wnr),
                 ("1", k2 * (d @ e0)), ("cx", k2 * (d @ e1)),
                 ("ce", -k2 * (w @ e0)), ("ce cx", -k2 * (w @ e1))]
    else:
        # conventional: k2 s (D - W_v) + k1 (D - W_x)
        terms = [("s", k2 * (d - wr)), ("s cv", -k2 * wnr), ("1", e0), ("cx", e1)]
    s = 1j * omega
    delay = np.exp(-s * delay_s)
    factors = {"1": np.ones_like(s), "s": s, "cx": delay * (1 + delay_s * s
                                                             + 0.5 * (delay_s * s) ** 2),
               "ce": delay}
    factors["s cv"] = s * delay * (1 + delay_s * s)
    factors["ce cx"] = factors["ce"] * factors["cx"]
    weights = [factors[name] for name, _ in terms]
    mats = [scipy.sparse.csc_array(m) for _, m in terms]
    out = np.empty((n, omega.size), dtype=complex)
    out[0] = 1.0
    if omega.size * (n - 1) ** 2 <= DENSE_SOLVE_MAX_ENTRIES:
        ff = np.stack([m[1:, 1:].toarray() for m in mats])
        f0 = np.stack([m[1:, [0]].toarray().ravel() for m in mats])
        c = np.stack(weights, axis=1)  # (omega, terms)
        sys = np.einsum("wk,kij->wij", c, ff)
        sys[:, np.arange(n - 1), np.arange(n - 1)] += (s * s)[:, None] * (1 + s[:, None] * tau)
        rhs = -(c @ f0)
        out[1:] = np.linalg.solve(sys, rhs[:, :, None])[:, :, 0].T
        return out
    from scipy.sparse.linalg import spsolve

    ff = [m[1:, 1:] for m in mats]
    f0 = [m[1:, [0]].toarray().ravel() for m in mats]
    for k, sk in enumerate(s):
        sys = scipy.sparse.diags_array(sk * sk * (1 + sk * tau), format="csc")
        rhs = np.zeros(n - 1, dtype=complex)
        for wk, mff, mf0 in zip(weights, ff, f0, strict=True):
            sys = sys + wk[k] * mff
            rhs -= wk[k] * mf0
        out[1:, k] = spsolve(scipy.sparse.csc_array(sys), rhs)
    return out


def _dense(m: ArrayOrSparse) -> np.ndarray:
    return m.toarray() if scipy.sparse.issparse(m) else np.asarray(m, dtype=float)


def analytic_gamma(
    protocol: str,
    n: int,
    omega: np.ndarray,
    topology: str = "predecessor",
    L1_gain: float = OperatorSpec.gain,
    L2_gain: float = OperatorSpec.gain,
    *,
    signal: str = "spacing_error_m",
    L1_topology: str | None = None,
    L2_topology: str | None = None,
    lookahead: int = ControllerSpec.lookahead,
    leader_weight: float = ControllerSpec.leader_weight,
    edges: list | None = None,
    laplacians: tuple[np.ndarray, np.ndarray] | None = None,
    lag_s: np.ndarray | float = 0.0,
    delay_s: float = 0.0,
    radar: bool = True,
) -> np.ndarray:
    r"""Exact string transfer functions of an LTI protocol, at :math:`s = j\omega`.

    The closed loop :math:`\ddot x = -A\dot x - Bx` (see :func:`protocol_matrices`) with
    :math:`L_k = g_k \mathcal{L}(\text{topology}_k)` is solved for :math:`X_i/X_0`
    (:func:`closed_loop_response`); then :math:`E_i = X_{i-1} - X_i` and

    .. math::  \Gamma_i = E_i / E_{i-1} \;(\text{spacing}), \qquad
               \Gamma_i = V_i / V_{i-1} = X_i / X_{i-1} \;(\text{speed}).

    Parameters
    ----------
    protocol : {"compositional", "conventional", "naive"}
    n : int
        Platoon size including the leader (``[platoon] size``).
    omega : array_like
        Angular frequencies in rad/s (> 0).
    topology : str
        Graph of both operators (one of :data:`TOPOLOGIES`), unless overridden by
        ``L1_topology`` / ``L2_topology``.
    L1_gain, L2_gain : float
        Scalar gains :math:`g_1, g_2` of the two operators.
    signal : {"spacing_error_m", "speed_mps"}
    lookahead, leader_weight, edges
        Topology parameters, see :func:`laplacian`.
    laplacians : (ndarray, ndarray), optional
        Explicit ``(n, n)`` Laplacians for :math:`L_1, L_2` (``topology="custom"``); gains
        still multiply them.
    lag_s : float or array_like, shape (n,)
        First-order actuator lag of the followers (see :func:`closed_loop_response`): the
        second-order laws read only positions and speeds, so the lag enters the loop
        exactly as :math:`s^2 (1 + \tau s)`.
    delay_s, radar : float, bool
        A constant V2V delay (beacons every step) and whether the predecessor is measured
        by radar: :func:`link_closed_loop_response` (one graph for both operators).

    Returns
    -------
    ndarray, complex, shape (n - 1, len(omega))
        Row ``k`` belongs to vehicle ``k + 1``.  For ``signal="spacing_error_m"`` row 0 is NaN
        (vehicle 1 has no error ahead of it; :math:`E_1/X_0 = 1 - X_1/X_0`).
    """
    if laplacians is not None:
        lap1, lap2 = (scipy.sparse.csr_array(m, dtype=float) for m in laplacians)
        if lap1.shape != (n, n) or lap2.shape != (n, n):
            raise InputError(f"laplacians must both have shape ({n}, {n})", field="laplacians")
    else:
        kw = {"lookahead": lookahead, "leader_weight": leader_weight, "edges": edges}
        lap1 = _sparse_laplacian(L1_topology or topology, n, **kw)
        lap2 = _sparse_laplacian(L2_topology or topology, n, **kw)
    if delay_s > 0:
        if (lap1 != lap2).nnz:
            raise InputError("a V2V delay is modelled for one graph of both operators",
                             field="topology")
        w = -_dense(lap1)
        np.fill_diagonal(w, 0.0)
        x = link_closed_loop_response(protocol, w, L1_gain, L2_gain, omega, lag_s, delay_s,
                                      radar)
    else:
        a, b = protocol_matrices(protocol, L1_gain * lap1, L2_gain * lap2)
        x = closed_loop_response(a, b, omega, lag_s)
    # an amplifying string overflows far down a long platoon: those entries are inf / nan
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if signal == "speed_mps":
            return x[1:] / x[:-1]
        if signal == "spacing_error_m":
            e = x[:-1] - x[1:]  # E_1 .. E_{n-1}
            out = np.full_like(e, np.nan)
            out[1:] = e[1:] / e[:-1]
            return out
    raise InputError(
        f"signal {signal!r} not supported; allowed: spacing_error_m, speed_mps", field="signal"
    )


class SupGamma(NamedTuple):
    """Peak of :math:`|\\Gamma_i(j\\omega)|` over frequency and vehicles."""

    value: float
    omega_rad_s: float
    vehicle: int


def sup_gamma(
    protocol: str,
    n: int,
    omega: np.ndarray | None = None,
    **kwargs: object,
) -> SupGamma:
    r""":math:`\sup_{\omega, i} |\Gamma_i(j\omega)|` of :func:`analytic_gamma`.

    Evaluated on ``omega`` (default ``logspace(-3, 2, 4000)`` rad/s), then refined by a bounded
    scalar search between the neighbours of the grid maximum.  ``kwargs`` go to
    :func:`analytic_gamma`.
    """
    import scipy.optimize

    grid = np.logspace(-3, 2, 4000) if omega is None else np.asarray(omega, dtype=float)
    mag = np.abs(analytic_gamma(protocol, n, grid, **kwargs))  # type: ignore[arg-type]
    mag = np.where(np.isfinite(mag), mag, -np.inf)
    row, col = np.unravel_index(np.argmax(mag), mag.shape)
    lo, hi = grid[max(col - 1, 0)], grid[min(col + 1, grid.size - 1)]
    best_w, best = float(grid[col]), float(mag[row, col])
    if hi > lo:

        def neg(w: float) -> float:
            return -float(np.abs(analytic_gamma(protocol, n, np.array([w]), **kwargs)[row, 0]))  # type: ignore[arg-type]

        res = scipy.optimize.minimize_scalar(neg, bounds=(lo, hi), method="bounded")
        if -res.fun > best:
            best_w, best = float(res.x), float(-res.fun)
    return SupGamma(best, best_w, int(row) + 1)


def _wide(trajectories: pd.DataFrame, signal: str) -> pd.DataFrame:
    if signal not in trajectories.columns:
        raise InputError(f"trajectories have no column {signal!r}", field="signal")
    return trajectories.pivot_table(index="time_s", columns="vehicle", values=signal, dropna=False)


def _longest_finite_run(mask: np.ndarray) -> slice:
    best = (0, 0)
    start = None
    for k, ok in enumerate(np.append(mask, False)):
        if ok and start is None:
            start = k
        elif not ok and start is not None:
            if k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    return slice(*best)


def trusted(
    emp: pd.DataFrame, coherence_min: float = 0.9, relative_power_min: float = 1e-4
) -> pd.Series:
    """Boolean mask of trustworthy :func:`empirical_gamma` bins.

    A bin is trusted when its coherence is at least ``coherence_min`` and its input PSD is at
    least ``relative_power_min`` times the vehicle's maximum input PSD.  The second test is
    needed for noise-free records: around a single excited tone, Hann-window leakage makes
    neighbouring bins perfectly coherent while they only repeat the tone's gain; its side lobes
    fall below -40 dB (the default) about three bins away.  With broadband excitation through an
    amplifying string the input spectrum of the last vehicles may legitimately span more than
    four decades: lower ``relative_power_min`` there, or rely on coherence alone.
    """
    peak = emp.groupby("vehicle")["input_psd"].transform("max")
    return (emp["coherence"] >= coherence_min) & (emp["input_psd"] >= relative_power_min * peak)


def empirical_gamma(
    trajectories: pd.DataFrame,
    signal: str = "spacing_error_m",
    nperseg: int | None = None,
    discard_s: float | None = None,
) -> pd.DataFrame:
    r"""H1 estimate of :math:`|\Gamma_i(j\omega)|` from logged trajectories.

    .. math::  \hat\Gamma_i(f) = \frac{\hat S_{y_{i-1} y_i}(f)}{\hat S_{y_{i-1} y_{i-1}}(f)},
               \qquad
               \hat C_i(f) = \frac{|\hat S_{y_{i-1} y_i}|^2}{\hat S_{y_{i-1}y_{i-1}}
               \hat S_{y_i y_i}},

    with Welch spectra (Hann window, 50 % overlap, constant detrend).  ``y`` is the spacing
    error (vehicles 2..N-1; vehicle 1 has no error ahead) or the speed (vehicles 1..N-1).
    Only bins with coherence near 1 *and* input power well above the leakage level are
    trustworthy (see :func:`trusted`).

    Parameters
    ----------
    trajectories : DataFrame
        Long format (``time_s``, ``vehicle``, ``signal``), uniformly sampled.
    signal : {"spacing_error_m", "speed_mps"}
    nperseg : int, optional
        Welch segment length in samples; default: the largest power of two giving at least
        about eight half-overlapping segments (min 16).
    discard_s : float, optional
        Start-up transient to drop; default the first 10 % of the record.

    Returns
    -------
    DataFrame
        Columns ``vehicle, frequency_hz, gain, phase_rad, coherence, input_psd`` (the Welch
        PSD of the input signal :math:`y_{i-1}`; bins far below its maximum hold only window
        leakage from excited bins, which coherence alone does not reveal for noise-free data).
    """
    if signal not in ("spacing_error_m", "speed_mps"):
        raise InputError(
            f"signal {signal!r} not supported; allowed: spacing_error_m, speed_mps",
            field="signal",
        )
    wide = _wide(trajectories, signal)
    t = wide.index.to_numpy(dtype=float)
    if t.size < 16:
        raise InputError(f"need at least 16 samples for spectra, got {t.size}", field="time_s")
    dt = float(np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - dt)) > 0.01 * dt:
        raise InputError(
            f"time_s is not uniformly sampled (median step {dt:g} s); spectra need a fixed "
            "logging step",
            field="time_s",
        )
    if discard_s is None:
        discard_s = DEFAULT_DISCARD_FRACTION * (t[-1] - t[0])
    wide = wide.loc[t >= t[0] + discard_s - 1e-9 * dt]
    fs = 1.0 / dt
    vehicles = sorted(int(v) for v in wide.columns)
    first = 2 if signal == "spacing_error_m" else 1
    frames = []
    for i in vehicles:
        if i < first or (i - 1) not in wide.columns:
            continue
        xy = wide[[i - 1, i]].to_numpy(dtype=float)
        run = _longest_finite_run(np.isfinite(xy).all(axis=1))
        x, y = xy[run, 0], xy[run, 1]
        if x.size < 16:
            continue
        seg = nperseg or max(16, 2 ** int(np.floor(np.log2(x.size / 4.5))))
        seg = min(seg, x.size)
        kw = {"fs": fs, "nperseg": seg, "window": "hann", "detrend": "constant"}
        with np.errstate(divide="ignore", invalid="ignore"):  # a signal without power
            f, pxy = scipy.signal.csd(x, y, **kw)
            _, pxx = scipy.signal.welch(x, **kw)
            _, coh = scipy.signal.coherence(x, y, **kw)
            h1 = pxy / pxx
        frames.append(
            pd.DataFrame(
                {
                    "vehicle": i,
                    "frequency_hz": f,
                    "gain": np.abs(h1),
                    "phase_rad": np.angle(h1),
                    "coherence": coh,
                    "input_psd": pxx,
                }
            )
        )
    if not frames:
        return pd.DataFrame(
            columns=["vehicle", "frequency_hz", "gain", "phase_rad", "coherence", "input_psd"]
        )
    out = pd.concat(frames, ignore_index=True)
    return out[out["frequency_hz"] > 0].reset_index(drop=True)


def peer_gamma(protocol: str, n: int, omega: np.ndarray, headway_s: float, lag_s: float = 0.0,
               lambda_per_s: float = ACCParams.lambda_per_s, *, delay_s: float = 0.0,
               kp: float = PloegCACCParams.kp, kd: float = PloegCACCParams.kd) -> np.ndarray:
    r"""Known string transfer functions of the time-headway peers, at :math:`s = j\omega`.

    ``acc`` (Rajamani's constant-time-gap ACC, eq. 6.18, on vehicles with a first-order lag
    :math:`\tau`):

    .. math::  \Gamma(s) = \frac{s + \lambda}{h\tau s^3 + h s^2 + (1 + \lambda h) s + \lambda}

    (:math:`1/(hs + 1)` without lag; string stable iff :math:`h \ge 2\tau`).  ``ploeg-cacc``
    (Ploeg et al. 2011, ideal feed-forward of the predecessor's command):
    :math:`\Gamma(s) = 1/(hs + 1)` whatever the lag; with the command received over V2V
    ``delay_s`` = :math:`\theta` late (gap and relative speed by radar), that paper's

    .. math::  \Gamma(s) = \frac{1}{hs + 1}\,
               \frac{G(s)K(s) + e^{-\theta s}}{1 + G(s)K(s)}, \qquad
               G = \frac{1}{s^2(\tau s + 1)},\; K = k_p + k_d s,

    which needs a headway growing with :math:`\theta` (the continuous law; the tool's
    is the CC model's forward-Euler form on the step).  The same for every follower (the
    laws read only the vehicle ahead), returned like :func:`analytic_gamma`: shape
    ``(n - 1, len(omega))``, row 0 NaN.
    """
    s = 1j * np.asarray(omega, dtype=float)
    h, tau, lam = float(headway_s), float(lag_s), float(lambda_per_s)
    if protocol == "acc":
        g = (s + lam) / (h * tau * s**3 + h * s**2 + (1 + lam * h) * s + lam)
    elif protocol == "ploeg-cacc" and delay_s > 0:
        gk = (kp + kd * s) / (s**2 * (tau * s + 1.0))
        g = (gk + np.exp(-float(delay_s) * s)) / ((h * s + 1.0) * (1.0 + gk))
    elif protocol == "ploeg-cacc":
        g = 1.0 / (h * s + 1.0)
    else:
        raise InputError(f"protocol {protocol!r} has no closed form here; allowed: acc, "
                         "ploeg-cacc", field="protocol")
    out = np.empty((n - 1, s.size), dtype=complex)
    out[0] = np.nan
    out[1:] = g
    return out


def _peer_gamma_for_config(exp: Experiment, omega: np.ndarray) -> np.ndarray | None:
    ctl = exp.controller
    protocol = CC_PEER.get(ctl.protocol, ctl.protocol)
    n = exp.platoon.size
    if protocol not in PEER_CLOSED_FORMS or n < 3:
        return None
    if [d for d in unmodelled_dynamics(exp) if d not in _peer_modelled(exp)]:
        return None
    lag = np.atleast_1d(np.asarray(exp.actuation.lag_s, float))
    head = np.atleast_1d(np.asarray(exp.platoon.headway_s, float))
    if np.ptp(lag[1:] if lag.size > 1 else lag) > 0 or np.ptp(head[1:] if head.size > 1
                                                               else head) > 0:
        return None  # a heterogeneous string: no single closed form
    lam = (ctl.acc or ACCParams()).lambda_per_s
    ploeg = ctl.ploeg_cacc or PloegCACCParams()
    delay = float(exp.comms.delay_s) if exp.comms.enabled else 0.0
    return peer_gamma(protocol, n, omega, float(head[-1]), float(lag[-1]), lam, delay_s=delay,
                      kp=ploeg.kp, kd=ploeg.kd)


def _peer_modelled(exp: Experiment) -> tuple[str, ...]:
    """What :func:`peer_gamma` models of a peer's loop: the actuator lag, and for Ploeg's
    CACC with radar (only its feed-forward comes over V2V, through :mod:`platoon.comms`) a
    constant V2V delay."""
    if exp.controller.protocol == "ploeg-cacc" and exp.comms.radar:  # the Python law's link
        return ("actuator lag", "V2V delay")
    return ("actuator lag",)


#: Peers whose string transfer function has a closed form (:func:`peer_gamma`).
PEER_CLOSED_FORMS = ("acc", "ploeg-cacc")


def unmodelled_dynamics(config: Experiment | Mapping) -> list[str]:
    """What a run's loop has that the analytic double-integrator model leaves out (the
    analytic curve is withheld for such runs rather than drawn for another loop)."""
    exp = as_experiment(config)
    out = []
    if exp.controller.order != 2:
        out.append(f"controller.order = {exp.controller.order}")
    lag = np.atleast_1d(np.asarray(exp.actuation.lag_s, float))
    if (lag > 0).any():
        out.append("actuator lag")
    com = exp.comms
    if com.enabled:
        if com.delay_s > 0:
            out.append("V2V delay")
        if (com.beacon_interval_s or exp.step_s) > exp.step_s + 1e-12:
            out.append("V2V beacon hold")
        if com.loss > 0:
            out.append("V2V packet loss")
        out += [f"V2V channel model {m!r}" for m in com.channel.models if m != "bernoulli"]
    fb = exp.controller.fallback
    if fb is not None and fb.mode != "off":
        out.append(f"fallback layer ({fb.mode})")
    if exp.maneuvers:
        out.append("manoeuvres (the graph changes with the membership)")
    return out


def _follower_lags(exp: Experiment, n: int) -> np.ndarray:
    """``actuation.lag_s`` as one lag per vehicle (a number applies to every follower)."""
    lag = np.atleast_1d(np.asarray(exp.actuation.lag_s, float))
    if lag.size == 1:
        return np.broadcast_to(lag, (n,))
    # a longer string (analytic_error_amplitudes) repeats the last follower's lag
    return np.r_[lag, np.full(max(n - lag.size, 0), lag[-1])][:n]


def _lti_unmodelled(exp: Experiment) -> list[str]:
    """:func:`unmodelled_dynamics` of a second-order paper law: its analytic model includes a
    first-order actuator lag (exactly: the law reads positions and speeds only)."""
    modelled = ("actuator lag", "V2V delay") if exp.controller.order == 2 else ()
    return [d for d in unmodelled_dynamics(exp) if d not in modelled]


def analytic_gamma_for_config(
    config: Experiment | Mapping, omega: np.ndarray, signal: str = "spacing_error_m"
) -> np.ndarray | None:
    """:func:`analytic_gamma` for a run's experiment, or None if its loop is not LTI.

    The protocol is LTI when both ``[controller.L1]`` and ``[controller.L2]`` have
    ``kind = "linear"``; the topology and its parameters (``lookahead``, ``leader_weight``,
    ``edges``) and the operator gains come from ``[controller]``, ``n`` from
    ``[platoon] size``, the lags and the V2V link from ``[actuation]`` and ``[comms]``.
    """
    exp = as_experiment(config)
    ctl = exp.controller
    protocol = ctl.protocol
    if protocol in PEER_CLOSED_FORMS or CC_PEER.get(protocol) in PEER_CLOSED_FORMS:
        return _peer_gamma_for_config(exp, omega)
    if protocol not in LTI_PROTOCOLS or ctl.L1.kind != "linear" or ctl.L2.kind != "linear":
        return None
    if _lti_unmodelled(exp):
        return None
    n = exp.platoon.size
    if n < 3:
        return None
    try:
        return analytic_gamma(
            protocol,
            n,
            omega,
            topology=ctl.topology,
            L1_gain=ctl.L1.gain,
            L2_gain=ctl.L2.gain,
            signal=signal,
            lookahead=ctl.lookahead,
            leader_weight=ctl.leader_weight,
            edges=ctl.edges,
            lag_s=_follower_lags(exp, n),
            **_link_model(exp),
        )
    except (InputError, np.linalg.LinAlgError):
        return None


def _link_model(exp: Experiment) -> dict:
    """``delay_s`` and ``radar`` of a run's V2V link for :func:`analytic_gamma`."""
    if not exp.comms.enabled:
        return {}
    return {"delay_s": float(exp.comms.delay_s), "radar": bool(exp.comms.radar)}


def sup_gamma_for_config(config: Experiment | Mapping, omega: np.ndarray | None = None
                         ) -> SupGamma | None:
    r""":math:`\sup_{\omega,i}|\Gamma_i(j\omega)|` of a run's experiment on a grid, or None.

    ``omega`` defaults to ``logspace(-3, 2, 4000)`` rad/s; None when the loop is not LTI
    (see :func:`analytic_gamma_for_config`).
    """
    grid = np.logspace(-3, 2, 4000) if omega is None else np.asarray(omega, dtype=float)
    gamma = analytic_gamma_for_config(config, grid)
    if gamma is None:
        return None
    mag = np.abs(gamma)
    mag = np.where(np.isfinite(mag), mag, -np.inf)
    row, col = np.unravel_index(np.argmax(mag), mag.shape)
    return SupGamma(float(mag[row, col]), float(grid[col]), int(row) + 1)


#: Operator kinds that make the loop nonlinear or time varying, and why (the analytic curve
#: is withheld for them).
NOT_LTI_KINDS = {
    "saturated": "saturated (sat(.) is nonlinear)",
    "time-varying": "time-varying (a time-varying graph D(t) L)",
    "delayed": "delayed relative feedback (a time-varying delay history)",
    "gps": "GPS feedback (samples at random times: time varying)",
}


def analytic_withheld(
    config: Experiment | Mapping,
    *,
    saturated_time_share: float | None = None,
    cut_ins: int = 0,
) -> list[str]:
    """Why the analytic :math:`|\\Gamma_i(j\\omega)|` does not describe a run's loop.

    Parameters
    ----------
    config : Experiment
        The run's experiment (a dict is read as an experiment file).
    saturated_time_share : float, optional
        Share of logged instants with a follower's command clipped (``metrics.json``
        ``comfort``); actuator saturation that acted makes the loop nonlinear.
    cut_ins : int
        Number of cut-in events: a stranger changing the graph makes the loop time varying.

    Returns
    -------
    list of str
        Empty when the analytic model is the loop's own (linear, time invariant, with every
        dynamic it has modelled); otherwise one reason per missing piece, for the report.
    """
    exp = as_experiment(config)
    ctl = exp.controller
    protocol = ctl.protocol
    out: list[str] = []
    if exp.platoon.size < 3:
        out.append("fewer than 3 vehicles (no error ratio)")
    if protocol in PEER_CLOSED_FORMS:
        out += [d for d in unmodelled_dynamics(exp) if d not in _peer_modelled(exp)]
        lag = np.atleast_1d(np.asarray(exp.actuation.lag_s, float))
        if protocol == "ploeg-cacc" and exp.comms.beacon_acceleration == "measured" and \
                (lag[1:] > 0).any():
            out.append("the feed-forward is the predecessor's measured acceleration "
                       "(comms.beacon_acceleration; the closed form has its command)")
    elif protocol in LTI_PROTOCOLS:
        for label in ("L1", "L2"):
            kind = getattr(ctl, label).kind
            if kind != "linear":
                out.append(f"controller.{label} is {NOT_LTI_KINDS.get(kind, kind)}")
        out += _lti_unmodelled(exp)
    else:
        out.append(f"protocol {protocol!r} has no analytic model here")
    if saturated_time_share:
        out.append(f"commands saturated {100 * saturated_time_share:.0f} % of the time "
                   "(actuator limits: nonlinear)")
    if cut_ins:
        out.append(f"{cut_ins} cut-in(s) changed the graph (a time-varying Laplacian)")
    return out


#: Followers of the long string on which :func:`analytic_growth` judges the trend.
ANALYTIC_GROWTH_FOLLOWERS = 200
#: Frequency grid of the worst case over frequency [rad/s].
ANALYTIC_GROWTH_OMEGA = np.logspace(-3, 1.5, 300)


def analytic_error_amplitudes(config: Experiment | Mapping, followers: int
                              ) -> tuple[np.ndarray, str] | None:
    r"""Peak spacing errors along a string of ``followers`` by the analytic model, relative
    to the first follower's.

    With a sinusoidal leader of frequency :math:`\omega_0` the steady-state peak of
    :math:`e_i` is :math:`|E_i(j\omega_0)|`, so :math:`a_i = |E_i/E_1|(j\omega_0) =
    \prod_{k=2}^{i} |\Gamma_k(j\omega_0)|`; for any other leader the worst case over
    frequency, :math:`a_i = \sup_\omega \prod_{k=2}^{i} |\Gamma_k(j\omega)|`.  Computed with
    the configuration's own law on a string of ``followers`` (the platoon's size replaced).

    Returns
    -------
    (ndarray, str) or None
        ``a_1 .. a_followers`` (``a_1 = 1``) and the basis in words; None when the
        configuration has no analytic model (:func:`analytic_withheld`).
    """
    exp = as_experiment(config)
    longer = dataclasses.replace(exp, platoon=dataclasses.replace(
        exp.platoon, size=int(followers) + 1, ids=None))
    leader = exp.leader
    if leader.profile == "sinusoid" and leader.frequency_hz:
        omega = np.array([2 * np.pi * float(leader.frequency_hz)])
        basis = f"|E_i/E_1| at the leader's {float(leader.frequency_hz):.4g} Hz"
    else:
        omega = ANALYTIC_GROWTH_OMEGA
        basis = "sup over frequency of |E_i/E_1|"
    gamma = analytic_gamma_for_config(longer, omega)
    if gamma is None:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        mag = np.abs(gamma[1:])  # Gamma_2 .. Gamma_M
        prod = np.vstack([np.ones((1, omega.size)), np.cumprod(mag, axis=0)])
        amp = np.nanmax(prod, axis=1)
    return amp, basis
