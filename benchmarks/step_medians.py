#!/usr/bin/env python
"""Per-step medians of case c's components (and of loop b), robust to a busy machine.

    python benchmarks/step_medians.py [N] [STEPS]
    PYTHONPATH=/path/to/patched/copy python benchmarks/step_medians.py 10

``breakdown.py`` sums each component over the window, so one preemption of a few ms on
the shared VM lands in whichever component was running and can double it.  This script
times every step instead (``perf_counter`` around SUMO's step, around each wrapped
component, and between hook calls) and prints **medians over the steps**: SUMO's step,
everything else ("rest"), and each component (each wrapper adds ~0.25 us).  It also runs
loop b of ``cosim.py`` the same way, so ``1.5 * (SUMO + b's rest) - SUMO`` is the budget
case c's rest must meet for c/b <= 1.5 at this N.  Run it in its own process (libsumo
holds one simulation per process): loop b runs in a spawned child.
"""

from __future__ import annotations

import collections
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ.setdefault("PLATOON_SCENARIOS", str(HERE.parent / "sumo_scenarios"))

import cosim  # noqa: E402

WARM = cosim.WARM_STEPS


def _median_us(values: list[float]) -> float:
    return statistics.median(values) * 1e6


def case_c(n: int, steps: int) -> dict:
    """Medians per step of case c: total, SUMO's step, rest, and each wrapped component."""
    import libsumo

    import controllers.protocols as protocols
    import platoon.comms as comms
    import platoon.rundir as rundir
    import platoon.runner as runner
    import platoon.sumo.plant as sumo

    pc = time.perf_counter
    cur: collections.defaultdict[str, float] = collections.defaultdict(float)

    def wrap(owner, name: str, label: str) -> None:
        f = getattr(owner, name, None)
        if f is None:
            return

        def timed(*a, **k):
            t = pc()
            r = f(*a, **k)
            cur[label] += pc() - t
            return r

        setattr(owner, name, timed)

    # the plant calls the SWIG entry point (SumoPlant._api), not libsumo.simulation.step
    wrap(libsumo._libsumo, "simulation_step", "sumo step")
    for name in ("_read", "_snapshot", "_check_speeds", "_step_events", "_no_outsider"):
        wrap(sumo.SumoPlant, name, f"SumoPlant.{name}")
    wrap(protocols.Compositional, "accel", "Compositional.accel")
    wrap(rundir.TrajectoryLogger, "log", "TrajectoryLogger.log")
    wrap(runner, "_diverged", "runner._diverged")
    wrap(comms.CutIns, "update", "CutIns.update")
    rows: list[dict] = []
    last = [None]

    def hook(k, snap):
        t = pc()
        if last[0] is not None and k > WARM:
            cur["total"] = t - last[0]
            rows.append(dict(cur))
        cur.clear()
        last[0] = pc()

    exp = cosim._experiment(n, WARM + steps + 2)
    runner.simulate(exp, Path(tempfile.mkdtemp(prefix="platoon-medians-")) / "run", hook=hook,
                    record=False)
    out = {k: _median_us([r.get(k, 0.0) for r in rows]) for k in rows[0]}
    out["rest"] = _median_us([r["total"] - r.get("sumo step", 0.0) for r in rows])
    return out


def loop_b(n: int, steps: int) -> dict:
    """Medians per step of loop b: total, SUMO's step and rest."""
    import libsumo
    import numpy as np

    pc = time.perf_counter
    orig = libsumo.simulationStep
    ends: list[float] = []
    sims: list[float] = []

    def step(*a):
        t = pc()
        orig(*a)
        ends.append(pc())
        sims.append(ends[-1] - t)

    exp = cosim._experiment(n, WARM + steps + 10)
    cmd, setup = cosim._sumo_command(exp, Path(tempfile.mkdtemp(prefix="platoon-medians-")))
    libsumo.start(cmd)
    ids = cosim._insert(libsumo, setup)
    libsumo.simulationStep = step  # _loop_b looks it up once per call
    cosim._loop_b(libsumo, ids, WARM + steps, np)
    libsumo.close()
    # a step's total: from the end of SUMO's previous step to the end of its own
    totals = [b - a for a, b in zip(ends[WARM:-1], ends[WARM + 1:], strict=True)]
    sim = sims[WARM + 1:]
    return {"total": _median_us(totals), "sumo step": _median_us(sim),
            "rest": _median_us([a - b for a, b in zip(totals, sim, strict=True)])}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--b":
        print(json.dumps(loop_b(int(sys.argv[2]), int(sys.argv[3]))))
        return
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 800
    p = subprocess.run([sys.executable, __file__, "--b", str(n), str(steps)],
                       capture_output=True, text=True, check=True)
    b = json.loads(p.stdout.strip().splitlines()[-1])
    c = case_c(n, steps)
    import platoon

    print(f"platoon from {Path(platoon.__file__).parent}; N = {n}, {steps} steps; "
          "medians over steps, us per step (wall clock)")
    print(f"  loop b:  total {b['total']:7.1f}  SUMO step {b['sumo step']:7.1f}  "
          f"rest {b['rest']:7.1f}")
    print(f"  case c:  total {c['total']:7.1f}  SUMO step {c['sumo step']:7.1f}  "
          f"rest {c['rest']:7.1f}")
    budget = 1.5 * (b["sumo step"] + b["rest"]) - b["sumo step"]
    print(f"  c's rest for c/b <= 1.5: {budget:.1f}; for c/b <= 1.25: "
          f"{1.25 * (b['sumo step'] + b['rest']) - b['sumo step']:.1f}")
    for label in sorted(c, key=lambda k: -c[k]):
        if label not in ("total", "rest", "sumo step"):
            print(f"    {label:28s} {c[label]:7.1f}")


if __name__ == "__main__":
    main()
