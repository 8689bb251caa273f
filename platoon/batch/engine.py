"""One batch: the points of a map (or an ideal-plant sweep) simulated as one system.

:func:`run_batch` is :func:`platoon.runner.simulate` for ``B`` experiments that share their
structure (:func:`platoon.batch.plan.batch_key`): the same per-step sequence — sensing, the
V2V link, the law for every vehicle in one call, saturation to each vehicle's limits, each
leader's command, the plant step, each point's divergence check, logging — on the batched
parts of :mod:`platoon.batch.system`.  Each point's record is then reduced by the runner's
own reducer (:func:`platoon.analysis.metrics.reduce_run`) with its own events, status,
divergence and V2V statistics, so its :class:`platoon.Metrics` is the one its own
``platoon run`` writes (a test checks every figure to 1e-9 over several laws, with lag,
delay and loss).

A point that diverges ends where its run would end (its record, events and V2V statistics
stop at that step) and is parked (:meth:`~platoon.batch.system.BatchedIdealPlant.freeze`);
the others go on.  The record of the whole batch is held in memory (32 bytes per vehicle
and logged step, 40 with positions): :func:`platoon.batch.plan.plan_batches` sizes batches
to :data:`platoon.batch.plan.RECORD_BUDGET_BYTES`.
"""

from __future__ import annotations

import io
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from controllers.errors import ControllerError
from platoon import __version__, datafault
from platoon import rundir as rd
from platoon.batch.plan import batch_key
from platoon.batch.system import (
    BatchedIdealPlant,
    BatchedSensing,
    BatchedV2VLink,
    LeaderCommands,
    batched_protocol,
)
from platoon.comms import AGE_COLUMNS
from platoon.config import (
    PEER_PROTOCOLS,
    Experiment,
    desired_offsets,
    initial_state,
    spacing_policy,
    to_dict,
)
from platoon.control import CommandStage, build_protocol, protocol_graphs
from platoon.divergence import (
    RUNAWAY_COMMAND_MPS2,
    RUNAWAY_ERROR_M,
    RUNAWAY_SPEED_MPS,
    divergence,
)
from platoon.errors import InputError
from platoon.leader import leader_profile
from platoon.plant import Event

if TYPE_CHECKING:
    from platoon.analysis.metrics import Metrics


@dataclass(frozen=True)
class PointResult:
    """One point of a batch, finished: what its own run would have written.

    Attributes
    ----------
    experiment : the point's experiment.
    status : ``ok``, ``diverged``, or ``invalid`` (its law refused its parameters).
    metrics : its run record (``metrics.json``); None when invalid.
    events : its events (``events.csv``).
    out_dir : its run directory when the batch kept the runs, else None.
    reason : why it is invalid.
    """

    experiment: Experiment
    status: str
    metrics: Metrics | None
    events: tuple[Event, ...]
    out_dir: Path | None = None
    reason: str | None = None


class _Record:
    """Every vehicle's logged steps, held in memory (the batch's trajectories); ``extra``:
    the names of further columns kept for the run directories (the link's ages)."""

    def __init__(self, rows: int, n: int, positions: bool, extra: Sequence[str] = ()) -> None:
        self.t = np.empty(rows)
        self.x = np.empty((rows, n)) if positions else None
        self.v, self.a, self.u, self.gap = (np.empty((rows, n)) for _ in range(4))
        self.extra = {name: np.empty((rows, n)) for name in extra} if positions else {}
        self.k = 0

    def log(self, t: float, x: np.ndarray, v: np.ndarray, a: np.ndarray, u: np.ndarray,
            gap: np.ndarray, extra: dict[str, np.ndarray] | None = None) -> None:
        k = self.k
        self.t[k] = t
        if self.x is not None:
            self.x[k] = x
        self.v[k], self.a[k], self.u[k], self.gap[k] = v, a, u, gap
        for name, rows in self.extra.items():
            rows[k] = extra[name]
        self.k = k + 1


