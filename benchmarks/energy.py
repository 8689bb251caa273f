"""Cost per vehicle-step of vehicle classes with energy, drafting and the power limit.

The same platoon twice, side by side: ``plain`` gives every member the built-in car's
length and limits as plain ``[platoon]`` fields; ``energy`` names the ``car`` class instead
(both without actuator lag: a long compositional string with lag collides), so the run
also computes every step each member's drafting ratio, road-load energy (and the same
alone), the power limit, and logs three more columns.  The leader's oscillation never
reaches the cars' 150 kW, so both drive identical trajectories (checked).  Each case runs in
its own spawned interpreter, rounds alternate the order, the ratio is taken per round; the
full ``platoon`` step is timed (sensing, V2V, law, actuation, energy, events, Parquet
logging), start-up and the end-of-run record are not.  Goal: at most 1.10 at N = 100 on
SUMO.  Besides the side-by-side ratio (which a loaded machine's scheduling moves by +-20 %),
the energy run measures inside itself the CPU share of its step spent in the energy model's
calls (the meter and the power limit; the three extra logged columns are not in it).

    python benchmarks/energy.py [--rounds 5] [--ns 10,100] [--plants sumo,ideal]

Writes ``benchmarks/energy.json``.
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
WARM, TIMED = 20, 1000
CASES = ("plain", "energy")


def experiment(case: str, n: int, plant: str) -> dict:
    platoon = {"size": n, "spacing_m": 15.0}
    if case == "energy":
        platoon["vehicle_class"] = "car"
    else:  # the car class's fields, written out
        platoon.update(length_m=4.2, accel_max_mps2=2.5, decel_max_mps2=6.0)
    d = {"name": f"{case}-{n}", "plant": plant, "step_s": 0.1, "seed": 1,
         "duration_s": (WARM + TIMED + 1) * 0.1, "platoon": platoon,
         "initial": {"speed_mps": 25.0},
         "leader": {"profile": "sinusoid", "speed_mps": 25.0, "amplitude_mps": 0.3,
                    "frequency_hz": 0.1, "start_s": 0.5},
         "controller": {"protocol": "compositional"},
         "ideal": {"integrator": "zoh"},
         "output": {"report": False}}
    d["actuation"] = {"lag_s": 0.0}
    if plant == "sumo":
        d["sumo"] = {"scenario": "highway", "depart_pos_m": 19.2 * n + 100.0}
    return d


def worker(case: str, n: int, plant: str) -> dict:
    """One measurement (in a fresh process): microseconds per vehicle-step, wall and CPU."""
    from platoon import energy
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    exp = experiment_from_dict(experiment(case, n, plant))
    marks: dict[int, tuple[float, float]] = {}
    inside = [0.0, False]  # CPU time inside the energy model's calls, within the timed window

    def timed(fn):
        def call(*args, **kw):
            if not inside[1]:
                return fn(*args, **kw)
            c = time.process_time()
            out = fn(*args, **kw)
            inside[0] += time.process_time() - c
            return out
        return call

    energy.EnergyMeter.step = timed(energy.EnergyMeter.step)
    energy.TractionLimit.apply = timed(energy.TractionLimit.apply)

    def hook(k, snap):
        if k in (WARM, WARM + TIMED):
            marks[k] = (time.perf_counter(), time.process_time())
            inside[1] = k == WARM

    with tempfile.TemporaryDirectory() as tmp:
        res = simulate(exp, Path(tmp) / "run", hook=hook, record=False)
        last = res.trajectories.query(f"time_s == {(WARM + TIMED) * 0.1:.1f}")
        speeds = last.sort_values("vehicle").speed_mps.round(9).tolist()
    if res.status != "ok":
        raise SystemExit(f"{case} N={n} {plant}: {res.status}")
    (w0, c0), (w1, c1) = marks[WARM], marks[WARM + TIMED]
    return {"wall_us": (w1 - w0) / (TIMED * n) * 1e6, "cpu_us": (c1 - c0) / (TIMED * n) * 1e6,
            "inside_share": inside[0] / (c1 - c0), "final_speeds": speeds}


def _summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--ns", default="10,100")
    ap.add_argument("--plants", default="sumo,ideal")
    ap.add_argument("--out", default=str(HERE / "energy.json"))
    ap.add_argument("--worker", nargs=3, metavar=("CASE", "N", "PLANT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]), args.worker[2])))
        return
    rows, summary = [], {}
    for plant in args.plants.split(","):
        for n in (int(v) for v in args.ns.split(",")):
            for r in range(args.rounds):
                got = {}
                for case in CASES if r % 2 == 0 else CASES[::-1]:
                    out = subprocess.run([sys.executable, __file__, "--worker", case, str(n),
                                          plant], capture_output=True, text=True, check=True)
                    got[case] = json.loads(out.stdout.strip().splitlines()[-1])
                if got["plain"]["final_speeds"] != got["energy"]["final_speeds"]:
                    raise SystemExit(f"{plant} N={n}: the two cases drove differently")
                row = {"plant": plant, "n": n, "round": r,
                       **{f"{c}_{k}": got[c][k] for c in CASES for k in ("wall_us", "cpu_us")}}
                row["ratio_cpu"] = row["energy_cpu_us"] / row["plain_cpu_us"]
                # the same, measured inside one process: the energy calls' share of its step
                row["inside_share"] = got["energy"]["inside_share"]
                row["ratio_wall"] = row["energy_wall_us"] / row["plain_wall_us"]
                rows.append(row)
                print(json.dumps(row), flush=True)
            mine = [x for x in rows if x["plant"] == plant and x["n"] == n]
            summary[f"{plant}-{n}"] = {
                k: _summary([x[k] for x in mine])
                for k in ("ratio_cpu", "ratio_wall", "plain_cpu_us", "energy_cpu_us",
                          "inside_share")}
    for key, s in summary.items():
        r = s["ratio_cpu"]
        i = s["inside_share"]
        print(f"{key}: energy / plain CPU per vehicle-step {r['median']:.3f} "
              f"[{r['min']:.3f}-{r['max']:.3f}] ({s['plain_cpu_us']['median']:.2f} -> "
              f"{s['energy_cpu_us']['median']:.2f} us); energy calls' share of the energy "
              f"run's step {i['median']:.3f} [{i['min']:.3f}-{i['max']:.3f}]")
    Path(args.out).write_text(json.dumps({"rows": rows, "summary": summary}, indent=2) + "\n")


if __name__ == "__main__":
    main()
