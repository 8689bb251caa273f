r"""The analytic string-stability verdict of a map's points, and its boundary.

Where a point's loop is linear and time invariant, with every dynamic it has modelled
(:func:`platoon.analysis.frequency.analytic_withheld` is empty for its configuration and
for what its run showed: no saturation that acted), its analytic verdict is

.. math::  \sup_{\omega, i} |\Gamma_i(j\omega)| \le 1

(strict :math:`\mathcal{L}_2` string stability of an LTI string, Ploeg, van de Wouw and
Nijmeijer 2014), evaluated by :func:`platoon.analysis.frequency.sup_gamma_for_config` —
the closed-loop transfer functions of the paper's laws with lag and V2V delay, the closed
forms of ACC (Rajamani eq. 6.18 with lag: stable iff :math:`h \ge 2\tau`) and Ploeg's
CACC — on :data:`OMEGA`, within :data:`ANALYTIC_TOL` (rounding: on the stable side of the
ACC boundary the supremum is :math:`|\Gamma(0)| = 1`).

The boundary :math:`\sup|\Gamma| = 1` drawn over a map is found by :func:`boundary`: along
lines of constant x (and of constant y) through the map, at twice its resolution, the
analytic verdict is evaluated at the map's values and each change is bisected to 1/128
of a cell.  Between the map's values the experiment is the nearest point's with the two
axis values replaced (only the analytic model is evaluated there, nothing is simulated).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from platoon.config import Experiment

#: Frequencies of the supremum [rad/s].
OMEGA = np.logspace(-3, 2, 1000)
#: Numerical tolerance of the analytic verdict on sup |Gamma| (not the empirical 1e-3).
ANALYTIC_TOL = 1e-9
#: Bisection steps per crossing (2^-7 of a cell).
BISECT_STEPS = 7


def config_withheld(exp: Experiment) -> list[str]:
    """Why the analytic model does not describe ``exp``'s loop (from its configuration)."""
    from platoon.analysis.frequency import analytic_withheld

    return analytic_withheld(exp)


def sup_gamma(exp: Experiment) -> float | None:
    """:math:`\\sup_{\\omega,i}|\\Gamma_i(j\\omega)|` of ``exp``'s LTI model, or None."""
    from platoon.analysis.frequency import sup_gamma_for_config

    try:
        got = sup_gamma_for_config(exp, OMEGA)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return None
    if got is None or not np.isfinite(got.value):
        return None if got is None else float(got.value)
    return float(got.value)


def verdict(sup: float | None, stable: bool | None = True) -> bool | None:
    """String stable analytically (None without a model): the loop internally stable
    (``stable``; None: not checked) and sup |Gamma| <= 1."""
    if sup is None:
        return None
    if stable is False:
        return False
    return bool(sup <= 1.0 + ANALYTIC_TOL)


def internally_stable(exp: Experiment) -> bool | None:
    r"""Whether the followers' LTI loop is internally stable (every pole in the open left
    half plane), None where this module has no finite-dimensional model of it.

    A frequency response is the steady state only of a stable loop, so an unstable one is
    never called string stable.  The paper's laws, :math:`\ddot x = -A \dot x - B x`
    (:func:`platoon.analysis.frequency.protocol_matrices`) with a first-order lag
    :math:`\tau_i \dot a_i = u_i - a_i`: the eigenvalues of the follower block of

    .. math::  \begin{bmatrix} 0 & I & 0 \\ 0 & 0 & I \\ -T^{-1}B & -T^{-1}A & -T^{-1}
               \end{bmatrix}

    (without lag the second-order block); ACC: the roots of
    :math:`h\tau s^3 + h s^2 + (1 + \lambda h) s + \lambda`.  Not modelled: a V2V delay
    (a delay equation) and the other peers.
    """
    from controllers.peers import ACCParams
    from platoon.analysis import frequency as fq
    from platoon.config import CC_PEER

    ctl = exp.controller
    protocol = CC_PEER.get(ctl.protocol, ctl.protocol)
    n = exp.platoon.size
    lag = np.broadcast_to(np.atleast_1d(np.asarray(exp.actuation.lag_s, float)), (n,))[1:]
    if protocol == "acc":
        h = float(np.atleast_1d(np.asarray(exp.platoon.headway_s, float))[-1])
        lam = (ctl.acc or ACCParams()).lambda_per_s
        tau = float(lag[-1])
        roots = np.roots([h * tau, h, 1 + lam * h, lam] if tau > 0 else [h, 1 + lam * h, lam])
        return bool(np.all(roots.real < 0))
    if protocol not in fq.LTI_PROTOCOLS or (exp.comms.enabled and exp.comms.delay_s > 0):
        return None
    kw = {"lookahead": ctl.lookahead, "leader_weight": ctl.leader_weight, "edges": ctl.edges}
    lap = fq.laplacian(ctl.topology, n, **kw)
    a, b = fq.protocol_matrices(protocol, ctl.L1.gain * lap, ctl.L2.gain * lap)
    a, b = np.asarray(a)[1:, 1:], np.asarray(b)[1:, 1:]
    m = n - 1
    eye, zero = np.eye(m), np.zeros((m, m))
    if np.any(lag > 0):
        inv = np.diag(1.0 / np.where(lag > 0, lag, 1.0))
        if not np.all(lag > 0):
            return None  # some followers lagged, some not: a descriptor system
        state = np.block([[zero, eye, zero], [zero, zero, eye], [-inv @ b, -inv @ a, -inv]])
    else:
        state = np.block([[zero, eye], [-b, -a]])
    return bool(np.linalg.eigvals(state).real.max() < -1e-9)


