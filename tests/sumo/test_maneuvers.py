"""Join, leave, split and merge on SUMO: each completes without a collision, the membership
and the graph change exactly at the logged phase boundaries (checked against SUMO's own
``getLeader`` of every car, and against a Laplacian built here from the logged membership),
new edges start from the gap they have, gaps settle to the policy, and an impossible join
aborts with its reason while the platoon keeps its formation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from platoon import rundir as rd
from platoon.config import load_experiment
from platoon.runner import simulate

EXPERIMENTS = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "experiments"
def run(tmp_path_factory, name: str, overrides: dict, law_hook=None, hook=None):
    exp = load_experiment(EXPERIMENTS / f"{name}.toml", overrides)
    out = tmp_path_factory.mktemp(name)
    res = simulate(exp, out, report=False, law_hook=law_hook, hook=hook)
    return res, res.trajectories, res.events


class Laplacians:
    """A law hook recording, at every step, the Laplacians the law acts on."""

    def __init__(self) -> None:
        self.at: dict[float, list[np.ndarray]] = {}

    def __call__(self, t, protocol) -> None:
        if hasattr(protocol, "pred"):  # a peer: its predecessor and leader graphs
            graphs = [protocol.pred, protocol.lead]
        else:
            graphs = [op.graph for op in protocol.operators]
        self.at[round(t, 6)] = [g.laplacian.toarray() for g in graphs]


@pytest.fixture(scope="module")
def split_merge(tmp_path_factory):
    laps = Laplacians()
    res, traj, ev = run(tmp_path_factory, "split-merge-highway",
                        {"controller": {"topology": "leader-predecessor"},
                         "leader": {"profile": "constant"}, "duration_s": 95.0},
                        law_hook=laps)
    return res, traj, ev, laps


@pytest.fixture(scope="module")
def leave(tmp_path_factory):
    return run(tmp_path_factory, "leave-highway", {"duration_s": 45.0,
                                                   "leader": {"profile": "constant"}})


@pytest.fixture(scope="module")
def join(tmp_path_factory):
    laps = Laplacians()
    res, traj, ev = run(tmp_path_factory, "join-plexe", {"duration_s": 42.0}, law_hook=laps)
    return res, traj, ev, laps


def runs(split_merge, leave, join):
    return {"split-merge": split_merge[:3], "leave": leave[:3], "join": join[:3]}


def test_each_maneuver_completes_without_collision(split_merge, leave, join):
    for name, (res, traj, ev) in runs(split_merge, leave, join).items():
        assert res.status == "ok", name
        assert not (ev.kind == "collision").any(), name
        done = {m["id"]: m["status"] for m in res.metrics.maneuvers}
        assert set(done.values()) == {"completed"}, (name, done)
        assert res.metrics.safety.collisions == 0
        # no overlap anywhere either: every gap to a predecessor, and every radar gap of a
        # vehicle outside the platoons (joiner, leaver, split-off leader), stays positive
        assert (traj.gap_m.dropna() > 0.5).all(), name
        assert (traj.radar_gap_m.dropna() > 0.5).all(), name
        for m in res.metrics.maneuvers:  # the phases ran in order, each one ending
            ran = [p["phase"] for p in m["phases"]]
            assert ran and all(p["outcome"] == "done" for p in m["phases"]), (name, m)


def test_membership_changes_exactly_at_the_logged_boundaries(split_merge, leave, join):
    """The logged membership changes at the ``membership`` events' times and nowhere else,
    and at every row SUMO's own leader of each follower is its logged predecessor."""
    for name, (_, traj, ev) in runs(split_merge, leave, join).items():
        pid = traj.pivot(index="time_s", columns="vehicle", values="platoon_id")
        idx = traj.pivot(index="time_s", columns="vehicle", values="member_index")
        moved = (pid.diff() != 0).any(axis=1) | (idx.diff() != 0).any(axis=1)
        moved.iloc[0] = False
        changes = {round(t, 6) for t in pid.index[moved.to_numpy()]}
        events = {round(t, 6) for t in ev.loc[ev.kind == "membership", "time_s"]}
        assert changes == events and events, (name, changes, events)
        follow = traj[(traj.predecessor >= 0)]
        seen = follow[np.isfinite(follow.sumo_leader)]
        assert len(seen) > 0.95 * len(follow), name  # SUMO saw a leader nearly everywhere
        bad = seen[seen.sumo_leader != seen.predecessor]
        assert bad.empty, (name, bad[["time_s", "vehicle", "predecessor", "sumo_leader"]])


