"""What the signal layer (issue 26) costs per vehicle-step, side by side.

On the grid example (``urban-signals.toml``: 6 cars, 150 s through five signals, the leader
obeying them): the full ``platoon`` step with the signal layer (the obeying leader's cap, the
crossing and stop records) against the same motion without it — the leader commanded, step
by step, the commands the obeying leader was given (read from an array), and the layer
switched off — so SUMO, the law and the logging do the same work in both (the end positions
agree to ~1e-11 m). On a network without signals
(``highway-sinusoid``, 8 cars, 120 s) the layer is never built: the default run against one
with the layer switched off (ratio 1 expected: nothing runs per step).

Each case runs in its own spawned interpreter, rounds alternate the order, the ratio is taken
per round; CPU time of the stepping loop (start-up, insertion and the end-of-run record not
timed). Median [min-max] over the rounds. On a loaded machine two whole runs differ by more
than the layer costs, so each round also times the layer's own calls inside the loop
(``share``: the time spent in the signal layer's per-step calls — the record, and the
leader's capped command less the profile's own command inside it — less the timer's own
cost, over the loop's time, in one more run), which load inflates alike in both.

    python benchmarks/signals.py [--rounds 5]

Writes ``benchmarks/signals.json``.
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
REPO = HERE.parent
EXAMPLE = REPO / "sumo_scenarios" / "experiments" / "urban-signals.toml"
HIGHWAY = REPO / "sumo_scenarios" / "experiments" / "highway-sinusoid.toml"
WARM = 20
#: (pair, case) -> what runs
CASES = {"grid": ("signals", "replay"), "motorway": ("default", "off")}


def _experiment(case: str):
    from platoon.config import load_experiment

    over = {"output": {"report": False}}
    return load_experiment(EXAMPLE if case in ("signals", "replay", "share") else HIGHWAY,
                           over)


def worker(case: str, trace: str) -> dict:
    """One measurement (in a fresh process): CPU and wall seconds per vehicle-step."""
    import numpy as np

    import platoon.runner as runner
    from platoon.runner import simulate

    exp = _experiment(case)
    spent = [0.0, 0]
    if case == "share":  # the layer's own calls, timed inside the loop
        import platoon.signals as sig

        built = sig.start_signals

        def timed(method, sign=1):
            def call(*a):
                t = time.perf_counter()
                out = method(*a)
                spent[0] += sign * (time.perf_counter() - t)
                spent[1] += sign
                return out
            return call

        def start(*a):
            layer = built(*a)
            if layer is not None:
                layer.after_step = timed(layer.after_step)
                wrap = layer.leader_command
                # the capped command, less the profile's own command inside it (and the
                # timer around that), which the replay pays too
                layer.leader_command = lambda cmd: timed(wrap(timed(cmd, -1)))
            return layer

        runner.start_signals = start
    if case in ("replay", "off"):
        runner.start_signals = lambda *args: None  # the layer switched off (this process)
    if case == "replay":  # the obeying leader's commands, replayed
        commands = np.loadtxt(trace)
        h = exp.step_s
        runner._leader_command = lambda *args: (lambda t: commands[int(round(t / h))])
    marks: dict[int, tuple[float, float]] = {}
    last = exp.steps - 1

    def hook(k, snap):
        if k in (WARM, last):
            marks[k] = (time.perf_counter(), time.process_time())

    with tempfile.TemporaryDirectory() as tmp:
        res = simulate(exp, Path(tmp) / "run", hook=hook, record=False)
        traj = res.trajectories
        if case == "signals":  # the leader's commands, for the replay
            np.savetxt(trace, traj[traj.vehicle == 0].command_mps2.to_numpy(), fmt="%.17g")
        x_end = traj[traj.time_s == traj.time_s.max()].position_m.tolist()
    (w0, c0), (w1, c1) = marks[WARM], marks[last]
    steps = (last - WARM) * exp.n
    out = {"cpu_us": (c1 - c0) / steps * 1e6, "wall_us": (w1 - w0) / steps * 1e6,
           "x_end": x_end}
    if case == "share":
        # the timer's own cost per call, measured here, is taken off
        def empty():
            return None

        calib = timed(empty)
        before = list(spent)
        t = time.perf_counter()
        for _ in range(20000):
            calib()
        per_call = (time.perf_counter() - t) / 20000
        spent[:] = before
        layer = spent[0] - spent[1] * per_call
        loop = (w1 - w0) * exp.steps / (last - WARM)
        out["share"] = layer / loop
    return out


def _run(case: str, trace: Path) -> dict:
    out = subprocess.run([sys.executable, __file__, "--worker", case, str(trace)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--worker", nargs=2, metavar=("CASE", "TRACE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(*args.worker)))
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        trace = Path(tmp) / "leader-commands.txt"
        _run("signals", trace)  # the obeying leader's trace, before any timed round
        for r in range(args.rounds):
            for pair, cases in CASES.items():
                got = {}
                for case in cases if r % 2 == 0 else cases[::-1]:
                    got[case] = _run(case, trace)
                a, b = cases
                drift = max(abs(p - q) for p, q in zip(got[a]["x_end"], got[b]["x_end"],
                                                        strict=True))
                if pair == "grid":
                    got["share"] = _run("share", trace)
                rows.append({"pair": pair, "round": r,
                             **{f"{c}_{k}": got[c][k] for c in cases
                                for k in ("cpu_us", "wall_us")},
                             "ratio_cpu": got[a]["cpu_us"] / got[b]["cpu_us"],
                             "ratio_wall": got[a]["wall_us"] / got[b]["wall_us"],
                             "end_position_difference_m": drift,
                             **({"layer_share": got["share"]["share"]} if pair == "grid"
                                else {})})
                print(json.dumps(rows[-1]), flush=True)
    summary = {}
    for pair in CASES:
        sel = [r for r in rows if r["pair"] == pair]
        summary[pair] = {k: {"median": statistics.median(r[k] for r in sel),
                             "min": min(r[k] for r in sel), "max": max(r[k] for r in sel)}
                         for k in ("ratio_cpu", "ratio_wall")}
        a, b = CASES[pair]
        summary[pair]["us_per_vehicle_step"] = {
            c: statistics.median(r[f"{c}_cpu_us"] for r in sel) for c in (a, b)}
        summary[pair]["end_position_difference_m"] = max(r["end_position_difference_m"]
                                                          for r in sel)
        if pair == "grid":
            share = [r["layer_share"] for r in sel]
            summary[pair]["layer_share"] = {"median": statistics.median(share),
                                            "min": min(share), "max": max(share)}
    (HERE / "signals.json").write_text(json.dumps({"rounds": rows, "summary": summary},
                                                  indent=1) + "\n")
    for pair, s in summary.items():
        rc = s["ratio_cpu"]
        print(f"{pair}: {'/'.join(CASES[pair])} CPU per vehicle-step {rc['median']:.3f} "
              f"[{rc['min']:.3f}-{rc['max']:.3f}] ({s['us_per_vehicle_step']})")
        if "layer_share" in s:
            ls = s["layer_share"]
            print(f"  the layer's own calls: {100 * ls['median']:.2f} % of the loop "
                  f"[{100 * ls['min']:.2f}-{100 * ls['max']:.2f}]")


if __name__ == "__main__":
    main()
