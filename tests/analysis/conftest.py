"""Independent LTI platoon simulator writing run directories in the SPEC format.

Nothing here imports ``platoon``: the closed loop ``xddot = -A v - B x`` is assembled from
explicitly written Laplacians and integrated with ``scipy.signal.lsim``, so the analysis is
checked against a simulation it did not write.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.signal

LENGTH_M = 5.0
SPACING_M = 10.0
SPEED_MPS = 20.0


def path_laplacian(topology: str, n: int) -> np.ndarray:
    """Unit-weight Laplacian, leader row zero, written out entry by entry."""
    lap = np.zeros((n, n))
    for i in range(1, n):
        if topology == "predecessor":
            nbrs = [i - 1]
        elif topology == "bidirectional":
            nbrs = [i - 1] + ([i + 1] if i < n - 1 else [])
        elif topology == "leader-predecessor":
            nbrs = [i - 1, 0]  # vehicle 1: both edges go to the leader (weight 2)
        elif topology == "absolute":
            nbrs = [0]
        else:
            raise ValueError(topology)
        for j in nbrs:
            lap[i, j] -= 1.0
            lap[i, i] += 1.0
    return lap


def feedback(protocol: str, l1: np.ndarray, l2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of u = -A v - B x for the three protocols."""
    if protocol in ("compositional", "naive"):
        return l1 + l2, l2 @ l1
    if protocol == "conventional":
        return l2, l1
    raise ValueError(protocol)


def multisine(bins: list[int], base_hz: float, amp_mps: float, seed: int = 0):
    """Leader speed V + sum a sin(2 pi k f0 t + phi_k): returns (x0, v0, a0) callables."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi * base_hz * np.asarray(bins, dtype=float)
    phi = rng.uniform(0, 2 * np.pi, w.size)

    def leader(t: np.ndarray):
        arg = np.outer(t, w) + phi
        v = SPEED_MPS + amp_mps * np.sin(arg).sum(axis=1)
        x = SPEED_MPS * t + (amp_mps / w * (np.cos(phi) - np.cos(arg))).sum(axis=1)
        a = (amp_mps * w * np.cos(arg)).sum(axis=1)
        return x, v, a

    leader.frequencies_hz = base_hz * np.asarray(bins, dtype=float)  # for config.toml
    leader.amplitude_mps = amp_mps

    return leader


def sinusoid(omega: float, amp_mps: float):
    return multisine([1], omega / (2 * np.pi), amp_mps)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_toml(path: Path, cfg: dict) -> None:
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        for k, v in table.items():
            if isinstance(v, dict):
                emit(v, f"{prefix}.{k}" if prefix else k)

    emit(cfg, "")
    path.write_text("\n".join(lines) + "\n")


def _leader_table(leader) -> dict:
    """What config.toml says of the synthetic leader: a sinusoid at its frequency; a
    multisine (or an acceleration input) as a chirp over its band, so the analytic model
    judges it by the worst case over frequency, as for any leader without one frequency."""
    f = getattr(leader, "frequencies_hz", None)
    if f is not None and f.size == 1:
        return {"profile": "sinusoid", "speed_mps": SPEED_MPS,
                "frequency_hz": float(f[0]), "amplitude_mps": float(leader.amplitude_mps)}
    lo, hi = (float(f.min()), float(f.max())) if f is not None else (0.01, 1.0)
    return {"profile": "chirp", "speed_mps": SPEED_MPS, "frequency_hz": lo,
            "frequency_end_hz": hi if hi > lo else 2 * lo}


def simulate(
    out_dir: Path,
    *,
    protocol: str = "conventional",
    topology: str = "predecessor",
    n: int = 6,
    leader: Callable | None = None,
    duration_s: float = 300.0,
    step_s: float = 0.1,
    l1_gain: float = 1.0,
    l2_gain: float = 1.0,
    l2_topology: str | None = None,
    noise_m: float = 0.0,
    name: str | None = None,
    seed: int = 1,
    leader_accel: Callable | None = None,
) -> Path:
    """Simulate the LTI closed loop and write config.toml, trajectories.parquet, events.csv."""
    leader = leader or sinusoid(0.5, 1.0)
    l1 = l1_gain * path_laplacian(topology, n)
    l2 = l2_gain * path_laplacian(l2_topology or topology, n)
    a, b = feedback(protocol, l1, l2)
    m = n - 1
    amat = np.block([[np.zeros((m, m)), np.eye(m)], [-b[1:, 1:], -a[1:, 1:]]])
    bmat = np.block([[np.zeros((m, 2))], [-b[1:, :1], -a[1:, :1]]])
    t = np.arange(0.0, duration_s + step_s / 2, step_s)
    if leader_accel is None:
        sys = scipy.signal.StateSpace(amat, bmat, np.eye(2 * m), np.zeros((2 * m, 2)))
        x0, v0, acc0 = leader(t)
        z0 = np.concatenate([np.full(m, x0[0]), np.full(m, v0[0])])
        _, y, _ = scipy.signal.lsim(sys, np.column_stack([x0, v0]), t, X0=z0)
        xf, vf = y[:, :m], y[:, m:]
    else:
        # leader in the state: [x0, v0, x_f, v_f], input a0 (exact for piecewise-linear a0)
        acc0 = leader_accel(t)
        big = np.zeros((2 * m + 2, 2 * m + 2))
        big[0, 1] = 1.0
        big[2:, 2:] = amat
        big[2:, :2] = bmat
        bin_ = np.zeros((2 * m + 2, 1))
        bin_[1, 0] = 1.0
        sys = scipy.signal.StateSpace(big, bin_, np.eye(2 * m + 2), np.zeros((2 * m + 2, 1)))
        z0 = np.concatenate([[0.0, SPEED_MPS], np.zeros(m), np.full(m, SPEED_MPS)])
        _, y, _ = scipy.signal.lsim(sys, acc0, t, X0=z0)
        x0, v0, xf, vf = y[:, 0], y[:, 1], y[:, 2 : m + 2], y[:, m + 2 :]
    af = -(xf @ b[1:, 1:].T + vf @ a[1:, 1:].T + np.outer(x0, b[1:, 0]) + np.outer(v0, a[1:, 0]))
    x = np.column_stack([x0, xf])
    v = np.column_stack([v0, vf])
    acc = np.column_stack([acc0, af])
    d_ref = -np.arange(n) * (LENGTH_M + SPACING_M)
    pos = x + d_ref
    if noise_m:
        pos = pos + np.random.default_rng(seed).normal(0.0, noise_m, pos.shape)
    gap = np.full_like(pos, np.nan)
    gap[:, 1:] = pos[:, :-1] - pos[:, 1:] - LENGTH_M
    err = gap - SPACING_M
    frame = pd.DataFrame(
        {
            "time_s": np.repeat(t, n),
            "vehicle": np.tile(np.arange(n), t.size),
            "position_m": pos.ravel(),
            "speed_mps": v.ravel(),
            "accel_mps2": acc.ravel(),
            "command_mps2": acc.ravel(),
            "gap_m": gap.ravel(),
            "spacing_error_m": err.ravel(),
            "saturated": np.zeros(t.size * n, dtype=bool),
        }
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    frame.to_parquet(out_dir / "trajectories.parquet", index=False)
    (out_dir / "events.csv").write_text("time_s,kind,vehicle,other,detail\n")
    cfg = {
        "name": name or f"{protocol}-{topology}",
        "plant": "ideal",
        "duration_s": duration_s,
        "step_s": step_s,
        "seed": seed,
        "platoon": {
            "size": n,
            "length_m": [LENGTH_M] * n,
            "spacing_m": [SPACING_M] * n,
            "accel_max_mps2": [10.0] * n,
            "decel_max_mps2": [10.0] * n,
        },
        "leader": _leader_table(leader if leader_accel is None else None),
        "controller": {
            "protocol": protocol,
            "topology": topology,
            "L1": {"kind": "linear", "gain": l1_gain},
            "L2": {"kind": "linear" if l2_topology is None else "gps", "gain": l2_gain},
        },
    }
    write_toml(out_dir / "config.toml", cfg)
    return out_dir


@pytest.fixture(scope="session")
def lti():
    """The simulator's helpers (fixtures, not imports: several test dirs have a conftest)."""
    import types

    return types.SimpleNamespace(
        simulate=simulate,
        sinusoid=sinusoid,
        multisine=multisine,
        random_multisine=random_multisine,
        random_accel=random_accel,
        path_laplacian=path_laplacian,
        feedback=feedback,
        write_toml=write_toml,
    )


