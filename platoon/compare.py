"""``platoon compare``: the same experiment under several protocols, one comparison report.

Where the machine has two cores and ``fork``, the runs simulate in worker processes forked
before any SUMO starts (:class:`Workers`), two at a time, and each run's report and the
comparison's figures are drawn there as soon as their runs are done; this process only
orchestrates and writes the comparison's HTML. Issue 16: done one after the other in one
process, the report drawing had been three quarters of the main job.
"""

from __future__ import annotations

import difflib
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from pathlib import Path

from platoon.config import (
    CONTROLLER_NAMES,
    Experiment,
    experiment_from_dict,
    read_experiment_data,
    variant_data,
)
from platoon.errors import InputError
from platoon.runner import RunResult, simulate

#: Worker processes of a comparison (the project's machine has 2 cores).
WORKERS = 2
#: How long the workers may take to be forked [s] (then each draws on regardless).
WORKER_START_TIMEOUT_S = 30.0


class Workers:
    """Processes that simulate a comparison's runs and draw its reports.

    All are forked at once when this is made, from a process that has not started SUMO
    (libsumo holds one simulation per process, and a forked child of a process that ran
    SUMO is corrupt): a barrier holds each until all exist, so none is forked later. Each
    runs its simulations one after another, as ``platoon compare`` did in one process, and
    never forks. SIGINT is left to this process; :meth:`stop` tells the workers to start no
    further task and sends each SIGTERM, which interrupts a running simulation once, as
    Ctrl-C interrupts ``platoon run`` (SUMO closed, its temporary files and the partial run
    files removed); further signals do not cut that cleaning short.

    Parameters
    ----------
    n : int
        Number of processes.
    """

    def __init__(self, n: int) -> None:
        ctx = multiprocessing.get_context("fork")
        before = set(multiprocessing.active_children())
        started = ctx.Barrier(n)
        self._stopping = ctx.Event()
        self.pool: Executor = ProcessPoolExecutor(
            n, mp_context=ctx, initializer=_init_worker,
            initargs=(started, self._stopping, os.getpid()))
        for _ in range(n):  # each blocks a worker until all are forked
            self.pool.submit(_warm_up)
        self._children = set(multiprocessing.active_children()) - before

    def stop(self) -> None:
        """Interrupt every running task, drop the queued ones, wait for the workers to end."""
        self._stopping.set()  # before the signal: a worker then starts nothing more
        for child in self._children:
            if child.is_alive():
                child.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


def workers() -> Workers | None:
    """:data:`WORKERS` worker processes, or None (all in this process) where the machine has
    one core or no ``fork``, or where this process has run SUMO already (the Python API).
    What every worker needs is loaded first, once, and inherited (loaded in each worker it
    cost 1-2 s of CPU apiece)."""
    from platoon.sumo import sumo_version

    n = min(WORKERS, os.cpu_count() or 1)
    if n < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return None
    if sumo_version() is not None:  # this process has run SUMO: its forks would be corrupt
        return None
    _preload()
    return Workers(n)


def _preload() -> None:
    """Import what the runs and their reports need (the sweep's fork server's lists: libsumo
    too, without starting SUMO), and draw one small figure (fonts)."""
    import importlib
    import io

    from platoon.sweep.server import PRELOAD, PRELOAD_REPORT, PRELOAD_SUMO

    for name in (*PRELOAD, *PRELOAD_SUMO, *PRELOAD_REPORT):
        importlib.import_module(name)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1.0, 1.0))
    ax = fig.subplots()
    ax.plot([0.0, 1.0])
    ax.set_xlabel("t [s]")
    fig.savefig(io.BytesIO(), format="png", dpi=10)


_started = None  # the start barrier, inherited by each worker
_stopping = None  # set by the parent: start no further task
_busy = False  # a worker is running a task
_interrupted = False  # ... and was told to stop it


def _init_worker(started, stopping, parent: int) -> None:
    global _started, _stopping
    _started, _stopping = started, stopping
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops us
    signal.signal(signal.SIGTERM, _terminated)

    def orphaned() -> None:  # the parent was killed (SIGKILL): end, do not linger
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=orphaned, daemon=True).start()


