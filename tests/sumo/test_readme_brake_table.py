"""The README's braking-test table, row by row, from the commands the README gives
(``platoon compare sumo_scenarios/experiments/plexe-brake.toml --controllers ...``, and the
same with the ``--set`` of each sub-heading): status, first collision, minimum gap and peak
spacing error as printed there.  Every row is ``extended`` (13 + 11 runs at 0.01 s); the
default suite checks PATH's and Ploeg's rows (test_plexe_demo.py runs them against Plexe's
own demo too)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol

ROOT = Path(__file__).resolve().parents[2]
BRAKE = ROOT / "sumo_scenarios" / "experiments" / "plexe-brake.toml"
NAMES = {"compositional (order 2)": "compositional", "conventional": "conventional",
         "compositional-3 (lag-aware)": "compositional-3",
         "path-cacc (PATH, Rajamani)": "path-cacc", "acc (Rajamani's CTG ACC)": "acc",
         "ploeg-cacc": "ploeg-cacc", "consensus (Santini et al.)": "consensus",
         "sumo-acc (SUMO's ACC model)": "sumo-acc", "sumo-cacc (SUMO's CACC model)": "sumo-cacc"}
#: the sub-headings of the table and the overrides (the README's --set) they stand for
SETTINGS = {
    "*leader-predecessor topology": {"controller": {"topology": "leader-predecessor"}},
    "*beacons carrying the controller acceleration": {
        "comms": {"beacon_acceleration": "controller"}},
    "*gains L1 = L2 = 2*": {"controller": {"L1": {"gain": 2.0}, "L2": {"gain": 2.0}}},
    "*gains L1 = L2 = 2, leader-predecessor": {
        "controller": {"L1": {"gain": 2.0}, "L2": {"gain": 2.0},
                       "topology": "leader-predecessor"}},
}


def _rows() -> list[tuple[str, str, dict, list[str]]]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### The braking test"):text.index("## Peer controllers")]
    rows, setting, over = [], "plexe-brake", {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        head = next((k for k in SETTINGS if cells and cells[0].startswith(k)), None)
        if head is not None:
            setting, over = head.strip("*,: "), SETTINGS[head]
        elif cells and cells[0] in NAMES:
            rows.append((setting, NAMES[cells[0]], over, cells[2:]))
    return rows


ROWS = _rows()
DEFAULT = {("plexe-brake", "path-cacc"), ("plexe-brake", "ploeg-cacc")}


def test_the_table_has_every_controller_and_setting():
    assert len(ROWS) == 19 and {r[1] for r in ROWS} >= set(NAMES.values())
    assert {r[0] for r in ROWS} == {"plexe-brake"} | {k.strip("*,: ") for k in SETTINGS}


def check_row(tmp_path, over, name, cells):
    status, collision, min_gap, peak = cells  # as printed in the README
    over = {"output": {"report": False}, **over}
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


@pytest.mark.parametrize(("setting", "name", "over", "cells"),
                         [r for r in ROWS if (r[0], r[1]) in DEFAULT],
                         ids=[f"{r[0]}-{r[1]}" for r in ROWS if (r[0], r[1]) in DEFAULT])
def test_the_rows_of_plexes_own_controllers(tmp_path, setting, name, over, cells):
    check_row(tmp_path, over, name, cells)


@pytest.mark.extended
@pytest.mark.parametrize(("setting", "name", "over", "cells"),
                         [r for r in ROWS if (r[0], r[1]) not in DEFAULT],
                         ids=[f"{r[0]}-{r[1]}" for r in ROWS if (r[0], r[1]) not in DEFAULT])
def test_a_row_of_the_braking_table(tmp_path, setting, name, over, cells):
    check_row(tmp_path, over, name, cells)
