"""The ranking of a comparison: safety, string amplification and comfort, with a winner per
column where the numbers separate the controllers, and a one-sentence headline.

Columns (lower is better unless marked):

* safety — collisions; minimum gap (higher) and minimum time to collision (higher), both to
  the vehicle directly ahead (a stranger during a cut-in), TTC on closing gaps only; time
  exposed to TTC below 3 s (TET, vehicle-seconds, Minderhoud & Bovy 2001);
* string amplification — the broadband RMS gain head to tail of the spacing error and of the
  speed error, and the peak H1 gain of the spacing error head to tail
  (:mod:`platoon.analysis.amplification`; cut-in windows left out);
* comfort — the followers' peak ``|u|`` (their commands: none for controllers SUMO drives)
  and RMS jerk.

**The rule.**  A column's winner is the best value among the *eligible* controllers (at
least two must have the figure), named only where it is separated from the runner-up: the
two differ by more than :data:`REL_RESOLUTION` of the larger magnitude and more than the
column's resolution (:data:`COLUMNS`), and, with several seeds, the winner's worst seed is
better than the runner-up's best (their ranges do not overlap).  Otherwise the cell names
the controllers it cannot separate: a tie (identical values, e.g. two laws that coincide)
or "insufficient evidence".  Not eligible: a controller that is not comparable (e.g.
SUMO's ACC/CACC models with an actuator lag they cannot take); a run that did not run its
whole horizon (a collision, a data fault, divergence) has blank amplification cells with
the reason, as have its time exposed to a low TTC and RMS jerk (sums and averages over a
shorter record; its collisions, least gap and TTC and peak ``|u|`` stand).  The safest
controller: the safety columns in the order above, each keeping
the controllers it cannot separate from the best of those still in, until one is left
(else the headline names those left); the least amplifying: the leaders of the RMS
spacing-error gain.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Relative resolution of the separation rule.
REL_RESOLUTION = 0.05
#: The headline's length limit [characters].
HEADLINE_MAX_CHARS = 300


@dataclass(frozen=True)
class Column:
    """One ranked figure: key, heading, group, direction, absolute resolution, format."""

    key: str
    heading: str
    group: str
    higher_better: bool
    resolution: float
    fmt: str = "{:.3g}"


COLUMNS = (
    Column("collisions", "collisions", "safety", False, 0.5, "{:.0f}"),
    Column("min_gap_m", "min gap [m]", "safety", True, 0.1, "{:.2f}"),
    Column("min_ttc_s", "min TTC [s]", "safety", True, 0.1, "{:.2f}"),
    Column("ttc_exposed_s", "time TTC < 3 s [veh s]", "safety", False, 0.1, "{:.1f}"),
    Column("rms_gain_spacing", "RMS gain e (head to tail)", "amplification", False, 0.02,
           "{:.3f}"),
    Column("rms_gain_speed", "RMS gain speed error", "amplification", False, 0.02, "{:.3f}"),
    Column("h1_gain_spacing", "H1 peak gain e", "amplification", False, 0.02, "{:.3f}"),
    Column("peak_u", "peak |u| [m/s²]", "comfort", False, 0.05, "{:.2f}"),
    Column("rms_jerk", "RMS jerk [m/s³]", "comfort", False, 0.05, "{:.2f}"),
)
SAFETY_ORDER = ("collisions", "min_gap_m", "min_ttc_s", "ttc_exposed_s")
#: Blank for a run cut short (with the reason): what a shorter record sums or averages.
CUT_SHORT_BLANK = ("ttc_exposed_s", "rms_gain_spacing", "rms_gain_speed", "h1_gain_spacing",
                   "rms_jerk")


@dataclass
class Entry:
    """One controller of the comparison: its records (one per seed), and why it is not
    comparable, if it is not."""

    label: str
    records: list[Mapping[str, Any]]
    not_comparable: list[str] = field(default_factory=list)


def figures(record: Mapping[str, Any]) -> tuple[dict[str, float | None], str | None]:
    """The ranked figures of one run record (``metrics.json`` layout), and why its
    amplification figures are blank (None: they are not)."""
    sa, co = record["safety"], record["comfort"]
    amp = record.get("amplification") or {}
    spacing, speed = amp.get("spacing") or {}, amp.get("speed") or {}
    out = out_ok = {
        "collisions": float(sa["collisions"]),
        "min_gap_m": sa.get("min_gap_m"),
        "min_ttc_s": sa.get("min_ttc_s"),
        "ttc_exposed_s": sa.get("time_exposed_ttc_s"),
        "rms_gain_spacing": spacing.get("rms_head_to_tail"),
        "rms_gain_speed": speed.get("rms_head_to_tail"),
        "h1_gain_spacing": spacing.get("h1_head_to_tail"),
        "peak_u": co.get("max_abs_command_mps2"),
        "rms_jerk": co.get("rms_jerk_mps3"),
    }
    why = failure(record)
    if why is not None:  # extremes up to the end stand; figures that sum or average over
        # the horizon (exposure, amplification, RMS jerk) are not comparable with a whole run
        out = {k: (None if k in CUT_SHORT_BLANK else v) for k, v in out_ok.items()}
    if record.get("status") in ("data-fault", "diverged"):  # no figure stands
        out = {k: None for k in out}
    return out, why


def failure(record: Mapping[str, Any]) -> str | None:
    """Why a run gives no string-stability figure, in a few words (None: it ran its whole
    horizon)."""
    from platoon.analysis.styles import failure_label

    return failure_label(record)


def _spread(values: Sequence[float | None]) -> tuple[float | None, float | None, float | None]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals or len(vals) < len(values):
        return None, None, None  # a seed without the figure: no figure for the controller
    return float(np.median(vals)), float(min(vals)), float(max(vals))


@dataclass
class Ranking:
    """A comparison's ranking table (rows: controllers, columns: :data:`COLUMNS`).

    ``leaders[key]``: the eligible controllers the rule cannot separate from the best of
    that column (the best first); one name is the column's winner.  ``verdicts[key]``: the
    column's winner, a tie or "insufficient evidence", and why.  ``safest``: the safety
    columns in order, each keeping the leaders among those still in (one name: the safest);
    ``safest_key`` the last column that separated any."""

    entries: list[Entry]
    cells: dict[str, dict[str, tuple[float | None, float | None, float | None]]]
    reasons: dict[str, str | None]
    leaders: dict[str, list[str]]
    verdicts: dict[str, tuple[str, str]]
    seeds: int
    mode: str
    safest: list[str] = field(default_factory=list)
    safest_key: str = SAFETY_ORDER[0]
    #: what ended a controller's run early, in a few words (a collision, divergence...)
    short_reasons: dict[str, str] = field(default_factory=dict)

    @property
    def winners(self) -> dict[str, str | None]:
        """Per column: the winner, None where the rule names none."""
        return {k: (v[0] if len(v) == 1 and self.verdicts[k][0] == v[0] else None)
                for k, v in self.leaders.items()}

    @property
    def least_amplifying(self) -> list[str]:
        return self.leaders["rms_gain_spacing"]

    def value(self, label: str, key: str) -> float | None:
        return self.cells[label][key][0]


def rank(entries: list[Entry], mode: str = "") -> Ranking:
    """Rank ``entries`` by the rule of the module docstring."""
    cells: dict[str, dict] = {}
    reasons: dict[str, str | None] = {}
    seeds = max((len(e.records) for e in entries), default=1)
    for e in entries:
        per = [figures(r) for r in e.records]
        why = next((w for _, w in per if w is not None), None)
        reasons[e.label] = why
        cells[e.label] = {c.key: _spread([p[0][c.key] for p in per]) for c in COLUMNS}
    eligible = [e.label for e in entries if not e.not_comparable]
    realised = {e.label for e in entries if _realised(e)}
    leaders, verdicts = {}, {}
    for c in COLUMNS:
        cand = [k for k in eligible if cells[k][c.key][0] is not None
                and not (c.key == "peak_u" and k in realised)]  # not a command: no contest
        leaders[c.key] = _leaders(c, cand, cells, seeds)
        verdicts[c.key] = _verdict(c, leaders[c.key], cand, cells)
    # the safest: lexicographic over the safety columns, each narrowing the leaders
    left = [k for k in eligible if all(cells[k][key][0] is not None for key in SAFETY_ORDER)]
    decided = SAFETY_ORDER[0]
    for key in SAFETY_ORDER:
        c = next(c for c in COLUMNS if c.key == key)
        group = _leaders(c, left, cells, seeds)
        if len(group) < len(left):
            decided = key
        left = group
        if len(left) <= 1:
            break
    from platoon.analysis.styles import failure_label

    ended = {}
    for e in entries:
        said = [w for w in (failure_label(r) for r in e.records) if w]
        if said:
            ended[e.label] = said[0] + (f" in {len(said)} of {len(e.records)} seeds"
                                        if len(e.records) > 1 else "")
    return Ranking(entries, cells, reasons, leaders, verdicts, seeds, mode, left, decided,
                   ended)


def _separated(c: Column, best: str, other: str, cells: dict, seeds: int) -> bool:
    """The rule: ``best`` and ``other`` differ by more than the resolutions and, over
    several seeds, their ranges do not overlap."""
    b, lo_b, hi_b = cells[best][c.key]
    r, lo_r, hi_r = cells[other][c.key]
    if abs(b - r) <= max(c.resolution, REL_RESOLUTION * max(abs(b), abs(r))):
        return False
    if seeds > 1:
        return lo_b > hi_r if c.higher_better else hi_b < lo_r
    return True


def _leaders(c: Column, cand: list[str], cells: dict, seeds: int) -> list[str]:
    """The candidates the rule cannot separate from the best (the best first)."""
    if not cand:
        return []
    sign = -1.0 if c.higher_better else 1.0
    order = sorted(cand, key=lambda k: sign * cells[k][c.key][0])
    return [order[0]] + [k for k in order[1:]
                         if not _separated(c, order[0], k, cells, seeds)]


def _verdict(c: Column, group: list[str], cand: list[str], cells: dict) -> tuple[str, str]:
    """The winner cell of a column and why."""
    if not group:
        return "–", "no eligible controller has the figure"
    fmt = c.fmt.format
    if len(cand) == 1:  # nobody to be ahead of: no winner
        return "–", f"only {group[0]} has the figure"
    if len(group) == 1:
        rest = [k for k in cand if k != group[0]]
        sign = -1.0 if c.higher_better else 1.0
        second = min(rest, key=lambda k: sign * cells[k][c.key][0])
        return group[0], (f"ahead of {second} ({fmt(cells[group[0]][c.key][0])} against "
                          f"{fmt(cells[second][c.key][0])})")
    names = ", ".join(group)
    if len({cells[k][c.key] for k in group}) == 1:
        short = "tie: all" if len(group) == len(cand) else f"tie: {names}"
        return short, f"tie: {names} at {fmt(cells[group[0]][c.key][0])}"
    return "insufficient evidence", (
        f"insufficient evidence: {names} within {REL_RESOLUTION:.0%} or {c.resolution:g} "
        "of the best (or overlapping over the seeds)")


def _realised(entry: Entry) -> bool:
    """The entry's ``command_mps2`` is the realised acceleration (SUMO's ACC and CACC models
    expose no command: ``comfort.command_source``), so its peak |u| is no command's."""
    return any((r.get("comfort") or {}).get("command_source") == "realised"
               for r in entry.records)