def _terminated(signum, frame) -> None:
    global _interrupted
    if _busy and not _interrupted:  # once: the task cleans up (SUMO closed, files removed)
        _interrupted = True
        raise KeyboardInterrupt
    # idle, or cleaning up already: the pool's shutdown ends this worker


def _task(fn, *args):
    global _busy, _interrupted
    _busy, _interrupted = True, False  # then the check: a stop is seen by one or the other
    try:
        if _stopping.is_set():
            raise KeyboardInterrupt
        return fn(*args)
    finally:
        _busy = False


def _warm_up() -> None:
    """Hold this worker until every worker is forked."""
    _started.wait(WORKER_START_TIMEOUT_S)


def _simulate(variant: Experiment, run_dir: Path, file: str, quiet: bool):
    """One run (its report drawn separately), and what the reports draw of it: read once,
    for its own report and the comparison."""
    from platoon.analysis import load_run
    from platoon.analysis.report import _view, with_empirical_gamma

    res = simulate(variant, run_dir, file=file, quiet=quiet, report=False)
    return res, with_empirical_gamma(_view(load_run(res.path)))


def _submit(pool: Executor, fn, *args) -> Future:
    return pool.submit(_task, fn, *args)


#: ``--traffic`` modes: every controller meets the reference run's recorded disturbance, or
#: the traffic reacts to each controller (``closed-loop``).
TRAFFIC_MODES = ("replay", "closed-loop")


def on_traffic(exp: Experiment, file: str = "<experiment>") -> bool:
    """Whether SUMO traffic (a leader SUMO drives, background vehicles) disturbs the run:
    then each controller would meet its own disturbance unless it is replayed."""
    if exp.plant != "sumo":
        return False
    if exp.leader.profile == "traffic":
        return True
    from platoon.sumo import sumo_setup

    setup = sumo_setup(exp, file)
    if setup.net_file is not None:  # a plain network: traffic only from its routes or trips
        return setup.background_traffic and (bool(setup.route_files)
                                             or setup.random_trips_veh_per_h > 0)
    return bool(setup.background_traffic)


def compare(
    experiment: str | Path,
    protocols: list[str],
    out: str | Path | None = None,
    *,
    overrides: dict | None = None,
    overwrite: bool = False,
    quiet: bool = True,
    allow_large: bool = False,
    traffic: str | None = None,
    seeds: list[int] | None = None,
    reference: str | None = None,
    matched_spacing_m: float | None = None,
) -> Path:
    """Run ``experiment`` once per protocol into ``out/runs/<protocol>/`` and write
    ``out/report.html``, ``out/metrics.csv`` and ``out/ranking.csv``; return the report's
    path.

    On traffic (:func:`on_traffic`) every controller meets the same disturbance by default
    (``traffic = "replay"``, :mod:`platoon.disturbance`): a reference run (``reference``,
    default the file's own protocol) under the file's traffic is recorded into
    ``out/reference/`` and replayed for each controller.  ``traffic = "closed-loop"`` lets
    the traffic react to each controller instead, once per seed of ``seeds`` (default the
    file's), with the median and min-max over them in the ranking.  ``matched_spacing_m``
    gives every controller that gap at the cruise speed (``platoon.matched_spacing_m``).

    Every run is checked (:func:`platoon.preflight.check_run`; ``allow_large`` overrides the
    resource limits) before the first starts; with ``overwrite`` the old directory's whole
    contents are replaced when the comparison has finished."""
    import shutil

    from platoon.config import merge_tables
    from platoon.preflight import check_run
    from platoon.rundir import output_dir, replacing, swap_in

    bad = [p for p in protocols if p not in CONTROLLER_NAMES]
    if bad or not protocols:
        close = difflib.get_close_matches(bad[0], CONTROLLER_NAMES, n=1) if bad else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise InputError(
            f"{','.join(bad) or '(empty)'!s} is not allowed{hint}; allowed: "
            f"{', '.join(CONTROLLER_NAMES)} (comma-separated)",
            field="--controllers",
        )
    if len(set(protocols)) != len(protocols):
        raise InputError(f"{','.join(protocols)} names a protocol twice", field="--controllers")
    if matched_spacing_m is not None:
        overrides = merge_tables(overrides or {}, {"platoon": {
            "matched_spacing_m": matched_spacing_m}})
    file = str(experiment)
    data = read_experiment_data(experiment, overrides)
    exp = experiment_from_dict(data, file=file)
    plan = _plan(exp, data, protocols, file, traffic, seeds, reference)
    out = output_dir(None if out is None else Path(out), f"{exp.name}-compare", overwrite)
    for variant in plan.checked:
        check_run(variant, file, allow_large=allow_large)
    target, swap = replacing(out, overwrite)
    team = None
    try:
        team = workers()
        report = _run_plan(team, plan, target, file, exp, quiet, allow_large)
    except BaseException:
        if team is not None:  # no worker writes on into what is removed
            team.stop()
        if swap:
            shutil.rmtree(target, ignore_errors=True)
        raise
    finally:
        if team is not None:
            team.close()
    if swap:
        swap_in(target, out)
        report = out / report.relative_to(target)
    return report


