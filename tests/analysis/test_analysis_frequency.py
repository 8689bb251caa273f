"""Analytic |Gamma(jw)| against closed forms and an independent state-space frequency response."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.analysis.frequency import analytic_gamma, laplacian, sup_gamma
from platoon.errors import InputError

OMEGA = np.logspace(-3, 1.5, 600)


def test_conventional_predecessor_unit_gains_is_closed_form():
    s = 1j * OMEGA
    closed = (s + 1) / (s**2 + s + 1)
    gamma = analytic_gamma("conventional", 7, OMEGA)
    assert gamma.shape == (6, OMEGA.size)
    assert np.all(np.isnan(gamma[0]))  # vehicle 1 has no error ahead
    np.testing.assert_allclose(gamma[1:], np.broadcast_to(closed, (5, OMEGA.size)), rtol=1e-9)
    speed = analytic_gamma("conventional", 7, OMEGA, signal="speed_mps")
    np.testing.assert_allclose(speed, np.broadcast_to(closed, (6, OMEGA.size)), rtol=1e-9)


def test_conventional_sup_is_1468_at_0855():
    # closed form: d/dw |G|^2 = 0 on a fine grid of the formula computed here
    w = np.linspace(0.5, 1.2, 200001)
    g2 = (1 + w**2) / ((1 - w**2) ** 2 + w**2)
    k = np.argmax(g2)
    sup = sup_gamma("conventional", 6)
    assert sup.value == pytest.approx(np.sqrt(g2[k]), rel=1e-7)
    assert sup.omega_rad_s == pytest.approx(w[k], abs=1e-4)
    assert sup.value == pytest.approx(1.468, abs=5e-4)
    assert sup.omega_rad_s == pytest.approx(0.855, abs=1e-3)


@pytest.mark.parametrize("protocol", ["compositional", "naive"])
def test_compositional_predecessor_ratio_is_i_over_i_minus_1(protocol):
    n = 8
    gamma = analytic_gamma(protocol, n, OMEGA)
    s = 1j * OMEGA
    for i in range(2, n):  # E_i = i s^2 (s+1)^-(i+1) X_0  =>  Gamma_i = i/(i-1) / (s+1)
        np.testing.assert_allclose(gamma[i - 1], i / (i - 1) / (s + 1), rtol=1e-8)
    low = analytic_gamma(protocol, n, np.array([1e-5]))[1:, 0]
    np.testing.assert_allclose(np.abs(low), [i / (i - 1) for i in range(2, n)], rtol=1e-4)
    # ... so the compositional law on a directed path is not strictly string stable
    assert sup_gamma(protocol, n).value > 1.0


def test_gps_absolute_velocity_feedback_is_strictly_string_stable():
    s = 1j * OMEGA
    gamma = analytic_gamma("compositional", 6, OMEGA, L2_topology="absolute")
    np.testing.assert_allclose(gamma[1:], np.broadcast_to(1 / (s + 1), (4, OMEGA.size)), rtol=1e-8)
    assert sup_gamma("compositional", 6, L2_topology="absolute").value <= 1.0


@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "leader-predecessor"])
@pytest.mark.parametrize("protocol", ["compositional", "conventional", "naive"])
def test_matches_independent_state_space_response(protocol, topology, lti):
    """C (jw I - A)^-1 B of the test's own first-order state-space model, leader input
    (x0, v0) = (1, jw)."""
    n = 6
    a, b = lti.feedback(protocol, lti.path_laplacian(topology, n), lti.path_laplacian(topology, n))
    m = n - 1
    amat = np.block([[np.zeros((m, m)), np.eye(m)], [-b[1:, 1:], -a[1:, 1:]]])
    bmat = np.block([[np.zeros((m, 2))], [-b[1:, :1], -a[1:, :1]]])
    x_f = np.empty((m, OMEGA.size), dtype=complex)
    for k, w in enumerate(OMEGA):
        z = np.linalg.solve(1j * w * np.eye(2 * m) - amat, bmat @ np.array([1.0, 1j * w]))
        x_f[:, k] = z[:m]
    x = np.vstack([np.ones(OMEGA.size), x_f])
    e = x[:-1] - x[1:]
    expected = e[1:] / e[:-1]
    gamma = analytic_gamma(protocol, n, OMEGA, topology=topology)
    np.testing.assert_allclose(gamma[1:], expected, rtol=1e-6)
    np.testing.assert_allclose(
        analytic_gamma(protocol, n, OMEGA, topology=topology, signal="speed_mps"),
        x[1:] / x[:-1],
        rtol=1e-6,
    )


def test_compositional_equals_naive_for_linear_operators():
    for topology in ("predecessor", "bidirectional", "leader-predecessor", "lookahead"):
        comp = analytic_gamma("compositional", 7, OMEGA, topology, 0.7, 1.9)
        naive = analytic_gamma("naive", 7, OMEGA, topology, 0.7, 1.9)
        np.testing.assert_allclose(comp, naive, rtol=1e-12, equal_nan=True)


def test_laplacians_follow_the_written_out_conventions(lti):
    for topology in ("predecessor", "bidirectional", "leader-predecessor", "absolute"):
        np.testing.assert_array_equal(laplacian(topology, 6), lti.path_laplacian(topology, 6))
    la = laplacian("lookahead", 7, lookahead=2)
    assert la[1].tolist() == [-1, 1, 0, 0, 0, 0, 0]
    assert la[4].tolist() == [0, 0, -1, -1, 2, 0, 0]


def test_a_broken_graph_builder_is_an_error_not_a_silent_fallback(monkeypatch):
    """There is one Laplacian builder (the controllers' graphs): a fault in it surfaces
    instead of being replaced by another construction."""
    import controllers

    def broken(n):
        raise controllers.GraphError("broken on purpose")

    monkeypatch.setattr(controllers, "predecessor_following", broken)
    with pytest.raises(InputError, match="broken on purpose"):
        laplacian("predecessor", 5)


def test_custom_edges_and_bad_names():
    edges = [[1, 0, 1.0], [2, 1, 2.0]]
    np.testing.assert_array_equal(
        laplacian("custom", 3, edges=edges), [[0, 0, 0], [-1, 1, 0], [0, -2, 2]]
    )
    with pytest.raises(InputError, match="unknown topology 'ring'"):
        analytic_gamma("conventional", 5, OMEGA, topology="ring")
    with pytest.raises(InputError, match="protocol 'pid' has no LTI form"):
        analytic_gamma("pid", 5, OMEGA)


def test_analytic_gamma_for_config():
    from platoon.analysis.frequency import analytic_gamma_for_config

    cfg = {
        "platoon": {"size": 5},
        "controller": {
            "protocol": "conventional",
            "topology": "leader-predecessor",
            "leader_weight": 2.0,
            "L1": {"kind": "linear", "gain": 0.5},
            "L2": {"kind": "linear", "gain": 1.5},
        },
    }
    np.testing.assert_allclose(
        analytic_gamma_for_config(cfg, OMEGA),
        analytic_gamma("conventional", 5, OMEGA, "leader-predecessor", 0.5, 1.5, leader_weight=2.0),
        equal_nan=True,
    )
    cfg["controller"]["L2"].update(kind="saturated", limit=1.0)
    assert analytic_gamma_for_config(cfg, OMEGA) is None


def test_empirical_gamma_refuses_bad_input(sim):
    import pandas as pd

    from platoon.analysis.frequency import empirical_gamma

    traj = pd.read_parquet(sim(duration_s=30.0) / "trajectories.parquet")
    with pytest.raises(InputError, match="signal 'gap_m' not supported"):
        empirical_gamma(traj, signal="gap_m")
    jittered = traj[~traj.time_s.between(10.0, 12.0)]
    with pytest.raises(InputError, match="not uniformly sampled"):
        empirical_gamma(jittered)


@pytest.mark.parametrize("protocol", ["compositional", "conventional", "naive"])
@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "leader-predecessor"])
def test_protocol_matrices_are_the_controllers_linearisation(protocol, topology):
    """The analytic |Gamma| rests on u = -A v - B x; derive A, B from the controller code."""
    import controllers as ctl
    from platoon.analysis.frequency import protocol_matrices

    n = 5
    graph = {"predecessor": ctl.predecessor_following(n),
             "bidirectional": ctl.bidirectional_path(n),
             "leader-predecessor": ctl.leader_predecessor(n)}[topology]
    law = ctl.PROTOCOLS[protocol](ctl.Linear(graph, 1.3), ctl.Linear(graph, 0.7))
    x0, v0 = np.zeros(n), np.zeros(n)
    eye = np.eye(n)
    jac_x = np.column_stack([law.accel(0.0, eye[k], v0) for k in range(n)])
    jac_v = np.column_stack([law.accel(0.0, x0, eye[k]) for k in range(n)])
    lap = np.asarray(graph.laplacian.toarray())
    A, B = protocol_matrices(protocol, 1.3 * lap, 0.7 * lap)
    np.testing.assert_allclose(-jac_v, A, atol=1e-12)
    np.testing.assert_allclose(-jac_x, B, atol=1e-12)


def test_large_platoon_solved_sparse_matches_closed_form():
    # 1000 vehicles: the batched dense system would need ~60 GiB at 4000 frequencies.
    # E_i = i s^2 (s+1)^-(i+1) X_0: up to 1 rad/s it stays above 1e-160 at i = 999
    n, omega = 1000, np.logspace(-2, 0, 50)
    gamma = analytic_gamma("compositional", n, omega)
    s = 1j * omega
    for i in (2, 10, 500, 999):
        np.testing.assert_allclose(gamma[i - 1], i / (i - 1) / (s + 1), rtol=1e-9)


@pytest.mark.parametrize("protocol", ["compositional", "conventional"])
@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "lookahead"])
def test_sparse_and_dense_solves_agree(monkeypatch, protocol, topology):
    # the position transfers X_i / X_0 (the ratios Gamma_i of tiny E_i amplify rounding)
    import platoon.analysis.frequency as fr

    lap = laplacian(topology, 9)
    a, b = fr.protocol_matrices(protocol, 0.7 * lap, 1.3 * lap)
    dense = fr.closed_loop_response(a, b, OMEGA)
    monkeypatch.setattr(fr, "DENSE_SOLVE_MAX_ENTRIES", 0)
    sparse = fr.closed_loop_response(a, b, OMEGA)
    np.testing.assert_allclose(sparse, dense, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("protocol", ["compositional", "naive"])
@pytest.mark.parametrize(("top1", "top2"), [("predecessor", "bidirectional"),
                                            ("bidirectional", "leader-predecessor")])
def test_composition_order_is_l2_after_l1(protocol, top1, top2):
    """B = L2 L1, not L1 L2: only L1 and L2 on different graphs (which do not commute)
    tell the two apart; A, B and then |Gamma| are derived from the controller code."""
    import controllers as ctl
    from platoon.analysis.frequency import protocol_matrices

    n = 6
    graphs = {"predecessor": ctl.predecessor_following(n),
              "bidirectional": ctl.bidirectional_path(n),
              "leader-predecessor": ctl.leader_predecessor(n)}
    law = ctl.PROTOCOLS[protocol](ctl.Linear(graphs[top1], 1.3), ctl.Linear(graphs[top2], 0.7))
    eye, zero = np.eye(n), np.zeros(n)
    b_code = -np.column_stack([law.accel(0.0, eye[k], zero) for k in range(n)])
    a_code = -np.column_stack([law.accel(0.0, zero, eye[k]) for k in range(n)])
    lap1 = graphs[top1].laplacian.toarray()
    lap2 = graphs[top2].laplacian.toarray()
    assert np.abs(lap1 @ lap2 - lap2 @ lap1).max() > 0.1  # the graphs do not commute
    a, b = protocol_matrices(protocol, 1.3 * lap1, 0.7 * lap2)
    np.testing.assert_allclose(a, a_code, atol=1e-12)
    np.testing.assert_allclose(b, b_code, atol=1e-12)
    # |Gamma| through analytic_gamma against a dense solve of the code's own loop
    omega = np.logspace(-2, 1, 40)
    got = analytic_gamma(protocol, n, omega, L1_topology=top1, L2_topology=top2,
                         L1_gain=1.3, L2_gain=0.7)
    s = 1j * omega[:, None, None]
    m = s**2 * np.eye(n - 1) + s * a_code[1:, 1:] + b_code[1:, 1:]
    rhs = -(s[:, :, 0] * a_code[1:, 0] + b_code[1:, 0])
    xf = np.linalg.solve(m, rhs[:, :, None])[:, :, 0].T
    x = np.vstack([np.ones((1, omega.size)), xf])
    e = x[:-1] - x[1:]
    np.testing.assert_allclose(got[1:], e[1:] / e[:-1], rtol=1e-9)


@pytest.mark.parametrize("protocol", ["compositional", "conventional"])
@pytest.mark.parametrize("topology", ["predecessor", "bidirectional"])
def test_actuator_lag_matches_an_independent_state_space_loop(protocol, topology):
    """With tau_i a_i' = u_i - a_i, the second-order laws (positions and speeds only) close
    s^2 (1 + tau_i s) X_i = U_i: against (sI - A)^-1 B of the state-space loop (x, v, a)
    built from the controller code, heterogeneous lags included."""
    import controllers as ctl

    n = 6
    graph = {"predecessor": ctl.predecessor_following(n),
             "bidirectional": ctl.bidirectional_path(n)}[topology]
    law = ctl.PROTOCOLS[protocol](ctl.Linear(graph, 1.3), ctl.Linear(graph, 0.7))
    eye, zero = np.eye(n), np.zeros(n)
    kx = np.column_stack([law.accel(0.0, eye[k], zero) for k in range(n)])  # u = kx x + kv v
    kv = np.column_stack([law.accel(0.0, zero, eye[k]) for k in range(n)])
    tau = np.array([0.0, 0.3, 0.5, 0.2, 0.4, 0.6])
    f = slice(1, n)
    m = n - 1
    # state (x_f, v_f, a_f); input: the leader's x0 and v0 (v0 = s x0 in the frequency domain)
    a_mat = np.zeros((3 * m, 3 * m))
    a_mat[:m, m:2 * m] = np.eye(m)
    a_mat[m:2 * m, 2 * m:] = np.eye(m)
    a_mat[2 * m:, :m] = kx[f, f] / tau[f, None]
    a_mat[2 * m:, m:2 * m] = kv[f, f] / tau[f, None]
    a_mat[2 * m:, 2 * m:] = -np.eye(m) / tau[f, None]
    b_mat = np.zeros((3 * m, 2))
    b_mat[2 * m:, 0] = kx[f, 0] / tau[f]
    b_mat[2 * m:, 1] = kv[f, 0] / tau[f]
    c_mat = np.hstack([np.eye(m), np.zeros((m, 2 * m))])
    omega = np.logspace(-2, 1, 60)
    xf = np.empty((m, omega.size), dtype=complex)
    for k, w in enumerate(omega):
        s = 1j * w
        xf[:, k] = c_mat @ np.linalg.solve(s * np.eye(3 * m) - a_mat, b_mat @ [1.0, s])
    x = np.vstack([np.ones((1, omega.size)), xf])
    e = x[:-1] - x[1:]
    got = analytic_gamma(protocol, n, omega, topology, 1.3, 0.7, lag_s=tau)
    np.testing.assert_allclose(got[1:], e[1:] / e[:-1], rtol=1e-8)
    # and the lag matters: without it the answer differs
    assert np.abs(analytic_gamma(protocol, n, omega, topology, 1.3, 0.7)[1:] - got[1:]).max() > 0.05
