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
:math:`\Gamma_i = E_i / E_{i-1}` (see :mod:`platoon.frequency`).  :func:`run_metrics` measures the
norms on the logged record (after an optional start-up ``discard_s``) and judges every pairwise
ratio against :math:`1 + \text{tol}` (default ``tol = 1e-3``, relative).

Strictness is not the whole story, so the *growth class* of the peak error along the index is
reported too.  Two facts of the paper's case studies (Hansson & Tegling, Sec. V) that this tool
must show whichever protocol they favour:

* the compositional / serial LTI law :math:`u = -L_2(v + L_1 x) - L_1 v` with
  :math:`L_1 = L_2 = L_{\mathrm{path}}` on a directed path is **not** strictly string stable:
  :math:`E_i = i s^2 (s+1)^{-(i+1)} X_0`, so the pairwise ratio is :math:`\approx i/(i-1)` (that
  is :math:`(k+1)/k` from vehicle :math:`k` to :math:`k+1`) at low frequency and a leader's slow
  motion accumulates *linearly* (class ``polynomial``, exponent about 1; a speed step gives
  peaks growing like :math:`\sqrt{i}`);
* the conventional law :math:`u = -L v - L x` with unit gains has
  :math:`\Gamma = (s+1)/(s^2+s+1)`, :math:`\sup_\omega |\Gamma| \approx 1.468`: errors grow
  *geometrically* (class ``geometric``).

Growth classification rule (:func:`classify_growth`)
-----------------------------------------------------
With peaks :math:`p_i = \|e_i\|_\infty`, :math:`i = 1..M` (:math:`M = N-1` followers):

1. all :math:`p_i \le` ``floor_m`` (no measurable error): ``bounded``;
2. :math:`M = 1`: ``indeterminate``; :math:`M = 2`: ``bounded`` if
   :math:`p_2 \le (1+\text{tol})\,p_1`, else ``indeterminate``;
3. robust Theil-Sen slopes of :math:`\log p_i` against :math:`\log i` (power law, exponent
   :math:`b`) and against :math:`i` (exponential, :math:`\log r`), each with the median
   intercept; the last half of the string (at least 3 vehicles) is fitted on its own too;
4. ``bounded`` if :math:`b \le 0.1` over the whole string or over its last half (growth has
   stopped or never started: slower than :math:`i^{0.1}`);
5. otherwise ``geometric`` (ratio :math:`r` per vehicle) when the exponential line leaves the
   smaller sum of squared log residuals, else ``polynomial`` (exponent :math:`b`).

The threshold of step 4 is a detection limit: slow growth over a short platoon reads as
``bounded`` (a geometric ratio below about 1.04 per vehicle over five followers, 1.03 over
four); the head-to-tail ratio and the strict verdicts still show it.

A power law is straight on log-log axes and concave on semilog axes; a geometric sequence is
the reverse, so the residual comparison separates them even over a handful of vehicles, and the
Theil-Sen lines keep one atypical vehicle (often vehicle 1, driven by the leader directly) from
deciding the class.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.integrate
import scipy.stats

from platoon import rundir as rd
from platoon.errors import InputError
from platoon.rundir import EVENT_COLUMNS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

#: Columns every ``trajectories.parquet`` must have (the data contract, less ``saturated``,
#: which older or external runs may lack).
REQUIRED_COLUMNS = rd.COLUMNS[:-1]
#: Files a run directory must hold.
RUN_FILES = (rd.CONFIG, rd.TRAJECTORIES)

#: Default relative tolerance of the strict string-stability verdicts.
DEFAULT_TOL = 1e-3
#: Errors (peak, in m; RMS-equivalent for L2) below this are "no measurable error".
DEFAULT_FLOOR_M = 1e-6
#: Power-law exponent at or below which the peak error counts as not growing.
BOUNDED_EXPONENT = 0.1
#: Share of the (kept) record at its end in which a follower's error still growing marks the
#: follower as not settled: its peak there exceeds its peak before by more than
#: :data:`GROWING_AT_END_REL` (a disturbance still travelling down the platoon). Half the
#: record: a periodic excitation needs a window of at least one period.
END_WINDOW_FRACTION = 0.5
GROWING_AT_END_REL = 0.05

