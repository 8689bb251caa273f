"""The README's main-job table and run-directory figures, from the command the README gives
(``platoon compare sumo_scenarios/experiments/highway-sinusoid.toml``: the three paper laws
on SUMO), checked against theory where there is one and as stated where it is a measurement.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from platoon.analysis.frequency import analytic_gamma
from platoon.config import load_experiment, to_dict
from platoon.runner import simulate

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENT = ROOT / "sumo_scenarios" / "experiments" / "highway-sinusoid.toml"
PROTOCOLS = ("compositional", "naive", "conventional")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("highway-sinusoid")
    res = {}
    for p in PROTOCOLS:
        exp = load_experiment(EXPERIMENT, {"controller": {"protocol": p},
                                           "output": {"report": False}})
        res[p] = (simulate(exp, out / p), exp)
    return res


def _table_rows() -> dict[str, list[str]]:
    text = (ROOT / "README.md").read_text()
    rows = {}
    for name in ("compositional", "naive serial", "conventional"):
        m = re.search(rf"^\| {name} +\|(.*)\|$", text, flags=re.M)
        assert m, name
        rows[name] = [c.strip() for c in m.group(1).split("|")]
    return rows


def test_compositional_and_naive_coincide_on_the_lti_loop(runs):
    a = runs["compositional"][0].trajectories
    b = runs["naive"][0].trajectories
    np.testing.assert_allclose(a["spacing_error_m"], b["spacing_error_m"], atol=1e-9)


def test_the_main_table_is_what_the_runs_give(runs):
    rows = _table_rows()
    comp = runs["compositional"][0].metrics
    conv = runs["conventional"][0].metrics
    g = comp["string_stability"]["growth"]
    # compositional: the LTI loop, classified from its analytic structure: |E_i/E_1| at the
    # leader's 0.1 Hz is prod |Gamma_k| = i |s+1|^-(i-1) / 1, peaking at follower 6
    w0 = 2 * np.pi * 0.1
    long = np.abs(analytic_gamma("compositional", 201, np.array([w0])))[1:, 0]
    amp = np.r_[1.0, np.cumprod(long)]
    assert g["basis"] == "analytic" and g["class"] == "bounded"
    assert g["analytic"]["peak_follower"] == int(np.argmax(amp)) + 1 == 6
    emp = g["empirical"]
    cell = rows["compositional"][0]
    assert cell.startswith("bounded (analytic, peak at follower 6")
    assert f"empirical over 7 followers: {emp['class']}, exponent {emp['exponent']:.2f}" in cell
    assert rows["naive serial"][0] == cell
    ss = comp["string_stability"]
    assert rows["compositional"][1] == f"{ss['head_to_tail_ratio_linf']:.1f}"
    assert rows["compositional"][2] == f"{comp['comfort']['max_abs_command_mps2']:.2f} m/s²"
    assert rows["compositional"][3] == f"{100 * comp['comfort']['saturated_time_share']:.0f} %"
    # conventional: saturation acted, so no analytic verdict; empirical over 7 followers
    gc = conv["string_stability"]["growth"]
    assert gc["basis"] == "empirical" and gc["class"] == "geometric"
    assert any("saturated" in w for w in gc["analytic_withheld"])
    assert rows["conventional"][0] == (f"geometric (x{gc['ratio_per_vehicle']:.2f} per vehicle; "
                                       "empirical, 7 followers)")
    cs = conv["string_stability"]
    assert rows["conventional"][1] == f"{cs['head_to_tail_ratio_linf']:.1f}"
    assert rows["conventional"][2] == f"{conv['comfort']['max_abs_command_mps2']:.1f} m/s²"
    assert rows["conventional"][3] == f"{100 * conv['comfort']['saturated_time_share']:.0f} %"
    # geometric, and above the LTI loop's own ratio at 0.1 Hz (|Gamma(j w0)| = 1.354)
    s = 1j * w0
    assert gc["ratio_per_vehicle"] > abs((s + 1) / (s * s + s + 1))


def test_the_readme_lists_the_columns_a_sumo_run_writes(runs):
    text = (ROOT / "README.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `trajectories.parquet`"))
    listed = set(re.findall(r"`([a-z0-9_]+)`", row.replace(", ", "`, `")))
    res, exp = runs["compositional"]
    cols = set(pq.ParquetFile(res.path / "trajectories.parquet").schema_arrow.names)
    assert cols <= listed, cols - listed
    assert "leader_gap_sumo_m" in cols and "leader_gap_sumo_m" in listed
    assert to_dict(exp)["plant"] == "sumo"


def test_log_size_per_row_is_the_readmes(runs):
    """README: "~40-55 bytes per row on a SUMO platoon" (``python benchmarks/log_size.py``)."""
    m = re.search(r"~(\d+)-(\d+) bytes per row on a SUMO platoon", (ROOT / "README.md")
                  .read_text())
    lo, hi = int(m.group(1)), int(m.group(2))
    for p in PROTOCOLS:
        path = runs[p][0].path / "trajectories.parquet"
        per_row = path.stat().st_size / pq.ParquetFile(path).metadata.num_rows
        assert lo <= per_row <= hi, (p, per_row)


def test_the_main_jobs_headline_is_the_ranking_of_these_runs(runs):
    """README, What you get: the comparison's first line (the ranking's headline) of the
    main job, from the same three runs."""
    from platoon.analysis import ranking as rk

    quoted = re.search(r"^> (highway-sinusoid: safest .*)$", (ROOT / "README.md").read_text(),
                       flags=re.M).group(1)
    entries = [rk.Entry(p, [runs[p][0].metrics]) for p in ("compositional", "conventional",
                                                          "naive")]
    assert rk.headline(rk.rank(entries), "highway-sinusoid") == quoted
