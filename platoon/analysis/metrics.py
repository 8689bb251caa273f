r"""Run loading and run metrics: string stability, safety, comfort, energy.

Analysis reads only the files of a run directory (``config.toml``, ``trajectories.parquet``,
``events.csv``, ``metrics.json``) with pandas / pyarrow, never simulator objects.

String stability
----------------
Let :math:`e_i(t) = x_{i-1} - x_i - \ell_{i-1} - d_i` be the spacing error of follower
:math:`i = 1, \dots, N-1` (vehicle 0 is the leader).  Following Ploeg, van de Wouw and Nijmeijer,
"Lp string stability of cascaded systems: application to vehicle platooning", IEEE TCST 22(2),
2014, the platoon is *strictly* :math:`\mathcal{L}_p` string stable when

.. math::  \|e_i\|_{\mathcal{L}_p} \le \|e_{i-1}\|_{\mathcal{L}_p}, \qquad i = 2, \dots, N-1,

for :math:`p = 2` (energy, :math:`\|e\|_2 = (\int e^2\,dt)^{1/2}`) and :math:`p = \infty`
(peak, :math:`\|e\|_\infty = \sup_t |e(t)|`).  For LTI systems strict :math:`\mathcal{L}_2` string
stability is :math:`\sup_\omega |\Gamma_i(j\omega)| \le 1` with
:math:`\Gamma_i = E_i / E_{i-1}` (see :mod:`platoon.analysis.frequency`).  :func:`run_metrics`
measures the norms on the logged record (after an optional start-up ``discard_s``) and judges
every pairwise ratio against :math:`1 + \text{tol}` (default ``tol = 1e-3``, relative).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import MISSING, asdict, dataclass, fields, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.integrate

from platoon.analysis.growth import (
    DEFAULT_FLOOR_M,
    DEFAULT_TOL,
    _finite,
    analytic_growth,
    classify_growth,
    growth_label,
    undecided_reason,
)
from platoon.analysis.load import REQUIRED_COLUMNS, Run, _unreadable, as_experiment, load_run
from platoon.config import Experiment
from platoon.errors import InputError

#: Share of the (kept) record at its end in which a follower's error still growing marks the
#: follower as not settled: its peak there exceeds its peak before by more than
#: :data:`GROWING_AT_END_REL` (a disturbance still travelling down the platoon). Half the
#: record: a periodic excitation needs a window of at least one period.
END_WINDOW_FRACTION = 0.5
GROWING_AT_END_REL = 0.05
#: Time-to-collision threshold of the exposure figure ``safety.time_exposed_ttc_s`` [s]:
#: time exposed TTC (TET) of Minderhoud & Bovy, "Extended time-to-collision measures for
#: road traffic safety assessment", Accident Analysis & Prevention 33(1), 2001, whose
#: thresholds range over 1-4 s; 3 s here.
TTC_THRESHOLD_S = 3.0



#: Version of the ``metrics.json`` layout (:meth:`Metrics.to_dict`). 1: written by 0.1 with
#: the report recomputing it; 2: the typed record, read by reports, sweeps and the CLI.
SCHEMA_VERSION = 2

STRICT_DEFINITION = (
    "strict Lp string stability (Ploeg et al. 2014): ||e_i||_p <= ||e_{i-1}||_p "
    "for i=2..N-1, p in {2, inf}; judged as ratio <= 1 + tolerance_rel"
)


class StaleMetrics(InputError):
    """A ``metrics.json`` of another schema version (recompute it from the run's files)."""


@dataclass(frozen=True)
class FollowerNorms:
    r"""Spacing-error norms of follower ``vehicle`` and its ratios to the one ahead.

    :math:`\|e_i\|_\infty = \max_t |e_i|`, :math:`\|e_i\|_2 = (\int e_i^2 dt)^{1/2}`
    (trapezoid rule), RMS :math:`= \|e_i\|_2 / \sqrt{T}`, ``ratio_* =``
    :math:`\|e_i\| / \|e_{i-1}\|` (None for the first follower and where both are below the
    error floor).
    """

    vehicle: int
    peak_abs_error_m: float | None
    l2_error_m_sqrt_s: float | None
    rms_error_m: float | None
    ratio_l2: float | None
    ratio_linf: float | None


@dataclass(frozen=True)
class StringStability:
    """Strict L2 / Linf verdicts (Ploeg et al. 2014) and the growth class of the peaks."""

    tolerance_rel: float
    error_floor_m: float
    discard_s: float
    window: dict[str, Any]
    per_vehicle: tuple[FollowerNorms, ...]
    head_to_tail_ratio_l2: float | None
    head_to_tail_ratio_linf: float | None
    max_pairwise_ratio_l2: float | None
    max_pairwise_ratio_linf: float | None
    strict_l2: bool | None
    strict_linf: bool | None
    max_peak_abs_error_m: float | None
    #: the verdict with its basis: ``class``, ``label``, ``empirical``, ``analytic``, ``rule``...
    growth: dict[str, Any]
    definition: str = STRICT_DEFINITION


@dataclass(frozen=True)
class Safety:
    """Minimum gap and time to collision over followers and samples, overlaps and events."""

    min_gap_m: float | None
    min_gap_vehicle: int | None
    min_gap_time_s: float | None
    min_ttc_s: float | None
    min_ttc_vehicle: int | None
    min_ttc_time_s: float | None
    overlap_steps: int
    first_overlap_time_s: float | None
    collisions: int
    teleports: int
    events_by_kind: dict[str, int]
    #: time exposed to a TTC below ``ttc_threshold_s``, summed over followers (TET,
    #: vehicle-seconds); gaps and TTC are to the vehicle directly ahead (a stranger during a
    #: cut-in), TTC on closing gaps only
    time_exposed_ttc_s: float | None = None
    ttc_threshold_s: float = TTC_THRESHOLD_S


@dataclass(frozen=True)
class Comfort:
    """Followers' largest command, the share of instants with a clipped command, RMS jerk;
    ``command_source`` says what the command is (:data:`COMMAND_SOURCES`)."""

    max_abs_command_mps2: float | None
    saturated_time_share: float | None
    rms_jerk_mps3: float | None
    command_source: str = "law"


#: What ``command_mps2`` (and so ``max_abs_command_mps2``) holds, by who commands the
#: followers: a Python law's command (before saturation), the controller acceleration SUMO's
#: CC model computed (read back every step), or, for SUMO's ACC and CACC models, which expose
#: no command, the acceleration the follower realised.
COMMAND_SOURCES = {
    "law": "the law's command (before saturation)",
    "cc-controller": "the controller acceleration of SUMO's CC model, read back "
                     "(carFollowModel.ccsa)",
    "realised": "the realised acceleration (SUMO's ACC and CACC models expose no command)",
}


def command_source(protocol: str) -> str:
    """The :data:`COMMAND_SOURCES` key of a protocol's ``command_mps2``."""
    if protocol.startswith("cc-"):
        return "cc-controller"
    if protocol in ("sumo-acc", "sumo-cacc"):
        return "realised"
    return "law"


@dataclass(frozen=True)
class Energy:
    """Fuel and CO2 integrated over time and summed over vehicles (SUMO's emission model; None
    without emissions), and the road-load model of the members' vehicle classes
    (:mod:`platoon.energy`; None without classes): the platoon's energy drawn from its
    batteries and fuel [J], the same members driving the same speed profiles alone, the
    saving ``1 - E / E_alone``, distance, per 100 km, fuel, the followers' mean gap at control
    start, SUMO's own Energy model's total (``energy.sumo_model``) and one row per member."""

    fuel_total_mg: float | None
    co2_total_mg: float | None
    model: str | None = None
    drafting: bool | None = None
    platoon_energy_j: float | None = None
    platoon_alone_energy_j: float | None = None
    platoon_saving_rel: float | None = None
    platoon_distance_m: float | None = None
    platoon_kwh_per_100km: float | None = None
    platoon_fuel_g: float | None = None
    cruise_gap_m: float | None = None
    sumo_energy_j: float | None = None
    per_vehicle: list[dict[str, Any]] | None = None


_SECTIONS = {"string_stability": StringStability, "safety": Safety, "comfort": Comfort,
             "energy": Energy}


def _fields_of(cls: type, data: object, where: str, file: str | None) -> dict[str, Any]:
    """``data`` as the keyword arguments of dataclass ``cls``: a table with every required
    field and no unknown one (else one message naming the field)."""
    if not isinstance(data, Mapping):
        raise InputError(f"{data!r} is not a table", file=file, field=where or None)
    names = {f.name for f in fields(cls)}
    required = [f.name for f in fields(cls)
                if f.default is MISSING and f.default_factory is MISSING]
    dot = f"{where}." if where else ""
    unknown = sorted(set(data) - names)
    if unknown:
        raise InputError(f"unknown field(s) {', '.join(unknown)} (this version reads schema "
                         f"{SCHEMA_VERSION})", file=file, field=where or None)
    missing = [n for n in required if n not in data]
    if missing:
        raise InputError(f"missing (a metrics record of schema {SCHEMA_VERSION} has it)",
                         file=file, field=dot + missing[0])
    return dict(data)


@dataclass(frozen=True)
class Metrics(Mapping):
    """The run record: computed once (:func:`reduce_run`), serialised to ``metrics.json``,
    read by reports, sweeps and the CLI.

    Sections are typed (``m.string_stability.strict_l2``, ``m.safety.min_gap_m``); the
    record is also a read-only mapping with the layout of ``metrics.json``
    (``m["safety"]["min_gap_m"]``), the data contract users build on. The run-level fields
    (``status`` onwards) are filled by the runner; a record computed from files alone has
    them None.
    """

    name: str | None
    plant: str | None
    protocol: str | None
    topology: str | None
    leader_profile: str | None
    n_vehicles: int
    duration_s: float
    string_stability: StringStability
    safety: Safety
    comfort: Comfort
    energy: Energy
    status: str | None = None
    wall_time_s: float | None = None
    platoon_version: str | None = None
    sumo_version: list | None = None
    diverged: dict[str, Any] | None = None
    comms: dict[str, Any] | None = None
    outcome: dict[str, Any] | None = None
    #: traffic signals on a SUMO route (:mod:`platoon.analysis.signals`), or the ideal
    #: plant's note that it has none
    signals: dict[str, Any] | None = None
    #: a non-finite value where a signal crosses into the controllers (issue 21;
    #: :mod:`platoon.datafault`): time, vehicle, signal, source, value, text
    data_fault: dict[str, Any] | None = None
    #: per cut-in: the figures of :func:`platoon.analysis.cutins.cut_in_figures` (its window
    #: is left out of the string-stability verdicts and norms)
    cut_ins: list[dict[str, Any]] | None = None
    #: broadband RMS and H1 gains of spacing and speed errors
    #: (:func:`platoon.analysis.amplification.broadband_gains`)
    amplification: dict[str, Any] | None = None
    #: per manoeuvre: phases, outcome and its figures (:mod:`platoon.analysis.maneuvers`)
    maneuvers: list[dict[str, Any]] | None = None
    schema: int = SCHEMA_VERSION

    # ------------------------------------------------------------ conversions

    def to_dict(self) -> dict[str, Any]:
        """The ``metrics.json`` layout: strict JSON (no NaN), None-valued run fields left out."""
        return dict(self._dict)

    @cached_property
    def _dict(self) -> dict[str, Any]:
        out = {"schema": self.schema}
        for f in fields(self):
            if f.name == "schema":
                continue
            value = getattr(self, f.name)
            if f.name in _SECTIONS:
                value = asdict(value)
                if f.name == "string_stability":
                    value["per_vehicle"] = list(value["per_vehicle"])
            if value is None and f.name not in ("name", "plant", "protocol", "topology",
                                                 "leader_profile"):
                continue
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, file: str | None = None) -> Metrics:
        """The record from its ``metrics.json`` layout.

        Raises
        ------
        StaleMetrics
            Another (older) schema version: recompute with :func:`load_metrics`.
        InputError
            A section or field is missing or unknown.
        """
        schema = data.get("schema")
        if schema != SCHEMA_VERSION:
            raise StaleMetrics(f"schema {schema!r}, this version reads {SCHEMA_VERSION}",
                               file=file, field="schema")
        kw = _fields_of(cls, data, "", file)
        for key, section_cls in _SECTIONS.items():
            if key in kw:
                section = _fields_of(section_cls, kw[key], key, file)
                if key == "string_stability":
                    rows = section["per_vehicle"]
                    if not isinstance(rows, list):
                        raise InputError(f"{rows!r} is not a list of followers", file=file,
                                         field="string_stability.per_vehicle")
                    section["per_vehicle"] = tuple(
                        FollowerNorms(**_fields_of(FollowerNorms, r,
                                                   f"string_stability.per_vehicle[{k}]", file))
                        for k, r in enumerate(rows))
                kw[key] = section_cls(**section)
        return cls(**kw)

    def with_run(self, **run_fields: Any) -> Metrics:
        """A copy with the runner's fields (``status``, ``wall_time_s``, ``comms``...) set."""
        import dataclasses

        return dataclasses.replace(self, **run_fields)

    def to_pandas(self) -> pd.DataFrame:
        """One row per follower: its norms and ratios (the report's per-vehicle table)."""
        return per_vehicle_table(self)

    def summary_row(self) -> dict[str, Any]:
        """One flat row of headline figures (the comparison table's columns)."""
        return summary_row(self)

    # ------------------------------------------------------------ the metrics.json view

    def __getitem__(self, key: str) -> Any:
        return self._dict[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._dict)

    def __len__(self) -> int:
        return len(self._dict)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Metrics):
            return self._dict == other._dict
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]


