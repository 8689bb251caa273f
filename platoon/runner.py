"""Run one experiment on its plant and write the run directory.

Per step: read the plant's snapshot, let the (noisy) sensing and the V2V link say what each
vehicle knows, evaluate the protocol for all N vehicles in one call, saturate to the vehicle
limits, drive the leader by its profile, and advance the plant; the logger records the
snapshot with the command applied over the step and the acceleration the plant realised.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from platoon import __version__, datafault
from platoon import rundir as rd
from platoon.comms import CutInLink, CutIns, Sensing, V2VLink, build_link
from platoon.config import (
    NATIVE_PROTOCOLS,
    PEER_PROTOCOLS,
    SUMO_MODEL_HEADWAY_S,  # noqa: F401 - re-exported (it was defined here)
    Experiment,
    desired_offsets,
    experiment_from_dict,
    initial_state,
    load_experiment,
    spacing_policy,
    to_dict,
)
from platoon.control import (
    CommandStage,
    build_protocol,
    comms_record,
    fallback_events,
    log_columns,
    protocol_graphs,
)
from platoon.divergence import divergence
from platoon.energy import energy_meter, traction_limit
from platoon.errors import InputError
from platoon.ideal import IdealPlant
from platoon.leader import LeaderProfile, leader_profile
from platoon.leader_drive import leader_drive
from platoon.maneuvers import MEMBERSHIP_COLUMNS, Timeline, expand
from platoon.plant import Event, Plant
from platoon.signals import ideal_note, start_signals

if TYPE_CHECKING:
    from platoon.analysis.metrics import Metrics


@dataclass(frozen=True)
class RunResult:
    """A finished run: its directory, status and metrics; data load as DataFrames."""

    path: Path
    status: str
    #: the run record, as written to ``metrics.json`` (typed sections; also a mapping); None
    #: when :func:`simulate` was asked for no record
    metrics: Metrics | None

    @property
    def trajectories(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / rd.TRAJECTORIES)

    @property
    def events(self) -> pd.DataFrame:
        return pd.read_csv(self.path / rd.EVENTS)

    @property
    def experiment(self) -> Experiment:
        return load_experiment(self.path / rd.CONFIG)


def make_plant(exp: Experiment, file: str = "<experiment>", out_dir: Path | None = None) -> Plant:
    """The plant the experiment names, set to its initial state."""
    x0, v0 = initial_state(exp)
    if exp.plant == "ideal":
        traction = traction_limit(exp)  # power-limited acceleration (vehicle classes)
        leader_state = None
        if exp.actuation.leader_lag_s == 0 and exp.leader.drive == "profile" and (
                traction is None or not traction.limited[0]):
            prof = leader_profile(exp)
            leader_state = lambda t: (x0[0] + prof.distance(t), prof.speed(t))  # noqa: E731
        return IdealPlant(
            x0, v0, np.asarray(exp.platoon.length_m), exp.step_s,
            integrator=exp.ideal.integrator, lag_s=np.asarray(exp.actuation.lag_s, float),
            leader_state=leader_state, ids=tuple(exp.platoon.ids),
            lag_model=exp.actuation.lag_model, traction=traction,
            accel_limits=(-np.asarray(exp.platoon.decel_max_mps2, float),
                          np.asarray(exp.platoon.accel_max_mps2, float)),
        )
    from platoon.preflight import with_partial_outputs
    from platoon.sumo import SumoPlant, sumo_setup  # the SUMO plant is loaded only when asked for

    return SumoPlant(with_partial_outputs(sumo_setup(exp, file, out_dir)))


def _profile_command(exp: Experiment, leader: LeaderProfile, step_start: list):
    """``leader.drive = "profile"``: ``(t, v_0) -> u_0`` of :func:`_leader_command` (the
    leader's own speed does not enter)."""
    command = _leader_command(exp, leader, step_start)
    return lambda t, v0: command(t)


def _leader_command(exp: Experiment, leader: LeaderProfile, step_start: list):
    """The leader's acceleration command at time ``t``: its profile's, as written.

    A sampled plant (SUMO, ideal ``zoh``) holds the command over the step, so the leader is
    commanded the profile's mean acceleration over the step, ``(v_L(t + h) - v_L(t)) / h``
    (the profile's own acceleration wherever it is constant over the step): with no leader
    lag its speed follows the profile at every step end.  It is not a speed tracker: the
    leader's measured speed does not enter, so the disturbance is the one the file
    describes.  The ``rk4`` plant evaluates the profile's own derivative at every stage (and,
    without leader lag, resets the leader onto its profile at step ends)."""
    if exp.leader.profile == "traffic":
        return lambda t: np.nan
    if exp.plant == "ideal" and exp.ideal.integrator == "rk4":
        return leader.accel
    h = exp.step_s
    end = [None, 0.0]  # (t, v_L(t)) of the last step's end: usually this step's start

    def command(t: float) -> float:
        t0 = step_start[0]
        v0 = end[1] if end[0] == t0 else leader.speed(t0)
        t1 = t0 + h
        v1 = leader.speed(t1)
        end[0], end[1] = t1, v1  # v_L is a pure function of t: reusing its value is exact
        return (v1 - v0) / h

    return command


def simulate(
    exp: Experiment,
    out_dir: Path,
    *,
    file: str = "<experiment>",
    quiet: bool = True,
    hook=None,
    report: bool | None = None,
    record: bool = True,
    law_hook=None,
) -> RunResult:
    """Run ``exp`` and write ``out_dir`` (created; existing run files are replaced atomically).

    ``hook(k, snapshot)``, when given, is called every step (tests and sweeps use it to inject
    faults); a snapshot it returns is used instead of the plant's (checked as a plant
    reading: :mod:`platoon.datafault`). ``report``: write ``report.html`` (default: as
    ``[output] report`` says; ``platoon compare`` passes False and has the report drawn
    beside its next run).
    ``record=False`` skips the run record (no ``metrics.json``, no report; ``metrics`` is
    None): for benchmarks that time the step alone.  ``law_hook(t, protocol)``, when given,
    is called every step just before the law is evaluated (tests read the graph it acts on).
    """
    out_dir = Path(out_dir)
    file_exp = exp  # what config.toml records; the run's vehicles include the joiners
    exp = expand(exp)
    leader = leader_profile(exp)
    if (note := ideal_note(exp)) is not None:
        print(f"platoon: note: {file}: {note}", file=sys.stderr)
    protocol = build_protocol(exp, leader, file)
    plant = make_plant(exp, file, out_dir)  # validates the SUMO setup before anything is written
    split = exp.plant == "sumo" and exp.platoon.at_signal == "split"  # at signals (issue 26)
    timeline = Timeline(exp, plant.events) if exp.maneuvers or split else None
    if timeline is not None:
        plant.set_predecessors(timeline.pred)
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    n = exp.n
    nan_row = np.full(n, np.nan)
    lo = -np.asarray(exp.platoon.decel_max_mps2, float)
    hi = np.asarray(exp.platoon.accel_max_mps2, float)
    # the CC model's engine (lag_model "plexe" on a sampled plant) takes the command unbounded
    # below and clamps its own output (platoon.plant.DiscreteLag): clip the command above only
    floor_cmd = lo
    if exp.actuation.lag_model == "plexe" and (exp.plant == "sumo"
                                               or exp.ideal.integrator == "zoh"):
        floor_cmd = np.full(n, -np.inf)
    spacing, headway = spacing_policy(exp)
    step_start = [0.0]
    lead_cmd = leader_drive(exp, leader) or _profile_command(exp, leader, step_start)
    link = None
    c = exp.comms
    if c.enabled:
        link = build_link(exp, desired_offsets(exp), protocol_graphs(protocol))
    elif exp.controller.protocol in PEER_PROTOCOLS:
        # the peers are V2V laws: without a channel model, an ideal one (a packet every step,
        # no delay, no loss), so that they read the leader's command too
        link = V2VLink(n, exp.step_s, offsets=desired_offsets(exp),
                       beacon_acceleration=c.beacon_acceleration)
        link.listen(*protocol_graphs(protocol))
    if link is not None and timeline is not None:
        # the radar and the ages of information follow the members
        link.set_predecessors(timeline.pred)
    native = exp.controller.protocol in NATIVE_PROTOCOLS
    third = protocol.order == 3 or getattr(protocol, "uses_acceleration", False)
    cut_ins = CutIns(spacing) if exp.plant == "sumo" else None
    cut_link = CutInLink(cut_ins) if cut_ins is not None else None
    if link is not None:
        link.cut_ins = cut_ins
    sensing = Sensing(n, exp.sensing.position_noise_m, exp.sensing.speed_noise_mps, exp.seed)
    every = exp.output.log_every
    started = time.perf_counter()
    logger = None
    signals = splitter = None
    meter = None
    status = "ok"
    diverged = fault = None
    sumo_leader = exp.leader.profile == "traffic"  # SUMO drives it: it has no command
    try:
        with plant:
            try:
                snap = plant.start()
            except BaseException:
                if created:  # refused at start (e.g. SUMO's own checks): leave nothing behind
                    shutil.rmtree(out_dir, ignore_errors=True)
                raise
            rd.write_toml(out_dir / rd.CONFIG, to_dict(file_exp))
            signals = start_signals(exp, plant, leader, snap)  # None: no signals on the route
            if signals is not None:
                lead_cmd = signals.leader_command(lead_cmd)
                if split:
                    splitter = signals.splitter(timeline)
            meter = energy_meter(exp, getattr(plant, "traction", None))  # vehicle classes
            logged = tuple(snap.extra) if meter is None else \
                (*(c for c in snap.extra if c not in meter.consumes), *meter.columns)
            if timeline is not None:  # the membership each row was controlled with
                logged += tuple(c for c in MEMBERSHIP_COLUMNS if c not in logged)
            columns = log_columns(link, protocol)  # age of information, fallback state
            logger = rd.TrajectoryLogger(out_dir / rd.TRAJECTORIES, n, spacing, lo, hi,
                                         extra=(*logged, *columns(None)), headway_s=headway)
            last_u = None
            # SUMO's speeds stop at 0 (the ideal plant has none)
            stage = CommandStage(n, floor_cmd, hi, link, exp.step_s, exp.plant == "sumo")
            raw, sent = stage.raw, stage.sent  # the step's command, the packets' content
            noisy = sensing.active

            def policy(t: float, x: np.ndarray, v: np.ndarray, acc: np.ndarray) -> np.ndarray:
                if noisy:
                    x = x + sensing.dx
                    v = v + sensing.dv
                lk = link
                if link is not None:
                    link.at(t)
                elif cut_ins is not None and cut_ins.active:
                    lk = cut_link
                if third:
                    a = protocol.accel(t, x, v, link=lk, a=acc)
                else:
                    a = protocol.accel(t, x, v, link=lk)
                head = 0
                if timeline is not None:  # vehicles outside the laws: their own commands
                    mask, own = timeline.commands(x, v, *radar)
                    a = np.where(mask, own, a)
                    head = timeline.head  # a front join hands the profile to the joiner
                    if splitter is not None:  # heads of parts split off obey the signals
                        a = splitter.cap(t, x, v, a)
                return stage(a, head, lead_cmd(t, v[head]), v)

            switching = hasattr(protocol, "events")
            bar = _progress(exp.steps, quiet, exp.name)
            source = datafault.SUMO_READ if exp.plant == "sumo" else datafault.PLANT_READ
            gaps = timeline is None  # with manoeuvres a car that follows no one has no gap
            fault = datafault.read_fault(snap.time_s, snap, snap.extra.get("cut_in"), source,
                                         gaps)
            for k in range(exp.steps if fault is None else 0):
                if hook is not None and (given := hook(k, snap)) is not None:
                    snap = given
                    if (fault := datafault.read_fault(snap.time_s, snap, snap.extra.get(
                            "cut_in"), source, gaps)) is not None:
                        break
                t = snap.time_s
                step_start[0] = t
                x_meas, v_meas = snap.position_m, snap.speed_mps
                if splitter is not None:
                    splitter.step(t, snap)
                if timeline is not None:
                    snap = _membership_step(timeline, t, snap, plant, protocol, link, cut_ins,
                                            exp, file)
                    radar = (snap.extra["radar_gap_m"], snap.extra["radar_speed_mps"],
                             snap.extra["sumo_leader"])
                if law_hook is not None:
                    law_hook(t, protocol)
                if cut_ins is not None:
                    cut_ins.update(snap.extra)
                if noisy:
                    sensing.begin_step()
                    x_meas, v_meas = x_meas + sensing.dx, v_meas + sensing.dv
                if third:
                    protocol.record(t, x_meas, v_meas, snap.accel_mps2)
                else:
                    protocol.record(t, x_meas, v_meas)
                if link is not None:
                    # the packet's content: the measured state and the last command, for a
                    # leader SUMO drives its realised acceleration (:mod:`platoon.datafault`)
                    if last_u is not None and (fault := datafault.beacon_command(
                            last_u, snap.accel_mps2, sumo_leader, t)) is not None:
                        break
                    link.begin_step(k, t, x_meas, v_meas, snap.accel_mps2, last_u)
                stage.begin_step()
                new = plant.advance(policy)
                if signals is not None and new is not None:
                    signals.after_step(new)
                    if splitter is not None:
                        splitter.after_step(new.time_s)
                last_u = sent
                if native:  # what SUMO's own controllers commanded (plant.native_commands)
                    raw[1:] = plant.native_commands[1:]
                extra = snap.extra if meter is None else meter.step(snap, new)
                if k % every == 0:
                    logger.log(t, snap.position_m, snap.speed_mps,
                               new.accel_mps2 if new is not None else nan_row, raw,
                               snap.gap_m, columns(extra))
                if switching:
                    plant.events.extend(fallback_events(protocol, exp.platoon.ids))
                if bar is not None:
                    bar.update(1)
                if new is None:
                    status = plant.status
                    break
                if (found := _diverged(t, new, raw, spacing, exp, timeline)) is not None:
                    # a NaN read from SUMO or received over V2V is a data fault, not the law's
                    fault = _data_fault(t, new, exp, link, cut_ins, timeline)
                    if fault is None:
                        diverged = found
                        who = exp.platoon.ids[found.vehicle]
                        plant.events.append(Event(float(t), "diverged", who, "", found.reason))
                    break
                snap = new
            if fault is not None:
                status = "data-fault"
                plant.events.append(Event(float(fault.time_s), "data-fault",
                                          exp.platoon.ids[fault.vehicle], "",
                                          fault.text(tuple(exp.platoon.ids))))
            elif diverged is not None:
                status = "diverged"
            if bar is not None:
                bar.close()
            logger.close()
    except BaseException:
        if logger is not None:
            logger.abort()
        rd.drop_partials(out_dir)
        raise
    finally:
        if out_dir.is_dir() and (out_dir / rd.CONFIG).exists():
            rd.write_events(out_dir / rd.EVENTS, plant.events)
    rd.publish_partials(out_dir)  # SUMO's own outputs, complete now that SUMO has closed
    wall = time.perf_counter() - started
    if not record:
        return RunResult(out_dir, status, None)
    from platoon.analysis.signals import signal_section

    comms = comms_record(link if c.enabled else None, protocol)
    metrics = _metrics(out_dir, exp).with_run(
        status=status,
        wall_time_s=wall,
        platoon_version=__version__,
        sumo_version=list(getattr(plant, "version", None) or []) or None,
        diverged=diverged.as_metrics(tuple(exp.platoon.ids)) if diverged else None,
        comms=None if comms is None else
        {**comms, "leader_beacon": datafault.leader_beacon_text(sumo_leader)},
        data_fault=fault.as_metrics(tuple(exp.platoon.ids)) if fault else None,
        signals=(signal_section(signals, out_dir / rd.TRAJECTORIES) if signals is not None
                 else {"note": note} if note is not None else None),
    )
    from platoon.analysis import run_outcome  # what ended the run, and when (issue 13)

    if meter is not None:  # the energy of every step, whatever log_every logged
        metrics = metrics.with_run(energy=meter.section(metrics.energy))
    metrics = metrics.with_run(
        outcome=run_outcome(metrics, exp, pd.read_csv(out_dir / rd.EVENTS)))
    if timeline is not None:
        from platoon.analysis.maneuvers import maneuver_metrics

        metrics = metrics.with_run(maneuvers=maneuver_metrics(
            timeline.record(float(snap.time_s)), out_dir / rd.TRAJECTORIES, exp))
    rd.write_json(out_dir / rd.METRICS, metrics.to_dict())
    if exp.output.report if report is None else report:
        _report(out_dir)
    return RunResult(out_dir, status, metrics)


def _diverged(t: float, new, raw: np.ndarray, spacing: np.ndarray, exp: Experiment,
              timeline: Timeline | None = None):
    """What the divergence check finds in the step that started at ``t``, or None."""
    # the followers' commands: the law's, or what SUMO's own controllers commanded
    law = raw
    x, v = new.position_m, new.speed_mps
    if timeline is not None:  # only the laws' commands; vehicles gone at an exit are no sign
        law = np.where(timeline.in_law, raw, 0.0)
        x, v = np.nan_to_num(x), np.nan_to_num(v)
    return divergence(t, x, v, law, new.gap_m - spacing)


def _data_fault(t: float, new, exp: Experiment, link, cut_ins, timeline=None):
    """When the divergence check fails: a non-finite value SUMO returned (``new``), or one
    the laws received (the link's held packets, the radar of a stranger ahead), found first
    (:mod:`platoon.datafault`); None when the inputs were finite (the law itself diverged).
    The ideal plant's own state is the law's doing, not data; with manoeuvres a vehicle gone
    at an exit reads NaN by design, so SUMO's readings are not searched there."""
    if exp.plant == "sumo" and timeline is None and \
            (found := datafault.read_fault(t, new)) is not None:
        return found
    if link is not None and (found := datafault.received_fault(t, link.received())) is not None:
        return found
    if cut_ins is not None and cut_ins.active:
        return datafault.radar_fault(t, cut_ins.cut, cut_ins.gap, cut_ins.speed)
    return None


def _membership_step(timeline: Timeline, t: float, snap, plant, protocol, link, cut_ins,
                     exp: Experiment, file: str):
    """The manoeuvres of one step: advance the timeline, rewire the law, the link and the
    cut-in bookkeeping when the membership changed, move the offsets of gaps that open or
    close; the snapshot returned carries the membership it was controlled with (gaps to
    the current predecessors, ``platoon_id``, ``member_index``, ``desired_gap_m``)."""
    from platoon.control import rewire

    moved = timeline.ramp(exp.step_s)  # before the step: a new edge starts from its gap
    timeline.step(t, snap, plant)
    if timeline.changed or moved:
        offsets = timeline.offsets()
        if timeline.changed:
            timeline.changed = False
            timeline.graphs += rewire(protocol, exp, timeline.membership, offsets, file)
            plant.set_predecessors(timeline.pred)
            if link is not None:
                link.set_predecessors(timeline.pred)
            if cut_ins is not None:
                cut_ins.set_membership(timeline.pred, timeline.membership.order,
                                       timeline.gap_ref)
        else:
            protocol.offsets = offsets
        if link is not None:
            link.offsets = offsets
        if cut_ins is not None:
            cut_ins.spacing = timeline.gap_ref
    x = snap.position_m
    pred = timeline.pred
    gap = np.full(exp.n, np.nan)
    f = pred >= 0
    gap[f] = x[pred[f]] - x[f] - np.asarray(exp.platoon.length_m, float)[pred[f]]
    extra = dict(snap.extra)
    extra["platoon_id"] = timeline.platoon_id.astype(float)
    extra["member_index"] = timeline.member_index.astype(float)
    extra["predecessor"] = pred.astype(float)
    extra["desired_gap_m"] = timeline.desired_gap(snap.speed_mps)
    return dataclasses.replace(snap, gap_m=gap, extra=extra)


def _metrics(out_dir: Path, exp: Experiment) -> Metrics:
    """Metrics streamed from the written Parquet one row group at a time: memory stays
    bounded whatever the run's length."""
    from platoon.analysis import run_metrics_from_parquet

    events = pd.read_csv(out_dir / rd.EVENTS)
    return run_metrics_from_parquet(out_dir / rd.TRAJECTORIES, exp, events)


def _report(out_dir: Path) -> None:
    try:
        from platoon.analysis.report import write_run_report
    except ImportError:  # pragma: no cover
        return
    write_run_report(out_dir)


def _progress(total: int, quiet: bool, name: str):
    if quiet or total < 2000:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit="step", leave=False)


