"""A batch as one task of the sweep machinery (local fork server or Dask).

The sweep driver (:mod:`platoon.sweep.driver`) hands a batch of runs to
:func:`execute_batch` as it hands a run to :func:`platoon.sweep.worker.execute_run`: one
child process (forked from the sweep's pre-loaded server, or a fresh interpreter), with
the same isolation, timeout and failure records, and one record per point.  The child
(:func:`run_batch_request`) simulates the points together (:func:`platoon.batch.run_batch`)
and writes ``points.json`` (every point's run record) into the batch's attempt directory,
and, when the runs are kept, each point's run directory into its own attempt directory;
the driver then finishes each point as it finishes a run (``runs/<id>/result.json``), so a
sweep or map killed halfway resumes from the points already finished.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from platoon import rundir as rd
from platoon.batch.plan import plan_batches, unsupported
from platoon.config import Experiment, experiment_from_dict
from platoon.errors import InputError

if TYPE_CHECKING:
    from platoon.sweep.server import ForkServer

#: What the batch child writes into its attempt directory: every point's run record.
POINTS = "points.json"
#: ``process`` of a point's record (how its child was started: ``batch`` + the child's way).
PROCESS = "batch"


def batch_tasks(tasks: Sequence[dict], workers: int, *, keep: bool = True,
                experiments: dict[str, Experiment] | None = None,
                attempt_prefix: str = ".attempt-batch-") -> list[dict]:
    """``tasks`` (the sweep driver's run tasks) with the batchable ones grouped into batch
    tasks (:func:`platoon.batch.plan.plan_batches`); the others are returned as they are.

    Parameters
    ----------
    tasks : run tasks (``run_id``, ``attempt_dir``, ``experiment``, ``file``,
        ``timeout_s``).
    workers : how many batches run at once (batches are balanced over them).
    keep : each point writes its whole run directory (else only its record).
    experiments : the resolved experiments by run id, when the caller has them (else each
        task's is validated again).
    attempt_prefix : how the batches' attempt directories start (beside the runs').

    Returns
    -------
    list of dict
        Run tasks, then batch tasks (``batch``: the point tasks; ``run_id`` names the
        batch, ``attempt_dir`` is its own).
    """
    singles, points, exps = [], [], []
    for task in tasks:
        exp = (experiments or {}).get(task["run_id"])
        if exp is None:
            try:
                exp = experiment_from_dict(task["experiment"], file=task["file"])
            except InputError:
                singles.append(task)  # its own child reports why
                continue
        if unsupported(exp) is not None:
            singles.append(task)
        else:
            points.append(task)
            exps.append(exp)
    out = list(singles)
    for members in plan_batches(exps, workers, positions=keep):
        if len(members) == 1:  # a batch of one is the run itself
            out.append(points[members[0]])
            continue
        group = [dict(points[i], keep=keep) for i in members]
        first = group[0]
        parent = Path(first["attempt_dir"]).parent
        token = Path(first["attempt_dir"]).name.rsplit("-", 1)[-1]
        timeout = first.get("timeout_s")
        out.append({
            "run_id": f"batch-{first['run_id']}+{len(group) - 1}",
            "attempt_dir": str(parent / f"{attempt_prefix}{first['run_id']}-{token}"),
            "file": first["file"],
            "timeout_s": None if timeout is None else timeout * len(group),
            "batch": group,
        })
    return out


def execute_batch(task: dict, server: ForkServer | None = None) -> list[tuple[dict, dict]]:
    """Run a batch task in a child process of its own; one ``(point task, record)`` per
    point, each record as :func:`platoon.sweep.worker.execute_run` makes a run's (with
    ``process = "batch"``).

    A batch whose child failed, crashed or timed out is redone run by run
    (:func:`platoon.sweep.worker.execute_run`, each in its own process, each with the
    per-run timeout): a fault costs the run that has it, as without batches, and the
    others still finish.

    Parameters
    ----------
    task : a batch task of :func:`batch_tasks` (its ``timeout_s`` covers the whole batch).
    server : the sweep's fork server, or None (a fresh interpreter).
    """
    from platoon.sweep.worker import _flatten_metrics, execute_run, run_child

    attempt = Path(task["attempt_dir"])
    request = {
        "run_id": task["run_id"],
        "out": str(attempt),
        "file": task["file"],
        "batch": [{"run_id": p["run_id"], "experiment": p["experiment"], "file": p["file"],
                   "out": p["attempt_dir"] if p.get("keep") else None}
                  for p in task["batch"]],
        "parent_pid": os.getpid(),
    }
    status, error, code, _, _, _ = run_child(request, attempt, task.get("timeout_s"), server)
    host = os.uname().nodename if hasattr(os, "uname") else ""
    done: dict[str, dict] = {}
    if status is None and code == 0:
        try:
            done = {p["run_id"]: p for p in json.loads((attempt / POINTS).read_text())}
        except (OSError, ValueError, KeyError, TypeError):
            done = {}
    if status is not None or code != 0 or len(done) < len(task["batch"]):
        import shutil

        singles = []
        for point in task["batch"]:
            shutil.rmtree(point["attempt_dir"], ignore_errors=True)  # a kept run half-written
            one = {k: v for k, v in point.items() if k != "keep"}
            singles.append((one, execute_run(one, server)))
        return singles
    out = []
    for point in task["batch"]:
        got = done[point["run_id"]]
        if got.get("invalid") is not None:
            out.append((point, {"status": "invalid", "error": got["invalid"], "stderr_tail": "",
                                "returncode": code, "wall_time_s": None, "metrics": {},
                                "host": host, "process": PROCESS}))
            continue
        metrics = got["metrics"]
        rec = {"status": str(metrics.get("status") or "ok"), "error": None,
               "stderr_tail": "", "returncode": code, "wall_time_s": metrics.get("wall_time_s"),
               "metrics": _flatten_metrics(metrics), "host": host, "process": PROCESS}
        if not point.get("keep"):
            rec["record"] = metrics  # the point's metrics.json, kept in its result.json
        out.append((point, rec))
    return out


def run_batch_request(request: dict) -> None:
    """The body of a batch's child: simulate the points, write ``points.json`` (and each
    kept point's run directory)."""
    from platoon.batch.engine import run_batch

    points = request["batch"]
    exps = [experiment_from_dict(p["experiment"], file=p["file"]) for p in points]
    outs = [Path(p["out"]) if p.get("out") else None for p in points]
    results = run_batch(exps, [p["file"] for p in points], out_dirs=outs)
    rd.write_json(Path(request["out"]) / POINTS,
                  [{"run_id": p["run_id"], "invalid": r.reason,
                    "metrics": None if r.metrics is None else r.metrics.to_dict()}
                   for p, r in zip(points, results, strict=True)])
