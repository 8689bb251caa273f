"""SumoSetup validation: every bad field is refused before SUMO starts."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from platoon.errors import InputError
from platoon.scenarios import load_scenario
from platoon.sumo import SumoSetup

SCENARIOS = Path(__file__).resolve().parents[2] / "sumo_scenarios"


@pytest.fixture
def setup() -> SumoSetup:
    return SumoSetup.for_scenario(load_scenario(SCENARIOS / "highway"), 5)


def test_defaults(setup):
    assert setup.vehicle_ids == tuple(f"platoon.{i}" for i in range(5))
    assert setup.n == 5 and setup.speed_mode == 0 and setup.collision_action == "warn"
    assert not setup.lengths_m.flags.writeable


@pytest.mark.parametrize(
    ("change", "field", "allowed"),
    [({"vehicle_ids": ("a", "b", "a", "c", "d")}, "vehicle_ids", "unique"),
     ({"speed_mode": 128}, "speed_mode", "0..127"),
     ({"speed_mode": -1}, "speed_mode", "0..127"),
     ({"speed_mode": 1.5}, "speed_mode", "0..127"),
     ({"lane_change_mode": 5000}, "lane_change_mode", "0..4095"),
     ({"collision_action": "explode"}, "collision_action", "none, warn, teleport, remove"),
     ({"leader_mode": "free"}, "leader_mode", "commanded, traffic"),
     ({"extra_args": ("--random",)}, "extra_args", "reproducible"),
     ({"extra_args": ("--step-length", "1")}, "extra_args", "step_s"),
     ({"step_s": 0.0}, "step_s", "> 0"),
     ({"time_to_teleport_s": -5}, "time_to_teleport_s", "-1"),
     ({"lag_s": float("nan")}, "lag_s", "finite"),
     ({"initial_speeds_mps": np.full(5, np.inf)}, "initial_speeds_mps", "non-finite"),
     ({"accel_max_mps2": np.full(4, 2.0)}, "accel_max_mps2", "expected 5"),
     ({"decel_max_mps2": -np.ones(5)}, "decel_max_mps2", "> 0"),
     ({"initial_positions_m": np.array([10.0, 0.0, -14.0, -28.0, -42.0])},
      "initial_positions_m", "longer than the road"),
     ({"initial_positions_m": np.array([100.0, 98.0, 80.0, 60.0, 40.0])},
      "initial_positions_m", "no overlap"),
     ({"route_edges": ("h0",)}, "route_id", "exactly one")],
)
def test_bad_fields_are_refused(setup, change, field, allowed):
    with pytest.raises(InputError) as err:
        replace(setup, **change)
    msg = str(err.value)
    assert msg.startswith(field) and allowed in msg