def run_batch(exps: Sequence[Experiment], files: Sequence[str] | None = None, *,
              out_dirs: Sequence[Path | None] | None = None, quiet: bool = True
              ) -> list[PointResult]:
    """Simulate ``exps`` (points of one batch, :func:`platoon.batch.plan.batch_key` equal)
    together and return each point's result.

    Parameters
    ----------
    exps : resolved experiments on the ideal plant, one per point.
    files : the file each came from (for messages; default ``<experiment>``).
    out_dirs : per point, a run directory to write as :func:`platoon.runner.simulate`
        writes it (``config.toml``, ``trajectories.parquet``, ``events.csv``,
        ``metrics.json``, ``report.html`` when its ``[output] report`` asks), or None to
        keep only the record.
    quiet : no progress bar.

    Returns
    -------
    list of PointResult
        In the order of ``exps``; a point whose law refuses its parameters (a protocol
        assumption, as its own run would refuse it) has status ``invalid`` and its reason.
    """
    exps = list(exps)
    files = list(files) if files is not None else ["<experiment>"] * len(exps)
    out_dirs = list(out_dirs) if out_dirs is not None else [None] * len(exps)
    refused: dict[int, str] = {}
    law = None
    try:  # the batch's law checks every point's assumptions (spanning trees, parameters)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            law = batched_protocol(exps)
    except (ControllerError, InputError):  # which point: each one's own law, as its run
        for i, (e, f) in enumerate(zip(exps, files, strict=True)):
            try:
                build_protocol(e, leader_profile(e), f)
            except InputError as exc:
                refused[i] = f"{exc.field}: {exc.reason}" if exc.field else exc.reason
    keep = [i for i in range(len(exps)) if i not in refused]
    results: list[PointResult | None] = [None] * len(exps)
    for i, why in refused.items():
        results[i] = PointResult(exps[i], "invalid", None, (), None, why)
    if keep:
        got = _run(exps=[exps[i] for i in keep], files=[files[i] for i in keep],
                   out_dirs=[out_dirs[i] for i in keep], quiet=quiet,
                   protocol=law if not refused else None)
        for i, r in zip(keep, got, strict=True):
            results[i] = r
    return results


