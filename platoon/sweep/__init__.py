"""``platoon sweep``: a resumable grid of runs on local processes or a Dask cluster.

One module per job:

- :mod:`platoon.sweep.spec` — the sweep file: strict loading, expansion into runs, run ids
  and seeds;
- :mod:`platoon.sweep.worker` — one run in its own process, and the record of how it ended;
- :mod:`platoon.sweep.store` — the sweep directory: plan, lock, run records, resume and the
  results table;
- :mod:`platoon.sweep.driver` — :func:`run_sweep` on local worker threads or a Dask cluster;
- :mod:`platoon.sweep.report` — ``report.html`` of a sweep directory.

The command line (``platoon sweep``) lives in :mod:`platoon.cli`; nothing here imports it.
"""

from __future__ import annotations

from platoon.sweep.driver import SweepResult, run_sweep
from platoon.sweep.spec import RunSpec, Sweep, load_sweep, make_run_id, run_seed
from platoon.sweep.store import (
    FAILED_STATUSES,
    PLAN,
    RESULT,
    RESULTS,
    comparable,
    load_results,
    results_frame,
    write_results,
)
from platoon.sweep.worker import execute_run

__all__ = [
    "FAILED_STATUSES",
    "PLAN",
    "RESULT",
    "RESULTS",
    "RunSpec",
    "Sweep",
    "SweepResult",
    "comparable",
    "execute_run",
    "load_results",
    "load_sweep",
    "make_run_id",
    "results_frame",
    "run_seed",
    "run_sweep",
    "write_results",
]
