#!/usr/bin/env python
"""Co-simulation cost of ``platoon``: is the Python layer small next to SUMO itself?

Run ``python benchmarks/cosim.py`` (about 6-9 minutes on 2 cores) or ``--quick`` (about 2).
See ``benchmarks/README.md`` for what every case measures.  Every SUMO measurement runs in
its own *spawned* subprocess (libsumo holds one simulation per process); the driver never
imports libsumo.  Cases are interleaved in rounds (a, b, b_sub, c, d, then the next N, ...)
so machine noise hits all of them alike, and medians with min-max are reported.

Internal worker mode: ``python benchmarks/cosim.py --worker CASE --n N --steps S``
prints one JSON line.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SCENARIOS = REPO / "sumo_scenarios"

STEP_S = 0.1
LENGTH_M = 4.0          # short vehicles and gaps so that N = 1000 fits on the 12 km highway
SPACING_M = 4.0
DEPART_POS_M = 10_000.0  # leader's front bumper; N = 1000 occupies 10 000 .. 2 004 m
SPEED_MPS = 20.0
AMPLITUDE_MPS = 1.0      # leader: SPEED_MPS + AMPLITUDE_MPS sin(2 pi FREQ_HZ t)
FREQ_HZ = 0.1
WARM_STEPS = 20          # steps after insertion that are not timed


# ----------------------------------------------------------------------------- experiment


def experiment_dict(n: int, steps: int, *, plant: str = "sumo", scenario: str = "highway",
                    depart_pos_m: float = DEPART_POS_M, speed_mps: float = SPEED_MPS,
                    log_every: int = 1, integrator: str = "rk4",
                    amplitude: float = AMPLITUDE_MPS, report: bool = False) -> dict:
    """The benchmark platoon: compositional law, predecessor following, sinusoidal leader."""
    d = {
        "name": f"bench-{plant}-{n}",
        "plant": plant,
        "duration_s": round(steps * STEP_S, 6),
        "step_s": STEP_S,
        "seed": 1,
        "platoon": {"size": n, "length_m": LENGTH_M, "spacing_m": SPACING_M,
                    "min_gap_m": 2.0, "accel_max_mps2": 2.6, "decel_max_mps2": 4.5},
        "leader": {"profile": "sinusoid", "speed_mps": speed_mps, "amplitude_mps": amplitude,
                   "frequency_hz": FREQ_HZ, "start_s": 0.0},
        "controller": {"protocol": "compositional", "topology": "predecessor",
                       "L1": {"kind": "linear", "gain": 1.0},
                       "L2": {"kind": "linear", "gain": 1.0}},
        "ideal": {"integrator": integrator},
        "output": {"log_every": log_every, "report": report},
        "base_dir": str(REPO),
    }
    if plant == "sumo":
        d["sumo"] = {"scenario": scenario, "depart_pos_m": depart_pos_m}
    return d


def _experiment(n: int, steps: int, **kw):
    from platoon.config import experiment_from_dict

    return experiment_from_dict(experiment_dict(n, steps, **kw))


def _sumo_command(exp, tmp: Path):
    """The exact SUMO command line and additional file that ``SumoPlant.start`` uses.

    Built with the plant's own launch functions (:mod:`platoon.sumo.launch`) so that cases a,
    b and d drive the very same SUMO configuration as the full platoon step c.
    """
    from platoon.sumo import read_road, sumo_command, sumo_setup, write_additional

    setup = sumo_setup(exp, out_dir=tmp)
    road = read_road(setup)
    members = write_additional(setup, road, setup.vehicle_ids, 0.0, tmp)
    return sumo_command(setup, road, members.path, tmp), setup


# ----------------------------------------------------------------------------- workers


def _insert(api, setup) -> list[str]:
    """Step until every member is on the road; give each the plant's modes."""
    ids = list(setup.vehicle_ids)
    veh = api.vehicle
    present = set()
    for _ in range(200):
        api.simulationStep()
        for vid in ids:
            if vid not in present and veh.getSpeed(vid) > -1e9:
                present.add(vid)
                veh.setLaneChangeMode(vid, setup.lane_change_mode)
                veh.setSpeedMode(vid, setup.speed_mode)
        if len(present) == len(ids):
            return ids
    raise RuntimeError(f"only {len(present)} of {len(ids)} members inserted")


def _ref_accel(k: int) -> float:
    """The benchmark leader's acceleration at step ``k`` (sinusoid, as in case c)."""
    return 2 * math.pi * FREQ_HZ * AMPLITUDE_MPS * math.cos(2 * math.pi * FREQ_HZ * k * STEP_S)


def _pd_targets(np, k: int, x, v, n: int, dt: float) -> list[float]:
    """Speed commands of loops b: the leader's profile acceleration, and for the followers a PD
    law on the odometer difference (the spacing error) and the relative speed."""
    u = np.full(n, _ref_accel(k))
    u[1:] += 0.5 * (x[:-1] - x[1:]) + (v[:-1] - v[1:])
    return np.maximum(v + u * dt, 0.0).tolist()


