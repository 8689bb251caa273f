"""``DIR/report.html`` of a map: a heat map per figure, the analytic boundary over it, the
points where the empirical and the analytic verdicts disagree marked and listed.

Reads only the map directory (``plan.json``, ``results.parquet`` with the map's columns,
``boundary.json``).  Per controller, one figure of eight panels over the two axes: the strict
L2 and L-infinity verdicts (Ploeg et al. 2014, every pairwise ratio <= 1 + 1e-3), the
head-to-tail and the worst pairwise L2 amplification (log colour scale centred on 1), the
growth class of the peak error along the platoon, the minimum gap, collisions, and the
analytic sup |Gamma| where the loop is LTI.  The analytic boundary sup |Gamma| = 1
(:mod:`platoon.maps.analytic`) is drawn over every panel as a dashed line; on the verdict
panels a cross marks each point whose empirical strict L2 verdict differs from the analytic
one.  Invalid points are grey, points that did not finish (failed, crashed, timed out) black,
diverged points (no verdict) dark red.  Each figure is also written as
``DIR/figures/<controller>.png``.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.errors import InputError
from platoon.maps.axes import Axis
from platoon.maps.run import BOUNDARY

REPORT = "report.html"
FIGURES = "figures"
#: Resolution of the figures [dots per inch].
DPI = 80
_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1250px;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}
th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}
th{background:#eee} td.l{text-align:left}
.headline{font-size:1.1em;background:#f4f4ff;padding:0.7em;border-left:4px solid #557}
img{max-width:100%;margin:0.5em 0}
"""
#: Growth classes, in the colour order of their panel.
GROWTH = ("bounded", "polynomial", "geometric", "indeterminate")
#: Columns of results.parquet the panels read.
COL = {
    "l2": "metrics.string_stability.strict_l2",
    "linf": "metrics.string_stability.strict_linf",
    "h2t": "metrics.string_stability.head_to_tail_ratio_l2",
    "pair": "metrics.string_stability.max_pairwise_ratio_l2",
    "growth": "metrics.string_stability.growth.class",
    "gap": "metrics.safety.min_gap_m",
    "coll": "metrics.safety.collisions",
}


def _axis(meta: dict) -> Axis:
    return Axis(meta["key"], tuple(meta["values"]), bool(meta["log"]), meta.get("text", ""))


def _grid(sub: pd.DataFrame, col: str, nx: int, ny: int, kind: str = "float") -> np.ndarray:
    out = np.full((ny, nx), np.nan)
    if col not in sub.columns:
        return out
    for ix, iy, v in zip(sub["map.x_index"], sub["map.y_index"], sub[col], strict=True):
        if v is None or pd.isna(v):
            continue
        if kind == "bool":
            out[iy, ix] = 1.0 if bool(v) else 0.0
        elif kind == "growth":
            out[iy, ix] = GROWTH.index(v) if v in GROWTH else np.nan
        else:
            out[iy, ix] = float(v)
    return out


def _status_grid(sub: pd.DataFrame, nx: int, ny: int) -> np.ndarray:
    out = np.empty((ny, nx), dtype=object)
    for ix, iy, s in zip(sub["map.x_index"], sub["map.y_index"], sub["status"], strict=True):
        out[iy, ix] = str(s)
    return out


def _cell_distance(x: Axis, y: Axis, px: float, py: float, line: np.ndarray) -> float:
    """Distance from (px, py) to the nearest boundary point, in cells (Euclidean)."""
    if not line.size:
        return float("nan")

    def scaled(a: Axis, v: np.ndarray) -> np.ndarray:
        vals = np.asarray(a.values, float)
        w = np.log(vals) if a.log else vals
        step = np.abs(np.diff(w)).mean()
        return (np.log(v) if a.log else v) / step

    dx = scaled(x, line[:, 0]) - scaled(x, np.array([px]))[0]
    dy = scaled(y, line[:, 1]) - scaled(y, np.array([py]))[0]
    return float(np.sqrt(dx * dx + dy * dy).min())