def _end_split(t_start: float, t_end: float, discard_s: float) -> float:
    """Start of the end window (see :data:`END_WINDOW_FRACTION`)."""
    t0 = t_start + discard_s
    return t_end - END_WINDOW_FRACTION * max(t_end - t0, 0.0)


NORM_COLUMNS = ["vehicle", "peak_abs_error_m", "l2_error", "rms_error_m", "span_s",
                "peak_before_end_m"]


def _ratios(norms: np.ndarray, floor: float) -> list[float | None]:
    """||e_i|| / ||e_{i-1}||; None when both are below ``floor`` (nothing to amplify)."""
    out: list[float | None] = [None]
    for k in range(1, norms.size):
        num, den = norms[k], norms[k - 1]
        if not (np.isfinite(num) and np.isfinite(den)) or (num <= floor and den <= floor):
            out.append(None)
        else:
            out.append(float(num / max(den, floor)))
    return out


def _verdict(ratios: list[float | None], tol: float) -> bool | None:
    pairs = ratios[1:]
    if not pairs:
        return None
    return all(r is None or r <= 1 + tol for r in pairs)


def resolve_discard(exp: Experiment, discard_s: float | None) -> float:
    """The start-up window: ``discard_s`` when given, else ``[output] discard_s``."""
    return float(exp.output.discard_s if discard_s is None else discard_s)


