"""The README's braking-test table, row by row, from the commands the README gives
(``platoon compare sumo_scenarios/experiments/brake-peers.toml --controllers ...``, and the
same with ``--set controller.topology=leader-predecessor``): status, first collision, minimum
gap and peak spacing error as printed there."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol

ROOT = Path(__file__).resolve().parents[2]
BRAKE = ROOT / "sumo_scenarios" / "experiments" / "brake-peers.toml"
NAMES = {"compositional (order 2)": "compositional", "conventional": "conventional",
         "compositional-3 (lag-aware)": "compositional-3",
         "path-cacc (PATH, Rajamani)": "path-cacc", "acc (Rajamani's CTG ACC)": "acc",
         "ploeg-cacc": "ploeg-cacc", "consensus (Santini et al.)": "consensus",
         "sumo-acc (SUMO's ACC model)": "sumo-acc", "sumo-cacc (SUMO's CACC model)": "sumo-cacc"}


def _rows() -> list[tuple[str, str, list[str]]]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### The braking test"):text.index("## Peer controllers")]
    rows, topology = [], "predecessor"
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0].startswith("*leader-predecessor"):
            topology = "leader-predecessor"
        elif cells and cells[0] in NAMES:
            rows.append((topology, NAMES[cells[0]], cells[2:]))
    return rows


ROWS = _rows()


def test_the_table_has_every_controller():
    assert len(ROWS) == 12 and {r[1] for r in ROWS} >= set(NAMES.values())


@pytest.mark.slow
@pytest.mark.parametrize(("topology", "name", "cells"), ROWS,
                         ids=[f"{t}-{n}" for t, n, _ in ROWS])
def test_a_row_of_the_braking_table(tmp_path, topology, name, cells):
    status, collision, min_gap, peak = cells  # as printed in the README
    over = {"output": {"report": False}, "controller": {"topology": topology}}
    exp = with_protocol(load_experiment(BRAKE, over), name, str(BRAKE))
    res = simulate(exp, tmp_path / "run", file=str(BRAKE))
    assert res.status == status
    col = res.events[res.events.kind == "collision"]
    if collision == "none":
        assert col.empty
    else:
        who, at = re.fullmatch(r"(\S+) at ([\d.]+) s", collision).groups()
        assert col.vehicle.iloc[0] == who and f"{col.time_s.iloc[0]:.1f}" == at
    f = res.trajectories[res.trajectories.vehicle > 0]
    assert f"{f.gap_m.min():.2f} m" == min_gap
    assert f"{f.spacing_error_m.abs().max():.2f} m" == peak
