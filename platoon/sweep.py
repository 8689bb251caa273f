r"""``platoon sweep``: a resumable grid of runs on local processes or a Dask cluster.

Sweep file
----------
A strictly validated TOML file::

    name = "saturated-scale"          # default: the file's stem (and --out runs/<name>)
    description = "..."               # optional, free text
    base = "../experiment.toml"       # base experiment: a path (relative to this file) ...
    repetitions = 1                   # K runs per assignment, each with its own seed
    seed = 0                          # master seed (default: the base experiment's seed)
    timeout_per_run_s = 600.0         # optional; --timeout-per-run overrides it

    [base]                            # ... or an inline experiment table; with
    duration_s = 30.0                 # base_file = "path" both are merged (table wins)

    [grid]                            # cartesian product over dotted experiment fields
    "controller.protocol" = ["compositional", "conventional", "naive"]
    "platoon.size" = [5, 10, 20]

    [zip]                             # lists of equal length, varied together
    "controller.L1.limit" = [0.5, 1.0]
    "controller.L2.limit" = [0.5, 1.0]

A swept value replaces the base's value at that field (a table value replaces the whole
table).  Runs are ordered as ``itertools.product(grid axes..., zip axis, repetitions)`` in the
file's key order.  Every expanded run is validated with
:func:`platoon.config.experiment_from_dict` before anything runs.

Run ids and seeds
-----------------
``run_id = f"{index:04d}-{label}-rep={r}"`` where ``label`` joins ``short=value`` for every
swept field (``short`` is the shortest dotted suffix that is unique among the swept fields),
e.g. ``0007-protocol=naive-size=10-rep=0``; when that is too long the label is an 8-digit hash
of the assignment.  The run's seed (``Experiment.seed``) is::

    int(sha256(json({"params": assignment, "repetition": r, "seed": master}))[:8], 16) & 0x7fffffff

(canonical JSON, sorted keys), unless ``seed`` itself is a swept field.

Process model
-------------
Every run executes in a fresh interpreter, ``python -m platoon.sweep --child`` (the request as
JSON on stdin; stdout/stderr to ``stdout.log``/``stderr.log`` in the run directory), started by
:func:`execute_run`, which waits for it with the per-run timeout and turns its end into a
record: exit 0 with ``metrics.json`` -> the run's own status (``ok``, ``collision``,
``member-lost``...), an exception -> ``failed``, a signal or a silent exit -> ``crashed``, the
timeout -> ``timeout`` (the child is killed).  Locally a thread pool of ``workers`` threads
calls :func:`execute_run`; with ``--scheduler`` the same function is a Dask task on the
cluster's workers (the run directories must then be on a file system the driver shares).  A
child asks the kernel to kill it when its parent dies (``PR_SET_PDEATHSIG``), so a killed driver
leaves no orphan runs behind.  The driver never imports libsumo.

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

import copy
import dataclasses
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import typing
import uuid
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from platoon import rundir as rd
from platoon.config import merge_tables
from platoon.errors import InputError
from platoon.schema import Loader, read_toml

PLAN = "plan.json"
SWEEP_FILE = "sweep.toml"
RESULTS = "results.parquet"
#: The child's temporary directory inside its attempt directory (removed with it).
CHILD_TMP = ".tmp"
RESULT = "result.json"
RUNS = "runs"
LOCK = ".sweep.lock"
STDOUT_LOG = "stdout.log"
STDERR_LOG = "stderr.log"
#: Statuses of runs the machinery could not finish; ``--retry-failed`` redoes these.
FAILED_STATUSES = ("failed", "timeout", "crashed")
#: Columns that differ between identical sweeps (wall-clock times).
WALL_TIME_COLUMNS = ("wall_time_s", "metrics.wall_time_s")
#: Seconds to wait for a Dask scheduler before refusing the address.
SCHEDULER_TIMEOUT_S = 5.0
STDERR_TAIL_CHARS = 4000
RUN_ID_MAX_CHARS = 96
#: Seconds between rebuilds of results.parquet while runs finish.
REBUILD_EVERY_S = 2.0
_ERROR_MARK = "PLATOON-SWEEP-ERROR: "
_ATTEMPT_PREFIX = ".attempt-"
_TRASH_PREFIX = ".trash-"


@dataclass(frozen=True)
class SweepFileSpec:
    """Top-level keys of a sweep file (see the module docstring)."""

    name: str | None = None
    description: str | None = None
    base: Any = None
    base_file: str | None = None
    repetitions: int = 1
    seed: int | None = None
    timeout_per_run_s: float | None = None
    grid: Any = None
    zip: Any = None


@dataclass(frozen=True)
class RunSpec:
    """One expanded run of a sweep.

    Attributes
    ----------
    index : position in the sweep (0-based).
    run_id : stable, readable id (also the name of ``runs/<run_id>/``).
    params : swept dotted field -> value.
    repetition : repetition index in ``0..repetitions-1``.
    seed : the run's ``Experiment.seed``.
    experiment : the resolved experiment as a TOML-shaped dict.
    """

    index: int
    run_id: str
    params: dict
    repetition: int
    seed: int
    experiment: dict


@dataclass(frozen=True)
class Sweep:
    """A validated, expanded sweep file."""

    name: str
    file: Path
    text: str
    fields: tuple[str, ...]
    runs: tuple[RunSpec, ...]
    repetitions: int
    master_seed: int
    timeout_s: float | None
    fingerprint: str

    def plan(self) -> dict:
        """The resolved list of runs as written to ``plan.json``."""
        return {
            "schema": 1,
            "name": self.name,
            "sweep_file": str(self.file),
            "fingerprint": self.fingerprint,
            "fields": list(self.fields),
            "repetitions": self.repetitions,
            "master_seed": self.master_seed,
            "runs": [dataclasses.asdict(r) for r in self.runs],
        }


@dataclass(frozen=True)
class SweepResult:
    """The outcome of :func:`run_sweep`.

    Attributes
    ----------
    out_dir : the sweep directory.
    results : ``results.parquet`` as a DataFrame (one row per finished run).
    counts : status -> number of runs (all finished runs, this session or earlier).
    ran : runs executed in this session.
    skipped : runs already finished and not redone.
    report : ``report.html`` when it was written.
    """

    out_dir: Path
    results: Any
    counts: dict
    ran: int
    skipped: int
    report: Path | None = None
    wall_time_s: float = 0.0

    @property
    def failed(self) -> int:
        """Runs whose status is one of :data:`FAILED_STATUSES`."""
        return sum(self.counts.get(s, 0) for s in FAILED_STATUSES)

    def summary(self) -> str:
        total = sum(self.counts.values())
        ok = self.counts.get("ok", 0)
        other = ", ".join(f"{n} {s}" for s, n in sorted(self.counts.items()) if s != "ok")
        text = (f"sweep {self.out_dir}: {total} runs finished ({ok} ok"
                + (f", {other}" if other else "") + f"); {self.ran} run now, "
                f"{self.skipped} skipped (already finished); {self.wall_time_s:.1f} s")
        if self.failed:
            text += "\n  rerun with --retry-failed to redo the failed/timeout/crashed runs"
        if self.report is not None:
            text += f"\n  report: {self.report}"
        return text


# --------------------------------------------------------------------------- sweep files


def _experiment_schema() -> type:
    from platoon.config import Experiment

    return Experiment


def _check_field(dotted: str, file: str, table: str, values: list | None = None) -> None:
    """Refuse a dotted key that is not a field of the experiment schema."""
    cls = _experiment_schema()
    parts = dotted.split(".")
    where = ""
    for i, part in enumerate(parts):
        if cls is None or not dataclasses.is_dataclass(cls):
            raise InputError(
                f"{where!r} is not a table, so {dotted!r} names no experiment field",
                file=file, field=f"{table}.{dotted}",
            )
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls) if f.init and f.name != "base_dir"]
        if part not in names:
            close = difflib.get_close_matches(part, names, n=1)
            hint = f" (did you mean {'.'.join(parts[:i] + [close[0]])!r}?)" if close else ""
            scope = f"[{where}]" if where else "the experiment"
            given = f" (values {values!r})" if values is not None else ""
            raise InputError(
                f"unknown experiment field{given}{hint}; allowed keys of {scope}: "
                f"{', '.join(sorted(names))}",
                file=file, field=f"{table}.{dotted}",
            )
        tp = hints[part]
        where = ".".join(parts[: i + 1])
        cls = tp if dataclasses.is_dataclass(tp) else None


def _flatten_axes(data: Any, file: str, table: str, prefix: str = "") -> dict[str, list]:
    """``{"a.b": [...]}`` and nested tables ``{"a": {"b": [...]}}`` alike as dotted keys."""
    if not isinstance(data, dict):
        raise InputError(f"expected a table of dotted field = [values], got {data!r}", file=file,
                         field=table)
    out: dict[str, list] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten_axes(value, file, table, dotted + "."))
        elif isinstance(value, list):
            out[dotted] = value
        else:
            raise InputError(
                f"expected a list of values, got {value!r} (a single value belongs in [base])",
                file=file, field=f"{table}.{dotted}",
            )
    return out


def _set_dotted(data: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[parts[-1]] = copy.deepcopy(value)


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_seed(params: dict, repetition: int, master_seed: int) -> int:
    """The seed of a run: a stable hash of its assignment, repetition and the master seed.

    Parameters
    ----------
    params : swept dotted field -> value.
    repetition : repetition index.
    master_seed : the sweep's master seed.

    Returns
    -------
    int
        In ``0 .. 2**31 - 1``; independent of Python's randomised ``hash()``.
    """
    text = _canonical({"params": params, "repetition": repetition, "seed": master_seed})
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF


def _short_names(fields: Sequence[str]) -> dict[str, str]:
    out = {}
    for f in fields:
        parts = f.split(".")
        for k in range(1, len(parts) + 1):
            short = ".".join(parts[-k:])
            if sum(1 for g in fields if g == short or g.endswith("." + short)) == 1:
                out[f] = short
                break
        else:  # pragma: no cover - fields are distinct
            out[f] = f
    return out


def _value_label(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float, str)):
        text = str(value)
    else:
        text = "h" + hashlib.sha256(_canonical(value).encode()).hexdigest()[:6]
    text = re.sub(r"[^A-Za-z0-9._+-]+", "_", text)
    return text[:24] or "_"


def make_run_id(index: int, params: dict, repetition: int, width: int = 4) -> str:
    """The readable run id, e.g. ``0007-protocol=naive-size=10-rep=0``."""
    short = _short_names(list(params))
    label = "-".join(f"{short[k]}={_value_label(v)}" for k, v in params.items())
    head = f"{index:0{width}d}"
    run_id = f"{head}-{label}-rep={repetition}" if label else f"{head}-rep={repetition}"
    if len(run_id) > RUN_ID_MAX_CHARS:
        digest = hashlib.sha256(_canonical(params).encode()).hexdigest()[:8]
        run_id = f"{head}-{digest}-rep={repetition}"
    return run_id


def load_sweep(path: str | Path, *, allow_large: bool = False, preflight: bool = True) -> Sweep:
    """Read, strictly validate and expand a sweep file.

    Parameters
    ----------
    path : the sweep TOML file.
    allow_large : override the per-run resource limits (``--allow-large``).
    preflight : check every expanded run completely before returning — its leader CSV,
        protocol, SUMO road and resource estimate (:func:`platoon.preflight.check_run`),
        not only its schema.

    Returns
    -------
    Sweep
        Every run expanded, seeded and validated as an experiment.

    Raises
    ------
    InputError
        Unknown keys or fields, empty or conflicting axes, a value the experiment schema
        refuses (naming the sweep file, the run and the field), a missing base file.
    """
    from platoon.config import check_name, experiment_from_dict, to_dict

    path = Path(path)
    file = str(path)
    data = read_toml(path)
    text = path.read_text(encoding="utf-8")  # read_toml refused anything that is not UTF-8
    spec: SweepFileSpec = Loader(file).load(SweepFileSpec, data, "")
    here = path.resolve().parent

    base: dict = {}
    base_dir = str(here)
    base_file = spec.base_file
    if isinstance(spec.base, str):
        if base_file is not None:
            raise InputError("give the base file either as base = \"path\" or as base_file, "
                             "not both", file=file, field="base")
        base_file = spec.base
        inline: dict = {}
    elif spec.base is None or isinstance(spec.base, dict):
        inline = spec.base or {}
    else:
        raise InputError(f"expected a path string or a table, got {spec.base!r}", file=file,
                         field="base")
    if base_file is not None:
        bpath = Path(base_file)
        if not bpath.is_absolute():
            bpath = here / bpath
        if not bpath.is_file():
            raise InputError(f"base experiment {str(bpath)!r} not found (paths are relative to "
                             "the sweep file)", file=file, field="base_file" if
                             spec.base_file else "base")
        base = read_toml(bpath)
        base_dir = str(bpath.resolve().parent)
    if "base_dir" in inline:
        raise InputError("base_dir is set by the sweep (the base file's directory)", file=file,
                         field="base.base_dir")
    base = merge_tables(base, inline)
    base.setdefault("base_dir", base_dir)

    if spec.repetitions < 1:
        raise InputError(f"{spec.repetitions!r} is not allowed; must be >= 1", file=file,
                         field="repetitions")
    if spec.timeout_per_run_s is not None and not spec.timeout_per_run_s > 0:
        raise InputError(f"{spec.timeout_per_run_s!r} is not allowed; must be > 0", file=file,
                         field="timeout_per_run_s")
    grid = _flatten_axes(spec.grid, file, "grid") if spec.grid is not None else {}
    zipped = _flatten_axes(spec.zip, file, "zip") if spec.zip is not None else {}
    if spec.grid is not None and not grid:
        raise InputError("is empty; give at least one dotted field = [values]", file=file,
                         field="grid")
    if spec.zip is not None and not zipped:
        raise InputError("is empty; give at least one dotted field = [values]", file=file,
                         field="zip")
    for table, axes in (("grid", grid), ("zip", zipped)):
        for key, values in axes.items():
            _check_field(key, file, table, values)
            if not values:
                raise InputError("is an empty list; give at least one value", file=file,
                                 field=f"{table}.{key}")
            bad = [v for v in values if not _finite(v)]
            if bad:
                raise InputError(f"{bad[0]!r} is not allowed; values must be finite", file=file,
                                 field=f"{table}.{key}")
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{k} has {n}" for k, n in lengths.items())
        raise InputError(f"lists of different lengths ({desc}); zipped lists must have equal "
                         "length", file=file, field="zip")
    fields = list(grid) + list(zipped)
    for a, b in itertools.combinations(fields, 2):
        if a == b or a.startswith(b + ".") or b.startswith(a + "."):
            raise InputError(f"{a!r} and {b!r} overlap; sweep each field once", file=file,
                             field="grid" if a in grid and b in grid else "zip")
    if "seed" in fields and spec.repetitions > 1:
        raise InputError("seed is swept, so repetitions would repeat identical runs; use "
                         "repetitions = 1 (or do not sweep seed: each repetition gets its own "
                         "derived seed)", file=file, field="repetitions")
    if not fields and spec.repetitions == 1:
        raise InputError("nothing to sweep: give a [grid] or [zip] table (or repetitions > 1)",
                         file=file)
    name = spec.name or path.stem
    check_name(name, file, "name")
    master = spec.seed if spec.seed is not None else base.get("seed", 0)
    if not isinstance(master, int) or isinstance(master, bool):
        raise InputError(f"expected an integer, got {master!r}", file=file, field="base.seed")

    axes = [[(k, v) for v in vals] for k, vals in grid.items()]
    if zipped:
        n = next(iter(lengths.values()))
        axes.append([tuple((k, vals[i]) for k, vals in zipped.items()) for i in range(n)])
    combos = []
    for combo in itertools.product(*axes):
        params: dict = {}
        for item in combo:
            if item and isinstance(item[0], tuple):
                params.update(dict(item))
            else:
                params[item[0]] = item[1]
        params = {f: params[f] for f in fields}
        for r in range(spec.repetitions):
            combos.append((params, r))
    width = max(4, len(str(len(combos) - 1)))
    runs = []
    cache: dict = {}
    for index, (params, r) in enumerate(combos):
        run_id = make_run_id(index, params, r, width)
        seed = params["seed"] if "seed" in params else run_seed(params, r, master)
        d = copy.deepcopy(base)
        for key, value in params.items():
            _set_dotted(d, key, value)
        d["seed"] = seed
        if "name" not in params:
            d["name"] = f"{name}-{run_id}"
        try:
            exp = experiment_from_dict(d, file=file)
            if preflight:
                _preflight(exp, file, allow_large, cache)
        except InputError as exc:
            raise _run_error(exc, file, run_id, grid, zipped, base_file) from None
        runs.append(RunSpec(index, run_id, params, r, seed, to_dict(exp)))
    ident = [(r.run_id, r.params, r.repetition, r.seed,
              {k: v for k, v in r.experiment.items() if k != "base_dir"}) for r in runs]
    fingerprint = hashlib.sha256(_canonical(ident).encode()).hexdigest()
    return Sweep(name, path, text, tuple(fields), tuple(runs), spec.repetitions, master,
                 spec.timeout_per_run_s, fingerprint)


def _preflight(exp: Any, file: str, allow_large: bool, cache: dict) -> None:
    """:func:`platoon.preflight.check_run` for one expanded run; the road and the leader
    CSV of runs that share them are checked once."""
    from platoon import preflight
    from platoon.config import to_dict

    preflight.check_resources(exp, file, allow_large=allow_large)
    key = _canonical({k: v for k, v in to_dict(exp).items() if k not in ("name", "seed")})
    if key not in cache:
        preflight.check_run(exp, file, allow_large=allow_large,
                            roads=cache.setdefault("roads", {}))
        cache[key] = True


def _run_error(exc: InputError, file: str, run_id: str, grid: dict, zipped: dict,
               base_file: str | None) -> InputError:
    """Re-address a schema error of an expanded run to the sweep file and its field."""
    prefix = f"{exc.file}: " if exc.file is not None else ""
    prefix += f"{exc.field}: " if exc.field is not None else ""
    message = str(exc)[len(prefix):]
    where = exc.field or ""
    for table, axes in (("grid", grid), ("zip", zipped)):
        for key in axes:
            if where == key or where.startswith(key + ".") or where.startswith(key + "["):
                return InputError(f"{message} (a swept value; run {run_id})", file=file,
                                  field=f"{table}.{key}")
    source = f"the base experiment {base_file!r}" if base_file else "[base]"
    return InputError(f"{message} (from {source}; run {run_id})", file=file,
                      field=f"base.{where}" if where else "base")


# --------------------------------------------------------------------------- one run


_LIVE: set = set()
_LIVE_LOCK = threading.Lock()
_STOPPING = threading.Event()


def _tail(path: Path, chars: int = STDERR_TAIL_CHARS) -> str:
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - chars))
            return fh.read().decode(errors="replace")
    except OSError:
        return ""


def _error_line(stderr: str) -> str | None:
    for line in reversed(stderr.splitlines()):
        if line.startswith(_ERROR_MARK):
            return line[len(_ERROR_MARK):]
    return None


def _flatten_metrics(metrics: dict, prefix: str = "metrics.") -> dict:
    out = {}
    for key, value in metrics.items():
        name = prefix + str(key)
        if isinstance(value, dict):
            out.update(_flatten_metrics(value, name + "."))
        elif value is None or isinstance(value, (bool, int, float, str)):
            if isinstance(value, float) and not math.isfinite(value):
                value = None
            out[name] = value
    return out


def _child_env(tmp: Path | None = None) -> dict:
    """The environment of a run's child: this process's, with this very ``platoon`` package
    first on ``PYTHONPATH`` (the child runs the code that launched it, whatever else is
    installed) and, given ``tmp``, its temporary files (SUMO's) there, so that a killed
    child leaves nothing in the system's temporary directory."""
    env = dict(os.environ)
    if tmp is not None:
        env["TMPDIR"] = str(tmp)
    root = str(Path(__file__).resolve().parents[1])
    rest = env.get("PYTHONPATH")
    env["PYTHONPATH"] = root + (os.pathsep + rest if rest else "")
    return env


def execute_run(task: dict) -> dict:
    """Run one experiment in a fresh child interpreter and return its record.

    This is what a local worker thread and a Dask task both call.  The child writes the run
    directory ``task["attempt_dir"]``; its stdout/stderr go to ``stdout.log``/``stderr.log``
    there.  The caller (the sweep driver) writes the record and renames the directory.

    Parameters
    ----------
    task : dict with ``run_id``, ``attempt_dir``, ``experiment``, ``file``, ``timeout_s``.

    Returns
    -------
    dict
        ``status``, ``error``, ``stderr_tail``, ``returncode``, ``wall_time_s``, ``metrics``
        (flattened scalars of ``metrics.json``), ``host``.
    """
    attempt = Path(task["attempt_dir"])
    attempt.mkdir(parents=True, exist_ok=True)
    (attempt / CHILD_TMP).mkdir(exist_ok=True)
    request = {
        "run_id": task["run_id"],
        "out": str(attempt),
        "file": task["file"],
        "experiment": task["experiment"],
        "parent_pid": os.getpid(),
    }
    timeout = task.get("timeout_s")
    started = time.perf_counter()
    status, error, code = None, None, None
    with open(attempt / STDOUT_LOG, "wb") as out, open(attempt / STDERR_LOG, "wb") as err:
        with _LIVE_LOCK:
            if _STOPPING.is_set():
                raise RuntimeError("sweep is stopping")
            proc = subprocess.Popen(
                [sys.executable, "-m", "platoon.sweep", "--child"],
                stdin=subprocess.PIPE, stdout=out, stderr=err, start_new_session=True,
                env=_child_env(attempt / CHILD_TMP),
            )
            _LIVE.add(proc)
        try:
            try:
                proc.communicate(json.dumps(request).encode(), timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.terminate()  # lets the child remove its temporary files
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                status = "timeout"
                error = f"killed after the per-run timeout of {timeout:g} s"
            code = proc.returncode
        finally:
            with _LIVE_LOCK:
                _LIVE.discard(proc)
            if proc.poll() is None:  # pragma: no cover - interrupted while waiting
                proc.kill()
                proc.wait()
    wall = time.perf_counter() - started
    stderr = _tail(attempt / STDERR_LOG)
    if code != 0:
        # SUMO's own output goes to the run's sumo.log (still its hidden temporary name when
        # the child died): a C++ abort message is there, not on the child's stderr
        for name in (".sumo.log.tmp", "sumo.log"):
            said = _tail(attempt / name, STDERR_TAIL_CHARS // 2)
            if said.strip():
                stderr = f"{stderr}\n[SUMO's output, {name}]\n{said}"
                break
    metrics: dict = {}
    if status is None:
        mfile = attempt / rd.METRICS
        if code == 0 and mfile.is_file():
            try:
                raw = json.loads(mfile.read_text())
                metrics = _flatten_metrics(raw)
                status = str(raw.get("status", "ok"))
            except (OSError, ValueError) as exc:
                status, error = "crashed", f"unreadable metrics.json: {exc}"
        elif code is not None and code < 0:
            try:
                sig = signal.Signals(-code).name
            except ValueError:
                sig = f"signal {-code}"
            status, error = "crashed", f"child process killed by {sig}"
        elif code != 0 and _error_line(stderr) is not None:
            status, error = "failed", _error_line(stderr)
        elif code == 0:
            status, error = "crashed", "child exited 0 without writing metrics.json"
        else:
            status, error = "crashed", f"child process exited with status {code}"
    return {
        "status": status,
        "error": error,
        "stderr_tail": stderr if status != "ok" else stderr[-1000:],
        "returncode": code,
        "wall_time_s": wall,
        "metrics": metrics,
        "host": os.uname().nodename if hasattr(os, "uname") else "",
    }


def _die_with_parent(parent_pid: int | None) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; best effort)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover
            pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(70)  # the parent died before we could arm the death signal


def _child_main() -> int:
    """Entry point of one run's child process: the request comes as JSON on stdin."""
    request = json.loads(sys.stdin.buffer.read())
    _die_with_parent(request.get("parent_pid"))
    from platoon.errors import terminate_as_interrupt

    terminate_as_interrupt()  # SIGTERM unwinds the run: SUMO's temporary files go
    try:
        from platoon.config import experiment_from_dict
        from platoon.runner import simulate

        exp = experiment_from_dict(request["experiment"], file=request["file"])
        simulate(exp, Path(request["out"]), file=request["file"], quiet=True)
    except BaseException as exc:  # every failure becomes a record
        import traceback

        traceback.print_exc()
        message = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        print(_ERROR_MARK + message, file=sys.stderr, flush=True)
        return 1
    return 0


# --------------------------------------------------------------------------- the directory


def _check_out_dir(out: Path, sweep: Sweep) -> None:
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


def _lock(out: Path):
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


def _start_dir(out: Path, sweep: Sweep) -> None:
    (out / RUNS).mkdir(exist_ok=True)
    if not (out / PLAN).is_file():
        rd.write_json(out / PLAN, sweep.plan())
    if not (out / SWEEP_FILE).is_file():
        rd.atomic_write_text(out / SWEEP_FILE, sweep.text)
    for p in (out / RUNS).iterdir():
        if p.name.startswith((_ATTEMPT_PREFIX, _TRASH_PREFIX)):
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


def _finish_run(out: Path, record: dict, attempt: Path) -> None:
    """Write the record into the attempt directory and rename it to ``runs/<id>``."""
    final = out / RUNS / record["run_id"]
    attempt.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(attempt / CHILD_TMP, ignore_errors=True)  # a killed child's leftovers
    rd.write_json(attempt / RESULT, record)
    if final.exists():
        trash = out / RUNS / f"{_TRASH_PREFIX}{record['run_id']}-{uuid.uuid4().hex[:8]}"
        os.rename(final, trash)
        os.rename(attempt, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.rename(attempt, final)


def _cell(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return _canonical(value)
    return value


def results_frame(sweep_dir: str | Path, plan: dict | None = None,
                  records: dict | None = None):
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
                  records: dict | None = None):
    """Rebuild ``results.parquet`` from the run records (atomically); return the frame."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    frame = results_frame(sweep_dir, plan, records)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    rd.atomic_write_bytes(Path(sweep_dir) / RESULTS, buf.getvalue())
    return frame


def load_results(sweep_dir: str | Path):
    """``results.parquet`` of a sweep directory as a DataFrame."""
    import pandas as pd

    return pd.read_parquet(Path(sweep_dir) / RESULTS)


def comparable(frame):
    """``frame`` without the wall-time columns (identical sweeps compare equal)."""
    return frame.drop(columns=[c for c in WALL_TIME_COLUMNS if c in frame.columns])


# --------------------------------------------------------------------------- driver


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _connect(scheduler: str, timeout_s: float | None = None):
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a declared dependency
        raise InputError("--scheduler needs the 'distributed' package (pip install "
                         "'dask[distributed]')", field="--scheduler") from None
    import logging

    timeout_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    client = Client.__new__(Client)
    try:
        client.__init__(scheduler, timeout=timeout_s, set_as_default=False)
        return client
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        _abandon(client)
        raise InputError(
            f"cannot reach the Dask scheduler {scheduler!r} within {timeout_s:g} s ({exc}); "
            "expected the address of a running scheduler, e.g. tcp://HOST:8786",
            field="--scheduler",
        ) from None
    finally:
        quiet.setLevel(level)


def _abandon(client) -> None:
    """Stop a client whose connection failed, now and quietly (its ``__del__`` would wait
    twice the connect timeout and print a traceback)."""
    try:
        client.close(timeout=0.5)
    except Exception:  # it never connected
        pass
    try:
        client.status = "closed"
        client._loop_runner.stop()
    except Exception:
        pass


def _kill_live(grace_s: float = 2.0) -> None:
    """Stop every running child: SIGTERM first (it removes its temporary files), SIGKILL
    after ``grace_s``."""
    with _LIVE_LOCK:
        _STOPPING.set()
        procs = list(_LIVE)
    for proc in procs:
        try:
            proc.terminate()
        except OSError:  # pragma: no cover
            pass
    deadline = time.monotonic() + grace_s
    for proc in procs:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        if proc.poll() is None:
            try:
                proc.kill()
            except OSError:  # pragma: no cover
                pass


def run_sweep(
    sweep_path: str | Path,
    out_dir: str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeout_s: float | None = None,
    retry_failed: bool = False,
    quiet: bool = True,
    report: bool = True,
    allow_large: bool = False,
) -> SweepResult:
    """Run (or resume) a sweep; the Python face of ``platoon sweep``.

    Parameters
    ----------
    sweep_path : the sweep TOML file.
    out_dir : the sweep directory (default ``runs/<sweep name>``).
    workers : local worker processes at once (default: the usable cores); ignored with
        ``scheduler`` (the cluster's worker threads decide).
    scheduler : address of a running Dask scheduler, ``tcp://HOST:PORT``.
    timeout_s : per-run wall-clock limit in seconds, child start-up included (default: the
        file's ``timeout_per_run_s``, else none).
    retry_failed : also redo runs whose status is ``failed``, ``timeout`` or ``crashed``.
    quiet : no progress bar and no summary.
    report : write ``report.html`` at the end.
    allow_large : run even runs whose resource estimate exceeds the limits.

    Returns
    -------
    SweepResult
    """
    t0 = time.perf_counter()
    if workers is not None and workers < 1:
        raise InputError(f"{workers!r} is not allowed; must be >= 1", field="--workers")
    if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
        raise InputError(f"{timeout_s!r} is not allowed; must be a finite number of seconds "
                         "> 0 (leave it out for no timeout)", field="--timeout-per-run")
    sweep = load_sweep(sweep_path, allow_large=allow_large)
    timeout = timeout_s if timeout_s is not None else sweep.timeout_s
    out = Path(out_dir) if out_dir is not None else Path("runs") / sweep.name
    out = out.absolute()
    _check_out_dir(out, sweep)
    from platoon.rundir import check_writable

    check_writable(out, "--out" if out_dir is not None else None)
    client = _connect(scheduler) if scheduler else None
    lock = None
    try:
        lock = _lock(out)
        _start_dir(out, sweep)
        plan = json.loads((out / PLAN).read_text())
        todo = []
        skipped = 0
        records: dict = {}
        for run in sweep.runs:
            run_dir = out / RUNS / run.run_id
            rec = read_record(run_dir)
            if rec is not None:
                records[run.run_id] = rec
                if not (retry_failed and rec["status"] in FAILED_STATUSES):
                    skipped += 1
                    continue
            elif run_dir.exists():
                shutil.rmtree(run_dir)  # half-written by a killed driver or child
            todo.append(run)
        write_results(out, plan, records)
        token = uuid.uuid4().hex[:8]
        tasks = [{
            "run_id": run.run_id,
            "attempt_dir": str(out / RUNS / f"{_ATTEMPT_PREFIX}{run.run_id}-{token}"),
            "experiment": run.experiment,
            "file": f"{sweep.file} (run {run.run_id})",
            "timeout_s": timeout,
        } for run in todo]
        by_id = {run.run_id: run for run in todo}
        bar = None
        if not quiet and tasks:
            from tqdm import tqdm

            bar = tqdm(total=len(tasks), desc=f"sweep {sweep.name}", unit="run")
            if skipped:
                bar.set_postfix(skipped=skipped, refresh=False)
        seen: Counter = Counter()
        last = time.monotonic()

        def done(task: dict, record: dict) -> None:
            nonlocal last
            run = by_id[task["run_id"]]
            full = {"run_id": run.run_id, "index": run.index, "params": run.params,
                    "repetition": run.repetition, "seed": run.seed, **record}
            _finish_run(out, full, Path(task["attempt_dir"]))
            records[run.run_id] = full
            seen[record["status"]] += 1
            if bar is not None:
                post = {"skipped": skipped} if skipped else {}
                bar.set_postfix({**post, **dict(sorted(seen.items()))}, refresh=False)
                bar.update(1)
            if time.monotonic() - last > REBUILD_EVERY_S:
                write_results(out, plan, records)
                last = time.monotonic()

        try:
            if client is None:
                _run_local(tasks, workers or _default_workers(), done)
            else:
                _run_dask(client, tasks, done)
        finally:
            if bar is not None:
                bar.close()
            frame = write_results(out, plan, records)
            for task in tasks:  # attempts left by an interruption
                shutil.rmtree(task["attempt_dir"], ignore_errors=True)
    finally:
        if client is not None:
            client.close()
        if lock is not None:
            lock.close()
    counts = dict(Counter(frame["status"]))
    html = None
    if report:
        html = _report(out)
    result = SweepResult(out, frame, counts, len(tasks), skipped, html,
                         time.perf_counter() - t0)
    if not quiet:
        print(result.summary())
    return result


def _report(out: Path) -> Path | None:
    """Write the sweep report; a failure here never costs the (already saved) results."""
    try:
        from platoon.sweep_report import write_sweep_report

        return write_sweep_report(out)
    except Exception as exc:  # the results are safe; say why and go on
        print(f"platoon: warning: sweep report not written ({type(exc).__name__}: {exc})",
              file=sys.stderr)
        return None


def _run_local(tasks: list[dict], workers: int, done) -> None:
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    _STOPPING.clear()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="platoon-sweep")
    pending = {}
    try:
        for task in tasks:
            pending[pool.submit(execute_run, task)] = task
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                task = pending.pop(fut)
                done(task, fut.result())
    except BaseException:
        _kill_live()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        _STOPPING.clear()


def _run_dask(client, tasks: list[dict], done) -> None:
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {}
    for task in tasks:
        fut = client.submit(execute_run, task, key=f"platoon-run-{task['run_id']}-{token}",
                            pure=False, retries=0)
        futures[fut.key] = (fut, task)
    try:
        for fut in as_completed([f for f, _ in futures.values()], loop=client.loop):
            task = futures[fut.key][1]
            try:
                record = fut.result()
            except Exception as exc:  # a lost worker, a missing package...
                status = "crashed" if type(exc).__name__ == "KilledWorker" else "failed"
                record = {"status": status, "error": f"Dask task: {type(exc).__name__}: {exc}",
                          "stderr_tail": "", "returncode": None, "wall_time_s": None,
                          "metrics": {}, "host": None}
            done(task, record)
    except BaseException:
        client.cancel([f for f, _ in futures.values()])
        raise


def run_sweep_cli(args) -> int:
    """``platoon sweep``: 0 when every run finished (whatever its physics), 1 when some
    failed, timed out or crashed (they can be redone with ``--retry-failed``)."""
    result = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                       timeout_s=args.timeout, retry_failed=args.retry_failed,
                       quiet=args.quiet, allow_large=getattr(args, "allow_large", False))
    return 1 if result.failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m platoon.sweep --child`` (one run; request on stdin)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--child"]:
        return _child_main()
    print("usage: python -m platoon.sweep --child  (internal; use 'platoon sweep')",
          file=sys.stderr)
    return 2


__all__ = [
    "FAILED_STATUSES",
    "RunSpec",
    "Sweep",
    "SweepResult",
    "comparable",
    "execute_run",
    "load_results",
    "load_sweep",
    "make_run_id",
    "results_frame",
    "run_seed",
    "run_sweep",
    "run_sweep_cli",
    "write_results",
]

if __name__ == "__main__":
    sys.exit(main())