def _figure(sub: pd.DataFrame, x: Axis, y: Axis, line: np.ndarray, title: str) -> bytes:
    from matplotlib import colormaps, colors
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch
    from matplotlib.ticker import FuncFormatter, LogLocator

    nx, ny = len(x.values), len(y.values)
    ex, ey = x.edges(), y.edges()
    status = _status_grid(sub, nx, ny)
    # one overlay per panel for the points without a verdict (one artist, not one per cell)
    codes = {"invalid": 0.0, "diverged": 1.0}
    overlay = np.full((ny, nx), np.nan)
    for (iy, ix), st in np.ndenumerate(status):
        if st is not None and st not in ("ok", "collision"):
            overlay[iy, ix] = codes.get(st, 2.0)
    shade = colors.ListedColormap(["#cccccc", "#5a0000", "black"])
    fig = Figure(figsize=(11.0, 15.5))
    axes = fig.subplots(4, 2, squeeze=False)
    fig.subplots_adjust(left=0.08, right=0.95, bottom=0.05, top=0.95, hspace=0.38, wspace=0.3)
    fig.suptitle(title, fontsize=12)
    px, py = x.positions(), y.positions()
    disagree = sub[sub["map.agree"].fillna(True) == False]  # noqa: E712 - boolean NA column
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    order = np.lexsort((line[:, 1], line[:, 0])) if line.size else None

    def base(ax, data, cmap, norm, ticks=None, ticklabels=None, extend="neither"):
        mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(data), cmap=cmap, norm=norm,
                             shading="flat")
        bar = fig.colorbar(mesh, ax=ax, fraction=0.05, pad=0.02, extend=extend)
        if ticks is not None:
            bar.set_ticks(ticks)
            bar.set_ticklabels(ticklabels)
        else:
            if isinstance(norm, colors.LogNorm):
                bar.ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0), numticks=6))
            bar.ax.yaxis.set_major_formatter(plain)
        bar.ax.minorticks_off()  # matplotlib builds every tick one by one: keep few
        bar.ax.tick_params(labelsize=7)
        if np.isfinite(overlay).any():
            ax.pcolormesh(ex, ey, np.ma.masked_invalid(overlay), cmap=shade,
                          norm=colors.BoundaryNorm([-0.5, 0.5, 1.5, 2.5], 3), shading="flat")
        if order is not None:
            ax.plot(line[order, 0], line[order, 1], linestyle="none", marker=".",
                    markersize=2.5, color="white")
            ax.plot(line[order, 0], line[order, 1], linestyle="none", marker=".",
                    markersize=1.2, color="black")
        ax.set_xscale("log" if x.log else "linear")
        ax.set_yscale("log" if y.log else "linear")
        _plain_log(ax, x.log, y.log)
        ax.set_xlim(ex[0], ex[-1])
        ax.set_ylim(ey[0], ey[-1])
        if not x.numeric:
            ax.set_xticks(px, [str(v) for v in x.values], fontsize=7)
        if not y.numeric:
            ax.set_yticks(py, [str(v) for v in y.values], fontsize=7)
        ax.set_xlabel(x.key, fontsize=8)
        ax.set_ylabel(y.key, fontsize=8)
        ax.tick_params(labelsize=7)

    def crosses(ax):
        if len(disagree):
            ax.plot(px[disagree["map.x_index"].to_numpy()],
                    py[disagree["map.y_index"].to_numpy()], linestyle="none", marker="x",
                    markersize=5, color="magenta", markeredgewidth=1.2)

    def ratio_norm(data: np.ndarray):
        finite = data[np.isfinite(data) & (data > 0)]
        span = max(1.01, float(np.exp(np.abs(np.log(finite)).max()))) if finite.size else 2.0
        return colors.LogNorm(1 / span, span)

    verdict = colors.ListedColormap(["#d7301f", "#2b8cbe"])
    two = colors.BoundaryNorm([-0.5, 0.5, 1.5], 2)
    panels = axes.ravel()
    base(panels[0], _grid(sub, COL["l2"], nx, ny, "bool"), verdict, two, [0, 1], ["no", "yes"])
    crosses(panels[0])
    panels[0].set_title("strict L2 string stability (x: the analytic verdict differs)",
                        fontsize=9)
    base(panels[1], _grid(sub, COL["linf"], nx, ny, "bool"), verdict, two, [0, 1],
         ["no", "yes"])
    panels[1].set_title("strict L-infinity string stability", fontsize=9)
    for k, (col, name) in enumerate((("h2t", "head-to-tail L2 ratio"),
                                     ("pair", "worst pairwise L2 ratio"))):
        data = _grid(sub, COL[col], nx, ny)
        data = np.where(data > 0, data, np.nan)
        base(panels[2 + k], data, "RdBu_r", ratio_norm(data))
        panels[2 + k].set_title(f"{name} (1 = no amplification)", fontsize=9)
    growth = colors.ListedColormap(["#2b8cbe", "#fdae61", "#d7301f", "#999999"])
    base(panels[4], _grid(sub, COL["growth"], nx, ny, "growth"), growth,
         colors.BoundaryNorm(np.arange(len(GROWTH) + 1) - 0.5, len(GROWTH)),
         list(range(len(GROWTH))), list(GROWTH))
    panels[4].set_title("growth class of the peak error along the platoon", fontsize=9)
    gap = _grid(sub, COL["gap"], nx, ny)
    top = float(np.nanmax(gap)) if np.isfinite(gap).any() else 1.0
    gaps = colormaps["viridis"].with_extremes(under="#d7301f")
    base(panels[5], gap, gaps, colors.Normalize(0.0, max(top, 1e-3)),
         extend="min" if np.isfinite(gap).any() and np.nanmin(gap) < 0 else "neither")
    panels[5].set_title("minimum gap [m] (red: overlap, gap < 0)", fontsize=9)
    coll = _grid(sub, COL["coll"], nx, ny)
    base(panels[6], np.where(np.isfinite(coll), (coll > 0).astype(float), np.nan),
         colors.ListedColormap(["#2b8cbe", "#d7301f"]), two, [0, 1], ["none", "collision"])
    panels[6].set_title("collision (an overlap on the ideal plant)", fontsize=9)
    sup = _grid(sub, "analytic.sup_gamma", nx, ny)
    sup = np.where(sup > 0, sup, np.nan)
    base(panels[7], sup, "RdBu_r", ratio_norm(sup))
    panels[7].set_title("analytic sup |Gamma| (where the loop is LTI)", fontsize=9)
    fig.legend(handles=[Patch(facecolor="#cccccc", label="invalid point"),
                        Patch(facecolor="#5a0000", label="diverged"),
                        Patch(facecolor="black", label="failed / crashed / timeout"),
                        Patch(facecolor="white", edgecolor="black",
                              label="dots: analytic sup |Gamma| = 1")],
               loc="lower center", ncol=4, fontsize=8, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _plain_log(ax: Any, log_x: bool, log_y: bool) -> None:
    """Log axes with plain tick labels (0.5, 1, 2) at 1-2-5 (no mathtext)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    for on, axis in ((log_x, ax.xaxis), (log_y, ax.yaxis)):
        if on:
            axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(plain)
            axis.set_minor_formatter(NullFormatter())


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)) or v is pd.NA:
        return "&ndash;"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return html.escape(str(v))


def _table(df: pd.DataFrame) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join(
        "<tr>" + "".join(f'<td class="l">{_fmt(v)}</td>' if isinstance(v, str)
                         else f"<td>{_fmt(v)}</td>" for v in row) + "</tr>"
        for row in df.itertuples(index=False))
    return f"<table><tr>{head}</tr>{body}</table>"


def headline(sub: pd.DataFrame, label: str, line: np.ndarray, x: Axis, y: Axis) -> str:
    """One sentence per map: where it is strictly L2 string stable, against theory."""
    total = len(sub)
    ran = sub[sub["status"].isin(["ok", "collision"])]
    l2 = ran[COL["l2"]] if COL["l2"] in ran.columns else pd.Series(dtype="boolean")
    stable = int((l2 == True).sum())  # noqa: E712 - nullable booleans
    text = (f"{label}: strictly L2 string stable at {stable} of {len(ran)} points that ran "
            f"(of {total})")
    ana = sub["analytic.string_stable"].dropna()
    if len(ana):
        judged = sub["map.agree"].dropna()
        bad = sub[sub["map.agree"] == False]  # noqa: E712
        near = [_cell_distance(x, y, float(r["map.x"]), float(r["map.y"]), line)
                for _, r in bad.iterrows()] if x.numeric and y.numeric else []
        far = sum(d > 1.0 for d in near if np.isfinite(d))
        text += (f"; analytically (sup |Gamma| <= 1) at {int(ana.sum())} of {len(ana)}; the "
                 f"two verdicts disagree at {len(bad)} of the {len(judged)} points judged both "
                 "ways")
        if len(bad) and near:
            text += (", all within one cell of the analytic boundary" if far == 0 else
                     f", {far} of them more than one cell from the analytic boundary")
    else:
        text += "; no analytic verdict (the loop is not LTI or not modelled)"
    other = sub["status"].value_counts()
    rest = ", ".join(f"{n} {s}" for s, n in other.items() if s not in ("ok",))
    return text + (f" ({rest})" if rest else "") + "."


def write_map_report(map_dir: str | Path) -> Path:
    """Write ``report.html`` (and ``figures/*.png``) of a map directory.

    Raises
    ------
    InputError
        Not a map directory (no ``plan.json`` with a ``map``, no ``results.parquet`` with
        the map's columns).
    """
    out = Path(map_dir)
    try:
        meta = json.loads((out / "plan.json").read_text())["map"]
        frame = pd.read_parquet(out / "results.parquet")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"not a map directory ({exc})", file=str(out)) from None
    if meta is None or "map.x_index" not in frame.columns:
        raise InputError("not a finished map directory (results.parquet has no map columns; "
                         "rerun the map to finish it)", file=str(out))
    try:
        lines = json.loads((out / BOUNDARY).read_text())
    except (OSError, ValueError):
        lines = {}
    x, y = _axis(meta["x"]), _axis(meta["y"])
    body = [f"<p>Experiment <code>{html.escape(meta['experiment_file'])}</code>; x: "
            f"<code>{html.escape(meta['x']['text'])}</code>, y: "
            f"<code>{html.escape(meta['y']['text'])}</code>; {len(frame)} points. Strict "
            "verdicts: every pairwise ratio of error norms at most 1 + 1e-3 (Ploeg et al. "
            "2014); analytic: sup over frequency and followers of the LTI |Gamma| at most 1 "
            "(dashed dots: where it is exactly 1). Every point keeps the experiment's seed; "
            "<code>platoon run</code> with the two values as <code>--set</code> reruns it.</p>"]
    (out / FIGURES).mkdir(exist_ok=True)
    for c in meta["controllers"]:
        key = c or ""
        sub = frame[frame["map.controller"].fillna("") == key]
        label = c or str(sub["metrics.protocol"].dropna().iloc[0]
                         if "metrics.protocol" in sub and sub["metrics.protocol"].notna().any()
                         else meta["name"])
        info = lines.get(key, {})
        line = np.asarray(info.get("points") or [], dtype=float).reshape(-1, 2)
        png = _figure(sub, x, y, line, f"{meta['name']}: {label}")
        fname = f"{label}.png".replace("/", "_")
        rd.atomic_write_bytes(out / FIGURES / fname, png)
        body.append(f"<h2>{html.escape(label)}</h2>")
        body.append(f'<p class="headline">{html.escape(headline(sub, label, line, x, y))}</p>')
        if info.get("why"):
            body.append(f"<p>No analytic boundary: {html.escape(info['why'])}.</p>")
        uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        body.append(f'<img src="{uri}" alt="{html.escape(label)} map">')
        bad = sub[sub["map.agree"] == False]  # noqa: E712
        if len(bad):
            rows = bad[["map.x", "map.y", COL["l2"], COL["pair"], "analytic.sup_gamma"]].copy()
            rows.columns = [x.key, y.key, "empirical strict L2", "worst pairwise L2 ratio",
                            "analytic sup |Gamma|"]
            if x.numeric and y.numeric:
                rows["cells from the analytic boundary"] = [
                    _cell_distance(x, y, float(a), float(b), line)
                    for a, b in zip(bad["map.x"], bad["map.y"], strict=True)]
            body.append(f"<h3>Empirical and analytic verdicts disagree ({len(bad)} points)</h3>")
            body.append(_table(rows))
        odd = sub[~sub["status"].isin(["ok", "collision"])]
        if len(odd):
            rows = odd[["map.x", "map.y", "status", "error"]].copy()
            rows.columns = [x.key, y.key, "status", "reason"]
            body.append(f"<h3>Points without a verdict ({len(odd)})</h3>")
            body.append(_table(rows.fillna("")))
        withheld = sorted(set(sub["analytic.withheld"].dropna()) - {""})
        if withheld:
            body.append("<p>Analytic model withheld where: "
                        + html.escape(" | ".join(withheld[:8])) + "</p>")
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>{html.escape(meta['name'])}</title><style>{_CSS}</style></head><body>"
            f"<h1>String-stability map: {html.escape(meta['name'])}</h1>" + "\n".join(body)
            + "</body></html>\n")
    rd.atomic_write_text(out / REPORT, page)
    return out / REPORT
