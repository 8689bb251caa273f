"""Hostile SUMO roads: unknown routes, edges and lanes, platoons that do not fit, broken
user networks — refused before SUMO starts, naming the user's file and field."""

from __future__ import annotations

import pytest
from hostile_helpers import assert_refused, run_cli, tiny, write

SUMO_TINY = tiny(top='plant = "sumo"')


@pytest.mark.parametrize(("sumo", "field", "words"), [
    ('route = "nowhere"', "sumo.route", ["'nowhere'", "unknown route"]),
    ('edges = ["h0", "zz"]', "sumo.edges", ["unknown edge 'zz'"]),
    ("lane = 7", "sumo.lane", ["7", "out of range"]),
    ("depart_pos_m = 20000.0", "sumo.depart_pos_m", ["do not fit", "20000"]),
], ids=["route", "edge", "lane", "depart-beyond-road"])
def test_shipped_scenario_errors_name_the_users_field(tmp_path, capsys, sumo, field, words):
    exp = write(tmp_path / "e.toml", SUMO_TINY + f"[sumo]\n{sumo}\n")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    line = assert_refused(code, err, str(exp), f"{field}: ", *words)
    assert "scenario.toml" not in line
    assert not (tmp_path / "o").exists()


def test_platoon_longer_than_the_road(tmp_path, capsys):  # CLEAN before (sumo_setup)
    exp = write(tmp_path / "e.toml", SUMO_TINY.replace("size = 3", "size = 200\nspacing_m = 100.0")
                + "[sumo]\ndepart_pos_m = 11000.0\n")
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "sumo.depart_pos_m", "does not fit")


def test_platoon_longer_than_a_user_road(tmp_path, capsys, user_net):
    """No depart_pos_m: the platoon starts with its last member at 0 and its leader 15 km
    down a 12 km road."""
    exp = write(tmp_path / "e.toml", SUMO_TINY.replace("size = 3", "size = 1000")
                + f'[sumo]\nsumocfg = "{user_net}"\nroute = "platoon"\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "platoon.size: ", "1000 vehicles do not fit")


def test_user_network_unknown_route(tmp_path, capsys, user_net):
    exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nsumocfg = "{user_net}"\n'
                'route = "nowhere"\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, str(exp), "sumo.route: 'nowhere'", "unknown route")


def test_user_network_missing_sumocfg(tmp_path, capsys):  # CLEAN before
    exp = write(tmp_path / "e.toml", SUMO_TINY + '[sumo]\nsumocfg = "none.sumocfg"\n'
                'route = "platoon"\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "none.sumocfg")


def test_truncated_network(tmp_path, capsys, user_net):  # CLEAN before
    net = user_net.parent / "highway.net.xml"
    net.write_text(net.read_text()[:3000])
    exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nsumocfg = "{user_net}"\n'
                'route = "platoon"\ndepart_pos_m = 100.0\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    assert_refused(code, err, "malformed network")
    assert not (tmp_path / "o").exists()


def test_user_network_runs(tmp_path, capsys, user_net):  # CLEAN: the happy path
    exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nsumocfg = "{user_net}"\n'
                'route = "platoon"\ndepart_pos_m = 100.0\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 0, err
    assert (tmp_path / "o" / "trajectories.parquet").is_file()


class TestNumericAttributes:
    """Text or nonsense in a user network's numeric attributes: issue 13's sumolib reader
    refuses text; a negative lane length is refused by the preflight road check."""

    def _run(self, tmp_path, capsys, user_net, old, new):
        net = user_net.parent / "highway.net.xml"
        text = net.read_text()
        assert old in text
        net.write_text(text.replace(old, new, 1))
        exp = write(tmp_path / "e.toml", SUMO_TINY + f'[sumo]\nsumocfg = "{user_net}"\n'
                    'route = "platoon"\ndepart_pos_m = 100.0\n')
        code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
        return code, err

    def test_text_lane_length(self, tmp_path, capsys, user_net):
        code, err = self._run(tmp_path, capsys, user_net, 'length="4000.00"', 'length="long"')
        assert_refused(code, err, "highway.net.xml", "length", "long")

    def test_text_from_lane(self, tmp_path, capsys, user_net):
        code, err = self._run(tmp_path, capsys, user_net, 'fromLane="1"', 'fromLane="one"')
        assert_refused(code, err, "highway.net.xml", "malformed network", "'one'")

    def test_negative_lane_length(self, tmp_path, capsys, user_net):
        code, err = self._run(tmp_path, capsys, user_net, 'length="4000.00"',
                              'length="-4000.00"')
        assert_refused(code, err, "highway.net.xml", "length", "-4000")


def test_sumo_text_goes_below_the_one_line(tmp_path, capsys):
    """SUMO's own words (here about an unknown option) are an indented block under the
    tool's line, never in place of it."""
    exp = write(tmp_path / "e.toml", SUMO_TINY + '[sumo]\nextra_args = ["--no-such-option"]\n')
    code, _, err = run_cli(["run", exp, "--out", tmp_path / "o"], capsys)
    line = assert_refused(code, err, str(exp), "sumo.extra_args: ", "SUMO refused to start")
    assert "no-such-option" not in line and "no-such-option" in err
    assert not (tmp_path / "o").exists()


def test_message_block_layout():
    from platoon.cli import message_block

    assert message_block("p: ", "one") == "p: one"
    assert message_block("p: ", "one\nSUMO said:\n\nError: x\n") == \
        "p: one\n    SUMO said:\n    Error: x"
