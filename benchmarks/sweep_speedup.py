"""Speedup of a sweep of SUMO runs on 2 local workers over 1 (issue target: >= 1.8x on 2 cores).

Runs the same sweep of 8 SUMO ``highway`` runs (3 protocols x seeds, N = 10, 180 s simulated)
with ``--workers 1`` and ``--workers 2``, alternating, ``--rounds`` times each, into fresh
directories; prints the median and min-max wall times and their ratio, checks that both give
identical ``results.parquet`` (less wall times) and writes ``benchmarks/sweep_speedup.json``.
Each sweep's wall time includes its fork server's start-up (``server_start_s``, printed),
a fixed cost that no number of workers divides.

    python benchmarks/sweep_speedup.py [--rounds 2] [--runs 8]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from platoon.sweep import comparable, load_results, run_sweep

HERE = Path(__file__).resolve().parent
SCENARIOS = HERE.parent / "sumo_scenarios"

SWEEP = """\
name = "speedup"
repetitions = {reps}

[base]
name = "speedup"
plant = "sumo"
duration_s = 180.0
step_s = 0.1
[base.platoon]
size = 10
[base.leader]
profile = "sinusoid"
speed_mps = 25.0
amplitude_mps = 0.5
frequency_hz = 0.1
[base.sumo]
scenario = "{scenario}"
[base.output]
report = false

[grid]
"controller.protocol" = {protocols}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--runs", type=int, default=8, help="runs per sweep (protocols x reps)")
    args = ap.parse_args()
    protocols = ["compositional", "conventional"]
    reps = max(1, args.runs // len(protocols))
    times: dict[int, list[float]] = {1: [], 2: []}
    starts: list[float] = []
    results: dict[int, pd.DataFrame] = {}
    with tempfile.TemporaryDirectory(prefix="platoon-speedup-") as tmp:
        tmp = Path(tmp)
        sweep = tmp / "sweep.toml"
        sweep.write_text(SWEEP.format(reps=reps, scenario=SCENARIOS / "highway",
                                      protocols=json.dumps(protocols)))
        for r in range(args.rounds):
            for workers in ((1, 2) if r % 2 == 0 else (2, 1)):
                out = tmp / f"w{workers}-r{r}"
                t0 = time.perf_counter()
                res = run_sweep(sweep, out, workers=workers, quiet=True, report=False)
                times[workers].append(time.perf_counter() - t0)
                assert not res.failed, res.summary()
                if res.server_start_s is not None:
                    starts.append(res.server_start_s)
                results[workers] = comparable(load_results(out)).sort_values("run_id")
    identical = results[1].reset_index(drop=True).equals(results[2].reset_index(drop=True))
    med = {w: statistics.median(ts) for w, ts in times.items()}
    speedup = med[1] / med[2]
    print(f"{len(protocols) * reps} SUMO runs per sweep, {args.rounds} rounds")
    for w in (1, 2):
        print(f"  workers={w}: median {med[w]:.1f} s (min {min(times[w]):.1f}, "
              f"max {max(times[w]):.1f})")
    print(f"  speedup 2 workers / 1 worker: {speedup:.2f}x (target >= 1.8x); "
          f"identical results: {identical}")
    if starts:
        print(f"  fork server start-up (in every sweep's time): median "
              f"{statistics.median(starts):.1f} s (min {min(starts):.1f}, max {max(starts):.1f})")
    (HERE / "sweep_speedup.json").write_text(json.dumps(
        {"runs": len(protocols) * reps, "rounds": args.rounds, "times_s": times,
         "median_s": med, "speedup": speedup, "identical_results": identical,
         "server_start_s": starts}, indent=2) + "\n")


if __name__ == "__main__":
    main()
