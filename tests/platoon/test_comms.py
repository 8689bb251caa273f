"""The V2V / sensing model: age-compensated beacons, one loss draw per packet, the delay
exactly as configured, and the leader's disturbance as written."""

import numpy as np
import pytest
from scipy import stats

import controllers as ctl
from platoon.comms import V2VLink
from platoon.config import experiment_from_dict
from platoon.runner import simulate


def experiment(**over):
    d = {"name": "comms", "plant": "ideal", "duration_s": 60.0, "step_s": 0.01,
         "platoon": {"size": 4, "spacing_m": 10.0, "length_m": 5.0},
         "leader": {"profile": "constant", "speed_mps": 30.0},
         "controller": {"protocol": "compositional", "topology": "predecessor"},
         "comms": {"enabled": True, "beacon_interval_s": 0.1, "radar": True},
         "output": {"report": False}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)


@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "lookahead",
                                      "leader-predecessor"])
@pytest.mark.parametrize(("beacon_s", "delay_s", "radar"),
                         [(0.01, 0.0, True), (0.1, 0.0, True), (1.0, 0.3, True),
                          (0.2, 0.1, False)])
def test_a_platoon_in_formation_stays_in_formation(tmp_path, topology, beacon_s, delay_s,
                                                   radar):
    """Behind a constant-speed leader a platoon in perfect formation must stay there whatever
    the beacon interval and delay: the receivers predict the senders' positions to the
    current time (stale absolute positions gave 4.9 m/s^2 and 19 % saturated steps)."""
    exp = experiment(controller={"topology": topology},
                     comms={"beacon_interval_s": beacon_s, "delay_s": delay_s, "radar": radar})
    traj = simulate(exp, tmp_path / "run").trajectories
    followers = traj[traj.vehicle != 0]
    assert followers.command_mps2.abs().max() < 1e-9
    assert followers.spacing_error_m.abs().max() < 1e-9


@pytest.mark.parametrize("protocol", ["conventional", "naive"])
def test_formation_is_kept_by_every_protocol(tmp_path, protocol):
    exp = experiment(controller={"protocol": protocol, "topology": "bidirectional"},
                     comms={"beacon_interval_s": 0.2, "delay_s": 0.1})
    traj = simulate(exp, tmp_path / "run").trajectories
    followers = traj[traj.vehicle != 0]
    assert followers.command_mps2.abs().max() < 1e-9
    assert followers.spacing_error_m.abs().max() < 1e-9


def test_every_protocol_reads_the_same_channel(tmp_path):
    """One loss draw per packet (sender, beacon), shared by every operator and signal that
    reads it: each protocol's realised loss lies in the binomial 99 % interval of the
    configured loss, and all protocols see the same packets (per query, the compositional
    and naive laws received 75 % of speed packets and the conventional law 50 %)."""
    loss = 0.5
    shares = {}
    for protocol in ("compositional", "conventional", "naive"):
        exp = experiment(duration_s=30.0, step_s=0.05, controller={"protocol": protocol},
                         leader={"profile": "sinusoid", "amplitude_mps": 1.0},
                         comms={"beacon_interval_s": 0.1, "delay_s": 0.1, "loss": loss,
                                "radar": False})
        comms = simulate(exp, tmp_path / protocol).metrics["comms"]
        for signal in ("position", "speed"):
            s = comms["signals"][signal]
            lo, hi = stats.binom.interval(0.99, s["sent"], 1 - loss)
            assert lo <= s["delivered"] <= hi, (protocol, signal, s)
            assert s["loss_share"] == pytest.approx(1 - s["delivered"] / s["sent"])
        assert comms["packets_sent"] == 4 * 299  # 4 senders, beacons due by t = 29.9 s
        shares[protocol] = comms["signals"]["speed"]["delivered"]
    assert len(set(shares.values())) == 1, shares


class _Path:
    """Two vehicles, 1 listens to 0 (edge rows=[1], cols=[0])."""

    graph = ctl.predecessor_following(2)


@pytest.mark.parametrize("delay_steps", [0, 1, 3])
def test_the_delay_is_exactly_the_configured_one(delay_steps):
    """Vehicle 0 moves with a time-varying acceleration; at every step, vehicle 1 must read
    exactly the constant-acceleration prediction of the packet sent delay_s ago: a delay one
    step short (or long) reads another packet and fails."""
    h = 0.1
    link = V2VLink(2, h, delay_s=delay_steps * h, radar=False, seed=1)
    g = _Path.graph
    x = lambda t: 3.0 * t + 0.5 * t**3  # noqa: E731
    v = lambda t: 3.0 + 1.5 * t**2  # noqa: E731
    a = lambda t: 3.0 * t  # noqa: E731
    for k in range(40):
        t = k * h
        state = [np.array([f(t), 0.0]) for f in (x, v, a)]
        link.begin_step(k, t, *state)
        pos = link.neighbours("position", state[0], g)[0]
        spd = link.neighbours("speed", state[1], g)[0]
        acc = link.neighbours("acceleration", state[2], g)[0]
        link.end_evaluation()
        tb = max(k - delay_steps, 0) * h
        age = t - tb
        assert acc == pytest.approx(a(tb), abs=1e-12)
        assert spd == pytest.approx(v(tb) + a(tb) * age, abs=1e-12)
        assert pos == pytest.approx(x(tb) + v(tb) * age + 0.5 * a(tb) * age**2, abs=1e-12)


