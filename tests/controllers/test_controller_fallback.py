"""The fallback layer's mathematics: hysteresis on packet ages, the predecessor estimator
against its closed forms, and drop-edges as the law on the graph without the stale edges."""

from __future__ import annotations

import numpy as np
import pytest

import controllers as ctl
from controllers.fallback import Degrading, FallbackParams, Hysteresis, PredecessorEstimator
from platoon.comms import Channel, Outage, Outages, V2VLink


def test_hysteresis_switches_on_age_and_recovers_only_after_the_hold():
    """A unit falls back at the first sample whose age exceeds max_age (an age equal to it
    does not switch) and is released only after recover_after_s of fresh samples in a row;
    a stale sample in between restarts the hold.  Times and ages are exact binary numbers
    (steps of 0.25 s)."""
    h = Hysteresis(1, max_age_s=0.5, recover_after_s=1.0, step_s=0.25)
    t = np.arange(0, 24) * 0.25
    age = np.where((t >= 1.0) & (t < 3.0), t - 0.75, 0.0)  # 0.5 at 1.25 s, 0.75 at 1.5 s
    age[t == 3.5] = 0.75  # one stale sample after the packets came back
    events = []
    for tk, a in zip(t, age, strict=True):
        entered, released = h.update(float(tk), np.array([a]))
        events += [(float(tk), "in")] * entered.size + [(float(tk), "out")] * released.size
    # fresh from 3.0 s, stale again at 3.5 s, fresh from 3.75 s: released 1 s later
    assert events == [(1.5, "in"), (4.75, "out")]


def test_the_estimator_gain_is_the_riccati_fixed_point():
    """The steady-state gain against an independent iteration of the Kalman recursion."""
    est = PredecessorEstimator(3, 0.1, maneuver_time_s=1.0, accel_std_mps2=1.0,
                               speed_noise_mps=0.05)
    f, q_var = est.f, None
    h = np.array([[1.0, 0.0]])
    # Q by fine quadrature of int_0^h e^{A s} B q B' e^{A' s} ds (independent of Van Loan)
    alpha, dt = 1.0, 0.1
    s = np.linspace(0, dt, 20001)
    phi01 = (1 - np.exp(-alpha * s)) / alpha
    phi11 = np.exp(-alpha * s)
    qc = 2 * alpha * 1.0**2
    integrand = np.array([[phi01**2, phi01 * phi11], [phi01 * phi11, phi11**2]]) * qc
    q_var = np.trapezoid(integrand, s, axis=-1)
    p = np.eye(2)
    for _ in range(5000):
        prior = f @ p @ f.T + q_var
        k = prior @ h.T / (h @ prior @ h.T + 0.05**2)
        p = (np.eye(2) - k @ h) @ prior
    np.testing.assert_allclose(est.gain, k.ravel(), rtol=1e-6)
    np.testing.assert_allclose(f, [[1, (1 - np.exp(-0.1)) / 1.0], [0, np.exp(-0.1)]],
                               rtol=1e-12)


def test_the_estimate_of_a_constant_acceleration_settles_where_the_model_says():
    """A predecessor accelerating at a0 (speed a ramp): the estimate settles at
    a* = a0 h / (f01 + k0 (1 - f11) / k1), the fixed point of the filter's equations
    (Singer's model expects a mean-reverting acceleration, so a* < a0)."""
    dt, a0 = 0.1, 1.5
    est = PredecessorEstimator(1, dt, 2.0, 1.0, 0.05)
    for k in range(3000):
        a = est.update(np.array([20.0 + a0 * dt * k]))
    (f01, f11), (k0, k1) = (est.f[0, 1], est.f[1, 1]), est.gain
    want = a0 * dt / (f01 + k0 * (1 - f11) / k1)
    assert a[0] == pytest.approx(want, rel=1e-9)
    assert 0.8 * a0 < want < a0


