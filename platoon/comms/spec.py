"""``[comms.channel]`` of an experiment file: the channel models, validated and resolved.

The tables (all optional; ``models`` says which compose, default ``["bernoulli"]``)::

    [comms.channel]
    models = ["distance", "gilbert-elliott", "outages"]   # composed: a packet arrives iff
                                                          # every model lets it through
    [comms.channel.distance]          # log-distance path loss + Nakagami-m (defaults below)
    tx_power_dbm = 20.0
    # per_table = [[0.0, 0.0], [200.0, 0.1], [400.0, 0.6]]   # or: PER against distance (m)
    [comms.channel.gilbert_elliott]   # p_good_bad, p_bad_good (+ loss_good, loss_bad) ...
    loss_rate = 0.1                   # ... or Gilbert's channel by its loss and mean burst
    mean_burst = 5.0                  # (packets)
    [[comms.channel.outages]]
    start_s = 5.0
    end_s = 7.0
    vehicles = "all"                  # or a list of vehicle indices (0 = leader)

``bernoulli`` is ``comms.loss`` (one draw per packet, shared by the receivers).

Defaults of ``distance`` (802.11p at 5.89 GHz, 6 Mbit/s): transmit power 20 dBm (100 mW)
and receiver sensitivity -94 dBm as in Plexe's platooning example (Segata et al.,
``examples/platooning/omnetpp.ini``: ``txPower = 100mW``, ``minPowerLevel = -94dBm``);
dual-slope path loss (free space at 1 m, exponent 2 up to the critical distance 100 m, 4
beyond) and a distance-dependent Nakagami m (3.01 below 4.7 m, 1.18, 1.94, 1.86 from 28.9
m, 0.45 from 71.6 m, 0.32 beyond 177.3 m) from the 5.9 GHz DSRC vehicle-to-vehicle
measurement campaign of Cheng, Henty, Stancil, Bai & Mudalige, "Mobile vehicle-to-vehicle
narrow-band channel measurement and characterization of the 5.9 GHz DSRC frequency band",
IEEE JSAC 25(8), 2007, as Artery's ``VanetNakagamiFading`` model uses them (their campaign
was suburban, Pittsburgh, with highway-like line of sight for the platoon's short links).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from platoon.errors import InputError

CHANNEL_MODELS = ("bernoulli", "distance", "gilbert-elliott", "outages")

#: Cheng et al. 2007's Nakagami m against distance (rows ``[from_m, m]``).
CHENG_NAKAGAMI_M = ((0.0, 3.01), (4.7, 1.18), (11.7, 1.94), (28.9, 1.86), (71.6, 0.45),
                    (177.3, 0.32))
DISTANCE_DEFAULTS = {"tx_power_dbm": 20.0, "sensitivity_dbm": -94.0, "frequency_hz": 5.89e9,
                     "path_loss_exponent": 2.0, "critical_distance_m": 100.0,
                     "path_loss_exponent_far": 4.0, "nakagami_m": CHENG_NAKAGAMI_M}


@dataclass(frozen=True)
class DistanceSpec:
    """``distance``: reception against sender-receiver distance (module docstring).

    Either the parametric model (``tx_power_dbm``, ``sensitivity_dbm``, ``frequency_hz``,
    ``path_loss_exponent``, optionally ``critical_distance_m`` with
    ``path_loss_exponent_far``, and ``nakagami_m``: a number or ``[[from_m, m], ...]``) or
    ``per_table = [[distance_m, packet_error_rate], ...]`` (ascending distances).
    """

    tx_power_dbm: float | None = None
    sensitivity_dbm: float | None = None
    frequency_hz: float | None = None
    path_loss_exponent: float | None = None
    critical_distance_m: float | None = None
    path_loss_exponent_far: float | None = None
    nakagami_m: float | tuple[tuple[float, ...], ...] | None = None
    per_table: tuple[tuple[float, ...], ...] | None = None


@dataclass(frozen=True)
class GilbertElliottSpec:
    """``gilbert-elliott``: ``p_good_bad``, ``p_bad_good`` per packet, ``loss_good``,
    ``loss_bad``; or ``loss_rate`` and ``mean_burst`` (packets) for Gilbert's channel
    (``loss_good = 0``, ``loss_bad = 1``: ``p_bad_good = 1 / mean_burst``,
    ``p_good_bad = loss_rate p_bad_good / (1 - loss_rate)``)."""

    p_good_bad: float | None = None
    p_bad_good: float | None = None
    loss_good: float = 0.0
    loss_bad: float = 1.0
    loss_rate: float | None = None
    mean_burst: float | None = None


@dataclass(frozen=True)
class OutageSpec:
    """One blackout ``[start_s, end_s)`` of ``vehicles`` (``"all"`` or indices)."""

    start_s: float
    end_s: float
    vehicles: Literal["all"] | tuple[int, ...] = "all"


@dataclass(frozen=True)
class ChannelSpec:
    """``[comms.channel]``: which models compose, and their tables."""

    models: tuple[Literal[CHANNEL_MODELS], ...] = ("bernoulli",)  # type: ignore[valid-type]
    distance: DistanceSpec | None = None
    gilbert_elliott: GilbertElliottSpec | None = None
    outages: tuple[OutageSpec, ...] | None = None


def _probability(file: str, field: str, value: float | None, upper_open: bool = False) -> None:
    if value is None:
        return
    if not (0.0 <= value < 1.0 if upper_open else 0.0 <= value <= 1.0):
        allowed = "[0, 1)" if upper_open else "[0, 1]"
        raise InputError(f"{value!r} is not allowed; a probability in {allowed}", file=file,
                         field=field)


def validate_channel(spec: ChannelSpec, loss: float, n: int, duration_s: float,
                     file: str) -> None:
    """Cross-field checks of ``[comms.channel]`` (one :class:`InputError` each)."""
    f = "comms.channel"
    models = spec.models
    if len(set(models)) != len(models):
        raise InputError(f"{list(models)!r} names a model twice", file=file, field=f"{f}.models")
    for name, table, key in (("distance", spec.distance, "distance"),
                             ("gilbert-elliott", spec.gilbert_elliott, "gilbert_elliott"),
                             ("outages", spec.outages, "outages")):
        if table is not None and name not in models:
            raise InputError(f"is given but {name!r} is not in comms.channel.models "
                             f"{list(models)!r}: add it there, or remove the table",
                             file=file, field=f"{f}.{key}")
    if loss > 0 and "bernoulli" not in models:
        raise InputError(f"{loss!r}: comms.loss is the 'bernoulli' model, which "
                         f"comms.channel.models {list(models)!r} leaves out; add 'bernoulli' "
                         "or set loss = 0", file=file, field="comms.loss")
    if "distance" in models and spec.distance is not None:
        _validate_distance(spec.distance, file, f"{f}.distance")
    if "gilbert-elliott" in models:
        if spec.gilbert_elliott is None:
            raise InputError("'gilbert-elliott' needs [comms.channel.gilbert_elliott] with "
                             "p_good_bad and p_bad_good, or loss_rate and mean_burst",
                             file=file, field=f"{f}.gilbert_elliott")
        _validate_ge(spec.gilbert_elliott, file, f"{f}.gilbert_elliott")
    if "outages" in models:
        if not spec.outages:
            raise InputError("'outages' needs at least one [[comms.channel.outages]] "
                             "(start_s, end_s, vehicles)", file=file, field=f"{f}.outages")
        for k, o in enumerate(spec.outages):
            where = f"{f}.outages[{k}]"
            if o.start_s < 0:
                raise InputError(f"{o.start_s!r} is not allowed; must be >= 0", file=file,
                                 field=f"{where}.start_s")
            if o.end_s <= o.start_s:
                raise InputError(f"{o.end_s!r} ends before the outage starts (start_s = "
                                 f"{o.start_s!r}); end_s must be > start_s", file=file,
                                 field=f"{where}.end_s")
            if o.vehicles != "all":
                bad = [i for i in o.vehicles if not 0 <= i < n]
                if bad or not o.vehicles:
                    raise InputError(f"{list(o.vehicles)!r}: vehicle indices in 0..{n - 1} "
                                     "(0 = leader), or \"all\"", file=file,
                                     field=f"{where}.vehicles")


def _validate_distance(d: DistanceSpec, file: str, f: str) -> None:
    if d.per_table is not None:
        given = [k for k in DISTANCE_DEFAULTS if getattr(d, k) is not None]
        if given:
            raise InputError(f"per_table replaces the path-loss model; {given[0]} would be "
                             "ignored: give one or the other", file=file, field=f"{f}.{given[0]}")
        rows = d.per_table
        if not rows:
            raise InputError("is empty; give [[distance_m, packet_error_rate], ...]",
                             file=file, field=f"{f}.per_table")
        for k, row in enumerate(rows):
            if len(row) != 2:
                raise InputError(f"{list(row)!r} is not [distance_m, packet_error_rate]",
                                 file=file, field=f"{f}.per_table[{k}]")
            if row[0] < 0:
                raise InputError(f"{list(row)!r}: distances are >= 0 m", file=file,
                                 field=f"{f}.per_table[{k}]")
            _probability(file, f"{f}.per_table[{k}]", row[1])
            if k and row[0] <= rows[k - 1][0]:
                raise InputError(f"{list(row)!r} after {list(rows[k - 1])!r}: the table must "
                                 "be sorted by distance, strictly ascending", file=file,
                                 field=f"{f}.per_table[{k}]")
        return
    if d.frequency_hz is not None and d.frequency_hz <= 0:
        raise InputError(f"{d.frequency_hz!r} is not allowed; must be > 0", file=file,
                         field=f"{f}.frequency_hz")
    for name in ("path_loss_exponent", "path_loss_exponent_far", "critical_distance_m"):
        value = getattr(d, name)
        if value is not None and value <= 0:
            raise InputError(f"{value!r} is not allowed; must be > 0", file=file,
                             field=f"{f}.{name}")
    if d.path_loss_exponent_far is not None and d.critical_distance_m is None \
            and d.path_loss_exponent is not None:
        raise InputError("path_loss_exponent_far needs critical_distance_m (where the second "
                         "slope starts)", file=file, field=f"{f}.path_loss_exponent_far")
    m = d.nakagami_m
    if m is None:
        return
    # m > 0: Nakagami's fading figure is >= 1/2 in theory, but measured fits go below it
    # (Cheng et al.: 0.45 and 0.32 beyond 72 m) and the gamma law is defined for every m > 0
    if isinstance(m, float):
        if m <= 0:
            raise InputError(f"{m!r} is not allowed; Nakagami m > 0", file=file,
                             field=f"{f}.nakagami_m")
        return
    if not m or m[0][0] != 0:
        raise InputError(f"{[list(r) for r in m]!r}: the table's first row starts at 0 m "
                         "([[0.0, m], [from_m, m], ...])", file=file, field=f"{f}.nakagami_m")
    for k, row in enumerate(m):
        if len(row) != 2 or row[1] <= 0 or row[0] < 0:
            raise InputError(f"{list(row)!r} is not [from_m >= 0, m > 0]", file=file,
                             field=f"{f}.nakagami_m[{k}]")
        if k and row[0] <= m[k - 1][0]:
            raise InputError(f"{list(row)!r} after {list(m[k - 1])!r}: the table must be "
                             "sorted by distance, strictly ascending", file=file,
                             field=f"{f}.nakagami_m[{k}]")


def gilbert_from_loss(loss_rate: float, mean_burst: float) -> tuple[float, float]:
    """Gilbert's ``(p_good_bad, p_bad_good)`` with stationary loss ``loss_rate`` and mean
    burst ``mean_burst`` packets."""
    p_bg = 1.0 / mean_burst
    return loss_rate * p_bg / (1.0 - loss_rate), p_bg


def _validate_ge(g: GilbertElliottSpec, file: str, f: str) -> None:
    for name in ("p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
        _probability(file, f"{f}.{name}", getattr(g, name))
    _probability(file, f"{f}.loss_rate", g.loss_rate, upper_open=True)
    by_p = g.p_good_bad is not None or g.p_bad_good is not None
    by_loss = g.loss_rate is not None or g.mean_burst is not None
    if by_loss:
        if g.loss_rate is None or g.mean_burst is None:
            missing = "loss_rate" if g.loss_rate is None else "mean_burst"
            raise InputError("loss_rate and mean_burst go together (Gilbert's channel)",
                             file=file, field=f"{f}.{missing}")
        if g.mean_burst < 1:
            raise InputError(f"{g.mean_burst!r} is not allowed; a mean burst is >= 1 packet",
                             file=file, field=f"{f}.mean_burst")
        if (g.loss_good, g.loss_bad) != (0.0, 1.0):
            raise InputError("loss_rate and mean_burst describe Gilbert's channel (loss_good "
                             "= 0, loss_bad = 1); for other losses per state give p_good_bad "
                             "and p_bad_good", file=file, field=f"{f}.loss_good")
        top = g.mean_burst / (g.mean_burst + 1.0)
        if g.loss_rate > top + 1e-12:
            raise InputError(f"{g.loss_rate!r} is not reachable with mean_burst = "
                             f"{g.mean_burst!r} (p_good_bad would exceed 1); at most "
                             f"{top:.6g}", file=file, field=f"{f}.loss_rate")
        if by_p:
            want = gilbert_from_loss(g.loss_rate, g.mean_burst)
            got = (g.p_good_bad, g.p_bad_good)
            if any(x is None or not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-15)
                   for x, y in zip(got, want, strict=True)):
                raise InputError(f"p_good_bad, p_bad_good {list(got)!r} contradict loss_rate "
                                 f"and mean_burst (which give {list(want)!r}); give one pair",
                                 file=file, field=f"{f}.p_good_bad")
        return
    if g.p_good_bad is None or g.p_bad_good is None:
        missing = "p_good_bad" if g.p_good_bad is None else "p_bad_good"
        raise InputError("gilbert-elliott needs p_good_bad and p_bad_good (or loss_rate and "
                         "mean_burst)", file=file, field=f"{f}.{missing}")
    if g.p_good_bad + g.p_bad_good == 0:
        raise InputError("p_good_bad = p_bad_good = 0: the chain never moves and its state "
                         "is undefined; give a transition probability > 0", file=file,
                         field=f"{f}.p_good_bad")


def resolve_channel(spec: ChannelSpec) -> ChannelSpec:
    """Every default of the models in use written out."""
    out = spec
    if "distance" in spec.models:
        d = spec.distance or DistanceSpec()
        if d.per_table is None:
            single = d.path_loss_exponent is not None and d.critical_distance_m is None
            fill = {k: v for k, v in DISTANCE_DEFAULTS.items() if getattr(d, k) is None
                    and not (single and k in ("critical_distance_m", "path_loss_exponent_far"))}
            d = replace(d, **fill)
        out = replace(out, distance=d)
    g = spec.gilbert_elliott
    if g is not None and g.loss_rate is not None and g.p_good_bad is None:
        p_gb, p_bg = gilbert_from_loss(g.loss_rate, g.mean_burst)
        out = replace(out, gilbert_elliott=replace(g, p_good_bad=p_gb, p_bad_good=p_bg))
    return out