def _cell(rk: Ranking, label: str, c: Column) -> str:
    med, lo, hi = rk.cells[label][c.key]
    if med is None:
        why = rk.reasons.get(label)
        if why and (c.group == "amplification" or c.key in CUT_SHORT_BLANK):
            return f"– ({why})"
        if c.key == "peak_u":
            return "– (SUMO drives: no command)"
        return "–"
    text = c.fmt.format(med)
    if rk.seeds > 1 and lo is not None:
        text += f" [{c.fmt.format(lo)}–{c.fmt.format(hi)}]"
    if c.key == "peak_u" and any(_realised(e) for e in rk.entries if e.label == label):
        text += " (realised acceleration)"
    return text


def table_rows(rk: Ranking) -> list[list[str]]:
    """The table as text cells: a header, one row per controller, the winners' row."""
    head = ["controller", *(c.heading for c in COLUMNS)]
    rows = [head]
    for e in rk.entries:
        name = e.label + (f" (not comparable: {'; '.join(e.not_comparable)})"
                          if e.not_comparable else "")
        rows.append([name, *(_cell(rk, e.label, c) for c in COLUMNS)])
    rows.append(["winner", *(rk.verdicts[c.key][0] for c in COLUMNS)])
    return rows


def markdown(rk: Ranking) -> str:
    """The table in Markdown (the README's)."""
    rows = table_rows(rk)
    esc = [[cell.replace("|", "\\|") for cell in row] for row in rows]
    lines = ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(esc[0])]
    lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
    return "\n".join(lines)


