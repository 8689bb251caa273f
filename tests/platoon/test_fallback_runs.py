"""Graceful degradation on both plants: when a law switches, when it switches back, what the
desired gap does in between, that a perfect link never switches, and that every controller
of a comparison meets the same packets."""

from __future__ import annotations

import numpy as np
import pytest

from platoon.config import experiment_from_dict
from platoon.runner import simulate, with_protocol

STEP, BEACON, DELAY, MAX_AGE, RECOVER = 0.1, 0.2, 0.1, 0.55, 1.5
OUTAGE = (5.0, 7.0)
RATE = 3.0
#: acc's fallback policy 2 m + 0.4 s v: from 8 m to ~12 m at 3 m/s, reached within the outage
ACC = {"headway_s": 0.4, "standstill_m": 2.0, "gap_rate_mps": RATE}


def experiment(plant: str, **over):
    d = {"name": "fallback", "plant": plant, "duration_s": 20.0, "step_s": STEP, "seed": 3,
         "platoon": {"size": 5, "length_m": 4.0, "spacing_m": 8.0, "decel_max_mps2": 9.0},
         "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 2.0,
                    "frequency_hz": 0.2, "start_s": 2.0},
         "controller": {"protocol": "compositional", "topology": "predecessor"},
         "comms": {"enabled": True, "beacon_interval_s": BEACON, "delay_s": DELAY,
                   "channel": {"models": ["outages"],
                               "outages": [{"start_s": OUTAGE[0], "end_s": OUTAGE[1]}]}},
         "actuation": {"lag_s": 0.2},
         "ideal": {"integrator": "zoh"}, "sumo": {"scenario": "highway"},
         "output": {"report": False}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)


def _schedule():
    """From the beacon schedule alone: the send time of the last packet received before
    the outage, and when packets arrive again (independent of the code under test)."""
    sends = np.round(np.arange(0, 20, BEACON), 9)
    arrive = np.round(sends + DELAY, 9)
    lost = ((sends >= OUTAGE[0]) & (sends < OUTAGE[1])) | \
           ((arrive >= OUTAGE[0]) & (arrive < OUTAGE[1]))
    last = sends[(~lost) & (arrive < OUTAGE[0])].max()
    back = arrive[(~lost) & (sends >= OUTAGE[0])].min()
    return float(last), float(back)


CASES = [("compositional", "predecessor", "acc"), ("ploeg-cacc", "predecessor", "estimated"),
         ("compositional", "leader-predecessor", "drop-edges")]


@pytest.mark.parametrize("plant", ["ideal", "sumo"])
@pytest.mark.parametrize(("protocol", "topology", "mode"), CASES,
                         ids=[c[2] for c in CASES])
def test_switch_times_hysteresis_and_the_desired_gap(tmp_path, plant, protocol, topology,
                                                     mode):
    """Outage of every radio from 5 to 7 s (beacons every 0.2 s, delay 0.1 s): every
    vehicle that needs V2V falls back within one beacon interval after its newest packet
    passed max_age_s, not before; none switches back before its packets have been fresh
    for recover_after_s; with acc the desired gap moves by at most gap_rate * dt per step
    beyond what the policy's own speed term moves it, and reaches the fallback policy."""
    fallback = {"mode": mode, "max_age_s": MAX_AGE, "recover_after_s": RECOVER,
                **(ACC if mode == "acc" else {})}
    exp = experiment(plant, controller={"topology": topology, "fallback": fallback})
    exp = with_protocol(exp, protocol)
    res = simulate(exp, tmp_path / "run")
    last, back = _schedule()
    ev = res.events
    fb, rc = ev[ev.kind == "fallback"], ev[ev.kind == "recover"]
    followers = set(exp.platoon.ids[1:])
    assert set(fb.vehicle) == followers and set(rc.vehicle) == followers
    exceeded = last + MAX_AGE
    assert (fb.time_s > exceeded).all() and (fb.time_s <= exceeded + BEACON + 1e-9).all()
    assert (rc.time_s >= back + RECOVER - 1e-9).all()
    if mode != "acc":  # released at the first step after the hold
        assert (rc.time_s <= back + RECOVER + STEP + 1e-9).all()
    tr = res.trajectories
    f = tr[tr.vehicle > 0]
    flag = f.pivot(index="time_s", columns="vehicle", values="fallback")
    t = flag.index.to_numpy()
    assert not flag[t < exceeded].any().any() and flag[(t > exceeded + BEACON)
                                                       & (t < back + RECOVER)].all().all()
    assert not flag[t > rc.time_s.max() + 1e-9].any().any()
    age = f.pivot(index="time_s", columns="vehicle", values="v2v_age_predecessor_s")
    np.testing.assert_allclose(age.loc[(t > OUTAGE[0]) & (t < back)].max(axis=1),
                               t[(t > OUTAGE[0]) & (t < back)] - last, atol=1e-9)
    if mode == "acc":
        # on fallback the command is Rajamani's ACC on the radar gap, independently
        # recomputed: u = (dv + lambda (gap - r)) / h with lambda = 0.1, h = 0.4 s
        on = f[f.fallback]
        ahead = tr.set_index(["time_s", "vehicle"]).speed_mps
        pred = list(zip(on.time_s, on.vehicle - 1, strict=True))
        dv = ahead.reindex(pred).to_numpy() - on.speed_mps
        want = (dv + 0.1 * (on.gap_m - on.fallback_gap_m)) / 0.4
        np.testing.assert_allclose(on.command_mps2, want, atol=1e-9)
        gap = f.pivot(index="time_s", columns="vehicle", values="fallback_gap_m")
        v = f.pivot(index="time_s", columns="vehicle", values="speed_mps")
        jump = np.abs(np.diff(gap.to_numpy(), axis=0))
        own = 0.4 * np.abs(np.diff(v.to_numpy(), axis=0))  # the fallback policy's speed term
        assert (jump <= RATE * STEP + own + 1e-9).all()
        fb_policy = 2.0 + 0.4 * v
        reached = np.isclose(gap.to_numpy(), fb_policy.to_numpy(), atol=1e-9)
        assert reached.any(axis=0).all()  # every follower reached the fallback gap
        np.testing.assert_allclose(gap[t < exceeded], 8.0)  # the cooperative gap ...
        np.testing.assert_allclose(gap[t > rc.time_s.max() + 1e-9], 8.0)  # ... and again


