"""The README's braking-with-outage table, row by row, from the commands the README gives
(``platoon compare sumo_scenarios/experiments/brake-outage.toml ...`` with each fallback
mode, and the same with ``--set controller.topology="leader-predecessor"``): status, first
collision, minimum gap, peak spacing error, time in fallback and switches as printed there.
Three rows run in the default suite, every row with ``pytest -m extended``; and that the
experiment is Plexe's braking demo (``plexe-brake.toml``) with only the outage and the
fallback added, the outage covering the braking's first 2 s."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol

ROOT = Path(__file__).resolve().parents[2]
OUTAGE = ROOT / "sumo_scenarios" / "experiments" / "brake-outage.toml"
PLEXE_BRAKE = ROOT / "sumo_scenarios" / "experiments" / "plexe-brake.toml"
NAMES = {"compositional (order 2)": "compositional", "conventional": "conventional",
         "compositional-3 (lag-aware)": "compositional-3", "path-cacc": "path-cacc",
         "acc": "acc", "ploeg-cacc": "ploeg-cacc", "consensus": "consensus"}
SAMPLED = {("predecessor", "ploeg-cacc", "estimated"), ("predecessor", "path-cacc", "acc"),
           ("leader-predecessor", "compositional", "drop-edges")}


def _rows() -> list[tuple[str, str, str, list[str]]]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### The braking test with a 2 s outage"):
                   text.index("### Every controller against a bursty channel")]
    rows, topology = [], "predecessor"
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells and cells[0].startswith("*leader-predecessor"):
            topology = "leader-predecessor"
        elif cells and cells[0] in NAMES:
            rows.append((topology, NAMES[cells[0]], cells[1], cells[2:]))
    return rows


ROWS = _rows()


def test_the_table_has_every_python_law_with_and_without_fallback():
    modes = {(n, m) for t, n, m, _ in ROWS if t == "predecessor"}
    assert {(n, "off") for n in NAMES.values()} <= modes
    assert {(n, "acc") for n in NAMES.values()} <= modes
    assert ("ploeg-cacc", "estimated") in modes and ("compositional", "drop-edges") in modes


def test_the_experiment_is_plexes_braking_demo_with_the_outage():
    """Every field of brake-outage.toml but its name, channel and fallback is
    plexe-brake.toml's (so the braking table's rows are its runs without the outage), and
    the outage silences every vehicle for the 2 s from the braking command, starting on a
    beacon step (the beacon sent with the command is the first lost)."""
    outage, plexe = load_experiment(OUTAGE), load_experiment(PLEXE_BRAKE)
    assert outage.controller.fallback.mode == "acc" and plexe.controller.fallback is None
    (window,) = outage.comms.channel.outages
    start = plexe.leader.start_s
    assert (window.start_s, window.end_s, window.vehicles) == (start, start + 2.0, "all")
    beacon = outage.comms.beacon_interval_s
    assert abs(start / beacon - round(start / beacon)) < 1e-9
    same = dataclasses.replace(
        outage, name=plexe.name, comms=dataclasses.replace(outage.comms,
                                                           channel=plexe.comms.channel),
        controller=dataclasses.replace(outage.controller, fallback=None))
    assert same == plexe


def _check_row(tmp_path, topology, name, mode, cells):
    status, collision, min_gap, peak, fallback = cells
    over = {"output": {"report": False},
            "controller": {"topology": topology, "fallback": {"mode": mode}}}
    exp = with_protocol(load_experiment(OUTAGE, over), name, str(OUTAGE))
    res = simulate(exp, tmp_path / "run", file=str(OUTAGE))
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
    fb = res.metrics["comms"].get("fallback")
    if mode == "off":
        assert fallback == "" and fb is None
    else:
        assert f"{fb['max_time_share'] * 100:.0f} % / {fb['total_switches']}" == fallback


@pytest.mark.slow
@pytest.mark.parametrize(("topology", "name", "mode", "cells"),
                         [r for r in ROWS if r[:3] in SAMPLED],
                         ids=[f"{t}-{n}-{m}" for t, n, m, _ in ROWS if (t, n, m) in SAMPLED])
def test_a_sampled_row_of_the_outage_table(tmp_path, topology, name, mode, cells):
    _check_row(tmp_path, topology, name, mode, cells)


@pytest.mark.extended
@pytest.mark.parametrize(("topology", "name", "mode", "cells"), ROWS,
                         ids=[f"{t}-{n}-{m}" for t, n, m, _ in ROWS])
def test_every_row_of_the_outage_table(tmp_path, topology, name, mode, cells):
    _check_row(tmp_path, topology, name, mode, cells)
