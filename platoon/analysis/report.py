"""Self-contained HTML reports of runs and comparisons (plots embedded as PNG data URIs).

* :func:`write_run_report` - ``report.html`` and ``metrics.csv`` (per-vehicle table) in a run.
* :func:`write_comparison_report` - several runs side by side: one table, shared-axis plots and
  a headline sentence, computed from the numbers, naming which controller keeps spacing errors
  from growing down the platoon.
* :func:`build_reports` - ``platoon report DIR...``.

Reports read only the run directory files (:func:`platoon.analysis.load_run`).

matplotlib is imported where a figure is drawn, not with this module: ``platoon compare``
draws its figures in worker processes, and the process that simulates and writes the HTML
never loads it (issue 16).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.analysis.frequency import (
    analytic_gamma_for_config,
    analytic_withheld,
    empirical_gamma,
    sup_gamma_for_config,
    trusted,
)
from platoon.analysis.load import Run, load_run, read_steps
from platoon.analysis.metrics import Metrics, load_metrics, per_vehicle_table, summary_row
from platoon.analysis.savings import energy_section
from platoon.analysis.signals import mark_signals
from platoon.analysis.signals import report_section as signals_section
from platoon.disturbance import cut_in_windows
from platoon.errors import InputError
from platoon.leader_drive import vehicles_text

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

REPORT = "report.html"
METRICS_CSV = "metrics.csv"
PER_VEHICLE_CSV = "per_vehicle.csv"
#: Coherence above which an empirical |Gamma| point is drawn as trustworthy.
COHERENCE_MIN = 0.9
#: Most time samples drawn per curve (longer records are decimated for plotting only).
MAX_PLOT_SAMPLES = 4000
#: Most cells (time samples x vehicles) of a spacing-error heat map.
MAX_HEATMAP_CELLS = 500_000
#: Most followers whose |Gamma_i| is estimated and drawn (evenly spaced along the platoon).
MAX_GAMMA_CURVES = 12

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}
th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}
th{background:#eee} td.l{text-align:left}
.headline{font-size:1.15em;background:#f4f4ff;padding:0.7em;border-left:4px solid #557}
img{max-width:100%;margin:0.5em 0}
"""


#: Figure width [inch] (600 px at :data:`DPI`).
FIGURE_WIDTH_IN = 7.5
#: Resolution of the embedded PNGs [dots per inch].
DPI = 80
#: Fixed margins of every figure [inch]: room for the tick labels and axis labels on the
#: left and at the bottom, a panel title above each panel of a stacked figure. A fixed
#: layout instead of matplotlib's constrained layout, which measured every tick label of
#: every axes before drawing: 40-50 % of a report's drawing time (issue 16).
MARGIN_LEFT_IN, MARGIN_RIGHT_IN, MARGIN_BOTTOM_IN, MARGIN_TOP_IN = 0.85, 0.2, 0.55, 0.12
#: Height of a panel title and the gap between stacked panels [inch].
TITLE_IN, PANEL_GAP_IN = 0.28, 0.1


def _fixed_layout(fig: Figure, rows: int = 1, titled: bool = False) -> None:
    """Place ``rows`` stacked axes within the fixed margins (panel titles when ``titled``)."""
    w, h = fig.get_size_inches()
    top = MARGIN_TOP_IN + (TITLE_IN if titled else 0.0)
    gap = PANEL_GAP_IN + (TITLE_IN if titled else 0.0)
    axes_h = (h - top - MARGIN_BOTTOM_IN - (rows - 1) * gap) / rows
    fig.subplots_adjust(left=MARGIN_LEFT_IN / w, right=1 - MARGIN_RIGHT_IN / w,
                        bottom=MARGIN_BOTTOM_IN / h, top=1 - top / h, hspace=gap / axes_h)