def test_a_new_edge_starts_from_the_gap_it_has(split_merge, leave, join):
    """Bumpless switching: where a follower's predecessor changes, its spacing error against
    the manoeuvre's reference is 0 at that step (the reference then moves at the rate)."""
    for name, (_, traj, _) in runs(split_merge, leave, join).items():
        wide = traj.pivot(index="time_s", columns="vehicle", values="predecessor")
        err = traj.pivot(index="time_s", columns="vehicle", values="spacing_error_m")
        switched = (wide.diff() != 0) & wide.notna() & (wide >= 0)
        switched.iloc[0] = False
        assert switched.values.any(), name
        assert np.nanmax(np.abs(err.values[switched.values])) < 1e-9, name


def test_gaps_settle_to_the_policy(split_merge, leave, join):
    """From the end of the last manoeuvre to the end of the run every follower stays within
    the manoeuvre's stated tolerance (``tolerance_m``) of the policy's gap, and the
    reference is the policy's again (constant leaders here: the shipped files' sinusoid
    keeps the errors oscillating by about 0.6 m, manoeuvre or not)."""
    for name, (res, traj, _) in runs(split_merge, leave, join).items():
        exp = res.experiment
        tol = max(m.tolerance_m for m in exp.maneuvers)
        end = max(m["end_s"] for m in res.metrics.maneuvers)
        after = traj[(traj.time_s >= end - 1e-9) & (traj.predecessor >= 0)]
        assert after.time_s.nunique() > 20, name
        spacing = np.asarray(exp.platoon.spacing_m, float)[0]
        assert np.allclose(after.desired_gap_m, spacing, atol=1e-9), name
        worst = np.abs(after.gap_m - spacing).max()
        assert worst <= tol, (name, worst)
        assert after.groupby("time_s").size().min() >= 6, name


def wide(traj: pd.DataFrame, column: str) -> np.ndarray:
    """``column`` as a (steps, vehicles) array, time-major."""
    return traj.pivot(index="time_s", columns="vehicle", values=column).to_numpy()


_BUILT: dict = {}


def expected_laplacian(pid: np.ndarray, idx: np.ndarray, topology: str) -> np.ndarray:
    """The Laplacian of one step's logged membership (platoon and index of every vehicle),
    built here from its definition: each follower listens to the member one index ahead in
    its platoon (and, leader-predecessor, to the member of index 0); built once per
    membership (a few per run), compared at every step."""
    key = (pid.tobytes(), idx.tobytes(), topology)
    if key not in _BUILT:
        _BUILT[key] = _build_laplacian(pid, idx, topology)
    return _BUILT[key]


def _build_laplacian(pid: np.ndarray, idx: np.ndarray, topology: str) -> np.ndarray:
    n = pid.size
    w = np.zeros((n, n))
    for i in np.flatnonzero(idx >= 1):
        same = pid == pid[i]
        w[i, np.flatnonzero(same & (idx == idx[i] - 1))[0]] += 1.0
        if topology == "leader-predecessor":
            w[i, np.flatnonzero(same & (idx == 0))[0]] += 1.0
    return np.diag(w.sum(axis=1)) - w


def test_the_law_uses_the_logged_membership_laplacian_at_every_step(split_merge):
    """Leader-predecessor topology through a split and a merge: at every step both of the
    compositional law's operators act on the Laplacian of the membership logged then."""
    _, traj, _, laps = split_merge
    times = np.sort(traj.time_s.unique())
    pid, idx = wide(traj, "platoon_id"), wide(traj, "member_index")
    segments = []
    for k, t in enumerate(times):
        want = expected_laplacian(pid[k], idx[k], "leader-predecessor")
        for lap in laps.at[round(t, 6)]:
            np.testing.assert_array_equal(lap, want, err_msg=f"t = {t}")
        if not segments or not np.array_equal(segments[-1], want):
            segments.append(want)
    assert len(times) > 900
    # before the split, between split and merge, after the merge (the same as before)
    assert len(segments) == 3 and np.array_equal(segments[0], segments[2])


