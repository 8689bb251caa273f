"""Protocols: closed forms of the paper's laws, equivalences, relative feedback, links."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from controllers import (
    PROTOCOLS,
    Compositional,
    CompositionalN,
    Conventional,
    DelayedAbsolute,
    DelayedRelative,
    IdealLink,
    Linear,
    NaiveSerial,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    bidirectional_path,
    lookahead,
    poisson_arrivals,
    predecessor_following,
)

N = 6
finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
vectors = hnp.arrays(np.float64, N, elements=finite)


def sat(z: np.ndarray, limit: float = 1.0) -> np.ndarray:
    return np.clip(z, -limit, limit)


def relative_operator_pairs():
    """(name, L1, L2) pairs of relative, undelayed operators on N vehicles."""
    rng = np.random.default_rng(5)
    path, bidi, look = predecessor_following(N), bidirectional_path(N, 1.0, 0.4), lookahead(N, 2)
    gating = SinusoidalGating.random(N, rng)
    return [
        ("linear", Linear(path, 1.0), Linear(look, 0.7)),
        ("saturated", Saturated(Linear(bidi), 0.7371), Saturated(Linear(path, 1.3), 1.1213)),
        ("time-varying", TimeVarying(path, gating), TimeVarying(look, gating, 0.8)),
        ("mixed", Saturated(TimeVarying(path, gating), 0.5813), Linear(bidi)),
    ]


@pytest.mark.parametrize("seed", range(5))
def test_lti_compositional_equals_naive_serial(make_graph, seed: int) -> None:
    rng = np.random.default_rng(seed)
    g1 = make_graph(8, rng, leader_listens=bool(seed % 2))
    g2 = make_graph(8, rng)
    offsets = rng.normal(size=8) * 10
    comp = Compositional(Linear(g1, 1.3), Linear(g2, 0.6), offsets=offsets)
    naive = NaiveSerial(Linear(g1, 1.3), Linear(g2, 0.6), offsets=offsets)
    for _ in range(10):
        x, v = rng.normal(size=(2, 8)) * 5
        np.testing.assert_allclose(comp.accel(0.0, x, v), naive.accel(0.0, x, v), atol=1e-12)
    # and both equal the serial-consensus closed form -(L1 + L2) v - L2 L1 (x - d)
    lap1 = 1.3 * g1.laplacian.toarray()
    lap2 = 0.6 * g2.laplacian.toarray()
    expected = -(lap1 + lap2) @ v - lap2 @ lap1 @ (x - offsets)
    np.testing.assert_allclose(comp.accel(0.0, x, v), expected, atol=1e-12)


def test_saturated_laws_are_the_papers_formulas() -> None:
    path = predecessor_following(N)
    lp = path.laplacian.toarray()
    rng = np.random.default_rng(11)
    for _ in range(20):
        x, v = rng.normal(size=(2, N)) * 2
        comp = Compositional(Saturated(Linear(path), 1.0), Saturated(Linear(path), 1.0))
        indicator = np.abs(lp @ x) < 1.0
        expected = -sat(lp @ (v + sat(lp @ x))) - indicator * (lp @ v)
        np.testing.assert_allclose(comp.accel(0.0, x, v), expected, atol=1e-14)
        op = Saturated(Linear(path), 1.0)
        naive = NaiveSerial(op, op)  # the same operator object as L1 and L2
        expected = -2 * sat(lp @ v) - sat(lp @ sat(lp @ x))
        np.testing.assert_allclose(naive.accel(0.0, x, v), expected, atol=1e-14)
        conv = Conventional(Saturated(Linear(path), 1.0), Saturated(Linear(path), 1.0))
        np.testing.assert_allclose(conv.accel(0.0, x, v), -sat(lp @ v) - sat(lp @ x), atol=1e-14)


def test_time_varying_compositional_is_eq_2ndtimevarying() -> None:
    rng = np.random.default_rng(12)
    path = predecessor_following(N)
    lp = path.laplacian.toarray()
    gating = SinusoidalGating.random(N, rng)
    proto = Compositional(TimeVarying(path, gating), TimeVarying(path, gating))
    for t in np.linspace(0, 10, 23):
        x, v = rng.normal(size=(2, N))
        d, ddot = np.diag(gating.value(t)), np.diag(gating.derivative(t, 1))
        expected = -d @ lp @ (v + d @ lp @ x) - ddot @ lp @ x - d @ lp @ v
        np.testing.assert_allclose(proto.accel(t, x, v), expected, atol=1e-13)


def test_gps_compositional_is_the_papers_individual_law() -> None:
    rng = np.random.default_rng(13)
    path = predecessor_following(N)
    lp = path.laplacian.toarray()
    arrivals = poisson_arrivals(N, 1.0, 20.0, rng)

    def v_gps(t):
        return 20.0 + 0.1 * np.asarray(t)

    d = np.ones(N)
    with pytest.warns(
        UserWarning,
        match=r"^L2: DelayedAbsolute is absolute feedback; "
        r"Assumption 1 \(relative feedback\) is relaxed",
    ):
        proto = Compositional(Linear(path), DelayedAbsolute(d, v_gps, arrivals))
    t = 7.3
    x, v = rng.normal(size=(2, N)) + np.array([[0.0], [20.0]])
    t_k = np.array([a[a <= t].max() for a in arrivals])
    e, edot = lp @ x, lp @ v
    expected = -d * (v - v_gps(t_k)) - d * e - edot
    np.testing.assert_allclose(proto.accel(t, x, v), expected, atol=1e-12)


def test_compositional_n_of_order_two_equals_compositional() -> None:
    rng = np.random.default_rng(14)
    for _, L1, L2 in relative_operator_pairs():
        offsets = rng.normal(size=N)
        two = Compositional(L1, L2, offsets=offsets)
        nth = CompositionalN([L1, L2], offsets=offsets)
        for t in (0.0, 1.3, 4.1):
            x, v = rng.normal(size=(2, N))
            np.testing.assert_allclose(nth.accel(t, [x, v]), two.accel(t, x, v), atol=1e-12)


def test_compositional_n_third_order_expansion() -> None:
    """Paper Sec. III-C: x''' = -L3(x'' + L2(x' + L1 x) + L1 x') - L2(x'' + L1 x') - L1 x''."""
    rng = np.random.default_rng(15)
    graphs = [predecessor_following(N), lookahead(N, 2), bidirectional_path(N)]
    laps = [g.laplacian.toarray() for g in graphs]
    proto = CompositionalN([Linear(g) for g in graphs])
    x, v, a = rng.normal(size=(3, N))
    l1, l2, l3 = laps
    expected = -l3 @ (a + l2 @ (v + l1 @ x) + l1 @ v) - l2 @ (a + l1 @ v) - l1 @ a
    np.testing.assert_allclose(proto.accel(0.0, [x, v, a]), expected, atol=1e-12)
    assert proto.signals[:3] == ("position", "speed", "acceleration")


@pytest.mark.parametrize("name", ["linear", "saturated", "time-varying", "mixed"])
@pytest.mark.parametrize("kind", sorted(PROTOCOLS))
def test_ideal_link_equals_no_link(name: str, kind: str) -> None:
    _, L1, L2 = next(p for p in relative_operator_pairs() if p[0] == name)
    proto = PROTOCOLS[kind](L1, L2, offsets=np.arange(N) * -8.0)
    rng = np.random.default_rng(16)
    x, v = rng.normal(size=(2, N))
    np.testing.assert_allclose(
        proto.accel(2.2, x, v, link=IdealLink()), proto.accel(2.2, x, v), atol=1e-12
    )


class RecordingLink:
    """A link that reports the signals asked for and delays nothing."""

    def __init__(self) -> None:
        self.asked: set[str] = set()

    def neighbours(self, signal, values, graph):
        self.asked.add(signal)
        return values[graph.cols]


@pytest.mark.parametrize("kind", sorted(PROTOCOLS))
def test_protocols_ask_only_their_declared_signals(kind: str) -> None:
    path = predecessor_following(N)
    proto = PROTOCOLS[kind](Linear(path), Linear(path))
    link = RecordingLink()
    proto.accel(0.0, np.zeros(N), np.ones(N), link=link)
    assert link.asked == set(proto.signals)


def test_stale_link_values_enter_the_law() -> None:
    """With a link reporting stale predecessor positions, only the position term changes."""
    path = predecessor_following(3)

    class Stale:
        def neighbours(self, signal, values, graph):
            out = values[graph.cols].copy()
            if signal == "position":
                out -= 0.5
            return out

    proto = Conventional(Linear(path), Linear(path))
    x, v = np.array([10.0, 0.0, -10.0]), np.zeros(3)
    ideal = proto.accel(0.0, x, v)
    np.testing.assert_allclose(proto.accel(0.0, x, v, link=Stale()) - ideal, [0.0, -0.5, -0.5])


@pytest.mark.filterwarnings("ignore:.*Assumption 4 asks")
@settings(max_examples=30, deadline=None, database=None)
@given(x=vectors, v=vectors, a=finite, b=finite, t=st.floats(0.0, 50.0))
def test_relative_feedback_invariance(x, v, a, b, t) -> None:
    """Assumption 1: u(x + 1a, v + 1b) = u(x, v) for every protocol of relative operators."""
    for _, L1, L2 in relative_operator_pairs():
        for cls in PROTOCOLS.values():
            proto = cls(L1, L2, offsets=np.linspace(0.0, -40.0, N))
            np.testing.assert_allclose(
                proto.accel(t, x + a, v + b), proto.accel(t, x, v), atol=1e-9, rtol=0
            )
        nth = CompositionalN([L1, L2, Linear(predecessor_following(N))])
        np.testing.assert_allclose(
            nth.accel(t, [x + a, v + b, v]), nth.accel(t, [x, v, v]), atol=1e-8, rtol=0
        )


def jacobians(proto, n: int, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central finite-difference Jacobians of accel in x and v at the origin."""
    jx, jv = np.zeros((n, n)), np.zeros((n, n))
    zero = np.zeros(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        jx[:, j] = (proto.accel(0.0, e, zero) - proto.accel(0.0, -e, zero)) / (2 * h)
        jv[:, j] = (proto.accel(0.0, zero, e) - proto.accel(0.0, zero, -e)) / (2 * h)
    return jx, jv


def sup_gain(jx: np.ndarray, jv: np.ndarray, i: int) -> float:
    """sup_w |Gamma(jw)| of the predecessor-to-vehicle-i transfer of x'' = jx x + jv v."""
    w = np.linspace(1e-4, 10.0, 200001)
    s = 1j * w
    gamma = (jv[i, i - 1] * s + jx[i, i - 1]) / (s**2 - jv[i, i] * s - jx[i, i])
    return float(np.abs(gamma).max())


def test_linearisation_and_the_conventional_error_transfer_peak() -> None:
    n = 5
    lp = predecessor_following(n).laplacian.toarray()
    path = predecessor_following(n)
    conv = Conventional(Linear(path), Linear(path))
    jx, jv = jacobians(conv, n)
    np.testing.assert_allclose(jx, -lp, atol=1e-8)
    np.testing.assert_allclose(jv, -lp, atol=1e-8)
    # Gamma(s) = (s + 1) / (s^2 + s + 1): peak sqrt((1 + u) / (1 - u + u^2)), u = sqrt(3) - 1
    u = np.sqrt(3) - 1
    assert sup_gain(jx, jv, 3) == pytest.approx(np.sqrt((1 + u) / (1 - u + u * u)), rel=1e-6)
    assert sup_gain(jx, jv, 3) == pytest.approx(1.468, abs=5e-4)
    g1, g2 = predecessor_following(n), lookahead(n, 2)
    comp = Compositional(Linear(g1, 1.2), Linear(g2, 0.8))
    jx, jv = jacobians(comp, n)
    l1, l2 = 1.2 * g1.laplacian.toarray(), 0.8 * g2.laplacian.toarray()
    np.testing.assert_allclose(jv, -(l1 + l2), atol=1e-8)
    np.testing.assert_allclose(jx, -l2 @ l1, atol=1e-8)


def test_accel_limits_clip_the_output() -> None:
    path = predecessor_following(4)
    lo, hi = np.full(4, -3.0), np.full(4, 2.0)
    proto = Conventional(Linear(path, 10.0), Linear(path, 10.0), accel_limits=(lo, hi))
    u = proto.accel(0.0, np.array([0.0, -5.0, 5.0, 5.0]), np.zeros(4))
    np.testing.assert_allclose(u, [0.0, 2.0, -3.0, 0.0])


def test_delayed_outer_operator_uses_the_recorded_signal() -> None:
    """Compositional with DelayedRelative L2 feeds L2 the history of v + L1 x."""
    path = predecessor_following(4)
    tau, dt = 0.2, 0.05
    proto = Compositional(Linear(path), DelayedRelative(path, delay_s=tau))
    lp = path.laplacian.toarray()
    amplitude = np.array([3.0, 2.0, 1.0, 0.0])

    def traj(t: float) -> tuple[np.ndarray, np.ndarray]:
        return amplitude * np.sin(t) + t, amplitude * np.cos(t) + 1

    for k in range(40):
        proto.record(k * dt, *traj(k * dt))
    t = 39 * dt
    x, v = traj(t)
    xd, vd = traj(t - tau)
    y, yd = v + lp @ x, vd + lp @ xd
    expected_l2 = np.bincount(path.rows, weights=y[path.rows] - yd[path.cols], minlength=4)
    np.testing.assert_allclose(proto.accel(t, x, v), -expected_l2 - lp @ v, atol=1e-12)


def test_naive_serial_delayed_l2_keeps_two_histories() -> None:
    path = predecessor_following(3)
    proto = NaiveSerial(Linear(path), DelayedRelative(path, delay_s=0.5))
    x0, v0 = np.array([2.0, 1.0, 0.0]), np.array([1.0, 0.0, -1.0])
    proto.record(0.0, x0, v0)
    x1, v1 = x0 + 1.0, v0 * 3.0
    proto.record(0.5, x1, v1)
    lp = path.laplacian.toarray()
    e0, e1 = lp @ x0, lp @ x1

    def delayed(z_now: np.ndarray, z_then: np.ndarray) -> np.ndarray:
        diff = z_now[path.rows] - z_then[path.cols]
        return np.bincount(path.rows, weights=diff, minlength=3)

    expected = -lp @ v1 - delayed(v1, v0) - delayed(e1, e0)
    np.testing.assert_allclose(proto.accel(0.5, x1, v1), expected, atol=1e-12)


def test_vectorised_for_a_very_long_platoon() -> None:
    """No Python loop over vehicles: 20000 vehicles in one call per protocol."""
    n = 20000
    path = predecessor_following(n)
    rng = np.random.default_rng(17)
    x = -np.arange(n) * 10.0 + rng.normal(size=n)
    v = 20.0 + rng.normal(size=n)
    gating = SinusoidalGating.random(n, rng)
    ops = (Saturated(TimeVarying(path, gating), 2.0), Saturated(Linear(path), 3.0))
    for cls in PROTOCOLS.values():
        u = cls(*ops, offsets=-np.arange(n) * 10.0).accel(1.0, x, v)
        assert u.shape == (n,) and np.isfinite(u).all()
    gps = DelayedAbsolute(1.0, lambda t: 20.0, poisson_arrivals(n, 1.0, 5.0, rng))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        proto = Compositional(Linear(path), gps)
    for k in range(5):
        proto.record(0.1 * k, x, v)
        assert np.isfinite(proto.accel(0.1 * k, x, v)).all()
    nth = CompositionalN([Linear(path), Linear(path), Saturated(Linear(path), 1.0)])
    assert nth.accel(0.0, [x, v, np.zeros(n)]).shape == (n,)


def test_protocols_label_their_operators_and_pickle() -> None:
    import pickle

    path = predecessor_following(N)
    gating = SinusoidalGating.random(N, np.random.default_rng(18))
    inner = DelayedRelative(path, delay_s=0.1)
    proto = Compositional(Saturated(TimeVarying(path, gating), 1.0), Saturated(inner, 2.0))
    assert (proto.L1.label, proto.L2.label, inner.label) == ("L1", "L2", "L2")
    shared = Linear(path)
    assert NaiveSerial(shared, shared).L1.label == "L1/L2"
    x, v = np.arange(N, dtype=float), np.ones(N)
    proto.record(0.0, x, v)
    clone = pickle.loads(pickle.dumps(proto))
    np.testing.assert_allclose(clone.accel(0.05, x, v), proto.accel(0.05, x, v))
    proto.reset()
    assert inner._history.times.size == 0  # noqa: SLF001
