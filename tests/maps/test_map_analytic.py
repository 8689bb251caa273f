"""The map's analytic side on its own: internal stability against Routh-Hurwitz, the
boundary search against a known line, the verdict's rules."""

from __future__ import annotations

import numpy as np
import pytest
from map_helpers import write

from platoon.config import load_experiment
from platoon.maps import analytic as an


@pytest.mark.parametrize("k", [0.5, 1.0, 2.0, 4.0])
@pytest.mark.parametrize("tau", [0.0, 0.3, 0.6, 1.2])
def test_compositional_with_lag_is_internally_stable_iff_k_tau_below_2(tmp_path, k, tau):
    """Predecessor following, L1 = L2 = k L: each follower's loop is
    tau s^3 + s^2 + 2 k s + k^2 (Routh: stable iff 2 k > tau k^2, i.e. k tau < 2)."""
    exp = load_experiment(write(tmp_path), {"controller": {"L1": {"gain": k},
                                                           "L2": {"gain": k}},
                                            "actuation": {"lag_s": tau}})
    assert an.internally_stable(exp) is (k * tau < 2)


def test_an_unstable_loop_is_never_string_stable():
    assert an.verdict(0.5, False) is False
    assert an.verdict(1.0, True) is True and an.verdict(1.0 + 1e-6, True) is False
    assert an.verdict(None, True) is None


def test_boundary_finds_a_known_line_to_a_fraction_of_a_cell():
    xs, ys = np.linspace(0.1, 2.0, 8), np.linspace(0.05, 1.0, 7)

    def stable_at(x, y):
        return bool(x >= 2 * y)

    grid = [[stable_at(x, y) for x in xs] for y in ys]
    pts = np.array(an.boundary(xs, ys, stable_at, grid))
    assert len(pts) >= 8
    cell = min(np.diff(xs).min(), 2 * np.diff(ys).min())
    assert np.abs(pts[:, 0] - 2 * pts[:, 1]).max() < cell / 50


def test_boundary_on_log_axes():
    xs, ys = np.geomspace(0.1, 10.0, 9), np.geomspace(0.1, 10.0, 9)
    grid = [[bool(x * y < 1.0) for x in xs] for y in ys]
    pts = np.array(an.boundary(xs, ys, lambda x, y: bool(x * y < 1.0), grid, True, True))
    assert len(pts) and np.abs(np.log(pts[:, 0] * pts[:, 1])).max() < 0.05