def test_a_peer_follows_the_membership_at_every_step(join):
    """PATH's CACC through the join: its predecessor and leader graphs are the logged
    membership's at every step (the joiner in from the logged boundary on)."""
    _, traj, _, laps = join
    times = np.sort(traj.time_s.unique())
    pid, idx = wide(traj, "platoon_id"), wide(traj, "member_index")
    n = pid.shape[1]
    for k, t in enumerate(times):
        pred_want = expected_laplacian(pid[k], idx[k], "predecessor")
        lead_want = expected_laplacian(pid[k], idx[k], "leader-predecessor") - pred_want
        got_pred, got_lead = laps.at[round(t, 6)]
        np.testing.assert_array_equal(got_pred, pred_want, err_msg=f"t = {t}")
        np.testing.assert_array_equal(got_lead, lead_want, err_msg=f"t = {t}")
    joined = traj[(traj.vehicle == n - 1) & (traj.platoon_id == 0)]
    assert not joined.empty and joined.member_index.eq(3).all()


def test_the_plexe_join_opens_and_closes_the_gap(join):
    """How far the gap opens and how the join's phases go (README's Plexe comparison)."""
    res, traj, ev, _ = join
    m = res.metrics.maneuvers[0]
    phases = [p["phase"] for p in m["phases"]]
    assert phases == ["approach", "open-gap", "lane-change", "close-gap"]
    opened = m["phases"][1]["end_s"]
    gap = traj[(traj.vehicle == 3) & (np.isclose(traj.time_s, opened))]
    # platoon.3 opened to 2 gap_m + length - tolerance = 23 m (Plexe: more than 22 m)
    x = traj.pivot(index="time_s", columns="vehicle", values="position_m")
    front_gap = x.loc[x.index[np.isclose(x.index, opened)][0], 2] - 4.0 - \
        x.loc[x.index[np.isclose(x.index, opened)][0], 3]
    assert 23.0 <= front_gap < 24.0, front_gap
    assert gap.predecessor.iloc[0] == 2
    assert m["min_gap_m"] > 2.0
    assert m["members"]["platoon.1"]["peak_abs_spacing_error_m"] < 1e-6  # ahead: untouched


def test_an_impossible_join_aborts_and_the_platoon_keeps_its_formation(tmp_path):
    """The target lane full: three strangers drive right behind the platoon's tail, in its
    lane; the joiner reaches its place beside them, finds no room, and the join aborts
    after its timeout with that reason; the membership never changes and every member's
    spacing error stays at rounding level (constant leader)."""
    from platoon.config import experiment_from_dict

    exp = experiment_from_dict({
        "name": "full", "plant": "sumo", "duration_s": 30.0, "step_s": 0.1,
        "platoon": {"size": 4, "length_m": 5.0, "spacing_m": 10.0},
        "leader": {"profile": "constant", "speed_mps": 25.0},
        "sumo": {"scenario": "highway"}, "output": {"report": False},
        "joiners": [{"id": "joiner", "lane": 2, "offset_m": -90.0}],
        "maneuvers": [{"id": "j", "kind": "join", "vehicle": "joiner", "position": "back",
                       "start_s": 3.0, "gap_m": 10.0, "phase_timeout_s": 8.0,
                       "tolerance_m": 1.0}],
    })

    def strangers(k, snap):
        """Three cars added on the free right lane, then moved (``vehicle.moveTo``) 9 m
        behind the tail's rear into the platoon's lane, 7 m apart, at its speed."""
        import libsumo

        veh = libsumo.vehicle
        tail = "platoon.3"
        if k == 0:
            for j in range(3):
                vid = f"stranger.{j}"
                veh.add(vid, veh.getRouteID(tail), depart="now", departLane="0",
                        departPos=str(veh.getLanePosition(tail) - 40.0 - 30.0 * j),
                        departSpeed="25")
        if k == 20:
            pos = veh.getLanePosition(tail) - 5.0 - 9.0
            for j in range(3):
                vid = f"stranger.{j}"
                veh.setSpeedMode(vid, 0)
                veh.setLaneChangeMode(vid, 0)
                veh.moveTo(vid, veh.getLaneID(tail), pos - j * 12.0)
                veh.setSpeed(vid, 25.0)

    res = simulate(exp, tmp_path / "run", report=False, hook=strangers)
    ev, traj = res.events, res.trajectories
    m = res.metrics.maneuvers[0]
    assert m["status"] == "aborted"
    assert m["reason"].startswith("target lane 1 full: stranger.")
    assert [p["phase"] for p in m["phases"]] == ["approach", "lane-change"]
    assert m["phases"][1]["outcome"] == "aborted"
    assert 8.0 <= m["phases"][1]["duration_s"] <= 8.2
    assert not (ev.kind == "membership").any()
    members = traj[traj.vehicle.between(1, 3)]
    assert members.platoon_id.eq(0).all()
    assert np.abs(members.spacing_error_m).max() < 1e-6
    joiner = traj[traj.vehicle == 4]
    after = joiner[joiner.time_s > m["end_s"] + 0.05]
    assert after.command_mps2.isna().all() and len(after) > 100  # released to SUMO
    assert res.status == "ok" and not (ev.kind == "collision").any()
    assert (rd.EVENTS and (tmp_path / "run" / rd.METRICS).exists())


