"""The ACC map against theory: Rajamani's ACC with a first-order lag is strictly L2 string
stable iff h >= 2 tau.  The empirical strict verdict of every point farther than one grid
cell from the line h = 2 tau is the theory's (so it flips within one cell of the line,
everywhere along it), and the analytic verdict of the map is the theory's exactly.

The default suite checks a coarse grid through the batched plant itself; ``pytest -m
extended`` runs the shipped 20 x 20 map (README) through ``platoon map``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from platoon.batch import run_batch
from platoon.config import load_experiment

REPO = Path(__file__).resolve().parents[2]
ACC = REPO / "sumo_scenarios" / "experiments" / "map-acc-headway-lag.toml"


def cell_distance(h, tau, dh, dtau):
    """Distance from (h, tau) to the line h = 2 tau measured in cells: the point and the
    line in coordinates (h / dh, tau / dtau)."""
    p = np.stack([np.asarray(h) / dh, np.asarray(tau) / dtau], axis=-1)
    d = np.array([2 * dtau / dh, 1.0])  # direction of the line in cell coordinates
    d /= np.linalg.norm(d)
    along = p @ d
    return np.linalg.norm(p - along[..., None] * d, axis=-1)


def check_flip(h, tau, stable, dh, dtau):
    """Every point more than one cell from h = 2 tau has theory's verdict; on both sides of
    the line such points exist along its whole length."""
    h, tau, stable = map(np.asarray, (h, tau, stable))
    far = cell_distance(h, tau, dh, dtau) > 1.0
    theory = h >= 2 * tau - 1e-12
    wrong = far & (stable != theory)
    assert not wrong.any(), list(zip(h[wrong], tau[wrong], stable[wrong], strict=True))
    for t in np.unique(tau):  # every row that the line crosses decides on both sides
        row = tau == t
        if 2 * t > h.min() + dh and 2 * t < h.max() - dh:
            assert (far & row & theory).any() and (far & row & ~theory).any(), t


def test_cell_distance_is_the_distance_in_cells():
    # dh = 0.1, dtau = 0.05: the line is the diagonal of the cells
    assert cell_distance(0.9, 0.5, 0.1, 0.05) == pytest.approx(1 / np.sqrt(2))
    assert cell_distance(1.0, 0.5, 0.1, 0.05) == pytest.approx(0.0, abs=1e-12)
    assert cell_distance(0.8, 0.5, 0.1, 0.05) == pytest.approx(np.sqrt(2))


def test_acc_strict_verdict_flips_within_a_cell_of_h_2tau_coarse():
    """7 x 6 points, 60 s: the batched plant's empirical verdicts against h >= 2 tau."""
    hs = np.linspace(0.2, 1.4, 7)
    taus = np.linspace(0.1, 0.6, 6)
    pts = [(h, t) for t in taus for h in hs]
    exps = [load_experiment(ACC, {"duration_s": 60.0, "platoon": {"headway_s": float(h)},
                                  "actuation": {"lag_s": float(t)}}) for h, t in pts]
    got = run_batch(exps)
    assert all(r.status == "ok" for r in got)
    stable = [r.metrics.string_stability.strict_l2 for r in got]
    h, tau = np.array(pts).T
    check_flip(h, tau, stable, hs[1] - hs[0], taus[1] - taus[0])


@pytest.mark.extended
def test_the_shipped_acc_map_flips_within_a_cell_of_h_2tau(tmp_path):
    from platoon.maps import parse_axis, run_map

    x = parse_axis("platoon.headway_s=0.1:2.0:20", "--x")
    y = parse_axis("actuation.lag_s=0.05:1.0:20", "--y")
    res = run_map(ACC, x, y, tmp_path / "map", workers=2).results
    assert (res["status"] == "ok").all() and len(res) == 400
    check_flip(res["platoon.headway_s"], res["actuation.lag_s"],
               res["metrics.string_stability.strict_l2"].astype(bool), 0.1, 0.05)
    ana = res[res["analytic.string_stable"].notna()]
    assert len(ana) > 300
    theory = ana["platoon.headway_s"] >= 2 * ana["actuation.lag_s"] - 1e-12
    assert (ana["analytic.string_stable"].astype(bool) == theory).all()
    # the report lists every disagreement, all within one cell of the analytic boundary
    bad = res[res["map.agree"] == False]  # noqa: E712
    assert len(bad) and (cell_distance(bad["platoon.headway_s"], bad["actuation.lag_s"],
                                       0.1, 0.05) <= 1.0).all()
    html = (tmp_path / "map" / "report.html").read_text()
    assert f"disagree at {len(bad)} of the" in html
    assert "all within one cell of the analytic boundary" in html
    assert pd.api.types.is_bool_dtype(res["map.agree"])
