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

import math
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
from platoon.analysis.load import REQUIRED_COLUMNS, _get, _unreadable
from platoon.errors import InputError

#: Share of the (kept) record at its end in which a follower's error still growing marks the
#: follower as not settled: its peak there exceeds its peak before by more than
#: :data:`GROWING_AT_END_REL` (a disturbance still travelling down the platoon). Half the
#: record: a periodic excitation needs a window of at least one period.
END_WINDOW_FRACTION = 0.5
GROWING_AT_END_REL = 0.05


def _end_split(t_start: float, t_end: float, discard_s: float) -> float:
    """Start of the end window (see :data:`END_WINDOW_FRACTION`)."""
    t0 = t_start + discard_s
    return t_end - END_WINDOW_FRACTION * max(t_end - t0, 0.0)


def _error_norms(traj: pd.DataFrame, discard_s: float) -> pd.DataFrame:
    """Per-follower peak (over all kept samples and before the end window), L2 and RMS of
    the spacing error."""
    t0 = traj["time_s"].min() + discard_s
    split = _end_split(traj["time_s"].min(), traj["time_s"].max(), discard_s)
    rows = []
    for vehicle, g in traj[traj["vehicle"] >= 1].groupby("vehicle", sort=True):
        g = g[(g["time_s"] >= t0 - 1e-12) & np.isfinite(g["spacing_error_m"])]
        t = g["time_s"].to_numpy(dtype=float)
        e = g["spacing_error_m"].to_numpy(dtype=float)
        if t.size == 0:
            rows.append((int(vehicle), np.nan, np.nan, np.nan, 0.0, np.nan))
            continue
        span = float(t[-1] - t[0])
        l2 = math.sqrt(scipy.integrate.trapezoid(e**2, t)) if t.size > 1 else 0.0
        rms = l2 / math.sqrt(span) if span > 0 else float(np.abs(e).max())
        early = np.abs(e[t < split])
        rows.append((int(vehicle), float(np.abs(e).max()), l2, rms, span,
                     float(early.max()) if early.size else np.nan))
    return pd.DataFrame(rows, columns=NORM_COLUMNS)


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


def resolve_discard(config: dict, discard_s: float | None) -> float:
    """The start-up window: ``discard_s`` when given, else ``[output] discard_s``, else 0."""
    if discard_s is None:
        discard_s = _get(config, "output", "discard_s", default=0.0) or 0.0
    return float(discard_s)


def starts_off_equilibrium(config: dict) -> bool:
    """Whether the configured initial state is away from the formation at one speed: then the
    errors start with a transient that no leader input caused, which the strict Lp
    definition (zero initial conditions) does not judge."""
    ini = config.get("initial") or {}
    err = np.atleast_1d(np.asarray(ini.get("spacing_error_m", 0.0) or 0.0, dtype=float))
    if np.any(np.abs(err) > 0):
        return True
    speeds = ini.get("speeds_mps")
    if speeds is not None and np.ptp(np.asarray(speeds, dtype=float)) > 0:
        return True
    return ini.get("positions_m") is not None


def window_text(discard_s: float, off_equilibrium: bool) -> str:
    """Which window the strict verdicts were judged on, in words."""
    if discard_s > 0:
        return f"strict verdicts and norms over t >= {discard_s:.4g} s (discard_s)"
    if off_equilibrium:
        return ("strict verdicts over the whole run, which starts off equilibrium: they "
                "include the initial transient (set [output] discard_s to judge the response "
                "after it)")
    return "strict verdicts over the whole run (it starts in formation)"


def _analytic_withheld(config: dict, comfort: dict[str, Any], safety: dict[str, Any]
                       ) -> list[str]:
    """:func:`platoon.analysis.frequency.analytic_withheld` with what the run itself showed."""
    from platoon.analysis.frequency import analytic_withheld

    kinds = safety.get("events_by_kind") or {}
    return analytic_withheld(config, saturated_time_share=comfort.get("saturated_time_share"),
                             cut_ins=int(kinds.get("cut-in", 0)))