@pytest.mark.parametrize("plant", ["ideal", "sumo"])
@pytest.mark.parametrize(("protocol", "topology", "mode"), CASES,
                         ids=[c[2] for c in CASES])
def test_a_perfect_link_never_switches(tmp_path, plant, protocol, topology, mode):
    """No loss, no outage, a platoon in formation behind a constant-speed leader: no
    fallback event, and the equilibrium holds to 1e-9."""
    exp = experiment(plant, duration_s=10.0, leader={"profile": "constant"},
                     controller={"topology": topology,
                                 "fallback": {"mode": mode, "max_age_s": MAX_AGE}},
                     comms={"channel": {"models": ["bernoulli"]}})
    exp = with_protocol(exp, protocol)
    res = simulate(exp, tmp_path / "run")
    assert not res.events.kind.isin(["fallback", "recover"]).any()
    f = res.trajectories.query("vehicle > 0")
    assert not f.fallback.any()
    assert f.spacing_error_m.abs().max() < 1e-9 and f.command_mps2.abs().max() < 1e-9
    assert res.metrics["comms"]["fallback"]["total_switches"] == 0


def test_a_flickering_link_switches_back_only_after_the_hold(tmp_path):
    """Bursty losses (Gilbert-Elliott, mean burst 6 packets at 30 % loss): every recover of
    a vehicle follows at least recover_after_s of fresh predecessor packets in its logged
    age of information, and fallbacks and recovers alternate."""
    exp = experiment("ideal", duration_s=60.0,
                     controller={"fallback": {"mode": "acc", "max_age_s": 0.45,
                                              "recover_after_s": 1.0}},
                     comms={"beacon_interval_s": 0.1, "delay_s": 0.0,
                            "channel": {"models": ["gilbert-elliott"],
                                        "gilbert_elliott": {"loss_rate": 0.3,
                                                            "mean_burst": 6.0}}})
    res = simulate(exp, tmp_path / "run")
    ev = res.events[res.events.kind.isin(["fallback", "recover"])]
    tr = res.trajectories
    assert len(ev) > 10
    for who, rows in ev.groupby("vehicle"):
        kinds = rows.kind.tolist()
        assert kinds[::2] == ["fallback"] * len(kinds[::2])
        assert kinds[1::2] == ["recover"] * len(kinds[1::2])
        i = exp.platoon.ids.index(who)
        mine = tr[tr.vehicle == i].set_index("time_s").v2v_age_predecessor_s
        for t_r in rows[rows.kind == "recover"].time_s:
            window = mine[(mine.index > t_r - 1.0 - 1e-9) & (mine.index <= t_r + 1e-9)]
            assert (window <= 0.45 + 1e-12).all(), (who, t_r)
    share = res.metrics["comms"]["fallback"]["time_share"]
    assert 0 < min(share) and max(share) < 1


def test_every_controller_meets_the_same_packets(tmp_path):
    """One seed, one channel (bernoulli x gilbert-elliott x outages), three laws whose
    trajectories differ: identical ages of information, i.e. identical deliveries on the
    predecessor and leader links; with the distance model the LTI compositional and naive
    laws (identical trajectories) see identical packets too."""
    channel = {"models": ["bernoulli", "gilbert-elliott", "outages"],
               "gilbert_elliott": {"loss_rate": 0.2, "mean_burst": 3.0},
               "outages": [{"start_s": 4.0, "end_s": 5.0, "vehicles": [2]}]}
    base = experiment("ideal", duration_s=20.0, comms={"loss": 0.1, "channel": channel})
    ages = {}
    for protocol in ("compositional", "conventional", "ploeg-cacc"):
        tr = simulate(with_protocol(base, protocol), tmp_path / protocol).trajectories
        ages[protocol] = tr[["v2v_age_predecessor_s", "v2v_age_leader_s"]].to_numpy()
        ages[protocol + "-x"] = tr.position_m.to_numpy()
    np.testing.assert_array_equal(ages["compositional"], ages["conventional"])
    np.testing.assert_array_equal(ages["compositional"], ages["ploeg-cacc"])
    assert not np.array_equal(ages["compositional-x"], ages["conventional-x"])
    dist = experiment("ideal", duration_s=20.0, comms={"channel": {"models": ["distance"]}},
                      platoon={"spacing_m": 60.0})
    a = simulate(dist, tmp_path / "c").trajectories
    b = simulate(with_protocol(dist, "naive"), tmp_path / "n").trajectories
    np.testing.assert_array_equal(a.v2v_age_leader_s.to_numpy(), b.v2v_age_leader_s.to_numpy())
    assert a.v2v_age_leader_s.max() > 0.3  # the 240 m leader link loses packets
