"""One run of a sweep in its own process, and the record of how it ended.

Process model
-------------
Every run executes in a process of its own, started by :func:`execute_run`, which waits for
it with the per-run timeout and turns its end into a record: exit 0 with ``metrics.json`` ->
the run's own status (``ok``, ``collision``, ``member-lost``...), an exception -> ``failed``
(the child writes the exception's type and message to ``.tmp/error.json``), a signal or a
silent exit -> ``crashed``, the timeout -> ``timeout`` (the child is killed: SIGTERM, then
SIGKILL after 2 s).  The child's stdout/stderr go to ``stdout.log``/``stderr.log`` in its
attempt directory and its temporary files (SUMO's) to ``.tmp/`` there.

Two ways to start that process, same child, same record:

- a fork of the sweep's pre-loaded fork server (:mod:`platoon.sweep.server`), when the
  caller passes one: the local driver does, so a run starts in milliseconds instead of
  paying ~1.2 s of imports;
- a fresh interpreter, ``python -m platoon.sweep --child`` (the request as JSON on stdin):
  Dask tasks (a Dask worker is a daemon process, and each task is independent), and any run
  when the fork server is gone.

Locally a thread pool of ``workers`` threads calls :func:`execute_run`; with ``--scheduler``
the same function is a Dask task on the cluster's workers (the run directories must then be
on a file system the driver shares).  A child asks the kernel to kill it when its parent (the
server, or the caller) dies (``PR_SET_PDEATHSIG``), so a killed driver leaves no orphan runs
behind.  The driver never imports libsumo.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from platoon import rundir as rd
from platoon.errors import terminate_as_interrupt
from platoon.sweep.store import CHILD_TMP, STDERR_LOG, STDOUT_LOG

if TYPE_CHECKING:
    from platoon.sweep.server import ForkServer

STDERR_TAIL_CHARS = 4000
#: Where a child that failed writes its exception (type and message), in ``CHILD_TMP``.
CHILD_ERROR = "error.json"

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


def _child_error(attempt: Path) -> str | None:
    """``Type: message`` of the exception a failed child wrote, or None."""
    try:
        err = json.loads((attempt / CHILD_TMP / CHILD_ERROR).read_text())
        return f"{err['type']}: {err['message']}"
    except (OSError, ValueError, KeyError, TypeError):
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


def child_env(tmp: Path | None = None) -> dict[str, str]:
    """The environment of a run's child (or of the fork server): this process's, with this
    very ``platoon`` package first on ``PYTHONPATH`` (the child runs the code that launched
    it, whatever else is installed) and, given ``tmp``, its temporary files (SUMO's) there,
    so that a killed child leaves nothing in the system's temporary directory.

    Parameters
    ----------
    tmp : the child's temporary directory, or None (the server: each fork sets its own).

    Returns
    -------
    dict
    """
    env = dict(os.environ)
    if tmp is not None:
        env["TMPDIR"] = str(tmp)
    root = str(Path(__file__).resolve().parents[2])
    rest = env.get("PYTHONPATH")
    env["PYTHONPATH"] = root + (os.pathsep + rest if rest else "")
    return env


def run_child(request: dict, attempt: Path, timeout: float | None,
              server: ForkServer | None = None) -> tuple:
    """Start the child of ``request`` (forked from ``server``, else a fresh interpreter),
    wait for it at most ``timeout`` seconds (then SIGTERM, SIGKILL after 2 s) and say how
    it ended: ``(status, error, returncode, wall_time_s, stderr_tail, process)``, where
    ``status`` is ``timeout`` or ``crashed`` when the machinery ended it, else None (the
    caller reads what the child wrote).

    Parameters
    ----------
    request : what the child runs (:func:`run_request`); ``out`` is ``attempt``.
    attempt : the attempt directory (its logs and temporary files go there).
    timeout : seconds, or None.
    server : the sweep's fork server, or None.
    """
    attempt.mkdir(parents=True, exist_ok=True)
    (attempt / CHILD_TMP).mkdir(exist_ok=True)
    started = time.perf_counter()
    status, error, code = None, None, None
    proc = _start_child(request, attempt, server)
    try:
        try:
            if server is not None and not isinstance(proc, subprocess.Popen):
                proc.wait(timeout)
            else:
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
        if status is None and getattr(proc, "lost", False):
            status, error = "crashed", "the sweep's fork server ended while the run was in it"
    finally:
        with _LIVE_LOCK:
            _LIVE.discard(proc)
        if proc.poll() is None and not getattr(proc, "lost", False):
            proc.kill()  # pragma: no cover - interrupted while waiting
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
    return status, error, code, wall, stderr, proc


def child_failure(code: int | None, attempt: Path) -> tuple[str, str]:
    """``(status, error)`` of a child that did not exit 0: ``crashed`` (a signal, or a
    silent exit) or ``failed`` (it wrote its exception)."""
    if code is not None and code < 0:
        try:
            sig = signal.Signals(-code).name
        except ValueError:
            sig = f"signal {-code}"
        return "crashed", f"child process killed by {sig}"
    if _child_error(attempt) is not None:
        return "failed", _child_error(attempt)
    return "crashed", f"child process exited with status {code}"


def execute_run(task: dict, server: ForkServer | None = None) -> dict:
    """Run one experiment in a child process of its own and return its record.

    This is what a local worker thread and a Dask task both call.  The child writes the run
    directory ``task["attempt_dir"]``; its stdout/stderr go to ``stdout.log``/``stderr.log``
    there.  The caller (the sweep driver) writes the record and renames the directory.

    Parameters
    ----------
    task : dict with ``run_id``, ``attempt_dir``, ``experiment``, ``file``, ``timeout_s``.
    server : a running fork server to fork the child from; without one (or when it has
        stopped) the child is a fresh interpreter.

    Returns
    -------
    dict
        ``status``, ``error``, ``stderr_tail``, ``returncode``, ``wall_time_s``, ``metrics``
        (flattened scalars of ``metrics.json``), ``host``, ``process`` (how the child was
        started: ``fork-server`` or ``interpreter``).
    """
    attempt = Path(task["attempt_dir"])
    request = {
        "run_id": task["run_id"],
        "out": str(attempt),
        "file": task["file"],
        "experiment": task["experiment"],
        "parent_pid": os.getpid(),
    }
    status, error, code, wall, stderr, proc = run_child(request, attempt, task.get("timeout_s"),
                                                        server)
    metrics: dict = {}
    if status is None:
        mfile = attempt / rd.METRICS
        if code == 0 and mfile.is_file():
            from platoon.analysis.metrics import read_metrics_json

            try:  # the run's typed record, as the runner wrote it
                record = read_metrics_json(mfile)
                metrics = _flatten_metrics(record.to_dict())
                status = str(record.status or "ok")
            except (OSError, ValueError) as exc:
                status, error = "crashed", f"unreadable metrics.json: {exc}"
        elif code == 0:
            status, error = "crashed", "child exited 0 without writing metrics.json"
        else:
            status, error = child_failure(code, attempt)
    return {
        "status": status,
        "error": error,
        "stderr_tail": stderr if status != "ok" else stderr[-1000:],
        "returncode": code,
        "wall_time_s": wall,
        "metrics": metrics,
        "host": os.uname().nodename if hasattr(os, "uname") else "",
        "process": "interpreter" if isinstance(proc, subprocess.Popen) else "fork-server",
    }


def _start_child(request: dict, attempt: Path, server: ForkServer | None):
    """Fork the run from ``server`` (when it is running) or spawn a fresh interpreter; the
    handle is registered for :func:`kill_live`."""
    from platoon.sweep.server import ForkServerError

    with _LIVE_LOCK:
        if _STOPPING.is_set():
            raise RuntimeError("sweep is stopping")
        proc = None
        if server is not None:
            try:
                proc = server.fork(request)
            except ForkServerError:
                proc = None  # gone: this run (and the next) in a fresh interpreter
        if proc is None:
            with open(attempt / STDOUT_LOG, "wb") as out, open(attempt / STDERR_LOG, "wb") as err:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "platoon.sweep", "--child"],
                    stdin=subprocess.PIPE, stdout=out, stderr=err, start_new_session=True,
                    env=child_env(attempt / CHILD_TMP),
                )
        _LIVE.add(proc)
    return proc


def die_with_parent(parent_pid: int | None) -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; best effort).

    Parameters
    ----------
    parent_pid : the expected parent; when it has already died, exit at once (status 70).
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover
            pass
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(70)  # the parent died before we could arm the death signal


def run_request(request: dict) -> int:
    """Run one request in this (child) process; every failure becomes an exit status.

    Parameters
    ----------
    request : ``run_id``, ``out`` (the attempt directory), ``file``, ``experiment``.

    Returns
    -------
    int
        0 when the run finished (``metrics.json`` written, whatever its physics), 1 when it
        raised (traceback on stderr, type and message in ``.tmp/error.json``).
    """
    terminate_as_interrupt()  # SIGTERM unwinds the run: SUMO's temporary files go
    try:
        if "batch" in request:  # points of a map or an ideal-plant sweep, as one system
            from platoon.batch.worker import run_batch_request

            run_batch_request(request)
            return 0
        from platoon.config import experiment_from_dict
        from platoon.runner import simulate  # looked up now: a test hook may wrap it

        exp = experiment_from_dict(request["experiment"], file=request["file"])
        simulate(exp, Path(request["out"]), file=request["file"], quiet=True)
    except BaseException as exc:  # every failure becomes a record
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        try:
            rd.write_json(Path(request["out"]) / CHILD_TMP / CHILD_ERROR,
                          {"type": type(exc).__name__,
                           "message": str(exc).replace("\n", " ")})
        except OSError:
            pass
        return 1
    return 0


def run_forked(request: dict, parent_pid: int) -> int:
    """The body of a child forked by the fork server: become what a spawned run child is
    (own session, death with the server, logs and temporary files in the attempt directory),
    run the request, and return the exit status for ``os._exit``.

    Parameters
    ----------
    request : as for :func:`run_request`.
    parent_pid : the server's pid.

    Returns
    -------
    int
    """
    import atexit
    import tempfile

    os.setsid()
    die_with_parent(parent_pid)
    attempt = Path(request["out"])
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    for fd, name in ((1, STDOUT_LOG), (2, STDERR_LOG)):
        log = os.open(attempt / name, flags, 0o666)
        os.dup2(log, fd)
        os.close(log)
    tmp = str(attempt / CHILD_TMP)
    os.environ["TMPDIR"] = tmp
    tempfile.tempdir = tmp
    code = run_request(request)
    try:
        atexit._run_exitfuncs()  # what an interpreter's exit would run (temporary files)
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # pragma: no cover
                pass
    return code


def _child_main() -> int:
    """Entry point of one run's spawned child process: the request comes as JSON on stdin."""
    request = json.loads(sys.stdin.buffer.read())
    die_with_parent(request.get("parent_pid"))
    return run_request(request)


def kill_live(grace_s: float = 2.0) -> None:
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


def allow_runs() -> None:
    """Let :func:`execute_run` start children again (after :func:`kill_live`)."""
    _STOPPING.clear()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m platoon.sweep --child`` (one run; request on stdin); returns the exit
    status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--child"]:
        return _child_main()
    print("usage: python -m platoon.sweep --child  (internal; use 'platoon sweep')",
          file=sys.stderr)
    return 2


