r"""Aerodynamic drafting: a platoon member's drag coefficient as a function of its position
and its gaps to the members ahead of and behind it, from published measurements.

The model
---------
A member's drag coefficient is its drag coefficient alone, :math:`C_{D,0}`, times a ratio

.. math::  C_D = C_{D,0}\, r_i, \qquad r_i = A(g^{\mathrm{ahead}}_i)\; B(g^{\mathrm{behind}}_i),

:math:`A` the shielding by a member directly ahead at the bumper-to-bumper gap
:math:`g^{\mathrm{ahead}}` (the wake it drives in), :math:`B` the base-pressure recovery
from a member directly behind at :math:`g^{\mathrm{behind}}`.  The position enters through
which neighbours exist: the leader has :math:`A = 1` (nothing ahead) and, alone among the
positions in the two-vehicle measurements, gains only :math:`B`; the last member has
:math:`B = 1`; interior members gain both (the product: the two effects act on the front and
the base of the body respectively, as the sources explain the savings; that interior members
save most is what Zabat et al. 1994 measured).  Gaps are those of the platoon's own members
at the start of each step (a stranger cutting in is not modelled as a drafting partner);
``drafting = "off"`` gives :math:`r = 1`, today's drag.

Each curve is a saving :math:`s(g) = 1 - A(g)` (or :math:`1 - B(g)`) in one of two forms:

* **power law** (:class:`PowerLaw`), the fit family of Hussein & Rakha (2021):
  :math:`s(g) = s_\mathrm{ref}\,(g / g_\mathrm{ref})^{-p}` for :math:`g \ge g_\mathrm{ref}`,
  held at :math:`s_\mathrm{ref}` below the smallest measured gap :math:`g_\mathrm{ref}`
  (no extrapolation into gaps nobody measured); monotone non-increasing in the gap;
* **table** (:class:`Table`), a user's measurements: the ratio at increasing gaps,
  linear between the points, held below the first and 1 (no interaction) from the last
  point on, which must therefore be 1; the ratio must not decrease as the gap grows.

Gaps are in metres or in vehicle lengths (the sources' :math:`d/L`, with :math:`L` the
member's own length: the measurements are of homogeneous platoons, so a car behind a truck
gets the car curve at its own :math:`d/L`).

Presets (``drafting = "<name>"`` in a vehicle class)
----------------------------------------------------
``cerutti2021``
    Light commercial vehicles (van models, wind tunnel, Re_L = 2.3e5): Cerutti, Cafiero &
    Iuso, "Aerodynamic drag reduction by means of platooning configurations of light
    commercial vehicles: a flow field analysis", Int. J. Heat Fluid Flow 90 (2021) 108823.
    Two-vehicle platoon at :math:`d = 0.5 L`: drag reduced by 30 % (front vehicle) and 43 %
    (rear vehicle), average 36.5 %; average reduction 20 % at :math:`d/L = 3`.  Fitted here:
    both savings as power laws in :math:`d/L` through the two figures at 0.5 L with the
    common exponent :math:`p = \ln(0.365 / 0.20) / \ln 6 = 0.3357` that gives the 20 %
    average at 3 L: ratios 0.70 / 0.57 at 0.5 L and 0.80 on average at 3 L, exactly.  The
    built-in ``car`` class uses it (no per-position passenger-car figures were available; for
    minivan models Zabat, Frascaroli & Browand, SAE 940421, 1994, report the four-car
    average drag at 0.5 L falling to 0.62 of the isolated value; this model gives 0.52 there).
``nacfe2016``
    Class-8 tractor-trailers, fitted to fuel-consumption savings.  NACFE (North American
    Council for Freight Efficiency), "Two-Truck Platooning" Confidence Report, 2016: at a
    following distance of 40-50 ft (13.7 m taken) the lead truck saves 4 % of its fuel and
    the following truck 10 % (track tests).  Nuszkowski et al., "Increasing the on-road fuel
    economy by trailing at a safe distance", Proc. IMechE D (2017), DOI
    10.1177/0954407017703233: a 10.7 m box truck trailing another at 28 m/s at 3.1, 4.7 and
    6.3 truck lengths (33.2, 50.3, 67.4 m) gained 7.4-8.0 %, 8.2-9.0 % and 6.5-7.7 % in fuel
    economy (6.9-7.4 %, 7.6-8.3 %, 6.1-7.1 % less fuel).  Fitted here: the exponent of the
    trailing truck's saving in metres, least squares on log-log axes through the four
    points' mid-range fuel savings, :math:`p = 0.2287`; the magnitudes anchored at NACFE's
    13.7 m point and turned from fuel into drag savings through the built-in ``truck`` class
    at 28 m/s (:math:`\Delta\dot m_f / \dot m_f = 0.5630\,(1 - r)`): drag savings 0.1776
    (following) and 0.0711 (lead, same exponent: no lead figures at other gaps were found).
    A monotone curve cannot pass through Nuszkowski's non-monotone ranges: it gives 8.2 %,
    7.4 % and 6.9 % fuel saving there (0.8, 0.2 and 0.0 points outside the ranges).

Neither SUMO nor Plexe models drafting (eclipse-sumo/sumo issues #10587 and #11601, open;
michele-segata/plexe issue #28: followers burn the same fuel as the leader); this module is
the tool's own model, read by both plants (:mod:`platoon.energy`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from platoon.errors import InputError

#: Units a drafting curve's gaps are given in.
GAP_UNITS = ("m", "length")


@dataclass(frozen=True)
class PowerLaw:
    """Saving ``s(g) = s_ref (g / g_ref)^-p`` for ``g >= g_ref``, ``s_ref`` below.

    Attributes
    ----------
    s_ref : float
        Saving at the smallest measured gap (0 <= s_ref < 1).
    g_ref : float
        The smallest measured gap, in ``unit``.
    p : float
        Exponent (>= 0).
    unit : {"m", "length"}
    """

    s_ref: float
    g_ref: float
    p: float
    unit: str = "m"

    def ratio(self, g: np.ndarray) -> np.ndarray:
        """The drag ratio ``1 - s(g)`` at gaps ``g`` (in ``unit``; NaN or inf: 1)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            s = self.s_ref * (np.maximum(g, self.g_ref) / self.g_ref) ** -self.p
        return np.where(np.isfinite(g), 1.0 - s, 1.0)


