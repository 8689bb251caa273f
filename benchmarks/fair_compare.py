"""What issue 21's fair comparison costs, side by side.

Per vehicle-step of the controlled horizon (start-up, warm-up, insertion and the end-of-run
record not timed), on ``merge-traffic.toml`` (6 cars, compositional):

* ``closed-loop``: the file as written (3000 veh/h of traffic, SUMO driving the leader);
* ``replay``: the same run replayed as ``platoon compare`` replays it (the recorded leader
  speed, the recorded cut-ins as scripted strangers, no background traffic);
* ``replay-no-strangers``: the replay without its cut-ins: ``replay / replay-no-strangers``
  is the cost of driving the strangers (:mod:`platoon.sumo.strangers`).

And the per-step guard of :mod:`platoon.datafault` that every run pays (the leader's beacon
command filled and tested: one scalar test per step), timed against the step it is part of;
and the end-of-run record's new work (cut-in figures, broadband gains) on the reference run.
Each case runs in its own spawned interpreter; rounds alternate the order; ratios are per
round, median [min-max] over rounds.

    python benchmarks/fair_compare.py [--rounds 3]

Writes ``benchmarks/fair_compare.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MERGE = ROOT / "sumo_scenarios" / "experiments" / "merge-traffic.toml"
CASES = ("closed-loop", "replay", "replay-no-strangers")
#: timed steps: from 60 s to 110 s of control (the recorded cut-ins are at 85-90 s)
START_K, STOP_K = 600, 1100


def _record(tmp: Path):
    """The reference run and its recorded disturbance (made once per round)."""
    from platoon import disturbance
    from platoon.config import experiment_from_dict, read_experiment_data
    from platoon.runner import simulate

    data = read_experiment_data(MERGE, {"output": {"report": False}, "duration_s": 120.0})
    res = simulate(experiment_from_dict(data, str(MERGE)), tmp / "reference")
    dist = disturbance.record(res.path, tmp / "disturbance", "compositional")
    (tmp / "dist.json").write_text(json.dumps({"accel": list(dist.leader_accel_mps2),
                                               "duration_s": dist.duration_s}))
    return data, dist


def worker(case: str, ref_dir: str) -> dict:
    """One measurement (in a fresh process): seconds per vehicle-step, wall and CPU."""
    from platoon import disturbance
    from platoon.config import experiment_from_dict, read_experiment_data
    from platoon.runner import simulate

    data = read_experiment_data(MERGE, {"output": {"report": False}, "duration_s": 120.0})
    if case != "closed-loop":
        ref = Path(ref_dir)
        saved = json.loads((ref / "dist.json").read_text())
        dist = disturbance.Disturbance(ref / "disturbance", "compositional", ref / "reference",
                                       saved["duration_s"], (), tuple(saved["accel"]))
        data = disturbance.replay_data(data, dist)
        if case == "replay-no-strangers":
            data["sumo"].pop("cut_ins")
    exp = experiment_from_dict(data, str(MERGE))
    marks: dict[int, tuple[float, float]] = {}

    def hook(k, snap):
        if k in (START_K, STOP_K):
            marks[k] = (time.perf_counter(), time.process_time())

    with tempfile.TemporaryDirectory() as tmp:
        simulate(exp, Path(tmp) / "run", hook=hook)
    (w0, c0), (w1, c1) = marks[START_K], marks[STOP_K]
    steps = (STOP_K - START_K) * exp.n
    return {"wall_us": (w1 - w0) / steps * 1e6, "cpu_us": (c1 - c0) / steps * 1e6}


def guard_cost(calls: int = 200_000) -> dict:
    """The data-fault guard's per-step work (:func:`platoon.datafault.beacon_command` on a
    traffic leader) against an empty call, microseconds per call."""
    import numpy as np

    from platoon import datafault

    u, a = np.zeros(6), np.full(6, 0.3)

    def empty(command, accel, sumo_leader, t):
        return None

    out = {}
    for name, fn in (("guard", datafault.beacon_command), ("empty call", empty)):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn(u, a, True, 1.0)
        out[name] = (time.perf_counter() - t0) / calls * 1e6
    out["guard_us"] = out["guard"] - out["empty call"]
    return out


def record_cost(ref_dir: str) -> dict:
    """The end-of-run record of the reference run, with and without the cut-in figures and
    broadband gains (seconds)."""
    from platoon.analysis import load_run
    from platoon.analysis import metrics as m

    run = load_run(Path(ref_dir) / "reference")

    def once() -> float:
        t0 = time.perf_counter()
        m.run_metrics_from_parquet(run.trajectories_path, run.experiment, run.events)
        return time.perf_counter() - t0

    once()  # imports (scipy.signal...) and file caches, paid by neither case
    real = m._with_broadband, m._cut_ins
    full, bare = [], []
    for _ in range(3):  # alternating, the least of three each
        full.append(once())
        m._with_broadband = lambda record, *a, **kw: record  # noqa: E731 - the record alone
        m._cut_ins = lambda *a, **kw: ([], [])  # noqa: E731
        try:
            bare.append(once())
        finally:
            m._with_broadband, m._cut_ins = real
    return {"record_s": min(full), "record_without_s": min(bare)}


def _spawn(fn: str, *args: str) -> dict:
    code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); import fair_compare as b; "
            f"print(json.dumps(b.{fn}(*{list(args)!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _stats(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rounds = []
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            _record(Path(tmp))
            order = CASES if r % 2 == 0 else tuple(reversed(CASES))
            got = {case: _spawn("worker", case, tmp) for case in order}
            got["guard"] = _spawn("guard_cost")
            got["record"] = _spawn("record_cost", tmp)
        rounds.append(got)
        print(f"round {r + 1}: " + ", ".join(f"{c} {got[c]['cpu_us']:.2f} us" for c in CASES)
              + f", guard {got['guard']['guard_us']:.3f} us/step")
    summary = {
        "replay / replay-no-strangers (cpu)": _stats(
            [g["replay"]["cpu_us"] / g["replay-no-strangers"]["cpu_us"] for g in rounds]),
        "closed-loop / replay (cpu)": _stats(
            [g["closed-loop"]["cpu_us"] / g["replay"]["cpu_us"] for g in rounds]),
        "guard / replay-no-strangers step (per vehicle-step share)": _stats(
            [g["guard"]["guard_us"] / (6 * g["replay-no-strangers"]["cpu_us"])
             for g in rounds]),
        "record with cut-in figures and gains / without": _stats(
            [g["record"]["record_s"] / g["record"]["record_without_s"] for g in rounds]),
        **{f"{c} cpu us per vehicle-step": _stats([g[c]["cpu_us"] for g in rounds])
           for c in CASES},
    }
    for k, v in summary.items():
        print(f"{k}: {v['median']:.4g} [{v['min']:.4g}-{v['max']:.4g}]")
    (HERE / "fair_compare.json").write_text(json.dumps({"rounds": rounds, "summary": summary},
                                                       indent=2) + "\n")


if __name__ == "__main__":
    main()
