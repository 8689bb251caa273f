#!/usr/bin/env python
"""Where the time of one platoon step (case c of ``cosim.py``) goes, per component.

    python benchmarks/breakdown.py [N] [STEPS]
    PYTHONPATH=/path/to/patched/copy python benchmarks/breakdown.py 100

Wraps the plant's, protocol's and logger's methods with timers (a few hundred ns of overhead
per wrapped call), runs ``simulate`` on the benchmark platoon and prints us per step of
each component. Components nest (``advance`` contains the SUMO step, ``_read``, ...).
"""

from __future__ import annotations

import collections
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ.setdefault("PLATOON_SCENARIOS", str(HERE.parent / "sumo_scenarios"))

import cosim  # noqa: E402


def main() -> None:
    import libsumo

    import controllers.protocols as protocols
    import platoon.rundir as rundir
    import platoon.runner as runner
    import platoon.sumo.plant as sumo

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 600
    warm = cosim.WARM_STEPS
    acc: collections.Counter = collections.Counter()
    on = [False]

    def wrap(owner, name: str, label: str) -> None:
        f = getattr(owner, name, None)
        if f is None:
            return

        def timed(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            if on[0]:
                acc[label] += time.perf_counter() - t
            return r

        setattr(owner, name, timed)

    for name in ("advance", "_read", "_check_speeds", "_step_events", "_no_outsider",
                 "_snapshot"):
        wrap(sumo.SumoPlant, name, f"SumoPlant.{name}")
    # the plant calls the SWIG entry point (SumoPlant._api), not libsumo.simulation.step
    wrap(libsumo._libsumo, "simulation_step", "libsumo simulation_step")
    wrap(protocols.Compositional, "accel", "Compositional.accel")
    wrap(protocols.Compositional, "record", "Compositional.record")
    wrap(rundir.TrajectoryLogger, "log", "TrajectoryLogger.log")
    wrap(rundir.TrajectoryLogger, "_flush", "TrajectoryLogger._flush")
    exp = cosim._experiment(n, warm + steps + 2)
    stamps = {}

    def hook(k, snap):
        if k == warm:
            on[0] = True
            stamps[0] = time.perf_counter()
        elif k == warm + steps:
            on[0] = False
            stamps[1] = time.perf_counter()

    runner.simulate(exp, Path(tempfile.mkdtemp(prefix="platoon-breakdown-")) / "run", hook=hook,
                    record=False)
    total = stamps[1] - stamps[0]
    import platoon

    print(f"platoon from {Path(platoon.__file__).parent}")
    print(f"N = {n}: {total / steps * 1e6:.1f} us per step = "
          f"{total / steps / n * 1e6:.2f} us per vehicle-step (flushes inside the window only)")
    for label, v in acc.most_common():
        print(f"  {label:28s} {v / steps * 1e6:8.1f} us/step")


if __name__ == "__main__":
    main()
