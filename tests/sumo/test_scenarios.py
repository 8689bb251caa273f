"""Scenario files: loading, strict validation, locating, rebuilding the networks."""

from __future__ import annotations

import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from platoon import scenarios
from platoon.errors import InputError
from platoon.scenarios import build_network, find_scenarios_dir, list_scenarios, load_scenario

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sumo_scenarios"
REQUIRED = ("highway", "merge", "ring")


def _lane_table(net: Path) -> dict[str, tuple[int, float]]:
    table = {}
    for edge in ET.parse(net).getroot().iter("edge"):
        if edge.get("function") == "internal":
            continue
        lanes = list(edge.iter("lane"))
        table[edge.get("id")] = (len(lanes), float(lanes[0].get("length")))
    return table


def test_required_scenarios_exist_and_load():
    names = list_scenarios(SCENARIOS)
    assert set(REQUIRED) <= set(names)
    for name in REQUIRED:
        sc = load_scenario(SCENARIOS / name)
        assert sc.name == name
        assert sc.sumocfg.is_file()
        assert sc.network_config is not None and sc.network_config.is_file()
        assert sc.route is not None or sc.edges is not None
        assert sc.description


def test_scenario_geometry_matches_descriptions():
    hw = _lane_table(SCENARIOS / "highway" / "highway.net.xml")
    assert all(n == 3 for n, _ in hw.values())
    assert sum(length for _, length in hw.values()) >= 10_000
    ring = _lane_table(SCENARIOS / "ring" / "ring.net.xml")
    assert all(n == 1 for n, _ in ring.values()) and len(ring) >= 3
    assert 2000 <= sum(length for _, length in ring.values()) <= 3000
    merge = _lane_table(SCENARIOS / "merge" / "merge.net.xml")
    assert "ramp" in merge and merge["m0"][0] >= 2
    assert load_scenario(SCENARIOS / "merge").background_traffic


def test_locating_rule(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO / "tests")
    monkeypatch.delenv(scenarios.SCENARIOS_ENV, raising=False)
    assert find_scenarios_dir() == SCENARIOS  # found in an ancestor of the cwd
    assert scenarios.SCENARIOS_DIR == SCENARIOS
    assert load_scenario("highway").directory == SCENARIOS / "highway"
    elsewhere = tmp_path / "a" / "b"
    elsewhere.mkdir(parents=True)
    monkeypatch.chdir(elsewhere)
    installed = find_scenarios_dir()  # last resort: the copy installed with the package
    assert installed is not None and (installed / "highway" / "scenario.toml").is_file()
    experiment = tmp_path / "exp" / "run.toml"
    (tmp_path / "exp").mkdir()
    experiment.write_text("")
    shutil.copytree(SCENARIOS / "ring", tmp_path / "sumo_scenarios" / "ring")
    assert find_scenarios_dir(near=experiment) == tmp_path / "sumo_scenarios"
    monkeypatch.setenv(scenarios.SCENARIOS_ENV, str(SCENARIOS))
    assert find_scenarios_dir(near=experiment) == SCENARIOS  # the variable wins
    monkeypatch.setenv(scenarios.SCENARIOS_ENV, str(tmp_path / "nope"))
    with pytest.raises(InputError, match="PLATOON_SCENARIOS"):
        find_scenarios_dir()
    with pytest.raises(InputError, match="unknown scenario 'motorway'"):
        load_scenario("motorway", scenarios_dir=SCENARIOS)


def _copy(tmp_path: Path, name: str = "highway") -> Path:
    dst = tmp_path / name
    shutil.copytree(SCENARIOS / name, dst)
    return dst


def test_unknown_key_is_refused(tmp_path):
    d = _copy(tmp_path)
    toml = d / "scenario.toml"
    toml.write_text(toml.read_text() + 'lanes = 2\n')
    with pytest.raises(InputError) as err:
        load_scenario(d)
    msg = str(err.value)
    assert str(toml) in msg and "lanes" in msg and "2" in msg and "allowed" in msg


@pytest.mark.parametrize(
    ("line", "field"),
    [('lane = -1', "lane"), ('lane = "1"', "lane"), ('speed_limit_mps = 0', "speed_limit_mps"),
     ('depart_pos_m = "far"', "depart_pos_m"), ('edges = ["h0"]', "route"),
     ('sumocfg = "missing.sumocfg"', "sumocfg"), ('background_traffic = 1', "background")],
)
def test_bad_values_are_refused(tmp_path, line, field):
    d = _copy(tmp_path)
    toml = d / "scenario.toml"
    key = line.split("=")[0].strip()
    kept = [ln for ln in toml.read_text().splitlines() if not ln.startswith(key + " ")]
    toml.write_text("\n".join(kept + [line]) + "\n")
    with pytest.raises(InputError, match=field):
        load_scenario(d)


@pytest.mark.parametrize("name", REQUIRED)
def test_build_network_reproduces_the_committed_net(tmp_path, name):
    out = build_network(SCENARIOS / name, tmp_path / "rebuilt.net.xml")
    assert out.is_file()
    assert _lane_table(out) == _lane_table(SCENARIOS / name / f"{name}.net.xml")


def test_build_network_reports_tool_errors(tmp_path):
    d = _copy(tmp_path)
    (d / "highway.edg.xml").write_text("<edges><edge id='x' from='n0' to='nowhere'/></edges>")
    with pytest.raises(InputError, match="netconvert failed.*nowhere"):
        build_network(d, tmp_path / "out.net.xml")


def test_importing_platoon_does_not_load_libsumo():
    code = ("import sys, platoon, platoon.sumo, platoon.scenarios; "
            "assert 'libsumo' not in sys.modules, 'libsumo imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


@pytest.mark.parametrize("name", REQUIRED)
def test_speed_limit_matches_the_network(name):
    sc = load_scenario(SCENARIOS / name)
    net = ET.parse(sc.directory / f"{name}.net.xml").getroot()
    routes = ET.parse(sc.directory / f"{name}.rou.xml").getroot()
    route = next(r for r in routes.iter("route") if r.get("id") == sc.route)
    speeds = {float(lane.get("speed")) for e in net.iter("edge")
              if e.get("id") in route.get("edges").split() for lane in e.iter("lane")}
    assert speeds == {sc.speed_limit_mps}
