"""Exceptions raised by :mod:`controllers`.

Every message names the operator or graph concerned (``"L1"``, ``"adjacency"``, ...) and the
reason, so a configuration layer can show it to the user unchanged.
"""

from __future__ import annotations

__all__ = ["AssumptionError", "ControllerError", "GraphError"]


class ControllerError(ValueError):
    """Base class of every error raised by :mod:`controllers` (a ``ValueError``)."""


class GraphError(ControllerError):
    """A graph is malformed or lacks the connectivity the paper assumes.

    Raised for negative, non-finite or self-loop weights, non-square adjacency matrices, and
    for a missing directed spanning tree rooted at the leader (also jointly, over a time window,
    for time-varying operators; paper Prop. 3).
    """


class AssumptionError(ControllerError):
    """An operator violates an assumption of the paper where it is used.

    For example a delayed or absolute-feedback operator used as an inner operator
    ``L_k, k < n`` of a compositional protocol (paper Assumption 1 and the appendix
    counterexample), or operators of different sizes.
    """
