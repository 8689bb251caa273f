"""platoon: vehicle-platoon co-simulation on Eclipse SUMO with consensus controllers.

The controller mathematics lives in the separate top-level package :mod:`controllers`;
this package holds the co-simulation. Its folders follow the jobs:

* :mod:`platoon.config`, :mod:`platoon.schema` - experiment files, strictly validated;
* :mod:`platoon.runner` - one run: plant, sensing and V2V (:mod:`platoon.comms`), the law
  (:mod:`platoon.control`), actuation (:mod:`platoon.plant`), logging (:mod:`platoon.rundir`);
* :mod:`platoon.ideal` and :mod:`platoon.sumo` - the two plants (only the latter imports
  libsumo);
* :mod:`platoon.analysis` - the run record, growth, frequency responses, reports;
* :mod:`platoon.sweep` - resumable grids of runs on local processes or Dask;
* :mod:`platoon.maps`, :mod:`platoon.batch` - string-stability maps, the batched ideal plant;
* :mod:`platoon.cli` - the command line.

The public API is the names below (``import platoon`` loads none of them until used).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> (module, attribute)
_API = {
    "run_experiment": ("platoon.runner", "run_experiment"),
    "run_comparison": ("platoon.compare", "compare"),
    "run_sweep": ("platoon.sweep", "run_sweep"),
    "run_map": ("platoon.maps", "run_map"),
    "map_axis": ("platoon.maps", "parse_axis"),
    "load_experiment": ("platoon.config", "load_experiment"),
    "load_run": ("platoon.analysis", "load_run"),
    "load_metrics": ("platoon.analysis", "load_metrics"),
    "load_results": ("platoon.sweep", "load_results"),
    "Metrics": ("platoon.analysis", "Metrics"),
    "Run": ("platoon.analysis", "Run"),
    "RunResult": ("platoon.runner", "RunResult"),
    "InputError": ("platoon.errors", "InputError"),
}

__all__ = [
    "InputError",
    "Metrics",
    "Run",
    "RunResult",
    "__version__",
    "load_experiment",
    "load_metrics",
    "load_results",
    "load_run",
    "map_axis",
    "run_comparison",
    "run_experiment",
    "run_map",
    "run_sweep",
]

if TYPE_CHECKING:  # pragma: no cover
    from platoon.analysis import Metrics, Run, load_metrics, load_run
    from platoon.compare import compare as run_comparison
    from platoon.config import load_experiment
    from platoon.errors import InputError
    from platoon.maps import parse_axis as map_axis
    from platoon.maps import run_map
    from platoon.runner import RunResult, run_experiment
    from platoon.sweep import load_results, run_sweep


def __getattr__(name: str) -> Any:
    if name in _API:
        module, attr = _API[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'platoon' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
