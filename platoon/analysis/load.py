"""Loading a run directory: ``config.toml``, ``trajectories.parquet``, ``events.csv`` and
``metrics.json``, read with pandas / pyarrow (never simulator objects)."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.config import Experiment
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

    @cached_property
    def experiment(self) -> Experiment:
        """The typed experiment of ``config.toml`` (refused with the file named when this
        version cannot read it)."""
        return as_experiment(self.config, file=str(self.path / rd.CONFIG))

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


def as_experiment(config: Experiment | Mapping, *, size: int | None = None,
                  file: str = "<config>") -> Experiment:
    """The typed experiment of a run: ``config`` itself, or a parsed ``config.toml`` (or any
    experiment table) validated and resolved by :func:`platoon.config.experiment_from_dict`,
    the one place defaults live.

    ``size``: the platoon size the data show, used when the table does not name one.
    """
    from platoon.config import experiment_from_dict
    from platoon.maneuvers import expand

    if isinstance(config, Experiment):
        return expand(config)
    data = dict(config)
    if size is not None and "size" not in (data.get("platoon") or {}):
        data["platoon"] = {**(data.get("platoon") or {}), "size": int(size)}
    return expand(experiment_from_dict(data, file=file))  # joiners are rows too
