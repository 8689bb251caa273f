"""Size of ``trajectories.parquet`` per row on a SUMO platoon (the README's "bytes per row").

Runs ``sumo_scenarios/experiments/highway-sinusoid.toml`` (8 cars, 120 s at 0.1 s, on SUMO)
with each of the three paper laws into a temporary directory and prints the file size per
logged row (lz4, the runner's default):

    python benchmarks/log_size.py
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pyarrow.parquet as pq

from platoon.config import load_experiment
from platoon.runner import simulate

HERE = Path(__file__).resolve().parent
EXPERIMENT = HERE.parent / "sumo_scenarios" / "experiments" / "highway-sinusoid.toml"


def bytes_per_row(protocol: str, out: Path) -> float:
    """Bytes per row of the run's trajectories file."""
    exp = load_experiment(EXPERIMENT, {"controller": {"protocol": protocol},
                                       "output": {"report": False}})
    simulate(exp, out / protocol)
    path = out / protocol / "trajectories.parquet"
    return path.stat().st_size / pq.ParquetFile(path).metadata.num_rows


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for protocol in ("compositional", "conventional", "naive"):
            print(f"{protocol:14s} {bytes_per_row(protocol, Path(tmp)):.1f} bytes per row")


if __name__ == "__main__":
    main()
