"""The analytic |Gamma| of the paper's laws under a constant V2V delay (with the link's age
compensation and radar) against the delay-free model and against an empirical estimate."""

import numpy as np
import pytest

from platoon.analysis.frequency import (
    analytic_gamma_for_config,
    closed_loop_response,
    empirical_gamma,
    laplacian,
    link_closed_loop_response,
    protocol_matrices,
    trusted,
)
from platoon.config import experiment_from_dict, to_dict
from platoon.runner import simulate

OMEGA = np.logspace(-2, 1, 50)


@pytest.mark.parametrize("protocol", ["compositional", "naive", "conventional"])
@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "leader-predecessor"])
@pytest.mark.parametrize("radar", [True, False])
def test_without_delay_the_link_model_is_the_lti_model(protocol, topology, radar):
    lap = laplacian(topology, 6)
    w = -np.array(lap, dtype=float)
    np.fill_diagonal(w, 0.0)
    lag = np.array([0.0, 0.2, 0.4, 0.3, 0.1, 0.5])
    a, b = protocol_matrices(protocol, 1.5 * lap, 0.7 * lap)
    want = closed_loop_response(a, b, OMEGA, lag)
    got = link_closed_loop_response(protocol, w, 1.5, 0.7, OMEGA, lag, 0.0, radar)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def _link_response_by_edges(protocol, w, k1, k2, omega, lag, delay, radar):
    """The docstring's per-edge construction, dense, one frequency at a time: every edge
    weighted by its prediction factor, the loop matrix built from those weighted
    adjacencies (an independent reading of the model)."""
    n = w.shape[0]
    d = np.diag(w.sum(axis=1))
    rad = np.zeros((n, n), dtype=bool)
    if radar:
        rad[np.arange(1, n), np.arange(n - 1)] = True
    out = np.ones((n, omega.size), dtype=complex)
    for k, s in enumerate(1j * omega):
        c = np.exp(-s * delay)
        wx = w * np.where(rad, 1.0, c * (1 + delay * s + (delay * s) ** 2 / 2))
        wv = w * np.where(rad, 1.0, c * (1 + delay * s))
        we = w * c
        e = k1 * (d - wx)
        if protocol == "compositional":
            kmat = k2 * (d @ (s * np.eye(n) + e) - wv * s - we @ e) + k1 * (d - wv) * s
        elif protocol == "naive":
            kmat = (k1 + k2) * (d - wv) * s + k2 * (d - we) @ e
        else:
            kmat = k2 * (d - wv) * s + k1 * (d - wx)
        m = s * s * np.diag(1 + s * lag[1:]) + kmat[1:, 1:]
        out[1:, k] = np.linalg.solve(m, -kmat[1:, 0])
    return out


@pytest.mark.parametrize("protocol", ["compositional", "naive", "conventional"])
@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "leader-predecessor"])
@pytest.mark.parametrize("radar", [True, False])
@pytest.mark.parametrize("dense", [True, False])
def test_the_delay_model_is_the_per_edge_construction(monkeypatch, protocol, topology,
                                                      radar, dense):
    """With a 0.3 s delay: the batched (dense) and per-frequency sparse solves of
    :func:`link_closed_loop_response` equal the per-edge construction of its docstring."""
    import platoon.analysis.frequency as freq

    if not dense:
        monkeypatch.setattr(freq, "DENSE_SOLVE_MAX_ENTRIES", 0)
    lap = laplacian(topology, 7)
    w = -np.array(lap, dtype=float)
    np.fill_diagonal(w, 0.0)
    lag = np.array([0.0, 0.2, 0.4, 0.3, 0.1, 0.5, 0.25])
    want = _link_response_by_edges(protocol, w, 1.5, 0.7, OMEGA, lag, 0.3, radar)
    got = freq.link_closed_loop_response(protocol, w, 1.5, 0.7, OMEGA, lag, 0.3, radar)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def _run(tmp_path, radar):
    exp = experiment_from_dict({
        "name": "delay", "plant": "ideal", "duration_s": 150.0, "step_s": 0.01,
        "platoon": {"size": 6, "spacing_m": 10.0, "accel_max_mps2": 50.0,
                    "decel_max_mps2": 50.0},
        "leader": {"profile": "chirp", "speed_mps": 25.0, "amplitude_mps": 0.1,
                   "frequency_hz": 0.005, "frequency_end_hz": 0.5, "start_s": 5.0},
        "controller": {"protocol": "compositional"},
        "comms": {"enabled": True, "delay_s": 0.2, "beacon_interval_s": 0.01, "radar": radar},
        "output": {"report": False}})
    traj = simulate(exp, tmp_path / f"radar-{radar}").trajectories
    return to_dict(exp), empirical_gamma(traj)


def _rel_errors(config, emp):
    ok = emp[trusted(emp, 0.95)]
    out = []
    for v, g in ok.groupby("vehicle"):
        ana = analytic_gamma_for_config(config, 2 * np.pi * g.frequency_hz.to_numpy())
        assert ana is not None
        out.append(np.abs(g.gain.to_numpy() / np.abs(ana[v - 1]) - 1))
    return np.concatenate(out)


@pytest.mark.slow
@pytest.mark.parametrize("radar", [False, True])
def test_the_delay_model_matches_the_empirical_gamma(tmp_path, radar):
    """Compositional law, 0.2 s V2V delay (beacons every step): the empirical H1 gain at
    trusted bins lies within a few per cent of the delay model, and clearly farther from the
    delay-free model (so the comparison can tell them apart)."""
    config, emp = _run(tmp_path, radar)
    rel = _rel_errors(config, emp)
    assert len(rel) > 30
    assert np.median(rel) < 0.04 and np.quantile(rel, 0.9) < 0.1, (np.median(rel),
                                                                    np.quantile(rel, 0.9))
    no_delay = dict(config, comms={**config["comms"], "enabled": False})
    rel0 = _rel_errors(no_delay, emp)
    assert np.median(rel0) > 2 * np.median(rel)
