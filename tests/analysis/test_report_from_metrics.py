"""The run record is computed once: reports read ``metrics.json`` (the typed record) and
recompute from the trajectories only for a record of an older schema."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest
from test_analysis_report import parse

from platoon.analysis import SCHEMA_VERSION, Metrics, load_metrics
from platoon.analysis import metrics as metrics_module
from platoon.analysis.metrics import StaleMetrics, read_metrics_json
from platoon.analysis.report import write_comparison_report, write_run_report
from platoon.config import experiment_from_dict
from platoon.errors import InputError
from platoon.runner import simulate

TAMPERED_PEAK_M = 123.456789
TAMPERED_GAP_M = 98.7654321


def _run(path, protocol="compositional"):
    exp = experiment_from_dict({
        "name": f"rec-{protocol}", "duration_s": 20.0, "step_s": 0.1,
        "platoon": {"size": 5, "spacing_m": 8.0},
        "leader": {"profile": "sinusoid", "amplitude_mps": 1.0, "frequency_hz": 0.1},
        "controller": {"protocol": protocol},
        "output": {"report": False},
    })
    return simulate(exp, path)


def _tamper(run_dir, **changes):
    """Rewrite metrics.json with figures no trajectory can give."""
    path = run_dir / "metrics.json"
    data = json.loads(path.read_text())
    data["string_stability"]["per_vehicle"][2]["peak_abs_error_m"] = TAMPERED_PEAK_M
    data["string_stability"]["max_peak_abs_error_m"] = TAMPERED_PEAK_M
    data["safety"]["min_gap_m"] = TAMPERED_GAP_M
    data.update(changes)
    path.write_text(json.dumps(data))


@pytest.fixture()
def no_recompute(monkeypatch):
    """Call it, and from then on any metric reduction over the trajectories fails the test."""
    def refuse(self, df):
        raise AssertionError("the report recomputed the metrics from the trajectories")

    return lambda: monkeypatch.setattr(metrics_module._Reducer, "add", refuse)


def _cells(page, table):
    return [c for row in page.tables[table] for c in row]


def _has(cells, value):
    # the report's cells show 4 significant digits
    return any(_num(c) is not None and math.isclose(_num(c), value, rel_tol=1e-3)
               for c in cells)


def _num(text):
    try:
        return float(text)
    except ValueError:
        return None


def test_run_report_is_built_from_metrics_json(tmp_path, no_recompute):
    run = _run(tmp_path / "run")
    _tamper(run.path)
    no_recompute()
    report = write_run_report(run.path)
    page = parse(report)
    assert _has(_cells(page, "per-vehicle"), TAMPERED_PEAK_M)
    assert _has(_cells(page, "summary"), TAMPERED_GAP_M)
    csv = pd.read_csv(run.path / "metrics.csv")
    assert csv.peak_abs_error_m.iloc[2] == pytest.approx(TAMPERED_PEAK_M)


def test_comparison_report_is_built_from_metrics_json(tmp_path, no_recompute):
    runs = [_run(tmp_path / p, p) for p in ("compositional", "conventional")]
    _tamper(runs[1].path)
    no_recompute()
    write_comparison_report([r.path for r in runs], tmp_path / "cmp",
                            labels=["compositional", "conventional"], title="t")
    table = pd.read_csv(tmp_path / "cmp" / "metrics.csv")
    gaps = dict(zip(table.run, table.min_gap_m, strict=True))
    assert gaps["conventional"] == pytest.approx(TAMPERED_GAP_M)
    assert gaps["compositional"] == pytest.approx(runs[0].metrics.safety.min_gap_m)


def test_an_older_schema_is_recomputed_from_the_files(tmp_path):
    run = _run(tmp_path / "run")
    true = run.metrics
    _tamper(run.path, schema=1)
    again = load_metrics(run.path)
    assert again.schema == SCHEMA_VERSION
    assert again.safety.min_gap_m == pytest.approx(true.safety.min_gap_m, rel=1e-12)
    assert again.string_stability.max_peak_abs_error_m == pytest.approx(
        true.string_stability.max_peak_abs_error_m, rel=1e-12)
    assert again.status == "ok" and again.wall_time_s == true.wall_time_s  # runner's fields kept
    report = write_run_report(run.path)
    assert not _has(_cells(parse(report), "per-vehicle"), TAMPERED_PEAK_M)


def test_the_record_round_trips_through_strict_json(tmp_path):
    run = _run(tmp_path / "run")
    m = run.metrics
    assert isinstance(m, Metrics)
    on_disk = read_metrics_json(run.path / "metrics.json")
    assert on_disk == m
    assert Metrics.from_dict(json.loads(json.dumps(m.to_dict(), allow_nan=False))) == m
    # the typed sections and the metrics.json layout are one record
    assert m["safety"]["min_gap_m"] == m.safety.min_gap_m
    assert m["string_stability"]["strict_l2"] is m.string_stability.strict_l2
    rows = m.to_pandas()
    assert list(rows.vehicle) == [1, 2, 3, 4]
    assert rows.peak_abs_error_m.max() == pytest.approx(m.string_stability.max_peak_abs_error_m)
    assert m.summary_row()["min_gap_m"] == m.safety.min_gap_m


def test_a_foreign_record_is_refused_with_its_field(tmp_path):
    run = _run(tmp_path / "run")
    data = run.metrics.to_dict()
    with pytest.raises(StaleMetrics, match="schema"):
        Metrics.from_dict({**data, "schema": 1})
    with pytest.raises(InputError, match="unknown field.*speling"):
        Metrics.from_dict({**data, "speling": 1})
    broken = json.loads(json.dumps(data))
    del broken["safety"]["min_gap_m"]
    with pytest.raises(InputError, match=r"^safety\.min_gap_m: missing"):
        Metrics.from_dict(broken)
    broken = json.loads(json.dumps(data))
    broken["string_stability"]["per_vehicle"][1]["peek"] = 1.0
    with pytest.raises(InputError, match=r"string_stability\.per_vehicle\[1\]: unknown.*peek"):
        Metrics.from_dict(broken)