def test_gilbert_elliott_starts_in_its_stationary_distribution():
    """On 20 000 links the first packet is lost with the stationary loss share (2 points),
    not the good state's."""
    from platoon.comms import GilbertElliott
    from platoon.comms.channel import Links

    e = 20_000
    model = GilbertElliott(0.05, 0.2, 0.0, 1.0, seed=4)
    model.bind(Links(rx=np.arange(1, e + 1), tx=np.zeros(e, dtype=np.int64)), e + 1)
    lost = ~model.delivered(0, 0.0, 0.0, np.zeros(e + 1))
    assert abs(lost.mean() - 0.05 / 0.25) < 0.02


def _leader_outage_link(n):
    ch = Channel([Outages([Outage(1.0, 5.0, (0,))])], ("outages",))
    return V2VLink(n, 0.1, beacon_interval_s=0.1, radar=True, channel=ch)


def test_drop_edges_is_the_law_on_the_graph_without_the_stale_edges():
    """Leader-predecessor compositional law, the leader's radio silent from 1 s: once its
    packets are stale, the wrapped law's commands equal those of the same law built on
    the graphs without the stale V2V edges (L1: the leader edges of followers 2.. whose
    positions come by V2V; L2: every edge to the leader, whose L1x comes by V2V; the radar
    edges stay), read through the same link."""
    n = 6
    lp = [ctl.leader_predecessor(n), ctl.leader_predecessor(n)]
    law = ctl.Compositional(ctl.Linear(lp[0]), ctl.Linear(lp[1]))
    params = FallbackParams(mode="drop-edges", max_age_s=0.35, recover_after_s=1.0)
    layer = Degrading(law, params, np.zeros(n), np.zeros(n), np.zeros(n), 0.1)
    w = lp[0].adjacency.toarray()
    assert w[1, 0] == 2.0  # 1 <- 0 is both the predecessor and the leader edge
    pred = ctl.from_edges(n, [(1, 0, 2.0)] + [(i, i - 1, 1.0) for i in range(2, n)])
    no_first = ctl.from_edges(n, [(i, i - 1, 1.0) for i in range(2, n)])
    l1, l2 = ctl.Linear(pred), ctl.Linear(no_first)

    def reduced(t, x, v, link):  # the paper's u = -L2(v + L1 x) - d/dt L1 x on those graphs
        px, pv = link.neighbours("position", x, pred), link.neighbours("speed", v, pred)
        e, edot = l1.value(x, t, px), l1.rate(x, v, t, px, pv)
        ny = link.neighbours("speed", v, no_first) + link.neighbours("L1x", e, no_first)
        return -l2.value(v + e, t, ny) - edot

    link = _leader_outage_link(n)
    link.listen(*lp, pred, no_first)
    rng = np.random.default_rng(2)
    x0 = -10.0 * np.arange(n)
    compared = 0
    for k in range(40):
        t = 0.1 * k
        x = x0 + 20 * t + rng.normal(0, 0.3, n)
        v = 20 + rng.normal(0, 0.2, n)
        link.begin_step(k, t, x, v, np.zeros(n))
        layer.record(t, x, v)
        u = layer.accel(t, x, v, link)
        link.end_evaluation()
        if t >= 1.3 - 1e-9:  # the leader's newest packet (0.9 s) is older than 0.35 s
            # every link to the leader a law reads over V2V: 1 <- 0 (L2's L1x) and
            # i <- 0 for i >= 2 (positions, speeds, L1x)
            assert layer.hysteresis.active.sum() == n - 1
            np.testing.assert_allclose(u, reduced(t, x, v, link), atol=1e-12)
            compared += 1
        else:
            assert not layer.hysteresis.active.any()
            np.testing.assert_allclose(u, law.accel(t, x, v, link), atol=1e-12)
    assert compared == 27
    assert not np.allclose(law.accel(t, x, v, link), reduced(t, x, v, link))


