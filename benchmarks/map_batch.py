"""The batched ideal plant against one process per run, side by side in one run.

Part 1 — a 20 x 20 ideal-plant map (ACC over headway x lag, N = 10, 120 s at 0.05 s:
``sumo_scenarios/experiments/map-acc-headway-lag.toml``) through ``platoon map`` (batched,
``--workers 2``) against the same 400 points through ``platoon sweep --workers 2
--no-batch`` (one forked process per run), each a fresh command end to end (planning,
runs, results table, report).  Every point's figures (every ``metrics.*`` column of
``results.parquet``) are compared: equal to 1e-9 (relative) or the benchmark says which are
not.  Wall time and CPU time (the command and all its children) per round, the ratio
sweep / map; the two commands alternate which goes first.

Part 2 — vehicle-steps per second at N = 10 and N = 100, in this process: a whole run of
today's single-run ideal plant (``platoon.runner.simulate``: the step, Parquet logging and
the run record) against a batch of points of the same size simulated together
(``platoon.batch.run_batch``: the step over B x N vehicles and every point's run record),
B x N = 4000 vehicles.

    python benchmarks/map_batch.py --rounds 3            # both parts
    python benchmarks/map_batch.py --rounds 3 --skip map # part 2 only

Median and [min-max] over rounds; per-round values in ``--json`` (default
``benchmarks/map_batch.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
EXPERIMENT = REPO / "sumo_scenarios" / "experiments" / "map-acc-headway-lag.toml"
X = "platoon.headway_s=0.1:2.0:20"
Y = "actuation.lag_s=0.05:1.0:20"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (the command and every process it waited for)."""
    cpu0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, _children_cpu() - cpu0


def _sweep_file(tmp: Path) -> Path:
    """The map's 400 points as a sweep (the map keeps the file's seed: so does this)."""
    from platoon.maps.axes import parse_axis

    xs, ys = parse_axis(X, "--x").values, parse_axis(Y, "--y").values
    text = (f'name = "map-as-sweep"\nbase = "{EXPERIMENT}"\n[grid]\n'
            f'"platoon.headway_s" = {list(xs)}\n"actuation.lag_s" = {list(ys)}\n"seed" = [1]\n')
    path = tmp / "sweep.toml"
    path.write_text(text)
    return path


def _compare(map_dir: Path, sweep_dir: Path) -> dict:
    """Every point's figures: the map's against the sweep's."""
    a = pd.read_parquet(map_dir / "results.parquet")
    b = pd.read_parquet(sweep_dir / "results.parquet")
    keys = ["platoon.headway_s", "actuation.lag_s"]
    a, b = a.set_index(keys).sort_index(), b.set_index(keys).sort_index()
    cols = [c for c in b.columns if c.startswith("metrics.") and "wall_time" not in c
            and c != "metrics.name"]
    worst, bad, figures = 0.0, [], 0
    for c in cols:
        x, y = a[c], b[c]
        for (k, u), v in zip(x.items(), y, strict=True):
            figures += 1
            if (u is None or u is pd.NA or (isinstance(u, float) and math.isnan(u))) and \
                    (v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v))):
                continue
            if isinstance(u, (float, np.floating)) and isinstance(v, (float, np.floating)):
                rel = abs(u - v) / max(1.0, abs(u), abs(v))
                worst = max(worst, rel)
                if rel > 1e-9:
                    bad.append((c, k, u, v))
            elif u != v:
                bad.append((c, k, u, v))
    return {"points": len(a), "figures": figures, "max_rel_diff": worst,
            "mismatches": len(bad), "first_mismatches": [str(m) for m in bad[:5]]}