def _subplots(rows: int, height: float, **kw: Any) -> tuple[Figure, Any]:
    """A figure outside pyplot (no global backend state; rendered by Agg on savefig) of
    ``rows`` titled panels stacked in the fixed layout."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIGURE_WIDTH_IN, height))
    axes = fig.subplots(rows, 1, squeeze=False, **kw)
    _fixed_layout(fig, rows, titled=True)
    return fig, axes


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _img(uri: str, alt: str) -> str:
    return f'<img src="{uri}" alt="{html.escape(alt)}">'


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "&ndash;"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _table(df: pd.DataFrame, table_id: str) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False):
        cells = "".join(
            f'<td class="l">{_fmt(v)}</td>' if isinstance(v, str) else f"<td>{_fmt(v)}</td>"
            for v in row
        )
        body.append(f"<tr>{cells}</tr>")
    return f'<table id="{table_id}"><tr>{head}</tr>{"".join(body)}</table>'


@dataclass(frozen=True)
class _View:
    """What the report draws of one run, read once and bounded in size whatever the run's
    length: the metrics (streamed from the file), spacing errors and speeds decimated to
    :data:`MAX_PLOT_SAMPLES` steps (wide: index ``time_s``, one column per vehicle), and
    the full-rate spacing errors of the :data:`MAX_GAMMA_CURVES` followers whose error
    transfer is estimated, with their predecessors (long format)."""

    run: Run
    metrics: Metrics
    errors: pd.DataFrame
    speeds: pd.DataFrame
    gamma_vehicles: list[int]
    gamma_input: pd.DataFrame
    #: :func:`platoon.analysis.frequency.empirical_gamma` of ``gamma_input`` when computed already
    #: (:func:`with_empirical_gamma`: a comparison draws it in two reports).
    empirical: pd.DataFrame | None = field(default=None, compare=False)


def with_empirical_gamma(view: _View) -> _View:
    """``view`` carrying its empirical |Gamma| estimate (unchanged when there is none)."""
    try:
        return dataclasses.replace(view, empirical=empirical_gamma(view.gamma_input))
    except InputError:  # drawn as "no spectrum" where the plot asks again
        return view


def _metrics_of(run: Run) -> Metrics:
    """The run's record as ``metrics.json`` holds it; recomputed from the files only for a run
    of an older schema (or without one): :func:`platoon.analysis.metrics.load_metrics`."""
    return load_metrics(run)


def _gamma_vehicles(n: int) -> list[int]:
    """Followers 2..n-1 (those with an error ahead), at most MAX_GAMMA_CURVES, evenly spaced."""
    if n - 2 <= MAX_GAMMA_CURVES:
        return list(range(2, n))
    return sorted({int(round(i)) for i in np.linspace(2, n - 1, MAX_GAMMA_CURVES)})


def _view(run: Run) -> _View:
    import pyarrow.parquet as pq

    metrics = _metrics_of(run)
    n = int(metrics["n_vehicles"])
    chosen = _gamma_vehicles(n)
    need = sorted({j for i in chosen for j in (i - 1, i)})
    steps = pq.ParquetFile(run.trajectories_path).metadata.num_rows // n
    every = max(1, steps // MAX_PLOT_SAMPLES)
    wide = read_steps(run.trajectories_path, n, ("spacing_error_m", "speed_mps"), every=every)
    full = read_steps(run.trajectories_path, n, ("spacing_error_m",), vehicles=need)
    if wide is None or full is None:  # not the runner's layout: the whole table
        traj = run.trajectories

        def pivot(col: str) -> pd.DataFrame:
            table = traj.pivot_table(index="time_s", columns="vehicle", values=col,
                                     dropna=False)
            return table.iloc[:: max(1, len(table) // MAX_PLOT_SAMPLES)]

        errors, speeds = pivot("spacing_error_m"), pivot("speed_mps")
        gamma_input = traj.loc[traj["vehicle"].isin(need),
                               ["time_s", "vehicle", "spacing_error_m"]]
    else:
        t, cols = wide
        index = pd.Index(t, name="time_s")
        errors = pd.DataFrame(cols["spacing_error_m"], index=index, columns=range(n))
        speeds = pd.DataFrame(cols["speed_mps"], index=index, columns=range(n))
        tf, cf = full
        gamma_input = pd.DataFrame({
            "time_s": np.repeat(tf, len(need)),
            "vehicle": np.tile(need, tf.size),
            "spacing_error_m": cf["spacing_error_m"].ravel(),
        })
    return _View(run, metrics, errors, speeds, chosen, gamma_input)


def _peaks(metrics: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    rows = metrics["string_stability"]["per_vehicle"]
    i = np.array([r["vehicle"] for r in rows], dtype=float)
    p = np.array([np.nan if r["peak_abs_error_m"] is None else r["peak_abs_error_m"] for r in rows])
    return i, p


def _max_peak(metrics: dict[str, Any]) -> float:
    p = _peaks(metrics)[1]
    p = p[np.isfinite(p)]
    return float(p.max()) if p.size else 0.0


def _viridis():
    import matplotlib

    return matplotlib.colormaps["viridis"]


def _plain_log_labels(*axes: Any) -> None:
    """Tick labels of log axes as plain numbers (0.4, 1, 10) instead of matplotlib's
    mathtext (4x10^-1, 10^0): the same ticks and values, without typesetting TeX for each
    label, which took a third of a log plot's drawing time (issue 16)."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        """matplotlib's choice of which log ticks to label, each label written ``%g``."""

        def __call__(self, x, pos=None):
            return f"{x:g}" if super().__call__(x, pos) else ""

    for axis in axes:
        axis.set_major_formatter(Plain())
        axis.set_minor_formatter(Plain(labelOnlyBase=False, minor_thresholds=(1, 0.4)))


def _sparse_minor_ticks(*axes: Any) -> None:
    """Minor ticks (and grid lines) of log axes at 2 and 5 times each power of ten, not at
    every integer multiple: the 1-2-5 grid still reads off a log scale, with a third of the
    tick objects, which matplotlib builds one by one (issue 16)."""
    from matplotlib.ticker import LogLocator

    for axis in axes:
        axis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))


def _plot_errors(view: _View, ax: Axes) -> None:
    from platoon.analysis.styles import FAILED_LINESTYLE, failure_label

    failed = failure_label(view.metrics)
    wide = view.errors
    end = float(wide.index.max()) if len(wide) else 0.0
    for k, (_, _, t0, t1) in enumerate(cut_in_windows(view.run.events, end)):
        ax.axvspan(t0, t1, color="tab:red", alpha=0.12, lw=0,
                   label="stranger in a gap (cut-in)" if k == 0 else None)
    mark_signals(ax, view.metrics)
    if view.metrics.get("maneuvers"):
        from platoon.analysis.maneuvers import mark_phases

        mark_phases(ax, view.run.events, end)
    cmap = _viridis()
    cols = [c for c in wide.columns if c >= 1]
    for k, v in enumerate(cols):
        ax.plot(
            wide.index,
            wide[v],
            color=cmap(k / max(1, len(cols) - 1)),
            lw=0.8,
            ls=FAILED_LINESTYLE if failed else "-",
            label=f"e{v}" if len(cols) <= 10 else None,
        )
    if failed:
        _mark_failed(ax, failed)
    ax.set(xlabel="time [s]", ylabel="spacing error e_i [m]")
    if len(cols) <= 10 and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)


def _plot_peaks(ax: Axes, items: list[tuple[str, dict[str, Any]]],
                spread: dict[str, list[dict[str, Any]]] | None = None) -> None:
    """Peak error against the vehicle index, one line per run; with ``spread`` (a
    controller's records over several seeds, closed-loop traffic) the median line and the
    min-max band over them."""
    from platoon.analysis.styles import failure_label, style

    for k, (label, metrics) in enumerate(items):
        i, p = _peaks(metrics)
        g = metrics["string_stability"]["growth"]["class"]
        seeds = (spread or {}).get(label) or []
        failed = next((f for f in map(failure_label, seeds or [metrics]) if f), None)
        # a failed run: hollow markers, dashed line, what ended it (issue 21)
        text = f"{label} ({failed}: no verdict)" if failed else f"{label} ({g})"
        if len(seeds) > 1:  # median [min-max] over the seeds
            stack = np.array([_peaks(m)[1] for m in seeds], dtype=float)
            p = np.nanmedian(stack, axis=0)
            kw = style(k, failed is not None)
            ax.fill_between(i, np.maximum(np.nanmin(stack, axis=0), 1e-9),
                            np.maximum(np.nanmax(stack, axis=0), 1e-9), color=kw["color"],
                            alpha=0.15, lw=0)
            text += f", median [min-max] of {len(seeds)} seeds"
        ax.semilogy(i, np.maximum(p, 1e-9), label=text, **style(k, failed is not None))
    _plain_log_labels(ax.yaxis)
    _sparse_minor_ticks(ax.yaxis)
    ax.set(xlabel="vehicle index i", ylabel="peak |e_i| [m] (log)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)


def _plot_heatmap(view: _View, ax: Axes, vmax: float | None = None) -> None:
    wide = view.errors
    # a ~600-pixel-wide image shows no more: a long run of a large platoon is thinned in time
    wide = wide.iloc[:: max(1, -(-wide.size // MAX_HEATMAP_CELLS))]
    cols = [c for c in wide.columns if c >= 1]
    data = wide[cols].to_numpy(dtype=float).T
    vmax = vmax or float(np.nanmax(np.abs(data))) or 1.0
    t = wide.index.to_numpy(dtype=float)
    mesh = ax.pcolormesh(
        t,
        np.asarray(cols, dtype=float),
        data,
        cmap="RdBu_r",
        vmin=-vmax,
        vmax=vmax,
        shading="nearest",
    )
    ax.figure.colorbar(mesh, ax=ax, label="e_i [m]")
    ax.set(xlabel="time [s]", ylabel="vehicle index i")


def _mark_failed(ax: Axes, text: str) -> None:
    """The label of a failed run on its panel (issue 21)."""
    ax.text(0.99, 0.97, f"run {text}: no verdict", transform=ax.transAxes, ha="right",
            va="top", fontsize=8, color="tab:red",
            bbox={"facecolor": "white", "edgecolor": "tab:red", "alpha": 0.8})


def _plot_speeds(view: _View, ax: Axes) -> None:
    from platoon.analysis.styles import FAILED_LINESTYLE, failure_label

    failed = failure_label(view.metrics)
    wide = view.speeds
    mark_signals(ax, view.metrics, legend=False)
    cmap = _viridis()
    for k, v in enumerate(wide.columns):
        ax.plot(
            wide.index,
            wide[v],
            color="k" if v == 0 else cmap(k / len(wide.columns)),
            lw=1.2 if v == 0 else 0.7,
            ls=FAILED_LINESTYLE if failed else "-",
            label="leader" if v == 0 else None,
        )
    if failed:
        _mark_failed(ax, failed)
    if view.metrics.get("maneuvers"):
        from platoon.analysis.maneuvers import mark_phases

        mark_phases(ax, view.run.events, float(wide.index.max()) if len(wide) else 0.0)
    ax.set(xlabel="time [s]", ylabel="speed [m/s]")
    ax.legend(fontsize=8, loc="lower left")  # "best" searches every line: slow for long runs
    ax.grid(alpha=0.3)


def _gamma_withheld(view: _View) -> list[str]:
    """Why the analytic |Gamma| is not drawn for this run (empty: it is)."""
    g = view.metrics.get("string_stability", {}).get("growth", {})
    if "analytic_withheld" in g:
        return list(g["analytic_withheld"])
    comfort = view.metrics.get("comfort", {})
    kinds = view.metrics.get("safety", {}).get("events_by_kind") or {}
    return analytic_withheld(view.run.experiment,
                             saturated_time_share=comfort.get("saturated_time_share"),
                             cut_ins=int(kinds.get("cut-in", 0)))


def _plot_gamma(view: _View, ax: Axes) -> str:
    """Empirical |Gamma_i| (coherent points bold) with the analytic curves when LTI."""
    try:
        emp = view.empirical if view.empirical is not None else empirical_gamma(
            view.gamma_input)
    except InputError as exc:
        ax.text(0.5, 0.5, f"no spectrum: {exc}", ha="center", transform=ax.transAxes)
        return "empirical |Gamma| unavailable"
    emp = emp[emp["vehicle"].isin(view.gamma_vehicles)]
    if emp.empty:
        ax.text(0.5, 0.5, "no pair of followers to compare", ha="center", transform=ax.transAxes)
        return "empirical |Gamma| needs at least two followers"
    cmap = _viridis()
    vehicles = sorted(emp["vehicle"].unique())
    fmax = float(emp["frequency_hz"].max()) if len(emp) else 1.0
    omega = 2 * np.pi * np.logspace(np.log10(fmax) - 3, np.log10(fmax), 400)
    withheld = _gamma_withheld(view)
    ana = None if withheld else analytic_gamma_for_config(view.run.experiment, omega)
    if ana is None and not withheld:
        withheld = ["no analytic model for this configuration"]
    ax.set_xscale("log")  # once: every loglog call would set both scales anew
    ax.set_yscale("log")
    for k, v in enumerate(vehicles):
        color = cmap(k / max(1, len(vehicles) - 1))
        d = emp[emp["vehicle"] == v]
        ax.plot(d["frequency_hz"].to_numpy(), d["gain"].to_numpy(), ".", color=color,
                alpha=0.12, ms=3)
        ok = d[trusted(d, COHERENCE_MIN)]
        ax.plot(ok["frequency_hz"].to_numpy(), ok["gain"].to_numpy(), "o", color=color,
                ms=3.5, label=f"Γ{v} emp.")
        if ana is not None and v - 1 < ana.shape[0]:
            ax.plot(omega / (2 * np.pi), np.abs(ana[v - 1]), "-", color=color, lw=1.2)
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    _plain_log_labels(ax.xaxis, ax.yaxis)
    _sparse_minor_ticks(ax.xaxis, ax.yaxis)
    ax.set(xlabel="frequency [Hz]", ylabel="|Γ_i(jω)| = |E_i/E_{i-1}|")
    ax.grid(alpha=0.3, which="both")
    if len(vehicles) <= 10 and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    n = int(view.metrics["n_vehicles"])
    note = ""
    if len(view.gamma_vehicles) < n - 2:
        note = (f"followers {', '.join(map(str, view.gamma_vehicles))} of 2..{n - 1} "
                "(evenly spaced); ")
    note += (
        f"points: H1 estimate, bold where coherence ≥ {COHERENCE_MIN} and the input "
        "power is within 40 dB of its peak; "
    )
    if ana is not None:
        note += "lines: analytic response of this loop (linear, time invariant)."
    else:
        note += "no analytic curve: the loop is not the LTI model (" + "; ".join(withheld) + ")."
        ax.text(0.02, 0.02, "analytic |Γ| withheld: " + "; ".join(withheld), fontsize=7,
                transform=ax.transAxes, va="bottom", wrap=True)
    return note


def _figure(plot, *args, size=(FIGURE_WIDTH_IN, 3.6)) -> tuple[str, Any]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    ax = fig.subplots()
    _fixed_layout(fig)
    out = plot(*args, ax) if plot is not _plot_peaks else plot(ax, *args)
    return _png(fig), out


def _page(title: str, body: list[str]) -> str:
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1>" + "\n".join(body) + "</body></html>\n"
    )


def _growth_text(metrics: dict[str, Any]) -> str:
    from platoon.analysis.growth import growth_label

    g = metrics["string_stability"]["growth"]
    return g.get("label") or growth_label(g)


def write_run_report(run_dir: str | Path) -> Path:
    """Write ``report.html`` and ``metrics.csv`` (per-vehicle table) into a run directory.

    Parameters
    ----------
    run_dir : str or Path

    Returns
    -------
    Path
        The report's path.
    """
    run = load_run(run_dir)
    return _write_run_report(run, _view(run))


Job = Callable[[], Any]


def draw(jobs: Sequence[Job], executor: Executor | None = None) -> list[Any]:
    """Every job's result, in order: the figures of a report, drawn in this process, or by
    ``executor`` while this process draws the jobs that no worker has started yet.

    Parameters
    ----------
    jobs : sequence of callables without arguments (picklable for a process executor)
    executor : concurrent.futures.Executor, optional

    Returns
    -------
    list
    """
    if executor is None:
        return [job() for job in jobs]
    return collect([executor.submit(job) for job in jobs], jobs)


def collect(futures: Sequence[Any], jobs: Sequence[Job]) -> list[Any]:
    """The results of ``futures`` (submitted ``jobs``), this process drawing, from the last,
    every job that no worker has started (a cancelled future is one nobody runs)."""
    missing = object()
    out: list[Any] = [missing] * len(jobs)
    for k in reversed(range(len(jobs))):
        if futures[k].cancel():
            out[k] = jobs[k]()
    return [f.result() if r is missing else r for f, r in zip(futures, out, strict=True)]


def run_report_jobs(view: _View) -> list[Job]:
    """The figures of a run's report, one job each, for :func:`draw`."""
    return [
        partial(_figure, _plot_errors, view),
        partial(_figure, _plot_peaks, [(view.run.label, view.metrics)]),
        partial(_figure, _plot_heatmap, view),
        partial(_figure, _plot_speeds, view),
        partial(_figure, _plot_gamma, view),
    ]


def _write_run_report(run: Run, view: _View, drawn: list[Any] | None = None) -> Path:
    """:func:`write_run_report` of a run whose view is read already, with its figures drawn
    already when ``drawn`` (the results of :func:`run_report_jobs`) is given."""
    if drawn is None:
        drawn = draw(run_report_jobs(view))
    (errors_uri, _), (peaks_uri, _), (heat_uri, _), (speed_uri, _), (uri, note) = drawn
    metrics = view.metrics
    ss = metrics["string_stability"]
    table = per_vehicle_table(metrics)
    rd.atomic_write_bytes(run.path / METRICS_CSV, table.to_csv(index=False).encode())
    summary = pd.DataFrame([_summary(run.label, run, metrics)])
    body = [
        f"<p class='headline'>{html.escape(_run_headline(_run_label(run, metrics), metrics))}</p>",
        _table(summary, "summary"),
        f"<p>Strict verdicts: every pairwise ratio ≤ 1 + {ss['tolerance_rel']:g}. "
        f"Growth rule: {html.escape(ss['growth']['rule'])}.</p>",
        "<h2>Spacing errors</h2>",
        _img(errors_uri, "spacing error over time"),
        _img(peaks_uri, "peak error vs vehicle index"),
        _img(heat_uri, "spacing error heat map"),
        *_maneuvers_section(metrics),
        *_events_section(run),
        *signals_section(metrics, _table),
        *_comms_section(metrics),
        "<h2>Vehicles</h2>",
        f"<p>{html.escape(vehicles_text(run.experiment, metrics['comfort'].get('command_source')))}"
        "</p>",
        *energy_section(metrics),
        "<h2>Speeds</h2>",
        _img(speed_uri, "speed profiles"),
        "<h2>Error transfer |Γ(jω)|</h2>",
    ]
    body += [
        _img(uri, "empirical and analytic Gamma"),
        f"<p>{html.escape(note)}</p>",
        "<h2>Per vehicle</h2>",
        _table(table, "per-vehicle"),
    ]
    path = run.path / REPORT
    rd.atomic_write_bytes(path, _page(f"platoon run: {run.label}", body).encode())
    return path


#: Events listed in a run report (insertions are routine and left out), at most this many.
MAX_EVENT_ROWS = 200


def _events_section(run: Run) -> list[str]:
    ev = run.events
    if ev is None or not len(ev):
        return []
    shown = ev[ev["kind"] != "insertion"]
    if not len(shown):
        return []
    out = ["<h2>Events</h2>"]
    windows = cut_in_windows(ev, float(run.experiment.duration_s))
    if windows:
        members = sorted({w[0] for w in windows})
        out.append(
            f"<p>{len(windows)} cut-in(s) by vehicles outside the platoon (shaded in the "
            f"spacing-error plot; members affected: {html.escape(', '.join(members))}). While "
            "a stranger is directly ahead of a member, that member takes it as its radar "
            "predecessor and keeps the spacing policy's gap behind it, and the laws' edges "
            "across the stranger drop out (a time-varying graph); its spacing error to its "
            "platoon predecessor therefore grows by the room the stranger takes. The "
            "stranger's exit restores the graph.</p>")
    more = len(shown) - MAX_EVENT_ROWS
    out.append(_table(shown.head(MAX_EVENT_ROWS).reset_index(drop=True), "events"))
    if more > 0:
        out.append(f"<p>... and {more} more in events.csv.</p>")
    return out


def _maneuvers_section(metrics: dict[str, Any]) -> list[str]:
    """The manoeuvres: one row each (outcome, phases, figures), then each member's peaks."""
    found = metrics.get("maneuvers")
    if not found:
        return []
    from platoon.analysis.maneuvers import maneuver_table

    rows = [{"maneuver": m["id"], "member": vid, **fig} for m in found
            for vid, fig in (m.get("members") or {}).items()]
    return ["<h2>Manoeuvres</h2>",
            "<p>Phases are shaded on the spacing-error and speed plots, membership changes "
            "dashed; spacing errors are against the reference each law regulated (the "
            "gap opening or closing at the manoeuvre's rate). Head-to-tail: the peak "
            "error of the last member behind the vehicle whose gap changed over that of "
            "the first.</p>",
            _table(maneuver_table(found), "maneuvers"), _table(pd.DataFrame(rows),
                                                               "maneuver-members")]


def _comms_section(metrics: dict[str, Any]) -> list[str]:
    com = metrics.get("comms")
    if not com:
        return []
    rows = [{"signal": k, **v} for k, v in com.get("signals", {}).items()]
    models = " x ".join(com.get("channel") or ["bernoulli"])
    if com.get("packets_delivered") is None:
        rec = com.get("receptions") or {}
        got = (f"{rec.get('delivered')} of {rec.get('sent')} packets delivered over the "
               f"tracked links (realised loss {_plain(rec.get('loss_share'))})")
    else:
        got = (f"{com['packets_delivered']} of {com['packets_sent']} packets delivered "
               f"(realised loss {_plain(com['loss_share'])})")
    text = (f"V2V beacons every {com['beacon_interval_s']:g} s, delay {com['delay_s']:g} s, "
            f"channel {models}, configured loss {com['loss']:g}; {got}; radar "
            f"{'on' if com.get('radar') else 'off'}.")
    read = com.get("links_read_over_v2v")
    if read and read.get("count"):
        text += (f" Over the {read['count']} links the law reads by V2V: lowest delivered "
                 f"share {_plain(read['min_delivered_share'])}, longest burst "
                 f"{read['max_burst']} packets, longest gap {_plain(read['longest_gap_s'])} s.")
    aoi = com.get("age_of_information")
    if aoi:
        text += (" Age of the newest packet (mean / max over the run, worst follower): "
                 f"predecessor {_plain(aoi['predecessor']['worst_mean_s'])} / "
                 f"{_plain(aoi['predecessor']['worst_max_s'])} s, leader "
                 f"{_plain(aoi['leader']['worst_mean_s'])} / "
                 f"{_plain(aoi['leader']['worst_max_s'])} s.")
    fb = com.get("fallback")
    if fb:
        text += (f" Fallback ({fb['mode']}, max_age_s {fb['max_age_s']:g}, recover_after_s "
                 f"{fb['recover_after_s']:g}): {fb['total_switches']} switches, largest "
                 f"time share in fallback {_plain(fb['max_time_share'])}.")
    out = ["<h2>V2V</h2>", f"<p>{html.escape(text)}</p>"]
    if rows:
        out += ["<p>Per signal read over V2V (a packet counts once per edge that reads it):</p>",
                _table(pd.DataFrame(rows), "comms")]
    return out


def _plain(v: Any) -> str:
    """A number for running text (``-`` when missing)."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _summary(label: str, run: Run, metrics: dict[str, Any]) -> dict[str, Any]:
    """The table row of a run: :func:`summary_row` plus the analytic sup |Gamma| when LTI."""
    withheld = metrics["string_stability"]["growth"].get("analytic_withheld")
    sup = None if withheld else sup_gamma_for_config(run.experiment)
    return {
        "run": label,
        **summary_row(metrics),
        "analytic_sup_gamma": None if sup is None else sup.value,
    }


def _run_label(run: Run, metrics: dict[str, Any]) -> str:
    what = ", ".join(str(metrics[k]) for k in ("protocol", "topology") if metrics.get(k))
    return f"{run.label} ({what})" if what else run.label


def _diverged_text(label: str, metrics: dict[str, Any]) -> str | None:
    """The headline of a run stopped by divergence or a data fault (no string-stability
    verdict)."""
    if metrics.get("status") == "data-fault":
        d = metrics.get("data_fault") or {}
        t = d.get("time_s")
        when = f" at t = {t:.4g} s" if isinstance(t, (int, float)) else ""
        return (f"{label}: a data fault{when} ({d.get('text', 'a non-finite signal')}) "
                "stopped the run: a NaN crossed into the controllers, which is not the "
                "law's behaviour; no string-stability verdict, the figures cover the run up "
                "to then.")
    if metrics.get("status") != "diverged":
        return None
    d = metrics.get("diverged") or {}
    t = d.get("time_s")
    when = f" at t = {t:.4g} s" if isinstance(t, (int, float)) else ""
    return (f"{label}: the law diverged{when} (vehicle {d.get('vehicle', '?')}: "
            f"{d.get('reason', 'non-finite or runaway state')}) and the run was stopped; no "
            "string-stability verdict, the figures cover the run up to then.")


def _run_headline(label: str, metrics: dict[str, Any]) -> str:
    if (stopped := _diverged_text(label, metrics)) is not None:
        return stopped
    ss = metrics["string_stability"]
    h2t = ss["head_to_tail_ratio_linf"]
    verdict = "strictly L2 string stable" if ss["strict_l2"] else "not strictly L2 string stable"
    if ss["strict_l2"] is None:
        verdict = "string stability not judged (fewer than two followers)"
    ratio = f", head-to-tail peak ratio {h2t:.3g}" if h2t is not None else ""
    cls = ss["growth"]["class"]
    if _not_judged(metrics):
        trend = "cannot be judged yet"
    elif cls == "bounded":
        flat = h2t is None or h2t <= 1 + ss["tolerance_rel"]
        trend = "does not grow along the platoon" if flat else "levels off within the platoon"
        trend += f" ({_growth_text(metrics)})"
    elif cls == "indeterminate":
        why = ss["growth"].get("undecided_reason") or "too few followers"
        trend = f"has no growth class ({why})"
    else:
        trend = f"grows {_growth_text(metrics).replace('polynomial', 'polynomially', 1)}"
        trend = trend.replace("geometric", "geometrically", 1) + " along the platoon"
    window = ss.get("window") or {}
    if window.get("discard_s") or window.get("starts_off_equilibrium"):
        verdict += f" ({window['text']})"
    sentence = f"{label}: {verdict}; the peak spacing error {trend}{ratio}."
    return f"{_outcome_prefix(metrics)}{sentence}{_unsettled_text(metrics)}"


def _outcome_prefix(metrics: dict[str, Any], label: str = "") -> str:
    """What ended the run and when, first; a verdict from a run cut short is partial."""
    out = metrics.get("outcome")
    if not out:
        return ""
    if out["complete"]:
        return f"{label + ': ' if label else ''}{out['text']} "
    return (f"{label + ': ' if label else ''}{out['text']} Partial verdict, from the first "
            f"{out['ended_s']:.4g} s only: ")


def _unsettled_text(metrics: dict[str, Any], label: str = "") -> str:
    """The caveat of a run whose disturbance had not settled in the last followers."""
    g = metrics["string_stability"]["growth"]
    last = metrics["n_vehicles"] - 1
    settled = g.get("settled_followers")
    if settled is None or settled >= last:
        return ""
    k = settled + 1
    under = f" under {label}" if label else ""
    who = f"follower {k} was" if k == last else f"followers {k}..{last} were"
    if g["followers"] >= last:
        judged = "the growth along the platoon is at least this"
    elif g["followers"] > 0:
        judged = f"the growth class covers followers 1..{g['followers']}"
    else:
        judged = "no follower can be judged"
    return (f" Within the {metrics['duration_s']:.4g} s horizon the disturbance was still "
            f"travelling down the platoon{under}: the errors of {who} still growing or had "
            f"not started; {judged}; a longer duration_s shows the rest.")


def _not_judged(metrics: dict[str, Any]) -> bool:
    """No growth seen, while the last followers were still growing: no verdict that the
    errors do not grow."""
    g = metrics["string_stability"]["growth"]
    return (g.get("followers", metrics["n_vehicles"] - 1) < metrics["n_vehicles"] - 1
            and g["class"] in ("bounded", "indeterminate"))


def comparison_headline(items: list[tuple[str, dict[str, Any]]], tol: float = 1e-3) -> str:
    """One sentence, from the numbers, on which controller keeps errors from growing.

    Runs are grouped, best first: errors that do not grow (head-to-tail peak ratio
    ``max|e_{N-1}| / max|e_1| <= 1 + tol``), errors that level off within the platoon (growth
    class ``bounded`` but head-to-tail > 1), polynomial growth, geometric growth (which
    compounds with platoon length), indeterminate; each with its measured head-to-tail ratio.
    Collisions and overlapping vehicles (gap <= 0) are named.
    """
    groups: dict[str, list[str]] = {}
    order = {"flat": 0, "levels": 1, "polynomial": 2, "geometric": 3, "unsettled": 4,
             "indeterminate": 5, "diverged": 6, "data-fault": 7}

    def group(m: dict[str, Any]) -> str:
        if m.get("status") in ("diverged", "data-fault"):
            return str(m["status"])
        ss = m["string_stability"]
        cls, h2t = ss["growth"]["class"], ss["head_to_tail_ratio_linf"]
        if _not_judged(m):
            return "unsettled"
        if cls == "bounded":
            return "flat" if h2t is None or h2t <= 1 + tol else "levels"
        return cls

    def h2t_text(m: dict[str, Any]) -> str:
        h2t = m["string_stability"]["head_to_tail_ratio_linf"]
        return "" if h2t is None else f"head-to-tail peak ratio {h2t:.3g}"

    for lab, m in sorted(items, key=lambda it: order[group(it[1])]):
        g = m["string_stability"]["growth"]
        detail = [h2t_text(m)]
        if group(m) == "polynomial" and g.get("exponent") is not None:
            detail.insert(0, f"exponent {g['exponent']:.2f}")
        if group(m) == "geometric" and g.get("ratio_per_vehicle") is not None:
            detail.insert(0, f"x{g['ratio_per_vehicle']:.3f} per vehicle")
        if g.get("analytic") is not None:
            detail.append(f"analytic, peak at follower {g['analytic']['peak_follower']}")
        elif g.get("basis") == "empirical":
            detail.append(f"empirical, {g.get('followers')} followers")
        if group(m) == "indeterminate" and g.get("undecided_reason"):
            detail.append(g["undecided_reason"])
        groups.setdefault(group(m), []).append(f"{lab} ({', '.join(d for d in detail if d)})")
    phrases = {
        "flat": "do not grow down the platoon under",
        "levels": "stay bounded (they rise to a peak within the platoon, then level off) under",
        "polynomial": "grow polynomially under",
        "geometric": "grow geometrically under",
        "unsettled": "cannot be judged yet (still travelling down the platoon) under",
        "indeterminate": "have no growth class under",
        "diverged": "diverged (run stopped, no verdict) under",
        "data-fault": "cannot be judged: a data fault stopped the run (not the law) under",
    }
    clauses = [f"{phrases[k]} {' and '.join(v)}" for k, v in groups.items()]
    sentence = "Spacing errors " + "; ".join(clauses) + "."
    early = [f"{lab}: {m['outcome']['text']}" for lab, m in items
             if m.get("outcome") and not m["outcome"]["complete"]]
    if early:  # what ended a run comes before any verdict; those verdicts are partial
        sentence = ("Runs cut short (their verdicts below are partial): " + " ".join(early)
                    + " " + sentence)
    if not groups.keys() & {"flat", "levels", "unsettled", "indeterminate"}:
        sentence = "No controller keeps spacing errors from growing down the platoon. " + sentence
    collided = [lab for lab, m in items if m["safety"]["collisions"]]
    if collided:
        sentence += f" Collisions under {', '.join(collided)}."
    overlapping = [lab for lab, m in items if m["safety"].get("overlap_steps")]
    if overlapping:
        sentence += f" Vehicles overlap (gap ≤ 0) under {', '.join(overlapping)}."
    sentence += "".join(_unsettled_text(m, lab) for lab, m in items)
    return sentence


def _column(plot, labels: Sequence[str], views: Sequence[_View], sharey: bool,
            height_in: float, **kw: Any) -> tuple[str, list[Any]]:
    """One panel per run, stacked on shared axes: the PNG and what each ``plot`` returned."""
    fig, axes = _subplots(len(views), height_in * len(views), sharex=True, sharey=sharey)
    out = []
    for ax, lab, view in zip(axes[:, 0], labels, views, strict=True):
        out.append(plot(view, ax, **kw))
        # at a fixed height (y=1): placed automatically, matplotlib measures every axis's
        # tick labels for each title, a third of a stacked figure's drawing
        from platoon.analysis.styles import failure_label

        failed = failure_label(view.metrics)
        ax.set_title(f"{lab} [{failed}]" if failed else lab, fontsize=9, y=1.0,
                     color="tab:red" if failed else "k")
        ax.label_outer()
    return _png(fig), out


def write_comparison_report(
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    labels: Sequence[str] | None = None,
    title: str | None = None,
    *,
    views: Sequence[_View] | None = None,
    executor: Executor | None = None,
    headline: str | None = None,
    sections: Sequence[str] = (),
    spread: dict[str, list[dict[str, Any]]] | None = None,
) -> Path:
    """Compare several runs: ``out_dir/report.html`` and ``out_dir/metrics.csv``.

    ``metrics.csv`` has one row per run (the table of the report); ``per_vehicle.csv`` the tidy
    per-vehicle figures of every run.

    Parameters
    ----------
    run_dirs : sequence of path
    out_dir : path
    labels : sequence of str, optional
        Row labels (default: the runs' ``name``, or directory names when those repeat).
    title : str, optional
    views : sequence, optional
        What the report draws of each run, read already (``platoon compare`` reads each run
        once for its run report and this one); read from ``run_dirs`` when not given.
    executor : concurrent.futures.Executor, optional
        Workers that draw the figures, one task per figure, beside this process
        (:func:`draw`; ``platoon compare`` passes processes that never started SUMO); all
        in this process when not given. The report is the same either way.
    headline : str, optional
        The report's first line (``platoon compare``: the ranking's,
        :func:`platoon.analysis.ranking.headline`); default :func:`comparison_headline`.
    sections : sequence of str
        HTML placed after the headline (``platoon compare``: the ranking, the disturbance
        every controller met, the cut-ins), before the metrics table.
    spread : dict, optional
        Per label, its records over several seeds (closed-loop traffic): the peak-error
        figure draws their median and min-max band.

    Returns
    -------
    Path
        The report's path.
    """
    runs = [v.run for v in views] if views is not None else [load_run(d) for d in run_dirs]
    if not runs:
        raise InputError("nothing to compare: no run directories given")
    if labels is None:
        labels = [r.label for r in runs]
        if len(set(labels)) < len(labels):
            labels = [r.path.name for r in runs]
    if len(labels) != len(runs):
        raise InputError(f"{len(labels)} labels for {len(runs)} runs", field="labels")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if views is None:
        views = [_view(r) for r in runs]
    items = [(str(lab), v.metrics) for lab, v in zip(labels, views, strict=True)]
    summary = pd.DataFrame([_summary(lab, r, m) for (lab, m), r in zip(items, runs, strict=True)])
    per_vehicle = pd.concat(
        [per_vehicle_table(m).assign(run=lab) for lab, m in items], ignore_index=True
    )
    rd.atomic_write_bytes(out / METRICS_CSV, summary.to_csv(index=False).encode())
    rd.atomic_write_bytes(out / PER_VEHICLE_CSV, per_vehicle.to_csv(index=False).encode())

    vmax = max(_max_peak(m) for _, m in items) or 1.0  # one colour scale for all runs
    jobs = [
        partial(_figure, _plot_peaks, items, spread, size=(FIGURE_WIDTH_IN, 4.2)),
        partial(_column, _plot_errors, labels, views, True, 2.4),
        partial(_column, _plot_heatmap, labels, views, False, 2.4, vmax=vmax),
        partial(_column, _plot_speeds, labels, views, True, 2.4),
        partial(_column, _plot_gamma, labels, views, True, 2.8),
    ]
    drawn = draw(jobs, executor)
    (peaks_uri, _), (errors_uri, _), (heat_uri, _), (speed_uri, _), (gamma_uri, gamma_notes) = (
        drawn)
    notes = [f"{lab}: {note}" for lab, note in zip(labels, gamma_notes, strict=True)]

    title = title or "platoon comparison"
    body = [
        f"<p class='headline'>{html.escape(headline or comparison_headline(items))}</p>",
        *sections,
        *([f"<p>String-stability classes: {html.escape(comparison_headline(items))}</p>"]
          if headline else []),
        "<h2>Metrics</h2>",
        _table(summary, "metrics"),
        "<p>head_to_tail = ||e_{N-1}|| / ||e_1||; analytic_sup_gamma = sup over ω and i of the "
        "LTI |Γ_i(jω)| (blank when the law is not LTI); strict = every pairwise ratio ≤ 1 + "
        f"{items[0][1]['string_stability']['tolerance_rel']:g}. Growth rule: "
        f"{html.escape(items[0][1]['string_stability']['growth']['rule'])}.</p>",
        "<h2>Peak spacing error along the platoon</h2>",
        _img(peaks_uri, "peak error vs vehicle index, all controllers"),
        "<h2>Spacing errors over time</h2>",
        _img(errors_uri, "spacing errors, shared axes"),
        _img(heat_uri, "spacing error heat maps, shared colour scale"),
        "<h2>Speeds</h2>",
        _img(speed_uri, "speed profiles"),
        "<h2>Error transfer |Γ(jω)|</h2>",
        _img(gamma_uri, "empirical and analytic Gamma"),
        "<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>",
        "<h2>Per vehicle</h2>",
        _table(
            per_vehicle[["run"] + [c for c in per_vehicle.columns if c != "run"]], "per-vehicle"
        ),
    ]
    path = out / REPORT
    rd.atomic_write_bytes(path, _page(title, body).encode())
    return path


def _is_run(path: Path) -> bool:
    return (path / "config.toml").is_file() and (path / "trajectories.parquet").is_file()


def _child_runs(path: Path) -> list[Path]:
    for parent in (path / "runs", path):
        if parent.is_dir():
            found = sorted(p for p in parent.iterdir() if p.is_dir() and _is_run(p))
            if found:
                return found
    return []


def _is_map(path: Path) -> bool:
    """A ``platoon map`` directory: its ``plan.json`` describes a map."""
    try:
        return json.loads((path / "plan.json").read_text()).get("map") is not None
    except (OSError, ValueError, AttributeError):
        return False


def build_reports(paths: Sequence[str | Path]) -> list[Path]:
    """(Re)build reports for ``platoon report DIR...``.

    Each path is a sweep directory (``results.parquet``: handed to
    ``platoon.sweep.report.write_sweep_report``), a run directory (run report) or a directory
    of runs, ``DIR/runs/<label>/`` or ``DIR/<label>/`` (comparison report in ``DIR``).
    """
    written = []
    for raw in paths:
        path = Path(raw)
        if not path.is_dir():
            raise InputError(
                "not a directory (expected a run, comparison or sweep directory)", file=str(path)
            )
        if (path / "results.parquet").is_file() and _is_map(path):
            from platoon.maps.report import write_map_report  # a map directory (issue 24)

            written.append(write_map_report(path))
        elif (path / "results.parquet").is_file():
            try:
                from platoon.sweep.report import write_sweep_report
            except ImportError:
                raise InputError(
                    "sweep reports are not available in this version", file=str(path)
                ) from None
            written.append(Path(write_sweep_report(path)))
        elif _is_run(path):
            written.append(write_run_report(path))
        elif (path / "comparison.json").is_file():  # platoon compare's: with its ranking
            from platoon.compare import rebuild_report

            written.append(rebuild_report(path))
        elif runs := _child_runs(path):
            written.append(
                write_comparison_report(runs, path, labels=[r.name for r in runs], title=path.name)
            )
        else:
            raise InputError(
                "not a run, comparison or sweep directory (no config.toml + "
                "trajectories.parquet, no runs/*/, no results.parquet)",
                file=str(path),
            )
    return written
