"""The gap-energy-safety trade-off: the shipped sweep gives every controller the same gaps,
and a sweep's report plots energy saving against gap with the unsafe and the not string
stable runs marked (a small version of the shipped sweep)."""

from __future__ import annotations

import base64
import io
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from platoon.analysis.savings import tradeoff_frame
from platoon.sweep import load_sweep, run_sweep
from platoon.sweep.spec import read_toml

SHIPPED = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "sweeps" / \
    "tradeoff-trucks.toml"


def test_shipped_tradeoff_sweep_gives_every_controller_the_same_gaps():
    sweep = load_sweep(SHIPPED, preflight=False)
    assert len(sweep.runs) == 120
    gaps: dict[tuple[str, str], list[float]] = {}
    for run in sweep.runs:
        e = run.experiment
        p = e["platoon"]
        assert p["vehicle_class"] == ["truck"] * 6 and e["energy"]["drafting"] is True
        speed = e["initial"]["speed_mps"][0]
        if p["spacing_policy"] == "time-headway":
            gap = p["standstill_m"][1] + p["headway_s"][1] * speed
        else:
            gap = p["spacing_m"][1]
        gaps.setdefault((e["leader"]["profile"], e["controller"]["protocol"]), []).append(gap)
    assert len(gaps) == 2 * 6
    reference = gaps[("braking", "compositional")]
    assert reference == sorted(reference) and len(reference) == 10
    for key, got in gaps.items():
        np.testing.assert_allclose(got, reference, atol=0.002, err_msg=str(key))


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory) -> Path:
    """The shipped sweep cut down: braking only, 20 s, two controllers at two gaps."""
    tmp = tmp_path_factory.mktemp("tradeoff")
    data = read_toml(SHIPPED)
    base = data["base"]
    text = SHIPPED.read_text()
    head = text[:text.index("[base]")]
    lines = [head.replace('name = "tradeoff-trucks"', 'name = "tradeoff-small"'), "[base]"]
    for key, value in base.items():
        lines += [f"{key}.{k} = {v!r}".replace("'", '"').replace("True", "true")
                  .replace("False", "false") for k, v in value.items()] \
            if isinstance(value, dict) else [f"{key} = {value!r}".replace("'", '"')]
    lines += ['duration_s = 20.0', "", "[grid]", '"leader.profile" = ["braking"]', "",
              "[zip]",
              '"controller.protocol" = ["path-cacc", "path-cacc", "acc", "acc"]',
              '"platoon.spacing_policy" = ["constant", "constant", "time-headway", '
              '"time-headway"]',
              '"platoon.spacing_m" = [10.0, 30.0, 10.0, 30.0]',
              '"platoon.headway_s" = [0.36, 1.26, 0.36, 1.26]']
    text = "\n".join(ln for ln in lines if not ln.startswith("duration_s = 60"))
    path = tmp / "small.toml"
    path.write_text(text + "\n")
    out = tmp / "out"
    run_sweep(path, out, workers=2, quiet=True, report=True)
    return out


def test_tradeoff_report_marks_collisions_and_string_stability(small_sweep):
    frame = pd.read_parquet(small_sweep / "results.parquet")
    data = tradeoff_frame(frame, ["leader.profile", "controller.protocol",
                                  "platoon.spacing_policy", "platoon.spacing_m",
                                  "platoon.headway_s"])
    assert len(data) == 4 and set(data.panel) == {"braking"}
    acc = data[data.controller == "acc"].set_index("gap_m")
    path = data[data.controller == "path-cacc"].set_index("gap_m")
    # 10 m: PATH (constant spacing, the leader's data) holds, ACC at a 0.36 s headway does
    # not; 30 m: both safe (as in the shipped sweep)
    assert acc.collided.tolist() == [True, False]
    assert path.collided.tolist() == [False, False]
    # the collision flag is the run's own: status collision or a counted collision
    statuses = frame.set_index("run_id").status
    for row in data.itertuples():
        assert row.collided == (statuses[row.run_id] == "collision")
    # closer is more saving for the same controller, while it stays safe
    safe = path[~path.collided]
    assert safe.saving_pct.is_monotonic_decreasing and safe.saving_pct.iloc[0] > 2.0
    text = (small_sweep / "report.html").read_text()
    assert "Energy saving against gap" in text and "smallest safe, string-stable gap" in text
    img = re.search(r'alt="energy saving against gap" src="data:image/png;base64,([^"]+)"', text)
    from PIL import Image  # matplotlib's own dependency

    png = Image.open(io.BytesIO(base64.b64decode(img.group(1))))
    assert png.size[0] > 500 and png.size[1] > 300