def _run(exps: list[Experiment], files: list[str], out_dirs: list[Path | None],
         quiet: bool, protocol=None) -> list[PointResult]:
    """:func:`run_batch` of points whose laws build (``protocol``: their batched law)."""
    from platoon.analysis import run_outcome
    from platoon.analysis.amplification import needed_vehicles
    from platoon.analysis.metrics import _with_broadband, reduce_run

    keys = {batch_key(e) for e in exps}
    if len(keys) > 1:
        raise ValueError(f"the points do not share one batch structure: {sorted(keys)}")
    e0 = exps[0]
    B, N = len(exps), e0.n
    n = B * N
    h = e0.step_s
    profiles = [leader_profile(e) for e in exps]
    if protocol is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # what a point's own build would say
            protocol = batched_protocol(exps)
    heads = np.arange(B) * N
    lo = -np.concatenate([np.asarray(e.platoon.decel_max_mps2, float) for e in exps])
    hi = np.concatenate([np.asarray(e.platoon.accel_max_mps2, float) for e in exps])
    spacing = np.concatenate([spacing_policy(e)[0] for e in exps])
    headway = np.concatenate([spacing_policy(e)[1] for e in exps])
    step_start = [0.0]
    leaders = LeaderCommands(exps, profiles, step_start)
    x0, v0 = (np.concatenate(a) for a in zip(*(initial_state(e) for e in exps), strict=True))
    # as platoon.runner.make_plant: a leader without lag that follows its profile is reset
    # onto it at rk4 step ends
    prescribed = np.flatnonzero([e.actuation.leader_lag_s == 0 and e.leader.drive == "profile"
                                 for e in exps])
    plant = BatchedIdealPlant(
        x0, v0, np.concatenate([np.asarray(e.platoon.length_m, float) for e in exps]), h,
        size=N, ids=[e.platoon.ids for e in exps], integrator=e0.ideal.integrator,
        lag_s=np.concatenate([np.asarray(e.actuation.lag_s, float) for e in exps]),
        leader_state=leaders.state(x0[heads], prescribed) if prescribed.size else None,
        leader_index=heads[prescribed], lag_model=e0.actuation.lag_model,
        accel_limits=(lo, hi))
    # the CC model's engine (lag_model "plexe" on zoh) takes the command unbounded below
    floor_cmd = lo
    if e0.actuation.lag_model == "plexe" and e0.ideal.integrator == "zoh":
        floor_cmd = np.full(n, -np.inf)
    link = None
    offsets = np.concatenate([desired_offsets(e) for e in exps])
    if e0.comms.enabled:
        link = BatchedV2VLink(N, exps, offsets)
    elif e0.controller.protocol in PEER_PROTOCOLS:
        # as the runner: the peers read over an ideal link (every step, no delay, no loss)
        link = BatchedV2VLink(N, exps, offsets, ideal=True)
    if link is not None:
        link.listen(*protocol_graphs(protocol))
    third = protocol.order == 3 or getattr(protocol, "uses_acceleration", False)
    sensing = BatchedSensing(N, exps)
    every = e0.output.log_every
    steps = e0.steps
    record = _Record(-(-steps // every), n, positions=any(d is not None for d in out_dirs),
                     extra=AGE_COLUMNS if link is not None else ())
    ended = np.full(B, -1)  # logged rows of a point that has ended (diverged), else -1
    diverged: list = [None] * B
    faults: list = [None] * B
    stats: list = [None] * B
    started = time.perf_counter()

    last_u = None
    # speeds do not stop at 0 on the ideal plant
    stage = CommandStage(n, floor_cmd, hi, link, h, False)
    raw, sent = stage.raw, stage.sent
    noisy = sensing.active

    def policy(t: float, x: np.ndarray, v: np.ndarray, acc: np.ndarray) -> np.ndarray:
        if noisy:
            x = x + sensing.dx
            v = v + sensing.dv
        if link is not None:
            link.at(t)
        if third:
            a = protocol.accel(t, x, v, link=link, a=acc)
        else:
            a = protocol.accel(t, x, v, link=link)
        return stage(a, heads, leaders.command(t, v[heads]), v)

    bar = None
    if not quiet and steps >= 2000:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=f"batch of {B}", unit="step", leave=False)
    live = np.ones(B, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged point's garbage
        snap = plant.start()
        for k in range(steps):
            t = snap.time_s
            step_start[0] = t
            x_meas, v_meas = snap.position_m, snap.speed_mps
            if noisy:
                sensing.begin_step()
                x_meas, v_meas = x_meas + sensing.dx, v_meas + sensing.dv
            if third:
                protocol.record(t, x_meas, v_meas, snap.accel_mps2)
            else:
                protocol.record(t, x_meas, v_meas)
            if link is not None:
                link.begin_step(k, t, x_meas, v_meas, snap.accel_mps2, last_u)
            stage.begin_step()
            new = plant.advance(policy)
            last_u = sent
            if k % every == 0:
                record.log(t, snap.position_m, snap.speed_mps, new.accel_mps2, raw, snap.gap_m,
                           link.age_columns() if link is not None else None)
            for b in _runaway(new, raw, spacing, live, N):
                sl = slice(b * N, (b + 1) * N)
                found = divergence(t, new.position_m[sl], new.speed_mps[sl], raw[sl],
                                   new.gap_m[sl] - spacing[sl])
                if found is None:
                    continue
                live[b] = False
                ended[b] = record.k
                ids = plant.point_ids[b]
                # as the runner: a non-finite value the point's laws received over V2V is a
                # data fault, not the law's divergence (the ideal plant has no reads to fault)
                if link is not None and (bad := datafault.received_fault(
                        t, {k_: v_[sl] for k_, v_ in link.received().items()})) is not None:
                    faults[b] = bad
                    plant.point_events[b].append(Event(float(bad.time_s), "data-fault",
                                                       ids[bad.vehicle], "", bad.text(ids)))
                else:
                    diverged[b] = found
                    plant.point_events[b].append(Event(float(t), "diverged",
                                                       ids[found.vehicle], "", found.reason))
                if e0.comms.enabled:
                    stats[b] = link.point_stats(b)
                plant.freeze(b)
            snap = new
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    wall = (time.perf_counter() - started) / B
    if e0.comms.enabled:  # the peers' ideal link has no record (as the runner's)
        for b in np.flatnonzero(live):
            stats[b] = link.point_stats(b)
    err = record.gap[:record.k] - spacing
    err -= headway * record.v[:record.k]
    err[:, heads] = np.nan
    wide = needed_vehicles(N)
    out = []
    for b, e in enumerate(exps):
        rows = record.k if ended[b] < 0 else int(ended[b])
        sl = slice(b * N, (b + 1) * N)
        status = "data-fault" if faults[b] is not None else \
            "ok" if diverged[b] is None else "diverged"
        events = tuple(plant.point_events[b])
        events_frame = _events_frame(events)
        chunk = _chunk(record, err, rows, sl, lo[sl], hi[sl])
        t = record.t[:rows]
        m = reduce_run([chunk], N, e, events_frame, t_range=(float(t[0]), float(t[-1])),
                       columns=rd.COLUMNS)
        # the broadband amplification the runner's reader adds (no cut-ins on this plant)
        cols = {"spacing_error_m": err[:rows, sl][:, wide], "speed_mps":
                record.v[:rows, sl][:, wide]}
        m = _with_broadband(m, e, t, lambda col, _, cols=cols: cols[col], [], [], None)
        ids = tuple(e.platoon.ids)
        comms = None if stats[b] is None else \
            {**stats[b], "leader_beacon": datafault.leader_beacon_text(False)}
        m = m.with_run(status=status, wall_time_s=wall, platoon_version=__version__,
                       sumo_version=None,
                       diverged=diverged[b].as_metrics(ids) if diverged[b] else None,
                       comms=comms,
                       data_fault=faults[b].as_metrics(ids) if faults[b] else None)
        m = m.with_run(outcome=run_outcome(m, e, events_frame))
        d = out_dirs[b]
        if d is not None:
            _write_run(Path(d), e, record, rows, sl, spacing[sl], headway[sl], lo[sl], hi[sl],
                       events, m)
        out.append(PointResult(e, status, m, events, None if d is None else Path(d)))
    return out


def _events_frame(events: tuple[Event, ...]) -> pd.DataFrame:
    """``events.csv`` as the runner reads it back (``pandas.read_csv``; without events, the
    empty table it reads, made directly)."""
    if not events:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in rd.EVENT_COLUMNS})
    return pd.read_csv(io.StringIO(rd.events_csv(events)))


