"""The paper's case-study claims (Hansson & Tegling, Sec. V), asserted at the values the
README states them: the experiments of ``platoon paper CASE`` unchanged (ideal RK4 plant,
step 0.01 s, horizons 300 s / 80 s / 60 s), and the README's numbers.

Each claim is checked so that it can tell the compositional law from the naive serial one
and a converging variant from a diverging one (a relative test alone passes when both
variants break the same way). One run per case, shared by its tests: the three cases take
about 100 s on one core, marked ``slow``.
"""

from __future__ import annotations

import contextlib
import copy
import math

import numpy as np
import pandas as pd
import pytest

from platoon.config import experiment_from_dict
from platoon.paper import VARIANTS, case_metrics, experiment_dict
from platoon.runner import simulate

pytestmark = pytest.mark.slow


def _run_case(case: str, tmp: object) -> dict[str, tuple[pd.DataFrame, dict]]:
    out = {}
    for variant in VARIANTS[case]:
        d = copy.deepcopy(experiment_dict(case, variant))
        assert d["step_s"] == 0.01  # the README's step, not a coarser one
        exp = experiment_from_dict(d)
        guard = (pytest.warns(UserWarning, match="Assumption 1")
                 if variant == "compositional-delayed" else contextlib.nullcontext())
        with guard:
            res = simulate(exp, tmp / variant)  # type: ignore[operator]
        assert res.status == "ok"
        out[variant] = (res.trajectories, case_metrics(res.trajectories))
    return out


@pytest.fixture(scope="module")
def time_varying(tmp_path_factory):
    return _run_case("time-varying", tmp_path_factory.mktemp("paper-tv"))


@pytest.fixture(scope="module")
def saturated(tmp_path_factory):
    return _run_case("saturated", tmp_path_factory.mktemp("paper-sat"))


@pytest.fixture(scope="module")
def gps_delay(tmp_path_factory):
    return _run_case("gps-delay", tmp_path_factory.mktemp("paper-gps"))


def _max_abs_after(traj: pd.DataFrame, t0: float, col: str = "spacing_error_m") -> float:
    g = traj[(traj["time_s"] >= t0 - 1e-9) & (traj["vehicle"] >= 1)]
    return float(g[col].abs().max())


def _speed_disagreement_after(traj: pd.DataFrame, t0: float) -> float:
    wide = traj.pivot(index="time_s", columns="vehicle", values="speed_mps")
    wide = wide[wide.index >= t0 - 1e-9].to_numpy()
    return float(np.abs(wide[:, 1:] - wide[:, :1]).max())


def _peaks(traj: pd.DataFrame) -> np.ndarray:
    g = traj[traj["vehicle"] >= 1].groupby("vehicle")["spacing_error_m"]
    return g.apply(lambda s: s.abs().max()).to_numpy()


def test_time_varying_horizon_and_step_are_the_readme_ones(time_varying):
    traj = time_varying["compositional"][0]
    times = np.sort(traj["time_s"].unique())
    assert times[-1] >= 299.0  # logged every 0.5 s: the last sample is at 299.5 s


def test_time_varying_compositional_reaches_consensus_1e9_after_200s(time_varying):
    """README: "disagreement ~1e-9 m after 200 s" (position and speed)."""
    traj = time_varying["compositional"][0]
    assert _max_abs_after(traj, 200.0) < 5e-9
    assert _speed_disagreement_after(traj, 200.0) < 5e-9
    # and it keeps shrinking: not a bounded oscillation that happens to be small
    assert _max_abs_after(traj, 280.0) < _max_abs_after(traj, 200.0)


def test_time_varying_conventional_grows_without_bound(time_varying):
    """README: "grows without bound (1e9 m at 300 s)", still growing at the end."""
    traj = time_varying["conventional"][0]
    final = time_varying["conventional"][1]["final_position_disagreement_m"]
    assert 10 ** 8.5 <= final < 10 ** 9.5
    windows = [_max_abs_after(traj[traj["time_s"] <= b], a) for a, b in
               ((0, 100), (100, 200), (200, 300))]
    assert windows[0] < windows[1] < windows[2]
    assert windows[2] > 10 * windows[0]


