"""Hostile vehicle classes, drafting tables and energy settings: refused before anything runs,
one line naming the file, the field, the value and what is allowed, exit 2."""

from __future__ import annotations

import pytest
from hostile_helpers import TINY, assert_refused, run_cli, tiny, write

TRUCKS = 'vehicle_class = "truck"'
BUS = ('powertrain = "electric"\nlength_m = 12.0\naccel_max_mps2 = 1.0\n'
       'decel_max_mps2 = 4.0\nlag_s = 0.5\nfrontal_area_m2 = 8.0\ndrag_coefficient = 0.6\n'
       'rolling_coefficient = 0.007\ndrivetrain_efficiency = 0.9\nauxiliary_power_w = 3000.0\n'
       'drafting = "off"')


def truck(lines: str, **more: str) -> str:
    """TINY of trucks whose class ``[vehicles.truck]`` has ``lines``."""
    return tiny(platoon=TRUCKS, **more, **{"vehicles.truck": lines})


def bus(lines: str = "") -> str:
    return tiny(platoon='vehicle_class = "bus"', **{"vehicles.bus": BUS + lines})


def van_table(lines: str) -> str:
    """TINY of vans (the car class) with a drafting table of ``lines``."""
    return tiny(platoon='vehicle_class = "van"',
                **{"vehicles.van": 'base = "car"\ndrafting = "table"',
                   "vehicles.van.drafting_table": lines})

