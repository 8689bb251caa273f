"""Empirical |Gamma| (H1, Welch) from independently simulated LTI runs vs the analytic curves.

The leader's acceleration is band-passed (0.01-1.5 Hz) Gaussian noise, the leader is part of
the simulated state (so the input is exact); positions carry 1 um white noise; sampled at
10 Hz for 2000 s, Welch segments of 2048 samples (204.8 s, 16 averages after a 200 s
transient).  Tolerance: 5 % on |Gamma| at every bin inside 0.05-0.75 Hz with coherence > 0.95,
and such bins must cover at least 80 % of that band for every vehicle; speed-to-speed ratios
the same within 0.05-0.5 Hz.
"""

from __future__ import annotations

import numpy as np
import pytest

from platoon.analysis import load_run
from platoon.analysis.frequency import analytic_gamma, empirical_gamma, trusted

N = 6
TOL = 0.05
COHERENCE = 0.95
BAND_HZ = (0.05, 0.75)
SPEED_BAND_HZ = (0.05, 0.5)


def _check(emp, protocol, topology, signal, band_hz=BAND_HZ):
    band = emp[(emp.frequency_hz > band_hz[0]) & (emp.frequency_hz < band_hz[1])].copy()
    ana = analytic_gamma(
        protocol, N, 2 * np.pi * band.frequency_hz.to_numpy(), topology, signal=signal
    )
    band["analytic"] = np.abs(ana[band.vehicle.to_numpy() - 1, np.arange(len(band))])
    ok = band[band.coherence > COHERENCE]
    rel = (ok.gain / ok.analytic - 1).abs()
    assert rel.max() < TOL, ok.loc[rel.idxmax()]
    coverage = ok.groupby("vehicle").size() / band.groupby("vehicle").size()
    assert (coverage >= 0.8).all(), coverage
    return band


@pytest.mark.parametrize("topology", ["predecessor", "bidirectional", "leader-predecessor"])
@pytest.mark.parametrize("protocol", ["conventional", "compositional", "naive"])
def test_empirical_matches_analytic(protocol, topology, sim, lti):
    run_dir = sim(
        f"{protocol}-{topology}",
        protocol=protocol,
        topology=topology,
        n=N,
        leader_accel=lti.random_accel(0.01, 1.5, 0.5, seed=3),
        duration_s=2000.0,
        noise_m=1e-6,
    )
    traj = load_run(run_dir).trajectories
    emp = empirical_gamma(traj, nperseg=2048, discard_s=200.0)
    assert list(emp.columns[:5]) == ["vehicle", "frequency_hz", "gain", "phase_rad", "coherence"]
    assert sorted(emp.vehicle.unique()) == list(range(2, N))
    _check(emp, protocol, topology, "spacing_error_m")
    speed = empirical_gamma(traj, signal="speed_mps", nperseg=2048, discard_s=200.0)
    assert sorted(speed.vehicle.unique()) == list(range(1, N))
    if topology == "bidirectional":
        # lightly damped modes put near-zeros in V_{i-1} (|V_i/V_{i-1}| spikes 0.56 -> 1.75
        # within 0.01 Hz), narrower than the Welch resolution: speeds checked on directed graphs
        return
    # speeds span a much larger dynamic range (leader speed ~ 1/f^2 of its acceleration, then
    # low-passed down the string): Hann leakage from the low band biases bins above ~0.6 Hz
    _check(speed, protocol, topology, "speed_mps", SPEED_BAND_HZ)


def test_conventional_peak_above_one_is_seen_empirically(sim, lti):
    run_dir = sim(
        protocol="conventional", leader_accel=lti.random_accel(0.01, 1.5, 0.5), duration_s=1000.0
    )
    emp = empirical_gamma(load_run(run_dir).trajectories, nperseg=2048, discard_s=200.0)
    ok = emp[trusted(emp, COHERENCE)]
    peak = ok.loc[ok.gain.idxmax()]
    assert peak.gain == pytest.approx(1.468, rel=0.03)
    # the resonance is flat: |G| = 1.37 at 0.65 rad/s and 1.41 at 1.0 rad/s
    assert 0.6 < 2 * np.pi * peak.frequency_hz < 1.1


def test_noise_only_bins_have_low_coherence(sim, lti):
    # a leader at constant speed: the errors are sensor noise, nothing is trusted
    run_dir = sim(leader=lti.multisine([1], 0.01, 0.0), duration_s=300.0, noise_m=1e-3)
    emp = empirical_gamma(load_run(run_dir).trajectories)
    assert trusted(emp, COHERENCE).mean() < 0.02
