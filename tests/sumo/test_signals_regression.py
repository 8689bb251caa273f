"""No regression from the signal layer: the shipped motorway experiments (no signals on
their routes) drive the trajectories they drove before issue 26, to 1e-9 m.

The baseline ``data/motorway-baseline.npz`` was written by ``motorway_baseline.py`` on main
before the signal layer was merged (2eca2cf: issues 20 and 21 changed the peers' and the
leader's motion, on purpose; c4014b9 was the first baseline); the default suite reruns 20 s of
``highway-sinusoid`` and ``brake-peers`` (every step), ``pytest -m extended`` the four
shipped SUMO experiments over their whole horizons (every 10th step). Each scripted one
also runs with ``leader.signals = "ignore"``, which must give the same.
"""

from __future__ import annotations

import numpy as np
import pytest
from motorway_baseline import BASELINE, CASES, key, trajectories

BASE = np.load(BASELINE)


def _check(which: str, name: str, duration, every: int, tmp_path) -> None:
    want_t, want_x, want_v = (BASE[key(which, name) + s] for s in ("/t", "/x", "/v"))
    # merge-traffic's leader is SUMO-driven ('ignore' is for scripted leaders: refused)
    for mode in (None,) if name == "merge-traffic" else (None, "ignore"):
        over = {"leader": {"signals": mode}} if mode else None
        t, x, v = trajectories(name, duration, every, tmp_path / f"{mode}", over)
        assert x.shape == want_x.shape, (name, mode)
        np.testing.assert_array_equal(t, want_t)
        np.testing.assert_allclose(x, want_x, rtol=0, atol=1e-9, err_msg=f"{name} {mode}")
        np.testing.assert_allclose(v, want_v, rtol=0, atol=1e-9, err_msg=f"{name} {mode}")


@pytest.mark.parametrize(("which", "name", "duration", "every"),
                         [c for c in CASES if c[0] == "short"], ids=lambda c: str(c))
def test_motorway_trajectories_are_unchanged(which, name, duration, every, tmp_path):
    _check(which, name, duration, every, tmp_path)


@pytest.mark.extended
@pytest.mark.parametrize(("which", "name", "duration", "every"),
                         [c for c in CASES if c[0] == "full"], ids=lambda c: str(c))
def test_motorway_trajectories_are_unchanged_over_whole_runs(which, name, duration, every,
                                                             tmp_path):
    _check(which, name, duration, every, tmp_path)
