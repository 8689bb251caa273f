"""Short SUMO runs through SumoPlant (each a fraction of a second of wall time).

libsumo holds one simulation per process; these tests start and close one after another.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from platoon.errors import InputError, SimulationError
from platoon.scenarios import load_scenario
from platoon.sumo import SumoPlant, SumoSetup

SCENARIOS = Path(__file__).resolve().parents[2] / "sumo_scenarios"
DT = 0.1
#: getLeader distance + minGap vs the odometer gap [m]
GAP_TOL_M = 1e-6
#: position increment vs (v_k + v_k+1)/2 * dt (ballistic update) [m]
STEP_TOL_M = 1e-9


def setup_for(name: str, n: int = 5, **kw) -> SumoSetup:
    return SumoSetup.for_scenario(load_scenario(SCENARIOS / name), n, step_s=DT, **kw)


def zero(t, x, v, a=None):
    return np.zeros_like(x)


def run(setup: SumoSetup, policy, steps: int):
    """Run ``steps`` steps; return the plant (closed) and the list of snapshots."""
    with SumoPlant(setup) as plant:
        snaps = [plant.start()]
        for _ in range(steps):
            snap = plant.advance(policy)
            if snap is None:
                break
            snaps.append(snap)
    return plant, snaps


def check_continuity(snaps):
    for a, b in zip(snaps[:-1], snaps[1:], strict=True):
        np.testing.assert_allclose(b.time_s - a.time_s, DT, atol=1e-9)
        moved = b.position_m - a.position_m
        np.testing.assert_allclose(moved, (a.speed_mps + b.speed_mps) / 2 * DT, atol=STEP_TOL_M,
                                   rtol=0)


def check_leader_gap(snaps):
    for s in snaps:
        np.testing.assert_allclose(s.extra["leader_gap_sumo_m"][1:], s.gap_m[1:], atol=GAP_TOL_M,
                                   rtol=0)


@pytest.mark.parametrize("name", ["highway", "ring", "merge"])
def test_every_scenario_runs_a_small_platoon(name):
    setup = setup_for(name)
    plant, snaps = run(setup, zero, 30)
    assert plant.status == "ok" and len(snaps) == 31
    first = snaps[0]
    assert first.time_s == 0.0
    np.testing.assert_allclose(first.position_m, setup.initial_positions_m, atol=1e-9)
    np.testing.assert_allclose(first.speed_mps, setup.initial_speeds_mps, atol=1e-9)
    np.testing.assert_allclose(first.gap_m[1:], 10.0, atol=1e-9)
    assert np.isnan(first.gap_m[0])
    assert snaps[-1].time_s == pytest.approx(3.0)
    assert [e.kind for e in plant.events].count("insertion") == 5
    assert plant.sumo_version()[1].startswith("SUMO 1.28")
    check_continuity(snaps)
    check_leader_gap(snaps)


def proportional(target_mps: float, gain: float = 0.5):
    def policy(t, x, v, a=None):
        return gain * (target_mps - v)
    return policy


def test_ring_position_is_continuous_across_edges_and_loops():
    # start 1.3 km before the end of the first lap: crosses r3->r0 and r0->r1 (and more)
    setup = setup_for("ring", speed_mps=30.0)
    plant, snaps = run(setup, proportional(33.0), 600)  # 60 s, ~1.9 km
    assert plant.status == "ok"
    assert snaps[-1].position_m[-1] - snaps[0].position_m[0] > 2 * 627  # several boundaries
    check_continuity(snaps)
    check_leader_gap(snaps)


def test_merge_position_is_continuous_across_the_ramp_junctions():
    sc = load_scenario(SCENARIOS / "merge")
    x0 = 2900.0 - np.arange(5) * 14.0  # m0 ends at 2950.5 m, m1 (4 lanes) at ~3296 m
    setup = replace(SumoSetup.for_scenario(sc, 5, step_s=DT), initial_positions_m=x0)
    plant, snaps = run(setup, zero, 250)
    assert plant.status in ("ok", "collision")  # background traffic may cut in
    assert snaps[-1].position_m[-1] > 3300.0  # the whole platoon crossed both junctions
    check_continuity(snaps)
    for s in snaps:  # where SUMO's leader is the predecessor, the gaps agree
        ok = ~np.isnan(s.extra["leader_gap_sumo_m"])
        np.testing.assert_allclose(s.extra["leader_gap_sumo_m"][ok], s.gap_m[ok],
                                   atol=GAP_TOL_M)


def test_merge_traffic_leader_meets_background_traffic():
    setup = setup_for("merge", leader_mode="traffic")
    plant, snaps = run(setup, zero, 300)
    lead_v = np.array([s.speed_mps[0] for s in snaps])
    assert lead_v.std() > 0.05  # SUMO's Krauss driver, not a constant command
    follower_v = np.array([s.speed_mps[1:] for s in snaps])
    np.testing.assert_allclose(follower_v, 25.0, atol=1e-9)  # followers hold the command


def test_commanded_acceleration_is_realised_exactly_in_speed_mode_0():
    def policy(t, x, v, a=None):
        return 2.0 * np.sin(0.5 * t + np.arange(5))

    setup = setup_for("highway", accel_max_mps2=2.6, decel_max_mps2=4.5)
    commands = []

    def recording(t, x, v, a=None):
        u = policy(t, x, v)
        commands.append(u)
        return u

    plant, snaps = run(setup, recording, 50)
    realised = np.array([s.accel_mps2 for s in snaps[1:]])
    np.testing.assert_allclose(realised, np.array(commands), atol=1e-9, rtol=0)
    assert not [e for e in plant.events if e.kind == "speed-override"]


def test_commands_are_clipped_and_nonfinite_guarded():
    setup = setup_for("highway", n=3, accel_max_mps2=2.0, decel_max_mps2=3.0)

    def policy(t, x, v, a=None):
        return np.array([np.inf, -50.0, np.nan])

    plant, snaps = run(setup, policy, 10)
    a = np.array([s.accel_mps2 for s in snaps[1:]])
    np.testing.assert_allclose(a[:, 0], 2.0, atol=1e-9)
    np.testing.assert_allclose(a[:, 1], -3.0, atol=1e-9)
    assert np.all(np.isfinite(a[:, 2]))  # NaN: released to SUMO's car following


def test_lag_is_the_exact_first_order_response():
    tau = 0.5
    setup = setup_for("highway", n=2, lag_s=tau)
    plant, snaps = run(setup, lambda t, x, v, a: np.full(2, 1.0), 20)
    a = np.array([s.accel_mps2[0] for s in snaps[1:]])
    k = np.arange(1, 21)
    np.testing.assert_allclose(a, 1 - np.exp(-k * DT / tau), atol=1e-9)


def drive_into_leader(t, x, v, a=None):
    u = np.zeros_like(x)
    u[1] = 2.5
    return u


def test_default_speed_mode_31_clips_unsafe_commands():
    setup = setup_for("highway", n=3, speed_mode=31)
    plant, snaps = run(setup, drive_into_leader, 60)
    assert plant.status == "ok"
    overrides = [e for e in plant.events if e.kind == "speed-override"]
    assert overrides and overrides[0].vehicle == "platoon.1"
    assert min(s.gap_m[1] for s in snaps) > setup.min_gap_m - 0.5  # SUMO kept it safe


def test_collision_at_real_overlap_ends_control():
    setup = setup_for("highway", n=3)
    with SumoPlant(setup) as plant:
        snap = plant.start()
        gaps = [snap.gap_m[1]]
        while snap is not None and snap.time_s < 20:
            snap = plant.advance(drive_into_leader)
            if snap is not None:
                gaps.append(snap.gap_m[1])
        assert snap is None and plant.status == "collision"
        assert plant.advance(drive_into_leader) is None  # stays ended
    assert min(gaps) > 0  # no collision reported while the gap was positive (< minGap too)
    assert min(gaps) < setup.min_gap_m
    assert plant.final_snapshot is not None and plant.final_snapshot.gap_m[1] <= 0
    collisions = [e for e in plant.events if e.kind == "collision"]
    assert len(collisions) == 1
    assert {collisions[0].vehicle, collisions[0].other} == {"platoon.0", "platoon.1"}


def test_arrival_ends_control_cleanly():
    setup = replace(setup_for("highway", n=2),
                    initial_positions_m=np.array([11990.0, 11976.0]))
    plant, snaps = run(setup, zero, 50)
    assert plant.status == "arrived"
    assert any(e.kind == "arrival" and e.vehicle == "platoon.0" for e in plant.events)


def test_outputs_and_emissions(tmp_path):
    setup = setup_for("highway", n=2, log_emissions=True, fcd_output=tmp_path / "fcd.xml",
                      emission_output=tmp_path / "emissions.xml")
    plant, snaps = run(setup, zero, 5)
    assert np.all(snaps[-1].extra["fuel_mg_per_s"] > 0)
    assert np.all(snaps[-1].extra["co2_mg_per_s"] > 0)
    assert "platoon.1" in (tmp_path / "fcd.xml").read_text()
    assert (tmp_path / "emissions.xml").stat().st_size > 0


def test_close_is_idempotent_and_one_plant_at_a_time():
    setup = setup_for("highway", n=2)
    first = SumoPlant(setup)
    first.start()
    second = SumoPlant(setup)
    with pytest.raises(SimulationError, match="another SumoPlant"):
        second.start()
    first.close()
    first.close()
    with SumoPlant(setup) as third:
        assert third.start().time_s == 0.0


# ----------------------------------------------------------------------------- bad input


@pytest.fixture
def base() -> SumoSetup:
    return setup_for("highway")


def start_fails(setup: SumoSetup) -> str:
    with pytest.raises(InputError) as err, SumoPlant(setup) as plant:
        plant.start()
    return str(err.value)


def test_missing_sumocfg(base, tmp_path):
    msg = start_fails(replace(base, sumocfg=tmp_path / "nothing.sumocfg"))
    assert "sumocfg" in msg and "nothing.sumocfg" in msg


def test_malformed_net_shows_sumos_message(base, tmp_path):
    d = tmp_path / "highway"
    shutil.copytree(SCENARIOS / "highway", d)
    net = d / "highway.net.xml"
    net.write_text(net.read_text()[:3000])
    msg = start_fails(replace(base, sumocfg=d / "highway.sumocfg"))
    assert "highway.net.xml" in msg and "line/column" in msg  # SUMO's own text


@pytest.mark.parametrize(
    ("change", "expected"),
    [({"route_id": "no-such-route"}, "unknown route 'no-such-route'"),
     ({"route_id": None, "route_edges": ("h0", "hX")}, "unknown edge 'hX'"),
     ({"lane": 3}, "lane 3 is out of range"),
     ({"initial_positions_m": np.array([12500.0, 12486.0, 12472.0, 12458.0, 12444.0])},
      "beyond the end of the route")],
)
def test_bad_route_lane_and_positions(base, change, expected):
    msg = start_fails(replace(base, **change))
    assert expected in msg and "scenario.toml" in msg


def test_platoon_longer_than_the_road_before_the_leader():
    with pytest.raises(InputError, match="longer than the road"):
        setup_for("highway", n=100)  # 100 x 14 m behind a leader at 1000 m


def test_unknown_sumo_option_shows_sumos_message(base):
    msg = start_fails(replace(base, extra_args=("--no-such-option", "1")))
    assert "no-such-option" in msg and "SUMO said" in msg


def test_released_member_gets_sumos_safety_checks():
    # NaN for the leader in commanded mode: SUMO drives it with speed mode 31, so its
    # Krauss model respects the 33.33 m/s limit (x speedFactor) instead of speeding.
    setup = setup_for("highway", n=2, speed_mps=30.0)
    plant, snaps = run(setup, lambda t, x, v, a: np.array([np.nan, 0.0]), 300)
    assert max(s.speed_mps[0] for s in snaps) < 33.33 * 1.3


@pytest.mark.parametrize("action", ["remove", "teleport"])
def test_collision_with_remove_or_teleport_ends_cleanly(action):
    setup = setup_for("highway", n=3, collision_action=action)
    plant, snaps = run(setup, drive_into_leader, 200)
    assert plant.status == "collision"
    assert any(e.kind == "collision" for e in plant.events)


def test_cut_in_is_reported(tmp_path):
    d = tmp_path / "highway"
    shutil.copytree(SCENARIOS / "highway", d)
    rou = d / "highway.rou.xml"
    # at t = 1 s an outsider appears in the platoon's lane between members 1 and 2
    rou.write_text(rou.read_text().replace(
        "</routes>",
        '    <vehicle id="intruder" route="platoon" depart="1" departLane="1" departPos="958"'
        ' departSpeed="25" insertionChecks="collision"/>\n</routes>'))
    sc = load_scenario(d)
    setup = SumoSetup.for_scenario(sc, 4, spacing_m=40.0, step_s=DT)
    plant, snaps = run(setup, zero, 20)
    cut = [e for e in plant.events if e.kind == "cut-in"]
    assert [(e.vehicle, e.other) for e in cut] == [("platoon.2", "intruder")]
    # while the intruder is there, SUMO's leader of member 2 is not its predecessor
    assert any(np.isnan(s.extra["leader_gap_sumo_m"][2]) for s in snaps)


def test_runs_are_reproducible_per_seed():
    def lead_speeds(seed):
        setup = setup_for("merge", n=3, leader_mode="traffic", seed=seed)
        plant, snaps = run(setup, zero, 100)
        return np.array([s.speed_mps[0] for s in snaps])

    a, b, c = lead_speeds(1), lead_speeds(1), lead_speeds(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_explicit_edges_and_members_starting_on_different_edges():
    # leader on h1, followers on h0 (each member gets the route suffix from its start edge)
    x0 = np.array([4020.0, 4006.0, 3992.0, 3978.0])
    setup = replace(setup_for("highway", n=4), route_id=None, route_edges=("h0", "h1", "h2"),
                    initial_positions_m=x0)
    plant, snaps = run(setup, zero, 20)
    assert plant.status == "ok"
    np.testing.assert_allclose(snaps[0].position_m, x0, atol=1e-9)
    check_continuity(snaps)
    check_leader_gap(snaps)


def test_start_inside_a_junction_moves_to_the_next_edge():
    sc = load_scenario(SCENARIOS / "merge")
    x0 = np.array([2975.0, 2961.0, 2952.0, 2938.0])  # 2952 m is inside junction b
    setup = replace(SumoSetup.for_scenario(sc, 4, step_s=DT), initial_positions_m=x0)
    plant, snaps = run(setup, zero, 20)
    moved = [e for e in plant.events if e.kind == "insertion" and "junction" in e.detail]
    assert [e.vehicle for e in moved] == ["platoon.2"]
    assert 2952.0 < snaps[0].position_m[2] < 2952.0 + 5.0
    check_continuity(snaps)
    check_leader_gap(snaps)


def _highway_with(tmp_path, vehicle_xml: str):
    d = tmp_path / "highway"
    shutil.copytree(SCENARIOS / "highway", d)
    rou = d / "highway.rou.xml"
    rou.write_text(rou.read_text().replace("</routes>", f"    {vehicle_xml}\n</routes>"))
    return load_scenario(d)


def test_collision_teleport_is_an_event_and_loses_no_member_silently():
    """SUMO's teleport action moves the collider away: a 'teleport' event names it."""
    plant, _ = run(setup_for("highway", n=3, collision_action="teleport"), drive_into_leader,
                   200)
    kinds = [(e.kind, e.vehicle) for e in plant.events]
    assert ("collision", "platoon.1") in kinds and ("teleport", "platoon.1") in kinds
    assert kinds.index(("collision", "platoon.1")) < kinds.index(("teleport", "platoon.1"))