def test_the_layer_is_transparent_on_a_perfect_link():
    """No loss, no outage: never a switch, and exactly the wrapped law's commands."""
    n = 5
    g = ctl.predecessor_following(n)
    law = ctl.Compositional(ctl.Linear(g), ctl.Linear(g))
    for mode in ("acc", "drop-edges"):
        layer = Degrading(law, FallbackParams(mode=mode, max_age_s=0.25, headway_s=1.2,
                                              standstill_m=2.0, gap_rate_mps=1.0,
                                              lambda_per_s=0.1),
                          np.zeros(n), np.full(n, 5.0), np.zeros(n), 0.1)
        link = V2VLink(n, 0.1, delay_s=0.1, beacon_interval_s=0.2)
        for k in range(50):
            t = 0.1 * k
            x, v = -9.0 * np.arange(n) + 20 * t + np.sin(t), np.full(n, 20.0) + np.cos(t)
            link.begin_step(k, t, x, v, np.zeros(n))
            layer.record(t, x, v)
            np.testing.assert_array_equal(layer.accel(t, x, v, link), law.accel(t, x, v, link))
            link.end_evaluation()
        assert not layer.events and not layer.in_fallback.any()


def test_estimated_feeds_ploeg_the_estimate_in_place_of_the_held_packet():
    """Ploeg's CACC reads its predecessor's acceleration from the packet as sent
    (``link.held``); with every radio silent from 1 s, once a follower is on ``estimated``
    its command is Ploeg's recursion with that acceleration replaced by the radar estimate,
    recomputed here by hand (h u_k = h u_{k-1} + dt (-u_{k-1} + kp e + kd e' + a_hat)); before,
    with the held packet.  A layer that only adjusted ``neighbours`` reads left the stale
    packet in (this failed so after the peers moved to ``held``)."""
    from controllers.peers import PloegCACC

    n, dt, h, kp, kd = 4, 0.1, 0.5, 0.2, 0.7
    offsets = -6.0 * np.arange(n)  # 2 m standstill + 4 m cars
    law = PloegCACC(n, offsets, h, dt)
    params = FallbackParams(mode="estimated", max_age_s=0.35, recover_after_s=1.0,
                            maneuver_time_s=1.0, accel_std_mps2=1.0, speed_noise_mps=0.05)
    layer = Degrading(law, params, offsets, np.full(n, 2.0), np.full(n, h), dt)
    ch = Channel([Outages([Outage(1.0, 5.0, None)])], ("outages",))
    link = V2VLink(n, dt, beacon_interval_s=dt, radar=True, channel=ch)
    link.listen(law.pred)
    est = PredecessorEstimator(n - 1, dt, 1.0, 1.0, 0.05)
    rng = np.random.default_rng(5)
    u_ref, held_a = np.zeros(n - 1), np.zeros(n - 1)
    estimated = 0
    for k in range(50):
        t = dt * k
        a = np.sin(t + np.arange(n)) + rng.normal(0, 0.1, n)
        v = 20 + 2 * np.cos(0.7 * t + np.arange(n)) + rng.normal(0, 0.05, n)
        x = offsets - h * v + 20 * t + rng.normal(0, 0.2, n)
        link.begin_step(k, t, x, v, a, a)
        layer.record(t, x, v, a)
        u = layer.accel(t, x, v, link, a)
        link.end_evaluation()
        a_hat = est.update(v[:-1])
        if t < 1.0 - 1e-9:
            held_a = a[:-1].copy()  # the last packets before the outage
        on = layer.in_fallback[1:]
        assert on.all() == (1.3 - 1e-9 <= t < 5.0) or t >= 5.0
        up = np.where(on, a_hat, held_a)
        e = x[:-1] - x[1:] - 6.0 - h * v[1:]
        edot = v[:-1] - v[1:] - h * a[1:]
        u_ref = u_ref + dt / h * (-u_ref + kp * e + kd * edot + up)
        if t < 5.0:
            np.testing.assert_allclose(u[1:], u_ref, atol=1e-12)
            estimated += int(on.all())
        else:
            break
    assert estimated == 37 and not np.allclose(a_hat, held_a, atol=0.05)
