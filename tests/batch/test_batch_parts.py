"""The parts of the batched plant on their own: block graphs, batch planning, what cannot be
batched, the per-point random streams."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from batch_helpers import experiment

import controllers as ctl
from controllers.errors import GraphError
from platoon.analysis.growth import _theil_sen
from platoon.batch import batch_key, plan_batches, unsupported
from platoon.batch.plan import record_bytes
from platoon.batch.system import _Draws, block_graph
from platoon.comms import Sensing


def test_block_graph_is_each_points_graph_on_the_diagonal():
    graphs = [ctl.predecessor_following(4), ctl.leader_predecessor(4, leader_weight=2.0)]
    g = block_graph(graphs)
    assert g.n == 8 and list(g.roots) == [0, 4]
    lap = g.laplacian.toarray()
    np.testing.assert_array_equal(lap[:4, :4], graphs[0].laplacian.toarray())
    np.testing.assert_array_equal(lap[4:, 4:], graphs[1].laplacian.toarray())
    assert not lap[:4, 4:].any() and not lap[4:, :4].any()
    g.check_spanning_tree("L1")  # each block is rooted at its own leader


def test_block_graph_without_a_spanning_tree_in_one_block_is_refused():
    broken = ctl.from_edges(4, [(1, 0, 1.0), (3, 2, 1.0), (2, 3, 1.0)])
    g = block_graph([ctl.predecessor_following(4), broken])
    with pytest.raises(GraphError, match=r"unreachable vehicles: 6, 7"):
        g.check_spanning_tree("L1")


def test_loss_draws_are_each_points_own_stream():
    """Blocks of a point's generator are the draws of its run's generator, beacon by beacon."""
    draws = _Draws([7, 9], 5)
    own = [np.random.default_rng(7), np.random.default_rng(9)]
    for k in range(600):  # across the block boundary (256 rows)
        which = np.array([0, 1]) if k % 3 else np.array([1])  # point 0 skips some beacons
        got = draws.next(which)
        for row, b in zip(got, which, strict=True):
            np.testing.assert_array_equal(row, own[b].random(5))


def test_sensor_noise_is_each_points_own_stream():
    from platoon.batch.system import BatchedSensing

    exps = [experiment(seed=4, sensing={"position_noise_m": 0.1, "speed_noise_mps": 0.02}),
            experiment(seed=5, sensing={"speed_noise_mps": 0.3}),
            experiment(seed=6)]
    batched = BatchedSensing(5, exps)
    own = [Sensing(5, e.sensing.position_noise_m, e.sensing.speed_noise_mps, e.seed)
           for e in exps]
    for _ in range(300):
        batched.begin_step()
        for b, s in enumerate(own):
            s.begin_step()
            np.testing.assert_array_equal(batched.dx[5 * b:5 * b + 5], s.dx)
            np.testing.assert_array_equal(batched.dv[5 * b:5 * b + 5], s.dv)


def test_plan_batches_groups_by_structure_bounds_memory_and_balances_workers():
    a = [experiment(controller={"L1": {"gain": g}}) for g in (0.5, 1.0, 2.0, 3.0, 4.0)]
    b = [experiment(platoon={"size": 6})]
    exps = a + b
    assert batch_key(a[0]) == batch_key(a[4]) != batch_key(b[0])
    assert sorted(map(sorted, plan_batches(exps, 1))) == [[0, 1, 2, 3, 4], [5]]
    # two workers: the five points of one structure in two batches
    assert sorted(len(m) for m in plan_batches(exps, 2)) == [1, 2, 3]
    per = record_bytes(a[0], positions=False)
    assert per == 240 * 5 * 32
    small = plan_batches(a, 1, budget_bytes=2 * per)
    assert all(len(m) <= 2 for m in small) and sorted(i for m in small for i in m) == [0, 1, 2,
                                                                                       3, 4]


@pytest.mark.parametrize(("over", "why"), [
    ({"plant": "sumo"}, "plant = 'sumo'"),
    ({"controller": {"L2": {"kind": "delayed", "delay_s": 0.1}}}, "controller.L2.kind"),
    ({"controller": {"L1": {"kind": "time-varying"}}}, "controller.L1.kind"),
    # the per-link channels and the fallback layer of [comms] (issue 22) run on their own
    ({"comms": {"enabled": True, "channel": {
        "models": ["bernoulli", "outages"], "outages": [{"start_s": 1.0, "end_s": 2.0}]}}},
     "comms.channel.models"),
    ({"comms": {"enabled": True, "beacon_interval_s": 0.1},
      "controller": {"fallback": {"mode": "acc", "max_age_s": 0.5, "recover_after_s": 1.0,
                                  "headway_s": 0.4, "standstill_m": 2.0}}},
     "controller.fallback"),
])
def test_what_the_batch_does_not_model_runs_on_its_own(over, why):
    assert why in unsupported(experiment(**over))


@pytest.mark.parametrize("over", [
    {"comms": {"beacon_acceleration": "measured"}},
    {"controller": {"protocol": "path-cacc", "path_cacc": {"use_prediction": True}}},
])
def test_what_a_batch_shares_is_in_its_key(over):
    """Which packet field laws read as the acceleration and PATH's prediction switch the
    law's reads as a whole: points differing in them go in separate batches."""
    base = {"controller": {"protocol": over["controller"]["protocol"]}} \
        if "controller" in over else {}
    assert batch_key(experiment(**base)) != batch_key(experiment(**over))


def test_a_field_the_batch_does_not_know_set_away_from_its_default_is_refused(monkeypatch):
    """A feature added later (here: pretending ``comms.delay_s`` were unknown) must not be
    silently ignored by the batch."""
    import platoon.batch.plan as plan

    monkeypatch.setattr(plan, "MODELLED", plan.MODELLED - {"comms.delay_s"})
    assert plan.unsupported(experiment()) is None  # at its default
    assert "comms.delay_s = 0.1" in plan.unsupported(experiment(comms={"delay_s": 0.1}))


def test_theil_sen_slope_is_scipys_bit_for_bit():
    rng = np.random.default_rng(1)
    for m in (3, 4, 9, 30, 200):
        for _ in range(20):
            x = np.log(np.arange(1, m + 1.0)) if rng.random() < 0.5 else np.arange(1, m + 1.0)
            y = rng.normal(size=m) * rng.choice([1e-3, 1.0, 1e3])
            assert _theil_sen(x, y)[0] == float(scipy.stats.theilslopes(y, x).slope)


def test_a_point_whose_law_refuses_it_is_invalid_and_the_others_run():
    from platoon.batch import run_batch

    edges = [[1, 0, 1.0], [2, 1, 1.0], [3, 2, 1.0]]  # vehicle 4 listens to nobody
    exps = [experiment(controller={"topology": "custom", "edges": edges}),
            experiment(controller={"topology": "predecessor", "edges": edges})]
    assert batch_key(exps[0]) == batch_key(exps[1])
    bad, good = run_batch(exps)
    assert bad.status == "invalid" and bad.metrics is None
    assert "controller" in bad.reason and "spanning tree" in bad.reason
    assert good.status == "ok" and good.metrics.string_stability.strict_l2 is not None