def _runaway(new, raw: np.ndarray, spacing: np.ndarray, live: np.ndarray, size: int
             ) -> np.ndarray:
    """The live points with any value :func:`platoon.divergence.divergence` could name:
    a non-finite position, a speed or follower command not finite or beyond its limit, a
    spacing error beyond its limit (that function then decides, as for a single run)."""
    x = new.position_m.reshape(-1, size)
    bad = ~np.isfinite(x).all(axis=1)
    bad |= ~(np.abs(new.speed_mps.reshape(-1, size)) <= RUNAWAY_SPEED_MPS).all(axis=1)
    bad |= ~(np.abs(raw.reshape(-1, size)[:, 1:]) <= RUNAWAY_COMMAND_MPS2).all(axis=1)
    bad |= (np.abs((new.gap_m - spacing).reshape(-1, size)) > RUNAWAY_ERROR_M).any(axis=1)
    return np.flatnonzero(bad & live)


def _chunk(record: _Record, err: np.ndarray, rows: int, sl: slice, lo: np.ndarray,
           hi: np.ndarray) -> pd.DataFrame:
    """A point's logged steps as the rows :class:`platoon.rundir.TrajectoryLogger` writes
    (the columns the reducer reads)."""
    size = sl.stop - sl.start
    u = record.u[:rows, sl]
    return pd.DataFrame({
        "time_s": np.repeat(record.t[:rows], size),
        "vehicle": np.tile(np.arange(size, dtype=np.int32), rows),
        "speed_mps": record.v[:rows, sl].ravel(),
        "accel_mps2": record.a[:rows, sl].ravel(),
        "command_mps2": u.ravel(),
        "gap_m": record.gap[:rows, sl].ravel(),
        "spacing_error_m": err[:rows, sl].ravel(),
        "saturated": ((u < lo) | (u > hi)).ravel(),
    })


def _write_run(out: Path, exp: Experiment, record: _Record, rows: int, sl: slice,
               spacing: np.ndarray, headway: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               events: tuple[Event, ...], metrics: Metrics) -> None:
    """The point's run directory, file for file as :func:`platoon.runner.simulate` writes."""
    from platoon.runner import _report

    out.mkdir(parents=True, exist_ok=True)
    rd.write_toml(out / rd.CONFIG, to_dict(exp))
    logger = rd.TrajectoryLogger(out / rd.TRAJECTORIES, exp.n, spacing, lo, hi,
                                 extra=tuple(record.extra), headway_s=headway)
    try:
        logger.log_steps(record.t[:rows], record.x[:rows, sl], record.v[:rows, sl],
                         record.a[:rows, sl], record.u[:rows, sl], record.gap[:rows, sl],
                         {name: r[:rows, sl] for name, r in record.extra.items()})
        logger.close()
    except BaseException:
        logger.abort()
        raise
    rd.write_events(out / rd.EVENTS, events)
    rd.write_json(out / rd.METRICS, metrics.to_dict())
    if exp.output.report:
        _report(out)
