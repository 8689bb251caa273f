"""``DIR/report.html`` of a sweep: the scale-fragility picture and the results table.

The report is self-contained (PNG plots embedded as base64) and reads only
``results.parquet`` (and ``plan.json`` for the list of swept fields) of the sweep directory.
Against the platoon size (or, when the size is not swept, the first numeric swept field) it
plots, on a log y axis, the peak spacing error and the head-to-tail amplification (peak and
L2), one line per value of the other swept fields (typically ``controller.protocol``), the
mean over repetitions with the minimum and maximum as a band.  Every run with metrics is
plotted: one that did not end ``ok`` (collision, divergence, data fault) as a hollow marker
on a dashed series whose legend counts them, with its stability columns blank in the table
and the reason beside them; runs without metrics (failed, timed out, crashed) are listed.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.errors import InputError

REPORT = "report.html"
#: (column, axis label, log y) of the plotted figures; those present are drawn.
PLOTTED = (
    ("metrics.string_stability.max_peak_abs_error_m", "peak |spacing error| [m]", True),
    ("metrics.string_stability.head_to_tail_ratio_linf", "head-to-tail ratio (peak)", True),
    ("metrics.string_stability.head_to_tail_ratio_l2", "head-to-tail ratio (L2)", True),
    ("metrics.safety.min_gap_m", "minimum gap [m]", False),
)
_FIXED = ("run_id", "index", "repetition", "seed", "status", "error", "stderr_tail",
          "returncode", "wall_time_s")
_TABLE_METRICS = (
    "metrics.string_stability.max_peak_abs_error_m",
    "metrics.string_stability.head_to_tail_ratio_linf",
    "metrics.string_stability.head_to_tail_ratio_l2",
    "metrics.string_stability.growth.class",
    "metrics.string_stability.strict_linf",
    "metrics.string_stability.max_pairwise_ratio_linf",
    "metrics.safety.min_gap_m",
    "metrics.safety.collisions",
)


def _fields(sweep_dir: Path, frame: pd.DataFrame) -> list[str]:
    try:
        return list(json.loads((sweep_dir / "plan.json").read_text())["fields"])
    except (OSError, ValueError, KeyError):
        return [c for c in frame.columns if c not in _FIXED and not c.startswith("metrics.")]


def _x_field(frame: pd.DataFrame, fields: list[str]) -> str | None:
    numeric = [f for f in fields if pd.api.types.is_numeric_dtype(frame[f])
               and frame[f].nunique() > 1]
    if "platoon.size" in numeric:
        return "platoon.size"
    return numeric[0] if numeric else None


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return base64.b64encode(buf.getvalue()).decode()


def _figure(done: pd.DataFrame, x: str, groups: list[str]) -> str | None:
    """Every finished run's figures against ``x``, one series per group: the mean over
    repetitions with the min-max as a band; a run that did not end ``ok`` (a collision,
    divergence, a data fault: it has metrics) is a hollow marker, its series dashed, the
    legend says how many (issue 21: collided series were dropped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from platoon.analysis.styles import style

    panels = [(c, label, log) for c, label, log in PLOTTED if c in done.columns
              and pd.api.types.is_numeric_dtype(done[c]) and done[c].notna().any()]
    if not panels:
        return None
    ncols = 2 if len(panels) > 1 else 1
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(6 * ncols, 4 * nrows),
                             constrained_layout=True, squeeze=False)
    keyed = done.assign(_group=done[groups].astype(str).agg(", ".join, axis=1) if groups
                        else "all")
    flat = list(axes.ravel())
    for ax in flat[len(panels):]:
        ax.set_visible(False)
    for ax, (col, label, log) in zip(flat, panels, strict=False):
        for k, (name, sub) in enumerate(keyed.groupby("_group", sort=True)):
            sub = sub[sub[col].notna()]
            if not len(sub):
                continue
            bad = sub[sub["status"] != "ok"]
            kw = style(k, failed=len(bad) > 0)
            text = str(name)
            if len(bad):
                what = ", ".join(f"{n} {s}" for s, n in bad["status"].value_counts()
                                 .sort_index().items())
                text += f" ({what}: hollow)"
            stats = sub.groupby(x)[col].agg(["mean", "min", "max"]).sort_index()
            ax.plot(stats.index, stats["mean"], ms=4, label=text,
                    **{**kw, "marker": None})
            good = sub[sub["status"] == "ok"]
            ax.plot(good[x], good[col], ms=5, **{**style(k), "linestyle": "none"})
            if len(bad):
                ax.plot(bad[x], bad[col], ms=6, **{**style(k, failed=True),
                                                   "linestyle": "none"})
            if (stats["max"] > stats["min"]).any():
                ax.fill_between(stats.index, stats["min"], stats["max"], alpha=0.2,
                                color=kw["color"])
        values = keyed[col].to_numpy(dtype=float)
        if log and np.all(values[np.isfinite(values)] > 0):
            ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    flat[0].legend(fontsize=8, title=", ".join(groups) if groups else None)
    data = _png(fig)
    plt.close(fig)
    return data


