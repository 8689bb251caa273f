"""Analysis of run directories: loading, metrics, growth, frequency responses, reports.

Everything here reads only the files of a run directory (``config.toml``,
``trajectories.parquet``, ``events.csv``, ``metrics.json``), never simulator objects.

* :mod:`platoon.analysis.load` - a run directory as a :class:`Run` (DataFrames);
* :mod:`platoon.analysis.metrics` - the run record: string stability, safety, comfort, energy;
* :mod:`platoon.analysis.growth` - the growth class of the peak error along the platoon;
* :mod:`platoon.analysis.outcome` - what ended a run and when;
* :mod:`platoon.analysis.frequency` - analytic and empirical string transfer functions;
* :mod:`platoon.analysis.report` - the HTML reports (imports matplotlib: not re-exported).
"""

from platoon.analysis.growth import classify_growth, growth_label
from platoon.analysis.load import Run, load_run, read_steps
from platoon.analysis.metrics import (
    SCHEMA_VERSION,
    Metrics,
    load_metrics,
    per_vehicle_table,
    reduce_run,
    run_metrics,
    run_metrics_from_parquet,
    summary_row,
)
from platoon.analysis.outcome import run_outcome

__all__ = [
    "SCHEMA_VERSION",
    "Metrics",
    "Run",
    "classify_growth",
    "growth_label",
    "load_metrics",
    "load_run",
    "per_vehicle_table",
    "read_steps",
    "reduce_run",
    "run_metrics",
    "run_metrics_from_parquet",
    "run_outcome",
    "summary_row",
]
