"""Operators: values, analytic time derivatives against finite differences, delays, GPS."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from controllers import (
    ControllerError,
    DelayedAbsolute,
    DelayedRelative,
    Linear,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    poisson_arrivals,
    predecessor_following,
)

RNG_SEED = 20261214


def smooth_trajectory(n: int, rng: np.random.Generator):
    """z(t) = a + b t + c sin(w t + p) and its first three derivatives."""
    a, b, c = rng.normal(size=(3, n))
    w = rng.uniform(0.5, 2.0, size=n)
    p = rng.uniform(0, 2 * np.pi, size=n)

    def derivs(t: float, order: int = 3) -> list[np.ndarray]:
        out = [a + b * t + c * np.sin(w * t + p), b + c * w * np.cos(w * t + p)]
        out.append(-c * w**2 * np.sin(w * t + p))
        out.append(-c * w**3 * np.cos(w * t + p))
        return out[: order + 1]

    return derivs


def test_linear_value_edge_form_equals_csr_matvec(make_graph) -> None:
    rng = np.random.default_rng(RNG_SEED)
    g = make_graph(9, rng, leader_listens=True)
    op = Linear(g, gain=1.7)
    z = rng.normal(size=9)
    np.testing.assert_allclose(op.value(z, 0.0), 1.7 * g.laplacian @ z, atol=1e-13)
    np.testing.assert_allclose(op.value(z, 0.0, z[g.cols]), op.value(z, 0.0), atol=1e-13)
    zs = [rng.normal(size=9) for _ in range(4)]
    for k in range(4):
        np.testing.assert_allclose(op.derivative(zs, 0.0, k), 1.7 * g.laplacian @ zs[k])
    np.testing.assert_allclose(op.rate(zs[0], zs[1], 0.0), 1.7 * g.laplacian @ zs[1])


def test_linear_with_stale_neighbour_values() -> None:
    g = predecessor_following(3)
    op = Linear(g, gain=2.0)
    z = np.array([10.0, 9.0, 7.0])
    nbr = np.array([11.0, 8.5])  # what 1 knows of 0, 2 knows of 1
    np.testing.assert_allclose(op.value(z, 0.0, nbr), [0.0, 2 * (9 - 11), 2 * (7 - 8.5)])


def test_saturated_value_and_derivative_match_finite_differences(make_graph) -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    g = make_graph(8, rng)
    limit = 0.9
    op = Saturated(Linear(g, gain=1.3), limit)
    traj = smooth_trajectory(8, rng)
    h = 1e-6
    checked = 0
    for t in np.linspace(0.0, 10.0, 401):
        z, zdot = traj(t, 1)
        inner = 1.3 * (g.laplacian @ z)
        np.testing.assert_allclose(op.value(z, t), np.clip(inner, -limit, limit))
        margin = np.abs(np.abs(inner) - limit)
        if margin.min() < 1e-3:  # too close to the switching set |L z| = limit
            continue
        fd = (op.value(traj(t + h, 0)[0], t + h) - op.value(traj(t - h, 0)[0], t - h)) / (2 * h)
        np.testing.assert_allclose(op.rate(z, zdot, t), fd, atol=1e-6)
        checked += 1
    assert checked > 300
    # second derivative a.e.: indicator times the inner second derivative
    zs = traj(1.0, 2)
    inner = 1.3 * (g.laplacian @ zs[0])
    expected = np.where(np.abs(inner) < limit, 1.3 * (g.laplacian @ zs[2]), 0.0)
    np.testing.assert_allclose(op.derivative(zs, 1.0, 2), expected)


def test_sinusoidal_gating_derivatives_and_integral() -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    gating = SinusoidalGating(
        rng.uniform(0.5, 2.0, 5) * np.array([1, -1, 1, -1, 1]), rng.uniform(0, 2 * np.pi, 5)
    )
    t = 0.37
    angle = gating.omega * t + gating.phi
    np.testing.assert_allclose(gating.value(t), np.maximum(np.sin(angle), 0))
    np.testing.assert_allclose(
        gating.derivative(t, 1), np.where(np.sin(angle) > 0, gating.omega * np.cos(angle), 0)
    )
    np.testing.assert_allclose(
        gating.derivative(t, 2), np.where(np.sin(angle) > 0, -(gating.omega**2) * np.sin(angle), 0)
    )
    for t0, t1 in [(0.0, 1.0), (0.3, 17.2), (5.0, 5.0), (2.0, 40.0)]:
        got = gating.integral(t0, t1)
        for i in range(5):
            w, p = gating.omega[i], gating.phi[i]
            kinks = (np.arange(-100, 100) * np.pi - p) / w
            cuts = np.concatenate([[t0], np.sort(kinks[(kinks > t0) & (kinks < t1)]), [t1]])
            ref = sum(
                integrate.quad(lambda s, w=w, p=p: max(math.sin(w * s + p), 0.0), lo, hi)[0]
                for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)
            )
            assert got[i] == pytest.approx(ref, abs=1e-10)
    r = SinusoidalGating.random(6, np.random.default_rng(1), omega_range=(0.5, 2.0))
    assert r.n == 6 and np.all((r.omega >= 0.5) & (r.omega <= 2.0))
    assert np.all((r.phi >= 0) & (r.phi < 2 * np.pi))


def test_time_varying_rate_matches_finite_difference_away_from_kinks() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    n = 7
    g = predecessor_following(n)
    gating = SinusoidalGating.random(n, rng)
    op = TimeVarying(g, gating, gain=1.5)
    traj = smooth_trajectory(n, rng)
    h = 1e-6
    checked = 0
    for t in np.linspace(0.0, 12.0, 301):
        zs = traj(t, 2)
        np.testing.assert_allclose(
            op.value(zs[0], t), 1.5 * gating.value(t) * (g.laplacian @ zs[0])
        )
        if np.abs(np.sin(gating.omega * t + gating.phi)).min() < 1e-3:
            continue  # near a gating kink, D is not differentiable

        def f(s: float) -> np.ndarray:
            return op.value(traj(s, 0)[0], s)

        fd = (f(t + h) - f(t - h)) / (2 * h)
        np.testing.assert_allclose(op.rate(zs[0], zs[1], t), fd, atol=1e-6)
        # paper eq. (2ndtimevarying): Ddot L z + D L zdot
        explicit = 1.5 * (
            gating.derivative(t, 1) * (g.laplacian @ zs[0])
            + gating.value(t) * (g.laplacian @ zs[1])
        )
        np.testing.assert_allclose(op.rate(zs[0], zs[1], t), explicit, atol=1e-12)
        fd2 = (op.rate(*traj(t + h, 1), t + h) - op.rate(*traj(t - h, 1), t - h)) / (2 * h)
        np.testing.assert_allclose(op.derivative(zs, t, 2), fd2, atol=1e-5)
        checked += 1
    assert checked > 200


def test_delayed_relative_constant_delay_equals_linear_on_delayed_neighbours() -> None:
    rng = np.random.default_rng(RNG_SEED + 4)
    n = 6
    g = predecessor_following(n)
    tau, dt = 0.25, 0.05
    op = DelayedRelative(g, gain=1.2, delay_s=tau)
    lin = Linear(g, gain=1.2)
    traj = smooth_trajectory(n, rng)
    for k in range(200):
        t = k * dt
        z = traj(t, 0)[0]
        op.record(t, z)
        if t >= tau:
            delayed_nbr = traj(t - tau, 0)[0][g.cols]  # computed independently
            np.testing.assert_allclose(op.value(z, t), lin.value(z, t, delayed_nbr), atol=1e-12)


def test_delayed_relative_time_varying_delay_and_start_up() -> None:
    n = 4
    g = predecessor_following(n)
    a = np.array([1.0, -2.0, 0.5, 3.0])
    b = np.array([0.3, 1.0, -0.7, 2.0])

    def z_of(t: float) -> np.ndarray:  # linear in t: interpolation is exact
        return a + b * t

    def delay(t: float) -> np.ndarray:
        return 0.1 + 0.05 * np.arange(g.num_edges) * (1 + np.sin(t))

    op = DelayedRelative(g, gain=1.0, delay_s=delay, max_delay_s=0.5)
    # no history yet: zero-delay behaviour (the current value is the only sample)
    np.testing.assert_allclose(op.value(z_of(0.0), 0.0), g.laplacian @ z_of(0.0))
    for k in range(41):
        op.record(0.1 * k, z_of(0.1 * k))
    t = 4.0 + 0.03  # between the newest sample and now, the current z is the newest point
    z = z_of(t)
    tau = delay(t)
    expected = g.weights * (z[g.rows] - (a[g.cols] + b[g.cols] * (t - tau)))
    expected = np.bincount(g.rows, weights=expected, minlength=n)
    np.testing.assert_allclose(op.value(z, t), expected, atol=1e-12)
    # before the first record the first value is used
    fresh = DelayedRelative(g, delay_s=1.0)
    fresh.record(0.0, z_of(0.0))
    z = z_of(0.5)
    np.testing.assert_allclose(
        fresh.value(z, 0.5),
        g.laplacian @ z - (np.bincount(g.rows, weights=z_of(0.0)[g.cols] - z[g.cols], minlength=n)),
    )


def test_delayed_relative_history_is_pruned() -> None:
    g = predecessor_following(3)
    op = DelayedRelative(g, delay_s=0.5)
    for k in range(5000):
        op.record(0.01 * k, np.full(3, float(k)))
    assert op._history.times.size < 60  # noqa: SLF001 - bounded by max_delay_s


def test_delayed_absolute_matches_hand_computation() -> None:
    arrivals = [np.array([0.0, 1.0, 2.5]), np.array([0.0, 0.7]), np.array([0.2, 3.0])]
    calls: list[float] = []

    def reference(t: float) -> float:
        calls.append(t)
        return 10.0 + t

    d = np.array([0.0, 1.0, 2.0])
    op = DelayedAbsolute(d, reference, arrivals)
    z = np.array([12.0, 11.0, 9.5])
    # t = 2.0: last arrivals 1.0, 0.7, 0.2
    np.testing.assert_allclose(op.value(z, 2.0), [0.0, 1.0 * (11.0 - 10.7), 2.0 * (9.5 - 10.2)])
    # t = 0.1: vehicle 2 has no fix yet and contributes 0
    np.testing.assert_allclose(op.value(z, 0.1), [0.0, 1.0 * (11.0 - 10.0), 0.0])
    # t = 3.0: arrival exactly at t counts
    np.testing.assert_allclose(op.value(z, 3.0), [0.0, 1.0 * (11 - 10.7), 2.0 * (9.5 - 13.0)])
    assert sorted(set(calls)) == [0.0, 0.2, 0.7, 1.0, 2.5, 3.0]
    assert len(calls) == 7  # once per (vehicle, arrival) used, cached afterwards
    t_k, has = op.last_arrival(0.1)
    np.testing.assert_array_equal(has, [True, True, False])
    np.testing.assert_allclose(t_k[:2], [0.0, 0.0])
    assert op.graph.num_edges == 0 and op.n == 3
    assert not op.relative and op.delayed


def test_delayed_absolute_with_delayed_own_state() -> None:
    arrivals = [np.array([0.0, 1.0]), np.array([0.0, 0.5, 1.5])]
    op = DelayedAbsolute(1.5, lambda t: 2.0 * t, arrivals, own_state="delayed")

    def own(t: float) -> np.ndarray:
        return np.array([3.0 * t, 1.0 - t])

    for k in range(21):
        op.record(0.1 * k, own(0.1 * k))
    t = 2.0
    # vehicle 0: t_k = 1.0 -> 1.5 (3.0 - 2.0); vehicle 1: t_k = 1.5 -> 1.5 (-0.5 - 3.0)
    np.testing.assert_allclose(op.value(own(t), t), [1.5 * (3.0 - 2.0), 1.5 * (-0.5 - 3.0)])


def test_poisson_arrivals() -> None:
    rng = np.random.default_rng(7)
    arr = poisson_arrivals(50, 1.0, 200.0, rng)
    assert len(arr) == 50
    for a in arr:
        assert a[0] == 0.0 and np.all(np.diff(a) > 0) and a[-1] <= 200.0
    gaps = np.concatenate([np.diff(a) for a in arr])
    assert gaps.mean() == pytest.approx(1.0, rel=0.05)
    again = poisson_arrivals(50, 1.0, 200.0, np.random.default_rng(7))
    assert all(np.array_equal(x, y) for x, y in zip(arr, again, strict=True))
    shifted = poisson_arrivals(2, 0.5, 3.0, np.random.default_rng(1), start_s=1.0)
    assert all(a[0] == 1.0 for a in shifted)


def test_unsupported_derivatives_are_refused() -> None:
    g = predecessor_following(3)
    z = np.zeros(3)
    with pytest.raises(ControllerError, match=r"^L2: DelayedRelative has no time derivative"):
        DelayedRelative(g, delay_s=0.1, label="L2").rate(z, z, 0.0)
    with pytest.raises(
        ControllerError,
        match=(
            r"^DelayedAbsolute: DelayedAbsolute has "
            r"no time derivative"
        ),
    ):
        DelayedAbsolute(1.0, lambda t: 0.0, [np.zeros(1)] * 3).rate(z, z, 0.0)
    with pytest.raises(ControllerError, match=r"derivative order must be an integer >= 0"):
        Linear(g).derivative([z], 0.0, -1)
    with pytest.raises(ControllerError, match=r"derivative of order 2 needs 3 signals"):
        Linear(g).derivative([z, z], 0.0, 2)
    with pytest.raises(ControllerError, match=r"takes delayed neighbour values from its own"):
        DelayedRelative(g, delay_s=0.1).value(z, 0.0, nbr=np.zeros(2))
    with pytest.raises(ControllerError, match=r"neighbour values must be edge-aligned"):
        Linear(g).value(z, 0.0, nbr=np.zeros(3))
