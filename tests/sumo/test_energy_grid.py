"""The energy model's two-implementation checks over a grid of the settings users change
(``pytest -m extended``; the default suite checks one point of each in test_energy_sumo.py):
the power-limited platoon on SUMO against the ideal zero-order-hold plant, and SUMO's own
Energy model against the formula it is documented to compute."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from platoon.config import load_experiment
from platoon.runner import simulate
from platoon.scenarios import find_scenarios_dir

EXPERIMENTS = find_scenarios_dir() / "experiments"
RHO, G = 1.2041, 9.80665

GRID = list(itertools.product(
    ["highway-trucks", "highway-mixed"],          # one class, and mixed classes
    [0.1, 0.05],                                  # step
    ["sinusoid", "braking"],                      # leader test
    [True, False],                                # drafting
    [None, 0.0],                                  # the classes' lag, or none
))


@pytest.mark.extended
@pytest.mark.parametrize(("name", "step", "profile", "drafting", "lag"), GRID,
                         ids=["-".join(map(str, g)) for g in GRID])
def test_power_limited_platoon_sumo_equals_ideal_zoh(tmp_path, name, step, profile, drafting,
                                                     lag):
    over = {"duration_s": 20.0, "step_s": step, "output": {"report": False},
            "energy": {"drafting": drafting},
            "leader": {"profile": profile, "amplitude_mps": 3.0, "frequency_hz": 0.05,
                       "start_s": 1.0, "decel_mps2": 4.0, "step_to_mps": 0.0}}
    if lag is not None:
        over["actuation"] = {"lag_s": lag}
    sumo = simulate(load_experiment(EXPERIMENTS / f"{name}.toml", over), tmp_path / "s")
    zoh = simulate(load_experiment(EXPERIMENTS / f"{name}.toml",
                                   {**over, "plant": "ideal", "ideal": {"integrator": "zoh"}}),
                   tmp_path / "z")
    s, z = sumo.trajectories, zoh.trajectories
    # the plants agree while they model the same thing: SUMO ends control at a collision
    # (the ideal plant drives on through the overlap) and stops a car at 0 m/s (the ideal
    # double integrator reverses)
    slow = min(s.loc[s.speed_mps < 0.5, "time_s"].min(), z.loc[z.speed_mps < 0.5, "time_s"].min())
    cut = min(s.time_s.max(), slow if np.isfinite(slow) else np.inf)
    s, z = s[s.time_s < cut].reset_index(drop=True), z[z.time_s < cut].reset_index(drop=True)
    assert len(s) == len(z) > 10 * sumo.experiment.n
    for col in ("speed_mps", "accel_mps2", "gap_m", "drag_ratio", "power_w", "energy_j"):
        np.testing.assert_allclose(s[col], z[col], rtol=1e-9, atol=1e-8, err_msg=col)
    if cut >= 20.0 - step:  # the whole run: the records agree too
        for a, b in zip(sumo.metrics.energy.per_vehicle, zoh.metrics.energy.per_vehicle,
                        strict=True):
            assert a["energy_j"] == pytest.approx(b["energy_j"], rel=1e-9)
            assert a["power_limited_share"] == b["power_limited_share"]
    t = s.dropna(subset=["accel_mps2"])
    limited = t[t.speed_mps > 0]
    mass = np.array([29400.0 if c == "truck" else 1830.0
                     for c in sumo.experiment.platoon.vehicle_class])
    power = np.array([330e3 if c == "truck" else 150e3
                      for c in sumo.experiment.platoon.vehicle_class])
    v = limited.vehicle.to_numpy()
    assert np.all(limited.accel_mps2 <= power[v] / (mass[v] * limited.speed_mps) + 1e-9)


SUMO_GRID = list(itertools.product([0.1, 0.05, 0.2], [0.5, 2.0], [0.0, 0.5]))


@pytest.mark.extended
@pytest.mark.parametrize(("step", "amplitude", "lag"), SUMO_GRID,
                         ids=["-".join(map(str, g)) for g in SUMO_GRID])
def test_sumos_energy_model_is_its_formula(tmp_path, step, amplitude, lag):
    exp = load_experiment(EXPERIMENTS / "highway-sinusoid.toml", {
        "duration_s": 30.0, "step_s": step, "output": {"report": False},
        "platoon": {"vehicle_class": "car", "length_m": 4.2, "size": 4},
        "actuation": {"lag_s": lag}, "leader": {"amplitude_mps": amplitude, "start_s": 1.0},
        "energy": {"drafting": False, "sumo_model": True}})
    res = simulate(exp, tmp_path / "run")
    t = res.trajectories.dropna(subset=["accel_mps2"])
    c = exp.vehicles["car"]
    v0, a = t.speed_mps.to_numpy(), t.accel_mps2.to_numpy()
    v1 = v0 + a * step
    m = c.mass_kg
    wheel = (m * a * (v0 + v1) / 2 + m * G * c.rolling_coefficient * v1
             + 0.5 * RHO * c.frontal_area_m2 * c.drag_coefficient * v1**3)
    sumo = np.where(wheel > 0, wheel / c.drivetrain_efficiency,
                    wheel * c.regen_efficiency) + c.auxiliary_power_w
    np.testing.assert_allclose(t.sumo_power_w, sumo, rtol=1e-9, atol=1e-6)
    e = res.metrics.energy
    assert e.platoon_energy_j == pytest.approx(e.sumo_energy_j, rel=5e-4)
