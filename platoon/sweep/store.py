"""The sweep directory: plan, lock, run records and the results table.

Layout: ``DIR/plan.json``, ``DIR/sweep.toml``, ``DIR/.sweep.lock``, ``DIR/results.parquet``
and one run directory ``DIR/runs/<run-id>/`` per finished run (a normal run directory plus
``result.json``, ``stdout.log`` and ``stderr.log``).

Resume protocol
---------------
``DIR/plan.json`` (the resolved runs and their fingerprint) is written first, then
``DIR/sweep.toml`` (the file as given).  A run writes into ``runs/.attempt-<id>-<token>/``;
when the child has ended, the driver writes ``result.json`` into that directory and renames it
to ``runs/<id>/`` (an older ``runs/<id>/`` is first renamed to ``runs/.trash-...``).  A run is
finished exactly when ``runs/<id>/result.json`` exists.  ``results.parquet`` is rebuilt from the
records atomically (during the sweep and at its end), so killing the driver at any moment loses
nothing that was finished.  A rerun refuses a directory holding a different plan, removes stale
attempt/trash directories and half-written run directories, skips finished runs and redoes the
missing ones (and, with ``--retry-failed``, those whose status is ``failed``, ``timeout`` or
``crashed``).
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import uuid
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from platoon import rundir as rd
from platoon.errors import InputError
from platoon.sweep.spec import Sweep, canonical_json

if TYPE_CHECKING:
    import pandas as pd

PLAN = "plan.json"
SWEEP_FILE = "sweep.toml"
RESULTS = "results.parquet"
RESULT = "result.json"
RUNS = "runs"
LOCK = ".sweep.lock"
STDOUT_LOG = "stdout.log"
STDERR_LOG = "stderr.log"
#: The child's temporary directory inside its attempt directory (removed with it).
CHILD_TMP = ".tmp"
#: Statuses of runs the machinery could not finish; ``--retry-failed`` redoes these.
FAILED_STATUSES = ("failed", "timeout", "crashed")
#: Columns that differ between identical sweeps (wall-clock times).
WALL_TIME_COLUMNS = ("wall_time_s", "metrics.wall_time_s")
ATTEMPT_PREFIX = ".attempt-"
TRASH_PREFIX = ".trash-"


def check_out_dir(out: Path, sweep: Sweep) -> None:
    """Refuse a directory that is not this sweep's (nothing is changed)."""
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", file=str(out))
    plan_file = out / PLAN
    if plan_file.is_file():
        try:
            plan = json.loads(plan_file.read_text())
        except ValueError:
            raise InputError(f"{PLAN} is unreadable; this is not a sweep directory I can resume",
                             file=str(out)) from None
        if plan.get("fingerprint") != sweep.fingerprint:
            old = {r["run_id"] for r in plan.get("runs", [])}
            new = {r.run_id for r in sweep.runs}
            detail = (f"{len(old)} planned runs there, {len(new)} in {sweep.file}"
                      if old != new else "same run ids, different experiments")
            raise InputError(
                f"holds a different sweep ({plan.get('sweep_file')!r}; {detail}); use another "
                "--out or remove the directory (nothing was changed)", file=str(out))
        return
    if out.exists():
        junk = [p.name for p in out.iterdir()
                if not (p.name == SWEEP_FILE or p.name.startswith("."))]
        if junk:
            raise InputError(
                f"exists, is not empty and holds no {PLAN} (not a sweep directory); use another "
                "--out (nothing was changed)", file=str(out))


def lock_dir(out: Path) -> IO[str]:
    """Hold ``DIR/.sweep.lock`` (released by the kernel when this process ends, however):
    a second driver on the same directory is refused."""
    out.mkdir(parents=True, exist_ok=True)
    fh = open(out / LOCK, "a+")  # held until the sweep ends
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return fh
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise InputError("another 'platoon sweep' is running in this directory; wait for it "
                         "or stop it first", file=str(out)) from None
    return fh


def start_dir(out: Path, sweep: Sweep) -> None:
    """Write the plan and the sweep file when missing; remove what an interrupted session
    left (attempt and trash directories, temporary files)."""
    (out / RUNS).mkdir(exist_ok=True)
    if not (out / PLAN).is_file():
        rd.write_json(out / PLAN, sweep.plan())
    if not (out / SWEEP_FILE).is_file():
        rd.atomic_write_text(out / SWEEP_FILE, sweep.text)
    for p in (out / RUNS).iterdir():
        if p.name.startswith((ATTEMPT_PREFIX, TRASH_PREFIX)):
            shutil.rmtree(p, ignore_errors=True)
    for p in out.glob(".*.tmp"):
        p.unlink(missing_ok=True)


