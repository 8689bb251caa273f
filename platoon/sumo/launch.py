"""Launching SUMO: the generated additional file (members, vTypes, routes), the command
line, SUMO's console captured into the run's ``sumo.log``, and ``libsumo.start`` with
SUMO's own words on failure."""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

import numpy as np

from platoon.errors import InputError
from platoon.sumo.network import Road
from platoon.sumo.setup import DEFAULT_EMERGENCY_DECEL_MPS2, SumoSetup


def sumo_load_messages(sumocfg: Path, timeout_s: float = 30.0, net: bool = False) -> str:
    """What the ``sumo`` binary of the eclipse-sumo wheel prints when loading ``sumocfg``
    (a plain network file when ``net``)."""
    import subprocess

    from platoon.scenarios import _sumo_tool

    exe, env = _sumo_tool("sumo")
    try:
        out = subprocess.run([str(exe), "-n" if net else "-c", str(sumocfg), "--end", "0",
                              "--no-step-log"],
                             capture_output=True, text=True, env=env, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    text = (out.stderr or "").strip()
    if out.returncode < 0:
        text += f"\n(SUMO crashed loading it: signal {-out.returncode})"
    return text.strip()



def _fmt(x: float) -> str:
    return repr(float(x))


class Console:
    """SUMO's console output (fds 1 and 2, written by its C++ code) into a log file.

    Python's own ``sys.stdout``/``sys.stderr``, where they write to those fds, are pointed
    at duplicates of the original ones meanwhile, so the tool's lines (progress bars,
    messages) still reach the terminal. The file is written under a hidden temporary name
    and renamed into place by :meth:`restore`.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        self.fh = open(self.tmp, "wb")  # noqa: SIM115 - closed in restore()
        self.saved: dict[int, int] = {}
        self.streams: dict[str, object] = {}
        for fd, name in ((1, "stdout"), (2, "stderr")):
            stream = getattr(sys, name)
            try:
                uses_fd = stream.fileno() == fd
            except (AttributeError, OSError, ValueError):  # pytest capsys, StringIO, ...
                uses_fd = False
            self.saved[fd] = os.dup(fd)
            if uses_fd:
                self.streams[name] = stream
                setattr(sys, name, open(os.dup(self.saved[fd]), "w", buffering=1,  # noqa: SIM115
                                        encoding=getattr(stream, "encoding", None) or "utf-8",
                                        errors="replace"))
            os.dup2(self.fh.fileno(), fd)

    def write(self, text: str) -> None:
        self.fh.write(text.encode(errors="replace"))
        self.fh.flush()

    def restore(self) -> None:
        """Give the fds back (idempotent) and rename the log into place."""
        if self.fh.closed:
            return
        try:
            import ctypes

            ctypes.CDLL(None).fflush(None)  # C stdio buffers of SUMO's messages
        except (OSError, AttributeError):
            pass
        for name, stream in self.streams.items():
            getattr(sys, name).close()
            setattr(sys, name, stream)
        for fd, saved in self.saved.items():
            os.dup2(saved, fd)
            os.close(saved)
        self.fh.close()
        os.replace(self.tmp, self.path)




class Members(NamedTuple):
    """The platoon as written into SUMO's additional file (see :func:`write_additional`)."""

    path: Path
    #: per member: the route offset of its start edge plus its ``departPos`` [m]
    base_m: np.ndarray
    #: per member: (edge, lane index, position on the lane [m]) where it is inserted
    starts: list[tuple[str, int, float]]
    #: (member, what was changed) for starts moved out of a junction
    notes: list[tuple[str, str]]


def write_additional(setup: SumoSetup, road: Road, ids: Sequence[str], begin_s: float,
                     workdir: Path) -> Members:
    """Write ``platoon.add.xml`` into ``workdir``: one vType, route and vehicle per member.

    Each member gets its own route, the suffix of the platoon route from the edge holding its
    initial position; a start inside a junction moves to the next edge (noted). Members depart
    at ``begin_s + warmup_s`` with ``insertionChecks="collision"`` (module docstring of
    :mod:`platoon.sumo.plant`).
    """
    s = setup
    lines = ["<additional>"]
    depart = _fmt(begin_s + s.warmup_s)
    base = np.zeros(len(ids))
    starts: list[tuple[str, int, float]] = []
    notes: list[tuple[str, str]] = []
    for i, vid in enumerate(ids):
        x = float(s.initial_positions_m[i])
        k = int(np.searchsorted(road.offsets, x, side="right") - 1)
        pos = x - road.offsets[k]
        if pos > road.lane_lengths[k]:  # inside a junction: start at the next edge
            if k + 1 >= len(road.edges):
                pos = road.lane_lengths[k]
            else:
                shifted = road.offsets[k + 1] - x
                k += 1
                pos = 0.0
                notes.append((vid, f"initial position {x} m lies inside a junction; moved "
                              f"{shifted:.3f} m forward to edge {road.edges[k]!r}"))
        base[i] = road.offsets[k] + pos
        decel = float(s.decel_max_mps2[i])
        attrs = {"emergencyDecel": _fmt(max(decel, DEFAULT_EMERGENCY_DECEL_MPS2)),
                 "speedFactor": "1", "speedDev": "0", **(s.vtype_attrs or {})}
        if i == 0:
            attrs.update(s.leader_vtype_attrs or {})
        if s.member_vtypes and s.member_vtypes[i]:
            attrs.update({k: v if isinstance(v, str) else repr(v)
                          for k, v in s.member_vtypes[i].items()})
        lane = road.lanes[k]
        if s.depart_lanes and s.depart_lanes[i] is not None:
            lane = int(s.depart_lanes[i])
        min_gap = s.min_gap_m
        if s.native is not None and (i > 0 or s.native == "sumo-cacc"):
            native = dict(s.native_vtype)
            if "minGap" in native:
                min_gap = float(native.pop("minGap"))
            if s.native.startswith("cc-"):
                # the CC model's laws read SUMO's gap minus minGap: 0 makes it the gap
                min_gap = 0.0
                native.setdefault("lanesCount", str(1 + max(road.lanes)))
                native["tauEngine"] = _fmt(s.lag_s[i])
            attrs.update(native)
        if s.member_vtype is not None:  # the member's vehicle class (mass, energy model)
            attrs.update(dict(s.member_vtype[i]))
        params = "".join(f'<param key={quoteattr(k)} value={quoteattr(v)}/>'
                         for k, v in (s.member_params[i] if s.member_params else ()))
        more = "".join(f" {k}={quoteattr(v)}" for k, v in attrs.items())
        lines.append(
            f'  <vType id={quoteattr(vid + ".type")} length="{_fmt(s.lengths_m[i])}" '
            f'minGap="{_fmt(min_gap)}" accel="{_fmt(s.accel_max_mps2[i])}" '
            f'decel="{_fmt(decel)}"{more}' + (f">{params}</vType>" if params else "/>"))
        lines.append(f'  <route id={quoteattr(vid + ".route")} '
                     f'edges="{" ".join(road.edges[k:])}"/>')
        lines.append(
            f'  <vehicle id={quoteattr(vid)} type={quoteattr(vid + ".type")} '
            f'route={quoteattr(vid + ".route")} depart="{depart}" '
            f'departLane="{lane}" departPos="{_fmt(pos)}" '
            f'departSpeed="{_fmt(s.initial_speeds_mps[i])}" insertionChecks="collision"/>')
        starts.append((road.edges[k], lane, pos))
    lines.append("</additional>")
    path = Path(workdir) / "platoon.add.xml"
    path.write_text("\n".join(lines) + "\n")
    return Members(path, base, starts, notes)


def sumo_command(setup: SumoSetup, road: Road, additional: Path, workdir: Path,
                 background: Sequence[Path] = ()) -> list[str]:
    """The ``libsumo.start`` command line of a run (SUMO's messages go to
    ``workdir/sumo-errors.log``; without background traffic an empty route file in
    ``workdir`` replaces the configuration's). A plain network starts with ``-n``, its
    route files and the ``background`` trips (``--route-files``)."""
    s = setup
    workdir = Path(workdir)
    adds = [str(p) for p in road.additional_files] + [str(additional)]
    if s.net_file is not None:  # a plain network (platoon.sumo.plain)
        cmd = ["sumo", "-n", str(s.net_file), "--additional-files", ",".join(adds)]
        routes = [str(p) for p in road.route_files] + [str(p) for p in background]
        if s.background_traffic and routes:
            cmd += ["--route-files", ",".join(routes)]
    else:
        cmd = ["sumo", "-c", str(s.sumocfg), "--additional-files", ",".join(adds)]
    if not s.background_traffic and s.net_file is None:
        # the platoon alone: none of the configuration's routes
        empty = workdir / "no-traffic.rou.xml"
        empty.write_text("<routes/>\n")
        cmd += ["--route-files", str(empty)]
    cmd += [
           "--step-length", _fmt(s.step_s), "--seed", str(s.seed),
           "--step-method.ballistic", "true",
           "--collision.action", s.collision_action,
           "--collision.mingap-factor", _fmt(s.collision_mingap_factor),
           "--collision.check-junctions", "true" if s.check_junctions else "false",
           "--time-to-teleport", _fmt(s.time_to_teleport_s),
           "--no-step-log", "true", "--duration-log.disable", "true",
           "--error-log", str(workdir / "sumo-errors.log")]
    if s.fcd_output is not None:
        cmd += ["--fcd-output", str(s.fcd_output)]
    if s.emission_output is not None:
        cmd += ["--emission-output", str(s.emission_output)]
    return cmd + list(s.extra_args)


def sumo_messages(workdir: Path | None) -> str:
    """What SUMO wrote to ``workdir/sumo-errors.log`` (empty when nothing or no file)."""
    if workdir is None:
        return ""
    try:
        return (Path(workdir) / "sumo-errors.log").read_text(errors="replace").strip()
    except OSError:
        return ""


def start_libsumo(cmd: list[str], workdir: Path, console: Console | None,
                  sumocfg: Path) -> tuple:
    """``libsumo.start(cmd)``, with SUMO's own words in the error when it refuses.

    Errors while loading are printed by SUMO's C++ code on the process's stderr (fd 2) before
    ``--error-log`` is in effect; libsumo's exception says only "Process Error". So fd 2 is
    captured during the start, and echoed into ``console`` (or stderr) when the start
    succeeds.

    Returns
    -------
    tuple
        What ``libsumo.start`` returned (API level, ``"SUMO 1.28.0"``).

    Raises
    ------
    InputError
        SUMO refused the configuration (its messages follow the first line).
    """
    import libsumo

    captured = Path(workdir) / "sumo-start.log"
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(captured, "wb") as fh:
            os.dup2(fh.fileno(), 2)
        try:
            version = tuple(libsumo.start(cmd))
            failure = None
        except (libsumo.TraCIException, libsumo.FatalTraCIError) as exc:
            failure = exc
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    text = captured.read_text(errors="replace").strip()
    if failure is not None:
        try:
            libsumo.close()
        except Exception:  # noqa: BLE001 - nothing was running
            pass
        text = text or sumo_messages(workdir)
        raise InputError(f"SUMO refused to start: {failure}"
                         + (f"\nSUMO said:\n{text}" if text else ""), file=str(sumocfg))
    if text:
        if console is not None:
            console.write(text + "\n")
        else:
            print(text, file=sys.stderr)
    return version