def html_table(rk: Ranking) -> str:
    """The table in HTML, winners in bold, with the rule below it."""
    rows = table_rows(rk)
    out = ["<table id='ranking'><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in rows[0])
           + "</tr>"]
    for e, row in zip(rk.entries, rows[1:-1], strict=True):
        cells = [f"<td class='l'>{html.escape(row[0])}</td>"]
        for c, text in zip(COLUMNS, row[1:], strict=True):
            body = html.escape(text)
            won = e.label in rk.leaders[c.key] and not rk.verdicts[c.key][0].startswith(
                "insufficient")
            cells.append(f"<td><b>{body}</b></td>" if won else f"<td>{body}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("<tr>" + "".join(f"<td class='l'><i>{html.escape(x)}</i></td>" for x in rows[-1])
               + "</tr></table>")
    notes = "".join(f"<li>{html.escape(c.heading)}: {html.escape(rk.verdicts[c.key][1])}</li>"
                    for c in COLUMNS)
    rule = (f"A column's winner is named only where it is separated from the runner-up: they "
            f"differ by more than {REL_RESOLUTION:.0%} of the larger value and more than the "
            "column's resolution (0.1 m, 0.1 s, 0.02 for gains, 0.05 m/s² and m/s³)"
            + (", and their ranges over the seeds do not overlap" if rk.seeds > 1 else "")
            + "; otherwise \"insufficient evidence\" (\"tie\" where the best are equal). Not "
            "comparable controllers take no winner's place; runs cut short take no "
            "amplification figure.")
    return "\n".join(out) + f"<p>{html.escape(rule)}</p><ul>{notes}</ul>"