def test_a_closing_gap_lags_its_ramp_as_the_closed_loop_says(leave):
    """The leaver's follower closes its gap at ``gap_rate_mps = r`` under the compositional
    law with unit gains and ideal sensing: its relative position obeys
    ``y'' = -(k1 + k2) y' - k1 k2 (y - D(t))`` (paper eq. second-controller on a path), so
    on a ramp of ``D`` at rate ``r`` it settles ``(k1 + k2) / (k1 k2) r = 2 r`` behind the
    reference (the double pole at -1 leaves ``t e^-t`` of the start: < 0.3 % after 8 s)."""
    res, traj, _ = leave
    rate = res.experiment.maneuvers[0].gap_rate_mps
    closer = traj[traj.vehicle == 5].set_index("time_s")
    ramping = closer.desired_gap_m.diff().abs() > 1e-9
    t = closer.index[ramping.to_numpy()]
    start, end = t.min(), t.max()
    assert 14.0 < end - start < 16.0  # 25 m down to 10 m at 1 m/s
    window = closer.loc[start + 8.0: end - 0.1, "spacing_error_m"]
    assert len(window) > 50
    np.testing.assert_allclose(window.to_numpy(), 2.0 * rate, atol=0.01)


@pytest.mark.parametrize("where, offset, order", [
    ("front", -30.0, [4, 0, 1, 2, 3]), ("back", -10.0, [0, 1, 2, 3, 4])])
def test_joins_at_the_front_and_the_back(tmp_path, where, offset, order):
    """A join at the front hands the leader's profile to the joiner (the old leader follows
    it under the law); one at the back opens no gap.  Both end in formation, and SUMO's own
    leader of every follower is its logged predecessor throughout."""
    from platoon.config import experiment_from_dict

    exp = experiment_from_dict({
        "name": where, "plant": "sumo", "duration_s": 45.0, "step_s": 0.1,
        "platoon": {"size": 4, "length_m": 5.0, "spacing_m": 10.0},
        "leader": {"profile": "constant", "speed_mps": 25.0},
        "sumo": {"scenario": "highway"}, "output": {"report": False},
        "joiners": [{"id": "joiner", "lane": 2, "offset_m": offset}],
        "maneuvers": [{"id": "j", "kind": "join", "vehicle": "joiner", "position": where,
                       "start_s": 1.0}],
    })
    res = simulate(exp, tmp_path / where, report=False)
    traj = res.trajectories
    m = res.metrics.maneuvers[0]
    assert res.status == "ok" and m["status"] == "completed"
    assert [p["phase"] for p in m["phases"]] == ["approach", "lane-change", "close-gap"]
    last = traj[traj.time_s == traj.time_s.max()].sort_values("member_index")
    assert last.vehicle.tolist() == order
    follow = traj[traj.predecessor >= 0]
    seen = follow[np.isfinite(follow.sumo_leader)]
    assert len(seen) > 0.95 * len(follow) and (seen.sumo_leader == seen.predecessor).all()
    after = traj[(traj.time_s >= m["end_s"]) & (traj.predecessor >= 0)]
    assert np.abs(after.gap_m - 10.0).max() <= exp.maneuvers[0].tolerance_m
    head = traj[(traj.vehicle == order[0]) & (traj.time_s > m["end_s"])]
    assert np.abs(head.command_mps2).max() < 1e-12  # the profile (constant speed) drives it


EXIT_NET = {
    "n.nod.xml": '<nodes><node id="a" x="0" y="0"/><node id="b" x="1500" y="0"/>'
                 '<node id="c" x="3000" y="0"/><node id="x" x="1800" y="-150"/></nodes>',
    "n.edg.xml": '<edges><edge id="ab" from="a" to="b" numLanes="2" speed="33.33"/>'
                 '<edge id="bc" from="b" to="c" numLanes="2" speed="33.33"/>'
                 '<edge id="bx" from="b" to="x" numLanes="1" speed="33.33"/></edges>',
    "n.con.xml": '<connections><connection from="ab" to="bc" fromLane="0" toLane="0"/>'
                 '<connection from="ab" to="bc" fromLane="1" toLane="1"/>'
                 '<connection from="ab" to="bx" fromLane="0" toLane="0"/></connections>',
    "n.sumocfg": '<configuration><input><net-file value="n.net.xml"/></input>'
                 '</configuration>',
}


