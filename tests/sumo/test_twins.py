"""Two implementations of each peer controller agree wherever both run: the Python law
(controllers.peers) through the tool's sensing, V2V and actuation, against the same law in
SUMO's C++ (the CC car-following model, Plexe's), fed by its own beacon implementation
(platoon.sumo.ccfeed), on Plexe's braking demo and sinusoidal scenario.

The full grid (step x leader lag x beacons x beacon acceleration x loss, both demos, the four
laws: 192 pairs) is ``extended``; the default suite runs corners that together take every
value of every axis, each law and each demo."""

from __future__ import annotations

import numpy as np
import pytest
from twin_grid import DEMOS, LAWS, Corner, compare, grid

from platoon.cli import main
from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol
from platoon.sumo.setup import native_controller

#: Every axis value, law and demo at least once (and the two demos' own settings).
SAMPLED = [
    (Corner("brake", 0.01, 0.5, 0.1, "measured", 0.0), "path-cacc"),  # Plexe's brakedemo
    (Corner("brake", 0.1, 0.0, None, "controller", 0.3), "ploeg-cacc"),
    (Corner("sinusoid", 0.1, 0.5, None, "controller", 0.3), "consensus"),
    (Corner("sinusoid", 0.01, 0.0, None, "measured", 0.3), "ploeg-cacc"),
    (Corner("sinusoid", 0.01, 0.5, 0.1, "controller", 0.0), "path-cacc"),  # Plexe's own
    (Corner("brake", 0.1, 0.5, None, "measured", 0.0), "acc"),
]


@pytest.mark.parametrize(("corner", "law"), SAMPLED, ids=[f"{c.id}-{law}" for c, law in SAMPLED])
def test_the_twins_agree_at_sampled_corners(tmp_path, corner, law):
    """Per follower peak |e| within 5 % (or 0.05 m), minimum gap within 5 %, the same
    collision verdict, and in fact within 5 mm (twin_grid.TIGHT_M)."""
    why, py, cc = compare(corner, law, tmp_path)
    assert why is None, why
    assert py.peaks.size == 7


@pytest.mark.extended
@pytest.mark.parametrize(("corner", "law"), [(c, law) for c in grid() for law in LAWS],
                         ids=[f"{c.id}-{law}" for c in grid() for law in LAWS])
def test_the_twins_agree_over_the_grid(tmp_path, corner, law):
    why, _, _ = compare(corner, law, tmp_path)
    assert why is None, why


def test_the_cc_models_commands_are_read_back_and_equal_the_twins(tmp_path):
    """The CC model's controller acceleration (carFollowModel.ccsa) is logged as
    command_mps2 (labelled in metrics.json) and equals the Python twin's command step by
    step (to the CC model's 6 significant digits); SUMO's ACC logs its realised
    acceleration, labelled so."""
    corner = Corner("brake", 0.1, 0.5, None, "controller", 0.0)
    file = str(DEMOS["brake"])
    runs = {}
    for name in ("ploeg-cacc", "cc-ploeg-cacc", "sumo-acc"):
        exp = with_protocol(load_experiment(file, corner.overrides()), name, file)
        runs[name] = simulate(exp, tmp_path / name, file=file)
    py, cc, sumo = (runs[k] for k in ("ploeg-cacc", "cc-ploeg-cacc", "sumo-acc"))
    rows = py.trajectories.query("vehicle > 0")
    f_py = rows.command_mps2.to_numpy()
    f_cc = cc.trajectories.query("vehicle > 0").command_mps2.to_numpy()
    assert np.isfinite(f_cc).all() and np.abs(f_cc).max() > 1.0
    # the law's command is logged before any bound; the CC model stores what the car can
    # realise in one step: at most accel_max, at least -v/dt (at rest: 0)
    bounded = np.maximum(np.minimum(f_py, 2.5), -rows.speed_mps.to_numpy() / 0.1)
    np.testing.assert_allclose(f_cc, bounded, atol=2e-5, rtol=2e-5)
    assert (bounded != f_py).any()  # the bound acted, at standstill
    assert cc.metrics.comfort.command_source == "cc-controller"
    assert cc.metrics.comfort.max_abs_command_mps2 == pytest.approx(
        py.metrics.comfort.max_abs_command_mps2, rel=1e-5)
    s = sumo.trajectories.query("vehicle > 0")
    np.testing.assert_allclose(s.command_mps2.to_numpy(), s.accel_mps2.to_numpy(), atol=1e-12)
    assert sumo.metrics.comfort.command_source == "realised"
    assert py.metrics.comfort.command_source == "law"


def test_the_defaults_are_the_cc_models(tmp_path):
    """What SUMO reports of its CC model's settings (ACC headway, CACC spacing, the
    acceleration the CACC reads) is what the file and the Python peers say."""
    import libsumo

    from controllers.peers import DEFAULT_HEADWAY_S

    seen = {}

    def hook(k, snap):
        if k == 0:
            for key in ("ccaht", "ccsp"):
                seen[key] = float(libsumo.vehicle.getParameter("platoon.1",
                                                               f"carFollowModel.{key}"))

    file = str(DEMOS["brake"])
    over = {"output": {"report": False}, "duration_s": 0.5}
    exp = with_protocol(load_experiment(file, over), "cc-path-cacc", file)
    simulate(exp, tmp_path / "run", hook=hook)
    assert seen["ccsp"] == exp.platoon.spacing_m[1] == 5.0
    assert seen["ccaht"] == DEFAULT_HEADWAY_S["acc"]
    # plexe-brake's beacons carry the measured acceleration: the CACC reads that one
    assert dict(native_controller(exp)["native_settings"])["ccca"] == "0"


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "plant=ideal", "--set", "controller.protocol=cc-acc",
      "--set", "platoon.spacing_policy=time-headway"], "runs on plant = 'sumo' only"),
    (["--set", "controller.protocol=cc-ploeg-cacc", "--set", "actuation.lag_model=exact",
      "--set", "platoon.spacing_policy=time-headway"], "actuation.lag_model"),
    (["--set", "controller.protocol=cc-consensus", "--set", "platoon.size=9",
      "--set", "platoon.spacing_policy=time-headway", "--set", "platoon.headway_s=0.8",
      "--set", "platoon.standstill_m=15.0"], "at most 8 cars"),
    (["--set", "controller.protocol=cc-path-cacc", "--set", "comms.radar=false"],
     "comms.radar: 'cc-path-cacc': SUMO's CC model measures the gap"),
    (["--set", "controller.protocol=cc-path-cacc", "--set", "sensing.speed_noise_mps=0.1"],
     "sensing.speed_noise_mps: 'cc-path-cacc'"),
    (["--set", "comms.beacon_acceleration=\"both\""], "comms.beacon_acceleration: 'both'"),
    (["--set", "controller.protocol=cc-path-cacc", "--set",
      'comms.channel.models=["bernoulli", "gilbert-elliott"]'],
     "comms.channel.models: 'cc-path-cacc': the CC model's feed"),
])
def test_bad_native_input_exits_2(tmp_path, capsys, args, message):
    assert main(["run", str(DEMOS["brake"]), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
