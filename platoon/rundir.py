"""The run directory (the data contract users build on) and its crash-safe writers.

Every file is written to a temporary name in the same directory and renamed into place, so a
reader (or a resumed sweep) sees either the complete file or none.  ``trajectories.parquet``
is streamed: steps are buffered in preallocated arrays and flushed as Parquet row groups, so
memory does not grow with the simulated duration.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import tomli_w

from platoon.errors import InputError
from platoon.plant import Event

CONFIG = "config.toml"
TRAJECTORIES = "trajectories.parquet"
EVENTS = "events.csv"
METRICS = "metrics.json"
REPORT = "report.html"

#: Columns every trajectories.parquet has, in order (plus plant-specific extras).
COLUMNS = (
    "time_s",
    "vehicle",
    "position_m",
    "speed_mps",
    "accel_mps2",
    "command_mps2",
    "gap_m",
    "spacing_error_m",
    "saturated",
)
EVENT_COLUMNS = ("time_s", "kind", "vehicle", "other", "detail")
#: Plant-specific columns that are flags, not numbers (``cut_in``: a stranger is the
#: member's radar predecessor; ``fallback``: the member drives on its fallback law).
BOOL_EXTRAS = frozenset({"cut_in", "fallback"})


#: Suffix of SUMO's own output files while SUMO writes them (renamed on a clean end).
PARTIAL_SUFFIX = ".partial"


def file_mode() -> int:
    """The mode a new file gets from ``open()`` under the current umask (0o666 & ~umask).

    ``tempfile.mkstemp`` creates 0600 files whatever the umask; the run directory's files
    are given this mode instead, so every output has the same permissions.
    """
    mask = None
    try:  # Linux: read it without changing it (os.umask would race other threads)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    mask = int(line.split()[1], 8)
                    break
    except (OSError, ValueError):
        pass
    if mask is None:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename (the file
    gets the umask's mode, like any other new file)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_toml(path: Path, data: dict) -> None:
    atomic_write_text(path, tomli_w.dumps(data))


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` atomically as strict JSON (RFC 8259): a non-finite number (a diverged
    run's metrics) is written as ``null``, never as ``NaN`` or ``Infinity``."""
    text = json.dumps(strict_json(data), indent=2, sort_keys=True, default=_jsonable,
                      allow_nan=False)
    atomic_write_text(path, text + "\n")


def strict_json(obj: object) -> object:
    """``obj`` with every non-finite float (numpy ones included) replaced by ``None``.

    Parameters
    ----------
    obj : nested dicts, lists, tuples, numpy arrays and scalars.

    Returns
    -------
    object
        The same structure with plain Python values, ready for ``json.dumps(...,
        allow_nan=False)``.
    """
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def partial_name(path: Path) -> Path:
    """The hidden temporary name SUMO writes ``path`` under until the run ends cleanly.

    Parameters
    ----------
    path : the output's final name, e.g. ``run/fcd.xml``.

    Returns
    -------
    Path
        ``run/.fcd.xml.partial``.
    """
    path = Path(path)
    return path.with_name(f".{path.name}{PARTIAL_SUFFIX}")


def publish_partials(run_dir: Path) -> None:
    """Rename every finished SUMO output (``.NAME.partial``) to its final name ``NAME``.

    Parameters
    ----------
    run_dir : the run directory; called once SUMO has closed (its files are complete).
    """
    for tmp in Path(run_dir).glob(f".*{PARTIAL_SUFFIX}"):
        final = tmp.with_name(tmp.name[1:-len(PARTIAL_SUFFIX)])
        os.chmod(tmp, file_mode())
        os.replace(tmp, final)


