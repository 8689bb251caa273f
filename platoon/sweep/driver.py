"""``run_sweep``: plan, resume and run a sweep on local worker threads or a Dask cluster.

Locally a thread pool of ``workers`` threads calls :func:`platoon.sweep.worker.execute_run`
(each call owns one child process); with ``scheduler`` the same function is a Dask task on
the cluster's workers.  The driver alone writes the sweep directory
(:mod:`platoon.sweep.store`); it never imports libsumo.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
import uuid
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from platoon import rundir as rd
from platoon.errors import InputError
from platoon.sweep.spec import Sweep, load_sweep
from platoon.sweep.store import (
    ATTEMPT_PREFIX,
    FAILED_STATUSES,
    PLAN,
    RUNS,
    check_out_dir,
    finish_run,
    lock_dir,
    read_record,
    start_dir,
    write_results,
)
from platoon.sweep.worker import allow_runs, child_env, execute_run, kill_live

if TYPE_CHECKING:
    from platoon.sweep.server import ForkServer

#: Seconds to wait for a Dask scheduler before refusing the address.
SCHEDULER_TIMEOUT_S = 5.0
#: Seconds between rebuilds of results.parquet while runs finish.
REBUILD_EVERY_S = 2.0
#: Threads that write the records of a finished batch.
FINISH_THREADS = 4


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
    wall_time_s : seconds the whole call took.
    server_start_s : seconds the fork server took to start and import everything a run
        needs (before the first run was dispatched); None when no server ran.
    """

    out_dir: Path
    results: Any
    counts: dict
    ran: int
    skipped: int
    report: Path | None = None
    wall_time_s: float = 0.0
    server_start_s: float | None = None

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
    fork_server: bool = True,
    batch: bool = True,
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
    fork_server : start local runs as forks of a pre-loaded server
        (:mod:`platoon.sweep.server`) instead of a fresh interpreter each; the records are
        the same either way (Dask tasks always start a fresh interpreter).
    batch : simulate the ideal-plant runs that can share a batch together
        (:mod:`platoon.batch`: one vectorised system per batch, each run's record and run
        directory the same as its own; ``platoon sweep --no-batch`` turns it off).

    Returns
    -------
    SweepResult
    """
    _check_options(workers, timeout_s)
    sweep = load_sweep(sweep_path, allow_large=allow_large)
    return run_planned(sweep, out_dir, workers=workers, scheduler=scheduler,
                       timeout_s=timeout_s, retry_failed=retry_failed, quiet=quiet,
                       report=report, fork_server=fork_server, batch=batch)


def _check_options(workers: int | None, timeout_s: float | None) -> None:
    if workers is not None and workers < 1:
        raise InputError(f"{workers!r} is not allowed; must be >= 1", field="--workers")
    from platoon.sweep.spec import TIMEOUT_MAX_S

    if timeout_s is not None and not (math.isfinite(timeout_s) and 0 < timeout_s
                                      <= TIMEOUT_MAX_S):
        raise InputError(f"{timeout_s!r} is not allowed; must be a finite number of seconds "
                         f"> 0 and at most {TIMEOUT_MAX_S:.3g} (leave it out for no "
                         "timeout)", field="--timeout-per-run")


def run_planned(
    sweep: Sweep,
    out_dir: str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeout_s: float | None = None,
    retry_failed: bool = False,
    quiet: bool = True,
    report: bool = True,
    fork_server: bool = True,
    batch: bool = True,
    keep_runs: bool = True,
    experiments: dict | None = None,
    invalid: dict[str, str] | None = None,
    desc: str = "sweep",
) -> SweepResult:
    """Run (or resume) an expanded sweep (:func:`run_sweep` after loading its file; ``platoon
    map`` with the points of a map).

    Parameters
    ----------
    sweep : the expanded runs (:class:`platoon.sweep.spec.Sweep`).
    out_dir, workers, scheduler, timeout_s, retry_failed, quiet, report, fork_server, batch
        As for :func:`run_sweep`.
    keep_runs : batched runs write their whole run directory (else ``result.json`` alone,
        with the run's ``metrics.json`` in it as ``record``).
    experiments : the resolved experiments by run id when the caller has them (batching
        needs them; otherwise they are validated again).
    invalid : runs not to run, by run id, with the reason: each is finished as ``invalid``
        (``platoon map``'s points that the experiment refuses).
    desc : the progress bar's label (``sweep`` also prints the sweep's summary).

    Returns
    -------
    SweepResult
    """
    t0 = time.perf_counter()
    _check_options(workers, timeout_s)
    timeout = timeout_s if timeout_s is not None else sweep.timeout_s
    out = Path(out_dir) if out_dir is not None else Path("runs") / sweep.name
    out = out.absolute()
    check_out_dir(out, sweep)
    rd.check_writable(out, "--out" if out_dir is not None else None)
    client = _connect(scheduler) if scheduler else None
    server = None
    lock = None
    try:
        lock = lock_dir(out)
        start_dir(out, sweep)
        plan = json.loads((out / PLAN).read_text())
        todo = []
        skipped = 0
        records: dict = {}
        for run in sweep.runs:
            run_dir = out / RUNS / run.run_id
            rec = read_record(run_dir)
            if rec is None and invalid and run.run_id in invalid:
                rec = _invalid_record(out, run, invalid[run.run_id])
            if rec is not None:
                records[run.run_id] = rec
                if not (retry_failed and rec["status"] in FAILED_STATUSES):
                    skipped += 1
                    continue
            elif run_dir.exists():
                shutil.rmtree(run_dir)  # half-written by a killed driver or child
            todo.append(run)
        if client is None and fork_server and todo:
            server = _spawn_server(todo, batch)  # imports while the driver writes the table
        write_results(out, plan, records)
        token = uuid.uuid4().hex[:8]
        tasks = [{
            "run_id": run.run_id,
            "attempt_dir": str(out / RUNS / f"{ATTEMPT_PREFIX}{run.run_id}-{token}"),
            "experiment": run.experiment,
            "file": f"{sweep.file} (run {run.run_id})",
            "timeout_s": timeout,
        } for run in todo]
        if batch:
            from platoon.batch.worker import batch_tasks

            tasks = batch_tasks(tasks, workers or _default_workers(), keep=keep_runs,
                                experiments=experiments)
        by_id = {run.run_id: run for run in todo}
        bar = None
        if not quiet and tasks:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc=f"{desc} {sweep.name}", unit="run")
            if skipped:
                bar.set_postfix(skipped=skipped, refresh=False)
        seen: Counter = Counter()
        last = time.monotonic()

        def done(finished: list[tuple[dict, dict]]) -> None:
            """Finish runs (a run, or the points of a batch: their records are written in
            parallel, the file system's slowest part)."""
            nonlocal last
            fulls = []
            for task, record in finished:
                run = by_id[task["run_id"]]
                fulls.append(({"run_id": run.run_id, "index": run.index, "params": run.params,
                               "repetition": run.repetition, "seed": run.seed, **record},
                              Path(task["attempt_dir"])))
            _finish_all(out, fulls)
            for full, _ in fulls:
                records[full["run_id"]] = full
                seen[full["status"]] += 1
            if bar is not None:
                post = {"skipped": skipped} if skipped else {}
                bar.set_postfix({**post, **dict(sorted(seen.items()))}, refresh=False)
                bar.update(len(fulls))
            if time.monotonic() - last > REBUILD_EVERY_S:
                write_results(out, plan, records)
                last = time.monotonic()

        try:
            if client is None:
                server = _ready(server)
                _run_local(tasks, workers or _default_workers(), done, server)
            else:
                _run_dask(client, tasks, done)
        finally:
            if bar is not None:
                bar.close()
            frame = write_results(out, plan, records)
            for task in tasks:  # attempts left by an interruption
                for one in (task, *task.get("batch", ())):
                    shutil.rmtree(one["attempt_dir"], ignore_errors=True)
    finally:
        if server is not None:
            server.close()
        if client is not None:
            client.close()
        if lock is not None:
            lock.close()
    counts = dict(Counter(frame["status"]))
    html = None
    if report:
        try:
            html = _report(out)
        except KeyboardInterrupt:  # every run is saved: say so, and how to get the report
            print(f"platoon: interrupted while writing the sweep report; all {len(frame)} "
                  f"runs are finished and saved in {out / 'results.parquet'} ("
                  + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
                  + f"): `platoon report {out}` writes the report", file=sys.stderr)
            raise
    result = SweepResult(out, frame, counts, len(todo), skipped, html,
                         time.perf_counter() - t0, server.start_s if server else None)
    if not quiet and desc == "sweep":
        print(result.summary())
    return result


def _report(out: Path) -> Path | None:
    """Write the sweep report; a failure here never costs the (already saved) results."""
    try:
        from platoon.sweep.report import write_sweep_report

        return write_sweep_report(out)
    except Exception as exc:  # the results are safe; say why and go on
        print(f"platoon: warning: sweep report not written ({type(exc).__name__}: {exc})",
              file=sys.stderr)
        return None


def _invalid_record(out: Path, run, reason: str) -> dict:
    """Finish a run that cannot run (its experiment is refused) with status ``invalid``."""
    shutil.rmtree(out / RUNS / run.run_id, ignore_errors=True)
    full = {"run_id": run.run_id, "index": run.index, "params": run.params,
            "repetition": run.repetition, "seed": run.seed, "status": "invalid",
            "error": reason, "stderr_tail": "", "returncode": None, "wall_time_s": None,
            "metrics": {}, "host": None, "process": None}
    finish_run(out, full, out / RUNS / f"{ATTEMPT_PREFIX}{run.run_id}-invalid")
    return full


def _finish_all(out: Path, fulls: list[tuple[dict, Path]]) -> None:
    """:func:`platoon.sweep.store.finish_run` for every ``(record, attempt)``; several at
    once on a few threads (each record is fsynced: concurrent writes share the journal's
    commits, 2.5x faster per file measured on the VM)."""
    if len(fulls) == 1:
        finish_run(out, *fulls[0])
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=FINISH_THREADS) as pool:
        list(pool.map(lambda item: finish_run(out, *item), fulls))


def _execute(task: dict, server=None) -> list[tuple[dict, dict]]:
    """A run task or a batch task, as ``(run task, record)`` pairs."""
    if "batch" in task:
        from platoon.batch.worker import execute_batch

        return execute_batch(task, server)
    return [(task, execute_run(task, server))]


def _run_local(tasks: list[dict], workers: int, done, server=None) -> None:
    """Run ``tasks`` on ``workers`` threads, each waiting on one child at a time (forked
    from ``server`` when given)."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    allow_runs()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="platoon-sweep")
    pending = {}
    try:
        for task in tasks:
            pending[pool.submit(_execute, task, server)] = task
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                pending.pop(fut)
                done(fut.result())
    except BaseException:
        kill_live()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        allow_runs()


def _spawn_server(runs: list, batch: bool = False) -> ForkServer:
    """The sweep's fork server, spawned now (it imports what ``runs`` need meanwhile)."""
    from platoon.sweep.server import ForkServer, preload_for

    preload = preload_for([r.experiment for r in runs])
    if batch:
        preload += ("platoon.batch.engine", "platoon.batch.worker")
    return ForkServer(preload, child_env(), wait=False)


def _ready(server: ForkServer | None) -> ForkServer | None:
    """``server`` once it has imported everything, before any run is dispatched (so no run
    pays the imports); None, with a warning, when it cannot serve (the runs then start a
    fresh interpreter each, as Dask tasks do)."""
    from platoon.sweep.server import ForkServerError

    if server is None:
        return None
    try:
        server.wait_ready()
        return server
    except ForkServerError as exc:
        said = " ".join(exc.stderr.split())[-500:]
        print(f"platoon: warning: the sweep's fork server {exc.reason}"
              + (f" ({said})" if said else "") + "; each run starts a fresh interpreter",
              file=sys.stderr)
        return None


def _run_dask(client, tasks: list[dict], done) -> None:
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {}
    for task in tasks:
        fut = client.submit(_execute, task, key=f"platoon-run-{task['run_id']}-{token}",
                            pure=False, retries=0)
        futures[fut.key] = (fut, task)
    try:
        for fut in as_completed([f for f, _ in futures.values()], loop=client.loop):
            task = futures[fut.key][1]
            try:
                finished = fut.result()
            except Exception as exc:  # a lost worker, a missing package...
                status = "crashed" if type(exc).__name__ == "KilledWorker" else "failed"
                record = {"status": status, "error": f"Dask task: {type(exc).__name__}: {exc}",
                          "stderr_tail": "", "returncode": None, "wall_time_s": None,
                          "metrics": {}, "host": None, "process": None}
                finished = [(one, dict(record)) for one in task.get("batch", [task])]
            done(finished)
    except BaseException:
        client.cancel([f for f, _ in futures.values()])
        raise

