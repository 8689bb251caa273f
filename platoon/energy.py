r"""Energy per vehicle and power-limited acceleration: the road-load physics both plants read.

Road load
---------
Over a step of length :math:`h` a member holds its realised acceleration :math:`a` (both
sampled plants do), so its speed goes linearly from :math:`v_0` to :math:`v_1 = v_0 + a h`.
The power at the wheels is

.. math::  P = \bigl(m_e a + m g \sin\theta + m g C_r \cos\theta\,\mathrm{sgn}\,v
           + \tfrac12 \rho\, C_D(g, \mathrm{position})\, A\, v |v|\bigr)\, v,

:math:`m_e = m + m_\mathrm{rot}` (rotating parts), :math:`\theta` the road grade (SUMO's
``vehicle.getSlope`` where the network has elevation, else 0), :math:`C_D = C_{D,0}\,r` with
the drafting ratio :math:`r` of :mod:`platoon.drafting` at the step's starting gaps,
:math:`\rho = 1.2041` kg/m³ and :math:`g = 9.80665` m/s² (SUMO's constants).  Its integral
over the step is taken exactly (:func:`wheel_energy`):
:math:`\int v\,dt = h \bar v`, :math:`\int |v|\,dt` and :math:`\int |v|^3 dt` for the linear
speed (split where it changes sign, which only the ideal plant allows).

From the wheels to the energy store, with the step's mean wheel power :math:`P_w`:

* **electric**: :math:`P_s = P_w / \eta_d` when :math:`P_w > 0`, :math:`\eta_r P_w` when
  braking (regeneration), plus the auxiliary load :math:`P_\mathrm{aux}`;
* **combustion** (Willans-line fuel map, Guzzella & Sciarretta, *Vehicle Propulsion
  Systems*, 3rd ed., 2013, sec. 3.3): fuel rate
  :math:`\dot m_f = \dot m_0 + (\max(P_w, 0)/\eta_d + P_\mathrm{aux}) / (\eta_e\, H_l)`
  (no fuel recovered when braking; :math:`\dot m_0` the fuel at zero power), fuel power
  :math:`P_s = \dot m_f H_l`.

``power_w`` in the trajectories is :math:`P_s` over the step that starts at ``time_s``,
``energy_j`` its integral from the start of control to that step's end, ``drag_ratio`` the
:math:`r` of that step.  The saving of the platoon is against the same members driving the
same speed profiles alone (:math:`r = 1`): ``1 - E / E_alone``.

SUMO's Energy model (``emissionClass="Energy/unknown"``, ``HelpersEnergy``) computes, per
step, the wheel power :math:`m_e a \bar v + m g \sin\theta\, v_1 + m g C_r v_1 + \frac12
\rho C_D A v_1^3` through the same efficiencies, plus the auxiliary load (measured on
libsumo 1.28 to 1e-15 W): the kinetic term is the same, the others are taken at the step's
end speed :math:`v_1` instead of integrated over the step; it has no drafting (measured:
``vehicle.setParameter`` and ``vehicletype.setParameter`` of ``airDragCoefficient`` do not
reach the model of a vehicle already driving: SUMO reads a type's energy parameters when
the type is created).

Power-limited acceleration
--------------------------
A member with an engine or motor of power :math:`P_\max` cannot accelerate beyond

.. math::  a \le a_P(v) = \bigl(\eta_d P_\max / v - F(v)\bigr) / m_e, \qquad
           F(v) = m g (C_r \cos\theta + \sin\theta) + \tfrac12 \rho C_D A v^2,

at the step's starting speed (on a level road this is below :math:`P_\max / (m v)`), besides
its fixed limits; :class:`TractionLimit` caps the realised acceleration of both plants, and
a ``power-limit`` event marks when the cap starts to bind.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from platoon.drafting import Drafting, PowerLaw, Table
from platoon.plant import Event
from platoon.vehicles import class_names, drafting_of, member_classes

if TYPE_CHECKING:
    from platoon.analysis.metrics import Energy
    from platoon.config import Experiment
    from platoon.plant import Snapshot

#: Air density [kg/m^3] and gravity [m/s^2], SUMO's (``HelpersEnergy``, ``GRAVITY``).
RHO_AIR = 1.2041
GRAVITY = 9.80665
#: Joules in a kWh.
J_PER_KWH = 3.6e6
#: Columns the energy model adds to ``trajectories.parquet``.
COLUMNS = ("drag_ratio", "power_w", "energy_j")
#: SUMO's own Energy model's power over the step (``[energy] sumo_model``).
SUMO_POWER = "sumo_power_w"
#: The grade SUMO reports (degrees), where the network has elevation.
SLOPE = "slope_deg"


@dataclass(frozen=True)
class Fleet:
    """Per-member arrays of the vehicle classes (shape (N,) each), for vectorised physics.

    Built by :meth:`from_experiment`; ``drafting`` holds one model per distinct class with
    the members it applies to.  The drafting ratios of one gap array are computed once
    (the power limit and the energy meter read the same snapshot's gaps).
    """

    ids: tuple[str, ...]
    classes: tuple[str, ...]
    electric: np.ndarray
    length_m: np.ndarray
    mass_kg: np.ndarray
    inertia_kg: np.ndarray
    area_cd: np.ndarray
    rolling: np.ndarray
    power_max_w: np.ndarray
    eta: np.ndarray
    eta_regen: np.ndarray
    aux_w: np.ndarray
    idle_g_per_s: np.ndarray
    eta_engine_lhv: np.ndarray
    lhv_j_per_g: np.ndarray
    density_g_per_l: np.ndarray
    accel_max_mps2: np.ndarray
    drafting: tuple[tuple[Drafting, np.ndarray], ...]
    drafting_on: bool
    _fast: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_experiment(cls, exp: Experiment) -> Fleet | None:
        """The fleet of ``exp``'s vehicle classes (None when it names none)."""
        classes = member_classes(exp)
        if classes is None:
            return None

        def arr(name: str, default: float = 0.0) -> np.ndarray:
            return np.array([default if getattr(c, name) is None else float(getattr(c, name))
                             for c in classes])

        names = class_names(exp)
        groups = []
        drafting_on = bool(exp.energy.drafting)
        for name in dict.fromkeys(names):
            model = drafting_of(exp.vehicles[name])
            if model.name != "off":
                groups.append((model, np.array([c == name for c in names])))
        electric = np.array([c.powertrain == "electric" for c in classes])
        lhv = arr("fuel_lhv_j_per_g", 1.0)
        fleet = cls(
            ids=tuple(exp.platoon.ids), classes=names, electric=electric,
            length_m=np.asarray(exp.platoon.length_m, float), mass_kg=arr("mass_kg"),
            inertia_kg=arr("mass_kg") + arr("rotating_mass_kg"),
            area_cd=arr("frontal_area_m2") * arr("drag_coefficient"),
            rolling=arr("rolling_coefficient"), power_max_w=arr("power_max_w", np.inf),
            eta=arr("drivetrain_efficiency", 1.0), eta_regen=arr("regen_efficiency"),
            aux_w=arr("auxiliary_power_w"), idle_g_per_s=arr("idle_fuel_g_per_s"),
            eta_engine_lhv=arr("engine_efficiency", 1.0) * lhv, lhv_j_per_g=lhv,
            density_g_per_l=arr("fuel_density_g_per_l", 1.0),
            accel_max_mps2=np.asarray(exp.platoon.accel_max_mps2, float),
            drafting=tuple(groups) if drafting_on else (), drafting_on=drafting_on)
        fleet._prepare()
        return fleet

    def _prepare(self) -> None:
        """Constants of the per-step formulas, precomputed once (the step is in every
        run's budget): per-member power-law coefficients, the store's linear forms."""
        f = self._fast
        n = self.n
        f["all_electric"] = bool(self.electric.all())
        f["any_electric"] = bool(self.electric.any())
        f["inv_eta"] = 1.0 / self.eta
        # fuel power = H (m0 + (P+ / eta + aux) / (eta_e H)) = c0 + c1 P+
        f["ice_c0"] = self.lhv_j_per_g * (self.idle_g_per_s + self.aux_w / self.eta_engine_lhv)
        f["ice_c1"] = self.lhv_j_per_g / (self.eta * self.eta_engine_lhv)
        f["eta_power"] = self.eta * self.power_max_w
        f["rolling_force"] = self.mass_kg * GRAVITY * self.rolling
        f["inv_inertia"] = 1.0 / self.inertia_kg
        f["v_bind"] = self._binding_speed()
        f["drag_half"] = 0.5 * RHO_AIR * self.area_cd
        f["ones"] = np.ones(n)
        f["gap"] = None
        power_laws = all(isinstance(c, PowerLaw) or _is_off(c)
                         for model, _ in self.drafting for c in (model.ahead, model.behind))
        f["power_laws"] = power_laws and bool(self.drafting)
        if not f["power_laws"]:
            return
        coef = {k: np.zeros(n) for k in ("sa", "pa", "sb", "pb")}
        coef["ga"], coef["gb"] = np.ones(n), np.ones(n)
        for model, members in self.drafting:
            for curve, s_, g_, p_ in ((model.ahead, "sa", "ga", "pa"),
                                      (model.behind, "sb", "gb", "pb")):
                if _is_off(curve):
                    continue
                scale = self.length_m[members] if curve.unit == "length" else 1.0
                coef[s_][members] = curve.s_ref
                coef[g_][members] = curve.g_ref * scale
                coef[p_][members] = -curve.p
        # member i >= 1 drafts behind i-1 at gap_m[i]; member i-1 gains from i behind it
        f["sa"], f["ga"], f["pa"] = coef["sa"][1:], coef["ga"][1:], coef["pa"][1:]
        f["sb"], f["gb"], f["pb"] = coef["sb"][:-1], coef["gb"][:-1], coef["pb"][:-1]
        f["inv_ga"], f["inv_gb"] = 1.0 / f["ga"], 1.0 / f["gb"]
        # one power per step where a member's shielding and its predecessor's recovery share
        # the reference gap and exponent (a homogeneous platoon of one preset)
        f["same_curve"] = bool(np.array_equal(f["ga"], f["gb"])
                               and np.array_equal(f["pa"], f["pb"]))

    def _binding_speed(self) -> np.ndarray:
        r"""Per member, the speed below which the power limit cannot bind on a level road:
        where :math:`a_P(v)` at the drafting ratio 1 (the least it can be there) equals the
        fixed limit ``accel_max`` (the unique positive root of
        :math:`\tfrac12 \rho C_D A v^3 + (m g C_r + m_e a_\max) v - \eta_d P_\max = 0`);
        inf without a power limit."""
        out = np.full(self.n, np.inf)
        for i in np.flatnonzero(np.isfinite(self.power_max_w)):
            c3 = 0.5 * RHO_AIR * self.area_cd[i]
            c1 = self.mass_kg[i] * GRAVITY * self.rolling[i] + self.inertia_kg[i] * \
                self.accel_max_mps2[i]
            roots = np.roots([c3, 0.0, c1, -self.eta[i] * self.power_max_w[i]])
            real = roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real
            out[i] = float(real.min()) * (1 - 1e-9) if real.size else 0.0
        return out

    @property
    def n(self) -> int:
        return len(self.ids)

    def drag_ratio(self, gap_m: np.ndarray) -> np.ndarray:
        """The drafting ratio ``r`` of every member from the snapshot's gaps (``gap_m[i]``:
        member i to i-1, NaN for the leader); 1 where a class has no drafting."""
        f = self._fast
        if not self.drafting:
            return f["ones"]
        if gap_m is f["gap"]:  # the same snapshot: computed already this step
            return f["ratio"]
        if f["power_laws"]:
            g = gap_m[1:]
            r = np.empty(self.n)
            r[-1] = 1.0
            x = (np.maximum(g, f["ga"]) * f["inv_ga"]) ** f["pa"]
            r[:-1] = 1.0 - f["sb"] * (x if f["same_curve"] else
                                      (np.maximum(g, f["gb"]) * f["inv_gb"]) ** f["pb"])
            r[1:] *= 1.0 - f["sa"] * x
        else:
            r = np.ones(self.n)
            ahead = gap_m.astype(float, copy=True)
            ahead[0] = np.inf
            behind = np.empty(self.n)
            behind[:-1] = gap_m[1:]
            behind[-1] = np.inf
            for model, members in self.drafting:
                r[members] = model.ratios(ahead[members], behind[members],
                                          self.length_m[members])
        f["gap"], f["ratio"] = gap_m, r
        return r

    def wheel_parts(self, v0: np.ndarray, a: np.ndarray, h: float,
                    slope_rad: np.ndarray | None = None, *,
                    forward: bool = False) -> tuple[np.ndarray, np.ndarray]:
        r"""The wheel energy over a step as ``(rest, drag)``: the energy at the wheels is
        ``rest + drag * r`` for the drafting ratio ``r`` [J] (module docstring: the exact
        integral of :math:`P` for :math:`v` linear from ``v0`` to ``v0 + a h``).
        ``forward``: the speeds are known not to be negative (SUMO's never are)."""
        f = self._fast
        half = a * (0.5 * h)
        mid = v0 + half  # the speed at mid-step
        if not forward and (np.count_nonzero(mid + half < 0) or np.count_nonzero(v0 < 0)):
            v1 = mid + half
            a0, a1 = np.abs(v0), np.abs(v1)
            same = (v0 * v1) >= 0
            s = np.where(a0 + a1 > 0, a0 + a1, 1.0)
            i1 = np.where(same, h * (a0 + a1) / 2, h * (v0**2 + v1**2) / (2 * s))
            i3 = np.where(same, h * (a0 + a1) * (v0**2 + v1**2) / 4,
                          h * (v0**4 + v1**4) / (4 * s))
            mean = h * (v0 + v1) / 2
        else:
            # (v0 + v1) / 2 = mid, (v0^2 + v1^2) / 2 = mid^2 + half^2
            i1 = mean = mid * h
            i3 = mean * (mid * mid + half * half)
            if slope_rad is None:
                return (self.inertia_kg * a + f["rolling_force"]) * mean, f["drag_half"] * i3
        if slope_rad is None:
            rest = self.inertia_kg * a * mean + f["rolling_force"] * i1
        else:
            rest = ((self.inertia_kg * a + self.mass_kg * GRAVITY * np.sin(slope_rad)) * mean
                    + f["rolling_force"] * np.cos(slope_rad) * i1)
        return rest, f["drag_half"] * i3

    def wheel_energy(self, v0: np.ndarray, a: np.ndarray, h: float, ratio: np.ndarray,
                     slope_rad: np.ndarray | None = None) -> np.ndarray:
        """Energy at the wheels over a step of constant acceleration [J]
        (:meth:`wheel_parts` at the drafting ratio ``ratio``)."""
        rest, drag = self.wheel_parts(v0, a, h, slope_rad)
        return rest + drag * ratio

    def store_power(self, wheel_w: np.ndarray) -> np.ndarray:
        """Power drawn from the energy store for a mean wheel power [W]: battery (electric)
        or fuel (combustion; module docstring)."""
        f = self._fast
        if f["all_electric"]:
            return wheel_w * np.where(wheel_w > 0, f["inv_eta"], self.eta_regen) + self.aux_w
        pos = np.maximum(wheel_w, 0.0)
        if f["any_electric"]:
            battery = pos * f["inv_eta"] + np.minimum(wheel_w, 0.0) * self.eta_regen \
                + self.aux_w
            return np.where(self.electric, battery, f["ice_c0"] + pos * f["ice_c1"])
        return f["ice_c0"] + pos * f["ice_c1"]

    def max_accel(self, v: np.ndarray, ratio: np.ndarray,
                  slope_rad: np.ndarray | None = None) -> np.ndarray:
        """The power-limited acceleration :math:`a_P(v)` (module docstring); ``inf`` for a
        member without a power limit or at standstill."""
        f = self._fast
        if slope_rad is None:
            resist = f["rolling_force"] + f["drag_half"] * ratio * v * v
        else:
            resist = (self.mass_kg * GRAVITY * (self.rolling * np.cos(slope_rad)
                                                + np.sin(slope_rad))
                      + f["drag_half"] * ratio * v * v)
        # at standstill (or reversing, on the ideal plant) the power does not bind: 1e-300 m/s
        # makes the cap ~1e300, beyond any fixed limit
        cap = f["eta_power"] / np.maximum(v, 1e-300)
        cap -= resist
        cap *= f["inv_inertia"]
        return cap


def _is_off(curve: object) -> bool:
    return isinstance(curve, Table) and curve.ratios == (1.0,)


def _slope(extra: dict) -> np.ndarray | None:
    s = extra.get(SLOPE)
    return None if s is None else np.radians(s)


class TractionLimit:
    """Caps the realised acceleration of power-limited members (both plants call
    :meth:`apply` on the acceleration they are about to realise).

    Attributes
    ----------
    steps_limited : ndarray (N,) of int
        Steps in which the cap bound, per member.
    """

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.limited = np.isfinite(fleet.power_max_w)
        self.active = False
        self.steps_limited = np.zeros(fleet.n, dtype=np.int64)
        self._binding = np.zeros(fleet.n, dtype=bool)

    def cap(self, v: np.ndarray, gap_m: np.ndarray,
            slope_deg: np.ndarray | None = None) -> np.ndarray:
        """:math:`a_P(v)` of every member at the drafting ratio of its gaps (inf: none)."""
        f = self.fleet
        slope = None if slope_deg is None else np.radians(slope_deg)
        return f.max_accel(v, f.drag_ratio(gap_m), slope)

    def apply(self, time_s: float, a: np.ndarray, v: np.ndarray, gap_m: np.ndarray,
              events: list[Event], slope_deg: np.ndarray | None = None,
              which: np.ndarray | None = None) -> np.ndarray:
        """``min(a, a_P(v))`` for the limited members (``which``: only those, e.g. the ones
        commanded); a ``power-limit`` event when a member's cap starts to bind."""
        f = self.fleet
        if slope_deg is None and not np.count_nonzero(v > f._fast["v_bind"]) and \
                not np.count_nonzero(a > f.accel_max_mps2):
            # level road, every member slower than where its power could bind: a_P(v) >=
            # accel_max >= a (the exact test below would find nothing)
            if self.active:
                self._binding[:] = False
                self.active = False
            return a
        cap = self.cap(v, gap_m, slope_deg)
        over = a > cap
        if which is not None:
            over &= which
        if not np.count_nonzero(over):
            if self.active:
                self._binding[:] = False
                self.active = False
            return a
        out = np.where(over, cap, a)
        self.steps_limited += over
        for i in np.flatnonzero(over & ~self._binding):
            events.append(Event(float(time_s), "power-limit", f.ids[i], "",
                                f"acceleration capped at {cap[i]:.3f} m/s² (asked "
                                f"{a[i]:.3f}) by the {f.power_max_w[i] / 1e3:g} kW of class "
                                f"{f.classes[i]!r} at {v[i]:.2f} m/s"))
        self._binding = over
        self.active = True
        return out


def traction_limit(exp: Experiment) -> TractionLimit | None:
    """The power limit of ``exp``'s members (None when no member has one)."""
    fleet = Fleet.from_experiment(exp)
    if fleet is None or not np.isfinite(fleet.power_max_w).any():
        return None
    return TractionLimit(fleet)


class EnergyMeter:
    """Accounts every member's energy every step, whatever ``output.log_every`` logs.

    :meth:`step` is called once per step with the snapshot at its start and the one at its
    end, and returns the extra columns of the step's trajectory row; :meth:`section` gives
    the run record's energy figures.  The same members alone (drafting ratio 1) are
    accounted through their wheel energy's positive and negative parts, to which the
    store's energy is linear (module docstring).
    """

    def __init__(self, fleet: Fleet, step_s: float, traction: TractionLimit | None = None,
                 sumo_model: bool = False, forward: bool = False) -> None:
        self.fleet = fleet
        #: speeds are never negative (SUMO): the road load's sign cases are skipped
        self.forward = forward
        self.h = float(step_s)
        self.traction = traction
        self.sumo_model = sumo_model
        n = fleet.n
        self.columns = COLUMNS + ((SUMO_POWER,) if sumo_model else ())
        #: snapshot columns this meter reads and re-aligns instead of logging them as read
        self.consumes = (SUMO_POWER,) if sumo_model else ()
        self.energy = np.zeros(n)
        self.wheel = np.zeros(n)
        self._alone_pos = np.zeros(n)  # sum over steps of max(wheel energy alone, 0) [J]
        self._alone_neg = np.zeros(n)
        self.ratio_sum = np.zeros(n)
        self.sumo = np.zeros(n)
        self.steps = 0
        self.cruise_gap_m: float | None = None
        self._x0: np.ndarray | None = None
        self._x1: np.ndarray | None = None
        self._nan = np.full(n, np.nan)
        self._inv_h = 1.0 / self.h

    def step(self, snap: Snapshot, new: Snapshot | None) -> dict[str, np.ndarray]:
        """Account the step from ``snap`` to ``new`` (None: the run ended within it, nothing
        is accounted) and return the row's plant extras with the energy columns."""
        extra = snap.extra
        if self.consumes:
            extra = {k: v for k, v in extra.items() if k not in self.consumes}
        else:
            extra = dict(extra)
        f, h = self.fleet, self.h
        if self._x0 is None:
            self.cruise_gap_m = float(np.nanmean(snap.gap_m[1:]))
            self._x0 = snap.position_m
        if new is None:
            extra.update(drag_ratio=self._nan, power_w=self._nan, energy_j=self.energy)
            if self.sumo_model:
                extra[SUMO_POWER] = self._nan
            return extra
        rest, drag = f.wheel_parts(snap.speed_mps, new.accel_mps2, h, _slope(snap.extra),
                                   forward=self.forward)
        ratio = f.drag_ratio(snap.gap_m)
        wheel = rest + drag * ratio
        power = f.store_power(wheel * self._inv_h)
        self.energy += power * h
        self.wheel += wheel
        if f.drafting:
            rest += drag  # alone: the drafting ratio 1
            self._alone_pos += np.maximum(rest, 0.0)
            if f._fast["any_electric"]:
                self._alone_neg += np.minimum(rest, 0.0)
        self._x1 = new.position_m
        self.ratio_sum += ratio
        self.steps += 1
        extra.update(drag_ratio=ratio, power_w=power, energy_j=self.energy)  # copied by the logger
        if self.sumo_model:
            sumo = new.extra.get(SUMO_POWER, self._nan)
            self.sumo += sumo * h
            extra[SUMO_POWER] = sumo
        return extra

    @property
    def distance(self) -> np.ndarray:
        """Each member's distance over the accounted steps [m]."""
        if self._x1 is None:
            return np.zeros(self.fleet.n)
        return self._x1 - self._x0

    @property
    def alone(self) -> np.ndarray:
        """Each member's energy alone on the same speed profile [J]."""
        if not self.fleet.drafting:
            return self.energy
        f, fast = self.fleet, self.fleet._fast
        t = self.steps * self.h
        battery = (self._alone_pos * fast["inv_eta"] + self._alone_neg * f.eta_regen
                   + f.aux_w * t)
        fuel = fast["ice_c0"] * t + fast["ice_c1"] * self._alone_pos
        return np.where(f.electric, battery, fuel)

    @property
    def wheel_alone(self) -> np.ndarray:
        """Each member's wheel energy alone on the same speed profile [J]."""
        if not self.fleet.drafting:
            return self.wheel
        if not self.fleet._fast["any_electric"]:  # the negative part was not needed
            return None
        return self._alone_pos + self._alone_neg

    def per_vehicle(self) -> list[dict[str, Any]]:
        """One row per member: its energy, the same profile's energy alone, per distance."""
        f = self.fleet
        alone, dist, wheel_alone = self.alone, self.distance, self.wheel_alone
        rows = []
        for i in range(f.n):
            e, e1, d = float(self.energy[i]), float(alone[i]), float(dist[i])
            comb = not bool(f.electric[i])
            fuel_g = e / float(f.lhv_j_per_g[i]) if comb else None
            row = {
                "vehicle": i, "id": f.ids[i], "class": f.classes[i],
                "powertrain": "electric" if f.electric[i] else "combustion",
                "distance_m": d, "energy_j": e, "alone_energy_j": e1,
                "saving_rel": _saving(e, e1),
                "wheel_energy_j": float(self.wheel[i]),
                "alone_wheel_energy_j": (float(wheel_alone[i]) if wheel_alone is not None
                                         else None),
                "kwh_per_100km": e / J_PER_KWH / (d / 1e5) if d > 0 else None,
                "fuel_g": fuel_g,
                "fuel_l_per_100km": (fuel_g / float(f.density_g_per_l[i]) / (d / 1e5)
                                     if comb and d > 0 else None),
                "mean_drag_ratio": float(self.ratio_sum[i] / self.steps) if self.steps else None,
                "power_limited_share": (float(self.traction.steps_limited[i] / self.steps)
                                        if self.traction is not None and self.steps else
                                        (0.0 if self.steps else None)),
            }
            if self.sumo_model:
                row["sumo_energy_j"] = float(self.sumo[i])
            rows.append(row)
        return rows

    def section(self, energy: Energy) -> Energy:
        """``energy`` (the run record's section) with the model's figures added."""
        import dataclasses

        f = self.fleet
        e, e1 = float(self.energy.sum()), float(self.alone.sum())
        d = float(self.distance.sum())
        comb = ~f.electric
        fuel = float((self.energy[comb] / f.lhv_j_per_g[comb]).sum()) if comb.any() else None
        return dataclasses.replace(
            energy, model="road-load (platoon.energy)", drafting=f.drafting_on,
            platoon_energy_j=e, platoon_alone_energy_j=e1, platoon_saving_rel=_saving(e, e1),
            platoon_distance_m=d,
            platoon_kwh_per_100km=e / J_PER_KWH / (d / 1e5) if d > 0 else None,
            platoon_fuel_g=fuel, cruise_gap_m=self.cruise_gap_m,
            sumo_energy_j=float(self.sumo.sum()) if self.sumo_model else None,
            per_vehicle=self.per_vehicle())


def _saving(e: float, alone: float) -> float | None:
    return 1.0 - e / alone if alone > 0 else None


def energy_meter(exp: Experiment, traction: TractionLimit | None = None) -> EnergyMeter | None:
    """The meter of ``exp`` (None without vehicle classes); it shares the power limit's
    fleet, so each step's drafting ratios are computed once."""
    fleet = traction.fleet if traction is not None else Fleet.from_experiment(exp)
    if fleet is None:
        return None
    return EnergyMeter(fleet, exp.step_s, traction,
                       sumo_model=exp.plant == "sumo" and bool(exp.energy.sumo_model),
                       forward=exp.plant == "sumo")


def vehicle_settings(exp: Experiment) -> dict[str, Any]:
    """What the SUMO plant needs of ``exp``'s vehicle classes (empty without classes):
    the power limit, whether to read the road's grade, each member's vType attributes
    (``mass``; with ``energy.sumo_model`` SUMO's Energy model and its parameters).

    """
    classes = member_classes(exp)
    if classes is None:
        return {}
    sumo_model = bool(exp.energy.sumo_model)
    attrs, params = [], []
    for c in classes:
        a = [("mass", repr(float(c.mass_kg)))]
        p: list[tuple[str, str]] = []
        if sumo_model:
            a.append(("emissionClass", "Energy/unknown"))
            p = [("airDragCoefficient", repr(float(c.drag_coefficient))),
                 ("frontSurfaceArea", repr(float(c.frontal_area_m2))),
                 ("rollDragCoefficient", repr(float(c.rolling_coefficient))),
                 ("rotatingMass", repr(float(c.rotating_mass_kg))),
                 ("constantPowerIntake", repr(float(c.auxiliary_power_w))),
                 ("propulsionEfficiency", repr(float(c.drivetrain_efficiency))),
                 ("recuperationEfficiency", repr(float(c.regen_efficiency))),
                 ("radialDragCoefficient", "0")]
        attrs.append(tuple(a))
        params.append(tuple(p))
    return {"traction": traction_limit(exp), "read_grade": True, "sumo_energy": sumo_model,
            "member_vtype": tuple(attrs), "member_params": tuple(params)}
