"""Two implementations of each peer controller agree: the Python law (controllers.peers)
through the tool's sensing, V2V and actuation, against the same law in SUMO's C++ (the CC
car-following model, Plexe's), on the literature's braking test."""

import numpy as np
import pytest

from platoon.cli import main
from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol
from platoon.scenarios import find_scenarios_dir

BRAKE = find_scenarios_dir() / "experiments" / "brake-peers.toml"


def run(tmp_path, name):
    over = {"output": {"report": False}, "actuation": {"lag_model": "plexe"}}
    exp = with_protocol(load_experiment(BRAKE, over), name, str(BRAKE))
    res = simulate(exp, tmp_path / name, file=str(BRAKE))
    followers = res.trajectories[res.trajectories.vehicle > 0]
    peaks = followers.groupby("vehicle").spacing_error_m.apply(lambda e: e.abs().max())
    return res, peaks.to_numpy(), followers.gap_m.min()


@pytest.mark.parametrize("peer", ["acc", "path-cacc", "ploeg-cacc", "consensus"])
def test_the_python_peer_reproduces_the_cc_model(tmp_path, peer):
    """Peak |e_i| per follower within 5 % (or 0.05 m), the same minimum gap within 5 %, the
    same collision verdict. With the Plexe lag (alpha = h / (tau + h)), commands bounded by
    the vehicle's limits and by standstill, and the CC model's defaults, the two agree to
    about 1 mm here (the CC model's data exchange rounds to 6 significant digits)."""
    py, py_peaks, py_gap = run(tmp_path, peer)
    cc, cc_peaks, cc_gap = run(tmp_path, f"cc-{peer}")
    assert py.status == cc.status
    assert ("collision" in set(py.events.kind)) == ("collision" in set(cc.events.kind))
    assert np.all(np.abs(py_peaks - cc_peaks) <= np.maximum(0.05, 0.05 * cc_peaks)), \
        (py_peaks, cc_peaks)
    assert abs(py_gap - cc_gap) <= 0.05 * abs(cc_gap) + 1e-9, (py_gap, cc_gap)
    # the CC run is really SUMO's controller: no command of ours reached the followers
    assert cc.trajectories.query("vehicle > 0").command_mps2.isna().all()


def test_the_defaults_are_the_cc_models(tmp_path):
    """What SUMO reports of its CC model's defaults (ACC headway, CACC spacing) is what the
    Python peers use."""
    import libsumo

    from controllers.peers import DEFAULT_HEADWAY_S

    seen = {}

    def hook(k, snap):
        if k == 0:
            seen["ccaht"] = float(libsumo.vehicle.getParameter("platoon.1",
                                                               "carFollowModel.ccaht"))
            seen["ccsp"] = float(libsumo.vehicle.getParameter("platoon.1",
                                                              "carFollowModel.ccsp"))

    over = {"output": {"report": False}, "duration_s": 1.0,
            "actuation": {"lag_model": "plexe"}}
    exp = with_protocol(load_experiment(BRAKE, over), "cc-path-cacc", str(BRAKE))
    simulate(exp, tmp_path / "run", hook=hook)
    assert seen["ccsp"] == exp.platoon.spacing_m[1] == 5.0
    assert seen["ccaht"] == DEFAULT_HEADWAY_S["acc"]


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "plant=ideal", "--set", "controller.protocol=cc-acc",
      "--set", "platoon.spacing_policy=time-headway"], "runs on plant = 'sumo' only"),
    (["--set", "controller.protocol=cc-ploeg-cacc", "--set", "actuation.lag_model=exact",
      "--set", "platoon.spacing_policy=time-headway"], "actuation.lag_model"),
    (["--set", "controller.protocol=cc-consensus", "--set", "platoon.size=9",
      "--set", "platoon.spacing_policy=time-headway", "--set", "platoon.headway_s=0.8",
      "--set", "platoon.standstill_m=15.0"], "at most 8 cars"),
])
def test_bad_native_input_exits_2(tmp_path, capsys, args, message):
    assert main(["run", str(BRAKE), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
