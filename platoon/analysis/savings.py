"""What a tighter platoon saves, in reports: the energy section of a run report and the
trade-off figure of a sweep (energy saving against gap per controller, the runs that are not
strictly string stable or collided marked).

Both read only the run record (``metrics.json``'s ``energy`` section, :mod:`platoon.energy`)
or a sweep's ``results.parquet``.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np
import pandas as pd

#: Columns of a sweep's results the trade-off figure reads.
SAVING = "metrics.energy.platoon_saving_rel"
GAP = "metrics.energy.cruise_gap_m"
STRICT = "metrics.string_stability.strict_l2"
COLLISIONS = "metrics.safety.collisions"
PROTOCOL = "controller.protocol"
#: Swept fields that say how the spacing is set, not which test runs.
_SPACING_FIELDS = ("platoon.spacing_policy", "platoon.spacing_m", "platoon.headway_s",
                   "platoon.standstill_m")


def energy_section(metrics: dict[str, Any]) -> list[str]:
    """HTML of a run report's energy section (empty without vehicle classes)."""
    en = metrics.get("energy") or {}
    rows = en.get("per_vehicle")
    if not rows:
        return []
    table = pd.DataFrame(rows)
    keep = ["id", "class", "powertrain", "distance_m", "energy_j", "alone_energy_j",
            "saving_rel", "kwh_per_100km", "fuel_l_per_100km", "mean_drag_ratio",
            "power_limited_share"]
    if "sumo_energy_j" in table.columns:
        keep.append("sumo_energy_j")
    table = table[[c for c in keep if c in table.columns]]
    saving = en.get("platoon_saving_rel")
    text = (f"The platoon drew {en['platoon_energy_j'] / 3.6e6:.3f} kWh from its batteries "
            f"and fuel over {en['platoon_distance_m'] / 1000:.2f} vehicle-km "
            f"({_num(en.get('platoon_kwh_per_100km'))} kWh per 100 vehicle-km)"
            + (f", {en['platoon_fuel_g'] / 1000:.3f} kg of fuel" if en.get("platoon_fuel_g")
               else "")
            + f"; alone on the same speed profiles the same vehicles would have drawn "
            f"{en['platoon_alone_energy_j'] / 3.6e6:.3f} kWh: a saving of "
            f"{100 * saving:.2f} %" if saving is not None else "")
    text += (f" (drafting {'on' if en.get('drafting') else 'off'}; the followers' gap at the "
             f"start {_num(en.get('cruise_gap_m'))} m).")
    if en.get("sumo_energy_j") is not None:
        text += (f" SUMO's own Energy model on the same drive: "
                 f"{en['sumo_energy_j'] / 3.6e6:.4f} kWh (no drafting in SUMO).")
    return ["<h2>Energy</h2>", f"<p>{html.escape(text)}</p>",
            table.to_html(index=False, na_rep="", float_format=lambda v: f"{v:.4g}",
                          border=0, table_id="energy")]


def _num(v: Any) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.3g}"


def line_groups(fields: list[str]) -> list[str]:
    """The swept fields that name a line of a sweep's plots when the gap is swept: the
    spacing fields, which move with the gap, left out."""
    return [f for f in fields if f not in _SPACING_FIELDS]


def has_tradeoff(frame: pd.DataFrame) -> bool:
    """Whether a sweep's results carry the figures the trade-off plot needs."""
    return SAVING in frame.columns and GAP in frame.columns and frame[SAVING].notna().any()


