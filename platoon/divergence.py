"""Divergence: a law whose states or commands leave every physical range stops the run.

A law that diverges (too large gains for the integrator step, an unstable configuration)
produces non-finite or runaway numbers; without a check, a run would end ``ok`` and its
metrics would carry ``Infinity`` or errors of 1e10 m judged "bounded".  The runner calls
:func:`divergence` once per step; the first step it names ends the run with
``status = "diverged"`` and a ``diverged`` event.

Cost, measured on the 2-core VM: about 3.5 us per step at N = 10 (a fast path of four
dot products, :func:`_sane`; it was 9-16 us with ``np.abs(...).max()`` and the runner's
per-step imports).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Runaway thresholds, where float64 numbers stop describing a platoon: at 1e12 m a
#: position resolves only 0.1 mm.  They lie far above any vehicle (config refuses speeds
#: above 200 m/s and gaps above 100 km) and far above the paper's demonstrations of
#: unbounded growth on the ideal plant (the conventional law's 1e8 m in the time-varying
#: case, with unconstrained accelerations), which must run to their end.
RUNAWAY_SPEED_MPS = 1e10
RUNAWAY_ERROR_M = 1e12
RUNAWAY_COMMAND_MPS2 = 1e12


@dataclass(frozen=True)
class Divergence:
    """Where and why a run diverged."""

    time_s: float
    vehicle: int
    reason: str

    def as_metrics(self, ids: tuple[str, ...] | None = None) -> dict:
        """The ``diverged`` entry of ``metrics.json``."""
        who = ids[self.vehicle] if ids else str(self.vehicle)
        return {"time_s": float(self.time_s), "vehicle": who, "reason": self.reason}


def _first_bad(name: str, values: np.ndarray, limit: float, unit: str) -> tuple[int, str] | None:
    values = np.asarray(values, dtype=float)
    finite = np.isfinite(values)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        return i, f"{name} is {float(values[i])!r}"
    over = np.abs(values) > limit
    if over.any():
        i = int(np.flatnonzero(over)[0])
        return i, f"|{name}| = {abs(values[i]):.3g} {unit} exceeds {limit:g} {unit}"
    return None


_NO_COMMAND = np.zeros(0)
#: The fast path's bounds on sums of squares: a quarter of each squared limit, so that the
#: rounding of a dot product can never let a value beyond its limit through (any one
#: entry beyond the limit alone makes the sum of squares 4x the bound).
_SPEED_SQ = (RUNAWAY_SPEED_MPS / 2) ** 2
_COMMAND_SQ = (RUNAWAY_COMMAND_MPS2 / 2) ** 2
_ERROR_SQ = (RUNAWAY_ERROR_M / 2) ** 2
#: Above this many vehicles the fast path uses reductions instead of dot products: numpy's
#: ``@`` calls BLAS, and OpenBLAS runs a long dot product on several threads whose
#: spinning afterwards took the CPU from the step itself (measured: the ideal plant's full
#: step at N = 1e5 went 0.27 -> 0.64 CPU-us per vehicle-step, 0.23 with
#: OPENBLAS_NUM_THREADS=1); OpenBLAS keeps dot products of up to 10 000 entries on one
#: thread, and at this size the reductions' fixed cost no longer matters.
_DOT_MAX_N = 4096


def _sane(pos: np.ndarray, speed: np.ndarray, command: np.ndarray,
          spacing_error_m: np.ndarray | None) -> bool:
    """The fast path of every step: True only when :func:`divergence` finds nothing.

    One dot product per signal: ``s @ s`` is NaN when any entry is NaN, infinite when any
    is infinite, and at least ``s_i**2`` for every ``i`` (a sum of non-negative terms,
    whatever the summation order), so ``s @ s < (limit / 2)**2`` implies ``|s_i| <= limit``
    for all ``i``; whenever it says False the exact slow path decides (a run near the
    limits only pays the slow path).  The leader's command and spacing error (NaN for
    the gap it does not have) are checked on their own.  Measured at N = 10 on the 2-core
    VM: a ufunc reduction costs ~1.1 us here, a small dot product ~0.65, ``np.abs(...)
    .max()`` ~1.5; this path takes ~3.5 us, the earlier four ``abs``/``max`` pairs 9-12.
    """
    if pos.size > _DOT_MAX_N:
        return _sane_large(pos, speed, command, spacing_error_m)
    if not (math.isfinite(pos @ pos) and speed @ speed < _SPEED_SQ):
        return False
    if command.size >= 2:
        law = command[1:]  # the leader's entry is ignored (NaN when SUMO drives it)
        if not law @ law < _COMMAND_SQ:
            return False
    if spacing_error_m is None:
        return True
    err = np.asarray(spacing_error_m, dtype=float)
    if err.size == 0:
        return True
    lead = float(err[0])  # NaN on every plant (the leader has no gap): no sign
    follow = err[1:]
    return ((math.isnan(lead) or abs(lead) <= RUNAWAY_ERROR_M)
            and (follow.size == 0 or follow @ follow < _ERROR_SQ))


def _sane_large(pos: np.ndarray, speed: np.ndarray, command: np.ndarray,
                spacing_error_m: np.ndarray | None) -> bool:
    """:func:`_sane` for large platoons, by reductions (no BLAS: see :data:`_DOT_MAX_N`)."""
    return bool(np.isfinite(pos.sum()) and np.abs(speed).max() <= RUNAWAY_SPEED_MPS
                and (command.size < 2 or np.abs(command[1:]).max() <= RUNAWAY_COMMAND_MPS2)
                and (spacing_error_m is None
                     or not np.fmax.reduce(np.abs(spacing_error_m)) > RUNAWAY_ERROR_M))


def divergence(time_s: float, position_m: np.ndarray, speed_mps: np.ndarray,
               command_mps2: np.ndarray | None, spacing_error_m: np.ndarray | None = None
               ) -> Divergence | None:
    """The first sign of divergence in one step, or ``None``.

    Parameters
    ----------
    time_s : the time the step starts.
    position_m, speed_mps : the state the step ends in, shape (n,).
    command_mps2 : the law's (unsaturated) command over the step, shape (n,); the
        leader's entry is ignored. ``None`` when no Python law commands the followers
        (SUMO-native controllers: their commands are NaN by design).
    spacing_error_m : optional, shape (n,) (non-finite entries, unknown gaps, are ignored).

    Returns
    -------
    Divergence or None
        Non-finite positions, speeds or commands, or a speed, spacing error or command
        beyond :data:`RUNAWAY_SPEED_MPS`, :data:`RUNAWAY_ERROR_M`,
        :data:`RUNAWAY_COMMAND_MPS2`.
    """
    pos = np.asarray(position_m, dtype=float)
    speed = np.asarray(speed_mps, dtype=float)
    command = _NO_COMMAND if command_mps2 is None else np.asarray(command_mps2, dtype=float)
    if _sane(pos, speed, command, spacing_error_m):
        return None
    if not np.isfinite(pos).all():
        i = int(np.flatnonzero(~np.isfinite(pos))[0])
        return Divergence(time_s, i, f"position is {float(pos[i])!r}")
    cmd = command.copy()
    if cmd.size:
        cmd[0] = 0.0  # the leader follows its profile (NaN when SUMO drives it)
    checks = [("speed", speed, RUNAWAY_SPEED_MPS, "m/s"),
              ("command", cmd, RUNAWAY_COMMAND_MPS2, "m/s^2")]
    if spacing_error_m is not None:
        err = np.array(spacing_error_m, dtype=float)
        err[~np.isfinite(err)] = 0.0  # an unknown gap (the leader's, a lost member) is no sign
        checks.append(("spacing error", err, RUNAWAY_ERROR_M, "m"))
    for name, values, limit, unit in checks:
        bad = _first_bad(name, values, limit, unit)
        if bad is not None:
            return Divergence(time_s, bad[0], bad[1])
    return None