def starts_off_equilibrium(exp: Experiment) -> bool:
    """Whether the configured initial state is away from the formation at one speed: then the
    errors start with a transient that no leader input caused, which the strict Lp
    definition (zero initial conditions) does not judge."""
    ini = exp.initial
    err = np.atleast_1d(np.asarray(ini.spacing_error_m, dtype=float))
    if np.any(np.abs(err) > 0):
        return True
    if ini.speeds_mps is not None and np.ptp(np.asarray(ini.speeds_mps, dtype=float)) > 0:
        return True
    return ini.positions_m is not None


def window_text(discard_s: float, off_equilibrium: bool) -> str:
    """Which window the strict verdicts were judged on, in words."""
    if discard_s > 0:
        return f"strict verdicts and norms over t >= {discard_s:.4g} s (discard_s)"
    if off_equilibrium:
        return ("strict verdicts over the whole run, which starts off equilibrium: they "
                "include the initial transient (set [output] discard_s to judge the response "
                "after it)")
    return "strict verdicts over the whole run (it starts in formation)"


def _analytic_withheld(exp: Experiment, comfort: Comfort, safety: Safety) -> list[str]:
    """:func:`platoon.analysis.frequency.analytic_withheld` with what the run itself showed."""
    from platoon.analysis.frequency import analytic_withheld

    return analytic_withheld(exp, saturated_time_share=comfort.saturated_time_share,
                             cut_ins=int(safety.events_by_kind.get("cut-in", 0)))


def _event_counts(events: pd.DataFrame | None) -> dict[str, Any]:
    kinds = events["kind"].astype(str) if events is not None and len(events) else pd.Series([])
    return {
        "collisions": int((kinds == "collision").sum()),
        "teleports": int((kinds == "teleport").sum()),
        "events_by_kind": {str(k): int(v) for k, v in kinds.value_counts().sort_index().items()},
    }


