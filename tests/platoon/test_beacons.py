"""What a beacon carries and how the peers read it (platoon.beacons, V2VLink.held), checked
against the packets written out by hand and against the law recomputed from the logged
run."""

import numpy as np
import pytest

import controllers as ctl
from controllers.peers import PathCACC
from platoon.comms import V2VLink
from platoon.config import experiment_from_dict
from platoon.runner import simulate

G = ctl.predecessor_following(2)


@pytest.mark.parametrize(("delay", "beacon", "field", "signal"), [
    (0, 1, "controller", "command"), (2, 1, "measured", "acceleration"),
    (0, 4, "controller", "command"), (1, 3, "measured", "acceleration")])
def test_held_is_the_newest_packet_as_sent(delay, beacon, field, signal):
    """held() returns the packet sent at the last beacon at least `delay` steps ago: its
    time, its position (less the offset), speed and accelerations, with no age compensation
    and no radar; 'acceleration' reads the field comms.beacon_acceleration names, for
    neighbours() too, whose prediction uses the measured one."""
    h = 0.1
    link = V2VLink(2, h, delay_s=delay * h, beacon_interval_s=beacon * h, radar=True,
                   offsets=np.array([0.0, -9.0]), beacon_acceleration=field)
    assert link.acceleration_signal == signal
    sent = {}
    for k in range(30):
        t = k * h
        x = np.array([100.0 + 3 * t + t**2, 0.0])
        v = np.array([3.0 + 2 * t, 0.0])
        a = np.array([np.sin(t), 0.0])
        u = np.array([np.cos(t), 0.0])
        sent[k] = (t, x[0], v[0], a[0], u[0])
        link.begin_step(k, t, x, v, a, u)
        got = {s: link.held(s, G)[0] for s in ("time", "position", "speed", "acceleration",
                                               "command")}
        kb = max(0, (k - delay) // beacon * beacon)  # the newest packet delivered by k
        tb, xb, vb, ab, ub = sent[kb]
        assert got == pytest.approx({"time": tb, "position": xb - 0.0, "speed": vb,
                                     "acceleration": ab, "command": ub}, abs=1e-12)
        read = link.neighbours("acceleration", a, G)[0]
        assert read == pytest.approx(ub if field == "controller" else ab, abs=1e-12)
        # the radar reads the predecessor now; held() the packet, however old
        assert link.neighbours("speed", v, G)[0] == pytest.approx(v[0], abs=1e-12)
        link.end_evaluation()


def path_run(tmp_path, field: str):
    exp = experiment_from_dict({
        "name": f"path-{field}", "plant": "ideal", "duration_s": 12.0, "step_s": 0.1,
        "ideal": {"integrator": "zoh"},
        "platoon": {"size": 3, "length_m": 4.0, "spacing_m": 5.0, "accel_max_mps2": 2.5,
                    "decel_max_mps2": 9.0},
        "leader": {"profile": "braking", "speed_mps": 30.0, "start_s": 2.0,
                   "decel_mps2": 4.0, "step_to_mps": 10.0},
        "controller": {"protocol": "path-cacc"},
        "comms": {"enabled": False, "beacon_acceleration": field},
        "actuation": {"lag_s": 0.5, "leader_lag_s": 0.5},
        "output": {"report": False}})
    return simulate(exp, tmp_path / exp.name).trajectories


@pytest.mark.parametrize("field", ["controller", "measured"])
def test_path_without_comms_reads_the_leaders_command(tmp_path, field):
    """comms.enabled = false gives the peers an ideal link: follower 1 of PATH's CACC reads
    its leader's last command (or its measured acceleration), not a 0 of the law's own
    memory. Its command is recomputed here from the logged run with Rajamani's gains:
    u_1(k) = (a1 + a2) u_0(k-1) + (a3 + a4)(v_1 - v_0)(k) - a5 e_1(k)."""
    tr = path_run(tmp_path, field)
    lead = tr[tr.vehicle == 0].reset_index(drop=True)
    one = tr[tr.vehicle == 1].reset_index(drop=True)
    a1, a2, a3, a4, a5 = PathCACC(3, np.zeros(3)).alpha
    ahead = (lead.command_mps2 if field == "controller" else lead.accel_mps2).shift(1)
    ahead = ahead.fillna(0.0).to_numpy()
    want = ((a1 + a2) * ahead + (a3 + a4) * (one.speed_mps - lead.speed_mps).to_numpy()
            - a5 * one.spacing_error_m.to_numpy())
    np.testing.assert_allclose(one.command_mps2.to_numpy(), want, atol=1e-9)
    assert np.abs(ahead).max() > 3.0  # the leader's braking is really fed forward