def test_intermediate_values_are_those_of_the_packet():
    """A law's intermediate value (the compositional L1x) travels in the packet of the step
    that computed it and is held until the next packet arrives."""
    h = 0.1
    link = V2VLink(2, h, delay_s=2 * h, beacon_interval_s=3 * h, radar=False)
    g = _Path.graph
    sent = {}
    for k in range(20):
        link.begin_step(k, k * h, np.zeros(2), np.zeros(2), np.zeros(2))
        got = link.neighbours("L1x", np.array([float(k), 0.0]), g)[0]
        link.end_evaluation()
        if k % 3 == 0:
            sent[k] = float(k)
        newest = max((s for s in sent if s + 2 <= k), default=None)
        assert got == (sent[newest] if newest is not None else 0.0), k


def test_radar_reads_the_current_predecessor_and_v2v_the_others():
    h = 0.1
    link = V2VLink(3, h, delay_s=h, radar=True)
    g = ctl.leader_predecessor(3)  # 1 <- 0; 2 <- 0, 2 <- 1
    x0 = np.array([100.0, 80.0, 60.0])
    v0 = np.array([20.0, 20.0, 20.0])
    link.begin_step(0, 0.0, x0, v0, np.zeros(3))
    link.end_evaluation()
    x1 = x0 + v0 * h + np.array([0.5, 0.0, 0.0])  # the leader jumps ahead by 0.5 m
    link.begin_step(1, h, x1, v0, np.zeros(3))
    got = link.neighbours("position", x1, g)
    for e, (r, c) in enumerate(zip(g.rows, g.cols, strict=True)):
        if c == r - 1:  # predecessor: radar, current
            assert got[e] == x1[c]
        else:  # the leader seen by vehicle 2: the packet of t = 0 predicted to t = h
            assert got[e] == pytest.approx(x0[c] + v0[c] * h)


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_the_leader_brakes_as_its_profile_says_whatever_the_lag(tmp_path, integrator):
    """The followers' actuator lag does not act on the leader: a profile braking at 6 m/s^2
    brakes the leader at 6 m/s^2 (with lag on the leader, 7.8 m/s^2 was realised)."""
    exp = experiment(duration_s=10.0, step_s=0.1, ideal={"integrator": integrator},
                     leader={"profile": "braking", "speed_mps": 30.0, "decel_mps2": 6.0,
                             "start_s": 2.0, "step_to_mps": 12.0},
                     platoon={"decel_max_mps2": 9.0}, actuation={"lag_s": 0.5},
                     comms={"enabled": False})
    traj = simulate(exp, tmp_path / "run").trajectories
    lead = traj[traj.vehicle == 0]
    accel = lead.accel_mps2.to_numpy()[:-1]
    t = lead.time_s.to_numpy()[:-1]
    assert accel.min() == pytest.approx(-6.0, abs=1e-9)
    braking = (t >= 2.0 - 1e-9) & (t < 5.0 - 1e-9)
    np.testing.assert_allclose(accel[braking], -6.0, atol=1e-9)
    np.testing.assert_allclose(accel[~braking], 0.0, atol=1e-9)
    np.testing.assert_allclose(lead.speed_mps.iloc[-1], 12.0, atol=1e-9)


@pytest.mark.parametrize("plant", ["zoh", "sumo"])
def test_a_sampled_leader_follows_its_profile_at_every_step_end(tmp_path, plant):
    """On a sampled plant the leader is commanded the profile's mean acceleration over each
    step, so its speed at every step end is the profile's, in closed form: a sinusoid and a
    brake starting between two steps (the acceleration at the step's start would drift)."""
    w = 2 * np.pi * 0.3
    kw = {"plant": "sumo", "sumo": {"scenario": "highway"}} if plant == "sumo" else \
        {"ideal": {"integrator": "zoh"}}
    exp = experiment(duration_s=12.0, step_s=0.1, comms={"enabled": False},
                     leader={"profile": "sinusoid", "speed_mps": 20.0, "amplitude_mps": 2.0,
                             "frequency_hz": 0.3, "start_s": 1.05},
                     platoon={"accel_max_mps2": 9.0, "decel_max_mps2": 9.0}, **kw)
    lead = simulate(exp, tmp_path / "sin").trajectories.query("vehicle == 0")
    t = lead.time_s.to_numpy()
    expected = 20.0 + 2.0 * np.sin(w * np.clip(t - 1.05, 0.0, None))
    np.testing.assert_allclose(lead.speed_mps.to_numpy(), expected, atol=1e-9)
    exp = experiment(duration_s=8.0, step_s=0.1, comms={"enabled": False},
                     leader={"profile": "braking", "speed_mps": 30.0, "decel_mps2": 6.0,
                             "start_s": 2.05, "step_to_mps": 12.0},
                     platoon={"decel_max_mps2": 9.0}, **kw)
    lead = simulate(exp, tmp_path / "brake").trajectories.query("vehicle == 0")
    t = lead.time_s.to_numpy()
    expected = np.clip(30.0 - 6.0 * np.clip(t - 2.05, 0.0, None), 12.0, None)
    np.testing.assert_allclose(lead.speed_mps.to_numpy(), expected, atol=1e-9)
