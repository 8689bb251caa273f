"""A pre-loaded fork server: the runs of a local sweep start in milliseconds, not seconds.

A fresh interpreter pays ~1.2 s of imports (numpy, pandas, pyarrow, scipy, the platoon
modules, libsumo, matplotlib) before its run simulates anything; on the paper's saturated
scale sweep that was 59 % of each run's wall time.  So a local sweep spawns one server
process (a fresh interpreter, never a fork of the driver, which may hold threads), which
imports everything a run needs — libsumo included, but it never starts a simulation — and
then forks one child per run.  The child is what a spawned run child was: its own session,
its own ``stdout.log``/``stderr.log``, ``TMPDIR`` inside its attempt directory, killed by
the kernel when the server dies, SIGTERM unwinding the run; a libsumo abort or hang costs
only that child.

Protocol (one JSON object per line; the server's stdin and stdout are the two pipes)::

    server -> driver  {"ready": true, "pid": P, "missing": [...], "threads": 1}
    driver -> server  {"op": "run", "id": I, "request": {...}}
    server -> driver  {"id": I, "pid": CHILD_PID}
    driver -> server  {"op": "signal", "id": I, "signal": 15}   (ignored once reaped)
    server -> driver  {"id": I, "exit": CODE}                  (negative: killed by a signal)

The server signals only children it has not reaped, so a pid reused by the system is never
hit.  When its stdin closes (the driver is done, or died) it stops its children (SIGTERM,
then SIGKILL) and exits; when the driver dies the kernel kills the server
(``PR_SET_PDEATHSIG``) and, through the same mechanism, every child.
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from typing import IO, Any

#: Modules every run imports (directly or on its first call).
PRELOAD = ("platoon.config", "platoon.runner", "platoon.analysis", "platoon.divergence",
           "platoon.analysis.frequency", "platoon.preflight", "platoon.sweep.worker")
#: Modules a run on the SUMO plant imports (libsumo is imported, never started).
PRELOAD_SUMO = ("platoon.sumo", "platoon.sumo.setup", "platoon.sumo.network",
                "platoon.scenarios", "libsumo", "sumolib")
#: Modules a run that writes its report imports.
PRELOAD_REPORT = ("platoon.analysis.report", "matplotlib.figure", "matplotlib.ticker",
                  "matplotlib.backends.backend_agg")  # the report imports matplotlib lazily
#: The server's command: without the working directory on ``sys.path`` (``-c`` puts it
#: first), so that the ``platoon`` on ``PYTHONPATH`` — the driver's own — is the one served
#: even when the sweep is started from another checkout.
_SERVE = ("import sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]; "
          "from platoon.sweep.server import serve; sys.exit(serve(sys.argv[1:]))")
#: Seconds the driver waits for the server to finish its imports.
START_TIMEOUT_S = 120.0
#: Seconds a SIGKILLed child has to be reported ended before its server is killed.
KILL_WAIT_S = 10.0
#: Seconds between SIGTERM and SIGKILL when the server stops its children.
STOP_GRACE_S = 2.0


class ForkServerError(RuntimeError):
    """The fork server could not start or stopped answering.

    Attributes
    ----------
    reason : what went wrong.
    stderr : what the server wrote to its stderr (may be empty).
    """

    def __init__(self, reason: str, stderr: str = ""):
        self.reason = reason
        self.stderr = stderr
        super().__init__(reason)


def preload_for(experiments: Sequence[dict]) -> tuple[str, ...]:
    """The modules the server imports for runs of these (TOML-shaped) experiments.

    Parameters
    ----------
    experiments : the resolved experiments of the runs to be forked.

    Returns
    -------
    tuple of str
    """
    mods = list(PRELOAD)
    if any(e.get("plant") == "sumo" for e in experiments):
        mods += PRELOAD_SUMO
    if any((e.get("output") or {}).get("report", True) for e in experiments):
        mods += PRELOAD_REPORT
    return tuple(mods)


# --------------------------------------------------------------------------- driver side


class ForkedChild:
    """A run child forked by the server, with the part of :class:`subprocess.Popen`'s
    interface the sweep uses (``pid``, ``returncode``, ``poll``, ``wait``, ``terminate``,
    ``kill``).

    ``returncode`` is ``None`` while it runs; when the server itself ended first it stays
    ``None`` and :attr:`lost` is true.
    """

    def __init__(self, server: ForkServer, ident: int):
        self._server = server
        self.id = ident
        self.pid: int | None = None
        self.returncode: int | None = None
        self.lost = False
        self._ended = threading.Event()

    def _end(self, code: int | None, lost: bool = False) -> None:
        self.returncode = code
        self.lost = lost
        self._ended.set()

    def poll(self) -> int | None:
        return self.returncode

    def ended(self) -> bool:
        """Whether the child has ended (or the server was lost)."""
        return self._ended.is_set()

    def wait(self, timeout: float | None = None) -> int | None:
        if not self._ended.wait(timeout):
            raise subprocess.TimeoutExpired(f"forked run {self.id}", timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if not self._ended.is_set():
            self._server._send({"op": "signal", "id": self.id, "signal": int(sig)})

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL the child; a server that does not report its end within
        :data:`KILL_WAIT_S` is killed itself (the kernel then kills its children)."""
        self.send_signal(signal.SIGKILL)
        if not self._ended.wait(KILL_WAIT_S):
            self._server.abort()


