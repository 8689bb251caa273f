"""The ideal plant integrates x'' = u with the order it claims."""

import numpy as np
import pytest

from platoon.ideal import IdealPlant


def simulate(policy, h, T=4.0, integrator="rk4", lag_s=0.0, x0=(1.0, 0.0), v0=(0.0, 1.0)):
    plant = IdealPlant(np.array(x0), np.array(v0), np.zeros(2), h, integrator, lag_s)
    snap = plant.start()
    for _ in range(int(round(T / h))):
        snap = plant.advance(policy)
    return snap


def oscillator(t, x, v, a=None):
    return -x  # x'' = -x: x = cos t, and x = sin t for the second member


@pytest.mark.parametrize("integrator,order", [("rk4", 4), ("zoh", 1)])
def test_order_of_convergence(integrator, order):
    errs = []
    for h in (0.1, 0.05, 0.025):
        s = simulate(oscillator, h, integrator=integrator)
        exact = np.array([np.cos(4.0), np.sin(4.0)])
        errs.append(np.max(np.abs(s.position_m - exact)))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - order) < 0.3), rates


def test_zoh_is_exact_for_piecewise_constant_commands():
    s = simulate(lambda t, x, v, a: np.array([2.0, -1.0]), 0.1, T=3.0, integrator="zoh")
    np.testing.assert_allclose(s.position_m, [1.0 + 0.5 * 2 * 9, 3.0 - 0.5 * 9], atol=1e-12)
    np.testing.assert_allclose(s.speed_mps, [6.0, 1.0 - 3.0], atol=1e-12)


def test_rk4_first_order_lag_matches_closed_form():
    tau, u, T = 0.5, 1.0, 2.0
    s = simulate(lambda t, x, v, a: np.array([u, u]), 0.01, T=T, integrator="rk4",
                 lag_s=tau, x0=(0.0, 0.0), v0=(0.0, 0.0))
    e = np.exp(-T / tau)
    v_exact = u * T - u * tau * (1 - e)
    x_exact = 0.5 * u * T**2 - u * tau * (T - tau * (1 - e))
    np.testing.assert_allclose(s.speed_mps, v_exact, atol=1e-8)
    np.testing.assert_allclose(s.position_m, x_exact, atol=1e-8)


def test_zoh_lag_holds_the_sampled_lag_response_over_each_step():
    """The sampled plants realise a_k = 1 - exp(-k h / tau) (the continuous response at the
    end of step k) held over step k, as SUMO's ballistic update does: an independent
    recurrence, per vehicle (vehicle 0 without lag)."""
    tau, u, h, T = np.array([0.0, 0.5]), 1.0, 0.1, 2.0
    s = simulate(lambda t, x, v, a: np.array([u, u]), h, T=T, integrator="zoh",
                 lag_s=tau, x0=(0.0, 0.0), v0=(0.0, 0.0))
    k = np.arange(1, int(round(T / h)) + 1)
    for i in range(2):
        acc = u * (1 - np.exp(-k * h / tau[i])) if tau[i] > 0 else np.full(k.size, u)
        v = np.concatenate([[0.0], np.cumsum(acc * h)])
        x = np.sum(v[:-1] * h + 0.5 * acc * h * h)
        assert s.speed_mps[i] == pytest.approx(v[-1], abs=1e-12)
        assert s.position_m[i] == pytest.approx(x, abs=1e-12)


def test_gap_is_bumper_to_bumper():
    plant = IdealPlant(np.array([30.0, 10.0, 0.0]), np.zeros(3), np.array([4.0, 5.0, 6.0]), 0.1)
    gap = plant.start().gap_m
    assert np.isnan(gap[0])
    np.testing.assert_allclose(gap[1:], [16.0, 5.0])


def test_overlap_is_recorded_once_per_episode():
    plant = IdealPlant(np.array([10.0, 0.0]), np.array([0.0, 10.0]), np.array([5.0, 5.0]), 0.1,
                       "zoh", ids=("lead", "car"))
    plant.start()
    for _ in range(20):  # closes 5 m at 10 m/s: overlaps after 0.5 s and stays overlapping
        plant.advance(lambda t, x, v, a: np.zeros(2))
    kinds = [(e.kind, e.vehicle, e.other) for e in plant.events]
    assert kinds == [("collision", "car", "lead")]
    assert abs(plant.events[0].time_s - 0.5) < 1e-9
