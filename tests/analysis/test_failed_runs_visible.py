"""A run that did not finish as planned is visible everywhere (issue 21: a collided run showed
``strict_linf = True`` and the sweep report dropped collided series): hollow markers, dashed
lines and a label in every plot, blank stability columns with the reason, and 16 controllers
told apart by colour and marker.  These tests look at the figures' artists."""

from __future__ import annotations

import copy
import itertools

import pandas as pd
import pytest
from matplotlib.colors import to_hex
from matplotlib.figure import Figure

from platoon.analysis.load import load_run
from platoon.analysis.metrics import STABILITY_COLUMNS, summary_row
from platoon.analysis.report import _plot_errors, _plot_peaks, _view
from platoon.config import experiment_from_dict
from platoon.runner import simulate


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A real collision on SUMO (five cars 5 m apart, the leader braking at 6 m/s^2, the
    compositional law with a 0.5 s lag it does not know) and a run that ends well."""
    root = tmp_path_factory.mktemp("failed")
    base = {"name": "crash", "plant": "sumo", "duration_s": 12.0, "step_s": 0.1,
            "platoon": {"size": 5, "length_m": 4.0, "spacing_m": 5.0, "decel_max_mps2": 9.0},
            "initial": {"speed_mps": 30.0},
            "leader": {"profile": "braking", "speed_mps": 30.0, "start_s": 2.0,
                       "decel_mps2": 6.0, "step_to_mps": 0.0},
            "actuation": {"lag_s": 0.5}, "sumo": {"scenario": "highway"},
            "output": {"report": False}}
    crash = simulate(experiment_from_dict(base), root / "crash")
    calm = simulate(experiment_from_dict({**base, "name": "calm", "actuation": {"lag_s": 0.0},
                                          "leader": {"profile": "constant",
                                                     "speed_mps": 30.0}}), root / "calm")
    assert crash.status == "collision" and calm.status == "ok"
    return crash, calm


def test_a_collided_run_has_blank_stability_columns_with_the_reason(runs):
    crash, calm = runs
    row = summary_row(crash.metrics)
    assert all(row[c] is None for c in STABILITY_COLUMNS)
    assert row["stability_note"].startswith("no verdict: collided at ")
    assert crash.metrics["string_stability"]["strict_linf"] is not None  # measured, kept
    ok = summary_row(calm.metrics)
    assert ok["stability_note"] is None and ok["strict_linf"] is not None


def _peak_lines(items):
    fig = Figure()
    ax = fig.subplots()
    _plot_peaks(ax, items)
    return [ln for ln in ax.get_lines() if ln.get_label() and not ln.get_label().startswith("_")]


def test_the_peak_plot_marks_a_failed_run_and_tells_16_controllers_apart(runs):
    crash, calm = runs
    items = [(f"c{k}", copy.deepcopy(calm.metrics.to_dict())) for k in range(15)]
    items.insert(7, ("crashed", crash.metrics.to_dict()))
    lines = _peak_lines(items)
    assert len(lines) == 16
    looks = {(to_hex(ln.get_color()), ln.get_marker()) for ln in lines}
    assert len(looks) == 16  # every controller its own colour-and-marker
    for ln in lines:
        failed = ln.get_label().startswith("crashed")
        assert (ln.get_linestyle() == "--") == failed, ln.get_label()
        assert (ln.get_markerfacecolor() == "none") == failed, ln.get_label()
    crashed = next(ln for ln in lines if ln.get_label().startswith("crashed"))
    assert "collided at" in crashed.get_label() and "no verdict" in crashed.get_label()


def test_the_time_plots_mark_a_failed_run(runs):
    crash, calm = runs
    for res, failed in ((crash, True), (calm, False)):
        fig = Figure()
        ax = fig.subplots()
        _plot_errors(_view(load_run(res.path)), ax)
        styles = {ln.get_linestyle() for ln in ax.get_lines()}
        assert styles == ({"--"} if failed else {"-"})
        texts = [t.get_text() for t in ax.texts]
        assert any("collided" in t and "no verdict" in t for t in texts) == failed


def test_the_sweep_report_keeps_a_collided_series(tmp_path):
    from platoon.sweep.report import _figure

    rows = []
    for proto, status in itertools.product(("a", "b"), ("ok", "collision")):
        for size in (3, 5):
            rows.append({"controller.protocol": proto, "platoon.size": size,
                         "status": status if proto == "b" and size == 5 else "ok",
                         "metrics.string_stability.max_peak_abs_error_m": 1.0 + size})
    frame = pd.DataFrame(rows).drop_duplicates(["controller.protocol", "platoon.size",
                                                "status"])
    import matplotlib.pyplot as plt

    captured = {}
    real = plt.subplots

    def spy(*a, **kw):
        fig, axes = real(*a, **kw)
        captured["axes"] = axes
        return fig, axes

    plt.subplots = spy
    try:
        assert _figure(frame, "platoon.size", ["controller.protocol"]) is not None
    finally:
        plt.subplots = real
    ax = captured["axes"].ravel()[0]
    labels = [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]
    assert any(lab.startswith("b") and "collision" in lab for lab in labels), labels
    hollow = [ln for ln in ax.get_lines() if ln.get_markerfacecolor() == "none"
              and ln.get_marker() not in (None, "None", "")]
    assert hollow and all(ln.get_ydata()[0] == 6.0 for ln in hollow)  # the collided point
