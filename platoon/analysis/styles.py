"""How the figures tell controllers apart and show a failed run (issue 21).

Every series gets its own colour and marker (:func:`style`: the ten ``tab10`` colours with
eight markers, so the first 40 series differ in colour-and-marker, more than the 16 a
comparison of every controller needs); a run that did not finish its horizon as planned —
a collision, divergence, a data fault, a member lost, a truncated horizon — is drawn with
hollow markers and dashed lines, and its legend entry says what ended it
(:func:`failure_label`), in every plot.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

#: Markers cycled against the ten colours.
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
FAILED_LINESTYLE = "--"


def failure_label(record: Mapping[str, Any] | None) -> str | None:
    """What ended a run early, in a few words (None: it ran its horizon with status ok)."""
    if not record:
        return None
    status = record.get("status")
    out = record.get("outcome") or {}
    when = out.get("ended_s")
    at = f" at {when:.3g} s" if isinstance(when, (int, float)) else ""
    if status in (None, "ok") and out.get("complete", True):
        return None
    names = {"collision": "collided", "diverged": "diverged", "data-fault": "data fault",
             "member-lost": "member lost", "arrived": "arrived early"}
    return names.get(str(status), "cut short" if status == "ok" else str(status)) + at


def style(k: int, failed: bool = False) -> dict[str, Any]:
    """matplotlib keywords of series ``k``: colour, marker, and hollow markers with a dashed
    line when ``failed``."""
    import matplotlib

    colour = matplotlib.colormaps["tab10"](k % 10)
    return {"color": colour, "marker": MARKERS[k % len(MARKERS)],
            "linestyle": FAILED_LINESTYLE if failed else "-",
            "markerfacecolor": "none" if failed else colour,
            "markeredgecolor": colour}