def drop_partials(run_dir: Path) -> None:
    """Delete the temporary outputs of a run that did not end cleanly.

    Parameters
    ----------
    run_dir : the run directory (it may not exist).
    """
    for tmp in Path(run_dir).glob(f".*{PARTIAL_SUFFIX}"):
        tmp.unlink(missing_ok=True)


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def events_csv(events: Iterable[Event]) -> str:
    """The text of ``events.csv`` (times written with ``repr``: read back exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(EVENT_COLUMNS)
    for e in events:
        w.writerow([repr(float(e.time_s)), e.kind, e.vehicle, e.other, e.detail])
    return buf.getvalue()


def write_events(path: Path, events: Iterable[Event]) -> None:
    atomic_write_text(path, events_csv(events))


class TrajectoryLogger:
    """Streams one row per vehicle per logged step into ``trajectories.parquet``.

    A step is copied into preallocated ``(chunk_steps, n)`` buffers; the derived columns are
    computed for a whole chunk at once when it is flushed as a Parquet row group:
    ``spacing_error_m = gap_m - spacing_m - headway_s * speed_mps`` (``nan`` for the
    leader; while a stranger is directly ahead, ``cut_in``, the gap is the radar's to the
    stranger: the error is against the vehicle actually followed) and ``saturated`` =
    the command lies outside ``[accel_min_mps2, accel_max_mps2]``.

    Parameters
    ----------
    path : final file name (written as a hidden temporary file until :meth:`close`).
    n : number of vehicles.
    spacing_m : constant part of the desired gap of each vehicle behind its predecessor,
        shape (n,).
    headway_s : time headway of the desired gap, shape (n,) (None: constant spacing).
    accel_min_mps2, accel_max_mps2 : the saturation limits of the commands, shape (n,).
    extra : names of plant-specific float columns (e.g. ``fuel_mg_per_s``).
    chunk_steps : steps buffered per Parquet row group.
    """

    def __init__(self, path: Path, n: int, spacing_m: np.ndarray, accel_min_mps2: np.ndarray,
                 accel_max_mps2: np.ndarray, extra: Iterable[str] = (), chunk_steps: int = 0,
                 headway_s: np.ndarray | None = None):
        self.path = Path(path)
        self.n = n
        self.extra = tuple(extra)
        self._spacing = np.asarray(spacing_m, float)
        self._headway = None if headway_s is None or not np.any(headway_s) else \
            np.asarray(headway_s, float)
        self._lo = np.asarray(accel_min_mps2, float)
        self._hi = np.asarray(accel_max_mps2, float)
        # ~64k rows per row group: large enough for fast scans, small enough to stream.
        self.chunk = chunk_steps or max(1, 65536 // n)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp")
        shape = (self.chunk, n)
        self._time = np.empty(self.chunk)
        self._x, self._v, self._a, self._u, self._gap = (np.empty(shape) for _ in range(5))
        self._extra = [np.empty(shape, dtype=bool if c in BOOL_EXTRAS else float)
                       for c in self.extra]
        self._extra_pairs = tuple(zip(self.extra, self._extra, strict=True))
        self._cut = self.extra.index("cut_in") if "cut_in" in self.extra and \
            "radar_gap_m" in self.extra else None
        self._radar = self.extra.index("radar_gap_m") if self._cut is not None else None
        #: a ``desired_gap_m`` column (manoeuvres) is the reference of ``spacing_error_m``
        self._desired = dict(self._extra_pairs).get("desired_gap_m")
        self._vehicle = np.tile(np.arange(n, dtype=np.int32), self.chunk)
        self._k = 0
        # Non-nullable (NaN is a value, never a null): no definition levels to encode.
        types = {"vehicle": pa.int32(), "saturated": pa.bool_(),
                 **{c: pa.bool_() for c in BOOL_EXTRAS}}
        self.schema = pa.schema([pa.field(c, types.get(c, pa.float64()), nullable=False)
                                 for c in COLUMNS + self.extra])
        # Dictionary encoding only for the vehicle index: float columns are (nearly) unique,
        # so pyarrow's default attempt to dictionary-encode them costs ~4x the write time and
        # makes larger files (falls back to plain encoding after the page limit).
        # lz4: about half zstd's encoding cost per row (0.08-0.10 vs 0.19 us measured on a
        # SUMO platoon of 100) for files 25-60 % larger; logging is in every step's budget,
        # disk is not.
        # Statistics (min/max per row group) for the columns readers filter on only.
        self._writer = pq.ParquetWriter(self._tmp, self.schema, compression="lz4",
                                        use_dictionary=["vehicle"],
                                        write_statistics=["time_s", "vehicle"])
        self.rows = 0

    def log(self, time_s: float, position_m: np.ndarray, speed_mps: np.ndarray,
            accel_mps2: np.ndarray, command_mps2: np.ndarray, gap_m: np.ndarray,
            extra: dict[str, np.ndarray] | None = None) -> None:
        """Buffer one step (copied); ``extra`` must hold every name given at construction."""
        k = self._k
        self._time[k] = time_s
        self._x[k] = position_m
        self._v[k] = speed_mps
        self._a[k] = accel_mps2
        self._u[k] = command_mps2
        self._gap[k] = gap_m
        for name, buf in self._extra_pairs:
            buf[k] = extra[name]
        self._k = k + 1
        if self._k == self.chunk:
            self._flush()

    def log_steps(self, time_s: np.ndarray, position_m: np.ndarray, speed_mps: np.ndarray,
                  accel_mps2: np.ndarray, command_mps2: np.ndarray, gap_m: np.ndarray,
                  extra: dict[str, np.ndarray] | None = None) -> None:
        """Buffer many steps at once (``time_s`` shape (k,), the others (k, n)): the file
        :meth:`log` would write step by step (``extra``: every name given at construction,
        each (k, n))."""
        done = 0
        total = len(time_s)
        while done < total:
            k = self._k
            take = min(self.chunk - k, total - done)
            rows = slice(done, done + take)
            self._time[k:k + take] = time_s[rows]
            for buf, src in ((self._x, position_m), (self._v, speed_mps), (self._a, accel_mps2),
                             (self._u, command_mps2), (self._gap, gap_m)):
                buf[k:k + take] = src[rows]
            for name, buf in self._extra_pairs:
                buf[k:k + take] = extra[name][rows]
            self._k = k + take
            done += take
            if self._k == self.chunk:
                self._flush()

    def _flush(self) -> None:
        k = self._k
        if k == 0:
            return
        u = self._u[:k]
        gap = self._gap[:k]
        if self._cut is not None:  # a stranger ahead: the error is against it (issue 21)
            cut = self._extra[self._cut][:k]
            if cut.any():
                gap = np.where(cut, self._extra[self._radar][:k], gap)
        if self._desired is not None:  # manoeuvres: the reference gap of every row
            err = gap - self._desired[:k]
        else:
            err = gap - self._spacing
            if self._headway is not None:
                err -= self._headway * self._v[:k]
        if self._desired is None:  # manoeuvres: NaN wherever a car follows no one
            err[:, 0] = np.nan
        columns = (self._x[:k], self._v[:k], self._a[:k], u, self._gap[:k], err,
                   (u < self._lo) | (u > self._hi), *(b[:k] for b in self._extra))
        arrays = [pa.array(np.repeat(self._time[:k], self.n)),
                  pa.array(self._vehicle[: k * self.n])]
        arrays += [pa.array(c.ravel()) for c in columns]
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
        self.rows += k * self.n
        self._k = 0

    def close(self) -> None:
        """Flush, close and rename into place."""
        if self._writer is None:
            return
        self._flush()
        self._writer.close()
        self._writer = None
        os.chmod(self._tmp, file_mode())
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the temporary file (an interrupted run leaves no half-written parquet)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._tmp.unlink(missing_ok=True)


# ------------------------------------------------------------------ output directories


def output_dir(path: Path | None, default: str, overwrite: bool) -> Path:
    """The output directory of a command: ``path`` (``--out``) or ``runs/<default>``; refused
    when it is a file, not empty without ``overwrite``, or not writable."""
    out = path if path is not None else Path("runs") / default
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", file=str(out))
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise InputError(
            "output directory exists and is not empty; choose another --out or pass "
            "--overwrite (nothing was changed)",
            file=str(out),
        )
    check_writable(out, "--out" if path is not None else None)
    return out


def check_writable(out: Path, field: str | None = None) -> None:
    """Refuse an output directory that cannot be created or written (before anything runs).

    The nearest existing ancestor of ``out`` (``out`` itself when it exists) must be a
    directory this user may write into.

    Parameters
    ----------
    out : the output directory.
    field : the option that named it (``--out``), for the message.

    Raises
    ------
    InputError
    """
    probe = out.absolute()
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"cannot create {str(out)!r}: {str(probe)!r} is not a directory",
                         file=str(out), field=field)
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "the output directory" if probe == out.absolute() else f"its parent {str(probe)!r}"
        raise InputError(f"cannot write here: {what} is not writable by this user (permission "
                         "denied); choose another --out", file=str(out), field=field)


def replacing(out: Path, overwrite: bool) -> tuple[Path, bool]:
    """Where to write a run that ``--overwrite`` replaces: a fresh hidden sibling of ``out``
    (swapped in by :func:`swap_in` when the run ends), or ``out`` itself.

    So ``--overwrite`` replaces the directory's whole contents — no stale report.html of the
    old run beside the new data — and the old run survives a refused or failed new one.

    Parameters
    ----------
    out : the output directory the user asked for.
    overwrite : ``--overwrite`` was given.

    Returns
    -------
    (Path, bool)
        Where to write, and whether :func:`swap_in` must put it in place afterwards.
    """
    if overwrite and out.is_dir() and any(out.iterdir()):
        return out.with_name(f".{out.name}.new-{uuid.uuid4().hex[:8]}"), True
    return out, False


def swap_in(new: Path, out: Path) -> None:
    """Put the finished ``new`` directory in the place of ``out`` (old contents deleted).

    Parameters
    ----------
    new : the finished directory (a sibling of ``out``, see :func:`replacing`).
    out : the directory it replaces.
    """
    old = out.with_name(f".{out.name}.old-{uuid.uuid4().hex[:8]}")
    os.replace(out, old)
    os.replace(new, out)
    shutil.rmtree(old, ignore_errors=True)
