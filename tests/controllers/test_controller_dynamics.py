"""Closed-loop behaviour: xi-form equivalence, n-th order consensus, joint connectivity."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers import (
    PROTOCOLS,
    Compositional,
    CompositionalN,
    DelayedAbsolute,
    GraphError,
    Linear,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    check_joint_connectivity,
    lookahead,
    poisson_arrivals,
    predecessor_following,
)

TOL = {"rtol": 1e-10, "atol": 1e-12, "method": "DOP853"}


def integrate_expanded(proto: CompositionalN, states0, t_eval):
    n, order = proto.n, proto.order

    def rhs(t, y):
        states = list(y.reshape(order, n))
        return np.concatenate(states[1:] + [proto.accel(t, states)])

    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), np.concatenate(states0), t_eval=t_eval, **TOL)
    assert sol.success, sol.message
    return sol.y.reshape(order, n, -1)


def integrate_xi(proto: CompositionalN, states0, t_eval):
    n, order = proto.n, proto.order
    xi0 = proto.xi_from_states(t_eval[0], states0)
    sol = solve_ivp(
        lambda t, y: proto.xi_rhs(t, y.reshape(order, n)).ravel(),
        (t_eval[0], t_eval[-1]),
        xi0.ravel(),
        t_eval=t_eval,
        **TOL,
    )
    assert sol.success, sol.message
    return sol.y.reshape(order, n, -1)


def test_second_order_expanded_law_and_xi_form_agree() -> None:
    """Saturated L1 and time-varying L2 (paper Sec. V): the same closed-loop trajectories."""
    rng = np.random.default_rng(31)
    n = 5
    path, look = predecessor_following(n), lookahead(n, 2)
    L1 = Saturated(Linear(path, 1.2), 1.0)
    L2 = TimeVarying(look, SinusoidalGating.random(n, rng), gain=1.5)
    proto = CompositionalN([L1, L2])
    two = Compositional(L1, L2)
    x0, v0 = rng.normal(size=(2, n)) * 2
    t_eval = np.linspace(0.0, 15.0, 61)
    expanded = integrate_expanded(proto, [x0, v0], t_eval)
    xi = integrate_xi(proto, [x0, v0], t_eval)
    np.testing.assert_allclose(expanded[0], xi[0], atol=1e-6)
    # xi_2 = x' + L1(x) along the expanded trajectory
    for k in range(0, t_eval.size, 10):
        xi_k = proto.xi_from_states(t_eval[k], [expanded[0][:, k], expanded[1][:, k]])
        np.testing.assert_allclose(xi_k[1], xi[1][:, k], atol=1e-6)
        np.testing.assert_allclose(
            two.accel(t_eval[k], expanded[0][:, k], expanded[1][:, k]),
            proto.accel(t_eval[k], [expanded[0][:, k], expanded[1][:, k]]),
            atol=1e-12,
        )


def test_third_order_expanded_law_and_xi_form_agree() -> None:
    rng = np.random.default_rng(32)
    n = 5
    gating = SinusoidalGating.random(n, rng)
    ops = [
        Linear(predecessor_following(n), 1.0),
        TimeVarying(lookahead(n, 2), gating, gain=2.0),
        Saturated(Linear(predecessor_following(n), 1.5), 0.8),
    ]
    proto = CompositionalN(ops)
    states0 = list(rng.normal(size=(3, n)))
    t_eval = np.linspace(0.0, 12.0, 49)
    expanded = integrate_expanded(proto, states0, t_eval)
    xi = integrate_xi(proto, states0, t_eval)
    np.testing.assert_allclose(expanded[0], xi[0], atol=1e-6)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_nth_order_consensus_on_random_digraphs(make_graph, order: int) -> None:
    """Prop. 1: each L_k on a different digraph with a spanning tree gives n-th order consensus."""
    rng = np.random.default_rng(100 + order)
    n = 6
    ops = [
        Linear(make_graph(n, rng, extra_p=0.4, leader_listens=k % 2 == 1), 1.0)
        for k in range(order)
    ]
    proto = CompositionalN(ops)
    states0 = list(rng.normal(size=(order, n)) * 3)
    t_end = 80.0
    final = integrate_expanded(proto, states0, np.array([0.0, t_end]))[:, :, -1]
    initial_spread = np.ptp(np.array(states0), axis=1).max()
    for j in range(order):
        spread = np.ptp(final[j])
        assert spread < 1e-6 * max(initial_spread, 1.0), (j, spread)


def test_saturated_second_order_consensus() -> None:
    """Paper Sec. V-B: sat(L_path) in both slots reaches second-order consensus."""
    n = 6
    path = predecessor_following(n)
    proto = CompositionalN([Saturated(Linear(path), 1.0), Saturated(Linear(path), 1.0)])
    x0 = -np.arange(n) * 1.0 + np.array([0, 3, -2, 4, 0, -3.0])
    final = integrate_expanded(proto, [x0, np.zeros(n)], np.array([0.0, 80.0]))[:, :, -1]
    assert np.ptp(final[0]) < 1e-6 and np.ptp(final[1]) < 1e-6


def test_joint_connectivity_of_sinusoidal_gating() -> None:
    n = 5
    rng = np.random.default_rng(41)
    op = TimeVarying(predecessor_following(n), SinusoidalGating.random(n, rng))
    # every D_ii integrates to >= (2 - 2 cos) ~ over a window longer than its period
    check_joint_connectivity(op, window_s=4 * np.pi / 0.5, horizon_s=100.0, delta=0.5)
    # a window shorter than the off-phase of some gating fails, naming the window
    with pytest.raises(
        GraphError,
        match=r"^L1 \(predecessor-following\): not jointly connected over the window "
        r"\[[0-9.e+-]+, [0-9.e+-]+\] s: the delta-graph \(delta = 0\.01\) of the integrated "
        r"adjacency has no directed spanning tree rooted at the leader \(vehicle 0\); "
        r"unreachable vehicles: ",
    ):
        check_joint_connectivity(op, window_s=0.2, horizon_s=30.0, delta=0.01)


def test_joint_connectivity_names_the_unreachable_vehicles() -> None:
    n = 5
    omega = np.array([1.0, 1.0, 1.0, 0.01, 1.0])
    phi = np.array([0.0, 0.0, 0.0, np.pi + 0.1, 0.0])  # vehicle 3 off for ~300 s
    op = TimeVarying(predecessor_following(n), SinusoidalGating(omega, phi), gain=2.0)
    with pytest.raises(
        GraphError, match=r"over the window \[0, 10\] s: .*unreachable vehicles: 3, 4$"
    ):
        check_joint_connectivity(op, window_s=10.0, horizon_s=100.0, delta=0.1, step_s=5.0)


def euler_run(proto, x0, v0, t_end: float, dt: float = 0.01):
    """Forward-Euler closed loop x'' = accel, recording every step (as the co-simulation does)."""
    x, v = x0.copy(), v0.copy()
    for k in range(int(round(t_end / dt))):
        t = k * dt
        proto.record(t, x, v)
        u = proto.accel(t, x, v)
        x, v = x + dt * v, v + dt * u
    return x, v


def test_paper_time_varying_case_compositional_converges_conventional_does_not() -> None:
    """Paper Sec. V-A (Fig. 1): L1 = L2 = D(t) L_path with random sinusoidal gating."""
    n = 10
    rng = np.random.default_rng(51)
    path = predecessor_following(n)
    gating = SinusoidalGating.random(n, rng)
    offsets = -10.0 * np.arange(n)
    x0 = offsets + rng.normal(size=n)
    v0 = np.full(n, 20.0)
    spreads = {}
    for name, cls in PROTOCOLS.items():
        proto = cls(TimeVarying(path, gating), TimeVarying(path, gating), offsets=offsets)
        x, v = euler_run(proto, x0, v0, 100.0)
        spreads[name] = max(np.ptp(x - offsets), np.ptp(v))
    assert spreads["compositional"] < 1e-2
    assert spreads["conventional"] > 1e3 * spreads["compositional"]  # "truly unstable"


def test_paper_gps_case_converges_with_delayed_absolute_feedback() -> None:
    """Paper Sec. V-C: Compositional(L_path, DelayedAbsolute) with Poisson GPS arrivals."""
    n = 8
    rng = np.random.default_rng(52)
    path = predecessor_following(n)
    offsets = -10.0 * np.arange(n)
    gps = DelayedAbsolute(1.0, lambda t: 20.0, poisson_arrivals(n, 1.0, 40.0, rng))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        proto = Compositional(Linear(path), gps, offsets=offsets)
    x0 = offsets + rng.normal(size=n)
    x, v = euler_run(proto, x0, np.full(n, 15.0), 40.0)
    assert np.ptp(x - offsets) < 1e-6
    np.testing.assert_allclose(v, 20.0, atol=1e-6)
