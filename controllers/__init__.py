"""Consensus controllers for vehicle platoons: graphs, first-order operators, protocols.

Pure mathematics (numpy + scipy), no simulator. The theory is Hansson & Tegling,
"Compositional design for time-varying and nonlinear coordination" (``paper/``): operators
``L_k(z, t)`` with exact time derivatives, composed into the compositional law
``u = -L2(v + L1(x, t), t) - d/dt L1(x, t)`` (paper eq. (second-controller)), compared with the
conventional and naive serial laws, and generalised to order ``n`` (paper eq. (statespace)).
"""

from controllers.errors import AssumptionError, ControllerError, GraphError
from controllers.graphs import (
    Graph,
    bidirectional_path,
    from_adjacency,
    from_chains,
    from_edges,
    leader_predecessor,
    lookahead,
    predecessor_following,
)
from controllers.operators import (
    DelayedAbsolute,
    DelayedRelative,
    Gating,
    Linear,
    Operator,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    poisson_arrivals,
)
from controllers.protocols import (
    PROTOCOLS,
    Compositional,
    CompositionalN,
    Conventional,
    IdealLink,
    LagCompensated,
    Link,
    NaiveSerial,
    SecondOrderProtocol,
    check_joint_connectivity,
    sinusoidal_joint_window,
)

__all__ = [
    "PROTOCOLS",
    "AssumptionError",
    "Compositional",
    "CompositionalN",
    "ControllerError",
    "Conventional",
    "DelayedAbsolute",
    "DelayedRelative",
    "Gating",
    "Graph",
    "GraphError",
    "IdealLink",
    "LagCompensated",
    "Linear",
    "Link",
    "NaiveSerial",
    "Operator",
    "Saturated",
    "SecondOrderProtocol",
    "SinusoidalGating",
    "TimeVarying",
    "bidirectional_path",
    "check_joint_connectivity",
    "sinusoidal_joint_window",
    "from_adjacency",
    "from_chains",
    "from_edges",
    "leader_predecessor",
    "lookahead",
    "poisson_arrivals",
    "predecessor_following",
]