#: Fewest followers from which the empirical growth class is claimed (below: indeterminate).
MIN_FOLLOWERS_TO_CLASSIFY = 4
#: A tail peak this far (relative) below the largest one: the peaks rise and fall again
#: within the platoon (a hump), so its followers cannot tell growth from a decaying hump.
HUMP_REL = 0.01
#: Followers behind the largest peak needed to call a string that grew and then stopped
#: ``bounded`` (fewer: a hump the platoon is too short to see the end of).
MIN_FOLLOWERS_BEHIND_PEAK = 3

GROWTH_RULE = (
    "peaks p_i=max|e_i|, i=1..M; all p_i<=floor: bounded; M=1: indeterminate; M=2: bounded if "
    "p_2<=(1+tol)p_1 else indeterminate; Theil-Sen slopes of log p vs log i (exponent b) and "
    f"vs i (log ratio); bounded if b<={BOUNDED_EXPONENT} over all vehicles or over the last "
    "half; else geometric if the semilog line has the smaller squared log residuals, else "
    "polynomial"
)


@dataclass(frozen=True)
class Run:
    """One run directory, loaded.

    Attributes
    ----------
    path : Path
    config : dict
        Parsed ``config.toml``.
    events : DataFrame
        ``events.csv`` (columns :data:`EVENT_COLUMNS`; empty if the file is absent).
    metrics : dict or None
        ``metrics.json`` if present.
    trajectories : DataFrame
        ``trajectories.parquet``, sorted by ``vehicle`` then ``time_s``; read on first use
        (its schema and vehicles are checked by :func:`load_run`), so that what needs only
        part of a long run (reports: :func:`read_steps`) does not hold all of it in memory.
    """

    path: Path
    config: dict
    events: pd.DataFrame
    metrics: dict | None

    @property
    def label(self) -> str:
        """The experiment ``name`` from the config, else the directory name."""
        return str(self.config.get("name") or self.path.name)

    @property
    def trajectories_path(self) -> Path:
        return self.path / rd.TRAJECTORIES

    @cached_property
    def trajectories(self) -> pd.DataFrame:
        return _read_trajectories(self.trajectories_path)


def _unreadable(path: Path, exc: Exception) -> InputError:
    return InputError(
        f"cannot read Parquet ({type(exc).__name__}: {exc}); the file is truncated or "
        "corrupt: rerun the experiment",
        file=str(path),
    )


def _check_columns(path: Path, names: Iterable[str]) -> None:
    missing = [c for c in REQUIRED_COLUMNS if c not in set(names)]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)}; required: {', '.join(REQUIRED_COLUMNS)}",
            file=str(path),
        )


def _check_vehicles(path: Path, n: int) -> None:
    if n < 2:
        raise InputError(
            f"the run has {n} vehicle(s); string-stability analysis needs at least 2 "
            "(a leader and a follower)",
            file=str(path),
            field="vehicle",
        )


