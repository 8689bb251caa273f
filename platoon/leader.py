"""Leader motion profiles: speed and acceleration of vehicle 0 as functions of time.

Every profile is continuous in speed (a step change is a ramp at the leader's acceleration or
deceleration limit), so the ideal plant integrates it exactly with RK4 and SUMO can follow it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from platoon.config import Experiment, LeaderSpec
from platoon.errors import InputError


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
        """Distance driven by the leader since t = 0, the integral of v_L (closed form where
        the profile has one, adaptive quadrature otherwise)."""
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
        from scipy.integrate import quad

        head = s.speed_mps * min(t, s.start_s)
        if t <= s.start_s:
            return head
        tail, _ = quad(self.speed, s.start_s, t, limit=500, epsabs=1e-10, epsrel=1e-12)
        return head + tail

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

    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError("file not found", file=str(path), field="leader.file") from None
    except Exception as exc:  # pandas raises several parser errors
        raise InputError(f"not a readable CSV ({exc})", file=str(path)) from None
    missing = {"time_s", "speed_mps"} - set(df.columns)
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(sorted(missing))}; expected time_s,speed_mps",
            file=str(path),
        )
    t = df["time_s"].to_numpy(float)
    v = df["speed_mps"].to_numpy(float)
    if len(t) < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise InputError(
            "time_s must increase strictly (>= 2 rows) and speed_mps be finite and >= 0",
            file=str(path),
        )
    return t, v
