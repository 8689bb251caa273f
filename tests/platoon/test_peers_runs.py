"""The peer laws on the ideal plant: string stability where theory says so, not where it says
not, and the empirical |Gamma| against the closed form."""

import numpy as np
import pytest

from platoon.analysis.frequency import empirical_gamma, peer_gamma, trusted
from platoon.cli import main
from platoon.config import experiment_from_dict
from platoon.runner import simulate


def acc_experiment(h: float, tau: float, **over):
    d = {"name": "acc", "plant": "ideal", "duration_s": 150.0, "step_s": 0.05,
         "platoon": {"size": 8, "length_m": 4.0, "spacing_policy": "time-headway",
                     "headway_s": h, "standstill_m": 2.0, "accel_max_mps2": 5.0,
                     "decel_max_mps2": 9.0},
         "leader": {"profile": "chirp", "speed_mps": 25.0, "amplitude_mps": 0.2,
                    "frequency_hz": 0.01, "frequency_end_hz": 1.0, "start_s": 5.0},
         "controller": {"protocol": "acc"}, "actuation": {"lag_s": tau},
         "output": {"report": False}}
    d.update(over)
    return experiment_from_dict(d)


@pytest.mark.parametrize(("h", "tau", "stable"), [(1.2, 0.0, True), (1.2, 0.5, True),
                                                  (0.6, 0.5, False)])
def test_acc_is_string_stable_exactly_where_theory_says(tmp_path, h, tau, stable):
    """Rajamani: the constant-time-gap ACC is string stable iff h >= 2 tau (always without
    lag, where e_i' = -lambda e_i keeps a platoon in formation in formation)."""
    m = simulate(acc_experiment(h, tau), tmp_path / "run").metrics
    ss = m["string_stability"]
    assert m["status"] == "ok"
    assert ss["strict_l2"] is stable and ss["strict_linf"] is stable
    sup = np.abs(peer_gamma("acc", 8, np.logspace(-3, 1, 2000), h, tau)[1]).max()
    assert bool(sup <= 1 + 1e-9) is stable
    if not stable:
        assert ss["growth"]["class"] == "geometric"


def test_empirical_gamma_of_acc_matches_its_transfer_function(tmp_path):
    """A chirp excites the string; the H1 estimate at trusted bins matches the closed form
    (h = 0.6 s, tau = 0.5 s: |Gamma| peaks above 1): within 5 % in the median and 25 % at
    worst (a sweep is not stationary, which biases single Welch bins)."""
    traj = simulate(acc_experiment(0.6, 0.5, step_s=0.02), tmp_path / "run").trajectories
    emp = empirical_gamma(traj)
    ok = emp[trusted(emp, 0.95) & (emp.frequency_hz < 0.8)]
    assert len(ok) > 20
    ana = np.abs(peer_gamma("acc", 8, 2 * np.pi * ok.frequency_hz.to_numpy(), 0.6, 0.5)[1])
    rel = np.abs(ok.gain.to_numpy() / ana - 1)
    assert np.median(rel) < 0.05 and rel.max() < 0.25, (np.median(rel), rel.max())
    assert ok.gain.max() > 1.05  # the amplification is seen, not only predicted


def test_ploeg_keeps_the_string_stable_under_lag(tmp_path):
    exp = acc_experiment(0.5, 0.5, controller={"protocol": "ploeg-cacc"},
                         comms={"enabled": True, "beacon_interval_s": 0.05})
    m = simulate(exp, tmp_path / "run").metrics
    assert m["string_stability"]["strict_l2"] is True


@pytest.mark.parametrize(("over", "message"), [
    ({"platoon": {"spacing_policy": "constant"}, "controller": {"protocol": "acc"}},
     "platoon.spacing_policy: protocol 'acc' is designed for spacing_policy = 'time-headway'"),
    ({"platoon": {"spacing_policy": "time-headway"}}, "protocol 'compositional' is designed "
                                                      "for spacing_policy = 'constant'"),
    ({"platoon": {"spacing_policy": "time-headway", "headway_s": -1.0},
      "controller": {"protocol": "acc"}}, "platoon.headway_s: -1.0 is not allowed"),
    ({"platoon": {"spacing_policy": "time-headway", "headway_s": "nan"},
      "controller": {"protocol": "acc"}}, "platoon.headway_s"),
    ({"platoon": {"spacing_policy": "time-headway"},
      "controller": {"protocol": "acc", "acc": {"kp": 1.0}}},
     "controller.acc.kp: unknown key"),
    ({"controller": {"protocol": "path-cacc", "path_cacc": {"xi": 0.5}}},
     "controller.path_cacc.xi: 0.5 is not allowed"),
])
def test_bad_peer_input_exits_2(tmp_path, capsys, over, message):
    text = 'name = "bad"\nplant = "ideal"\nduration_s = 1.0\n'
    for table, body in over.items():
        text += f"[{table}]\n"
        for k, v in body.items():
            if isinstance(v, dict):
                continue
            text += f"{k} = {v if not isinstance(v, str) or v == 'nan' else repr(v)}\n"
        for k, v in body.items():
            if isinstance(v, dict):
                text += f"[{table}.{k}]\n" + "".join(f"{kk} = {vv}\n" for kk, vv in v.items())
    f = tmp_path / "bad.toml"
    f.write_text(text.replace("'", '"'))
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message.replace("'", "'") in err.replace('"', "'") or message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_compare_names_the_allowed_controllers_with_a_hint(tmp_path, capsys):
    from platoon.scenarios import find_scenarios_dir

    exp = find_scenarios_dir() / "experiments" / "brake-peers.toml"
    assert main(["compare", str(exp), "--controllers", "compositional,plog-cacc",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "plog-cacc" in err and "did you mean 'ploeg-cacc'" in err, err
    assert "acc, path-cacc, ploeg-cacc" in err
