"""Every refused input gives its specific message (pinned here)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from controllers import (
    AssumptionError,
    Compositional,
    CompositionalN,
    ControllerError,
    Conventional,
    DelayedAbsolute,
    DelayedRelative,
    GraphError,
    Linear,
    NaiveSerial,
    Operator,
    Saturated,
    SinusoidalGating,
    TimeVarying,
    check_joint_connectivity,
    from_edges,
    predecessor_following,
)

PATH6 = predecessor_following(6)
BROKEN = from_edges(5, [(1, 0, 1.0), (2, 1, 1.0), (4, 3, 1.0)], name="broken")
GPS = [np.zeros(1)] * 6


class AbsoluteFeedback(Operator):
    """An undelayed absolute operator z -> z (not relative), for the inner-operator check."""

    relative = False

    def value(self, z, t, nbr=None):
        return np.asarray(z, dtype=float)

    def derivative(self, zs, t, order, nbrs=None):
        return np.asarray(zs[order], dtype=float)


def test_error_hierarchy() -> None:
    assert issubclass(ControllerError, ValueError)
    assert issubclass(GraphError, ControllerError)
    assert issubclass(AssumptionError, ControllerError)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, -1.0])
def test_bad_gains_are_refused(bad: float) -> None:
    text = f"{bad}"
    with pytest.raises(ControllerError, match=rf"^L1: gain must be finite and > 0, got {text}$"):
        Linear(PATH6, gain=bad, label="L1")
    with pytest.raises(
        ControllerError,
        match=(
            rf"^Linear: gain must be finite and "
            rf"> 0, got {text}$"
        ),
    ):
        Linear(PATH6, gain=bad)
    with pytest.raises(
        ControllerError,
        match=(
            rf"^Saturated: limit must be finite "
            rf"and > 0, got {text}"
        ),
    ):
        Saturated(Linear(PATH6), bad)
    with pytest.raises(ControllerError, match=rf"^L2: gain must be finite and > 0, got {text}"):
        DelayedRelative(PATH6, gain=bad, delay_s=0.1, label="L2")
    gating = SinusoidalGating.random(6, np.random.default_rng(0))
    with pytest.raises(
        ControllerError,
        match=(
            rf"^TimeVarying: gain must be finite "
            rf"and > 0, got {text}"
        ),
    ):
        TimeVarying(PATH6, gating, gain=bad)


def test_bad_per_vehicle_gains_are_refused() -> None:
    gains = np.ones(6)
    gains[4] = np.nan
    with pytest.raises(
        ControllerError,
        match=(
            r"^Linear: gain must be finite and > 0, "
            r"got nan at vehicle 4$"
        ),
    ):
        Linear(PATH6, gain=gains)
    with pytest.raises(
        ControllerError,
        match=(
            r"gain must be a scalar or have shape "
            r"\(6,\), got shape \(5,\)"
        ),
    ):
        Linear(PATH6, gain=np.ones(5))
    with pytest.raises(
        ControllerError,
        match=(
            r"^DelayedAbsolute: gain must be finite and "
            r">= 0, got -1.0 at vehicle 0"
        ),
    ):
        DelayedAbsolute(np.array([-1.0, 1, 1, 1, 1, 1]), lambda t: 0.0, GPS)
    DelayedAbsolute(np.array([0.0, 1, 1, 1, 1, 1]), lambda t: 0.0, GPS)  # d_0 = 0 is allowed


def test_no_spanning_tree_is_refused() -> None:
    msg = (
        r"^L1 \(broken\): no directed spanning tree rooted at the leader \(vehicle 0\); "
        r"unreachable vehicles: 3, 4$"
    )
    for cls in (Compositional, NaiveSerial):
        with pytest.raises(GraphError, match=msg):
            cls(Linear(BROKEN), Linear(predecessor_following(5)))
    with pytest.raises(GraphError, match=msg.replace("L1", "L_pos")):
        Conventional(Linear(BROKEN), Linear(predecessor_following(5)))
    with pytest.raises(GraphError, match=msg.replace("L1", "L3")):
        CompositionalN([Linear(predecessor_following(5))] * 2 + [Saturated(Linear(BROKEN), 1.0)])


def test_mismatched_sizes_are_refused() -> None:
    with pytest.raises(AssumptionError, match=r"^L2: operator has 5 vehicles but L1 has 6$"):
        Compositional(Linear(PATH6), Linear(predecessor_following(5)))
    with pytest.raises(AssumptionError, match=r"^L_vel: operator has 5 vehicles but L_pos has 6$"):
        Conventional(Linear(PATH6), Linear(predecessor_following(5)))
    with pytest.raises(AssumptionError, match=r"^L3: operator has 7 vehicles but L1 has 6$"):
        CompositionalN([Linear(PATH6), Linear(PATH6), Linear(predecessor_following(7))])
    gating = SinusoidalGating.random(5, np.random.default_rng(0))
    with pytest.raises(
        ControllerError,
        match=r"^TimeVarying: gating has 5 vehicles but graph "
        r"'predecessor-following' has 6$",
    ):
        TimeVarying(PATH6, gating)


def test_delayed_inner_operator_is_refused() -> None:
    msg = (
        r"^L1: a delayed operator \(DelayedRelative\) may only be the outermost operator L2 "
        r"\(the paper's appendix: delayed inner operators break the relative-feedback "
        r"assumption\)$"
    )
    for cls in (Compositional, NaiveSerial):
        with pytest.raises(AssumptionError, match=msg):
            cls(DelayedRelative(PATH6, delay_s=0.1), Linear(PATH6))
    with pytest.raises(
        AssumptionError,
        match=r"^L2: a delayed operator "
        r"\(Saturated\(DelayedRelative\)\) may only be the outermost operator L3",
    ):
        CompositionalN(
            [Linear(PATH6), Saturated(DelayedRelative(PATH6, delay_s=0.1), 1.0), Linear(PATH6)]
        )
    with pytest.raises(AssumptionError, match=r"^L1: a delayed operator \(DelayedAbsolute\)"):
        Compositional(DelayedAbsolute(1.0, lambda t: 0.0, GPS), Linear(PATH6))
    # outermost is fine, and the conventional law composes nothing
    Compositional(Linear(PATH6), DelayedRelative(PATH6, delay_s=0.1))
    Conventional(DelayedRelative(PATH6, delay_s=0.1), Linear(PATH6))


def test_absolute_inner_operator_is_refused_and_outermost_warns() -> None:
    with pytest.raises(
        AssumptionError,
        match=r"^L1: an absolute \(non-relative\) operator "
        r"\(AbsoluteFeedback\) may only be the outermost operator L2 \(paper "
        r"Assumption 1: inner operators must implement relative feedback\)$",
    ):
        Compositional(AbsoluteFeedback(PATH6), Linear(PATH6))
    with pytest.warns(
        UserWarning,
        match=r"^L2: AbsoluteFeedback is absolute feedback; "
        r"Assumption 1 \(relative feedback\) is relaxed",
    ):
        Compositional(Linear(PATH6), AbsoluteFeedback(PATH6))
    with pytest.warns(UserWarning, match=r"^L3: DelayedAbsolute is absolute feedback"):
        CompositionalN([Linear(PATH6), Linear(PATH6), DelayedAbsolute(1.0, lambda t: 0.0, GPS)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Conventional(Linear(PATH6), DelayedAbsolute(1.0, lambda t: 0.0, GPS))


def test_insufficient_smoothness_warns_for_higher_orders() -> None:
    with pytest.warns(
        UserWarning,
        match=r"^L1: Saturated\(Linear\) is only C\^0 but Assumption "
        r"4 asks L1 in C\^1 for order 3",
    ):
        CompositionalN([Saturated(Linear(PATH6), 1.0), Linear(PATH6), Linear(PATH6)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        CompositionalN([Linear(PATH6), Saturated(Linear(PATH6), 1.0), Linear(PATH6)])
        Compositional(Saturated(Linear(PATH6), 1.0), Saturated(Linear(PATH6), 1.0))


def test_bad_protocol_arguments_are_refused() -> None:
    with pytest.raises(
        ControllerError,
        match=(
            r"^offsets: must have shape \(6,\), "
            r"got shape \(5,\)$"
        ),
    ):
        Compositional(Linear(PATH6), Linear(PATH6), offsets=np.zeros(5))
    with pytest.raises(ControllerError, match=r"^offsets: must be finite, got nan at vehicle 2$"):
        Compositional(Linear(PATH6), Linear(PATH6), offsets=[0, 0, np.nan, 0, 0, 0])
    with pytest.raises(
        ControllerError,
        match=(
            r"^accel_limits: lo > hi at vehicle "
            r"0 \(1.0 > -1.0\)$"
        ),
    ):
        Conventional(Linear(PATH6), Linear(PATH6), accel_limits=(1.0, -1.0))
    with pytest.raises(ControllerError, match=r"^L2: expected an Operator, got Graph$"):
        Compositional(Linear(PATH6), PATH6)
    proto = Compositional(Linear(PATH6), Linear(PATH6))
    with pytest.raises(ControllerError, match=r"^x: must have shape \(6,\), got shape \(5,\)$"):
        proto.accel(0.0, np.zeros(5), np.zeros(6))
    with pytest.raises(ControllerError, match=r"states must be \[x, x', \.\.\., x\^\(1\)\]"):
        CompositionalN([Linear(PATH6), Linear(PATH6)]).accel(0.0, [np.zeros(6)])


def test_bad_delays_and_gps_inputs_are_refused() -> None:
    with pytest.raises(ControllerError, match=r"^DelayedRelative: max_delay_s is required"):
        DelayedRelative(PATH6, delay_s=lambda t: 0.1)
    with pytest.raises(
        ControllerError,
        match=(
            r"^DelayedRelative: delay_s must be "
            r"finite and >= 0, got -0.1"
        ),
    ):
        DelayedRelative(PATH6, delay_s=-0.1)
    op = DelayedRelative(PATH6, delay_s=lambda t: 0.7, max_delay_s=0.5, label="L2")
    with pytest.raises(
        ControllerError,
        match=r"^L2: delay at t=1.0 on edge 0 must be in "
        r"\[0, max_delay_s=0.5\], got 0.7$",
    ):
        op.value(np.zeros(6), 1.0)
    op.record(1.0, np.zeros(6))
    with pytest.raises(ControllerError, match=r"^L2: record times must be non-decreasing"):
        op.record(0.5, np.zeros(6))
    with pytest.raises(ControllerError, match=r"arrival times of vehicle 1 must be sorted"):
        DelayedAbsolute(1.0, lambda t: 0.0, [np.zeros(1), np.array([1.0, 0.0])])
    with pytest.raises(ControllerError, match=r"own_state must be 'current' or 'delayed'"):
        DelayedAbsolute(1.0, lambda t: 0.0, GPS, own_state="past")  # type: ignore[arg-type]
    with pytest.raises(
        ControllerError,
        match=r"SinusoidalGating: omega must be finite and "
        r"non-zero, got 0.0 at vehicle 1",
    ):
        SinusoidalGating([1.0, 0.0], [0.0, 0.0])


def test_bad_joint_connectivity_arguments_are_refused() -> None:
    op = TimeVarying(PATH6, SinusoidalGating.random(6, np.random.default_rng(0)))
    with pytest.raises(ControllerError, match=r"^L1: delta must be finite and > 0, got 0.0$"):
        check_joint_connectivity(op, 10.0, 20.0, 0.0)
    with pytest.raises(ControllerError, match=r"^L2: horizon_s \(5.0\) must be at least window_s"):
        check_joint_connectivity(op, 10.0, 5.0, 0.1, label="L2")
    with pytest.raises(ControllerError, match=r"joint connectivity applies to TimeVarying"):
        check_joint_connectivity(Linear(PATH6), 10.0, 20.0, 0.1)  # type: ignore[arg-type]


def test_absolute_operators_only_where_they_make_sense():
    import numpy as np
    import pytest

    from controllers import (
        AssumptionError,
        Conventional,
        DelayedAbsolute,
        Linear,
        NaiveSerial,
        predecessor_following,
    )

    g = predecessor_following(4)
    gps = DelayedAbsolute(1.0, lambda t: 20.0, [np.array([0.0])] * 4)
    with pytest.raises(AssumptionError, match="L_pos: an absolute operator"):
        Conventional(gps, Linear(g))
    with pytest.warns(UserWarning):  # outermost absolute in a composition: allowed, warned
        with pytest.raises(AssumptionError, match="L2: the naive serial law applies L2 to L1"):
            NaiveSerial(Linear(g), gps)
    Conventional(Linear(g), gps)  # absolute velocity feedback: the paper's conventional GPS law


def test_small_gains_keep_time_varying_protocols_admissible():
    import numpy as np

    from controllers import Compositional, SinusoidalGating, TimeVarying, predecessor_following

    g = predecessor_following(6)
    rng = np.random.default_rng(0)
    for gain in (1.0, 0.05, 0.01, 0.001):
        gating = SinusoidalGating.random(6, rng)
        Compositional(TimeVarying(g, gating, gain), TimeVarying(g, gating, gain))
