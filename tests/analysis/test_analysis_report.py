"""Reports render: self-contained HTML, every image a valid PNG, every controller tabulated."""

from __future__ import annotations

import base64
import io
import math
import sys
import types
from html.parser import HTMLParser

import matplotlib.image
import pandas as pd
import pytest

from platoon.analysis.report import build_reports, write_comparison_report, write_run_report
from platoon.errors import InputError

PROTOCOLS = ("compositional", "conventional", "naive")


class _Page(HTMLParser):
    """Collects <img> sources, the text of the headline and of every table's cells."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.tables: dict[str, list[list[str]]] = {}
        self.headline = ""
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._in_headline = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "table":
            self._table = a.get("id", "")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "p" and a.get("class") == "headline":
            self._in_headline = True

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None
        elif tag == "p":
            self._in_headline = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._in_headline:
            self.headline += data


def parse(path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def assert_images_are_png(page: _Page, at_least: int) -> None:
    assert len(page.images) >= at_least
    for src in page.images:
        assert src.startswith("data:image/png;base64,"), src[:40]
        raw = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert raw[:8] == b"\x89PNG\r\n\x1a\n"
        img = matplotlib.image.imread(io.BytesIO(raw), format="png")
        assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50


@pytest.fixture(scope="module")
def comparison(tmp_path_factory, lti):
    base = tmp_path_factory.mktemp("cmp")
    for p in PROTOCOLS:
        lti.simulate(
            base / "runs" / p,
            protocol=p,
            n=6,
            # two tones: config.toml describes the leader as a band (a chirp), so the
            # analytic class is the worst case over frequency, as for any broadband leader
            leader=lti.multisine([1, 2], 0.3 / (2 * math.pi), 0.5),
            duration_s=120.0,
            name="scenario",
        )
    return base


def test_run_report(comparison):
    run_dir = comparison / "runs" / "conventional"
    path = write_run_report(run_dir)
    assert path == run_dir / "report.html"
    page = parse(path)
    assert_images_are_png(page, at_least=5)
    assert "conventional" in page.headline and "not strictly L2 string stable" in page.headline
    per_vehicle = pd.read_csv(run_dir / "metrics.csv")
    assert list(per_vehicle.vehicle) == [1, 2, 3, 4, 5]
    assert {
        "peak_abs_error_m",
        "l2_error_m_sqrt_s",
        "rms_error_m",
        "ratio_l2",
        "ratio_linf",
    } <= set(per_vehicle.columns)
    assert "http" not in path.read_text()  # self-contained


def test_comparison_report(comparison, tmp_path):
    runs = [comparison / "runs" / p for p in PROTOCOLS]
    out = tmp_path / "out"
    path = write_comparison_report(runs, out, labels=list(PROTOCOLS), title="three laws")
    assert path == out / "report.html"
    page = parse(path)
    assert_images_are_png(page, at_least=5)
    table = page.tables["metrics"]
    header, rows = table[0], table[1:]
    assert [r[0] for r in rows] == list(PROTOCOLS)
    for col in (
        "head_to_tail_l2",
        "head_to_tail_linf",
        "growth",
        "max_peak_error_m",
        "strict_l2",
        "strict_linf",
        "min_gap_m",
        "collisions",
        "max_abs_command_mps2",
        "saturated_time_share",
        "rms_jerk_mps3",
        "fuel_total_mg",
    ):
        assert col in header
    growth = dict(
        zip((r[0] for r in rows), (r[header.index("growth_class")] for r in rows), strict=True)
    )
    assert growth == {
        "compositional": "polynomial",
        "conventional": "geometric",
        "naive": "polynomial",
    }
    sup = {r[0]: float(r[header.index("analytic_sup_gamma")]) for r in rows}
    assert sup["conventional"] == pytest.approx(1.468, abs=1e-3)
    assert sup["compositional"] == pytest.approx(2.0, abs=1e-3)  # Gamma_2 -> 2/1 as w -> 0
    for p in PROTOCOLS:
        assert p in page.headline
    assert page.headline.startswith("No controller keeps spacing errors from growing")
    assert "grow polynomially under compositional (exponent" in page.headline
    assert "grow geometrically under conventional (x" in page.headline
    csv = pd.read_csv(out / "metrics.csv")
    assert list(csv.run) == list(PROTOCOLS)
    assert set(pd.read_csv(out / "per_vehicle.csv").run) == set(PROTOCOLS)


def test_headline_names_the_controller_that_keeps_errors_bounded(tmp_path, lti):
    lti.simulate(
        tmp_path / "runs" / "gps",
        protocol="compositional",
        l2_topology="absolute",
        n=6,
        leader=lti.sinusoid(0.5, 1.0),
        duration_s=100.0,
    )
    lti.simulate(
        tmp_path / "runs" / "path",
        protocol="compositional",
        n=6,
        leader=lti.sinusoid(0.05, 1.0),
        duration_s=100.0,
    )
    (path,) = build_reports([tmp_path])
    page = parse(path)
    assert page.headline.startswith("Spacing errors do not grow down the platoon under gps (")
    assert "grow polynomially under path" in page.headline


def test_build_reports_dispatch(tmp_path, monkeypatch, lti):
    for p in ("a", "b"):
        lti.simulate(tmp_path / "pair" / p, n=3, duration_s=30.0)
    pair = tmp_path / "pair"
    paths = build_reports([pair / "a", pair])  # a run dir, then a dir holding run dirs
    assert paths == [pair / "a" / "report.html", pair / "report.html"]
    assert list(pd.read_csv(pair / "metrics.csv").run) == ["a", "b"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"empty: not a run, comparison or sweep directory"):
        build_reports([empty])
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "results.parquet").write_bytes(b"")
    fake = types.ModuleType("platoon.sweep.report")
    fake.write_sweep_report = lambda d: d / "report.html"
    monkeypatch.setitem(sys.modules, "platoon.sweep.report", fake)
    assert build_reports([sweep]) == [sweep / "report.html"]


@pytest.mark.parametrize(("change", "reason"), [
    ({}, None),
    ({"actuation": {"lag_s": 0.4}}, None),  # the lag is in the analytic model
    # a constant delay with beacons every step is in the model; a beacon hold is not
    ({"comms": {"enabled": True, "delay_s": 0.1, "beacon_interval_s": 0.05}}, None),
    ({"comms": {"enabled": True, "delay_s": 0.1, "beacon_interval_s": 0.2}},
     "V2V beacon hold"),
    ({"controller": {"protocol": "compositional",
                     "L1": {"kind": "saturated", "limit": 0.05}}}, "L1 is saturated"),
    ({"platoon": {"size": 6, "spacing_m": 10.0, "accel_max_mps2": 0.1,
                  "decel_max_mps2": 0.1}}, "commands saturated"),
])
def test_the_report_says_why_the_analytic_gamma_is_withheld(tmp_path, change, reason):
    """|Gamma| is drawn as the loop's analytic response only where the loop is that LTI
    model; elsewhere the report names what makes it differ (a real ideal run each)."""
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    d = {"name": "g", "plant": "ideal", "duration_s": 60.0, "step_s": 0.05,
         "platoon": {"size": 6, "spacing_m": 10.0, "accel_max_mps2": 50.0,
                     "decel_max_mps2": 50.0},
         "leader": {"profile": "sinusoid", "speed_mps": 20.0, "amplitude_mps": 0.5,
                    "frequency_hz": 0.1},
         "controller": {"protocol": "compositional"}, "output": {"report": True}}
    for k, v in change.items():
        d[k] = {**d.get(k, {}), **v}
    simulate(experiment_from_dict(d), tmp_path / "run")
    text = (tmp_path / "run" / "report.html").read_text()
    if reason is None:
        assert "analytic response of this loop" in text and "withheld" not in text
    else:
        assert "analytic response of this loop" not in text
        assert "analytic LTI response" not in text
        assert "no analytic curve: the loop is not the LTI model" in text and reason in text


def test_a_bounded_best_controller_is_not_called_growing():
    """When the best controller's errors rise to a peak within the platoon and level off
    (bounded), the headline says so and does not open with 'No controller keeps spacing
    errors from growing' (which read as a contradiction on the main job)."""
    from platoon.analysis.report import comparison_headline

    def metrics(cls, h2t):
        return {"status": "ok", "n_vehicles": 8, "safety": {"collisions": 0, "overlap_steps": 0},
                "string_stability": {"growth": {"class": cls, "settled_followers": 7,
                                                "followers": 7},
                                     "head_to_tail_ratio_linf": h2t}}

    text = comparison_headline([("compositional", metrics("bounded", 3.1)),
                                ("conventional", metrics("geometric", 12.4))])
    assert not text.startswith("No controller keeps"), text
    assert "stay bounded" in text and "compositional" in text.split("grow")[0], text