class ForkServer:
    """The driver's handle on a running fork server (see the module docstring).

    Parameters
    ----------
    preload : modules the server imports before it reports ready.
    env : the server's environment (its children inherit it, ``TMPDIR`` aside).
    wait : wait here for the server to be ready (else call :meth:`wait_ready` before
        :meth:`fork`; the driver does other work while the server imports).

    Raises
    ------
    ForkServerError
        With ``wait``: the server did not report ready (it died, or took too long).
    """

    def __init__(self, preload: Sequence[str], env: dict[str, str], *, wait: bool = True):
        self._t0 = time.perf_counter()
        self._err: IO[bytes] = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _SERVE, str(os.getpid()), *preload],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err,
            start_new_session=True, env=env,
        )
        self._write_lock = threading.Lock()
        self._lock = threading.Lock()
        self._children: dict[int, ForkedChild] = {}
        self._next = 0
        self._alive = False  # until ready
        self._reader: threading.Thread | None = None
        #: The server's ready report (``pid``, ``missing`` preloads, ``threads``).
        self.ready: dict[str, Any] = {}
        #: Seconds from spawning the server to its report that every import is done.
        self.start_s: float | None = None
        if wait:
            self.wait_ready()

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Wait until the server has imported everything and may fork.

        Raises
        ------
        ForkServerError
            It died, took longer than ``timeout_s`` or is not safe to fork (the server is
            then stopped).
        """
        if self.ready:
            return
        try:
            ready = _read_line(self._proc.stdout, timeout_s)
        except BaseException:  # SIGTERM/SIGINT of the driver while the server starts
            self.close()
            raise
        if ready is None or not ready.get("ready") or ready.get("threads") != 1:
            reason = (_silence(self._proc, timeout_s) if ready is None else
                      f"refused to serve ({ready})")
            said = self.stderr()
            self.close()
            raise ForkServerError(reason, said)
        self.ready = ready
        self.start_s = time.perf_counter() - self._t0
        self._alive = True
        self._reader = threading.Thread(target=self._read, name="platoon-forkserver",
                                        daemon=True)
        self._reader.start()

    @property
    def alive(self) -> bool:
        """Whether the server still answers."""
        return self._alive and self._proc.poll() is None

    def stderr(self) -> str:
        """What the server wrote to its stderr so far."""
        try:
            self._err.seek(0)
            return self._err.read().decode(errors="replace")
        except (OSError, ValueError):
            return ""

    def fork(self, request: dict) -> ForkedChild:
        """Ask the server to fork a child running ``request``; the child's pid and exit
        arrive on the returned handle.

        Raises
        ------
        ForkServerError
            The server is gone (the caller may run the request another way).
        """
        with self._lock:
            if not self.alive:
                raise ForkServerError("is no longer running", self.stderr())
            self._next += 1
            child = ForkedChild(self, self._next)
            self._children[child.id] = child
        self._send({"op": "run", "id": child.id, "request": request})
        return child

    def _send(self, message: dict) -> None:
        data = (json.dumps(message) + "\n").encode()
        try:
            with self._write_lock:
                self._proc.stdin.write(data)
                self._proc.stdin.flush()
        except (OSError, ValueError):  # the server died; the reader ends its children
            self._alive = False

    def _read(self) -> None:
        for line in self._proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:  # pragma: no cover - the server writes only JSON lines
                continue
            with self._lock:
                child = self._children.get(msg.get("id"))
            if child is None:
                continue
            if "pid" in msg:
                child.pid = msg["pid"]
            elif "exit" in msg:
                with self._lock:
                    self._children.pop(child.id, None)
                child._end(msg["exit"])
        self._alive = False
        with self._lock:
            lost = list(self._children.values())
            self._children.clear()
        for child in lost:  # the kernel kills them with the server (PR_SET_PDEATHSIG)
            child._end(None, lost=True)

    def abort(self) -> None:
        """Kill the server now; every child still running dies with it and is reported
        lost."""
        self._alive = False
        self._proc.kill()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the server: it stops any child still running (SIGTERM, then SIGKILL) and
        exits; killed when it does not within ``timeout_s``, or at once while it is still
        importing (it has no children then)."""
        self._alive = False
        if not self.ready and self._proc.poll() is None:
            self._proc.kill()
        try:
            self._proc.stdin.close()
        except OSError:  # pragma: no cover - already broken
            pass
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._reader is not None:
            self._reader.join(timeout_s)
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        self._err.close()

    def __enter__(self) -> ForkServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _silence(proc: subprocess.Popen, timeout_s: float) -> str:
    code = proc.poll()
    return (f"did not start within {timeout_s:g} s" if code is None else
            f"exited with status {code} before it was ready")


