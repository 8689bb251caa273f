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

With ``--baseline TREE`` (a checkout of another version, e.g. ``git archive main | tar -x
-C /tmp/base``) the same two commands from that tree (``python -m platoon.cli`` run in
``TREE``, which then comes first on ``sys.path``) run in the same rounds, so the two
versions' ratios are side by side.

    python benchmarks/main_job.py [--rounds 5] [--platoon PATH] [--baseline TREE] [--json PATH]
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


def _timed(cmd: list[str], cwd: Path) -> tuple[float, float]:
    """Wall clock and CPU time (user + system, the process and all its workers) of ``cmd``."""
    c0 = _cpu_children()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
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
    ap.add_argument("--baseline", type=Path, help="also time this tree's platoon, side by side")
    ap.add_argument("--json", type=Path, default=HERE / "main_job.json")
    args = ap.parse_args(argv)
    script = args.platoon or _console_script()
    versions = {"": ([script], REPO)}
    if args.baseline is not None:  # run from the tree: it comes first on sys.path
        versions["base_"] = ([sys.executable, "-m", "platoon.cli"], args.baseline.resolve())
    rows = []
    with tempfile.TemporaryDirectory(prefix="platoon-main-job-") as tmp:
        tmp = Path(tmp)
        for r in range(args.rounds):
            times, cpu = {}, {}
            order = [(v, c) for v in versions for c in ("compare", "bare")]
            if r % 2:
                order.reverse()
            for version, case in order:
                out = tmp / f"{version}{case}-{r}"  # fresh: nothing to overwrite
                head, cwd = versions[version]
                if case == "compare":
                    cmd = [*head, "compare", str(EXPERIMENT), "--out", str(out),
                           "--overwrite", "--quiet"]
                else:
                    cmd = [*head, "run", str(EXPERIMENT), "--out", str(out), "--overwrite",
                           "--quiet", "--set", "output.report=false"]
                times[version + case], cpu[version + case] = _timed(cmd, cwd)
                shutil.rmtree(out, ignore_errors=True)
            row = {"round": r, "order": [v + c for v, c in order]}
            for v in versions:
                row.update({
                    f"{v}compare_s": times[v + "compare"], f"{v}bare_s": times[v + "bare"],
                    f"{v}ratio": times[v + "compare"] / times[v + "bare"],
                    f"{v}compare_cpu_s": cpu[v + "compare"], f"{v}bare_cpu_s": cpu[v + "bare"],
                    f"{v}cpu_ratio": cpu[v + "compare"] / cpu[v + "bare"]})
            rows.append(row)
            for v in versions:
                print(f"round {r}: {v or 'this '}compare {row[v + 'compare_s']:.2f} s, bare "
                      f"{row[v + 'bare_s']:.2f} s, ratio {row[v + 'ratio']:.2f} (CPU "
                      f"{row[v + 'compare_cpu_s']:.2f} / {row[v + 'bare_cpu_s']:.2f} s = "
                      f"{row[v + 'cpu_ratio']:.2f})", flush=True)
    summary = {k: _summary([row[k] for row in rows]) for k in rows[0]
               if k not in ("round", "order")}
    s = summary["ratio"]
    print(f"compare / bare: median {s['median']:.2f} (min-max {s['min']:.2f}-{s['max']:.2f}) "
          f"over {args.rounds} rounds; compare {summary['compare_s']['median']:.2f} s, "
          f"bare {summary['bare_s']['median']:.2f} s (medians)")
    c = summary["cpu_ratio"]
    print(f"CPU time (process and workers) compare / bare: median {c['median']:.2f} "
          f"(min-max {c['min']:.2f}-{c['max']:.2f})")
    if "base_ratio" in summary:
        b, bc = summary["base_ratio"], summary["base_cpu_ratio"]
        print(f"baseline {args.baseline}: compare / bare median {b['median']:.2f} (min-max "
              f"{b['min']:.2f}-{b['max']:.2f}); CPU {bc['median']:.2f} "
              f"({bc['min']:.2f}-{bc['max']:.2f})")
    result = {
        "experiment": str(EXPERIMENT.relative_to(REPO)),
        "script": script,
        "baseline": None if args.baseline is None else str(args.baseline),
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
