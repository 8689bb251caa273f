"""The README's table of every controller against a bursty channel, from the sweep it shows
(``platoon sweep sumo_scenarios/sweeps/channel-bursts.toml``): each controller's worst string
gain and smallest minimum gap on a perfect link, with isolated losses and in bursts, and the
(loss rate, mean burst) run where the worst one sits.  Two of Ploeg's runs in the default
suite; the whole sweep, every cell regenerated, with ``pytest -m extended``."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from platoon.config import experiment_from_dict
from platoon.runner import simulate
from platoon.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[2]
SWEEP = ROOT / "sumo_scenarios" / "sweeps" / "channel-bursts.toml"
LOSS, BURST = "comms.channel.gilbert_elliott.loss_rate", "comms.channel.gilbert_elliott.mean_burst"
GAIN, GAP = "metrics.string_stability.max_pairwise_ratio_linf", "metrics.safety.min_gap_m"
PROTOCOLS = ("compositional", "conventional", "path-cacc", "acc", "ploeg-cacc", "consensus")


def _table() -> dict[str, list[str]]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Every controller against a bursty channel"):
                   text.index("### Cost")]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] in PROTOCOLS:
            rows[cells[0]] = cells[2:]
    return rows


TABLE = _table()


def _worst(g: pd.DataFrame, col: str, largest: bool, unit: str) -> str:
    """The README's cell: the worst value of ``col`` over ``g`` and where it sits (the first
    in sweep order; ``all`` when every run shows the same to two decimals)."""
    row = g.loc[g[col].idxmax() if largest else g[col].idxmin()]
    where = "all" if g[col].round(2).nunique() == 1 else f"{row[LOSS]:g}, {row[BURST]:g}"
    return f"{row[col]:.2f}{unit} ({where})"


def _cells(g: pd.DataFrame) -> list[str]:
    perfect = g[g[LOSS] == 0.0]
    lossy = g[g[LOSS] > 0.0]
    iso, bursts = lossy[lossy[BURST] == 1.0], lossy[lossy[BURST] > 1.0]
    assert perfect[GAIN].nunique() == 1 and perfect[GAP].nunique() == 1  # burst is moot
    return [f"{perfect[GAIN].iloc[0]:.2f}", _worst(iso, GAIN, True, ""),
            _worst(bursts, GAIN, True, ""), f"{perfect[GAP].iloc[0]:.2f} m",
            _worst(iso, GAP, False, " m"), _worst(bursts, GAP, False, " m")]


def test_the_table_has_every_controller_of_the_sweep():
    sweep = load_sweep(SWEEP, preflight=False)
    assert set(TABLE) == {r.experiment["controller"]["protocol"] for r in sweep.runs}
    assert all(len(cells) == 6 for cells in TABLE.values())


@pytest.mark.slow
def test_ploegs_worst_runs_in_bursts(tmp_path):
    """Ploeg's CACC at the two runs the table names for bursts: its worst gain and its
    smallest minimum gap, rerun from the sweep's own resolved experiments."""
    cells = TABLE["ploeg-cacc"]
    sweep = load_sweep(SWEEP, preflight=False)
    for cell, key in ((cells[2], ("string_stability", "max_pairwise_ratio_linf")),
                      (cells[5], ("safety", "min_gap_m"))):
        value, loss, burst = re.fullmatch(r"([\d.]+)(?: m)? \(([\d.]+), ([\d.]+)\)",
                                          cell).groups()
        (run,) = [r for r in sweep.runs if r.experiment["controller"]["protocol"] ==
                  "ploeg-cacc" and r.params[LOSS] == float(loss) and
                  r.params[BURST] == float(burst)]
        res = simulate(experiment_from_dict(run.experiment, file=str(SWEEP)),
                       tmp_path / run.run_id, file=str(SWEEP), quiet=True)
        assert res.status == "ok"
        assert f"{res.metrics[key[0]][key[1]]:.2f}" == value


@pytest.mark.extended
def test_every_cell_from_the_whole_sweep(tmp_path):
    from platoon.sweep import run_sweep

    run_sweep(SWEEP, tmp_path / "sweep", workers=2, report=False)
    frame = pd.read_parquet(tmp_path / "sweep" / "results.parquet")
    assert (frame.status == "ok").all() and len(frame) == 72  # "No run collided."
    for protocol, cells in TABLE.items():
        assert _cells(frame[frame["controller.protocol"] == protocol]) == cells, protocol