def _safety(traj: pd.DataFrame, events: pd.DataFrame | None) -> dict[str, Any]:
    fol = traj[traj["vehicle"] >= 1]
    gaps = fol["gap_m"].to_numpy(dtype=float)
    out: dict[str, Any] = {"min_gap_m": None, "min_gap_vehicle": None, "min_gap_time_s": None}
    if np.isfinite(gaps).any():
        k = int(np.nanargmin(gaps))
        out.update(
            min_gap_m=float(gaps[k]),
            min_gap_vehicle=int(fol["vehicle"].iloc[k]),
            min_gap_time_s=float(fol["time_s"].iloc[k]),
        )
    speed = traj.pivot_table(index="time_s", columns="vehicle", values="speed_mps", dropna=False)
    gap = traj.pivot_table(index="time_s", columns="vehicle", values="gap_m", dropna=False)
    closing = (speed - speed.shift(1, axis=1)).iloc[:, 1:]
    g = gap.iloc[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(
            (closing.to_numpy() > 0) & (g.to_numpy() > 0), g.to_numpy() / closing.to_numpy(), np.nan
        )
    out.update(min_ttc_s=None, min_ttc_vehicle=None, min_ttc_time_s=None)
    if np.isfinite(ttc).any():
        r, c = np.unravel_index(np.nanargmin(ttc), ttc.shape)
        out.update(
            min_ttc_s=float(ttc[r, c]),
            min_ttc_vehicle=int(g.columns[c]),
            min_ttc_time_s=float(g.index[r]),
        )
    overlap = fol[fol["gap_m"] <= 0]
    out["overlap_steps"] = int(len(overlap))
    out["first_overlap_time_s"] = float(overlap["time_s"].min()) if len(overlap) else None
    out.update(_event_counts(events))
    return out


def _event_counts(events: pd.DataFrame | None) -> dict[str, Any]:
    kinds = events["kind"].astype(str) if events is not None and len(events) else pd.Series([])
    return {
        "collisions": int((kinds == "collision").sum()),
        "teleports": int((kinds == "teleport").sum()),
        "events_by_kind": {str(k): int(v) for k, v in kinds.value_counts().sort_index().items()},
    }


def _comfort(traj: pd.DataFrame) -> dict[str, Any]:
    fol = traj[traj["vehicle"] >= 1]
    cmd = fol["command_mps2"].to_numpy(dtype=float)
    out: dict[str, Any] = {
        "max_abs_command_mps2": _finite(np.nanmax(np.abs(cmd))) if np.isfinite(cmd).any() else None,
        "saturated_time_share": None,
        "rms_jerk_mps3": None,
    }
    if "saturated" in fol.columns:
        per_t = fol.groupby("time_s")["saturated"].apply(lambda s: bool(s.fillna(False).any()))
        out["saturated_time_share"] = float(per_t.mean()) if len(per_t) else None
    jerks = []
    for _, g in fol.groupby("vehicle"):
        t = g["time_s"].to_numpy(dtype=float)
        a = g["accel_mps2"].to_numpy(dtype=float)
        if t.size > 1:
            j = np.diff(a) / np.diff(t)
            jerks.append(j[np.isfinite(j)])
    if jerks and sum(j.size for j in jerks):
        out["rms_jerk_mps3"] = float(np.sqrt(np.mean(np.concatenate(jerks) ** 2)))
    return out


def _energy(traj: pd.DataFrame) -> dict[str, Any]:
    out: dict[str, Any] = {"fuel_total_mg": None, "co2_total_mg": None}
    for col, key in (("fuel_mg_per_s", "fuel_total_mg"), ("co2_mg_per_s", "co2_total_mg")):
        if col not in traj.columns:
            continue
        total = 0.0
        for _, g in traj.groupby("vehicle"):
            g = g[np.isfinite(g[col])]
            if len(g) > 1:
                total += float(scipy.integrate.trapezoid(g[col], g["time_s"]))
        out[key] = total
    return out


def run_metrics(
    trajectories: pd.DataFrame,
    config: dict,
    events: pd.DataFrame | None = None,
    *,
    tol: float = DEFAULT_TOL,
    floor_m: float = DEFAULT_FLOOR_M,
    discard_s: float | None = None,
) -> dict[str, Any]:
    r"""String-stability, safety, comfort and energy figures of one run (``metrics.json``).

    Per follower :math:`i \ge 1`: :math:`\|e_i\|_\infty = \max_t |e_i|`,
    :math:`\|e_i\|_2 = (\int e_i^2\,dt)^{1/2}` (trapezoid rule; unit m s^1/2) and
    :math:`\mathrm{RMS} = \|e_i\|_2 / \sqrt{T}`; pairwise ratios
    :math:`\|e_i\|/\|e_{i-1}\|` (:math:`i \ge 2`), head-to-tail :math:`\|e_{N-1}\|/\|e_1\|`,
    strict verdicts (every pairwise ratio :math:`\le 1 + \text{tol}`; pairs whose norms are
    both below the floor count as satisfied) and the growth class (:func:`classify_growth`).

    Parameters
    ----------
    trajectories : DataFrame
        Long-format trajectories (SPEC data contract).
    config : dict
        The resolved configuration (``name``, ``plant``, ``[controller]``... are echoed).
    events : DataFrame, optional
        ``events.csv`` rows; collisions are counted from them.
    tol : float
        Relative tolerance of the strict verdicts.
    floor_m : float
        Error level (peak, m; and ``floor_m * sqrt(T)`` for L2) below which nothing is
        measurable.
    discard_s : float, optional
        Start-up time excluded from the error norms and strict verdicts; default: the
        configuration's ``[output] discard_s`` (0 when absent).  ``string_stability.window``
        says which window was used and whether the run started off equilibrium.

    Returns
    -------
    dict
        JSON-serialisable (no NaN: missing values are ``None``).  Sections:

        * ``string_stability`` - the figures above, ``per_vehicle`` rows, ``growth``;
        * ``safety`` - ``min_gap_m`` (and where / when), ``min_ttc_s`` = min over followers and
          samples with closing speed :math:`v_i - v_{i-1} > 0` and gap > 0 of
          gap / closing speed, ``overlap_steps`` (follower samples with gap <= 0, which an
          ideal plant does not report as collisions), ``collisions`` / ``teleports`` /
          ``events_by_kind`` from ``events``;
        * ``comfort`` - ``max_abs_command_mps2`` (followers), ``saturated_time_share`` (share
          of logged instants at which any follower's command was clipped),
          ``rms_jerk_mps3`` (finite differences of ``accel_mps2``);
        * ``energy`` - ``fuel_total_mg`` / ``co2_total_mg`` (trapezoid integral over time,
          summed over vehicles) when those columns exist, else ``None``;
        * ``status`` - passed through from ``config["status"]`` (or ``[run] status``).
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in trajectories.columns]
    if missing:
        raise InputError(f"trajectories miss column(s) {', '.join(missing)}")
    discard_s = resolve_discard(config, discard_s)
    traj = trajectories.sort_values(["vehicle", "time_s"], kind="stable")
    n = int(traj["vehicle"].nunique())
    if n < 2:
        raise InputError(f"the run has {n} vehicle(s); at least 2 are needed", field="vehicle")
    times = traj["time_s"].to_numpy(dtype=float)
    return _assemble(
        _error_norms(traj, discard_s), _safety(traj, events), _comfort(traj), _energy(traj),
        n=n, duration_s=float(times.max() - times.min()), config=config, tol=tol,
        floor_m=floor_m, discard_s=discard_s,
    )


def _assemble(
    norms: pd.DataFrame,
    safety: dict[str, Any],
    comfort: dict[str, Any],
    energy: dict[str, Any],
    *,
    n: int,
    duration_s: float,
    config: dict,
    tol: float,
    floor_m: float,
    discard_s: float,
) -> dict[str, Any]:
    """The metrics dict from the per-follower norms and the safety/comfort/energy parts."""
    span = float(norms["span_s"].max()) if len(norms) else 0.0
    floor_l2 = floor_m * math.sqrt(max(span, 1e-12))
    ratio_l2 = _ratios(norms["l2_error"].to_numpy(), floor_l2)
    ratio_linf = _ratios(norms["peak_abs_error_m"].to_numpy(), floor_m)
    per_vehicle = [
        {
            "vehicle": int(row.vehicle),
            "peak_abs_error_m": _finite(row.peak_abs_error_m),
            "l2_error_m_sqrt_s": _finite(row.l2_error),
            "rms_error_m": _finite(row.rms_error_m),
            "ratio_l2": ratio_l2[k],
            "ratio_linf": ratio_linf[k],
        }
        for k, row in enumerate(norms.itertuples(index=False))
    ]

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
    withheld = _analytic_withheld(config, comfort, safety)
    ana = analytic_growth(config, withheld, tol=tol)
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
    status = config.get("status", _get(config, "run", "status"))
    return {
        "schema": 1,
        "name": config.get("name"),
        "plant": config.get("plant"),
        "protocol": _get(config, "controller", "protocol"),
        "topology": _get(config, "controller", "topology"),
        "leader_profile": _get(config, "leader", "profile"),
        "n_vehicles": n,
        "duration_s": duration_s,
        "status": status,
        "string_stability": {
            "definition": (
                "strict Lp string stability (Ploeg et al. 2014): ||e_i||_p <= ||e_{i-1}||_p "
                "for i=2..N-1, p in {2, inf}; judged as ratio <= 1 + tolerance_rel"
            ),
            "tolerance_rel": tol,
            "error_floor_m": floor_m,
            "discard_s": discard_s,
            "window": {
                "discard_s": discard_s,
                "starts_off_equilibrium": starts_off_equilibrium(config),
                "text": window_text(discard_s, starts_off_equilibrium(config)),
            },
            "per_vehicle": per_vehicle,
            "head_to_tail_ratio_l2": _finite(head_tail("l2_error", floor_l2)),
            "head_to_tail_ratio_linf": _finite(head_tail("peak_abs_error_m", floor_m)),
            "max_pairwise_ratio_l2": max_ratio(ratio_l2),
            "max_pairwise_ratio_linf": max_ratio(ratio_linf),
            "strict_l2": _verdict(ratio_l2, tol),
            "strict_linf": _verdict(ratio_linf, tol),
            "max_peak_abs_error_m": _finite(np.nanmax(peaks)) if np.isfinite(peaks).any() else None,
            "growth": growth,
        },
        "safety": safety,
        "comfort": comfort,
        "energy": energy,
    }


class _Streamed:
    """Running reductions of one run's trajectories, fed one Parquet row group at a time.

    They reproduce :func:`_error_norms`, :func:`_safety`, :func:`_comfort` and
    :func:`_energy` exactly (trapezoid sums carried across row groups), so the metrics of a
    long run need memory for one row group, not for the whole record.
    """

    def __init__(self, n: int, discard_s: float, end_split: float) -> None:
        self.n = n
        self.discard_s = discard_s
        self.end_split = end_split
        self.t_start: float | None = None
        self.t_end = -np.inf
        f = n - 1
        self.peak = np.full(f, -np.inf)
        self.peak_early = np.full(f, -np.inf)
        self.l2sum = np.zeros(f)
        self.first_t = np.full(f, np.nan)
        self.last_t = np.full(f, np.nan)
        self.last_e = np.full(f, np.nan)
        self.min_gap = (np.inf, None, None)
        self.min_ttc = (np.inf, None, None)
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
                             "vehicle; use run_metrics on the DataFrame")

        def wide(col: str) -> np.ndarray:
            return df[col].to_numpy(dtype=float).reshape(-1, n)

        t = df["time_s"].to_numpy(dtype=float)[::n]
        if self.t_start is None:
            self.t_start = float(t[0])
        self.t_end = float(t[-1])
        e = wide("spacing_error_m")[:, 1:]
        gap = wide("gap_m")
        speed = wide("speed_mps")
        # error norms, per follower over samples at t >= t0 with a finite error
        t0 = self.t_start + self.discard_s
        keep = (t >= t0 - 1e-12)[:, None] & np.isfinite(e)
        whole = keep.all(axis=0)
        self._add_whole(t, e, np.flatnonzero(whole))  # the common case, vectorised
        early = t < self.end_split
        if early.any():
            self.peak_early = np.fmax(self.peak_early, np.where(
                keep[early], np.abs(e[early]), -np.inf).max(axis=0))
        for j in np.flatnonzero(keep.any(axis=0) & ~whole):
            tj, ej = t[keep[:, j]], e[keep[:, j], j]
            self.peak[j] = max(self.peak[j], float(np.abs(ej).max()))
            if np.isnan(self.first_t[j]):
                self.first_t[j] = tj[0]
            else:
                tj, ej = np.r_[self.last_t[j], tj], np.r_[self.last_e[j], ej]
            if tj.size > 1:
                self.l2sum[j] += float(scipy.integrate.trapezoid(ej**2, tj))
            self.last_t[j], self.last_e[j] = tj[-1], ej[-1]
        # safety
        g = gap[:, 1:]
        if np.isfinite(g).any():
            low = float(np.nanmin(g))
            rows, cols = np.nonzero(g == low)
            k = np.lexsort((rows, cols))[0]  # ties: lowest vehicle, then earliest time
            cand = (low, int(cols[k] + 1), float(t[rows[k]]))
            best = self.min_gap
            if low < best[0] or (low == best[0] and cand[1:] < best[1:]):
                self.min_gap = cand
        closing = speed[:, 1:] - speed[:, :-1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc = np.where((closing > 0) & (g > 0), g / closing, np.nan)
        if np.isfinite(ttc).any():
            r, c = np.unravel_index(np.nanargmin(ttc), ttc.shape)
            if ttc[r, c] < self.min_ttc[0]:
                self.min_ttc = (float(ttc[r, c]), int(c + 1), float(t[r]))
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

    def _add_whole(self, t: np.ndarray, e: np.ndarray, cols: np.ndarray) -> None:
        """The error-norm sums of the followers ``cols`` whose every sample is kept: the
        per-follower loop of :meth:`add`, for all of them at once."""
        if not cols.size:
            return
        ej = e[:, cols]
        self.peak[cols] = np.maximum(self.peak[cols], np.abs(ej).max(axis=0))
        new = np.isnan(self.first_t[cols])
        self.first_t[cols[new]] = t[0]
        e2 = ej**2
        # trapezoid rule, with the previous row group's last sample where there is one
        total = (np.diff(t)[:, None] * (e2[1:] + e2[:-1]) / 2.0).sum(axis=0)
        carry = (t[0] - self.last_t[cols]) * (self.last_e[cols] ** 2 + e2[0]) / 2.0
        self.l2sum[cols] += total + np.where(new, 0.0, carry)
        self.last_t[cols], self.last_e[cols] = t[-1], ej[-1]

    def norms(self) -> pd.DataFrame:
        rows = []
        for j in range(self.n - 1):
            if np.isnan(self.first_t[j]):
                rows.append((j + 1, np.nan, np.nan, np.nan, 0.0, np.nan))
                continue
            span = float(self.last_t[j] - self.first_t[j])
            l2 = math.sqrt(self.l2sum[j]) if span > 0 else 0.0
            rms = l2 / math.sqrt(span) if span > 0 else float(self.peak[j])
            early = float(self.peak_early[j]) if np.isfinite(self.peak_early[j]) else np.nan
            rows.append((j + 1, float(self.peak[j]), l2, rms, span, early))
        return pd.DataFrame(rows, columns=NORM_COLUMNS)

    def safety(self, events: pd.DataFrame | None) -> dict[str, Any]:
        gap, gv, gt = self.min_gap
        ttc, tv, tt = self.min_ttc
        return {
            "min_gap_m": float(gap) if gv is not None else None,
            "min_gap_vehicle": gv,
            "min_gap_time_s": gt,
            "min_ttc_s": float(ttc) if tv is not None else None,
            "min_ttc_vehicle": tv,
            "min_ttc_time_s": tt,
            "overlap_steps": self.overlaps,
            "first_overlap_time_s": self.first_overlap,
            **_event_counts(events),
        }

    def comfort(self, has_saturated: bool) -> dict[str, Any]:
        return {
            "max_abs_command_mps2": _finite(self.max_cmd) if np.isfinite(self.max_cmd) else None,
            "saturated_time_share": (self.sat_times / self.times
                                     if has_saturated and self.times else None),
            "rms_jerk_mps3": (math.sqrt(self.jerk_sq / self.jerk_n) if self.jerk_n else None),
        }

    def energies(self) -> dict[str, Any]:
        return {"fuel_total_mg": self.energy.get("fuel_mg_per_s"),
                "co2_total_mg": self.energy.get("co2_mg_per_s")}


def run_metrics_from_parquet(
    path: str | Path,
    config: dict,
    events: pd.DataFrame | None = None,
    *,
    tol: float = DEFAULT_TOL,
    floor_m: float = DEFAULT_FLOOR_M,
    discard_s: float | None = None,
) -> dict[str, Any]:
    """:func:`run_metrics` of a ``trajectories.parquet`` written by the runner, read one row
    group at a time (memory for one row group, whatever the run's length).

    The runner writes whole steps of every vehicle per row group, time-major; a file that is
    not laid out so is refused (:class:`~platoon.errors.InputError`): load it and use
    :func:`run_metrics`.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    discard_s = resolve_discard(config, discard_s)
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(Path(path), exc) from None
    names = set(pf.schema_arrow.names)
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise InputError(f"trajectories miss column(s) {', '.join(missing)}", file=str(path))
    n = int(_get(config, "platoon", "size", default=0) or 0)
    if n < 2:
        raise InputError(f"the run has {n} vehicle(s); at least 2 are needed", field="vehicle")
    wanted = [c for c in (*REQUIRED_COLUMNS, "saturated", "fuel_mg_per_s", "co2_mg_per_s")
              if c in names]
    if pf.metadata.num_rows == 0:
        raise InputError("no rows", file=str(path))
    try:  # the record's first and last instants, for the end window
        first = pf.read_row_group(0, columns=["time_s"]).column("time_s")
        last = pf.read_row_group(pf.num_row_groups - 1, columns=["time_s"]).column("time_s")
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(Path(path), exc) from None
    split = _end_split(float(first[0].as_py()), float(last[len(last) - 1].as_py()), discard_s)
    acc = _Streamed(n, discard_s, split)
    for k in range(pf.num_row_groups):
        try:
            group = pf.read_row_group(k, columns=wanted).to_pandas()
        except (OSError, pa.ArrowException) as exc:
            raise _unreadable(Path(path), exc) from None
        acc.add(group)
    if acc.t_start is None:
        raise InputError("no rows", file=str(path))
    return _assemble(
        acc.norms(), acc.safety(events), acc.comfort("saturated" in names), acc.energies(),
        n=n, duration_s=acc.t_end - acc.t_start, config=config, tol=tol, floor_m=floor_m,
        discard_s=discard_s,
    )


def per_vehicle_table(metrics: dict[str, Any]) -> pd.DataFrame:
    """Tidy per-vehicle table (one row per follower) from a :func:`run_metrics` dict."""
    rows = metrics["string_stability"]["per_vehicle"]
    df = pd.DataFrame(rows)
    df.insert(0, "run", metrics.get("name"))
    return df


def summary_row(metrics: dict[str, Any]) -> dict[str, Any]:
    """One flat row of headline figures (the comparison table's columns)."""
    ss = metrics["string_stability"]
    g = ss["growth"]
    growth = g.get("label") or growth_label(g)
    return {
        "protocol": metrics.get("protocol"),
        "topology": metrics.get("topology"),
        "status": metrics.get("status"),
        "head_to_tail_l2": ss["head_to_tail_ratio_l2"],
        "head_to_tail_linf": ss["head_to_tail_ratio_linf"],
        "growth": growth,
        "growth_class": g["class"],
        "max_peak_error_m": ss["max_peak_abs_error_m"],
        "strict_l2": ss["strict_l2"],
        "strict_linf": ss["strict_linf"],
        "min_gap_m": metrics["safety"]["min_gap_m"],
        "min_ttc_s": metrics["safety"]["min_ttc_s"],
        "collisions": metrics["safety"]["collisions"],
        "overlap_steps": metrics["safety"].get("overlap_steps"),
        "max_abs_command_mps2": metrics["comfort"]["max_abs_command_mps2"],
        "saturated_time_share": metrics["comfort"]["saturated_time_share"],
        "rms_jerk_mps3": metrics["comfort"]["rms_jerk_mps3"],
        "fuel_total_mg": metrics["energy"]["fuel_total_mg"],
        "co2_total_mg": metrics["energy"]["co2_total_mg"],
    }