def test_emergency_braking_is_an_event(tmp_path):
    """A stopped car 60 m ahead; speed mode 27 lets SUMO brake beyond decel (to its
    emergencyDecel 9 m/s^2): each member braking harder than its decel_max is reported once."""
    sc = _highway_with(tmp_path, '<vehicle id="wall" route="platoon" depart="1" departLane="1" '
                       'departPos="1060" departSpeed="0" insertionChecks="none"><stop '
                       'lane="h0_1" endPos="1061" duration="100"/></vehicle>')
    setup = SumoSetup.for_scenario(sc, 3, step_s=DT, speed_mode=27)
    plant, snaps = run(setup, zero, 60)
    hard = [e for e in plant.events if e.kind == "emergency-brake"]
    assert [e.vehicle for e in hard] == ["platoon.0", "platoon.1", "platoon.2"]
    decel = {e.vehicle: float(e.detail.split()[1]) for e in hard}
    realised = -np.min([s.accel_mps2 for s in snaps], axis=0)
    for i, vid in enumerate(setup.vehicle_ids):
        assert decel[vid] > setup.decel_max_mps2[i]
        assert realised[i] >= decel[vid] - 1e-9
    # in speed mode 0 the law acts unmodified: nothing brakes for it, no such event
    plant0, _ = run(replace(setup, speed_mode=0), zero, 60)
    assert not [e for e in plant0.events if e.kind == "emergency-brake"]
    assert plant0.status == "collision"


def test_background_vehicle_in_the_insertion_footprint_is_removed(tmp_path):
    """A car of the scenario's own traffic that sits where the platoon is inserted (after
    2 s of warm-up) is removed with a 'removal' event, and the platoon starts in formation."""
    sc = _highway_with(tmp_path, '<vehicle id="squatter" route="platoon" depart="0" '
                       'departLane="1" departPos="935" departSpeed="25"/>')
    setup = replace(SumoSetup.for_scenario(sc, 3, step_s=DT), warmup_s=2.0)
    plant, snaps = run(setup, zero, 10)
    removed = [e for e in plant.events if e.kind == "removal"]
    assert [e.vehicle for e in removed] == ["squatter"]
    assert plant.status == "ok"
    np.testing.assert_allclose(snaps[0].gap_m[1:], 10.0, atol=1e-9)
    # without the squatter nothing is removed
    clean = replace(SumoSetup.for_scenario(load_scenario(SCENARIOS / "highway"), 3, step_s=DT),
                    warmup_s=2.0)
    plant, _ = run(clean, zero, 10)
    assert not [e for e in plant.events if e.kind == "removal"]
