"""The axes of a map: ``KEY=START:STOP:N``, ``KEY=START:STOP:N:log`` or ``KEY=[v1, v2, ...]``.

``KEY`` is an experiment field as ``--set`` names it (``platoon.headway_s``,
``actuation.lag_s``, ``controller.L1.gain``, ``comms.delay_s``, ...), or several separated
by commas that take the same value together (``controller.L1.gain,controller.L2.gain``:
both gains of the paper's law along one axis).  A range gives ``N >= 2``
values from ``START`` to ``STOP`` (both included), evenly spaced or, with ``:log``,
geometrically (``START`` and ``STOP`` > 0); values are rounded to 10 significant digits, so
that ``platoon run --set KEY=VALUE`` with the value a report prints reruns the point.  A list
is TOML (``[0.1, 0.2, 0.5]``, ``["predecessor", "bidirectional"]``) or comma-separated
(``0.1,0.2,0.5``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from platoon.errors import InputError

#: Keys no map may vary: they name the run, not its physics.
FIXED_KEYS = {"name": "the name of each point is the map's own",
              "base_dir": "the directory paths are resolved against",
              "platoon.ids": "vehicle names, not a parameter"}
#: Most values along one axis (a 1000 x 1000 map is a million runs).
MAX_VALUES = 1000


@dataclass(frozen=True)
class Axis:
    """One axis of a map.

    Attributes
    ----------
    key : the experiment field (dotted), or several joined by commas.
    values : its values, in order.
    log : the values are geometrically spaced (drawn on a log axis).
    text : the axis as given.
    """

    key: str
    values: tuple
    log: bool = False
    text: str = ""

    @property
    def keys(self) -> tuple[str, ...]:
        """The fields the axis sets (each to the axis value)."""
        return tuple(self.key.split(","))

    @property
    def numeric(self) -> bool:
        """Every value is a number (not a bool): the axis is drawn to scale."""
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)

    @property
    def label(self) -> str:
        """The key's last part, for plot labels."""
        return self.key

    def edges(self) -> np.ndarray:
        """Cell edges of a heat map: midpoints between values (geometric on a log axis),
        the outer cells as wide as their neighbours; unit cells for a categorical axis."""
        n = len(self.values)
        if not self.numeric or n < 2:
            return np.arange(n + 1) - 0.5
        v = np.asarray(self.values, dtype=float)
        w = np.log(v) if self.log else v
        mid = (w[1:] + w[:-1]) / 2
        e = np.r_[w[0] - (mid[0] - w[0]), mid, w[-1] + (w[-1] - mid[-1])]
        return np.exp(e) if self.log else e

    def positions(self) -> np.ndarray:
        """Where the values lie on the drawn axis (their value, or their index)."""
        if self.numeric:
            return np.asarray(self.values, dtype=float)
        return np.arange(len(self.values), dtype=float)


def _round(v: float) -> float:
    return float(f"{v:.10g}")


def _toml_value(text: str) -> Any:
    from platoon.schema import tomllib

    try:
        return tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()  # a bare word: a string


def parse_axis(text: str, option: str = "axis") -> Axis:
    """One axis from its command-line form (see the module docstring).

    Parameters
    ----------
    text : ``KEY=SPEC``.
    option : the option that gave it (``--x``), for messages (``platoon.map_axis``).

    Raises
    ------
    InputError
        Not ``KEY=SPEC``; a key no map may vary; a range with ``N < 2``, non-numeric or
        non-finite bounds, a log range not above 0; an empty list; repeated values.
    """
    key, sep, spec = text.partition("=")
    keys = [k.strip() for k in key.split(",")]
    key, spec = ",".join(keys), spec.strip()
    if not sep or not spec or not all(k and all(k.split(".")) for k in keys):
        raise InputError(f"{text!r} is not KEY=START:STOP:N, KEY=START:STOP:N:log or "
                         "KEY=[v1, v2, ...] (e.g. platoon.headway_s=0.2:2.0:10)", field=option)
    from platoon.sweep.spec import _check_field

    for k in keys:
        if k in FIXED_KEYS:
            raise InputError(f"{k!r} cannot vary per point ({FIXED_KEYS[k]}); choose a "
                             "parameter of the experiment", field=option)
        _check_field(k, "<command line>", option)
    if len(set(keys)) < len(keys):
        raise InputError(f"{key!r} names a field twice", field=option)
    if spec.startswith("["):
        values = _toml_value(spec)
        if not isinstance(values, list):
            raise InputError(f"{spec!r} is not a TOML list of values", field=f"{option} {key}")
        return _listed(key, values, option, text)
    parts = spec.split(":")
    if len(parts) in (3, 4) and (len(parts) == 3 or parts[3].strip() == "log"):
        return _ranged(key, parts, option, text)
    if ":" in spec:
        raise InputError(f"{spec!r} is not START:STOP:N or START:STOP:N:log", field=f"{option} "
                         f"{key}")
    return _listed(key, [_toml_value(p) for p in spec.split(",")], option, text)


def _ranged(key: str, parts: list[str], option: str, text: str) -> Axis:
    where = f"{option} {key}"
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"{parts[0]!r}:{parts[1]!r}: START and STOP must be numbers",
                         field=where) from None
    try:
        n = int(parts[2])
    except ValueError:
        raise InputError(f"N = {parts[2]!r} must be an integer >= 2", field=where) from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise InputError(f"{start!r}:{stop!r}: START and STOP must be finite", field=where)
    if n < 2:
        raise InputError(f"N = {n} is not allowed; a range needs N >= 2 values", field=where)
    if n > MAX_VALUES:
        raise InputError(f"N = {n} is not allowed; at most {MAX_VALUES} values per axis",
                         field=where)
    if start == stop:
        raise InputError(f"START = STOP = {start!r}: the range has one value, give two "
                         "different bounds", field=where)
    log = len(parts) == 4
    if log:
        if start <= 0 or stop <= 0:
            raise InputError(f"{start!r}:{stop!r}: a log range needs START and STOP > 0",
                             field=where)
        values = np.geomspace(start, stop, n)
    else:
        values = np.linspace(start, stop, n)
    rounded = tuple(_round(v) for v in values)
    if len(set(rounded)) < n:
        raise InputError(f"{n} values between {start!r} and {stop!r} are not distinct at 10 "
                         "significant digits", field=where)
    return Axis(key, rounded, log, text)


def _listed(key: str, values: list, option: str, text: str) -> Axis:
    where = f"{option} {key}"
    if not values:
        raise InputError("is an empty list; give at least one value", field=where)
    if len(values) > MAX_VALUES:
        raise InputError(f"{len(values)} values are not allowed; at most {MAX_VALUES}",
                         field=where)
    for v in values:
        if isinstance(v, (dict, list)):
            raise InputError(f"{v!r} is not allowed; an axis value is a number, a string or "
                             "true/false", field=where)
        if isinstance(v, float) and not math.isfinite(v):
            raise InputError(f"{v!r} is not allowed; values must be finite", field=where)
    if len({repr(v) for v in values}) < len(values):
        raise InputError(f"{values!r} repeats a value", field=where)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    log = False
    if numeric and len(values) > 2 and all(v > 0 for v in values):
        ratios = np.diff(np.log(np.asarray(values, dtype=float)))
        steps = np.diff(np.asarray(values, dtype=float))
        log = bool(np.ptp(ratios) < 1e-6 * np.abs(ratios).max() < np.ptp(steps))
    return Axis(key, tuple(values), log, text)
