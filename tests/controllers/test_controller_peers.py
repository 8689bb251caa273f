"""The peer laws (controllers.peers) against their closed forms, independently derived."""

import numpy as np
import pytest

import controllers.peers as peers
from platoon.analysis.frequency import peer_gamma

OMEGA = np.logspace(-2, 1.5, 60)


def _solve(a: np.ndarray, b_of_s, omega: np.ndarray) -> np.ndarray:
    """X_i / X_{i-1} of a follower with state matrix ``a`` whose first state is its position,
    driven by the predecessor's position through ``b_of_s(s)`` (one solve per frequency)."""
    out = []
    for w in omega:
        s = 1j * w
        x = np.linalg.solve(s * np.eye(a.shape[0]) - a, b_of_s(s))
        out.append(x[0])
    return np.array(out)


@pytest.mark.parametrize(("h", "tau", "lam"), [(1.5, 0.0, 0.1), (1.2, 0.5, 0.1),
                                               (0.6, 0.5, 0.3)])
def test_acc_closed_form_equals_the_state_space_loop(h, tau, lam):
    """Follower state (x, v, a) with tau a' = u - a and the ACC law
    u = (v_p - v + lam (x_p - x - h v - c)) / h; the constant c does not enter Gamma."""
    if tau == 0:
        a = np.array([[0, 1], [-lam / h, -(1 + lam * h) / h]])

        def b(s):
            return np.array([0, (s + lam) / h])
    else:
        a = np.array([[0, 1, 0], [0, 0, 1],
                      [-lam / (h * tau), -(1 + lam * h) / (h * tau), -1 / tau]])

        def b(s):
            return np.array([0, 0, (s + lam) / (h * tau)])
    got = peer_gamma("acc", 4, OMEGA, h, tau, lam)
    np.testing.assert_allclose(got[1:], np.tile(_solve(a, b, OMEGA), (2, 1)), rtol=1e-10)
    sup = np.abs(got[1]).max()
    # Rajamani Sec. 6.7: string stable iff h >= 2 tau
    assert (sup <= 1 + 1e-12) == (h >= 2 * tau)


@pytest.mark.parametrize(("h", "tau", "kp", "kd"), [(0.5, 0.5, 0.2, 0.7), (1.0, 0.1, 1.0, 2.0)])
def test_ploeg_closed_form_equals_the_state_space_loop(h, tau, kp, kd):
    """Follower state (x, v, a, u): tau a' = u - a, h u' = -u + kp e + kd e' + u_p with
    e = x_p - x - h v - c; in a homogeneous string u_p = s^2 (tau s + 1) X_p."""
    a = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, -1 / tau, 1 / tau],
                  [-kp / h, -(kp * h + kd) / h, -kd, -1 / h]])

    def b(s):
        return np.array([0, 0, 0, (kp + kd * s + s**2 * (tau * s + 1)) / h])

    got = peer_gamma("ploeg-cacc", 3, OMEGA, h, tau)
    np.testing.assert_allclose(got[1], _solve(a, b, OMEGA), rtol=1e-10)
    np.testing.assert_allclose(np.abs(got[1]), 1 / np.sqrt(1 + (h * OMEGA) ** 2), rtol=1e-12)


def test_path_cacc_gains_are_rajamanis():
    law = peers.PathCACC(3, np.zeros(3))
    c1, xi, wn = 0.5, 1.0, 0.2
    assert law.alpha == pytest.approx((1 - c1, c1, -(2 * xi - c1 * xi) * wn, -xi * wn * c1,
                                       -wn**2))


def test_acc_in_equilibrium_commands_nothing_and_reacts_to_errors():
    n, h = 3, 1.5
    offsets = -np.cumsum([0.0, 5.0 + 2.0, 5.0 + 2.0])  # lengths 5, standstill 2
    law = peers.ACC(n, offsets, h)
    v = np.full(n, 20.0)
    x = offsets - np.cumsum([0.0, h * 20.0, h * 20.0])  # gaps 2 + h v
    law.record(0.0, x, v)
    np.testing.assert_allclose(law.accel(0.0, x, v), 0.0, atol=1e-12)
    x2 = x.copy()
    x2[2] -= 1.0  # follower 2 one metre too far back: e = +1 -> accelerate lambda / h
    law.record(0.1, x2, v)
    u = law.accel(0.1, x2, v)
    assert u[2] == pytest.approx(0.1 * 1.0 / h)
    assert u[1] == pytest.approx(0.0, abs=1e-12)


def test_ploeg_integrates_its_command_once_per_step():
    """The CC model's discrete form: u_k = u_{k-1} + dt/h (-u_{k-1} + kp e + kd e' + u_p);
    evaluations inside the step (Runge-Kutta stages) hold it."""
    law = peers.PloegCACC(2, np.array([0.0, -7.0]), 0.5, 0.1)
    x = np.array([0.0, -7.0 - 0.5 * 20.0 - 1.0])  # e = +1 m (one metre too far back)
    v = np.array([20.0, 20.0])
    law.record(0.0, x, v, np.zeros(2))
    u1 = law.accel(0.0, x, v, a=np.zeros(2))[1]
    assert u1 == pytest.approx(0.1 / 0.5 * (0.2 * 1.0))
    assert law.accel(0.05, x, v, a=np.zeros(2))[1] == u1  # a later stage: held
    law.record(0.1, x, v, np.zeros(2))
    u2 = law.accel(0.1, x, v, a=np.zeros(2))[1]
    assert u2 == pytest.approx(u1 + 0.1 / 0.5 * (-u1 + 0.2 * 1.0))