def with_values(exp: Experiment, values: dict[str, Any]) -> Experiment:
    """``exp`` with dotted fields replaced (not validated: for the analytic model only)."""
    for key, value in values.items():
        exp = _replace(exp, key.split("."), value)
    return exp


def _replace(obj: Any, parts: list[str], value: Any) -> Any:
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: value})
    child = getattr(obj, parts[0])
    return dataclasses.replace(obj, **{parts[0]: _replace(child, parts[1:], value)})


def boundary(xs: np.ndarray, ys: np.ndarray, stable_at: Callable[[float, float], bool | None],
             grid: np.ndarray, log_x: bool = False, log_y: bool = False
             ) -> list[tuple[float, float]]:
    """Points of the line where the analytic verdict changes.

    Parameters
    ----------
    xs, ys : the map's axis values (numeric, increasing or decreasing).
    stable_at : the analytic verdict at any ``(x, y)`` in the map's range (None: no model).
    grid : the verdicts at the map's points, shape ``(len(ys), len(xs))`` (None entries:
        no model there).
    log_x, log_y : the axes are log-spaced (the lines and bisections are geometric).

    Returns
    -------
    list of (x, y)
        Crossings found along lines of constant x and of constant y (the map's lines and
        one between every two).
    """
    def between(a: np.ndarray, log: bool) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        mid = np.sqrt(a[1:] * a[:-1]) if log else (a[1:] + a[:-1]) / 2
        out = np.empty(2 * a.size - 1)
        out[0::2], out[1::2] = a, mid
        return out

    def bisect(f: Callable[[float], bool | None], lo: float, hi: float, log: bool) -> float:
        flo = f(lo)
        for _ in range(BISECT_STEPS):
            mid = float(np.sqrt(lo * hi)) if log else (lo + hi) / 2
            if f(mid) == flo:
                lo = mid
            else:
                hi = mid
        return float(np.sqrt(lo * hi)) if log else (lo + hi) / 2

    out: list[tuple[float, float]] = []
    fine_x, fine_y = between(xs, log_x), between(ys, log_y)
    for k, xv in enumerate(fine_x):  # lines of constant x: crossings in y
        if k % 2 == 0:
            col = [grid[j][k // 2] for j in range(len(ys))]
        else:
            col = [stable_at(xv, yv) for yv in ys]
        for j in range(len(ys) - 1):
            if col[j] is not None and col[j + 1] is not None and col[j] != col[j + 1]:
                out.append((float(xv), bisect(lambda yy, xv=xv: stable_at(xv, yy),
                                              float(ys[j]), float(ys[j + 1]), log_y)))
    for k, yv in enumerate(fine_y):  # lines of constant y: crossings in x
        if k % 2 == 0:
            row = list(grid[k // 2])
        else:
            row = [stable_at(xv, yv) for xv in xs]
        for i in range(len(xs) - 1):
            if row[i] is not None and row[i + 1] is not None and row[i] != row[i + 1]:
                out.append((bisect(lambda xx, yv=yv: stable_at(xx, yv), float(xs[i]),
                                   float(xs[i + 1]), log_x), float(yv)))
    return out