def headline(rk: Ranking, title: str = "") -> str:
    """One sentence of at most :data:`HEADLINE_MAX_CHARS` characters naming the safest and
    the least amplifying controller; where the rule cannot separate the best, the ones it
    cannot tell apart (or how many), said so."""
    def say(what: str, key: str, group: list[str], short: bool) -> str:
        c = next(c for c in COLUMNS if c.key == key)
        if not group:
            return f"{what}: no controller has the figure"
        if len(group) == 1 and rk.verdicts[key][0] == "–" and key != rk.safest_key:
            return f"{what}: only {group[0]} has the figure"
        values = [c.fmt.format(rk.value(g, key)) for g in group]
        if len(group) == 1:
            return f"{what} {group[0]} ({c.heading} {values[0]})"
        same = len({rk.cells[g][key] for g in group}) == 1
        if short:
            kind = "identical" if same else "the numbers cannot separate"
            return f"{what}: {len(group)} controllers, {kind} ({c.heading} {values[0]} ...)"
        if same:
            return f"{what} {' = '.join(group)} (identical: {c.heading} {values[0]})"
        return (f"{what}: {' or '.join(group)}, insufficient evidence between them "
                f"({c.heading} {', '.join(values)})")

    bad = [e.label for e in rk.entries if e.not_comparable]
    reasons = sorted({r for e in rk.entries for r in e.not_comparable})
    short = [(e.label, rk.short_reasons[e.label]) for e in rk.entries
             if rk.short_reasons.get(e.label)]
    lead = f"{title}{' ' + rk.mode if rk.mode else ''}: " if title or rk.mode else ""
    cut = (f"; cut short: {', '.join(f'{k} ({w})' for k, w in short)}" if short else "",
           f"; {len(short)} cut short (see the table)" if short else "")
    tails = [a + b for a, b in (
        (f"; not comparable: {', '.join(bad)} ({'; '.join(reasons)})" if bad else "", cut[0]),
        (f"; {len(bad)} not comparable (see the table)" if bad else "", cut[0]),
        (f"; {len(bad)} not comparable (see the table)" if bad else "", cut[1]))]
    for short in (False, True):
        parts = [say("safest", rk.safest_key, rk.safest, short),
                 say("least amplifying", "rms_gain_spacing", rk.least_amplifying, short)]
        for head in (lead, ""):
            for tail in tails:
                sentence = head + "; ".join(parts) + tail + "."
                if len(sentence) <= HEADLINE_MAX_CHARS:
                    return sentence
    return "Safest and least amplifying: see the ranking table (too many to name)."
