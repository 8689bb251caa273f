r"""Broadband amplification: how much of the leader's disturbance reaches the tail.

The growth class of the peak errors needs a settled tail; continuous random traffic never
settles, so on ``merge-traffic.toml`` almost every controller read "cannot be judged yet".
These figures need no settled tail, only a record of the disturbance as it went down the
string (issue 21).  For the spacing error :math:`e_i` and the speed error
:math:`s_i = v_{i-1} - v_i` (the rate at which the gap to the predecessor closes) of
followers :math:`i = 1..N-1`, over the kept samples (after ``discard_s``, outside the cut-in
windows of :mod:`platoon.analysis.cutins`):

* **RMS gain** :math:`G = \mathrm{RMS}(y_b) / \mathrm{RMS}(y_a)`, head to tail
  (:math:`a = 1, b = N-1`) and per pair (:math:`a = i-1, b = i`; for the speed error also
  :math:`a = 1`); below 1 the string attenuates the disturbance's energy;
* **spectral (H1) gain** :math:`|\hat H_1(f)| = |\hat S_{ab}(f) / \hat S_{aa}(f)|`, Welch
  estimates (Hann window, 50 % overlap, constant detrend, segments of the largest power of
  two that gives about eight over the longest kept stretch, at least 16 samples), averaged
  over the kept stretches weighted by their number of Welch segments; the figure is its
  peak over the trusted bins (coherence :math:`\ge` :data:`COHERENCE_MIN`, input PSD within
  40 dB of its peak: :func:`platoon.analysis.frequency.trusted`), the broadband analogue of
  :math:`\sup_\omega |\Gamma(j\omega)|`.

A test computes the same figures with ``scipy.signal.welch`` / ``csd`` and numpy from the
trajectories of a broadband run, independently of this module.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.signal

#: Coherence a bin needs to count in the H1 peak.
COHERENCE_MIN = 0.9
#: Input PSD a bin needs, relative to the input's peak (40 dB).
RELATIVE_POWER_MIN = 1e-4
#: Fewest samples in a kept stretch for spectra.
MIN_SEGMENT = 16
#: Most pairs whose gains are given (evenly spaced along the string).
MAX_PAIRS = 12

DEFINITION = (
    "spacing error e_i and speed error s_i = v_{i-1} - v_i over the kept samples (after "
    "discard_s, outside cut-in windows); RMS gain = RMS(y_b)/RMS(y_a); H1 gain = peak over "
    f"bins with coherence >= {COHERENCE_MIN} and input PSD within 40 dB of its peak of "
    "|S_ab/S_aa| (Welch, Hann, 50 % overlap); head to tail: a = 1, b = N-1"
)


def chosen_pairs(n: int) -> list[int]:
    """Followers ``i`` (2..N-1) whose pair ``i-1 -> i`` is reported, at most
    :data:`MAX_PAIRS`, evenly spaced."""
    if n - 2 <= MAX_PAIRS:
        return list(range(2, n))
    return sorted({int(round(i)) for i in np.linspace(2, n - 1, MAX_PAIRS)})


def needed_vehicles(n: int) -> list[int]:
    """Vehicles whose errors the figures need (each follower's predecessor too)."""
    want = {0, 1, n - 2, n - 1}
    for i in chosen_pairs(n):
        want |= {i - 2, i - 1, i}
    return sorted(v for v in want if 0 <= v < n)


def _stretches(mask: np.ndarray) -> list[slice]:
    """Maximal runs of True in ``mask``."""
    m = np.r_[False, mask, False].astype(np.int8)
    d = np.diff(m)
    return [slice(a, b) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1),
                                        strict=True)]