def _loop_b(api, ids, steps: int, np, k0: int = 0) -> tuple[float, float]:
    """The minimal controlled loop: read every member's speed and position, command setSpeed,
    step.  Every member gets the leader's acceleration (feed-forward), so the platoon moves
    like the one of case c (SUMO's step costs more when speeds change).  Returns the wall
    and CPU time of ``steps`` steps."""
    veh = api.vehicle
    get_speed, get_dist, set_speed = veh.getSpeed, veh.getDistance, veh.setSpeed
    step = api.simulationStep
    n = len(ids)
    x = np.empty(n)
    v = np.empty(n)
    dt = STEP_S
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(k0, k0 + steps):
        for i, vid in enumerate(ids):
            v[i] = get_speed(vid)
            x[i] = get_dist(vid)
        # a trivial vectorised law that holds the formation: getDistance is the odometer
        # (0 at insertion, where every gap is the desired one), so x[i-1] - x[i] is the
        # spacing error; PD on it and on the relative speed
        for vid, tv in zip(ids, _pd_targets(np, k, x, v, n, dt), strict=True):
            set_speed(vid, tv)
        step()
    return time.perf_counter() - t0, time.process_time() - c0


def _loop_b_sub(api, ids, steps: int, np, k0: int = 0) -> tuple[float, float]:
    """Loop b with the reads through variable subscriptions (one batched call per step)."""
    from traci import constants as tc

    veh = api.vehicle
    for vid in ids:
        veh.subscribe(vid, (tc.VAR_SPEED, tc.VAR_DISTANCE))
    set_speed = veh.setSpeed
    step = api.simulationStep
    n = len(ids)
    dt = STEP_S
    step()
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(k0, k0 + steps):
        res = veh.getAllSubscriptionResults()
        v = np.array([res[vid][tc.VAR_SPEED] for vid in ids])
        x = np.array([res[vid][tc.VAR_DISTANCE] for vid in ids])
        for vid, tv in zip(ids, _pd_targets(np, k, x, v, n, dt), strict=True):
            set_speed(vid, tv)
        step()
    return time.perf_counter() - t0, time.process_time() - c0


def _replay_flushes(rundir, exp, path: Path, flushes: list) -> list:
    """Steady-state flushes for a run too short to have any: log the run's own rows again
    (cycled) into a fresh logger for three row groups; its flushes after the first."""
    import numpy as np
    import pandas as pd

    df = pd.read_parquet(path)
    n = exp.n
    steps = len(df) // n
    col = {c: df[c].to_numpy().reshape(steps, n) for c in df.columns}
    extra = tuple(c for c in df.columns if c not in rundir.COLUMNS)
    p = exp.platoon
    lo, hi = -np.asarray(p.decel_max_mps2, float), np.asarray(p.accel_max_mps2, float)
    target = path.with_name("replay.parquet")
    first = len(flushes)
    if "spacing_m" in inspect.signature(rundir.TrajectoryLogger).parameters:
        logger = rundir.TrajectoryLogger(target, n, np.asarray(p.spacing_m, float), lo, hi,
                                         extra=extra)
        for k in range(3 * logger.chunk):
            j = k % steps
            logger.log(col["time_s"][j, 0], col["position_m"][j], col["speed_mps"][j],
                       col["accel_mps2"][j], col["command_mps2"][j], col["gap_m"][j],
                       {c: col[c][j] for c in extra})
    else:  # a tree from before 2026-12-15 (--compare): the logger took every column
        logger = rundir.TrajectoryLogger(target, n, extra)
        names = [c for c in df.columns if c not in ("time_s", "vehicle", "saturated")]
        for k in range(3 * logger.chunk):
            j = k % steps
            logger.log(col["time_s"][j, 0], col["saturated"][j],
                       **{c: col[c][j] for c in names})
    logger.close()
    return [f for f in flushes[first:] if f[4] > 0 and f[3] == logger.chunk * n]


