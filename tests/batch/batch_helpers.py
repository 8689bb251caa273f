"""Helpers of the batched-plant tests: small experiments and a figure-by-figure comparison of
two run records."""

from __future__ import annotations

import math
from typing import Any

from platoon.config import experiment_from_dict


def experiment(**over: Any):
    """Five vehicles, 12 s at 0.05 s, the leader slowing 20 -> 18 m/s at 1 s: short, but
    every follower moves (fields of ``over`` replace tables: ``{"controller": {...}}``)."""
    d = {"name": "b", "plant": "ideal", "duration_s": 12.0, "step_s": 0.05, "seed": 3,
         "platoon": {"size": 5, "length_m": 5.0, "spacing_m": 10.0, "accel_max_mps2": 4.0,
                     "decel_max_mps2": 8.0},
         "leader": {"profile": "step", "speed_mps": 20.0, "step_to_mps": 18.0, "start_s": 1.0},
         "output": {"report": False}}
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(d.get(key), dict):
            d[key] = {**d[key], **value}
        else:
            d[key] = value
    return experiment_from_dict(d)


def flat(data: Any, prefix: str = "") -> dict[str, Any]:
    """Every leaf of a nested record, by dotted path (list entries by index)."""
    out: dict[str, Any] = {}
    if isinstance(data, dict):
        for k, v in data.items():
            out.update(flat(v, f"{prefix}{k}."))
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            out.update(flat(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = data
    return out


#: Record fields that differ between any two runs of one experiment.
IGNORED = ("wall_time_s",)


def differences(a: dict, b: dict, rel: float = 1e-9) -> list[tuple[str, Any, Any]]:
    """The figures of two run records (``metrics.json`` layout) that differ: numbers by
    more than ``rel`` (relative, at least absolute), anything else at all."""
    fa, fb = flat(a), flat(b)
    out = []
    for key in sorted(set(fa) | set(fb)):
        if key.endswith(IGNORED) or key == "name":
            continue
        x, y = fa.get(key, "<missing>"), fb.get(key, "<missing>")
        if isinstance(x, float) and isinstance(y, float):
            if not (x == y or abs(x - y) <= rel * max(1.0, abs(x), abs(y))):
                out.append((key, x, y))
        elif isinstance(x, float) and math.isnan(x) and isinstance(y, float) and math.isnan(y):
            continue
        elif x != y:
            out.append((key, x, y))
    return out