def _assemble(
    norms: pd.DataFrame,
    safety: Safety,
    comfort: Comfort,
    energy: Energy,
    *,
    n: int,
    duration_s: float,
    exp: Experiment,
    status: str | None,
    tol: float,
    floor_m: float,
    discard_s: float,
) -> Metrics:
    """The record from the per-follower norms and the safety/comfort/energy parts."""
    span = float(norms["span_s"].max()) if len(norms) else 0.0
    floor_l2 = floor_m * math.sqrt(max(span, 1e-12))
    ratio_l2 = _ratios(norms["l2_error"].to_numpy(), floor_l2)
    ratio_linf = _ratios(norms["peak_abs_error_m"].to_numpy(), floor_m)
    per_vehicle = tuple(
        FollowerNorms(
            vehicle=int(row.vehicle),
            peak_abs_error_m=_finite(row.peak_abs_error_m),
            l2_error_m_sqrt_s=_finite(row.l2_error),
            rms_error_m=_finite(row.rms_error_m),
            ratio_l2=ratio_l2[k],
            ratio_linf=ratio_linf[k],
        )
        for k, row in enumerate(norms.itertuples(index=False))
    )

    def head_tail(col: str, floor: float) -> float | None:
        v = norms[col].to_numpy(dtype=float)
        if v.size < 2 or not np.isfinite(v[[0, -1]]).all():
            return None
        if v[0] <= floor and v[-1] <= floor:
            return None
        return float(v[-1] / max(v[0], floor))

    def max_ratio(r: list[float | None]) -> float | None:
        vals = [x for x in r[1:] if x is not None]
        return max(vals) if vals else None

    peaks = norms["peak_abs_error_m"].to_numpy(dtype=float)
    # A disturbance travels down the platoon at finite speed. Followers whose error was
    # still growing in the second half of the record (peak there above (1 + rel) x the
    # first half's) had not settled; quiet followers (error never above the floor) behind
    # them had not been reached. Settled: the followers before the first growing one of
    # that trailing block; quiet tails behind settled followers (a string that attenuates)
    # count as settled.
    early = norms["peak_before_end_m"].to_numpy(dtype=float)
    moved = np.isfinite(peaks) & (peaks > floor_m)
    with np.errstate(invalid="ignore"):
        growing = moved & np.isfinite(early) & (peaks > (1 + GROWING_AT_END_REL) * early)
    settled = peaks.size
    block = peaks.size  # start of the trailing block of growing or quiet followers
    while block > 0 and (growing[block - 1] or not moved[block - 1]):
        block -= 1
    if growing[block:].any():
        settled = block + int(np.argmax(growing[block:]))
    # Growth seen over the whole platoon stands (unsettled followers only understate it);
    # "bounded" is claimed only from the followers that settled.
    growth = classify_growth(peaks, tol=tol, floor_m=floor_m)
    judged = peaks.size
    if growth["class"] == "bounded" and settled < peaks.size:
        judged = settled
        growth = classify_growth(peaks[:settled], tol=tol, floor_m=floor_m)
    growth["followers"] = judged  # the class covers followers 1..judged
    growth["settled_followers"] = settled
    # What the followers can decide: a short platoon can show a hump as growth.
    why = undecided_reason(peaks[:judged], growth, tol=tol, floor_m=floor_m)
    growth["empirical"] = {k: growth[k] for k in ("class", "exponent", "ratio_per_vehicle")}
    growth["undecided_reason"] = why
    if why is not None:
        growth["class"] = "indeterminate"
    # Where the loop is LTI the analytic string transfer functions decide the class (the
    # empirical one is kept beside it); otherwise say why they do not apply.
    withheld = _analytic_withheld(exp, comfort, safety)
    ana = analytic_growth(exp, withheld, tol=tol)
    growth["analytic"] = ana
    growth["analytic_withheld"] = withheld
    growth["basis"] = "empirical" if ana is None else "analytic"
    if ana is not None:
        growth.update({k: ana[k] for k in ("class", "exponent", "ratio_per_vehicle")})
    growth["label"] = growth_label(growth)
    m = peaks.size
    growth["peak_growth_per_vehicle"] = (
        _finite((max(peaks[-1], floor_m) / max(peaks[0], floor_m)) ** (1 / (m - 1)))
        if m >= 2 and np.isfinite(peaks[[0, -1]]).all()
        else None
    )
    off = starts_off_equilibrium(exp)
    return Metrics(
        name=exp.name,
        plant=exp.plant,
        protocol=exp.controller.protocol,
        topology=exp.controller.topology,
        leader_profile=exp.leader.profile,
        n_vehicles=n,
        duration_s=duration_s,
        status=status,
        string_stability=StringStability(
            tolerance_rel=tol,
            error_floor_m=floor_m,
            discard_s=discard_s,
            window={"discard_s": discard_s, "starts_off_equilibrium": off,
                    "text": window_text(discard_s, off)},
            per_vehicle=per_vehicle,
            head_to_tail_ratio_l2=_finite(head_tail("l2_error", floor_l2)),
            head_to_tail_ratio_linf=_finite(head_tail("peak_abs_error_m", floor_m)),
            max_pairwise_ratio_l2=max_ratio(ratio_l2),
            max_pairwise_ratio_linf=max_ratio(ratio_linf),
            strict_l2=_verdict(ratio_l2, tol),
            strict_linf=_verdict(ratio_linf, tol),
            max_peak_abs_error_m=(_finite(np.nanmax(peaks)) if np.isfinite(peaks).any()
                                  else None),
            growth=growth,
        ),
        safety=safety,
        comfort=comfort,
        energy=energy,
    )