@dataclass(frozen=True)
class Table:
    """Drag ratio measured at increasing gaps: linear between the points, held below the
    first, 1 from the last point (which must be 1) on.

    Attributes
    ----------
    gaps : tuple of float
        Strictly increasing, >= 0, in ``unit``.
    ratios : tuple of float
        In (0, 1], non-decreasing, the last = 1.
    unit : {"m", "length"}
    """

    gaps: tuple[float, ...]
    ratios: tuple[float, ...]
    unit: str = "m"

    def ratio(self, g: np.ndarray) -> np.ndarray:
        """The drag ratio at gaps ``g`` (in ``unit``; NaN or inf: 1)."""
        out = np.interp(g, self.gaps, self.ratios, left=self.ratios[0], right=1.0)
        return np.where(np.isfinite(g), out, 1.0)


Curve = PowerLaw | Table


@dataclass(frozen=True)
class Drafting:
    """A vehicle class's drafting model: the shielding from ahead and the recovery from
    behind (see the module docstring).

    Attributes
    ----------
    name : str
        Preset name, ``"table"`` for a user's table.
    ahead : Curve
        Ratio ``A`` of a member with another member directly ahead.
    behind : Curve
        Ratio ``B`` of a member with another member directly behind.
    source : str
        Where the numbers come from.
    """

    name: str
    ahead: Curve
    behind: Curve
    source: str = ""

    def ratios(self, gap_ahead: np.ndarray, gap_behind: np.ndarray,
               length_m: np.ndarray) -> np.ndarray:
        """``A(gap_ahead) B(gap_behind)`` per member (gaps in metres; NaN: no neighbour)."""
        return (self.ahead.ratio(_in_unit(gap_ahead, length_m, self.ahead.unit))
                * self.behind.ratio(_in_unit(gap_behind, length_m, self.behind.unit)))


def _in_unit(gap_m: np.ndarray, length_m: np.ndarray, unit: str) -> np.ndarray:
    g = np.maximum(gap_m, 0.0)  # overlapping members (a collision): as close as it gets
    return g / length_m if unit == "length" else g


