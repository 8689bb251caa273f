"""Cost per vehicle-step of a run with manoeuvres against the same run without them.

The same `highway` platoon (compositional law, sinusoidal leader, V2V with 0.1 s beacons),
side by side: ``fixed`` (no manoeuvres: the fixed membership, the plant's fast path that
skips ``getLeader`` when only members are on its lanes) against ``timeline`` (a split of
the platoon scheduled after the timed window, so the membership never changes while it is
timed: what every step of a run with manoeuvres pays for the timeline itself, the gaps to
each member's current predecessor, ``getLeader`` of every car and the five membership
columns logged) and ``split`` (the split at the start of the timed window: a membership
change, a rewired law, a second platoon's leader on the explicit tracker, a reference gap
moving every step).  Each case runs in its own spawned interpreter, rounds alternate the
order, the ratio is taken per round.  The full ``platoon`` step is timed (start-up,
insertion and the end-of-run metrics are not).

    python benchmarks/maneuvers.py [--rounds 3] [--ns 10,100]

Writes ``benchmarks/maneuvers.json``.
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
WARM, TIMED = 20, 300
CASES = ("fixed", "timeline", "split")


def worker(case: str, n: int) -> dict:
    """One measurement (in a fresh process): microseconds per vehicle-step, wall and CPU."""
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    duration = (WARM + TIMED + 2) * 0.1
    exp = {
        "name": case, "plant": "sumo", "step_s": 0.1, "duration_s": duration,
        "platoon": {"size": n, "length_m": 5.0, "spacing_m": 10.0},
        "initial": {"speed_mps": 25.0},
        "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 0.5,
                   "frequency_hz": 0.1, "start_s": 0.5},
        "comms": {"enabled": True, "beacon_interval_s": 0.1},
        "sumo": {"scenario": "highway", "depart_pos_m": 15.0 * n + 100.0},
        "output": {"report": False},
    }
    if case != "fixed":
        start = WARM * 0.1 if case == "split" else duration - 0.1
        exp["maneuvers"] = [{"kind": "split", "position": n // 2, "start_s": start,
                             "gap_m": 30.0}]
    marks: dict[int, tuple[float, float]] = {}

    def hook(k, snap):
        if k in (WARM, WARM + TIMED):
            marks[k] = (time.perf_counter(), time.process_time())

    with tempfile.TemporaryDirectory() as tmp:
        simulate(experiment_from_dict(exp), Path(tmp) / "run", hook=hook, record=False)
    (w0, c0), (w1, c1) = marks[WARM], marks[WARM + TIMED]
    return {"wall_us": (w1 - w0) / (TIMED * n) * 1e6, "cpu_us": (c1 - c0) / (TIMED * n) * 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ns", default="10,100")
    ap.add_argument("--worker", nargs=2, metavar=("CASE", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]))))
        return
    rows = []
    for n in (int(v) for v in args.ns.split(",")):
        for r in range(args.rounds):
            got = {}
            for case in CASES if r % 2 == 0 else CASES[::-1]:
                out = subprocess.run([sys.executable, __file__, "--worker", case, str(n)],
                                     capture_output=True, text=True, check=True)
                got[case] = json.loads(out.stdout.strip().splitlines()[-1])
            row = {"n": n, "round": r, **{f"{c}_{k}": v for c in CASES
                                          for k, v in got[c].items()}}
            for c in CASES[1:]:
                row[f"{c}/fixed_cpu"] = got[c]["cpu_us"] / got["fixed"]["cpu_us"]
            rows.append(row)
    summary = {}
    print("us per vehicle-step (CPU), median [min-max] over rounds; ratios to 'fixed'")
    for n in sorted({r["n"] for r in rows}):
        sel = [r for r in rows if r["n"] == n]
        s = {}
        for key in ("fixed_cpu_us", "timeline_cpu_us", "split_cpu_us", "timeline/fixed_cpu",
                    "split/fixed_cpu"):
            vals = [r[key] for r in sel]
            s[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        summary[n] = s
        print(f"N = {n}: " + " | ".join(f"{k} {v['median']:.3g} [{v['min']:.3g}-{v['max']:.3g}]"
                                        for k, v in s.items()))
    (HERE / "maneuvers.json").write_text(json.dumps({"rows": rows, "summary": summary},
                                                    indent=2) + "\n")


if __name__ == "__main__":
    main()
