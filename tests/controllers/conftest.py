"""Shared helpers for the controllers tests (pure math, no simulator)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from controllers import Graph, from_edges


def random_spanning_graph(
    n: int, rng: np.random.Generator, extra_p: float = 0.3, leader_listens: bool = False
) -> Graph:
    """Random weighted digraph with a directed spanning tree rooted at vehicle 0.

    Every vehicle ``i >= 1`` listens to a random earlier vehicle (the tree), plus random extra
    edges with probability ``extra_p`` (into the leader too if ``leader_listens``).
    """
    edges: dict[tuple[int, int], float] = {}
    for i in range(1, n):
        edges[(i, int(rng.integers(0, i)))] = float(rng.uniform(0.5, 1.5))
    for i in range(n):
        if i == 0 and not leader_listens:
            continue
        for j in range(n):
            if i != j and (i, j) not in edges and rng.random() < extra_p:
                edges[(i, j)] = float(rng.uniform(0.2, 1.0))
    return from_edges(n, [(i, j, w) for (i, j), w in edges.items()], name="random")


@pytest.fixture(scope="session")
def make_graph() -> Callable[..., Graph]:
    """The :func:`random_spanning_graph` factory."""
    return random_spanning_graph