def worker(case: str, n: int, steps: int, warm: int) -> dict:
    import numpy as np

    out: dict = {"case": case, "n": n, "steps": steps,
                 "affinity": sorted(os.sched_getaffinity(0))}
    tmp = Path(tempfile.mkdtemp(prefix="platoon-bench-"))
    if case in ("a", "b", "b_sub", "d"):
        exp = _experiment(n, warm + steps + 10)
        cmd, setup = _sumo_command(exp, tmp)
        if case == "d":
            import sumo
            import traci

            binary = os.path.join(sumo.SUMO_HOME, "bin", "sumo")
            t_start = time.perf_counter()
            traci.start([binary, *cmd[1:]])
            api = traci
        else:
            import libsumo

            t_start = time.perf_counter()
            libsumo.start(cmd)
            api = libsumo
        ids = _insert(api, setup)
        out["startup_s"] = time.perf_counter() - t_start
        if case == "a":
            for _ in range(warm):
                api.simulationStep()
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(steps):
                api.simulationStep()
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        elif case == "b_sub":
            _loop_b(api, ids, warm, np)
            wall, cpu = _loop_b_sub(api, ids, steps, np, warm + 1)
        else:
            _loop_b(api, ids, warm, np)
            wall, cpu = _loop_b(api, ids, steps, np, warm)
        out["members_at_end"] = sum(1 for vid in ids if api.vehicle.getSpeed(vid) > -1e9)
        out["collisions"] = len(api.simulation.getCollisions())
        api.close()
    elif case in ("c", "c_ideal"):
        import platoon.runner
        from platoon import rundir
        from platoon.runner import simulate

        # the run's record (read back from the written Parquet after the loop) is not part of
        # the step, and at N = 1e5 it takes minutes: skipped in the timing cases only
        if "record" in inspect.signature(simulate).parameters:
            no_record = {"record": False}
        else:  # a tree from before issue 16 (--compare): no seam, its metrics stubbed out
            no_record = {}
            platoon.runner._metrics = lambda *args, **kw: {}

        # Parquet row groups are flushed every ~65536 rows (every 655 steps at N = 100), so a
        # short window may hold no flush: time every flush and amortise it per row instead.
        # A logger's first flush also initialises the Parquet writer (measured ~2x the
        # per-row cost of later ones): that is start-up, like loading SUMO, so the per-row
        # cost is taken from full row groups after the first (replayed if the run has none).
        flushes: list[tuple[float, float, float, int, int]] = []
        flush = rundir.TrajectoryLogger._flush

        def timed_flush(self):
            rows = self._k * self.n
            index = getattr(self, "_bench_flushes", 0)
            self._bench_flushes = index + 1
            t0, c0 = time.perf_counter(), time.process_time()
            flush(self)
            flushes.append((t0, time.perf_counter() - t0, time.process_time() - c0, rows,
                            index))

        rundir.TrajectoryLogger._flush = timed_flush

        plant = "sumo" if case == "c" else "ideal"
        exp = _experiment(n, warm + steps + 2, plant=plant)
        stamps: dict[int, tuple[float, float]] = {}

        def hook(k, snap):
            if k == warm or k == warm + steps:
                stamps[k] = (time.perf_counter(), time.process_time())

        t_start = time.perf_counter()
        res = simulate(exp, tmp / "run", hook=hook, **no_record)
        out["status"] = res.status
        if len(stamps) != 2:
            raise RuntimeError(f"run ended early: {res.status}")
        wall = stamps[warm + steps][0] - stamps[warm][0]
        cpu = stamps[warm + steps][1] - stamps[warm][1]
        inside = [f for f in flushes if stamps[warm][0] <= f[0] < stamps[warm + steps][0]]
        chunk = max(1, 65536 // n)  # TrajectoryLogger's rows per group
        steady = [f for f in flushes if f[3] == chunk * n and f[4] > 0]
        out["flush_source"] = "run"
        if not steady:
            steady = _replay_flushes(rundir, exp, tmp / "run" / rundir.TRAJECTORIES, flushes)
            out["flush_source"] = "replay"
        per_row_wall = sum(f[1] for f in steady) / sum(f[3] for f in steady)
        per_row_cpu = sum(f[2] for f in steady) / sum(f[3] for f in steady)
        out["flush_us_per_row"] = per_row_wall * 1e6
        out["flush_cpu_us_per_row"] = per_row_cpu * 1e6
        out["first_flush_us_per_row"] = flushes[0][1] / max(flushes[0][3], 1) * 1e6
        out["flushes_in_window"] = len(inside)
        wall += -sum(f[1] for f in inside) + per_row_wall * steps * n
        cpu += -sum(f[2] for f in inside) + per_row_cpu * steps * n
        out["total_s"] = time.perf_counter() - t_start
    elif case == "ideal_plant":
        # the plant alone: RK4 with a policy that returns a preallocated array
        from platoon.ideal import IdealPlant

        x0 = -np.arange(n) * (LENGTH_M + SPACING_M)
        plant = IdealPlant(x0, np.full(n, SPEED_MPS), np.full(n, LENGTH_M), STEP_S, "rk4")
        zero = np.zeros(n)
        plant.start()
        for _ in range(warm):
            plant.advance(lambda t, x, v, a: zero)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            plant.advance(lambda t, x, v, a: zero)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    elif case == "ideal_policy":
        # plant + the compositional law evaluated at every RK4 stage, no logging
        from platoon.control import build_protocol
        from platoon.leader import leader_profile
        from platoon.runner import make_plant

        exp = _experiment(n, warm + steps + 2, plant="ideal")
        prof = leader_profile(exp)
        proto = build_protocol(exp, prof)
        plant = make_plant(exp)
        lo = -np.asarray(exp.platoon.decel_max_mps2)
        hi = np.asarray(exp.platoon.accel_max_mps2)

        def policy(t, x, v, a=None):
            u = np.clip(proto.accel(t, x, v), lo, hi)
            u[0] = prof.accel(t)
            return u

        snap = plant.start()
        for k in range(warm + steps):
            if k == warm:
                t0, c0 = time.perf_counter(), time.process_time()
            proto.record(snap.time_s, snap.position_m, snap.speed_mps)
            snap = plant.advance(policy)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    else:
        raise SystemExit(f"unknown case {case!r}")
    out["wall_s"] = wall
    out["cpu_s"] = cpu  # this process only (for d: the TraCI client, not SUMO)
    out["us_per_vehicle_step"] = wall / (steps * n) * 1e6
    out["cpu_us_per_vehicle_step"] = cpu / (steps * n) * 1e6
    out["maxrss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def memory_worker(plant: str, n: int, duration_s: float, log_every: int,
                  side_file: str | None = None, report: bool = False) -> dict:
    """Peak RSS of one ``simulate`` run: during stepping (read in the hook at the last step)
    and for the whole call (stepping + the metrics computed from the written file, and the
    run's report when ``report``, as ``platoon run`` does by default)."""
    from platoon.runner import simulate

    steps = int(round(duration_s / STEP_S))
    if plant == "sumo":
        # ring: 2.5 km single lane loop, route long enough for an hour at 20 m/s
        kw = {"plant": "sumo", "scenario": "ring", "depart_pos_m": 2000.0}
    else:
        kw = {"plant": "ideal"}
    exp = _experiment(n, steps, log_every=log_every, report=report, **kw)
    seen: dict[str, float] = {}

    def rss() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def hook(k, snap):
        if k == 0:
            seen["start_mib"] = rss()
            seen["t0"] = time.perf_counter()
        elif k == steps - 1:
            seen["stepping_peak_mib"] = rss()
            seen["stepping_s"] = time.perf_counter() - seen.pop("t0")
            if side_file:  # the driver may stop the run during the metrics phase
                Path(side_file).write_text(json.dumps(seen))

    tmp = Path(tempfile.mkdtemp(prefix="platoon-mem-"))
    t = time.perf_counter()
    res = simulate(exp, tmp / "run", hook=hook)  # the record too: it is part of the memory
    seen["total_s"] = time.perf_counter() - t
    seen["run_peak_mib"] = rss()
    f = tmp / "run" / "trajectories.parquet"
    seen["parquet_mib"] = f.stat().st_size / 2**20
    seen.update(status=res.status, plant=plant, n=n, duration_s=duration_s, steps=steps,
                log_every=log_every, report=report)
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    return seen


def profile_worker(n: int, steps: int, warm: int, top: int) -> dict:
    """cProfile of the stepping loop of case c only (enabled in the hook)."""
    import cProfile
    import io
    import pstats

    from platoon.runner import simulate

    exp = _experiment(n, warm + steps + 2)
    prof = cProfile.Profile()
    stamps = {}

    def hook(k, snap):
        if k == warm:
            stamps["t0"] = time.perf_counter()
            prof.enable()
        elif k == warm + steps:
            prof.disable()
            stamps["t1"] = time.perf_counter()

    tmp = Path(tempfile.mkdtemp(prefix="platoon-prof-"))
    simulate(exp, tmp / "run", hook=hook, record=False)
    buf = io.StringIO()
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats("tottime").print_stats(top)
    return {"text": buf.getvalue(), "wall_s": stamps["t1"] - stamps["t0"], "n": n,
            "steps": steps}


# ----------------------------------------------------------------------------- driver


#: ``--compare TREE``: cases marked ``*`` import ``platoon``/``controllers`` from TREE
COMPARE: str | None = None


def _spawn(args: list[str], pin: bool = False, timeout: float = 900, alt: bool = False) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), *args]
    if pin:
        cmd = ["taskset", "-c", "0", *cmd]
    env = dict(os.environ, PLATOON_SCENARIOS=str(SCENARIOS), PYTHONHASHSEED="0")
    if alt:
        env["PYTHONPATH"] = COMPARE
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return json.loads(lines[-1])


