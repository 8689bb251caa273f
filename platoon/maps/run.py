"""``run_map``: plan, run (or resume) and report a string-stability map.

The map directory is a sweep directory (:mod:`platoon.sweep.store`): ``plan.json`` (with
the map's axes under ``map``), ``runs/<id>/result.json`` per point, ``results.parquet`` —
so a map killed at any moment resumes with the same command, losing nothing and redoing
nothing finished.  Ideal-plant points run in batches (:mod:`platoon.batch`), the others
(SUMO) one per process, locally or on a Dask cluster, through the same machinery.  At the
end ``results.parquet`` gains the map's columns (``map.*``, ``analytic.*``) and the report
is drawn (:mod:`platoon.maps.report`).
"""

from __future__ import annotations

import dataclasses
import io
import json
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.maps import analytic as an
from platoon.maps.axes import Axis
from platoon.maps.plan import MapPlan, plan_map
from platoon.sweep.spec import Sweep
from platoon.sweep.store import RESULTS, RUNS, check_out_dir, read_record

#: The map's own files in its directory.
BOUNDARY = "boundary.json"


@dataclass(frozen=True)
class MapResult:
    """The outcome of :func:`run_map`.

    Attributes
    ----------
    out_dir : the map directory.
    results : ``results.parquet`` (one row per point, the map's columns included).
    counts : status -> points.
    report : ``report.html``, when written.
    wall_time_s : seconds the call took.
    """

    out_dir: Path
    results: pd.DataFrame
    counts: dict
    report: Path | None
    wall_time_s: float

    @property
    def failed(self) -> int:
        from platoon.sweep.store import FAILED_STATUSES

        return sum(self.counts.get(s, 0) for s in FAILED_STATUSES)

    def summary(self) -> str:
        total = sum(self.counts.values())
        parts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts.items()))
        text = f"map {self.out_dir}: {total} points ({parts}); {self.wall_time_s:.1f} s"
        if self.report is not None:
            text += f"\n  report: {self.report}"
        return text


@dataclass(frozen=True)
class _MapSweep(Sweep):
    """The map's sweep: its ``plan.json`` also holds the map (axes, controllers, cells)."""

    meta: dict | None = None

    def plan(self) -> dict:
        out = super().plan()
        out["map"] = self.meta
        return out


def run_map(
    experiment: str | Path,
    x: Axis,
    y: Axis,
    out_dir: str | Path | None = None,
    *,
    controllers: list[str] | None = None,
    overrides: dict | None = None,
    name: str | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    timeout_s: float | None = None,
    retry_failed: bool = False,
    quiet: bool = True,
    batch: bool = True,
    keep_runs: bool = False,
    allow_large: bool = False,
    report: bool = True,
) -> MapResult:
    """Run (or resume) the map of ``experiment`` over ``x`` and ``y``; the Python face of
    ``platoon map``.

    Parameters
    ----------
    experiment : the experiment file.
    x, y : the axes (:func:`platoon.maps.axes.parse_axis`).
    out_dir : the map directory (default ``runs/<name>``).
    controllers : one map per controller (``platoon compare``'s names), or None.
    overrides : ``--set``/``--plant`` as a nested table.
    name : the map's name (default ``<experiment name>-map``).
    workers, scheduler, timeout_s, retry_failed : as for :func:`platoon.run_sweep`.
    quiet : no progress bar and no summary.
    batch : run ideal-plant points in batches (:mod:`platoon.batch`; same figures).
    keep_runs : every point writes its whole run directory (default: its record only).
    allow_large : run points above the resource limits (else they are invalid).
    report : write ``report.html``.
    """
    from platoon.sweep.driver import run_planned

    t0 = time.perf_counter()
    if report:  # the report's imports (scipy.signal, matplotlib: seconds) while points run
        threading.Thread(target=_preload, name="platoon-map-imports", daemon=True).start()
    plan = plan_map(experiment, x, y, controllers=controllers, overrides=overrides,
                    name=name, allow_large=allow_large, batched=batch)
    sweep = _MapSweep(**{f.name: getattr(plan.sweep, f.name)
                         for f in dataclasses.fields(Sweep)}, meta=plan.meta())
    out = (Path(out_dir) if out_dir is not None else Path("runs") / plan.name).absolute()
    check_out_dir(out, sweep)
    run_planned(sweep, out, workers=workers, scheduler=scheduler, timeout_s=timeout_s,
                retry_failed=retry_failed, quiet=quiet, report=False, batch=batch,
                keep_runs=keep_runs, experiments=plan.experiments, invalid=plan.invalid,
                desc="map")
    frame = finish_map(out, plan)
    html = None
    if report:
        from platoon.maps.report import write_map_report

        html = write_map_report(out)
    result = MapResult(out, frame, dict(Counter(frame["status"])), html,
                       time.perf_counter() - t0)
    if not quiet:
        print(result.summary())
    return result


def _preload() -> None:
    import importlib

    for name in ("platoon.analysis.frequency", "matplotlib.figure", "matplotlib.colors",
                 "matplotlib.backends.backend_agg", "platoon.maps.report"):
        try:
            importlib.import_module(name)
        except ImportError:  # pragma: no cover - the report will say
            pass


def point_record(out: Path, run_id: str) -> dict | None:
    """A finished point's full run record (``metrics.json`` layout), or None."""
    rec = read_record(out / RUNS / run_id)
    if rec is None:
        return None
    if isinstance(rec.get("record"), dict):
        return rec["record"]
    try:
        return json.loads((out / RUNS / run_id / rd.METRICS).read_text())
    except (OSError, ValueError):
        return None