def test_time_varying_naive_transient_four_orders_larger_then_converges(time_varying):
    """README: "a transient four orders of magnitude larger before it converges"."""
    comp = time_varying["compositional"][1]
    naive_traj, naive = time_varying["naive"]
    orders = math.log10(naive["peak_error_m"] / comp["peak_error_m"])
    assert round(orders) == 4
    # converging: the last 50 s are 1e4 times below the peak, and still decreasing
    assert _max_abs_after(naive_traj, 250.0) < 1e-4 * naive["peak_error_m"]
    assert _max_abs_after(naive_traj, 290.0) < _max_abs_after(naive_traj, 250.0)
    # compositional and naive are different laws here (time-varying operators)
    assert naive["peak_error_m"] > 100 * comp["peak_error_m"]


def test_saturated_conventional_tail_peak_is_86m(saturated):
    """README: "the conventional law's peak error grows down the string (86 m at the tail)"."""
    peaks = _peaks(saturated["conventional"][0])
    assert round(float(peaks[-1])) == 86
    assert peaks[-1] == peaks.max()
    # growth down the string: every follower from the fourth on above the one ahead
    assert (np.diff(peaks[3:]) > 0).all()


def test_saturated_compositional_at_most_1m_above_the_initial_error(saturated):
    """README: "the compositional one stays at most 1 m above the initial error at every
    index" (to 1 mm: the tail reaches 3.0007 m from 2 m)."""
    initial = 2.0
    peaks = _peaks(saturated["compositional"][0])
    assert (peaks - initial <= 1.0 + 1e-3).all()
    # and it converges: consensus after 80 s
    assert saturated["compositional"][1]["final_position_disagreement_m"] < 1e-6


def test_saturated_compositional_is_not_the_naive_law(saturated):
    """With saturated operators the compositional term d/dt sat(L1 x) = 1{|L1 x| < 1} L1 v
    differs from the naive L1 v: the two runs must differ (they coincide when the derivative
    ignores its clip indicator)."""
    comp = _peaks(saturated["compositional"][0])
    naive = _peaks(saturated["naive"][0])
    assert np.abs(comp - naive).max() > 0.5
    assert comp[-1] > 2.9 and naive[-1] < 2.5


def test_gps_delay_compositional_converges_1e6(gps_delay):
    """README: "speed disagreement 1e-6 m/s at 60 s"."""
    comp = gps_delay["compositional-delayed"][1]
    assert round(math.log10(comp["final_speed_disagreement_mps"])) == -6


def test_gps_delay_conventional_10x_energy_5x_peak(gps_delay):
    """README: "with 10 times the speed-error energy and 5 times the peak error"."""
    comp = gps_delay["compositional-delayed"][1]
    delayed = gps_delay["conventional-delayed"][1]
    assert round(delayed["speed_error_energy_m2ps"] / comp["speed_error_energy_m2ps"]) == 10
    assert round(delayed["peak_error_m"] / comp["peak_error_m"]) == 5


def test_gps_delay_conventional_oscillates_but_does_not_diverge(gps_delay):
    """The conventional law with the same delays oscillates, bounded: its peak error stays
    within a few times the initial errors (a diverging run reaches 1e4 m)."""
    traj, delayed = gps_delay["conventional-delayed"]
    initial = float(traj[np.isclose(traj["time_s"], 0.0)]["spacing_error_m"].abs().max())
    assert delayed["peak_error_m"] < 20 * initial
    assert delayed["final_position_disagreement_m"] > 0.5  # still oscillating at 60 s
    ideal = gps_delay["conventional-ideal"][1]
    assert ideal["peak_error_m"] < delayed["peak_error_m"]
    assert delayed["speed_error_energy_m2ps"] > 3 * ideal["speed_error_energy_m2ps"]