class _Reducer:
    """The one reducer of a run's trajectories: running sums and extremes fed whole steps
    of every vehicle at a time (a Parquet row group, or a whole DataFrame laid out so).

    Trapezoid sums and finite differences carry across chunks, so the metrics of a long run
    need memory for one row group, whatever its length, and do not depend on how the
    record was cut into chunks.  Error norms cover the samples after ``discard_s`` outside
    the cut-in ``windows`` (:mod:`platoon.analysis.cutins`); a trapezoid panel counts only
    where both its samples are kept, so nothing is integrated across a window.
    """

    def __init__(self, n: int, discard_s: float, end_split: float,
                 windows: list[tuple[float, float]] | None = None) -> None:
        self.n = n
        self.discard_s = discard_s
        self.end_split = end_split
        self.windows = list(windows or [])
        self.t_start: float | None = None
        self.t_end = -np.inf
        f = n - 1
        self.peak = np.full(f, -np.inf)
        self.peak_early = np.full(f, -np.inf)
        self.l2sum = np.zeros(f)
        self.kept_s = np.zeros(f)  # time covered by kept panels
        self.first_t = np.full(f, np.nan)
        self.last_t = np.full(f, np.nan)
        self.last_e = np.full(f, np.nan)
        self.last_keep = np.zeros(f, dtype=bool)
        self.min_gap = (np.inf, None, None)
        self.min_ttc = (np.inf, None, None)
        self.ttc_exposed = 0.0
        self.prev_t: float | None = None
        self.overlaps = 0
        self.first_overlap: float | None = None
        self.max_cmd = -np.inf
        self.sat_times = 0
        self.times = 0
        self.jerk_sq = 0.0
        self.jerk_n = 0
        self.prev_ta: tuple[float, np.ndarray] | None = None
        self.energy: dict[str, float] = {}
        self.prev_energy: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, df: pd.DataFrame) -> None:
        n = self.n
        if len(df) % n or not np.array_equal(df["vehicle"].to_numpy()[:n], np.arange(n)):
            raise InputError("trajectories.parquet row groups are not whole steps of every "
                             "vehicle; use run_metrics on the DataFrame")  # see _whole_steps

        def wide(col: str) -> np.ndarray:
            return df[col].to_numpy(dtype=float).reshape(-1, n)

        t = df["time_s"].to_numpy(dtype=float)[::n]
        if self.t_start is None:
            self.t_start = float(t[0])
        self.t_end = float(t[-1])
        e = wide("spacing_error_m")[:, 1:]
        gap = wide("gap_m")
        speed = wide("speed_mps")
        # error norms, per follower over samples at t >= t0 outside the cut-in windows
        t0 = self.t_start + self.discard_s
        kept_t = t >= t0 - 1e-12
        if self.windows:
            from platoon.analysis.cutins import in_windows

            kept_t &= ~in_windows(t, self.windows)
        keep = kept_t[:, None] & np.isfinite(e)
        self._add_norms(t, e, keep)
        early = t < self.end_split
        if early.any():
            self.peak_early = np.fmax(self.peak_early, np.where(
                keep[early], np.abs(e[early]), -np.inf).max(axis=0))
        # safety: against the vehicle directly ahead (the stranger during a cut-in)
        g = gap[:, 1:]
        ahead_v = speed[:, :-1]
        if "cut_in" in df.columns and "radar_gap_m" in df.columns:
            cut = df["cut_in"].fillna(False).to_numpy(dtype=bool).reshape(-1, n)[:, 1:]
            if cut.any():
                g = np.where(cut, wide("radar_gap_m")[:, 1:], g)
                ahead_v = np.where(cut, wide("radar_speed_mps")[:, 1:], ahead_v)
        if np.isfinite(g).any():
            low = float(np.nanmin(g))
            rows, cols = np.nonzero(g == low)
            k = np.lexsort((rows, cols))[0]  # ties: lowest vehicle, then earliest time
            cand = (low, int(cols[k] + 1), float(t[rows[k]]))
            best = self.min_gap
            if low < best[0] or (low == best[0] and cand[1:] < best[1:]):
                self.min_gap = cand
        closing = speed[:, 1:] - ahead_v  # > 0: the gap closes (opening gaps have no TTC)
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc = np.where((closing > 0) & (g > 0), g / closing, np.nan)
        if np.isfinite(ttc).any():
            r, c = np.unravel_index(np.nanargmin(ttc), ttc.shape)
            if ttc[r, c] < self.min_ttc[0]:
                self.min_ttc = (float(ttc[r, c]), int(c + 1), float(t[r]))
        # time exposed to TTC below the threshold (Minderhoud & Bovy 2001, TET): the sample
        # interval counted for every follower below it (vehicle-seconds)
        below = np.count_nonzero(ttc < TTC_THRESHOLD_S, axis=1)
        ts = t if self.prev_t is None else np.r_[self.prev_t, t]
        dts = np.diff(ts)
        if dts.size:
            self.ttc_exposed += float(np.sum(below[-dts.size:] * dts))
        self.prev_t = float(t[-1])
        over = g <= 0
        if over.any():
            self.overlaps += int(over.sum())
            if self.first_overlap is None:
                self.first_overlap = float(t[np.flatnonzero(over.any(axis=1))[0]])
        # comfort
        cmd = wide("command_mps2")[:, 1:]
        if np.isfinite(cmd).any():
            self.max_cmd = max(self.max_cmd, float(np.nanmax(np.abs(cmd))))
        if "saturated" in df.columns:
            sat = df["saturated"].fillna(False).to_numpy(dtype=bool).reshape(-1, n)[:, 1:]
            self.sat_times += int(sat.any(axis=1).sum())
        self.times += t.size
        acc = wide("accel_mps2")[:, 1:]
        ta, aa = t, acc
        if self.prev_ta is not None:
            ta, aa = np.r_[self.prev_ta[0], t], np.vstack([self.prev_ta[1], acc])
        if ta.size > 1:
            with np.errstate(invalid="ignore", divide="ignore"):
                jerk = np.diff(aa, axis=0) / np.diff(ta)[:, None]
            jerk = jerk[np.isfinite(jerk)]
            self.jerk_sq += float(np.sum(jerk**2))
            self.jerk_n += int(jerk.size)
        self.prev_ta = (float(t[-1]), acc[-1:])
        # energy (every vehicle, trapezoid over finite samples)
        for col in ("fuel_mg_per_s", "co2_mg_per_s"):
            if col not in df.columns:
                continue
            y = wide(col)
            total = self.energy.get(col, 0.0)
            prev_t, prev_y = self.prev_energy.get(col, (np.full(n, np.nan), np.full(n, np.nan)))
            for j in range(n):
                ok = np.isfinite(y[:, j])
                tj, yj = t[ok], y[ok, j]
                if tj.size and not np.isnan(prev_t[j]):
                    tj, yj = np.r_[prev_t[j], tj], np.r_[prev_y[j], yj]
                if tj.size > 1:
                    total += float(scipy.integrate.trapezoid(yj, tj))
                if tj.size:
                    prev_t[j], prev_y[j] = tj[-1], yj[-1]
            self.energy[col] = total
            self.prev_energy[col] = (prev_t, prev_y)

    def _add_norms(self, t: np.ndarray, e: np.ndarray, keep: np.ndarray) -> None:
        """Peak, trapezoid L2 sum and kept time of every follower's error over the kept
        samples; a panel (two consecutive samples, the previous chunk's last included)
        counts where both are kept."""
        absv = np.where(keep, np.abs(e), -np.inf)
        self.peak = np.maximum(self.peak, absv.max(axis=0))
        any_kept = keep.any(axis=0)
        new = any_kept & np.isnan(self.first_t)
        if new.any():
            first = np.argmax(keep, axis=0)
            self.first_t[new] = t[first[new]]
        e2 = np.where(keep, e, 0.0) ** 2
        both = keep[1:] & keep[:-1]
        dt = np.diff(t)[:, None]
        self.l2sum += (np.where(both, dt * (e2[1:] + e2[:-1]) / 2.0, 0.0)).sum(axis=0)
        self.kept_s += np.where(both, dt, 0.0).sum(axis=0)
        carry = self.last_keep & keep[0] & np.isfinite(self.last_t)
        if carry.any():
            dt0 = t[0] - self.last_t[carry]
            self.l2sum[carry] += dt0 * (self.last_e[carry] ** 2 + e2[0, carry]) / 2.0
            self.kept_s[carry] += dt0
        self.last_t[:] = t[-1]
        self.last_e = np.where(keep[-1], e[-1], np.nan)
        self.last_keep = keep[-1].copy()

    def norms(self) -> pd.DataFrame:
        rows = []
        for j in range(self.n - 1):
            if np.isnan(self.first_t[j]):
                rows.append((j + 1, np.nan, np.nan, np.nan, 0.0, np.nan))
                continue
            span = float(self.kept_s[j])
            l2 = math.sqrt(self.l2sum[j]) if span > 0 else 0.0
            rms = l2 / math.sqrt(span) if span > 0 else float(self.peak[j])
            early = float(self.peak_early[j]) if np.isfinite(self.peak_early[j]) else np.nan
            rows.append((j + 1, float(self.peak[j]), l2, rms, span, early))
        return pd.DataFrame(rows, columns=NORM_COLUMNS)

    def safety(self, events: pd.DataFrame | None) -> Safety:
        gap, gv, gt = self.min_gap
        ttc, tv, tt = self.min_ttc
        return Safety(
            min_gap_m=float(gap) if gv is not None else None,
            min_gap_vehicle=gv,
            min_gap_time_s=gt,
            min_ttc_s=float(ttc) if tv is not None else None,
            min_ttc_vehicle=tv,
            min_ttc_time_s=tt,
            overlap_steps=self.overlaps,
            first_overlap_time_s=self.first_overlap,
            **_event_counts(events),
            time_exposed_ttc_s=float(self.ttc_exposed),
        )

    def comfort(self, has_saturated: bool) -> Comfort:
        return Comfort(
            max_abs_command_mps2=_finite(self.max_cmd) if np.isfinite(self.max_cmd) else None,
            saturated_time_share=(self.sat_times / self.times
                                  if has_saturated and self.times else None),
            rms_jerk_mps3=(math.sqrt(self.jerk_sq / self.jerk_n) if self.jerk_n else None),
        )

    def energies(self) -> Energy:
        return Energy(fuel_total_mg=self.energy.get("fuel_mg_per_s"),
                      co2_total_mg=self.energy.get("co2_mg_per_s"))


