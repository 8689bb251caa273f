"""``platoon map``: string-stability maps over two experiment parameters, against theory.

- :mod:`platoon.maps.axes` — ``KEY=START:STOP:N[:log]`` and listed axes;
- :mod:`platoon.maps.plan` — every point's experiment (invalid points kept with their
  reason), as the runs of a sweep;
- :mod:`platoon.maps.run` — :func:`run_map`: the sweep machinery runs and resumes the
  points (ideal-plant points in batches, :mod:`platoon.batch`), then the map's columns and
  the analytic boundary;
- :mod:`platoon.maps.analytic` — the analytic verdict sup |Gamma| <= 1 and its boundary;
- :mod:`platoon.maps.report` — the heat maps and the report.
"""

from __future__ import annotations

from platoon.maps.axes import Axis, parse_axis
from platoon.maps.run import MapResult, run_map

__all__ = ["Axis", "MapResult", "parse_axis", "run_map"]
