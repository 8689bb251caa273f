"""What the main job costs over its simulations (issue 16 target: compare / bare <= 2.5x).

In one run, alternating, ``--rounds`` times (default 5):

* **compare**: ``platoon compare sumo_scenarios/experiments/highway-sinusoid.toml --out TMP
  --overwrite --quiet`` as the README's user runs it (the console script, in a subprocess,
  into a fresh temporary directory): three SUMO runs and the comparison report;
* **bare**: one ``platoon run`` of the same experiment with ``--set output.report=false``
  (one SUMO run, no report).

Both are timed by the wall clock around the subprocess, so interpreter start-up and imports
count, as they do for the user; the CPU time of each (user + system, the process and every
worker it started: ``getrusage(RUSAGE_CHILDREN)``) is recorded beside it, the work done
whatever else the shared machine runs. The order alternates every round (compare first in even
rounds), and the ratio compare / bare is taken per round (the two ran seconds apart on the
shared machine), then summarised as the median and min-max over the rounds. Prints a table
and writes ``benchmarks/main_job.json``.

    python benchmarks/main_job.py [--rounds 5] [--platoon PATH] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
EXPERIMENT = REPO / "sumo_scenarios" / "experiments" / "highway-sinusoid.toml"


def _console_script() -> str:
    """The ``platoon`` script beside this interpreter (a venv's), else the one on PATH."""
    here = Path(sys.executable).with_name("platoon")
    if here.is_file():
        return str(here)
    found = shutil.which("platoon")
    if found is None:
        raise SystemExit("no `platoon` console script: pip install -e '.[bench]' first")
    return found


def _cpu_children() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall clock and CPU time (user + system, the process and all its workers) of ``cmd``."""
    c0 = _cpu_children()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return wall, _cpu_children() - c0


def _summary(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--platoon", help="the console script to time (default: this venv's)")
    ap.add_argument("--json", type=Path, default=HERE / "main_job.json")
    args = ap.parse_args(argv)
    script = args.platoon or _console_script()
    rows = []
    with tempfile.TemporaryDirectory(prefix="platoon-main-job-") as tmp:
        tmp = Path(tmp)
        for r in range(args.rounds):
            times, cpu = {}, {}
            order = ("compare", "bare") if r % 2 == 0 else ("bare", "compare")
            for case in order:
                out = tmp / f"{case}-{r}"  # fresh: nothing to overwrite, as a first run
                if case == "compare":
                    cmd = [script, "compare", str(EXPERIMENT), "--out", str(out),
                           "--overwrite", "--quiet"]
                else:
                    cmd = [script, "run", str(EXPERIMENT), "--out", str(out), "--overwrite",
                           "--quiet", "--set", "output.report=false"]
                times[case], cpu[case] = _timed(cmd)
                shutil.rmtree(out, ignore_errors=True)
            ratio = times["compare"] / times["bare"]
            cpu_ratio = cpu["compare"] / cpu["bare"]
            rows.append({"round": r, "order": list(order), "compare_s": times["compare"],
                         "bare_s": times["bare"], "ratio": ratio,
                         "compare_cpu_s": cpu["compare"], "bare_cpu_s": cpu["bare"],
                         "cpu_ratio": cpu_ratio})
            print(f"round {r}: compare {times['compare']:.2f} s, bare {times['bare']:.2f} s, "
                  f"ratio {ratio:.2f} (CPU {cpu['compare']:.2f} / {cpu['bare']:.2f} s = "
                  f"{cpu_ratio:.2f})", flush=True)
    summary = {k: _summary([row[k] for row in rows])
               for k in ("compare_s", "bare_s", "ratio", "compare_cpu_s", "bare_cpu_s",
                         "cpu_ratio")}
    s = summary["ratio"]
    print(f"compare / bare: median {s['median']:.2f} (min-max {s['min']:.2f}-{s['max']:.2f}) "
          f"over {args.rounds} rounds; compare {summary['compare_s']['median']:.2f} s, "
          f"bare {summary['bare_s']['median']:.2f} s (medians)")
    c = summary["cpu_ratio"]
    print(f"CPU time (process and workers) compare / bare: median {c['median']:.2f} "
          f"(min-max {c['min']:.2f}-{c['max']:.2f})")
    result = {
        "experiment": str(EXPERIMENT.relative_to(REPO)),
        "script": script,
        "rounds": rows,
        "summary": summary,
        "target_ratio": 2.5,
        "target_met_every_round": all(row["ratio"] <= 2.5 for row in rows),
        "cpus": os.cpu_count(),
    }
    fd, tmp_json = tempfile.mkstemp(dir=args.json.parent, prefix=f".{args.json.name}.")
    with os.fdopen(fd, "w") as fh:
        json.dump(result, fh, indent=2)
        fh.write("\n")
    os.replace(tmp_json, args.json)


if __name__ == "__main__":
    main()
