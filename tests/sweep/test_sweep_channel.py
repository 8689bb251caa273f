"""The channel sweep shipped with issue 22 and its report figure."""

from __future__ import annotations

import base64
from pathlib import Path

import pandas as pd

from platoon.comms.spec import gilbert_from_loss
from platoon.sweep import load_sweep
from platoon.sweep.channel import channel_axes, channel_figure

EXAMPLES = Path(__file__).resolve().parents[2] / "sumo_scenarios" / "sweeps"
POLICY = {"compositional": "constant", "conventional": "constant", "path-cacc": "constant",
          "acc": "time-headway", "ploeg-cacc": "time-headway", "consensus": "time-headway"}


def test_the_channel_sweep_expands_to_every_controller_and_channel():
    """72 runs, each controller with its own spacing policy, Gilbert's channel written out
    by its transition probabilities (loss rate and mean burst kept beside them)."""
    sweep = load_sweep(EXAMPLES / "channel-bursts.toml", preflight=False)
    assert len(sweep.runs) == 6 * 4 * 3
    seen = set()
    for run in sweep.runs:
        e = run.experiment
        protocol = e["controller"]["protocol"]
        assert e["platoon"]["spacing_policy"] == POLICY[protocol]
        ge = e["comms"]["channel"]["gilbert_elliott"]
        p_gb, p_bg = gilbert_from_loss(ge["loss_rate"], ge["mean_burst"])
        assert (ge["p_good_bad"], ge["p_bad_good"]) == (p_gb, p_bg)
        assert e["comms"]["channel"]["models"] == ["gilbert-elliott"]
        seen.add((protocol, ge["loss_rate"], ge["mean_burst"]))
    assert len(seen) == 72
    x, panel, lines = channel_axes(list(sweep.fields))
    assert x.endswith("loss_rate") and panel.endswith("mean_burst")
    assert lines == ["controller.protocol"]


def test_the_channel_figure_draws_collided_runs_too():
    """Every run with metrics is drawn, collided ones as crosses; no figure without a swept
    loss parameter."""
    rows = []
    for protocol in ("compositional", "ploeg-cacc"):
        for loss in (0.0, 0.2):
            for burst in (1.0, 5.0):
                collided = protocol == "ploeg-cacc" and loss > 0
                rows.append({"controller.protocol": protocol,
                             "comms.channel.gilbert_elliott.loss_rate": loss,
                             "comms.channel.gilbert_elliott.mean_burst": burst,
                             "status": "collision" if collided else "ok",
                             "metrics.safety.min_gap_m": 0.1 if collided else 5.0,
                             "metrics.string_stability.max_pairwise_ratio_linf": 1.0 + loss})
    frame = pd.DataFrame(rows)
    fields = ["comms.channel.gilbert_elliott.loss_rate",
              "comms.channel.gilbert_elliott.mean_burst", "controller.protocol"]
    png = base64.b64decode(channel_figure(frame, fields))
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert channel_figure(frame, ["controller.protocol"]) is None
