"""Graphs: builders, Laplacian convention, edge arrays, spanning-tree checks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from controllers import (
    Graph,
    GraphError,
    bidirectional_path,
    from_adjacency,
    from_edges,
    leader_predecessor,
    lookahead,
    predecessor_following,
)


def test_predecessor_following_is_the_papers_L_path() -> None:
    g = predecessor_following(4)
    expected = np.array([[0, 0, 0, 0], [-1, 1, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1]], float)
    np.testing.assert_array_equal(g.laplacian.toarray(), expected)
    np.testing.assert_array_equal(g.rows, [1, 2, 3])
    np.testing.assert_array_equal(g.cols, [0, 1, 2])
    np.testing.assert_array_equal(g.weights, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(g.degree, [0.0, 1.0, 1.0, 1.0])
    assert g.n == 4 and g.name == "predecessor-following"
    assert isinstance(g.adjacency, sparse.csr_array)


def test_edge_arrays_reproduce_the_adjacency(make_graph) -> None:
    g = make_graph(7, np.random.default_rng(3), leader_listens=True)
    dense = np.zeros((7, 7))
    dense[g.rows, g.cols] = g.weights
    np.testing.assert_array_equal(dense, g.adjacency.toarray())
    lap = np.diag(dense.sum(axis=1)) - dense
    np.testing.assert_allclose(g.laplacian.toarray(), lap, atol=1e-15)
    assert np.all(np.diff(g.rows) >= 0)  # CSR order


def test_bidirectional_path_leader_row_is_zero() -> None:
    w = bidirectional_path(4, forward=2.0, backward=0.5).adjacency.toarray()
    expected = np.array([[0, 0, 0, 0], [2, 0, 0.5, 0], [0, 2, 0, 0.5], [0, 0, 2, 0]], float)
    np.testing.assert_array_equal(w, expected)


def test_lookahead_listens_to_r_predecessors() -> None:
    w = lookahead(5, 2, weights=[1.0, 0.5]).adjacency.toarray()
    expected = np.zeros((5, 5))
    for i in range(1, 5):
        expected[i, i - 1] = 1.0
        if i >= 2:
            expected[i, i - 2] = 0.5
    np.testing.assert_array_equal(w, expected)
    assert lookahead(3, 1).adjacency.nnz == 2


def test_leader_predecessor_sums_weights_for_vehicle_1() -> None:
    w = leader_predecessor(4, leader_weight=2.0, predecessor_weight=1.0).adjacency.toarray()
    expected = np.array([[0, 0, 0, 0], [3, 0, 0, 0], [2, 1, 0, 0], [2, 0, 1, 0]], float)
    np.testing.assert_array_equal(w, expected)


def test_from_edges_equals_from_adjacency() -> None:
    edges = [(1, 0, 1.0), (2, 1, 0.5), (2, 0, 0.25), (0, 2, 2.0)]
    g = from_edges(3, edges, name="mine")
    dense = np.zeros((3, 3))
    for i, j, w in edges:
        dense[i, j] = w
    h = from_adjacency(dense, name="mine")
    np.testing.assert_array_equal(g.adjacency.toarray(), h.adjacency.toarray())
    assert g.name == "mine"
    assert from_edges(3, [], name="empty").adjacency.nnz == 0


def test_zero_weights_are_dropped() -> None:
    g = from_adjacency([[0, 0], [0.0, 0]])
    assert g.adjacency.nnz == 0 and g.rows.size == 0


def test_reachability_and_spanning_tree() -> None:
    g = from_edges(5, [(1, 0, 1.0), (2, 1, 1.0), (4, 3, 1.0)], name="broken")
    np.testing.assert_array_equal(g.reachable_from(0), [True, True, True, False, False])
    with pytest.raises(
        GraphError,
        match=r"^L1 \(broken\): no directed spanning tree rooted at the leader \(vehicle 0\); "
        r"unreachable vehicles: 3, 4$",
    ):
        g.check_spanning_tree("L1")
    predecessor_following(6).check_spanning_tree("L1")
    # the direction matters: the leader listening to everyone is not a spanning tree
    reverse = from_edges(3, [(0, 1, 1.0), (1, 2, 1.0)], name="reverse")
    with pytest.raises(GraphError, match=r"unreachable vehicles: 1, 2"):
        reverse.check_spanning_tree()
    with pytest.raises(GraphError, match=r"rooted at vehicle 2; unreachable vehicles: 0$"):
        from_edges(3, [(1, 2, 1.0)], name="x").check_spanning_tree("L", root=2)


def test_single_vehicle_graph_is_fine() -> None:
    g = predecessor_following(1)
    g.check_spanning_tree()
    assert g.n == 1 and g.laplacian.shape == (1, 1)


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        ([[0, 0, 0], [0, 0, 0], [0, -1.0, 0]], r"^adjacency: negative weight -1\.0 at \(2, 1\)"),
        ([[0, np.nan], [0, 0]], r"^adjacency: non-finite weight nan at \(0, 1\)"),
        ([[0, 0], [np.inf, 0]], r"^adjacency: non-finite weight inf at \(1, 0\)"),
        ([[1.0, 0], [1.0, 0]], r"^adjacency: self loop of weight 1\.0 at vehicle 0"),
        ([[0, 1, 0], [1, 0, 0]], r"must be a non-empty square N x N matrix, got shape \(2, 3\)"),
    ],
)
def test_bad_adjacency_is_refused(matrix, message) -> None:
    with pytest.raises(GraphError, match=message):
        from_adjacency(matrix)


def test_bad_builder_arguments_are_refused() -> None:
    with pytest.raises(
        GraphError,
        match=(
            r"^predecessor-following: weight must be "
            r"finite and > 0, got nan"
        ),
    ):
        predecessor_following(3, weight=float("nan"))
    with pytest.raises(GraphError, match=r"number of vehicles must be an integer >= 1, got 0"):
        predecessor_following(0)
    with pytest.raises(GraphError, match=r"^lookahead-2: weights must have length r = 2, got 3"):
        lookahead(4, 2, weights=[1, 1, 1])
    with pytest.raises(GraphError, match=r"^edges \(custom\): duplicate edge \(1, 0\)"):
        from_edges(3, [(1, 0, 1.0), (1, 0, 2.0)])
    with pytest.raises(GraphError, match=r"refers to a vehicle outside 0\.\.2"):
        from_edges(3, [(3, 0, 1.0)])
    with pytest.raises(GraphError, match=r"^adjacency: negative weight -2\.0 at \(1, 0\)"):
        from_edges(3, [(1, 0, -2.0)])


def test_graph_is_frozen() -> None:
    g = predecessor_following(3)
    with pytest.raises(AttributeError):
        g.name = "other"  # type: ignore[misc]
    assert isinstance(g, Graph)
