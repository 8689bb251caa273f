"""Platoons at traffic signals on a real signalised SUMO grid (issue 26).

The shipped example (``urban-signals.toml`` on ``sumo_scenarios/grid``: a netgenerate 5 x 5
grid, static 90 s signals, the middle row west to east through five of them) runs on
libsumo; what the signal layer recorded is checked against an independent reading: each
member's stop-line crossings interpolated from ``trajectories.parquet`` and the signal
state at that step from the network file's own programmes (sumolib, SUMO's offset rule
``(T - offset) mod cycle``), not from libsumo.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from platoon.check import check_experiment
from platoon.config import experiment_from_dict, load_experiment
from platoon.runner import simulate
from platoon.signals import RED_STATES

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "sumo_scenarios" / "experiments" / "urban-signals.toml"
NET = REPO / "sumo_scenarios" / "grid" / "grid.net.xml.gz"
#: The example's route: stop lines of A2..E2 (left2A2 is 192.8 m, blocks 200 m).
LINES = {"A2": 192.8, "B2": 392.8, "C2": 592.8, "D2": 792.8, "E2": 992.8}
LINK = 13  # the west-east straight link of each junction's state string


def _programmes():
    import sumolib

    net = sumolib.net.readNet(str(NET), withPrograms=True)
    out = {}
    for tls in LINES:
        prog = list(net.getTLS(tls).getPrograms().values())[0]
        out[tls] = (float(prog.getOffset()),
                    [(float(p.duration), p.state) for p in prog.getPhases()])
    return out


PROGRAMMES = _programmes()


def state_from_file(tls: str, sumo_time: float, link: int = LINK) -> str:
    """The link's state SUMO shows at ``sumo_time`` by the net file's programme: cycle
    position ``(T - offset) mod cycle``, a phase showing on (start, end]."""
    offset, phases = PROGRAMMES[tls]
    cycle = sum(d for d, _ in phases)
    pos = (sumo_time - offset) % cycle
    if pos < 1e-6:
        pos = cycle
    end = 0.0
    for d, state in phases:
        end += d
        if pos <= end + 1e-6:
            return state[link]
    return phases[-1][1][link]


def sumo_t0(events: pd.DataFrame) -> float:
    """SUMO time at control start (all members inserted in the same step)."""
    text = events.query("kind == 'insertion'").detail.iloc[0]
    return float(re.search(r"SUMO time ([0-9.]+) s", text).group(1))


def crossings(traj: pd.DataFrame, t0: float, lines: dict | None = None
              ) -> list[tuple[int, str, float, str]]:
    """(vehicle, tls, step-end time, state) of every stop-line crossing, from the log."""
    out = []
    for v, g in traj.groupby("vehicle"):
        t = g.time_s.to_numpy()
        x = g.position_m.to_numpy()
        for tls, s in (lines or LINES).items():
            k = np.flatnonzero((x[:-1] < s) & (x[1:] >= s))
            for i in k:
                out.append((int(v), tls, float(t[i + 1]), state_from_file(tls, t[i + 1] + t0)))
    return out


def example(overrides: dict | None = None) -> dict:
    from platoon.schema import read_toml

    d = read_toml(EXAMPLE)
    d["base_dir"] = str(EXAMPLE.parent)
    d.setdefault("output", {})["report"] = False
    for k, v in (overrides or {}).items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return d


@pytest.fixture(scope="module")
def obey(tmp_path_factory):
    return simulate(experiment_from_dict(example()), tmp_path_factory.mktemp("s") / "obey")


@pytest.fixture(scope="module")
def ignore(tmp_path_factory):
    d = example({"leader": {"signals": "ignore"}})
    return simulate(experiment_from_dict(d), tmp_path_factory.mktemp("s") / "ignore")


def leader_at_reds(run) -> list[str]:
    """The signals whose red the leader met (the link red while it was in the last 5 m
    before the line for 5 s or more: a red that turns green as it arrives only slows it):
    it stood still there (< 0.1 m/s); and it crossed no line at red (the net file's
    programmes, not the tool's record). Returns those signals."""
    traj, ev = run.trajectories, run.events
    t0 = sumo_t0(ev)
    lead = traj.query("vehicle == 0")
    t, x, v = lead.time_s.to_numpy(), lead.position_m.to_numpy(), lead.speed_mps.to_numpy()
    met = []
    for tls, s in LINES.items():
        near = (x >= s - 5.0) & (x < s)
        red = np.array([state_from_file(tls, tt + t0) in RED_STATES for tt in t])
        if np.count_nonzero(near & red) * (t[1] - t[0]) >= 5.0:
            met.append(tls)
            assert v[near & red].min() < 0.1, tls
        past = x >= s
        assert not (past & red & (np.r_[False, ~past[:-1]])).any(), tls  # no crossing at red
    for vid, tls, _, state in crossings(traj, t0):
        if vid == 0:
            assert state not in RED_STATES, tls
    assert "platoon.0" not in set(ev.query("kind == 'red-crossing'").vehicle)
    return met


GRID = [(speed, b, lag, step) for speed in (8.0, 12.0, 13.8) for b in (2.0, 3.0, 4.5)
        for lag in (0.0, 0.5) for step in (0.1, 0.05)]


@pytest.mark.parametrize(("speed", "b", "lag", "step"), [
    pytest.param(*c, marks=[] if c == (13.8, 4.5, 0.5, 0.1) else [pytest.mark.extended])
    for c in GRID], ids=lambda v: str(v))
def test_the_obeying_leader_over_the_settings_users_change(speed, b, lag, step, tmp_path):
    """Leader speed, comfortable deceleration, the leader's own actuator lag and the step:
    the leader stops at every red it meets, crosses none, and is back at its profile's
    speed after the last (the default suite runs the hardest corner: fast, harsh and lagged;
    pytest -m extended all 36, the 0.05 s step too). The followers' law may collide at the harsher
    corners: the run goes on (stop_on_collision = false), the leader is the subject."""
    d = example({"duration_s": 120.0, "step_s": step,
                 "leader": {"speed_mps": speed}, "initial": {"speed_mps": speed},
                 "platoon": {"stop_decel_mps2": b},
                 "actuation": {"leader_lag_s": lag},
                 "comms": {"beacon_interval_s": step}})
    d["sumo"]["stop_on_collision"] = False
    run = simulate(experiment_from_dict(d), tmp_path / "run")
    met = leader_at_reds(run)
    assert met[:2] == ["A2", "B2"]
    lead = run.trajectories.query("vehicle == 0")
    t, x, v = lead.time_s.to_numpy(), lead.position_m.to_numpy(), lead.speed_mps.to_numpy()
    assert t[-1] == pytest.approx(120.0 - step)  # the whole horizon
    # back on its profile: at every line it crossed 10 s or more after its last stop ended,
    # at the profile's speed (a leader with its own lag once settled 1.2 m/s too fast)
    moved = t[np.flatnonzero(v >= 0.1)]
    checked = 0
    for s in LINES.values():
        k = np.flatnonzero((x[:-1] < s) & (x[1:] >= s))
        if not k.size:
            continue
        stood = t[: k[0] + 1][v[: k[0] + 1] < 0.1]
        if not stood.size or t[k[0]] - moved[moved > stood[-1]][0] >= 10.0:
            assert v[k[0]] == pytest.approx(speed, abs=1e-3), s
            checked += 1
    assert checked >= 1 or speed < 12.0  # at 8 m/s it waits at C2's red too: no such line


def test_the_obeying_leader_stops_at_every_red_it_meets_and_crosses_none(obey):
    """It met the reds of A2 and B2, stood still before them and crossed no line at red
    (:func:`leader_at_reds`), and drove through C2 (a yellow it could clear), D2 and E2."""
    ev = obey.events
    x = obey.trajectories.query("vehicle == 0").position_m.to_numpy()
    assert leader_at_reds(obey) == ["A2", "B2"]
    stops = ev.query("kind == 'signal-stop' and vehicle == 'platoon.0'")
    assert list(stops.other) == ["A2", "B2"]
    assert x.max() > LINES["E2"]  # through all five
    sig = obey.metrics.signals
    assert sig["leader_capped_steps"] > 0 and sig["stops_per_vehicle"] == [2] * 6


def test_every_red_crossing_is_an_event_as_a_unit_and_with_ignore(obey, ignore):
    """The followers cross behind their leader (as-unit) and the ignore leader drives its
    profile through: the red-crossing events are exactly the crossings at red read from the
    trajectories and the net file's programmes, each with its seconds into red."""
    for run, expected_leader in ((obey, 0), (ignore, 3)):
        t0 = sumo_t0(run.events)
        independent = sorted((f"platoon.{v}", tls, round(t, 1))
                             for v, tls, t, st in crossings(run.trajectories, t0)
                             if st in RED_STATES)
        ev = run.events.query("kind == 'red-crossing'")
        recorded = sorted(zip(ev.vehicle, ev.other, ev.time_s.round(1), strict=True))
        assert recorded == independent and recorded
        assert sum(1 for v, _, _ in recorded if v == "platoon.0") == expected_leader
        sig = run.metrics.signals
        assert sig["red_crossings"] == len(recorded)
        late = [float(re.match(r"([0-9.]+) s into red", d).group(1)) for d in ev.detail]
        # independently: the crossing instant interpolated from the log, less the time the
        # file's programme last switched to red (walked back 0.01 s at a time)
        for vid, tls, secs in zip(ev.vehicle, ev.other, late, strict=True):
            g = run.trajectories.query(f"vehicle == {int(vid.split('.')[1])}")
            tt, xx = g.time_s.to_numpy(), g.position_m.to_numpy()
            k = int(np.flatnonzero((xx[:-1] < LINES[tls]) & (xx[1:] >= LINES[tls]))[0])
            assert tt[k + 1] == pytest.approx(ev.time_s[(ev.vehicle == vid)
                                                        & (ev.other == tls)].iloc[0])
            tc = tt[k] + (LINES[tls] - xx[k]) / (xx[k + 1] - xx[k]) * (tt[k + 1] - tt[k])
            back = tt[k + 1]
            while state_from_file(tls, back - 0.01 + t0) in RED_STATES:
                back -= 0.01
            # the red switched in at s with back - 0.01 <= s < back: it shows from s on
            assert secs == pytest.approx(tc - back + 0.005, abs=0.011), (vid, tls)
        assert sig["max_seconds_into_red"] == pytest.approx(max(late), abs=0.01)
    # in the example the leader clears C2's yellow; three followers cross C2 at red, the
    # latest 3.5 s into it
    ev = obey.events.query("kind == 'red-crossing'")
    assert list(ev.other) == ["C2"] * 3 and list(ev.vehicle) == [f"platoon.{i}" for i in (3, 4, 5)]
    # a leader that ignores signals loses no time against its free run
    assert ignore.metrics.signals["time_lost_s"][0] == pytest.approx(0.0, abs=1e-6)
    assert ignore.metrics.signals["stops"] == 0


def test_time_lost_and_the_stop_waves(obey):
    """The leader's time lost against its free run is its waits plus, per stop, the time
    braking at b and accelerating at accel_max cost at 12 m/s (v/2b + v/2a); each stop wave
    starts where the leader began to brake and holds the minimum gap and the worst spacing
    error of the followers over its window (recomputed from the log)."""
    sig = obey.metrics.signals
    lead = obey.trajectories.query("vehicle == 0")
    wait = 0.1 * np.count_nonzero(lead.speed_mps.to_numpy() < 1e-9)
    v, b, a = 12.0, 3.0, 2.5
    assert sig["time_lost_s"][0] == pytest.approx(wait + 2 * (v / (2 * b) + v / (2 * a)),
                                                  abs=0.5)
    waves = sig["stop_waves"]
    assert [w["tls"] for w in waves] == ["A2", "B2"]
    traj = obey.trajectories
    fol = traj.query("vehicle > 0")
    for w in waves:
        assert w["stopped"] == list(range(6)) and w["cleared"]
        win = fol[(fol.time_s >= w["start_s"] - 1e-9) & (fol.time_s <= w["end_s"] + 1e-9)]
        assert w["min_gap_m"] == pytest.approx(win.gap_m.min(), abs=1e-12)
        assert w["worst_spacing_error_m"] == pytest.approx(win.spacing_error_m.abs().max(),
                                                           abs=1e-12)
        braking = lead[(lead.time_s >= w["start_s"]) & (lead.time_s < w["first_stop_s"])]
        assert (braking.accel_mps2 < -0.05).all()
        # it ends when the last member has crossed that stop line (from the log)
        s = LINES[w["tls"]]
        last = traj.query("vehicle == 5")
        k = np.flatnonzero((last.position_m.to_numpy()[:-1] < s)
                           & (last.position_m.to_numpy()[1:] >= s))[0]
        assert last.time_s.iloc[k] <= w["end_s"] <= last.time_s.iloc[k + 1]
    json.dumps(obey.metrics.to_dict(), allow_nan=False)  # strict JSON


def test_check_predicts_what_the_leader_does_at_each_signal(obey):
    """platoon check's prediction (the programmes and the profile, no run) is what the run
    did: the same stops at the same times, the same waits, the same crossings."""
    res = check_experiment(EXAMPLE)
    pred = res.signal_prediction
    stops = obey.events.query("kind == 'signal-stop' and vehicle == 'platoon.0'")
    predicted = [(j, a) for j, ss in pred["stops"].items() for a, _ in ss]
    assert [round(a, 1) for _, a in predicted] == list(stops.time_s.round(1))
    lead = obey.trajectories.query("vehicle == 0")
    t0 = sumo_t0(obey.events)
    run_cross = {tls: t for v, tls, t, _ in crossings(obey.trajectories, t0) if v == 0}
    for j, tls in enumerate(LINES):
        if pred["crossings"][j] is not None:
            assert pred["crossings"][j] == pytest.approx(run_cross[tls], abs=1e-6)
    waits = [w for ss in pred["stops"].values() for _, w in ss]
    still = lead.speed_mps.to_numpy() < 0.1
    assert sum(waits) == pytest.approx(0.1 * np.count_nonzero(still), abs=0.25)
    text = "\n".join(res.lines)
    assert "A2 at 192.8 m" in text and "leader: stopped at 7.2 s for 37.9 s" in text
    assert "C2 at 592.8 m" in text and "crosses at 109.2 s (yellow)" in text
    assert "2 stop(s), 0 red crossing(s) predicted" in text


def test_check_predicts_where_an_ignoring_leader_crosses_at_red(ignore):
    """With ``ignore`` the leader drives its profile through: check's crossing times and
    red crossings are the run's."""
    res = check_experiment(EXAMPLE, {"leader": {"signals": "ignore"}})
    pred = res.signal_prediction
    t0 = sumo_t0(ignore.events)
    run = [(tls, t, st) for v, tls, t, st in crossings(ignore.trajectories, t0) if v == 0]
    for j, (tls, t, _) in enumerate(run):
        assert pred["crossings"][j] == pytest.approx(t, abs=0.1), tls
    assert pred["red_crossings"] == sum(st in RED_STATES for _, _, st in run) == 3


def test_the_programmes_read_from_libsumo_match_sumo_every_step_and_the_file(tmp_path):
    """The programmes anchored at control start (phase, start; from getNextSwitch) give the
    state libsumo shows at every step of 200 s on every link, and the network file's
    programmes with SUMO's offset rule give the same; the route's stop lines lie where
    getNextTLS says they are."""
    import libsumo

    from platoon.sumo import SumoPlant, sumo_setup

    exp = experiment_from_dict(example({"duration_s": 200.0}))
    with SumoPlant(sumo_setup(exp)) as plant:
        snap = plant.start()
        live = plant.signals()
        assert [s.tls for s in live.lines] == list(LINES)
        np.testing.assert_allclose([s.position_m for s in live.lines], list(LINES.values()),
                                   atol=1e-6)
        nxt = libsumo.vehicle.getNextTLS("platoon.0")[0]
        assert nxt[0] == "A2" and nxt[1] == LINK
        assert snap.position_m[0] + nxt[2] == pytest.approx(LINES["A2"], abs=1e-6)
        t0 = float(libsumo.simulation.getTime())
        # a link red since before control start by the programme's offset (C2's link 0:
        # red through phase 2, which began at SUMO time -23 by the 22 s offset; SUMO's
        # getSpentDuration says 0.1 s here): when it turned red, by libsumo and by the file
        from platoon.signals import StopLine
        from platoon.sumo.signals import LiveSignals

        c2 = LiveSignals([StopLine(0.0, "C2", 0)], t0)
        since = c2.red_since(0, 0.0)
        assert since == pytest.approx(c2.programmes["C2"].red_since(0, 0.0))
        back = t0
        while state_from_file("C2", back - 0.01, link=0) in RED_STATES:
            back -= 0.01
        assert since + t0 == pytest.approx(back, abs=0.011)
        assert since < -20.0
        bad = 0
        for _ in range(2000):
            libsumo.simulationStep()
            t = float(libsumo.simulation.getTime())
            for tls, prog in live.programmes.items():
                shown = libsumo.trafficlight.getRedYellowGreenState(tls)
                for link in range(len(shown)):
                    bad += prog.state_at(link, t - t0)[0] != shown[link]
                bad += state_from_file(tls, t) != shown[LINK]
        assert bad == 0


def test_obey_is_exact_where_no_red_binds(tmp_path):
    """Where the leader meets a green (B2) and a yellow it clears (C2, entered 0.7 s into
    its yellow), obey and ignore drive the same trajectories to the last bit, with the same
    events (the tail crossing C2 at red in both): the decisions ran, the cap never bound."""
    runs = {}
    for mode in ("obey", "ignore"):
        d = example({"duration_s": 24.0, "platoon": {"size": 3},
                     "leader": {"signals": mode},
                     "sumo": {"from_edge": "A2B2", "to_edge": "C2D2", "depart_pos_m": 150.0}})
        runs[mode] = simulate(experiment_from_dict(d), tmp_path / mode)
    a, b = (runs[m].trajectories for m in ("obey", "ignore"))
    assert (a.position_m.to_numpy() == b.position_m.to_numpy()).all()
    assert (a.speed_mps.to_numpy() == b.speed_mps.to_numpy()).all()
    ea, eb = (runs[m].events.drop(columns="detail") for m in ("obey", "ignore"))
    pd.testing.assert_frame_equal(ea, eb)
    assert runs["obey"].metrics.signals["leader_capped_steps"] == 0
    t0 = sumo_t0(runs["obey"].events)
    route = {"B2": 185.6, "C2": 385.6}  # the stop lines of A2B2 B2C2 C2D2
    np.testing.assert_allclose([x["stop_line_m"] for x in
                                runs["obey"].metrics.signals["lines"]], list(route.values()))
    lead = {tls: st for v, tls, _, st in crossings(a, t0, route) if v == 0}
    assert lead == {"B2": "G", "C2": "y"}
    assert set(runs["obey"].events.query("kind == 'red-crossing'").other) == {"C2"}


def test_sumo_driven_followers_cross_as_a_unit_too(tmp_path):
    """SUMO's own ACC (sumo-acc) drives the followers with SUMO's checks on: as-unit, they
    are let through reds as the laws' followers are (speed mode without bit 4), so the tail
    crosses C2 at red behind a leader that cleared the yellow, recorded."""
    d = example({"duration_s": 125.0,
                 "controller": {"protocol": "sumo-acc"},
                 "platoon": {"spacing_policy": "time-headway", "headway_s": 1.0,
                             "standstill_m": 2.0}})
    run = simulate(experiment_from_dict(d), tmp_path / "acc")
    ev = run.events.query("kind == 'red-crossing'")
    assert set(ev.other) == {"C2"} and "platoon.0" not in set(ev.vehicle) and len(ev) >= 2
    assert run.status == "ok"


def test_a_traffic_leader_is_sumo_driven_and_has_no_free_run(tmp_path):
    d = example({"duration_s": 40.0, "leader": {"profile": "traffic", "speed_mps": 12.0}})
    run = simulate(experiment_from_dict(d), tmp_path / "traffic")
    sig = run.metrics.signals
    assert sig["time_lost_s"] is None and "SUMO drives the leader" in sig["time_lost_reason"]
    stops = run.events.query("kind == 'signal-stop' and vehicle == 'platoon.0'")
    assert list(stops.other) == ["A2"]  # SUMO's car following stopped it at A2's red


def test_the_example_runs_from_the_command_line_and_reports(tmp_path, capsys):
    from platoon.cli import main

    out = tmp_path / "run"
    assert main(["run", str(EXAMPLE), "--out", str(out), "--quiet",
                 "--set", "duration_s=25.0"]) == 0
    html = (out / "report.html").read_text()
    assert "<h2>Traffic signals</h2>" in html and "signal-lines" in html
    m = json.loads((out / "metrics.json").read_text())
    assert m["signals"]["lines"][0]["tls"] == "A2" and m["signals"]["phases"][0]["red"]
    from platoon.analysis.metrics import Metrics

    assert Metrics.from_dict(m).to_dict() == m  # the record round-trips
    from platoon.analysis.metrics import summary_row  # the comparison table's columns

    row = summary_row(m)
    assert (row["signal_stops"], row["red_crossings"], row["splits"]) == (
        m["signals"]["stops"], m["signals"]["red_crossings"], 0)
    assert load_experiment(out / "config.toml").leader.signals == "obey"


def test_the_shipped_grid_is_what_its_netgenerate_configuration_builds(tmp_path):
    """grid.net.xml.gz is netgenerate -c grid.netgcfg of the pinned wheel: the same edges,
    lanes and signal programmes."""
    import gzip
    import subprocess
    import xml.etree.ElementTree as ET

    from platoon.scenarios import _sumo_tool

    exe, env = _sumo_tool("netgenerate")
    out = tmp_path / "rebuilt.net.xml"
    subprocess.run([str(exe), "-c", "grid.netgcfg", "--output-file", str(out)],
                   cwd=NET.parent, env=env, check=True, capture_output=True)

    def digest(root):
        lanes = sorted((ln.get("id"), ln.get("length"), ln.get("speed"))
                       for e in root.iter("edge") for ln in e.iter("lane"))
        tls = sorted((t.get("id"), t.get("offset"),
                      tuple((p.get("duration"), p.get("state")) for p in t.iter("phase")))
                     for t in root.iter("tlLogic"))
        return lanes, tls

    with gzip.open(NET) as fh:
        shipped = digest(ET.parse(fh).getroot())
    assert digest(ET.parse(out).getroot()) == shipped
    assert {"A2", "B2", "C2", "D2", "E2"} <= {t[0] for t in shipped[1]} and shipped[0]


def _plain(tmp_path: Path, **sumo) -> Path:
    """The example on the shipped grid as a plain network, with a user's route file (a flow
    from a side street) and randomTrips demand at 720 veh/h, 60 s of warm-up."""
    import tomli_w

    rou = tmp_path / "side.rou.xml"
    rou.write_text('<routes><flow id="side" begin="0" end="60" period="10" from="B0B1" '
                   'to="B3B4"/></routes>')
    d = example({"duration_s": 10.0})
    d["sumo"] = {"net": str(NET), "routes": [str(rou)], "random_trips_veh_per_h": 720.0,
                 "warmup_s": 60.0, "from_edge": "left2A2", "to_edge": "E2right2", **sumo}
    d["sumo"] = {k: v for k, v in d["sumo"].items() if v is not None}
    f = tmp_path / "plain.toml"
    f.write_text(tomli_w.dumps(d))
    return f


def test_a_plain_network_with_routes_and_random_trips(tmp_path):
    """After the warm-up SUMO holds the flow's and the trips' vehicles, the trips at the
    stated rate: one every 5 s from 0 to the run's end (80 s), 16 in all."""
    res = check_experiment(_plain(tmp_path))
    trips = res.traffic["others_total"] + res.traffic["pending"]
    assert 16 <= trips <= 16 + 6  # 16 trips, the flow's vehicles still on the network
    assert res.traffic["others_total"] >= 12


@pytest.mark.extended
def test_random_trips_are_the_seeds_and_background_traffic_false_leaves_them_out(tmp_path):
    from platoon.sumo import sumo_setup
    from platoon.sumo.plain import random_trips

    setup = sumo_setup(load_experiment(_plain(tmp_path)))
    a = random_trips(setup, _mkdir(tmp_path / "a")).read_text()
    b = random_trips(setup, _mkdir(tmp_path / "b")).read_text()
    strip = re.compile(r"<!--.*?-->", re.S)  # randomTrips writes its command line
    assert strip.sub("", a) == strip.sub("", b) and a.count("<trip ") == 16
    f = _plain(tmp_path, random_trips_veh_per_h=None, background_traffic=False)
    assert check_experiment(f).traffic["others_total"] == 0


def _mkdir(p: Path) -> Path:
    p.mkdir()
    return p


def test_the_readme_row_of_the_example(obey):
    """The README's signal table, compositional row: the shipped example as it is."""
    from signals_readme import readme_rows, row

    from platoon.schema import read_toml

    assert row("compositional", obey.metrics.to_dict(), read_toml(obey.path / "config.toml")) \
        in readme_rows()


@pytest.mark.extended
def test_the_readme_table_of_the_paper_laws_and_two_peers(tmp_path):
    """Every row of the README's signal table, from the command it shows; and every
    controller met the same leader (its trajectory identical in all five runs)."""
    from signals_readme import COMMAND, CONTROLLERS, SPLIT, readme_rows, row

    from platoon.cli import main
    from platoon.schema import read_toml

    rows = readme_rows()
    lead = {}
    for suffix, extra in (("", ""), (", split", SPLIT)):
        out = tmp_path / f"cmp{len(extra)}"
        argv = (COMMAND + extra).split()[1:] + ["--out", str(out), "--quiet"]
        argv[1] = str(REPO / argv[1])
        assert main(argv) == 0
        for name in CONTROLLERS:
            run = out / "runs" / name
            metrics = json.loads((run / "metrics.json").read_text())
            assert row(name + suffix, metrics, read_toml(run / "config.toml")) in rows, name
            traj = pd.read_parquet(run / "trajectories.parquet")
            lead[name + suffix] = traj[traj.vehicle == 0].position_m.to_numpy()
    k = min(len(x) for x in lead.values())
    for name, x in lead.items():
        np.testing.assert_array_equal(x[:k], lead["compositional"][:k], err_msg=name)
    assert len(rows) == 2 * len(CONTROLLERS)


def test_compare_replays_only_where_a_plain_network_has_traffic(tmp_path):
    """A plain network has traffic only from its route files or randomTrips demand: the
    shipped example has neither, so ``platoon compare`` runs every controller on the same
    scripted leader (mode "fixed", its time lost against the free run), not a replay of a
    reference run's leader, whose signal stops would hide the time the signals cost."""
    from platoon.compare import on_traffic

    f = EXAMPLE
    assert not on_traffic(load_experiment(f), str(f))
    trips = _plain(tmp_path, routes=None)
    assert on_traffic(load_experiment(trips), str(trips))
    quiet = _plain(tmp_path, background_traffic=False, random_trips_veh_per_h=None)
    assert not on_traffic(load_experiment(quiet), str(quiet))
