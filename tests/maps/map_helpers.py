"""Helpers of the map tests: small experiment files and the CLI in-process."""

from __future__ import annotations

from pathlib import Path

#: Four cars, 10 s, the leader slowing at 1 s: a map point in a few milliseconds batched.
TINY = """
name = "tiny"
plant = "ideal"
duration_s = 10.0
step_s = 0.05
seed = 2
[platoon]
size = 4
length_m = 5.0
spacing_m = 10.0
accel_max_mps2 = 5.0
decel_max_mps2 = 8.0
[leader]
profile = "step"
speed_mps = 20.0
step_to_mps = 18.0
start_s = 1.0
[controller]
protocol = "compositional"
[output]
report = false
"""


def write(tmp: Path, text: str = TINY, name: str = "exp.toml") -> Path:
    path = tmp / name
    path.write_text(text)
    return path