class _Plan:
    """What a comparison runs: its mode, the reference (replay), the runs (label, seed,
    tables) and the experiments checked before anything runs."""

    def __init__(self, mode: str, protocols: list[str], seeds: list[int],
                 reference: str | None, runs: list[tuple[str, int, dict]],
                 checked: list[Experiment], ref_data: dict | None, notes: list[str]):
        self.mode, self.protocols, self.seeds = mode, protocols, seeds
        self.reference, self.runs, self.checked = reference, runs, checked
        self.ref_data, self.notes = ref_data, notes


def _plan(exp: Experiment, data: dict, protocols: list[str], file: str,
          traffic: str | None, seeds: list[int] | None, reference: str | None) -> _Plan:
    traffic_here = on_traffic(exp, file)
    if traffic is not None and traffic not in TRAFFIC_MODES:
        raise InputError(f"{traffic!r} is not allowed; allowed: {', '.join(TRAFFIC_MODES)}",
                         field="--traffic")
    if traffic is not None and not traffic_here:
        raise InputError(f"{traffic!r}: {file} has no traffic to replay or react (its leader "
                         "follows a profile and SUMO drives no other vehicle): every "
                         "controller already meets the same disturbance", field="--traffic")
    mode = (traffic or "replay") if traffic_here else "fixed"
    if seeds is not None and mode != "closed-loop":
        raise InputError(f"{','.join(map(str, seeds))}: seeds vary the traffic, which only "
                         "--traffic closed-loop lets react to each controller (a replay is "
                         "the same for every seed)", field="--seeds")
    if reference is not None and mode != "replay":
        raise InputError(f"{reference!r}: a reference run is recorded only for --traffic "
                         "replay", field="--reference")
    if reference is not None and reference not in CONTROLLER_NAMES:
        raise InputError(f"{reference!r} is not allowed; allowed: "
                         f"{', '.join(CONTROLLER_NAMES)}", field="--reference")
    seeds = list(seeds) if seeds else [exp.seed]
    if len(set(seeds)) != len(seeds):
        raise InputError(f"{','.join(map(str, seeds))} names a seed twice", field="--seeds")
    runs, checked, notes = [], [], []
    for p in protocols:
        own = variant_data(data, p)
        if "spacing_policy" in (data.get("platoon") or {}) and \
                "spacing_policy" not in (own.get("platoon") or {}):
            notes.append(f"{p}: its own spacing policy and defaults (the file's "
                         f"{data['platoon']['spacing_policy']} spacing is not what it "
                         "regulates)")
        for sd in seeds:
            d = dict(own, seed=sd) if mode == "closed-loop" else own
            runs.append((p, sd, d))
            checked.append(experiment_from_dict(d, file=file))
    ref_data = None
    if mode == "replay":
        if reference is None:  # the run the file describes
            reference = exp.controller.protocol
        if reference == "compositional" and exp.controller.order == 3:
            reference = "compositional-3"
        ref_data = variant_data(data, reference)
        ref_data["output"] = dict(ref_data.get("output") or {}, log_every=1)
        checked.insert(0, experiment_from_dict(ref_data, file=file))
    return _Plan(mode, protocols, seeds, reference, runs, checked, ref_data, notes)


