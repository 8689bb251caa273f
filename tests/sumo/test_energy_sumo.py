"""Energy, drafting and trucks on SUMO: the energy model against an independent computation
of the road-load equation on a recorded run, against SUMO's own Energy model on the same
drive, the power limit on SUMO against the ideal plant, and a mixed car-truck platoon's gaps
against SUMO's getLeader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from platoon.config import load_experiment
from platoon.runner import make_plant, simulate
from platoon.scenarios import find_scenarios_dir
from platoon.schema import read_toml

EXPERIMENTS = find_scenarios_dir() / "experiments"
#: SUMO's constants (HelpersEnergy), written out here again on purpose
RHO, G = 1.2041, 9.80665
#: The stated tolerance between this model and SUMO's Energy model on the same drive
#: (totals; measured 2.7e-6 here and 8.3e-5 on the 120 s highway-sinusoid.toml, the difference
#: being the rolling and drag terms SUMO takes at the step's end speed: their first-order part
#: telescopes to the run's end speeds, the rest is (a h / v)^2 small)
SUMO_MODEL_REL_TOL = 5e-4


def recorded(tmp_path, name: str, **over) -> tuple[pd.DataFrame, dict, dict]:
    """A recorded run of a shipped experiment: trajectories, config.toml, metrics."""
    exp = load_experiment(EXPERIMENTS / f"{name}.toml",
                          {"duration_s": 25.0, "output": {"report": False}, **over})
    res = simulate(exp, tmp_path / name)
    return res.trajectories, read_toml(res.path / "config.toml"), res.metrics


def independent_drag_ratio(cls: dict, gap_ahead: float, gap_behind: float,
                           length: float) -> float:
    """The presets' curves written out from their docstrings (not platoon.drafting's code)."""
    if cls["drafting"] == "off":
        return 1.0
    if cls["drafting"] == "cerutti2021":
        p = math.log(0.365 / 0.20) / math.log(6.0)
        ahead = 1 - 0.43 * (max(gap_ahead / length, 0.5) / 0.5) ** -p
        behind = 1 - 0.30 * (max(gap_behind / length, 0.5) / 0.5) ** -p
    else:  # nacfe2016, gaps in metres
        g0 = 45 * 0.3048
        ahead = 1 - 0.1776 * (max(gap_ahead, g0) / g0) ** -0.2287
        behind = 1 - 0.0711 * (max(gap_behind, g0) / g0) ** -0.2287
    return (1.0 if math.isinf(gap_ahead) else ahead) * (1.0 if math.isinf(gap_behind)
                                                       else behind)


def independent_energy(traj: pd.DataFrame, config: dict) -> pd.DataFrame:
    """power_w of every row recomputed from the logged speeds, accelerations and gaps with
    the road-load equation, one row at a time (plain floats, no numpy arrays)."""
    h = config["step_s"]
    names = config["platoon"]["vehicle_class"]
    lengths = config["platoon"]["length_m"]
    drafting = config["energy"]["drafting"]
    gaps = traj.pivot(index="time_s", columns="vehicle", values="gap_m")
    out = []
    for row in traj.itertuples(index=False):
        if not math.isfinite(row.accel_mps2):
            out.append(math.nan)
            continue
        i = int(row.vehicle)
        c = config["vehicles"][names[i]]
        n = len(names)
        ahead = gaps.at[row.time_s, i] if i > 0 else math.inf
        behind = gaps.at[row.time_s, i + 1] if i + 1 < n else math.inf
        r = independent_drag_ratio(c, ahead, behind, lengths[i]) if drafting else 1.0
        v0 = row.speed_mps
        v1 = v0 + row.accel_mps2 * h
        m = c["mass_kg"]
        kinetic = (m + c["rotating_mass_kg"]) * row.accel_mps2 * (v0 + v1) / 2
        rolling = m * G * c["rolling_coefficient"] * (v0 + v1) / 2
        drag = 0.5 * RHO * c["frontal_area_m2"] * c["drag_coefficient"] * r * \
            (v0 + v1) * (v0**2 + v1**2) / 4
        wheel = kinetic + rolling + drag
        eta = c["drivetrain_efficiency"]
        if c["powertrain"] == "electric":
            store = (wheel / eta if wheel > 0 else c["regen_efficiency"] * wheel) \
                + c["auxiliary_power_w"]
        else:
            fuel = c["idle_fuel_g_per_s"] + (max(wheel, 0.0) / eta + c["auxiliary_power_w"]) \
                / (c["engine_efficiency"] * c["fuel_lhv_j_per_g"])
            store = fuel * c["fuel_lhv_j_per_g"]
        out.append(store)
    return traj.assign(independent_w=out)


@pytest.mark.parametrize("drafting", [False, True])
def test_energy_model_equals_an_independent_road_load_computation(tmp_path, drafting):
    """The mixed car-truck platoon on SUMO: every row's power, every member's energy and the
    platoon's total equal the road-load equation recomputed from the recorded run (the issue
    asks 1e-6 relative; they agree to rounding)."""
    traj, config, metrics = recorded(tmp_path, "highway-mixed",
                                     energy={"drafting": drafting})
    got = independent_energy(traj, config)
    ok = got.independent_w.notna()
    np.testing.assert_allclose(got.power_w[ok], got.independent_w[ok], rtol=1e-9)
    h = config["step_s"]
    totals = got[ok].groupby("vehicle").independent_w.sum() * h
    rows = metrics.energy.per_vehicle
    np.testing.assert_allclose([r["energy_j"] for r in rows], totals.to_numpy(), rtol=1e-6)
    assert metrics.energy.platoon_energy_j == pytest.approx(totals.sum(), rel=1e-6)
    last = traj.dropna(subset=["accel_mps2"]).groupby("vehicle").energy_j.last()
    np.testing.assert_allclose(last.to_numpy(), totals.to_numpy(), rtol=1e-9)
    fuel = sum(r["energy_j"] / 42.8e3 for r in rows if r["class"] == "truck")
    assert metrics.energy.platoon_fuel_g == pytest.approx(fuel, rel=1e-12)
    # per distance: from the first logged position to where the last accounted step ends
    moved = got[ok].groupby("vehicle").apply(
        lambda d: d.position_m.iloc[-1] + d.speed_mps.iloc[-1] * h
        + 0.5 * d.accel_mps2.iloc[-1] * h * h - d.position_m.iloc[0], include_groups=False)
    np.testing.assert_allclose([r["distance_m"] for r in rows], moved.to_numpy(), rtol=1e-9)
    for r, e, d in zip(rows, totals.to_numpy(), moved.to_numpy(), strict=True):
        assert r["kwh_per_100km"] == pytest.approx(e / 3.6e6 / (d / 1e5), rel=1e-9)
    if drafting:
        assert (traj.query("vehicle > 0").drag_ratio < 0.9).all()
        assert metrics.energy.platoon_saving_rel > 0.02
    else:
        assert (traj.drag_ratio == 1.0).all() and metrics.energy.platoon_saving_rel == 0.0


def test_energy_model_against_sumos_own_energy_model(tmp_path):
    """Electric cars, drafting off, SUMO's Energy model given the same parameters: SUMO's
    reading every step is SUMO's formula (rolling and drag at the step's end speed instead of
    integrated over the step; the kinetic term and the auxiliary load as here), so the two
    differ by exactly that; the totals agree within SUMO_MODEL_REL_TOL."""
    traj, config, metrics = recorded(
        tmp_path, "highway-sinusoid",
        platoon={"vehicle_class": "car", "length_m": 4.2},
        leader={"amplitude_mps": 2.0}, energy={"drafting": False, "sumo_model": True})
    c = config["vehicles"]["car"]
    h = config["step_s"]
    t = traj.dropna(subset=["accel_mps2"])
    v0, a = t.speed_mps.to_numpy(), t.accel_mps2.to_numpy()
    v1 = v0 + a * h
    m = c["mass_kg"]
    wheel = (m * a * (v0 + v1) / 2 + m * G * c["rolling_coefficient"] * v1
             + 0.5 * RHO * c["frontal_area_m2"] * c["drag_coefficient"] * v1**3)
    sumo_formula = np.where(wheel > 0, wheel / c["drivetrain_efficiency"],
                            wheel * c["regen_efficiency"]) + c["auxiliary_power_w"]
    np.testing.assert_allclose(t.sumo_power_w, sumo_formula, rtol=1e-9, atol=1e-6)
    assert (np.abs(a) > 0.5).any() and (t.power_w < 0).any()  # accelerating and recovering
    e = metrics.energy
    assert e.sumo_energy_j == pytest.approx((t.sumo_power_w * h).sum(), rel=1e-12)
    assert e.platoon_energy_j == pytest.approx(e.sumo_energy_j, rel=SUMO_MODEL_REL_TOL)
    assert e.platoon_energy_j != e.sumo_energy_j  # two models, not one number twice


def test_power_limit_on_sumo_equals_the_ideal_plant(tmp_path):
    """The truck platoon with the leader asking more than its engine gives: SUMO and the
    ideal zero-order-hold plant realise the same capped accelerations (1e-9), every
    acceleration is within P_max / (m v), and the cap binds."""
    over = {"duration_s": 25.0, "output": {"report": False},
            "leader": {"amplitude_mps": 3.0, "frequency_hz": 0.05, "start_s": 1.0}}
    sumo = simulate(load_experiment(EXPERIMENTS / "highway-trucks.toml", over),
                    tmp_path / "sumo")
    zoh = simulate(load_experiment(EXPERIMENTS / "highway-trucks.toml",
                                   {**over, "plant": "ideal", "ideal": {"integrator": "zoh"}}),
                   tmp_path / "zoh")
    s, z = sumo.trajectories, zoh.trajectories
    for col in ("speed_mps", "accel_mps2", "gap_m", "power_w", "energy_j"):
        np.testing.assert_allclose(s[col], z[col], rtol=1e-9, atol=1e-9, err_msg=col)
    t = s.dropna(subset=["accel_mps2"])
    assert np.all(t.accel_mps2 <= 330e3 / (29400.0 * t.speed_mps) + 1e-9)
    kinds = sumo.events.kind
    assert (kinds == "power-limit").sum() == (zoh.events.kind == "power-limit").sum() > 0
    lead = t.query("vehicle == 0")
    assert lead.accel_mps2.max() < 0.9 * 3.0 * 2 * math.pi * 0.05  # the profile is not met


def test_mixed_platoon_gaps_equal_sumos_getleader(tmp_path):
    """Trucks 16.5 m and cars 4.2 m: each follower's gap uses its own predecessor's length,
    and equals SUMO's getLeader gap, read for every member every step (the plant's shortcut
    for a road holding only the members is switched off here)."""
    exp = load_experiment(EXPERIMENTS / "highway-mixed.toml",
                          {"duration_s": 20.0, "output": {"report": False}})
    lengths = np.asarray(exp.platoon.length_m)
    assert sorted(set(lengths.tolist())) == [4.2, 16.5]
    from platoon.control import build_protocol
    from platoon.leader import leader_profile

    plant = make_plant(exp, out_dir=tmp_path)
    plant._fast_leaders = False  # read getLeader of every member, every step
    protocol = build_protocol(exp, leader_profile(exp))
    with plant:
        snap = plant.start()
        steps = 0
        while snap is not None and steps < 200:
            x, v = snap.position_m, snap.speed_mps
            np.testing.assert_allclose(snap.gap_m[1:], x[:-1] - x[1:] - lengths[:-1],
                                       atol=1e-9)
            np.testing.assert_allclose(snap.extra["leader_gap_sumo_m"][1:], snap.gap_m[1:],
                                       atol=1e-6)
            protocol.record(snap.time_s, x, v)

            def policy(t, xx, vv, aa):
                u = np.nan_to_num(protocol.accel(t, xx, vv))
                u[0] = 0.0
                return u
            snap = plant.advance(policy)
            steps += 1
    assert steps == 200 and plant.status == "ok"


def hill(out: Path) -> Path:
    """A 4 km two-edge road: 2 km climbing 40 m (2 %), then 2 km level, built by netconvert."""
    import subprocess

    from platoon.scenarios import _sumo_tool

    out.mkdir(parents=True, exist_ok=True)
    (out / "n.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0" z="0"/><node id="b" x="2000" y="0" z="40"/>'
        '<node id="c" x="4000" y="0" z="40"/></nodes>')
    (out / "n.edg.xml").write_text(
        '<edges><edge id="up" from="a" to="b" numLanes="1" speed="30"/>'
        '<edge id="flat" from="b" to="c" numLanes="1" speed="30"/></edges>')
    exe, env = _sumo_tool("netconvert")
    subprocess.run([str(exe), "-n", str(out / "n.nod.xml"), "-e", str(out / "n.edg.xml"),
                    "-o", str(out / "n.net.xml")], check=True, capture_output=True, env=env)
    (out / "n.sumocfg").write_text('<configuration><input><net-file value="n.net.xml"/>'
                                   "</input></configuration>")
    return out / "n.sumocfg"


def test_road_grade_enters_the_road_load_on_sumo(tmp_path):
    """Where the network has elevation, SUMO's slope of every member is read each step and
    the grade term m g sin(theta) v is in the power: on the 2 % climb each car draws that much
    more than on the level, at the same constant speed."""
    from platoon.config import experiment_from_dict

    exp = experiment_from_dict({
        "name": "hill", "plant": "sumo", "duration_s": 60.0, "step_s": 0.1,
        "output": {"report": False},
        "platoon": {"size": 3, "vehicle_class": "car", "spacing_m": 8.0},
        "initial": {"speed_mps": 20.0},
        "leader": {"profile": "constant", "speed_mps": 20.0},
        "energy": {"drafting": False},
        "sumo": {"sumocfg": str(hill(tmp_path / "net")), "edges": ["up", "flat"],
                 "depart_pos_m": 1700.0}})
    traj = simulate(exp, tmp_path / "run").trajectories.dropna(subset=["accel_mps2"])
    assert "slope_deg" in traj.columns
    theta = math.degrees(math.atan(40 / 2000))
    up = traj[traj.position_m < 1950]
    flat = traj[traj.position_m > 2100]
    assert len(up) and len(flat)
    np.testing.assert_allclose(up.slope_deg, theta, rtol=1e-3)
    np.testing.assert_allclose(flat.slope_deg, 0.0, atol=1e-9)
    m, eta = 1830.0, 0.98
    grade_w = m * G * math.sin(math.radians(theta)) * 20.0 / eta
    rolling_cos = m * G * 0.01 * 20.0 * (math.cos(math.radians(theta)) - 1) / eta
    assert up.power_w.mean() - flat.power_w.mean() == pytest.approx(grade_w + rolling_cos,
                                                                   rel=1e-6)
    # and on the flat highway no slope is read at all (no column, no per-step getSlope)
    flat_run = simulate(experiment_from_dict({
        "name": "flat", "plant": "sumo", "duration_s": 2.0, "output": {"report": False},
        "platoon": {"size": 2, "vehicle_class": "car"}}), tmp_path / "flat").trajectories
    assert "slope_deg" not in flat_run.columns
