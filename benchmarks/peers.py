"""Cost per vehicle-step of a peer law through the tool against the same law in SUMO's C++.

``path-cacc`` (the Python law, reading neighbours through the V2V model with 0.1 s beacons)
against ``cc-path-cacc`` (SUMO's CC model driving the followers, the tool feeding it the
leader's and predecessor's data every step), side by side: each case runs in its own spawned
interpreter, rounds alternate the order, and the ratio is taken per round (goal: <= 1.3x).
The full ``platoon`` step is timed (sensing, V2V, law, actuation, events, Parquet logging);
start-up, insertion and the end-of-run metrics are not.

    python benchmarks/peers.py [--rounds 3] [--ns 100,1000]

Writes ``benchmarks/peers.json``.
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


def worker(case: str, n: int) -> dict:
    """One measurement (in a fresh process): seconds per vehicle-step, wall and CPU."""
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    exp = experiment_from_dict({
        "name": case, "plant": "sumo", "step_s": 0.1,
        "duration_s": (WARM + TIMED + 1) * 0.1,
        "platoon": {"size": n, "length_m": 4.0, "spacing_m": 4.0, "accel_max_mps2": 2.5,
                    "decel_max_mps2": 9.0},
        "initial": {"speed_mps": 25.0},
        "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 0.5,
                   "frequency_hz": 0.1, "start_s": 0.5},
        "controller": {"protocol": case},
        "comms": {"enabled": case == "path-cacc", "beacon_interval_s": 0.1},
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--ns", default="100,1000")
    ap.add_argument("--worker", nargs=2, metavar=("CASE", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]))))
        return
    cases = ["path-cacc", "cc-path-cacc"]
    rows = []
    for n in (int(v) for v in args.ns.split(",")):
        for r in range(args.rounds):
            got = {}
            for case in cases if r % 2 == 0 else cases[::-1]:
                out = subprocess.run([sys.executable, __file__, "--worker", case, str(n)],
                                     capture_output=True, text=True, check=True)
                got[case] = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append({"n": n, "round": r, **{f"{c}_{k}": v for c in cases
                                                for k, v in got[c].items()},
                         "ratio_cpu": got["path-cacc"]["cpu_us"] / got["cc-path-cacc"]["cpu_us"],
                         "ratio_wall": got["path-cacc"]["wall_us"]
                         / got["cc-path-cacc"]["wall_us"]})
    summary = {}
    print("us per vehicle-step, median [min-max] over rounds; ratio = path-cacc / cc-path-cacc")
    for n in sorted({r["n"] for r in rows}):
        sel = [r for r in rows if r["n"] == n]
        s = {}
        for key in ("path-cacc_cpu_us", "cc-path-cacc_cpu_us", "ratio_cpu", "ratio_wall"):
            vals = [r[key] for r in sel]
            s[key] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        summary[n] = s
        fmt = " | ".join(f"{k} {v['median']:.3g} [{v['min']:.3g}-{v['max']:.3g}]"
                         for k, v in s.items())
        verdict = "MET" if s["ratio_cpu"]["median"] <= 1.3 else "MISS"
        print(f"N = {n}: {fmt}  ({verdict} <= 1.3x, CPU)")
    (HERE / "peers.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=2)
                                     + "\n")


if __name__ == "__main__":
    main()