def test_a_member_leaves_at_an_exit_edge(tmp_path):
    """A two-lane road with an exit (built here with netconvert): the third car changes to
    the right lane, is routed to the exit edge and leaves the simulation there, which ends
    nothing: its rows are NaN from then on and the platoon drives on in formation."""
    import subprocess

    from platoon.config import experiment_from_dict
    from platoon.scenarios import _sumo_tool

    for name, text in EXIT_NET.items():
        (tmp_path / name).write_text(text)
    exe, env = _sumo_tool("netconvert")
    subprocess.run([str(exe), "-n", "n.nod.xml", "-e", "n.edg.xml", "-x", "n.con.xml", "-o",
                    "n.net.xml", "--no-turnarounds"], cwd=tmp_path, env=env, check=True,
                   capture_output=True)
    exp = experiment_from_dict({
        "name": "exit", "plant": "sumo", "duration_s": 70.0, "step_s": 0.1,
        "platoon": {"size": 4, "length_m": 5.0, "spacing_m": 10.0},
        "leader": {"profile": "constant", "speed_mps": 25.0},
        "sumo": {"sumocfg": str(tmp_path / "n.sumocfg"), "edges": ["ab", "bc"], "lane": 1,
                 "depart_pos_m": 200.0},
        "output": {"report": False},
        "maneuvers": [{"id": "l", "kind": "leave", "vehicle": "platoon.2", "lane": 0,
                       "exit_edge": "bx", "start_s": 5.0}],
    })
    res = simulate(exp, tmp_path / "run", report=False)
    ev, traj = res.events, res.trajectories
    assert res.status == "ok" and res.metrics.maneuvers[0]["status"] == "completed"
    gone = ev[(ev.kind == "exit") & ev.detail.str.startswith("left the simulation")]
    assert len(gone) == 1 and gone.vehicle.iloc[0] == "platoon.2"
    t_gone = float(gone.time_s.iloc[0])
    leaver = traj[traj.vehicle == 2]
    assert leaver[leaver.time_s > t_gone + 0.05].position_m.isna().all()
    assert leaver[leaver.time_s < t_gone - 0.05].position_m.notna().all()
    last = traj[traj.time_s == traj.time_s.max()]
    assert sorted(last[last.platoon_id == 0].vehicle) == [0, 1, 3]
    assert np.abs(last.gap_m.dropna() - 10.0).max() < 0.5


def test_a_distance_trigger_starts_the_join_when_the_joiner_is_that_close(tmp_path):
    """``within_m``: a joiner 3 m/s faster than the platoon, 60 m behind its place, drives
    at its own speed until it is within 20 m of that place; then the join starts."""
    from platoon.config import experiment_from_dict

    exp = experiment_from_dict({
        "name": "trigger", "plant": "sumo", "duration_s": 40.0, "step_s": 0.1,
        "platoon": {"size": 3, "length_m": 5.0, "spacing_m": 10.0},
        "leader": {"profile": "constant", "speed_mps": 25.0},
        "sumo": {"scenario": "highway"}, "output": {"report": False},
        "joiners": [{"id": "joiner", "lane": 2, "offset_m": -105.0, "speed_mps": 28.0}],
        "maneuvers": [{"id": "j", "kind": "join", "vehicle": "joiner", "position": "back",
                       "gap_m": 10.0, "within_m": 20.0}],
    })
    res = simulate(exp, tmp_path / "run", report=False)
    ev, traj = res.events, res.trajectories
    started = float(ev.loc[(ev.kind == "maneuver") & ev.detail.str.contains("started"),
                           "time_s"].iloc[0])
    x = traj.pivot(index="time_s", columns="vehicle", values="position_m")
    place = x[2] - 5.0 - 10.0  # 10 m behind the tail's rear
    off = (place - x[3]).abs()
    assert off.loc[started] <= 20.0 < off.loc[round(started - 0.1, 6)]
    assert 10.0 < started < 20.0  # (60 - 5 - 20) m at 3 m/s, give or take the start
    assert res.metrics.maneuvers[0]["status"] == "completed"
