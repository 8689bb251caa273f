"""Leader motion profiles: speed and acceleration of vehicle 0 as functions of time.

Every profile is continuous in speed (a step change is a ramp at the leader's acceleration or
deceleration limit), so the ideal plant integrates it exactly with RK4 and SUMO can follow it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.config import SPEED_MAX_MPS, Experiment, LeaderSpec
from platoon.errors import InputError

#: Largest Fresnel argument the chirp's closed-form distance uses (beyond it the differences
#: of S and C lose digits: measured 3e-9 m at z = 447 against 1e-13 m at z <= 50).
FRESNEL_Z_MAX = 50.0


@dataclass(frozen=True)
class LeaderProfile:
    """Piecewise-smooth leader speed v_L(t) with its derivative a_L(t)."""

    spec: LeaderSpec
    duration_s: float
    accel_max_mps2: float
    decel_max_mps2: float
    table: tuple[np.ndarray, np.ndarray] | None = None

    def speed(self, t: float) -> float:
        """Leader speed v_L(t) in m/s."""
        s = self.spec
        if s.profile == "constant":
            return s.speed_mps
        if s.profile in ("step", "braking"):
            target = s.step_to_mps if s.step_to_mps is not None else _default_target(s)
            rate = self._ramp_rate(target)
            dt = max(t - s.start_s, 0.0)
            if target >= s.speed_mps:
                return min(s.speed_mps + rate * dt, target)
            return max(s.speed_mps - rate * dt, target)
        if s.profile == "sinusoid":
            if t < s.start_s:
                return s.speed_mps
            return s.speed_mps + s.amplitude_mps * np.sin(2 * np.pi * s.frequency_hz
                                                          * (t - s.start_s))
        if s.profile == "chirp":
            if t < s.start_s:
                return s.speed_mps
            return s.speed_mps + s.amplitude_mps * np.sin(self._chirp_phase(t))
        if s.profile == "csv":
            times, speeds = self.table
            return float(np.interp(t, times, speeds))
        return s.speed_mps  # traffic: SUMO drives; the nominal speed is only a reference

    def accel(self, t: float) -> float:
        """Leader acceleration a_L(t) = dv_L/dt in m/s^2 (right derivative at kinks)."""
        s = self.spec
        if s.profile in ("constant", "traffic"):
            return 0.0
        if s.profile in ("step", "braking"):
            target = s.step_to_mps if s.step_to_mps is not None else _default_target(s)
            rate = self._ramp_rate(target)
            if t < s.start_s or rate == 0:
                return 0.0
            t_end = s.start_s + abs(target - s.speed_mps) / rate
            if t >= t_end:
                return 0.0
            return rate if target >= s.speed_mps else -rate
        if s.profile == "sinusoid":
            if t < s.start_s:
                return 0.0
            w = 2 * np.pi * s.frequency_hz
            return s.amplitude_mps * w * np.cos(w * (t - s.start_s))
        if s.profile == "chirp":
            if t < s.start_s:
                return 0.0
            return s.amplitude_mps * np.cos(self._chirp_phase(t)) * self._chirp_rate(t)
        times, speeds = self.table
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2))
        if t >= times[-1] or t < times[0]:
            return 0.0
        return float((speeds[k + 1] - speeds[k]) / (times[k + 1] - times[k]))

    def distance(self, t: float) -> float:
        """Distance driven by the leader since t = 0, the integral of v_L (closed form; the
        chirp's by Fresnel integrals, :meth:`_chirp_sine_integral`)."""
        s = self.spec
        if s.profile in ("constant", "traffic"):
            return s.speed_mps * t
        if s.profile in ("step", "braking"):
            target = s.step_to_mps if s.step_to_mps is not None else _default_target(s)
            rate = self._ramp_rate(target)
            t0 = min(t, s.start_s)
            d = s.speed_mps * t0
            if t <= s.start_s:
                return d
            t_ramp = abs(target - s.speed_mps) / rate if rate > 0 else 0.0
            tr = min(t - s.start_s, t_ramp)
            sign = 1.0 if target >= s.speed_mps else -1.0
            d += s.speed_mps * tr + sign * 0.5 * rate * tr * tr
            return d + target * max(t - s.start_s - t_ramp, 0.0)
        if s.profile == "sinusoid":
            d = s.speed_mps * t
            if t <= s.start_s:
                return d
            w = 2 * np.pi * s.frequency_hz
            return d + s.amplitude_mps / w * (1.0 - np.cos(w * (t - s.start_s)))
        if s.profile == "csv":
            times, speeds = self.table
            grid = np.concatenate(([0.0], times[(times > 0) & (times < t)], [t]))
            v = np.interp(grid, times, speeds)
            return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(grid)))
        d = s.speed_mps * t  # chirp
        if t <= s.start_s:
            return d
        return d + s.amplitude_mps * self._chirp_sine_integral(t - s.start_s)

    def _ramp_rate(self, target: float) -> float:
        if self.spec.profile == "braking":
            return self.spec.decel_mps2
        return self.accel_max_mps2 if target >= self.spec.speed_mps else self.decel_max_mps2

    def _chirp_f(self, t: float) -> float:
        s = self.spec
        f1 = s.frequency_end_hz if s.frequency_end_hz is not None else 10 * s.frequency_hz
        span = max(self.duration_s - s.start_s, 1e-9)
        return s.frequency_hz + (f1 - s.frequency_hz) * (t - s.start_s) / span

    def _chirp_phase(self, t: float) -> float:
        s = self.spec
        tau = t - s.start_s
        return 2 * np.pi * 0.5 * (s.frequency_hz + self._chirp_f(t)) * tau

    def _chirp_rate(self, t: float) -> float:
        return 2 * np.pi * self._chirp_f(t)

    def _chirp_sine_integral(self, tau: float) -> float:
        r"""\int_0^\tau \sin(2 \pi (f_0 u + c u^2 / 2)) du of the linear chirp
        (:math:`c = (f_1 - f_0) / T` its sweep rate), in closed form by the Fresnel integrals
        :math:`S, C` (``scipy.special.fresnel``): with :math:`\sigma = \mathrm{sign}(c)`,
        :math:`k = |c|`, the phase is :math:`\sigma \pi k (u + \sigma f_0 / k)^2 - \sigma
        \beta`, :math:`\beta = \pi f_0^2 / k`, so the integral is
        :math:`\sigma (\cos\beta \, \Delta S - \sin\beta \, \Delta C) / \sqrt{2k}` over
        :math:`z = (u + \sigma f_0 / k) \sqrt{2k}` from :math:`u = 0` to :math:`\tau`."""
        s = self.spec
        f0 = s.frequency_hz
        f1 = s.frequency_end_hz if s.frequency_end_hz is not None else 10 * f0
        c = (f1 - f0) / max(self.duration_s - s.start_s, 1e-9)
        sigma, k = np.sign(c), abs(c)
        if k == 0 or f0 * np.sqrt(2 / k) > FRESNEL_Z_MAX:
            # a sweep so slow that the Fresnel differences cancel (z ~ f0 sqrt(2 / |c|)):
            # adaptive quadrature of the phase
            from scipy.integrate import quad

            def sine(u: float) -> float:
                return np.sin(2 * np.pi * (f0 * u + 0.5 * c * u * u))

            return quad(sine, 0.0, tau, limit=500, epsabs=1e-10, epsrel=1e-12)[0]
        from scipy.special import fresnel

        root = np.sqrt(2 * k)
        shift = sigma * f0 / k
        (s1, c1), (s0, c0) = fresnel((tau + shift) * root), fresnel(shift * root)
        beta = np.pi * f0 * f0 / k
        return float(sigma * (np.cos(beta) * (s1 - s0) - np.sin(beta) * (c1 - c0)) / root)