def welch_h1(x: np.ndarray, y: np.ndarray, fs: float, nperseg: int | None = None
             ) -> dict[str, Any] | None:
    """Welch H1 of ``y`` over ``x`` averaged over their finite stretches (module docstring):
    frequencies, ``|H1|``, coherence, input PSD; None when no stretch is long enough."""
    ok = np.isfinite(x) & np.isfinite(y)
    runs = [r for r in _stretches(ok) if r.stop - r.start >= MIN_SEGMENT]
    if not runs:
        return None
    longest = max(r.stop - r.start for r in runs)
    seg = nperseg or max(MIN_SEGMENT, 2 ** int(np.floor(np.log2(longest / 4.5))))
    seg = min(seg, longest)
    kw = {"fs": fs, "nperseg": seg, "window": "hann", "detrend": "constant"}
    sxy = sxx = syy = None
    weight = 0.0
    for r in runs:
        if r.stop - r.start < seg:
            continue
        xs, ys = x[r], y[r]
        count = 1 + (xs.size - seg) // (seg // 2)
        f, pxy = scipy.signal.csd(xs, ys, **kw)
        _, pxx = scipy.signal.welch(xs, **kw)
        _, pyy = scipy.signal.welch(ys, **kw)
        if sxy is None:
            sxy, sxx, syy = count * pxy, count * pxx, count * pyy
        else:
            sxy, sxx, syy = sxy + count * pxy, sxx + count * pxx, syy + count * pyy
        weight += count
    sxy, sxx, syy = sxy / weight, sxx / weight, syy / weight
    with np.errstate(divide="ignore", invalid="ignore"):
        h1 = np.abs(sxy / sxx)
        coh = np.abs(sxy) ** 2 / (sxx * syy)
    keep = f > 0
    return {"frequency_hz": f[keep], "gain": h1[keep], "coherence": coh[keep],
            "input_psd": sxx[keep]}


def h1_peak(x: np.ndarray, y: np.ndarray, fs: float) -> tuple[float | None, float | None]:
    """``(peak |H1|, its frequency)`` over the trusted bins, or ``(None, None)``."""
    got = welch_h1(x, y, fs)
    if got is None:
        return None, None
    psd = got["input_psd"]
    if not np.isfinite(psd).any() or not np.nanmax(psd) > 0:
        return None, None
    ok = (got["coherence"] >= COHERENCE_MIN) & (psd >= RELATIVE_POWER_MIN * np.nanmax(psd)) \
        & np.isfinite(got["gain"])
    if not ok.any():
        return None, None
    k = int(np.argmax(np.where(ok, got["gain"], -np.inf)))
    return float(got["gain"][k]), float(got["frequency_hz"][k])


def _rms(y: np.ndarray) -> float | None:
    y = y[np.isfinite(y)]
    return float(math.sqrt(np.mean(y * y))) if y.size else None


def _ratio(b: float | None, a: float | None) -> float | None:
    if a is None or b is None or not a > 0:
        return None
    return float(b / a)


def broadband_gains(t: np.ndarray, errors: np.ndarray, speeds: np.ndarray,
                    keep: np.ndarray, vehicles: list[int]) -> dict[str, Any]:
    """The figures of the module docstring.

    Parameters
    ----------
    t : instants, shape (T,), uniformly sampled.
    errors, speeds : spacing errors and speeds, shape (T, k), of ``vehicles`` (columns).
    keep : the instants kept, shape (T,).
    vehicles : the vehicle index of each column (:func:`needed_vehicles` of the platoon).

    Returns
    -------
    dict
        ``spacing`` and ``speed``: ``rms_head_to_tail``, ``h1_head_to_tail`` (peak),
        ``h1_head_to_tail_hz``, ``pairs`` (``vehicle``, ``rms_gain``, ``h1_gain``); ``kept_s``,
        ``definition``.
    """
    col = {v: k for k, v in enumerate(vehicles)}
    n = max(vehicles) + 1
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    fs = 1.0 / dt
    out: dict[str, Any] = {"definition": DEFINITION,
                           "kept_s": float(np.count_nonzero(keep) * dt)}

    def series(kind: str, i: int) -> np.ndarray | None:
        if kind == "spacing":
            if i not in col:
                return None
            y = errors[:, col[i]].copy()
        else:
            if i not in col or (i - 1) not in col:
                return None
            y = speeds[:, col[i - 1]] - speeds[:, col[i]]
        y[~keep] = np.nan
        return y

    for kind in ("spacing", "speed"):
        first, last = series(kind, 1), series(kind, n - 1)
        entry: dict[str, Any] = {"rms_head_to_tail": None, "h1_head_to_tail": None,
                                 "h1_head_to_tail_hz": None, "pairs": []}
        if first is not None and last is not None and n >= 3:
            entry["rms_head_to_tail"] = _ratio(_rms(last), _rms(first))
            entry["h1_head_to_tail"], entry["h1_head_to_tail_hz"] = h1_peak(first, last, fs)
        for i in chosen_pairs(n):
            a, b = series(kind, i - 1), series(kind, i)
            if a is None or b is None:
                continue
            g, _ = h1_peak(a, b, fs)
            entry["pairs"].append({"vehicle": i, "rms_gain": _ratio(_rms(b), _rms(a)),
                                   "h1_gain": g})
        out[kind] = entry
    return out
