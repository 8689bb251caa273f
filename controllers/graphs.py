"""Weighted directed graphs of a platoon and their Laplacians.

Convention (paper, Sec. II): ``W[i, j] > 0`` iff vehicle ``j`` influences vehicle ``i``
(``i`` listens to ``j``), and the graph Laplacian is ``L = diag(W 1) - W``. Vehicle 0 is the
leader; consensus needs a directed spanning tree rooted at it, i.e. every vehicle must be
reachable from vehicle 0 along influence edges ``j -> i``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.sparse import csgraph

from controllers.errors import GraphError

__all__ = [
    "Graph",
    "bidirectional_path",
    "from_adjacency",
    "from_chains",
    "from_edges",
    "leader_predecessor",
    "lookahead",
    "predecessor_following",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def _format_vehicles(indices: Iterable[int], limit: int = 20) -> str:
    items = [int(i) for i in indices]
    text = ", ".join(str(i) for i in items[:limit])
    if len(items) > limit:
        text += f", ... ({len(items)} in total)"
    return text


def _positive_weight(value: float, what: str, who: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise GraphError(f"{who}: {what} must be finite and > 0, got {value}")
    return value


def _vehicle_count(n: Any, who: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise GraphError(f"{who}: number of vehicles must be an integer >= 1, got {n!r}")
    return int(n)


@dataclass(frozen=True, eq=False)
class Graph:
    """A weighted directed graph over ``N`` vehicles (vehicle 0 is the leader).

    Parameters
    ----------
    adjacency
        ``N x N`` matrix (anything ``scipy.sparse.csr_array`` accepts); ``W[i, j] > 0`` iff
        vehicle ``i`` listens to vehicle ``j``. Weights must be finite and ``>= 0`` and the
        diagonal must be zero (no self loops). Stored as a canonical float64 CSR array with
        explicit zeros removed and sorted indices.
    name
        Human-readable name used in error messages, e.g. ``"predecessor-following"``.
    roots
        The vehicles a spanning tree may start from: the leader (vehicle 0) by default; a
        graph of several platoons (:func:`from_chains`) has one root per platoon leader, and
        each vehicle outside every platoon is a root of its own (its row is empty).

    Notes
    -----
    Edge arrays ``rows``, ``cols``, ``weights`` (length ``E``) are in CSR order: edge ``e``
    means vehicle ``rows[e]`` listens to ``cols[e]`` with weight ``weights[e]``. The Laplacian
    is ``L = diag(W 1) - W`` (paper, Sec. II), so ``(L z)_i = sum_j W_ij (z_i - z_j)``.
    """

    adjacency: sparse.csr_array
    name: str = "custom"
    roots: tuple[int, ...] = (0,)

    def __post_init__(self) -> None:
        name = str(self.name)
        object.__setattr__(self, "roots", tuple(int(r) for r in self.roots))
        try:
            matrix = sparse.csr_array(self.adjacency, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise GraphError(f"adjacency ({name}): not a numeric matrix ({exc})") from exc
        if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1] or matrix.shape[0] < 1:
            raise GraphError(
                f"adjacency ({name}): must be a non-empty square N x N matrix, "
                f"got shape {matrix.shape}"
            )
        matrix = matrix.copy()
        matrix.sum_duplicates()
        matrix.sort_indices()
        coo = matrix.tocoo()
        bad = ~np.isfinite(coo.data)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise GraphError(
                f"adjacency: non-finite weight {float(coo.data[k])} at "
                f"({int(coo.row[k])}, {int(coo.col[k])}) in graph '{name}'"
            )
        negative = coo.data < 0
        if negative.any():
            k = int(np.flatnonzero(negative)[0])
            raise GraphError(
                f"adjacency: negative weight {float(coo.data[k])} at "
                f"({int(coo.row[k])}, {int(coo.col[k])}) in graph '{name}'"
            )
        loops = (coo.row == coo.col) & (coo.data != 0)
        if loops.any():
            k = int(np.flatnonzero(loops)[0])
            raise GraphError(
                f"adjacency: self loop of weight {float(coo.data[k])} at vehicle "
                f"{int(coo.row[k])} in graph '{name}' (the diagonal must be zero)"
            )
        matrix.eliminate_zeros()
        matrix.indices = matrix.indices.astype(np.int64, copy=False)
        matrix.indptr = matrix.indptr.astype(np.int64, copy=False)
        object.__setattr__(self, "adjacency", matrix)
        object.__setattr__(self, "name", name)

    @cached_property
    def n(self) -> int:
        """Number of vehicles ``N``."""
        return int(self.adjacency.shape[0])

    @property
    def num_edges(self) -> int:
        """Number of edges ``E`` (stored non-zero weights)."""
        return int(self.adjacency.nnz)

    @cached_property
    def rows(self) -> IntArray:
        """Receiving vehicle of each edge, shape ``(E,)``, CSR order."""
        counts = np.diff(self.adjacency.indptr)
        return np.repeat(np.arange(self.n, dtype=np.int64), counts)

    @cached_property
    def cols(self) -> IntArray:
        """Sending (influencing) vehicle of each edge, shape ``(E,)``, CSR order."""
        return np.asarray(self.adjacency.indices, dtype=np.int64)

    @cached_property
    def weights(self) -> FloatArray:
        """Weight of each edge, shape ``(E,)``, CSR order."""
        return np.asarray(self.adjacency.data, dtype=np.float64)

    @cached_property
    def degree(self) -> FloatArray:
        """Weighted in-degree ``W 1``, shape ``(N,)``."""
        return np.bincount(self.rows, weights=self.weights, minlength=self.n).astype(np.float64)

    @cached_property
    def laplacian(self) -> sparse.csr_array:
        """Graph Laplacian ``L = diag(W 1) - W`` as a CSR array."""
        lap = sparse.diags_array(self.degree, format="csr") - self.adjacency
        lap = sparse.csr_array(lap)
        lap.sort_indices()
        return lap

    def reachable_from(self, root: int | None = None) -> npt.NDArray[np.bool_]:
        """Vehicles reachable from ``root`` along influence edges ``j -> i`` (``W[i, j] > 0``).

        Parameters
        ----------
        root
            A vehicle; ``None``: every vehicle of :attr:`roots`.

        Returns
        -------
        ndarray of bool, shape ``(N,)``
            ``True`` for every vehicle that ``root`` (directly or indirectly) influences,
            including ``root`` itself.
        """
        mask = np.zeros(self.n, dtype=bool)
        transposed = self.adjacency.T.tocsr()
        for r in (self.roots if root is None else (root,)):
            if not 0 <= int(r) < self.n:
                raise GraphError(f"{self.name}: root vehicle {r} out of range 0..{self.n - 1}")
            order = csgraph.breadth_first_order(
                transposed, int(r), directed=True, return_predecessors=False
            )
            mask[order] = True
        return mask

    def check_spanning_tree(self, label: str = "L", root: int | None = None) -> None:
        """Raise :class:`GraphError` unless the graph has a directed spanning tree at ``root``
        (``None``: a spanning forest rooted at :attr:`roots`, one tree per platoon).

        This is the connectivity assumption of the paper (Prop. 1 and Example 1): every
        vehicle is reachable from ``root`` (the leader, vehicle 0, by default).
        """
        unreachable = np.flatnonzero(~self.reachable_from(root))
        if unreachable.size:
            roots = self.roots if root is None else (int(root),)
            if roots == (0,):
                where = "the leader (vehicle 0)"
            elif len(roots) == 1:
                where = f"vehicle {roots[0]}"
            else:
                where = f"the platoon leaders (vehicles {_format_vehicles(roots)})"
            raise GraphError(
                f"{label} ({self.name}): no directed spanning tree rooted at {where}; "
                f"unreachable vehicles: {_format_vehicles(unreachable)}"
            )

    def __repr__(self) -> str:
        return f"Graph(name={self.name!r}, n={self.n}, edges={self.num_edges})"


def _from_triplets(
    n: int,
    rows: Sequence[int] | IntArray,
    cols: Sequence[int] | IntArray,
    data: Sequence[float] | FloatArray,
    name: str,
) -> Graph:
    matrix = sparse.coo_array(
        (
            np.asarray(data, dtype=np.float64),
            (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)),
        ),
        shape=(n, n),
    )
    return Graph(sparse.csr_array(matrix), name=name)


def predecessor_following(n: int, weight: float = 1.0) -> Graph:
    """Directed path ``0 <- 1 <- ... <- N-1``: vehicle ``i >= 1`` listens to ``i - 1``.

    With unit weight its Laplacian is the paper's ``L_path`` (Sec. V-A): first row zero (the
    leader follows its own profile), ``(L_path x)_i = x_i - x_{i-1}``.
    """
    n = _vehicle_count(n, "predecessor-following")
    weight = _positive_weight(weight, "weight", "predecessor-following")
    i = np.arange(1, n)
    return _from_triplets(n, i, i - 1, np.full(n - 1, weight), "predecessor-following")


def bidirectional_path(n: int, forward: float = 1.0, backward: float = 1.0) -> Graph:
    """Path where vehicle ``i >= 1`` listens to ``i - 1`` (``forward``) and ``i + 1``.

    The edge ``i <- i + 1`` carries ``backward``.

    The leader's row is zero: vehicle 0 is driven by its own profile.
    """
    n = _vehicle_count(n, "bidirectional-path")
    forward = _positive_weight(forward, "forward weight", "bidirectional-path")
    backward = _positive_weight(backward, "backward weight", "bidirectional-path")
    fwd = np.arange(1, n)
    bwd = np.arange(1, n - 1)
    rows = np.concatenate([fwd, bwd])
    cols = np.concatenate([fwd - 1, bwd + 1])
    data = np.concatenate([np.full(fwd.size, forward), np.full(bwd.size, backward)])
    return _from_triplets(n, rows, cols, data, "bidirectional-path")


def lookahead(n: int, r: int, weights: Sequence[float] | FloatArray | None = None) -> Graph:
    """Vehicle ``i`` listens to its ``r`` predecessors ``i-1, ..., i-r`` (those that exist).

    Parameters
    ----------
    weights
        Length-``r`` weights; ``weights[k-1]`` is the weight on the ``k``-th predecessor.
        Defaults to ones.
    """
    who = f"lookahead-{r}"
    n = _vehicle_count(n, who)
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 1:
        raise GraphError(f"lookahead: r must be an integer >= 1, got {r!r}")
    w = np.ones(r) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if w.shape != (r,):
        raise GraphError(f"{who}: weights must have length r = {r}, got {w.size}")
    for value in w:
        _positive_weight(value, "weights", who)
    receiver, lag = np.meshgrid(np.arange(n), np.arange(1, r + 1), indexing="ij")
    keep = receiver - lag >= 0
    return _from_triplets(n, receiver[keep], (receiver - lag)[keep], w[lag[keep] - 1], who)


def leader_predecessor(
    n: int, leader_weight: float = 1.0, predecessor_weight: float = 1.0
) -> Graph:
    """Vehicle ``i >= 1`` listens to its predecessor and to the leader (vehicle 0).

    For vehicle 1 the predecessor *is* the leader, so its single edge ``1 <- 0`` carries
    ``leader_weight + predecessor_weight``.
    """
    who = "leader-predecessor"
    n = _vehicle_count(n, who)
    leader_weight = _positive_weight(leader_weight, "leader weight", who)
    predecessor_weight = _positive_weight(predecessor_weight, "predecessor weight", who)
    pred = np.arange(1, n)
    lead = np.arange(1, n)
    rows = np.concatenate([pred, lead])
    cols = np.concatenate([pred - 1, np.zeros(lead.size, dtype=np.int64)])
    data = np.concatenate(
        [np.full(pred.size, predecessor_weight), np.full(lead.size, leader_weight)]
    )
    return _from_triplets(n, rows, cols, data, who)  # duplicates (1, 0) are summed


def from_adjacency(matrix: Any, name: str = "custom") -> Graph:
    """Graph from a dense or sparse ``N x N`` adjacency matrix.

    ``W[i, j] > 0`` means vehicle ``i`` listens to vehicle ``j``.
    """
    if sparse.issparse(matrix):
        return Graph(sparse.csr_array(matrix), name=name)
    dense = np.asarray(matrix, dtype=np.float64)
    if dense.ndim != 2:
        raise GraphError(f"adjacency ({name}): must be a 2-D matrix, got shape {dense.shape}")
    return Graph(sparse.csr_array(dense), name=name)


def from_edges(n: int, edges: Iterable[tuple[int, int, float]], name: str = "custom") -> Graph:
    """Graph from edges ``(i, j, w)``: vehicle ``i`` listens to vehicle ``j`` with weight ``w``.

    Duplicate ``(i, j)`` pairs are refused (they are almost always a typo).
    """
    n = _vehicle_count(n, name)
    triplets = [tuple(edge) for edge in edges]
    for edge in triplets:
        if len(edge) != 3:
            raise GraphError(f"edges ({name}): each edge must be (i, j, w), got {edge!r}")
    if not triplets:
        return Graph(sparse.csr_array((n, n), dtype=np.float64), name=name)
    rows = np.array([e[0] for e in triplets])
    cols = np.array([e[1] for e in triplets])
    data = np.array([e[2] for e in triplets], dtype=np.float64)
    for arr in (rows, cols):
        if not np.issubdtype(arr.dtype, np.integer):
            raise GraphError(f"edges ({name}): vehicle indices must be integers")
        out = (arr < 0) | (arr >= n)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            raise GraphError(
                f"edges ({name}): edge {triplets[k]!r} refers to a vehicle outside 0..{n - 1}"
            )
    pairs = rows * n + cols
    uniq, counts = np.unique(pairs, return_counts=True)
    if (counts > 1).any():
        dup = int(uniq[np.flatnonzero(counts > 1)[0]])
        raise GraphError(f"edges ({name}): duplicate edge ({dup // n}, {dup % n})")
    return _from_triplets(n, rows, cols, data, name)


#: Topologies :func:`from_chains` builds within each platoon.
CHAIN_TOPOLOGIES = ("predecessor", "bidirectional", "lookahead", "leader-predecessor")


def from_chains(
    n: int,
    chains: Sequence[Sequence[int]],
    topology: str = "predecessor",
    lookahead_r: int = 2,
    leader_weight: float = 1.0,
) -> Graph:
    """The graph of several platoons over ``n`` vehicles: within each chain (a platoon's
    vehicles, its leader first, each following the one before it) the edges of
    ``topology`` (:func:`predecessor_following`, :func:`bidirectional_path`,
    :func:`lookahead`, :func:`leader_predecessor` on the chain's own order), none between
    chains (an empty chain, a platoon merged into another, has none); vehicles in no chain
    have no edges.

    Its Laplacian is the block-diagonal ``P^T diag(L_1, ..., L_m) P`` of the chains' own
    Laplacians (``P`` the permutation to chain order), the time-varying Laplacian of a
    platoon whose membership changes (paper Sec. II: ``L(t)``); its :attr:`Graph.roots` are
    the chains' leaders and the vehicles in no chain.
    """
    n = _vehicle_count(n, "from-chains")
    builders = {
        "predecessor": predecessor_following,
        "bidirectional": bidirectional_path,
        "lookahead": lambda m: lookahead(m, min(lookahead_r, max(m - 1, 1))),
        "leader-predecessor": lambda m: leader_predecessor(m, leader_weight=leader_weight),
    }
    if topology not in builders:
        raise GraphError(f"from-chains: topology {topology!r} is not one of "
                         f"{', '.join(CHAIN_TOPOLOGIES)}")
    rows, cols, data = [], [], []
    seen = np.zeros(n, dtype=bool)
    roots = []
    for chain in chains:
        idx = np.asarray(chain, dtype=np.int64)
        if idx.size == 0:  # a platoon that has merged into another
            continue
        if (idx < 0).any() or (idx >= n).any() or seen[idx].any() \
                or np.unique(idx).size != idx.size:
            raise GraphError(f"from-chains: chain {idx.tolist()!r} repeats a vehicle or "
                             f"names one outside 0..{n - 1}")
        seen[idx] = True
        roots.append(int(idx[0]))
        if idx.size == 1:
            continue
        local = builders[topology](idx.size)
        rows.append(idx[local.rows])
        cols.append(idx[local.cols])
        data.append(local.weights)
    roots += [int(i) for i in np.flatnonzero(~seen)]
    if rows:
        matrix = sparse.coo_array(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    else:
        matrix = sparse.coo_array((n, n), dtype=np.float64)
    return Graph(sparse.csr_array(matrix), name=f"{topology} over {len(chains)} platoon(s)",
                 roots=tuple(sorted(roots)))