@pytest.fixture
def sim(tmp_path: Path):
    """Factory: ``sim(label, **simulate_kwargs) -> run dir`` under a fresh tmp dir."""

    def make(label: str = "run", **kwargs) -> Path:
        return simulate(tmp_path / label, **kwargs)

    return make


def random_multisine(n_tones: int, f_lo_hz: float, f_hi_hz: float, std_mps: float, seed: int = 0):
    """Broadband leader: many tones at random (off-bin) frequencies, speed std ``std_mps``."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(f_lo_hz, f_hi_hz, n_tones)
    w = 2 * np.pi * f
    phi = rng.uniform(0, 2 * np.pi, n_tones)
    amp = std_mps * np.sqrt(2.0 / n_tones)

    def leader(t: np.ndarray):
        arg = np.outer(t, w) + phi
        sin, cos = np.sin(arg), np.cos(arg)
        v = SPEED_MPS + amp * sin.sum(axis=1)
        x = SPEED_MPS * t + amp * (np.sum(np.cos(phi) / w) - cos @ (1 / w))
        a = amp * (cos @ w)
        return x, v, a

    return leader


def random_accel(f_lo_hz: float, f_hi_hz: float, std_mps2: float, seed: int = 0):
    """Leader acceleration: band-passed (Butterworth, zero phase) Gaussian white noise."""

    def accel(t: np.ndarray) -> np.ndarray:
        fs = 1.0 / (t[1] - t[0])
        sos = scipy.signal.butter(2, [f_lo_hz, f_hi_hz], btype="bandpass", fs=fs, output="sos")
        a = scipy.signal.sosfiltfilt(sos, np.random.default_rng(seed).normal(size=t.size))
        return std_mps2 * a / a.std()

    return accel