def _announce(p: str, res: RunResult, exp: Experiment) -> None:
    from platoon.analysis import run_outcome

    outcome = run_outcome(res.metrics, exp, res.events)
    print(f"{p}: {res.status}. {outcome['text']}")


def _run_dir(target: Path, plan: _Plan, label: str, seed: int) -> Path:
    if len(plan.seeds) > 1:
        return target / "runs" / f"{label}-seed{seed}"
    return target / "runs" / label


def _run_plan(team: Workers | None, plan: _Plan, target: Path, file: str, exp: Experiment,
              quiet: bool, allow_large: bool) -> Path:
    """The runs (the reference first, for a replay), then the reports."""
    from platoon import disturbance
    from platoon.preflight import check_run

    dist = None
    jobs = []
    if plan.mode == "replay":
        ref = experiment_from_dict(plan.ref_data, file=file)
        (res, _view), = _simulate_all(team, [(ref, target / "reference")], file, quiet)
        if not quiet:
            _announce(f"reference ({plan.reference})", res, ref)
        dist = disturbance.record(res.path, target / "reference" / "disturbance",
                                  plan.reference)
        for label, sd, d in plan.runs:
            variant = experiment_from_dict(disturbance.replay_data(d, dist), file=file)
            check_run(variant, file, allow_large=allow_large)
            jobs.append((variant, _run_dir(target, plan, label, sd)))
    else:
        jobs = [(experiment_from_dict(d, file=file), _run_dir(target, plan, label, sd))
                for label, sd, d in plan.runs]
    done = _simulate_all(team, jobs, file, quiet, reports=True)
    if not quiet:
        for (label, sd, _), (res, _) in zip(plan.runs, done, strict=True):
            _announce(label if len(plan.seeds) == 1 else f"{label} seed {sd}", res, exp)
    return _write_report(team, plan, done, target, exp, dist)


def _simulate_all(team: Workers | None, jobs: list[tuple[Experiment, Path]], file: str,
                  quiet: bool, reports: bool = False) -> list[tuple[RunResult, object]]:
    """Simulate ``jobs`` (two at a time in the workers, else here) and, with ``reports``, draw
    each run's report (its figures one task each, as soon as its run is done)."""
    from platoon.analysis.report import _write_run_report, collect, run_report_jobs
    from platoon.preflight import blame_user

    if team is None:
        out = []
        for variant, run_dir in jobs:
            try:
                res, view = _simulate(variant, run_dir, file, quiet)
            except InputError as exc:
                raise blame_user(exc, variant, file) from None
            if reports and variant.output.report:
                _write_run_report(view.run, view)
            out.append((res, view))
        return out
    pool = team.pool
    futures = {_submit(pool, _simulate, v, d, file, quiet): k
               for k, (v, d) in enumerate(jobs)}
    done: dict[int, tuple[RunResult, object]] = {}
    figures = {}
    for fut in as_completed(futures):
        k = futures[fut]
        try:
            done[k] = fut.result()
        except InputError as exc:
            raise blame_user(exc, jobs[k][0], file) from None
        if reports and jobs[k][0].output.report:
            fig_jobs = run_report_jobs(done[k][1])
            figures[k] = (fig_jobs, [pool.submit(job) for job in fig_jobs])
    for k, (fig_jobs, futs) in figures.items():
        view = done[k][1]
        _write_run_report(view.run, view, collect(futs, fig_jobs))
    return [done[k] for k in range(len(jobs))]


