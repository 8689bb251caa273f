"""Ploeg's CACC with its feed-forward delayed by V2V: the closed form the maps draw, against
the follower's state-space loop solved at each frequency (an independent construction), and
what the analysis now calls modelled."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.analysis.frequency import analytic_withheld, peer_gamma, sup_gamma_for_config
from platoon.config import experiment_from_dict

OMEGA = np.logspace(-2, 1.5, 80)


def _state_space(h, tau, kp, kd, theta, omega):
    """Follower (x, v, a, u): tau a' = u - a, h u' = -u + kp e + kd e' + exp(-theta s) u_p,
    e = x_p - x - h v; in a homogeneous string u_p = s^2 (tau s + 1) X_p."""
    a = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, -1 / tau, 1 / tau],
                  [-kp / h, -(kp * h + kd) / h, -kd, -1 / h]])
    out = []
    for w in omega:
        s = 1j * w
        b = np.array([0, 0, 0, (kp + kd * s + np.exp(-theta * s) * s**2 * (tau * s + 1)) / h])
        out.append(np.linalg.solve(s * np.eye(4) - a, b)[0])
    return np.array(out)


@pytest.mark.parametrize(("h", "tau", "kp", "kd", "theta"), [
    (0.5, 0.1, 0.2, 0.7, 0.2), (1.0, 0.3, 0.5, 1.0, 0.05), (0.3, 0.1, 0.2, 0.7, 0.5)])
def test_delayed_ploeg_closed_form_is_the_state_space_loop(h, tau, kp, kd, theta):
    got = peer_gamma("ploeg-cacc", 3, OMEGA, h, tau, delay_s=theta, kp=kp, kd=kd)[1]
    np.testing.assert_allclose(got, _state_space(h, tau, kp, kd, theta, OMEGA), rtol=1e-9)


def test_the_delay_costs_headway():
    """Ploeg et al. 2011: string stable for every h without delay; with 0.2 s it needs
    h of about 0.78 s (kp 0.2, kd 0.7, tau 0.1 s)."""
    w = np.logspace(-3, 2, 4000)

    def stable(h, theta):
        return np.abs(peer_gamma("ploeg-cacc", 3, w, h, 0.1, delay_s=theta)[1]).max() <= 1 + 1e-9

    assert stable(0.05, 0.0) and stable(0.5, 0.0)
    assert not stable(0.75, 0.2) and stable(0.82, 0.2)


def _ploeg(**comms):
    return experiment_from_dict({
        "name": "p", "plant": "ideal", "duration_s": 10.0, "step_s": 0.05,
        "platoon": {"size": 5, "spacing_policy": "time-headway", "headway_s": 0.5},
        "controller": {"protocol": "ploeg-cacc"}, "actuation": {"lag_s": 0.1},
        "comms": {"enabled": True, **comms}, "output": {"report": False}})


def test_a_v2v_delay_is_modelled_for_ploeg_with_radar_only():
    assert analytic_withheld(_ploeg(delay_s=0.2)) == []
    assert sup_gamma_for_config(_ploeg(delay_s=0.2)).value > 1.0
    assert "V2V delay" in analytic_withheld(_ploeg(delay_s=0.2, radar=False))
    assert "V2V beacon hold" in analytic_withheld(_ploeg(delay_s=0.2, beacon_interval_s=0.1))
