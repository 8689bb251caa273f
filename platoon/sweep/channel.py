"""The sweep report's channel figure: minimum gap and worst string gain against the V2V
channel, one line per controller.

Drawn when a channel parameter is swept (a Gilbert-Elliott loss rate, ``comms.loss``, ...):
x is the first swept loss parameter, one column of panels per value of the mean burst length
(when swept), one line per value of the remaining swept fields (the controllers).  Every run
that has metrics is drawn, collided ones too (a cross at their last gap before the
collision): a controller that collides under a bad channel is the point of the figure.
"""

from __future__ import annotations

import pandas as pd

#: Swept fields that set how much is lost (the x axis: the first present) ...
LOSS_FIELDS = ("comms.channel.gilbert_elliott.loss_rate", "comms.loss",
               "comms.channel.gilbert_elliott.p_good_bad")
#: ... and how it is grouped in time (one panel column per value).
BURST_FIELDS = ("comms.channel.gilbert_elliott.mean_burst",
                "comms.channel.gilbert_elliott.p_bad_good")
#: (column, axis label) of the panel rows.
ROWS = (("metrics.safety.min_gap_m", "minimum gap [m]", False),
        ("metrics.string_stability.max_pairwise_ratio_linf",
         "worst string gain max ||e_i|| / ||e_i-1|| (L_inf)", True))
#: Swept fields that only accompany the controller (its spacing policy): not line labels.
_POLICY = ("platoon.spacing_policy", "platoon.headway_s", "platoon.standstill_m")


def channel_axes(fields: list[str]) -> tuple[str, str | None, list[str]] | None:
    """``(x, panel field, line fields)`` of the channel figure, or None (no loss swept)."""
    x = next((f for f in LOSS_FIELDS if f in fields), None)
    if x is None:
        return None
    panel = next((f for f in BURST_FIELDS if f in fields), None)
    lines = [f for f in fields if f not in (x, panel, "seed", *_POLICY)]
    return x, panel, lines


def channel_figure(frame: pd.DataFrame, fields: list[str]) -> str | None:
    """The figure as a base64 PNG (None when no channel parameter is swept or no run has
    metrics)."""
    axes_of = channel_axes(fields)
    have = [c for c, _, _ in ROWS if c in frame.columns]
    if axes_of is None or not have:
        return None
    x, panel, lines = axes_of
    runs = frame[frame[have[0]].notna()] if have else frame
    if runs.empty:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from platoon.sweep.report import _png

    panels = sorted(runs[panel].unique()) if panel else [None]
    fig, axes = plt.subplots(len(ROWS), len(panels), figsize=(4.2 * len(panels), 7.0),
                             squeeze=False, sharex=True)
    keyed = runs.assign(_line=runs[lines].astype(str).agg(", ".join, axis=1) if lines
                        else "all")
    collided = keyed["status"] != "ok"
    for j, value in enumerate(panels):
        sub = keyed if panel is None else keyed[keyed[panel] == value]
        for i, (col, label, log) in enumerate(ROWS):
            ax = axes[i][j]
            if col not in sub.columns:
                ax.set_visible(False)
                continue
            for k, (name, g) in enumerate(sub.groupby("_line", sort=True)):
                s = g.groupby(x)[col].mean().sort_index()
                color = f"C{k % 10}"
                ax.plot(s.index, s.to_numpy(dtype=float), marker="o", ms=3, color=color,
                        label=str(name))
                bad = g[collided.loc[g.index]]
                if len(bad):
                    ax.plot(bad[x], bad[col].to_numpy(dtype=float), "x", ms=8, mew=2,
                            color=color)
            values = sub[col].to_numpy(dtype=float)
            if log and (values[values == values] > 0).all():
                ax.set_yscale("log")
            if i == 0:
                ax.set_title(f"{panel.rsplit('.', 1)[-1]} = {value:g}" if panel else "",
                             fontsize=10)
            if j == 0:
                ax.set_ylabel(label, fontsize=9)
            if i == len(ROWS) - 1:
                ax.set_xlabel(x.rsplit(".", 1)[-1])
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, title=", ".join(f.rsplit(".", 1)[-1] for f in lines)
                      or None, title_fontsize=7)
    fig.suptitle("minimum gap and worst string gain against the channel (x: the run "
                 "collided; its last gap before the collision)", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.99, bottom=0.08, top=0.9, hspace=0.15,
                        wspace=0.25)
    data = _png(fig)
    plt.close(fig)
    return data
