"""Vehicle classes in experiment files: what a class supplies, what the file's own fields
keep, the resolved config.toml that reruns exactly, and extending a built-in class."""

from __future__ import annotations

import tomli_w

from platoon.config import experiment_from_dict, load_experiment, to_dict
from platoon.vehicles import BUILTIN


def exp(**platoon):
    return experiment_from_dict({"name": "c", "platoon": {"size": 3, **platoon},
                                 "actuation": {}})


def test_a_class_supplies_length_limits_and_the_followers_lag():
    e = exp(vehicle_class=["truck", "car", "truck"])
    assert e.platoon.length_m == (16.5, 4.2, 16.5)
    assert e.platoon.accel_max_mps2 == (1.0, 2.5, 1.0)
    assert e.platoon.decel_max_mps2 == (5.0, 6.0, 5.0)
    assert e.actuation.lag_s == (0.0, 0.5, 0.8)  # the leader keeps leader_lag_s
    assert e.platoon.vehicle_class == ("truck", "car", "truck")
    assert set(e.vehicles) == {"truck", "car"} and e.energy.drafting is True


def test_the_files_own_fields_win_over_the_class():
    e = experiment_from_dict({"name": "c", "platoon": {"size": 3, "vehicle_class": "truck",
                                                       "length_m": 18.0},
                              "actuation": {"lag_s": 0.3, "leader_lag_s": 0.3}})
    assert e.platoon.length_m == (18.0,) * 3 and e.actuation.lag_s == (0.3,) * 3
    assert e.platoon.accel_max_mps2 == (1.0,) * 3  # not given: the class's


def test_extending_a_builtin_class_and_rerunning_the_resolved_file(tmp_path):
    e = experiment_from_dict({"name": "c", "platoon": {"size": 2, "vehicle_class": "heavy"},
                              "vehicles": {"heavy": {"base": "truck", "mass_kg": 40000.0,
                                                     "power_max_w": 400e3}}})
    heavy = e.vehicles["heavy"]
    assert heavy.mass_kg == 40000.0 and heavy.power_max_w == 400e3
    assert heavy.frontal_area_m2 == BUILTIN["truck"].frontal_area_m2
    path = tmp_path / "config.toml"
    path.write_text(tomli_w.dumps(to_dict(e)))
    again = load_experiment(path)
    assert again.vehicles == e.vehicles and again.platoon == e.platoon
    assert again.actuation == e.actuation and again.energy == e.energy


def test_without_classes_nothing_changes():
    e = exp()
    assert e.vehicles is None and e.energy is None and e.platoon.vehicle_class is None
    assert e.platoon.length_m == (5.0,) * 3 and e.actuation.lag_s == (0.0,) * 3
    assert "vehicles" not in to_dict(e) and "energy" not in to_dict(e)
