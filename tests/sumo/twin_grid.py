"""The twin grid: each Python peer law (controllers.peers, through the tool's sensing, V2V
and actuation) against the same law in SUMO's C++ (the CC car-following model, fed by
platoon.sumo.ccfeed), on Plexe's braking demo and its sinusoidal scenario, over the settings
users change.

Agreement (issue 20): every follower's peak |e| within 5 % (or 0.05 m), the minimum gap
within 5 %, the same collision verdict.  The twins agree far closer than that (to the CC
model's 6 significant digits), so :data:`TIGHT_M` is asserted too: a fault that moves a run
by a few millimetres (a beacon one step stale at 0.01 s) is caught, not only one that moves
it by 5 %.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.config import load_experiment
from platoon.runner import simulate, with_protocol
from platoon.scenarios import find_scenarios_dir

EXPERIMENTS = find_scenarios_dir() / "experiments"
DEMOS = {"brake": EXPERIMENTS / "plexe-brake.toml", "sinusoid": EXPERIMENTS / "plexe-sinusoid.toml"}
#: The sinusoid runs 59 s in Plexe; the grid runs its first 20 s (the oscillation from 4 s:
#: three periods at 0.2 Hz), enough for every follower to respond.
DURATION_S = {"brake": 15.0, "sinusoid": 20.0}
LAWS = ("acc", "path-cacc", "ploeg-cacc", "consensus")
#: step, leader lag, beacon interval (None: every step), beacon acceleration, loss
STEPS = (0.01, 0.1)
LEADER_LAGS = (0.0, 0.5)
BEACONS = (None, 0.1)
ACCELERATIONS = ("controller", "measured")
LOSSES = (0.0, 0.3)
LOSS_SEED = 7
#: Absolute agreement the twins reach (the CC model's data strings keep 6 significant digits).
TIGHT_M = 0.005


@dataclass(frozen=True)
class Corner:
    """One setting of the grid."""

    demo: str
    step_s: float
    leader_lag_s: float
    beacon_s: float | None
    acceleration: str
    loss: float

    @property
    def id(self) -> str:
        beacon = "every-step" if self.beacon_s is None else f"beacon{self.beacon_s:g}"
        return (f"{self.demo}-h{self.step_s:g}-lead{self.leader_lag_s:g}-{beacon}-"
                f"{self.acceleration}-loss{self.loss:g}")

    def overrides(self) -> dict:
        return {"output": {"report": False}, "duration_s": DURATION_S[self.demo],
                "step_s": self.step_s,
                "actuation": {"leader_lag_s": self.leader_lag_s},
                "comms": {"beacon_interval_s": self.beacon_s or self.step_s,
                          "beacon_acceleration": self.acceleration, "loss": self.loss,
                          "seed": LOSS_SEED}}


def grid() -> list[Corner]:
    """Every corner (at step 0.1 s 'every step' is the 0.1 s beacon: listed once)."""
    out = []
    for demo, h, lag, beacon, acc, loss in itertools.product(
            DEMOS, STEPS, LEADER_LAGS, BEACONS, ACCELERATIONS, LOSSES):
        if beacon is not None and abs(beacon - h) < 1e-12:
            continue
        out.append(Corner(demo, h, lag, beacon, acc, loss))
    return out


@dataclass(frozen=True)
class Outcome:
    status: str
    collided: bool
    peaks: np.ndarray
    min_gap: float


def run(corner: Corner, name: str, out: Path) -> Outcome:
    """One law of a corner, as ``platoon compare`` would run it."""
    file = DEMOS[corner.demo]
    exp = with_protocol(load_experiment(file, corner.overrides()), name, str(file))
    res = simulate(exp, out / name, file=str(file))
    f = res.trajectories[res.trajectories.vehicle > 0]
    peaks = f.groupby("vehicle").spacing_error_m.apply(lambda e: e.abs().max()).to_numpy()
    return Outcome(res.status, bool((res.events.kind == "collision").any()), peaks,
                   float(f.gap_m.min()))


def disagreement(py: Outcome, cc: Outcome, tight: bool = True) -> str | None:
    """Why the twins disagree (None when they agree)."""
    if py.status != cc.status or py.collided != cc.collided:
        return f"status {py.status} / {cc.status}, collision {py.collided} / {cc.collided}"
    if py.peaks.shape != cc.peaks.shape:
        return f"followers {py.peaks.shape} / {cc.peaks.shape}"
    diff = np.abs(py.peaks - cc.peaks)
    if not np.all(diff <= np.maximum(0.05, 0.05 * cc.peaks)):
        return f"peak |e| {np.round(py.peaks, 3)} / {np.round(cc.peaks, 3)}"
    if abs(py.min_gap - cc.min_gap) > 0.05 * abs(cc.min_gap) + 1e-9:
        return f"min gap {py.min_gap:.3f} / {cc.min_gap:.3f}"
    if tight and (diff.max() > TIGHT_M or abs(py.min_gap - cc.min_gap) > TIGHT_M):
        return (f"beyond {TIGHT_M} m: peak |e| differ by {diff.max():.4f} m, min gap "
                f"{py.min_gap:.4f} / {cc.min_gap:.4f}")
    return None


def compare(corner: Corner, law: str, out: Path) -> tuple[str | None, Outcome, Outcome]:
    py = run(corner, law, out)
    cc = run(corner, f"cc-{law}", out)
    return disagreement(py, cc), py, cc


if __name__ == "__main__":  # the whole grid, with a line per corner and law
    import sys
    import tempfile
    import time

    todo = grid()
    if len(sys.argv) > 1:  # a share of the corners: "i/k"
        i, k = map(int, sys.argv[1].split("/"))
        todo = todo[i::k]
    bad = 0
    started = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        for c in todo:
            for law in LAWS:
                why, py, cc = compare(c, law, Path(tmp) / c.id)
                bad += why is not None
                print(f"{c.id:52s} {law:11s} {py.status:9s} gap {py.min_gap:7.3f} "
                      f"peak1 {py.peaks[0]:6.3f} {'OK' if why is None else 'DIFFER: ' + why}",
                      flush=True)
    print(f"{len(todo) * len(LAWS)} pairs, {bad} disagree, {time.time() - started:.0f} s")
