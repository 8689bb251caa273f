"""The leader's drives (platoon.leader_drive) against a recurrence written out here: Plexe's
fixed acceleration and its cruise controller, through the CC model's engine lag."""

import numpy as np
import pytest

from platoon.cli import main
from platoon.config import experiment_from_dict
from platoon.runner import simulate

H = 0.01


def experiment(leader: dict, lag: float = 0.5, duration: float = 12.0, **over):
    d = {"name": "drive", "plant": "ideal", "duration_s": duration, "step_s": H,
         "ideal": {"integrator": "zoh"},
         "platoon": {"size": 2, "length_m": 4.0, "spacing_m": 5.0, "accel_max_mps2": 2.5,
                     "decel_max_mps2": 8.0},
         "leader": leader, "controller": {"protocol": "path-cacc"},
         "actuation": {"lag_s": 0.5, "leader_lag_s": lag, "lag_model": "plexe"},
         "output": {"report": False}}
    d.update(over)
    return experiment_from_dict(d)


def leader_rows(tmp_path, exp):
    tr = simulate(exp, tmp_path / exp.name).trajectories
    return tr[tr.vehicle == 0].reset_index(drop=True)


def lagged(commands, v0, tau=0.5, h=H):
    """Speeds of a vehicle whose backward-Euler engine (alpha = h / (tau + h)) gets the
    commands ``commands(k, v)`` — the CC model's FirstOrderLagModel, written out."""
    alpha = h / (tau + h)
    a, v, out, cmd = 0.0, v0, [], []
    for k in range(int(round(12.0 / h))):
        u = commands(k, v)
        a = alpha * u + (1 - alpha) * a
        cmd.append(u)
        out.append(v)
        v = v + a * h
    return np.array(out), np.array(cmd)


BRAKE = {"profile": "braking", "speed_mps": 33.333333333333336, "start_s": 5.0,
         "decel_mps2": 6.0, "step_to_mps": 0.0}


def test_fixed_acceleration_brakes_until_the_leader_itself_stands_still(tmp_path):
    """Plexe's set_fixed_acceleration(-6): the lagged leader is commanded -6 m/s^2 from 5 s
    for as long as it moves (0 once it has stopped, the CC model's u >= -v/dt), where the
    profile's own acceleration stops at the profile's end, while the lagged leader still
    moves at 6 tau = 3 m/s."""
    fixed = leader_rows(tmp_path, experiment({**BRAKE, "drive": "fixed-acceleration"}))

    def plexe(k, v):
        return -6.0 if k * H >= 5.0 - 1e-9 and v > 0 else 0.0

    v, cmd = lagged(plexe, 33.333333333333336)
    np.testing.assert_allclose(fixed.speed_mps.to_numpy(), v, atol=1e-9)
    np.testing.assert_allclose(fixed.command_mps2.to_numpy(), cmd, atol=1e-12)
    profile = leader_rows(tmp_path, experiment(BRAKE, name="profile"))
    t_end = 5.0 + 33.333333333333336 / 6.0
    at = int(round((t_end + 0.2) / H))
    assert profile.command_mps2[at] == 0.0 and fixed.command_mps2[at] == -6.0
    assert profile.speed_mps[at] > 1.0  # the profile's leader lets go while still moving
    stop = int(np.argmax(fixed.speed_mps.to_numpy() <= 0))
    assert 0 < stop < len(fixed) - 1 and (fixed.command_mps2[stop + 1:] == 0.0).all()


SINE = {"profile": "sinusoid", "speed_mps": 27.77777777777778,
        "amplitude_mps": 2.777777777777778, "frequency_hz": 0.2, "start_s": 4.05,
        "drive": "cruise-control"}  # off the 0.1 s grid: the refreshes count from start_s


@pytest.mark.parametrize("update_s", [0.1, H])
def test_cruise_control_tracks_the_profile_refreshed_every_update(tmp_path, update_s):
    """Plexe's SinusoidalScenario: u = clip(kp (v_des - v), -1.5, 1.5) with v_des set to the
    sinusoid every 0.1 s from its start (or every step); the sinusoid's 3.5 m/s^2 are
    clipped at 1.5."""
    cruise = {"kp": 1.0, "accel_mps2": 1.5, "decel_mps2": 1.5, "update_s": update_s}
    rows = leader_rows(tmp_path, experiment({**SINE, "cruise": cruise}))
    w = 2 * np.pi * 0.2

    def desired(t):
        if t < 4.05 - 1e-9:
            return 27.77777777777778
        t = 4.05 + np.floor((t - 4.05) / update_s + 1e-9) * update_s
        return 27.77777777777778 + 2.777777777777778 * np.sin(w * (t - 4.05))

    v, cmd = lagged(lambda k, v: min(1.5, max(-1.5, desired(k * H) - v)),
                    27.77777777777778)
    np.testing.assert_allclose(rows.speed_mps.to_numpy(), v, atol=1e-9)
    np.testing.assert_allclose(rows.command_mps2.to_numpy(), cmd, atol=1e-12)
    assert np.abs(cmd).max() == pytest.approx(1.5)  # clipped: not the profile's 3.5 m/s^2


@pytest.mark.parametrize(("leader", "message"), [
    ({**SINE, "drive": "fixed-acceleration"}, "leader.drive: drive 'fixed-acceleration'"),
    ({**BRAKE, "step_to_mps": 10.0, "drive": "fixed-acceleration"}, "step_to_mps = 0"),
    ({**BRAKE, "cruise": {"kp": 1.0}}, "leader.cruise: [leader.cruise] is read only"),
    ({**SINE, "cruise": {"kp": 0.0}}, "leader.cruise.kp: 0.0 is not allowed"),
    ({**SINE, "cruise": {"update_s": 0.015}}, "leader.cruise.update_s: 0.015"),
    ({**SINE, "drive": "cruise"}, "leader.drive: 'cruise' is not allowed"),
])
def test_bad_drive_exits_2_with_one_line(tmp_path, capsys, leader, message):
    import tomli_w

    f = tmp_path / "bad.toml"
    f.write_text(tomli_w.dumps({"name": "bad", "plant": "ideal", "duration_s": 10.0,
                                "step_s": H, "leader": leader}))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(("over", "says"), [
    ({}, ["lag 0.5 s (CC model's", "the leader: lag 0.5 s (as the followers)",
          "a fixed -6 m/s² from 5 s until it stands still"]),
    ({"actuation": {"lag_s": 0.5, "leader_lag_s": 0.0, "lag_model": "plexe"}},
     ["the leader: no actuator (it realises its command at once)"]),
    ({"drive": "profile"}, ["its braking profile's acceleration as written"]),
])
def test_the_report_says_whether_the_leader_has_the_actuator(over, says):
    from platoon.leader_drive import vehicles_text

    drive = over.pop("drive", "fixed-acceleration")
    exp = experiment({**BRAKE, "drive": drive}, **over)
    text = vehicles_text(exp, "law")
    assert all(s.replace("lag 0.5 s (CC", "lag 0.5 s (the CC") in text for s in says), text
    assert "the law's command" in text