def _default_target(spec: LeaderSpec) -> float:
    return 0.0 if spec.profile == "braking" else spec.speed_mps + 5.0


def leader_profile(exp: Experiment) -> LeaderProfile:
    """The leader profile of an experiment (loads the CSV table when asked)."""
    spec = exp.leader
    table = None
    if spec.profile == "csv":
        path = Path(spec.file)
        if not path.is_absolute() and exp.base_dir:
            path = Path(exp.base_dir) / path
        table = _read_speed_csv(path)
    return LeaderProfile(
        spec=spec,
        duration_s=exp.duration_s,
        accel_max_mps2=float(exp.platoon.accel_max_mps2[0]),
        decel_max_mps2=float(exp.platoon.decel_max_mps2[0]),
        table=table,
    )


def _read_speed_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import pandas as pd

    where = str(path)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError("file not found", file=where, field="leader.file") from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a CSV file", file=where,
                         field="leader.file") from None
    except UnicodeDecodeError:
        raise InputError("is not UTF-8 text; save the CSV as UTF-8", file=where) from None
    except Exception as exc:  # pandas raises several parser errors
        raise InputError(f"not a readable CSV ({_one_line(exc)})", file=where) from None
    missing = {"time_s", "speed_mps"} - set(df.columns)
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(sorted(missing))}; expected time_s,speed_mps",
            file=where,
        )
    t = _numeric_column(df, "time_s", where)
    v = _numeric_column(df, "speed_mps", where)
    if len(t) < 2:
        raise InputError(f"has {len(t)} data row(s); a leader profile needs >= 2 rows of "
                         "time_s,speed_mps", file=where)
    for name, col in (("time_s", t), ("speed_mps", v)):
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise InputError(f"column {name}, data row {bad[0] + 1}: {col[bad[0]]!r} is not "
                             "allowed; every value must be a finite number", file=where)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0])
        raise InputError(f"column time_s, data row {k + 2}: {t[k + 1]!r} after {t[k]!r}; "
                         "time_s must increase strictly", file=where)
    bad = np.flatnonzero((v < 0) | (v > SPEED_MAX_MPS))
    if bad.size:
        raise InputError(f"column speed_mps, data row {bad[0] + 1}: {v[bad[0]]!r} is not "
                         f"allowed; speeds must lie in 0..{SPEED_MAX_MPS:g} m/s", file=where)
    return t, v


def _numeric_column(df, name: str, where: str) -> np.ndarray:
    """A CSV column as floats; text in it names the row and the value."""
    import pandas as pd

    col = pd.to_numeric(df[name], errors="coerce")
    bad = np.flatnonzero(col.isna().to_numpy() & df[name].notna().to_numpy())
    if bad.size:
        raise InputError(f"column {name}, data row {bad[0] + 1}: {df[name].iloc[bad[0]]!r} is "
                         "not a number", file=where)
    if col.isna().any():
        k = int(np.flatnonzero(col.isna().to_numpy())[0])
        raise InputError(f"column {name}, data row {k + 1}: empty or NaN; every value must be "
                         "a finite number", file=where)
    return col.to_numpy(float)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
