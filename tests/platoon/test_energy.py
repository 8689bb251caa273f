"""The road-load energy model and the power limit on the ideal plant: exact integrals against
numerical quadrature, the store's efficiencies and fuel map, the saving against driving
alone, the accounting independent of the logging, and a truck that cannot out-accelerate its
engine (the SUMO half is tests/sumo/test_energy_sumo.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.integrate

from platoon.config import experiment_from_dict
from platoon.energy import GRAVITY, RHO_AIR, Fleet
from platoon.runner import simulate

TRUCKS = {"name": "trucks", "plant": "ideal", "duration_s": 25.0, "step_s": 0.1,
          "output": {"report": False},
          "platoon": {"size": 4, "vehicle_class": "truck", "spacing_m": 10.0},
          "initial": {"speed_mps": 20.0},
          "leader": {"profile": "sinusoid", "speed_mps": 20.0, "amplitude_mps": 3.0,
                     "frequency_hz": 0.05, "start_s": 1.0},
          "ideal": {"integrator": "zoh"}}


def exp_of(base: dict, **over) -> object:
    d = json.loads(json.dumps(base))
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    return experiment_from_dict(d)


def mixed_fleet() -> Fleet:
    exp = experiment_from_dict({"name": "m", "platoon": {
        "size": 3, "vehicle_class": ["car", "truck", "car"]},
        "vehicles": {"car": {"rotating_mass_kg": 40.0}}})
    return Fleet.from_experiment(exp)


@pytest.mark.parametrize(("v0", "a"), [(20.0, 0.7), (20.0, -3.0), (3.0, -5.0), (0.0, 2.0),
                                       (2.0, -40.0), (-1.0, 30.0)])
def test_wheel_energy_is_the_exact_integral_of_the_road_load_power(v0, a):
    """Against scipy's quadrature of P(v(t)) with v(t) = v0 + a t, including a speed that
    changes sign within the step (only the ideal plant allows it) and a grade."""
    f = mixed_fleet()
    h = 0.1
    slope = np.radians(np.array([2.0, -1.0, 0.0]))
    ratio = np.array([0.9, 0.8, 1.0])
    got = f.wheel_energy(np.full(3, v0), np.full(3, a), h, ratio, slope)
    for i in range(3):
        m, me = f.mass_kg[i], f.inertia_kg[i]

        def power(t, i=i, m=m, me=me):
            v = v0 + a * t
            force = (me * a + m * GRAVITY * np.sin(slope[i])
                     + m * GRAVITY * f.rolling[i] * np.cos(slope[i]) * np.sign(v)
                     + 0.5 * RHO_AIR * f.area_cd[i] * ratio[i] * v * abs(v))
            return force * v

        edges = [0.0, *([-v0 / a] if a and 0 < -v0 / a < h else []), h]  # smooth pieces
        want = sum(scipy.integrate.quad(power, lo, hi, epsabs=1e-10, epsrel=1e-12)[0]
                   for lo, hi in zip(edges[:-1], edges[1:], strict=False))
        assert got[i] == pytest.approx(want, rel=1e-10, abs=1e-9)


def test_store_power_electric_and_combustion():
    f = mixed_fleet()
    wheel = np.array([10e3, 10e3, -20e3])
    p = f.store_power(wheel)
    assert p[0] == pytest.approx(10e3 / 0.98 + 100.0)       # battery, propulsion
    assert p[2] == pytest.approx(-20e3 * 0.96 + 100.0)      # battery, regeneration
    # truck: Willans line, fuel power = LHV * (idle + (P / eta_d + aux) / (eta_e LHV))
    assert p[1] == pytest.approx(42.8e3 * 0.7 + (10e3 / 0.9 + 2000.0) / 0.42)
    braking = f.store_power(np.array([0.0, -50e3, 0.0]))[1]  # no fuel recovered
    assert braking == pytest.approx(42.8e3 * 0.7 + 2000.0 / 0.42)


def test_drafting_off_saves_nothing_and_on_saves_behind_the_leader(tmp_path):
    off = simulate(exp_of(TRUCKS, energy={"drafting": False}), tmp_path / "off").metrics
    on = simulate(exp_of(TRUCKS), tmp_path / "on").metrics
    assert off.energy.platoon_saving_rel == 0.0
    assert off.energy.platoon_energy_j == off.energy.platoon_alone_energy_j
    rows = on.energy.per_vehicle
    assert all(r["saving_rel"] > 0.005 for r in rows)
    # the followers draft more than the leader, which gains only from behind
    assert min(r["saving_rel"] for r in rows[1:]) > rows[0]["saving_rel"]
    assert on.energy.platoon_energy_j < off.energy.platoon_energy_j
    # the run record holds the model's figures, strict JSON
    data = json.loads((tmp_path / "on" / "metrics.json").read_text())
    assert data["energy"]["platoon_saving_rel"] == pytest.approx(on.energy.platoon_saving_rel)
    assert len(data["energy"]["per_vehicle"]) == 4
    assert data["energy"]["platoon_fuel_g"] > 0 and data["energy"]["cruise_gap_m"] == 10.0


def test_accounting_does_not_depend_on_log_every(tmp_path):
    """The meter accounts every step; logging every 7th step changes no total."""
    every1 = simulate(exp_of(TRUCKS), tmp_path / "a").metrics.energy
    every7 = simulate(exp_of(TRUCKS, output={"log_every": 7, "report": False}),
                      tmp_path / "b").metrics.energy
    assert every7.platoon_energy_j == every1.platoon_energy_j
    assert every7.per_vehicle == every1.per_vehicle


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_a_power_limited_truck_cannot_exceed_its_engine(tmp_path, integrator):
    """a <= (eta P_max / v - F(v)) / m <= P_max / (m v) at every step start, reached (the cap
    binds) and announced by power-limit events, on both ideal integrators."""
    exp = exp_of(TRUCKS, ideal={"integrator": integrator})
    res = simulate(exp, tmp_path / "run")
    t = res.trajectories.dropna(subset=["accel_mps2"])
    v, a = t.speed_mps.to_numpy(), t.accel_mps2.to_numpy()
    m, p = 29400.0, 330e3
    simple = p / (m * v)
    assert np.all(a <= simple + 1e-9)
    road = m * GRAVITY * 0.006 + 0.5 * RHO_AIR * 6.0 * t.drag_ratio.to_numpy() * v**2
    exact = (0.9 * p / v - road) / m
    tol = 1e-9 if integrator == "zoh" else 2e-3  # rk4: the cap acts within the step
    assert np.all(a <= exact + tol)
    assert np.max(a / exact) > (0.999 if integrator == "zoh" else 0.99)  # the limit binds
    assert (res.events.kind == "power-limit").sum() >= 4
    # the leader's profile asks up to 0.94 m/s^2: realised only without the limit
    lead = t.vehicle.to_numpy() == 0
    assert a[lead].max() < 0.7
    free = exp_of(TRUCKS, ideal={"integrator": integrator},
                  vehicles={"truck": {"power_max_w": 5e6}})
    res_free = simulate(free, tmp_path / "free")
    assert res_free.trajectories.query("vehicle == 0").accel_mps2.max() > 0.9
    assert not (res_free.events.kind == "power-limit").any()