def _check_trajectories(path: Path) -> None:
    """What :func:`_read_trajectories` refuses, from the footer and the vehicle column only."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(path)
        names = pf.schema_arrow.names
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(path, exc) from None
    _check_columns(path, names)
    seen: set[int] = set()
    try:  # one row group at a time: a long run's vehicle column is large
        for g in range(pf.num_row_groups):
            column = pf.read_row_group(g, columns=["vehicle"]).column("vehicle")
            seen.update(pc.unique(column).to_pylist())
            if len(seen) >= 2:
                break
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(path, exc) from None
    _check_vehicles(path, len(seen))


def _read_trajectories(path: Path) -> pd.DataFrame:
    try:
        traj = pd.read_parquet(path)
    except Exception as exc:
        raise _unreadable(path, exc) from None
    _check_columns(path, traj.columns)
    _check_vehicles(path, traj["vehicle"].nunique())
    traj = traj.astype({"vehicle": "int64"})
    return traj.sort_values(["vehicle", "time_s"], kind="stable").reset_index(drop=True)


def read_steps(
    path: str | Path,
    n: int,
    columns: Sequence[str],
    *,
    every: int = 1,
    vehicles: Sequence[int] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """Time-major float arrays of ``columns`` from a ``trajectories.parquet``, streamed.

    Reads one row group at a time and keeps every ``every``-th step (counting from the
    first) and, if given, only the ``vehicles``: memory for the result and one row group.

    Parameters
    ----------
    path : trajectories.parquet laid out as the runner writes it (whole steps of the
        vehicles ``0..n-1`` in order, time-major).
    n : number of vehicles.
    columns : float columns to read.
    every : step decimation (>= 1).
    vehicles : vehicle indices to keep (default all).

    Returns
    -------
    (time_s, arrays) or None
        ``time_s`` of shape ``(T,)`` and, per column, an array of shape ``(T, k)`` (``k`` =
        ``n`` or ``len(vehicles)``); None when the file is not laid out so (then load
        :attr:`Run.trajectories`).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        pf = pq.ParquetFile(path)
        times: list[np.ndarray] = []
        parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
        order = np.arange(n)
        done = 0  # steps in the row groups before this one
        for g in range(pf.num_row_groups):
            tab = pf.read_row_group(g, columns=["time_s", "vehicle", *columns])
            veh = tab.column("vehicle").to_numpy()
            if n < 1 or veh.size % n or not (veh.reshape(-1, n) == order).all():
                return None
            steps = veh.size // n
            keep = slice((-done) % every, steps, every)
            done += steps
            # copies: a view would keep the whole row group's buffer alive
            times.append(tab.column("time_s").to_numpy().reshape(-1, n)[keep, 0].copy())
            for c in columns:
                arr = tab.column(c).to_numpy().reshape(-1, n)[keep]
                parts[c].append(np.array(arr if vehicles is None else arr[:, vehicles],
                                         dtype=float))
    except (OSError, pa.ArrowException) as exc:
        raise _unreadable(path, exc) from None
    if not times:
        return None
    return np.concatenate(times), {c: np.concatenate(v) for c, v in parts.items()}


def _read_events(path: Path) -> pd.DataFrame:
    if not path.exists():
        return pd.DataFrame({c: pd.Series(dtype=object) for c in EVENT_COLUMNS})
    try:
        events = pd.read_csv(path, dtype={"vehicle": str, "other": str, "detail": str})
    except pd.errors.EmptyDataError:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in EVENT_COLUMNS})
    except Exception as exc:
        raise InputError(f"cannot read CSV ({exc})", file=str(path)) from None
    missing = [c for c in EVENT_COLUMNS if c not in events.columns]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)}; required: {', '.join(EVENT_COLUMNS)}",
            file=str(path),
        )
    return events


