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


def oscillator(t, x, v):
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
    s = simulate(lambda t, x, v: np.array([2.0, -1.0]), 0.1, T=3.0, integrator="zoh")
    np.testing.assert_allclose(s.position_m, [1.0 + 0.5 * 2 * 9, 3.0 - 0.5 * 9], atol=1e-12)
    np.testing.assert_allclose(s.speed_mps, [6.0, 1.0 - 3.0], atol=1e-12)


@pytest.mark.parametrize("integrator", ["rk4", "zoh"])
def test_first_order_lag_matches_closed_form(integrator):
    tau, u, T = 0.5, 1.0, 2.0
    s = simulate(lambda t, x, v: np.array([u, u]), 0.01, T=T, integrator=integrator,
                 lag_s=tau, x0=(0.0, 0.0), v0=(0.0, 0.0))
    e = np.exp(-T / tau)
    v_exact = u * T - u * tau * (1 - e)
    x_exact = 0.5 * u * T**2 - u * tau * (T - tau * (1 - e))
    tol = 1e-12 if integrator == "zoh" else 1e-8
    np.testing.assert_allclose(s.speed_mps, v_exact, atol=tol)
    np.testing.assert_allclose(s.position_m, x_exact, atol=tol)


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
        plant.advance(lambda t, x, v: np.zeros(2))
    kinds = [(e.kind, e.vehicle, e.other) for e in plant.events]
    assert kinds == [("collision", "car", "lead")]
    assert abs(plant.events[0].time_s - 0.5) < 1e-9