def _summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "runs": values}


def _fmt(s: dict | None, digits: int = 3) -> str:
    if not s:
        return "-"
    return f"{s['median']:.{digits}g} [{s['min']:.{digits}g}-{s['max']:.{digits}g}]"


#: Timed steps of cases a, b, c (the leader starts 2 km before the highway's end: case a,
#: with the cars left to SUMO, reaches it within 500 steps).
LIBSUMO_STEPS = 300


def sumo_steps(case: str, n: int, quick: bool) -> int:
    """Timed steps per case: the longest window the road holds, fewer on the slow TraCI
    socket."""
    if case == "d":
        s = max(10, min(300, 10_000 // n))
    else:
        s = LIBSUMO_STEPS
    return max(10, s // 3) if quick else s


def _case(name: str) -> tuple[str, bool]:
    """``c*`` -> (``c``, alternative tree)."""
    return name.rstrip("*"), name.endswith("*")


def run_sumo_rounds(ns: list[int], rounds: int, quick: bool, log) -> dict:
    cases = ["a", "b", "b_sub", "c", "d"] + (["c*"] if COMPARE else [])
    raw: dict[str, list[dict]] = {}
    for r in range(rounds):
        # alternate the order between rounds so no case is always first after a heavy one
        order = cases if r % 2 == 0 else cases[::-1]
        for n in ns:
            for case in order:
                key = f"{case}@{n}"
                name, alt = _case(case)
                res = _spawn(["--worker", name, "--n", str(n),
                              "--steps", str(sumo_steps(name, n, quick)),
                              "--warm", str(WARM_STEPS)], alt=alt)
                raw.setdefault(key, []).append(res)
                log(f"round {r + 1}/{rounds} {key:10s} {res['us_per_vehicle_step']:9.3f} "
                    "us/veh-step")
        # pinned pair at N = 100: both SUMO and the client on core 0
        pinned = ["a", "b", "c", "d"] + (["c*"] if COMPARE else [])
        for case in (pinned if r % 2 == 0 else pinned[::-1]):
            key = f"{case}@100 pinned"
            name, alt = _case(case)
            res = _spawn(["--worker", name, "--n", "100",
                          "--steps", str(sumo_steps(name, 100, quick)),
                          "--warm", str(WARM_STEPS)], pin=True, alt=alt)
            raw.setdefault(key, []).append(res)
            log(f"round {r + 1}/{rounds} {key:10s} {res['us_per_vehicle_step']:9.3f} "
                "us/veh-step")
    return raw


def ratio_stats(raw: dict, num: str, den: str, clock: str = "wall") -> dict | None:
    """Ratio per round (the two cases ran side by side in the same round), then summary.

    ``clock``: ``wall`` (perf_counter) or ``cpu`` (process_time of the measuring process)."""
    if num not in raw or den not in raw:
        return None
    key = "us_per_vehicle_step" if clock == "wall" else "cpu_us_per_vehicle_step"
    vals = [a[key] / b[key] for a, b in zip(raw[num], raw[den], strict=False)]
    return _summary(vals)


def run_ideal(ns: list[int], rounds: int, quick: bool, log) -> dict:
    raw: dict[str, list[dict]] = {}
    for r in range(rounds):
        for n in ns:
            steps = int(max(30, min(500, 2e7 / n / 40)))
            if quick:
                steps = max(20, steps // 3)
            cases = ["ideal_plant", "ideal_policy", "c_ideal"]
            if COMPARE:
                cases += ["ideal_policy*", "c_ideal*"]
            for case in cases:
                name, alt = _case(case)
                res = _spawn(["--worker", name, "--n", str(n), "--steps", str(steps),
                              "--warm", "5"], alt=alt)
                raw.setdefault(f"{case}@{n}", []).append(res)
                log(f"round {r + 1}/{rounds} {case}@{n:<7d} "
                    f"{res['us_per_vehicle_step']:9.4f} us/veh-step")
    return raw


def _spawn_capped(args: list[str], cap_mib: float, timeout: float = 1800) -> dict:
    """Run a memory worker; kill it when its RSS exceeds ``cap_mib`` (the shared machine
    must not run out of memory) and report how far it got."""
    import psutil

    side = Path(tempfile.mkstemp(prefix="platoon-mem-", suffix=".json")[1])
    cmd = [sys.executable, str(Path(__file__).resolve()), *args, "--side-file", str(side)]
    env = dict(os.environ, PLATOON_SCENARIOS=str(SCENARIOS))
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env, cwd=REPO)
    proc = psutil.Process(p.pid)
    peak, killed, t0 = 0.0, False, time.perf_counter()
    while p.poll() is None:
        try:
            peak = max(peak, proc.memory_info().rss / 2**20)
        except psutil.Error:
            break
        if peak > cap_mib or time.perf_counter() - t0 > timeout:
            p.kill()  # our own child, by pid
            killed = True
            break
        time.sleep(0.1)
    out, err = p.communicate()
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if lines and not killed:
        res = json.loads(lines[-1])
    else:
        try:
            res = json.loads(side.read_text() or "{}")
        except (OSError, ValueError):
            res = {}
        if not killed:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-3000:]}")
        res.update(run_peak_mib=None, killed_above_mib=cap_mib, observed_rss_mib=peak,
                   phase="metrics" if "stepping_peak_mib" in res else "stepping")
    side.unlink(missing_ok=True)
    return res


def run_memory(quick: bool, log, cap_mib: float) -> list[dict]:
    runs = []
    plan = [("ideal", 1000, 360.0, 1, False), ("ideal", 1000, 3600.0, 1, False),
            ("ideal", 1000, 3600.0, 10, False), ("ideal", 1000, 3600.0, 1, True),
            ("sumo", 100, 360.0, 1, False), ("sumo", 100, 3600.0, 1, False)]
    if quick:
        plan = [("ideal", 1000, 60.0, 1, False), ("ideal", 1000, 360.0, 1, False),
                ("ideal", 1000, 360.0, 1, True),
                ("sumo", 100, 60.0, 1, False), ("sumo", 100, 360.0, 1, False)]
    for plant, n, dur, every, report in plan:
        res = _spawn_capped(["--memory", plant, "--n", str(n), "--duration", str(dur),
                             "--log-every", str(every)] + (["--report"] if report else []),
                            cap_mib)
        res.update(plant=plant, n=n, duration_s=dur, log_every=every, report=report)
        runs.append(res)
        whole = (f"{res['run_peak_mib']:.0f} MiB" if res.get("run_peak_mib")
                 else f"> {cap_mib:.0f} MiB (stopped in the {res['phase']} phase)")
        log(f"memory {plant} N={n} {dur:.0f} s log_every={every} report={report}: stepping peak "
            f"{res.get('stepping_peak_mib', float('nan')):.0f} MiB "
            f"({res.get('stepping_s', float('nan')):.0f} s), whole run {whole}")
    return runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 round, fewer steps, short memory")
    ap.add_argument("--rounds", type=int, default=None, help="rounds of the SUMO cases (3)")
    ap.add_argument("--ns", default="10,100,1000", help="platoon sizes of the SUMO cases")
    ap.add_argument("--ideal-ns", default="1000,10000,100000")
    ap.add_argument("--skip", default="", help="comma list of: sumo,ideal,memory")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    ap.add_argument("--mem-cap", type=float, default=3072,
                    help="MiB; a memory run above this is stopped (default 3072)")
    ap.add_argument("--side-file", help=argparse.SUPPRESS)
    ap.add_argument("--profile", type=int, metavar="N", help="cProfile case c at N and exit")
    ap.add_argument("--compare", metavar="TREE",
                    help="also run c (and the ideal cases) with platoon/controllers imported "
                         "from TREE (a patched copy of the repository), as c*")
    # worker modes
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--memory", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=100, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=300, help=argparse.SUPPRESS)
    ap.add_argument("--warm", type=int, default=WARM_STEPS, help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=360.0, help=argparse.SUPPRESS)
    ap.add_argument("--log-every", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--report", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--top", type=int, default=30, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    os.environ.setdefault("PLATOON_SCENARIOS", str(SCENARIOS))
    global COMPARE
    if a.compare:
        COMPARE = str(Path(a.compare).resolve())
    if a.worker:
        print(json.dumps(worker(a.worker, a.n, a.steps, a.warm)))
        return 0
    if a.memory:
        print(json.dumps(memory_worker(a.memory, a.n, a.duration, a.log_every, a.side_file,
                                       a.report)))
        return 0
    if a.profile:
        print(_profile_text(a))
        return 0

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    rounds = a.rounds or (1 if a.quick else 3)
    skip = set(filter(None, a.skip.split(",")))
    ns = [int(v) for v in a.ns.split(",")]
    ideal_ns = [int(v) for v in a.ideal_ns.split(",")]
    results: dict = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(),
                    "loadavg_at_start": os.getloadavg()},
        "settings": {"step_s": STEP_S, "length_m": LENGTH_M, "spacing_m": SPACING_M,
                     "depart_pos_m": DEPART_POS_M, "speed_mps": SPEED_MPS,
                     "warm_steps": WARM_STEPS, "rounds": rounds, "quick": a.quick,
                     "compare_tree": COMPARE},
    }
    t_all = time.perf_counter()
    if "sumo" not in skip:
        raw = run_sumo_rounds(ns, rounds, a.quick, log)
        results["sumo_raw"] = raw
        results["sumo"] = {k: _summary([r["us_per_vehicle_step"] for r in v])
                           for k, v in raw.items()}
        results["sumo_cpu"] = {k: _summary([r["cpu_us_per_vehicle_step"] for r in v])
                               for k, v in raw.items()}
        ratios = {}
        for c in ("c", "c*"):
            for clock in ("cpu", "wall"):
                sfx = "" if clock == "wall" else " cpu"
                for n in ns:
                    ratios[f"{c}/a@{n}{sfx}"] = ratio_stats(raw, f"{c}@{n}", f"a@{n}", clock)
                    ratios[f"{c}/b@{n}{sfx}"] = ratio_stats(raw, f"{c}@{n}", f"b@{n}", clock)
                ratios[f"{c}/b@100 pinned{sfx}"] = ratio_stats(
                    raw, f"{c}@100 pinned", "b@100 pinned", clock)
            for n in ns:  # the socket's cost is waiting: wall clock only
                ratios[f"d/{c}@{n}"] = ratio_stats(raw, f"d@{n}", f"{c}@{n}")
            ratios[f"d/{c}@100 pinned"] = ratio_stats(raw, "d@100 pinned", f"{c}@100 pinned")
        for n in ns:
            for clock, sfx in (("cpu", " cpu"), ("wall", "")):
                ratios[f"b_sub/b@{n}{sfx}"] = ratio_stats(raw, f"b_sub@{n}", f"b@{n}", clock)
            ratios[f"d/a@{n}"] = ratio_stats(raw, f"d@{n}", f"a@{n}")
        ratios["d/a@100 pinned"] = ratio_stats(raw, "d@100 pinned", "a@100 pinned")
        ratios = {k: v for k, v in ratios.items() if v is not None}
        results["ratios"] = ratios
    if "ideal" not in skip:
        iraw = run_ideal(ideal_ns, max(1, rounds), a.quick, log)
        results["ideal_raw"] = iraw
        results["ideal"] = {k: _summary([r["us_per_vehicle_step"] for r in v])
                            for k, v in iraw.items()}
    if "memory" not in skip:
        results["memory"] = run_memory(a.quick, log, a.mem_cap)
    results["elapsed_s"] = time.perf_counter() - t_all
    results["targets"] = targets(results)
    Path(a.out).write_text(json.dumps(results, indent=2) + "\n")
    print_table(results, ns, ideal_ns)
    print(f"\nwrote {a.out} ({results['elapsed_s']:.0f} s)")
    return 0