def finish_map(out: Path, plan: MapPlan) -> pd.DataFrame:
    """Add the map's columns to ``results.parquet`` and write the analytic boundary.

    Columns: ``map.controller``, ``map.x_index``, ``map.y_index``, ``map.x``, ``map.y``;
    ``analytic.withheld`` (why no analytic model, ``; ``-joined), ``analytic.sup_gamma``,
    ``analytic.string_stable`` (:func:`platoon.maps.analytic.verdict`), ``map.agree``
    (the empirical strict L2 verdict equals the analytic one; None where either is
    missing).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    frame = pd.read_parquet(out / RESULTS).set_index("run_id", drop=False)
    rows = []
    for p in plan.points:
        rec = point_record(out, p.run_id) if p.experiment is not None else None
        withheld, sup, loop = None, None, None
        if p.experiment is not None:
            reasons = None
            if rec is not None:
                reasons = rec.get("string_stability", {}).get("growth", {}).get(
                    "analytic_withheld")
            if reasons is None:
                reasons = an.config_withheld(p.experiment)
            withheld = "; ".join(reasons)
            if not reasons:
                sup = an.sup_gamma(p.experiment)
                loop = an.internally_stable(p.experiment)
        rows.append({"run_id": p.run_id, "map.controller": p.controller or "",
                     "map.x_index": p.ix, "map.y_index": p.iy,
                     "map.x": _cell(p.x), "map.y": _cell(p.y), "analytic.withheld": withheld,
                     "analytic.sup_gamma": sup, "analytic.internally_stable": loop,
                     "analytic.string_stable": an.verdict(sup, loop)})
    extra = pd.DataFrame(rows).set_index("run_id")
    frame = frame.drop(columns=[c for c in extra.columns if c in frame.columns])
    frame = frame.join(extra, how="left")
    emp = frame.get("metrics.string_stability.strict_l2")
    ana = frame["analytic.string_stable"]
    agree = [None if (e is None or pd.isna(e) or a is None or pd.isna(a)) else bool(e) == bool(a)
             for e, a in zip(emp if emp is not None else [None] * len(frame), ana, strict=True)]
    frame["map.agree"] = pd.array(agree, dtype="boolean")
    frame["analytic.string_stable"] = pd.array(list(ana), dtype="boolean")
    frame["analytic.internally_stable"] = pd.array(list(frame["analytic.internally_stable"]),
                                                   dtype="boolean")
    frame["analytic.withheld"] = frame["analytic.withheld"].astype("string")
    for col in ("map.x", "map.y", "map.controller"):
        frame[col] = frame[col].astype("string") if frame[col].map(type).eq(str).any() \
            else frame[col]
    frame = frame.reset_index(drop=True).sort_values("index", kind="stable")
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), buf)
    rd.atomic_write_bytes(out / RESULTS, buf.getvalue())
    rd.write_json(out / BOUNDARY, boundaries(plan, frame))
    return frame.reset_index(drop=True)


def _cell(v: Any) -> Any:
    return v if isinstance(v, (int, float, str)) and not isinstance(v, bool) else str(v)


def boundaries(plan: MapPlan, frame: pd.DataFrame) -> dict:
    """Per controller: the analytic boundary's points (:func:`platoon.maps.analytic.
    boundary`), or why there is none."""
    out: dict = {}
    x, y = plan.x, plan.y
    by_id = frame.set_index("run_id")
    xs, ys = np.asarray(x.positions(), float), np.asarray(y.positions(), float)
    wx = np.log(xs) if x.log else xs
    wy = np.log(ys) if y.log else ys
    for c in plan.controllers:
        key = c or ""
        points = [p for p in plan.points if p.controller == c]
        if not (x.numeric and y.numeric):
            out[key] = {"points": [], "why": "an axis is not numeric"}
            continue
        grid = [[None] * len(x.values) for _ in y.values]
        cells: dict[tuple[int, int], Any] = {}
        for p in points:
            if p.experiment is None:
                continue
            cells[(p.ix, p.iy)] = p.experiment
            v = by_id.loc[p.run_id, "analytic.string_stable"]
            grid[p.iy][p.ix] = None if pd.isna(v) else bool(v)
        if not any(v is not None for row in grid for v in row):
            why = sorted({str(by_id.loc[p.run_id, "analytic.withheld"]) for p in points
                          if p.experiment is not None} - {"", "<NA>"})
            out[key] = {"points": [], "why": "; ".join(why) or "no valid point"}
            continue

        def stable_at(xv: float, yv: float, cells=cells) -> bool | None:
            ix = int(np.argmin(np.abs(wx - (np.log(xv) if x.log else xv))))
            iy = int(np.argmin(np.abs(wy - (np.log(yv) if y.log else yv))))
            exp = cells.get((ix, iy))
            if exp is None or an.config_withheld(exp):
                return None
            values = {**{k: float(xv) for k in x.keys}, **{k: float(yv) for k in y.keys}}
            at = an.with_values(exp, values)
            return an.verdict(an.sup_gamma(at), an.internally_stable(at))

        pts = an.boundary(xs, ys, stable_at, grid, x.log, y.log)
        out[key] = {"points": [list(p) for p in pts], "why": None}
    return out