REFUSED = [
    # (id, experiment text, field named, words of the message)
    ("mass-negative", truck("mass_kg = -100.0"), "vehicles.truck.mass_kg",
     "-100.0 is not allowed; must be > 0"),
    ("power-negative", truck("power_max_w = -5.0"), "vehicles.truck.power_max_w",
     "-5.0 is not allowed; must be > 0"),
    ("power-zero", truck("power_max_w = 0.0"), "vehicles.truck.power_max_w", "must be > 0"),
    ("efficiency-above-one", truck("drivetrain_efficiency = 1.5"),
     "vehicles.truck.drivetrain_efficiency", "<= 1"),
    ("drag-negative", truck("drag_coefficient = -0.1"), "vehicles.truck.drag_coefficient",
     "must be >= 0"),
    ("mass-not-a-number", truck('mass_kg = "heavy"'), "vehicles.truck.mass_kg",
     "expected a number"),
    ("class-without-mass", bus(), "vehicles.bus.mass_kg", "missing mass_kg: a class needs"),
    ("combustion-without-fuel-map",
     tiny(platoon='vehicle_class = "bus"',
          **{"vehicles.bus": BUS.replace('"electric"', '"combustion"') + "\nmass_kg = 1.2e4"}),
     "vehicles.bus.idle_fuel_g_per_s", "missing idle_fuel_g_per_s"),
    ("unknown-class", tiny(platoon='vehicle_class = "tank"'), "platoon.vehicle_class",
     "unknown vehicle class 'tank'"),
    ("unknown-base", tiny(platoon='vehicle_class = "x"', **{"vehicles.x": 'base = "lorry"'}),
     "vehicles.x.base", "'lorry' is not a built-in class"),
    ("class-list-length", tiny(platoon='vehicle_class = ["car", "car"]'),
     "platoon.vehicle_class", "has 2 entries but the platoon has 3"),
    ("class-defined-not-used", tiny(platoon='vehicle_class = "car"',
                                    **{"vehicles.truck": "mass_kg = 1.0"}),
     "vehicles.truck", "no member uses it"),
    ("unknown-class-key", truck("mas_kg = 1.0"), "vehicles.truck.mas_kg",
     "did you mean 'mass_kg'"),
    ("unknown-drafting", truck('drafting = "slipstream"'), "vehicles.truck.drafting",
     "expected one of 'off', 'cerutti2021', 'nacfe2016', 'table'"),
    ("table-not-monotone", van_table("gap_m = [2.0, 5.0, 10.0, 20.0]\n"
                                     "ahead_ratio = [0.6, 0.8, 0.7, 1.0]"),
     "vehicles.van.drafting_table.ahead_ratio", "not monotone in the gap: 0.8 at 5 m but 0.7"),
    ("behind-table-not-monotone", van_table("gap_m = [2.0, 5.0, 10.0]\n"
                                            "ahead_ratio = [0.6, 0.8, 1.0]\n"
                                            "behind_ratio = [0.9, 0.8, 1.0]"),
     "vehicles.van.drafting_table.behind_ratio", "not monotone in the gap"),
    ("table-gaps-not-increasing", van_table("gap_m = [2.0, 2.0, 10.0]\n"
                                            "ahead_ratio = [0.6, 0.8, 1.0]"),
     "vehicles.van.drafting_table.ahead_ratio", "strictly increasing"),
    ("table-not-ending-at-one", van_table("gap_m = [2.0, 10.0]\nahead_ratio = [0.6, 0.9]"),
     "vehicles.van.drafting_table.ahead_ratio", "must end at the gap where"),
    ("table-ratio-above-one", van_table("gap_m = [2.0, 10.0]\nahead_ratio = [1.2, 1.0]"),
     "vehicles.van.drafting_table.ahead_ratio", "must lie in (0, 1]"),
    ("table-lengths-differ", van_table("gap_m = [2.0, 10.0]\nahead_ratio = [0.5, 0.9, 1.0]"),
     "vehicles.van.drafting_table.ahead_ratio", "3 ratios for 2 gaps"),
    ("table-two-gap-units", van_table("gap_m = [2.0, 10.0]\ngap_lengths = [1.0, 2.0]\n"
                                      "ahead_ratio = [0.5, 1.0]"),
     "vehicles.van.drafting_table", "one of them"),
    ("table-missing", tiny(platoon='vehicle_class = "van"',
                           **{"vehicles.van": 'base = "car"\ndrafting = "table"'}),
     "vehicles.van.drafting_table", "needs [vehicles.van.drafting_table]"),
    ("energy-without-classes", tiny(energy="drafting = false"), "energy",
     "needs vehicle classes"),
    ("sumo-model-on-ideal", tiny(platoon='vehicle_class = "car"', energy="sumo_model = true"),
     "energy.sumo_model", "plant = 'sumo' only"),
    ("sumo-model-combustion", tiny(top='plant = "sumo"', platoon=TRUCKS,
                                   energy="sumo_model = true"),
     "energy.sumo_model", "class 'truck' is a combustion vehicle"),
    ("native-follower-power-limited",
     tiny(top='plant = "sumo"', platoon=TRUCKS + '\nspacing_policy = "time-headway"',
          controller='protocol = "sumo-acc"'),
     "platoon.vehicle_class", "the power limit of class 'truck'"),
    ("vtype-mass-twice", tiny(top='plant = "sumo"', platoon=TRUCKS,
                              sumo="vtype = { mass = 3000.0 }"), "sumo.vtype.mass",
     "comes from the members' vehicle classes"),
    ("combustion-regen", truck("regen_efficiency = 0.5"), "vehicles.truck.regen_efficiency",
     "recovers no braking energy"),
]


@pytest.mark.parametrize(("text", "field", "words"), [r[1:] for r in REFUSED],
                         ids=[r[0] for r in REFUSED])
def test_bad_vehicle_class_is_refused_in_one_line(tmp_path, capsys, text, field, words):
    exp = write(tmp_path / "e.toml", text)
    out = tmp_path / "runs-here"
    code, _, err = run_cli(["run", exp, "--out", out], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", words)
    assert not out.exists()


def test_a_good_class_file_runs(tmp_path, capsys):
    """The refusals above are about the value, not the tables: the same tables with good
    values run (the monotone table, the complete bus)."""
    good = [bus("\nmass_kg = 12000.0"),
            van_table("gap_m = [2.0, 5.0, 10.0, 20.0]\nahead_ratio = [0.6, 0.7, 0.8, 1.0]"),
            truck("mass_kg = 36000.0")]
    for k, text in enumerate(good):
        exp = write(tmp_path / f"g{k}.toml", text)
        code, _, err = run_cli(["run", exp, "--out", tmp_path / f"out{k}", "--quiet"], capsys)
        assert code == 0, err
    assert TINY  # the base of every case above runs too (tests/hostile/test_hostile_values)
