r"""Growth class of the peak spacing error along the platoon.

Strictness is not the whole story, so the *growth class* of the peak error along the index is
reported too.  Two facts of the paper's case studies (Hansson & Tegling, Sec. V) that this tool
must show whichever protocol they favour:

* the compositional / serial LTI law :math:`u = -L_2(v + L_1 x) - L_1 v` with
  :math:`L_1 = L_2 = L_{\mathrm{path}}` on a directed path is **not** strictly string stable:
  :math:`E_i = i s^2 (s+1)^{-(i+1)} X_0`, so the pairwise ratio is :math:`\approx i/(i-1)` (that
  is :math:`(k+1)/k` from vehicle :math:`k` to :math:`k+1`) at low frequency and a leader's slow
  motion accumulates *linearly* (class ``polynomial``, exponent about 1; a speed step gives
  peaks growing like :math:`\sqrt{i}`);
* the conventional law :math:`u = -L v - L x` with unit gains has
  :math:`\Gamma = (s+1)/(s^2+s+1)`, :math:`\sup_\omega |\Gamma| \approx 1.468`: errors grow
  *geometrically* (class ``geometric``).

Growth classification rule (:func:`classify_growth`)
-----------------------------------------------------
With peaks :math:`p_i = \|e_i\|_\infty`, :math:`i = 1..M` (:math:`M = N-1` followers):

1. all :math:`p_i \le` ``floor_m`` (no measurable error): ``bounded``;
2. :math:`M = 1`: ``indeterminate``; :math:`M = 2`: ``bounded`` if
   :math:`p_2 \le (1+\text{tol})\,p_1`, else ``indeterminate``;
3. robust Theil-Sen slopes of :math:`\log p_i` against :math:`\log i` (power law, exponent
   :math:`b`) and against :math:`i` (exponential, :math:`\log r`), each with the median
   intercept; the last half of the string (at least 3 vehicles) is fitted on its own too;
4. ``bounded`` if :math:`b \le 0.1` over the whole string or over its last half (growth has
   stopped or never started: slower than :math:`i^{0.1}`);
5. otherwise ``geometric`` (ratio :math:`r` per vehicle) when the exponential line leaves the
   smaller sum of squared log residuals, else ``polynomial`` (exponent :math:`b`).

The threshold of step 4 is a detection limit: slow growth over a short platoon reads as
``bounded`` (a geometric ratio below about 1.04 per vehicle over five followers, 1.03 over
four); the head-to-tail ratio and the strict verdicts still show it.

A power law is straight on log-log axes and concave on semilog axes; a geometric sequence is
the reverse, so the residual comparison separates them even over a handful of vehicles, and the
Theil-Sen lines keep one atypical vehicle (often vehicle 1, driven by the leader directly) from
deciding the class.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from platoon.analysis.load import as_experiment
from platoon.config import Experiment
from platoon.errors import InputError

#: Default relative tolerance of the strict string-stability verdicts.
DEFAULT_TOL = 1e-3
#: Errors (peak, in m; RMS-equivalent for L2) below this are "no measurable error".
DEFAULT_FLOOR_M = 1e-6
#: Power-law exponent at or below which the peak error counts as not growing.
BOUNDED_EXPONENT = 0.1

#: Fewest followers from which the empirical growth class is claimed (below: indeterminate).
MIN_FOLLOWERS_TO_CLASSIFY = 4
#: A tail peak this far (relative) below the largest one: the peaks rise and fall again
#: within the platoon (a hump), so its followers cannot tell growth from a decaying hump.
HUMP_REL = 0.01
#: Followers behind the largest peak needed to call a string that grew and then stopped
#: ``bounded`` (fewer: a hump the platoon is too short to see the end of).
MIN_FOLLOWERS_BEHIND_PEAK = 3

GROWTH_RULE = (
    "peaks p_i=max|e_i|, i=1..M; all p_i<=floor: bounded; M=1: indeterminate; M=2: bounded if "
    "p_2<=(1+tol)p_1 else indeterminate; Theil-Sen slopes of log p vs log i (exponent b) and "
    f"vs i (log ratio); bounded if b<={BOUNDED_EXPONENT} over all vehicles or over the last "
    "half; else geometric if the semilog line has the smaller squared log residuals, else "
    "polynomial"
)


def _finite(x: float | None) -> float | None:
    """JSON-safe float: NaN / inf become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Robust line through (x, y): slope, median intercept, sum of squared residuals.

    The slope is Theil and Sen's, the median of the slopes between every pair of points
    with distinct x, computed as ``scipy.stats.theilslopes`` computes it (the same
    numbers, a test checks it bit for bit) without its confidence interval and argument
    handling, which cost ~20x the slope on the followers of a platoon (the batched plant
    classifies the growth of every point of a map).
    """
    dx = x[:, np.newaxis] - x
    keep = dx > 0
    slope = float(np.median((y[:, np.newaxis] - y)[keep] / dx[keep]))
    intercept = float(np.median(y - slope * x))
    return slope, intercept, float(np.sum((y - intercept - slope * x) ** 2))


def classify_growth(
    peaks: np.ndarray, *, tol: float = DEFAULT_TOL, floor_m: float = DEFAULT_FLOOR_M
) -> dict[str, Any]:
    """Growth class of the peak spacing error along the platoon.

    Parameters
    ----------
    peaks : array_like
        :math:`p_i = \\max_t |e_i(t)|` for followers ``i = 1..M`` in order.
    tol : float
        Relative tolerance (used for M < 3).
    floor_m : float
        Peaks below this are clipped to it (no measurable error).

    Returns
    -------
    dict
        ``class`` (``bounded`` / ``polynomial`` / ``geometric`` / ``indeterminate``),
        ``exponent`` (log-log slope), ``ratio_per_vehicle`` (exp of the semilog slope),
        ``rss_power``, ``rss_geometric``, ``exponent_tail``, ``rule``.  The rule is in the
        module docstring.
    """
    p = np.asarray(peaks, dtype=float)
    p = p[np.isfinite(p)]
    out: dict[str, Any] = {
        "class": "indeterminate",
        "exponent": None,
        "ratio_per_vehicle": None,
        "exponent_tail": None,
        "rss_power": None,
        "rss_geometric": None,
        "rule": GROWTH_RULE,
    }
    m = p.size
    if m == 0:
        return out
    if np.all(p <= floor_m):
        out["class"] = "bounded"
        return out
    if m < 3:
        out["class"] = "bounded" if m == 2 and p[1] <= (1 + tol) * p[0] else "indeterminate"
        if m == 2:
            out["ratio_per_vehicle"] = _finite(max(p[1], floor_m) / max(p[0], floor_m))
        return out
    i = np.arange(1, m + 1, dtype=float)
    y = np.log(np.maximum(p, floor_m))
    b, _, rss_pow = _theil_sen(np.log(i), y)
    c, _, rss_geo = _theil_sen(i, y)
    tail = slice(max(0, m - max(3, (m + 1) // 2)), m)
    b_tail = _theil_sen(np.log(i[tail]), y[tail])[0]
    out.update(
        exponent=_finite(b),
        ratio_per_vehicle=_finite(math.exp(c)),
        exponent_tail=_finite(b_tail),
        rss_power=_finite(rss_pow),
        rss_geometric=_finite(rss_geo),
    )
    if b <= BOUNDED_EXPONENT or b_tail <= BOUNDED_EXPONENT:
        out["class"] = "bounded"
    elif rss_geo < rss_pow:
        out["class"] = "geometric"
    else:
        out["class"] = "polynomial"
    return out


def undecided_reason(peaks: np.ndarray, growth: dict[str, Any], *,
                     tol: float = DEFAULT_TOL, floor_m: float = DEFAULT_FLOOR_M) -> str | None:
    """Why the followers' peaks cannot decide the empirical growth class (None: they can).

    ``bounded`` after growth (the whole string's exponent above :data:`BOUNDED_EXPONENT`,
    the tail flat) needs :data:`MIN_FOLLOWERS_BEHIND_PEAK` followers behind the largest
    peak.  A growing class (``polynomial``, ``geometric``) is claimed only from at least
    :data:`MIN_FOLLOWERS_TO_CLASSIFY` followers, when the largest peak is the tail's (a peak
    at follower k that falls behind it by more than :data:`HUMP_REL` is a hump the platoon
    is too short to see the end of) and when leaving out the first or the last follower
    leaves the class unchanged.
    """
    p = np.asarray(peaks, dtype=float)
    p = p[np.isfinite(p)]
    m = p.size
    cls = growth.get("class")
    if cls == "bounded" and m >= 3 and (growth.get("exponent") or 0.0) > BOUNDED_EXPONENT:
        # bounded because the tail stopped growing: it takes a few followers to show that
        k = int(np.argmax(p))
        behind = m - 1 - k
        if behind < MIN_FOLLOWERS_BEHIND_PEAK:
            return (f"the peaks grow up to follower {k + 1} and only {behind} follower(s) "
                    f"behind it show the growth stopping: {m} followers cannot tell")
        return None
    if cls not in ("polynomial", "geometric"):
        return None
    if m < MIN_FOLLOWERS_TO_CLASSIFY:
        return f"only {m} followers (at least {MIN_FOLLOWERS_TO_CLASSIFY} decide a growth class)"
    k = int(np.argmax(p))
    if k < m - 1 and p[-1] < (1 - HUMP_REL) * p[k]:
        return (f"the peaks rise to follower {k + 1} and fall behind it: growth or a hump "
                f"that decays further down, {m} followers cannot tell")
    for part, name in ((p[:-1], "last"), (p[1:], "first")):
        other = classify_growth(part, tol=tol, floor_m=floor_m)["class"]
        if other != cls:
            return (f"{m} followers: leaving out the {name} one changes the class to "
                    f"{other}")
    return None


def analytic_growth(config: Experiment | Mapping, withheld: list[str], *,
                    tol: float = DEFAULT_TOL) -> dict[str, Any] | None:
    """Growth class from the analytic string transfer functions, when they are the loop's.

    The amplitudes :math:`a_i` of
    :func:`platoon.analysis.frequency.analytic_error_amplitudes` are classified
    (:func:`classify_growth`) on a string of
    :data:`platoon.analysis.frequency.ANALYTIC_GROWTH_FOLLOWERS` followers, the same law made
    longer: what the law does down the string, not what a short platoon happens to show.

    Returns
    -------
    dict or None
        ``class``, ``exponent``, ``ratio_per_vehicle``, ``peak_follower`` (where the long
        string's amplitudes peak), ``followers`` (of the long string), ``amplitudes`` (for
        the platoon's own followers, relative to the first), ``basis``; None when
        ``withheld`` is not empty or the configuration has no analytic model.
    """
    from platoon.analysis import frequency as fq

    exp = as_experiment(config)
    n = exp.platoon.size
    if withheld or n < 3:
        return None
    longest = max(fq.ANALYTIC_GROWTH_FOLLOWERS, n - 1)
    if exp.controller.topology == "custom":
        longest = n - 1  # explicit edges describe this platoon only: no longer string
    try:
        got = fq.analytic_error_amplitudes(exp, longest)
    except (InputError, np.linalg.LinAlgError):
        return None
    if got is None:
        return None
    amp, basis = got
    fit = classify_growth(amp, tol=tol, floor_m=1e-12)
    return {
        "class": fit["class"],
        "exponent": fit["exponent"],
        "ratio_per_vehicle": fit["ratio_per_vehicle"],
        "peak_follower": int(np.nanargmax(np.where(np.isfinite(amp), amp, -np.inf))) + 1,
        "followers": int(longest),
        "amplitudes": [_finite(a) for a in amp[: n - 1]],
        "basis": basis,
    }


def growth_label(growth: dict[str, Any]) -> str:
    """The growth verdict in words: class, its figure, what it rests on."""
    cls = growth["class"]
    detail = ""
    if cls == "polynomial" and growth.get("exponent") is not None:
        detail = f"exponent {growth['exponent']:.2f}"
    elif cls == "geometric" and growth.get("ratio_per_vehicle") is not None:
        detail = f"x{growth['ratio_per_vehicle']:.3f} per vehicle"
    ana = growth.get("analytic")
    emp = growth.get("empirical") or {}
    if ana is not None:
        where = f"analytic, peak at follower {ana['peak_follower']}"
        e_cls = emp.get("class")
        e_fig = ""
        if e_cls == "polynomial" and emp.get("exponent") is not None:
            e_fig = f", exponent {emp['exponent']:.2f}"
        elif e_cls == "geometric" and emp.get("ratio_per_vehicle") is not None:
            e_fig = f", x{emp['ratio_per_vehicle']:.3f} per vehicle"
        where += f"; empirical over {growth.get('followers')} followers: {e_cls}{e_fig}"
    else:
        where = f"empirical, {growth.get('followers')} followers"
        if growth.get("undecided_reason"):
            where += f": {growth['undecided_reason']}"
    return f"{cls} ({detail + '; ' if detail else ''}{where})"