def _read_line(stream: IO[bytes], timeout_s: float) -> dict | None:
    """The next JSON line of ``stream`` within ``timeout_s``, or None."""
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    try:
        if not sel.select(timeout_s):
            return None
    finally:
        sel.close()
    line = stream.readline()
    try:
        return json.loads(line) if line else None
    except ValueError:
        return None


# --------------------------------------------------------------------------- server side


def serve(argv: Sequence[str]) -> int:
    """The server's main loop (``argv``: the driver's pid, then the modules to preload).

    Returns
    -------
    int
        The exit status (0 when the driver closed the request pipe).
    """
    from platoon.sweep.worker import die_with_parent

    requests, replies = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)
    os.dup2(2, 1)  # nothing but the protocol reaches the driver's pipe
    os.close(null)
    die_with_parent(int(argv[0]))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver decides (its own session)
    missing = []
    for name in argv[1:]:
        try:
            importlib.import_module(name)
        except Exception as exc:  # the child imports it (or fails) itself  # noqa: BLE001
            missing.append(f"{name}: {type(exc).__name__}: {exc}")
    gc.collect()
    gc.freeze()  # children do not copy the pages of objects the collector would visit
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    signal.signal(signal.SIGTERM, _exit_on_signal)
    server = _Server(requests, replies, (requests, replies, wake_r, wake_w))
    server.reply({"ready": True, "pid": os.getpid(), "missing": missing,
                  "threads": threading.active_count()})
    sel = selectors.DefaultSelector()
    sel.register(requests, selectors.EVENT_READ)
    sel.register(wake_r, selectors.EVENT_READ)
    buf = b""
    try:
        while True:
            for key, _ in sel.select():
                if key.fd == wake_r:
                    os.read(wake_r, 4096)
                    continue
                data = os.read(requests, 65536)
                if not data:
                    return 0
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    server.handle(json.loads(line))
            server.reap()
    finally:
        sel.close()
        server.stop()


def _exit_on_signal(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


class _Server:
    def __init__(self, requests: int, replies: int, own_fds: tuple[int, ...]):
        self.replies = replies
        self.own_fds = own_fds
        self.pids: dict[int, int] = {}  # run id -> pid, until reaped
        self.ids: dict[int, int] = {}  # pid -> run id

    def reply(self, message: dict) -> None:
        data = (json.dumps(message) + "\n").encode()
        while data:
            data = data[os.write(self.replies, data):]

    def handle(self, msg: dict) -> None:
        if msg.get("op") == "signal":
            pid = self.pids.get(msg["id"])
            if pid is not None:  # not reaped yet: the pid is still our child's
                try:
                    os.kill(pid, msg["signal"])
                except ProcessLookupError:  # pragma: no cover - a zombie
                    pass
            return
        ident = msg["id"]
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:
            code = 70
            try:
                self._become_child()
                from platoon.sweep.worker import run_forked

                code = run_forked(msg["request"], parent)
            finally:
                os._exit(code)
        self.pids[ident] = pid
        self.ids[pid] = ident
        self.reply({"id": ident, "pid": pid})

    def _become_child(self) -> None:
        signal.set_wakeup_fd(-1)
        for fd in self.own_fds:
            os.close(fd)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def reap(self) -> None:
        while self.ids:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:  # pragma: no cover
                return
            if pid == 0:
                return
            ident = self.ids.pop(pid, None)
            if ident is None:  # pragma: no cover - not a run
                continue
            del self.pids[ident]
            self.reply({"id": ident, "exit": os.waitstatus_to_exitcode(status)})

    def stop(self) -> None:
        """SIGTERM every child still running, SIGKILL after the grace period."""
        for pid in self.ids:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:  # pragma: no cover
                pass
        deadline = time.monotonic() + STOP_GRACE_S
        while self.ids and time.monotonic() < deadline:
            try:
                pid, _ = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:  # pragma: no cover
                break
            if pid:
                self.ids.pop(pid, None)
            else:
                time.sleep(0.02)
        for pid in self.ids:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):  # pragma: no cover
                pass