def read_record(run_dir: Path) -> dict | None:
    """The complete record of a finished run, or None (missing or unreadable)."""
    try:
        rec = json.loads((Path(run_dir) / RESULT).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and "status" in rec else None


def finish_run(out: Path, record: dict, attempt: Path) -> None:
    """Write the record into the attempt directory and rename it to ``runs/<id>``."""
    final = out / RUNS / record["run_id"]
    attempt.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(attempt / CHILD_TMP, ignore_errors=True)  # a killed child's leftovers
    rd.write_json(attempt / RESULT, record)
    if final.exists():
        trash = out / RUNS / f"{TRASH_PREFIX}{record['run_id']}-{uuid.uuid4().hex[:8]}"
        os.rename(final, trash)
        os.rename(attempt, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.rename(attempt, final)


def _cell(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return canonical_json(value)
    return value


def results_frame(sweep_dir: str | Path, plan: dict | None = None,
                  records: dict | None = None) -> pd.DataFrame:
    """One row per finished run of a sweep directory, read from the run records.

    Parameters
    ----------
    sweep_dir : the sweep directory.
    plan : its ``plan.json`` (read when omitted).
    records : run id -> record, when the caller holds them (read from the run directories
        when omitted).

    Returns
    -------
    pandas.DataFrame
        ``run_id``, ``index``, one column per swept field, ``repetition``, ``seed``,
        ``status``, ``error``, ``stderr_tail``, ``returncode``, ``wall_time_s`` and the
        run's scalar metrics as ``metrics.<dotted key>``; ordered by ``index``.
    """
    import pandas as pd

    sweep_dir = Path(sweep_dir)
    if plan is None:
        plan = json.loads((sweep_dir / PLAN).read_text())
    fields = [f for f in plan["fields"] if f != "seed"]  # a swept seed is the seed column
    rows = []
    for run in plan["runs"]:
        if records is not None:
            rec = records.get(run["run_id"])
        else:
            rec = read_record(sweep_dir / RUNS / run["run_id"])
        if rec is None:
            continue
        row = {"run_id": run["run_id"], "index": run["index"]}
        row.update({f: _cell(run["params"].get(f)) for f in fields})
        row.update(repetition=run["repetition"], seed=run["seed"], status=rec["status"],
                   error=rec.get("error"), stderr_tail=rec.get("stderr_tail") or "",
                   returncode=rec.get("returncode"), wall_time_s=rec.get("wall_time_s"))
        row.update(rec.get("metrics") or {})
        rows.append(row)
    fixed = ["run_id", "index", *fields, "repetition", "seed", "status", "error",
             "stderr_tail", "returncode", "wall_time_s"]
    metric_cols = sorted({k for row in rows for k in row} - set(fixed))
    columns = {c: [row.get(c) for row in rows] for c in fixed + metric_cols}
    frame = pd.DataFrame({c: _typed(v) for c, v in columns.items()}, columns=fixed + metric_cols)
    for col in ("run_id", "status", "error", "stderr_tail"):
        frame[col] = frame[col].astype("string")
    for col in ("index", "repetition", "seed", "returncode"):
        frame[col] = frame[col].astype("Int64")
    frame["wall_time_s"] = frame["wall_time_s"].astype("float64")
    return frame.reset_index(drop=True)


def _isnan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


def _typed(column):
    """A column with a dtype that depends only on its values' kind, not on missing rows:
    integers -> Int64, numbers -> float64, booleans -> boolean, strings (or a mix) -> string,
    nothing at all -> float64."""
    import pandas as pd

    values = [None if v is None or _isnan(v) else v for v in column]
    kinds = {type(v) for v in values if v is not None}
    if not kinds or kinds <= {int, float}:
        if kinds == {int}:
            return pd.array(values, dtype="Int64")
        return pd.array([float("nan") if v is None else float(v) for v in values],
                        dtype="float64")
    if kinds == {bool}:
        return pd.array(values, dtype="boolean")
    return pd.array([None if v is None else str(v) for v in values], dtype="string")


def write_results(sweep_dir: str | Path, plan: dict | None = None,
                  records: dict | None = None) -> pd.DataFrame:
    """Rebuild ``results.parquet`` from the run records (atomically); return the frame."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    frame = results_frame(sweep_dir, plan, records)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    rd.atomic_write_bytes(Path(sweep_dir) / RESULTS, buf.getvalue())
    return frame


def load_results(sweep_dir: str | Path) -> pd.DataFrame:
    """``results.parquet`` of a sweep directory as a DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(sweep_dir) / RESULTS)


def comparable(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` without the wall-time columns (identical sweeps compare equal)."""
    return frame.drop(columns=[c for c in WALL_TIME_COLUMNS if c in frame.columns])

