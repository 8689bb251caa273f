"""The ranking's broadband amplification figures equal an independent computation on the
trajectories (numpy RMS, scipy.signal.welch / csd written out here), and, on an LTI loop,
the analytic string transfer function (issue 21)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from platoon.analysis import amplification as amp
from platoon.analysis.frequency import analytic_gamma
from platoon.config import experiment_from_dict
from platoon.runner import simulate

N = 6


@pytest.fixture(scope="module")
def broadband(tmp_path_factory):
    """The compositional LTI law behind a leader whose speed is low-pass filtered noise
    (a broadband disturbance, as traffic is), on the ideal plant."""
    root = tmp_path_factory.mktemp("broadband")
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 400.0 + 1e-9, 0.1)
    b, a = scipy.signal.butter(2, 0.4, fs=10.0)
    v = 25.0 + 3.0 * scipy.signal.lfilter(b, a, rng.normal(size=t.size))
    csv = root / "leader.csv"
    rows = "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in zip(t, v, strict=True))
    csv.write_text("time_s,speed_mps\n" + rows)
    data = {
        "name": "broadband", "duration_s": 400.0, "step_s": 0.1,
        "platoon": {"size": N, "spacing_m": 10.0, "accel_max_mps2": 50.0,
                    "decel_max_mps2": 50.0},
        "leader": {"profile": "csv", "file": str(csv), "speed_mps": 25.0},
        "ideal": {"integrator": "zoh"}, "output": {"report": False}}
    res = simulate(experiment_from_dict(data), root / "run")
    traj = res.trajectories.sort_values(["time_s", "vehicle"])
    e = traj.pivot(index="time_s", columns="vehicle", values="spacing_error_m").to_numpy()
    s = traj.pivot(index="time_s", columns="vehicle", values="speed_mps").to_numpy()
    return res.metrics["amplification"], e, s, data


def _scipy_h1_peak(x: np.ndarray, y: np.ndarray, fs: float) -> tuple[float, float]:
    """The figure's definition, written out: Welch H1 = |Pxy / Pxx| with the largest
    power-of-two segment giving about eight (Hann, 50 % overlap, constant detrend), peak over
    bins with coherence >= 0.9 and input power within 40 dB of its peak."""
    seg = max(16, 2 ** int(np.floor(np.log2(x.size / 4.5))))
    f, pxy = scipy.signal.csd(x, y, fs=fs, nperseg=seg)
    _, pxx = scipy.signal.welch(x, fs=fs, nperseg=seg)
    _, coh = scipy.signal.coherence(x, y, fs=fs, nperseg=seg)
    gain = np.abs(pxy / pxx)
    ok = (f > 0) & (coh >= 0.9) & (pxx >= 1e-4 * pxx[f > 0].max())
    k = np.flatnonzero(ok)[np.argmax(gain[ok])]
    return float(gain[k]), float(f[k])


def test_rms_and_h1_gains_equal_scipy_on_the_trajectories(broadband):
    gains, e, s, _ = broadband
    rms = lambda y: math.sqrt(np.mean(y * y))  # noqa: E731
    spacing = gains["spacing"]
    assert spacing["rms_head_to_tail"] == pytest.approx(rms(e[:, N - 1]) / rms(e[:, 1]),
                                                        rel=1e-12)
    sp_err = s[:, :-1] - s[:, 1:]  # s_i = v_{i-1} - v_i, column i-1
    assert gains["speed"]["rms_head_to_tail"] == pytest.approx(
        rms(sp_err[:, N - 2]) / rms(sp_err[:, 0]), rel=1e-12)
    peak, hz = _scipy_h1_peak(e[:, 1], e[:, N - 1], 10.0)
    assert spacing["h1_head_to_tail"] == pytest.approx(peak, rel=1e-12)
    assert spacing["h1_head_to_tail_hz"] == pytest.approx(hz, rel=1e-12)
    for pair in spacing["pairs"]:
        i = pair["vehicle"]
        assert pair["rms_gain"] == pytest.approx(rms(e[:, i]) / rms(e[:, i - 1]), rel=1e-12)
        assert pair["h1_gain"] == pytest.approx(_scipy_h1_peak(e[:, i - 1], e[:, i], 10.0)[0],
                                                rel=1e-12)


def test_the_h1_gain_of_an_lti_loop_is_its_analytic_gamma(broadband):
    """Two implementations agree: the empirical peak gain of each pair, at the frequency
    where it peaks, is |Gamma_i(j w)| of the closed loop (to 5 %)."""
    gains, e, _, _ = broadband
    for pair in gains["spacing"]["pairs"]:
        i = pair["vehicle"]
        peak, hz = _scipy_h1_peak(e[:, i - 1], e[:, i], 10.0)
        gamma = abs(analytic_gamma("compositional", N, np.array([2 * np.pi * hz]))[i - 1, 0])
        assert peak == pytest.approx(gamma, rel=0.05), (i, hz)


def test_samples_left_out_are_not_measured():
    """A hole in the kept samples (a cut-in window): the RMS is over the kept samples only,
    and a figure the left-out samples would change does not move."""
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 0.1
    v = np.cumsum(rng.normal(size=(t.size, 4)), axis=0)
    e = rng.normal(size=(t.size, 4))
    keep = np.ones(t.size, bool)
    keep[800:1100] = False
    e_hole = e.copy()
    e_hole[800:1100, 3] *= 100.0  # what a cut-in does there
    a = amp.broadband_gains(t, e, v, keep, [0, 1, 2, 3])
    b = amp.broadband_gains(t, e_hole, v, keep, [0, 1, 2, 3])
    assert a["spacing"]["rms_head_to_tail"] == b["spacing"]["rms_head_to_tail"]
    want = math.sqrt(np.mean(e[keep, 3] ** 2)) / math.sqrt(np.mean(e[keep, 1] ** 2))
    assert a["spacing"]["rms_head_to_tail"] == pytest.approx(want, rel=1e-12)
    assert a["kept_s"] == pytest.approx(keep.sum() * 0.1)


def test_older_neighbour_data_lowers_the_compositional_laws_head_to_tail_gain(broadband,
                                                                              tmp_path):
    """Issue 21's question, why the compositional law's head-to-tail ratio falls as V2V loss
    rises: with radar, the one signal it reads over V2V is the predecessor's ``L1 x``; a lost
    packet is held, an older ``L1 x`` couples each follower more weakly to its predecessor's
    faster error, so less of it travels down.  A longer hold without loss does the same, and
    so does the analytic link model with a V2V delay."""
    # saturated operators whose limits never act: the same loop, without the run record's
    # analytic growth class (the link model over 200 followers is slow to compute)
    sat = {"kind": "saturated", "limit": 1e3}
    base = {**broadband[3], "duration_s": 150.0, "controller": {"L1": sat, "L2": sat}}
    gains = {}
    for tag, comms in (("ideal", {"enabled": False}),
                       ("loss 0", {"enabled": True, "loss": 0.0}),
                       ("loss 0.6", {"enabled": True, "loss": 0.6}),
                       ("hold 0.5 s", {"enabled": True, "beacon_interval_s": 0.5})):
        data = {**base, "comms": {"beacon_interval_s": 0.1, "delay_s": 0.1, "radar": True,
                                  "seed": 5, **comms}}
        res = simulate(experiment_from_dict(data), tmp_path / tag.replace(" ", "_"))
        gains[tag] = res.metrics["amplification"]["spacing"]["rms_head_to_tail"]
    assert gains["ideal"] > gains["loss 0"] > gains["loss 0.6"]
    assert gains["loss 0"] > gains["hold 0.5 s"]
    w = np.array([2 * np.pi * 0.1])
    h2t = [abs(np.prod(analytic_gamma("compositional", N, w, delay_s=d)[1:, 0]))
           for d in (0.0, 0.1, 0.3)]
    assert h2t[0] > h2t[1] > h2t[2]
