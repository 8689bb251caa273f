"""``platoon paper``: the three case studies of Hansson & Tegling, Sec. V (Figures 1-3).

Each case runs N = 20 vehicles on a directed string (predecessor following, the paper's
L_path with the leader's row zero, i.e. a virtual leader) on the ideal double-integrator
plant with RK4, in three variants, and writes ``figure.png`` (three panels of spacing errors
over time), ``metrics.csv`` and one run directory per variant under ``runs/``.

Values the paper leaves unstated are chosen here, written into every run's ``config.toml``
and listed in :data:`CHOICES` (also shown by ``platoon paper --help`` and the README).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from platoon import rundir as rd
from platoon.config import experiment_from_dict
from platoon.runner import simulate

N = 20
#: The unstated values chosen for each case.
CHOICES = {
    "time-varying": (
        "L1 = L2 = D(t) L_path, D_ii(t) = max(sin(omega_i t + phi_i), 0), unit weights; "
        "omega_i ~ U[0.5, 2] rad/s and phi_i ~ U[0, 2 pi) drawn with seed 7 (written out in "
        "config.toml); conventional u = -L1(t) v - L2(t) x, naive u = -(L1+L2) v - L2 L1 x; "
        "initial spacing errors ~ U[-1, 1] m (seed 7); leader at constant 20 m/s; step 0.01 s; "
        "horizon 300 s"
    ),
    "saturated": (
        "L1 = L2 = sat(L_path .) with limit 1 (unit weights); initial formation error: every "
        "follower 2 m too far behind its predecessor; leader at constant 20 m/s; step 0.01 s; "
        "horizon 80 s"
    ),
    "gps-delay": (
        "L1 = L_path, L2 = GPS absolute velocity feedback with d_i = 1; GPS samples of the "
        "reference (leader) speed arrive at Poisson times of mean inter-arrival 1 s (seed 11), "
        "tau_i(t) = age of the last sample; the leader speeds up from 20 to 25 m/s at 1 m/s^2 "
        "from t = 5 s; initial spacing errors ~ U[-1, 1] m (seed 11); every variant uses the "
        "paper's operator L2 = D x(t) - D_tau(t) 1 x_GPS (own speed current, reference "
        "delayed): compositional u = -L2(v + L_path x) - L_path v, conventional "
        "u = -L2(v) - L_path x; conventional ideal gets a GPS sample every step; step 0.01 s; "
        "horizon 60 s"
    ),
}
VARIANTS = {
    "time-varying": ("compositional", "conventional", "naive"),
    "saturated": ("compositional", "conventional", "naive"),
    "gps-delay": ("compositional-delayed", "conventional-ideal", "conventional-delayed"),
}
TITLES = {
    "compositional": "Compositional consensus",
    "conventional": "Conventional consensus",
    "naive": "Naive serial consensus",
    "compositional-delayed": "Compositional, delayed velocity feedback",
    "conventional-ideal": "Conventional, ideal velocity feedback",
    "conventional-delayed": "Conventional, delayed velocity feedback",
}


def describe_cases() -> str:
    lines = ["Reproduce the paper's case studies (N = 20, directed string).", ""]
    for case, text in CHOICES.items():
        lines.append(f"{case}: variants {', '.join(VARIANTS[case])}.")
        lines.append(f"  Chosen where the paper is silent: {text}.")
    return "\n".join(lines)


def _base(name: str, duration_s: float, seed: int, errors: np.ndarray, leader: dict) -> dict:
    return {
        "name": name,
        "plant": "ideal",
        "duration_s": duration_s,
        "step_s": 0.01,
        "seed": seed,
        "platoon": {
            "size": N,
            "length_m": 5.0,
            "spacing_m": 10.0,
            # The paper's double integrators are unconstrained.
            "accel_max_mps2": 1.0e6,
            "decel_max_mps2": 1.0e6,
        },
        "initial": {"spacing_error_m": [float(e) for e in errors]},
        "leader": leader,
        "ideal": {"integrator": "rk4"},
        "output": {"log_every": 10, "report": False},
    }


def experiment_dict(case: str, variant: str) -> dict:
    """The experiment (as a TOML-shaped dict) of one variant of one case."""
    if case == "time-varying":
        rng = np.random.default_rng(7)
        errors = np.r_[0.0, rng.uniform(-1, 1, N - 1)]
        d = _base(f"paper-time-varying-{variant}", 300.0, 7, errors,
                  {"profile": "constant", "speed_mps": 20.0})
        op = {"kind": "time-varying", "seed": 7, "omega_min": 0.5, "omega_max": 2.0}
        d["controller"] = {"protocol": variant, "L1": dict(op), "L2": dict(op)}
        d["output"]["log_every"] = 50
        return d
    if case == "saturated":
        errors = np.r_[0.0, np.full(N - 1, 2.0)]
        d = _base(f"paper-saturated-{variant}", 80.0, 3, errors,
                  {"profile": "constant", "speed_mps": 20.0})
        op = {"kind": "saturated", "limit": 1.0}
        d["controller"] = {"protocol": variant, "L1": dict(op), "L2": dict(op)}
        return d
    if case == "gps-delay":
        rng = np.random.default_rng(11)
        errors = np.r_[0.0, rng.uniform(-1, 1, N - 1)]
        leader = {"profile": "step", "speed_mps": 20.0, "step_to_mps": 25.0, "start_s": 5.0}
        d = _base(f"paper-gps-delay-{variant}", 60.0, 11, errors, leader)
        d["platoon"]["accel_max_mps2"] = [1.0] + [1.0e6] * (N - 1)  # the leader's ramp
        protocol, mode = variant.split("-")
        # The same operator L2(x_t, t) = D x(t) - D_tau(t) 1 x_GPS for every variant: "the
        # same conventional protocol subject to the same delays" (paper Sec. V-C).
        gps = {"kind": "gps", "gain": 1.0, "seed": 11, "mean_interarrival_s": 1.0,
               "history_compensation": True}
        if mode == "ideal":
            gps["mean_interarrival_s"] = 0.0
        d["controller"] = {"protocol": protocol, "L1": {"kind": "linear"}, "L2": gps}
        return d
    raise KeyError(case)


@dataclass(frozen=True)
class CaseResult:
    case: str
    out: Path
    table: pd.DataFrame

    def summary(self) -> str:
        return (f"paper case {self.case}: {self.out / 'figure.png'}\n"
                + self.table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))


def case_metrics(traj: pd.DataFrame) -> dict:
    """Figures of one variant: consensus at the end, transients, oscillation energy."""
    times = np.sort(traj["time_s"].unique())
    wide_e = traj.pivot(index="time_s", columns="vehicle", values="spacing_error_m")
    wide_v = traj.pivot(index="time_s", columns="vehicle", values="speed_mps")
    e = wide_e.to_numpy()[:, 1:]
    v = wide_v.to_numpy()
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    peak_i = np.nanmax(np.abs(e), axis=0)
    final_e = np.abs(e[-1])
    final_dv = np.abs(v[-1] - v[-1, 0])
    thresh = 1e-2 * max(float(np.nanmax(np.abs(e[0]))), 1e-12)
    above = np.flatnonzero(np.nanmax(np.abs(e), axis=1) > thresh)
    settle = float(times[above[-1]]) if len(above) else 0.0
    return {
        "final_position_disagreement_m": float(np.nanmax(final_e)),
        "final_speed_disagreement_mps": float(np.nanmax(final_dv)),
        "peak_error_m": float(np.nanmax(peak_i)),
        "peak_error_first_m": float(peak_i[0]),
        "peak_error_last_m": float(peak_i[-1]),
        "speed_error_energy_m2ps": float(np.nansum((v[:, 1:] - v[:, :1]) ** 2) * dt),
        "settling_time_s": settle,
    }


def run_case(case: str, out: Path, *, duration_s: float | None = None,
             quiet: bool = True, allow_large: bool = False) -> CaseResult:
    """Run the three variants of ``case`` into ``out`` and draw the figure (every variant's
    resource estimate is checked first; ``allow_large`` overrides the limits)."""
    from platoon.preflight import check_resources

    out = Path(out)
    exps = {}
    for variant in VARIANTS[case]:  # every variant checked (schema, cost) before any runs
        d = copy.deepcopy(experiment_dict(case, variant))
        if duration_s is not None:
            d["duration_s"] = float(duration_s)
        exps[variant] = exp = experiment_from_dict(d, file=f"<paper {case}>")
        check_resources(exp, f"<paper {case}> (--duration)", allow_large=allow_large)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    trajs = {}
    for variant, exp in exps.items():
        res = simulate(exp, out / "runs" / variant, file=f"<paper {case}>", quiet=quiet)
        traj = res.trajectories
        trajs[variant] = traj
        rows.append({"variant": variant, "status": res.status, **case_metrics(traj)})
    table = pd.DataFrame(rows)
    rd.atomic_write_text(out / "metrics.csv", table.to_csv(index=False))
    _figure(case, trajs, out / "figure.png")
    return CaseResult(case, out, table)


def _figure(case: str, trajs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    cmap = plt.get_cmap("viridis")
    for ax, (variant, traj) in zip(axes, trajs.items(), strict=True):
        wide = traj.pivot(index="time_s", columns="vehicle", values="spacing_error_m")
        n = wide.shape[1]
        for i in wide.columns[1:]:
            ax.plot(wide.index, wide[i], color=cmap(i / max(n - 1, 1)), lw=0.8)
        ax.set_title(TITLES[variant])
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        lim = np.nanmax(np.abs(wide.to_numpy()[:, 1:]))
        if np.isfinite(lim) and lim > 50 * max(np.nanmax(np.abs(wide.to_numpy()[0, 1:])), 1):
            ax.set_yscale("symlog", linthresh=1.0)
    axes[0].set_ylabel("spacing error e_i [m]")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(1, N - 1))
    fig.colorbar(sm, ax=axes, label="vehicle index i", shrink=0.9)
    fig.suptitle(f"Paper case study: {case} (N = {N}, directed string)")
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
