"""Hostile traffic-signal settings and plain networks (issue 26): each refused before
anything runs, exit 2, one line naming the file, field and value, nothing written."""

from __future__ import annotations

import shutil

import pytest
from hostile_helpers import REPO, assert_refused, run_cli, tiny, write

SUMO_TINY = tiny(top='plant = "sumo"')
GRID = REPO / "sumo_scenarios" / "grid" / "grid.net.xml.gz"
ROUTE = 'from_edge = "left2A2"\nto_edge = "E2right2"\n'


@pytest.fixture
def net(tmp_path):
    """The shipped grid as a user's plain network."""
    d = tmp_path / "mine"
    d.mkdir()
    shutil.copy(GRID, d / "grid.net.xml.gz")
    return d / "grid.net.xml.gz"


@pytest.mark.parametrize(("tables", "field", "words"), [
    ({"leader": 'signals = "stop"'}, "leader.signals",
     ["one of 'obey', 'ignore'", "got 'stop'"]),
    ({"platoon": 'at_signal = "scatter"'}, "platoon.at_signal",
     ["one of 'as-unit', 'split'", "got 'scatter'"]),
    ({"platoon": 'at_signal = "split"\nspacing_policy = "time-headway"',
      "controller": 'protocol = "sumo-acc"'}, "controller.protocol",
     ["'split' changes who follows whom", "its Python twin"]),
    ({"platoon": "stop_decel_mps2 = 9.0"}, "platoon.stop_decel_mps2",
     ["9.0 is not allowed", "decel_max_mps2 (6"]),
    ({"leader": 'profile = "traffic"\nsignals = "ignore"'}, "leader.signals",
     ["applies to a scripted leader"]),
], ids=["signals", "at_signal", "split", "stop-decel", "ignore-traffic"])
def test_bad_signal_settings(tmp_path, capsys, tables, field, words):
    exp = write(tmp_path / "e.toml", tiny(top='plant = "sumo"', **tables))
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", *words)
    assert not (tmp_path / "o").exists()


def test_a_network_given_as_sumocfg_says_what_to_write(tmp_path, capsys, net):
    """Before: "net-file: needs exactly one net-file, found 0"."""
    exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nsumocfg = "{net}"\n{ROUTE}')
    code, _, err = run_cli(["check", exp], capsys)
    assert_refused(code, err, str(exp), "sumo.sumocfg: ", "is a SUMO network",
                   f"write net = '{net}' instead")


@pytest.mark.parametrize(("net_line", "words"), [
    ('net = "nowhere.net.xml"', ["'nowhere.net.xml': no such file"]),
    ('net = "e.toml.d"', ["is a directory"]),
    ('net = "routes.xml"', ["is not a SUMO network", "<routes>", "routes = ["]),
], ids=["missing", "directory", "not-a-network"])
def test_a_net_that_is_not_one(tmp_path, capsys, net_line, words):
    (tmp_path / "e.toml.d").mkdir()
    write(tmp_path / "routes.xml", '<routes><route id="r" edges="a b"/></routes>')
    exp = write(tmp_path / "e.toml", SUMO_TINY + f"[sumo]\n{net_line}\n{ROUTE}")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "sumo.net: ", *words)
    assert not (tmp_path / "o").exists()


def test_routes_that_do_not_fit_the_network(tmp_path, capsys, net):
    rou = write(tmp_path / "other.rou.xml", '<routes><vehicle id="v" depart="0">'
                '<route edges="left2A2 h0"/></vehicle></routes>')
    exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nnet = "{net}"\nroutes = '
                f'["{rou.name}"]\n{ROUTE}')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "other.rou.xml", "sumo.routes: ", "names edge 'h0'",
                   "do not fit this network")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("lines", "field", "words"), [
    ('routes = ["x.rou.xml"]\nscenario = "highway"', "sumo.routes", ["goes with a plain"]),
    ("random_trips_veh_per_h = -5.0", "sumo.random_trips_veh_per_h", ["-5.0 is not allowed"]),
    ("random_trips_veh_per_h = 100.0\nbackground_traffic = false",
     "sumo.random_trips_veh_per_h", ["background_traffic = false"]),
    ('additional = ["missing.add.xml"]', "sumo.additional", ["'missing.add.xml': no such"]),
    ('sumocfg = "x.sumocfg"', "sumo.net", ["not both"]),
], ids=["routes-without-net", "negative-rate", "rate-without-background", "additional",
        "net-and-sumocfg"])
def test_plain_network_keys(tmp_path, capsys, net, lines, field, words):
    plain = "" if "scenario" in lines else f'net = "{net}"\n'
    exp = write(tmp_path / "e.toml", SUMO_TINY + f"[sumo]\n{plain}{lines}\n{ROUTE}")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", *words)


def test_the_ideal_plant_says_it_has_no_signals(tmp_path, capsys):
    exp = write(tmp_path / "e.toml", tiny(leader='signals = "obey"'))
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0
    notes = [ln for ln in err.splitlines() if ln.strip()]
    assert len(notes) == 1 and notes[0].startswith("platoon: note: ")
    assert "the ideal plant has no traffic signals" in notes[0]
