"""Vehicle classes: what a platoon member is physically (mass, frontal area, drag, rolling
resistance, engine power, brakes, actuator lag, powertrain, drafting model).

A class is named per member in ``[platoon] vehicle_class`` (one name, or a list of N) and
defined in ``[vehicles.<name>]`` (any field; ``base = "<built-in>"`` starts from a built-in
class, and a table named like a built-in extends it).  Where a class is given, it supplies
each member's ``platoon.length_m``, ``accel_max_mps2``, ``decel_max_mps2`` and the
followers' ``actuation.lag_s`` unless the experiment gives those fields itself; the
resolved ``config.toml`` writes every class used, field by field, so a rerun is exact.
The leader keeps ``actuation.leader_lag_s`` (default 0: it realises its profile as written).

Built-in classes
----------------
``car``
    A compact battery-electric car with the parameters of SUMO's documented electric
    vehicle, the Kia Soul EV 2020 (sumo.dlr.de/docs/Models/Electric.html; SUMO's
    ``EnergyParams`` defaults): 1830 kg, 2.6 m², C_D 0.35, C_r 0.01, 98 % propulsion and
    96 % recuperation efficiency, 100 W auxiliary load, 150 kW motor; 4.2 m long, 2.5 m/s²
    up, 6 m/s² down, 0.5 s actuator lag (Plexe's default engine lag); drafting
    ``cerutti2021``.
``truck``
    A diesel tractor-semitrailer: 29,400 kg (the loaded weight of the FHWA/PATH three-truck
    platooning tests, McAuliffe et al. 2017/2018), 16.5 m (the EU maximum for an
    articulated vehicle), 10 m² frontal area, C_D 0.6, C_r 0.006, 330 kW engine, 90 %
    drivetrain efficiency, a Willans-line fuel map (42 % marginal efficiency, 0.7 g/s at
    zero power, diesel 42.8 MJ/kg, 832 g/L), 2 kW auxiliary load, 1.0 m/s² up, 5 m/s² down
    (UN R13's type-0 minimum for N3 vehicles), 0.8 s actuator lag; drafting ``nacfe2016``.
    At 28 m/s this truck needs 128 kW at the wheels and burns 8.7 g/s (37 L/100 km).

See :mod:`platoon.energy` for the equations the fields enter and :mod:`platoon.drafting`
for the drafting models.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from platoon.drafting import GAP_UNITS, PRESETS, Drafting, table_curve
from platoon.errors import InputError

if TYPE_CHECKING:
    from platoon.config import Experiment

POWERTRAINS = ("electric", "combustion")
#: The drafting choices of a class: a preset, ``off``, or ``table`` (``drafting_table``).
DRAFTING_CHOICES = (*PRESETS, "table")


@dataclass(frozen=True)
class DraftingTableSpec:
    """A user's drafting measurements (``[vehicles.<name>.drafting_table]``).

    ``gap_m`` or ``gap_lengths`` (one of them: metres or the member's own lengths), with
    ``ahead_ratio`` (drag ratio of a member with another directly ahead at that gap) and
    ``behind_ratio`` (with another directly behind; default: no gain from behind).  Ratios
    must not decrease as the gap grows and end at 1 (see :class:`platoon.drafting.Table`).
    """

    gap_m: tuple[float, ...] | None = None
    gap_lengths: tuple[float, ...] | None = None
    ahead_ratio: tuple[float, ...] | None = None
    behind_ratio: tuple[float, ...] | None = None
    source: str | None = None


@dataclass(frozen=True)
class VehicleClassSpec:
    """One vehicle class (``[vehicles.<name>]``); every field optional where a ``base``
    supplies it.

    Attributes
    ----------
    base : name of the built-in class this one starts from.
    powertrain : ``electric`` (battery: drivetrain and regenerative efficiencies) or
        ``combustion`` (Willans-line fuel map, no regeneration).
    length_m, accel_max_mps2, decel_max_mps2 : the member's length and fixed limits.
    lag_s : first-order actuator lag of the class's followers [s].
    mass_kg, frontal_area_m2, drag_coefficient, rolling_coefficient : road load.
    rotating_mass_kg : equivalent mass of the rotating parts (SUMO's ``rotatingMass``).
    power_max_w : engine or motor power [W]; acceleration is limited by it (absent:
        unlimited).
    drivetrain_efficiency : store (battery, or engine shaft) to wheel, in (0, 1].
    regen_efficiency : wheel to battery when braking (electric), in [0, 1].
    auxiliary_power_w : constant load (air conditioning, pumps) [W].
    idle_fuel_g_per_s, engine_efficiency, fuel_lhv_j_per_g, fuel_density_g_per_l :
        the combustion engine's Willans-line fuel map and its fuel.
    drafting : a preset of :mod:`platoon.drafting` (``cerutti2021``, ``nacfe2016``),
        ``off``, or ``table`` (then ``drafting_table``).
    """

    base: str | None = None
    description: str | None = None
    powertrain: Literal["electric", "combustion"] | None = None
    length_m: float | None = None
    accel_max_mps2: float | None = None
    decel_max_mps2: float | None = None
    lag_s: float | None = None
    mass_kg: float | None = None
    frontal_area_m2: float | None = None
    drag_coefficient: float | None = None
    rolling_coefficient: float | None = None
    rotating_mass_kg: float | None = None
    power_max_w: float | None = None
    drivetrain_efficiency: float | None = None
    regen_efficiency: float | None = None
    auxiliary_power_w: float | None = None
    idle_fuel_g_per_s: float | None = None
    engine_efficiency: float | None = None
    fuel_lhv_j_per_g: float | None = None
    fuel_density_g_per_l: float | None = None
    drafting: Literal[DRAFTING_CHOICES] | None = None  # type: ignore[valid-type]
    drafting_table: DraftingTableSpec | None = None


@dataclass(frozen=True)
class EnergySpec:
    """``[energy]``: how a platoon of vehicle classes is accounted (:mod:`platoon.energy`).

    ``drafting``: each class's drafting model (false: every member's drag is its own, as
    without drafting).  ``sumo_model``: on SUMO, also give the members SUMO's own Energy
    model (``emissionClass="Energy/unknown"``) with the same parameters and log its power as
    ``sumo_power_w`` (electric classes; SUMO's model knows no drafting).
    """

    drafting: bool = True
    sumo_model: bool = False


BUILTIN: dict[str, VehicleClassSpec] = {
    "car": VehicleClassSpec(
        description="battery-electric compact car (SUMO's Kia Soul EV 2020 parameters)",
        powertrain="electric", length_m=4.2, accel_max_mps2=2.5, decel_max_mps2=6.0,
        lag_s=0.5, mass_kg=1830.0, frontal_area_m2=2.6, drag_coefficient=0.35,
        rolling_coefficient=0.01, rotating_mass_kg=0.0, power_max_w=150e3,
        drivetrain_efficiency=0.98, regen_efficiency=0.96, auxiliary_power_w=100.0,
        drafting="cerutti2021"),
    "truck": VehicleClassSpec(
        description="diesel tractor-semitrailer, 29.4 t",
        powertrain="combustion", length_m=16.5, accel_max_mps2=1.0, decel_max_mps2=5.0,
        lag_s=0.8, mass_kg=29400.0, frontal_area_m2=10.0, drag_coefficient=0.6,
        rolling_coefficient=0.006, rotating_mass_kg=0.0, power_max_w=330e3,
        drivetrain_efficiency=0.9, regen_efficiency=0.0, auxiliary_power_w=2000.0,
        idle_fuel_g_per_s=0.7, engine_efficiency=0.42, fuel_lhv_j_per_g=42.8e3,
        fuel_density_g_per_l=832.0, drafting="nacfe2016"),
}

#: Fields every class needs, and those a combustion class needs besides.
_NEEDED = ("powertrain", "length_m", "accel_max_mps2", "decel_max_mps2", "lag_s", "mass_kg",
           "frontal_area_m2", "drag_coefficient", "rolling_coefficient",
           "drivetrain_efficiency", "auxiliary_power_w", "drafting")
_COMBUSTION = ("idle_fuel_g_per_s", "engine_efficiency", "fuel_lhv_j_per_g",
               "fuel_density_g_per_l")
#: (field, lower bound, strict, upper bound) of the numbers.
_BOUNDS = (("length_m", 0.0, True, 100.0), ("accel_max_mps2", 0.0, True, None),
           ("decel_max_mps2", 0.0, True, None), ("lag_s", 0.0, False, 60.0),
           ("mass_kg", 0.0, True, 1e6), ("frontal_area_m2", 0.0, True, 100.0),
           ("drag_coefficient", 0.0, False, 10.0), ("rolling_coefficient", 0.0, False, 1.0),
           ("rotating_mass_kg", 0.0, False, 1e6), ("power_max_w", 0.0, True, 1e8),
           ("drivetrain_efficiency", 0.0, True, 1.0), ("regen_efficiency", 0.0, False, 1.0),
           ("auxiliary_power_w", 0.0, False, 1e7), ("idle_fuel_g_per_s", 0.0, False, 1e3),
           ("engine_efficiency", 0.0, True, 1.0), ("fuel_lhv_j_per_g", 0.0, True, 1e6),
           ("fuel_density_g_per_l", 0.0, True, 1e5))


def resolve_class(name: str, given: VehicleClassSpec | None, file: str | None) -> \
        VehicleClassSpec:
    """The complete class ``name``: its base's fields, then its own, validated.

    Raises
    ------
    InputError
        An unknown base or class, a field a class needs that neither it nor its base gives,
        a number out of range (a negative mass or power...), a drafting table that is not
        monotone in the gap.
    """
    where = f"vehicles.{name}"
    base_name = given.base if given is not None and given.base is not None else (
        name if name in BUILTIN else None)
    if given is None and name not in BUILTIN:
        raise InputError(f"unknown vehicle class {name!r}; built-in: "
                         f"{', '.join(sorted(BUILTIN))}, or define [{where}]", file=file,
                         field="platoon.vehicle_class")
    if base_name is not None and base_name not in BUILTIN:
        raise InputError(f"{base_name!r} is not a built-in class; allowed: "
                         f"{', '.join(sorted(BUILTIN))}", file=file, field=f"{where}.base")
    merged = dataclasses.asdict(BUILTIN[base_name]) if base_name is not None else {}
    if given is not None:
        own = {k: v for k, v in dataclasses.asdict(given).items() if v is not None}
        if "drafting_table" in own and "drafting" not in own:
            own["drafting"] = "table"
        if own.get("drafting") not in (None, "table"):
            merged.pop("drafting_table", None)
        merged.update(own)
    merged["base"] = base_name
    table = merged.pop("drafting_table", None)
    spec = VehicleClassSpec(**merged, drafting_table=(DraftingTableSpec(**table)
                                                      if isinstance(table, dict) else table))
    _check(spec, where, file)
    if spec.powertrain == "electric" and spec.regen_efficiency is None:
        spec = dataclasses.replace(spec, regen_efficiency=0.0)
    if spec.rotating_mass_kg is None:
        spec = dataclasses.replace(spec, rotating_mass_kg=0.0)
    return spec


def _check(spec: VehicleClassSpec, where: str, file: str | None) -> None:
    need = list(_NEEDED) + (list(_COMBUSTION) if spec.powertrain == "combustion" else [])
    missing = [f for f in need if getattr(spec, f) is None]
    if missing:
        raise InputError(f"missing {', '.join(missing)}: a class needs "
                         f"{', '.join(need)} (give them, or base = one of "
                         f"{', '.join(sorted(BUILTIN))})", file=file,
                         field=f"{where}.{missing[0]}")
    for name, lo, strict, hi in _BOUNDS:
        v = getattr(spec, name)
        if v is None:
            continue
        if (v <= lo if strict else v < lo) or (hi is not None and v > hi):
            rel = ">" if strict else ">="
            top = f" and <= {hi:g}" if hi is not None else ""
            raise InputError(f"{v!r} is not allowed; must be {rel} {lo:g}{top}", file=file,
                             field=f"{where}.{name}")
    if spec.powertrain == "combustion" and spec.regen_efficiency:
        raise InputError(f"{spec.regen_efficiency!r}: a combustion powertrain recovers no "
                         "braking energy; use 0 (or powertrain = 'electric')", file=file,
                         field=f"{where}.regen_efficiency")
    t = spec.drafting_table
    if spec.drafting == "table":
        if t is None:
            raise InputError("drafting = 'table' needs [" + where + ".drafting_table] (gap_m "
                             "or gap_lengths, ahead_ratio, behind_ratio)", file=file,
                             field=f"{where}.drafting_table")
        drafting_of(spec, where, file)
    elif t is not None:
        raise InputError(f"a drafting_table is given but drafting = {spec.drafting!r}; set "
                         "drafting = 'table' to use it", file=file,
                         field=f"{where}.drafting_table")


def drafting_of(spec: VehicleClassSpec, where: str = "vehicles", file: str | None = None) -> \
        Drafting:
    """The :class:`~platoon.drafting.Drafting` model of a resolved class."""
    if spec.drafting != "table":
        return PRESETS[spec.drafting]
    t = spec.drafting_table
    field = f"{where}.drafting_table"
    if (t.gap_m is None) == (t.gap_lengths is None):
        raise InputError("give gap_m (metres) or gap_lengths (the member's own lengths), one "
                         "of them", file=file, field=field)
    if t.ahead_ratio is None:
        raise InputError("missing ahead_ratio (the drag ratio of a member with another "
                         "directly ahead, one per gap)", file=file, field=f"{field}.ahead_ratio")
    gaps, unit = (t.gap_m, "m") if t.gap_m is not None else (t.gap_lengths, "length")
    assert unit in GAP_UNITS
    ahead = table_curve(gaps, t.ahead_ratio, unit, file=file, field=f"{field}.ahead_ratio")
    behind_ratio = t.behind_ratio if t.behind_ratio is not None else (1.0,) * len(gaps)
    behind = table_curve(gaps, behind_ratio, unit, file=file, field=f"{field}.behind_ratio")
    return Drafting("table", ahead, behind, t.source or "user table")


def apply_vehicle_classes(exp: Experiment, data: dict, file: str | None) -> Experiment:
    """``exp`` with its vehicle classes resolved and their fields filled in.

    Parameters
    ----------
    exp : the loaded experiment.
    data : the experiment file's tables as read (to tell a field given from a default).
    file : named in error messages.

    Returns
    -------
    Experiment
        ``vehicles`` holds every class used, complete; ``platoon.length_m``,
        ``accel_max_mps2``, ``decel_max_mps2`` and ``actuation.lag_s`` (followers) come from
        the classes where the file does not give them; ``energy`` is written out.

    Raises
    ------
    InputError
        See :func:`resolve_class`; also a class list of the wrong length, ``[energy]`` or
        ``[vehicles]`` without ``platoon.vehicle_class``.
    """
    p = exp.platoon
    names = p.vehicle_class
    if names is None:
        if exp.energy is not None:
            raise InputError("[energy] needs vehicle classes: set platoon.vehicle_class "
                             f"(built-in: {', '.join(sorted(BUILTIN))})", file=file,
                             field="energy")
        if exp.vehicles:
            raise InputError("vehicle classes are defined but no member uses one: set "
                             "platoon.vehicle_class", file=file, field="vehicles")
        return exp
    n = p.size
    per = (names,) * n if isinstance(names, str) else tuple(names)
    if len(per) != n:
        raise InputError(f"has {len(per)} entries but the platoon has {n} vehicles; give one "
                         f"name or {n}", file=file, field="platoon.vehicle_class")
    given = dict(exp.vehicles or {})
    unused = sorted(set(given) - set(per))
    if unused:
        raise InputError(f"class {unused[0]!r} is defined but no member uses it (classes "
                         f"used: {', '.join(sorted(set(per)))})", file=file,
                         field=f"vehicles.{unused[0]}")
    classes = {name: resolve_class(name, given.get(name), file) for name in dict.fromkeys(per)}
    raw_p = data.get("platoon") or {}
    raw_a = data.get("actuation") or {}
    fill = {}
    for key in ("length_m", "accel_max_mps2", "decel_max_mps2"):
        if key not in raw_p:
            fill[key] = tuple(float(getattr(classes[c], key)) for c in per)
    platoon = dataclasses.replace(p, vehicle_class=per, **fill)
    actuation = exp.actuation
    if "lag_s" not in raw_a:
        lag = [float(classes[c].lag_s) for c in per]
        lag[0] = float(actuation.leader_lag_s)
        actuation = dataclasses.replace(actuation, lag_s=tuple(lag))
    return dataclasses.replace(exp, platoon=platoon, actuation=actuation, vehicles=classes,
                               energy=exp.energy if exp.energy is not None else EnergySpec())


def member_classes(exp: Experiment) -> list[VehicleClassSpec] | None:
    """Each member's resolved class (None when the experiment names none)."""
    names = exp.platoon.vehicle_class
    if names is None:
        return None
    per = (names,) * exp.n if isinstance(names, str) else tuple(names)
    return [exp.vehicles[c] for c in per]


def class_names(exp: Experiment) -> tuple[str, ...] | None:
    """Each member's class name (None when the experiment names none)."""
    names = exp.platoon.vehicle_class
    if names is None:
        return None
    return (names,) * exp.n if isinstance(names, str) else tuple(names)


def power_limited(exp: Experiment) -> np.ndarray:
    """Which members have a power limit (shape (N,), all False without classes)."""
    classes = member_classes(exp)
    if classes is None:
        return np.zeros(exp.n, dtype=bool)
    return np.array([c.power_max_w is not None for c in classes])


def check_energy(exp: Experiment, file: str | None) -> None:
    """Settings the vehicle classes cannot honour, refused (called by
    :func:`platoon.config.validate`).

    Raises
    ------
    InputError
        ``energy.sumo_model`` off SUMO, with a combustion member or with
        ``sumo.log_emissions`` (SUMO's Energy model has no fuel); a power limit on a member
        that SUMO's own controller drives (a SUMO-native protocol's followers, a ``traffic``
        leader), which the tool cannot apply.
    """
    from platoon.config import NATIVE_PROTOCOLS

    classes = member_classes(exp)
    if classes is None:
        return
    if exp.energy.sumo_model:
        if exp.plant != "sumo":
            raise InputError("SUMO's own Energy model runs on plant = 'sumo' only", file=file,
                             field="energy.sumo_model")
        burn = [n for n, c in zip(class_names(exp), classes, strict=True)
                if c.powertrain == "combustion"]
        if burn:
            raise InputError(f"class {burn[0]!r} is a combustion vehicle: SUMO's Energy model "
                             "is an electricity-consumption model (use electric classes, or "
                             "sumo.log_emissions with an HBEFA emissionClass in sumo.vtype for "
                             "SUMO's fuel)", file=file, field="energy.sumo_model")
        if exp.sumo.log_emissions:
            raise InputError("energy.sumo_model gives the members SUMO's Energy model, which "
                             "has no fuel or CO2: sumo.log_emissions would log zeros; use one "
                             "of them", file=file, field="energy.sumo_model")
    for key in ("mass", "emissionClass") if exp.energy.sumo_model else ("mass",):
        if key in (exp.sumo.vtype or {}):
            raise InputError(f"{key!r} comes from the members' vehicle classes "
                             "(platoon.vehicle_class); leave it out of sumo.vtype", file=file,
                             field=f"sumo.vtype.{key}")
    limited = power_limited(exp)
    names = class_names(exp)
    if exp.controller.protocol in NATIVE_PROTOCOLS and limited[1:].any():
        k = 1 + int(np.argmax(limited[1:]))
        raise InputError(f"{exp.controller.protocol!r}: SUMO's own controller drives the "
                         f"followers, so the power limit of class {names[k]!r} "
                         "(power_max_w) cannot be applied to them; use a Python law or a "
                         "class without power_max_w", file=file, field="platoon.vehicle_class")
    if exp.leader.profile == "traffic" and limited[0]:
        raise InputError(f"a 'traffic' leader is driven by SUMO, so the power limit of its "
                         f"class {names[0]!r} (power_max_w) cannot be applied to it; give the "
                         "leader a class without power_max_w", file=file,
                         field="platoon.vehicle_class")