def _readable_results(sweep_dir: Path) -> None:
    """A sweep's ``results.parquet`` that cannot be read is rebuilt from the run records
    (it is derived data: every finished run keeps its ``result.json``); without the sweep's
    plan it is refused with one message."""
    import pyarrow.parquet as pq

    results = sweep_dir / "results.parquet"
    try:
        pq.read_metadata(results)
        return
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError...  # noqa: BLE001
        reason = " ".join(str(exc).split())
    if not (sweep_dir / "plan.json").is_file():
        raise InputError(f"is not a readable Parquet file ({reason}) and there is no plan.json "
                         "to rebuild it from; rerun the sweep", file=str(results))
    from platoon.sweep.store import write_results

    try:
        frame = write_results(sweep_dir)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"is not a readable Parquet file ({reason}) and could not be rebuilt "
                         f"from the run records ({exc}); rerun the sweep with the same "
                         "command", file=str(results)) from None
    import sys

    print(f"platoon: warning: {results} was unreadable ({reason}); rebuilt from "
          f"{len(frame)} run records", file=sys.stderr)


def write_sweep_report(sweep_dir: str | Path) -> Path:
    """Build ``DIR/report.html`` for a sweep directory holding ``results.parquet``.

    Parameters
    ----------
    sweep_dir : the sweep directory.

    Returns
    -------
    Path
        The report file (written atomically).
    """
    sweep_dir = Path(sweep_dir)
    _readable_results(sweep_dir)
    frame = pd.read_parquet(sweep_dir / "results.parquet")
    fields = _fields(sweep_dir, frame)
    # every run with metrics (ok, and collided, diverged... as such); failed, timed-out and
    # crashed runs have none and are listed below
    done = frame[frame["metrics.string_stability.max_peak_abs_error_m"].notna()] \
        if "metrics.string_stability.max_peak_abs_error_m" in frame.columns else frame.iloc[:0]
    x = _x_field(done, fields) if len(done) else None
    groups = [f for f in fields if f != x and f != "seed"]
    from platoon.analysis.savings import has_tradeoff, line_groups

    if has_tradeoff(frame):  # the spacing fields move with the gap: not lines of their own
        groups = line_groups(groups)
    parts = [f"<h1>Sweep {html.escape(sweep_dir.name)}</h1>"]
    counts = frame["status"].value_counts().sort_index()
    parts.append("<p>" + html.escape(", ".join(f"{n} {s}" for s, n in counts.items()) or
                                     "no finished runs") + f" of {len(frame)} finished runs"
                 + f"; swept: {html.escape(', '.join(fields) or '(repetitions only)')}.</p>")
    if x is not None:
        img = _figure(done, x, groups)
        if img is not None:
            parts.append(f'<img alt="metrics against {html.escape(x)}" '
                         f'src="data:image/png;base64,{img}">')
    from platoon.analysis.savings import tradeoff_section  # energy against gap, if any
    from platoon.sweep.channel import channel_figure  # swept V2V channel (issue 22)

    parts += tradeoff_section(frame, fields)
    img = channel_figure(frame, fields)
    if img is not None:
        parts.append('<h2>Against the channel</h2><img alt="minimum gap and worst string '
                     f'gain against the channel" src="data:image/png;base64,{img}">')
    bad = frame[frame["status"] != "ok"]
    if len(bad):
        parts.append("<h2>Runs not ok</h2>")
        cols = ["run_id", "status", "error", "stderr_tail"]
        if "metrics.outcome.text" in bad.columns:  # what ended the run and when
            cols.insert(2, "metrics.outcome.text")
        parts.append(_table(bad[cols].assign(stderr_tail=bad["stderr_tail"].str[-300:])
                            .rename(columns={"metrics.outcome.text": "outcome"})))
    parts.append("<h2>Results</h2>")
    cols = ["run_id", *fields, "repetition", "seed", "status"]
    cols += [c for c in _TABLE_METRICS if c in frame.columns] + ["wall_time_s"]
    table = frame[cols].copy()
    # a run that did not end ok has no string-stability verdict: blank, with the reason
    verdicts = [c for c in _TABLE_METRICS if c in table.columns and c.startswith(
        "metrics.string_stability.") and not c.endswith("max_peak_abs_error_m")]
    failed = table["status"] != "ok"
    if failed.any() and verdicts:
        table[verdicts] = table[verdicts].astype(object)
        table.loc[failed, verdicts] = None
        note = frame["metrics.outcome.text"] if "metrics.outcome.text" in frame.columns \
            else frame["status"]
        table["stability_note"] = np.where(failed, "no verdict: " + note.astype(str), "")
    table = table.rename(columns=lambda c: c.removeprefix("metrics."))
    parts.append(_table(table))
    page = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>Sweep {html.escape(sweep_dir.name)}</title><style>"
        "body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse;"
        "font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}"
        "</style></head><body>" + "\n".join(parts) + "</body></html>\n"
    )
    out = sweep_dir / REPORT
    rd.atomic_write_text(out, page)
    return out


def _table(frame: pd.DataFrame) -> str:
    return frame.to_html(index=False, na_rep="", float_format=lambda v: f"{v:.4g}",
                         escape=True, border=0)
