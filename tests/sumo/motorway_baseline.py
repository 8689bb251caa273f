"""The shipped motorway experiments' trajectories as the code before issue 26 produced them.

The signal layer (issue 26) must leave every network without traffic signals exactly as it
was: ``tests/sumo/test_signals_regression.py`` reruns these experiments and compares them
with ``data/motorway-baseline.npz``, which this script wrote on main just before issue 26
was merged (2eca2cf, after issues 20 and 21 changed motorway motion on purpose; first on
c4014b9): ``python tests/sumo/motorway_baseline.py``.  Rerun it only when a change is
*meant* to change motorway trajectories (and say so in that change).

Two sets: ``short`` (20 s of ``highway-sinusoid`` and ``brake-peers``, every step: the
default suite) and ``full`` (the four shipped SUMO experiments over their whole horizon,
every 10th step: ``pytest -m extended``).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "sumo_scenarios" / "experiments"
BASELINE = Path(__file__).with_name("data") / "motorway-baseline.npz"
#: (set, experiment, duration override or None, keep every k-th step)
CASES = (
    ("short", "highway-sinusoid", 20.0, 1),
    ("short", "brake-peers", 20.0, 1),
    ("full", "highway-sinusoid", None, 10),
    ("full", "merge-traffic", None, 10),
    ("full", "ring-long", None, 10),
    ("full", "brake-peers", None, 10),
)


def trajectories(name: str, duration_s: float | None, every: int, out: Path,
                 overrides: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(time_s, position_m, speed_mps)`` of one experiment, (steps, N) arrays, every
    ``every``-th logged step."""
    from platoon.config import load_experiment
    from platoon.runner import simulate

    over = {"output": {"report": False}}
    if duration_s is not None:
        over["duration_s"] = duration_s
    if overrides:
        from platoon.config import merge_tables

        over = merge_tables(over, overrides)
    exp = load_experiment(EXPERIMENTS / f"{name}.toml", over)
    res = simulate(exp, out, record=False)
    traj = res.trajectories.sort_values(["time_s", "vehicle"])
    n = exp.n
    t = traj.time_s.to_numpy()[::n][::every]
    x = traj.position_m.to_numpy().reshape(-1, n)[::every]
    v = traj.speed_mps.to_numpy().reshape(-1, n)[::every]
    return t, x, v


def key(which: str, name: str) -> str:
    return f"{which}/{name}"


def main() -> int:
    arrays = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, (which, name, duration, every) in enumerate(CASES):
            t, x, v = trajectories(name, duration, every, Path(tmp) / str(k))
            arrays[key(which, name) + "/t"] = t
            arrays[key(which, name) + "/x"] = x
            arrays[key(which, name) + "/v"] = v
            print(which, name, x.shape, flush=True)
    BASELINE.parent.mkdir(exist_ok=True)
    np.savez_compressed(BASELINE, **arrays)
    print(BASELINE, BASELINE.stat().st_size, "bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
