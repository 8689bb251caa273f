"""Share of each sweep run's wall time spent simulating (issue 16 target: >= 85 %).

Runs ``sumo_scenarios/sweeps/saturated-scale-ideal.toml`` (36 ideal-plant runs, the paper's
saturated case for N = 5..100) on ``--workers`` local workers, once with every run in a
fresh interpreter (``fork_server=False``, the path before issue 16) and once forked from
the pre-loaded fork server (the default), alternating their order, ``--rounds`` times.

Per sweep it reports, from ``results.parquet``:

- ``run wall``: a run's ``wall_time_s`` — from asking for its process to that process's end
  (start-up, imports, simulation, metrics, writing; what the issue's 2.96 s is);
- ``simulation``: the run's own ``metrics.wall_time_s`` — ``simulate``'s stepping loop, from
  the plant's start to its close (the issue's 1.20 s);
- ``share`` = sum(simulation) / sum(run wall) (the issue's 41 %), and ``share incl.
  server`` which charges the fork server's start-up (paid once, before the first run is
  dispatched, by every worker) to the runs: sum(simulation) / (sum(run wall) + workers x
  server start);
- the first run's overhead (run wall - simulation of run 0: does it pay the imports?);
- the sweep's own wall time.

It checks that both paths give identical ``results.parquet`` (less wall times) and writes
``benchmarks/sweep_overhead.json``.

    python benchmarks/sweep_overhead.py [--rounds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

from platoon.rundir import atomic_write_text
from platoon.sweep import comparable, load_results, run_sweep

HERE = Path(__file__).resolve().parent
SWEEP = HERE.parent / "sumo_scenarios" / "sweeps" / "saturated-scale-ideal.toml"
MODES = {"interpreter": False, "fork-server": True}


def measure(out: Path, fork_server: bool, workers: int) -> tuple[dict, pd.DataFrame]:
    """One sweep into ``out``; its figures and its results."""
    t0 = time.perf_counter()
    res = run_sweep(SWEEP, out, workers=workers, quiet=True, report=False,
                    fork_server=fork_server)
    sweep_s = time.perf_counter() - t0
    assert not res.failed, res.summary()
    frame = load_results(out)
    wall = frame["wall_time_s"].to_numpy()
    sim = frame["metrics.wall_time_s"].to_numpy()
    start = res.server_start_s or 0.0
    first = frame[frame["index"] == 0].iloc[0]
    return {
        "runs": len(frame),
        "sweep_wall_s": sweep_s,
        "server_start_s": res.server_start_s,
        "mean_run_wall_s": float(wall.mean()),
        "mean_simulation_s": float(sim.mean()),
        "share": float(sim.sum() / wall.sum()),
        "share_incl_server": float(sim.sum() / (wall.sum() + workers * start)),
        "first_run_overhead_s": float(first["wall_time_s"] - first["metrics.wall_time_s"]),
        "mean_run_overhead_s": float((wall - sim).mean()),
    }, comparable(frame).sort_values("run_id").reset_index(drop=True)


def span(values: list[float], fmt: str = "{:.2f}") -> str:
    """``median [min-max]``."""
    return (fmt.format(statistics.median(values)) + " [" + fmt.format(min(values)) + "-"
            + fmt.format(max(values)) + "]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    rounds: dict[str, list[dict]] = {m: [] for m in MODES}
    frames: dict[str, pd.DataFrame] = {}
    identical = True
    with tempfile.TemporaryDirectory(prefix="platoon-overhead-") as tmp:
        for r in range(args.rounds):
            order = list(MODES) if r % 2 == 0 else list(MODES)[::-1]
            for mode in order:
                figures, frame = measure(Path(tmp) / f"{mode}-{r}", MODES[mode], args.workers)
                rounds[mode].append(figures)
                if mode in frames:
                    identical &= frame.equals(frames[mode])
                frames[mode] = frame
                print(f"round {r} {mode:11s}: share {figures['share']:.1%}, run wall "
                      f"{figures['mean_run_wall_s']:.2f} s, simulation "
                      f"{figures['mean_simulation_s']:.2f} s, sweep "
                      f"{figures['sweep_wall_s']:.1f} s", flush=True)
    identical &= frames["interpreter"].equals(frames["fork-server"])
    summary = {}
    print(f"\n{SWEEP.name}, {rounds['interpreter'][0]['runs']} runs, {args.workers} workers, "
          f"{args.rounds} rounds: median [min-max]")
    for mode, figs in rounds.items():
        col = {k: [f[k] for f in figs] for k in figs[0] if k != "runs"}
        summary[mode] = {k: {"median": statistics.median(v), "min": min(v), "max": max(v)}
                         for k, v in col.items() if None not in v}
        line = (f"  {mode:11s}: share {span([100 * s for s in col['share']], '{:.0f}')} %, "
                f"run wall {span(col['mean_run_wall_s'])} s, simulation "
                f"{span(col['mean_simulation_s'])} s, overhead/run "
                f"{span(col['mean_run_overhead_s'])} s (first run "
                f"{span(col['first_run_overhead_s'])} s), sweep "
                f"{span(col['sweep_wall_s'], '{:.1f}')} s")
        if MODES[mode]:
            incl = span([100 * s for s in col["share_incl_server"]], "{:.0f}")
            line += (f"\n  {'':11s}  server start {span(col['server_start_s'])} s; share "
                     f"incl. server start {incl} %")
        print(line)
    speed = [i["sweep_wall_s"] / f["sweep_wall_s"]
             for i, f in zip(rounds["interpreter"], rounds["fork-server"], strict=True)]
    print(f"  sweep wall time, interpreter / fork-server: {span(speed)}x; identical results: "
          f"{identical}")
    atomic_write_text(HERE / "sweep_overhead.json", json.dumps(
        {"sweep": SWEEP.name, "workers": args.workers, "rounds": rounds, "summary": summary,
         "sweep_speedup": speed, "identical_results": identical,
         "date": time.strftime("%Y-%m-%d")}, indent=2) + "\n")


if __name__ == "__main__":
    main()