def part_map(rounds: int, keep: Path | None) -> dict:
    platoon = [sys.executable, "-m", "platoon.cli"]
    out: dict = {"map_wall_s": [], "map_cpu_s": [], "sweep_wall_s": [], "sweep_cpu_s": [],
                 "ratio_wall": [], "ratio_cpu": [], "equal": []}
    for r in range(rounds):
        tmp = Path(tempfile.mkdtemp(prefix="map-bench-", dir=keep))
        map_cmd = [*platoon, "map", str(EXPERIMENT), "--x", X, "--y", Y, "--workers", "2",
                   "--out", str(tmp / "map"), "--quiet"]
        sweep_cmd = [*platoon, "sweep", str(_sweep_file(tmp)), "--workers", "2", "--no-batch",
                     "--out", str(tmp / "sweep"), "--quiet"]
        order = [("map", map_cmd), ("sweep", sweep_cmd)]
        if r % 2:
            order.reverse()
        got = {name: _timed(cmd) for name, cmd in order}
        out["map_wall_s"].append(got["map"][0])
        out["map_cpu_s"].append(got["map"][1])
        out["sweep_wall_s"].append(got["sweep"][0])
        out["sweep_cpu_s"].append(got["sweep"][1])
        out["ratio_wall"].append(got["sweep"][0] / got["map"][0])
        out["ratio_cpu"].append(got["sweep"][1] / got["map"][1])
        out["equal"].append(_compare(tmp / "map", tmp / "sweep"))
        print(f"round {r}: map {got['map'][0]:.1f} s ({got['map'][1]:.1f} s CPU), sweep "
              f"{got['sweep'][0]:.1f} s ({got['sweep'][1]:.1f} s CPU): "
              f"{out['ratio_wall'][-1]:.1f}x wall, {out['ratio_cpu'][-1]:.1f}x CPU; "
              f"{out['equal'][-1]}", flush=True)
        if keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def part_throughput(rounds: int, sizes: list[int], vehicles: int) -> dict:
    from platoon.batch import run_batch
    from platoon.config import load_experiment
    from platoon.runner import simulate

    out: dict = {}
    with tempfile.TemporaryDirectory() as d:  # warm up: imports and first calls untimed
        warm = load_experiment(EXPERIMENT, {"duration_s": 5.0})
        simulate(warm, Path(d) / "run", report=False)
        run_batch([warm, warm])
    for n in sizes:
        b = max(1, vehicles // n)
        hs = np.linspace(0.6, 2.0, b)
        exps = [load_experiment(EXPERIMENT, {"platoon": {"size": n, "headway_s": float(h)}})
                for h in hs]
        steps = exps[0].steps
        rec: dict = {"points": b, "single": [], "batched": [], "ratio": [],
                     "single_cpu": [], "batched_cpu": [], "ratio_cpu": []}
        for _ in range(rounds):
            with tempfile.TemporaryDirectory() as d:
                c0, t0 = time.process_time(), time.perf_counter()
                simulate(exps[0], Path(d) / "run", report=False)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rec["single"].append(n * steps / wall)
            rec["single_cpu"].append(n * steps / cpu)
            c0, t0 = time.process_time(), time.perf_counter()
            run_batch(exps)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rec["batched"].append(b * n * steps / wall)
            rec["batched_cpu"].append(b * n * steps / cpu)
            rec["ratio"].append(rec["batched"][-1] / rec["single"][-1])
            rec["ratio_cpu"].append(rec["batched_cpu"][-1] / rec["single_cpu"][-1])
            print(f"N = {n}: single {rec['single'][-1]:.3g} vehicle-steps/s, batched ({b} "
                  f"points) {rec['batched'][-1]:.3g}: {rec['ratio'][-1]:.1f}x "
                  f"({rec['ratio_cpu'][-1]:.1f}x CPU)", flush=True)
        out[str(n)] = rec
    return out


def _summary(values: list[float]) -> str:
    return f"{statistics.median(values):.3g} [{min(values):.3g}-{max(values):.3g}]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--skip", default="", help="comma-separated: map, throughput")
    ap.add_argument("--sizes", default="10,100")
    ap.add_argument("--vehicles", type=int, default=4000, help="B x N of the batches")
    ap.add_argument("--keep", type=Path, help="keep the map and sweep directories here")
    ap.add_argument("--json", type=Path, default=REPO / "benchmarks" / "map_batch.json")
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    result: dict = {"rounds": args.rounds, "load_before": os.getloadavg()[0]}
    if "throughput" not in skip:
        result["throughput"] = part_throughput(args.rounds, [int(s) for s in
                                                              args.sizes.split(",")],
                                               args.vehicles)
    if "map" not in skip:
        result["map"] = part_map(args.rounds, args.keep)
    result["load_after"] = os.getloadavg()[0]
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print("\nmedian [min-max] over", args.rounds, "rounds; load", result["load_before"], "->",
          result["load_after"])
    if "map" in result:
        m = result["map"]
        print(f"  map (batched, 2 workers): {_summary(m['map_wall_s'])} s wall, "
              f"{_summary(m['map_cpu_s'])} s CPU")
        print(f"  sweep --no-batch, 2 workers: {_summary(m['sweep_wall_s'])} s wall, "
              f"{_summary(m['sweep_cpu_s'])} s CPU")
        print(f"  ratio: {_summary(m['ratio_wall'])}x wall, {_summary(m['ratio_cpu'])}x CPU; "
              f"mismatches over all rounds: {sum(e['mismatches'] for e in m['equal'])}")
    for n, rec in result.get("throughput", {}).items():
        print(f"  N = {n}: single {_summary(rec['single'])}, batched ({rec['points']} points) "
              f"{_summary(rec['batched'])} vehicle-steps/s: {_summary(rec['ratio'])}x "
              f"({_summary(rec['ratio_cpu'])}x CPU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