def run_experiment(
    experiment: Experiment | str | Path,
    out_dir: str | Path,
    *,
    overrides: dict | None = None,
    quiet: bool = True,
    allow_large: bool = False,
) -> RunResult:
    """Run an experiment (object or TOML path) into ``out_dir``; the Python face of
    ``platoon run``.

    The run is checked first (:func:`platoon.preflight.check_run`: leader CSV, protocol,
    SUMO road, resource estimate; ``allow_large`` overrides the resource limits)."""
    from platoon.preflight import check_run

    if isinstance(experiment, Experiment):
        exp, file = experiment, "<experiment>"
        if overrides:
            raise InputError("overrides apply to experiment files only")
    else:
        file = str(experiment)
        exp = load_experiment(experiment, overrides)
    check_run(exp, file, allow_large=allow_large)
    return simulate(exp, Path(out_dir), file=file, quiet=quiet)


def with_protocol(exp: Experiment, protocol: str, file: str = "<experiment>") -> Experiment:
    """The same experiment under another controller of
    :data:`platoon.config.CONTROLLER_NAMES` (:func:`platoon.config.variant_data` on the
    experiment's resolved fields), validated again.

    A resolved experiment no longer says which spacing fields its file left to the protocol:
    its spacing policy is kept when ``protocol`` is designed for it, else ``protocol`` gets
    its own policy and defaults (:func:`platoon.config.protocol_defaults`).  ``platoon
    compare`` builds its variants from the file itself, where that is known."""
    from platoon.config import variant_data

    return experiment_from_dict(variant_data(to_dict(exp), protocol), file=file)