def _profile_text(a) -> str:
    res = _spawn(["--worker-profile", str(a.profile), "--steps", str(a.steps),
                  "--warm", str(a.warm), "--top", str(a.top)])
    us = res["wall_s"] / (res["steps"] * res["n"]) * 1e6
    return f"case c, N = {res['n']}, {res['steps']} steps: {us:.3f} us/veh-step " \
           f"(under cProfile)\n{res['text']}"


def targets(res: dict) -> list[dict]:
    out = []
    r = res.get("ratios", {})

    def add(name, value, goal, ok):
        out.append({"target": name, "value": value, "goal": goal, "met": bool(ok)})

    for c in ("c", "c*"):
        tag = "" if c == "c" else " [--compare tree]"
        for n in (100, 1000):
            for sfx, what in ((" cpu", "CPU time"), ("", "wall clock")):
                s = r.get(f"{c}/b@{n}{sfx}")
                if s:
                    add(f"{c}/b at N={n} ({what}){tag}", s["median"], "<= 1.25",
                        s["median"] <= 1.25)
        s = r.get(f"d/{c}@100")
        if s:
            add(f"d/{c} at N=100 unpinned{tag}", s["median"], ">= 50", s["median"] >= 50)
        s = r.get(f"d/{c}@100 pinned")
        if s:
            add(f"d/{c} at N=100 pinned (taskset -c 0){tag}", s["median"], ">= 25",
                s["median"] >= 25)
    ideal = res.get("ideal", {})
    for case in ("c_ideal", "c_ideal*", "ideal_policy", "ideal_policy*"):
        lo, hi, mid = (ideal.get(f"{case}@{n}") for n in (1000, 100000, 10000))
        if lo and hi:
            q = hi["median"] / lo["median"]
            add(f"{case}: cost/veh-step N=1e5 vs N=1e3", q, "<= 2", q <= 2)
        if mid:
            rate = 1e6 / mid["median"]
            add(f"{case}: vehicle-steps/s at N=1e4 (RK4)", rate, ">= 1e6", rate >= 1e6)
    mem = res.get("memory", [])
    full = {(m["plant"], m["duration_s"], m["log_every"]): m for m in mem
            if not m.get("report")}
    for m in mem:
        if m.get("report") and m.get("run_peak_mib"):
            label = (f"{m['plant']} N={m['n']}: run_peak_mib with the report, "
                     f"{m['duration_s']:.0f} s")
            add(label, m["run_peak_mib"], "< 1024 MiB", m["run_peak_mib"] < 1024)
    for plant in ("ideal", "sumo"):
        durs = sorted(d for (p, d, e) in full if p == plant and e == 1)
        if len(durs) >= 2:
            short, long_ = full[(plant, durs[0], 1)], full[(plant, durs[-1], 1)]
            for what in ("stepping_peak_mib", "run_peak_mib"):
                lv, sv = long_.get(what), short.get(what)
                label = f"{plant} N={long_['n']}: {what}"
                if lv is None:
                    cap = long_.get("killed_above_mib")
                    add(f"{label} of the {durs[-1]:.0f} s run", f"> {cap:.0f} (stopped)",
                        "< 1024 MiB", False)
                    continue
                if sv:
                    g = lv / sv
                    add(f"{label} {durs[-1]:.0f} s vs {durs[0]:.0f} s", g, "<= 1.2", g <= 1.2)
                if durs[-1] >= 3600:
                    add(f"{label} of the {durs[-1]:.0f} s run", lv, "< 1024 MiB", lv < 1024)
    return out


