"""Drafting: the drag ratios the model gives at its sources' measured gaps and positions,
against the published figures; the fits re-derived from the published numbers; the model's
structure (monotone in the gap, position through the neighbours, off = today's drag)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoon import drafting as dr
from platoon.config import experiment_from_dict
from platoon.energy import Fleet
from platoon.errors import InputError

#: Cerutti, Cafiero & Iuso (2021), two van models: drag reductions at d = 0.5 L (front,
#: rear) and the average reduction at d = 3 L.
CERUTTI_05L = (0.30, 0.43)
CERUTTI_AVG_05L = 0.365
CERUTTI_AVG_3L = 0.20
#: NACFE (2016): 40-50 ft, fuel saved by the lead and the following truck.
NACFE_GAP_FT = (40.0, 50.0)
NACFE_LEAD, NACFE_FOLLOW = 0.04, 0.10
#: Nuszkowski et al. (2017): a 10.7 m box truck trailing at 3.1 / 4.7 / 6.3 lengths, 28 m/s:
#: fuel economy gained [%] (low, high).
NUSZKOWSKI_L_M = 10.7
NUSZKOWSKI_SPEED_MPS = 28.0
NUSZKOWSKI = {3.1: (7.4, 8.0), 4.7: (8.2, 9.0), 6.3: (6.5, 7.7)}


def fuel_saving(economy_gain_pct: float) -> float:
    """Less fuel per distance for a fuel economy (distance per fuel) gained."""
    return 1.0 - 1.0 / (1.0 + economy_gain_pct / 100.0)


def pair(model: dr.Drafting, gap_m: float, length_m: float) -> np.ndarray:
    """(front, rear) ratios of a two-vehicle platoon at ``gap_m``."""
    inf = np.inf
    return model.ratios(np.array([inf, gap_m]), np.array([gap_m, inf]),
                        np.array([length_m, length_m]))


def test_cerutti_preset_gives_the_published_van_figures():
    m = dr.PRESETS["cerutti2021"]
    for length in (4.2, 5.0, 6.0):  # d/L: any van length gives the same ratios
        front, rear = pair(m, 0.5 * length, length)
        assert front == pytest.approx(1 - CERUTTI_05L[0], abs=1e-12)
        assert rear == pytest.approx(1 - CERUTTI_05L[1], abs=1e-12)
        assert 1 - (front + rear) / 2 == pytest.approx(CERUTTI_AVG_05L, abs=1e-12)
        front3, rear3 = pair(m, 3 * length, length)
        assert 1 - (front3 + rear3) / 2 == pytest.approx(CERUTTI_AVG_3L, abs=1e-12)


def test_cerutti_exponent_from_the_published_averages():
    assert dr.CERUTTI_P == pytest.approx(math.log(CERUTTI_AVG_05L / CERUTTI_AVG_3L)
                                         / math.log(3 / 0.5), rel=1e-12)


def fuel_points() -> tuple[np.ndarray, np.ndarray]:
    """(gap [m], following truck's fuel saving) of NACFE and Nuszkowski (mid-ranges)."""
    gaps = [np.mean(NACFE_GAP_FT) * 0.3048]
    saving = [NACFE_FOLLOW]
    for k, (lo, hi) in NUSZKOWSKI.items():
        gaps.append(k * NUSZKOWSKI_L_M)
        saving.append((fuel_saving(lo) + fuel_saving(hi)) / 2)
    return np.array(gaps), np.array(saving)


def test_truck_exponent_is_the_least_squares_fit_of_the_published_savings():
    gaps, saving = fuel_points()
    slope = np.polyfit(np.log(gaps), np.log(saving), 1)[0]
    assert dr.TRUCK_P == pytest.approx(-slope, abs=5e-5)
    assert dr.NACFE_GAP_M == pytest.approx(45 * 0.3048)


def truck_fleet(n: int) -> Fleet:
    exp = experiment_from_dict({"name": "t", "platoon": {"size": n, "vehicle_class": "truck"}})
    return Fleet.from_experiment(exp)


def cruise_fuel(fleet: Fleet, v: float, gap_m: float, drafting: bool = True) -> np.ndarray:
    """Fuel power of every member at constant speed ``v`` and equal gaps (road load of
    platoon.energy, one 0.1 s step)."""
    n = fleet.n
    gaps = np.full(n, gap_m)
    gaps[0] = np.nan
    ratio = fleet.drag_ratio(gaps) if drafting else np.ones(n)
    wheel = fleet.wheel_energy(np.full(n, v), np.zeros(n), 0.1, ratio)
    return fleet.store_power(wheel / 0.1)


def test_truck_preset_makes_the_builtin_truck_save_what_nacfe_measured():
    """At NACFE's following distance the built-in truck at 28 m/s saves 4 % (lead) and 10 %
    (following) of its fuel: the drag savings of the preset, through the whole energy
    pipeline (drafting ratio, road load, Willans fuel map)."""
    f = truck_fleet(2)
    with_ = cruise_fuel(f, NUSZKOWSKI_SPEED_MPS, dr.NACFE_GAP_M)
    alone = cruise_fuel(f, NUSZKOWSKI_SPEED_MPS, dr.NACFE_GAP_M, drafting=False)
    saving = 1 - with_ / alone
    assert saving[0] == pytest.approx(NACFE_LEAD, abs=2e-4)
    assert saving[1] == pytest.approx(NACFE_FOLLOW, abs=2e-4)
    # and the fuel saving is the stated multiple of the drag saving, 0.5630
    ratio = f.drag_ratio(np.array([np.nan, dr.NACFE_GAP_M]))
    np.testing.assert_allclose(saving / (1 - ratio), 0.5630, atol=1e-4)


@pytest.mark.parametrize("lengths", list(NUSZKOWSKI))
def test_truck_preset_against_nuszkowski(lengths):
    """The following truck's fuel saving at Nuszkowski's gaps: within 0.8 percentage points
    of the published range (8.2 %, 7.4 %, 6.9 % against 6.9-7.4 %, 7.6-8.3 %, 6.1-7.1 %: a
    monotone fit cannot pass through ranges that rise and fall)."""
    f = truck_fleet(2)
    gap = lengths * NUSZKOWSKI_L_M
    saving = 1 - cruise_fuel(f, NUSZKOWSKI_SPEED_MPS, gap) / \
        cruise_fuel(f, NUSZKOWSKI_SPEED_MPS, gap, drafting=False)
    lo, hi = (fuel_saving(v) for v in NUSZKOWSKI[lengths])
    assert lo - 0.008 <= saving[1] <= hi + 0.008


def test_four_van_platoon_average_against_zabat():
    """Zabat et al. (1994) measured 0.62 for four minivans at 0.5 L; the van preset (a
    different body) gives the 0.52 stated in its docstring: interior members gain both."""
    m = dr.PRESETS["cerutti2021"]
    gaps = np.full(4, 2.5)
    ahead = gaps.copy()
    ahead[0] = np.inf
    behind = np.r_[gaps[1:], np.inf]
    r = m.ratios(ahead, behind, np.full(4, 5.0))
    np.testing.assert_allclose(r, [0.70, 0.57 * 0.70, 0.57 * 0.70, 0.57], atol=1e-12)
    assert r.mean() == pytest.approx(0.52, abs=0.005)


@pytest.mark.parametrize("name", ["cerutti2021", "nacfe2016"])
def test_presets_are_monotone_in_the_gap_and_at_most_one(name):
    m = dr.PRESETS[name]
    g = np.linspace(0.0, 200.0, 2001)
    for curve in (m.ahead, m.behind):
        r = curve.ratio(g if curve.unit == "m" else g / 5.0)
        assert np.all(np.diff(r) >= -1e-15) and np.all((r > 0) & (r <= 1))
        assert curve.ratio(np.array([np.nan, np.inf])).tolist() == [1.0, 1.0]


def test_fleet_ratio_uses_each_members_neighbours():
    """Leader: only the gain from behind; tail: only from ahead; a gap far beyond any
    interaction with a table gives 1; a class with drafting off keeps 1."""
    exp = experiment_from_dict({
        "name": "mix", "platoon": {"size": 4, "vehicle_class": ["van", "van", "plain", "van"]},
        "vehicles": {"van": {"base": "car", "drafting": "table",
                             "drafting_table": {"gap_m": [2.0, 10.0, 30.0],
                                                "ahead_ratio": [0.6, 0.8, 1.0],
                                                "behind_ratio": [0.9, 0.95, 1.0]}},
                     "plain": {"base": "car", "drafting": "off"}}})
    f = Fleet.from_experiment(exp)
    gap = np.array([np.nan, 6.0, 1.0, 50.0])
    r = f.drag_ratio(gap)
    # van 0: behind gap 6 m -> 0.925; van 1: ahead 6 m -> 0.7, behind 1 m -> 0.9
    np.testing.assert_allclose(r, [0.925, 0.7 * 0.9, 1.0, 1.0], atol=1e-12)
    off = experiment_from_dict({"name": "off", "platoon": {"size": 4, "vehicle_class": "car"},
                                "energy": {"drafting": False}})
    np.testing.assert_array_equal(Fleet.from_experiment(off).drag_ratio(gap), 1.0)


def test_table_validation_names_the_fault():
    with pytest.raises(InputError, match="not monotone in the gap"):
        dr.table_curve((1.0, 2.0, 3.0), (0.5, 0.4, 1.0), "m", file="f", field="x")
    with pytest.raises(InputError, match="must end at the gap"):
        dr.table_curve((1.0, 2.0), (0.5, 0.8), "m", file="f", field="x")
    t = dr.table_curve((1.0, 2.0), (0.5, 1.0), "length", file="f", field="x")
    np.testing.assert_allclose(t.ratio(np.array([0.0, 1.5, 9.0])), [0.5, 0.75, 1.0])