def reduce_run(
    chunks: Iterable[pd.DataFrame],
    n: int,
    config: Experiment | Mapping,
    events: pd.DataFrame | None = None,
    *,
    t_range: tuple[float, float],
    columns: Iterable[str],
    status: str | None = None,
    tol: float = DEFAULT_TOL,
    floor_m: float = DEFAULT_FLOOR_M,
    discard_s: float | None = None,
    windows: list[tuple[float, float]] | None = None,
) -> Metrics:
    r"""The run record from trajectories fed as chunks of whole steps (every vehicle, in order).

    Per follower :math:`i \ge 1`: :math:`\|e_i\|_\infty = \max_t |e_i|`,
    :math:`\|e_i\|_2 = (\int e_i^2\,dt)^{1/2}` (trapezoid rule; unit m s^1/2) and
    :math:`\mathrm{RMS} = \|e_i\|_2 / \sqrt{T}`; pairwise ratios
    :math:`\|e_i\|/\|e_{i-1}\|` (:math:`i \ge 2`), head-to-tail :math:`\|e_{N-1}\|/\|e_1\|`,
    strict verdicts (every pairwise ratio :math:`\le 1 + \text{tol}`; pairs whose norms are
    both below the floor count as satisfied) and the growth class
    (:func:`platoon.analysis.growth.classify_growth`, with the analytic class where the loop
    is LTI).  Safety: ``min_gap_m`` (and where / when), ``min_ttc_s`` = min over followers and
    samples with closing speed :math:`v_i - v_{i-1} > 0` and gap > 0 of gap / closing speed,
    ``overlap_steps`` (follower samples with gap <= 0), event counts.  Comfort: the followers'
    largest :math:`|u|`, the share of logged instants with any follower's command clipped,
    RMS jerk (finite differences of ``accel_mps2``).  Energy: trapezoid integrals of
    ``fuel_mg_per_s`` / ``co2_mg_per_s`` summed over vehicles.

    Parameters
    ----------
    chunks : iterable of DataFrame
        Trajectory rows, time-major: each chunk holds whole steps of all ``n`` vehicles.
    n : int
        Vehicles (leader included).
    config : Experiment
        The run's experiment (``name``, ``plant``, ``[controller]``... are echoed; the
        analytic growth class comes from its loop); a parsed ``config.toml`` is read as one.
    events : DataFrame, optional
        ``events.csv`` rows; collisions, teleports and cut-ins are counted from them.
    t_range : (float, float)
        The record's first and last instants (the end window that tells settled followers).
    columns : iterable of str
        The trajectory columns present (``saturated`` and emissions are optional).
    tol, floor_m : float
        Relative tolerance of the strict verdicts; error level (m) below which nothing is
        measurable (``floor_m * sqrt(T)`` for L2).
    discard_s : float, optional
        Start-up time excluded from the norms and verdicts; default ``[output] discard_s``.
    status : str, optional
        The run's status, echoed (the runner sets it).
    windows : list of (float, float), optional
        Cut-in windows left out of the error norms and verdicts
        (:func:`platoon.analysis.cutins.excluded`).
    """
    exp = as_experiment(config, size=n)
    discard_s = resolve_discard(exp, discard_s)
    if n < 2:
        raise InputError(f"the run has {n} vehicle(s); at least 2 are needed", field="vehicle")
    acc = _Reducer(n, discard_s, _end_split(*t_range, discard_s), windows)
    for chunk in chunks:
        acc.add(chunk)
    if acc.t_start is None:
        raise InputError("no rows", field="trajectories")
    comfort = replace(acc.comfort("saturated" in set(columns)),
                      command_source=command_source(exp.controller.protocol))
    return _assemble(
        acc.norms(), acc.safety(events), comfort, acc.energies(),
        n=n, duration_s=acc.t_end - acc.t_start, exp=exp, status=status, tol=tol,
        floor_m=floor_m, discard_s=discard_s,
    )


