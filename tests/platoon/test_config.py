"""Experiment files are strictly validated: every bad value is one clear InputError."""

import dataclasses

import numpy as np
import pytest

from platoon.config import (
    desired_offsets,
    experiment_from_dict,
    initial_state,
    load_experiment,
    to_dict,
)
from platoon.errors import InputError


def exp(**tables):
    base = {"platoon": {"size": 4}, "duration_s": 2.0, "step_s": 0.1}
    for k, v in tables.items():
        base[k] = v
    return base


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"durtion_s": 1.0}, r"durtion_s: unknown key \(did you mean 'duration_s'\?\)"),
        ({"platoon": {"size": "x"}}, r"platoon.size: expected an integer, got 'x'"),
        ({"platoon": {"size": 1}}, r"platoon.size: 1 is not allowed; a platoon needs >= 2"),
        ({"duration_s": -1.0}, r"duration_s: -1.0 is not allowed; must be > 0"),
        ({"step_s": 0.0}, r"step_s: 0.0 is not allowed; must be > 0"),
        ({"step_s": 5.0}, r"step_s: 5.0 is longer than duration_s = 2.0"),
        ({"plant": "carla"}, r"plant: 'carla' is not allowed; allowed: 'ideal', 'sumo'"),
        ({"platoon": {"size": 4, "length_m": [5.0, 5.0]}},
         r"platoon.length_m: has 2 entries but the platoon has 4 vehicles"),
        ({"initial": {"speeds_mps": [1.0, 2.0, 3.0]}},
         r"initial.speeds_mps: has 3 entries but the platoon has 4 vehicles"),
        ({"controller": {"L1": {"kind": "saturated"}}},
         r"controller.L1.limit: kind 'saturated' needs a limit"),
        ({"controller": {"L2": {"kind": "delayed", "delay_s": 0.05}}},
         r"controller.L2.delay_s: 0.05 is shorter than step_s = 0.1: the step must not be "
         r"larger than the delay resolution"),
        ({"controller": {"L1": {"gain": -1.0}}}, r"controller.L1.gain: -1.0 is not allowed"),
        ({"controller": {"L1": {"kind": "time-varying", "omega": [1.0, 2.0]}}},
         r"controller.L1.omega: has 2 entries but the platoon has 4 vehicles"),
        ({"controller": {"protocol": "pid"}}, r"controller.protocol: 'pid' is not allowed"),
        ({"comms": {"enabled": True, "beacon_interval_s": 0.15}},
         r"comms.beacon_interval_s: 0.15 is not a multiple of step_s = 0.1"),
        ({"comms": {"loss": 1.0}}, r"comms.loss: 1.0 is not allowed; must be in \[0, 1\)"),
        ({"sumo": {"speed_mode": 128}}, r"sumo.speed_mode: 128 is not a SUMO speed mode"),
        ({"sumo": {"extra_args": ["--random"]}}, r"sumo.extra_args: '--random' is refused"),
        ({"platoon": {"size": 3, "ids": ["a", "b", "a"]}},
         r"platoon.ids: duplicate vehicle ids: a"),
        ({"leader": {"profile": "traffic"}}, r"leader.profile: profile 'traffic' needs plant"),
        ({"leader": {"profile": "csv"}}, r"leader.file: profile 'csv' needs leader.file"),
        ({"output": {"log_every": 0}}, r"output.log_every: 0 must be >= 1"),
        ({"initial": {"positions_m": [0.0, 10.0, 20.0, 30.0]}},
         r"initial.positions_m: must decrease strictly"),
        ({"controller": {"topology": "custom"}}, r"controller.edges: topology 'custom' needs"),
    ],
)
def test_bad_experiment_refused(data, message):
    with pytest.raises(InputError, match=message):
        experiment_from_dict(exp(**data), file="bad.toml")


def test_message_names_the_file(tmp_path):
    f = tmp_path / "e.toml"
    f.write_text("[platoon]\nsize = 4\nlenght_m = 4\n")
    with pytest.raises(InputError) as info:
        load_experiment(f)
    assert str(info.value).startswith(f"{f}: platoon.lenght_m: unknown key")
    f.write_text("not [valid toml")
    with pytest.raises(InputError, match="not valid TOML"):
        load_experiment(f)
    with pytest.raises(InputError, match="file not found"):
        load_experiment(tmp_path / "missing.toml")


def test_resolve_writes_every_default_and_roundtrips():
    e = experiment_from_dict(exp(controller={"L1": {"kind": "time-varying", "seed": 3}}))
    assert len(e.platoon.length_m) == 4 and len(e.controller.L1.omega) == 4
    again = experiment_from_dict(to_dict(e))
    assert again == e


def test_offsets_make_spacing_error_the_path_laplacian():
    e = experiment_from_dict(exp(platoon={"size": 4, "length_m": [4.0, 5.0, 6.0, 7.0],
                                          "spacing_m": [0.0, 8.0, 9.0, 10.0]},
                                 initial={"spacing_error_m": [0.0, 1.0, -2.0, 0.5]}))
    x, v = initial_state(e)
    gaps = x[:-1] - x[1:] - np.asarray(e.platoon.length_m)[:-1]
    err = gaps - np.asarray(e.platoon.spacing_m)[1:]
    np.testing.assert_allclose(err, [1.0, -2.0, 0.5])
    # (L_path (x - d))_i = (x_i - d_i) - (x_{i-1} - d_{i-1}) = -e_i
    z = x - desired_offsets(e)
    np.testing.assert_allclose(z[1:] - z[:-1], -err)
    assert dataclasses.is_dataclass(e)