def load_run(run_dir: str | Path) -> Run:
    """Load a run directory.

    Parameters
    ----------
    run_dir : str or Path
        Directory with ``config.toml`` and ``trajectories.parquet`` (``events.csv`` and
        ``metrics.json`` optional).

    Returns
    -------
    Run

    Raises
    ------
    InputError
        Not a directory, a required file missing, unreadable TOML / Parquet / CSV / JSON,
        missing trajectory columns, or fewer than two vehicles.
    """
    path = Path(run_dir)
    if not path.is_dir():
        raise InputError("not a directory (expected a run directory)", file=str(path))
    missing = [f for f in RUN_FILES if not (path / f).is_file()]
    if missing:
        raise InputError(
            f"not a run directory: missing {', '.join(missing)} "
            f"(a run holds {', '.join(RUN_FILES)}, events.csv, metrics.json)",
            file=str(path),
        )
    try:
        config = tomllib.loads((path / "config.toml").read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"invalid TOML ({exc})", file=str(path / "config.toml")) from None
    _check_trajectories(path / rd.TRAJECTORIES)
    events = _read_events(path / "events.csv")
    metrics = None
    if (path / "metrics.json").is_file():
        try:
            metrics = json.loads((path / "metrics.json").read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(f"invalid JSON ({exc})", file=str(path / "metrics.json")) from None
    return Run(path, config, events, metrics)


def _finite(x: float | None) -> float | None:
    """JSON-safe float: NaN / inf become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Robust line through (x, y): slope, median intercept, sum of squared residuals."""
    slope = float(scipy.stats.theilslopes(y, x).slope)
    intercept = float(np.median(y - slope * x))
    return slope, intercept, float(np.sum((y - intercept - slope * x) ** 2))


def classify_growth(
    peaks: np.ndarray, *, tol: float = DEFAULT_TOL, floor_m: float = DEFAULT_FLOOR_M
) -> dict[str, Any]:
    """Growth class of the peak spacing error along the platoon.

    Parameters
    ----------
    peaks : array_like
        :math:`p_i = \\max_t |e_i(t)|` for followers ``i = 1..M`` in order.
    tol : float
        Relative tolerance (used for M < 3).
    floor_m : float
        Peaks below this are clipped to it (no measurable error).

    Returns
    -------
    dict
        ``class`` (``bounded`` / ``polynomial`` / ``geometric`` / ``indeterminate``),
        ``exponent`` (log-log slope), ``ratio_per_vehicle`` (exp of the semilog slope),
        ``rss_power``, ``rss_geometric``, ``exponent_tail``, ``rule``.  The rule is in the
        module docstring.
    """
    p = np.asarray(peaks, dtype=float)
    p = p[np.isfinite(p)]
    out: dict[str, Any] = {
        "class": "indeterminate",
        "exponent": None,
        "ratio_per_vehicle": None,
        "exponent_tail": None,
        "rss_power": None,
        "rss_geometric": None,
        "rule": GROWTH_RULE,
    }
    m = p.size
    if m == 0:
        return out
    if np.all(p <= floor_m):
        out["class"] = "bounded"
        return out
    if m < 3:
        out["class"] = "bounded" if m == 2 and p[1] <= (1 + tol) * p[0] else "indeterminate"
        if m == 2:
            out["ratio_per_vehicle"] = _finite(max(p[1], floor_m) / max(p[0], floor_m))
        return out
    i = np.arange(1, m + 1, dtype=float)
    y = np.log(np.maximum(p, floor_m))
    b, _, rss_pow = _theil_sen(np.log(i), y)
    c, _, rss_geo = _theil_sen(i, y)
    tail = slice(max(0, m - max(3, (m + 1) // 2)), m)
    b_tail = _theil_sen(np.log(i[tail]), y[tail])[0]
    out.update(
        exponent=_finite(b),
        ratio_per_vehicle=_finite(math.exp(c)),
        exponent_tail=_finite(b_tail),
        rss_power=_finite(rss_pow),
        rss_geometric=_finite(rss_geo),
    )
    if b <= BOUNDED_EXPONENT or b_tail <= BOUNDED_EXPONENT:
        out["class"] = "bounded"
    elif rss_geo < rss_pow:
        out["class"] = "geometric"
    else:
        out["class"] = "polynomial"
    return out


def undecided_reason(peaks: np.ndarray, growth: dict[str, Any], *,
                     tol: float = DEFAULT_TOL, floor_m: float = DEFAULT_FLOOR_M) -> str | None:
    """Why the followers' peaks cannot decide the empirical growth class (None: they can).

    ``bounded`` after growth (the whole string's exponent above :data:`BOUNDED_EXPONENT`,
    the tail flat) needs :data:`MIN_FOLLOWERS_BEHIND_PEAK` followers behind the largest
    peak.  A growing class (``polynomial``, ``geometric``) is claimed only from at least
    :data:`MIN_FOLLOWERS_TO_CLASSIFY` followers, when the largest peak is the tail's (a peak
    at follower k that falls behind it by more than :data:`HUMP_REL` is a hump the platoon
    is too short to see the end of) and when leaving out the first or the last follower
    leaves the class unchanged.
    """
    p = np.asarray(peaks, dtype=float)
    p = p[np.isfinite(p)]
    m = p.size
    cls = growth.get("class")
    if cls == "bounded" and m >= 3 and (growth.get("exponent") or 0.0) > BOUNDED_EXPONENT:
        # bounded because the tail stopped growing: it takes a few followers to show that
        k = int(np.argmax(p))
        behind = m - 1 - k
        if behind < MIN_FOLLOWERS_BEHIND_PEAK:
            return (f"the peaks grow up to follower {k + 1} and only {behind} follower(s) "
                    f"behind it show the growth stopping: {m} followers cannot tell")
        return None
    if cls not in ("polynomial", "geometric"):
        return None
    if m < MIN_FOLLOWERS_TO_CLASSIFY:
        return f"only {m} followers (at least {MIN_FOLLOWERS_TO_CLASSIFY} decide a growth class)"
    k = int(np.argmax(p))
    if k < m - 1 and p[-1] < (1 - HUMP_REL) * p[k]:
        return (f"the peaks rise to follower {k + 1} and fall behind it: growth or a hump "
                f"that decays further down, {m} followers cannot tell")
    for part, name in ((p[:-1], "last"), (p[1:], "first")):
        other = classify_growth(part, tol=tol, floor_m=floor_m)["class"]
        if other != cls:
            return (f"{m} followers: leaving out the {name} one changes the class to "
                    f"{other}")
    return None


def analytic_growth(config: dict, withheld: list[str], *, tol: float = DEFAULT_TOL
                    ) -> dict[str, Any] | None:
    """Growth class from the analytic string transfer functions, when they are the loop's.

    The amplitudes :math:`a_i` of :func:`platoon.frequency.analytic_error_amplitudes` are
    classified (:func:`classify_growth`) on a string of
    :data:`platoon.frequency.ANALYTIC_GROWTH_FOLLOWERS` followers, the same law made longer:
    what the law does down the string, not what a short platoon happens to show.

    Returns
    -------
    dict or None
        ``class``, ``exponent``, ``ratio_per_vehicle``, ``peak_follower`` (where the long
        string's amplitudes peak), ``followers`` (of the long string), ``amplitudes`` (for
        the platoon's own followers, relative to the first), ``basis``; None when
        ``withheld`` is not empty or the configuration has no analytic model.
    """
    from platoon import frequency as fq

    n = config.get("platoon", {}).get("size")
    if withheld or not isinstance(n, int) or n < 3:
        return None
    longest = max(fq.ANALYTIC_GROWTH_FOLLOWERS, n - 1)
    if _get(config, "controller", "topology") == "custom":
        longest = n - 1  # explicit edges describe this platoon only: no longer string
    try:
        got = fq.analytic_error_amplitudes(config, longest)
    except (InputError, np.linalg.LinAlgError):
        return None
    if got is None:
        return None
    amp, basis = got
    fit = classify_growth(amp, tol=tol, floor_m=1e-12)
    return {
        "class": fit["class"],
        "exponent": fit["exponent"],
        "ratio_per_vehicle": fit["ratio_per_vehicle"],
        "peak_follower": int(np.nanargmax(np.where(np.isfinite(amp), amp, -np.inf))) + 1,
        "followers": int(longest),
        "amplitudes": [_finite(a) for a in amp[: n - 1]],
        "basis": basis,
    }


def growth_label(growth: dict[str, Any]) -> str:
    """The growth verdict in words: class, its figure, what it rests on."""
    cls = growth["class"]
    detail = ""
    if cls == "polynomial" and growth.get("exponent") is not None:
        detail = f"exponent {growth['exponent']:.2f}"
    elif cls == "geometric" and growth.get("ratio_per_vehicle") is not None:
        detail = f"x{growth['ratio_per_vehicle']:.3f} per vehicle"
    ana = growth.get("analytic")
    emp = growth.get("empirical") or {}
    if ana is not None:
        where = f"analytic, peak at follower {ana['peak_follower']}"
        e_cls = emp.get("class")
        e_fig = ""
        if e_cls == "polynomial" and emp.get("exponent") is not None:
            e_fig = f", exponent {emp['exponent']:.2f}"
        elif e_cls == "geometric" and emp.get("ratio_per_vehicle") is not None:
            e_fig = f", x{emp['ratio_per_vehicle']:.3f} per vehicle"
        where += f"; empirical over {growth.get('followers')} followers: {e_cls}{e_fig}"
    else:
        where = f"empirical, {growth.get('followers')} followers"
        if growth.get("undecided_reason"):
            where += f": {growth['undecided_reason']}"
    return f"{cls} ({detail + '; ' if detail else ''}{where})"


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
    """:func:`platoon.frequency.analytic_withheld` with what the run itself showed."""
    from platoon.frequency import analytic_withheld

    kinds = safety.get("events_by_kind") or {}
    return analytic_withheld(config, saturated_time_share=comfort.get("saturated_time_share"),
                             cut_ins=int(kinds.get("cut-in", 0)))


def _get(config: dict, *keys: str, default: Any = None) -> Any:
    node: Any = config
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            return default
        node = node[k]
    return node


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


#: Event kinds that say why a run ended early, per status.
_ENDING_EVENTS = {
    "collision": ("collision",),
    "arrived": ("arrival",),
    "member-lost": ("teleport", "member-lost"),
    "diverged": ("diverged",),  # issue 14: the law's states or commands ran away
}


def run_outcome(metrics: dict[str, Any], config: dict, events: pd.DataFrame | None = None
                ) -> dict[str, Any]:
    """What ended the run and when, said before any string-stability verdict.

    Parameters
    ----------
    metrics : dict
        The run's metrics (``status`` and the recorded ``duration_s``).
    config : dict
        The run's ``config.toml`` (the planned ``duration_s`` and ``step_s``).
    events : DataFrame, optional
        ``events.csv``; the first event of the kind that ended the run gives its time and
        who was involved.

    Returns
    -------
    dict
        ``status``, ``ended_s`` (time since control start), ``horizon_s`` (planned),
        ``complete`` (the whole horizon was simulated with status ``ok``), ``reason``
        (collision, arrival, teleport, member lost, truncated horizon, diverged, ...) and
        ``text``, one sentence.
    """
    status = str(metrics.get("status") or "ok")
    horizon = config.get("duration_s")
    step = float(config.get("step_s") or 0.0)
    every = int(_get(config, "output", "log_every") or 1)
    ended = float(metrics.get("duration_s") or 0.0) + step * every  # last logged step + 1
    who = ""
    kind = None
    if events is not None and len(events) and status in _ENDING_EVENTS:
        hit = events[events["kind"].isin(_ENDING_EVENTS[status])]
        if len(hit):
            first = hit.iloc[0]
            ended = float(first["time_s"])
            kind = str(first["kind"])
            other = first.get("other")
            other = "" if other is None or (isinstance(other, float) and math.isnan(other)) \
                else str(other)
            who = str(first["vehicle"]) + (f" and {other}" if other else "")
    if horizon is not None:
        ended = min(ended, float(horizon))
    complete = status == "ok" and (horizon is None or ended >= float(horizon) - step / 2)
    of = f" of the {float(horizon):.4g} s horizon" if horizon is not None else ""
    if complete:
        reason = "horizon"
        text = (f"Ran the whole {float(horizon):.4g} s horizon." if horizon is not None
                else "Ran to the end.")
    elif status == "ok":
        reason = "truncated horizon"
        text = f"Stopped at {ended:.4g} s{of} (truncated horizon)."
    else:
        reason = {"arrival": "arrival", "teleport": "teleport", "collision": "collision",
                  "member-lost": "member lost"}.get(kind or "", status)
        what = {
            "collision": f"collision ({who})" if who else "collision",
            "arrival": f"{who} arrived at the end of its route" if who else "arrival",
            "teleport": f"SUMO teleported {who}" if who else "teleport",
            "member lost": f"{who} left the simulation (member lost)" if who else "member lost",
            "diverged": (f"the law diverged ({who}: {first['detail']})" if who
                         else "the law diverged"),
        }.get(reason, f"status {status}")
        text = f"Ended at {ended:.4g} s{of}: {what}."
    return {"status": status, "ended_s": ended,
            "horizon_s": None if horizon is None else float(horizon), "complete": complete,
            "reason": reason, "text": text}