def print_table(res: dict, ns: list[int], ideal_ns: list[int]) -> None:
    s = res.get("sumo")
    if s:
        cases = ["a", "b", "b_sub", "c", "d"] + (["c*"] if any("c*@" in k for k in s) else [])
        names = {"a": "a raw step", "b": "b libsumo loop", "b_sub": "b_sub subscr.",
                 "c": "c platoon step", "d": "d TraCI loop", "c*": "c* (--compare)"}
        for title, table in (("wall clock", s), ("CPU time of the measuring process (d: the "
                                                 "TraCI client only)", res["sumo_cpu"])):
            print(f"\nSUMO highway platoon, us per vehicle-step, {title}: "
                  "median [min-max] over rounds")
            print(f"{'N':>10} | " + " | ".join(f"{names[c]:>20}" for c in cases))
            for n in ns:
                print(f"{n:>10} | " + " | ".join(f"{_fmt(table.get(f'{c}@{n}')):>20}"
                                                 for c in cases))
            print(f"{'100 pinned':>10} | " + " | ".join(
                f"{_fmt(table.get(f'{c}@100 pinned')):>20}" for c in cases))
        r = res["ratios"]
        keys = ["c/a", "c/b", "d/c", "d/a", "b_sub/b"]
        if "c*" in cases:
            keys[4:4] = ["c*/b", "d/c*"]
        print("\nratios, computed per round (cases side by side), median [min-max]; "
              "'cpu' = process CPU time, else wall clock")
        print(f"{'N':>10} | " + " | ".join(f"{k + ' cpu':>20}" for k in keys[:2]) + " | "
              + " | ".join(f"{k:>20}" for k in keys))
        for n in [*ns, "100 pinned"]:
            cells = [_fmt(r.get(f"{k}@{n} cpu")) for k in keys[:2]]
            cells += [_fmt(r.get(f"{k}@{n}")) for k in keys]
            print(f"{n!s:>10} | " + " | ".join(f"{c:>20}" for c in cells))
    ideal = res.get("ideal")
    if ideal:
        cases = ["ideal_plant", "ideal_policy", "c_ideal"]
        if any("*@" in k for k in ideal):
            cases += ["ideal_policy*", "c_ideal*"]
        print("\nideal plant (RK4, step 0.1 s), us per vehicle-step (wall): median [min-max]")
        print("  ideal_plant = plant alone; ideal_policy = plant + compositional law at the 4 "
              "RK4 stages; c_ideal = full simulate() step with logging")
        print(f"{'N':>8} | " + " | ".join(f"{c:>22}" for c in cases)
              + f" | {'c_ideal veh-steps/s':>20}")
        for n in ideal_ns:
            full = ideal.get(f"c_ideal@{n}")
            rate = f"{1e6 / full['median']:.3g}" if full else "-"
            print(f"{n:>8} | " + " | ".join(f"{_fmt(ideal.get(f'{c}@{n}')):>22}"
                                            for c in cases) + f" | {rate:>20}")
    mem = res.get("memory")
    if mem:
        print("\npeak RSS (MiB, ru_maxrss) of one simulate() run in a fresh process")
        print(f"{'plant':>6} {'N':>5} {'sim. s':>7} {'log_every':>9} {'report':>6} | "
              f"{'stepping':>9} | {'whole run':>9} | {'parquet':>8} | {'wall s':>7}")
        for m in mem:
            whole = (f"{m['run_peak_mib']:>9.0f}" if m.get("run_peak_mib")
                     else f"{'>' + str(int(m['killed_above_mib'])):>9}")
            pq_mib = f"{m['parquet_mib']:>8.0f}" if "parquet_mib" in m else f"{'-':>8}"
            wall = f"{m['total_s']:>7.0f}" if "total_s" in m else f"{'-':>7}"
            print(f"{m['plant']:>6} {m['n']:>5} {m['duration_s']:>7.0f} {m['log_every']:>9} "
                  f"{'yes' if m.get('report') else 'no':>6} | "
                  f"{m.get('stepping_peak_mib', float('nan')):>9.0f} | {whole} | "
                  f"{pq_mib} | {wall}")
        print("  stepping = peak up to the last step (logging streams); whole run = "
              "including the metrics computed from the written file (and the report)")
    t = res.get("targets")
    if t:
        print("\ntargets")
        for row in t:
            v = row["value"]
            vs = f"{v:.3g}" if isinstance(v, float) else str(v)
            print(f"  {'MET ' if row['met'] else 'MISS'} {row['target']}: {vs} (goal "
                  f"{row['goal']})")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker-profile":
        ap = argparse.ArgumentParser()
        ap.add_argument("--worker-profile", type=int)
        ap.add_argument("--steps", type=int, default=300)
        ap.add_argument("--warm", type=int, default=WARM_STEPS)
        ap.add_argument("--top", type=int, default=30)
        pa = ap.parse_args()
        os.environ.setdefault("PLATOON_SCENARIOS", str(SCENARIOS))
        print(json.dumps(profile_worker(pa.worker_profile, pa.steps, pa.warm, pa.top)))
        sys.exit(0)
    sys.exit(main())