#: Optional trajectory columns the reducer reads.
_OPTIONAL = ("saturated", "fuel_mg_per_s", "co2_mg_per_s", "cut_in", "radar_gap_m",
             "radar_speed_mps")


def _whole_steps(trajectories: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """The rows as whole steps of every vehicle, time-major (vehicles renumbered 0..n-1 in
    order; a vehicle missing at an instant gets a row of NaN)."""
    traj = trajectories
    vehicles = np.sort(traj["vehicle"].unique())
    n = int(vehicles.size)
    times = np.sort(traj["time_s"].unique())
    traj = traj.assign(vehicle=np.searchsorted(vehicles, traj["vehicle"].to_numpy()))
    traj = traj.drop_duplicates(["time_s", "vehicle"], keep="last")
    if len(traj) != times.size * n:
        grid = pd.MultiIndex.from_product([times, np.arange(n)], names=["time_s", "vehicle"])
        traj = traj.set_index(["time_s", "vehicle"]).reindex(grid).reset_index()
    return traj.sort_values(["time_s", "vehicle"], kind="stable"), n


def run_metrics(
    trajectories: pd.DataFrame,
    config: Experiment | Mapping,
    events: pd.DataFrame | None = None,
    *,
    tol: float = DEFAULT_TOL,
    floor_m: float = DEFAULT_FLOOR_M,
    discard_s: float | None = None,
    status: str | None = None,
) -> Metrics:
    """The run record (:func:`reduce_run`) of trajectories held in memory.

    Parameters
    ----------
    trajectories : DataFrame
        Long-format trajectories (SPEC data contract), any row order.
    config, events, tol, floor_m, discard_s, status
        As for :func:`reduce_run` (the platoon size is the data's when ``config`` names none).
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in trajectories.columns]
    if missing:
        raise InputError(f"trajectories miss column(s) {', '.join(missing)}")
    if trajectories["vehicle"].nunique() < 2:
        n = int(trajectories["vehicle"].nunique())
        raise InputError(f"the run has {n} vehicle(s); at least 2 are needed", field="vehicle")
    steps, n = _whole_steps(trajectories)
    t = steps["time_s"].to_numpy(dtype=float)
    from platoon.analysis.cutins import frame_reader

    exp = as_experiment(config, size=n)
    figures, windows = _cut_ins(frame_reader(steps, n), exp, events, float(t.max()))
    record = reduce_run([steps], n, exp, events, t_range=(float(t.min()), float(t.max())),
                        columns=steps.columns, tol=tol, floor_m=floor_m, discard_s=discard_s,
                        status=status, windows=windows)

    def wide(col: str, vehicles: list[int]) -> np.ndarray:
        return steps[col].to_numpy(dtype=float).reshape(-1, n)[:, vehicles]

    return _with_broadband(record, exp, t[::n], wide, figures, windows, discard_s)


def run_metrics_from_parquet(
    path: str | Path,
    config: Experiment | Mapping,
    events: pd.DataFrame | None = None,
    *,
    tol: float = DEFAULT_TOL,
    floor_m: float = DEFAULT_FLOOR_M,
    discard_s: float | None = None,
) -> Metrics:
    """The run record (:func:`reduce_run`) of a ``trajectories.parquet`` written by the runner,
    read one row group at a time (memory for one row group, whatever the run's length).

    The runner writes whole steps of every vehicle per row group, time-major; a file that is
    not laid out so is refused (:class:`~platoon.errors.InputError`): load it and use
    :func:`run_metrics`.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(Path(path), exc) from None
    names = set(pf.schema_arrow.names)
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise InputError(f"trajectories miss column(s) {', '.join(missing)}", file=str(path))
    if not isinstance(config, Experiment) and "size" not in (config.get("platoon") or {}):
        raise InputError("the configuration names no platoon size: load the trajectories and "
                         "use run_metrics", field="platoon.size")
    exp = as_experiment(config)
    n = exp.platoon.size
    if n < 2:
        raise InputError(f"the run has {n} vehicle(s); at least 2 are needed", field="vehicle")
    wanted = [c for c in (*REQUIRED_COLUMNS, *_OPTIONAL) if c in names]
    if pf.metadata.num_rows == 0:
        raise InputError("no rows", file=str(path))
    try:  # the record's first and last instants, for the end window
        first = pf.read_row_group(0, columns=["time_s"]).column("time_s")
        last = pf.read_row_group(pf.num_row_groups - 1, columns=["time_s"]).column("time_s")
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(Path(path), exc) from None

    def groups() -> Iterator[pd.DataFrame]:
        for k in range(pf.num_row_groups):
            try:
                yield pf.read_row_group(k, columns=wanted).to_pandas()
            except (OSError, pa.ArrowException) as exc:
                raise _unreadable(Path(path), exc) from None

    from platoon.analysis.cutins import parquet_reader
    from platoon.analysis.load import read_steps

    t_end = float(last[len(last) - 1].as_py())
    figures, windows = _cut_ins(parquet_reader(path, n), exp, events, t_end)
    record = reduce_run(groups(), n, exp, events, t_range=(float(first[0].as_py()), t_end),
                        columns=names, tol=tol, floor_m=floor_m, discard_s=discard_s,
                        windows=windows)
    from platoon.analysis.amplification import needed_vehicles

    got = read_steps(path, n, ("spacing_error_m", "speed_mps"), vehicles=needed_vehicles(n))
    if got is None:
        return record
    t, cols = got

    def wide(col: str, vehicles: list[int]) -> np.ndarray:
        return cols[col]  # read for exactly these vehicles

    return _with_broadband(record, exp, t, wide, figures, windows, discard_s)


def _cut_ins(read, exp: Experiment, events: pd.DataFrame | None, t_end: float):
    """The cut-in figures and their windows (:mod:`platoon.analysis.cutins`); ``([], [])``
    without cut-ins."""
    from platoon.analysis import cutins
    from platoon.disturbance import cut_in_windows

    spans = cut_in_windows(events, t_end + exp.step_s * exp.output.log_every)
    if not spans:
        return [], []
    figures = cutins.cut_in_figures(spans, list(exp.platoon.ids), read, t_end)
    return figures, cutins.excluded(figures)


def _with_broadband(record: Metrics, exp: Experiment, t: np.ndarray, wide, figures: list,
                    windows: list, discard_s: float | None) -> Metrics:
    """``record`` with its cut-in figures and broadband amplification
    (:mod:`platoon.analysis.amplification`) over the kept samples."""
    import dataclasses

    from platoon.analysis import amplification as amp
    from platoon.analysis.cutins import in_windows

    n = exp.platoon.size
    vehicles = amp.needed_vehicles(n)
    keep = t >= float(t[0]) + resolve_discard(exp, discard_s) - 1e-12
    if windows:
        keep &= ~in_windows(t, windows)
    gains = amp.broadband_gains(t, wide("spacing_error_m", vehicles),
                                wide("speed_mps", vehicles), keep, vehicles) if n >= 3 else None
    return dataclasses.replace(record, cut_ins=figures or None,
                               amplification=_json_safe(gains))


def _json_safe(value: Any) -> Any:
    """Floats that are not finite as None, through dicts and lists (strict JSON)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def load_metrics(run_dir: str | Path | Run) -> Metrics:
    """A run's record: its ``metrics.json``, or, for a run of an older schema (or none),
    recomputed from its files (streamed) with the runner's fields kept and the outcome
    restated.

    Raises
    ------
    InputError
        The directory is not a readable run, or ``metrics.json`` is not strict JSON.
    """
    from platoon import rundir as rd
    from platoon.analysis.outcome import run_outcome

    run = run_dir if isinstance(run_dir, Run) else load_run(run_dir)
    if run.metrics is not None:
        try:
            return Metrics.from_dict(run.metrics, file=str(run.path / rd.METRICS))
        except StaleMetrics:
            pass
    try:
        fresh = run_metrics_from_parquet(run.trajectories_path, run.experiment, run.events)
    except InputError:  # not the runner's layout
        fresh = run_metrics(run.trajectories, run.experiment, run.events)
    kept = {k: run.metrics[k] for k in ("status", "wall_time_s", "platoon_version",
                                        "sumo_version", "comms", "diverged", "data_fault",
                                        "maneuvers")
            if run.metrics and run.metrics.get(k) is not None}
    fresh = fresh.with_run(**kept)
    return fresh.with_run(outcome=run_outcome(fresh, run.experiment, run.events))


def read_metrics_json(path: str | Path) -> Metrics:
    """``metrics.json`` as the typed record (no recomputation; see :func:`load_metrics`)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"unreadable ({exc})", file=str(path)) from None
    return Metrics.from_dict(data, file=str(path))


def per_vehicle_table(metrics: Mapping[str, Any]) -> pd.DataFrame:
    """Tidy per-vehicle table (one row per follower) of a record (or of its ``metrics.json``
    layout): the run's name, then the :class:`FollowerNorms` fields."""
    df = pd.DataFrame(list(metrics["string_stability"]["per_vehicle"]),
                      columns=[f.name for f in fields(FollowerNorms)])
    df.insert(0, "run", metrics.get("name"))
    return df


#: The summary columns that state a string-stability verdict: blank, with the reason in
#: ``stability_note``, for a run that did not finish its horizon (issue 21).
STABILITY_COLUMNS = ("head_to_tail_l2", "head_to_tail_linf", "growth", "growth_class",
                     "strict_l2", "strict_linf")


def summary_row(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """One flat row of headline figures of a record (or of its ``metrics.json`` layout).

    A run that did not finish its horizon with status ``ok`` (a collision, divergence, a
    data fault, ...) has blank string-stability columns (:data:`STABILITY_COLUMNS`) and
    ``stability_note`` says why."""
    from platoon.analysis.styles import failure_label

    row = _summary_row(metrics)
    failed = failure_label(metrics)
    row["stability_note"] = f"no verdict: {failed}" if failed else None
    if failed:
        row.update(dict.fromkeys(STABILITY_COLUMNS))
    return row


def _summary_row(metrics: Mapping[str, Any]) -> dict[str, Any]:
    ss = metrics["string_stability"]
    g = ss["growth"]
    sa, co, en = metrics["safety"], metrics["comfort"], metrics["energy"]
    row = {
        "protocol": metrics.get("protocol"), "topology": metrics.get("topology"),
        "status": metrics.get("status"),
        "head_to_tail_l2": ss["head_to_tail_ratio_l2"],
        "head_to_tail_linf": ss["head_to_tail_ratio_linf"],
        "growth": g.get("label") or growth_label(g), "growth_class": g["class"],
        "max_peak_error_m": ss["max_peak_abs_error_m"], "strict_l2": ss["strict_l2"],
        "strict_linf": ss["strict_linf"], "min_gap_m": sa["min_gap_m"],
        "min_ttc_s": sa["min_ttc_s"], "collisions": sa["collisions"],
        "overlap_steps": sa.get("overlap_steps"),
        "max_abs_command_mps2": co["max_abs_command_mps2"],
        "command_source": co.get("command_source", "law"),
        "saturated_time_share": co["saturated_time_share"], "rms_jerk_mps3": co["rms_jerk_mps3"],
        "fuel_total_mg": en["fuel_total_mg"], "co2_total_mg": en["co2_total_mg"],
        "energy_saving_rel": en.get("platoon_saving_rel"),
    }
    sig = metrics.get("signals")
    if sig and "stops" in sig:  # a route with traffic signals (platoon.analysis.signals)
        row.update(signal_stops=sig["stops"], red_crossings=sig["red_crossings"],
                   splits=sig["splits"])
    return row
