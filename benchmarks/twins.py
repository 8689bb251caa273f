"""What issue 20's changes cost per vehicle-step: this tree against a baseline tree (the
version before), side by side, for the peer laws they touch.

* ``path-cacc``: the Python PATH CACC reading the packets as sent (``V2VLink.held``) instead
  of the age-compensated reads, with 0.1 s beacons;
* ``path-cacc-nocomms``: the same without ``[comms]``, now through an ideal link (a packet
  every step) so that the leader's command is read, where the law read its own memory;
* ``cc-path-cacc``: SUMO's CC model fed by ``platoon.sumo.ccfeed`` (packets on beacon steps,
  their controller accelerations read back every step and logged) instead of every step.

Each case and version runs in its own spawned interpreter (the tree first on ``sys.path``),
rounds alternate the order, the full ``platoon`` step is timed (start-up, insertion and the
end-of-run metrics are not), and the ratio this / baseline is taken per round.

    git archive main | tar -x -C /tmp/base    # the version before
    python benchmarks/twins.py --baseline /tmp/base [--rounds 3] [--ns 10,100]

Writes ``benchmarks/twins.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TREE = HERE.parent
WARM, TIMED = 20, 300
CASES = ("path-cacc", "path-cacc-nocomms", "cc-path-cacc")


def worker(case: str, n: int) -> dict:
    """One measurement (in a fresh process): seconds per vehicle-step, wall and CPU."""
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    protocol = case.replace("-nocomms", "")
    exp = experiment_from_dict({
        "name": case, "plant": "sumo", "step_s": 0.1,
        "duration_s": (WARM + TIMED + 1) * 0.1,
        "platoon": {"size": n, "length_m": 4.0, "spacing_m": 4.0, "accel_max_mps2": 2.5,
                    "decel_max_mps2": 9.0},
        "initial": {"speed_mps": 25.0},
        "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 0.5,
                   "frequency_hz": 0.1, "start_s": 0.5},
        "controller": {"protocol": protocol},
        "comms": {"enabled": not case.endswith("-nocomms"), "beacon_interval_s": 0.1},
        "actuation": {"lag_s": 0.5, "lag_model": "plexe"},
        "sumo": {"scenario": "highway", "depart_pos_m": 8.0 * n + 100.0},
        "output": {"report": False},
    })
    marks: dict[int, tuple[float, float]] = {}

    def hook(k, snap):
        if k in (WARM, WARM + TIMED):
            marks[k] = (time.perf_counter(), time.process_time())

    with tempfile.TemporaryDirectory() as tmp:
        simulate(exp, Path(tmp) / "run", hook=hook)
    (w0, c0), (w1, c1) = marks[WARM], marks[WARM + TIMED]
    return {"wall_us": (w1 - w0) / (TIMED * n) * 1e6, "cpu_us": (c1 - c0) / (TIMED * n) * 1e6}


def measure(tree: Path, case: str, n: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, str(HERE / "twins.py"), "--worker", case, str(n)],
                         capture_output=True, text=True, check=True, env=env, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, required=False,
                    help="a tree of the version before (git archive main | tar -x)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ns", default="10,100")
    ap.add_argument("--worker", nargs=2, metavar=("CASE", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]))))
        return
    if args.baseline is None:
        ap.error("--baseline TREE is required")
    versions = {"this": TREE, "base": args.baseline.resolve()}
    rows = []
    for n in (int(v) for v in args.ns.split(",")):
        for r in range(args.rounds):
            for case in CASES:
                got = {}
                for label in (("this", "base") if r % 2 == 0 else ("base", "this")):
                    got[label] = measure(versions[label], case, n)
                rows.append({"n": n, "round": r, "case": case,
                             **{f"{v}_{k}": x for v in got for k, x in got[v].items()},
                             "ratio_cpu": got["this"]["cpu_us"] / got["base"]["cpu_us"]})
    summary: dict = {}
    print("CPU us per vehicle-step, median [min-max] over rounds; ratio = this / baseline")
    for n in sorted({r["n"] for r in rows}):
        for case in CASES:
            sel = [r for r in rows if r["n"] == n and r["case"] == case]
            s = {}
            for key in ("this_cpu_us", "base_cpu_us", "ratio_cpu"):
                vals = [r[key] for r in sel]
                s[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
            summary[f"{case}@{n}"] = s
            print(f"N = {n:4d} {case:18s} " + " | ".join(
                f"{k} {v['median']:.3g} [{v['min']:.3g}-{v['max']:.3g}]" for k, v in s.items()))
    (HERE / "twins.json").write_text(json.dumps(
        {"baseline": str(args.baseline), "rows": rows, "summary": summary}, indent=2) + "\n")


if __name__ == "__main__":
    main()