def tradeoff_frame(frame: pd.DataFrame, fields: list[str]) -> pd.DataFrame:
    """One row per run with a saving: panel (the test), controller, gap, saving, whether it
    collided and whether it is strictly L2 string stable (Ploeg et al. 2014)."""
    done = frame[frame[SAVING].notna()].copy()
    panels = [f for f in fields if f != PROTOCOL and f not in _SPACING_FIELDS and f != "seed"]
    done["panel"] = (done[panels].astype(str).agg(", ".join, axis=1) if panels else "all")
    done["controller"] = done[PROTOCOL].astype(str) if PROTOCOL in done.columns else "all"
    collided = (done["status"].astype(str) == "collision")
    if COLLISIONS in done.columns:
        collided |= done[COLLISIONS].fillna(0).astype(float) > 0
    strict = done[STRICT] if STRICT in done.columns else pd.Series(pd.NA, index=done.index)
    out = pd.DataFrame({"panel": done["panel"], "controller": done["controller"],
                        "gap_m": done[GAP].astype(float),
                        "saving_pct": 100 * done[SAVING].astype(float),
                        "collided": collided.astype(bool),
                        "string_stable": strict.astype("boolean"),
                        "run_id": done["run_id"].astype(str)})
    return out.sort_values(["panel", "controller", "gap_m"]).reset_index(drop=True)


def tradeoff_figure(frame: pd.DataFrame, fields: list[str]) -> str | None:
    """PNG (base64) of platoon energy saving against the followers' gap, one panel per test,
    one line per controller; hollow markers: not strictly L2 string stable; a red cross:
    collided."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from platoon.sweep.report import _png

    data = tradeoff_frame(frame, fields)
    if not len(data):
        return None
    panels = list(dict.fromkeys(data["panel"]))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.4), squeeze=False,
                             sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    controllers = list(dict.fromkeys(data["controller"]))
    for ax, panel in zip(axes[0], panels, strict=True):
        sub = data[data["panel"] == panel]
        for k, name in enumerate(controllers):
            c = colors[k % len(colors)]
            run = sub[sub["controller"] == name]
            if not len(run):
                continue
            ax.plot(run.gap_m, run.saving_pct, color=c, lw=1.2, label=name)
            stable = run.string_stable.fillna(False).astype(bool) & ~run.collided
            ax.scatter(run.gap_m[stable], run.saving_pct[stable], color=c, s=28, zorder=3)
            unstable = ~stable & ~run.collided
            ax.scatter(run.gap_m[unstable], run.saving_pct[unstable], facecolors="white",
                       edgecolors=c, s=28, zorder=3)
            ax.scatter(run.gap_m[run.collided], run.saving_pct[run.collided], color="red",
                       marker="x", s=46, zorder=4)
        ax.set_title(panel, fontsize=10)
        ax.set_xlabel("followers' gap at the start [m]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("platoon energy saving against driving alone [%]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    from matplotlib.lines import Line2D

    handles += [Line2D([], [], marker="o", color="gray", ls=""),
                Line2D([], [], marker="o", mfc="white", mec="gray", ls=""),
                Line2D([], [], marker="x", color="red", ls="")]
    labels += ["strictly L2 string stable", "not strictly string stable", "collided"]
    axes[0][-1].legend(handles, labels, fontsize=8, loc="upper right")
    fig.tight_layout()
    out = _png(fig)
    plt.close(fig)
    return out


def tradeoff_section(frame: pd.DataFrame, fields: list[str]) -> list[str]:
    """The sweep report's trade-off section: the figure and, per test and controller, the
    smallest gap that stayed collision-free and strictly string stable with its saving."""
    if not has_tradeoff(frame):
        return []
    img = tradeoff_figure(frame, fields)
    data = tradeoff_frame(frame, fields)
    best = []
    for (panel, name), sub in data.groupby(["panel", "controller"], sort=False):
        good = sub[~sub.collided & sub.string_stable.fillna(False).astype(bool)]
        row = good.iloc[0] if len(good) else None
        best.append({"test": panel, "controller": name,
                     "smallest safe, string-stable gap [m]": row.gap_m if row is not None
                     else None,
                     "platoon saving there [%]": row.saving_pct if row is not None else None,
                     "collided at gaps [m]": ", ".join(f"{g:.1f}"
                                                       for g in sub.gap_m[sub.collided])})
    parts = ["<h2>Energy saving against gap</h2>"]
    if img is not None:
        parts.append(f'<img alt="energy saving against gap" src="data:image/png;base64,{img}">')
    parts.append(pd.DataFrame(best).to_html(index=False, na_rep="", border=0,
                                            float_format=lambda v: f"{v:.3g}"))
    return parts
