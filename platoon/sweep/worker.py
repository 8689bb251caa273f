"""One run of a sweep in its own process, and the record of how it ended.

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

from platoon import rundir as rd
from platoon.errors import terminate_as_interrupt
from platoon.sweep.store import CHILD_TMP, STDERR_LOG, STDOUT_LOG

STDERR_TAIL_CHARS = 4000
_ERROR_MARK = "PLATOON-SWEEP-ERROR: "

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
    root = str(Path(__file__).resolve().parents[2])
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