def _write_report(team: Workers | None, plan: _Plan, done, target: Path, exp: Experiment,
                  dist) -> Path:
    """The comparison's report: the ranking first (:mod:`platoon.analysis.ranking`), the
    disturbance each controller met, then the per-run figures (the first seed's runs)."""
    from platoon.analysis import ranking as rk
    from platoon.analysis.report import write_comparison_report
    from platoon.fairness import comparison_context

    _save_plan(target, plan, done, dist)
    context = comparison_context(plan, done, exp, dist)
    first = [k for k, (_, sd, _) in enumerate(plan.runs) if sd == plan.seeds[0]]
    views = [done[k][1] for k in first]
    labels = [plan.runs[k][0] for k in first]
    rd_write = target / "ranking.csv"
    from platoon import rundir

    rows = rk.table_rows(context.ranking)
    import csv
    import io

    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    rundir.atomic_write_bytes(rd_write, buf.getvalue().encode())
    rundir.atomic_write_bytes(target / "ranking.md", (rk.markdown(context.ranking) + "\n"
                                                      + context.headline + "\n").encode())
    spread = None
    if len(plan.seeds) > 1:  # the peak figure: median and min-max over the seeds
        spread = {}
        for (label, _, _), (res, _) in zip(plan.runs, done, strict=True):
            spread.setdefault(label, []).append(res.metrics.to_dict())
    return write_comparison_report(
        [v.run.path for v in views], target, labels=labels, title=exp.name, views=views,
        executor=team.pool if team is not None else None, headline=context.headline,
        sections=context.sections, spread=spread)


#: What ``platoon report`` needs to rebuild a comparison's ranking (``comparison.json``).
PLAN_FILE = "comparison.json"


def _save_plan(target: Path, plan: _Plan, done, dist) -> None:
    import dataclasses

    from platoon import rundir

    runs = [{"label": label, "seed": sd, "dir": str(res.path.relative_to(target))}
            for (label, sd, _), (res, _) in zip(plan.runs, done, strict=True)]
    data = {"schema": 1, "mode": plan.mode, "protocols": plan.protocols,
            "seeds": plan.seeds, "reference": plan.reference, "notes": plan.notes,
            "runs": runs, "disturbance": None}
    if dist is not None:
        d = dataclasses.asdict(dist)
        d["directory"] = str(dist.directory.relative_to(target))
        d["source"] = str(dist.source.relative_to(target))
        data["disturbance"] = d
    rundir.write_json(target / PLAN_FILE, data)


def rebuild_report(directory: str | Path) -> Path:
    """``platoon report`` of a comparison directory: its report and ranking from its runs
    and ``comparison.json`` (nothing is simulated).

    Raises
    ------
    InputError
        ``comparison.json`` is unreadable or names a run that is not there.
    """
    import json

    from platoon.analysis import load_run
    from platoon.analysis.metrics import load_metrics
    from platoon.analysis.report import _view, with_empirical_gamma
    from platoon.disturbance import Disturbance

    target = Path(directory)
    try:
        data = json.loads((target / PLAN_FILE).read_text(encoding="utf-8"))
        runs = [(r["label"], int(r["seed"]), target / r["dir"]) for r in data["runs"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"unreadable ({exc}); rerun platoon compare",
                         file=str(target / PLAN_FILE)) from None
    done = []
    for _, _, run_dir in runs:
        run = load_run(run_dir)
        metrics = load_metrics(run)
        done.append((RunResult(run.path, str(metrics.status), metrics),
                     with_empirical_gamma(_view(run))))
    plan = _Plan(data["mode"], data["protocols"], data["seeds"], data.get("reference"),
                 [(label, sd, {}) for label, sd, _ in runs], [], None, data.get("notes", []))
    dist = None
    if data.get("disturbance"):
        d = dict(data["disturbance"])
        d["directory"] = target / d["directory"]
        d["source"] = target / d["source"]
        d["cut_ins"] = tuple(tuple(c) for c in d["cut_ins"])
        d["leader_accel_mps2"] = tuple(d["leader_accel_mps2"])
        dist = Disturbance(**d)
    exp = load_run(runs[0][2]).experiment if runs else None
    import dataclasses

    exp = dataclasses.replace(exp, name=exp.name.rsplit(f"-{runs[0][0]}", 1)[0])
    return _write_report(None, plan, done, target, exp, dist)