#: The exponent of Cerutti et al. (2021): the 36.5 % average saving at 0.5 L falls to 20 %
#: at 3 L.
CERUTTI_P = math.log(0.365 / 0.20) / math.log(6.0)
#: The trailing truck's saving exponent, least squares on log-log axes through NACFE (2016)
#: and Nuszkowski et al. (2017) (module docstring; ``tests/platoon/test_drafting.py``
#: re-derives it from the published figures).
TRUCK_P = 0.2287
#: NACFE's following distance, 45 ft (the middle of 40-50 ft) [m].
NACFE_GAP_M = 45 * 0.3048
#: Drag savings at NACFE's gap that make the built-in truck at 28 m/s save 10 % (following)
#: and 4 % (lead) of its fuel: fuel saving = 0.5630 x drag saving (re-derived by the tests).
TRUCK_S_AHEAD = 0.1776
TRUCK_S_BEHIND = 0.0711

PRESETS: dict[str, Drafting] = {
    "off": Drafting("off", Table((0.0,), (1.0,)), Table((0.0,), (1.0,)), "no drafting"),
    "cerutti2021": Drafting(
        "cerutti2021",
        ahead=PowerLaw(0.43, 0.5, CERUTTI_P, "length"),
        behind=PowerLaw(0.30, 0.5, CERUTTI_P, "length"),
        source="Cerutti, Cafiero & Iuso, Int. J. Heat Fluid Flow 90 (2021) 108823: two van "
               "models at d = 0.5 L drag -30 % (front) / -43 % (rear); -20 % average at 3 L"),
    "nacfe2016": Drafting(
        "nacfe2016",
        ahead=PowerLaw(TRUCK_S_AHEAD, NACFE_GAP_M, TRUCK_P, "m"),
        behind=PowerLaw(TRUCK_S_BEHIND, NACFE_GAP_M, TRUCK_P, "m"),
        source="NACFE Two-Truck Platooning Confidence Report (2016): 40-50 ft, lead -4 %, "
               "following -10 % fuel; exponent fitted with Nuszkowski et al., Proc. IMechE D "
               "(2017), 33-67 m"),
}


def table_curve(gaps: tuple[float, ...], ratios: tuple[float, ...], unit: str,
                *, file: str | None, field: str) -> Table:
    """A user's drafting curve, validated.

    Raises
    ------
    InputError
        Gaps not strictly increasing or negative, ratios outside (0, 1], decreasing as the
        gap grows (not monotone in the gap), lists of different lengths, or a last ratio
        that is not 1.
    """
    if len(gaps) != len(ratios) or not gaps:
        raise InputError(f"{len(ratios)} ratios for {len(gaps)} gaps; give one ratio per gap "
                         "(at least one)", file=file, field=field)
    g = np.asarray(gaps, float)
    r = np.asarray(ratios, float)
    if np.any(g < 0) or np.any(np.diff(g) <= 0):
        raise InputError(f"gaps {list(gaps)!r} must be >= 0 and strictly increasing", file=file,
                         field=field)
    if np.any(r <= 0) or np.any(r > 1):
        raise InputError(f"ratios {list(ratios)!r} must lie in (0, 1] (a drag ratio: the drag "
                         "coefficient over the vehicle's own when alone)", file=file,
                         field=field)
    if np.any(np.diff(r) < 0):
        k = int(np.argmax(np.diff(r) < 0))
        raise InputError(f"ratios {list(ratios)!r} are not monotone in the gap: {r[k]:g} at "
                         f"{g[k]:g} {unit} but {r[k + 1]:g} at {g[k + 1]:g}; a vehicle further "
                         "away cannot save more drag (the ratio must not decrease as the gap "
                         "grows)", file=file, field=field)
    if r[-1] != 1.0:
        raise InputError(f"the last ratio is {r[-1]:g}; the table must end at the gap where "
                         "the interaction ends (ratio 1), beyond which the drag is the "
                         "vehicle's own", file=file, field=field)
    return Table(tuple(float(v) for v in g), tuple(float(v) for v in r), unit)
