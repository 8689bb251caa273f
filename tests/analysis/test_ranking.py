"""The ranking's rule (``platoon.analysis.ranking``): a winner only where the numbers separate
the controllers, ties and insufficient evidence said so, not-comparable and failed runs kept
out, the spread over seeds, and a headline of at most 300 characters."""

from __future__ import annotations

import copy

import pytest

from platoon.analysis import ranking as rk


def record(min_gap=10.0, rms=1.0, collisions=0, status="ok", complete=True, ttc=5.0,
           tet=0.0, peak_u=1.0, jerk=0.5):
    return {
        "status": status,
        "outcome": {"complete": complete, "text": "Ended at 12 s: collision.", "ended_s": 12.0},
        "safety": {"collisions": collisions, "min_gap_m": min_gap, "min_ttc_s": ttc,
                   "time_exposed_ttc_s": tet},
        "comfort": {"max_abs_command_mps2": peak_u, "rms_jerk_mps3": jerk},
        "amplification": {"spacing": {"rms_head_to_tail": rms, "h1_head_to_tail": None},
                          "speed": {"rms_head_to_tail": rms / 2}},
    }


def test_a_winner_is_named_only_where_the_numbers_separate():
    r = rk.rank([rk.Entry("a", [record(min_gap=10.0, rms=1.0)]),
                 rk.Entry("b", [record(min_gap=10.3, rms=2.0)]),
                 rk.Entry("c", [record(min_gap=6.0, rms=1.02)])])
    # 10.3 against 10.0: within 5 %: no winner, the two named
    assert r.leaders["min_gap_m"] == ["b", "a"]
    assert r.verdicts["min_gap_m"][0] == "insufficient evidence"
    assert r.winners["min_gap_m"] is None
    # 1.0 against 1.02: within the 0.02 resolution; b at 2.0 is out
    assert r.leaders["rms_gain_spacing"] == ["a", "c"]
    assert r.safest == ["b", "a"]  # the collisions tie, min gap keeps b and a, TTC ties
    text = rk.headline(r, "t")
    assert "safest: b or a, insufficient evidence between them" in text
    assert len(text) <= 300


def test_identical_runs_tie_and_win_together():
    same = record(min_gap=9.29, rms=2.773)
    r = rk.rank([rk.Entry("compositional", [same]), rk.Entry("naive", [copy.deepcopy(same)]),
                 rk.Entry("conventional", [record(min_gap=6.82, rms=7.27)])])
    assert r.verdicts["min_gap_m"][0] == "tie: compositional, naive"
    assert r.verdicts["collisions"][0] == "tie: all"
    assert r.safest == ["compositional", "naive"]
    assert "safest compositional = naive (identical: min gap [m] 9.29)" in rk.headline(r)


def test_seeds_separate_only_where_their_ranges_do_not_overlap():
    wide = rk.Entry("a", [record(rms=1.0), record(rms=1.5), record(rms=1.2)])
    other = rk.Entry("b", [record(rms=1.4), record(rms=1.45), record(rms=1.6)])
    r = rk.rank([wide, other])
    assert r.cells["a"]["rms_gain_spacing"] == (1.2, 1.0, 1.5)  # median, min, max
    assert r.leaders["rms_gain_spacing"] == ["a", "b"]  # medians 1.2 vs 1.45, ranges overlap
    narrow = rk.Entry("a", [record(rms=1.0), record(rms=1.1), record(rms=1.2)])
    assert rk.rank([narrow, other]).winners["rms_gain_spacing"] == "a"
    row = rk.table_rows(rk.rank([narrow, other]))[1]
    assert "[1.000–1.200]" in row[5]


def test_not_comparable_and_failed_runs_take_no_winners_place():
    r = rk.rank([rk.Entry("lagless", [record(min_gap=30.0, rms=0.1)], [rk_reason()]),
                 rk.Entry("crashed", [record(min_gap=0.1, rms=0.2, collisions=1,
                                             status="collision", complete=False)]),
                 rk.Entry("fine", [record(min_gap=8.0, rms=1.0)])])
    assert r.winners["min_gap_m"] == "fine"  # the collided run's gap stands, and loses
    # the only amplification figure left is fine's: nobody to be ahead of
    assert r.verdicts["rms_gain_spacing"] == ("–", "only fine has the figure")
    cells = rk.table_rows(r)
    crashed = next(row for row in cells if row[0] == "crashed")
    assert crashed[5] == "– (collided at 12 s)"  # blank, with the reason
    assert crashed[4] == "– (collided at 12 s)"  # exposure over a shorter record: blank
    assert crashed[1] == "1"  # its safety figures stand
    lagless = next(row for row in cells if row[0].startswith("lagless"))
    assert "(not comparable: no actuator lag)" in lagless[0]
    text = rk.headline(r)
    assert "not comparable: lagless (no actuator lag)" in text
    assert "cut short: crashed (collided at 12 s)" in text


def rk_reason() -> str:
    from platoon.fairness import NO_LAG

    return NO_LAG


def test_a_figure_only_one_controller_has_wins_nothing():
    a, b = record(), record()
    a["amplification"]["spacing"]["h1_head_to_tail"] = 3.0
    r = rk.rank([rk.Entry("a", [a]), rk.Entry("b", [b])])
    assert r.winners["h1_gain_spacing"] is None
    assert r.verdicts["h1_gain_spacing"] == ("–", "only a has the figure")


def test_the_headline_stays_within_300_characters():
    names = [f"controller-with-a-long-name-{k}" for k in range(16)]
    entries = [rk.Entry(n, [record(min_gap=10.0, rms=1.0)], [rk_reason()] if k % 2 else [])
               for k, n in enumerate(names)]
    text = rk.headline(rk.rank(entries, "(replayed disturbance)"), "merge-traffic")
    assert len(text) <= rk.HEADLINE_MAX_CHARS and text.endswith(".")
    assert text.count(".") >= 1 and "\n" not in text


@pytest.mark.parametrize("status", ["data-fault", "diverged"])
def test_a_run_that_stopped_on_data_or_divergence_has_no_figures(status):
    r = rk.rank([rk.Entry("x", [record(status=status, complete=False)]),
                 rk.Entry("y", [record()])])
    assert all(v == (None, None, None) for v in r.cells["x"].values())


def test_a_realised_acceleration_is_labelled_and_does_not_compete_with_commands():
    """SUMO's ACC/CACC models expose no command: their peak |u| is the realised
    acceleration (comfort.command_source), which is not a command: labelled, no winner's
    place in that column, every other column as before."""
    sumo = record(peak_u=0.5, min_gap=20.0)
    sumo["comfort"]["command_source"] = "realised"
    law = record(peak_u=2.0)
    law["comfort"]["command_source"] = "law"
    r = rk.rank([rk.Entry("sumo-acc", [sumo]), rk.Entry("acc", [law]),
                 rk.Entry("ploeg-cacc", [record(peak_u=3.0)])])
    assert r.winners["peak_u"] == "acc"
    assert "sumo-acc" not in r.leaders["peak_u"]
    assert r.safest == ["sumo-acc"]  # the safety columns still count it
    rows = {row[0]: row for row in rk.table_rows(r)}
    col = 1 + [c.key for c in rk.COLUMNS].index("peak_u")
    assert rows["sumo-acc"][col] == "0.50 (realised acceleration)"
    assert rows["acc"][col] == "2.00"
