"""The batched ideal plant: the points of a map (or of an ideal-plant sweep) as one system.

- :mod:`platoon.batch.system` — the batched parts (block-diagonal graphs, per-vehicle
  parameters, plant, V2V link, sensing, leaders);
- :mod:`platoon.batch.engine` — :func:`run_batch`, the runner's step sequence over a batch,
  each point's record reduced to its own run record;
- :mod:`platoon.batch.plan` — which points can share a batch and how many fit in one;
- :mod:`platoon.batch.worker` — a batch as one task of the sweep machinery.
"""

from __future__ import annotations

from platoon.batch.engine import PointResult, run_batch
from platoon.batch.plan import batch_key, plan_batches, unsupported

__all__ = ["PointResult", "batch_key", "plan_batches", "run_batch", "unsupported"]
